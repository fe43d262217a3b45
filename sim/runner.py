"""Closed-loop runner, vectorized over a batch of rollouts (a single run is a batch of one).

Timing, per control period ``dt`` (default 0.02 s, 50 Hz), at ``t_k = k dt``:

1. the true plant reports, at the true state ``x_k`` with the input applied just before
   ``t_k``, the true disturbance ``d_true_k`` and the true specific force;
2. the sensors turn these into the measurement ``y_k``
   (:class:`~metacal.symbolic.measurement.Measurement`);
3. the estimator gets ``y_k`` and the mean rotor thrusts applied over ``[t_{k-1}, t_k)``
   and returns ``d_hat_k`` (m/s^2, world);
4. the controller's outer loop runs on the *measured* state with the reference at ``t_k`` and
   ``d_hat_k`` (or zeros when ``feedforward`` is off);
5. ``inner_substeps`` times (``dt_inner = dt / inner_substeps``): the controller's inner loop
   (attitude and rate, on the true attitude and rate) gives rotor thrusts, held for one RK4 step
   of the true plant (:func:`metacal.symbolic.quadrotor.build_plant_step`) under the external force.

Motor dynamics (:class:`MotorLag`, when the mismatch has ``motor_tau > 0``): the rotors' thrusts
``T`` follow the commanded thrusts ``T_cmd`` through ``dT/dt = (T_cmd - T) / tau``, discretized
exactly per physics step with the command held: the plant step gets the exact mean thrust
over the step and the rotor state advances to ``T_cmd + (T - T_cmd) exp(-h / tau)``. The
estimator and the log see the *commanded* thrusts (what a flight controller knows); ``d_true``
stays in the nominal model's terms of the commanded thrust, so the lag is part of it.

The hand-offs are the protocols of :mod:`metacal.sim.interfaces` (shapes and units there).
Plant interface (:class:`~metacal.sim.interfaces.Plant`):
``plant(x, u, f_ext, mismatch) -> (x_next, d_true, accel_b)`` and
``plant.outputs(x, u, f_ext, mismatch) -> (d_true, accel_b)`` (:class:`PlantSim`, or the
MuJoCo plant), driven through :class:`PlantStepper` (which adds the motor lag); or a plant
with its own state (:class:`~metacal.sim.interfaces.StatefulPlant`: the MuJoCo scenes,
:class:`metacal.sim.mujoco_scene.ScenePlant`) whose
``start(x0, mismatch, seeds, n_inner)`` returns a stepper with the same ``x``,
``outputs(u_prev, f_ext)`` and ``step(u, f_ext, t)``.
Controller interface (:class:`~metacal.symbolic.types.Controller`): ``reset(batch)``,
``outer(t, x_meas (B,13), ref, d_hat (B,3)) -> command``,
``inner(x_true (B,13), command) -> (u (B,4) N, saturated (B,) bool)``.
Estimator interface (:class:`~metacal.sim.interfaces.DisturbanceEstimator`): ``reset(batch)``,
``step(meas, u_prev (B,4) N) -> d_hat (B,3)``.
Besides the flight-log arrays the log keeps ``thrust_acc`` (the representation signal
``(T_{k-1}/m) R(q_k) e3`` from the measured attitude, m/s^2 world) and, when the estimator's
state has a ``"theta"`` slice (the adaptive laws meta-adapt*, meta-ls-*), the adaptive
parameters after each control step in :attr:`RunLog.theta` (outside the flight-log arrays).

The result is a :class:`RunLog` of ``(B, T, ...)`` arrays; :meth:`RunLog.flight_log` gives one
rollout in the flight-log format of docs/formats.md.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.sim.disturbances import ForceSignal, PlantMismatch, ZeroForce
from metacal.sim.interfaces import (
    Controller,
    DisturbanceEstimator,
    PeriodChecked,
    Plant,
    RecordedState,
    ReferenceTrajectory,
    StatefulPlant,
)
from metacal.sim.sensors import Sensors
from metacal.symbolic import dmeas
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.batch import BatchCache
from metacal.symbolic.params import QuadParams
from metacal.symbolic.types import Seeds

if TYPE_CHECKING:
    from metacal.symbolic.measurement import Measurement

LOG_FLOATS_PER_SAMPLE = 64   # the (B, T) log arrays (~50 floats) + the sensors' sequences


def log_bytes(batch: int, n_steps: int, n_theta: int = 0) -> float:
    """Memory (bytes) :func:`run_closed_loop` allocates for ``batch`` rollouts of
    ``n_steps`` control steps (float64 log and sensor arrays), with ``n_theta`` recorded
    adaptive parameters per sample."""
    return 8.0 * (LOG_FLOATS_PER_SAMPLE + n_theta) * float(batch) * float(n_steps)


def theta_slice(estimator: object) -> slice | None:
    """The ``"theta"`` slice of ``estimator.state`` (columns of the (B, n_state) state) when
    the estimator has one (``spec.state_slices``), else None."""
    if not isinstance(estimator, RecordedState):
        return None
    sl = (estimator.spec.state_slices or {}).get("theta")
    return sl if isinstance(sl, slice) else None


@dataclass(frozen=True)
class RunConfig:
    """Timing of a closed-loop run (module docstring): control period ``dt`` s, inner-loop
    and plant steps per period, ``duration`` s, and whether ``d_hat`` is fed forward."""

    dt: float = 0.02              # control and estimator period, s
    inner_substeps: int = 4       # inner-loop and plant steps per control period
    duration: float = 7.5         # s
    feedforward: bool = True      # feed d_hat to the controller

    def __post_init__(self):
        if not (self.dt > 0 and self.duration > 0):
            raise MetacalError("dt and duration must be positive")
        if int(self.inner_substeps) != self.inner_substeps or self.inner_substeps < 1:
            raise MetacalError("inner_substeps must be a positive integer")

    @property
    def n_steps(self) -> int:
        """Control periods in the run, ``round(duration / dt)``."""
        return int(round(self.duration / self.dt))

    @property
    def dt_inner(self) -> float:
        """Inner-loop and plant step, ``dt / inner_substeps`` s."""
        return self.dt / self.inner_substeps


def collective(u: np.ndarray, thrust_row: np.ndarray) -> np.ndarray:
    """Collective thrust (B,) N of the rotor thrusts u (B, 4) N with the mixer's thrust row
    (4,): a row-wise sum, so each rollout's value does not depend on the batch it runs in
    (a (B, 4) @ (4,) product is computed differently for B = 1 and B > 1, which would break
    the bit-for-bit equality of sharded runs)."""
    return np.sum(np.asarray(u, dtype=float) * thrust_row, axis=-1)


class MotorLag:
    """First-order rotor lag, exact per step of ``h`` s with the command held; batched.

    tau (B,) s (0: no lag). State: the actual rotor thrusts (B, 4) N.
    """

    def __init__(self, tau: float | np.ndarray, h: float, u0: np.ndarray):
        tau = np.asarray(tau, dtype=float).reshape(-1, 1)
        self.active = bool(np.any(tau > 0))
        with np.errstate(divide="ignore"):
            self.decay = np.where(tau > 0, np.exp(-h / np.where(tau > 0, tau, 1.0)), 0.0)
            # mean of exp(-s / tau) over s in [0, h]
            self.mean = np.where(tau > 0, (1.0 - self.decay) * tau / h, 0.0)
        self.thrust = np.array(u0, dtype=float)

    def step(self, u_cmd: np.ndarray) -> np.ndarray:
        """Advance one step under the held command u_cmd (B,4) N; return the mean actual
        thrusts over the step (B,4) N (the exact input for a step with the thrust held)."""
        if not self.active:
            self.thrust = np.asarray(u_cmd, dtype=float)
            return self.thrust
        gap = self.thrust - u_cmd
        applied = u_cmd + gap * self.mean
        self.thrust = u_cmd + gap * self.decay
        return applied


class NoEstimator:
    """``d_hat = 0``."""

    name = "none"

    def reset(self, batch: int) -> None:
        """Start ``batch`` rollouts (nothing to reset)."""
        self.batch = batch

    def step(self, meas: Measurement, u_prev: np.ndarray) -> np.ndarray:
        """Zeros (B, 3) m/s^2."""
        return np.zeros((meas.batch, 3))


@dataclass
class RunLog:
    """Arrays with leading (B, T). Measured signals under their flight-log names; truth
    under ``x_true`` and ``d_true``."""

    t: np.ndarray                 # (T,)
    arrays: dict = field(default_factory=dict)
    mass: float = 0.0             # nominal mass, kg
    meta: dict = field(default_factory=dict)
    theta: np.ndarray | None = None
    """(B, T, 3k) the estimator's ``theta`` after step k (m/s^2; axis a in columns
    ``a k .. a k + k - 1``), None when the estimator has no ``theta`` state."""

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    @property
    def batch(self) -> int:
        """Number of rollouts B."""
        return self.arrays["p"].shape[0]

    def flight_log(self, b: int = 0) -> dict:
        """Rollout ``b`` as a flight-log dict (docs/formats.md)."""
        out = {"t": self.t, "mass": np.array(self.mass)}
        for key, arr in self.arrays.items():
            if arr is not None:
                out[key] = arr[b]
        return out


class PlantSim:
    """The true plant, batched (one compiled, mapped Function per batch size)."""

    def __init__(self, params: QuadParams, dt_inner: float):
        self.params = params
        self.step_fn = quad.build_plant_step(params, dt_inner)
        self._step = BatchCache(self.step_fn)
        self._outputs = BatchCache(quad.build_plant_output(params))

    def __call__(self, x: np.ndarray, u: np.ndarray, f_ext: np.ndarray, mm: PlantMismatch
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """-> x_next (B,13), d_true (B,3), accel_b (B,3) (see build_plant_step)."""
        return self._step(x, u, f_ext, mm.mass, mm.inertia, mm.drag)

    def outputs(self, x: np.ndarray, u: np.ndarray, f_ext: np.ndarray, mm: PlantMismatch
                ) -> tuple[np.ndarray, np.ndarray]:
        """-> d_true (B,3), accel_b (B,3) at the current state, without stepping."""
        return self._outputs(x, u, f_ext, mm.mass, mm.inertia, mm.drag)


class PlantStepper:
    """A stateless plant (``PlantSim`` or ``MujocoPlant``) with its state and motor lag."""

    def __init__(self, plant: Plant, params: QuadParams, x0: np.ndarray, mismatch: PlantMismatch,
                 dt_inner: float):
        self.plant, self.mismatch, self.x = plant, mismatch, x0
        self.motors = MotorLag(mismatch.tau, dt_inner,
                               np.tile(quad.hover_input(params), (x0.shape[0], 1)))
        self.mixer_T, self.mass = quad.mixer_matrix(params)[0], params.mass

    def outputs(self, u_prev: np.ndarray, f_ext: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """-> d_true (B,3) (in terms of the commanded thrust u_prev), accel_b (B,3)."""
        lag = self.motors
        d_true, acc_b = self.plant.outputs(self.x, lag.thrust if lag.active else u_prev,
                                           f_ext, self.mismatch)
        if lag.active:  # in terms of the commanded thrust (see module docstring)
            d_true = d_true + dmeas.thrust_acceleration(
                self.x[:, quad.STATE.q], collective(lag.thrust - u_prev, self.mixer_T), self.mass)
        return d_true, acc_b

    def step(self, u: np.ndarray, f_ext: np.ndarray, t: float) -> np.ndarray:
        """One inner step of the plant under the commanded thrusts u (B, 4) N (through the
        motor lag) and f_ext (B, 3) N; returns the new true states (B, 13)."""
        self.x, _, _ = self.plant(self.x, self.motors.step(u), f_ext, self.mismatch)
        return self.x


def run_closed_loop(params: QuadParams, trajectory: ReferenceTrajectory, controller: Controller,
                    estimator: DisturbanceEstimator | None = None, *,
                    x0: np.ndarray, config: RunConfig = RunConfig(),
                    mismatch: PlantMismatch | None = None, force: ForceSignal | None = None,
                    sensors: Sensors | None = None, seeds: Seeds | None = None,
                    plant: Plant | StatefulPlant | None = None,
                    progress: Callable[[Iterable[int]], Iterable[int]] | None = None) -> RunLog:
    """Run B rollouts (B = x0.shape[0]) in closed loop; see the module docstring.

    params: nominal vehicle (controller and estimator model); mismatch: true plant
    parameters per rollout (default nominal); force: external force signal (default zero);
    seeds (B,) per-rollout sensor-noise seeds (default 0..B-1); plant: the true plant
    (default :class:`PlantSim`, the CasADi model); progress: wraps the step range (e.g. a
    progress bar).
    """
    x = np.array(x0, dtype=float)
    if x.ndim == 1:
        x = x[None]
    B = x.shape[0]
    if x.shape[1] != quad.NX or not np.all(np.isfinite(x)):
        raise MetacalError(f"x0 must be finite with shape (B, {quad.NX})")
    estimator = estimator or NoEstimator()
    if isinstance(estimator, PeriodChecked):   # the loop period owns the sample time
        estimator.check_period(config.dt)
    mismatch = mismatch or PlantMismatch.nominal(params, B)
    force = force or ZeroForce(B)
    sensors = sensors or Sensors()
    seeds = np.arange(B) if seeds is None else np.asarray(seeds)
    if mismatch.batch != B or seeds.shape != (B,):
        raise MetacalError("mismatch and seeds must match the batch size")
    plant = plant or PlantSim(params, config.dt_inner)
    T, n_sub, dt_in = config.n_steps, config.inner_substeps, config.dt_inner
    from metacal.io import check_allocation

    th_sl = theta_slice(estimator)
    n_theta = 0 if th_sl is None else len(range(*th_sl.indices(len(estimator.spec.x0))))
    check_allocation(log_bytes(B, T, n_theta), f"the simulation log (B = {B}, T = {T})")
    sensors.reset(seeds, T, config.dt)
    controller.reset(B)
    estimator.reset(B)
    theta = None if th_sl is None else np.zeros((B, T, n_theta))

    log = {k: np.zeros((B, T) + s) for k, s in (
        ("p", (3,)), ("v", (3,)), ("q", (4,)), ("omega", (3,)), ("accel", (3,)),
        ("x_true", (quad.NX,)), ("d_true", (3,)), ("d_hat", (3,)), ("p_ref", (3,)),
        ("v_ref", (3,)), ("rotor_thrust", (4,)), ("thrust", ()), ("saturated", ()),
        ("thrust_acc", (3,)))}
    mixer_T = quad.mixer_matrix(params)[0]
    u_prev = np.tile(quad.hover_input(params), (B, 1))
    if isinstance(plant, StatefulPlant):
        stepper = plant.start(x, mismatch, seeds, T * n_sub)
    else:
        stepper = PlantStepper(plant, params, x, mismatch, dt_in)
    zeros = np.zeros((B, 3))
    steps = range(T) if progress is None else progress(range(T))
    for k in steps:
        t = k * config.dt
        d_true, acc_b = stepper.outputs(u_prev, force(t))
        meas = sensors.measure(t, x, acc_b)
        d_hat = np.asarray(estimator.step(meas, u_prev), dtype=float)
        if theta is not None:
            theta[:, k] = estimator.state[:, th_sl]
        u_prev_k = u_prev
        ref = trajectory.evaluate(t)
        cmd = controller.outer(t, meas.state(), ref, d_hat if config.feedforward else zeros)
        u_sum = np.zeros((B, 4))
        sat_any = np.zeros(B, dtype=bool)
        x_k = x
        for s in range(n_sub):
            u, sat = controller.inner(x, cmd)
            x = stepper.step(u, force(t + s * dt_in), t + s * dt_in)
            u_sum += u
            sat_any |= sat
        u_prev = u_sum / n_sub
        log["p"][:, k], log["v"][:, k] = meas.p, meas.v
        log["q"][:, k], log["omega"][:, k] = meas.q, meas.omega
        log["accel"][:, k] = meas.accel if meas.accel is not None else np.nan
        log["x_true"][:, k], log["d_true"][:, k], log["d_hat"][:, k] = x_k, d_true, d_hat
        log["p_ref"][:, k], log["v_ref"][:, k] = ref.p, ref.v
        log["rotor_thrust"][:, k] = u_prev
        log["thrust"][:, k] = collective(u_prev, mixer_T)
        log["saturated"][:, k] = sat_any
        log["thrust_acc"][:, k] = dmeas.thrust_acceleration(meas.q, collective(u_prev_k, mixer_T),
                                                            params.mass)
        if not np.all(np.isfinite(x)):
            raise MetacalError(f"simulation diverged at t = {t:.2f} s (non-finite state)")
    if sensors.config.track == "velocity":
        log["accel"] = None
    return RunLog(t=np.arange(T) * config.dt, arrays=log, mass=params.mass,
                  meta={"dt": config.dt, "inner_substeps": n_sub, "track": sensors.config.track},
                  theta=theta)
