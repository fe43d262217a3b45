"""``metacal evaluate``: score estimators or a representation.

- ``--logs LOG... [--model DIR] [--gains-dir DIR] --out DIR``: every estimator (or
  ``--estimators``) run causally on every flight log, scored against the reference
  (``d_true`` when every log has it, else ``d_ref``; :func:`scoring_reference`). Gains: with
  ``--gains-dir`` (the output directory of ``metacal tune`` or its ``gains/`` folder) each
  tunable method's file there (:func:`metacal.api.scoring.gains_file`: a missing one is an
  error), else the gains the model carries for the method and track, else the defaults;
  gains for another sample time are re-derived and re-certified.
  Writes ``DIR/results.json``::

      {"reference": "d_true" | "d_ref", "track": ..., "baseline": "tuned do" | ...,
       "methods": {NAME: {"estimation_rmse": {"mean": .., "per_log": {LOG: ..}},
          "paired_vs_do": {"mean", "low", "high", "n", "level"},
          "per_condition_vs_do": {CONDITION: {...}}, "gains": FILE}}, "config": {..}}

  ``estimation_rmse`` is the RMSE (m/s^2, all axes) over a log's scored samples, ``mean``
  its mean over the logs; ``paired_vs_do`` the per-log ratios RMSE / RMSE of ``do`` on the
  log scale (:func:`metacal.api.intervals.ratio_interval`: their geometric mean and its
  95 % interval, None with one log); ``per_condition_vs_do`` the same per condition (the
  log name up to its last ``-``). Also ``DIR/results.md`` (the tables),
  ``DIR/estimates.png`` (the first log) and ``DIR/errors.png`` (every log's error of the
  best method against the reference).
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
    add_log_arguments,
    add_model_flags,
    add_out_flags,
    estimator_names,
    final_out,
    nonneg_int,
    saves_config,
)


def add_arguments(p) -> None:
    add_model_flags(p)
    p.add_argument("--data", type=Path, default=None,
                   help="dataset .npz (offline mode; one of --data or --logs)")
    p.add_argument("--support", type=nonneg_int, default=None, help="N (default: the model's)")
    p.add_argument("--horizon", type=nonneg_int, default=None,
                   help="H (default: the model's)")
    p.add_argument("--logs", type=Path, nargs="+", default=None,
                   help="flight logs .npz (one of --data or --logs)")
    p.add_argument("--gains-dir", type=Path, default=None,
                   help="output directory of `metacal tune` or its gains/ folder; a method "
                        "with no gains file there is an error (default: the gains the model "
                        "carries for the method and track, else the default gains)")
    p.add_argument("--estimators", default="all",
                   help=f"'all' or comma-separated names of {estimator_names()} (default: all)")
    p.add_argument("--vehicle", default=None,
                   help="preset or vehicle TOML (mass from the logs; default: the logs' "
                        "embedded vehicle, else paper; a conflict with it is an error)")
    p.add_argument("--track", choices=LOG_TRACKS, default=None,
                   help="measurement track (default: imu when every log has accel)")
    p.add_argument("--reference", choices=("auto", "d_true", "d_ref"), default="auto")
    add_out_flags(p, "results/evaluate")
    add_log_arguments(p)


def _evaluate_logs(args) -> int:
    from metacal.api.intervals import format_interval
    from metacal.api.scoring import (
        method_names,
        paired_ratio,
        per_condition,
        score_methods_on_logs,
        scored_logs,
    )
    from metacal.bench.tuning import GRIDS
    from metacal.io import save_text

    methods = method_names(args.estimators, GRIDS)
    if "do" not in methods:
        methods.append("do")           # the paired comparison needs it
    logs, params, track, ref_name, ref_arrays = scored_logs(
        args.logs, args.vehicle, track=args.track, reference=args.reference,
        calibration=args.calibration, rate=args.rate, check=not args.no_checks)
    keys = [str(p) for p in args.logs]
    per, gains_used, est = score_methods_on_logs(methods, logs, params, track, ref_arrays,
                                                 args.gains_dir, args.model, args.drag_model)
    tuned = args.gains_dir is not None
    do_name = "tuned do" if tuned else "do (default gains)"
    results = {"reference": ref_name, "track": track, "baseline": do_name, "methods": {}}
    for m in methods:
        results["methods"][m] = {
            "estimation_rmse": {"mean": float(np.mean(per[m])),
                                "per_log": dict(zip(keys, per[m].tolist()))},
            "paired_vs_do": paired_ratio(per[m], per["do"]),
            "per_condition_vs_do": per_condition(keys, per[m], per["do"]),
            "gains": gains_used[m]}
    results["config"] = {"logs": keys, "model": str(args.model) if args.model else "shipped",
                         "gains_dir": str(args.gains_dir) if args.gains_dir else None,
                         "dt": logs[0].dt, "vehicle": params.to_dict(),
                         "calibration": str(args.calibration) if args.calibration else None}
    save_results(args.out / "results.json", results)
    ref = results["reference"]
    lines = [f"Estimation RMSE (m/s^2) against {ref}, {track} track, {len(logs)} log(s)", "",
             f"| method | mean RMSE vs {ref} | vs {do_name} (geometric mean [95 % CI]) |",
             "|---|---|---|"]
    order = sorted(methods, key=lambda m: results["methods"][m]["estimation_rmse"]["mean"])
    for m in order:
        e = results["methods"][m]
        lines.append(f"| {m} | {e['estimation_rmse']['mean']:.4f} | "
                     f"{format_interval(e['paired_vs_do'])} |")
    conds = list(results["methods"]["do"]["per_condition_vs_do"])
    if len(conds) > 1:
        lines += ["", f"Per condition (log name CONDITION-N), ratio vs {do_name} [95 % CI]",
                  "", "| method | " + " | ".join(conds) + " |",
                  "|---|" + "---|" * len(conds)]
        for m in order:
            pc = results["methods"][m]["per_condition_vs_do"]
            lines.append(f"| {m} | " + " | ".join(format_interval(pc[c]) for c in conds)
                         + " |")
    save_text(args.out / "results.md", "\n".join(lines) + "\n")
    _figures(args.out, logs, keys, est, ref_arrays, order, ref)
    print("\n".join(lines[2:]))
    print(f"-> {final_out(args)}")
    return 0


def _figures(out: Path, logs, keys: list, est: dict, refs: list, order: list, ref: str) -> None:
    """``estimates.png`` (the first log, the four best methods against the reference) and
    ``errors.png`` (one panel per log: the best method's error against the reference)."""
    try:
        from metacal.sim.plots import plot_error_traces, plot_estimates

        plot_estimates(logs[0].t, {m: est[m][0] for m in order[:4]}, refs[0],
                       out / "estimates.png", f"{keys[0]}: estimates vs {ref}",
                       ref_label=f"{ref} (reference)")
        best = order[0]
        names = [f"{Path(k).name}: {best}" for k in keys]
        plot_error_traces({n: log.t for n, log in zip(names, logs, strict=True)},
                          {n: est[best][i] - refs[i] for i, n in enumerate(names)},
                          out / "errors.png", f"{best}: error against {ref}, every log",
                          ylabel=f"d_hat - {ref} (m/s²)")
    except ImportError:    # figures are optional (no matplotlib)
        pass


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
          f"{res['segments']} segments): {_fmt(res)} -> {final_out(args)}")
    return 0
