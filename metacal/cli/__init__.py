"""The ``metacal`` command line (see ``docs/cli.md``).

Each subcommand is a module of :mod:`metacal.cli` exposing ``add_arguments(parser)`` and
``run(args) -> int``; a module with a ``SUBCOMMANDS`` table (``bench``) dispatches one level
further. A subcommand's module is imported only when that subcommand runs, so a broken or
heavy module (torch, mujoco) never affects ``metacal --help`` or the other commands.

Conventions applied here for every subcommand:

- Bad input (:class:`metacal.MetacalError`, a missing or unreadable file) prints one line
  ``metacal <command>: error: ...`` and exits 2; so does a command that needs an optional
  dependency the install lacks (naming the extra to install).
- Results go to stdout; progress and log messages go to stderr through :mod:`logging`
  (logger ``metacal``), at INFO by default, ``-q`` for warnings only, ``-v`` for debug.
- ``--config FILE.toml`` on every command: its keys are the command's flag names (the
  ``dest``, e.g. ``drag_model`` for ``--drag-model``), its values replace the defaults and
  flags given on the command line win; an unknown key is refused in one line.
  :func:`save_config` writes the resolved configuration beside a command's results, so
  ``metacal CMD --config OUT/config.toml`` repeats the run.
- Every flag's help shows its default; a closed stdout (``metacal verify --json | head``)
  ends the command quietly.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from pathlib import Path
from typing import Any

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
    "export": ("metacal.cli.export", "nominal model for acados / do-mpc"),
    "log": ("metacal.cli.log", "flight-log summary: duration, rates, gaps, plausibility"),
    "import": ("metacal.cli.import_", "convert a ULog or CSV flight record to a flight log"),
    "calibrate": ("metacal.cli.calibrate", "fit the thrust map and command delay from logs"),
    "tune": ("metacal.cli.tune", "tune estimator gains on flight logs (certified only)"),
    "docs": ("metacal.cli.docs", "the documentation pages of this install (list, print)"),
}

# optional dependency (top-level module) -> the extra of pyproject.toml that installs it
EXTRAS: dict[str, str] = {"torch": "train", "mujoco": "mujoco", "ray": "ray",
                          "mkdocs": "docs"}

# argparse dests that are not settings of a run (never read from or saved to a config)
_NOT_SETTINGS = {"help", "version", "config", "verbose", "quiet", "command", "target", "_module"}

_logger = logging.getLogger("metacal")
_NO_HELP = "(default: %(default)s)"   # help given to flags declared without one


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows every flag's default: appended as ``(default: X)`` unless the help text already
    states one (``(required)`` for a required flag)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.required:
            return f"{'' if text == _NO_HELP else text} (required)".strip()
        if text == _NO_HELP:
            return "" if action.default is argparse.SUPPRESS else text
        if "default" in text.lower() or action.default is argparse.SUPPRESS:
            return text
        return super()._get_help_string(action)


def _document_defaults(parser: argparse.ArgumentParser) -> None:
    """Give flags without help a help text, so that the formatter prints their default."""
    for action in parser._actions:
        if action.option_strings and action.help is None:
            action.help = _NO_HELP


def _add_common_flags(p: argparse.ArgumentParser, top: bool) -> None:
    """-v/-q (and --config on a command) unless the command declares them itself."""
    default = 0 if top else argparse.SUPPRESS
    flags = [(("-v", "--verbose"), dict(action="count", default=default,
                                        help="more log output on stderr (-v: debug)")),
             (("-q", "--quiet"), dict(action="count", default=default,
                                      help="less log output on stderr (-q: warnings only, "
                                           "-qq: errors only)"))]
    if not top:
        flags.append((("--config",), dict(type=Path, metavar="FILE.toml", default=None,
                                          help="settings file: keys are this command's flag "
                                               "names")))
    for names, kwargs in flags:
        if not set(names) & set(p._option_string_actions):
            p.add_argument(*names, **kwargs)


def _first_positional(argv: list[str]) -> str | None:
    return next((a for a in argv if not a.startswith("-")), None)


def add_subcommands(parser: argparse.ArgumentParser, table: dict[str, tuple[str, str]],
                    argv: list[str], dest: str) -> argparse.ArgumentParser | None:
    """Add the subcommands of ``table`` to ``parser``; only the one named first in ``argv``
    imports its module and gets its arguments (recursively for a module with
    ``SUBCOMMANDS``). Returns the parser of the chosen leaf command (None if none)."""
    sub = parser.add_subparsers(dest=dest, metavar=dest.upper(), parser_class=_Parser)
    chosen = _first_positional(argv)
    leaf = None
    for name, (module, help_text) in table.items():
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=HelpFormatter)
        p.set_defaults(_module=module)
        if name != chosen:
            continue
        mod = importlib.import_module(module)
        rest = argv[argv.index(name) + 1:]
        if hasattr(mod, "SUBCOMMANDS"):
            leaf = add_subcommands(p, mod.SUBCOMMANDS, rest, "target")
        else:
            mod.add_arguments(p)
            _add_common_flags(p, top=False)
            _document_defaults(p)
            leaf = p
    return leaf


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The top-level parser, with the arguments of the subcommand named in ``argv``."""
    return _build(list(argv or []))[0]


def _build(argv: list[str]) -> tuple[argparse.ArgumentParser, argparse.ArgumentParser | None]:
    parser = _Parser(prog="metacal", formatter_class=HelpFormatter,
                     description="Learn, verify and deploy disturbance estimators and trackers "
                                 "for quadrotors (reference: `metacal docs cli`).",
                     epilog="Every command takes -q/-v and --config FILE.toml; "
                            "`metacal COMMAND --help` lists its flags and their defaults.")
    parser.add_argument("--version", action="version", version=f"metacal {__version__}")
    _add_common_flags(parser, top=True)
    leaf = add_subcommands(parser, COMMANDS, argv, "command")
    return parser, leaf


