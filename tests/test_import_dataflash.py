"""``metacal import dataflash`` on DataFlash files the test writes from the documented format
(FMT messages, then data messages: header 0xA3 0x95, message type, payload packed per the FMT
format string), with known answers: frames NED/FRD -> ENU/FLU, units, a 400 Hz IMU with
vibration (anti-aliasing), a gap in the EKF output, time alignment and the land events."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from metacal.cli import main
from metacal.formats import flightlog as fl
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import GRAVITY

STRUCT = {"B": "B", "b": "b", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d",
          "n": "4s", "N": "16s", "Z": "64s", "Q": "Q", "q": "q"}
FORMATS = [("XKF1", "QBffffffffff", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD"),
           ("XKQ", "QBffff", "TimeUS,C,Q1,Q2,Q3,Q4"),
           ("IMU", "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
           ("CTUN", "Qff", "TimeUS,ThI,ThO"),
           ("BAT", "QBff", "TimeUS,Inst,Volt,Curr"),
           ("EV", "QB", "TimeUS,Id"),
           ("MSG", "QZ", "TimeUS,Message")]
ROLL, PITCH, YAW = 0.2, 0.3, 0.5          # rad, FRD/NED
CLIMB = 0.5                               # m/s up
VIB_HZ, VIB = 140.0, 2.0                  # accelerometer vibration, Hz and m/s^2


def write_dataflash(path, formats, messages):
    """A DataFlash file: one FMT message per format, then the data messages in order."""
    out = bytearray()
    ids = {}
    for k, (name, fmt, cols) in enumerate(formats):
        tid = 130 + k
        ids[name] = (tid, "<" + "".join(STRUCT[c] for c in fmt))
        size = 3 + struct.calcsize(ids[name][1])
        out += bytes([0xA3, 0x95, 0x80]) + struct.pack(
            "<BB4s16s64s", tid, size, name.encode(), fmt.encode(), cols.encode())
    for name, vals in messages:
        tid, st = ids[name]
        vals = [v.encode() if isinstance(v, str) else v for v in vals]
        out += bytes([0xA3, 0x95, tid]) + struct.pack(st, *vals)
    path.write_bytes(bytes(out))
    return path


def _flight(path, duration=12.0, ekf_gap=(6.0, 7.0), with_events=True):
    q_ned = rot.quaternion_wxyz_from_euler_zyx(ROLL, PITCH, YAW)
    msgs = []
    t0 = 3.0                                   # s since boot at the first message
    for t in np.arange(0, duration, 1 / 400):  # IMU at 400 Hz
        vib = VIB * np.sin(2 * np.pi * VIB_HZ * t)
        msgs.append((t, "IMU", (0, 0.1, 0.2, 0.3, 0.5 + vib, -0.4, -GRAVITY)))
        msgs.append((t, "IMU", (1, 9.0, 9.0, 9.0, 9.0, 9.0, 9.0)))        # 2nd IMU: ignored
    for t in np.arange(0, duration, 1 / 25):   # EKF at 25 Hz, with a gap
        if ekf_gap[0] <= t < ekf_gap[1]:
            continue
        up = CLIMB * t
        msgs.append((t, "XKF1", (0, np.degrees(ROLL), np.degrees(PITCH), np.degrees(YAW),
                                 1.0, -0.5, -CLIMB, 0.0, t, 2.0, -up)))
        msgs.append((t, "XKQ", (0, *q_ned)))
    for t in np.arange(0, duration, 1 / 10):   # CTUN and BAT at 10 Hz
        msgs.append((t, "CTUN", (0.5, 0.55 if t < duration / 2 else 0.45)))
        msgs.append((t, "BAT", (0, 15.5 - 0.05 * t, 10.0)))
    if with_events:
        msgs += [(1.0, "EV", (28,)), (10.0, "EV", (18,)), (0.5, "MSG", ("Arming motors",))]
    msgs.sort(key=lambda m: m[0])
    rows = [(name, (int(round((t + t0) * 1e6)), *vals)) for t, name, vals in msgs]
    return write_dataflash(path, FORMATS, rows)


def test_dataflash_known_answers(tmp_path):
    src = _flight(tmp_path / "f.bin")
    out = tmp_path / "log.npz"
    assert main(["import", "dataflash", str(src), "--vehicle", "paper", "--out",
                 str(out)]) == 0
    log = fl.load_flight_log(out)
    ok = log.valid
    assert log.dt == pytest.approx(0.02)
    # frames: NED (t, 2, -up) -> ENU (2, t, up); velocity (1, -0.5, -climb) -> (-0.5, 1, climb)
    np.testing.assert_allclose(log["p"][ok, 0], 2.0, atol=1e-6)
    np.testing.assert_allclose(log["v"][ok], np.tile([-0.5, 1.0, CLIMB], (ok.sum(), 1)),
                               atol=1e-5)
    # time alignment: north = source time, so east_enu - t is one constant (the grid start)
    off = log["p"][ok, 1] - log.t[ok]
    assert np.ptp(off) < 1e-4
    np.testing.assert_allclose(log["p"][ok, 2], CLIMB * (log.t[ok] + off.mean()), atol=1e-4)
    np.testing.assert_allclose(rot.euler_zyx_from_quaternion_wxyz(log["q"][ok]),
                               np.tile([ROLL, -PITCH, np.pi / 2 - YAW], (ok.sum(), 1)),
                               atol=1e-5)
    np.testing.assert_allclose(log["omega"][ok], np.tile([0.1, -0.2, -0.3], (ok.sum(), 1)),
                               atol=1e-5)
    # the 140 Hz vibration of the 400 Hz IMU is filtered out, not folded to 10 Hz
    acc = log["accel"][ok]
    assert np.max(np.abs(acc[:, 0] - 0.5)) < 0.05 * VIB
    np.testing.assert_allclose(acc[:, 1:], np.tile([0.4, GRAVITY], (ok.sum(), 1)), atol=1e-4)
    assert set(np.unique(log["throttle"][ok]).round(6)) <= {0.45, 0.55}
    # the EKF gap: no valid sample inside it (the source clock starts at off.mean())
    t_src = log.t + off.mean()
    # battery at 10 Hz, held: within one 0.1 s step of the source's ramp
    np.testing.assert_allclose(log["voltage"][ok], 15.5 - 0.05 * t_src[ok], atol=0.0051)
    assert not ok[(t_src > 6.0 + 0.05) & (t_src < 7.0 - 0.05)].any()
    assert ok[(t_src > 1.0) & (t_src < 5.9)].all()
    # in air between NOT_LANDED (1 s) and LAND_COMPLETE (10 s)
    air = log.in_air
    assert air[(t_src > 1.1) & (t_src < 9.9)].all() and not air[t_src > 10.1].any()
    prov = log.provenance
    assert prov["format"] == "dataflash" and prov["signals"]["accel"]["source"] == "IMU"
    assert prov["signals"]["accel"]["rate_hz"] == pytest.approx(400, rel=1e-3)
    assert prov["signals"]["accel"]["method"] != "linear"
    assert prov["in_air"]["source"].startswith("EV")
    assert any("Arming motors" in name for _, name in log.events)


def test_dataflash_without_land_events_uses_the_thrust_test(tmp_path):
    src = _flight(tmp_path / "f.bin", with_events=False)
    out = tmp_path / "log.npz"
    assert main(["import", "dataflash", str(src), "--vehicle", "paper", "--out",
                 str(out)]) == 0
    info = json.loads(json.dumps(fl.load_flight_log(out).provenance))
    assert info["in_air"]["source"].startswith("thrust test")


def test_dataflash_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"\x00" * 64)
    out = tmp_path / "x.npz"
    assert main(["import", "dataflash", str(bad), "--vehicle", "paper", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err and not out.exists()
    only_imu = write_dataflash(tmp_path / "imu.bin", FORMATS[2:3],
                               [("IMU", (k * 2500, 0, 0, 0, 0, 0, 0, -GRAVITY))
                                for k in range(100)])
    assert main(["import", "dataflash", str(only_imu), "--vehicle", "paper", "--out",
                 str(out)]) == 2
    assert "no EKF message" in capsys.readouterr().err and not out.exists()
