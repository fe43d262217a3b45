"""Defaults a user expects from the application wing: ``simulate --estimator X`` feeds the
estimate forward (and says so), ``verify`` says how to read its bounds, a default output
directory holding results is not overwritten silently; and the reports never drop a method
nor re-derive a certificate by hand."""

import json

import pytest

import metacal
from metacal.bench import figures, paper
from metacal.cli import main


@pytest.mark.parametrize("flags, fed, said", [([], True, "fed forward"),
                                              (["--no-feedforward"], False, "not fed forward")])
def test_simulate_feeds_the_estimate_forward_by_default(flags, fed, said, tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--scenario", "lemniscate", "--estimator", "meta-adapt-fc",
                 "--duration", "0.5", "--out", str(out), *flags]) == 0
    cfg = json.loads((out / "metrics.json").read_text())["config"]
    assert cfg["feedforward"] is fed and cfg["track"] == "imu"
    assert said in capsys.readouterr().out


def test_simulate_without_estimator_has_nothing_to_feed(tmp_path):
    out = tmp_path / "sim"
    assert main(["simulate", "--scenario", "hover", "--duration", "0.5", "--out", str(out)]) == 0
    assert json.loads((out / "metrics.json").read_text())["config"]["feedforward"] is False


def test_api_simulate_and_estimator_take_track():
    log = metacal.simulate("hover", "do", duration=0.2, track="velocity")
    assert log.meta is not None and log["d_hat"].shape[1] == log.t.shape[0]
    assert metacal.estimator("do", track="velocity").batched.track == "velocity"
    with pytest.raises(TypeError):
        metacal.estimator("do", sensing="velocity")   # the old name is gone


def test_verify_says_what_its_bounds_mean(capsys):
    assert main(["verify"]) == 0
    out = capsys.readouterr().out
    assert "CERTIFIED" in out and "what counts: the verdict and the decay rates" in out
    assert "e_p_ultimate_m: position error, m) are worst cases" in out


def test_default_out_with_results_is_refused_without_force(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = ["export", "acados"]
    assert main(argv) == 0
    default = tmp_path / "results" / "export"
    before = {p.name: p.read_bytes() for p in default.iterdir() if p.is_file()}
    assert before
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0] and "results/export" in err[0]
    assert {p.name: p.read_bytes() for p in default.iterdir() if p.is_file()} == before
    assert main([*argv, "--force"]) == 0
    # named explicitly it is refused the same way: only --force replaces earlier results
    assert main([*argv, "--out", str(default)]) == 2
    assert main([*argv, "--out", str(default), "--force"]) == 0


def test_figures_never_drop_a_method_the_registry_lacks():
    assert figures.order(["zz-new", "meta-adapt-fc", "none"]) == ["none", "meta-adapt-fc",
                                                                   "zz-new"]


def _repro(dt: float, values: dict) -> str:
    row = {"estimation_rmse": {"mean": 1.0, "std": 0.0}, "estimation_rmse_paper": 1.0,
           "status": "ok", "gains": {"values": values}}
    res = {"methods": {"do": dict(row, gains={"values": {"L": 2.0}}), "meta-adapt": row,
                       "meta-ls-window": dict(row, gains={"values": {}})},
           "config": {"dt": dt, "duration": 7.5,
                      "models": {"representation": {"k": 3}}}}
    return paper.reproduction_markdown(res)


def test_reproduction_lists_every_method_run():
    assert "| meta-ls-window |" in _repro(0.02, {"P": 1.0, "n_c": 5})


@pytest.mark.parametrize("dt, values, flagged", [
    (0.02, {"P": 4.0, "n_c": 5}, False),                  # 0.02 * 4 * 5 * 3 = 1.2 < 2
    (0.05, {"P": 4.0, "n_c": 5}, True),                   # the run's dt, not 0.02: 3.0 >= 2
    (0.02, {"P": 1.5, "n_c": 20, "leakage": 12.0}, True),  # 0.02 (90 + 12) >= 2: leakage counts
])
def test_reproduction_note_uses_the_certificate_at_the_runs_dt(dt, values, flagged):
    assert ("is not certified" in _repro(dt, values)) is flagged
