"""``metacal import rosbag`` on bags the test writes with ``rosbags`` (ROS 2 sqlite3 and mcap,
ROS 1), with known answers: frames (ENU/FLU and NED/FRD maps, body-frame odometry twist),
header stamps over receive times, a 200 Hz IMU with vibration, a gap in the odometry."""

from __future__ import annotations

import numpy as np
import pytest

from metacal.cli import main
from metacal.formats import flightlog as fl
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import GRAVITY

rosbags = pytest.importorskip("rosbags")
from rosbags.typesys import Stores, get_typestore  # noqa: E402

ROLL, PITCH, YAW = 0.2, 0.3, 0.5          # NED/FRD Euler angles of the NED bag, rad
LATE = 0.03                               # s: the bag records each message this late
GAP = (4.0, 5.0)                          # s: no odometry
BASE = 1_700_000_000                      # s: epoch of the first stamp


def _header(T, ros1, t):
    stamp = T["builtin_interfaces/msg/Time"](sec=int(BASE + np.floor(t)),
                                             nanosec=int(round((t % 1) * 1e9)))
    H = T["std_msgs/msg/Header"]
    return H(seq=0, stamp=stamp, frame_id="map") if ros1 else H(stamp=stamp, frame_id="map")


def _vec(T, x):
    return T["geometry_msgs/msg/Vector3"](x=float(x[0]), y=float(x[1]), z=float(x[2]))


def _quat(T, q_wxyz):
    w, x, y, z = (float(c) for c in q_wxyz)
    return T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def _pose(T, p, q):
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](
        x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=_quat(T, q))


def _messages(T, ros1, ned, use_pose, duration=10.0):
    """[(t, topic, msgtype, msg)]: odometry (or pose) 30 Hz, imu 200 Hz, command 50 Hz."""
    if ned:
        q = rot.quaternion_wxyz_from_euler_zyx(ROLL, PITCH, YAW)
        p_of = lambda t: (t, 2.0, -3.0)                      # noqa: E731
        v_lin, acc = (1.0, -0.5, 0.25), (0.5, -0.4, -GRAVITY)
    else:
        q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])    # yaw 90 deg
        p_of = lambda t: (2.0, t, 3.0)                       # noqa: E731
        v_lin, acc = (1.0, 0.0, 0.0), (0.0, 0.0, GRAVITY)   # body x = world y
    out = []
    for t in np.arange(0, duration, 1 / 30):
        if GAP[0] <= t < GAP[1]:
            continue
        if use_pose:
            out.append((t, "/pose", "geometry_msgs/msg/PoseStamped",
                        T["geometry_msgs/msg/PoseStamped"](header=_header(T, ros1, t),
                                                           pose=_pose(T, p_of(t), q))))
        else:
            pc = T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(T, p_of(t), q),
                                                           covariance=np.zeros(36))
            tw = T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
                linear=_vec(T, v_lin), angular=_vec(T, (0, 0, 0))), covariance=np.zeros(36))
            out.append((t, "/odom", "nav_msgs/msg/Odometry", T["nav_msgs/msg/Odometry"](
                header=_header(T, ros1, t), child_frame_id="base_link", pose=pc, twist=tw)))
    for t in np.arange(0, duration, 1 / 200):
        a = np.array(acc) + [1.5 * np.sin(2 * np.pi * 90 * t), 0, 0]   # 90 Hz vibration
        out.append((t, "/imu", "sensor_msgs/msg/Imu", T["sensor_msgs/msg/Imu"](
            header=_header(T, ros1, t), orientation=_quat(T, (1, 0, 0, 0)),
            orientation_covariance=np.zeros(9), angular_velocity=_vec(T, (0.1, 0.2, 0.3)),
            angular_velocity_covariance=np.zeros(9), linear_acceleration=_vec(T, a),
            linear_acceleration_covariance=np.zeros(9))))
    for t in np.arange(0, duration, 1 / 50):
        out.append((t, "/thrust", "std_msgs/msg/Float64",
                    T["std_msgs/msg/Float64"](data=0.5 if t < duration / 2 else 0.6)))
    return sorted(out, key=lambda m: m[0])


def write_bag(path, kind, ned=False, use_pose=False):
    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        T = get_typestore(Stores.ROS1_NOETIC)
        writer, ser = Writer(path), T.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        T = get_typestore(Stores.ROS2_HUMBLE)
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer, ser = Writer(path, version=8, storage_plugin=plugin), T.serialize_cdr
    msgs = _messages(T.types, kind == "ros1", ned, use_pose)
    with writer as w:
        conns = {}
        for t, topic, mt, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=T)
            w.write(conns[topic], int(round((BASE + t + LATE) * 1e9)), ser(msg, mt))
    return path


def _map(tmp_path, ned=False, use_pose=False):
    pos = 'pose = "/pose"' if use_pose else 'odometry = "/odom"'
    conv = "NED/FRD" if ned else "ENU/FLU"
    vel = "world" if ned else "body"
    path = tmp_path / "topics.toml"
    path.write_text(f'[topics]\n{pos}\nimu = "/imu"\ncommand = "/thrust"\n'
                    f'[command]\nfield = "data"\nkind = "throttle"\n'
                    f'[frames]\nconvention = "{conv}"\nvelocity = "{vel}"\n'
                    '[vehicle]\nmass = 0.83\n')
    return path


