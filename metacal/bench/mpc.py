"""``metacal bench mpc [--out DIR] [--solvers A,B] [--repeat R]``: RTI-NMPC speed per QP solver.

Closed loop on the paper's lemniscate with the nominal plant (no mismatch, no external force,
ideal track, 50 Hz control, runner of :mod:`metacal.sim.runner`), once per available QP
solver of :data:`metacal.mpc.settings.QP_SOLVERS` (the same work for each: one RTI step per
control step) and once with the same optimal-control problem solved to convergence by ipopt at
every step (warm-started from its shifted previous solution). Per solver: step times (median,
p90, p99, max over all steps but the first, which includes the solver setup; ``--repeat R``
pools R closed loops), the median QP iterations (``None`` where the solver does not report
them) and the position RMSE ``sqrt(mean over axes and time of e^2)`` in m. ``results.json``::

    {"solvers": {NAME: {"rti_median_ms", "rti_p90_ms", "rti_p99_ms", "rti_max_ms",
                        "qp_iterations_median", "tracking_rmse"}},
     "default": NAME, "rti_median_ms": <default's>, "ipopt_median_ms": ..,
     "tracking_rmse": <default's>, "ipopt_tracking_rmse": .., "config": {...}}

``default`` is the solver of ``MPCSettings()``. Timing figures depend on the machine and on
its load.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.bench.provenance import save_results
from metacal.io import save_json
from metacal.mpc.batch import BatchMPC, MPCCommand
from metacal.mpc.settings import QP_SOLVERS, STATUS_OK, MPCSettings
from metacal.sim import scenarios
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic.params import preset


def available_solvers() -> list[str]:
    """The QP solvers of :data:`QP_SOLVERS` whose plugin or package is installed."""
    import casadi as ca

    out = []
    for name in QP_SOLVERS:
        if name == "osqp":
            try:
                import osqp  # noqa: F401
            except ImportError:
                continue
            out.append(name)
        elif ca.has_conic(name):
            out.append(name)
    return out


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
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(np.max(ms))}


def _rmse(log) -> float:
    e = log["x_true"][0, :, 0:3] - log["p_ref"][0]
    return float(np.sqrt(np.mean(e**2)))


def _closed_loop(controller, params, sc, cfg, sensors):
    return run_closed_loop(params, sc.trajectory, controller, x0=sc.x0, config=cfg,
                           mismatch=sc.mismatch, force=sc.force, sensors=sensors)


def c_step_timing(params, sc, cfg, steps: int | None = None,
                  precision: str = "double") -> dict:
    """Median/p99 time (ms) of the generated C MPC step (:mod:`metacal.mpc.codegen`, the
    library of :func:`metacal.clib.generate` compiled with the system compiler at -O3, called
    through :class:`metacal.clib.CFunction`) in ``precision`` in a closed loop on the
    scenario's trajectory with the nominal plant at the control period; tracking RMSE in m."""
    import tempfile

    from metacal.clib import CFunction, build_shared, generate
    from metacal.mpc.rti import MPC
    from metacal.symbolic import quadrotor as quad
    from metacal.symbolic.estimators import build_estimator

    settings = MPCSettings()
    with tempfile.TemporaryDirectory() as tmp:
        generate(build_estimator("do", params, "imu"), params, Path(tmp) / "lib",
                 precision=precision, mpc=settings)
        fn = CFunction(build_shared(Path(tmp) / "lib", ("-O3",)), "metacal_do_mpc_step",
                       precision)
    refs = BatchMPC(params, settings, trajectory=sc.trajectory)
    plant = quad.build_discrete_dynamics(params, cfg.dt)
    x = np.array(sc.x0[0], dtype=float)
    cold = MPC(params, settings)
    times, errs, failed = [], [], 0
    n = steps or int(round(sc.duration / cfg.dt))
    for k in range(n):
        ref = refs.horizon_reference(k * cfg.dt, sc.trajectory)[0]
        if k == 0:
            cold.cold_start(x, ref, np.zeros(3))
            X, U = cold.X.T, cold.U.T
        errs.append(x[0:3] - ref.p[0])
        t0 = time.perf_counter()
        status, (u0, Xn, Un) = fn(x, X, U, ref.stacked().T, np.zeros(3), float(k > 0))
        times.append(time.perf_counter() - t0)
        if status == 0:
            X, U = Xn, Un
        failed += status != 0
        x = np.array(plant(x, u0.ravel() if status == 0 else U[:, 0], np.zeros(3))).ravel()
    s = _stats(times)
    return {"c_step_median_ms": s["median_ms"], "c_step_p99_ms": s["p99_ms"],
            "c_step_max_ms": s["max_ms"], "tracking_rmse": float(np.sqrt(np.mean(
                np.square(errs)))), "work_bytes": int(fn.work_bytes), "failed": int(failed),
            "steps": n, "precision": precision}


