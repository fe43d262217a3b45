"""The flight-log file (``.npz``): one module owns its keys, reader, writer and version.

A flight log is one flight of one vehicle. Frames: world ENU, body FLU, quaternions
``[w, x, y, z]`` body->world, SI units (see ``docs/formats.md``).

Keys (``T`` samples; ``t`` may be non-uniform, with gaps):

=================  ===========  ===========================================================
key                shape        meaning
=================  ===========  ===========================================================
``t``              (T,)         sample time, s, strictly increasing
``p``              (T, 3)       position, m, world
``v``              (T, 3)       velocity, m/s, world
``q``              (T, 4)       attitude, unit quaternion wxyz body->world
``omega``          (T, 3)       body angular rate, rad/s
``thrust``         (T,)         collective thrust applied from this sample on, N  } one of
``rotor_thrust``   (T, 4)       per-rotor thrust, N                               } these
``throttle``       (T,)         normalized collective command in [0, 1]          } three
``mass``           ()           vehicle mass, kg
``accel``          (T, 3)       optional: body specific force (IMU), m/s^2
``d_true``         (T, 3)       optional: true disturbance acceleration, m/s^2 world
``p_ref``          (T, 3)       optional: position reference, m world
``voltage``        (T,)         optional: battery voltage, V
``valid``          (T,)         optional: False marks a sample as missing (default: all True)
``event_t``        (E,)         optional: event times, s
``event_name``     (E,)         optional: event names (unicode strings)
``vehicle``        ()           optional: vehicle parameters, JSON of ``QuadParams.to_dict()``
``vehicle_file``   ()           optional: path of a vehicle TOML (the parameters referenced)
``source``         ()           optional: where the log came from (free text)
``in_air``         (T,)         optional: True where the vehicle flew (land detector or test)
``provenance``     ()           optional: JSON: format, file, signals, native rates, in-air
``format``         ()           ``"metacal-flightlog"`` (absent in version-1 files)
``version``        ()           ``2`` (absent in version-1 files)
=================  ===========  ===========================================================

Other keys (a simulator's ``x_true``, ``d_hat``, ...) are allowed and ignored by the reader.

Version 1 (the first flight-log format: ``t, p, v, q, omega, thrust | rotor_thrust, mass,
[accel], [d_true]`` on a uniform grid, no ``format`` key) is read unchanged.

Reading (:func:`load_flight_log`) always returns a log on a *uniform* grid:

- if ``t`` is uniform (steps within 1e-6 relative) the arrays are kept as they are;
- otherwise the log is resampled to ``rate`` (default: :func:`nominal_rate`) on
  ``t0 + k / rate`` by :func:`~metacal.formats.resampling.resample_signal`: vectors
  (``p, v, omega, accel, d_true, p_ref``) linearly, quaternions by SLERP, inputs (``thrust,
  rotor_thrust, throttle, voltage``) by zero-order hold (the last command at or before the
  grid time), each averaged over the grid step instead when its source is faster than the
  grid (anti-aliasing); ``in_air`` by the nearest earlier source sample;
- a *gap* is a step of the source longer than ``GAP_FACTOR`` times its median step: grid
  samples inside a gap are invalid (not a rejected log);
- ``valid`` (T,) is the stored mask, on the grid, and False wherever a measured signal
  (``p, v, q, omega``) is non-finite; the measured signals of invalid samples are set to NaN,
  the estimators' missing-sample convention.

Multi-rate sources (an importer's topics) are merged on one grid by :func:`merge_sources`
with the same methods. Plausibility checks (:func:`plausibility`) catch wrong units and
quaternion order with a one-line hint; the reader refuses an implausible log unless
``check=False`` (the command-line flag ``--no-checks``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.formats import inair
from metacal.formats.logdata import FlightLog as FlightLog

# the checks, labels and resampling live in their own modules; their names are importable
# from here too (this module is the flight-log format's one entry point)
from metacal.formats.loglabels import REFERENCE_CUTOFF_HZ as REFERENCE_CUTOFF_HZ
from metacal.formats.loglabels import REFERENCE_ORDER as REFERENCE_ORDER
from metacal.formats.loglabels import REFERENCES as REFERENCES
from metacal.formats.loglabels import disturbance_measurement as disturbance_measurement
from metacal.formats.loglabels import log_params as log_params
from metacal.formats.loglabels import plausibility
from metacal.formats.loglabels import reference_disturbance as reference_disturbance
from metacal.formats.loglabels import scoring_reference as scoring_reference
from metacal.formats.resampling import (
    GAP_FACTOR,
    median_step,
    nominal_rate,
    resample_signal,
    uniform_grid,
)
from metacal.formats.resampling import resample as resample
from metacal.io import read_npz, save_npz

FLIGHTLOG_FORMAT = "metacal-flightlog"
FLIGHTLOG_VERSION = 2

VECTOR_KEYS = {"p": 3, "v": 3, "omega": 3, "accel": 3, "d_true": 3, "p_ref": 3}
QUAT_KEYS = {"q": 4}
INPUT_KEYS = {"thrust": 0, "rotor_thrust": 4, "throttle": 0, "voltage": 0}
MEASURED = ("p", "v", "q", "omega")          # a sample missing one of these is invalid
THRUST_KEYS = ("thrust", "rotor_thrust", "throttle")
_META_KEYS = ("mass", "vehicle", "vehicle_file", "source", "format", "version", "valid",
              "event_t", "event_name", "t", "in_air", "provenance")


def _shape(key: str, T: int) -> tuple:
    n = {**VECTOR_KEYS, **QUAT_KEYS, **INPUT_KEYS}[key]
    return (T, n) if n else (T,)


# ----------------------------------------------------------------------------- resampling
def method_of(key: str) -> str:
    """The resampling method of a flight-log key (module docstring)."""
    if key in QUAT_KEYS:
        return "slerp"
    if key in INPUT_KEYS:
        return "hold"
    return "linear"


def merge_sources(sources: dict[str, tuple[np.ndarray, dict]], rate: float,
                  t_start: float | None = None, t_end: float | None = None
                  ) -> tuple[np.ndarray, dict, dict, dict]:
    """Merge multi-rate sources onto one uniform grid.

    sources: name -> (t (N,) s, {key: (N, ...) array}); each key is resampled with
    :func:`method_of` against its own source's time stamps and gaps. The grid runs from the
    latest source start to the earliest source end (or ``t_start``/``t_end``) at ``rate`` Hz.
    Returns (t_grid (M,), arrays {key: (M, ...)}, covered {key: (M,) bool}, methods {key:
    the resampling method used}).
    """
    starts = [float(np.nanmin(t)) for t, _ in sources.values()]
    ends = [float(np.nanmax(t)) for t, _ in sources.values()]
    t0 = max(starts) if t_start is None else t_start
    t1 = min(ends) if t_end is None else t_end
    grid = uniform_grid(t0, t1, rate)
    arrays, covered, methods = {}, {}, {}
    for t, arrs in sources.values():
        order = np.argsort(t, kind="stable")
        t = np.asarray(t, dtype=float)[order]
        keep = np.concatenate([[True], np.diff(t) > 0])       # drop repeated time stamps
        for key, x in arrs.items():
            x = np.asarray(x, dtype=float)[order][keep]
            arrays[key], covered[key], methods[key] = resample_signal(t[keep], x, grid,
                                                                      method_of(key))
    return grid, arrays, covered, methods


def save_flight_log(path: str | Path, arrays: dict) -> None:
    """Write a flight log (atomic). ``arrays`` under the schema's keys; ``t`` may be
    non-uniform and ``valid`` may mark missing samples; ``vehicle`` and ``provenance`` may be
    dicts (stored as JSON). Adds ``format`` and ``version``; validates shapes first."""
    out = {}
    for key, val in arrays.items():
        if key in ("vehicle", "provenance") and isinstance(val, dict):
            val = json.dumps(val)
        out[key] = np.asarray(val)
    _validate(out, str(path))
    out["format"] = np.array(FLIGHTLOG_FORMAT)
    out["version"] = np.array(FLIGHTLOG_VERSION)
    save_npz(path, **out)


def _validate(log: dict, where: str) -> int:
    missing = [k for k in ("t", *MEASURED, "mass") if k not in log]
    if not any(k in log for k in THRUST_KEYS):
        missing.append("thrust, rotor_thrust or throttle")
    if missing:
        raise MetacalError(f"{where}: missing key(s): {', '.join(missing)}")
    t = log["t"]
    if t.ndim != 1 or t.shape[0] < 2:
        raise MetacalError(f"{where}: 't' must be a 1-D array of at least 2 samples")
    T = t.shape[0]
    for key in (*VECTOR_KEYS, *QUAT_KEYS, *INPUT_KEYS):
        if key in log:
            if log[key].dtype.kind not in "fiu":
                raise MetacalError(f"{where}: '{key}' must be a real numeric array, "
                                   f"got dtype {log[key].dtype}")
            if log[key].shape != _shape(key, T):
                raise MetacalError(f"{where}: '{key}' has shape {log[key].shape}, "
                                   f"expected {_shape(key, T)}")
    if t.dtype.kind not in "fiu" or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise MetacalError(f"{where}: 't' must be finite and strictly increasing (s)")
    for key in MEASURED:
        if not np.isfinite(log[key]).any():
            raise MetacalError(f"{where}: '{key}' has no finite sample")
    given = [k for k in THRUST_KEYS if k in log]
    if not any(np.isfinite(log[k]).any() for k in given):
        raise MetacalError(f"{where}: no finite thrust sample in {', '.join(given)}")
    for key in ("valid", "in_air"):
        if key in log and log[key].shape != (T,):
            raise MetacalError(f"{where}: '{key}' has shape {log[key].shape}, expected {(T,)}")
    mass = np.ravel(log["mass"])
    if mass.size < 1 or mass.dtype.kind not in "fiu" or not float(mass[0]) > 0 \
            or not np.isfinite(mass[0]):
        raise MetacalError(f"{where}: 'mass' must be a positive number (kg)")
    if ("event_t" in log) != ("event_name" in log) or (
            "event_t" in log and log["event_t"].shape != log["event_name"].shape):
        raise MetacalError(f"{where}: 'event_t' and 'event_name' must come together, same shape")
    return T


def read_arrays(path: str | Path) -> dict:
    """The raw arrays of a flight-log file (no resampling), validated; no pickled objects."""
    path = Path(path)
    log = read_npz(path, "flight log")
    if "format" in log and str(log["format"]) != FLIGHTLOG_FORMAT:
        raise MetacalError(f"{path}: not a metacal flight log (format {log['format']})")
    v = log.get("version")
    if v is not None and (v.shape != () or v.dtype.kind not in "iu"):
        raise MetacalError(f"{path}: 'version' must be an integer scalar, got "
                           f"{v.dtype.str} shape {v.shape}")
    version = int(v) if "format" in log and v is not None else 1
    if version not in (1, FLIGHTLOG_VERSION):
        raise MetacalError(f"{path}: flight-log version {version} unsupported "
                           f"(expected 1 or {FLIGHTLOG_VERSION})")
    log.pop("format", None)
    log.pop("version", None)
    _validate(log, str(path))
    log["_version"] = version
    return log


def _json_object(raw: Mapping, key: str, where: str) -> dict | None:
    """The JSON object stored under ``key`` (None when absent); anything else is a one-line
    error."""
    if key not in raw:
        return None
    try:
        value = json.loads(str(raw[key]))
    except json.JSONDecodeError:
        raise MetacalError(f"{where}: {key!r} is not valid JSON") from None
    if not isinstance(value, dict):
        raise MetacalError(f"{where}: {key!r} must be a JSON object")
    return value


def load_flight_log(path: str | Path, *, rate: float | None = None, check: bool = True
                    ) -> FlightLog:
    """Read a flight log onto a uniform grid (module docstring).

    rate: resampling rate (Hz); default keeps a uniform log as it is and resamples a
    non-uniform one at :func:`nominal_rate`. check: run :func:`plausibility` and raise a
    one-line :class:`MetacalError` with a hint on the first failed check.
    """
    raw = read_arrays(path)
    version = raw.pop("_version")
    where = str(path)
    t = raw["t"].astype(float)
    steps = np.diff(t)
    uniform = np.ptp(steps) <= 1e-6 * steps.mean()
    sig_keys = [k for k in (*VECTOR_KEYS, *QUAT_KEYS, *INPUT_KEYS) if k in raw]
    for k in sig_keys:
        if raw[k].dtype.kind != "f":
            raw[k] = raw[k].astype(float)
    stored_valid = (np.asarray(raw["valid"], dtype=bool) if "valid" in raw
                    else np.ones(t.shape[0], dtype=bool))
    info = {"version": version, "source_samples": int(t.shape[0]),
            "source_median_step": float(np.median(steps)),
            "source_max_step": float(steps.max())}
    if uniform and (rate is None or abs(rate * steps.mean() - 1) < 1e-6):
        arrays = {k: raw[k] for k in sig_keys}
        arrays["t"] = t
        valid = stored_valid.copy()
        info["resampled"] = False
    else:
        rate = rate or nominal_rate(t)
        grid = uniform_grid(t[0], t[-1], rate)
        arrays = {"t": grid}
        valid = np.ones(grid.shape[0], dtype=bool)
        max_gap = GAP_FACTOR * median_step(t)
        methods = {}
        for k in sig_keys:
            x = raw[k].copy()
            if k in MEASURED or k not in INPUT_KEYS:
                x[~stored_valid] = np.nan       # stored-invalid rows do not interpolate
            arrays[k], ok, methods[k] = resample_signal(t, x, grid, method_of(k), max_gap)
            if k in MEASURED:
                valid &= ok
        info["methods"] = methods
        # a grid sample whose nearest source row was marked invalid stays invalid
        near = np.clip(np.searchsorted(t, grid), 0, t.shape[0] - 1)
        valid &= stored_valid[near]
        if "in_air" in raw:
            before = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, t.shape[0] - 1)
            raw["in_air"] = np.asarray(raw["in_air"], dtype=bool)[before]
        info["resampled"] = True
        info["rate"] = float(rate)
    meas = np.ones(arrays["t"].shape[0], dtype=bool)
    for k in MEASURED:
        meas &= np.isfinite(arrays[k]).all(axis=1)
    valid &= meas
    for k in (*MEASURED, "accel"):
        if k in arrays:
            arrays[k] = np.where(valid[:, None], arrays[k], np.nan)
    if not valid.any():
        raise MetacalError(f"{where}: no valid sample (every row misses p, v, q or omega)")
    if "q" in arrays:
        qn = np.linalg.norm(arrays["q"][valid], axis=1)
        if np.max(np.abs(qn - 1)) > 1e-3:
            raise MetacalError(f"{where}: 'q' must be unit quaternions [w, x, y, z]")
    dt = float(np.mean(np.diff(arrays["t"])))
    info["dt"] = dt
    info["invalid_samples"] = int((~valid).sum())
    info["gaps"] = [list(g) for g in gaps_of(arrays["t"], valid)]
    vehicle = _json_object(raw, "vehicle", where)
    events = []
    if "event_t" in raw:
        events = [(float(a), str(b)) for a, b in zip(raw["event_t"], raw["event_name"])]
    provenance = _json_object(raw, "provenance", where) or {}
    in_air = np.asarray(raw["in_air"], dtype=bool) if "in_air" in raw else None
    log = FlightLog(arrays, valid, dt, float(np.ravel(raw["mass"])[0]), vehicle,
                    str(raw["vehicle_file"]) if "vehicle_file" in raw else None, events,
                    info, where, in_air, provenance)
    if check:
        problems = plausibility(log)
        if problems:
            raise MetacalError(f"{where}: {problems[0]} (pass --no-checks to override)")
    return log


def gaps_of(t: np.ndarray, valid: np.ndarray) -> list[tuple[float, float]]:
    """Runs of invalid samples as [(t_first, t_last)] (s)."""
    out = []
    bad = ~np.asarray(valid, dtype=bool)
    k = 0
    while k < bad.shape[0]:
        if bad[k]:
            j = k
            while j + 1 < bad.shape[0] and bad[j + 1]:
                j += 1
            out.append((float(t[k]), float(t[j])))
            k = j + 1
        else:
            k += 1
    return out


def summary(log: FlightLog) -> dict:
    """Duration, rates, gaps, ranges and plausibility of a log (for ``metacal log info``)."""
    v = log.valid
    ranges = {}
    for k in ("p", "v", "omega", "accel", "thrust", "throttle", "voltage", "d_true"):
        if k in log:
            x = log[k][v]
            x = x[np.all(np.isfinite(x.reshape(x.shape[0], -1)), axis=1)]
            if x.size:
                ranges[k] = [float(np.min(x)), float(np.max(x))]
    if "rotor_thrust" in log:
        ranges["rotor_thrust"] = [float(np.nanmin(log["rotor_thrust"])),
                                  float(np.nanmax(log["rotor_thrust"]))]
    thrust = [k for k in THRUST_KEYS if k in log]
    in_air, in_air_source = log.in_air_detected()
    prov = log.provenance
    return {"path": log.path, "source": prov.get("format"), "file": prov.get("file"),
            "signals": prov.get("signals", {}),
            "in_air_s": inair.seconds(log.t, in_air & v), "in_air_source": in_air_source,
            "methods": log.info.get("methods", {}), "version": log.info.get("version"),
            "duration_s": float(log.t[-1] - log.t[0]), "samples": log.samples,
            "rate_hz": 1.0 / log.dt, "resampled": log.info.get("resampled", False),
            "source_samples": log.info.get("source_samples"),
            "source_median_step_s": log.info.get("source_median_step"),
            "source_max_step_s": log.info.get("source_max_step"),
            "invalid_samples": int((~v).sum()), "gaps": log.info.get("gaps", []),
            "mass_kg": log.mass, "thrust_signal": thrust[0] if thrust else None,
            "accel": log.has_accel, "d_true": "d_true" in log, "p_ref": "p_ref" in log,
            "vehicle": "embedded" if log.vehicle else (log.vehicle_file or None),
            "events": len(log.events), "ranges": ranges, "plausibility": plausibility(log)}
