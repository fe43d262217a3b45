"""One bad sample must not disable the vehicle: DFBC and estimator guards, innovation gating,
re-initialization after a gap (all inside the CasADi step Functions)."""

import casadi as ca
import numpy as np
import pytest

from metacal.mpc.dfbc import DFBC
from metacal.sim import scenarios
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic import guard
from metacal.symbolic.estimators import Estimator
from metacal.symbolic.gains import DEFAULT_GAINS
from metacal.symbolic.measurement import Measurement
from metacal.symbolic.params import preset

P = preset("paper")
DT = 0.02


class OneBadEstimate:
    """d_hat = 0 except ``value`` at sample ``k``."""

    def __init__(self, value, k=50):
        self.value, self.k = np.asarray(value, dtype=float), k

    def reset(self, batch):
        self.i = 0

    def step(self, meas, u_prev):
        self.i += 1
        return np.tile(self.value if self.i == self.k else np.zeros(3), (meas.batch, 1))


@pytest.mark.parametrize("value, rejected", [([0.0, 0.0, 9.81], 0), ([np.nan, 0.0, 0.0], 1)])
def test_one_bad_estimate_does_not_latch_the_dfbc(value, rejected):
    sc = scenarios.build_scenario("hover", P, "none")
    cfg = RunConfig(duration=3.0, feedforward=True)
    ctrl = DFBC(P, cfg.dt_inner)
    log = run_closed_loop(P, sc.trajectory, ctrl, OneBadEstimate(value), x0=sc.x0, config=cfg,
                          sensors=Sensors(SensorConfig(track="ideal")))
    err = np.linalg.norm(log["x_true"][0, :, :3] - log["p_ref"][0], axis=1)
    # latched before: zero thrust forever, 44 m fall in 3 s; now a dip of a few cm at most
    assert err.max() < 0.05 and err[-1] < 0.03
    assert log["thrust"][0, 60:].min() > 0.5 * P.mass * 9.81
    assert np.all(np.isfinite(ctrl.state)) and ctrl.rejected[0] == rejected


def test_dfbc_functions_hold_the_last_good_command_and_restart_a_nan_state():
    ctrl = DFBC(P, 0.005)
    ctrl.reset(2)
    x = np.tile(np.r_[0, 0, 1.5, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0.0], (2, 1))
    x[1, 3] = np.nan                                   # one NaN in the measured state

    class Ref:
        p, v, a, j = np.tile([0, 0, 1.5], (2, 1)), np.zeros((2, 3)), np.zeros((2, 3)), \
            np.zeros((2, 3))
        yaw, yaw_rate = np.zeros(2), np.zeros(2)

    cmd = ctrl.outer(0.0, x, Ref, np.zeros((2, 3)))
    np.testing.assert_allclose(cmd.thrust, P.mass * 9.81, rtol=1e-12)   # hover, held
    assert list(ctrl.rejected_outer) == [0, 1]
    ctrl.state[:] = np.nan                              # a poisoned controller state
    u, _ = ctrl.inner(np.nan_to_num(x), cmd)
    assert np.all(np.isfinite(ctrl.state)) and np.all(np.isfinite(u))
    np.testing.assert_allclose(u, P.hover_thrust, rtol=1e-9)
    u, _ = ctrl.inner(x, cmd)                           # NaN state in: last command held
    np.testing.assert_allclose(u[1], P.hover_thrust, rtol=1e-9)
    assert list(ctrl.rejected_inner) == [0, 1]


def test_thrust_direction_defined_when_a_des_passes_through_g():
    from metacal.mpc.dfbc import build_dfbc_outer

    f = build_dfbc_outer(P)
    x = np.r_[0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0.0]
    z = np.zeros(3)
    for dz in (9.81, 9.81 + 1e-12, 20.0):               # a_des - g - d_hat: zero or downward
        T, R, w, ok = f(x, z, z, z, z, 0, 0, [0.0, 0.0, dz], 1.0, np.eye(3), z)
        assert float(ok) == 1 and np.all(np.isfinite(np.array(R)))
        np.testing.assert_allclose(np.array(R), np.eye(3), atol=1e-12)
        assert 0 < float(T) <= P.mass * 1.0 + 1e-9     # at most MIN_THRUST_ACC upward


class Rep:
    signals, history, k = ("v",), 1, 4

    def __init__(self):
        z = ca.SX.sym("z", 6)
        W = np.random.default_rng(0).normal(size=(4, 6)) * 0.5
        self.phi = ca.Function("phi", [z], [ca.tanh(ca.DM(W) @ z + 0.3)])


