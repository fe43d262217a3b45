"""``metacal bench table1``: the flags of :func:`metacal.bench.table1.run_table1`."""

from __future__ import annotations

from metacal.api.vehicles import CONTROLLERS
from metacal.backend import session
from metacal.bench import common, report
from metacal.bench.distributed import sharding
from metacal.bench.table1 import DEFAULT_DURATION, run_table1
from metacal.cli.bench.common import add_monte_carlo_flags, finish, setup
from metacal.cli.common import saves_config
from metacal.sim.sensors import TRACKS


def add_arguments(p) -> None:
    p.add_argument("--track", default="imu", choices=TRACKS, help="measurement track")
    p.add_argument("--controller", default="dfbc", choices=CONTROLLERS)
    p.add_argument("--gains-source", default=None, choices=common.GAINS_SOURCES,
                   help="tuned (default; imu/velocity) or paper (default for ideal)")
    p.add_argument("--tuning-score", default="estimation", choices=("estimation", "tracking"),
                   help="what tuned gains minimize: the estimation RMSE of the estimation "
                        "run (default) or the tracking RMSE of the control run with "
                        "--controller in the loop")
    add_monte_carlo_flags(p, "results/bench/table1", DEFAULT_DURATION)


@saves_config()
def run(args) -> int:
    params, models, methods = setup(args)
    with session(args.backend, args.workers, args.address):
        res = run_table1(params, track=args.track, seeds=args.seeds,
                         tuning_seeds=args.tuning_seeds, duration=args.duration,
                         controller=args.controller, gains_source=args.gains_source,
                         grid=args.grid, methods=methods, models=models, out=args.out,
                         shard=sharding(models, args.backend, args.workers, args.address),
                         tuning_score=args.tuning_score)
    return finish(report.table1_markdown(res), args.out, res)
