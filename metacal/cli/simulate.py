"""``metacal simulate``: one closed-loop run of a named scenario; writes ``log.npz`` (flight-log
format, docs/formats.md, plus the true state), ``metrics.json`` and ``trajectory.png``."""

from __future__ import annotations

import argparse
from pathlib import Path

from metacal.api.simulation import fly
from metacal.api.vehicles import CONTROLLERS
from metacal.cli.common import (
    PLANTS,
    add_model_flags,
    add_out_flags,
    estimator_names,
    final_out,
    nonneg_int,
    positive_float,
    saves_config,
)
from metacal.io import save_json, save_npz
from metacal.sim import scenarios
from metacal.sim.mujoco_scenarios import SCENE_SCENARIOS
from metacal.sim.sensors import IMU_REALISM, TRACKS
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
                   help="estimator gains TOML (default: the gains the model carries for the "
                        "estimator and track, else the built-in defaults)")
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


def check_export_path(path: Path | None) -> None:
    """Refuse (one line) an ``--export-log`` that cannot be written, before anything is."""
    from metacal import MetacalError
    from metacal.io import check_output_dir

    if path is None:
        return
    if path.suffix != ".npz":
        raise MetacalError(f"--export-log must be a .npz file, got {path}")
    if path.is_dir():
        raise MetacalError(f"--export-log {path} is an existing directory")
    check_output_dir(path.parent)


@saves_config()
def run(args) -> int:
    check_export_path(args.export_log)
    flight = fly(args.scenario, args.estimator, vehicle=args.vehicle, mismatch=args.mismatch,
                 track=args.track, controller=args.controller, plant=args.plant,
                 feedforward=args.feedforward, seed=args.seed, duration=args.duration,
                 gains=args.gains, model_dir=args.model, drag_model=args.drag_model,
                 imu=imu_options(args))
    cfg, params, feedforward = flight.config, flight.params, flight.config.feedforward
    result = flight.metrics()
    result["config"] = {"scenario": args.scenario, "mismatch": args.mismatch,
                        "controller": args.controller, "plant": args.plant,
                        "estimator": args.estimator, "feedforward": feedforward,
                        "track": args.track, "seed": args.seed, "duration": cfg.duration,
                        "dt": cfg.dt, "inner_substeps": cfg.inner_substeps,
                        "gains": flight.gains_source,
                        "vehicle": params.to_dict(),
                        "imu": {k: getattr(flight.sensors, k) for k in IMU_REALISM}}
    fl = flight.log.flight_log(0)
    out: Path = args.out
    save_npz(out / "log.npz", **fl)
    save_json(out / "metrics.json", result)
    from metacal.sim.plots import plot_tracking

    plot_tracking(fl["t"], fl["x_true"][:, 0:3], fl["p_ref"], out / "trajectory.png",
                  f"{args.scenario} / {args.controller} / {args.estimator} "
                  f"(mismatch {args.mismatch})")
    if args.export_log is not None:
        from metacal.sim.logexport import save_exported_log

        save_exported_log(args.export_log, fl, params, seed=args.seed,
                          source=f"simulate:{args.scenario}:{args.mismatch}")
    est = (f"estimation RMSE {result['estimation_rmse']:.3f} m/s^2 "
           f"({'fed forward' if feedforward else 'observed only, not fed forward'}), "
           if "estimation_rmse" in result else "")
    print(f"{args.scenario}: {est}tracking RMSE {result['tracking_rmse']:.4f} m "
          f"(paper metric {result['tracking_rmse_paper']:.4f}), "
          f"saturated {100 * result['saturation_fraction']:.1f}% -> {final_out(args)}")
    return 0
