"""The ``d_meas_prev`` representation signal: the online window (CasADi estimator state) holds
exactly what the offline training path (:func:`metacal.formats.dataset.add_derived_signals`)
computes from the flight-log disturbance measurement."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from metacal import MetacalError
from metacal.formats.dataset import add_derived_signals
from metacal.symbolic import dmeas
from metacal.symbolic.estimators import Estimator
from metacal.symbolic.gains import DEFAULT_GAINS
from metacal.symbolic.measurement import Measurement
from metacal.symbolic.params import preset
from metacal.symbolic.representation import Representation, signal_dim


def _rep(signals, history=2, k=2):
    n_z = signal_dim(signals) * (history + 1)
    z = ca.SX.sym("z", n_z)
    phi = ca.Function("phi", [z], [ca.vertcat(ca.tanh(z[-1]), 1)])
    return Representation(phi, history, tuple(signals), signal_dim(signals), k, {})


def _flight(T=30, seed=0):
    rng = np.random.default_rng(seed)
    params = preset("paper")
    t = np.arange(T) * DEFAULT_GAINS.dt
    v = np.stack([np.sin(2 * t), np.cos(3 * t), 0.2 * t], axis=1) + 0.01 * rng.normal(size=(T, 3))
    ang = 0.1 * np.sin(t)
    q = np.stack([np.cos(ang / 2), np.sin(ang / 2), 0 * t, 0 * t], axis=1)
    thrust = params.mass * 9.81 * (1 + 0.1 * rng.normal(size=T))
    return params, v, q, thrust


def test_online_window_matches_offline_d_meas_prev():
    params, v, q, thrust = _flight()
    T = v.shape[0]
    dt = DEFAULT_GAINS.dt
    # offline: the flight-log d_meas of the velocity track (row k uses thrust k-1), shifted
    d_meas = np.full((T, 3), np.nan)
    d_meas[1:] = dmeas.from_velocity(v[:-1], v[1:], q[:-1], thrust[:-1], params, dt)
    arrays = add_derived_signals({"q": q[None], "thrust_prev": np.r_[thrust[:1], thrust[:-1]][None],
                                  "mass": np.array(params.mass), "d_meas": d_meas[None]})
    offline = arrays["d_meas_prev"][0]
    np.testing.assert_array_equal(offline[2:], d_meas[1:-1])
    est = Estimator("meta-ls-fc", params, DEFAULT_GAINS, "velocity",
                    representation=_rep(("v", "d_meas_prev")))
    z_slice = est.spec.state_slices["z"]
    zero3 = np.zeros((1, 3))
    for k in range(T):
        meas = Measurement(k * dt, zero3, v[k:k + 1], q[k:k + 1], zero3)
        u_prev = np.full((1, 4), thrust[k - 1] / 4 if k else thrust[0] / 4)
        est.step(meas, u_prev)
        z = np.asarray(est.state)[0, z_slice].reshape(3, 6)   # (M + 1, [v, d_meas_prev])
        np.testing.assert_allclose(z[-1, :3], v[k], atol=1e-12)
        if k == 0 or k == 1:
            # no velocity difference before sample 1: zero (the offline row repeats sample 0)
            np.testing.assert_array_equal(z[-1, 3:], 0.0)
        else:
            np.testing.assert_allclose(z[-1, 3:], offline[k], rtol=1e-9, atol=1e-9)
            if k > 2:
                np.testing.assert_allclose(z[-2, 3:], offline[k - 1], rtol=1e-9, atol=1e-9)


def test_d_meas_prev_is_three_components_and_validated():
    assert signal_dim(("v", "d_meas_prev")) == 6
    rep = _rep(("d_meas_prev",), history=0)
    with pytest.raises(MetacalError, match="must have 3 components"):
        rep.sample({"d_meas_prev": np.zeros(4)})


@pytest.mark.parametrize("track", ["velocity", "imu"])
def test_window_restarts_from_the_held_measurement_after_a_gap(track):
    """After a gap the d_meas_prev window restarts from the measurement held over it (the
    velocity track's filtered d_meas as it stood, hold's last output; the IMU track's own
    d_meas of that sample), not from zero, and fresh differences follow."""
    params, v, q, thrust = _flight(seed=1)
    T, dt = v.shape[0], DEFAULT_GAINS.dt
    gap = range(12, 15)
    zero3 = np.zeros((1, 3))
    accel = np.tile([[0.0, 0.0, 9.81]], (T, 1)) + 0.1 * np.random.default_rng(2).normal(size=(T, 3))

    def stream():
        for k in range(T):
            vk = np.full((1, 3), np.nan) if k in gap else v[k:k + 1]
            acc = accel[k:k + 1] if track == "imu" else None
            u_prev = np.full((1, 4), thrust[k - 1] / 4 if k else thrust[0] / 4)
            yield Measurement(k * dt, zero3, vk, q[k:k + 1], zero3, acc), u_prev

    est = Estimator("meta-ls-fc", params, DEFAULT_GAINS, track,
                    representation=_rep(("v", "d_meas_prev")))
    hold = Estimator("hold", params, DEFAULT_GAINS, track)
    z_slice = est.spec.state_slices["z"]
    windows, held = [], []
    for meas, u_prev in stream():
        est.step(meas, u_prev)
        held.append(np.asarray(hold.step(meas, u_prev)).reshape(3))
        windows.append(np.asarray(est.state)[0, z_slice].reshape(3, 6)[:, 3:].copy())
    k0 = gap[-1] + 1
    if track == "velocity":
        want = held[gap[0] - 1]                       # hold's output before the gap
        np.testing.assert_allclose(windows[k0], np.tile(want, (3, 1)), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(windows[k0 + 1][-1], want, rtol=1e-12, atol=1e-12)
        fresh = dmeas.from_velocity(v[k0:k0 + 1], v[k0 + 1:k0 + 2], q[k0:k0 + 1],
                                    thrust[k0:k0 + 1], params, dt)[0]
        np.testing.assert_allclose(windows[k0 + 2][-1], fresh, rtol=1e-9, atol=1e-9)
    else:
        np.testing.assert_allclose(windows[k0], np.tile(held[k0], (3, 1)), rtol=1e-12,
                                   atol=1e-12)
        np.testing.assert_allclose(windows[k0 + 1][-1], held[k0], rtol=1e-12, atol=1e-12)
    assert np.abs(windows[k0]).min() > 1e-3                     # not the old zero restart


def _gap_stream(v, q, thrust, gap, partial, dt):
    """Measurements with the velocity missing over ``gap`` and, at ``partial``, a usable
    velocity whose thrust is missing (a delayed throttle command after a gap)."""
    zero3 = np.zeros((1, 3))
    for k in range(v.shape[0]):
        vk = np.full((1, 3), np.nan) if k in gap else v[k:k + 1]
        u_prev = np.full((1, 4), np.nan if k in partial else thrust[k - 1] / 4 if k
                         else thrust[0] / 4)
        yield Measurement(k * dt, zero3, vk, q[k:k + 1], zero3, None), u_prev


@pytest.mark.parametrize("partial", [True, False])
def test_a_sample_without_thrust_still_gives_the_next_velocity_difference(partial):
    """After a gap, samples with a usable velocity but no thrust (a delayed throttle) are not
    used, but the next sample's velocity difference (from the last of them) exists: hold's
    filter takes it at once. Without that sample's velocity there is no difference and the
    filter holds one sample."""
    from metacal.symbolic.builder import VELOCITY_DMEAS_CUTOFF

    params, v, q, thrust = _flight(seed=3)
    dt = DEFAULT_GAINS.dt
    gap, j = (range(12, 15), (15, 16)) if partial else (range(12, 17), ())
    hold = Estimator("hold", params, DEFAULT_GAINS, "velocity")
    out, prev_ok = [], []
    for meas, u_prev in _gap_stream(v, q, thrust, gap, j, dt):
        out.append(np.asarray(hold.step(meas, u_prev)).reshape(3))
        prev_ok.append(float(np.asarray(hold.state)[0, hold.spec.state_slices["prev_ok"]][0]))
    np.testing.assert_array_equal(out[17], out[11]) if not partial else None
    if partial:
        assert prev_ok[15] == prev_ok[16] == 1.0 and prev_ok[14] == 0.0
        np.testing.assert_array_equal(out[16], out[11])      # not used (no thrust): held
        diff = dmeas.from_velocity(v[16:17], v[17:18], q[16:17], thrust[16:17], params, dt)[0]
        alpha = 1 - np.exp(-VELOCITY_DMEAS_CUTOFF * dt)
        np.testing.assert_allclose(out[17], out[11] + alpha * (diff - out[11]), rtol=1e-9,
                                   atol=1e-9)
        assert np.abs(out[17] - out[11]).max() > 1e-3
    else:
        assert prev_ok[16] == 0.0 and prev_ok[17] == 1.0


@pytest.mark.parametrize("name", ["meta-ls-window", "meta-adapt-fc", "meta-ls-fc", "mean-n"])
def test_no_law_learns_from_a_missing_velocity_difference(name):
    """On the velocity track the first used sample after a gap has no velocity difference:
    the window and concurrent-learning buffers take no entry there (not a zero one) and the
    recursive least squares does not update; the next sample's difference enters."""
    params, v, q, thrust = _flight(seed=4)
    dt = DEFAULT_GAINS.dt
    gains = DEFAULT_GAINS.with_values(P=0.01) if name == "meta-adapt-fc" else DEFAULT_GAINS
    est = Estimator(name, params, gains, "velocity",
                    representation=None if name == "mean-n" else _rep(("v",)))
    block = {"meta-ls-window": "ls_buffer", "meta-adapt-fc": "cl_buffer",
             "meta-ls-fc": "rls_info", "mean-n": "mean_buffer"}[name]
    sl = est.spec.state_slices[block]
    hold = Estimator("hold", params, DEFAULT_GAINS, "velocity")
    states, held = [], []
    for meas, u_prev in _gap_stream(v, q, thrust, range(12, 15), (), dt):
        est.step(meas, u_prev)
        held.append(np.asarray(hold.step(meas, u_prev)).reshape(3))
        states.append(np.asarray(est.state)[0, sl].copy())
    np.testing.assert_array_equal(states[15], states[11])   # no difference at 15: no entry
    assert np.abs(states[16] - states[15]).max() > 1e-6     # the next one enters
    if name != "meta-ls-fc":   # its newest entry: the (filtered) d_meas with that difference
        np.testing.assert_allclose(states[16][-3:], held[16], rtol=1e-9, atol=1e-9)
