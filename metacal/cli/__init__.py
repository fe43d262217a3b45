"""The ``metacal`` command line (see ``docs/cli.md``).

Each subcommand is a module of :mod:`metacal.cli` exposing ``add_arguments(parser)`` and
``run(args) -> int``; a module with a ``SUBCOMMANDS`` table (``bench``) dispatches one level
further. A subcommand's module is imported only when that subcommand runs, so a broken or
heavy module (torch, mujoco) never affects ``metacal --help`` or the other commands. Bad input
(:class:`metacal.MetacalError`, a missing or unreadable file) prints one line
``metacal <command>: error: ...`` and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from metacal import MetacalError, __version__

# name -> (module, one-line help). Modules are imported only when their command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("metacal.cli.demo", "the main job: Table I, push-rod forces, report (shipped model)"),
    "simulate": ("metacal.cli.simulate", "closed-loop simulation of one scenario"),
    "estimate": ("metacal.cli.estimate", "run an estimator over a flight log"),
    "codegen": ("metacal.cli.codegen", "C library of estimator + representation + DFBC"),
    "bench": ("metacal.cli.bench", "benchmarks: print figures, write results.json"),
    "datagen": ("metacal.cli.datagen", "domain-randomized training data -> dataset .npz"),
    "train": ("metacal.cli.train", "meta-learn the representation -> artifact dir"),
    "evaluate": ("metacal.cli.evaluate", "offline query MSE vs trivial predictors"),
    "verify": ("metacal.cli.verify", "certify estimator gains (Lyapunov/LMI)"),
    "log": ("metacal.cli.log", "flight-log summary: duration, rates, gaps, plausibility"),
    "import": ("metacal.cli.import_", "convert a ULog or CSV flight record to a flight log"),
    "calibrate": ("metacal.cli.calibrate", "fit the thrust map and command delay from logs"),
    "tune": ("metacal.cli.tune", "tune estimator gains on flight logs (certified only)"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _first_positional(argv: list[str]) -> str | None:
    return next((a for a in argv if not a.startswith("-")), None)


def add_subcommands(parser: argparse.ArgumentParser, table: dict[str, tuple[str, str]],
                    argv: list[str], dest: str) -> None:
    """Add the subcommands of ``table`` to ``parser``; only the one named first in ``argv``
    imports its module and gets its arguments (recursively for a module with
    ``SUBCOMMANDS``)."""
    sub = parser.add_subparsers(dest=dest, metavar=dest.upper(), parser_class=_Parser)
    chosen = _first_positional(argv)
    for name, (module, help_text) in table.items():
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        p.set_defaults(_module=module)
        if name != chosen:
            continue
        mod = importlib.import_module(module)
        rest = argv[argv.index(name) + 1:]
        if hasattr(mod, "SUBCOMMANDS"):
            add_subcommands(p, mod.SUBCOMMANDS, rest, "target")
        else:
            mod.add_arguments(p)


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The top-level parser, with the arguments of the subcommand named in ``argv``."""
    parser = _Parser(prog="metacal", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"metacal {__version__}")
    add_subcommands(parser, COMMANDS, list(argv or []), "command")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    if getattr(args, "target", "") is None:
        parser.exit(2, f"metacal {args.command}: error: choose a target\n")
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
