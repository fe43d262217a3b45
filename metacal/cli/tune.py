"""``metacal tune --logs LOG... --estimators all|NAMES --out DIR``: the benchmarks' gain-tuning
procedure (:mod:`metacal.bench.tuning`: same grids, certified gains only) scored on flight
logs instead of simulated runs.

Each log plays the part of a tuning seed: a candidate's score on a log is its estimation RMSE
(m/s^2, all axes) over the log's scored samples (valid, reference finite) against the
reference (``d_true``, else ``d_ref``; :func:`metacal.formats.flightlog.scoring_reference`),
and its score is the mean over the logs. The base gains are the defaults at the logs' sample
time, so every certificate is checked at that sample time. Writes ``DIR/gains/<method>.toml``
(the certified winner, ``dt`` = the logs' sample time) and ``DIR/tuning.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.cli.common import saves_config


def add_arguments(p) -> None:
    from metacal.cli.common import LOG_TRACKS, add_model_flags, estimator_names
    from metacal.cli.estimate import add_log_arguments

    p.add_argument("--logs", type=Path, nargs="+", required=True, help="flight logs .npz")
    p.add_argument("--estimators", default="all",
                   help=f"'all' or comma-separated names of {estimator_names()} (default: all)")
    add_model_flags(p)
    p.add_argument("--vehicle", default="paper", help="preset or vehicle TOML (mass from logs)")
    p.add_argument("--sensing", choices=LOG_TRACKS, default=None,
                   help="default imu when every log has accel")
    p.add_argument("--reference", choices=("auto", "d_true", "d_ref"), default="auto")
    p.add_argument("--grid", choices=("full", "coarse"), default="full")
    p.add_argument("--out", type=Path, default=Path("results/tune"), help="output directory")
    add_log_arguments(p)
    from metacal.backend import add_backend_flags

    add_backend_flags(p, "the logs' scoring")


def method_names(spec: str, table) -> list[str]:
    """``all`` (every method with a tuning grid except ``none``) or a comma-separated list."""
    if spec == "all":
        return [m for m in table if m not in ("none", "vanilla-nn")]
    names = [s.strip() for s in spec.split(",") if s.strip()]
    bad = [n for n in names if n not in table]
    if bad or not names:
        raise MetacalError(f"unknown estimator(s) {', '.join(bad) or spec!r}; choose from "
                           f"{', '.join(table)}")
    return names


def scored(d_hat: np.ndarray, ref: np.ndarray) -> float:
    """RMSE (m/s^2) of ``d_hat`` (T, 3) against ``ref`` over the rows where both are finite;
    inf when the estimate is non-finite where the reference is not."""
    ok = np.isfinite(ref).all(axis=1)
    e = d_hat[ok] - ref[ok]
    if not ok.any():
        raise MetacalError("no scored sample (the reference is nowhere finite)")
    if not np.all(np.isfinite(e)):
        return float("inf")
    return float(np.sqrt(np.mean(e ** 2)))


def tune_on_logs(method: str, logs, refs, params, track: str, model, grid: str = "full",
                 drag_model=None, backend=None):
    """:func:`metacal.bench.tuning.tune` with each log as one tuning seed (module docstring);
    ``backend``: the parsed backend flags to shard the logs (None: in this process)."""
    from metacal.backend import distributed
    from metacal.bench import tuning
    from metacal.cli.estimate import basis_size, run_estimator_on_log
    from metacal.symbolic.estimators import build_estimator
    from metacal.symbolic.gains import DEFAULT_GAINS

    base = DEFAULT_GAINS.replace(dt=logs[0].dt)
    sharded = backend is not None and distributed(backend.backend, backend.workers)

    def make(m, gains):
        return build_estimator(m, params, track, gains, model, drag_model)

    def run_batch(est, gains_list, seed_list):
        score = np.zeros(len(gains_list))
        seeds = np.asarray(seed_list)
        if sharded:   # the logs sharded over the backend: the same scores
            from metacal.bench.distributed import score_logs

            score = score_logs(backend, method, params, track, model, drag_model, gains_list,
                               seeds, logs, refs)
        for s in () if sharded else np.unique(seeds):
            idx = np.flatnonzero(seeds == s)
            d_hat = run_estimator_on_log(est, logs[s], params,
                                         gains=[gains_list[i] for i in idx])
            score[idx] = [scored(d, refs[s]) for d in d_hat]
        # tuning.tune scores rmse(d_hat - d_true) per entry: hand it the per-log RMSE itself
        return {"d_hat": score[:, None, None], "d_true": np.zeros((len(score), 1, 1))}

    return tuning.tune(method, make, run_batch, range(len(logs)), base, grid,
                       basis_size(method, model))


@saves_config()
def run(args) -> int:
    from metacal.bench.tuning import GRIDS
    from metacal.cli.estimate import scored_logs
    from metacal.io import atomic_path, check_output_dir, save_json

    check_output_dir(args.out)
    methods = method_names(args.estimators, GRIDS)
    logs, params, track, ref_name, ref_arrays = scored_logs(args)
    out = {"reference": ref_name, "track": track, "dt": logs[0].dt,
           "logs": [str(p) for p in args.logs], "grid": args.grid,
           "score": "mean over logs of the estimation RMSE (m/s^2) against the reference",
           "methods": {}}
    from metacal.backend import session

    with session(args.backend, args.workers, args.address):
        results = [tune_on_logs(m, logs, ref_arrays, params, track, args.model, args.grid,
                                args.drag_model, backend=args) for m in methods]
    for m, res in zip(methods, results, strict=True):
        with atomic_path(args.out / "gains" / f"{m}.toml") as tmp:
            res.best.save_toml(tmp)
        out["methods"][m] = res.to_dict()
        edge = f" (at grid edge: {', '.join(res.at_edge)})" if res.at_edge else ""
        print(f"{m:15s} {res.best_score:.4f} m/s^2 with {res.best_values}{edge}")
    save_json(args.out / "tuning.json", out)
    print(f"tuned {len(methods)} method(s) on {len(logs)} log(s) against {out['reference']} "
          f"({track} track, dt {logs[0].dt:g} s) -> {args.out}")
    return 0