def _stream(T=400, track="imu"):
    """A hover-like stream with a slowly varying disturbance and sensor noise."""
    rng = np.random.default_rng(1)
    t = np.arange(T) * DT
    d = np.stack([1.0 + 0.5 * np.sin(0.7 * t), 0.5 * np.cos(0.5 * t), 0.2 + 0 * t], 1)
    v = np.cumsum(d, axis=0) * DT * 0.0 + 0.3 * np.stack([np.sin(t), np.cos(t), 0 * t], 1)
    a_true = np.gradient(v, DT, axis=0)
    thrust = np.full(T, 4 * P.hover_thrust)
    # level attitude: specific force = v_dot - g, with v_dot = g + T/m e3 + d ... choose d
    # so that the velocity is the given one: d = v_dot - g - T/m e3 = a_true - (T/m - g) e3
    d = a_true - np.stack([0 * t, 0 * t, thrust / P.mass - 9.81], 1)
    accel = a_true + [0, 0, 9.81] + rng.normal(0, 0.2, (T, 3))
    vm = v + rng.normal(0, 0.01, (T, 3))
    q = np.tile([1.0, 0, 0, 0], (T, 1))
    return dict(v=vm, accel=accel if track == "imu" else None, q=q, d=d,
                u=np.tile(thrust[:, None] / 4, (1, 4)))


def _replay(est, s, u=None, v=None, accel=None):
    u = s["u"] if u is None else u
    v = s["v"] if v is None else v
    accel = s["accel"] if accel is None else accel
    est.reset(1)
    out = []
    for k in range(len(v)):
        m = Measurement(k * DT, np.zeros((1, 3)), v[k:k + 1], s["q"][k:k + 1],
                        np.zeros((1, 3)), None if accel is None else accel[k:k + 1])
        out.append(est.step(m, u[k - 1:k] if k else u[:1])[0])
    return np.array(out)


@pytest.mark.parametrize("name, track", [("do", "imu"), ("meta-ls-fc", "imu"),
                                         ("meta-adapt-fc", "velocity"), ("l1", "velocity")])
def test_impossible_thrust_sample_is_rejected_and_counted(name, track):
    s = _stream(track=track)
    est = Estimator(name, P, DEFAULT_GAINS, track, representation=Rep())
    clean = _replay(est, s)
    u = s["u"].copy()
    u[150] = 1e6 / 4                                    # one 1e6 N thrust sample
    out = _replay(est, s, u=u)
    assert est.invalid[0] == 1 and est.missing[0] == 0
    # knocked out for seconds before; now one held sample, then (the laws with memory
    # missing one sample) the clean estimate again
    assert np.max(np.abs(out - clean)) < 0.5
    np.testing.assert_allclose(out[200:], clean[200:], atol=0.05)


@pytest.mark.parametrize("name", ["do", "meta-adapt-fc", "meta-ls-fc", "l1"])
def test_no_spike_after_a_nan_burst_on_the_velocity_track(name):
    s = _stream(track="velocity")
    est = Estimator(name, P, DEFAULT_GAINS, "velocity", representation=Rep())
    v = s["v"].copy()
    v[200:250] = np.nan                                 # 50 samples, 1 s
    out = _replay(est, s, v=v)
    assert est.missing[0] == 50
    held = np.linalg.norm(out[249] - s["d"][250])
    after = np.linalg.norm(out[250:260] - s["d"][250:260], axis=1)
    # spikes of 29-100 m/s^2 before; now never worse than the held estimate (plus noise)
    assert after.max() < held + 0.5, (after.max(), held)
    assert np.all(np.isfinite(est.state))


def test_innovation_gate_rejects_an_outlier_and_follows_a_step():
    s = _stream()
    est = Estimator("do", P, DEFAULT_GAINS.with_values(L=16.0), "imu")
    clean = _replay(est, s)
    acc = s["accel"].copy()
    acc[150] += [0.0, 40.0, 0.0]                         # one accelerometer spike
    out = _replay(est, s, accel=acc)
    assert est.gated[0] == 1
    assert np.max(np.abs(out - clean)) < 0.3             # ungated: 16 * 0.02 * 40 = 12.8
    acc = s["accel"].copy()
    acc[150:] += [0.0, 40.0, 0.0]                        # a real, lasting step of 40 m/s^2
    out = _replay(est, s, accel=acc)
    assert est.gated[0] == guard.GATE_MAX_STREAK         # followed after the bounded streak
    np.testing.assert_allclose(out[250:, 1] - clean[250:, 1], 40.0, atol=0.1)


