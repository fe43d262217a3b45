"""ROS 1 / ROS 2 bag -> flight log (``metacal import rosbag BAG --topics MAP.toml``); reads
with the ``rosbags`` package (extra ``metacal[rosbag]``): ROS 1 ``.bag`` files, ROS 2 bag
directories or their ``.db3`` (sqlite3) / ``.mcap`` files.

The topic map (TOML) names the topics and states the frame convention::

    [topics]                       # odometry or pose is required, and command
    odometry = "/odom"             # nav_msgs/Odometry: p, v, q (omega without imu)
    pose = "/mocap/pose"           # geometry_msgs/PoseStamped: p, q (wins over odometry)
    imu = "/imu"                   # sensor_msgs/Imu: omega, accel
    command = "/thrust"            # the thrust / motor topic, see [command]
    [command]
    field = "data"                 # dotted field of the command message; an array is averaged
    kind = "throttle"              # throttle (in [0, 1]) | thrust (N, collective) |
                                   # rotor_thrust (N, one per rotor, summed)
    [frames]
    convention = "ENU/FLU"         # ENU/FLU (REP 103) | NED/FRD (world and body)
    velocity = "body"              # odometry twist frame: body (REP: child_frame_id) | world
    [vehicle]
    mass = 0.8                     # kg (or --vehicle)

Quaternions are ``x, y, z, w`` fields (body -> world). Velocity without odometry is the
central difference of the pose. Time: each message's ``header.stamp``, or the bag's receive
time for messages without a header or with a zero stamp; seconds. ROS messages are SI, so
the map has no units table. Everything goes through
:func:`metacal.formats.importing.build_log`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.formats.importing import Source, build_log
from metacal.formats.ulog import frd_to_flu, ned_to_enu, quat_ned_frd_to_enu_flu
from metacal.io import read_toml
from metacal.symbolic import rotations as rot

TOPIC_KEYS = ("odometry", "pose", "imu", "command")
KINDS = ("throttle", "thrust", "rotor_thrust")
CONVENTIONS = ("ENU/FLU", "NED/FRD")


def load_topic_map(path: str | Path) -> dict:
    """Read and check a topic map (module docstring)."""
    data = read_toml(path, "topic map")
    unknown = sorted(set(data) - {"topics", "command", "frames", "vehicle"})
    if unknown:
        raise MetacalError(f"{path}: unknown table(s) {', '.join(unknown)}")
    topics = data.get("topics")
    if not isinstance(topics, dict):
        raise MetacalError(f"{path}: needs a [topics] table")
    for key, val in topics.items():
        if key not in TOPIC_KEYS or not isinstance(val, str):
            raise MetacalError(f"{path}: topics.{key}: expected one of {TOPIC_KEYS} naming a "
                               "topic")
    if not ("odometry" in topics or "pose" in topics) or "command" not in topics:
        raise MetacalError(f"{path}: [topics] needs odometry or pose, and command")
    cmd = {"field": "data", "kind": "throttle", **data.get("command", {})}
    if set(cmd) - {"field", "kind"} or cmd["kind"] not in KINDS or not isinstance(
            cmd["field"], str):
        raise MetacalError(f"{path}: [command] takes field (a dotted name) and kind "
                           f"({', '.join(KINDS)})")
    frames = {"convention": "ENU/FLU", "velocity": "body", **data.get("frames", {})}
    if set(frames) - {"convention", "velocity"} or frames["convention"] not in CONVENTIONS \
            or frames["velocity"] not in ("body", "world"):
        raise MetacalError(f"{path}: [frames] convention = ENU/FLU | NED/FRD, velocity = "
                           "body | world")
    veh = data.get("vehicle", {})
    if set(veh) - {"mass"}:
        raise MetacalError(f"{path}: [vehicle] takes only mass (or use --vehicle)")
    return {"topics": topics, "command": cmd, "frames": frames, "mass": veh.get("mass")}


def _bag_paths(path: Path) -> Path:
    if path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    return path


def _xyz(v: object) -> list[float]:
    return [float(v.x), float(v.y), float(v.z)]


def _field(msg: object, dotted: str) -> np.ndarray:
    val = msg
    for part in dotted.split("."):
        if not hasattr(val, part):
            raise MetacalError(f"command field {dotted!r}: the message has no {part!r}")
        val = getattr(val, part)
    return np.atleast_1d(np.asarray(val, dtype=float))


def _read(path: Path, topics: dict, field: str) -> dict[str, tuple[list, list]]:
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise MetacalError("reading bags needs the rosbags package "
                           "(pip install 'metacal[rosbag]')") from None
    if not path.exists():
        raise MetacalError(f"bag not found: {path}")
    rows: dict[str, tuple[list, list]] = {k: ([], []) for k in topics}
    by_topic = {v: k for k, v in topics.items()}
    try:
        with AnyReader([_bag_paths(path)],
                       default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            have = {c.topic for c in reader.connections}
            absent = [t for t in topics.values() if t not in have]
            if absent:
                raise MetacalError(f"{path}: no topic(s) {', '.join(absent)} in the bag "
                                   f"(it has {', '.join(sorted(have)) or 'none'})")
            conns = [c for c in reader.connections if c.topic in by_topic]
            for conn, stamp, raw in reader.messages(connections=conns):
                key = by_topic[conn.topic]
                msg = reader.deserialize(raw, conn.msgtype)
                t = stamp * 1e-9
                hdr = getattr(msg, "header", None)
                if hdr is not None and (hdr.stamp.sec or hdr.stamp.nanosec):
                    t = hdr.stamp.sec + hdr.stamp.nanosec * 1e-9
                rows[key][0].append(t)
                rows[key][1].append(_values(key, msg, field, conn.msgtype))
    except MetacalError:
        raise
    except Exception as exc:  # rosbags raises its own errors on unreadable bags
        raise MetacalError(f"{path}: not a readable bag ({type(exc).__name__}: {exc})") from None
    return rows


def _values(key: str, msg: object, field: str, msgtype: str) -> list[float]:
    if key == "odometry":
        p, tw = msg.pose.pose, msg.twist.twist
        o = p.orientation
        return [*_xyz(p.position), float(o.w), float(o.x), float(o.y), float(o.z),
                *_xyz(tw.linear), *_xyz(tw.angular)]
    if key == "pose":
        p = msg.pose
        o = p.orientation
        return [*_xyz(p.position), float(o.w), float(o.x), float(o.y), float(o.z)]
    if key == "imu":
        return [*_xyz(msg.angular_velocity), *_xyz(msg.linear_acceleration)]
    return list(_field(msg, field))


def read_rosbag(path: str | Path, topic_map: dict, mass: float | None = None,
                rate: float = 50.0) -> dict:
    """Flight-log arrays (ENU/FLU, wxyz, SI) on a uniform grid at ``rate`` Hz from a bag and
    a topic map (module docstring); ``mass`` (kg) overrides the map's."""
    path = Path(path)
    topics, cmd, frames = topic_map["topics"], topic_map["command"], topic_map["frames"]
    mass = mass if mass is not None else topic_map.get("mass")
    if mass is None:
        raise MetacalError("the vehicle mass is needed: [vehicle] mass in the map or --vehicle")
    rows = _read(path, topics, cmd["field"])
    for key, (t, _) in rows.items():
        if len(t) < 2:
            raise MetacalError(f"{path}: topic {topics[key]} has {len(t)} message(s)")
    ned = frames["convention"] == "NED/FRD"
    world = ned_to_enu if ned else (lambda x: np.asarray(x, dtype=float))
    body = frd_to_flu if ned else (lambda x: np.asarray(x, dtype=float))

    def quat(q: np.ndarray) -> np.ndarray:
        q = rot.quat_normalize(np.asarray(q, dtype=float))
        return quat_ned_frd_to_enu_flu(q) if ned else q

    arr = {k: (np.asarray(t, dtype=float), np.asarray(v, dtype=float))
           for k, (t, v) in rows.items()}
    sources = []
    if "odometry" in arr:
        t, x = arr["odometry"]
        q = quat(x[:, 3:7])
        v = body(x[:, 7:10])
        v = rot.rotate(q, v) if frames["velocity"] == "body" else world(x[:, 7:10])
        a = {"v": v}
        f = {"v": f"twist.twist.linear ({frames['velocity']} frame)"}
        if "pose" not in arr:
            a.update(p=world(x[:, 0:3]), q=q)
            f.update(p="pose.pose.position", q="pose.pose.orientation")
        if "imu" not in arr:
            a["omega"] = body(x[:, 10:13])
            f["omega"] = "twist.twist.angular"
        sources.append(Source(topics["odometry"], t, a, f))
    if "pose" in arr:
        t, x = arr["pose"]
        order = np.argsort(t, kind="stable")
        t, x = t[order], x[order]
        keep = np.concatenate([[True], np.diff(t) > 0])
        t, x = t[keep], x[keep]
        a = {"p": world(x[:, 0:3]), "q": quat(x[:, 3:7])}
        f = {"p": "pose.position", "q": "pose.orientation"}
        if "odometry" not in arr:
            a["v"] = np.gradient(a["p"], t, axis=0)
            f["v"] = "central difference of pose.position"
        sources.append(Source(topics["pose"], t, a, f))
    if "imu" in arr:
        t, x = arr["imu"]
        sources.append(Source(topics["imu"], t, {"omega": body(x[:, 0:3]),
                                                 "accel": body(x[:, 3:6])},
                              {"omega": "angular_velocity", "accel": "linear_acceleration"}))
    t, x = arr["command"]
    kind = cmd["kind"]
    if kind == "rotor_thrust":
        val = x.sum(axis=1)
        kind = "thrust"
    else:
        val = x.mean(axis=1)
    sources.append(Source(topics["command"], t, {kind: val}, {kind: cmd["field"]}))
    return build_log("rosbag", path, sources, rate, float(mass), (kind,))
