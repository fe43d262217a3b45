"""The training dataset file (``.npz``): one module owns its keys, reader and writer.

Arrays are ``[rollout, time, ...]``: ``p, v, q, omega, accel, thrust, thrust_prev, x_true,
d_true, d_meas`` per sample, ``t (T,)``, ``length (B,)`` valid samples per rollout, scalars
``dt`` (s), ``mass`` (nominal, kg; one per rollout, ``(B,)``, in a mixture of vehicles),
``track``, and ``config`` (JSON of the generating config and seed). See ``docs/formats.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.io import read_npz, save_npz
from metacal.symbolic import dmeas

DATASET_FORMAT = "metacal-dataset"
DATASET_VERSION = 1


def save_dataset(path: str | Path, data: dict) -> None:
    """Atomic: an existing file at ``path`` is replaced only by a complete dataset."""
    save_npz(path, **data)


# key -> trailing shape (after B, T) of the per-sample arrays every dataset must have
_SAMPLE_KEYS = {"p": (3,), "v": (3,), "q": (4,), "omega": (3,), "accel": (3,), "thrust": (),
                "thrust_prev": (), "x_true": (13,), "d_true": (3,), "d_meas": (3,)}


@dataclass(frozen=True)
class Dataset:
    """A loaded, validated dataset: ``arrays`` under the keys of the module docstring,
    ``config`` the generating config (dict)."""

    arrays: dict
    config: dict
    path: str = ""

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    @property
    def rollouts(self) -> int:
        """Number of rollouts R (rows of the (R, T, ...) arrays)."""
        return int(self.arrays["length"].shape[0])

    @property
    def dt(self) -> float:
        """Sample time of every rollout, s."""
        return float(self.arrays["dt"])

    @property
    def mass(self) -> float:
        """Nominal vehicle mass, kg (a mixture of vehicles has none: a one-line error)."""
        if np.ndim(self.arrays["mass"]):
            raise MetacalError(f"{self.path}: a mixture of vehicles has one mass per rollout")
        return float(self.arrays["mass"])


def add_derived_signals(arrays: dict) -> dict:
    """Signals computed from stored arrays: ``thrust_acc`` = ``(T_{k-1}/m) R(q_k) e3``;
    ``d_meas_prev`` (B, T, 3) = ``d_meas_{k-1}`` of the same rollout (sample 0 repeats
    ``d_meas_0``: a rollout's first sample has no stored predecessor)."""
    mass = np.asarray(arrays["mass"], dtype=float)
    arrays["thrust_acc"] = dmeas.thrust_acceleration(arrays["q"], arrays["thrust_prev"],
                                                     mass[:, None] if mass.ndim else float(mass))
    d = np.asarray(arrays["d_meas"], dtype=float)
    arrays["d_meas_prev"] = np.concatenate([d[:, :1], d[:, :-1]], axis=1)
    return arrays


def load_dataset(path: str | Path) -> Dataset:
    """Load and validate a dataset; a one-line :class:`MetacalError` names what is wrong."""
    path = Path(path)
    arrays = read_npz(path, "dataset")
    if str(arrays.get("format", "")) != DATASET_FORMAT:
        raise MetacalError(f"{path}: not a metacal dataset (no format '{DATASET_FORMAT}')")
    if int(arrays.get("version", -1)) != DATASET_VERSION:
        raise MetacalError(f"{path}: dataset version {arrays.get('version')} unsupported "
                           f"(expected {DATASET_VERSION})")
    missing = [k for k in (*_SAMPLE_KEYS, "t", "length", "dt", "mass", "track", "config")
               if k not in arrays]
    if missing:
        raise MetacalError(f"{path}: dataset lacks {', '.join(missing)}")
    length = arrays["length"]
    B, T = length.shape[0], arrays["t"].shape[0]
    for key, tail in _SAMPLE_KEYS.items():
        if arrays[key].shape != (B, T) + tail:
            raise MetacalError(f"{path}: array {key} has shape {arrays[key].shape}, "
                               f"expected {(B, T) + tail}")
    if length.ndim != 1 or B < 1 or np.any(length < 1) or np.any(length > T):
        raise MetacalError(f"{path}: length must be (B,) with 1 <= length <= {T}")
    mass = arrays["mass"]
    if (mass.shape not in ((), (B,)) or mass.dtype.kind not in "fiu"
            or not np.all(np.isfinite(mass)) or np.any(mass <= 0)):
        raise MetacalError(f"{path}: mass must be a positive number or one per rollout ({B},)")
    valid = np.arange(T)[None] < length[:, None]
    for key in ("v", "q", "d_true", "d_meas", "x_true"):
        if not np.all(np.isfinite(arrays[key][valid])):
            raise MetacalError(f"{path}: array {key} has non-finite valid samples")
    try:
        config = json.loads(str(arrays["config"]))
    except json.JSONDecodeError:
        raise MetacalError(f"{path}: config is not valid JSON") from None
    return Dataset(add_derived_signals(arrays), config, str(path))
