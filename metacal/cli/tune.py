"""``metacal tune --logs LOG... --estimators all|NAMES --out DIR``: the benchmarks' gain-tuning
procedure (:mod:`metacal.bench.tuning`: same grids, certified gains only) scored on flight
logs instead of simulated runs (:mod:`metacal.bench.logtuning`: each log plays the part of a
tuning seed, a candidate's score is the mean over the logs of its estimation RMSE against the
reference). The default ``--search refine`` starts from the coarse grid, refines around the
best and extends a gain past the grid's end while the certificates allow; ``--search grid``
is the exhaustive grid. Writes ``DIR/gains/<method>.toml`` (the certified winner, ``dt`` =
the logs' sample time) and ``DIR/tuning.json`` (per method ``bounds_reached``: the gains
whose search stopped at a bound, with the reason).
"""

from __future__ import annotations

from pathlib import Path

from metacal.cli.common import (
    LOG_TRACKS,
    add_backend_flags,
    add_log_arguments,
    add_model_flags,
    add_out_flags,
    estimator_names,
    final_out,
    saves_config,
)


def add_arguments(p) -> None:
    p.add_argument("--logs", type=Path, nargs="+", required=True, help="flight logs .npz")
    p.add_argument("--estimators", default="all",
                   help=f"'all' or comma-separated names of {estimator_names()} (default: all)")
    add_model_flags(p)
    p.add_argument("--vehicle", default=None,
                   help="preset or vehicle TOML (mass from the logs; default: the logs' "
                        "embedded vehicle, else paper; a conflict with it is an error)")
    p.add_argument("--track", choices=LOG_TRACKS, default=None,
                   help="measurement track (default: imu when every log has accel)")
    p.add_argument("--reference", choices=("auto", "d_true", "d_ref"), default="auto")
    p.add_argument("--grid", choices=("full", "coarse"), default="full",
                   help="grid level of --search grid (default full)")
    p.add_argument("--search", choices=("refine", "grid"), default="refine",
                   help="refine: coarse grid, refinement and certified extension past the "
                        "grid's ends (default); grid: the exhaustive grid")
    add_out_flags(p, "results/tune", "output directory")
    add_log_arguments(p)
    add_backend_flags(p, "the logs' scoring")


@saves_config()
def run(args) -> int:
    from metacal.api.progress import progress
    from metacal.api.scoring import method_names, scored_logs
    from metacal.backend import session
    from metacal.bench.logtuning import tune_on_logs
    from metacal.bench.tuning import GRIDS
    from metacal.io import atomic_path, save_json
    methods = method_names(args.estimators, GRIDS)
    logs, params, track, ref_name, ref_arrays = scored_logs(
        args.logs, args.vehicle, track=args.track, reference=args.reference,
        calibration=args.calibration, rate=args.rate, check=not args.no_checks)
    out = {"reference": ref_name, "track": track, "dt": logs[0].dt,
           "logs": [str(p) for p in args.logs], "grid": args.grid,
           "score": "mean over logs of the estimation RMSE (m/s^2) against the reference",
           "methods": {}}
    out["search"] = args.search
    from metacal.symbolic import registry
    from metacal.symbolic.representation import default_model_dir, load_representation

    if any(registry.needs(m, registry.REPRESENTATION) for m in methods):
        load_representation(args.model or default_model_dir())   # refused before any work
    results = []
    with session(args.backend, args.workers, args.address):
        for i, m in enumerate(methods):
            progress(f"tune {m} ({i + 1}/{len(methods)}) on {len(logs)} log(s)")
            results.append(tune_on_logs(
                m, logs, ref_arrays, params, track, args.model, args.grid, args.drag_model,
                backend=args.backend, workers=args.workers, address=args.address,
                search=args.search, on_stage=lambda text, m=m: progress(f"  {m}: {text}")))
    for m, res in zip(methods, results, strict=True):
        with atomic_path(args.out / "gains" / f"{m}.toml") as tmp:
            res.best.save_toml(tmp)
        out["methods"][m] = res.to_dict()
        note = res.stop_note()
        edge = f" ({note})" if note else ""
        print(f"{m:15s} {res.best_score:.4f} m/s^2 with {res.best_values}{edge}")
    save_json(args.out / "tuning.json", out)
    print(f"tuned {len(methods)} method(s) on {len(logs)} log(s) against {out['reference']} "
          f"({track} track, dt {logs[0].dt:g} s) -> {final_out(args)}")
    return 0
