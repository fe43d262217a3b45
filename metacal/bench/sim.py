"""``metacal bench sim``: closed-loop simulation speed and the DFBC lemniscate figures.

Runs the lemniscate with the DFBC (outer loop 50 Hz, inner loops and plant at 200 Hz) for a
batch of 1 and of ``--batch`` rollouts and reports rollout-steps per second (control steps
times rollouts over wall time; the compiled Functions are built before timing), plus the
tracking RMSE on the nominal plant (after the first 0.5 s) and with the paper mismatch.
Writes ``DIR/results.json``.
"""

from __future__ import annotations

import time
from pathlib import Path

from metacal.cli.common import nonneg_int, positive_float
from metacal.io import save_json
from metacal.mpc.dfbc import DFBC
from metacal.sim import metrics, scenarios
from metacal.sim.runner import PlantSim, RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic.params import preset


def add_arguments(p) -> None:
    p.add_argument("--batch", type=nonneg_int, default=500)
    p.add_argument("--duration", type=positive_float, default=7.5, help="s")
    p.add_argument("--out", type=Path, default=Path("results/bench_sim"))


def run(args) -> int:
    params = preset("paper")
    cfg = RunConfig(duration=args.duration)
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
    save_json(args.out / "results.json", out)
    return 0
