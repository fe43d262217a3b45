"""The real-log commands without surprises: the vehicle given is the vehicle used, jittered
rates are one rate, ``--gains-dir`` never falls back silently, ``train --logs`` keeps
everything under ``--out`` and says when the model loses, ``evaluate --logs`` names its
reference, plots every log and reports per condition, and tuning never stops silently at a
grid edge. Logs: :func:`metacal.bench.tune.synthetic_logs` (short, IMU, with ``d_true``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from metacal import MetacalError
from metacal.api import logs as lg
from metacal.bench.tune import synthetic_logs
from metacal.cli import main
from metacal.formats.flightlog import read_arrays, save_flight_log


def _logs(tmp_path: Path, n: int = 3, duration: float = 4.0, **kw) -> list[str]:
    return [str(p) for p in synthetic_logs(tmp_path / "logs", n, duration, **kw)]


def _rewrite(path: str, dest: Path, **changes) -> str:
    arrays = read_arrays(path)
    arrays.pop("_version")
    arrays.update(changes)
    save_flight_log(dest, arrays)
    return str(dest)


def _err_lines(capsys) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


# ----------------------------------------------------------------------- item 1: --vehicle
def _heavy(tmp_path: Path) -> Path:
    from metacal.symbolic.params import preset

    toml = tmp_path / "heavy.toml"
    preset("paper").replace(mass=2.64, thrust_max=15.0, name="heavy").save_toml(toml)
    return toml


def test_train_logs_uses_vehicle(tmp_path, capsys):
    paths = _logs(tmp_path, n=2, duration=6.0, mass=2.64)
    out = tmp_path / "model"
    base = ["train", "--logs", *paths, "--epochs", "1", "--chunk", "100", "--k", "7",
            "--history", "2", "--no-progress", "--out", str(out)]
    # the default vehicle cannot hover 2.64 kg: a one-line error that says to pass --vehicle
    assert main(base) == 2
    assert "--vehicle" in _err_lines(capsys)[-1]
    assert main([*base, "--vehicle", str(_heavy(tmp_path))]) == 0
    assert (out / "meta.json").is_file()


def test_vehicle_conflict_names_both(tmp_path, capsys):
    paths = _logs(tmp_path, n=1)
    from metacal.symbolic.params import preset

    other = preset("paper").replace(thrust_max=10.0, name="other")
    emb = json.dumps(other.to_dict())
    log = _rewrite(paths[0], tmp_path / "emb-0.npz", vehicle=np.array(emb))
    out = tmp_path / "est"
    assert main(["estimate", "--log", log, "--estimator", "do", "--vehicle", "paper",
                 "--out", str(out)]) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and "paper" in err[0] and "emb-0.npz" in err[0]
    # without --vehicle the embedded one is used, and the same given explicitly agrees
    logs, params = lg.log_vehicle(lg.load_logs([log]), None)
    assert params.thrust_max == 10.0 and logs[0].vehicle["thrust_max"] == 10.0
    other.save_toml(tmp_path / "other.toml")
    assert lg.log_vehicle(lg.load_logs([log]), tmp_path / "other.toml")[1] == params


# ----------------------------------------------------------------------- item 2: rates
def test_jittered_rates_are_one_rate(tmp_path, capsys, caplog):
    a, b = _logs(tmp_path, n=2)
    t = read_arrays(b)["t"]
    b2 = _rewrite(b, tmp_path / "jit-1.npz", t=t * 1.0004)       # 20.008 ms steps
    with caplog.at_level("INFO", logger="metacal"):
        logs = lg.load_logs([a, b2])
    assert {round(log.dt, 9) for log in logs} == {round(logs[0].dt, 9)}
    notes = [r.message for r in caplog.records if "agree within" in r.message]
    assert len(notes) == 1
    # truly different rates: resampled to the lowest one by default, --rate chooses
    c = _rewrite(b, tmp_path / "slow-1.npz", t=t * 2.0)
    caplog.clear()
    with caplog.at_level("INFO", logger="metacal"):
        logs = lg.load_logs([a, c])
    assert [round(1 / log.dt, 6) for log in logs] == [25.0, 25.0]
    assert any("lowest rate" in r.message for r in caplog.records)
    assert [round(1 / log.dt, 6) for log in lg.load_logs([a, c], rate=40.0)] == [40.0, 40.0]


def test_common_rate_tolerance():
    assert lg.common_rate([0.02, 0.02])[1] == ""
    rate, note = lg.common_rate([0.02, 0.02 * (1 + 0.9 * lg.RATE_TOLERANCE)])
    assert "agree" in note and rate == pytest.approx(1 / np.median(
        [0.02, 0.02 * (1 + 0.9 * lg.RATE_TOLERANCE)]))
    rate, note = lg.common_rate([0.02, 0.02 * (1 + 1.5 * lg.RATE_TOLERANCE)])
    assert "lowest" in note and rate == pytest.approx(1 / (0.02 * (1 + 1.5 * lg.RATE_TOLERANCE)))


# ----------------------------------------------------------------------- item 3: --gains-dir
def test_gains_dir_accepts_tune_output_and_its_gains_folder(tmp_path, capsys):
    paths = _logs(tmp_path, n=2)
    tune = tmp_path / "tune"
    assert main(["tune", "--logs", *paths, "--estimators", "do,hold", "--out", str(tune)]) == 0
    from metacal.symbolic.gains import Gains

    g = Gains.load_toml(tune / "gains" / "do.toml")
    (tune / "gains" / "do.toml").unlink()
    g.with_values(L=1.0).save_toml(tune / "gains" / "do.toml")
    res = {}
    for name, gd in (("dir", tune), ("gains", tune / "gains")):
        out = tmp_path / f"eval-{name}"
        assert main(["evaluate", "--logs", *paths, "--gains-dir", str(gd), "--estimators",
                     "do,hold", "--out", str(out)]) == 0
        res[name] = json.loads((out / "results.json").read_text())
        assert res[name]["methods"]["do"]["gains"].startswith(str(tune / "gains" / "do.toml"))
        assert res[name]["methods"]["hold"]["gains"] == "none to tune"
    assert res["dir"]["methods"]["do"]["estimation_rmse"] == \
        res["gains"]["methods"]["do"]["estimation_rmse"]
    # the edited file is what was used: not the defaults
    dflt = tmp_path / "eval-default"
    assert main(["evaluate", "--logs", *paths, "--estimators", "do", "--out", str(dflt)]) == 0
    d = json.loads((dflt / "results.json").read_text())
    assert d["methods"]["do"]["gains"] == "defaults"
    assert (d["methods"]["do"]["estimation_rmse"]["mean"]
            != res["dir"]["methods"]["do"]["estimation_rmse"]["mean"])
    capsys.readouterr()
    # a method with no gains file there: exit 2 naming the method and the directory
    assert main(["evaluate", "--logs", *paths, "--gains-dir", str(tune), "--estimators",
                 "do,l1", "--out", str(tmp_path / "eval-missing")]) == 2
    err = _err_lines(capsys)
    assert len(err) == 1 and "l1" in err[0] and str(tune) in err[0]
    assert not (tmp_path / "eval-missing" / "results.json").exists()


# ----------------------------------------------------------------------- item 8: train --logs
def test_train_logs_everything_under_out_and_validation(tmp_path, capsys):
    paths = _logs(tmp_path, n=3, duration=6.0)
    out = tmp_path / "model"
    assert main(["train", "--logs", *paths, "--epochs", "1", "--chunk", "100", "--k", "7",
                 "--history", "2", "--no-progress", "--out", str(out)]) == 0
    assert (out / "data" / "train.npz").is_file() and (out / "data" / "val.npz").is_file()
    assert not Path(str(out) + ".data").exists()
    val = json.loads((out / "validation.json").read_text())
    meta = json.loads((out / "meta.json").read_text())["metrics"]["val"]
    q = val["query_mse"]
    assert q == {"model": meta["model_mse"], "hold": meta["hold_mse"],
                 "mean-n": meta["mean_n_mse"]}
    assert val["beats"] == {"hold": q["model"] < q["hold"], "mean-n": q["model"] < q["mean-n"]}
    warned = [ln for ln in _err_lines(capsys) if ln.startswith("warning:") and "loses to" in ln]
    assert len(warned) == (not all(val["beats"].values()))


def test_train_validation_warning(tmp_path, caplog):
    from metacal.cli.train import _validation

    with caplog.at_level("INFO", logger="metacal"):
        _validation(tmp_path, {"model_mse": 0.176, "hold_mse": 0.0007, "mean_n_mse": 0.2})
    v = json.loads((tmp_path / "validation.json").read_text())
    assert v["beats"] == {"hold": False, "mean-n": True}
    [w] = [r.message for r in caplog.records if r.levelname == "WARNING"]
    assert "loses to hold" in w and "mean-n" not in w


# ----------------------------------------------------------------------- item 10: evaluate
def test_evaluate_logs_output(tmp_path, monkeypatch):
    from metacal.sim import plots

    seen = {}
    monkeypatch.setattr(plots, "plot_estimates",
                        lambda *a, **kw: seen.setdefault("estimates", (a, kw)))
    monkeypatch.setattr(plots, "plot_error_traces",
                        lambda *a, **kw: seen.setdefault("errors", (a, kw)))
    paths = _logs(tmp_path, n=4)
    named = [_rewrite(p, tmp_path / f"{c}-{i}.npz")
             for (c, i), p in zip((("calm", 0), ("calm", 1), ("gust", 0), ("gust", 1)), paths)]
    out = tmp_path / "eval"
    assert main(["evaluate", "--logs", *named, "--estimators", "do,hold", "--reference",
                 "d_ref", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    md = (out / "results.md").read_text()
    assert "tuned do" not in md and "do (default gains)" in md and "vs d_ref" in md
    # the reference is named in the legend; every log has its panel of errors
    (_, _, ref, _, title), kw = seen["estimates"]
    assert kw["ref_label"].startswith("d_ref") and "d_ref" in title
    (ts, errors, _, title), kw = seen["errors"]
    assert len(errors) == len(named) and list(ts) == list(errors)
    assert "d_ref" in title and "d_ref" in kw["ylabel"]
    # the interval is on the log scale (positive) and per condition
    h = res["methods"]["hold"]
    assert 0 < h["paired_vs_do"]["low"] <= h["paired_vs_do"]["mean"] <= h["paired_vs_do"]["high"]
    assert set(h["per_condition_vs_do"]) == {"calm", "gust"}
    assert all(v["n"] == 2 for v in h["per_condition_vs_do"].values())
    assert "| hold |" in md.split("Per condition")[1]


# ----------------------------------------------------------------------- tuning
def test_batched_logs_equal_one_at_a_time(tmp_path):
    from metacal.api.scoring import scored_logs
    from metacal.bench import tuning
    from metacal.symbolic.estimators import build_estimator
    from metacal.symbolic.gains import DEFAULT_GAINS

    paths = _logs(tmp_path, n=2, duration=2.0)
    short = _rewrite(paths[1], tmp_path / "short-1.npz",
                     **{k: v[:60] for k, v in read_arrays(paths[1]).items()
                        if k not in ("mass", "_version") and np.ndim(v) >= 1})
    logs, params, track, _, _ = scored_logs([paths[0], short])
    cands = [g for _, g in tuning.candidates("do", DEFAULT_GAINS.replace(dt=logs[0].dt))][:3]
    est = build_estimator("do", params, track, cands[0])
    index = [0, 1, 0, 1, 0, 1]
    gains = [cands[i // 2] for i in range(6)]
    batch = lg.run_estimator_on_logs(est, logs, params, index, gains)
    for b, (i, g) in enumerate(zip(index, gains)):
        one = lg.run_estimator_on_log(est, logs[i], params, gains=[g])[0]
        np.testing.assert_allclose(batch[b, :logs[i].samples], one, rtol=0, atol=1e-12)
        assert np.isnan(batch[b, logs[i].samples:]).all()


def _fake_tune(method: str, optimum: dict, **kw):
    """tune_refined on a score with a known optimum (log distance to ``optimum``)."""
    from metacal.bench import tuning
    from metacal.symbolic.gains import DEFAULT_GAINS

    def run_batch(est, gains_list, seeds):
        keys = list(optimum)
        sc = []
        for g in gains_list:
            v = {"L": g.observer.L[0][0], "P": g.adaptive.P, "n_c": g.adaptive.n_c}
            sc.append(sum(np.log(abs(v[k]) / optimum[k]) ** 2 for k in keys))
        return {"d_hat": np.array(sc)[:, None, None], "d_true": np.zeros((len(sc), 1, 1))}

    return tuning.tune_refined(method, lambda m, g: None, run_batch, [0],
                               DEFAULT_GAINS.replace(dt=0.02), **kw)


def test_refine_extends_past_grid_edge_until_certified_bound():
    from metacal.symbolic import registry

    res = _fake_tune("do", {"L": 500.0})          # far beyond the grid's 48 and h L < 2
    assert res.search == "refine"
    assert res.best_values["L"] > 48.0
    assert registry.sample_time_certified("do", res.best, None)[0]
    assert "L" in res.bounds and "certified" in res.bounds["L"]
    assert all(c["certified"] or c["score"] is None for c in res.table)
    d = res.to_dict()
    assert d["bounds_reached"] == res.bounds and "L" in d["at_grid_edge"]


def test_refine_finds_an_inner_optimum_without_bounds():
    res = _fake_tune("do", {"L": 8.0})
    assert res.best_values == {"L": 8.0} and res.bounds == {} and res.at_edge == ()
    assert len(res.table) < 7                      # fewer candidates than the full grid


def test_refine_extends_below_the_grid():
    res = _fake_tune("do", {"L": 0.001})
    assert res.best_values["L"] < 1.0
    assert "L" in res.bounds and "search limit" in res.bounds["L"]


def test_tune_cli_reports_bounds(tmp_path, capsys):
    paths = _logs(tmp_path, n=2)
    out = tmp_path / "tune"
    assert main(["tune", "--logs", *paths, "--estimators", "do,mean-n", "--out", str(out)]) == 0
    t = json.loads((out / "tuning.json").read_text())
    assert t["search"] == "refine"
    for m in ("do", "mean-n"):
        e = t["methods"][m]
        assert e["search"] == "refine" and isinstance(e["bounds_reached"], dict)
        for k, why in e["bounds_reached"].items():
            assert k in e["best"] and why
    printed = capsys.readouterr().out
    for m, e in t["methods"].items():
        if e["bounds_reached"]:
            assert "bound reached" in [ln for ln in printed.splitlines()
                                       if ln.startswith(m + " ")][0]


def test_bad_search_value_is_usage_error(tmp_path, capsys):
    paths = _logs(tmp_path, n=1)
    with pytest.raises(SystemExit) as exc:
        main(["tune", "--logs", *paths, "--search", "nope", "--out", str(tmp_path / "t")])
    assert exc.value.code == 2
    with pytest.raises(MetacalError):
        lg.log_vehicle(lg.load_logs(paths), "no-such-vehicle")


def test_loco_example_takes_track_and_references_from_existing_logs(tmp_path):
    """examples/real_logs_loco.py --existing: a real log (IMU, no d_true) is scored on the IMU
    track against d_ref only; a simulated export (d_true) also against d_true."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "examples" / "real_logs_loco.py"
    spec = importlib.util.spec_from_file_location("real_logs_loco", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    src = _logs(tmp_path, n=1)[0]
    arrays = read_arrays(src)
    assert np.isfinite(arrays["accel"]).all()
    real = {k: v for k, v in arrays.items() if k not in ("_version", "d_true")}
    save_flight_log(tmp_path / "real.npz", real)
    assert mod.track_and_references(str(tmp_path / "real.npz"), True) == ("imu", ("d_ref",))
    assert mod.track_and_references(str(tmp_path / "real.npz"), True, "velocity")[0] == "velocity"
    sim = dict(real, d_true=np.zeros_like(arrays["accel"]))
    save_flight_log(tmp_path / "sim.npz", sim)
    assert mod.track_and_references(str(tmp_path / "sim.npz"), False) == (
        "velocity", ("d_ref", "d_true"))


def test_refine_extends_the_forgetting_factor_toward_one_not_past_it():
    """0.995 is the grid's top: the refinement goes on to 0.99875, ... (the distance to 1
    shrinking at the grid's last ratio), never to a factor above 1, and stops at the optimum."""
    from metacal.bench import tuning
    from metacal.symbolic.gains import DEFAULT_GAINS

    assert tuning._beyond([0.98, 0.995], True, 1.0) == pytest.approx(0.99875)
    assert tuning._beyond([0.9, 0.95], True, None) > 1       # what the plain ratio would do

    def run_batch(est, gains_list, seeds):
        sc = [np.log((1 - g.ls.forgetting) / 3e-4) ** 2 + np.log(g.observer.L[0][0] / 2.0) ** 2
              for g in gains_list]
        return {"d_hat": np.array(sc)[:, None, None], "d_true": np.zeros((len(sc), 1, 1))}

    res = tuning.tune_refined("meta-ls-fc", lambda m, g: None, run_batch, [0],
                              DEFAULT_GAINS.replace(dt=0.02), k=4)
    f = res.best_values["forgetting"]
    assert 0.9995 < f < 1 and "forgetting" not in res.bounds
    assert all(c["values"]["forgetting"] <= 1 for c in res.table)


def test_refine_from_the_full_grid_is_the_grid_result_or_better():
    """The simulated benchmarks refine from the whole full grid (``start="full"``): every
    grid candidate is scored, so the result is the exhaustive grid's best or, past an edge,
    better than it; beyond the edge it reports the bound like ``metacal tune``."""
    from metacal.bench import tuning

    inner = _fake_tune("do", {"L": 8.0}, start="full")
    assert inner.best_values == {"L": 8.0} and inner.bounds == {}
    assert len(inner.table) >= len(tuning.GRIDS["do"]["L"])
    far = _fake_tune("do", {"L": 500.0}, start="full")
    assert far.best_values["L"] > max(tuning.GRIDS["do"]["L"])
    assert "L" in far.bounds and far.at_edge == ("L",)
    with pytest.raises(MetacalError, match="start must be"):
        _fake_tune("do", {"L": 8.0}, start="middle")


def _share_runs(refs, noise, err_of):
    """A fake run_estimator_on_logs: hold returns reference + noise, any other estimator
    reference + err_of(its gains) (the share's effect is given)."""
    def run(est, logs_, params, index, gains):
        if est == "hold":
            return np.stack([refs[i] + noise[i] for i in index])
        return np.stack([refs[i] + err_of(g.observer) for i, g in zip(index, gains)])
    return run


def test_fit_share_measures_the_noise_and_keeps_it_only_when_it_helps(monkeypatch):
    """fit_share sets share_noise to the variance of hold's output about the reference, scores
    every share_corr and keeps the best only when the score falls (faked runs: the share's
    effect is given); without the velocity track no raw measurement is tried."""
    import types

    from metacal.bench import logtuning
    from metacal.bench.tuning import TuningResult
    from metacal.symbolic.gains import DEFAULT_GAINS

    rng = np.random.default_rng(0)
    logs = [types.SimpleNamespace(samples=200) for _ in range(3)]
    refs = [rng.normal(size=(200, 3)) for _ in logs]
    noise = [0.5 * rng.normal(size=(200, 3)) for _ in logs]
    res = TuningResult("meta-ls-fc", {"L": 2.0}, DEFAULT_GAINS, 0.2, (0, 1, 2))
    # best at share_corr 0.1 s: 0.1 + |corr - 0.1|
    monkeypatch.setattr(logtuning, "run_estimator_on_logs", _share_runs(
        refs, noise, lambda o: 0.2 if o.share_noise == 0 else 0.1 + abs(o.share_corr - 0.1)))
    fitted = logtuning.fit_share(res, lambda m, g: m, logs, refs, None)
    want = float(np.mean(np.concatenate(noise) ** 2))
    assert fitted.best.observer.share_noise == pytest.approx(want)
    assert (fitted.best.observer.share_corr, fitted.best.observer.share_source) == (0.1, "filtered")
    assert fitted.best_values == {"L": 2.0, "share_noise": pytest.approx(want), "share_corr": 0.1,
                                  "share_source": "filtered"}
    assert fitted.best_score == pytest.approx(0.1)
    # the correlation times at the measured variance, then the noise scales at the best time
    at_n = [r["values"]["share_corr"] for r in fitted.table
            if r["values"]["share_noise"] == pytest.approx(want)]
    assert at_n == list(logtuning.SHARE_CORR)
    assert sorted(r["values"]["share_noise"] / want for r in fitted.table
                  if r["values"]["share_corr"] == 0.1) == pytest.approx(logtuning.SHARE_SCALE)
    assert all(r["certified"] for r in fitted.table) and not fitted.bounds
    monkeypatch.setattr(logtuning, "run_estimator_on_logs", _share_runs(
        refs, noise, lambda o: 0.2 if o.share_noise == 0 else 0.3))
    assert logtuning.fit_share(res, lambda m, g: m, logs, refs, None) is res


def test_fit_share_tries_the_raw_measurement_and_extends_the_correlation_grid(monkeypatch):
    """On the velocity track the raw velocity difference is a candidate too, with its own noise
    variance; a best share_corr at the grid's end doubles it until it is inside, and one at
    SHARE_CORR_MAX is reported as a bound."""
    import types

    from metacal.bench import logtuning
    from metacal.bench.tuning import TuningResult
    from metacal.formats import loglabels
    from metacal.symbolic.gains import DEFAULT_GAINS

    rng = np.random.default_rng(1)
    logs = [types.SimpleNamespace(samples=100) for _ in range(2)]
    refs = [rng.normal(size=(100, 3)) for _ in logs]
    noise = [0.3 * rng.normal(size=(100, 3)) for _ in logs]
    raw = {id(log): r + 2.0 * rng.normal(size=(100, 3)) for log, r in zip(logs, refs)}
    monkeypatch.setattr(loglabels, "disturbance_measurement",
                        lambda log, track, params=None: raw[id(log)])
    res = TuningResult("meta-ls-fc", {"L": 2.0}, DEFAULT_GAINS, 0.5, (0, 1))

    def err(target):   # best with the raw measurement at share_corr = target
        return lambda o: (0.5 if o.share_noise == 0 else
                          0.1 + abs(o.share_corr - target) + (o.share_source != "raw"))

    monkeypatch.setattr(logtuning, "run_estimator_on_logs", _share_runs(refs, noise, err(1.6)))
    fitted = logtuning.fit_share(res, lambda m, g: m, logs, refs, None, track="velocity")
    o = fitted.best.observer
    assert (o.share_source, o.share_corr) == ("raw", 1.6) and not fitted.bounds
    want = float(np.mean(np.concatenate([raw[id(log)] - r for log, r in zip(logs, refs)]) ** 2))
    assert o.share_noise == pytest.approx(want)
    assert sorted({r["values"]["share_corr"] for r in fitted.table
                   if r["values"]["share_source"] == "raw"}) == [0.0, 0.03, 0.1, 0.2, 0.4, 0.8,
                                                                1.6, 3.2]
    monkeypatch.setattr(logtuning, "run_estimator_on_logs", _share_runs(   # better ever longer
        refs, noise, lambda o: 0.5 if o.share_noise == 0 else 0.4 - 0.01 * o.share_corr))
    edge = logtuning.fit_share(res, lambda m, g: m, logs, refs, None, track="velocity")
    assert edge.best.observer.share_corr == logtuning.SHARE_CORR_MAX
    assert "share_corr" in edge.bounds
    # a bound reached by the measurement not kept is not reported
    monkeypatch.setattr(logtuning, "run_estimator_on_logs", _share_runs(
        refs, noise, lambda o: 0.5 if o.share_noise == 0 else
        (0.4 - 0.01 * o.share_corr if o.share_source == "raw" else 0.1 + abs(o.share_corr - 0.2))))
    kept = logtuning.fit_share(res, lambda m, g: m, logs, refs, None, track="velocity")
    assert (kept.best.observer.share_source, kept.best.observer.share_corr) == ("filtered", 0.2)
    assert not kept.bounds


def test_fit_share_scales_the_measured_noise_and_searches_the_correlation_again(monkeypatch):
    """share_noise is searched as a multiple of the measured variance at the best correlation
    time (halved while the smallest wins), then share_corr again at the best scale; a best
    scale at the smallest allowed is reported as a bound."""
    import types

    from metacal.bench import logtuning
    from metacal.bench.tuning import TuningResult
    from metacal.symbolic.gains import DEFAULT_GAINS

    rng = np.random.default_rng(2)
    logs = [types.SimpleNamespace(samples=100) for _ in range(2)]
    refs = [rng.normal(size=(100, 3)) for _ in logs]
    noise = [0.4 * rng.normal(size=(100, 3)) for _ in logs]
    n = float(np.mean(np.concatenate(noise) ** 2))
    res = TuningResult("meta-ls-fc", {"L": 2.0}, DEFAULT_GAINS, 0.5, (0,))

    def err(o):   # best at scale 1/8; the best correlation time moves with the scale
        if o.share_noise == 0:
            return 0.5
        scale = o.share_noise / n
        return (0.1 + 0.05 * abs(np.log2(scale / 0.125))
                + 0.1 * abs(o.share_corr - (0.03 if scale > 0.3 else 0.4)))

    monkeypatch.setattr(logtuning, "run_estimator_on_logs", _share_runs(refs, noise, err))
    fitted = logtuning.fit_share(res, lambda m, g: m, logs, refs, None)
    o = fitted.best.observer
    assert o.share_noise / n == pytest.approx(0.125) and o.share_corr == 0.4
    assert fitted.best_score == pytest.approx(0.1) and not fitted.bounds
    monkeypatch.setattr(logtuning, "run_estimator_on_logs", _share_runs(   # ever less noise
        refs, noise, lambda o: 0.5 if o.share_noise == 0 else 0.2 + o.share_noise))
    edge = logtuning.fit_share(res, lambda m, g: m, logs, refs, None)
    assert edge.best.observer.share_noise / n == pytest.approx(logtuning.SHARE_SCALE_RANGE[0])
    assert edge.bounds["share_noise"].startswith("smallest tried")
