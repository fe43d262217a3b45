"""End to end on realistic exported logs, leave one condition out:
simulate --export-log (several conditions) -> calibrate -> train --logs -> tune --logs ->
evaluate --logs on the held-out condition (velocity-only track, reference d_ref)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from metacal.cli import main

# condition = (scenario, mismatch); two flights (seeds) each
CONDITIONS = {"circle-nominal": ("circle", "none"), "circle-wind": ("circle", "paper"),
              "lemniscate-wind": ("lemniscate", "paper")}
HELD_OUT = "lemniscate-wind"


def _example(name: str):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_simulate_calibrate_train_tune_evaluate_loco(tmp_path):
    logs = {}
    for cond, (scenario, mismatch) in CONDITIONS.items():
        for seed in (0, 1):
            path = tmp_path / f"{cond}-{seed}.npz"
            assert main(["simulate", "--scenario", scenario, "--mismatch", mismatch,
                         "--track", "velocity", "--duration", "6", "--seed", str(seed),
                         "--out", str(tmp_path / "sim" / f"{cond}-{seed}"),
                         "--export-log", str(path)]) == 0
            logs.setdefault(cond, []).append(str(path))
    train = [p for c, ps in logs.items() if c != HELD_OUT for p in ps]
    test = logs[HELD_OUT]
    cal = tmp_path / "cal.toml"
    # 6 s velocity-only circles do not identify the command delay (the delay-edge and curve
    # gates refuse them): kept with --force, which this pipeline test is about
    assert main(["calibrate", "--logs", *train, "--vehicle", "paper", "--out", str(cal)]) == 2
    assert main(["calibrate", "--logs", *train, "--vehicle", "paper", "--out", str(cal),
                 "--force"]) == 0
    common = ["--calibration", str(cal), "--track", "velocity"]
    model = tmp_path / "model"
    assert main(["train", "--logs", *train, "--out", str(model), "--epochs", "2",
                 "--support", "10", "--k", "7", "--history", "2", "--labels", "d_ref",
                 "--chunk", "100",
                 "--no-progress", *common]) == 0
    assert (model / "data" / "val.npz").is_file() and not (tmp_path / "model.data").exists()
    # the query labels are d_ref; validation holds out whole flights (every fifth log)
    meta = json.loads((model / "meta.json").read_text())
    assert meta["data"]["val_rollouts"] >= 1
    # the --logs recipe: per-axis encoder of v, thrust_acc, d_meas_prev with a learned prior
    assert meta["signals"] == ["v", "thrust_acc", "d_meas_prev"]
    assert meta["architecture"]["per_axis"] and meta["architecture"]["constant_feature"]
    # ... with one linear feature per axis beside the network's, trained with offsets
    assert meta["architecture"]["linear"] == 1 and meta["training"]["offset"] == 1.0
    with np.load(model / "weights.npz") as w:
        assert w["theta0"].shape == (21,) and w["L0"].shape == (1, 9)
    estimators = "do,hold,mean-n,meta-ls-fc,meta-ls-window"
    assert main(["tune", "--logs", *train, "--estimators", estimators, "--model", str(model),
                 "--grid", "coarse", "--reference", "d_ref", "--out", str(tmp_path / "tune"),
                 *common]) == 0
    tuning = json.loads((tmp_path / "tune" / "tuning.json").read_text())
    assert tuning["reference"] == "d_ref" and tuning["dt"] == pytest.approx(0.02)
    assert all(c["certified"] or c["values"] != tuning["methods"][m]["best"]
               for m in tuning["methods"] for c in tuning["methods"][m]["candidates"])
    out = tmp_path / "eval"
    assert main(["evaluate", "--logs", *test, "--model", str(model), "--gains-dir",
                 str(tmp_path / "tune"), "--estimators", estimators, "--reference", "d_ref",
                 "--out", str(out), *common]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["reference"] == "d_ref" and res["track"] == "velocity"
    assert set(res["methods"]) == set(estimators.split(","))
    for e in res["methods"].values():
        assert set(e["estimation_rmse"]["per_log"]) == set(test)
        assert e["estimation_rmse"]["mean"] == pytest.approx(
            np.mean(list(e["estimation_rmse"]["per_log"].values())))
        r = e["paired_vs_do"]
        assert 0 < r["low"] <= r["mean"] <= r["high"]
    r = res["methods"]["do"]["paired_vs_do"]
    assert (r["mean"], r["low"], r["high"]) == (1.0, 1.0, 1.0)
    # on the velocity track the tuned filter beats the raw velocity difference on the logs it
    # was tuned on (circles); on the held-out lemniscate, faster, it lags, and the learned
    # estimator, which predicts from the state, beats it
    assert tuning["methods"]["do"]["best_score"] < tuning["methods"]["hold"]["best_score"]
    assert (res["methods"]["meta-ls-fc"]["estimation_rmse"]["mean"]
            < 0.9 * res["methods"]["do"]["estimation_rmse"]["mean"])
    assert "| do |" in (out / "results.md").read_text()
    # the offline dataset evaluation compares with the tuned filter, not only hold
    assert main(["evaluate", "--data", str(model / "data" / "val.npz"), "--model",
                 str(model), "--out", str(tmp_path / "offline")]) == 0
    off = json.loads((tmp_path / "offline" / "results.json").read_text())
    assert off["filter_mse"] < off["hold_mse"] and off["filter_L"] in (
        1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 48.0)
    # the offline combination screen on this fold: every row scored on every condition, and
    # its least-squares mix no worse on the training logs than the combinations it spans
    screen = _example("stacking_screen").screen(tmp_path, tmp_path, [
        c for c in CONDITIONS if c != HELD_OUT])
    rows = ("meta-ls-fc", "meta-ls-window", "mean", "mix+taps")
    assert set(screen["ratio_to_do"]) == set(rows)
    assert all(set(screen["ratio_to_do"][m]) == set(CONDITIONS) for m in rows)
    mse = screen["train_mse"]
    assert mse["mix+taps"] <= min(mse[m] for m in rows[:3]) * (1 + 1e-9)
