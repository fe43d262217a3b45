"""``metacal bench train``: the flags of :func:`metacal.bench.train.bench_train`."""

from __future__ import annotations

from metacal.bench import train as bench
from metacal.cli.common import add_out_flags, nonneg_int, saves_config


def add_arguments(p) -> None:
    p.add_argument("--epochs", type=nonneg_int, default=8,
                   help="epochs per model (default 8; bounded run time)")
    p.add_argument("--histories", default=",".join(map(str, bench.HISTORIES)))
    p.add_argument("--supports", default=",".join(map(str, bench.SUPPORTS)))
    p.add_argument("--train-rollouts", type=nonneg_int, default=500)
    add_out_flags(p, "results/bench/train")


@saves_config()
def run(args) -> int:
    bench.bench_train(epochs=args.epochs, histories=_ints(args.histories),
                      supports=_ints(args.supports), train_rollouts=args.train_rollouts,
                      out=args.out)
    return 0


def _ints(text: str) -> tuple:
    from metacal import MetacalError

    try:
        vals = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise MetacalError(f"not a list of integers: {text!r}") from None
    if not vals:
        raise MetacalError("empty list")
    return vals
