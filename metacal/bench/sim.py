"""``metacal bench sim``: closed-loop simulation speed and the DFBC lemniscate figures.

``--plant casadi`` (default): the lemniscate with the DFBC (outer loop 50 Hz, inner loops and
plant at 200 Hz) for a batch of 1 and of ``--batch`` rollouts, rollout-steps per second
(control steps times rollouts over wall time; the compiled Functions are built before
timing), plus the tracking RMSE on the nominal plant (after the first 0.5 s) and with the
paper mismatch.

``--plant mujoco``: the MuJoCo scenes ``payload`` (S1) and ``wind`` (S2) with ``--batch``
rollouts, the DFBC and the ``--estimator`` (default ``do``) in the loop at their own rates,
native batched rollouts (one ``mujoco.rollout`` call per inner period for the whole batch,
``--threads`` threads) beside the CasADi batch plant on the same work (same reference,
controller, estimator, batch and duration, without the scene's extra physics, which the
CasADi plant does not have), with the scene's physics integrated by RK4 (``mujoco``, the
default) and by ``implicitfast`` (``mujoco_implicitfast``, first order; the largest position
difference from the RK4 run on the same seeds is reported beside it). Reports physics steps
per second (rollouts times physics steps over wall time) and the mean tracking RMSE for each,
``--repeat`` times (the best and all). The machine may be shared: the 1-minute load average
is recorded after every run.

Writes ``DIR/results.json``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from metacal.bench.provenance import save_results
from metacal.cli.common import (
    estimator_names,
    nonneg_int,
    positive_float,
    positive_int,
    saves_config,
)
from metacal.mpc.dfbc import DFBC
from metacal.sim import metrics, scenarios
from metacal.sim.runner import PlantSim, RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.params import preset


def add_arguments(p) -> None:
    p.add_argument("--batch", type=positive_int, default=500)
    p.add_argument("--duration", type=positive_float, default=None,
                   help="s (default 7.5 for casadi, 2 for mujoco)")
    p.add_argument("--plant", default="casadi", choices=("casadi", "mujoco"))
    p.add_argument("--estimator", default="do",
                   help=f"estimator in the loop (mujoco): one of {estimator_names()}")
    p.add_argument("--threads", type=nonneg_int, default=2, help="MuJoCo rollout threads")
    p.add_argument("--repeat", type=positive_int, default=3, help="timed runs (default 3)")
    p.add_argument("--out", type=Path, default=Path("results/bench/sim"))


@saves_config()
def run(args) -> int:
    if args.plant == "mujoco":
        return _run_mujoco(args)
    params = preset("paper")
    cfg = RunConfig(duration=args.duration or 7.5)
    ctrl = DFBC(params, cfg.dt_inner)
    plant = PlantSim(params, cfg.dt_inner)
    out = {"config": {"duration": cfg.duration, "dt": cfg.dt,
                      "inner_substeps": cfg.inner_substeps, "sensing": "imu"}}
    for B in (1, max(1, args.batch)):
        sc = scenarios.build_scenario("lemniscate", params, "paper", B)
        kw = dict(x0=sc.x0, mismatch=sc.mismatch, force=sc.force, plant=plant,
                  sensors=Sensors(SensorConfig(track="imu")))
        run_closed_loop(params, sc.trajectory, ctrl, config=RunConfig(duration=0.1), **kw)
        t0 = time.perf_counter()
        run_closed_loop(params, sc.trajectory, ctrl, config=cfg, **kw)
        wall = time.perf_counter() - t0
        rate = B * cfg.n_steps / wall
        out[f"batch_{B}"] = {"rollouts": B, "steps": cfg.n_steps, "seconds": wall,
                             "rollout_steps_per_s": rate}
        print(f"batch {B:4d}: {B * cfg.n_steps} rollout-steps in {wall:.3f} s "
              f"-> {rate:,.0f} rollout-steps/s")
    for mismatch in ("none", "paper"):
        sc = scenarios.build_scenario("lemniscate", params, mismatch)
        log = run_closed_loop(params, sc.trajectory, ctrl, x0=sc.x0, config=cfg,
                              mismatch=sc.mismatch, force=sc.force, plant=plant,
                              sensors=Sensors(SensorConfig(track="imu")))
        e = log["x_true"][0, :, 0:3] - log["p_ref"][0]
        r = {"tracking_rmse": float(metrics.rmse(e)),
             "tracking_rmse_after_0.5s": float(metrics.rmse(metrics.skip(log.t, e, 0.5))),
             "tracking_rmse_paper": float(metrics.paper_metric(e, metrics.PAPER_N_TRACKING))}
        out[f"lemniscate_{mismatch}"] = r
        print(f"lemniscate, mismatch {mismatch:5s}: tracking RMSE {r['tracking_rmse']:.4f} m "
              f"(after 0.5 s {r['tracking_rmse_after_0.5s']:.4f}, paper metric "
              f"{r['tracking_rmse_paper']:.4f})")
    save_results(args.out / "results.json", out)
    return 0


def _timed(params, sc, plant, cfg, estimator, seeds):
    """-> (wall s, RunLog) of one closed-loop run."""
    ctrl = DFBC(params, cfg.dt_inner)
    t0 = time.perf_counter()
    log = run_closed_loop(params, sc.trajectory, ctrl, estimator, x0=sc.x0, config=cfg,
                          mismatch=sc.mismatch, force=sc.force, plant=plant, seeds=seeds,
                          sensors=Sensors(SensorConfig(track="imu")))
    return time.perf_counter() - t0, log


def _run_mujoco(args) -> int:
    from metacal.sim.mujoco_scenarios import build_scene_scenario

    params = preset("paper")
    B = max(1, args.batch)
    cfg = RunConfig(duration=args.duration or 2.0)
    seeds = np.arange(B)
    est = build_estimator(args.estimator, params, "imu")
    out = {"config": {"plant": "mujoco", "batch": B, "duration": cfg.duration, "dt": cfg.dt,
                      "inner_substeps": cfg.inner_substeps, "estimator": args.estimator,
                      "controller": "dfbc", "threads": args.threads, "sensing": "imu",
                      "cpu_count": os.cpu_count(), "load_average_start": os.getloadavg()}}
    steps = B * cfg.n_steps * cfg.inner_substeps
    for name in ("payload", "wind"):
        plants = {}
        for label, integrator in (("mujoco", "RK4"), ("mujoco_implicitfast", "implicitfast")):
            sc, plants[label] = build_scene_scenario(
                name, params, seeds=seeds, dt_inner=cfg.dt_inner, duration=cfg.duration,
                nthread=args.threads, integrator=integrator)
        plants["casadi"] = PlantSim(params, cfg.dt_inner)
        warm = RunConfig(duration=0.1)
        for pl in plants.values():
            _timed(params, sc, pl, warm, est, seeds)
        res, logs = {}, {}
        for label, pl in plants.items():
            walls, loads = [], []
            for _ in range(args.repeat):
                wall, logs[label] = _timed(params, sc, pl, cfg, est, seeds)
                walls.append(wall)
                loads.append(os.getloadavg()[0])
            rates = [steps / w for w in walls]
            e = logs[label]["x_true"][:, :, 0:3] - logs[label]["p_ref"]
            res[label] = {"physics_steps": steps, "seconds": walls,
                          "physics_steps_per_s": rates, "best_physics_steps_per_s": max(rates),
                          "rollout_steps_per_s_best": B * cfg.n_steps / min(walls),
                          "load_average_1min": loads,
                          "tracking_rmse": float(np.mean(metrics.rmse(e)))}
            print(f"{name:8s} {label:19s}: {steps} physics steps (B = {B}) -> "
                  + ", ".join(f"{r:,.0f}" for r in rates) + " physics steps/s "
                  f"(best {max(rates):,.0f}; load {', '.join(f'{x:.2f}' for x in loads)})")
        # what the first-order integrator costs in accuracy against RK4 (same seeds)
        dev = np.abs(logs["mujoco_implicitfast"]["x_true"][:, :, 0:3]
                     - logs["mujoco"]["x_true"][:, :, 0:3])
        res["implicitfast_vs_rk4_max_position_m"] = float(np.max(dev))
        print(f"{name:8s} implicitfast vs RK4: max position difference {np.max(dev):.2e} m; "
              f"tracking RMSE {res['mujoco']['tracking_rmse']:.4f} (RK4) vs "
              f"{res['mujoco_implicitfast']['tracking_rmse']:.4f} m")
        for pl in plants.values():
            if hasattr(pl, "close"):
                pl.close()
        out[name] = res
    out["config"]["load_average_end"] = os.getloadavg()
    print(f"load average {out['config']['load_average_start'][0]:.2f} -> "
          f"{out['config']['load_average_end'][0]:.2f} on {os.cpu_count()} cores")
    save_results(args.out / "results.json", out)
    return 0
