import json
import subprocess
import sys

import numpy as np
import pytest

from metacal.cli import main as cli_main
from metacal.mpc.dfbc import DFBC
from metacal.sim import metrics, scenarios
from metacal.sim import trajectories as tr
from metacal.sim.disturbances import FourierForce, RecordedForce
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic import window
from metacal.symbolic.params import preset

P = preset("paper")


def _fd_check(traj, t, h=1e-4):
    s0 = traj.evaluate(t)
    sp, sm = traj.evaluate(t + h), traj.evaluate(t - h)
    names = ["p", "v", "a", "j", "s"]
    for lo, hi in zip(names[:-1], names[1:]):
        fd = (getattr(sp, lo) - getattr(sm, lo)) / (2 * h)
        np.testing.assert_allclose(fd, getattr(s0, hi), rtol=1e-4, atol=1e-4)


def test_sinusoid_trajectories_derivatives():
    for traj in (tr.lemniscate(), tr.circle(), tr.hover()):
        for t in (0.3, 1.7, 5.2):
            _fd_check(traj, t)
    s = tr.lemniscate().evaluate(0.0)
    np.testing.assert_allclose(s.p[0], [0, 0, 0])
    np.testing.assert_allclose(tr.lemniscate().evaluate(3.75 / 2).p[0, 2], 1.0)


def test_waypoint_trajectories_smooth_and_at_rest():
    rng = np.random.default_rng(0)
    traj = tr.random_waypoint_trajectories(rng, 16)
    for t in np.linspace(0.05, 9.9, 37):
        _fd_check(traj, t, h=1e-5)
    s0 = traj.evaluate(0.0)
    np.testing.assert_allclose(s0.v, 0, atol=1e-12)
    np.testing.assert_allclose(s0.a, 0, atol=1e-12)
    end = traj.evaluate(traj.end_times)
    np.testing.assert_allclose(end.v, 0, atol=1e-9)
    np.testing.assert_allclose(end.p, traj.evaluate(traj.end_times + 3).p, atol=1e-12)
    # passes through every waypoint at its knot time
    for k in range(traj.knots.shape[1]):
        np.testing.assert_allclose(traj.evaluate(traj.knots[:, k]).p, traj.waypoints[:, k],
                                   atol=1e-9)


def test_ring_buffer_holds_last_samples_in_order():
    n, L = 3, 4
    buf = window.fill(np.zeros(n), L)
    for k in range(1, 10):
        buf = window.push(buf, np.full(n, float(k)))
        samples = window.as_samples(buf, n)[:, 0]
        expect = [max(k - L + 1 + i, 0) for i in range(L)]
        np.testing.assert_array_equal(samples, expect)
        np.testing.assert_array_equal(window.newest(buf, n), np.full(n, float(k)))


def test_ring_buffer_casadi_matches_numpy():
    import casadi as ca

    b = ca.DM(np.arange(12.0))
    out = window.push(b, ca.DM([100.0, 101.0, 102.0]))
    np.testing.assert_array_equal(np.array(out).ravel(),
                                  window.push(np.arange(12.0), np.array([100.0, 101, 102])))


def _lemniscate_run(mismatch, track="ideal", batch=1, seeds=None, duration=7.5):
    sc = scenarios.build_scenario("lemniscate", P, mismatch, batch)
    cfg = RunConfig(duration=duration)
    return run_closed_loop(P, sc.trajectory, DFBC(P, cfg.dt_inner), x0=sc.x0, config=cfg,
                           mismatch=sc.mismatch, force=sc.force,
                           sensors=Sensors(SensorConfig(track=track)), seeds=seeds)


def test_dfbc_tracks_nominal_lemniscate():
    for track in ("ideal", "imu"):
        log = _lemniscate_run("none", track)
        e = log["x_true"][0, :, 0:3] - log["p_ref"][0]
        assert metrics.rmse(metrics.skip(log.t, e, 0.5)) < 0.03
        assert not log["saturated"].any()


def test_dfbc_with_paper_mismatch_has_large_error():
    log = _lemniscate_run("paper")
    e = log["x_true"][0, :, 0:3] - log["p_ref"][0]
    assert 0.7 <= metrics.paper_metric(e, 3) <= 0.8
    # the true disturbance along the path matches docs/paper.md section 3
    np.testing.assert_allclose(metrics.rmse_axes(log["d_true"][0]), [1.8, 3.1, 3.2], atol=0.1)


def test_batch_equals_single_runs():
    B = 64
    seeds = np.arange(100, 100 + B)
    batch = _lemniscate_run("paper", "imu", B, seeds, duration=2.0)
    for b in (0, 17, 63):
        single = _lemniscate_run("paper", "imu", 1, seeds[b:b + 1], duration=2.0)
        for key in ("x_true", "p", "v", "accel", "d_true", "rotor_thrust"):
            np.testing.assert_allclose(batch[key][b], single[key][0], rtol=0, atol=1e-12)


