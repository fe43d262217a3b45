"""Benchmarks of issue 5: metrics, tuning, result schemas, smoke runs of table1/push/demo."""

import json

import numpy as np
import pytest

from metacal import MetacalError
from metacal.bench import common, report, tuning
from metacal.cli import main as cli_main
from metacal.sim import metrics
from metacal.sim.disturbances import synthetic_push_profile
from metacal.symbolic.gains import Gains
from metacal.symbolic.params import preset

P = preset("paper")


# ------------------------------------------------------------------------------- metrics


def test_metrics_on_hand_computed_arrays():
    # two samples, three axes: e_0 = [3, 4, 0], e_1 = [0, 0, 0]
    e = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    assert metrics.rmse(e) == pytest.approx(np.sqrt(25 / 6))
    np.testing.assert_allclose(metrics.rmse_axes(e), [np.sqrt(4.5), np.sqrt(8), 0])
    # paper metric: mean ||e_t|| / sqrt(n) = (5 + 0)/2 / sqrt(3)
    assert metrics.paper_metric(e, 3) == pytest.approx(2.5 / np.sqrt(3))
    assert metrics.paper_metric(e, metrics.PAPER_N_ESTIMATION) == pytest.approx(2.5 / np.sqrt(12))
    # batched: leading axis kept
    eb = np.stack([e, 2 * e])
    np.testing.assert_allclose(metrics.rmse(eb), [np.sqrt(25 / 6), 2 * np.sqrt(25 / 6)])


def test_best_lag_recovers_a_known_delay():
    dt = 0.02
    t = np.arange(500) * dt
    truth = np.stack([np.sin(2 * np.pi * 0.5 * t), np.cos(2 * np.pi * 0.3 * t), 0 * t], -1)
    delayed = np.roll(truth, 7, axis=0)
    delayed[:7] = truth[0]
    assert metrics.best_lag(delayed, truth, dt) == pytest.approx(7 * dt)
    assert metrics.best_lag(truth, truth, dt) == pytest.approx(0.0)
    # an estimate ahead of the truth: negative lag when allowed
    ahead = np.roll(truth, -3, axis=0)
    assert metrics.best_lag(ahead[:-3], truth[:-3], dt, 1.0, -0.2) == pytest.approx(-3 * dt)
    both = metrics.best_lag(np.stack([delayed, truth]), np.stack([truth, truth]), dt)
    np.testing.assert_allclose(both, [7 * dt, 0.0])


def test_summary_mean_and_sample_std():
    s = common.summary([1.0, 2.0, 3.0])
    assert s == {"mean": 2.0, "std": pytest.approx(1.0)}
    assert common.summary([4.0]) == {"mean": 4.0, "std": 0.0}
    assert common.summary([1.0, np.nan]) == {"mean": None, "std": None}


def test_goal_check_is_computed_from_the_numbers():
    def row(e, t):
        return {"estimation_rmse": {"mean": e, "std": 0.0}, "tracking_rmse": {"mean": t, "std": 0}}

    m = {"do": row(1.0, 0.10), "l1": row(0.8, 0.12), "hold": row(0.7, 0.08),
         "mean-n": row(0.6, 0.09), "meta-adapt-fc": row(0.5, 0.06)}
    g = report.goal_check(m)
    assert g["estimation"]["best_baseline"] == "l1"
    assert g["estimation"]["reduction"] == pytest.approx(1 - 0.5 / 0.8)
    assert g["tracking"]["best_baseline"] == "do"
    assert g["passed"] is True
    m["meta-adapt-fc"] = row(0.65, 0.06)          # 18.75 % only, and worse than mean-n
    g = report.goal_check(m)
    assert g["passed"] is False and g["estimation"]["beats_trivial"]["mean-n"] is False
    assert "not met" in report.goal_text(g)
    del m["meta-adapt-fc"]
    assert report.goal_check(m)["passed"] is None


# -------------------------------------------------------------------------------- tuning


