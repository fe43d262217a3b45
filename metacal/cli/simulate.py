"""``metacal simulate``: one closed-loop run of a named scenario; writes ``log.npz`` (flight-log
format, docs/formats.md, plus the true state), ``metrics.json`` and ``trajectory.png``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.api.simulation import feeds_forward
from metacal.api.vehicles import CONTROLLERS, controller, vehicle
from metacal.api.vehicles import gains as load_gains
from metacal.cli.common import (
    PLANTS,
    add_model_flags,
    add_out_flags,
    estimator_names,
    nonneg_int,
    positive_float,
    saves_config,
)
from metacal.io import check_allocation, save_json, save_npz
from metacal.sim import metrics, scenarios
from metacal.sim.mujoco_scenarios import SCENE_SCENARIOS, build_scene_scenario
from metacal.sim.runner import RunConfig, log_bytes, run_closed_loop
from metacal.sim.sensors import IMU_REALISM, TRACKS, SensorConfig, Sensors
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.params import PRESETS


def add_arguments(p) -> None:
    p.add_argument("--scenario", required=True, choices=scenarios.SCENARIOS + SCENE_SCENARIOS)
    p.add_argument("--mismatch", default="paper", choices=scenarios.MISMATCHES,
                   help="true-plant mismatch (default: paper, docs/paper.md section 3)")
    p.add_argument("--controller", default="dfbc", choices=CONTROLLERS)
    p.add_argument("--plant", default="casadi", choices=PLANTS,
                   help="true plant: the CasADi batch plant (default) or MuJoCo")
    p.add_argument("--estimator", default="none",
                   help=f"disturbance estimator, one of {estimator_names()} (default: none)")
    add_model_flags(p)
    p.add_argument("--gains", type=Path, default=None,
                   help="estimator gains TOML (default: the built-in defaults)")
    p.add_argument("--feedforward", action=argparse.BooleanOptionalAction, default=None,
                   help="feed d_hat to the controller (default: yes whenever an --estimator "
                        "is chosen; --no-feedforward only observes)")
    p.add_argument("--track", default="imu", choices=TRACKS, help="measurement track")
    p.add_argument("--vehicle", default="paper",
                   help=f"preset ({', '.join(PRESETS)}) or a vehicle TOML file")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--duration", type=positive_float, default=None,
                   help="s (default: the scenario's)")
    add_out_flags(p, "results/simulate")
    add_imu_flags(p)
    p.add_argument("--export-log", type=Path, default=None,
                   help="also write a realistic flight log (jitter, dropouts, latency, "
                        "throttle, motor lag; metacal.sim.logexport; default: none)")


def add_imu_flags(p) -> None:
    """The IMU realism flags (:data:`metacal.sim.sensors.IMU_REALISM`): ``--gyro-bias-walk``,
    ``--accel-bias-walk``, ``--accel-vibration``, ``--vibration-freq`` (validated by
    :class:`~metacal.sim.sensors.SensorConfig`)."""
    for name, text in IMU_REALISM.items():
        p.add_argument("--" + name.replace("_", "-"), type=float, default=None, help=text)


def imu_options(args) -> dict:
    """The IMU realism settings given on the command line (the others keep their defaults)."""
    return {k: getattr(args, k) for k in IMU_REALISM if getattr(args, k, None) is not None}


def check_duration(cfg: RunConfig) -> None:
    """Refuse runs shorter than two loop periods (no metric is defined) or whose log would
    not fit in memory (:func:`metacal.sim.runner.log_bytes` against
    :func:`metacal.io.check_allocation`)."""
    if cfg.n_steps < 2:
        raise MetacalError(f"--duration {cfg.duration:g} s is shorter than two loop periods "
                           f"({2 * cfg.dt:g} s)")
    check_allocation(log_bytes(1, cfg.n_steps), f"--duration {cfg.duration:g} s: the "
                     f"simulation log")


@saves_config()
def run(args) -> int:
    params = vehicle(args.vehicle)
    if args.scenario in SCENE_SCENARIOS:  # MuJoCo scenes (payload, wind, push)
        sc, scene_plant = build_scene_scenario(args.scenario, params, args.plant, [args.seed])
    else:
        sc, scene_plant = scenarios.build_scenario(args.scenario, params, args.mismatch), None
    feedforward = feeds_forward(args.estimator, args.feedforward)
    cfg = RunConfig(duration=args.duration or sc.duration, feedforward=feedforward)
    check_duration(cfg)
    sensor_cfg = SensorConfig(track=args.track, **imu_options(args))
    ctrl = controller(args.controller, params, cfg, sc.trajectory)
    estimator = build_estimator(args.estimator, params, args.track, load_gains(args.gains),
                                args.model, args.drag_model, period=cfg.dt)
    plant = scene_plant  # None: the CasADi batch plant (runner default)
    if args.plant == "mujoco" and plant is None:
        from metacal.sim.mujoco_plant import MujocoPlant  # the only module that imports mujoco

        plant = MujocoPlant(params, cfg.dt_inner)
    t0 = time.perf_counter()
    log = run_closed_loop(params, sc.trajectory, ctrl, estimator, x0=sc.x0, config=cfg,
                          mismatch=sc.mismatch, force=sc.force,
                          sensors=Sensors(sensor_cfg),
                          seeds=np.array([args.seed]), plant=plant)
    wall = time.perf_counter() - t0
    fl = log.flight_log(0)
    e_track = fl["x_true"][:, 0:3] - fl["p_ref"]
    result = {
        "tracking_rmse": float(metrics.rmse(e_track)),
        "tracking_rmse_axes": metrics.rmse_axes(e_track),
        "tracking_rmse_paper": float(metrics.paper_metric(e_track, metrics.PAPER_N_TRACKING)),
        "saturation_fraction": float(np.mean(fl["saturated"])),
        "wall_time_s": wall,
        "config": {"scenario": args.scenario, "mismatch": args.mismatch,
                   "controller": args.controller, "plant": args.plant,
                   "estimator": args.estimator,
                   "feedforward": feedforward, "track": args.track,
                   "seed": args.seed, "duration": cfg.duration, "dt": cfg.dt,
                   "inner_substeps": cfg.inner_substeps, "vehicle": params.to_dict(),
                   "imu": {k: getattr(sensor_cfg, k) for k in IMU_REALISM}},
    }
    if hasattr(ctrl, "rejected"):
        result["controller_rejected_steps"] = int(ctrl.rejected[0])
    if args.estimator != "none":
        result["estimator_samples_rejected"] = {"missing": int(estimator.missing[0]),
                                                "invalid": int(estimator.invalid[0]),
                                                "gated": int(estimator.gated[0])}
        e_est = fl["d_hat"] - fl["d_true"]
        result["estimation_rmse"] = float(metrics.rmse(e_est))
        result["estimation_rmse_paper"] = float(
            metrics.paper_metric(e_est, metrics.PAPER_N_ESTIMATION))
    out: Path = args.out
    save_npz(out / "log.npz", **fl)
    if args.export_log is not None:
        from metacal.sim.logexport import save_exported_log

        save_exported_log(args.export_log, fl, params, seed=args.seed,
                          source=f"simulate:{args.scenario}:{args.mismatch}")
    save_json(out / "metrics.json", result)
    from metacal.sim.plots import plot_tracking

    plot_tracking(fl["t"], fl["x_true"][:, 0:3], fl["p_ref"], out / "trajectory.png",
                  f"{args.scenario} / {args.controller} / {args.estimator} "
                  f"(mismatch {args.mismatch})")
    est = (f"estimation RMSE {result['estimation_rmse']:.3f} m/s^2 "
           f"({'fed forward' if feedforward else 'observed only, not fed forward'}), "
           if "estimation_rmse" in result else "")
    print(f"{args.scenario}: {est}tracking RMSE {result['tracking_rmse']:.4f} m "
          f"(paper metric {result['tracking_rmse_paper']:.4f}), "
          f"saturated {100 * result['saturation_fraction']:.1f}% -> {out}")
    return 0