def test_fourier_and_recorded_force(tmp_path):
    rng = np.random.default_rng(0)
    f = FourierForce.random(rng, 5, [2, 2, 1, 0.5], [0.1, 0.25, 0.5])
    assert f(0.3).shape == (5, 3)
    assert np.all(np.abs(f(1.0)) <= 5.5 + 1e-12)
    prof = np.stack([np.sin(np.arange(100) * 0.1)] * 3)
    np.savez(tmp_path / "f.npz", force=prof)
    rec = RecordedForce.load(tmp_path / "f.npz", 0.02)
    np.testing.assert_allclose(rec(0.02 * 10)[0], prof[:, 10])
    np.testing.assert_allclose(rec(0.03)[0], 0.5 * (prof[:, 1] + prof[:, 2]))


def _run_cli(args, capsys):
    code = cli_main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_simulate_writes_outputs(tmp_path, capsys):
    code, out, _ = _run_cli(["simulate", "--scenario", "hover", "--duration", "2",
                             "--mismatch", "none", "--out", str(tmp_path)], capsys)
    assert code == 0 and "tracking RMSE" in out
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["tracking_rmse"] < 0.05 and m["config"]["scenario"] == "hover"
    with np.load(tmp_path / "log.npz") as log:
        assert log["p"].shape == (100, 3) and log["q"].shape == (100, 4)
        assert log["thrust"].shape == (100,) and float(log["mass"]) == P.mass
        assert log["d_true"].shape == (100, 3)
    assert (tmp_path / "trajectory.png").stat().st_size > 1000


@pytest.mark.parametrize("args", [
    ["simulate", "--scenario", "spiral"],
    ["simulate", "--scenario", "hover", "--duration", "abc"],
    ["simulate", "--scenario", "hover", "--seed", "-3"],
    ["simulate", "--scenario", "hover", "--vehicle", "nonexistent.toml"],
    ["simulate", "--scenario", "hover", "--estimator", "magic"],
    ["simulate"],
])
def test_cli_bad_input_one_line(args, tmp_path):
    res = subprocess.run([sys.executable, "-m", "metacal", *args, "--out", str(tmp_path)]
                         if args[-1] != "simulate" else [sys.executable, "-m", "metacal", *args],
                         capture_output=True, text=True)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "Traceback" not in res.stderr


