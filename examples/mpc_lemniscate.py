"""MPC with the meta-learned estimator against the DFBC with the disturbance observer.

The paper's lemniscate with the Table I plant mismatch (heavier vehicle, drag, constant
force) on the batch simulator with IMU-track sensors, two closed loops:

1. the DFBC fed by the first-order disturbance observer ``do``;
2. the RTI-NMPC (:mod:`metacal.mpc.rti`, horizon 20 x 0.05 s) fed by ``meta-adapt-fc`` (the
   meta-learned features with the concurrent-learning law and the FC observer), with the
   DFBC as its hot-standby fallback.

Both trackers get the same estimate interface: ``d_hat`` (m/s^2, world ENU) added to the
nominal translational model. The MPC folds it into its reference attitude and feed-forward
thrust over the whole horizon. Printed: the position RMSE per loop and the RMS estimation
error; a tracking plot per loop is written to ``--out``.

Run: ``python examples/mpc_lemniscate.py [--out DIR] [--smoke]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from metacal.mpc.batch import BatchMPC
from metacal.mpc.dfbc import DFBC
from metacal.sim import metrics, scenarios
from metacal.sim.plots import plot_tracking
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.params import preset


def closed_loop(controller_name: str, estimator_name: str, duration: float, params=None):
    """One closed loop on the lemniscate with the paper mismatch; returns the flight log."""
    params = params or preset("paper")
    sc = scenarios.build_scenario("lemniscate", params, "paper")
    cfg = RunConfig(duration=duration)
    dfbc = DFBC(params, cfg.dt_inner)
    controller = dfbc if controller_name == "dfbc" else BatchMPC(
        params, trajectory=sc.trajectory, fallback=dfbc)
    estimator = build_estimator(estimator_name, params, "imu")
    log = run_closed_loop(params, sc.trajectory, controller, estimator, x0=sc.x0, config=cfg,
                          mismatch=sc.mismatch, force=sc.force,
                          sensors=Sensors(SensorConfig(track="imu")))
    return log.flight_log(0)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/example_mpc_lemniscate"))
    ap.add_argument("--smoke", action="store_true", help="short run for the test suite")
    args = ap.parse_args(argv)
    duration = 1.5 if args.smoke else 7.5
    results = {}
    for controller, estimator in (("dfbc", "do"), ("mpc", "meta-adapt-fc")):
        fl = closed_loop(controller, estimator, duration)
        err = fl["x_true"][:, 0:3] - fl["p_ref"]
        est = fl["d_hat"] - fl["d_true"]
        key = f"{controller}+{estimator}"
        results[key] = {"tracking_rmse": float(metrics.rmse(err)),
                        "estimation_rmse": float(metrics.rmse(est))}
        print(f"{key:18s} tracking RMSE {results[key]['tracking_rmse']:.3f} m, "
              f"estimation RMSE {results[key]['estimation_rmse']:.3f} m/s^2")
        plot_tracking(fl["t"], fl["x_true"][:, 0:3], fl["p_ref"],
                      args.out / f"{controller}_{estimator}.png",
                      f"{key}, lemniscate, paper mismatch")
    return results


if __name__ == "__main__":
    main()
