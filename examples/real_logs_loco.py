"""Held-out-condition splits on realistic simulated logs, with the real-data commands only.

Two sets of simulated flights (``--set``), exported with the defects of real logs (time
jitter, dropouts, 20 ms motion-capture latency, motor lag, throttle instead of thrust),
velocity-only sensing:

- ``wind``: the lemniscate in four wind conditions (``metacal.sim.logexport.WIND_CONDITIONS``);
- ``tunnel``: a slow figure-eight in a wind tunnel at 0, 3.5, 7, 10 m/s and a sinusoidal
  7 m/s (``metacal.sim.windtunnel``: body drag and rotor drag / H-force on the airspeed,
  motion capture only, 50 Hz), by default on the 3.2 kg ``tunnel`` vehicle.

Splits (``--split``): ``loco`` holds out each condition in turn (train on the others);
``extrapolate`` trains on the calmest conditions (``--train``, default
``wind0,wind3p5`` for the tunnel set) and tests on each of the others, so every test wind is
stronger than any in training. Per fold: ``metacal calibrate``, ``metacal train --logs`` and
``metacal tune --logs`` on the training conditions, ``metacal evaluate --logs`` on each
held-out condition, against ``d_ref`` (what a user without truth has) and ``d_true``.

    python examples/real_logs_loco.py OUT [--set wind|tunnel] [--split loco|extrapolate]
        [--train C1,C2] [--signals S] [--k K] [--history M] [--support N] [--epochs E]
        [--horizon H] [--lam L] [--linear N] [--offset A] [--stride S] [--hidden H1,H2]
        [--[no-]constant-feature] [--[no-]per-axis] [--[no-]prior] [--[no-]centered]
        [--loss l1] [--labels d_ref]
        [--vehicle paper|crazyflie|tunnel] [--vel-noise S] [--logs-dir DIR] [--existing]

Architecture flags that are not given are left to ``metacal train --logs`` (its recipe).
Prints, per held-out condition, each method's RMSE and its paired ratio to the tuned ``do``
with the 95 % interval, and writes ``OUT/summary.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from metacal.api.intervals import format_interval
from metacal.cli import main as metacal
from metacal.formats.flightlog import load_flight_log, save_flight_log
from metacal.sim.logexport import WIND_CONDITIONS, export_log, simulate_condition
from metacal.sim.windtunnel import (
    EXTRAPOLATION_SPLIT,
    TUNNEL_CONDITIONS,
    simulate_tunnel,
    tunnel_vehicle,
)

METHODS = "hold,mean-n,do,l1,meta-ls-fc,meta-adapt-fc,meta-ls-window"
ARCH_FLAGS = ("signals", "k", "history", "support", "epochs", "horizon", "lam", "linear", "offset",
              "stride", "hidden", "physics")
BOOL_FLAGS = ("constant_feature", "per_axis", "prior", "centered")


def make_logs(out: Path, flights: int, duration: float, vehicle: str, kind: str,
              vel_noise: float | None = None) -> dict[str, list[str]]:
    """Simulate (or reuse) ``flights`` logs per condition of the set ``kind`` (``vel_noise``:
    the tunnel's motion-capture velocity noise, m/s; default the sensor model's)."""
    params = tunnel_vehicle(vehicle)
    conditions = TUNNEL_CONDITIONS if kind == "tunnel" else WIND_CONDITIONS
    out.mkdir(parents=True, exist_ok=True)
    logs = {}
    for ci, cond in enumerate(conditions):
        seeds = [100 * ci + s for s in range(flights)]
        paths = [out / f"{cond}-{seed}.npz" for seed in seeds]
        if not all(p.is_file() for p in paths):
            sims = (simulate_tunnel(params, cond, seeds, duration, vel_noise=vel_noise)
                    if kind == "tunnel"
                    else simulate_condition(params, cond, seeds, duration))
            for seed, path, sim in zip(seeds, paths, sims):
                arrays, _ = export_log(sim, params, seed=seed, source=f"sim:{cond}")
                save_flight_log(path, arrays)
        logs[cond] = [str(p) for p in paths]
    return logs


def folds(logs: dict, split: str, train: list[str] | None) -> list[tuple[str, list, list]]:
    """(fold name, training conditions, held-out conditions) of the split."""
    if split == "loco":
        return [(f"holdout-{c}", [o for o in logs if o != c], [c]) for c in logs]
    unknown = [c for c in train if c not in logs]
    if unknown or not train or len(train) == len(logs):
        raise SystemExit(f"--train {','.join(train)}: need some, not all, of {', '.join(logs)}")
    return [("extrapolate", list(train), [c for c in logs if c not in train])]


def run(cmd: list[str]) -> None:
    print("$ metacal " + " ".join(cmd), flush=True)
    if metacal(cmd) != 0:
        raise SystemExit(f"failed: metacal {' '.join(cmd)}")


def train_flags(a) -> list[str]:
    extra = []
    for flag in ARCH_FLAGS:
        if getattr(a, flag) is not None:
            extra += [f"--{flag}", getattr(a, flag)]
    for flag in BOOL_FLAGS:
        if getattr(a, flag) is not None:
            extra.append(("--" if getattr(a, flag) else "--no-") + flag.replace("_", "-"))
    return extra


def print_summary(summary: dict) -> None:
    for ref, conds in summary.items():
        print(f"\nagainst {ref}: RMSE m/s^2, ratio to the tuned do [95 % interval], "
              "per held-out condition")
        methods = list(next(iter(conds.values())))
        print("method".ljust(15) + "".join(c.rjust(30) for c in conds) + "mean ratio".rjust(12))
        for m in methods:
            cells = "".join(
                f"{conds[c][m]['rmse']:.4f} ({format_interval(conds[c][m]['ratio'])})".rjust(30)
                for c in conds)
            mean = np.mean([conds[c][m]["ratio"]["mean"] for c in conds])
            print(m.ljust(15) + cells + f"{mean:12.3f}")


def track_and_references(log_path: str, existing: bool, track: str | None = None
                         ) -> tuple[str, tuple[str, ...]]:
    """What the logs hold decides the track and the references: ``track`` when given, else
    the IMU track for existing logs with an accelerometer (velocity for the simulated sets,
    which are exported velocity-only); ``d_true`` only where the logs have it (real logs
    never do)."""
    first = load_flight_log(log_path, check=False)
    track = track or ("imu" if existing and first.has_accel else "velocity")
    return track, (("d_ref", "d_true") if "d_true" in first else ("d_ref",))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    for flag in ARCH_FLAGS:   # not given -> `metacal train --logs` decides (its recipe)
        ap.add_argument(f"--{flag}", default=None, help=f"train --{flag} (default: train's)")
    for flag in BOOL_FLAGS:
        ap.add_argument("--" + flag.replace("_", "-"), action=argparse.BooleanOptionalAction,
                        default=None, help="train's flag (default: train's)")
    ap.add_argument("--set", default="wind", choices=("wind", "tunnel"))
    ap.add_argument("--split", default="loco", choices=("loco", "extrapolate"))
    ap.add_argument("--train", default=None,
                    help="extrapolate: training conditions, comma-separated (default: "
                         f"{','.join(EXTRAPOLATION_SPLIT[0])} for the tunnel set)")
    ap.add_argument("--labels", default="d_ref")
    ap.add_argument("--loss", default="l1", choices=("l1", "mse"))
    ap.add_argument("--vehicle", default=None,
                    help="simulated vehicle: paper, crazyflie or tunnel (default: tunnel for "
                         "the tunnel set, else paper); with --existing a preset or TOML")
    ap.add_argument("--logs-dir", type=Path, default=None,
                    help="where the simulated logs are (re)used (default OUT/logs)")
    ap.add_argument("--existing", action="store_true",
                    help="use the logs already in --logs-dir, named CONDITION-N.npz (one "
                         "condition per name prefix), instead of simulating them")
    ap.add_argument("--flights", type=int, default=3)
    ap.add_argument("--vel-noise", type=float, default=None,
                    help="tunnel set: motion-capture velocity noise, m/s, of the logs it "
                         "simulates (default: the sensor model's 0.03; real motion capture "
                         "is often far smoother); logs already in the folder are reused")
    ap.add_argument("--duration", type=float, default=None,
                    help="s per simulated flight (default 30 tunnel, 20 wind)")
    ap.add_argument("--methods", default=METHODS)
    ap.add_argument("--track", default=None, choices=("imu", "velocity"),
                    help="measurement track (default: velocity for the simulated sets; with "
                         "--existing, imu when the logs have an accelerometer)")
    a = ap.parse_args()
    vehicle = a.vehicle or ("tunnel" if a.set == "tunnel" else "paper")
    if a.existing:
        if a.logs_dir is None:
            raise SystemExit("--existing needs --logs-dir")
        if a.vel_noise is not None:
            raise SystemExit("--vel-noise: --existing simulates nothing")
        logs = {}
        for path in sorted(a.logs_dir.glob("*-*.npz")):
            logs.setdefault(path.stem.rsplit("-", 1)[0], []).append(str(path))
        if len(logs) < 2:
            raise SystemExit(f"--existing: need logs of at least 2 conditions in {a.logs_dir}")
    else:
        duration = a.duration or (30.0 if a.set == "tunnel" else 20.0)
        if a.vel_noise is not None and a.set != "tunnel":
            raise SystemExit("--vel-noise: only the tunnel set simulates motion capture")
        logs = make_logs(a.logs_dir or a.out / "logs", a.flights, duration, vehicle, a.set,
                         a.vel_noise)
    if vehicle == "tunnel":   # not a preset: the commands get it as a vehicle file
        a.out.mkdir(parents=True, exist_ok=True)
        tunnel_vehicle("tunnel").save_toml(a.out / "tunnel.toml")
        vehicle = str(a.out / "tunnel.toml")
    track, refs = track_and_references(next(iter(logs.values()))[0], a.existing, a.track)
    print(f"track {track}; scored against {', '.join(refs)}", flush=True)
    train = (a.train.split(",") if a.train else
             list(EXTRAPOLATION_SPLIT[0]) if a.set == "tunnel" else [])
    summary = {}
    for name, train_conds, test_conds in folds(logs, a.split, train):
        fold = a.out / name
        train_logs = [p for c in train_conds for p in logs[c]]
        cal = fold / "cal.toml"
        run(["calibrate", "--logs", *train_logs, "--vehicle", vehicle, "--out", str(cal)])
        common = ["--calibration", str(cal), "--track", track, "--vehicle", vehicle]
        model = fold / "model"
        run(["train", "--logs", *train_logs, "--out", str(model), "--loss", a.loss,
             "--labels", a.labels, "--no-progress", *train_flags(a), *common])
        run(["tune", "--logs", *train_logs, "--estimators", a.methods, "--model", str(model),
             "--reference", "d_ref", "--out", str(fold / "tune"), *common])
        for held in test_conds:
            for ref in refs:
                ev = fold / f"eval-{held}-{ref}"
                run(["evaluate", "--logs", *logs[held], "--model", str(model), "--gains-dir",
                     str(fold / "tune"), "--estimators", a.methods, "--reference", ref,
                     "--out", str(ev), *common])
                res = json.loads((ev / "results.json").read_text())
                summary.setdefault(ref, {})[held] = {
                    m: {"rmse": e["estimation_rmse"]["mean"],
                        "ratio": e["paired_vs_do"]}
                    for m, e in res["methods"].items()}
    print_summary(summary)
    args = {k: str(v) for k, v in vars(a).items()}
    (a.out / "summary.json").write_text(json.dumps({"args": args, "summary": summary}, indent=2))


if __name__ == "__main__":
    main()
