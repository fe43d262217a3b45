import numpy as np
import pytest
import scipy.linalg as sl

from metacal import MetacalError
from metacal.symbolic.gains import DEFAULT_GAINS, AdaptiveGains, Gains, ObserverGains, expm


def test_defaults_match_schema():
    g = DEFAULT_GAINS
    assert g.dt == 0.02
    assert np.array_equal(g.observer.L, np.diag([4.0, 4.0, 4.0]))
    assert g.observer.discretization == "euler"
    assert (g.adaptive.P, g.adaptive.n_c, g.adaptive.leakage) == (1.0, 10, 0.0)
    assert g.adaptive.theta_max == 50.0
    assert (g.l1.a_s, g.l1.cutoff, g.ls.lam, g.ls.forgetting) == (-2.0, 5.0, 0.01, 0.98)
    assert g.ls.cov_bound == 10.0
    assert (g.observer.share_noise, g.observer.share_tau) == (0.0, 2.0)
    assert (g.observer.share_corr, g.observer.share_source) == (0.0, "filtered")


def test_shipped_example_file_equals_the_defaults():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "gains_default.toml"
    assert Gains.load_toml(path) == DEFAULT_GAINS


def test_an_unknown_adaptive_key_is_refused_with_a_clear_message(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text("[adaptive]\ngamma_track = 0.0\n")
    with pytest.raises(MetacalError, match=r"g\.toml.*adaptive: unknown key\(s\) gamma_track"):
        Gains.load_toml(path)


def test_with_values_sets_the_named_gains():
    g = DEFAULT_GAINS.with_values(L=8, P=3.0, n_c=5, a_s=-4, lam=0.1, cov_bound=20.0)
    assert np.array_equal(g.observer.L, np.diag([8.0] * 3))
    assert (g.adaptive.P, g.adaptive.n_c, g.l1.a_s, g.ls.lam, g.ls.cov_bound) == (
        3.0, 5, -4.0, 0.1, 20.0)
    assert g.l1.cutoff == DEFAULT_GAINS.l1.cutoff and g.dt == DEFAULT_GAINS.dt
    with pytest.raises(MetacalError, match="unknown gain 'Q'"):
        DEFAULT_GAINS.with_values(Q=1.0)


def test_toml_round_trip(tmp_path):
    g = DEFAULT_GAINS.replace(
        dt=0.01,
        observer=ObserverGains([[3.0, 1.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 5.0]], "exact"),
        adaptive=AdaptiveGains(P=[1.0, 2.0, 3.0], n_c=5, leakage=0.1))
    path = tmp_path / "g.toml"
    g.save_toml(path)
    assert Gains.load_toml(path) == g
    assert Gains.load_toml(path) != DEFAULT_GAINS


def test_missing_sections_take_defaults(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text("dt = 0.01\n[observer]\nL = [1.0, 2.0, 3.0]\n")
    g = Gains.load_toml(path)
    assert g.dt == 0.01 and np.array_equal(np.diag(g.observer.L), [1, 2, 3])
    assert g.adaptive == DEFAULT_GAINS.adaptive and g.ls == DEFAULT_GAINS.ls


@pytest.mark.parametrize("text, match", [
    ("dtt = 0.02", "unknown gains key"),
    ("[observer]\nL = [1.0, 2.0]", "observer.L"),
    ("[observer]\nL = [1.0, -2.0, 3.0]", "positive"),
    ("[observer]\ndiscretization = 'rk4'", "discretization"),
    ("[observer]\nL = [[-4.0, 0.0, 0.0], [0.0, -4.0, 0.0], [0.0, 0.0, -4.0]]", "positive real"),
    ("[observer]\nL = [[0.0, 4.0, 0.0], [-4.0, 0.0, 0.0], [0.0, 0.0, 4.0]]", "positive real"),
    ("[observer]\ngain = 2.0", "unknown key"),
    ("[observer]\nshare_noise = -0.1", "observer.share_noise must be >= 0"),
    ("[observer]\nshare_tau = 0.0", "observer.share_tau must be positive"),
    ("[observer]\nshare_corr = -0.1", "observer.share_corr must be >= 0"),
    ("[observer]\nshare_source = 'accel'", "observer.share_source must be one of"),
    ("[adaptive]\nn_c = 0", "n_c"),
    ("[adaptive]\nP = [1.0, 2.0]", "3k"),
    ("[adaptive]\nleakage = -1.0", "leakage"),
    ("[l1]\na_s = 2.0", "negative"),
    ("[ls]\nforgetting = 1.5", "forgetting"),
    ("dt = 0", "dt must be positive"),
    ("dt = 'fast'", "dt must be a number"),
    ("observer = 3", "must be a table"),
    ("dt = = 1", "not valid TOML"),
])
def test_bad_files_are_rejected_with_one_line(tmp_path, text, match):
    path = tmp_path / "g.toml"
    path.write_text(text)
    with pytest.raises(MetacalError, match=match) as info:
        Gains.load_toml(path)
    assert "\n" not in str(info.value)


def test_missing_file():
    with pytest.raises(MetacalError, match="not found"):
        Gains.load_toml("/nonexistent/gains.toml")


def test_discrete_gain_euler_and_exact():
    L = np.array([[3.0, 1.0, 0.0], [0.0, 4.0, 2.0], [0.5, 0.0, 5.0]])
    h = 0.05
    assert np.allclose(ObserverGains(L).discrete_gain(h), h * L)
    exact = ObserverGains(L, "exact").discrete_gain(h)
    assert np.allclose(exact, np.eye(3) - sl.expm(-h * L), atol=1e-14)
    big = 30 * L
    assert np.allclose(expm(big), sl.expm(big), rtol=1e-10)


def test_P_matrix():
    assert np.array_equal(AdaptiveGains(P=2.0).P_matrix(6), 2 * np.eye(6))
    assert np.array_equal(AdaptiveGains(P=[1, 2, 3]).P_matrix(3), np.diag([1, 2, 3]))
    with pytest.raises(MetacalError):
        AdaptiveGains(P=[1, 2, 3]).P_matrix(9)


def test_gains_dt_must_match_the_loop_period():
    from metacal.symbolic.gains import check_period

    check_period(DEFAULT_GAINS, 0.02)
    with pytest.raises(MetacalError, match=r"dt = 0.01 s differs from the loop period 0.02 s"):
        check_period(DEFAULT_GAINS.replace(dt=0.01), 0.02)


def test_rederive_at_another_period_reruns_the_certificate():
    from metacal.symbolic.gains import rederive_at_period

    r = rederive_at_period(DEFAULT_GAINS, 0.01)
    assert r.gains.dt == 0.01 and r.gains.observer == DEFAULT_GAINS.observer and r.changed
    assert "re-derived from dt = 0.02 s" in r.message and r.certificate.certified
    # K = h L: contraction of I - K is 1 - 0.01 * 4 per step
    assert r.certificate.contraction == pytest.approx(0.96, abs=1e-3)
    assert not rederive_at_period(DEFAULT_GAINS, 0.02).changed
    fast = DEFAULT_GAINS.replace(observer=ObserverGains(L=[60.0] * 3))   # h L = 1.2 at 0.02
    rederive_at_period(fast, 0.01)
    with pytest.raises(MetacalError, match="not certified"):
        rederive_at_period(fast.replace(dt=0.01), 0.04)   # h L = 2.4: not a contraction
    # concurrent learning: h P n_c k = 0.04 * 1 * 10 * 4 = 1.6 < 2, at 0.06 s: 2.4
    rederive_at_period(DEFAULT_GAINS, 0.04, method="meta-adapt", k=4)
    with pytest.raises(MetacalError, match="concurrent learning"):
        rederive_at_period(DEFAULT_GAINS, 0.06, method="meta-adapt", k=4)


@pytest.mark.parametrize("cmd", [
    ["simulate", "--scenario", "hover", "--estimator", "do", "--duration", "0.1"],
])   # codegen writes a library at the gains' period (tests/test_codegen.py)
def test_cli_refuses_gains_at_another_period(cmd, tmp_path):
    import subprocess
    import sys

    g = tmp_path / "g.toml"
    g.write_text("dt = 0.01\n")
    res = subprocess.run([sys.executable, "-m", "metacal", *cmd, "--gains", str(g),
                          "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "dt = 0.01 s" in lines[0] and "0.02 s" in lines[0], res.stderr
    assert not (tmp_path / "out").exists()


def test_runner_refuses_an_estimator_built_for_another_period():
    from metacal.mpc.dfbc import DFBC
    from metacal.sim import scenarios
    from metacal.sim.runner import RunConfig, run_closed_loop
    from metacal.symbolic.estimators import Estimator
    from metacal.symbolic.params import preset

    P = preset("paper")
    sc = scenarios.build_scenario("hover", P, "none")
    cfg = RunConfig(duration=0.1)
    est = Estimator("do", P, DEFAULT_GAINS.replace(dt=0.01), "imu")
    with pytest.raises(MetacalError, match="differs from the loop period"):
        run_closed_loop(P, sc.trajectory, DFBC(P, cfg.dt_inner), est, x0=sc.x0, config=cfg)


def test_verify_certifies_the_controller_gains_and_refuses_nan(capsys):
    from metacal.cli import main as cli_main

    assert cli_main(["verify", "--kp", "nan", "nan", "nan", "--no-adaptive"]) == 2
    assert "--kp must be 3 finite positive gains" in capsys.readouterr().err



def test_share_gains_round_trip_and_are_named_gains(tmp_path):
    g = DEFAULT_GAINS.with_values(share_noise=0.4, share_tau=1.5, L=8.0, share_corr=0.2,
                                  share_source="raw")
    assert (g.observer.share_noise, g.observer.share_tau, g.observer.L[0, 0]) == (0.4, 1.5, 8.0)
    assert (g.observer.share_corr, g.observer.share_source) == (0.2, "raw")
    g.save_toml(tmp_path / "g.toml")
    assert Gains.load_toml(tmp_path / "g.toml") == g != DEFAULT_GAINS
    assert g != g.with_values(share_corr=0.1) and g != g.with_values(share_source="filtered")
