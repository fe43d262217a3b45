"""Sim-to-sim transfer matrix, with the project's commands only.

Two representations are meta-learned (``metacal train``) on data of two simulators:

- ``casadi``: ``metacal datagen --preset meta-learn`` (the CasADi batch plant: force models
  of drag, pendulum payload and gusts);
- ``mujoco``: ``metacal datagen --preset payload`` (or ``--mujoco-preset wind``: the MuJoCo
  scenes, a payload body on its cable or the fan and turbulence wind field, motor lag);

and each is evaluated on held-out data of *both* simulators and on flight logs:

- offline query MSE (``metacal evaluate --data``, beside ``hold``, ``mean-n`` and the tuned
  causal filter) on held-out datasets (another seed) of ``meta-learn``, ``payload`` and
  ``wind``;
- online estimation RMSE (``metacal evaluate --logs``, default gains) of ``meta-adapt`` beside
  ``hold`` and ``do`` on flight logs exported by ``metacal simulate ... --export-log`` (the
  defects of real logs: jitter, dropouts, latency, throttle): the lemniscate on the CasADi
  plant with the paper mismatch, and the MuJoCo scenarios ``payload`` (S1) and ``wind`` (S2).

    python examples/transfer_matrix.py OUT [--rollouts 200] [--epochs 40] [--smoke]
        [--mujoco-preset payload|wind] [--signals v,thrust_acc] [--k 8]

Writes ``OUT/transfer.json``::

    {"query_mse": {SOURCE: {TARGET: {"model", "hold", "mean_n", "filter"}}},
     "logs": {SOURCE: {LOG: {"meta-adapt", "hold", "do"}}}, "config": {...}}

and prints both tables. ``--smoke`` is a minimal run (three rollouts, one epoch, the
``meta-learn`` and MuJoCo targets on the training seed itself, two 1 s logs) for the tests.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from metacal.cli import main as metacal

TARGETS = ("meta-learn", "payload", "wind")
LOGS = (("lemniscate", "casadi"), ("payload", "mujoco"), ("wind", "mujoco"))
LOG_METHODS = ("hold", "do", "meta-adapt")


def _run(*argv) -> None:
    code = metacal([str(a) for a in argv] + ["-q"])
    if code != 0:
        raise SystemExit(f"metacal {' '.join(map(str, argv))} failed ({code})")


def build(out: Path, rollouts: int, epochs: int, mujoco_preset: str, train_flags: list,
          log_duration: float | None, targets=TARGETS, log_runs=LOGS, held_out: int = 1
          ) -> dict:
    """Run every command (outputs already there are reused) -> the matrix."""
    out.mkdir(parents=True, exist_ok=True)
    data = out / "data"
    sources = {"casadi": "meta-learn", "mujoco": mujoco_preset}
    for preset in dict.fromkeys([*targets, *sources.values()]):   # train 0, held out 1
        for seed in dict.fromkeys((0, held_out)):
            path = data / f"{preset}_{seed}.npz"
            if not path.exists() and (seed == held_out or preset in sources.values()):
                _run("datagen", "--preset", preset, "--rollouts", rollouts, "--seed", seed,
                     "--out", path)
    reps = {}
    for src, preset in sources.items():
        reps[src] = out / "models" / src
        if not (reps[src] / "weights.npz").exists():
            _run("train", "--data", data / f"{preset}_0.npz", "--epochs", epochs,
                 "--no-progress", *train_flags, "--out", reps[src])
    logs = []
    for scenario, plant in log_runs:
        path = out / "logs" / f"{scenario}.npz"
        if not path.exists():
            extra = ["--duration", log_duration] if log_duration else []
            _run("simulate", "--scenario", scenario, "--plant", plant, "--track", "imu",
                 *extra, "--out", out / "runs" / scenario, "--export-log", path)
        logs.append(path)
    cal = out / "logs" / "calibration.toml"   # the exported logs carry throttle, not thrust
    if not cal.exists():
        _run("calibrate", "--logs", *logs, "--vehicle", "paper", "--out", cal)
    matrix = {"query_mse": {}, "logs": {}}
    for src, rep in reps.items():
        matrix["query_mse"][src] = {}
        for tgt in targets:
            ev = out / "eval" / src / tgt
            _run("evaluate", "--data", data / f"{tgt}_{held_out}.npz", "--model", rep,
                 "--out", ev)
            r = json.loads((ev / "results.json").read_text())
            matrix["query_mse"][src][tgt] = {"model": r["model_mse"], "hold": r["hold_mse"],
                                             "mean_n": r["mean_n_mse"],
                                             "filter": r["filter_mse"]}
        ev = out / "eval" / src / "logs"
        _run("evaluate", "--logs", *logs, "--model", rep, "--calibration", cal,
             "--estimators", ",".join(LOG_METHODS), "--out", ev)
        r = json.loads((ev / "results.json").read_text())
        matrix["logs"][src] = {
            scenario: {m: r["methods"][m]["estimation_rmse"]["per_log"][key]
                       for m in LOG_METHODS}
            for (scenario, _), key in zip(log_runs, r["config"]["logs"], strict=True)}
    matrix["config"] = {"rollouts": rollouts, "epochs": epochs, "sources": sources,
                        "train_flags": train_flags, "log_duration": log_duration,
                        "held_out_seed": held_out, "logs": [f"{s} ({p})" for s, p in log_runs],
                        "query_mse": "m^2/s^4, offline (metacal evaluate --data)",
                        "logs_rmse": "m/s^2, online with default gains "
                                     "(metacal evaluate --logs)"}
    (out / "transfer.json").write_text(json.dumps(matrix, indent=2))
    return matrix


def show(matrix: dict) -> None:
    print("query MSE (model / hold / mean-n / tuned filter), m^2/s^4")
    targets = list(next(iter(matrix["query_mse"].values())))
    print(f"{'trained on':12s}" + "".join(f"{t:>32s}" for t in targets))
    for src, row in matrix["query_mse"].items():
        cells = [f"{c['model']:.4f}/{c['hold']:.4f}/{c['mean_n']:.4f}/{c['filter']:.4f}"
                 for c in row.values()]
        print(f"{src:12s}" + "".join(f"{c:>32s}" for c in cells))
    print("\nflight logs: estimation RMSE (m/s^2), " + " / ".join(LOG_METHODS))
    names = list(next(iter(matrix["logs"].values())))
    print(f"{'trained on':12s}" + "".join(f"{n:>24s}" for n in names))
    for src, row in matrix["logs"].items():
        cells = ["/".join(f"{row[n][m]:.3f}" for m in LOG_METHODS) for n in names]
        print(f"{src:12s}" + "".join(f"{c:>24s}" for c in cells))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--rollouts", type=int, default=200)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--mujoco-preset", default="payload", choices=("payload", "wind"))
    ap.add_argument("--signals", default="v,thrust_acc")
    ap.add_argument("--k", type=int, default=8)
    ap.add_argument("--log-duration", type=float, default=None,
                    help="s (default: each scenario's)")
    ap.add_argument("--smoke", action="store_true", help="a minimal run (tests)")
    a = ap.parse_args(argv)
    flags = ["--signals", a.signals, "--k", str(a.k), "--constant-feature"]
    if a.smoke:   # one MuJoCo target and two logs, evaluated on the training seed
        show(build(a.out, 3, 1, a.mujoco_preset, flags, a.log_duration or 1.0,
                   ("meta-learn", a.mujoco_preset), (LOGS[0], LOGS[1]), held_out=0))
        return 0
    show(build(a.out, a.rollouts, a.epochs, a.mujoco_preset, flags, a.log_duration))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
