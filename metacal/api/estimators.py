"""Disturbance estimators stepped one sample at a time with plain arrays."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.api import vehicles
from metacal.symbolic.estimators import Estimator, build_estimator
from metacal.symbolic.gains import Gains
from metacal.symbolic.measurement import Measurement
from metacal.symbolic.params import QuadParams
from metacal.symbolic.registry import NAMES

__all__ = ["ESTIMATORS", "SampleEstimator", "estimator"]

ArrayLike = Sequence[float] | np.ndarray

ESTIMATORS: tuple[str, ...] = NAMES
"""The estimator names :func:`estimator` and :func:`metacal.simulate` accept."""


class SampleEstimator:
    """A disturbance estimator for one vehicle, stepped one sample at a time with plain
    arrays (a thin layer over the batched :class:`metacal.symbolic.estimators.Estimator`).

    Call :meth:`step` once every ``dt`` seconds (the period the gains were made for), in
    time order; :meth:`reset` starts a new flight (``d_hat = 0``).
    """

    def __init__(self, batched: Estimator):
        self.batched = batched
        self.reset()

    @property
    def name(self) -> str:
        """The estimator's name (one of :data:`ESTIMATORS`)."""
        return self.batched.name

    @property
    def dt(self) -> float:
        """Sample period, s."""
        return float(self.batched.gains.dt)

    @property
    def missing(self) -> int:
        """How many samples since :meth:`reset` had missing (NaN) entries."""
        return int(self.batched.missing[0])

    def reset(self) -> None:
        """Forget the past: the next :meth:`step` starts from ``d_hat = 0``."""
        self.batched.reset(1)
        self._k = 0

    def step(self, p: ArrayLike, v: ArrayLike, q: ArrayLike, omega: ArrayLike,
             accel: ArrayLike | None = None, *, thrust: float | ArrayLike) -> np.ndarray:
        """Feed one sample; returns the disturbance estimate ``d_hat`` (3,), m/s^2, world.

        p (3,) m and v (3,) m/s world; q (4,) wxyz body->world; omega (3,) rad/s body;
        accel (3,) m/s^2 body specific force from the IMU (needed on the ``imu`` track, None
        on the ``velocity`` track); thrust: the thrust applied over the last sample interval,
        either the collective thrust (N, scalar) or the four rotor thrusts (4,) N. A NaN
        entry marks the sample missing: the state is held and the last estimate repeated.
        """
        row = {}
        for key, val, n in (("p", p, 3), ("v", v, 3), ("q", q, 4), ("omega", omega, 3)):
            row[key] = _vector(key, val, n)
        acc = None if accel is None else _vector("accel", accel, 3)
        if acc is None and self.batched.track in ("imu", "ideal"):
            raise MetacalError(f"the {self.batched.track} track needs accel (3,) m/s^2")
        u = np.asarray(thrust, dtype=float).reshape(-1)
        if u.size == 1:
            u = np.full(4, u[0] / 4.0)   # only the collective thrust enters the translational model
        if u.shape != (4,):
            raise MetacalError(f"thrust must be a scalar (N) or 4 rotor thrusts, got {u.shape}")
        meas = Measurement(t=self._k * self.dt, accel=None if acc is None else acc[None],
                           **{k: x[None] for k, x in row.items()})
        self._k += 1
        return np.asarray(self.batched.step(meas, u[None]), dtype=float)[0]


def _vector(name: str, value: object, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise MetacalError(f"{name} must have {n} entries, got {arr.size}")
    return arr


def estimator(name: str = "meta-adapt-fc", vehicle: str | Path | QuadParams = "paper", *,
              track: str = "imu", gains: Gains | str | Path | None = None,
              model_dir: str | Path | None = None) -> SampleEstimator:
    """A :class:`SampleEstimator` by name (:data:`ESTIMATORS`) for ``vehicle`` (preset, TOML
    file or :class:`QuadParams`). ``track``: ``"imu"`` (IMU specific force) or
    ``"velocity"`` (differentiated velocity); ``gains``: :class:`Gains` or a gains TOML file
    (default: the gains the model carries for ``name`` and ``track``, else the built-in
    gains; :func:`metacal.api.vehicles.estimator_gains`); ``model_dir``: a trained
    representation (default: the shipped model, for the ``meta-*`` estimators). Gains that
    fail the estimator's sample-time certificate for the model are a one-line error."""
    params = vehicles.vehicle(vehicle)
    g, _ = vehicles.certified_gains(name, track, gains, model_dir)
    est = build_estimator(name, params, track, g, None if model_dir is None else Path(model_dir))
    return SampleEstimator(est)
