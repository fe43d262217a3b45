"""Argument types and loaders shared by the ``metacal`` subcommands (vehicle, gains,
controller): one place, so that a flag means the same thing in every command."""

from __future__ import annotations

import argparse
import functools
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.sim.runner import RunConfig
from metacal.symbolic.params import PRESETS, QuadParams, preset

_logger = logging.getLogger("metacal")

CONTROLLERS = ("dfbc", "mpc")
PLANTS = ("casadi", "mujoco")
# ``--sensing``: a command that simulates offers every track of metacal.symbolic.measurement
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


def load_vehicle(spec: str) -> QuadParams:
    if spec in PRESETS:
        return preset(spec)
    path = Path(spec)
    if path.suffix != ".toml":
        raise MetacalError(f"--vehicle must be a preset ({', '.join(PRESETS)}) or a .toml file")
    return QuadParams.load_toml(path)


def load_gains(path, period: float | None = None):
    """The gains file ``path`` (None: None). With ``period`` (the loop period, s) a file whose
    ``dt`` differs is refused (:func:`metacal.symbolic.gains.check_period`)."""
    if path is None:
        return None
    from metacal.symbolic.gains import Gains, check_period

    gains = Gains.load_toml(path)
    if period is not None:
        check_period(gains, period)
    return gains


def build_controller(name: str, params: QuadParams, cfg: RunConfig, trajectory=None):
    if name == "dfbc":
        from metacal.mpc.dfbc import DFBC

        return DFBC(params, cfg.dt_inner)
    if name == "mpc":  # RTI-NMPC with the DFBC as hot-standby fallback (metacal.mpc.mpc)
        from metacal.mpc.dfbc import DFBC
        from metacal.mpc.mpc import BatchMPC

        return BatchMPC(params, trajectory=trajectory, fallback=DFBC(params, cfg.dt_inner))
    raise MetacalError(f"unknown controller {name!r}")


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


def progress(message: str) -> None:
    """A progress or log line: the ``metacal`` logger (stderr; ``-q`` silences it). Results go
    to stdout with ``print``."""
    _logger.info(message)


def show_progress(args: argparse.Namespace | None = None) -> bool:
    """Whether progress bars (tqdm, on stderr) are shown: the ``metacal`` logger is at INFO
    (no ``-q``) and the command's ``--no-progress`` (if any) is not given."""
    return _logger.isEnabledFor(logging.INFO) and not getattr(args, "no_progress", False)
