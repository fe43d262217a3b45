"""The theta(t) record of the runner and the certificate-region figure's data."""

from __future__ import annotations

import numpy as np

from metacal.bench import figures
from metacal.mpc.dfbc import DFBC
from metacal.sim import plots, scenarios
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic import registry
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.gains import DEFAULT_GAINS
from metacal.symbolic.params import preset

P = preset("paper")


def _run(est, B=2, duration=0.6):
    sc = scenarios.build_scenario("lemniscate", P, "paper", B)
    cfg = RunConfig(duration=duration, feedforward=False)
    return run_closed_loop(P, sc.trajectory, DFBC(P, cfg.dt_inner), est, x0=sc.x0, config=cfg,
                           mismatch=sc.mismatch, force=sc.force,
                           sensors=Sensors(SensorConfig(track="imu")))


def test_recorded_theta_is_the_estimators_own_state_and_stays_out_of_the_flight_log():
    gains = DEFAULT_GAINS.with_values(P=0.3, n_c=5, L=8.0)
    est = build_estimator("meta-adapt-fc", P, "imu", gains)
    log = _run(est)
    sl = est.spec.state_slices["theta"]
    assert log.theta.shape == (2, log.t.size, est.state[:, sl].shape[1])
    np.testing.assert_array_equal(log.theta[:, -1], est.state[:, sl])   # after the last step
    assert np.max(np.abs(log.theta[:, -1])) > 1e-6                       # it did adapt
    assert "theta" not in log.flight_log(0) and "theta" not in log.arrays
    do = build_estimator("do", P, "imu", DEFAULT_GAINS)
    assert _run(do, B=1, duration=0.1).theta is None


def test_certificate_region_marks_what_the_certificate_functions_certify(tmp_path):
    k = 3
    tuning = {"do": {"values": {"L": 8.0}}, "meta-adapt": {"values": {"P": 1.0, "n_c": 2}}}
    reg = figures.certificate_region(tuning, k, "coarse", n=41, n_P=15)
    obs, cl = reg["observer"], reg["cl"]["meta-adapt"]
    dt = DEFAULT_GAINS.dt
    # euler observer: contraction iff dt L < 2; the CL step iff dt P n_c k < 2 (no leakage)
    np.testing.assert_array_equal(obs["certified"], dt * obs["L"] < 2)
    np.testing.assert_array_equal(cl["certified"], dt * cl["P"] * 2 * k < 2)
    np.testing.assert_array_equal(obs["certified"], obs["rho"] < 1)
    np.testing.assert_array_equal(cl["certified"], cl["rho"] < 1)
    inside, outside = obs["L"][obs["certified"]][-1], obs["L"][~obs["certified"]][0]
    assert registry.sample_time_certified("do", DEFAULT_GAINS.with_values(L=inside), None)[0]
    assert not registry.sample_time_certified("do", DEFAULT_GAINS.with_values(L=outside),
                                              None)[0]
    p_in, p_out = cl["P"][cl["certified"]][-1], cl["P"][~cl["certified"]][0]
    g = DEFAULT_GAINS.with_values(n_c=2, P=float(p_in))
    assert registry.sample_time_certified("meta-adapt", g, k)[0]
    g = DEFAULT_GAINS.with_values(n_c=2, P=float(p_out))
    assert not registry.sample_time_certified("meta-adapt", g, k)[0]
    assert obs["tuned"] == {"do": 8.0} and cl["tuned"] == 1.0 and 1.0 in cl["P"]
    assert obs["grid"] == [1.0, 4.0, 16.0, 48.0]          # the coarse L grid of the registry
    plots.plot_certificate_region(reg, tmp_path / "cert.png")
    assert (tmp_path / "cert.png").stat().st_size > 0 and (tmp_path / "cert.svg").exists()
