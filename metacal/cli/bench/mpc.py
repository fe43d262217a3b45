"""``metacal bench mpc``: the flags of :func:`metacal.bench.mpc.bench_mpc`."""

from __future__ import annotations

from metacal.bench import mpc as bench
from metacal.cli.common import add_out_flags, positive_int, saves_config
from metacal.mpc.settings import QP_SOLVERS


def add_arguments(p) -> None:
    add_out_flags(p, "results/bench/mpc")
    p.add_argument("--no-ipopt", action="store_true", help="skip the ipopt closed loop")
    p.add_argument("--solvers", help=f"comma-separated subset of {','.join(QP_SOLVERS)} "
                                     "[every available one]")
    p.add_argument("--repeat", type=positive_int, default=1, help="closed loops per solver [1]")
    p.add_argument("--c-step", action="store_true",
                   help="also time the generated C MPC step (metacal.mpc.codegen), double and "
                        "single precision, in the loop -> c_step.json")


@saves_config()
def run(args) -> int:
    solvers = [n.strip() for n in args.solvers.split(",") if n.strip()] if args.solvers else None
    bench.bench_mpc(solvers=solvers, repeat=args.repeat, ipopt=not args.no_ipopt,
                    c_step=args.c_step, out=args.out)
    return 0
