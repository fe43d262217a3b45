"""Flight-log schema: round trip (write -> read) with non-uniform time and gaps, resampling
methods, version-1 files unchanged, plausibility checks with hints, ``metacal log info``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from metacal import MetacalError
from metacal.cli import main
from metacal.formats import flightlog as fl
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import GRAVITY

MASS = 0.8
W_YAW = 0.7   # rad/s about body z (= world z for a level vehicle)


def truth(t):
    """Analytic signals: p, v linear in t; q a constant-rate yaw (SLERP is exact on it)."""
    t = np.asarray(t, dtype=float)
    p = np.stack([0.3 + 0.5 * t, -0.2 * t, 1.0 + 0 * t], axis=1)
    v = np.tile([0.5, -0.2, 0.0], (t.size, 1))
    q = np.stack([np.cos(W_YAW * t / 2), 0 * t, 0 * t, np.sin(W_YAW * t / 2)], axis=1)
    omega = np.tile([0.0, 0.0, W_YAW], (t.size, 1))
    thrust = MASS * GRAVITY * (1 + 0.1 * np.floor(t))           # a staircase (inputs: ZOH)
    accel = np.tile([0.0, 0.0, GRAVITY], (t.size, 1))
    return {"t": t, "p": p, "v": v, "q": q, "omega": omega, "thrust": thrust, "accel": accel,
            "mass": np.array(MASS)}


def jittered_with_gap(seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(0, 6, 0.02) + rng.uniform(-0.004, 0.004, 300)
    t[0] = 0.0
    keep = (t < 3.0) | (t > 3.5)            # a real gap: 25 samples dropped
    return truth(t[keep])


def test_round_trip_nonuniform_with_gap(tmp_path):
    src = jittered_with_gap()
    src["d_true"] = np.tile([0.1, 0.2, -0.3], (src["t"].size, 1))
    src["event_t"] = np.array([1.0, 4.0])
    src["event_name"] = np.array(["takeoff", "gust"])
    src["vehicle"] = {"mass": MASS, "thrust_max": 5.0}
    path = tmp_path / "log.npz"
    fl.save_flight_log(path, src)
    log = fl.load_flight_log(path, rate=50.0)
    assert log.info["resampled"] and log.dt == pytest.approx(0.02)
    t = log.t
    assert t[0] == 0.0 and np.allclose(np.diff(t), 0.02)
    # samples strictly inside the gap are invalid, the others valid
    inside = (t > 3.0 + 0.005) & (t < 3.5 - 0.005)
    assert not log.valid[inside].any()
    assert log.valid[(t < 2.95) | (t > 3.55)].all()
    assert np.isnan(log["v"][inside]).all()
    ok = log.valid
    ref = truth(t)
    np.testing.assert_allclose(log["p"][ok], ref["p"][ok], atol=1e-12)
    np.testing.assert_allclose(log["q"][ok], ref["q"][ok], atol=1e-9)       # SLERP
    # zero-order hold: the value of the last source sample at or before each grid time
    i = np.searchsorted(src["t"], t[ok], side="right") - 1
    np.testing.assert_array_equal(log["thrust"][ok], src["thrust"][i])
    assert log.events == [(1.0, "takeoff"), (4.0, "gust")]
    assert log.vehicle == {"mass": MASS, "thrust_max": 5.0}
    assert len(log.info["gaps"]) == 1
    # a uniform log written back reads identically (no resampling the second time)
    fl.save_flight_log(tmp_path / "again.npz", log.to_arrays())
    again = fl.load_flight_log(tmp_path / "again.npz")
    assert not again.info["resampled"]
    np.testing.assert_array_equal(again.valid, log.valid)
    np.testing.assert_array_equal(again["q"], log["q"])
    np.testing.assert_array_equal(again["thrust"], log["thrust"])


def test_version1_log_read_unchanged(tmp_path):
    """A flight log without format/version keys (version 1) with extra simulator keys."""
    src = truth(np.arange(0, 2, 0.02))
    src["x_true"] = np.zeros((100, 13))
    path = tmp_path / "v1.npz"
    np.savez(path, **src)
    log = fl.load_flight_log(path)
    assert log.info["version"] == 1 and not log.info["resampled"]
    for k in ("t", "p", "v", "q", "omega", "thrust", "accel"):
        np.testing.assert_array_equal(log[k], src[k])
    assert log.valid.all() and log.mass == MASS


def test_nan_rows_and_stored_valid_become_invalid(tmp_path):
    src = truth(np.arange(0, 2, 0.02))
    src["v"][10] = np.nan
    src["valid"] = np.ones(100, dtype=bool)
    src["valid"][50:53] = False
    fl.save_flight_log(tmp_path / "l.npz", src)
    log = fl.load_flight_log(tmp_path / "l.npz")
    assert np.flatnonzero(~log.valid).tolist() == [10, 50, 51, 52]
    assert np.isnan(log["p"][51]).all()


def test_merge_sources_of_different_rates():
    t_fast = np.arange(0, 2, 0.004)       # 250 Hz
    t_slow = np.arange(0.01, 2, 0.1)      # 10 Hz, starts later
    grid, arr, cov, _ = fl.merge_sources({
        "imu": (t_fast, {"accel": np.stack([t_fast, 2 * t_fast, 0 * t_fast], 1)}),
        "pos": (t_slow, {"p": np.stack([t_slow, t_slow ** 0, -t_slow], 1)})}, rate=50.0)
    assert grid[0] == pytest.approx(0.01) and grid[-1] <= 1.91 + 1e-9
    # the 250 Hz source is anti-alias filtered (zero phase: a ramp stays in time; the
    # filter's start-up transient is below 1e-3 at the run's ends)
    np.testing.assert_allclose(arr["accel"][:, 1], 2 * grid, atol=1e-3)
    np.testing.assert_allclose(arr["accel"][5:-5, 1], 2 * grid[5:-5], atol=1e-6)
    np.testing.assert_allclose(arr["p"][:, 2], -grid, atol=1e-12)
    assert cov["p"].all() and cov["accel"].all()


def test_slerp_midpoint_and_shorter_arc():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = rot.quaternion_wxyz_from_euler_zyx(0.0, 0.0, 1.0)
    mid = rot.quat_slerp(q0, q1, 0.5)
    np.testing.assert_allclose(mid, rot.quaternion_wxyz_from_euler_zyx(0.0, 0.0, 0.5),
                               atol=1e-12)
    # -q1 is the same rotation: the shorter arc gives the same midpoint up to sign
    mid2 = rot.quat_slerp(q0, -q1, 0.5)
    np.testing.assert_allclose(np.abs(mid2), np.abs(mid), atol=1e-12)


def _checked(tmp_path, **change):
    src = truth(np.arange(0, 4, 0.02))
    src.update(change)
    path = tmp_path / "bad.npz"
    fl.save_flight_log(path, src)
    with pytest.raises(MetacalError) as exc:
        fl.load_flight_log(path)
    assert "--no-checks" in str(exc.value) and "\n" not in str(exc.value)
    fl.load_flight_log(path, check=False)          # the override reads it
    return str(exc.value)


def test_plausibility_hints(tmp_path):
    src = truth(np.arange(0, 4, 0.02))
    assert fl.plausibility(fl.load_flight_log(_save(tmp_path, src))) == []
    assert "ms" in _checked(tmp_path, t=src["t"] * 1000)
    assert "gram-force" in _checked(tmp_path, thrust=src["thrust"] / GRAVITY * 1000)
    assert "g units" in _checked(tmp_path, accel=src["accel"] / GRAVITY)
    tilt = rot.quaternion_wxyz_from_euler_zyx(0.1 * np.sin(src["t"]), 0.1 * np.cos(src["t"]),
                                              1.5 + 0.5 * src["t"])
    assert "[x, y, z, w]" in _checked(tmp_path, q=tilt[:, [1, 2, 3, 0]], omega=src["omega"])


def _save(tmp_path, src):
    path = tmp_path / "good.npz"
    fl.save_flight_log(path, src)
    return path


def test_bad_files_are_one_line_errors(tmp_path):
    src = truth(np.arange(0, 1, 0.02))
    bad = dict(src, q=src["q"][:, :3])
    with pytest.raises(MetacalError, match="'q' has shape"):
        fl.save_flight_log(tmp_path / "x.npz", bad)
    np.savez(tmp_path / "y.npz", **{k: v for k, v in src.items() if k != "thrust"})
    with pytest.raises(MetacalError, match="thrust, rotor_thrust or throttle"):
        fl.load_flight_log(tmp_path / "y.npz")
    (tmp_path / "z.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(MetacalError, match="not a readable"):
        fl.load_flight_log(tmp_path / "z.npz")


def test_reference_is_zero_phase():
    dt = 0.02
    t = np.arange(0, 20, dt)
    d = np.stack([np.sin(2 * np.pi * 0.5 * t)] * 3, 1)
    noisy = d + np.random.default_rng(0).normal(0, 0.5, d.shape)
    mid = slice(100, -100)
    # a 0.5 Hz sine passes a 3 Hz zero-phase low-pass without lag, gain 1/(1+(0.5/3)^4)
    clean = fl.reference_disturbance(d, dt)
    np.testing.assert_allclose(clean[mid], d[mid] / (1 + (0.5 / 3) ** 4), atol=2e-3)
    ref = fl.reference_disturbance(noisy, dt)
    # white noise of 0.5 keeps about sqrt(3 / 25) of its power band: ~0.17
    assert np.sqrt(np.mean((ref[mid] - d[mid]) ** 2)) < 0.22
    lag = np.argmax(np.correlate(ref[mid, 0], d[mid, 0], "full")) - (ref[mid].shape[0] - 1)
    assert lag == 0


def test_log_info_cli(tmp_path, capsys):
    path = tmp_path / "log.npz"
    fl.save_flight_log(path, jittered_with_gap())
    assert main(["log", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "1 gap(s)" in out and "resampled from" in out and "all passed" in out
    bad = truth(np.arange(0, 4, 0.02))
    bad["t"] = bad["t"] * 1000
    fl.save_flight_log(tmp_path / "ms.npz", bad)
    assert main(["log", "info", str(tmp_path / "ms.npz")]) == 0
    assert "CHECK FAILED" in capsys.readouterr().out
    assert main(["estimate", "--log", str(tmp_path / "ms.npz"), "--estimator", "do",
                 "--out", str(tmp_path / "e")]) == 2


def test_logs_to_dataset_chunks_at_gaps_and_splits_by_flight(tmp_path):
    from metacal.formats.dataset import load_dataset
    from metacal.training.logs import logs_to_dataset, split_by_flight, write_log_datasets

    src = truth(np.arange(0, 6, 0.02))            # 300 samples
    src["valid"] = np.ones(300, dtype=bool)
    src["valid"][100:110] = False                   # a gap: runs [1, 100) and [110, 300)
    fl.save_flight_log(tmp_path / "a.npz", src)
    log = fl.load_flight_log(tmp_path / "a.npz")
    arrays = logs_to_dataset([log], "velocity", "d_ref", chunk=80, min_chunk=19)
    # velocity track: d_meas needs the previous sample, so the runs are [1, 100) and
    # [111, 300): chunks 80 + 19 and 80 + 80 + 29
    assert arrays["length"].tolist() == [80, 19, 80, 80, 29]
    assert np.isfinite(arrays["d_meas"]).all() and np.isfinite(arrays["d_true"]).all()
    assert json.loads(str(arrays["config"]))["labels"] == "d_ref"
    train, val = split_by_flight([f"f{i}" for i in range(6)], None)
    assert val == ["f0", "f5"] and train == ["f1", "f2", "f3", "f4"]
    with pytest.raises(MetacalError, match="split by flight"):
        split_by_flight(["only"], None)
    with pytest.raises(MetacalError, match="both in training and validation"):
        split_by_flight(["a", "b"], ["b"])
    p_tr, p_va = write_log_datasets([log], [log], tmp_path / "ds", "velocity", chunk=80)
    data = load_dataset(p_tr)
    # the support labels are the online velocity-difference measurement of the log
    d_meas = fl.disturbance_measurement(log, "velocity")
    np.testing.assert_allclose(data["d_meas"][0, :80], d_meas[1:81])
