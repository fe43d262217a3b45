"""Realistic flight logs from simulated flights (``metacal simulate --export-log FILE``).

A simulated rollout (:meth:`metacal.sim.runner.RunLog.flight_log`, uniform, perfect time
stamps, thrust in newtons) is turned into a flight log in the schema of
:mod:`metacal.formats.flightlog` with the defects real logs have (:class:`LogDefects`):

- *time jitter*: sample ``k`` is taken at ``t_k + e_k``, ``e_k`` uniform in
  ``[-jitter, jitter]`` s, and stamped with that time (non-uniform ``t``); the signals are
  re-evaluated at it (linear / SLERP / zero-order hold, the reader's methods);
- *dropouts*: runs of 1..``dropout_max`` samples are missing from the file (real gaps),
  a run starting at each sample with probability ``dropout_rate``;
- *motion-capture latency*: ``p, v, q`` are the values ``mocap_latency`` s earlier (the
  IMU's ``omega`` and ``accel`` have none);
- *motor lag*: the logged command leads the applied thrust by a first-order lag of time
  constant ``motor_tau`` s (the command that a lag would turn into the thrust the plant got);
- *throttle instead of thrust*: the command is stored as a normalized ``throttle`` through a
  quadratic map ``T = c1 u + c2 u^2`` with ``T(hover_throttle) = m g`` (nominal mass) and
  ``T(1) = 4 thrust_max``; ``thrust`` and ``rotor_thrust`` are dropped. The map is returned
  so tests can compare a calibration with it.

``d_true`` and ``p_ref`` are kept (a simulation knows them); the nominal vehicle is embedded.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.formats import flightlog as fl
from metacal.formats.thrustmap import ThrustMap
from metacal.symbolic.params import GRAVITY, QuadParams
from metacal.symbolic.types import Seeds


@dataclass(frozen=True)
class LogDefects:
    """Defects of an exported log (module docstring); zeros/False give a clean log."""

    jitter: float = 0.002            # s
    dropout_rate: float = 0.005      # per sample
    dropout_max: int = 8             # samples
    mocap_latency: float = 0.02      # s
    motor_tau: float = 0.03          # s
    throttle: bool = True
    hover_throttle: float = 0.45

    def __post_init__(self):
        if not (0 <= self.jitter and 0 <= self.dropout_rate < 1 and self.dropout_max >= 1
                and 0 <= self.mocap_latency < 1 and 0 <= self.motor_tau < 1
                and 0 < self.hover_throttle < 1):
            raise MetacalError("log defects: need jitter, latency, motor_tau >= 0, "
                               "dropout_rate in [0, 1), dropout_max >= 1, 0 < hover_throttle < 1")


CLEAN = LogDefects(0.0, 0.0, 1, 0.0, 0.0, False)


def export_thrust_map(params: QuadParams, defects: LogDefects) -> ThrustMap:
    """The quadratic map of the module docstring (nominal mass, ``4 thrust_max`` at u = 1)."""
    u_h, mg, t_max = defects.hover_throttle, params.mass * GRAVITY, 4 * params.thrust_max
    c2 = (mg - t_max * u_h) / (u_h * u_h - u_h)
    c1 = t_max - c2
    return ThrustMap("quadratic", u_h, params.mass, (c1, c2), 0.0, defects.motor_tau)


def _throttle_of(tm: ThrustMap, thrust: np.ndarray) -> np.ndarray:
    c1, c2 = tm.coefficients
    T = np.clip(thrust, 0.0, c1 + c2)
    if abs(c2) < 1e-12:
        return T / c1
    return np.clip((-c1 + np.sqrt(np.maximum(c1 * c1 + 4 * c2 * T, 0.0))) / (2 * c2), 0.0, 1.0)


def export_log(sim_log: dict, params: QuadParams, defects: LogDefects = LogDefects(),
               seed: int = 0, source: str = "simulate") -> tuple[dict, ThrustMap | None]:
    """Flight-log arrays with ``defects`` from a simulated rollout ``sim_log`` (keys of
    :meth:`RunLog.flight_log`: uniform ``t``, ``p, v, q, omega, [accel], thrust,
    rotor_thrust, d_true, p_ref, mass``). Returns (arrays for
    :func:`~metacal.formats.flightlog.save_flight_log`, the thrust map of the throttle or
    None)."""
    rng = np.random.default_rng(seed)
    t = np.asarray(sim_log["t"], dtype=float)
    dt = float(np.mean(np.diff(t)))
    if defects.jitter >= dt / 2:
        raise MetacalError(f"jitter {defects.jitter} s must be below half the step {dt} s")
    thrust = np.asarray(sim_log["thrust"], dtype=float)
    if defects.motor_tau > 0:
        a = 1 - np.exp(-dt / defects.motor_tau)
        cmd = thrust.copy()
        cmd[:-1] = thrust[:-1] + (thrust[1:] - thrust[:-1]) / a
        thrust = cmd
    ts = t + rng.uniform(-defects.jitter, defects.jitter, t.shape)
    ts[0], ts[-1] = t[0], t[-1]
    out = {"t": ts}
    mocap = ("p", "v", "q")
    for key in ("p", "v", "q", "omega", "accel", "d_true", "p_ref"):
        if key not in sim_log or sim_log[key] is None:
            continue
        x = np.asarray(sim_log[key], dtype=float)
        tq = ts - defects.mocap_latency if key in mocap else ts
        tq = np.clip(tq, t[0], t[-1])
        out[key], _ = fl.resample(t, x, tq, fl.method_of(key), max_gap=np.inf)
    out["thrust"], _ = fl.resample(t, thrust, ts, "hold", max_gap=np.inf)
    tm = None
    if defects.throttle:
        tm = export_thrust_map(params, defects)
        out["throttle"] = _throttle_of(tm, out.pop("thrust"))
    keep = np.ones(t.shape[0], dtype=bool)
    k = 1
    while k < t.shape[0] - 1:
        if rng.random() < defects.dropout_rate:
            n = int(rng.integers(1, defects.dropout_max + 1))
            keep[k:min(k + n, t.shape[0] - 1)] = False
            k += n + 1
        else:
            k += 1
    out = {key: val[keep] for key, val in out.items()}
    out["mass"] = np.array(float(np.ravel(sim_log["mass"])[0]))
    out["vehicle"] = params.to_dict()
    out["source"] = source
    return out, tm


def save_exported_log(path: str | Path, sim_log: dict, params: QuadParams,
                      defects: LogDefects = LogDefects(), seed: int = 0,
                      source: str = "simulate") -> ThrustMap | None:
    """:func:`export_log` written to ``path`` (atomic); returns the thrust map used."""
    arrays, tm = export_log(sim_log, params, defects, seed, source)
    fl.save_flight_log(path, arrays)
    return tm


# name -> (wind speed m/s, gust std m/s^2, gust cutoff Hz)
WIND_CONDITIONS: dict[str, tuple[float, float, float]] = {
    "calm": (0.0, 0.05, 0.5),
    "breeze": (2.0, 0.15, 0.5),
    "wind": (4.0, 0.3, 1.0),
    "gusty": (3.0, 0.6, 2.0),
}


def simulate_condition(params: QuadParams, condition: str, seeds: Seeds, duration: float = 20.0,
                       track: str = "velocity", drag: Sequence[float] = (0.4, 0.4, 0.15),
                       mass_ratio: float = 1.1) -> list[dict]:
    """Simulated flights of one wind condition (:data:`WIND_CONDITIONS`), one per seed:
    the lemniscate under DFBC without disturbance feed-forward, the true plant with body drag
    ``drag`` (1/s) and mass ``mass_ratio`` times the nominal, a steady wind (a drag force
    ``m D v_w`` from a direction drawn per seed) and gusts (second-order low-passed noise,
    :class:`~metacal.sim.disturbances.GustForce`). Returns the rollouts' flight-log dicts
    (uniform, before :func:`export_log`)."""
    from metacal.mpc.dfbc import DFBC
    from metacal.sim import trajectories as tr
    from metacal.sim.disturbances import ConstantForce, GustForce, PlantMismatch, SumForce
    from metacal.sim.runner import RunConfig, run_closed_loop
    from metacal.sim.scenarios import initial_states
    from metacal.sim.sensors import SensorConfig, Sensors
    from metacal.symbolic.estimators import build_estimator

    if condition not in WIND_CONDITIONS:
        raise MetacalError(f"unknown condition {condition!r}; choose from "
                           f"{', '.join(WIND_CONDITIONS)}")
    speed, gust_std, cutoff = WIND_CONDITIONS[condition]
    seeds = [int(s) for s in seeds]
    B = len(seeds)
    rng = np.random.default_rng([list(WIND_CONDITIONS).index(condition), *seeds])
    m_true = params.mass * mass_ratio
    ang = rng.uniform(0, 2 * np.pi, B)
    wind = speed * np.stack([np.cos(ang), np.sin(ang), np.zeros(B)], axis=1)
    D = np.asarray(drag, dtype=float)
    force = SumForce(ConstantForce(m_true * D * wind, B),
                     GustForce.random(rng, B, duration + 1.0, gust_std * m_true, cutoff))
    mm = PlantMismatch(np.full(B, m_true), np.tile(params.inertia, (B, 1)), np.tile(D, (B, 1)))
    traj = tr.lemniscate(B)
    cfg = RunConfig(duration=duration, feedforward=False)
    log = run_closed_loop(params, traj, DFBC(params, cfg.dt_inner),
                          build_estimator("none", params, track), x0=initial_states(traj),
                          config=cfg, mismatch=mm, force=force,
                          sensors=Sensors(SensorConfig(track=track)), seeds=np.array(seeds))
    return [log.flight_log(b) for b in range(B)]
