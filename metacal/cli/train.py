"""``metacal train``: meta-learn the representation (or, with ``--drag``, the vanilla-nn drag
model) from a dataset and write the artifact directory (docs/formats.md).

With ``--logs`` the datasets cut from the logs are written to ``OUT/data/{train,val}.npz``
(everything under ``--out``), the labels use ``--vehicle`` (else the logs' embedded vehicle,
:func:`metacal.api.logs.log_vehicle`), and the model's validation query MSE against ``hold``
and ``mean-n`` is printed and recorded in ``OUT/validation.json``, with a warning line on
stderr when the model loses to either."""

from __future__ import annotations

import argparse
from argparse import BooleanOptionalAction
from pathlib import Path

from metacal.cli.common import (
    LOG_TRACKS,
    add_log_arguments,
    nonneg_int,
    positive_float,
    saves_config,
    show_progress,
)
from metacal.training.logs import LOG_RECIPE  # the defaults of `train --logs`


def _ints(text: str) -> tuple:
    try:
        vals = tuple(int(v) for v in text.split(",") if v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of integers: {text!r}"
                                         ) from None
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"sizes must be >= 1, got {text!r}")
    return vals




def add_arguments(p) -> None:
    p.add_argument("--data", type=Path, default=None,
                   help="training dataset .npz (one of --data or --logs)")
    p.add_argument("--logs", type=Path, nargs="+", default=None,
                   help="train on flight logs instead of --data (tasks: chunks of flights)")
    p.add_argument("--val-logs", type=Path, nargs="+", default=None,
                   help="validation flight logs (default: every fifth of --logs)")
    p.add_argument("--vehicle", default=None,
                   help="logs: vehicle preset or TOML of the labels (mass from the logs; "
                        "default: the logs' embedded vehicle, else paper; a conflict with it "
                        "is an error)")
    p.add_argument("--track", choices=LOG_TRACKS, default=None,
                   help="logs: support-label track (default imu when every log has accel)")
    p.add_argument("--labels", choices=("auto", "d_true", "d_ref"), default="auto",
                   help="logs: query labels (auto: d_true when every log has it)")
    p.add_argument("--chunk", type=nonneg_int, default=250, help="logs: task length, samples")
    p.add_argument("--val", type=Path, default=None,
                   help="validation dataset .npz (default: 10 %% of the training rollouts)")
    p.add_argument("--history", type=nonneg_int, default=None,
                   help="window M (default 3; with --logs 10)")
    p.add_argument("--support", type=nonneg_int, default=10, help="support N (default 10)")
    p.add_argument("--horizon", type=nonneg_int, default=0, help="query horizon H (default 0)")
    p.add_argument("--epochs", type=nonneg_int, default=None,
                   help="training epochs (default: the training configuration's; with --logs "
                        "200, early stopping ends sooner)")
    p.add_argument("--seed", type=nonneg_int, default=0)
    from metacal.symbolic.representation import SIGNALS

    p.add_argument("--signals", default=None,
                   help=f"comma-separated input signals: {', '.join(SIGNALS)} (default v; with "
                        f"--logs {','.join(LOG_RECIPE['signals'])})")
    p.add_argument("--hidden", type=_ints, default=None,
                   help="hidden sizes, e.g. 32,32 (default: the training configuration's)")
    p.add_argument("--k", type=nonneg_int, default=None,
                   help="basis size, including the constant feature if any (default 3; with "
                        "--logs 10)")
    p.add_argument("--constant-feature", action=BooleanOptionalAction, default=None,
                   help="append a constant 1 to the learned features (default off; with "
                        "--logs on)")
    p.add_argument("--per-axis", action=BooleanOptionalAction, default=None,
                   help="one encoder shared by the three axes, fed each axis' window "
                        "(per-axis world signals only: p, v, thrust_acc, d_meas_prev; "
                        "k - constant a multiple of 3; default off; with --logs on)")
    p.add_argument("--linear", type=nonneg_int, default=None,
                   help="features linear in the normalized window beside the network's, per "
                        "axis with --per-axis, counted in --k (default 0; with --logs "
                        f"{LOG_RECIPE.get('linear', 0)})")
    p.add_argument("--physics", default=None,
                   help="comma-separated physics feature groups beside the network's, counted "
                        "in --k: drag (rotor-plane velocity, 3), rotor (its product with the "
                        "thrust, 3), thrust (1); none for no group (needs the signals v and "
                        "thrust_acc; default none; with --logs "
                        f"{','.join(LOG_RECIPE.get('physics', ())) or 'none'})")
    p.add_argument("--centered", action=BooleanOptionalAction, default=None,
                   help="feed the network the window minus its time mean (the linear block "
                        "keeps the level; default off; with --logs "
                        f"{'on' if LOG_RECIPE.get('centered') else 'off'})")
    p.add_argument("--offset", type=float, default=None,
                   help="training augmentation: a random constant force per task, standard "
                        "deviation this times the labels' RMS (default 0; with --logs "
                        f"{LOG_RECIPE.get('offset', 0)})")
    p.add_argument("--prior", action=BooleanOptionalAction, default=None,
                   help="learn a prior theta0 that the base learner and the online laws pull "
                        "toward, instead of 0 (default off; with --logs on)")
    p.add_argument("--loss", default="l1", choices=("l1", "mse"))
    p.add_argument("--lam", type=positive_float, default=None,
                   help="ridge lambda of the base learner (default 0.01; with --logs 1; with "
                        "a prior the starting value of the learned one)")
    p.add_argument("--lr", type=positive_float, default=None,
                   help="learning rate (default: the training configuration's)")
    p.add_argument("--stride", type=nonneg_int, default=2, help="segment stride (default 2)")
    p.add_argument("--resume", action="store_true",
                   help="continue from OUT/checkpoint.pt (refused when there is none)")
    p.add_argument("--drag", action="store_true",
                   help="train the state->disturbance drag model (vanilla-nn) instead")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar on stderr (also off with -q)")
    p.add_argument("--out", type=Path, required=True,
                   help="artifact directory (if it holds a model already, the run is refused "
                        "without --force or --resume)")
    p.add_argument("--force", action="store_true",
                   help="replace the model of an earlier run in --out")
    add_log_arguments(p)


