"""``metacal bench tune``: the flags of :func:`metacal.bench.tune.bench_tune`."""

from __future__ import annotations

from metacal.cli.common import add_out_flags, positive_float, positive_int, saves_config


def add_arguments(p) -> None:
    p.add_argument("--logs", type=positive_int, default=12, help="synthetic logs (default 12)")
    p.add_argument("--duration", type=positive_float, default=50.0,
                   help="length of each log, s (default 50)")
    p.add_argument("--rate", type=positive_float, default=50.0, help="log rate, Hz (default 50)")
    p.add_argument("--estimators", default="all", help="'all' or comma-separated names")
    p.add_argument("--rounds", type=positive_int, default=1,
                   help="timed rounds (the two paths alternate which runs first)")
    p.add_argument("--no-compare", action="store_true",
                   help="time only what `metacal tune` does, not the exhaustive per-log path")
    add_out_flags(p, "results/bench/tune")


@saves_config()
def run(args) -> int:
    from metacal.bench.tune import bench_tune

    res = bench_tune(args.out, logs=args.logs, duration=args.duration, rate=args.rate,
                     estimators=args.estimators, rounds=args.rounds,
                     compare=not args.no_compare)
    med = res["median_seconds"]
    line = ", ".join(f"{k} {v:.1f} s" for k, v in med.items())
    if "speedup_before_over_after" in res:
        line += f"; before/after x{res['speedup_before_over_after']:.2f}"
    print(f"tune on {args.logs} logs x {args.duration:g} s at {args.rate:g} Hz: {line} "
          f"-> {args.out / 'bench_tune.json'}")
    return 0