def settings(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """The configurable flags of a command's parser: dest -> action."""
    return {a.dest: a for a in parser._actions
            if a.option_strings and a.dest not in _NOT_SETTINGS}


def _config_path(argv: list[str]) -> str | None:
    for i, arg in enumerate(argv):
        if arg == "--config" and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith("--config="):
            return arg.split("=", 1)[1]
    return None


def _convert(action: argparse.Action, key: str, value: Any) -> Any:
    """A TOML value as the flag would have parsed it; a wrong kind is a MetacalError."""
    def one(v):
        if isinstance(v, (dict, list)):
            raise MetacalError(f"config key {key!r}: expected a single value, got {v!r}")
        if not isinstance(v, bool):   # as argparse would: the flag's type applied to the text
            try:
                v = (action.type or str)(str(v))
            except (argparse.ArgumentTypeError, TypeError, ValueError) as exc:
                raise MetacalError(f"config key {key!r}: {exc}") from None
        if action.choices is not None and v not in action.choices:
            raise MetacalError(f"config key {key!r}: {v!r} is not one of "
                               f"{', '.join(map(str, action.choices))}")
        return v

    if action.nargs == 0:   # store_true / store_false / store_const
        if not isinstance(value, bool):
            raise MetacalError(f"config key {key!r}: expected true or false, got {value!r}")
        return value
    if action.nargs not in (None, "?"):
        values = value if isinstance(value, list) else [value]
        if isinstance(action.nargs, int) and len(values) != action.nargs:
            raise MetacalError(f"config key {key!r}: expected {action.nargs} values, "
                               f"got {len(values)}")
        return [one(v) for v in values]
    return one(value)


def apply_config(parser: argparse.ArgumentParser, path: str | Path) -> dict[str, Any]:
    """Read ``path`` (TOML) and make its values the defaults of ``parser``'s flags (a flag
    given on the command line still wins). Unknown keys are refused in one line."""
    from metacal.io import read_toml

    data = read_toml(path, "config file")
    known = settings(parser)
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise MetacalError(f"{path}: unknown key(s) {', '.join(unknown)} "
                           f"(known: {', '.join(sorted(known))})")
    values = {key: _convert(known[key], key, value) for key, value in data.items()}
    for key, value in values.items():
        known[key].required = False
        if known[key].nargs == 0:   # store_true: its default is what the config says
            known[key].default = value
    parser.set_defaults(**values)
    return values


def save_config(args: argparse.Namespace, out_dir: str | Path,
                name: str = "config.toml") -> Path:
    """Write the resolved settings of a run (every flag's final value; unset ones omitted) to
    ``out_dir/name`` atomically, so that ``metacal CMD --config out_dir/name`` repeats it."""
    from metacal.io import save_toml

    def plain(v):
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if hasattr(v, "item"):   # numpy scalar
            return v.item()
        return v

    data = {k: plain(v) for k, v in sorted(vars(args).items())
            if k not in _NOT_SETTINGS and not k.startswith("_") and v is not None}
    if "_out_final" in vars(args):   # built aside by cli.common.build_out: the final --out
        data["out"] = str(args._out_final)
    path = Path(out_dir) / name
    save_toml(path, data)
    return path


def _setup_logging(args: argparse.Namespace) -> None:
    level = logging.INFO + 10 * (getattr(args, "quiet", 0) - getattr(args, "verbose", 0))
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    _logger.handlers[:] = [handler]
    _logger.setLevel(max(logging.DEBUG, min(level, logging.CRITICAL)))
    _logger.propagate = False


def _missing_extra(exc: ModuleNotFoundError) -> str | None:
    top = (exc.name or "").split(".")[0]
    if top in EXTRAS:
        return (f"needs {top}, which this install lacks: "
                f"pip install 'metacal[{EXTRAS[top]}]'")
    return None


def main(argv: list[str] | None = None) -> int:
    """Run ``metacal`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = _first_positional(argv) or ""
    try:
        try:
            parser, leaf = _build(argv)
            config = _config_path(argv)
            if config is not None and leaf is not None:
                apply_config(leaf, config)
            args = parser.parse_args(argv)
            if not args.command:
                parser.print_help()
                return 2
            if getattr(args, "target", "") is None:
                parser.exit(2, f"metacal {args.command}: error: choose a target\n")
            _setup_logging(args)
            run = importlib.import_module(args._module).run
            if hasattr(args, "_out_default"):   # declared by cli.common.add_out_flags
                from metacal.cli.common import build_out, check_out

                check_out(args)
                code = int(build_out(args, run) or 0)
            else:
                code = int(run(args) or 0)
            sys.stdout.flush()
            return code
        except MetacalError as exc:
            print(f"metacal {command}: error: {exc}", file=sys.stderr)
            return 2
        except ModuleNotFoundError as exc:
            why = _missing_extra(exc)
            if why is None:
                raise
            print(f"metacal {command}: error: {why}", file=sys.stderr)
            return 2
        except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
            print(f"metacal {command}: error: {exc.strerror}: {exc.filename}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"metacal {command}: interrupted", file=sys.stderr)
            return 130
    except BrokenPipeError:
        # the reader of stdout went away (e.g. `| head`): stop quietly, and point stdout at
        # /dev/null so the interpreter's final flush does not fail again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
