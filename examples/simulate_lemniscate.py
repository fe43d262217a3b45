"""Simulate the paper's lemniscate with the DFBC, with and without the Table I plant mismatch.

A literate walk through the toolkit's foundation:

1. the vehicle (``QuadParams`` preset ``paper``, docs/paper.md section 1);
2. the scenario: the lemniscate reference, the true plant (mass 1.13 kg instead of 0.83 kg,
   drag D = diag(0.6, 0.6, 0.1) 1/s, constant force [1, 1, 0] N), the initial state on the
   reference at speed;
3. the closed loop: the DFBC (outer loop at 50 Hz, attitude/rate loops at 200 Hz) on the
   batch simulator, with IMU-track sensors;
4. the metrics and a plot.

Run: ``python examples/simulate_lemniscate.py [--out DIR] [--smoke]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from metacal.mpc.dfbc import DFBC
from metacal.sim import metrics, scenarios
from metacal.sim.plots import plot_tracking
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic.params import preset


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/example_lemniscate"))
    ap.add_argument("--smoke", action="store_true", help="short run for the test suite")
    args = ap.parse_args(argv)

    params = preset("paper")
    duration = 1.0 if args.smoke else 7.5
    cfg = RunConfig(duration=duration)
    results = {}
    for mismatch in ("none", "paper"):
        sc = scenarios.build_scenario("lemniscate", params, mismatch)
        log = run_closed_loop(params, sc.trajectory, DFBC(params, cfg.dt_inner), x0=sc.x0,
                              config=cfg, mismatch=sc.mismatch, force=sc.force,
                              sensors=Sensors(SensorConfig(track="imu")))
        fl = log.flight_log(0)
        err = fl["x_true"][:, 0:3] - fl["p_ref"]
        results[mismatch] = float(metrics.rmse(err))
        print(f"mismatch {mismatch:5s}: tracking RMSE {results[mismatch]:.3f} m, "
              f"paper metric {float(metrics.paper_metric(err, 3)):.3f}, "
              f"true disturbance RMS per axis {np.round(metrics.rmse_axes(fl['d_true']), 2)}")
        plot_tracking(fl["t"], fl["x_true"][:, 0:3], fl["p_ref"],
                      args.out / f"lemniscate_{mismatch}.png", f"DFBC, mismatch {mismatch}")
    return results


if __name__ == "__main__":
    main()
