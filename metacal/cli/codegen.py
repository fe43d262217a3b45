"""``metacal codegen``: write the standalone C library of :mod:`metacal.clib`."""

from __future__ import annotations

from pathlib import Path

from metacal.cli.common import add_out_flags, final_out, saves_config


def add_arguments(p) -> None:
    from metacal.cli.common import LOG_TRACKS, add_model_flags, estimator_names

    p.add_argument("--estimator", default="meta-adapt-fc", help=f"one of {estimator_names()}")
    add_model_flags(p)
    p.add_argument("--gains", type=Path, default=None,
                   help="estimator gains TOML; its dt is the sample time of the whole "
                        "library (estimator, DFBC, MPC) (default: the gains the model carries "
                        "for the estimator and track, else the built-in defaults)")
    p.add_argument("--track", choices=LOG_TRACKS, default="imu",
                   help="measurement track of the vehicle (default: imu)")
    p.add_argument("--vehicle", default="paper")
    p.add_argument("--prefix", default=None,
                   help="prefix of every exported C symbol (default metacal_<estimator>_), so "
                        "libraries of several estimators link into one program")
    add_out_flags(p, "results/codegen")
    p.add_argument("--controller", choices=("dfbc", "mpc"), default="dfbc",
                   help="mpc: add the RTI-NMPC step (metacal.mpc.codegen) beside the DFBC")
    p.add_argument("--precision", choices=("double", "single"), default="double",
                   help="single: casadi_real = float with single-precision math (FPUs without "
                        "double support, e.g. Cortex-M4F/M7)")
    p.add_argument("--target", choices=("host", "cortex-m4", "cortex-m7"), default="host",
                   help="cortex-m4|cortex-m7: also cross-compile with arm-none-eabi-gcc and "
                        "write OUT/<target>.json (code size, static data, worst-case stack "
                        "per entry point; metacal.clib.cortex_m_report)")


@saves_config()
def run(args) -> int:
    from metacal.api.vehicles import certified_gains
    from metacal.api.vehicles import vehicle as load_vehicle
    from metacal.clib import generate
    from metacal.symbolic.estimators import build_estimator

    if args.target != "host":
        from metacal.clib import cross_tool

        cross_tool("gcc")      # fail before writing anything when the toolchain is absent

    params = load_vehicle(args.vehicle)
    gains, source = certified_gains(args.estimator, args.track, args.gains, args.model)
    est = build_estimator(args.estimator, params, args.track, gains,
                          args.model, args.drag_model)   # the gains' dt: the library's period
    mpc = None
    if args.controller == "mpc":
        from metacal.mpc.settings import MPCSettings

        mpc = MPCSettings()
    generate(est, params, args.out, prefix=args.prefix, precision=args.precision, mpc=mpc)
    from metacal.clib import default_prefix

    prefix = args.prefix if args.prefix is not None else default_prefix(args.estimator)
    print(f"C library ({args.precision}, dt = {est.gains.dt} s) for '{args.estimator}' + DFBC"
          f"{' + MPC' if mpc else ''} "
          f"(symbols {prefix}*) -> {final_out(args)} "
          f"(metacal_gen.c/.h, metacal_config.h, example_main.c); gains: {source}")
    if args.target != "host":
        from metacal.clib import cortex_m_report
        from metacal.io import save_json

        rep = cortex_m_report(args.out, args.target)
        save_json(args.out / f"{args.target}.json", rep)
        fw = rep["firmware"]
        print(f"{args.target} ({rep['casadi_real']}): firmware text {fw['text']} B, data "
              f"{fw['data']} B, bss {fw['bss']} B; heap {rep['heap_symbols'] or 'none'}; "
              f"soft-double helpers called {len(rep['soft_double_calls'])} "
              f"(linked, with libm: {len(rep['firmware_soft_double'])})")
        for name, e in rep["entry_points"].items():
            print(f"  {name}: stack {e['stack_bytes']} B, code {e['code_bytes']} B, "
                  f"work {e['work_bytes']} B")
        print(f"-> {final_out(args) / (args.target + '.json')}")
    return 0
