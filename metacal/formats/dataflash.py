"""ArduPilot DataFlash log (``.bin``) -> flight log (``metacal import dataflash``); reads with
``pymavlink``'s ``DFReader``.

Messages (the first one present wins; instance 0 of multi-instance messages: field ``C``
(EKF core), ``I`` (IMU), ``Inst``/``Instance`` (battery)):

- position, velocity: ``XKF1`` (EKF3), else ``NKF1`` (EKF2): ``PN, PE, PD`` m, ``VN, VE, VD``
  m/s (NED);
- attitude: ``XKQ`` / ``NKQ`` ``Q1..Q4`` (wxyz, body FRD -> world NED), else the Euler
  angles ``Roll, Pitch, Yaw`` (degrees, ZYX) of ``XKF1`` / ``NKF1``, else of ``ATT``;
- body rate and specific force: ``IMU`` ``GyrX, GyrY, GyrZ`` (rad/s) and ``AccX, AccY,
  AccZ`` (m/s^2), FRD;
- collective command: ``CTUN`` ``ThO`` (throttle out, 0..1), else the mean of ``RCOU``
  ``C1..Cn`` (``--rotors``) mapped from PWM to [0, 1] with the ``PARM`` values
  ``MOT_PWM_MIN``/``MOT_PWM_MAX`` (default 1000/2000 us);
- battery: ``BAT`` ``Volt`` (V);
- in air: the ``EV`` events ``NOT_LANDED`` (28: in the air) and ``LAND_COMPLETE`` (18) /
  ``DISARMED`` (11) (on the ground; a log starts on the ground), and ``ARM``
  ``ArmState`` 0 (disarmed: on the ground); without ``NOT_LANDED`` events the thrust test
  of :mod:`metacal.formats.inair`;
- events: ``MSG`` ``Message`` texts.

Time: ``TimeUS`` (us since boot) -> s. Frames NED/FRD -> ENU/FLU as for the ULog importer
(:mod:`metacal.formats.ulog`). Everything goes through
:func:`metacal.formats.importing.build_log`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.formats.importing import Source, build_log
from metacal.formats.ulog import frd_to_flu, ned_to_enu, quat_ned_frd_to_enu_flu
from metacal.symbolic import rotations as rot

if TYPE_CHECKING:
    from metacal.formats.thrustmap import ThrustMap

EV_LAND_COMPLETE, EV_NOT_LANDED, EV_DISARMED = 18, 28, 11
WANTED = ("XKF1", "NKF1", "XKQ", "NKQ", "ATT", "IMU", "CTUN", "RCOU", "BAT", "EV", "ARM",
          "MSG", "PARM")
INSTANCE = ("C", "I", "Inst", "Instance")


def _read_messages(path: Path) -> dict[str, list[dict]]:
    try:
        from pymavlink import DFReader
    except ImportError:
        raise MetacalError("reading DataFlash needs the pymavlink package "
                           "(pip install 'metacal[dataflash]')") from None
    try:
        reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
    except Exception as exc:  # DFReader raises bare exceptions on corrupt files
        raise MetacalError(f"{path}: not a readable DataFlash log ({type(exc).__name__})"
                           ) from None
    out: dict[str, list[dict]] = {}
    try:
        while True:
            m = reader.recv_match(type=list(WANTED))
            if m is None:
                break
            d = m.to_dict()
            inst = next((d[k] for k in INSTANCE if k in d and m.get_type() != "PARM"), 0)
            if inst == 0:
                out.setdefault(m.get_type(), []).append(d)
    except Exception as exc:
        raise MetacalError(f"{path}: corrupt DataFlash log ({type(exc).__name__})") from None
    return out


def _arr(rows: list[dict], *fields: str) -> np.ndarray:
    return np.array([[float(r[f]) for f in fields] for r in rows], dtype=float)


def _t(rows: list[dict]) -> np.ndarray:
    return np.array([float(r["TimeUS"]) for r in rows]) * 1e-6


def _land_state(msgs: dict) -> tuple[np.ndarray, np.ndarray, str] | None:
    ev = [(float(r["TimeUS"]) * 1e-6, int(r["Id"])) for r in msgs.get("EV", [])]
    if not any(i == EV_NOT_LANDED for _, i in ev):
        return None
    changes = [(t, i == EV_NOT_LANDED) for t, i in ev
               if i in (EV_NOT_LANDED, EV_LAND_COMPLETE, EV_DISARMED)]
    changes += [(float(r["TimeUS"]) * 1e-6, False) for r in msgs.get("ARM", [])
                if int(r.get("ArmState", 1)) == 0]
    changes.sort(key=lambda c: c[0])
    t = np.array([0.0] + [c[0] for c in changes])
    air = np.array([False] + [c[1] for c in changes])
    return t, air, "EV NOT_LANDED / LAND_COMPLETE, ARM"


def read_dataflash(path: str | Path, mass: float, rate: float = 50.0, n_rotors: int = 4,
                   thrust_map: ThrustMap | None = None, vehicle: dict | None = None) -> dict:
    """Read a DataFlash log into flight-log arrays (module docstring) on a uniform grid at
    ``rate`` Hz; ``mass`` kg; ``thrust_map`` an optional map for ``thrust`` in N."""
    path = Path(path)
    if not path.is_file():
        raise MetacalError(f"DataFlash file not found: {path}")
    msgs = _read_messages(path)
    sources: list[Source] = []
    ekf = next((n for n in ("XKF1", "NKF1") if msgs.get(n)), None)
    if ekf is None:
        raise MetacalError(f"{path}: no EKF message (XKF1 or NKF1) with position and velocity")
    rows = msgs[ekf]
    sources.append(Source(ekf, _t(rows), {"p": ned_to_enu(_arr(rows, "PN", "PE", "PD")),
                                          "v": ned_to_enu(_arr(rows, "VN", "VE", "VD"))},
                          {"p": "PN, PE, PD", "v": "VN, VE, VD"}))
    qmsg = next((n for n in ("XKQ", "NKQ") if msgs.get(n)), None)
    if qmsg is not None:
        q = rot.quat_normalize(_arr(msgs[qmsg], "Q1", "Q2", "Q3", "Q4"))
        sources.append(Source(qmsg, _t(msgs[qmsg]), {"q": quat_ned_frd_to_enu_flu(q)},
                              {"q": "Q1..Q4"}))
    else:
        amsg = ekf if "Roll" in rows[0] else ("ATT" if msgs.get("ATT") else None)
        if amsg is None:
            raise MetacalError(f"{path}: no attitude (XKQ, NKQ, or Roll/Pitch/Yaw)")
        eul = np.deg2rad(_arr(msgs[amsg], "Roll", "Pitch", "Yaw"))
        q = rot.quaternion_wxyz_from_euler_zyx(eul[:, 0], eul[:, 1], eul[:, 2])
        sources.append(Source(amsg + ".euler", _t(msgs[amsg]), {"q": quat_ned_frd_to_enu_flu(q)},
                              {"q": "Roll, Pitch, Yaw (deg)"}))
    if not msgs.get("IMU"):
        raise MetacalError(f"{path}: no IMU message (body rates)")
    imu = msgs["IMU"]
    sources.append(Source("IMU", _t(imu), {
        "omega": frd_to_flu(_arr(imu, "GyrX", "GyrY", "GyrZ")),
        "accel": frd_to_flu(_arr(imu, "AccX", "AccY", "AccZ"))},
        {"omega": "GyrX, GyrY, GyrZ", "accel": "AccX, AccY, AccZ"}))
    if msgs.get("CTUN") and "ThO" in msgs["CTUN"][0]:
        cmd = Source("CTUN", _t(msgs["CTUN"]), {"throttle": _arr(msgs["CTUN"], "ThO")[:, 0]},
                     {"throttle": "ThO"})
    elif msgs.get("RCOU"):
        parm = {r["Name"]: float(r["Value"]) for r in msgs.get("PARM", [])}
        lo, hi = parm.get("MOT_PWM_MIN", 0.0) or 1000.0, parm.get("MOT_PWM_MAX", 0.0) or 2000.0
        pwm = _arr(msgs["RCOU"], *[f"C{i + 1}" for i in range(n_rotors)])
        cmd = Source("RCOU", _t(msgs["RCOU"]), {"throttle": np.mean((pwm - lo) / (hi - lo), 1)},
                     {"throttle": f"mean of (C1..C{n_rotors} - {lo:g}) / {hi - lo:g} us"})
    else:
        raise MetacalError(f"{path}: no thrust command (CTUN ThO or RCOU)")
    cmd.arrays["throttle"] = np.clip(cmd.arrays["throttle"], 0.0, 1.0)
    sources.append(cmd)
    if msgs.get("BAT"):
        volt = _arr(msgs["BAT"], "Volt")[:, 0]
        volt[volt <= 0] = np.nan
        if np.isfinite(volt).sum() >= 2:
            sources.append(Source("BAT", _t(msgs["BAT"]), {"voltage": volt}, {"voltage": "Volt"}))
    events = [(float(r["TimeUS"]) * 1e-6, f"MSG: {r['Message']}") for r in msgs.get("MSG", [])]
    out = build_log("dataflash", path, sources, rate, mass, ("throttle",), _land_state(msgs),
                    events)
    if thrust_map is not None:
        out["thrust"] = thrust_map.thrust(out["throttle"], out.get("voltage"))
    if vehicle is not None:
        out["vehicle"] = vehicle
    return out