def test_grids_and_paper_gains():
    c = tuning.candidates("meta-adapt-fc")
    assert len(c) == np.prod([len(v) for v in tuning.GRIDS["meta-adapt-fc"].values()])
    vals, g = c[0]
    assert g.adaptive.P == vals["P"] and g.adaptive.n_c == vals["n_c"]
    np.testing.assert_allclose(np.diag(g.observer.L), vals["L"])
    assert len(tuning.candidates("do", grid="coarse")) < len(tuning.candidates("do"))
    assert tuning.candidates("hold") == [({}, tuning.DEFAULT_GAINS)]
    _, pg = tuning.paper_gains("l1")
    assert (pg.l1.a_s, pg.l1.cutoff) == (-2.0, 0.25)
    _, pg = tuning.paper_gains("meta-adapt", "push")
    assert (pg.adaptive.P, pg.adaptive.n_c) == (2.0, 5)
    with pytest.raises(MetacalError):
        tuning.apply(Gains(), bogus=1.0)


class _FakeLog(dict):
    pass


def test_tune_picks_lowest_score_and_batches_by_buffer_length():
    calls = []

    def make(method, gains):
        return {"n_c": gains.adaptive.n_c}

    def run_batch(est, gains_list, seeds):
        calls.append((est["n_c"], len(gains_list)))
        assert all(g.adaptive.n_c == est["n_c"] for g in gains_list)
        err = np.array([abs(np.log(g.adaptive.P / 0.3)) + 0.01 * abs(g.adaptive.n_c - 5)
                        + 0.1 * s / 1e4 for g, s in zip(gains_list, seeds)])
        d = np.zeros((len(gains_list), 5, 3))
        return _FakeLog(d_hat=d + err[:, None, None], d_true=d)

    res = tuning.tune("meta-adapt", make, run_batch, seeds=[10000, 10001], k=3)
    assert res.best_values == {"P": 0.3, "n_c": 5}
    n_p = len(tuning.GRIDS["meta-adapt"]["P"])
    assert sorted(calls) == [(n, 2 * n_p) for n in tuning.GRIDS["meta-adapt"]["n_c"]]
    assert res.at_edge == ()
    d = res.to_dict()
    assert d["best"] == res.best_values and len(d["candidates"]) == len(calls) * n_p


def test_tune_never_picks_an_uncertified_gain():
    """A candidate that scores best but whose discrete law can overshoot at full excitation
    (h P n_c k >= 2) is not chosen; the certified runner-up is."""
    def make(method, gains):
        return {"n_c": gains.adaptive.n_c}

    def run_batch(est, gains_list, seeds):
        # the score prefers large P: P = 30 would win without the certificate
        err = np.array([1.0 / g.adaptive.P for g in gains_list])
        d = np.zeros((len(gains_list), 5, 3))
        return _FakeLog(d_hat=d + err[:, None, None], d_true=d)

    res = tuning.tune("meta-adapt", make, run_batch, seeds=[10000], k=3)
    h, P, n_c = 0.02, res.best_values["P"], res.best_values["n_c"]
    assert h * P * n_c * 3 < 2
    assert res.best_values == {"P": 10.0, "n_c": 2}      # 0.02 * 10 * 2 * 3 = 1.2
    flags = [c["certified"] for c in res.to_dict()["candidates"]]
    assert not all(flags) and any(flags)
    with pytest.raises(MetacalError):
        tuning.tune("meta-adapt", make, run_batch, seeds=[10000])   # k unknown


# ---------------------------------------------------------------------------- push force


def test_synthetic_push_profile_is_like_the_recording():
    for seed in range(3):
        f = synthetic_push_profile(np.random.default_rng(seed), 42.0, 0.02)
        assert f.shape == (2100, 3)
        rate = np.abs(np.diff(f, axis=0)) / 0.02
        assert rate.max() <= 14.0 + 1e-6
        horiz = np.linalg.norm(f[:, :2], axis=1)
        assert 1.2 < horiz.max() < 2.8 * 2          # pushes of 1.5-2.8 N (may overlap a little)
        late = np.abs(f[500:, 2])
        assert late.min() > 0.8 - 2.8 * np.sin(np.deg2rad(15)) - 1e-9 and late.max() < 1.7 + 2.8
    a = synthetic_push_profile(np.random.default_rng(1))
    np.testing.assert_array_equal(a, synthetic_push_profile(np.random.default_rng(1)))


# ------------------------------------------------------------------------- smoke runs


