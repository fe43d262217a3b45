"""``metacal bench datagen``: the flags of :func:`metacal.bench.datagen.bench_datagen`."""

from __future__ import annotations

from metacal.bench import datagen as bench
from metacal.cli.common import add_out_flags, positive_int, saves_config


def add_arguments(p) -> None:
    from metacal.sim.datagen import PRESETS

    p.add_argument("--preset", default="meta-learn", choices=tuple(PRESETS),
                   help="datagen preset (default: meta-learn; payload and wind need MuJoCo)")
    p.add_argument("--rollouts", type=positive_int, default=None,
                   help="rollouts (>= 1; default: the preset's)")
    p.add_argument("--cold", action="store_true",
                   help="compile into a fresh, empty cache (measures C compilation too)")
    add_out_flags(p, "results/bench/datagen")


@saves_config()
def run(args) -> int:
    bench.bench_datagen(preset=args.preset, rollouts=args.rollouts, cold=args.cold,
                        out=args.out)
    return 0