def bench_mpc(*, solvers: list[str] | None = None, repeat: int = 1, ipopt: bool = True,
              c_step: bool = False, out: Path) -> dict:
    """Run the benchmark of the module docstring (``solvers``: default every available one;
    ``ipopt``: also the ipopt closed loop; ``c_step``: also the generated C step); writes
    ``out/results.json`` and returns its content."""
    names = available_solvers()
    if solvers:
        wanted = list(solvers)
        bad = [n for n in wanted if n not in QP_SOLVERS]
        if bad:
            raise MetacalError(f"--solvers: unknown {', '.join(bad)}; choose from "
                               f"{', '.join(QP_SOLVERS)}")
        missing = [n for n in wanted if n not in names]
        if missing:
            raise MetacalError(f"--solvers: not installed: {', '.join(missing)}")
        names = wanted
    if repeat < 1:
        raise MetacalError(f"--repeat must be >= 1, got {repeat}")
    params = preset("paper")
    base = MPCSettings()
    sc = scenarios.build_scenario("lemniscate", params, "none")
    cfg = RunConfig(duration=sc.duration)
    sensors = Sensors(SensorConfig(track="ideal"))
    # repeats interleave the solvers, so a change of machine load hits all of them alike
    runs = {name: {"times": [], "iters": [], "rmse": None, "failed": 0} for name in names}
    for _ in range(repeat):
        for name in names:
            rti = _RecordingMPC(params, base.replace(qp_solver=name), trajectory=sc.trajectory)
            log = _closed_loop(rti, params, sc, cfg, sensors)
            r = runs[name]
            r["times"] += rti.times[1:] if r["times"] else rti.times
            r["iters"] += rti.iters
            r["failed"] += int(np.sum(np.asarray(rti.statuses) != STATUS_OK))
            r["rmse"] = _rmse(log) if r["rmse"] is None else r["rmse"]
    table = {}
    for name, r in runs.items():
        s = _stats(r["times"])
        it = [i for i in r["iters"] if i >= 0]
        table[name] = {"rti_median_ms": s["median_ms"], "rti_p90_ms": s["p90_ms"],
                       "rti_p99_ms": s["p99_ms"], "rti_max_ms": s["max_ms"],
                       "qp_iterations_median": float(np.median(it)) if it else None,
                       "tracking_rmse": r["rmse"]}
        print(f"{name:8s} median {s['median_ms']:.3f} ms  p90 {s['p90_ms']:.3f}  p99 "
              f"{s['p99_ms']:.3f}  max {s['max_ms']:.3f}  rmse {r['rmse']:.6f} m  "
              f"failed {r['failed']}", flush=True)
    default = base.qp_solver if base.qp_solver in table else names[0]
    result = {"solvers": table, "default": default,
              "rti_median_ms": table[default]["rti_median_ms"], "ipopt_median_ms": None,
              "tracking_rmse": table[default]["tracking_rmse"], "ipopt_tracking_rmse": None}
    if ipopt:
        ip = _IpoptMPC(params, base, trajectory=sc.trajectory)
        log_ip = _closed_loop(ip, params, sc, cfg, sensors)
        result["ipopt_median_ms"] = _stats(ip.times)["median_ms"]
        result["ipopt_tracking_rmse"] = _rmse(log_ip)
        print(f"ipopt    median {result['ipopt_median_ms']:.3f} ms  rmse "
              f"{result['ipopt_tracking_rmse']:.6f} m")
    result["config"] = {
        "scenario": "lemniscate", "mismatch": "none", "track": "ideal", "dt": cfg.dt,
        "inner_substeps": cfg.inner_substeps, "duration": cfg.duration, "repeat": repeat,
        "mpc": base.to_dict(), "vehicle": params.to_dict(),
        "machine": platform.machine(), "python": platform.python_version(),
    }
    save_results(out / "results.json", result)
    if c_step:
        cs = {p: c_step_timing(params, sc, cfg, precision=p) for p in ("double", "single")}
        save_json(out / "c_step.json", cs)
        for p, c in cs.items():
            print(f"C step ({p}) median {c['c_step_median_ms']:.3f} ms  p99 "
                  f"{c['c_step_p99_ms']:.3f}  rmse {c['tracking_rmse']:.6f} m  work "
                  f"{c['work_bytes']} B  failed {c['failed']}")
    print(f"default {default}: median {result['rti_median_ms']:.3f} ms")
    print(f"-> {out / 'results.json'}")
    return result