def test_cli_bad_vehicle_file(tmp_path):
    bad = tmp_path / "v.toml"
    bad.write_text("[vehicle]\nmass = 0.0\n")
    res = subprocess.run([sys.executable, "-m", "metacal", "simulate", "--scenario", "hover",
                          "--vehicle", str(bad), "--out", str(tmp_path / "out")],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "mass must be positive" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_motor_lag_step_response_time_constant():
    """Rotors at 0 N commanded to T_c at t = 0 on a level vehicle: T(t) = T_c (1 - e^{-t/tau})
    and v_z(t) = (4 T_c / m)(t - tau (1 - e^{-t/tau})) - g t, both in closed form."""
    from metacal.sim.disturbances import PlantMismatch
    from metacal.sim.runner import MotorLag, PlantSim
    from metacal.symbolic import quadrotor as quad
    from metacal.symbolic.params import GRAVITY

    tau, h, Tc = P.motor_tau, 0.005, 3.0
    assert tau == 0.04
    mm = PlantMismatch.nominal(P, 1, motors=True)
    lag = MotorLag(mm.tau, h, np.zeros((1, 4)))
    plant = PlantSim(P, h)
    x = quad.hover_state()[None]
    n = int(round(tau / h))
    for _ in range(n):
        x, _, _ = plant(x, lag.step(np.full((1, 4), Tc)), np.zeros((1, 3)), mm)
    t = n * h
    assert lag.thrust == pytest.approx(np.full((1, 4), Tc * (1 - np.exp(-1.0))), rel=1e-12)
    vz = 4 * Tc / P.mass * (t - tau * (1 - np.exp(-t / tau))) - GRAVITY * t
    assert x[0, 5] == pytest.approx(vz, abs=1e-10)


def test_no_motor_lag_by_default_follows_command():
    from metacal.sim.disturbances import PlantMismatch
    from metacal.sim.runner import MotorLag

    lag = MotorLag(PlantMismatch.nominal(P, 2).tau, 0.005, np.zeros((2, 4)))
    u = np.arange(8.0).reshape(2, 4)
    assert not lag.active and np.array_equal(lag.step(u), u)


def test_imu_bias_random_walk_variance_and_vibration_rms():
    """Var(b_k - b_0) = sigma^2 k dt for the walk; the vibration adds RMS sqrt(2) * a."""
    cfg = SensorConfig(track="imu", pos_noise=0, vel_noise=0, att_noise=0, gyro_noise=0,
                       gyro_bias=0, accel_noise=0, accel_bias=0, gyro_bias_walk=0.01,
                       accel_bias_walk=0.1)
    s = Sensors(cfg)
    B, T, dt = 4000, 51, 0.02
    s.reset(np.arange(B), T, dt)
    x = np.zeros((B, 13))
    x[:, 6] = 1.0
    for _ in range(T):
        m = s.measure(0.0, x, np.zeros((B, 3)))
    k = T - 1
    assert np.var(m.omega, axis=0) == pytest.approx(np.full(3, 0.01 ** 2 * k * dt), rel=0.08)
    assert np.var(m.accel, axis=0) == pytest.approx(np.full(3, 0.1 ** 2 * k * dt), rel=0.08)
    s = Sensors(SensorConfig(track="imu", accel_noise=0, accel_bias=0, accel_vibration=0.5))
    s.reset([3], 5000, dt)
    acc = np.concatenate([s.measure(0.0, x[:1], np.zeros((1, 3))).accel for _ in range(5000)])
    assert np.sqrt(np.mean(acc ** 2, axis=0)) == pytest.approx(np.full(3, 0.5 * np.sqrt(2)),
                                                               rel=0.05)


def test_imu_extras_off_by_default_keep_samples():
    a, b = Sensors(SensorConfig(track="imu")), Sensors(SensorConfig(track="imu"))
    a.reset([5], 10)
    b.reset([5], 10, 0.01)
    x = np.zeros((1, 13))
    x[:, 6] = 1.0
    rng = np.random.default_rng(5)
    bias = rng.normal(0, 1, 6) * ([0.002] * 3 + [0.05] * 3)
    noise = rng.normal(0, 1, (10, 15))
    ma, mb = a.measure(0.0, x, np.zeros((1, 3))), b.measure(0.0, x, np.zeros((1, 3)))
    assert np.array_equal(ma.accel, mb.accel)
    assert ma.accel[0] == pytest.approx(bias[3:] + 0.2 * noise[0, 12:15], abs=1e-15)


def test_simulate_and_datagen_expose_the_imu_realism(tmp_path, capsys):
    """``simulate --accel-bias-walk s``: with no estimator the accelerometer never feeds back,
    so the log differs from the run without it only in ``accel``, by the walk itself: its
    quadratic variation over the run is ``s^2 t`` (closed form, each increment
    N(0, s^2 dt)); ``--accel-vibration a`` adds RMS ``sqrt(2) a``. Bad values fail in one
    line, and datagen records the settings in the dataset config."""
    from metacal.sim.datagen import DatagenConfig, preset_config

    base = ["simulate", "--scenario", "hover", "--mismatch", "none", "--duration", "10"]
    logs = {}
    for name, extra in (("plain", []), ("walk", ["--accel-bias-walk", "0.3"]),
                        ("vib", ["--accel-vibration", "0.4"])):
        assert cli_main([*base, *extra, "--out", str(tmp_path / name)]) == 0
        logs[name] = np.load(tmp_path / name / "log.npz")
    plain = logs["plain"]
    for key in ("p", "v", "q", "omega", "thrust"):
        assert np.array_equal(logs["walk"][key], plain[key]), key
    walk = logs["walk"]["accel"] - plain["accel"]
    assert np.abs(walk[0]).max() == 0.0                       # b_0: no drift yet
    T = (walk.shape[0] - 1) * 0.02
    qv = np.sum(np.diff(walk, axis=0) ** 2) / 3              # per axis
    assert qv == pytest.approx(0.3 ** 2 * T, rel=0.12)        # 3 x 999 increments
    vib = logs["vib"]["accel"] - plain["accel"]
    assert np.sqrt(np.mean(vib ** 2)) == pytest.approx(0.4 * np.sqrt(2), rel=0.06)
    conf = json.loads((tmp_path / "walk" / "metrics.json").read_text())["config"]["imu"]
    assert conf["accel_bias_walk"] == 0.3 and conf["gyro_bias_walk"] == 0.0
    for bad in ("-0.1", "nan", "inf"):
        assert cli_main([*base, "--accel-vibration", bad, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "accel_vibration" in err[0]
    cfg = preset_config("meta-learn", rollouts=2, gyro_bias_walk=0.01)
    assert DatagenConfig.from_dict(cfg.to_dict()).sensor_config().gyro_bias_walk == 0.01
    assert DatagenConfig.from_dict({"rollouts": 2}).sensor_config().gyro_bias_walk == 0.0
