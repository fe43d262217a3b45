"""Estimators (issue 3): observer theory, adaptive law, LS, robustness, determinism."""

import casadi as ca
import numpy as np
import pytest

from metacal.mpc.dfbc import DFBC
from metacal.sim import metrics, scenarios
from metacal.sim.disturbances import ConstantForce, PlantMismatch
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic.estimators import Estimator
from metacal.symbolic.gains import DEFAULT_GAINS, AdaptiveGains, ObserverGains
from metacal.symbolic.measurement import Measurement
from metacal.symbolic.observers import ESTIMATOR_NAMES, ridge_window
from metacal.symbolic.params import preset

P = preset("paper")
DT = 0.02


class SyntheticRep:
    """A state-dependent tanh basis on the velocity window (stands in for a trained one)."""

    signals = ("v",)

    def __init__(self, history=1, k=3, seed=0):
        self.history, self.k = history, k
        z = ca.SX.sym("z", 3 * (history + 1))
        W = np.random.default_rng(seed).normal(size=(k, z.shape[0])) * 0.5
        self.phi = ca.Function("phi", [z], [ca.tanh(ca.mtimes(ca.DM(W), z) + 0.2)])


def _imu_stream(v, d, thrust=None):
    """Measurements with q = identity so that d_meas = accel - (T/m) e3 exactly."""
    T = len(v)
    thrust = np.full(T, 4 * P.hover_thrust) if thrust is None else thrust
    accel = d + np.stack([np.zeros(T), np.zeros(T), thrust / P.mass], axis=1)
    q = np.tile([1.0, 0, 0, 0], (T, 1))
    return [Measurement(k * DT, np.zeros((1, 3)), v[k:k + 1], q[k:k + 1], np.zeros((1, 3)),
                        accel[k:k + 1]) for k in range(T)], np.tile(thrust[:, None] / 4, (1, 4))


def _replay(est, meas, u):
    est.reset(1)
    out = []
    for k, m in enumerate(meas):
        out.append(est.step(m, u[k - 1:k] if k else u[:1])[0])
    return np.array(out)


def test_fc_observer_error_decay_and_theorem1_bound():
    """d = Phi(z) theta* + gamma with theta = theta* fixed: e = d_hat - d decays at the rate
    set by L and stays within sup|gamma_dot| / lambda_min(L) (paper Theorem 1)."""
    rep = SyntheticRep(history=0)
    theta_star = np.array([0.5, -1.0, 0.3, 1.2, 0.4, -0.2, 0.1, 0.6, 2.0])
    x = ca.SX.sym("x", 13)
    phi = rep.phi(x[3:6])
    model = ca.Function("drag_model", [x], [ca.mtimes(ca.diagcat(phi.T, phi.T, phi.T),
                                                        ca.DM(theta_star))])
    T = 1500
    t = np.arange(T) * DT
    v = np.stack([np.sin(0.7 * t), np.cos(0.5 * t), 0.3 * np.sin(1.3 * t)], axis=1)
    gamma = 1.5 + np.stack([0.8 * np.sin(2.0 * t), 0.5 * np.cos(1.0 * t), 0.3 * np.sin(3 * t)], 1)
    gamma_dot_max = np.max(np.linalg.norm(np.diff(gamma, axis=0) / DT, axis=1))
    d = np.array([np.array(model(np.r_[0, 0, 0, vk, 1, 0, 0, 0, 0, 0, 0])).ravel()
                  for vk in v]) + gamma
    L = 5.0
    gains = DEFAULT_GAINS.replace(observer=ObserverGains(L=[L] * 3))
    est = Estimator("vanilla-nn", P, gains, "imu", drag_model=model)
    meas, u = _imu_stream(v, d)
    e = np.linalg.norm(_replay(est, meas, u) - d, axis=1)
    bound = gamma_dot_max / L
    settled = t > 5 * (1 / L) + 0.5
    assert np.all(e[settled] <= bound * 1.02), (e[settled].max(), bound)
    # initial decay: e_k ~ (1 - hL)^k |gamma_0| while gamma_dot is small relative
    k = 10
    assert e[k] < (1 - DT * L) ** k * e[0] + k * DT * gamma_dot_max
    # a gain outside the bound's assumptions: with L much smaller the bound is violated
    slow = Estimator("vanilla-nn", P, DEFAULT_GAINS.replace(observer=ObserverGains(L=[0.2] * 3)),
                     "imu", drag_model=model)
    e_slow = np.linalg.norm(_replay(slow, meas, u) - d, axis=1)
    assert e_slow[settled].max() > bound


