"""CSV table -> flight log (``metacal import csv FILE.csv --columns MAP.toml``).

The column map (TOML) names the CSV columns of each flight-log signal, their units, frames
and the quaternion order (``docs/formats.md``)::

    [columns]                      # required: t, p, v, q, omega and one of thrust,
    t = "time"                     # rotor_thrust, throttle; optional: accel, voltage,
    p = ["x", "y", "z"]            # d_true, p_ref
    v = ["vx", "vy", "vz"]
    q = ["qw", "qx", "qy", "qz"]   # in the order given by frames.quaternion
    omega = ["p", "q", "r"]
    thrust = "thrust"
    [units]                        # optional, defaults shown
    t = "s"                        # s | ms | us
    thrust = "N"                   # N | gf | kgf (also for rotor_thrust)
    accel = "m/s^2"                # m/s^2 | g
    omega = "rad/s"                # rad/s | deg/s
    [frames]                       # optional, defaults shown
    world = "ENU"                  # ENU | NED  (p, v, d_true, p_ref and the attitude's world)
    body = "FLU"                   # FLU | FRD  (omega, accel and the attitude's body)
    quaternion = "wxyz"            # wxyz | xyzw
    [vehicle]
    mass = 0.8                     # kg (or from --vehicle)

Empty or non-numeric cells become NaN. Each signal is resampled from its own rows (a table
that merges topics at different rates, with empty cells between, keeps each one's rate)
through :func:`metacal.formats.importing.build_log`, at ``rate`` (default: the nominal
rate of the ``t`` column); gaps are invalid. Rows out of time order are sorted, rows
without a time stamp and rows repeating an earlier stamp are dropped (the first kept), and
each of these is said in one warning on stderr (the ``metacal`` logger) with its count.
"""

from __future__ import annotations

import csv
import logging
import math
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.formats import flightlog as fl
from metacal.formats import ulog as ul
from metacal.formats.importing import Source, build_log
from metacal.formats.resampling import nominal_rate
from metacal.io import read_toml
from metacal.symbolic.params import GRAVITY

SIGNALS = {"t": 1, "p": 3, "v": 3, "q": 4, "omega": 3, "thrust": 1, "rotor_thrust": 4,
           "throttle": 1, "accel": 3, "voltage": 1, "d_true": 3, "p_ref": 3}
UNITS = {"t": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
         "thrust": {"N": 1.0, "gf": GRAVITY * 1e-3, "kgf": GRAVITY},
         "accel": {"m/s^2": 1.0, "g": GRAVITY},
         "omega": {"rad/s": 1.0, "deg/s": np.pi / 180}}
FRAMES = {"world": ("ENU", "NED"), "body": ("FLU", "FRD"), "quaternion": ("wxyz", "xyzw")}


def load_column_map(path: str | Path) -> dict:
    """Read and check a column map (module docstring) -> {columns, units, frames, mass}."""
    data = read_toml(path, "column map")
    unknown = sorted(set(data) - {"columns", "units", "frames", "vehicle"})
    if unknown:
        raise MetacalError(f"{path}: unknown table(s) {', '.join(unknown)}")
    cols = data.get("columns")
    if not isinstance(cols, dict):
        raise MetacalError(f"{path}: needs a [columns] table")
    for key, val in cols.items():
        if key not in SIGNALS:
            raise MetacalError(f"{path}: unknown signal {key!r} in [columns]")
        names = [val] if isinstance(val, str) else val
        if not isinstance(names, list) or len(names) != SIGNALS[key] or not all(
                isinstance(n, str) for n in names):
            raise MetacalError(f"{path}: columns.{key} must name {SIGNALS[key]} column(s)")
    missing = [k for k in ("t", "p", "v", "q", "omega") if k not in cols]
    if not any(k in cols for k in fl.THRUST_KEYS):
        missing.append("thrust, rotor_thrust or throttle")
    if missing:
        raise MetacalError(f"{path}: [columns] lacks {', '.join(missing)}")
    units = {"t": "s", "thrust": "N", "accel": "m/s^2", "omega": "rad/s",
             **data.get("units", {})}
    for key, val in units.items():
        if key not in UNITS or val not in UNITS[key]:
            raise MetacalError(f"{path}: units.{key} = {val!r}; choose from "
                               + (", ".join(UNITS[key]) if key in UNITS else "t, thrust, accel, "
                                  "omega"))
    frames = {"world": "ENU", "body": "FLU", "quaternion": "wxyz", **data.get("frames", {})}
    for key, val in frames.items():
        if key not in FRAMES or val not in FRAMES[key]:
            raise MetacalError(f"{path}: frames.{key} = {val!r} not recognized")
    veh = data.get("vehicle", {})
    if set(veh) - {"mass"}:
        raise MetacalError(f"{path}: [vehicle] takes only mass (or use --vehicle)")
    m = veh.get("mass")
    if m is not None and (isinstance(m, bool) or not isinstance(m, (int, float))
                          or not math.isfinite(m) or m <= 0):
        raise MetacalError(f"{path}: [vehicle] mass must be a positive number of kg, got {m!r}")
    return {"columns": cols, "units": units, "frames": frames, "mass": veh.get("mass")}


