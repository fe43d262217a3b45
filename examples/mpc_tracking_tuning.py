"""Does tuning the estimators for tracking, with the MPC in the loop, change their ranking?

The MPC rows of Table I (``metacal bench table1 --controller mpc``: the lemniscate with the
paper's plant mismatch, IMU track) twice, on the same evaluation seeds:

1. gains tuned for **estimation** (the default procedure of :mod:`metacal.bench.tuning`: the
   estimation RMSE of the estimation run, DFBC);
2. gains tuned for **tracking** (``--tuning-score tracking``: the position RMSE of the
   control run with the MPC in the loop, ``d_hat`` fed forward).

Printed, per estimator: the MPC tracking RMSE (m) under both gain sets and the paired
difference (tracking-tuned - estimation-tuned) over the shared seeds with its 95 % Student-t
interval; then the two rankings by mean tracking RMSE, for each pair of neighbours in a
ranking the paired difference (is the order outside the seed noise?), and Kendall's tau
between the rankings. ``comparison.json`` in ``--out`` holds all of it.

Run: ``python examples/mpc_tracking_tuning.py [--out DIR] [--seeds K] [--duration S]
[--from EST_DIR TRK_DIR] [--smoke]`` (``--from``: read two finished ``results.json``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def run_tables(out: Path, seeds: int, tuning_seeds: int, duration: float, grid: str,
               methods: list[str] | None) -> dict[str, dict]:
    """The two Table I runs with the MPC (module docstring); ``{score: results}``."""
    from metacal.bench import common
    from metacal.bench.table1 import run_table1
    from metacal.symbolic.params import preset

    params = preset("paper")
    res = {}
    for score in ("estimation", "tracking"):
        res[score] = run_table1(params, controller="mpc", seeds=seeds,
                                tuning_seeds=tuning_seeds, duration=duration, grid=grid,
                                methods=methods or common.METHODS, out=out / score,
                                figures=False, tuning_score=score)
    return res


def compare(est: dict, trk: dict) -> dict:
    """Rankings and paired differences of the MPC tracking RMSE under the two gain sets."""
    from scipy import stats

    from metacal.bench.report import paired_difference

    names = [m for m in est["methods"] if m in trk["methods"]
             and est["methods"][m].get("tracking_rmse_seeds")
             and trk["methods"][m].get("tracking_rmse_seeds")]
    seeds = {s: {m: np.asarray(r["methods"][m]["tracking_rmse_seeds"]) for m in names}
             for s, r in (("estimation", est), ("tracking", trk))}
    per_method = {m: {"estimation_tuned": float(np.mean(seeds["estimation"][m])),
                      "tracking_tuned": float(np.mean(seeds["tracking"][m])),
                      "gains_estimation_tuned": est["methods"][m]["gains"]["values"],
                      "gains_tracking_tuned": trk["methods"][m]["gains"]["values"],
                      "difference": paired_difference(seeds["tracking"][m],
                                                      seeds["estimation"][m])}
                  for m in names}
    rankings, neighbours = {}, {}
    for s in ("estimation", "tracking"):
        order = sorted(names, key=lambda m: float(np.mean(seeds[s][m])))
        rankings[s] = order
        neighbours[s] = [{"better": a, "worse": b,
                          "difference": paired_difference(seeds[s][a], seeds[s][b])}
                         for a, b in zip(order, order[1:])]
    pos = {s: [rankings[s].index(m) for m in names] for s in rankings}
    tau = stats.kendalltau(pos["estimation"], pos["tracking"]).statistic if len(names) > 1 \
        else None
    return {"methods": per_method, "rankings": rankings, "neighbours": neighbours,
            "kendall_tau": None if tau is None else float(tau),
            "ranking_changed": rankings["estimation"] != rankings["tracking"],
            "seeds": len(next(iter(seeds["estimation"].values()))) if names else 0}


def _ci(d: dict, scale: float = 1e3) -> str:
    if d["low"] is None:
        return f"{d['mean'] * scale:+.2f}"
    return (f"{d['mean'] * scale:+.2f} [{d['low'] * scale:+.2f}, {d['high'] * scale:+.2f}]"
            + (" tie" if d["tie"] else ""))


def report(cmp: dict) -> str:
    """The printed summary (mm; intervals 95 %, paired over the seeds)."""
    lines = [f"MPC tracking RMSE (mm), {cmp['seeds']} seeds; tracking-tuned - estimation-tuned",
             f"{'method':14s} {'est-tuned':>9s} {'trk-tuned':>9s}  difference [95 % CI]"]
    for m, r in cmp["methods"].items():
        lines.append(f"{m:14s} {r['estimation_tuned'] * 1e3:9.2f} {r['tracking_tuned'] * 1e3:9.2f}"
                     f"  {_ci(r['difference'])}")
    for s in ("estimation", "tracking"):
        lines.append(f"ranking, {s}-tuned gains: " + " < ".join(cmp["rankings"][s]))
        lines.append("  neighbours (better - worse, mm): " + "; ".join(
            f"{n['better']}-{n['worse']} {_ci(n['difference'])}" for n in cmp["neighbours"][s]))
    lines.append(f"Kendall tau between the rankings: {cmp['kendall_tau']}; ranking changed: "
                 f"{cmp['ranking_changed']}")
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/example_mpc_tracking_tuning"))
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--tuning-seeds", type=int, default=1)
    ap.add_argument("--duration", type=float, default=7.5)
    ap.add_argument("--grid", default="coarse", choices=("full", "coarse"))
    ap.add_argument("--from", dest="from_dirs", nargs=2, type=Path, default=None,
                    metavar=("EST_DIR", "TRK_DIR"))
    ap.add_argument("--smoke", action="store_true", help="tiny run for the test suite")
    args = ap.parse_args(argv)
    if args.from_dirs:
        est, trk = (json.loads((d / "results.json").read_text()) for d in args.from_dirs)
    else:
        methods = ["hold", "do"] if args.smoke else None
        res = run_tables(args.out, 2 if args.smoke else args.seeds,
                         1 if args.smoke else args.tuning_seeds,
                         0.6 if args.smoke else args.duration, args.grid, methods)
        est, trk = res["estimation"], res["tracking"]
    cmp = compare(est, trk)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "comparison.json").write_text(json.dumps(cmp, indent=1))
    print(report(cmp))
    return cmp


if __name__ == "__main__":
    main()
