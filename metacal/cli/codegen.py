"""``metacal codegen``: write the standalone C library of :mod:`metacal.clib`."""

from __future__ import annotations

from pathlib import Path

from metacal.cli.common import saves_config


def add_arguments(p) -> None:
    from metacal.cli.common import LOG_TRACKS, add_model_flags, estimator_names

    p.add_argument("--estimator", default="meta-adapt-fc", help=f"one of {estimator_names()}")
    add_model_flags(p)
    p.add_argument("--gains", type=Path, default=None,
                   help="estimator gains TOML (default: the built-in defaults)")
    p.add_argument("--sensing", choices=LOG_TRACKS, default="imu",
                   help="measurement track of the vehicle (default: imu)")
    p.add_argument("--vehicle", default="paper")
    p.add_argument("--prefix", default=None,
                   help="prefix of every exported C symbol (default metacal_<estimator>_), so "
                        "libraries of several estimators link into one program")
    p.add_argument("--out", type=Path, default=Path("results/codegen"))
    p.add_argument("--controller", choices=("dfbc", "mpc"), default="dfbc",
                   help="mpc: add the RTI-NMPC step (metacal.mpc.codegen) beside the DFBC")


@saves_config()
def run(args) -> int:
    from metacal.cli.common import load_gains, load_vehicle
    from metacal.clib import generate
    from metacal.io import check_output_dir
    from metacal.symbolic.estimators import build_estimator
    from metacal.symbolic.gains import DEFAULT_PERIOD as LOOP_PERIOD  # the library's loop

    check_output_dir(args.out)

    params = load_vehicle(args.vehicle)
    est = build_estimator(args.estimator, params, args.sensing, load_gains(args.gains),
                          args.model, args.drag_model, period=LOOP_PERIOD)
    extra = []
    if args.controller == "mpc":
        from metacal.mpc.codegen import mpc_c_functions

        extra = mpc_c_functions(params)
    generate(est, params, args.out, extra_functions=extra, prefix=args.prefix)
    from metacal.clib import default_prefix

    prefix = args.prefix if args.prefix is not None else default_prefix(args.estimator)
    print(f"C library for '{args.estimator}' + DFBC{' + MPC' if extra else ''} "
          f"(symbols {prefix}*) -> {args.out} "
          f"(metacal_gen.c/.h, metacal_config.h, example_main.c)")
    return 0
