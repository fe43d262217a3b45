"""Flags and set-up shared by the Monte-Carlo estimator benchmarks (``table1``, ``push``,
``scenarios``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from metacal import MetacalError
from metacal.api.vehicles import vehicle
from metacal.bench.common import TUNING_SEED0, Models, parse_methods
from metacal.cli.common import (
    add_backend_flags,
    add_model_flags,
    add_out_flags,
    estimator_names,
    positive_float,
    positive_int,
)


def add_monte_carlo_flags(p, out: str, duration: float | None, duration_help: str = "s",
                          tuning_help: str | None = None) -> None:
    """The flags every Monte-Carlo estimator benchmark shares, with one meaning each:
    ``--seeds`` (count), ``--tuning-seeds``, ``--duration``, ``--grid``, ``--methods``, the
    model flags, ``--vehicle``, ``--out`` (default ``out``) with ``--force``, and the backend
    flags (the tuning and evaluation batches sharded by seed, :mod:`metacal.bench.distributed`)."""
    p.add_argument("--seeds", type=positive_int, default=10,
                   help="number of evaluation seeds: seeds 0..K-1 (default 10)")
    p.add_argument("--tuning-seeds", type=positive_int, default=2,
                   help=tuning_help or f"tuning seeds (from {TUNING_SEED0}; default 2)")
    p.add_argument("--duration", type=positive_float, default=duration, help=duration_help)
    p.add_argument("--grid", default="full", choices=("full", "coarse"))
    p.add_argument("--methods", default=None,
                   help=f"comma-separated subset of {estimator_names(benchmark=True)} "
                        "(default: all)")
    add_model_flags(p)
    p.add_argument("--vehicle", default="paper", help="preset or vehicle TOML (default: paper)")
    add_out_flags(p, out)
    add_backend_flags(p, "the tuning and evaluation batches")


def setup(args: argparse.Namespace) -> tuple:
    """``(params, models, methods)`` of a benchmark command: the vehicle, the learned models
    (``--model``, ``--drag-model``) and the methods (``--methods``), every method able to run
    (:meth:`metacal.bench.common.Models.require`)."""
    from metacal.io import check_output_dir

    check_output_dir(args.out)
    params = vehicle(args.vehicle)
    methods = parse_methods(args.methods)
    models = Models.load(params, args.model, args.drag_model)
    models.require(methods)
    for given, kind in ((args.model, "representation"), (args.drag_model, "drag")):
        if given is not None and kind in models.errors:   # asked for by name: must load
            raise MetacalError(models.errors[kind])
    return params, models, methods


def finish(markdown: str, out: Path, res: dict) -> int:
    """Print a benchmark's table and where it went; exit code 0."""
    print()
    print(markdown)
    print(f"-> {out} ({res['wall_time_s']:.1f} s)")
    return 0
