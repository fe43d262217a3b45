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
