"""``metacal bench push``: the flags of :func:`metacal.bench.push.run_push`."""

from __future__ import annotations

from pathlib import Path

from metacal.backend import session
from metacal.bench import common, report
from metacal.bench.distributed import sharding
from metacal.bench.push import DEFAULT_DURATION, run_push
from metacal.cli.bench.common import add_monte_carlo_flags, finish, setup
from metacal.cli.common import positive_float, saves_config
from metacal.sim.sensors import TRACKS


def add_arguments(p) -> None:
    p.add_argument("--force-file", type=Path, default=None,
                   help="recorded force profile (.npz 'force' or .csv; N, world ENU; "
                        "default: synthetic profiles, one per seed)")
    p.add_argument("--dt", type=positive_float, default=None,
                   help="sample time of the force profile, s (default: the control period)")
    p.add_argument("--track", default="imu", choices=TRACKS, help="measurement track")
    p.add_argument("--gains-source", default=None, choices=common.GAINS_SOURCES,
                   help="tuned (default; imu/velocity) or paper (default for ideal)")
    add_monte_carlo_flags(p, "results/bench/push", DEFAULT_DURATION)


@saves_config()
def run(args) -> int:
    params, models, methods = setup(args)
    with session(args.backend, args.workers, args.address):
        res = run_push(params, force_file=args.force_file, force_dt=args.dt, seeds=args.seeds,
                       tuning_seeds=args.tuning_seeds, duration=args.duration,
                       track=args.track, gains_source=args.gains_source, grid=args.grid,
                       methods=methods, models=models, out=args.out,
                       shard=sharding(models, args.backend, args.workers, args.address))
    return finish(report.push_markdown(res), args.out, res)
