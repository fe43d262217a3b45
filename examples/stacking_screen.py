"""Offline screen: combinations of the tuned estimators of a held-out-condition fold.

Reads one fold written by ``examples/real_logs_loco.py`` (its ``cal.toml``, ``model/`` and
``tune/``, and the vehicle its ``tune`` ran with), runs the fold's tuned estimators over every
log of the set exactly as ``metacal evaluate --logs`` does (one batch per method, scored
against ``d_ref``), and scores, per condition, the paired RMSE ratio to the tuned ``do`` with
its 95 % interval of:

- each of ``meta-ls-fc`` and ``meta-ls-window``;
- ``mean``: the average of the ``meta-ls-fc`` and ``meta-ls-window`` estimates;
- ``mix+taps``: ``(1 - w) meta-ls-fc + w meta-ls-window + sum_j c_j r_{k-j}`` (j = 0, 1, 2),
  ``r`` the raw disturbance measurement minus the average of the two, with ``w`` and the
  ``c_j`` (shared by the axes) fitted by least squares on the training conditions' logs
  (``--train``) against ``d_ref``; nothing of a held-out log is used to fit them.

A screen for the next recipe, not an estimator of the toolkit: the combination runs offline.

    python examples/stacking_screen.py FOLD --logs-dir LOGS --train wind0,wind3p5 [--out F]

(``FOLD`` is ``OUT/extrapolate`` of ``real_logs_loco.py OUT --split extrapolate``.) Prints a
table and writes ``--out`` (default ``FOLD/stacking.json``).
"""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path

import numpy as np

from metacal.api.intervals import format_interval, ratio_interval
from metacal.api.scoring import condition_of, score_methods_on_logs, scored, scored_logs
from metacal.formats.loglabels import disturbance_measurement

COMPONENTS = ("meta-ls-fc", "meta-ls-window")
METHODS = ("do", *COMPONENTS)
TAPS = 3


def _lagged(x: np.ndarray, j: int) -> np.ndarray:
    x = np.where(np.isfinite(x), x, 0.0)
    return np.concatenate([np.zeros((j, 3)), x[:len(x) - j]])


def _design(est: dict, d_meas: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
    """(base (T, 3), regressors (T, 3, 1 + TAPS)) of log ``i``: base = meta-ls-fc, regressors
    = meta-ls-window minus it and the lagged residuals about the two's average."""
    a, b = (est[m][i] for m in COMPONENTS)
    r = d_meas - 0.5 * (a + b)
    return a, np.stack([b - a, *(_lagged(r, j) for j in range(TAPS))], axis=-1)


def screen(fold: Path, logs_dir: Path, train: list[str]) -> dict:
    """The screen of the module docstring on the fold ``fold`` and the logs of ``logs_dir``;
    returns what ``main`` writes (``ratio_to_do`` per row and condition, the fitted
    ``coefficients``, and ``train_mse``: each row's squared error pooled over the training
    logs, which the fit minimizes among the combinations it spans)."""
    tune_cfg = fold / "tune" / "config.toml"
    if not tune_cfg.is_file():
        raise SystemExit(f"{fold}: no tune/config.toml (not a real_logs_loco.py fold)")
    vehicle = tomllib.loads(tune_cfg.read_text()).get("vehicle")   # as the tuning ran
    paths = sorted(str(p) for p in logs_dir.glob("*.npz"))
    conds = sorted({condition_of(p) for p in paths}, key=lambda c: (c not in train, c))
    if not set(train) < set(conds):
        raise SystemExit(f"--train {','.join(train)}: need some, not all, of {', '.join(conds)}")
    # one condition at a time, as `metacal evaluate --logs` scores each held-out condition
    # (its logs read onto their own common rate)
    paths = [p for c in conds for p in paths if condition_of(p) == c]
    refs, d_meas, per, est = [], [], {m: [] for m in METHODS}, {m: [] for m in METHODS}
    for c in conds:
        group = [p for p in paths if condition_of(p) == c]
        logs, params, track, _, r = scored_logs(group, vehicle, reference="d_ref",
                                                calibration=fold / "cal.toml")
        pc, _, ec = score_methods_on_logs(METHODS, logs, params, track, r,
                                          gains_dir=fold / "tune", model=fold / "model")
        refs += r
        d_meas += [disturbance_measurement(log, track) for log in logs]
        for m in METHODS:
            per[m] += list(pc[m])
            est[m] += ec[m]
    per = {m: np.array(v) for m, v in per.items()}
    fit_X, fit_y = [], []
    for i, p in enumerate(paths):
        if condition_of(p) in train:
            base, X = _design(est, d_meas[i], i)
            ok = np.isfinite(refs[i]).all(axis=1)
            fit_X.append(X[ok].reshape(-1, X.shape[-1]))
            fit_y.append((refs[i] - base)[ok].reshape(-1))
    coef = np.linalg.lstsq(np.vstack(fit_X), np.concatenate(fit_y), rcond=None)[0]
    combos = {"mean": lambda i: 0.5 * (est[COMPONENTS[0]][i] + est[COMPONENTS[1]][i]),
              "mix+taps": lambda i: (lambda b, X: b + X @ coef)(*_design(est, d_meas[i], i))}
    rows = {m: (lambda i, m=m: est[m][i]) for m in METHODS[1:]} | combos
    rmse = {"do": per["do"]} | {m: np.array([scored(fn(i), refs[i]) for i in range(len(paths))])
                                 for m, fn in rows.items()}
    training = [i for i, p in enumerate(paths) if condition_of(p) in train]

    def pooled(fn) -> float:
        err = [(fn(i) - refs[i])[np.isfinite(refs[i]).all(axis=1)] for i in training]
        return float(np.mean(np.concatenate(err) ** 2))

    result = {"fold": str(fold), "train": train, "vehicle": vehicle, "conditions": conds,
              "coefficients": {"w_ls_window": float(coef[0]),
                               "taps": [float(c) for c in coef[1:]]},
              "train_mse": {m: pooled(fn) for m, fn in rows.items()}, "ratio_to_do": {}}
    for m in rows:
        result["ratio_to_do"][m] = {
            c: ratio_interval(rmse[m][idx], rmse["do"][idx])
            for c in conds for idx in [[i for i, p in enumerate(paths) if condition_of(p) == c]]}
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("fold", type=Path)
    ap.add_argument("--logs-dir", type=Path, required=True)
    ap.add_argument("--train", required=True, help="training conditions, comma-separated")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    train = a.train.split(",")
    result = screen(a.fold, a.logs_dir, train)
    coef = result["coefficients"]
    print(f"w (meta-ls-window) = {coef['w_ls_window']:.3f}, "
          f"taps = {[round(c, 4) for c in coef['taps']]}")
    conds = result["conditions"]
    print(f"{'':16s}" + "".join(f"{c + ('*' if c in train else ''):>24s}" for c in conds))
    for m, per_cond in result["ratio_to_do"].items():
        print(f"{m:16s}" + "".join(f"{format_interval(per_cond[c]):>24s}" for c in conds))
    out = a.out or a.fold / "stacking.json"
    out.write_text(json.dumps(result, indent=1))
    print(f"-> {out}")


if __name__ == "__main__":
    main()