def _float(cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        return np.nan


def _report_reordering(path: Path, t: np.ndarray, no_time: int, duplicates: int) -> None:
    """Say on the ``metacal`` logger (stderr) what :func:`read_csv` did to the rows: rows out
    of time order sorted, rows without a time stamp dropped, duplicate stamps dropped (the
    first row of each kept)."""
    finite = t[np.isfinite(t)]
    backwards = int(np.count_nonzero(np.diff(finite) < 0))
    done = [f"{n} {text}" for n, text in (
        (backwards, "time steps backwards: rows sorted by time"),
        (no_time, "rows without a time stamp dropped"),
        (duplicates, "rows with a duplicate time stamp dropped (the first kept)")) if n]
    if done:
        logging.getLogger("metacal").warning(f"{path}: " + "; ".join(done))


def read_csv(path: str | Path, column_map: dict, mass: float | None = None,
             rate: float | None = None) -> dict:
    """Flight-log arrays (frames ENU/FLU, wxyz, SI) on a uniform grid from a CSV table and a
    column map; ``mass`` (kg) overrides the map's; ``rate`` Hz (default: the nominal rate of
    the rows)."""
    path = Path(path)
    if not path.is_file():
        raise MetacalError(f"CSV file not found: {path}")
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise MetacalError(f"{path}: not a readable CSV table ({exc})") from None
    if len(rows) < 3:
        raise MetacalError(f"{path}: needs a header row and at least 2 data rows")
    header = [h.strip() for h in rows[0]]
    index = {h: i for i, h in enumerate(header)}
    cols, units, frames = column_map["columns"], column_map["units"], column_map["frames"]
    out = {}
    for key, val in cols.items():
        names = [val] if isinstance(val, str) else val
        absent = [n for n in names if n not in index]
        if absent:
            raise MetacalError(f"{path}: no column(s) {', '.join(absent)} (for {key})")
        arr = np.array([[_float(r[index[n]]) if index[n] < len(r) else np.nan for n in names]
                        for r in rows[1:]])
        out[key] = arr[:, 0] if SIGNALS[key] == 1 else arr
    t = out["t"] * UNITS["t"][units["t"]]
    order = np.argsort(t, kind="stable")
    keep = np.isfinite(t[order])
    order = order[keep]
    keep2 = np.concatenate([[True], np.diff(t[order]) > 0])
    order = order[keep2]
    _report_reordering(path, t, int(np.count_nonzero(~keep)), int(np.count_nonzero(~keep2)))
    out = {k: v[order] for k, v in out.items()}
    out["t"] = t[order]
    for key in ("thrust", "rotor_thrust"):
        if key in out:
            out[key] = out[key] * UNITS["thrust"][units["thrust"]]
    if "accel" in out:
        out["accel"] = out["accel"] * UNITS["accel"][units["accel"]]
    out["omega"] = out["omega"] * UNITS["omega"][units["omega"]]
    q = out["q"]
    if frames["quaternion"] == "xyzw":
        q = q[:, [3, 0, 1, 2]]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    if frames["world"] == "NED" and frames["body"] == "FRD":
        q = ul.quat_ned_frd_to_enu_flu(q)
    elif frames["world"] != "ENU" or frames["body"] != "FLU":
        raise MetacalError("frames: world/body must be ENU/FLU or NED/FRD together")
    out["q"] = q
    if frames["world"] == "NED":
        for key in ("p", "v", "d_true", "p_ref"):
            if key in out:
                out[key] = ul.ned_to_enu(out[key])
    if frames["body"] == "FRD":
        for key in ("omega", "accel"):
            if key in out:
                out[key] = ul.frd_to_flu(out[key])
    mass = mass if mass is not None else column_map.get("mass")
    if mass is None:
        raise MetacalError("the vehicle mass is needed: [vehicle] mass in the map or --vehicle")
    t = out.pop("t")
    fields = {k: (", ".join(v) if isinstance(v, list) else v) for k, v in cols.items()}
    source = Source("csv", t, out, fields)
    if rate is None:
        rate = nominal_rate(t)
    return build_log("csv", path, [source], rate, float(mass), fl.THRUST_KEYS)
