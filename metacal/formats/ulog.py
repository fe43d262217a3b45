"""PX4 ULog -> flight log (``metacal import ulog``); needs the ``pyulog`` package.

Topics (the first one present wins):

- position, velocity: ``vehicle_local_position`` (``x, y, z``, ``vx, vy, vz``; NED, m, m/s;
  samples with ``xy_valid``/``z_valid``/``v_xy_valid``/``v_z_valid`` false are dropped), or
  the old ``control_state`` (``x_pos..``, ``x_vel..``);
- attitude: ``vehicle_attitude`` ``q`` (wxyz, body FRD -> world NED);
- body rate: ``vehicle_angular_velocity`` ``xyz``, else ``sensor_combined`` ``gyro_rad``, else
  ``vehicle_attitude`` ``rollspeed, pitchspeed, yawspeed`` (FRD, rad/s);
- specific force: ``sensor_combined`` ``accelerometer_m_s2`` (time stamp plus
  ``accelerometer_timestamp_relative``), else ``vehicle_acceleration`` ``xyz`` (FRD, m/s^2);
- collective command: ``vehicle_thrust_setpoint`` ``-xyz[2]``, else the mean of
  ``actuator_motors`` ``control[0..n_rotors-1]``, else ``actuator_controls_0``
  ``control[3]`` (normalized throttle in [0, 1]);
- battery: ``battery_status`` ``voltage_v`` (V), when present;
- in air: ``vehicle_land_detected`` ``landed`` (false: in the air), when present, else the
  thrust test of :mod:`metacal.formats.inair`;
- events: the log's text messages (``event_name`` ``"LEVEL: text"``).

Time: each topic's ``timestamp_sample`` (when it has one, the time the data was sampled),
else ``timestamp``; microseconds since boot -> seconds since the first grid sample. Topics
go through :func:`metacal.formats.importing.build_log` (one uniform grid, anti-aliasing,
gaps, provenance).

Frames (``docs/conventions.md``): world NED -> ENU is ``(x, y, z) -> (y, x, -z)``
(``M = [[0,1,0],[1,0,0],[0,0,-1]]``, a half turn about ``(1, 1, 0)/sqrt 2``); body FRD ->
FLU is ``(x, y, z) -> (x, -y, -z)`` (``B = diag(1, -1, -1)``, a half turn about x). So
``p, v <- M p, M v``; ``omega, accel <- B omega, B accel``; ``R_enu_flu = M R_ned_frd B``,
i.e. ``q <- q_M (x) q (x) q_B`` with ``q_M = [0, 1/sqrt 2, 1/sqrt 2, 0]``,
``q_B = [0, 1, 0, 0]``.

The command is stored as ``throttle``; with a thrust map (``metacal calibrate``) it is also
converted to ``thrust`` in newtons.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.formats.importing import Source, build_log
from metacal.symbolic import rotations as rot

if TYPE_CHECKING:
    from metacal.formats.thrustmap import ThrustMap

M_NED_ENU = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
B_FRD_FLU = np.diag([1.0, -1.0, -1.0])
Q_M = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
Q_B = np.array([0.0, 1.0, 0.0, 0.0])


def ned_to_enu(x: np.ndarray) -> np.ndarray:
    """(..., 3) world NED -> world ENU."""
    return np.asarray(x, dtype=float) @ M_NED_ENU.T


def frd_to_flu(x: np.ndarray) -> np.ndarray:
    """(..., 3) body FRD -> body FLU."""
    return np.asarray(x, dtype=float) @ B_FRD_FLU.T


def quat_ned_frd_to_enu_flu(q: np.ndarray) -> np.ndarray:
    """(..., 4) wxyz body FRD -> world NED  ->  wxyz body FLU -> world ENU (w >= 0)."""
    q = np.asarray(q, dtype=float)
    out = rot.quat_multiply(rot.quat_multiply(np.broadcast_to(Q_M, q.shape), q),
                            np.broadcast_to(Q_B, q.shape))
    return out * np.where(out[..., :1] < 0, -1.0, 1.0)


def _topic(ulog: object, name: str) -> dict | None:
    for d in ulog.data_list:
        if d.name == name and d.multi_id == 0:
            return d.data
    return None


def _times(data: dict, origin_us: int, relative: str | None = None) -> np.ndarray:
    """Seconds since ``origin_us`` (integer microseconds subtracted before the conversion to
    float: epoch time stamps would otherwise lose sub-microsecond steps)."""
    t = data["timestamp_sample"] if "timestamp_sample" in data else data["timestamp"]
    t = np.asarray(t, dtype=np.int64) - np.int64(origin_us)
    if relative and relative in data:
        t = (np.asarray(data["timestamp"], dtype=np.int64) - np.int64(origin_us)
             + np.asarray(data[relative], dtype=np.int64))
    return t.astype(float) * 1e-6


def _cols(data: dict, fields: tuple[str, ...] | list[str]) -> np.ndarray:
    return np.stack([np.asarray(data[f], dtype=float) for f in fields], axis=1)


def read_ulog(path: str | Path, mass: float, rate: float = 50.0, n_rotors: int = 4,
              thrust_map: ThrustMap | None = None, vehicle: dict | None = None,
              use_valid_flags: bool = True) -> dict:
    """Read a ULog into flight-log arrays (module docstring) on a uniform grid at ``rate``
    Hz; ``mass`` kg; ``thrust_map`` an optional
    :class:`~metacal.formats.thrustmap.ThrustMap` for ``thrust`` in N. Returns the arrays
    for :func:`~metacal.formats.flightlog.save_flight_log`. ``use_valid_flags=False`` keeps
    position and velocity samples that PX4 flags invalid (e.g. no horizontal fix)."""
    try:
        from pyulog import ULog
    except ImportError:
        raise MetacalError("reading ULog needs the pyulog package (pip install pyulog)") from None
    path = Path(path)
    if not path.is_file():
        raise MetacalError(f"ULog file not found: {path}")
    try:
        ulog = ULog(str(path))
    except Exception as exc:  # pyulog raises bare exceptions on corrupt files
        raise MetacalError(f"{path}: not a readable ULog file ({type(exc).__name__})") from None
    t0 = int(ulog.start_timestamp)
    sources: list[Source] = []
    lp = _topic(ulog, "vehicle_local_position")
    if lp is not None:
        p = ned_to_enu(_cols(lp, ("x", "y", "z")))
        v = ned_to_enu(_cols(lp, ("vx", "vy", "vz")))
        for flag, arr in (("xy_valid", p), ("z_valid", p), ("v_xy_valid", v), ("v_z_valid", v)):
            if flag in lp and use_valid_flags:
                arr[np.asarray(lp[flag]) == 0] = np.nan
        sources.append(Source("vehicle_local_position", _times(lp, t0), {"p": p, "v": v},
                              {"p": "x, y, z", "v": "vx, vy, vz"}))
    else:
        cs = _topic(ulog, "control_state")
        if cs is None:
            raise MetacalError(f"{path}: no vehicle_local_position (or control_state) topic")
        sources.append(Source("control_state", _times(cs, t0), {
            "p": ned_to_enu(_cols(cs, ("x_pos", "y_pos", "z_pos"))),
            "v": ned_to_enu(_cols(cs, ("x_vel", "y_vel", "z_vel")))},
            {"p": "x_pos, y_pos, z_pos", "v": "x_vel, y_vel, z_vel"}))
    att = _topic(ulog, "vehicle_attitude")
    if att is None:
        raise MetacalError(f"{path}: no vehicle_attitude topic")
    q = rot.quat_normalize(_cols(att, [f"q[{i}]" for i in range(4)]))
    sources.append(Source("vehicle_attitude", _times(att, t0),
                          {"q": quat_ned_frd_to_enu_flu(q)}, {"q": "q[0..3]"}))
    sc = _topic(ulog, "sensor_combined")
    av = _topic(ulog, "vehicle_angular_velocity")
    if av is not None:
        sources.append(Source("vehicle_angular_velocity", _times(av, t0), {
            "omega": frd_to_flu(_cols(av, [f"xyz[{i}]" for i in range(3)]))},
            {"omega": "xyz[0..2]"}))
    elif sc is not None:
        sources.append(Source("sensor_combined.gyro", _times(sc, t0), {
            "omega": frd_to_flu(_cols(sc, [f"gyro_rad[{i}]" for i in range(3)]))},
            {"omega": "gyro_rad[0..2]"}))
    elif "rollspeed" in att:
        sources.append(Source("vehicle_attitude.rates", _times(att, t0), {
            "omega": frd_to_flu(_cols(att, ("rollspeed", "pitchspeed", "yawspeed")))},
            {"omega": "rollspeed, pitchspeed, yawspeed"}))
    else:
        raise MetacalError(f"{path}: no body-rate topic (vehicle_angular_velocity, "
                           "sensor_combined)")
    va = _topic(ulog, "vehicle_acceleration")
    if sc is not None and "accelerometer_m_s2[0]" in sc:
        sources.append(Source("sensor_combined.accel", _times(
            sc, t0, "accelerometer_timestamp_relative"), {"accel": frd_to_flu(_cols(
                sc, [f"accelerometer_m_s2[{i}]" for i in range(3)]))},
            {"accel": "accelerometer_m_s2[0..2]"}))
    elif va is not None:
        sources.append(Source("vehicle_acceleration", _times(va, t0), {
            "accel": frd_to_flu(_cols(va, [f"xyz[{i}]" for i in range(3)]))},
            {"accel": "xyz[0..2]"}))
    ts = _topic(ulog, "vehicle_thrust_setpoint")
    am = _topic(ulog, "actuator_motors")
    ac = _topic(ulog, "actuator_controls_0")
    if ts is not None:
        cmd = Source("vehicle_thrust_setpoint", _times(ts, t0),
                     {"throttle": -np.asarray(ts["xyz[2]"], dtype=float)},
                     {"throttle": "-xyz[2]"})
    elif am is not None:
        u = _cols(am, [f"control[{i}]" for i in range(n_rotors)])
        cmd = Source("actuator_motors", _times(am, t0), {"throttle": np.mean(u, axis=1)},
                     {"throttle": f"mean of control[0..{n_rotors - 1}]"})
    elif ac is not None:
        cmd = Source("actuator_controls_0", _times(ac, t0),
                     {"throttle": np.asarray(ac["control[3]"], dtype=float)},
                     {"throttle": "control[3]"})
    else:
        raise MetacalError(f"{path}: no thrust command topic (vehicle_thrust_setpoint, "
                           "actuator_motors, actuator_controls_0)")
    cmd.arrays["throttle"] = np.clip(cmd.arrays["throttle"], 0.0, 1.0)
    sources.append(cmd)
    bs = _topic(ulog, "battery_status")
    if bs is not None and "voltage_v" in bs:
        volt = np.asarray(bs["voltage_v"], dtype=float)
        volt[volt <= 0] = np.nan
        if np.isfinite(volt).sum() >= 2:
            sources.append(Source("battery_status", _times(bs, t0), {"voltage": volt},
                                  {"voltage": "voltage_v"}))
    land = None
    ld = _topic(ulog, "vehicle_land_detected")
    if ld is not None and "landed" in ld:
        land = (_times(ld, t0), np.asarray(ld["landed"]) == 0, "vehicle_land_detected.landed")
    msgs = [((m.timestamp - t0) * 1e-6, f"{m.log_level_str()}: {m.message}")
            for m in getattr(ulog, "logged_messages", [])]
    out = build_log("ulog", path, sources, rate, mass, ("throttle",), land, msgs)
    if thrust_map is not None:
        out["thrust"] = thrust_map.thrust(out["throttle"], out.get("voltage"))
    if vehicle is not None:
        out["vehicle"] = vehicle
    return out