def test_do_equals_fc_observer_with_zero_model():
    x = ca.SX.sym("x", 13)
    zero = ca.Function("drag_model", [x], [ca.DM.zeros(3)])
    rng = np.random.default_rng(0)
    T = 200
    v, d = rng.normal(size=(T, 3)), rng.normal(size=(T, 3))
    meas, u = _imu_stream(v, d)
    a = _replay(Estimator("do", P, DEFAULT_GAINS, "imu"), meas, u)
    b = _replay(Estimator("vanilla-nn", P, DEFAULT_GAINS, "imu", drag_model=zero), meas, u)
    np.testing.assert_allclose(a, b, atol=1e-14)


def test_auxiliary_form_equals_velocity_difference_form():
    """Paper eq. 10 (auxiliary variable, forward Euler) is the DO on unfiltered velocity
    differences: d_hat_k - d_hat_{k-1} = hL (d_meas_k - d_hat_{k-1})."""
    rng = np.random.default_rng(1)
    T = 100
    v = np.cumsum(rng.normal(size=(T, 3)) * 0.05, axis=0)
    meas = [Measurement(k * DT, np.zeros((1, 3)), v[k:k + 1], np.array([[1.0, 0, 0, 0]]),
                        np.zeros((1, 3)), None) for k in range(T)]
    u = np.full((T, 4), P.hover_thrust * 1.1)
    d_hat = _replay(Estimator("do", P, DEFAULT_GAINS, "velocity", form="auxiliary"), meas, u)
    L = DEFAULT_GAINS.observer.L[0, 0]
    a_nom = np.array([0, 0, -9.81 + 4 * P.hover_thrust * 1.1 / P.mass])
    expect = np.zeros((T, 3))
    for k in range(1, T):
        d_meas = (v[k] - v[k - 1]) / DT - a_nom
        expect[k] = expect[k - 1] + DT * L * (d_meas - expect[k - 1])
    np.testing.assert_allclose(d_hat, expect, atol=1e-9)


def test_concurrent_learning_converges_and_lyapunov_decreases():
    rep = SyntheticRep(history=1)
    theta_star = np.array([1.0, -2.0, 0.5, 0.3, 0.8, -1.1, 2.0, 0.1, -0.4])
    T = 3000
    t = np.arange(T) * DT
    v = np.stack([np.sin(0.9 * t), np.sin(1.7 * t + 1), np.cos(1.1 * t)], axis=1)
    z = np.concatenate([np.vstack([v[:1], v[:-1]]), v], axis=1)   # [v_{k-1}, v_k]
    phis = np.array([np.array(rep.phi(zk)).ravel() for zk in z])
    d = np.stack([phis @ theta_star[3 * a:3 * a + 3] for a in range(3)], axis=1)
    gains = DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=0.5, n_c=10))
    est = Estimator("meta-adapt", P, gains, "imu", representation=rep)
    meas, u = _imu_stream(v, d)
    est.reset(1)
    sl = est.spec.state_slices["theta"]
    V = []
    for m in meas:
        est.step(m, u[:1])
        err = est.state[0, sl] - theta_star
        V.append(err @ err / 0.5)
    V = np.array(V)
    assert V[-1] < 1e-4 * V[0]
    assert np.all(np.diff(V[10:]) <= 1e-12)  # non-increasing once the buffer is full
    np.testing.assert_allclose(est.state[0, sl], theta_star, atol=1e-2)


