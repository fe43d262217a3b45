"""Wind-tunnel flights: a multirotor holding a slow figure-eight in a tunnel's air stream.

The air acts on the vehicle through its *airspeed* ``v_a = v - w`` (``w`` the air velocity,
world) in two ways (:class:`AeroPlant`):

- *body drag*, quadratic in the body-frame airspeed: ``F_b = -1/2 rho CdA_i |v_a^b| v_a^b_i``
  per body axis ``i`` (``CdA`` m^2, ``rho = 1.2`` kg/m^3), rotated to the world frame;
- *rotor drag / H-force*, linear in the in-plane body airspeed and proportional to the
  collective thrust ``T``: ``F_r = -k_r T (I - b3 b3^T) v_a`` (``b3 = R e3``, ``k_r`` s/m).

The tunnel's air velocity is along world ``+x``: a mean speed (optionally with a sinusoidal
variation), ramped up over the first ``ramp`` seconds, plus turbulence (second-order
low-passed noise, :class:`~metacal.sim.disturbances.GustForce`, standard deviation
``intensity * speed + floor`` m/s per axis). The conditions (:data:`TUNNEL_CONDITIONS`) are
named by wind speed; an *extrapolation split* trains on the calmest and tests on the others.

Vehicles: the ``paper`` preset and :data:`TUNNEL_VEHICLE`, a 3.2 kg multirotor
(``vehicle="tunnel"``). Sensing: motion capture only (velocity track, no accelerometer);
the export (:func:`metacal.sim.logexport.export_log`) adds jitter, dropouts, mocap latency,
motor lag and the throttle map.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from metacal import MetacalError
from metacal.sim.disturbances import ForceSignal, GustForce, PlantMismatch
from metacal.sim.interfaces import Plant
from metacal.sim.trajectories import SinusoidTrajectory
from metacal.symbolic.params import QuadParams, preset
from metacal.symbolic.types import Seeds

RHO = 1.2  # kg/m^3

TUNNEL_VEHICLE = QuadParams(name="tunnel", mass=3.2, inertia=(0.05, 0.05, 0.09),
                            arm_length=0.35, yaw_coeff=0.02, thrust_min=0.0, thrust_max=16.0,
                            motor_tau=0.05)
"""A large multirotor (3.2 kg, thrust-to-weight 2)."""

# name -> (mean speed m/s, sinusoid amplitude m/s, sinusoid frequency Hz)
TUNNEL_CONDITIONS: dict[str, tuple[float, float, float]] = {
    "wind0": (0.0, 0.0, 0.0),
    "wind3p5": (3.5, 0.0, 0.0),
    "wind7": (7.0, 0.0, 0.0),
    "wind10": (10.0, 0.0, 0.0),
    "sine7": (7.0, 3.0, 0.2),
}
EXTRAPOLATION_SPLIT = (("wind0", "wind3p5"), ("wind7", "wind10", "sine7"))
"""(training conditions, held-out conditions): test winds stronger than any in training."""


def tunnel_vehicle(name: str) -> QuadParams:
    """``tunnel`` (:data:`TUNNEL_VEHICLE`) or a preset of :mod:`metacal.symbolic.params`."""
    return TUNNEL_VEHICLE if name == "tunnel" else preset(name)


def default_cda(params: QuadParams) -> tuple[float, float, float]:
    """Body drag areas ``CdA`` (x, y, z body) m^2, scaled with ``mass^(2/3)`` from
    0.02 m^2 (sideways) and 0.03 m^2 (vertical) at 0.83 kg."""
    s = (params.mass / 0.83) ** (2.0 / 3.0)
    return (0.02 * s, 0.02 * s, 0.03 * s)


def _rot(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (q[:, i] for i in range(4))
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def aero_force(x: np.ndarray, thrust: np.ndarray, wind: np.ndarray, cda: Sequence[float],
               k_rotor: float) -> np.ndarray:
    """The aerodynamic force (B, 3) N world (module docstring) at states x (B, 13)
    (``[p, v, q wxyz, omega]``), collective thrust (B,) N and air velocity wind (B, 3)."""
    R = _rot(x[:, 6:10] / np.linalg.norm(x[:, 6:10], axis=1, keepdims=True))
    va = x[:, 3:6] - wind
    va_b = np.einsum("bji,bj->bi", R, va)
    f_b = -0.5 * RHO * np.asarray(cda, dtype=float) * np.linalg.norm(va_b, axis=1,
                                                                      keepdims=True) * va_b
    b3 = R[:, :, 2]
    inplane = va - b3 * np.sum(b3 * va, axis=1, keepdims=True)
    return np.einsum("bij,bj->bi", R, f_b) - k_rotor * thrust[:, None] * inplane


class AeroPlant:
    """A stateless plant (:class:`~metacal.sim.interfaces.Plant`) whose ``f_ext`` argument is
    the *air velocity* (B, 3) m/s world: the force passed to the inner plant is
    :func:`aero_force` at the state and the rotors' collective thrust."""

    def __init__(self, inner: Plant, thrust_row: np.ndarray, cda: Sequence[float], k_rotor: float):
        self.inner, self.thrust_row = inner, np.asarray(thrust_row, dtype=float)
        self.cda, self.k_rotor = tuple(float(c) for c in cda), float(k_rotor)

    def _force(self, x: np.ndarray, u: np.ndarray, wind: np.ndarray) -> np.ndarray:
        return aero_force(x, np.sum(u * self.thrust_row, axis=-1), wind, self.cda, self.k_rotor)

    def __call__(self, x: np.ndarray, u: np.ndarray, f_ext: np.ndarray, mm: PlantMismatch
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One inner step (the aerodynamic force held over it)."""
        return self.inner(x, u, self._force(x, u, f_ext), mm)

    def outputs(self, x: np.ndarray, u: np.ndarray, f_ext: np.ndarray, mm: PlantMismatch
                ) -> tuple[np.ndarray, np.ndarray]:
        """``(d_true, accel_b)`` at the state, with the aerodynamic force."""
        return self.inner.outputs(x, u, self._force(x, u, f_ext), mm)


class TunnelWind(ForceSignal):
    """The tunnel's air velocity (B, 3) m/s world (module docstring); not a force."""

    def __init__(self, speed: float, amp: float, freq: float, turbulence: GustForce,
                 ramp: float = 3.0):
        self.speed, self.amp, self.freq, self.ramp = speed, amp, freq, ramp
        self.turbulence, self.batch = turbulence, turbulence.batch

    def __call__(self, t: float) -> np.ndarray:
        """Air velocity at ``t`` s: (B, 3) m/s world."""
        s = self.speed + self.amp * np.sin(2 * np.pi * self.freq * t)
        ramp = min(1.0, t / self.ramp) if self.ramp > 0 else 1.0
        return np.array([s * ramp, 0.0, 0.0])[None] + self.turbulence(t)


def figure_eight(batch: int = 1) -> SinusoidTrajectory:
    """A slow figure-eight for a tunnel's test section: ``[1.0 sin(2 pi t / 10),
    0.5 sin(2 pi t / 5), 1.2 - 0.2 cos(2 pi t / 5)]`` m."""
    w1, w2 = 2 * np.pi / 10.0, 2 * np.pi / 5.0
    return SinusoidTrajectory((0, 0, 1.2), (1.0, 0.5, 0.2), (w1, w2, w2), (0, 0, -np.pi / 2),
                              batch=batch, duration=10.0)


def simulate_tunnel(params: QuadParams, condition: str, seeds: Seeds, duration: float = 30.0,
                    k_rotor: float = 0.025, cda: Sequence[float] | None = None,
                    intensity: float = 0.08, floor: float = 0.1, cutoff: float = 1.0,
                    mass_ratio: float = 1.0, vel_noise: float | None = None) -> list[dict]:
    """Flights of one tunnel condition (:data:`TUNNEL_CONDITIONS`), one per seed: the
    figure-eight under DFBC without disturbance feed-forward, motion-capture sensing (velocity
    track), the aerodynamics of :class:`AeroPlant`, the true mass ``mass_ratio`` times the
    nominal, the rotors lagging by ``params.motor_tau``, the motion-capture velocity's white
    noise ``vel_noise`` m/s (default: :class:`~metacal.sim.sensors.SensorConfig`'s). Returns
    the rollouts' flight-log
    dicts (uniform, before :func:`~metacal.sim.logexport.export_log`)."""
    from metacal.mpc.dfbc import DFBC
    from metacal.sim.runner import PlantSim, RunConfig, run_closed_loop
    from metacal.sim.scenarios import initial_states
    from metacal.sim.sensors import SensorConfig, Sensors
    from metacal.symbolic import quadrotor as quad
    from metacal.symbolic.estimators import build_estimator

    if condition not in TUNNEL_CONDITIONS:
        raise MetacalError(f"unknown tunnel condition {condition!r}; choose from "
                           f"{', '.join(TUNNEL_CONDITIONS)}")
    speed, amp, freq = TUNNEL_CONDITIONS[condition]
    noise = {} if vel_noise is None else {"vel_noise": float(vel_noise)}
    seeds = [int(s) for s in seeds]
    B = len(seeds)
    rng = np.random.default_rng([17, list(TUNNEL_CONDITIONS).index(condition), *seeds])
    turb = GustForce.random(rng, B, duration + 1.0, intensity * speed + floor, cutoff)
    wind = TunnelWind(speed, amp, freq, turb)
    mm = PlantMismatch(np.full(B, params.mass * mass_ratio), np.tile(params.inertia, (B, 1)),
                       np.zeros((B, 3))).with_motors(params.motor_tau)
    cfg = RunConfig(duration=duration, feedforward=False)
    plant = AeroPlant(PlantSim(params, cfg.dt_inner), quad.mixer_matrix(params)[0],
                      default_cda(params) if cda is None else cda, k_rotor)
    traj = figure_eight(B)
    log = run_closed_loop(params, traj, DFBC(params, cfg.dt_inner),
                          build_estimator("none", params, "velocity"), x0=initial_states(traj),
                          config=cfg, mismatch=mm, force=wind, plant=plant,
                          sensors=Sensors(SensorConfig(track="velocity", **noise)),
                          seeds=np.array(seeds))
    return [log.flight_log(b) for b in range(B)]
