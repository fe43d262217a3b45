"""Smoke runs of the small benchmarks: they print figures and write results.json."""

import json

from metacal.cli import main


def test_bench_sim_smoke(tmp_path, capsys):
    assert main(["bench", "sim", "--batch", "4", "--duration", "1", "--out", str(tmp_path)]) == 0
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["batch_4"]["rollout_steps_per_s"] > 0 and r["batch_1"]["steps"] == 50
    assert r["lemniscate_paper"]["tracking_rmse"] > r["lemniscate_none"]["tracking_rmse"]
    assert "rollout-steps/s" in capsys.readouterr().out


def test_bench_estimators_smoke(tmp_path, monkeypatch):
    # interpreted Functions: compiling the eight meta-* steps of the 13-feature default costs
    # ~80 s on a cold cache, and the compiled paths are checked by the C tests
    monkeypatch.setenv("METACAL_NO_COMPILE", "1")
    assert main(["bench", "estimators", "--repeat", "3", "--out", str(tmp_path)]) == 0
    r = json.loads((tmp_path / "results.json").read_text())
    assert set(r["methods"]) >= {"do", "meta-adapt-fc", "l1"}
    assert all(v["wrapper_step_us"] > 0 for v in r["methods"].values())
    assert not any(v["compiled"] for v in r["methods"].values())
    rec = r["recovery"]["tracks"]
    assert set(rec) == {"imu", "velocity"} and set(rec["imu"]) == set(r["methods"])
    assert set(rec["imu"]["do"]) == {"clean_rmse", "nan_burst", "spike", "gap", "gains"}
    # the shipped model's own gains where it carries them, the built-in ones elsewhere
    for track in ("imu", "velocity"):
        assert rec[track]["meta-adapt-fc"]["gains"].endswith("(the model's own)")
        assert f"gains/{track}/meta-adapt-fc.toml" in rec[track]["meta-adapt-fc"]["gains"]
        assert rec[track]["do"]["gains"] == "defaults"
