"""The ``metacal`` command line (DESIGN.md section 6).

Each subcommand lives in the module of the package it belongs to, which exposes
``add_arguments(parser)`` and ``run(args) -> int``; this file only dispatches. Bad input
(:class:`metacal.MetacalError`, a missing or unreadable file) prints one line
``metacal <command>: error: ...`` and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from metacal import MetacalError, __version__

# name -> (module, one-line help). Modules are imported only when their command runs,
# so ``metacal simulate`` never imports torch.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("metacal.sim.demo", "the main job: Table I, push-rod forces, report (shipped model)"),
    "simulate": ("metacal.sim.cli_simulate", "closed-loop simulation of one scenario"),
    "estimate": ("metacal.sim.cli_estimate", "run an estimator over a flight log"),
    "codegen": ("metacal.symbolic.cli_codegen", "C library of estimator + representation + DFBC"),
    "bench": ("metacal.sim.cli_bench", "benchmarks: print figures, write results.json"),
    "datagen": ("metacal.sim.cli_datagen", "domain-randomized training data -> dataset .npz"),
    "train": ("metacal.training.cli_train", "meta-learn the representation -> artifact dir"),
    "evaluate": ("metacal.training.cli_evaluate", "offline query MSE vs trivial predictors"),
    "verify": ("metacal.symbolic.cli_verify", "certify estimator gains (Lyapunov/LMI)"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="metacal", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"metacal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except MetacalError as exc:
        print(f"metacal {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"metacal {args.command}: error: {exc.strerror}: {exc.filename}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"metacal {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
