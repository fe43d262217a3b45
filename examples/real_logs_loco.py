"""Leave-one-condition-out on realistic simulated logs, with the real-data commands only.

Flights: the lemniscate in four wind conditions (``metacal.sim.logexport.WIND_CONDITIONS``),
three flights each, velocity-only track, exported with the defects of real logs (time
jitter, dropouts, 20 ms motion-capture latency, 30 ms motor lag, throttle instead of thrust).
For each held-out condition: ``metacal calibrate`` and ``metacal train --logs`` and
``metacal tune --logs`` on the other three conditions, ``metacal evaluate --logs`` on the
held-out one, against ``d_ref`` (what a user without truth has) and ``d_true``.

    python examples/real_logs_loco.py OUT [--signals S] [--k K] [--history M] [--support N]
        [--epochs E] [--horizon H] [--lam L] [--[no-]constant-feature] [--[no-]per-axis]
        [--[no-]prior] [--loss l1] [--labels d_ref] [--vehicle paper|crazyflie] [--logs-dir DIR]

Architecture flags that are not given are left to ``metacal train --logs``, whose defaults are
the recipe that held up here (docs/science.md): a per-axis encoder of ``v, thrust_acc,
d_meas_prev`` over M = 10 with a learned prior, k = 10 with the constant feature.

Prints, per held-out condition and over all, each method's RMSE ratio to the tuned ``do``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from metacal.cli import main as metacal
from metacal.formats.flightlog import save_flight_log
from metacal.sim.logexport import WIND_CONDITIONS, export_log, simulate_condition
from metacal.symbolic.params import preset

METHODS = "hold,mean-n,do,l1,meta-ls-fc,meta-adapt-fc,meta-ls-window"


def make_logs(out: Path, flights: int, duration: float, vehicle: str = "paper"
              ) -> dict[str, list[str]]:
    params = preset(vehicle)
    logs = {}
    for ci, cond in enumerate(WIND_CONDITIONS):
        seeds = [100 * ci + s for s in range(flights)]
        for seed, sim in zip(seeds, simulate_condition(params, cond, seeds, duration)):
            path = out / f"{cond}-{seed}.npz"
            if not path.is_file():
                arrays, _ = export_log(sim, params, seed=seed, source=f"sim:{cond}")
                save_flight_log(path, arrays)
            logs.setdefault(cond, []).append(str(path))
    return logs


def run(cmd: list[str]) -> None:
    print("$ metacal " + " ".join(cmd), flush=True)
    if metacal(cmd) != 0:
        raise SystemExit(f"failed: metacal {' '.join(cmd)}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    # architecture flags: not given -> `metacal train --logs` decides (its recipe)
    for flag in ("--signals", "--k", "--history", "--support", "--epochs", "--horizon", "--lam"):
        ap.add_argument(flag, default=None, help=f"train {flag} (default: train's)")
    for flag in ("--constant-feature", "--per-axis", "--prior"):
        ap.add_argument(flag, action=argparse.BooleanOptionalAction, default=None,
                        help=f"train {flag} (default: train's)")
    ap.add_argument("--labels", default="d_ref")
    ap.add_argument("--loss", default="l1", choices=("l1", "mse"))
    ap.add_argument("--vehicle", default="paper", help="preset of the simulated vehicle")
    ap.add_argument("--logs-dir", type=Path, default=None,
                    help="where the simulated logs are (re)used (default OUT/logs)")
    ap.add_argument("--existing", action="store_true",
                    help="use the logs already in --logs-dir, named CONDITION-N.npz (one "
                         "condition per name prefix), instead of simulating them")
    ap.add_argument("--flights", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--methods", default=METHODS)
    a = ap.parse_args()
    if a.existing:
        if a.logs_dir is None:
            raise SystemExit("--existing needs --logs-dir")
        logs = {}
        for path in sorted(a.logs_dir.glob("*-*.npz")):
            logs.setdefault(path.stem.rsplit("-", 1)[0], []).append(str(path))
        if len(logs) < 2:
            raise SystemExit(f"--existing: need logs of at least 2 conditions in {a.logs_dir}")
    else:
        logs = make_logs(a.logs_dir or a.out / "logs", a.flights, a.duration, a.vehicle)
    summary = {}
    for held in logs:
        fold = a.out / f"holdout-{held}"
        train = [p for c, ps in logs.items() if c != held for p in ps]
        cal = fold / "cal.toml"
        run(["calibrate", "--logs", *train, "--vehicle", a.vehicle, "--out", str(cal)])
        common = ["--calibration", str(cal), "--track", "velocity"]
        model = fold / "model"
        extra = []
        for flag in ("signals", "k", "history", "support", "epochs", "horizon", "lam"):
            if getattr(a, flag) is not None:
                extra += [f"--{flag}", getattr(a, flag)]
        for flag in ("constant_feature", "per_axis", "prior"):
            if getattr(a, flag) is not None:
                extra.append(("--" if getattr(a, flag) else "--no-") + flag.replace("_", "-"))
        run(["train", "--logs", *train, "--out", str(model), "--loss", a.loss,
             "--labels", a.labels, "--no-progress", *extra, *common])
        run(["tune", "--logs", *train, "--estimators", a.methods, "--model", str(model),
             "--reference", "d_ref", "--out", str(fold / "tune"), *common])
        for ref in ("d_ref", "d_true"):
            run(["evaluate", "--logs", *logs[held], "--model", str(model), "--gains-dir",
                 str(fold / "tune"), "--estimators", a.methods, "--reference", ref, "--out",
                 str(fold / f"eval-{ref}"), *common])
            res = json.loads((fold / f"eval-{ref}" / "results.json").read_text())
            summary.setdefault(ref, {})[held] = {
                m: (e["estimation_rmse"]["mean"], e["paired_vs_do"]["mean"])
                for m, e in res["methods"].items()}
    for ref, folds in summary.items():
        print(f"\nagainst {ref}: RMSE m/s^2 (ratio to tuned do) per held-out condition")
        methods = list(next(iter(folds.values())))
        print("method".ljust(15) + "".join(c.rjust(18) for c in folds) + "mean ratio".rjust(12))
        for m in methods:
            cells = "".join(f"{folds[c][m][0]:8.4f} ({folds[c][m][1]:.3f})".rjust(18)
                            for c in folds)
            print(m.ljust(15) + cells + f"{np.mean([folds[c][m][1] for c in folds]):12.3f}")
    args = {k: str(v) for k, v in vars(a).items()}
    (a.out / "summary.json").write_text(json.dumps({"args": args, "summary": summary}, indent=2))


if __name__ == "__main__":
    main()
