"""``metacal bench estimators``: the flags of :func:`metacal.bench.estimators.bench_estimators`."""

from __future__ import annotations

from metacal.bench import estimators as bench
from metacal.cli.common import add_out_flags, positive_int, saves_config


def add_arguments(p) -> None:
    p.add_argument("--repeat", type=positive_int, default=2000,
                   help="timed calls per estimator (>= 1)")
    add_out_flags(p, "results/bench/estimators")


@saves_config()
def run(args) -> int:
    bench.bench_estimators(repeat=args.repeat, out=args.out)
    return 0
