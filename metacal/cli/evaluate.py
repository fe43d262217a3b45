"""``metacal evaluate``: offline query MSE of a representation vs the trivial predictors
(:mod:`metacal.training.evaluate`); writes ``DIR/results.json``. Needs no torch."""

from __future__ import annotations

from pathlib import Path

from metacal.cli.common import nonneg_int


def add_arguments(p) -> None:
    p.add_argument("--model", type=Path, required=True, help="representation artifact directory")
    p.add_argument("--data", type=Path, required=True, help="dataset .npz")
    p.add_argument("--support", type=nonneg_int, default=None, help="N (default: the model's)")
    p.add_argument("--horizon", type=nonneg_int, default=None, help="H (default: the model's)")
    p.add_argument("--out", type=Path, default=Path("results/evaluate"))


def run(args) -> int:
    from metacal import MetacalError
    from metacal.formats.dataset import load_dataset
    from metacal.io import save_json
    from metacal.symbolic.representation import load_representation
    from metacal.training.evaluate import evaluate

    if args.support == 0:
        raise MetacalError("--support must be >= 1")
    model = load_representation(args.model)
    data = load_dataset(args.data)
    res = evaluate(model, data, support=args.support, horizon=args.horizon)
    res["config"] = {"model": str(args.model), "data": str(args.data),
                     "data_preset": data.config.get("preset"), "data_seed": data.config.get("seed"),
                     "signals": list(model.signals), "k": model.k}
    save_json(args.out / "results.json", res)
    print(f"evaluate {args.model} on {args.data} (N={res['support']}, H={res['horizon']}, "
          f"{res['segments']} segments): query MSE model {res['model_mse']:.4f}, "
          f"hold {res['hold_mse']:.4f}, mean-N {res['mean_n_mse']:.4f} -> {args.out}")
    return 0
