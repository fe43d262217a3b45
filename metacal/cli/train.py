"""``metacal train``: meta-learn the representation (or, with ``--drag``, the vanilla-nn drag
model) from a dataset and write the artifact directory (docs/formats.md)."""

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


def _ints(text: str) -> tuple:
    try:
        vals = tuple(int(v) for v in text.split(",") if v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of integers: {text!r}"
                                         ) from None
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"sizes must be >= 1, got {text!r}")
    return vals


# The recipe `train --logs` defaults to (docs/science.md: what held up on realistic logs held
# out by flight condition); each entry can be overridden by its flag. `--data` keeps the
# paper's configuration (TrainConfig's defaults).
LOG_RECIPE = {"signals": ("v", "thrust_acc", "d_meas_prev"), "history": 10, "k": 10,
              "constant_feature": True, "per_axis": True, "prior": True, "lam": 1.0,
              "epochs": 200}


def add_arguments(p) -> None:
    p.add_argument("--data", type=Path, default=None,
                   help="training dataset .npz (one of --data or --logs)")
    p.add_argument("--logs", type=Path, nargs="+", default=None,
                   help="train on flight logs instead of --data (tasks: chunks of flights)")
    p.add_argument("--val-logs", type=Path, nargs="+", default=None,
                   help="validation flight logs (default: every fifth of --logs)")
    p.add_argument("--vehicle", default=None,
                   help="vehicle preset or TOML (logs: mass check; default: none)")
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
    p.add_argument("--out", type=Path, required=True, help="artifact directory")
    add_log_arguments(p)


@saves_config()
def run(args) -> int:
    from metacal.io import check_output_dir

    check_output_dir(args.out)
    from metacal import MetacalError
    from metacal.training.drag import DragConfig, train_drag
    from metacal.training.runtime import set_threads
    from metacal.training.train import TrainConfig, train

    if (args.data is None) == (args.logs is None):
        raise MetacalError("give exactly one of --data or --logs")
    if args.logs is not None:
        from metacal.api.logs import log_datasets

        args.data, args.val = log_datasets(
            args.logs, args.val_logs, args.out, track=args.track, labels=args.labels,
            chunk=args.chunk, calibration=args.calibration, rate=args.rate,
            check=not args.no_checks)
    set_threads(1)
    opt = {k: v for k, v in (("epochs", args.epochs), ("hidden", args.hidden), ("lr", args.lr))
           if v is not None}
    if args.drag:
        if args.lam is not None or args.prior or args.per_axis:
            raise MetacalError("--lam, --prior and --per-axis are options of the representation, "
                               "not of the drag model (--drag)")
        res = train_drag(DragConfig(seed=args.seed, **opt), args.data, args.out,
                         progress=show_progress(args))
        m = res["meta"]["metrics"]
        print(f"drag model: val MSE {m['val_mse']:.4f} (zero predictor {m['zero_mse']:.4f}) "
              f"in {res['seconds']:.1f} s -> {args.out}")
        return 0
    recipe = LOG_RECIPE if args.logs is not None else {}
    arch = {key: recipe.get(key) if getattr(args, key) is None else getattr(args, key)
            for key in ("signals", "history", "k", "constant_feature", "per_axis", "prior",
                        "lam", "epochs")}
    if args.signals is not None:
        arch["signals"] = tuple(s.strip() for s in args.signals.split(",") if s.strip())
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
    return 0
