"""``metacal evaluate``: score estimators or a representation.

- ``--logs LOG... [--model DIR] [--gains-dir DIR] --out DIR``: every estimator (or
  ``--estimators``) run causally on every flight log, scored against the reference
  (``d_true`` when every log has it, else ``d_ref``; :func:`scoring_reference`). Gains:
  ``DIR/gains/<method>.toml`` of ``metacal tune`` when ``--gains-dir`` has it, else the
  defaults; gains for another sample time are re-derived and re-certified. Writes
  ``DIR/results.json``::

      {"reference": "d_true" | "d_ref", "track": ..., "methods": {NAME: {
          "estimation_rmse": {"mean": .., "per_log": {LOG: ..}},
          "paired_vs_do": {"mean": .., "ci95": [.., ..]}, "gains": "..."}}, "config": {..}}

  ``estimation_rmse`` is the RMSE (m/s^2, all axes) over a log's scored samples, ``mean``
  its mean over the logs; ``paired_vs_do`` is the per-log ratio RMSE / RMSE of ``do``, its
  mean over the logs and a 95 % Student-t interval of that mean (a single log: the ratio
  twice). Also ``DIR/results.md`` (a table) and ``DIR/estimates.png`` (the first log).
- ``--data FILE --model DIR``: offline query MSE of a representation
  (:mod:`metacal.training.evaluate`) against the trivial predictors, including the *tuned*
  causal filter (the fair baseline on the velocity track, not the raw velocity difference);
  writes ``DIR/results.json``. Needs no torch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.bench.provenance import save_results
from metacal.cli.common import (
    LOG_TRACKS,
    add_model_flags,
    estimator_names,
    nonneg_int,
    saves_config,
)


def add_arguments(p) -> None:
    from metacal.cli.estimate import add_log_arguments

    add_model_flags(p)
    p.add_argument("--data", type=Path, default=None,
                   help="dataset .npz (offline mode; one of --data or --logs)")
    p.add_argument("--support", type=nonneg_int, default=None, help="N (default: the model's)")
    p.add_argument("--horizon", type=nonneg_int, default=None,
                   help="H (default: the model's)")
    p.add_argument("--logs", type=Path, nargs="+", default=None,
                   help="flight logs .npz (one of --data or --logs)")
    p.add_argument("--gains-dir", type=Path, default=None,
                   help="directory of `metacal tune` (its gains/<method>.toml)")
    p.add_argument("--estimators", default="all",
                   help=f"'all' or comma-separated names of {estimator_names()} (default: all)")
    p.add_argument("--vehicle", default="paper", help="preset or vehicle TOML (mass from logs)")
    p.add_argument("--sensing", choices=LOG_TRACKS, default=None,
                   help="measurement track (default: imu when every log has accel)")
    p.add_argument("--reference", choices=("auto", "d_true", "d_ref"), default="auto")
    p.add_argument("--out", type=Path, default=Path("results/evaluate"))
    add_log_arguments(p)


def paired_ratio(r: np.ndarray, r_do: np.ndarray) -> dict:
    """Per-log ratios ``r / r_do``: mean and 95 % Student-t interval of the mean."""
    from scipy import stats

    ratio = np.asarray(r, dtype=float) / np.asarray(r_do, dtype=float)
    m = float(np.mean(ratio))
    if ratio.size < 2:
        return {"mean": m, "ci95": [m, m]}
    half = float(stats.t.ppf(0.975, ratio.size - 1) * np.std(ratio, ddof=1)
                 / np.sqrt(ratio.size))
    return {"mean": m, "ci95": [m - half, m + half]}


def _evaluate_logs(args) -> int:
    from metacal.bench.tuning import GRIDS
    from metacal.cli.common import load_gains
    from metacal.cli.estimate import basis_size, gains_at_rate, run_estimator_on_log, scored_logs
    from metacal.cli.tune import method_names, scored
    from metacal.io import save_text
    from metacal.symbolic.estimators import build_estimator

    if args.out.exists() and not args.out.is_dir():
        raise MetacalError(f"--out must be a directory: {args.out}")
    methods = method_names(args.estimators, GRIDS)
    if "do" not in methods:
        methods.append("do")           # the paired comparison needs it
    logs, params, track, ref_name, ref_arrays = scored_logs(args)
    keys = [str(p) for p in args.logs]
    per = {}
    gains_used = {}
    first = {}
    for m in methods:
        path = args.gains_dir / "gains" / f"{m}.toml" if args.gains_dir else None
        gains = load_gains(path) if path is not None and path.is_file() else None
        gains, note = gains_at_rate(gains, logs[0].dt, m, basis_size(m, args.model),
                                    f"{path}: " if path else "")
        gains_used[m] = (str(path) if gains is not None and path is not None and path.is_file()
                         else "defaults") + (f" ({note})" if note else "")
        est = build_estimator(m, params, track, gains, args.model, args.drag_model)
        r = []
        for i, (log, ref) in enumerate(zip(logs, ref_arrays)):
            d_hat = run_estimator_on_log(est, log, params)
            r.append(scored(d_hat, ref))
            if i == 0:
                first[m] = d_hat
        per[m] = np.array(r)
    results = {"reference": ref_name, "track": track, "methods": {}}
    for m in methods:
        results["methods"][m] = {
            "estimation_rmse": {"mean": float(np.mean(per[m])),
                                "per_log": dict(zip(keys, per[m].tolist()))},
            "paired_vs_do": paired_ratio(per[m], per["do"]), "gains": gains_used[m]}
    results["config"] = {"logs": keys, "model": str(args.model) if args.model else "shipped",
                         "gains_dir": str(args.gains_dir) if args.gains_dir else None,
                         "dt": logs[0].dt, "vehicle": params.to_dict(),
                         "calibration": str(args.calibration) if args.calibration else None}
    save_results(args.out / "results.json", results)
    ref = results["reference"]
    lines = [f"Estimation RMSE (m/s^2) against {ref}, {track} track, {len(logs)} log(s)", "",
             "| method | mean RMSE | vs tuned do (mean [95 % CI]) |", "|---|---|---|"]
    order = sorted(methods, key=lambda m: results["methods"][m]["estimation_rmse"]["mean"])
    for m in order:
        e = results["methods"][m]
        lo, hi = e["paired_vs_do"]["ci95"]
        lines.append(f"| {m} | {e['estimation_rmse']['mean']:.4f} | "
                     f"{e['paired_vs_do']['mean']:.3f} [{lo:.3f}, {hi:.3f}] |")
    save_text(args.out / "results.md", "\n".join(lines) + "\n")
    try:
        from metacal.sim.plots import plot_estimates

        show = {m: first[m] for m in order[:4]}
        plot_estimates(logs[0].t, show, ref_arrays[0], args.out / "estimates.png",
                       f"{keys[0]}: estimates vs {ref}")
    except (ImportError, TypeError, ValueError):    # figures are optional
        pass
    print("\n".join(lines[2:]))
    print(f"-> {args.out}")
    return 0


def _fmt(res: dict) -> str:
    return (f"query MSE model {res['model_mse']:.4f}, tuned filter {res['filter_mse']:.4f} "
            f"(L = {res['filter_L']:g} 1/s), hold {res['hold_mse']:.4f}, mean-N "
            f"{res['mean_n_mse']:.4f}")


@saves_config()
def run(args) -> int:
    if args.logs is not None:
        if args.data is not None:
            raise MetacalError("give either --logs or --data, not both")
        return _evaluate_logs(args)
    from metacal.formats.dataset import load_dataset
    from metacal.symbolic.representation import load_representation
    from metacal.training.evaluate import evaluate

    if args.data is None or args.model is None:
        raise MetacalError("offline evaluation needs --data and --model (or use --logs)")
    if args.support == 0:
        raise MetacalError("--support must be >= 1")
    model = load_representation(args.model)
    data = load_dataset(args.data)
    from metacal.bench.tuning import GRIDS

    res = evaluate(model, data, support=args.support, horizon=args.horizon,
                   filter_grid=GRIDS["do"]["L"])
    res["config"] = {"model": str(args.model), "data": str(args.data),
                     "data_preset": data.config.get("preset"), "data_seed": data.config.get("seed"),
                     "signals": list(model.signals), "k": model.k}
    save_results(args.out / "results.json", res)
    print(f"evaluate {args.model} on {args.data} (N={res['support']}, H={res['horizon']}, "
          f"{res['segments']} segments): {_fmt(res)} -> {args.out}")
    return 0