def _synthetic_models():
    """A tiny hand-made representation (phi = tanh(v / 3), k = 3) and drag model, so the
    model-based methods run without the shipped artifacts."""
    from metacal.symbolic import representation as rp

    w = {"W0": np.eye(3), "b0": np.zeros(3), "x_mean": np.zeros(3), "x_std": np.full(3, 3.0)}
    rep = rp.Representation(rp.build_phi(w), 0, ("v",), 3, 3)
    W0 = np.zeros((3, 13))
    W0[:, 3:6] = 0.1 * np.eye(3)
    dw = {"W0": W0, "b0": np.zeros(3), "W1": -np.diag([6.0, 6.0, 1.0]), "b1": np.zeros(3),
          "x_mean": np.zeros(13), "x_std": np.ones(13)}
    return common.Models(P, rep, rp.build_drag_model(dw), "synthetic", "synthetic")


def _check_schema(res, keys):
    assert set(res) >= {"methods", "config"}
    json.dumps(res)                                 # serializable as written
    for name, row in res["methods"].items():
        for k in keys:
            assert k in row, (name, k)
        for k in ("estimation_rmse", "tracking_rmse"):
            if k in keys:
                assert set(row[k]) == {"mean", "std"}
        if row.get("status") == "ok":
            assert row["estimation_rmse"]["mean"] >= 0


def test_table1_smoke_schema_and_files(tmp_path):
    from metacal.bench.table1 import run_table1
    from metacal.symbolic.gains import Gains

    models = _synthetic_models()
    models.drag_model = None
    models.errors["drag"] = "no drag model in this test"
    res = run_table1(P, track="imu", seeds=2, tuning_seeds=1, duration=1.0, grid="coarse",
                     methods=("none", "hold", "do", "vanilla-nn", "meta-adapt-fc"),
                     models=models, out=tmp_path, log=lambda *a: None)
    _check_schema(res, ("estimation_rmse", "tracking_rmse", "estimation_rmse_paper",
                        "tracking_rmse_paper"))
    m = res["methods"]
    assert m["vanilla-nn"]["status"] == common.UNAVAILABLE
    assert m["vanilla-nn"]["estimation_rmse"]["mean"] is None
    assert m["none"]["estimation_rmse"]["mean"] > m["do"]["estimation_rmse"]["mean"]
    assert m["meta-adapt-fc"]["status"] == "ok"
    fit = res["representation_fit"]
    assert 0 <= fit["phi_plus_constant_residual_rmse"] <= fit["d_true_rms"] + 1e-9
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["methods"].keys() == m.keys()
    assert on_disk["config"]["seeds"] == [0, 1]
    assert on_disk["config"]["tuning_seeds"] == [common.TUNING_SEED0]
    g = Gains.load_toml(tmp_path / m["do"]["gains"]["file"])
    np.testing.assert_allclose(np.diag(g.observer.L), m["do"]["gains"]["values"]["L"])
    for f in ("table.md", "report.md", "tuning.json", "trajectory_3d.png", "seed_rmse.png",
              "error_traces.svg", "estimates.png", "theta.png", "certificate_region.svg"):
        assert (tmp_path / f).is_file(), f
    assert "model not available" in (tmp_path / "table.md").read_text()


def test_table1_ideal_uses_paper_gains_and_compares(tmp_path):
    from metacal.bench.table1 import run_table1

    res = run_table1(P, track="ideal", seeds=1, duration=1.0, methods=("none", "hold", "do"),
                     models=_synthetic_models(), out=tmp_path, log=lambda *a: None,
                     figures=False)
    assert res["config"]["gains_source"] == "paper"
    assert res["methods"]["do"]["gains"]["values"] == {"L": 2.0}
    text = (tmp_path / "report.md").read_text()
    assert "Reproduction" in text and "0.738" in text        # the paper's DO number beside ours


def test_push_smoke_with_recorded_file(tmp_path):
    from metacal.bench.push import run_push

    t = np.arange(150) * 0.02
    force = np.stack([np.where((t > 0.5) & (t < 2.0), 2.0, 0.0), 0 * t, 0 * t + 1.0], 1)
    path = tmp_path / "f.csv"
    np.savetxt(path, force, delimiter=",")
    res = run_push(P, force_file=path, seeds=1, tuning_seeds=1, duration=3.0, grid="coarse",
                   methods=("none", "hold", "do", "meta-ls-fc"), models=_synthetic_models(),
                   out=tmp_path / "out", log=lambda *a: None)
    _check_schema(res, ("estimation_rmse", "lag_s"))
    m = res["methods"]
    assert m["none"]["lag_s"] is None
    assert 0.0 <= m["do"]["lag_s"] <= 1.0 and m["hold"]["lag_s"] == pytest.approx(0, abs=0.02)
    assert m["do"]["estimation_rmse"]["mean"] < m["none"]["estimation_rmse"]["mean"]
    assert (tmp_path / "out" / "push_estimates.png").is_file()
    assert res["config"]["force_file"] == str(path)