def test_step_function_treats_non_finite_valid_samples_as_missing():
    """What the generated C sees: no Python wrapper, a NaN sample with valid = 1."""
    est = Estimator("meta-adapt-fc", P, DEFAULT_GAINS, "imu", representation=Rep())
    fn, x = est.spec.step, est.spec.x0
    y = np.r_[0, 0, 1, 0.1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0.5, 0, 9.81]
    u = np.full(4, P.hover_thrust)
    for _ in range(5):
        x, d = fn(x, y, u, est.pvec[0], 1.0)
    bad = y.copy()
    bad[14] = np.nan
    x2, d2 = fn(x, bad, u, est.pvec[0], 1.0)
    x2 = np.array(x2).ravel()
    sl = est.spec.state_slices
    assert np.all(np.isfinite(x2)) and x2[sl["n_invalid"]][0] == 1 and x2[sl["gap"]][0] == 1
    np.testing.assert_array_equal(np.array(d2), np.array(d))


def test_generated_c_has_the_guards(monkeypatch):
    """The compiled step Function (what ``metacal codegen`` ships) rejects a NaN sample flagged
    valid and a 1e6 N thrust sample by itself, and the DFBC inner loop restarts a NaN state."""
    from metacal.mpc.dfbc import build_dfbc_inner
    from metacal.symbolic.codegen import compile_shared

    monkeypatch.delenv("METACAL_NO_COMPILE", raising=False)
    est = Estimator("do", P, DEFAULT_GAINS, "imu")
    fn = compile_shared(est.spec.step)
    if fn is None:
        pytest.skip("no C compiler")
    x = est.spec.x0
    y = np.r_[0, 0, 1, 0.1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0.5, 0, 9.81]
    u = np.full(4, P.hover_thrust)
    for _ in range(3):
        x, d = fn(x, y, u, est.pvec[0], 1.0)
    sl = est.spec.state_slices
    bad = y.copy()
    bad[13] = np.nan
    x1, d1 = fn(x, bad, u, est.pvec[0], 1.0)
    x2, d2 = fn(x1, y, np.full(4, 2.5e5), est.pvec[0], 1.0)
    x2 = np.array(x2).ravel()
    assert np.all(np.isfinite(x2)) and x2[sl["n_invalid"]][0] == 2
    np.testing.assert_array_equal(np.array(d2), np.array(d))
    inner = compile_shared(build_dfbc_inner(P, 0.005))
    xs = np.r_[0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0.0]
    u, cs, _, ok = inner(xs, P.mass * 9.81, np.eye(3), np.zeros(3), np.full(6, np.nan), u)
    assert float(ok) == 1 and np.all(np.isfinite(np.array(cs)))
    np.testing.assert_allclose(np.array(u).ravel(), P.hover_thrust, rtol=1e-9)


@pytest.mark.parametrize("name", ["hold", "do"])
def test_innovation_gate_follows_a_step_on_the_velocity_track(name):
    """A lasting disturbance step beyond the gate on the velocity track is followed: a rejected
    sample keeps its velocity as the previous sample, so the next one is tested (not accepted
    without a difference, which reset the rejection streak for ever), and the bounded streak
    forces the step in. A single velocity spike still costs at most two samples."""
    s = _stream(track="velocity")
    est = Estimator(name, P, DEFAULT_GAINS, "velocity")
    clean = _replay(est, s)
    v = s["v"].copy()
    v[150:, 1] += 20.0 * DT * np.arange(1, len(v) - 149)   # a lasting 20 m/s^2 step in y
    out = _replay(est, s, v=v)
    assert 1 <= est.gated[0] <= 4 * guard.GATE_MAX_STREAK
    np.testing.assert_allclose(out[300:, 1] - clean[300:, 1], 20.0, atol=0.5)
    v = s["v"].copy()
    v[150, 1] += 0.5                                      # one velocity spike (25 m/s^2 twice)
    out = _replay(est, s, v=v)
    # ungated, hold would move by 25 alpha = 8 m/s^2; held, it misses two noisy differences
    assert est.gated[0] <= 2 and np.max(np.abs(out - clean)) < 1.0
