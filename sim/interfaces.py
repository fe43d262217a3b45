"""The hand-offs of the closed-loop runner (:func:`metacal.sim.runner.run_closed_loop`) as
:class:`typing.Protocol` s: what the runner calls on a plant, a controller, an estimator and
a reference trajectory.

Batched: every array has a leading batch axis B (one row per rollout). State
``x = [p (3) m, v (3) m/s, q (4) wxyz body->world, omega (3) rad/s body]`` (13,), world ENU,
body FLU; rotor thrusts ``u`` (B, 4) N; external force ``f_ext`` (B, 3) N world at the centre
of mass; disturbance accelerations (B, 3) m/s^2 world; the accelerometer ``accel_b`` (B, 3)
m/s^2 body specific force.

- a *stateless* plant (:class:`Plant`: :class:`~metacal.sim.runner.PlantSim`,
  :class:`~metacal.sim.mujoco_plant.MujocoPlant`) is driven by the runner through
  :class:`~metacal.sim.runner.PlantStepper`; a plant with its own state
  (:class:`StatefulPlant`: :class:`~metacal.sim.mujoco_scene.ScenePlant`) returns its own
  :class:`PlantStepper` from ``start``;
- :class:`~metacal.symbolic.types.Controller` (DFBC, BatchMPC) and
  :class:`~metacal.symbolic.types.ReferenceTrajectory` are declared with the symbolic layer
  (the controllers live in :mod:`metacal.mpc`, which does not import :mod:`metacal.sim`) and
  re-exported here;
- :class:`DisturbanceEstimator` (:class:`~metacal.symbolic.estimators.Estimator`,
  :class:`~metacal.sim.runner.NoEstimator`).

The protocols are ``runtime_checkable``: ``isinstance(obj, Plant)`` checks the methods exist.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from metacal.symbolic.types import Controller, FlatReference, ReferenceTrajectory, Seeds

if TYPE_CHECKING:
    from metacal.sim.disturbances import PlantMismatch
    from metacal.symbolic.builder import EstimatorSpec
    from metacal.symbolic.measurement import Measurement

__all__ = ["Controller", "DisturbanceEstimator", "FlatReference", "PeriodChecked", "Plant",
           "PlantStepper", "RecordedState", "ReferenceTrajectory", "StatefulPlant"]


@runtime_checkable
class Plant(Protocol):
    """A stateless true plant: one step of ``dt_inner`` s with the inputs held."""

    def __call__(self, x: np.ndarray, u: np.ndarray, f_ext: np.ndarray, mm: PlantMismatch
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step the states x (B, 13) under the rotor thrusts u (B, 4) N and the external force
        f_ext (B, 3) N with the true parameters ``mm``: ``(x_next (B, 13), d_true (B, 3)
        m/s^2 world, accel_b (B, 3) m/s^2 body)``."""
        ...

    def outputs(self, x: np.ndarray, u: np.ndarray, f_ext: np.ndarray, mm: PlantMismatch
                ) -> tuple[np.ndarray, np.ndarray]:
        """``(d_true (B, 3) m/s^2 world, accel_b (B, 3) m/s^2 body)`` at x (B, 13) with the
        inputs u (B, 4) N and f_ext (B, 3) N, without stepping."""
        ...


@runtime_checkable
class PlantStepper(Protocol):
    """A plant with its state (and rotor lag) for one batch of rollouts."""

    x: np.ndarray
    """The true states (B, 13)."""

    def outputs(self, u_prev: np.ndarray, f_ext: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(d_true (B, 3) m/s^2 world, accel_b (B, 3) m/s^2 body)`` at the current state with
        the commanded thrusts u_prev (B, 4) N applied before it and f_ext (B, 3) N; ``d_true``
        in terms of the commanded thrusts."""
        ...

    def step(self, u: np.ndarray, f_ext: np.ndarray, t: float) -> np.ndarray:
        """Advance one inner period from time ``t`` s under the commanded thrusts u (B, 4) N
        and f_ext (B, 3) N; returns the new true states (B, 13)."""
        ...


@runtime_checkable
class StatefulPlant(Protocol):
    """A plant that keeps its own simulation state (e.g. a MuJoCo scene)."""

    def start(self, x0: np.ndarray, mismatch: PlantMismatch, seeds: Seeds, n_inner: int
              ) -> PlantStepper:
        """Start B rollouts at x0 (B, 13) with the true parameters ``mismatch`` and per-rollout
        ``seeds`` (B,), for ``n_inner`` inner steps; returns their stepper."""
        ...


@runtime_checkable
class DisturbanceEstimator(Protocol):
    """A batched disturbance estimator as the runner drives it, once per control period."""

    def reset(self, batch: int) -> None:
        """Start ``batch`` rollouts from the initial estimate ``d_hat = 0``."""
        ...

    def step(self, meas: Measurement, u_prev: np.ndarray) -> np.ndarray:
        """One sample: the measurement ``meas`` (B rows) and the mean rotor thrusts u_prev
        (B, 4) N applied over the last period; returns ``d_hat`` (B, 3) m/s^2 world."""
        ...


@runtime_checkable
class PeriodChecked(Protocol):
    """An estimator built for one sample time (:class:`~metacal.symbolic.estimators.Estimator`):
    the runner hands it the loop period before the first step."""

    def check_period(self, period: float) -> None:
        """Raise :class:`~metacal.MetacalError` unless ``period`` (s) is the built sample
        time."""
        ...


@runtime_checkable
class RecordedState(Protocol):
    """An estimator whose batched state the runner records
    (:class:`~metacal.symbolic.estimators.Estimator`): ``state`` (B, n_state) with the
    blocks named by ``spec.state_slices``."""

    state: np.ndarray
    spec: EstimatorSpec
