"""The small Python API re-exported by :mod:`metacal` (``metacal.vehicle``, ...).

Conventions (``docs/conventions.md``): world frame ENU (z up), body frame FLU, quaternions
``[w, x, y, z]`` body->world, SI units. The disturbance ``d`` (m/s^2, world) is the
translational acceleration the nominal model ``v_dot = g + (T/m) R e3 + a_drag + d`` misses.

>>> import metacal
>>> quad = metacal.vehicle("paper")
>>> est = metacal.estimator("do", quad)
>>> est.step([0, 0, 1], [0, 0, 0], [1, 0, 0, 0], [0, 0, 0], accel=[0, 0, 9.81],
...          thrust=quad.mass * 9.81).shape
(3,)
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.sim.runner import RunLog
from metacal.symbolic.estimators import Estimator, build_estimator
from metacal.symbolic.gains import Gains
from metacal.symbolic.measurement import Measurement
from metacal.symbolic.params import PRESETS, QuadParams, preset

if TYPE_CHECKING:
    from metacal.mpc.dfbc import DFBC
    from metacal.mpc.mpc import BatchMPC
    from metacal.sim.runner import RunConfig
    from metacal.sim.scenarios import Scenario

__all__ = ["ESTIMATORS", "SampleEstimator", "estimator", "simulate", "vehicle"]

ArrayLike = Sequence[float] | np.ndarray


def _estimator_names() -> tuple[str, ...]:
    from metacal.symbolic.observers import ESTIMATOR_NAMES

    return tuple(ESTIMATOR_NAMES)


ESTIMATORS: tuple[str, ...] = _estimator_names()
"""The estimator names :func:`estimator` and :func:`simulate` accept."""


def vehicle(spec: str | Path | QuadParams = "paper") -> QuadParams:
    """A vehicle: a preset name (``"paper"``, ``"crazyflie"``) or a vehicle TOML file (see
    ``docs/formats.md``). Mass in kg, inertia kg m^2 (body FLU), thrust limits N per rotor."""
    if isinstance(spec, QuadParams):
        return spec
    if str(spec) in PRESETS:
        return preset(str(spec))
    path = Path(spec)
    if path.suffix != ".toml":
        raise MetacalError(f"vehicle must be a preset ({', '.join(PRESETS)}) or a .toml file, "
                           f"got {str(spec)!r}")
    return QuadParams.load_toml(path)


_vehicle = vehicle   # for the functions below, whose ``vehicle`` argument shadows it


def _gains(gains: Gains | str | Path | None) -> Gains | None:
    if gains is None or isinstance(gains, Gains):
        return gains
    return Gains.load_toml(gains)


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
              sensing: str = "imu", gains: Gains | str | Path | None = None,
              model_dir: str | Path | None = None) -> SampleEstimator:
    """A :class:`SampleEstimator` by name (:data:`ESTIMATORS`) for ``vehicle`` (preset, TOML
    file or :class:`QuadParams`). ``sensing``: ``"imu"`` (IMU specific force) or
    ``"velocity"`` (differentiated velocity); ``gains``: :class:`Gains` or a gains TOML file
    (default: the built-in gains); ``model_dir``: a trained representation (default: the
    shipped model, for the ``meta-*`` estimators)."""
    params = _vehicle(vehicle)
    est = build_estimator(name, params, sensing, _gains(gains),
                          None if model_dir is None else Path(model_dir))
    return SampleEstimator(est)


def simulate(scenario: str = "lemniscate", estimator: str = "none", *,
             vehicle: str | Path | QuadParams = "paper", mismatch: str = "paper",
             sensing: str = "imu", controller: str = "dfbc", feedforward: bool = False,
             seed: int = 0, duration: float | None = None,
             gains: Gains | str | Path | None = None,
             model_dir: str | Path | None = None) -> RunLog:
    """One closed-loop flight of a named scenario (``hover``, ``circle``, ``lemniscate``)
    with the CasADi plant, as ``metacal simulate`` runs it.

    The true plant differs from ``vehicle`` by ``mismatch`` (``"paper"`` or ``"none"``);
    ``controller`` is ``"dfbc"`` or ``"mpc"``; ``feedforward`` feeds ``d_hat`` to it.
    Returns the :class:`~metacal.sim.runner.RunLog` of the one rollout: arrays (1, T, ...)
    under flight-log names (``p``, ``v``, ``q``, ``omega``, ``accel``, ``d_hat``, ``d_true``,
    ``p_ref``, ...), times ``log.t`` (T,) s.
    """
    from metacal.sim import scenarios
    from metacal.sim.runner import RunConfig, run_closed_loop
    from metacal.sim.sensors import SensorConfig, Sensors

    params = _vehicle(vehicle)
    sc = scenarios.build_scenario(scenario, params, mismatch)
    cfg = RunConfig(duration=duration or sc.duration, feedforward=feedforward)
    est = build_estimator(estimator, params, sensing, _gains(gains),
                          None if model_dir is None else Path(model_dir))
    return run_closed_loop(params, sc.trajectory, _controller(controller, params, cfg, sc),
                           est, x0=sc.x0, config=cfg, mismatch=sc.mismatch, force=sc.force,
                           sensors=Sensors(SensorConfig(track=sensing)),
                           seeds=np.array([seed]))


def _controller(name: str, params: QuadParams, cfg: RunConfig, sc: Scenario
                ) -> DFBC | BatchMPC:
    from metacal.mpc.dfbc import DFBC

    if name == "dfbc":
        return DFBC(params, cfg.dt_inner)
    if name == "mpc":
        from metacal.mpc.mpc import BatchMPC

        return BatchMPC(params, trajectory=sc.trajectory, fallback=DFBC(params, cfg.dt_inner))
    raise MetacalError(f"unknown controller {name!r}; choose from dfbc, mpc")