def test_windowed_ridge_equals_batch_block_diagonal_solve():
    rng = np.random.default_rng(2)
    n, k, lam = 9, 3, 0.01
    phis, D = rng.normal(size=(n, k)), rng.normal(size=(n, 3))
    # the block-diagonal regression of the paper, eq. (inner problem), done naively
    Phi = np.vstack([np.kron(np.eye(3), phis[i][None, :]) for i in range(n)])  # (3n, 3k)
    Delta = D.reshape(-1)
    theta = np.linalg.solve(Phi.T @ Phi + lam * np.eye(3 * k), Phi.T @ Delta)
    from metacal.training.dataset import ridge_theta

    Theta_np = ridge_theta(phis[None], D[None], lam)[0]       # the offline (numpy) twin
    np.testing.assert_allclose(Theta_np.T.reshape(-1), theta, atol=1e-12)
    Theta_ca = np.array(ridge_window(ca.DM(phis), ca.DM(D), lam))
    np.testing.assert_allclose(Theta_ca, Theta_np, atol=1e-12)


def _hover_run(name, force, duration=8.0, track="ideal", rep=None, gains=DEFAULT_GAINS):
    sc = scenarios.build_scenario("hover", P, "none")
    cfg = RunConfig(duration=duration, feedforward=False)
    est = Estimator(name, P, gains, track, representation=rep) if name != "vanilla-nn" else None
    log = run_closed_loop(P, sc.trajectory, DFBC(P, cfg.dt_inner), est, x0=sc.x0, config=cfg,
                          mismatch=PlantMismatch.nominal(P), force=force,
                          sensors=Sensors(SensorConfig(track=track)))
    return log


SAFE_GAINS = DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=0.5, n_c=10))


@pytest.mark.parametrize("name", [n for n in ESTIMATOR_NAMES if n not in ("none", "vanilla-nn")])
def test_constant_force_at_hover_error_below_5_percent(name):
    f = np.array([1.0, -0.8, 0.5])
    gains = DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=2.0, n_c=10))
    log = _hover_run(name, ConstantForce(f), duration=10.0, rep=SyntheticRep(), gains=gains)
    d_true = log["d_true"][0]
    settled = log.t >= 8.0
    err = np.linalg.norm(log["d_hat"][0][settled] - d_true[settled], axis=1)
    assert np.max(err) < 0.05 * np.linalg.norm(d_true[settled], axis=1).min()


def _lag(t, est, truth):
    lags = np.arange(0, 60)
    errs = [np.mean((est[lag:] - truth[: len(truth) - lag]) ** 2) for lag in lags]
    return lags[int(np.argmin(errs))] * (t[1] - t[0])


@pytest.mark.parametrize("name", ["hold", "mean-n", "do", "l1", "meta-adapt-fc", "meta-ls-fc"])
def test_sinusoidal_force_lag_reported(name, record_property):
    from metacal.sim.disturbances import FourierForce

    force = FourierForce(np.zeros((1, 3)), np.array([[[1.0], [0.0], [0.0]]]), [0.5],
                         np.zeros((1, 3, 1)))
    log = _hover_run(name, force, duration=10.0, rep=SyntheticRep(), gains=SAFE_GAINS)
    lag = _lag(log.t, log["d_hat"][0, 100:, 0], log["d_true"][0, 100:, 0])
    record_property("lag_s", float(lag))
    print(f"{name}: lag {lag:.3f} s under a 0.5 Hz sinusoidal force")
    assert lag < 0.6  # any estimator following a 0.5 Hz force at all lags less than this


def test_two_runs_identical_after_reset():
    sc = scenarios.build_scenario("lemniscate", P, "paper")
    cfg = RunConfig(duration=2.0, feedforward=True)
    est = Estimator("meta-adapt-fc", P, SAFE_GAINS, "imu", representation=SyntheticRep())
    ctrl = DFBC(P, cfg.dt_inner)
    logs = [run_closed_loop(P, sc.trajectory, ctrl, est, x0=sc.x0, config=cfg,
                            mismatch=sc.mismatch, force=sc.force) for _ in range(2)]
    np.testing.assert_array_equal(logs[0]["d_hat"], logs[1]["d_hat"])
    np.testing.assert_array_equal(logs[0]["x_true"], logs[1]["x_true"])


