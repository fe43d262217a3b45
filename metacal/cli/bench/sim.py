"""``metacal bench sim``: the flags of :func:`metacal.bench.sim.bench_sim`."""

from __future__ import annotations

from metacal.bench import sim as bench
from metacal.cli.common import (
    add_out_flags,
    estimator_names,
    nonneg_int,
    positive_float,
    positive_int,
    saves_config,
)


def add_arguments(p) -> None:
    p.add_argument("--batch", type=positive_int, default=500)
    p.add_argument("--duration", type=positive_float, default=None,
                   help="s (default 7.5 for casadi, 2 for mujoco)")
    p.add_argument("--plant", default="casadi", choices=("casadi", "mujoco"))
    p.add_argument("--estimator", default="do",
                   help=f"estimator in the loop (mujoco): one of {estimator_names()}")
    p.add_argument("--threads", type=nonneg_int, default=2, help="MuJoCo rollout threads")
    p.add_argument("--repeat", type=positive_int, default=3, help="timed runs (default 3)")
    p.add_argument("--processes", type=nonneg_int, default=2,
                   help="mujoco: also the batch split by seed over this many processes "
                        "(1 rollout thread each; 0 or 1: not measured; default 2)")
    add_out_flags(p, "results/bench/sim")


@saves_config()
def run(args) -> int:
    bench.bench_sim(plant=args.plant, duration=args.duration, batch=args.batch,
                    estimator=args.estimator, threads=args.threads, repeat=args.repeat,
                    processes=args.processes, out=args.out)
    return 0