REPRESENTATION_ONLY = ("lam", "prior", "per_axis", "physics", "linear", "centered", "offset",
                       "k", "signals", "constant_feature")
"""Options that shape the representation and mean nothing to the drag model (``--drag``)."""

BYTES_PER_WEIGHT = 16   # float32 weight, gradient and the two Adam moments
MAX_LAYER_INPUTS = 256  # bound on a first layer's inputs and a last layer's outputs


def check_network_size(hidden) -> None:
    """Refuse (one line, :func:`metacal.io.check_allocation`) hidden sizes whose network and
    optimizer state would not fit in memory, before building it."""
    from metacal.io import check_allocation

    sizes = [MAX_LAYER_INPUTS, *hidden, MAX_LAYER_INPUTS]
    weights = sum(float(a) * float(b) for a, b in zip(sizes, sizes[1:]))
    check_allocation(BYTES_PER_WEIGHT * weights, f"--hidden {','.join(map(str, hidden))}: "
                     f"the network")


@saves_config()
def run(args) -> int:
    from metacal.io import check_output_dir

    check_output_dir(args.out)
    from metacal import MetacalError

    if (args.out.is_dir() and any(args.out.iterdir()) and not args.force
            and not args.resume):
        raise MetacalError(f"{args.out} holds the model of an earlier run: pass --force to "
                           "replace it, --resume to continue it, or --out DIR")
    from metacal.training.drag import DragConfig, train_drag
    from metacal.training.runtime import set_threads
    from metacal.training.train import TrainConfig, train

    if (args.data is None) == (args.logs is None):
        raise MetacalError("give exactly one of --data or --logs")
    if args.logs is not None:
        from metacal.api.logs import log_datasets

        args.data, args.val = log_datasets(
            args.logs, args.val_logs, args.out / "data", track=args.track, labels=args.labels,
            chunk=args.chunk, calibration=args.calibration, rate=args.rate,
            check=not args.no_checks, vehicle=args.vehicle)
    set_threads(1)
    opt = {k: v for k, v in (("epochs", args.epochs), ("hidden", args.hidden), ("lr", args.lr))
           if v is not None}
    if args.hidden is not None:
        check_network_size(args.hidden)
    if args.drag:
        given = [f"--{name.replace('_', '-')}" for name in REPRESENTATION_ONLY
                 if getattr(args, name) not in (None, False)]
        if given:
            raise MetacalError(f"{', '.join(given)}: option(s) of the representation, not of "
                               "the drag model (--drag)")
        res = train_drag(DragConfig(seed=args.seed, **opt), args.data, args.out,
                         progress=show_progress(args))
        m = res["meta"]["metrics"]
        print(f"drag model: val MSE {m['val_mse']:.4f} (zero predictor {m['zero_mse']:.4f}) "
              f"in {res['seconds']:.1f} s -> {args.out}")
        return 0
    recipe = LOG_RECIPE if args.logs is not None else {}
    arch = {key: recipe.get(key) if getattr(args, key) is None else getattr(args, key)
            for key in ("signals", "history", "k", "constant_feature", "per_axis", "prior",
                        "lam", "epochs", "linear", "centered", "offset")}
    if args.signals is not None:
        arch["signals"] = tuple(s.strip() for s in args.signals.split(",") if s.strip())
    if args.physics is not None:
        from metacal.config import names_from_list
        from metacal.symbolic.physics_features import PHYSICS_GROUPS

        arch["physics"] = (() if args.physics.strip() == "none" else tuple(names_from_list(
            args.physics, PHYSICS_GROUPS, "physics feature group")))
    elif recipe.get("physics"):
        arch["physics"] = tuple(recipe["physics"])
    arch = {key: val for key, val in arch.items() if val is not None}
    cfg = TrainConfig(support=args.support, horizon=args.horizon, stride=args.stride,
                      loss=args.loss, seed=args.seed, **{**opt, **arch})
    res = train(cfg, args.data, args.val, args.out, resume=args.resume,
                progress=show_progress(args))
    m, t = res["meta"]["metrics"]["val"], res["meta"]["training"]
    print(f"train M={cfg.history} N={cfg.support} H={cfg.horizon}: best epoch "
          f"{t['best_epoch']}/{t['epochs_run']} in {res['seconds']:.1f} s; validation query MSE "
          f"model {m['model_mse']:.4f}, hold {m['hold_mse']:.4f}, mean-N {m['mean_n_mse']:.4f} "
          f"-> {args.out}")
    if args.logs is not None:
        _validation(args.out, m)
    return 0


def _validation(out: Path, m: dict) -> None:
    """Record the validation query MSE against the trivial predictors (``OUT/validation.json``)
    and warn when the model loses to one of them."""
    import logging

    from metacal.io import save_json

    lost = [name for name, key in (("hold", "hold_mse"), ("mean-n", "mean_n_mse"))
            if not m["model_mse"] < m[key]]
    save_json(out / "validation.json", {
        "query_mse": {"model": m["model_mse"], "hold": m["hold_mse"],
                      "mean-n": m["mean_n_mse"]},
        "beats": {"hold": "hold" not in lost, "mean-n": "mean-n" not in lost},
        "data": "the validation logs (OUT/data/val.npz)"})
    if lost:
        worst = min(m["hold_mse"] if n == "hold" else m["mean_n_mse"] for n in lost)
        logging.getLogger("metacal").warning(
            f"warning: the model loses to {' and '.join(lost)} on the validation logs (query "
            f"MSE {m['model_mse']:.4g} vs {worst:.4g}, x{m['model_mse'] / worst:.3g}): check "
            "the labels, the vehicle and the logs before using it")
