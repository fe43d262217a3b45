"""``metacal bench tune``: the flags of :func:`metacal.bench.tune.bench_tune`."""

from __future__ import annotations

from metacal.cli.common import (
    add_out_flags,
    estimator_names,
    final_out,
    positive_float,
    positive_int,
    saves_config,
)


def add_arguments(p) -> None:
    p.add_argument("--n-logs", type=positive_int, default=12,
                   help="number of synthetic logs (default 12)")
    p.add_argument("--duration", type=positive_float, default=50.0,
                   help="length of each log, s (default 50)")
    p.add_argument("--rate", type=positive_float, default=50.0, help="log rate, Hz (default 50)")
    p.add_argument("--estimators", default="all",
                   help=f"'all' or comma-separated names of {estimator_names()}")
    p.add_argument("--rounds", type=positive_int, default=1,
                   help="timed rounds (the two paths alternate which runs first)")
    p.add_argument("--no-compare", action="store_true",
                   help="time only what `metacal tune` does, not the exhaustive per-log path")
    add_out_flags(p, "results/bench/tune")


@saves_config()
def run(args) -> int:
    from metacal.bench.tune import bench_tune

    res = bench_tune(args.out, logs=args.n_logs, duration=args.duration, rate=args.rate,
                     estimators=args.estimators, rounds=args.rounds,
                     compare=not args.no_compare)
    med = res["median_seconds"]
    line = ", ".join(f"{k} {v:.1f} s" for k, v in med.items())
    if "speedup_before_over_after" in res:
        line += f"; before/after x{res['speedup_before_over_after']:.2f}"
    print(f"tune on {args.n_logs} logs x {args.duration:g} s at {args.rate:g} Hz: {line} "
          f"-> {final_out(args) / 'bench_tune.json'}")
    return 0
