"""``metacal bench mpc [--out DIR]``: speed and tracking of the RTI-NMPC against ipopt.

Closed loop on the paper's lemniscate (REFERENCE.md section 3) with the nominal plant (no
mismatch, no external force, ideal sensing, 50 Hz control, runner of :mod:`metacal.sim.runner`),
once with the real-time-iteration MPC (one OSQP-solved QP per control step) and once with the
same optimal-control problem solved to convergence by ipopt at every step (warm-started from
its shifted previous solution). Reports per-step solve times (median, p90, max over all steps
but the first, which includes the solver setup and is reported as ``first_step_ms``), QP
iterations, the ratio ipopt/RTI of the median times, and the per-axis position RMSE
``sqrt(mean over axes and time of e^2)`` in m of each. Timing figures depend on the machine.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import numpy as np

from metacal.io import save_json
from metacal.mpc.batch import BatchMPC, MPCCommand
from metacal.mpc.settings import STATUS_OK, MPCSettings
from metacal.sim import scenarios
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic.params import preset


def add_arguments(p) -> None:
    p.add_argument("--out", type=Path, default=Path("results/bench/mpc"))
    p.add_argument("--no-ipopt", action="store_true", help="skip the ipopt closed loop")


class _RecordingMPC(BatchMPC):
    """BatchMPC that records the per-step figures of rollout 0."""

    def reset(self, batch):
        super().reset(batch)
        self.times, self.iters, self.statuses = [], [], []

    def outer(self, t, x, ref, d_hat):
        cmd = super().outer(t, x, ref, d_hat)
        self.times.append(self.solve_time[0])
        self.iters.append(self.qp_iter[0])
        self.statuses.append(self.status[0])
        return cmd


class _IpoptMPC(_RecordingMPC):
    """The same problem solved to convergence by ipopt at every control step."""

    def outer(self, t, x, ref, d_hat):
        traj = self.trajectory
        m = self._instances[0]
        r = self.horizon_reference(t, traj)[0]
        t_scalar = float(np.max(t))
        if m.X is None:
            m.cold_start(x[0], r, d_hat[0])
        else:
            m.shift(t_scalar - self._t_last)
        self._t_last = t_scalar
        U, X, st = m.solve_ipopt(x[0], r, d_hat[0], X0=m.X, U0=m.U)
        m.X, m.U = X, U
        self.times.append(st["time"])
        self.iters.append(st["iter"])
        self.statuses.append(STATUS_OK if st["success"] else 2)
        return MPCCommand(U[:1].copy(), np.zeros(1, dtype=bool), None)


def _stats(times) -> dict:
    ms = np.asarray(times[1:]) * 1e3
    return {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
            "max_ms": float(np.max(ms)), "first_step_ms": float(times[0] * 1e3)}


def _rmse(log) -> tuple[float, list]:
    e = log["x_true"][0, :, 0:3] - log["p_ref"][0]
    return float(np.sqrt(np.mean(e**2))), [float(v) for v in np.sqrt(np.mean(e**2, axis=0))]


def run(args) -> int:
    params = preset("paper")
    settings = MPCSettings()
    sc = scenarios.build_scenario("lemniscate", params, "none")
    cfg = RunConfig(duration=sc.duration)
    sensors = Sensors(SensorConfig(track="ideal"))

    t0 = time.perf_counter()
    rti = _RecordingMPC(params, settings, trajectory=sc.trajectory)
    build_s = time.perf_counter() - t0
    log = run_closed_loop(params, sc.trajectory, rti, x0=sc.x0, config=cfg, mismatch=sc.mismatch,
                          force=sc.force, sensors=sensors)
    s = _stats(rti.times)
    rmse, rmse_axes = _rmse(log)
    result = {
        "rti_median_ms": s["median_ms"], "rti_p90_ms": s["p90_ms"], "rti_max_ms": s["max_ms"],
        "rti_first_step_ms": s["first_step_ms"],
        "qp_iterations": float(np.median(rti.iters)), "qp_iterations_max": int(np.max(rti.iters)),
        "rti_failed_steps": int(np.sum(np.asarray(rti.statuses) != STATUS_OK)),
        "tracking_rmse": rmse, "tracking_rmse_axes": rmse_axes,
        "qp_data_compiled": bool(rti._instances[0].problem.qp_data_compiled),
        "build_s": build_s,
    }
    if not args.no_ipopt:
        ip = _IpoptMPC(params, settings, trajectory=sc.trajectory)
        log_ip = run_closed_loop(params, sc.trajectory, ip, x0=sc.x0, config=cfg,
                                 mismatch=sc.mismatch, force=sc.force, sensors=sensors)
        si = _stats(ip.times)
        ip_rmse, ip_axes = _rmse(log_ip)
        result.update({
            "ipopt_median_ms": si["median_ms"], "ipopt_p90_ms": si["p90_ms"],
            "ipopt_max_ms": si["max_ms"], "ipopt_iterations": float(np.median(ip.iters)),
            "ipopt_failed_steps": int(np.sum(np.asarray(ip.statuses) != STATUS_OK)),
            "ipopt_tracking_rmse": ip_rmse, "ipopt_tracking_rmse_axes": ip_axes,
            "ratio": si["median_ms"] / s["median_ms"],
        })
    result["config"] = {
        "scenario": "lemniscate", "mismatch": "none", "sensing": "ideal", "dt": cfg.dt,
        "inner_substeps": cfg.inner_substeps, "duration": cfg.duration,
        "mpc": settings.to_dict(), "vehicle": params.to_dict(),
        "machine": platform.machine(), "python": platform.python_version(),
    }
    save_json(args.out / "results.json", result)
    keys = ("rti_median_ms", "rti_p90_ms", "rti_max_ms", "qp_iterations", "ipopt_median_ms",
            "ratio", "tracking_rmse", "ipopt_tracking_rmse", "rti_failed_steps")
    print(json.dumps({k: result[k] for k in keys if k in result}, indent=1))
    print(f"-> {args.out / 'results.json'}")
    return 0