@pytest.mark.parametrize("track", ["imu", "velocity"])
def test_nan_samples_do_not_poison_state(track):
    sc = scenarios.build_scenario("lemniscate", P, "paper")
    cfg = RunConfig(duration=4.0, feedforward=False)
    log = run_closed_loop(P, sc.trajectory, DFBC(P, cfg.dt_inner), None, x0=sc.x0, config=cfg,
                          mismatch=sc.mismatch, force=sc.force,
                          sensors=Sensors(SensorConfig(track=track)))
    fl = log.flight_log(0)
    rng = np.random.default_rng(3)
    bad = rng.random(len(fl["t"])) < 0.05
    bad[0] = False
    for key in ("v", "q"):
        fl[key] = fl[key].copy()
        fl[key][bad] = np.nan
    for name in ("do", "l1", "meta-adapt-fc", "meta-ls-fc", "mean-n"):
        est = Estimator(name, P, SAFE_GAINS, track, representation=SyntheticRep())
        est.reset(1)
        out = []
        for k in range(len(fl["t"])):
            m = Measurement(fl["t"][k], fl["p"][k:k + 1], fl["v"][k:k + 1], fl["q"][k:k + 1],
                            fl["omega"][k:k + 1], fl["accel"][k:k + 1] if track == "imu" else None)
            u = fl["rotor_thrust"][k - 1:k] if k else np.full((1, 4), P.hover_thrust)
            out.append(est.step(m, u)[0])
        out = np.array(out)
        assert np.all(np.isfinite(out)), name
        assert est.missing[0] == bad.sum()
        # the estimate recovers: after the data returns it still follows the truth
        err = metrics.rmse(out[100:] - fl["d_true"][100:])
        assert err < 1.5, (name, err)


def _write_log(tmp_path, nan_fraction=0.0, drop=None, reshape=None):
    from metacal.io import save_npz

    sc = scenarios.build_scenario("lemniscate", P, "paper")
    cfg = RunConfig(duration=3.0, feedforward=False)
    log = run_closed_loop(P, sc.trajectory, DFBC(P, cfg.dt_inner), None, x0=sc.x0, config=cfg,
                          mismatch=sc.mismatch, force=sc.force)
    fl = {k: np.array(v, dtype=float) for k, v in log.flight_log(0).items()}
    if nan_fraction:
        bad = np.random.default_rng(5).random(len(fl["t"])) < nan_fraction
        bad[0] = False
        for key in ("p", "v", "accel"):
            fl[key][bad] = np.nan
    if drop:
        fl.pop(drop)
    if reshape:
        fl[reshape] = fl[reshape][:, :2]
    path = tmp_path / "log.npz"
    save_npz(path, **fl)
    return path


def test_estimate_cli_replays_log_with_nans(tmp_path, capsys):
    import json

    from metacal.cli import main

    path = _write_log(tmp_path, nan_fraction=0.05)
    for name in ("do", "l1", "mean-n", "hold"):
        out = tmp_path / name
        assert main(["estimate", "--log", str(path), "--estimator", name, "--out", str(out)]) == 0
        with np.load(out / "estimates.npz") as data:
            assert data["d_hat"].shape == (150, 3)
            assert np.all(np.isfinite(data["d_hat"]))
        m = json.loads((out / "metrics.json").read_text())
        n_bad = int(np.sum(np.random.default_rng(5).random(150)[1:] < 0.05))  # as _write_log
        assert m["missing_samples"] == n_bad and m["estimation_rmse"] < 2.0
    assert "estimation RMSE" in capsys.readouterr().out


