"""One nominal translational model: ``v_dot = g + (T/m) R e3 + a_drag_nominal + d``.

A vehicle whose nominal drag is not zero, flying with no other mismatch, has no disturbance:
the plant's ``d_true``, both disturbance measurements and every observer must agree on that.
"""

import numpy as np
import pytest

from metacal.mpc.dfbc import DFBC
from metacal.sim import scenarios
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic import dmeas
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.estimators import Estimator
from metacal.symbolic.params import preset

DRAG = preset("paper").replace(drag=(0.5, 0.5, 0.1))
NOISELESS_VELOCITY = SensorConfig(track="velocity", pos_noise=0.0, vel_noise=0.0, att_noise=0.0,
                                  gyro_noise=0.0, gyro_bias=0.0)


def _fly(estimator, sensors: SensorConfig, feedforward=False, duration=4.0):
    sc = scenarios.build_scenario("circle", DRAG, "none")
    cfg = RunConfig(duration=duration, feedforward=feedforward)
    return run_closed_loop(DRAG, sc.trajectory, DFBC(DRAG, cfg.dt_inner), estimator, x0=sc.x0,
                           config=cfg, mismatch=sc.mismatch, force=sc.force,
                           sensors=Sensors(sensors))


def _rms(a):
    return np.sqrt(np.mean(a**2, axis=(0, 1)))


def test_nominal_acceleration_numpy_equals_casadi():
    import casadi as ca

    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v, T = rng.normal(size=(5, 3)), rng.uniform(5, 10, 5)
    a_np = quad.nominal_acceleration(q, v, T, DRAG)
    qs, vs, Ts = ca.SX.sym("q", 4), ca.SX.sym("v", 3), ca.SX.sym("T")
    fn = ca.Function("a", [qs, vs, Ts], [quad.nominal_acceleration(qs, vs, Ts, DRAG)])
    for i in range(5):
        np.testing.assert_allclose(np.array(fn(q[i], v[i], T[i])).ravel(), a_np[i], atol=1e-12)
    # hover attitude, v = [2, 0, 0]: drag -0.5 * 2 on x, thrust balances gravity
    a = quad.nominal_acceleration(np.array([1.0, 0, 0, 0]), np.array([2.0, 0, 0]),
                                  DRAG.mass * 9.81, DRAG)
    np.testing.assert_allclose(a, [-1.0, 0.0, 0.0], atol=1e-12)


def test_nominal_drag_is_not_a_disturbance_imu_form():
    log = _fly(Estimator("hold", DRAG, track="ideal"), SensorConfig(track="ideal"))
    assert np.max(np.abs(log["d_true"])) < 1e-9
    assert np.max(np.abs(log["d_hat"])) < 1e-6       # d_meas (IMU form) of the estimator
    d_meas = dmeas.from_imu(log["q"][:, 1:], log["accel"][:, 1:], log["thrust"][:, :-1], DRAG,
                            log["v"][:, 1:])           # the same measurement offline (numpy)
    assert np.max(np.abs(d_meas)) < 1e-6


@pytest.mark.parametrize("name", ["hold", "do", "l1"])
def test_nominal_drag_is_not_a_disturbance_velocity_form(name):
    log = _fly(Estimator(name, DRAG, track="velocity"), NOISELESS_VELOCITY)
    assert np.max(np.abs(log["d_true"])) < 1e-9
    # 2 m/s on the circle: a drag wrongly counted as d would show as about [0.65, 0.65, 0.2]
    assert np.all(_rms(log["d_hat"][:, 10:]) < 0.05), _rms(log["d_hat"][:, 10:])
    d_meas = dmeas.from_velocity(log["v"][:, :-1], log["v"][:, 1:], log["q"][:, :-1],
                                 log["thrust"][:, :-1], DRAG, 0.02)
    assert np.all(_rms(d_meas[:, 10:]) < 0.05)


def test_dfbc_compensates_the_nominal_drag():
    log = _fly(None, SensorConfig(track="ideal"))
    e = log["x_true"][..., 0:3] - log["p_ref"]
    nodrag = preset("paper")
    sc = scenarios.build_scenario("circle", nodrag, "none")
    cfg = RunConfig(duration=4.0)
    ref = run_closed_loop(nodrag, sc.trajectory, DFBC(nodrag, cfg.dt_inner), x0=sc.x0,
                          config=cfg, sensors=Sensors(SensorConfig(track="ideal")))
    e_ref = ref["x_true"][..., 0:3] - ref["p_ref"]
    # the nominal drag is known: ignored, the tracking RMSE is 0.063 m (0.0017 m without drag);
    # compensated, what remains is the attitude lag behind the drag's changing direction
    # (the flat feed-forward omega_ff comes from the reference jerk only)
    assert np.sqrt(np.mean(e_ref**2)) < 0.003
    assert np.sqrt(np.mean(e**2)) < 0.015
