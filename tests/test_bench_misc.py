"""Smoke runs of the small benchmarks: they print figures and write results.json."""

import json

from metacal.cli import main


def test_bench_sim_smoke(tmp_path, capsys):
    assert main(["bench", "sim", "--batch", "4", "--duration", "1", "--out", str(tmp_path)]) == 0
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["batch_4"]["rollout_steps_per_s"] > 0 and r["batch_1"]["steps"] == 50
    assert r["lemniscate_paper"]["tracking_rmse"] > r["lemniscate_none"]["tracking_rmse"]
    assert "rollout-steps/s" in capsys.readouterr().out


def test_bench_estimators_smoke(tmp_path):
    assert main(["bench", "estimators", "--repeat", "3", "--out", str(tmp_path)]) == 0
    r = json.loads((tmp_path / "results.json").read_text())
    assert set(r["methods"]) >= {"do", "meta-adapt-fc", "l1"}
    assert all(v["wrapper_step_us"] > 0 for v in r["methods"].values())
    rec = r["recovery"]["tracks"]
    assert set(rec) == {"imu", "velocity"} and set(rec["imu"]) == set(r["methods"])
    assert set(rec["imu"]["do"]) == {"clean_rmse", "nan_burst", "spike", "gap"}
