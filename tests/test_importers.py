"""Importers: PX4 ULog (frames NED/FRD -> ENU/FLU on a constructed log with known answers,
topic time alignment, the PX4 sample logs) and CSV with a column map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from metacal import MetacalError
from metacal.cli import main
from metacal.formats import flightlog as fl
from metacal.formats.ulog import frd_to_flu, ned_to_enu, quat_ned_frd_to_enu_flu
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import GRAVITY

DATA = Path(__file__).parent / "data" / "px4"
TAGGED = DATA / "sample_logging_tagged_and_default_params.ulg"
EVENTS = DATA / "sample_px4_events.ulg"
ROLL, PITCH, YAW = 0.2, 0.3, 0.5      # FRD/NED Euler angles of the constructed log, rad


def test_frame_conversions_known_answers():
    np.testing.assert_allclose(ned_to_enu([1.0, 2.0, -3.0]), [2.0, 1.0, 3.0])
    np.testing.assert_allclose(frd_to_flu([0.1, 0.2, -GRAVITY]), [0.1, -0.2, GRAVITY])
    # roll right-wing-down stays roll; nose-up pitch is negative about FLU y (left);
    # heading psi from north towards east is yaw pi/2 - psi from east towards north
    q_ned = rot.quaternion_wxyz_from_euler_zyx(ROLL, PITCH, YAW)
    q_enu = quat_ned_frd_to_enu_flu(q_ned)
    np.testing.assert_allclose(rot.euler_zyx_from_quaternion_wxyz(q_enu),
                               [ROLL, -PITCH, np.pi / 2 - YAW], atol=1e-12)
    # the rotation matrices agree: R_enu_flu = M R_ned_frd B
    M = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
    B = np.diag([1.0, -1, -1])
    np.testing.assert_allclose(rot.rotation_matrix_from_quaternion_wxyz(q_enu),
                               M @ rot.rotation_matrix_from_quaternion_wxyz(q_ned) @ B,
                               atol=1e-12)


def _constructed_ulog(tmp_path) -> Path:
    """The tagged sample log with its topics overwritten by known signals."""
    from pyulog import ULog

    ulog = ULog(str(TAGGED))
    t0 = ulog.start_timestamp
    q_ned = rot.quaternion_wxyz_from_euler_zyx(ROLL, PITCH, YAW)
    for d in ulog.data_list:
        n = d.data["timestamp"].shape[0]
        if d.name == "vehicle_local_position":
            # sampled 5 ms before it was published: the importer must use timestamp_sample
            d.data["timestamp_sample"] = d.data["timestamp"] - 5000
            ts = (d.data["timestamp_sample"].astype(np.int64) - t0) * 1e-6
            d.data["x"][:] = ts                 # north = the sample time
            d.data["y"][:] = 2.0
            d.data["z"][:] = -3.0               # 3 m up
            d.data["vx"][:] = 1.0
            d.data["vy"][:] = -0.5
            d.data["vz"][:] = 0.25              # descending
            for f in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid"):
                d.data[f][:] = 1
        elif d.name == "vehicle_attitude":
            for i in range(4):
                d.data[f"q[{i}]"][:] = q_ned[i]
        elif d.name == "vehicle_angular_velocity":
            for i, w in enumerate((0.1, 0.2, 0.3)):
                d.data[f"xyz[{i}]"][:] = w
        elif d.name == "sensor_combined":
            for i, a in enumerate((0.5, -0.4, -GRAVITY)):
                d.data[f"accelerometer_m_s2[{i}]"][:] = a
            d.data["accelerometer_timestamp_relative"][:] = 0
        elif d.name == "actuator_controls_0":
            d.data["control[3]"][:] = np.where(np.arange(n) < n // 2, 0.4, 0.6)
    out = tmp_path / "constructed.ulg"
    ulog.write_ulog(str(out))
    return out


def test_ulog_constructed_known_answers(tmp_path):
    path = _constructed_ulog(tmp_path)
    out = tmp_path / "log.npz"
    assert main(["import", "ulog", str(path), "--vehicle", "paper", "--out", str(out)]) == 0
    log = fl.load_flight_log(out)
    assert log.dt == pytest.approx(0.02) and log.valid.mean() > 0.99
    ok = log.valid
    np.testing.assert_allclose(log["p"][ok, 0], 2.0, atol=1e-6)                   # east
    np.testing.assert_allclose(log["p"][ok, 2], 3.0, atol=1e-6)                   # up
    np.testing.assert_allclose(log["v"][ok], np.tile([-0.5, 1.0, -0.25], (ok.sum(), 1)),
                               atol=1e-6)
    # time alignment: north equals the source sample time, so p_y - t is one constant (to
    # 0.1 ms: the zero-phase anti-alias filter's start-up transient; the offset tested
    # below is 5 ms)
    off = log["p"][ok, 1] - log.t[ok]
    assert np.ptp(off) < 1e-4
    np.testing.assert_allclose(rot.euler_zyx_from_quaternion_wxyz(log["q"][ok]),
                               np.tile([ROLL, -PITCH, np.pi / 2 - YAW], (ok.sum(), 1)),
                               atol=1e-5)
    np.testing.assert_allclose(log["omega"][ok], np.tile([0.1, -0.2, -0.3], (ok.sum(), 1)),
                               atol=1e-6)
    np.testing.assert_allclose(log["accel"][ok], np.tile([0.5, 0.4, GRAVITY], (ok.sum(), 1)),
                               atol=1e-5)
    assert set(np.unique(log["throttle"][ok]).round(6)) == {0.4, 0.6}
    assert log.vehicle["mass"] == pytest.approx(0.83)


def test_ulog_time_alignment_uses_timestamp_sample(tmp_path):
    """The constant of the test above is the grid start measured in sample time: had the
    importer used the publication time stamps, north would lead t by 5 ms more."""
    from pyulog import ULog

    path = _constructed_ulog(tmp_path)
    out = tmp_path / "log.npz"
    assert main(["import", "ulog", str(path), "--vehicle", "paper", "--out", str(out)]) == 0
    log = fl.load_flight_log(out)
    u = ULog(str(path))
    starts = []
    for d in u.data_list:
        if d.name in ("vehicle_local_position", "vehicle_attitude", "vehicle_angular_velocity",
                      "actuator_controls_0"):
            ts = d.data.get("timestamp_sample", d.data["timestamp"]).astype(np.int64)
            starts.append((ts[0] - u.start_timestamp) * 1e-6)
    ok = log.valid
    np.testing.assert_allclose(log["p"][ok, 1] - log.t[ok], max(starts), atol=1e-4)


@pytest.mark.parametrize("name", [EVENTS.name, TAGGED.name])
def test_ulog_px4_samples(tmp_path, name):
    out = tmp_path / "log.npz"
    args = ["import", "ulog", str(DATA / name), "--vehicle", "paper", "--out", str(out)]
    if name == TAGGED.name:
        args.append("--keep-flagged")       # on the ground without a horizontal fix
    assert main(args) == 0
    log = fl.load_flight_log(out)
    assert fl.plausibility(log) == []
    assert log.dt == pytest.approx(0.02) and log.has_accel and "throttle" in log
    f_world = rot.rotate(log["q"][log.valid], log["accel"][log.valid])
    # specific force points up (ENU) on the ground and in hover: about +g
    assert np.median(f_world[:, 2]) == pytest.approx(GRAVITY, rel=0.05)
    if name == EVENTS.name:
        # PX4 flags the horizontal position invalid for the first 9.6 s (xy_valid = 0):
        # the import trims them (recorded in the provenance); the rest is valid
        assert 9.5 < log.provenance["trimmed_s"][0] < 9.8 and log.valid[:-1].all()
        assert np.nanmax(log["p"][:, 2]) > 1.5         # takes off to about 2 m: up is +z
        assert "voltage" in log and len(log.events) > 0
        assert 0.2 < np.max(log["throttle"]) < 1.0


def test_ulog_bad_input(tmp_path):
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(b"not a ulog at all")
    with pytest.raises(MetacalError):
        from metacal.formats.ulog import read_ulog

        read_ulog(bad, 1.0)
    assert main(["import", "ulog", str(TAGGED), "--out", str(tmp_path / "x.npz")]) == 2


def test_csv_import_units_frames_order(tmp_path):
    """A CSV in ms, NED/FRD, xyzw, gram-force and g, with a dropped row: imported to SI,
    ENU/FLU, wxyz; the dropped row becomes a gap."""
    t = np.arange(0, 3, 0.02)
    t = np.delete(t, [50, 51, 52])
    q_ned = rot.quaternion_wxyz_from_euler_zyx(ROLL, PITCH, YAW + 0 * t)
    mass = 0.5
    rows = ["time_ms,n,e,d,vn,ve,vd,qx,qy,qz,qw,gx,gy,gz,thr_gf,ax,ay,az"]
    for k, tk in enumerate(t):
        qx = q_ned[k]
        rows.append(",".join(str(x) for x in (
            tk * 1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3, qx[1], qx[2], qx[3], qx[0], 0.1, 0.2, 0.3,
            mass * 1000, 0.0, 0.0, -1.0)))
    (tmp_path / "f.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "map.toml").write_text("""