def _import(tmp_path, bag, tmap):
    out = tmp_path / "log.npz"
    assert main(["import", "rosbag", str(bag), "--topics", str(tmap), "--out", str(out)]) == 0
    return fl.load_flight_log(out)


def _common(log):
    ok = log.valid
    assert log.dt == pytest.approx(0.02)
    # the gap in the pose source: invalid inside, valid around it
    t = log.t + LATE                       # the stamp clock
    assert not ok[(t > GAP[0] + 0.05) & (t < GAP[1] - 0.05)].any()
    assert ok[(t > 0.1) & (t < GAP[0] - 0.1)].all()
    # the 90 Hz vibration of the 200 Hz IMU is filtered out, not folded to 10 Hz
    assert log.provenance["signals"]["accel"]["rate_hz"] == pytest.approx(200, rel=1e-3)
    return ok


@pytest.mark.parametrize("kind, bag", [("sqlite3", "bag2"), ("mcap", "bag2m")])
def test_ros2_enu_odometry_body_twist(tmp_path, kind, bag):
    path = write_bag(tmp_path / bag, kind)
    if kind == "mcap":
        path = next(path.glob("*.mcap"))           # the .mcap file itself is accepted
    log = _import(tmp_path, path, _map(tmp_path))
    ok = _common(log)
    # position y = its header stamp. The command (Float64, no header) is on receive time,
    # LATE after the stamps, and starts last: the grid starts at its first receive time,
    # where the stamped position reads LATE (on receive times it would read 0)
    np.testing.assert_allclose(log["p"][ok, 1] - log.t[ok], LATE, atol=1e-4)
    np.testing.assert_allclose(log["p"][ok][:, [0, 2]], np.tile([2.0, 3.0], (ok.sum(), 1)))
    # body twist (1, 0, 0) with the body yawed 90 deg: world velocity (0, 1, 0)
    np.testing.assert_allclose(log["v"][ok], np.tile([0.0, 1.0, 0.0], (ok.sum(), 1)),
                               atol=1e-6)
    np.testing.assert_allclose(log["accel"][ok], np.tile([0, 0, GRAVITY], (ok.sum(), 1)),
                               atol=0.05)
    np.testing.assert_allclose(log["omega"][ok], np.tile([0.1, 0.2, 0.3], (ok.sum(), 1)),
                               atol=1e-6)
    assert set(np.unique(log["throttle"][ok]).round(6)) == {0.5, 0.6}
    assert log.provenance["format"] == "rosbag"
    assert log.provenance["signals"]["v"]["source"] == "/odom"


def test_ros1_ned_pose_stamped(tmp_path):
    bag = write_bag(tmp_path / "f.bag", "ros1", ned=True, use_pose=True)
    log = _import(tmp_path, bag, _map(tmp_path, ned=True, use_pose=True))
    ok = _common(log)
    # NED (t, 2, -3) -> ENU (2, t, 3); velocity: central difference of the pose
    np.testing.assert_allclose(log["p"][ok, 1] - log.t[ok], LATE, atol=1e-4)
    np.testing.assert_allclose(log["p"][ok][:, [0, 2]], np.tile([2.0, 3.0], (ok.sum(), 1)))
    inner = ok & (np.abs(log.t + LATE - GAP[0]) > 0.2) & (np.abs(log.t + LATE - GAP[1]) > 0.2)
    np.testing.assert_allclose(log["v"][inner], np.tile([0.0, 1.0, 0.0], (inner.sum(), 1)),
                               atol=1e-5)
    np.testing.assert_allclose(rot.euler_zyx_from_quaternion_wxyz(log["q"][ok]),
                               np.tile([ROLL, -PITCH, np.pi / 2 - YAW], (ok.sum(), 1)),
                               atol=1e-5)
    np.testing.assert_allclose(log["omega"][ok], np.tile([0.1, -0.2, -0.3], (ok.sum(), 1)),
                               atol=1e-6)
    np.testing.assert_allclose(log["accel"][ok], np.tile([0.5, 0.4, GRAVITY], (ok.sum(), 1)),
                               atol=0.05)
    assert log.provenance["signals"]["v"]["fields"].startswith("central difference")


def test_rosbag_wrong_frames_refused_with_the_map_key(tmp_path, capsys):
    """An NED/FRD bag read with an ENU/FLU map: the gravity check fails and the hint names
    the topic-map setting; nothing is written."""
    bag = write_bag(tmp_path / "f.bag", "ros1", ned=True, use_pose=True)
    out = tmp_path / "log.npz"
    assert main(["import", "rosbag", str(bag), "--topics", str(_map(tmp_path, use_pose=True)),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert 'set [frames] convention = "NED/FRD"' in err and err.count("\n") == 1
    assert not out.exists()
    bad = tmp_path / "bad.toml"
    bad.write_text('[topics]\nimu = "/imu"\n')
    assert main(["import", "rosbag", str(bag), "--topics", str(bad), "--out", str(out)]) == 2
    missing = tmp_path / "missing.toml"
    missing.write_text('[topics]\nodometry = "/nope"\ncommand = "/thrust"\n[vehicle]\n'
                       'mass = 1.0\n')
    assert main(["import", "rosbag", str(bag), "--topics", str(missing), "--out",
                 str(out)]) == 2
    assert "no topic(s) /nope" in capsys.readouterr().err
