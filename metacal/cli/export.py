"""``metacal export acados|do-mpc --out DIR [--vehicle V] [--model DIR]``: the nominal model
for other MPC stacks.

Writes ``DIR/dynamics.casadi`` (the CasADi Function ``f(x, u, p) -> x_dot`` of
:mod:`metacal.mpc.export`), ``DIR/<target>_model.py`` (a loader that builds an
``AcadosModel`` or a ``do_mpc.model.Model`` from it) and ``DIR/model.json`` (layout, units,
vehicle). With ``--model`` the parameter is ``[z, theta]`` and ``d = Phi(z) theta`` uses the
learned features of that representation artifact. Files are written atomically.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from metacal.api.vehicles import vehicle
from metacal.cli.common import add_out_flags, saves_config
from metacal.io import atomic_path, save_json, save_text
from metacal.mpc import export


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", choices=export.TARGETS)
    add_out_flags(p, "results/export")
    p.add_argument("--vehicle", default="paper", help="preset or vehicle TOML [paper]")
    p.add_argument("--model", type=Path, default=None,
                   help="representation artifact: export d = Phi(z) theta (default: none, the "
                        "parameter is d)")


@saves_config()
def run(args) -> int:
    params = vehicle(args.vehicle)
    rep = None
    if args.model is not None:
        from metacal.symbolic.representation import load_representation

        rep = load_representation(args.model)
    fn = export.dynamics_function(params, rep)
    with atomic_path(args.out / "dynamics.casadi") as tmp:
        fn.save(str(tmp))
    loader = args.out / f"{args.target.replace('-', '_')}_model.py"
    save_text(loader, export.loader_source(args.target, fn, rep))
    p_layout = (["d (3) m/s^2 world"] if rep is None else
                [f"z ({rep.n_z}) window of {', '.join(rep.signals)}",
                 f"theta ({rep.n_theta}) m/s^2"])
    save_json(args.out / "model.json", {
        "target": args.target, "function": fn.name(),
        "x": "p (3) m, v (3) m/s, q (4) wxyz body->world, omega (3) rad/s body",
        "u": "rotor thrusts (4) N", "p": p_layout, "vehicle": params.to_dict(),
        "model": None if args.model is None else str(args.model)})
    print(f"-> {loader}")
    return 0