[columns]
t = "time_ms"
p = ["n", "e", "d"]
v = ["vn", "ve", "vd"]
q = ["qx", "qy", "qz", "qw"]
omega = ["gx", "gy", "gz"]
thrust = "thr_gf"
accel = ["ax", "ay", "az"]
[units]
t = "ms"
thrust = "gf"
accel = "g"
[frames]
world = "NED"
body = "FRD"
quaternion = "xyzw"
[vehicle]
mass = 0.5
""")
    out = tmp_path / "log.npz"
    assert main(["import", "csv", str(tmp_path / "f.csv"), "--columns",
                 str(tmp_path / "map.toml"), "--out", str(out)]) == 0
    log = fl.load_flight_log(out)
    ok = log.valid
    # the 3 dropped rows, and the row before them: the command held from it has no known
    # end (its step runs into the gap)
    assert (~ok).sum() == 4 and not ok[49:53].any()
    np.testing.assert_allclose(log["p"][ok][0], [2.0, 1.0, 3.0])
    np.testing.assert_allclose(log["v"][ok][0], [0.2, 0.1, -0.3])
    np.testing.assert_allclose(log["omega"][ok][0], [0.1, -0.2, -0.3])
    np.testing.assert_allclose(log["accel"][ok][0], [0, 0, GRAVITY])
    np.testing.assert_allclose(log["thrust"][ok][0], mass * GRAVITY)
    np.testing.assert_allclose(rot.euler_zyx_from_quaternion_wxyz(log["q"][ok][0]),
                               [ROLL, -PITCH, np.pi / 2 - YAW], atol=1e-9)
    (tmp_path / "badmap.toml").write_text("[columns]\nt = 'time_ms'\n")
    assert main(["import", "csv", str(tmp_path / "f.csv"), "--columns",
                 str(tmp_path / "badmap.toml"), "--out", str(tmp_path / "y.npz")]) == 2


def test_ulog_old_topic_set_falls_back_to_sensor_combined(tmp_path):
    """Without vehicle_angular_velocity (old PX4 topic sets) the body rate comes from
    sensor_combined's gyro, with the same FRD -> FLU conversion."""
    from pyulog import ULog

    ulog = ULog(str(_constructed_ulog(tmp_path)))
    ulog._data_list = [d for d in ulog.data_list if d.name != "vehicle_angular_velocity"]
    for d in ulog.data_list:
        if d.name == "sensor_combined":
            for i, w in enumerate((-0.1, 0.05, 0.2)):
                d.data[f"gyro_rad[{i}]"][:] = w
    old = tmp_path / "old.ulg"
    ulog.write_ulog(str(old))
    out = tmp_path / "old.npz"
    assert main(["import", "ulog", str(old), "--vehicle", "paper", "--out", str(out)]) == 0
    log = fl.load_flight_log(out)
    np.testing.assert_allclose(log["omega"][log.valid],
                               np.tile([-0.1, -0.05, -0.2], (log.valid.sum(), 1)), atol=1e-6)