@pytest.mark.parametrize("kind", ["missing", "shape", "notafile"])
def test_estimate_cli_bad_logs_one_line(tmp_path, kind):
    import subprocess
    import sys

    if kind == "missing":
        path = _write_log(tmp_path, drop="q")
    elif kind == "shape":
        path = _write_log(tmp_path, reshape="v")
    else:
        path = tmp_path / "x.npz"
        path.write_text("not an npz")
    res = subprocess.run([sys.executable, "-m", "metacal", "estimate", "--log", str(path),
                          "--estimator", "do", "--out", str(tmp_path / "o")],
                         capture_output=True, text=True)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_build_estimator_with_shipped_models(name):
    from metacal.symbolic import representation as rp
    from metacal.symbolic.estimators import build_estimator

    m = Measurement(0.0, np.zeros((2, 3)), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)),
                    np.zeros((2, 3)), np.tile([0.0, 0, 9.81], (2, 1)))
    # the shipped default carries a learned prior theta0: its first estimate at rest is the
    # prior's prediction, the same for both rows and below 1 m/s^2
    est = build_estimator(name, P, "imu")
    est.reset(2)
    d = est.step(m, np.full((2, 4), P.hover_thrust))
    assert np.all(np.isfinite(d)) and np.allclose(d[0], d[1]) and np.abs(d).max() < 1.0
    # the meta-learn model has no prior: at rest with the hover thrust the measured
    # disturbance is zero; every estimate starts at zero except vanilla-nn's: its model d_m
    # of the measured state, after one observer step w = K (0 - d_m), d_hat = (1 - h L) d_m
    est = build_estimator(name, P, "imu", model_dir=rp.default_model_dir().parent / "meta-learn")
    est.reset(2)
    d = est.step(m, np.full((2, 4), P.hover_thrust))
    expected = np.zeros((2, 3))
    if name == "vanilla-nn":
        from metacal.symbolic import representation as rp

        drag = rp.load_drag_model(rp.default_drag_dir())
        expected[:] = (1 - DT * 4.0) * np.array(drag(m.state()[0])).ravel()
    np.testing.assert_allclose(d, expected, atol=1e-9)


def test_online_window_matches_offline_signals():
    """The estimator's z window (inside the CasADi state) equals the window built offline from
    the logged signals with the training convention (time-major, newest last), including the
    derived ``thrust_acc`` and ``d_meas_prev`` signals."""
    from metacal.symbolic import dmeas, window
    from metacal.symbolic import quadrotor as quad
    from metacal.symbolic import representation as rp

    rep = rp.load_representation(rp.default_model_dir())
    assert {"thrust_acc", "d_meas_prev"} <= set(rep.signals)
    sc = scenarios.build_scenario("lemniscate", P, "paper")
    cfg = RunConfig(duration=1.0, feedforward=True)
    est = Estimator("meta-adapt-fc", P, SAFE_GAINS, "imu", representation=rep)
    log = run_closed_loop(P, sc.trajectory, DFBC(P, cfg.dt_inner), est, x0=sc.x0, config=cfg,
                          mismatch=sc.mismatch, force=sc.force)
    fl = log.flight_log(0)
    # d_meas_prev_k = d_meas_{k-1} of the IMU track (thrust applied over [t_{k-1}, t_k)),
    # zero at the first sample
    hover = float(quad.mixer_matrix(P)[0] @ quad.hover_input(P))
    thrust_prev = np.concatenate([[hover], fl["thrust"][:-1]])
    d_meas = dmeas.from_imu(fl["q"], fl["accel"], thrust_prev, P, fl["v"])
    fl["d_meas_prev"] = np.concatenate([np.zeros((1, 3)), d_meas[:-1]])
    s = rep.sample(fl)
    z_offline = np.concatenate([s[-1 - lag] for lag in range(rep.history, -1, -1)])
    np.testing.assert_allclose(est.state[0, est.spec.state_slices["z"]], z_offline, atol=1e-12)
    np.testing.assert_allclose(window.newest(z_offline, rep.signal_dim), s[-1])


class LinearRep:
    """One feature linear in the newest velocity's x component: unbounded, as a linear block."""

    signals, history, k = ("v",), 0, 1

    def __init__(self):
        z = ca.SX.sym("z", 3)
        self.phi = ca.Function("phi", [z], [z[0]])


def test_cl_step_stays_a_contraction_when_a_linear_feature_exceeds_the_certified_bound():
    """The sample-time certificate (dt P n_c k < 2) assumes |phi_j| <= 1. At phi = 3 the
    unguarded Euler step (dt P n_c phi^2 = 14.4) would overshoot and diverge to the projection
    radius; the law's excitation scaling keeps it a contraction and theta converges."""
    from metacal.symbolic.registry import sample_time_certified

    gains = DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=8.0, n_c=10))
    assert sample_time_certified("meta-adapt", gains, 1)[0]      # 0.02 * 8 * 10 * 1 = 1.6
    T = 300
    d = np.tile([1.5, -0.6, 0.9], (T, 1))
    meas, u = _imu_stream(np.tile([3.0, 0.0, 0.0], (T, 1)), d)
    est = Estimator("meta-adapt", P, gains, "imu", representation=LinearRep())
    d_hat = _replay(est, meas, u)
    assert np.all(np.isfinite(d_hat))
    np.testing.assert_allclose(d_hat[-50:], d[-50:], atol=1e-6)


