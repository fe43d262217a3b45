"""``metacal bench target``: the flags of :func:`metacal.bench.target.run_target`."""

from __future__ import annotations

from pathlib import Path

from metacal.bench import target as bench
from metacal.cli.common import add_out_flags, final_out, positive_int, saves_config


def add_arguments(p) -> None:
    p.add_argument("--target", choices=("host", *bench.BOARDS), default="cortex-m4",
                   help="the emulated core (the choices of `metacal codegen --target`; host has "
                        "nothing to emulate and is refused)")
    add_out_flags(p, "results/bench/target")
    p.add_argument("--steps", type=positive_int, default=750,
                   help="control steps of the recorded closed loop [750]")
    p.add_argument("--cpi", type=float, default=None,
                   help="assumed cycles per instruction for the implied times [1.5 on the "
                        "M4, 1.0 on the M7]")
    p.add_argument("--model", type=Path, default=None,
                   help="representation artifact dir of meta-adapt-fc (default: the shipped "
                        "model)")


@saves_config()
def run(args) -> int:
    bench.run_target(args.target, args.out, args.steps, args.cpi, model=args.model)
    print(f"-> {final_out(args) / 'results.json'}")
    return 0