CSV_MAP = """
[columns]
t = "t"
p = ["x", "y", "z"]
v = ["vx", "vy", "vz"]
q = ["qw", "qx", "qy", "qz"]
omega = ["wx", "wy", "wz"]
throttle = "u"
accel = ["ax", "ay", "az"]
[vehicle]
mass = 0.8
"""


def _csv(tmp_path, t, omega=None, yaw_rate=0.0, columns=CSV_MAP, accel_x=None):
    """A hovering (or yawing at ``yaw_rate`` rad/s) CSV log at the times ``t``."""
    n = len(t)
    yaw = yaw_rate * np.asarray(t)
    omega = np.tile([0.0, 0.0, yaw_rate], (n, 1)) if omega is None else omega
    ax = np.zeros(n) if accel_x is None else accel_x
    rows = ["t,x,y,z,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz,u,ax,ay,az"]
    for k, tk in enumerate(t):
        rows.append(",".join(str(float(x)) for x in (
            tk, 0, 0, 1.0, 0, 0, 0, np.cos(yaw[k] / 2), 0, 0, np.sin(yaw[k] / 2),
            *omega[k], 0.5, ax[k], 0, GRAVITY)))
    (tmp_path / "f.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "map.toml").write_text(columns)
    return ["import", "csv", str(tmp_path / "f.csv"), "--columns", str(tmp_path / "map.toml"),
            "--out", str(tmp_path / "log.npz")]


def test_csv_sparse_source_is_refused_not_fabricated(tmp_path, capsys):
    """Rows 100 s apart: refused (no 2.5 M samples interpolated between them)."""
    args = _csv(tmp_path, np.arange(0, 1000, 100.0))
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "too sparse" in err and err.count("\n") == 1
    assert not (tmp_path / "log.npz").exists()


def test_csv_gap_is_invalid_and_output_bounded(tmp_path, capsys):
    t = np.concatenate([np.arange(0, 10, 0.02), np.arange(15, 20, 0.02)])   # a 5 s hole
    assert main(_csv(tmp_path, t)) == 0
    log = fl.load_flight_log(tmp_path / "log.npz")
    hole = (log.t > 10.0) & (log.t < 15.0)
    assert hole.sum() > 240 and not log.valid[hole].any() and log.valid[~hole].mean() > 0.99
    # a stray row at t = 1e6 s (a unit slip) would make 5e7 samples: refused
    capsys.readouterr()
    assert main(_csv(tmp_path, np.append(np.arange(0, 10, 0.02), 1e6))) == 2
    assert "samples (more than" in capsys.readouterr().err


def test_csv_downsampled_accel_is_anti_aliased(tmp_path):
    """A 250 Hz table imported at 50 Hz: a 95 Hz vibration of 3 m/s^2 is filtered, not
    folded onto 5 Hz (point samples would keep all of it)."""
    t = np.arange(0, 6, 0.004)
    args = _csv(tmp_path, t, accel_x=3.0 * np.sin(2 * np.pi * 95 * t)) + ["--rate", "50"]
    assert main(args) == 0
    log = fl.load_flight_log(tmp_path / "log.npz")
    assert log.dt == pytest.approx(0.02)
    assert np.max(np.abs(log["accel"][log.valid, 0])) < 0.15
    assert log.provenance["signals"]["accel"]["method"] == "lowpass+linear"
    assert log.provenance["signals"]["accel"]["rate_hz"] == pytest.approx(250)


def test_csv_deg_per_s_refused_with_the_map_key(tmp_path, capsys):
    """omega stored in deg/s while the map says rad/s: exit 2, nothing written, the hint
    names the setting; with it set the import passes."""
    t = np.arange(0, 8, 0.02)
    deg = np.tile([0.0, 0.0, np.degrees(0.8)], (t.size, 1))
    args = _csv(tmp_path, t, omega=deg, yaw_rate=0.8)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert 'set [units] omega = "deg/s"' in err and err.count("\n") == 1
    assert not (tmp_path / "log.npz").exists()
    fixed = CSV_MAP.replace("[vehicle]", '[units]\nomega = "deg/s"\n[vehicle]')
    assert main(_csv(tmp_path, t, omega=deg, yaw_rate=0.8, columns=fixed)) == 0
    # time in ms declared as s: the hint names [units] t
    assert main(_csv(tmp_path, t * 1000)) == 2
    assert 'set [units] t = "ms"' in capsys.readouterr().err


def test_log_info_shows_provenance(tmp_path, capsys):
    assert main(_csv(tmp_path, np.arange(0, 8, 0.02))) == 0
    capsys.readouterr()
    assert main(["log", "info", str(tmp_path / "log.npz")]) == 0
    text = capsys.readouterr().out
    assert "from csv file" in text and "uniform source" not in text
    assert "omega         csv (wx, wy, wz) at 50 Hz" in text and "in air" in text
    assert main(["log", "info", str(tmp_path / "log.npz"), "--json"]) == 0
    import json

    s = json.loads(capsys.readouterr().out)
    assert s["source"] == "csv" and s["signals"]["throttle"]["rate_hz"] == pytest.approx(50)
    assert s["in_air_s"] == pytest.approx(8.0, abs=0.1)
