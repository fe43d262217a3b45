"""Estimates scored against a reference, and method lists by name: what ``metacal tune`` and
``metacal evaluate --logs`` share with the distributed scoring of the benchmarks."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.api import logs as lg
from metacal.formats.flightlog import FlightLog, scoring_reference

if TYPE_CHECKING:
    from metacal.symbolic.gains import Gains
    from metacal.symbolic.params import QuadParams

UNTUNED = ("none", "vanilla-nn")
"""Methods ``all`` leaves out of a tuning run: nothing to tune, or a learned model's gains."""


def method_names(spec: str, table: Iterable[str]) -> list[str]:
    """``all`` (every method of ``table`` except :data:`UNTUNED`) or a comma-separated list
    of names of ``table``."""
    table = list(table)
    if spec == "all":
        return [m for m in table if m not in UNTUNED]
    from metacal.config import names_from_list

    return names_from_list(spec, table, "estimator")


def scored(d_hat: np.ndarray, ref: np.ndarray) -> float:
    """RMSE (m/s^2) of ``d_hat`` (T, 3) against ``ref`` over the rows where both are finite;
    inf when the estimate is non-finite where the reference is not."""
    ok = np.isfinite(ref).all(axis=1)
    e = d_hat[ok] - ref[ok]
    if not ok.any():
        raise MetacalError("no scored sample (the reference is nowhere finite)")
    if not np.all(np.isfinite(e)):
        return float("inf")
    return float(np.sqrt(np.mean(e ** 2)))


def scored_logs(paths: Sequence[lg.PathLike], vehicle_spec: lg.PathLike | None = None, *,
                track: str | None = None, reference: str = "auto",
                calibration: lg.PathLike | None = None, rate: float | None = None,
                check: bool = True
                ) -> tuple[list[FlightLog], QuadParams, str, str, list[np.ndarray]]:
    """Flight logs ready for scoring: (logs, their vehicle, track, reference name,
    [reference (T, 3)] per log); see :func:`metacal.api.logs.load_logs`,
    :func:`metacal.api.logs.log_vehicle` (``vehicle_spec``, else the logs' own) and
    :func:`metacal.formats.flightlog.scoring_reference`."""
    logs, params = lg.log_vehicle(lg.load_logs(paths, calibration, rate, check), vehicle_spec)
    track = lg.log_track(logs, track)
    refs = [scoring_reference(log, reference) for log in logs]
    names = {name for name, _ in refs}
    if len(names) > 1:
        raise MetacalError("some logs have d_true and some not: pass --reference d_ref")
    return logs, params, track, names.pop(), [r for _, r in refs]


def paired_ratio(r: np.ndarray, r_do: np.ndarray) -> dict:
    """Per-log ratios ``r / r_do`` with their 95 % interval on the log scale
    (:func:`metacal.api.intervals.ratio_interval`)."""
    from metacal.api.intervals import ratio_interval

    return ratio_interval(r, r_do)


def gains_file(gains_dir: lg.PathLike, method: str) -> Path:
    """The gains file of ``method`` in ``gains_dir``: the output directory of ``metacal
    tune`` (``DIR/gains/<method>.toml``) or its ``gains/`` folder (``DIR/<method>.toml``).
    None of them is an error naming the method and the directory (never a silent default)."""
    d = Path(gains_dir)
    if not d.is_dir():
        raise MetacalError(f"--gains-dir {d}: no such directory")
    for path in (d / "gains" / f"{method}.toml", d / f"{method}.toml"):
        if path.is_file():
            return path
    raise MetacalError(f"no gains file for {method} in {d} (looked for gains/{method}.toml "
                       f"and {method}.toml): tune it with `metacal tune --estimators {method}` "
                       "or leave it out (--estimators)")


def condition_of(path: lg.PathLike) -> str:
    """The flight condition of a log named ``CONDITION-N.npz`` (the name up to its last
    ``-``); the whole name without one."""
    return Path(path).stem.rsplit("-", 1)[0]


def per_condition(keys: Sequence[str], r: np.ndarray, r_do: np.ndarray) -> dict:
    """``{condition: ratio_interval}`` of the per-log ratios ``r / r_do`` grouped by
    :func:`condition_of` the log names ``keys``."""
    from metacal.api.intervals import ratio_interval

    groups: dict[str, list[int]] = {}
    for i, k in enumerate(keys):
        groups.setdefault(condition_of(k), []).append(i)
    return {c: ratio_interval(np.asarray(r)[idx], np.asarray(r_do)[idx])
            for c, idx in groups.items()}


def score_methods_on_logs(methods: Sequence[str], logs: Sequence[FlightLog], params: QuadParams,
                          track: str, refs: Sequence[np.ndarray],
                          gains_dir: lg.PathLike | None = None,
                          model: lg.PathLike | None = None,
                          drag_model: lg.PathLike | None = None) -> tuple[dict, dict, dict]:
    """Each method run over every log (all logs as one batch) with its gains file of
    ``gains_dir`` (:func:`gains_file`; methods without tunable gains need none), else the
    gains the model carries for the method and track
    (:func:`metacal.api.vehicles.estimator_gains`), else the defaults; re-derived at the logs'
    sample time (:func:`metacal.api.logs.gains_at_rate`).
    Returns (method -> per-log RMSE array, method -> the gains file used (or ``defaults``,
    ``none to tune``) and any re-derivation note, method -> [d_hat (T, 3) per log])."""
    from metacal.api.progress import progress
    from metacal.api.vehicles import basis_size, estimator_gains
    from metacal.api.vehicles import gains as load_gains
    from metacal.symbolic import registry
    from metacal.symbolic.estimators import build_estimator

    per, gains_used, estimates = {}, {}, {}
    tunable = {m: bool(registry.info(m).grid) for m in methods}
    def chosen(m: str) -> tuple[Gains | None, str]:
        if not tunable[m]:
            return None, "none to tune"
        if gains_dir is None:
            return estimator_gains(m, track, None, model)
        path = gains_file(gains_dir, m)
        return load_gains(path), str(path)

    given = {m: chosen(m) for m in methods}     # every file found before anything runs
    at_rate = {m: lg.gains_at_rate(g, logs[0].dt, m, basis_size(m, model),
                                   f"{source}: " if g is not None else "")
               for m, (g, source) in given.items()}   # and every certificate passed
    for i, m in enumerate(methods):
        progress(f"evaluate {m} ({i + 1}/{len(methods)}) on {len(logs)} log(s)")
        g, note = at_rate[m]
        gains_used[m] = given[m][1] + (f" ({note})" if note else "")
        est = build_estimator(m, params, track, g, model, drag_model)
        d_hat = lg.run_estimator_on_logs(est, logs, params, range(len(logs)), [g] * len(logs))
        estimates[m] = [d[:log.samples] for d, log in zip(d_hat, logs, strict=True)]
        per[m] = np.array([scored(d, ref) for d, ref in zip(estimates[m], refs, strict=True)])
    return per, gains_used, estimates