def test_bench_cli_rejects_bad_input(tmp_path, capsys):
    assert cli_main(["bench", "push", "--force-file", str(tmp_path / "missing.npz"), "--seeds", "1",
                     "--out", str(tmp_path)]) == 2
    assert "force file not found" in capsys.readouterr().err
    assert cli_main(["bench", "table1", "--methods", "bogus", "--out", str(tmp_path)]) == 2


@pytest.mark.slow
def test_demo_quick_end_to_end(tmp_path, capsys):
    """The quick demo runs, its report comes from its results files alone, and --docs
    publishes a page (with its data and figures) that the staleness check accepts."""
    from metacal.bench import demo_page
    from metacal.bench.demo import QUICK

    out, docs = tmp_path / "demo", tmp_path / "docs"
    docs.mkdir()
    (docs / "index.md").write_text("# index\n")
    assert cli_main(["demo", "--quick", "--out", str(out), "--docs", str(docs)]) == 0
    printed = capsys.readouterr().out
    assert "| meta-adapt-fc |" in printed
    report_md = (out / "report.md").read_text()
    assert "## Table I" in report_md and "## Push-rod forces" in report_md
    assert "## MPC against DFBC" in report_md
    assert report_md == demo_page.report_markdown(*_demo_parts(out))
    for sub in ("table1", "push"):
        res = json.loads((out / sub / "results.json").read_text())
        assert set(res["methods"]) == set(common.METHODS)
        _check_schema(res, ("estimation_rmse",))
    page = (docs / "results.md").read_text()
    assert all(f"| {m} |" in page for m in common.METHODS)
    models = {"representation": common.Models.load(preset("paper")).model_dir}
    assert demo_page.stale(docs, models, QUICK) == []
    # the check can fail: a number changed in the data, a figure gone, other settings
    data = docs / demo_page.DATA / "table1" / "results.json"
    original = data.read_text()
    res = json.loads(original)
    res["methods"]["meta-adapt-fc"]["estimation_rmse"]["mean"] += 0.5
    data.write_text(json.dumps(res))
    assert demo_page.stale(docs, models, QUICK) == [
        "docs/results.md differs from the page its data renders to"]
    data.write_text(original)
    assert "the data came from other demo settings (quick mode)" in demo_page.stale(
        docs, models, {**QUICK, "push": {}})
    next((docs / demo_page.IMAGES).rglob("*.png")).unlink()
    assert any("is missing" in w for w in demo_page.stale(docs, models, QUICK))


def _demo_parts(out):
    from metacal.bench import demo_page

    summary, parts = demo_page.load(out)
    return summary, parts["table1"], parts["push"], parts["reproduction"]


@pytest.mark.parametrize("cmd, names", [
    (["demo", "--quick", "--model", "MISSING"], "meta-adapt, meta-adapt-fc, meta-ls-fc"),
    (["bench", "table1", "--model", "MISSING"], "meta-adapt, meta-adapt-fc, meta-ls-fc"),
    (["bench", "push", "--drag-model", "MISSING", "--methods", "do,vanilla-nn"], "vanilla-nn"),
])
def test_commands_refuse_methods_that_cannot_run(cmd, names, tmp_path, capsys):
    cmd = [str(tmp_path / "nope") if c == "MISSING" else c for c in cmd]
    assert cli_main([*cmd, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert f"cannot run {names}:" in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_corrupt_model_is_named(tmp_path):
    bad = tmp_path / "model"
    bad.mkdir()
    (bad / "weights.npz").write_bytes(b"not a zip")
    models = common.Models.load(P, bad, tmp_path / "nodrag")
    assert models.representation is None and str(bad) in models.errors["representation"]
    models.require(["none", "do"])
    with pytest.raises(MetacalError, match=r"cannot run meta-ls-fc, vanilla-nn: .*model"):
        models.require(["do", "meta-ls-fc", "vanilla-nn"])
