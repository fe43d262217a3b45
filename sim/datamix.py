"""Mixtures of data-generation distributions: one dataset from several vehicles, plants and
sensing tracks (``metacal datagen --preset broad``; docs/formats.md).

A mixture is a :class:`~metacal.sim.datagen.DatagenConfig` whose ``mix`` lists its components
as ``"vehicle:scene:track[:weight]"`` strings: ``vehicle`` a preset of
:mod:`metacal.symbolic.params`, ``scene`` either ``batch`` (the CasADi batch plant with the
force models) or a MuJoCo scene of :mod:`metacal.sim.mujoco_scenarios` (``payload``, ``wind``:
as the presets of the same name, no pendulum or gust force model), ``track`` a sensing track,
``weight`` a positive share of the rollouts (default 1). Its ``track`` is ``"mixed"``. Each
component is the mixture's own randomization (ranges, IMU realism) with

- ``rollouts``: one per component, the others in proportion to the weights
  (:func:`rollout_counts`);
- the external forces scaled to the vehicle: ``fourier_bounds``, ``gust_std`` and
  ``payload_mass`` (given for the 0.83 kg ``paper`` vehicle) times ``mass / 0.83``, so every
  vehicle sees disturbance *accelerations* of the same size;
- its own seed, ``SeedSequence([seed, MIX_TAG, i])`` for component ``i``.

The components run one after the other (:func:`metacal.sim.datagen.generate`) and their
rollouts are concatenated in component order, time padded to the longest by repeating the
last sample (padding lies beyond every rollout's ``length``). The dataset differs from a
single distribution's in three keys: ``mass`` is per rollout ``(B,)`` (each rollout's
nominal vehicle mass), ``track`` is ``"mixed"`` and ``component`` ``(B,)`` is each
rollout's index into ``mix``; ``config`` is the mixture's configuration plus the resolved
``components``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.sim.sensors import TRACKS
from metacal.symbolic.params import PRESETS as VEHICLES

if TYPE_CHECKING:
    from metacal.sim.datagen import DatagenConfig

MIX_SCENES = ("batch", "payload", "wind")
MIX_TAG = 0x6D6978          # "mix": keeps component seeds apart from shard seeds
REFERENCE_MASS = 0.83       # kg: the vehicle the force ranges of the presets are given for


def parse_component(entry: str) -> tuple[str, str, str, float]:
    """``"vehicle:scene:track[:weight]"`` -> (vehicle, scene, track, weight), or a one-line
    error."""
    parts = entry.split(":") if isinstance(entry, str) else []
    if len(parts) not in (3, 4):
        raise MetacalError(f"mixture component {entry!r} must be 'vehicle:scene:track[:weight]'")
    vehicle, scene, track = parts[:3]
    try:
        weight = float(parts[3]) if len(parts) == 4 else 1.0
    except ValueError:
        weight = float("nan")
    if not weight > 0 or not np.isfinite(weight):
        raise MetacalError(f"mixture component {entry!r}: the weight must be a positive number")
    if vehicle not in VEHICLES:
        raise MetacalError(f"mixture component {entry!r}: unknown vehicle {vehicle!r}; choose "
                           f"from {', '.join(VEHICLES)}")
    if scene not in MIX_SCENES:
        raise MetacalError(f"mixture component {entry!r}: unknown scene {scene!r}; choose "
                           f"from {', '.join(MIX_SCENES)}")
    if track not in TRACKS:
        raise MetacalError(f"mixture component {entry!r}: unknown track {track!r}; choose "
                           f"from {', '.join(TRACKS)}")
    return vehicle, scene, track, weight


def rollout_counts(weights: list[float], total: int) -> np.ndarray:
    """``total`` (>= len(weights)) rollouts by weight: one each, then the other
    ``total - len(weights)`` in proportion to ``weights`` (integer parts, the rest to the
    largest remainders, ties to the first)."""
    w = np.asarray(weights, dtype=float)
    share = (total - len(w)) * w / w.sum()
    counts = 1 + np.floor(share).astype(int)
    order = sorted(range(len(w)), key=lambda i: (-(share[i] - np.floor(share[i])), i))
    counts[order[:total - int(counts.sum())]] += 1
    return counts


def check_mix(cfg: DatagenConfig) -> None:
    """Validate a mixture's own fields (called by the config's validation)."""
    for entry in cfg.mix:
        parse_component(entry)
    if cfg.track != "mixed":
        raise MetacalError(f"preset {cfg.preset!r} sets the sensing track per component "
                           f"({', '.join(cfg.mix)}): --track does not apply")
    if cfg.plant != "casadi" or cfg.scene:
        raise MetacalError(f"preset {cfg.preset!r} sets the plant per component: --plant does "
                           "not apply")
    if int(cfg.rollouts) != cfg.rollouts or cfg.rollouts < len(cfg.mix):
        raise MetacalError(f"preset {cfg.preset!r} needs at least one rollout per component "
                           f"({len(cfg.mix)}), got {cfg.rollouts}")


def component_configs(cfg: DatagenConfig) -> list[DatagenConfig]:
    """The resolved single-distribution configs of a mixture (module docstring)."""
    parts = [parse_component(entry) for entry in cfg.mix]
    counts = rollout_counts([p[3] for p in parts], cfg.rollouts)
    out = []
    for i, (entry, (vehicle, scene, track, _)) in enumerate(zip(cfg.mix, parts)):
        scale = VEHICLES[vehicle].mass / REFERENCE_MASS
        seed = int(np.random.SeedSequence([cfg.seed, MIX_TAG, i]).generate_state(1)[0])
        values = dict(
            preset=f"{cfg.preset}/{entry}", mix=(), rollouts=int(counts[i]), seed=seed,
            vehicle=vehicle, track=track,
            fourier_bounds=tuple(scale * b for b in cfg.fourier_bounds),
            gust_std=tuple(scale * g for g in cfg.gust_std),
            payload_mass=tuple(scale * m for m in cfg.payload_mass))
        if scene != "batch":
            values.update(plant="mujoco", scene=scene, p_payload=0.0, p_gust=0.0)
        out.append(dataclasses.replace(cfg, **values))
    return out


def concat_rollouts(parts: list[dict]) -> dict:
    """The rollouts of ``parts`` (dataset dicts of one ``dt``) in order, per-sample arrays
    padded in time to the longest by repeating the last sample; scalars from ``parts[0]``."""
    T = max(p["t"].shape[0] for p in parts)
    T0 = parts[0]["t"].shape[0]
    out = dict(parts[0])
    for key, val in parts[0].items():
        if key == "t":
            out[key] = np.arange(T) * float(parts[0]["dt"])
        elif val.ndim >= 2 and val.shape[1] == T0:
            out[key] = np.concatenate([np.pad(p[key], [(0, 0), (0, T - p[key].shape[1])]
                                              + [(0, 0)] * (p[key].ndim - 2), mode="edge")
                                       for p in parts])
        elif val.ndim >= 1:
            out[key] = np.concatenate([p[key] for p in parts])
    return out


def generate_mix(cfg: DatagenConfig,
                 progress: Callable[[Iterable[int]], Iterable[int]] | None = None) -> dict:
    """Run every component of the mixture ``cfg`` and concatenate (module docstring)."""
    from metacal.sim.datagen import generate

    comps = component_configs(cfg)
    parts = []
    for i, c in enumerate(comps):
        d = generate(c, progress)
        B = d["length"].shape[0]
        d["mass"] = np.full(B, float(d["mass"]))
        d["component"] = np.full(B, i)
        parts.append(d)
    out = concat_rollouts(parts)
    out["track"], out["seed"] = np.array("mixed"), np.array(cfg.seed)
    out["config"] = np.array(json.dumps({**cfg.to_dict(),
                                         "components": [c.to_dict() for c in comps]}))
    return out