@pytest.mark.parametrize("share", [(0.0, "filtered"), (0.1, "filtered"), (0.1, "raw")])
@pytest.mark.parametrize("track", ["imu", "velocity"])
@pytest.mark.parametrize("name", ["meta-adapt", "meta-adapt-fc", "meta-ls-fc", "meta-ls-window"])
def test_measurement_share_is_a_kalman_filter_of_the_model_residual(name, track, share):
    """observer.share_noise = n, share_corr = c, share_source: the output is d_hat + e, e the
    scalar Kalman estimate per axis of the residual r = y - d_hat as an AR(1) of correlation
    phi = exp(-dt / c) (0 at c = 0: d_hat + beta r, beta = m / (m + n)) with process variance
    m (1 - phi^2), m = max(s - n, 0), s the residual variance averaged at a = dt / share_tau;
    y = hold's output, or the raw velocity difference (recovered from hold's low-pass) -- sample
    by sample against a numpy twin, with a gap in the stream (where no fresh velocity difference
    exists, s holds and the held d_meas stands in for the raw one); the laws' states are
    untouched (d_hat is the output without the share)."""
    from metacal.symbolic.builder import VELOCITY_DMEAS_CUTOFF

    corr, source = share
    rng = np.random.default_rng(3)
    T = 160
    t = np.arange(T) * DT
    v = np.stack([np.sin(t), np.cos(0.7 * t), 0.2 * t], axis=1)
    d = np.stack([0.5 + 2.0 * np.sin(3 * t), -0.2 + 0 * t, 0.1 * np.cos(t)], axis=1)
    meas, u = _imu_stream(v, d + rng.normal(0, 0.3, (T, 3)))
    for k in range(70, 75):                               # a gap: nothing measured
        meas[k] = Measurement(meas[k].t, *(np.full_like(x, np.nan) for x in (
            meas[k].p, meas[k].v, meas[k].q, meas[k].omega, meas[k].accel)))
    if track == "velocity":
        meas = [Measurement(m.t, m.p, m.v, m.q, m.omega, None) for m in meas]
    n, tau = (0.05 if track == "imu" else 0.001), 0.5
    shared = SAFE_GAINS.replace(observer=ObserverGains(
        L=SAFE_GAINS.observer.L, share_noise=n, share_tau=tau, share_corr=corr,
        share_source=source))
    est0 = Estimator(name, P, SAFE_GAINS, track, representation=SyntheticRep())
    d0 = _replay(est0, meas, u)
    out = _replay(Estimator(name, P, shared, track, representation=SyntheticRep()), meas, u)
    hold = _replay(Estimator("hold", P, SAFE_GAINS, track), meas, u)
    y = hold.copy()
    if source == "raw" and track == "velocity":          # undo hold's first-order low-pass
        lp = 1 - np.exp(-VELOCITY_DMEAS_CUTOFF * DT)
        y[1:] = hold[:-1] + (hold[1:] - hold[:-1]) / lp
    phi = np.exp(-DT / corr) if corr > 0 else 0.0
    a, s, e, cov, expect = DT / tau, np.full(3, n), np.zeros(3), np.zeros(3), d0.copy()
    used = [np.isfinite(m.v).all() for m in meas]
    for k in range(T):
        fresh = k > 0 and used[k - 1] and used[k]
        if not used[k]:
            expect[k] = expect[k - 1]                    # held, as every output is
            continue
        e_pred, p_pred = phi * e, phi * phi * cov + np.maximum(s - n, 0) * (1 - phi * phi)
        r = (y[k] if fresh else hold[k]) - d0[k]    # no raw difference: the held d_meas
        g = p_pred / (p_pred + n)
        e, cov = e_pred + g * (r - e_pred), (1 - g) * p_pred
        if fresh:                           # no fresh measurement after the gap: s holds
            s = s + a * (r * r - s)
        expect[k] = d0[k] + e
    np.testing.assert_allclose(out, expect, atol=1e-9)
    assert np.max(np.abs(out - d0)) > 0.05                # the share acted
