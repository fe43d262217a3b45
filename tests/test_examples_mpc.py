"""The MPC example scripts in their smoke mode: each claim they print holds."""

import importlib.util
import json
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"_ex_{name}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_mpc_with_meta_estimator_beats_dfbc_with_do(tmp_path):
    res = _load("mpc_lemniscate").main(["--smoke", "--out", str(tmp_path)])
    mpc, dfbc = res["mpc+meta-adapt-fc"], res["dfbc+do"]
    assert mpc["tracking_rmse"] < dfbc["tracking_rmse"]
    assert mpc["estimation_rmse"] < dfbc["estimation_rmse"]
    assert len(list(tmp_path.glob("*.png"))) == 2


def test_thrust_limits_example_shows_the_fallback_chain(tmp_path):
    res = _load("mpc_thrust_limits").main(["--smoke", "--out", str(tmp_path)])
    plain, outage = res["mpc"], res["mpc_with_outage"]
    assert plain["status_counts"]["shifted"] == plain["status_counts"]["fallback"] == 0
    assert plain["saturated_fraction"] > 0.5              # the rotor limits are active
    tl = outage["timeline"]
    first = tl.index("shifted")
    # max_shifted = 5 shifted steps, then the fallback until the outage ends, then ok again
    assert tl[first:first + 5] == ["shifted"] * 5 and tl[first + 5] == "fallback"
    assert tl[-1] == "ok" and "ok" in tl[:first]
    assert plain["tracking_rmse"] < res["dfbc"]["tracking_rmse"]


def test_disturbance_prediction_along_the_horizon_beats_a_held_estimate(tmp_path):
    res = _load("mpc_disturbance_prediction").main(["--smoke", "--out", str(tmp_path)])
    assert res["predicted"] < 0.9 * res["constant"]


def test_tracking_tuning_example_compares_two_rankings(tmp_path):
    res = _load("mpc_tracking_tuning").main(["--smoke", "--out", str(tmp_path)])
    assert res["methods"]["hold"]["difference"]["mean"] == 0.0   # no gains: the same runs
    for score, order in res["rankings"].items():
        key = f"{score}_tuned"
        means = [res["methods"][m][key] for m in order]
        assert means == sorted(means)
    rec = json.loads((tmp_path / "tracking" / "tuning.json").read_text())
    assert rec["do"]["tuning"]["score"] == "mean tracking RMSE (m) over seeds"
    assert (tmp_path / "comparison.json").exists()


def test_compare_estimators_notebook_smoke(tmp_path, monkeypatch):
    """Both trackers with every estimator: any estimate fed forward beats none; the shipped
    .ipynb has the cells of its jupytext source and no outputs."""
    import jupytext
    import nbformat

    monkeypatch.setenv("MPLBACKEND", "Agg")
    res = _load("mpc_compare_estimators").main(["--smoke", "--out", str(tmp_path)])
    for controller, rows in res.items():
        assert len(rows) >= 9
        worst = max(r["tracking_rmse"] for m, r in rows.items() if m != "none")
        assert worst < rows["none"]["tracking_rmse"], controller
    assert len(list(tmp_path.glob("*.png"))) == 2

    def cells(nb):
        return [(c.cell_type, c.source.strip()) for c in nb.cells]
    ipynb = nbformat.read(EXAMPLES / "mpc_compare_estimators.ipynb", as_version=4)
    assert cells(ipynb) == cells(jupytext.read(EXAMPLES / "mpc_compare_estimators.py"))
    assert not [c for c in ipynb.cells if c.cell_type == "code" and c.get("outputs")]
