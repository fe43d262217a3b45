"""Argument types and flags shared by the ``metacal`` subcommands: one place, so that a flag
means the same thing in every command. What the commands call lives in :mod:`metacal.api`
(vehicles, gains, controllers, logs) and :mod:`metacal.bench`."""

from __future__ import annotations

import argparse
import functools
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.api.progress import LOGGER

PLANTS = ("casadi", "mujoco")
# ``--track``: a command that simulates offers every track of metacal.symbolic.measurement
# (``ideal`` = the true disturbance-free measurement); one that reads a recorded log (or builds
# code for a real vehicle) offers the tracks a real vehicle has
LOG_TRACKS = ("imu", "velocity")


def estimator_names(benchmark: bool = False) -> str:
    """The estimator names of the registry (:mod:`metacal.symbolic.registry`), for a help text
    (``benchmark``: only the benchmark methods)."""
    from metacal.symbolic import registry

    return ", ".join(registry.BENCHMARK_METHODS if benchmark else registry.NAMES)


def add_model_flags(p: argparse.ArgumentParser) -> None:
    """``--model`` and ``--drag-model``: the learned artifacts the estimators load."""
    p.add_argument("--model", type=Path, default=None,
                   help="representation artifact dir of the meta-* estimators "
                        "(default: the shipped model)")
    p.add_argument("--drag-model", type=Path, default=None,
                   help="drag-model artifact dir of vanilla-nn (default: the shipped model)")


def positive_float(text: str) -> float:
    """A finite positive number (argparse type)."""
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not val > 0 or not np.isfinite(val):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return val


def nonneg_int(text: str) -> int:
    """An integer >= 0 (argparse type)."""
    try:
        val = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if val < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {val}")
    return val


def positive_int(text: str) -> int:
    """A count of at least 1 (argparse type)."""
    val = nonneg_int(text)
    if val < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {val}")
    return val


def _out_dir(args) -> tuple[Path, str]:
    return Path(args.out), "config.toml"


def saves_config(where: Callable[[argparse.Namespace], tuple[Path, str]] = _out_dir):
    """Decorate a command's ``run(args)``: after a successful run (exit code 0) the resolved
    settings are written with :func:`metacal.cli.save_config` to ``where(args)`` (default
    ``--out``/config.toml), so that ``metacal CMD --config that-file`` repeats the run."""
    def decorate(run):
        @functools.wraps(run)
        def wrapper(args: argparse.Namespace) -> int:
            code = run(args)
            if not code:
                from metacal.cli import save_config

                save_config(args, *where(args))
            return code
        return wrapper
    return decorate


def beside_file(args: argparse.Namespace) -> tuple[Path, str]:
    """``where`` of :func:`saves_config` for a single-file ``--out``: ``OUT.config.toml``."""
    out = Path(args.out)
    return out.parent, f"{out.stem}.config.toml"


def show_progress(args: argparse.Namespace | None = None) -> bool:
    """Whether progress bars (tqdm, on stderr) are shown: the ``metacal`` logger is at INFO
    (no ``-q``) and the command's ``--no-progress`` (if any) is not given."""
    return LOGGER.isEnabledFor(logging.INFO) and not getattr(args, "no_progress", False)


def add_backend_flags(p: argparse.ArgumentParser, what: str = "the shards") -> None:
    """``--backend local|ray``, ``--workers N`` (processes / Ray CPUs) and ``--address ADDR``
    (a Ray cluster) on the argparse parser ``p`` (:mod:`metacal.backend`)."""
    from metacal.backend import BACKENDS

    p.add_argument("--backend", default="local", choices=BACKENDS,
                   help=f"where {what} run (the results do not depend on it)")
    p.add_argument("--workers", type=positive_int, default=1,
                   help="processes (local) or CPUs of a local Ray (default 1)")
    p.add_argument("--address", default=None,
                   help="Ray cluster address, e.g. auto or ray://HOST:10001 (--backend ray)")


def add_out_flags(p: argparse.ArgumentParser, default: str, what: str = "output directory"
                  ) -> None:
    """``--out DIR`` (default ``default``) and ``--force``: a default output directory that
    already holds results is refused unless ``--force`` is given (:func:`check_out`)."""
    p.add_argument("--out", type=Path, default=None,
                   help=f"{what} (default: {default}; if it holds results already, the run "
                        "is refused without --force)")
    p.add_argument("--force", action="store_true",
                   help="replace the results of an earlier run in the default --out")
    p.set_defaults(_out_default=default)


def check_out(args: argparse.Namespace) -> Path:
    """Resolve ``--out`` of :func:`add_out_flags`: the default when not given, refused (one
    line) when that default directory already holds results and ``--force`` is not given."""
    from metacal.io import check_output_dir

    if args.out is None:
        args.out = Path(args._out_default)
        if args.out.is_dir() and any(args.out.iterdir()) and not args.force:
            raise MetacalError(f"{args.out} holds the results of an earlier run: pass --force "
                               f"to replace them, or --out DIR")
    return check_output_dir(args.out)


def add_log_arguments(p) -> None:
    """The flags every command that reads flight logs shares."""
    p.add_argument("--calibration", type=Path, default=None,
                   help="thrust-map file (metacal calibrate) for logs with throttle only "
                        "(default: none)")
    p.add_argument("--rate", type=positive_float, default=None,
                   help="resampling rate of the logs, Hz (default: a uniform log as it is, "
                        "else its median rate)")
    p.add_argument("--no-checks", action="store_true",
                   help="skip the unit and quaternion-order plausibility checks")
