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
``format``         ()           ``"metacal-flightlog"`` (absent in version-1 files)
``version``        ()           ``2`` (absent in version-1 files)
=================  ===========  ===========================================================

Other keys (a simulator's ``x_true``, ``d_hat``, ...) are allowed and ignored by the reader.

Version 1 (the first flight-log format: ``t, p, v, q, omega, thrust | rotor_thrust, mass,
[accel], [d_true]`` on a uniform grid, no ``format`` key) is read unchanged.

Reading (:func:`load_flight_log`) always returns a log on a *uniform* grid:

- if ``t`` is uniform (steps within 1e-6 relative) the arrays are kept as they are;
- otherwise the log is resampled to ``rate`` (default: :func:`nominal_rate`) on
  ``t0 + k / rate``: vectors (``p, v, omega, accel, d_true, p_ref``) linearly, quaternions
  by SLERP, inputs (``thrust, rotor_thrust, throttle, voltage``) by zero-order hold (the
  last command at or before the grid time);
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
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.io import save_npz
from metacal.symbolic import dmeas
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import GRAVITY, QuadParams

FLIGHTLOG_FORMAT = "metacal-flightlog"
FLIGHTLOG_VERSION = 2
GAP_FACTOR = 2.5          # a source step longer than this many median steps is a gap

VECTOR_KEYS = {"p": 3, "v": 3, "omega": 3, "accel": 3, "d_true": 3, "p_ref": 3}
QUAT_KEYS = {"q": 4}
INPUT_KEYS = {"thrust": 0, "rotor_thrust": 4, "throttle": 0, "voltage": 0}
MEASURED = ("p", "v", "q", "omega")          # a sample missing one of these is invalid
THRUST_KEYS = ("thrust", "rotor_thrust", "throttle")
_META_KEYS = ("mass", "vehicle", "vehicle_file", "source", "format", "version", "valid",
              "event_t", "event_name", "t")


def _shape(key: str, T: int) -> tuple:
    n = {**VECTOR_KEYS, **QUAT_KEYS, **INPUT_KEYS}[key]
    return (T, n) if n else (T,)


# ----------------------------------------------------------------------------- resampling
def median_step(t: np.ndarray) -> float:
    """Median sample step of an increasing time array (s)."""
    return float(np.median(np.diff(t)))


def resample(t_src: np.ndarray, x: np.ndarray, t_grid: np.ndarray, method: str,
             max_gap: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Resample ``x`` (N, ...) given at increasing ``t_src`` (N,) onto ``t_grid`` (M,).

    method: ``"linear"`` (per component), ``"slerp"`` (wxyz quaternions, (N, 4)) or
    ``"hold"`` (zero-order hold: the last source value at or before the grid time).
    A grid time is covered (second output, (M,) bool) when it lies inside the source span
    (for ``hold``: at or after the first source time) and the source step around it is at
    most ``max_gap`` s (default ``GAP_FACTOR`` times the median step); uncovered samples get
    NaN. Non-finite source rows are dropped first (they become gaps).
    """
    t_src = np.asarray(t_src, dtype=float)
    x = np.asarray(x, dtype=float)
    rows = np.isfinite(x.reshape(x.shape[0], -1)).all(axis=1) & np.isfinite(t_src)
    t_src, x = t_src[rows], x[rows]
    out = np.full((t_grid.shape[0],) + x.shape[1:], np.nan)
    if t_src.shape[0] < 2:
        return out, np.zeros(t_grid.shape[0], dtype=bool)
    if max_gap is None:
        max_gap = GAP_FACTOR * median_step(t_src)
    eps = 1e-6 * median_step(t_src)       # a grid time this close to a source time is on it
    i = np.searchsorted(t_src, t_grid + eps, side="right") - 1  # last source index <= t
    if method == "hold":
        ok = i >= 0
        ic = np.clip(i, 0, t_src.shape[0] - 1)
        nxt = np.minimum(ic + 1, t_src.shape[0] - 1)
        step = np.where(nxt > ic, t_src[nxt] - t_src[ic], t_grid - t_src[ic])
        ok &= (step <= max_gap + eps) & (t_grid - t_src[ic] <= max_gap)
        out[ok] = x[ic[ok]]
        return out, ok
    ok = (i >= 0) & (t_grid <= t_src[-1] + eps)
    i0 = np.clip(i, 0, t_src.shape[0] - 2)
    t0, t1 = t_src[i0], t_src[i0 + 1]
    ok &= ((t1 - t0) <= max_gap) | (np.abs(t_grid - t0) <= eps) | (np.abs(t_grid - t1) <= eps)
    s = np.clip((t_grid - t0) / (t1 - t0), 0.0, 1.0)
    if method == "linear":
        sb = s.reshape((-1,) + (1,) * (x.ndim - 1))
        val = x[i0] + sb * (x[i0 + 1] - x[i0])
    elif method == "slerp":
        val = rot.quat_slerp(x[i0], x[i0 + 1], s)
    else:
        raise MetacalError(f"unknown resampling method {method!r}")
    out[ok] = val[ok]
    return out, ok


def method_of(key: str) -> str:
    """The resampling method of a flight-log key (module docstring)."""
    if key in QUAT_KEYS:
        return "slerp"
    if key in INPUT_KEYS:
        return "hold"
    return "linear"


def nominal_rate(t: np.ndarray) -> float:
    """The sample rate (Hz) of a jittered source: 1 / the mean of the steps that are not
    gaps (a jitter telescopes out of the mean, a median would keep it), rounded to a whole
    Hz when within 0.5 % of one."""
    steps = np.diff(np.asarray(t, dtype=float))
    rate = 1.0 / float(np.mean(steps[steps <= GAP_FACTOR * np.median(steps)]))
    whole = round(rate)
    return float(whole) if whole >= 1 and abs(rate / whole - 1) < 5e-3 else rate


def uniform_grid(t_start: float, t_end: float, rate: float) -> np.ndarray:
    """``t_start + k / rate`` for all k with the time at most ``t_end`` (s)."""
    if not (rate > 0 and np.isfinite(rate)):
        raise MetacalError(f"resampling rate must be a positive number (Hz), got {rate}")
    n = int(np.floor((t_end - t_start) * rate + 1e-9)) + 1
    if n < 2:
        raise MetacalError("the log spans less than two samples at the resampling rate")
    if n > 10_000_000:
        raise MetacalError(f"{n} samples at {rate} Hz: too many (check the rate and t units)")
    return t_start + np.arange(n) / rate


def merge_sources(sources: dict[str, tuple[np.ndarray, dict]], rate: float,
                  t_start: float | None = None, t_end: float | None = None
                  ) -> tuple[np.ndarray, dict, np.ndarray]:
    """Merge multi-rate sources onto one uniform grid.

    sources: name -> (t (N,) s, {key: (N, ...) array}); each key is resampled with
    :func:`method_of` against its own source's time stamps and gaps. The grid runs from the
    latest source start to the earliest source end (or ``t_start``/``t_end``) at ``rate`` Hz.
    Returns (t_grid (M,), arrays {key: (M, ...)}, covered {key: (M,) bool}).
    """
    starts = [float(np.nanmin(t)) for t, _ in sources.values()]
    ends = [float(np.nanmax(t)) for t, _ in sources.values()]
    t0 = max(starts) if t_start is None else t_start
    t1 = min(ends) if t_end is None else t_end
    grid = uniform_grid(t0, t1, rate)
    arrays, covered = {}, {}
    for t, arrs in sources.values():
        order = np.argsort(t, kind="stable")
        t = np.asarray(t, dtype=float)[order]
        keep = np.concatenate([[True], np.diff(t) > 0])       # drop repeated time stamps
        for key, x in arrs.items():
            x = np.asarray(x, dtype=float)[order][keep]
            arrays[key], covered[key] = resample(t[keep], x, grid, method_of(key))
    return grid, arrays, covered


# ----------------------------------------------------------------------------- the log
@dataclass
class FlightLog:
    """A loaded flight log on a uniform grid (module docstring).

    ``arrays`` holds the per-sample arrays under the schema's keys (``t`` included);
    ``valid`` (T,) bool; ``dt`` the sample time (s); ``mass`` (kg); ``vehicle`` the embedded
    vehicle parameters (dict) or None; ``vehicle_file`` a referenced vehicle TOML or None;
    ``events`` [(t s, name)]; ``info`` what the reader did (version, resampling, gaps).
    """

    arrays: dict
    valid: np.ndarray
    dt: float
    mass: float
    vehicle: dict | None = None
    vehicle_file: str | None = None
    events: list = field(default_factory=list)
    info: dict = field(default_factory=dict)
    path: str = ""

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    def __contains__(self, key: str) -> bool:
        return key in self.arrays

    def get(self, key: str, default=None):
        return self.arrays.get(key, default)

    @property
    def t(self) -> np.ndarray:
        return self.arrays["t"]

    @property
    def samples(self) -> int:
        return int(self.arrays["t"].shape[0])

    @property
    def has_accel(self) -> bool:
        """True when more than half the samples have a finite accelerometer reading."""
        return "accel" in self.arrays and bool(np.isfinite(self.arrays["accel"]).all(1).mean()
                                               > 0.5)

    def collective_thrust(self) -> np.ndarray:
        """(T,) collective thrust applied from each sample on, N (``thrust`` or the sum of
        ``rotor_thrust``); a log with only ``throttle`` needs :func:`apply_thrust_map`."""
        if "thrust" in self.arrays:
            return self.arrays["thrust"]
        if "rotor_thrust" in self.arrays:
            return self.arrays["rotor_thrust"].sum(axis=1)
        raise MetacalError(f"{self.path or 'log'}: has throttle but no thrust in N; run "
                           "`metacal calibrate` and pass the calibrated vehicle")

    def rotor_thrust(self) -> np.ndarray:
        """(T, 4) per-rotor thrust, N (``thrust / 4`` per rotor when only the collective)."""
        if "rotor_thrust" in self.arrays:
            return self.arrays["rotor_thrust"]
        return np.repeat(self.collective_thrust()[:, None] / 4, 4, axis=1)

    def to_arrays(self) -> dict:
        """The arrays to write back (:func:`save_flight_log`), valid mask included."""
        out = dict(self.arrays)
        out["valid"] = self.valid
        out["mass"] = np.array(self.mass)
        if self.vehicle is not None:
            out["vehicle"] = self.vehicle
        if self.vehicle_file is not None:
            out["vehicle_file"] = self.vehicle_file
        if self.events:
            out["event_t"] = np.array([e[0] for e in self.events], dtype=float)
            out["event_name"] = np.array([e[1] for e in self.events], dtype=str)
        return out


def save_flight_log(path: str | Path, arrays: dict) -> None:
    """Write a flight log (atomic). ``arrays`` under the schema's keys; ``t`` may be
    non-uniform and ``valid`` may mark missing samples; ``vehicle`` may be a dict (stored as
    JSON). Adds ``format`` and ``version``; validates shapes first."""
    out = {}
    for key, val in arrays.items():
        if key == "vehicle" and isinstance(val, dict):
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
    if "valid" in log and log["valid"].shape != (T,):
        raise MetacalError(f"{where}: 'valid' has shape {log['valid'].shape}, expected {(T,)}")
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
    if not path.is_file():
        raise MetacalError(f"flight log not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            log = {k: np.asarray(data[k]) for k in data.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise MetacalError(f"{path}: not a readable .npz flight log ({type(exc).__name__})"
                           ) from None
    if "format" in log and str(log["format"]) != FLIGHTLOG_FORMAT:
        raise MetacalError(f"{path}: not a metacal flight log (format {log['format']})")
    version = int(log["version"]) if "format" in log and "version" in log else 1
    if version not in (1, FLIGHTLOG_VERSION):
        raise MetacalError(f"{path}: flight-log version {version} unsupported "
                           f"(expected 1 or {FLIGHTLOG_VERSION})")
    log.pop("format", None)
    log.pop("version", None)
    _validate(log, str(path))
    log["_version"] = version
    return log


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
        for k in sig_keys:
            x = raw[k].copy()
            if k in MEASURED or k not in INPUT_KEYS:
                x[~stored_valid] = np.nan       # stored-invalid rows do not interpolate
            arrays[k], ok = resample(t, x, grid, method_of(k), max_gap)
            if k in MEASURED:
                valid &= ok
        # a grid sample whose nearest source row was marked invalid stays invalid
        near = np.clip(np.searchsorted(t, grid), 0, t.shape[0] - 1)
        valid &= stored_valid[near]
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
    vehicle = None
    if "vehicle" in raw:
        try:
            vehicle = json.loads(str(raw["vehicle"]))
        except json.JSONDecodeError:
            raise MetacalError(f"{where}: 'vehicle' is not valid JSON") from None
        if not isinstance(vehicle, dict):
            raise MetacalError(f"{where}: 'vehicle' must be a JSON object")
    events = []
    if "event_t" in raw:
        events = [(float(a), str(b)) for a, b in zip(raw["event_t"], raw["event_name"])]
    log = FlightLog(arrays, valid, dt, float(np.ravel(raw["mass"])[0]), vehicle,
                    str(raw["vehicle_file"]) if "vehicle_file" in raw else None, events,
                    info, where)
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


# ----------------------------------------------------------------------------- checks
def _quat_kinematic_error(q: np.ndarray, omega: np.ndarray, dt: float) -> float:
    """Median |omega from consecutive quaternions - logged omega| (rad/s)."""
    dq = rot.quat_multiply(rot.quat_conjugate(q[:-1]), q[1:])
    dq = dq * np.where(dq[:, :1] < 0, -1.0, 1.0)
    w_q = 2 * dq[:, 1:] / dt
    w_m = 0.5 * (omega[:-1] + omega[1:])
    err = np.linalg.norm(w_q - w_m, axis=1)
    return float(np.nanmedian(err))


def plausibility(log: FlightLog) -> list[str]:
    """Unit and convention checks; each failed check is one line with a hint (empty: all
    pass). Checks: sample time in [0.5 ms, 0.5 s] (else ``t`` in ms or us); median collective
    thrust within [0.3, 3] m g (gram-force or normalized throttle otherwise); median |accel|
    within [0.3, 3] g (accel in g otherwise); quaternion order from the gravity direction
    (the world thrust or specific-force direction must point up, z of R e3 > 0.5 on average)
    and from the kinematics (consecutive quaternions must agree with ``omega``)."""
    out = []
    dt, v = log.dt, log.valid
    if dt > 0.5:
        unit = "us" if dt > 500 else "ms"
        out.append(f"sample time {dt:g} s is implausible: 't' looks like {unit}; store seconds")
    elif dt < 5e-4:
        out.append(f"sample time {dt:g} s is implausible (< 0.5 ms): check the units of 't'")
    mg = log.mass * GRAVITY
    if "thrust" in log or "rotor_thrust" in log:
        thr = log.collective_thrust()[v]
        thr = thr[np.isfinite(thr)]
        med = float(np.median(thr)) if thr.size else np.nan
        if thr.size and not 0.3 * mg <= med <= 3 * mg:
            if 30 <= med / mg <= 300:
                hint = "thrust looks like gram-force; store newtons (x 0.00981)"
            elif med <= 1.5 and np.max(thr) <= 1.0 + 1e-9:
                hint = "thrust looks like a normalized throttle; store it as 'throttle'"
            else:
                hint = "check the thrust units (N) and the mass (kg)"
            out.append(f"median thrust {med:.4g} N vs m g = {mg:.4g} N: {hint}")
    if "throttle" in log:
        thr = log["throttle"][v]
        if thr.size and (np.nanmin(thr) < -1e-6 or np.nanmax(thr) > 1 + 1e-6):
            out.append("'throttle' outside [0, 1]: store a normalized command")
    if log.has_accel:
        a = log["accel"][v]
        a = a[np.isfinite(a).all(1)]
        med = float(np.median(np.linalg.norm(a, axis=1)))
        if not 0.3 * GRAVITY <= med <= 3 * GRAVITY:
            hint = ("accel looks like g units; store m/s^2 (x 9.81)" if 0.3 <= med <= 3
                    else "check the accel units (m/s^2 specific force)")
            out.append(f"median |accel| {med:.4g} m/s^2 vs g: {hint}")
    q = log["q"]
    up = _up_z(log, q)
    up_alt = _up_z(log, q[:, [3, 0, 1, 2]])
    kin = kin_alt = np.nan
    if "omega" in log and np.nanstd(log["omega"][v]) > 0.05:
        kin = _quat_kinematic_error(q, log["omega"], dt)
        kin_alt = _quat_kinematic_error(q[:, [3, 0, 1, 2]], log["omega"], dt)
    hint = "'q' looks like [x, y, z, w] order; store [w, x, y, z]"
    if np.isfinite(up) and up < 0.5:
        if np.isfinite(up_alt) and up_alt > 0.5:
            out.append(f"gravity direction: the up-component of the thrust axis is {up:.2f}: "
                       + hint)
        else:
            out.append(f"gravity direction: the up-component of the thrust axis is {up:.2f}: "
                       "check the frames (world ENU, body FLU)")
    elif np.isfinite(kin) and kin > 0.3 and kin_alt < 0.3 * kin:
        out.append(f"quaternion rates disagree with omega by {kin:.2f} rad/s: " + hint)
    return out


def _up_z(log: FlightLog, q: np.ndarray) -> float:
    """Mean world z of the thrust axis R e3 (or of the unit specific force with accel)."""
    v = log.valid
    qv = q[v]
    qv = qv / np.linalg.norm(qv, axis=1, keepdims=True)
    if log.has_accel:
        a = log["accel"][v]
        ok = np.isfinite(a).all(1)
        f = rot.rotate(qv[ok], a[ok])
        n = np.linalg.norm(f, axis=1)
        return float(np.mean(f[:, 2] / np.maximum(n, 1e-9))) if ok.any() else np.nan
    R = rot.rotation_matrix_from_quaternion_wxyz(qv)
    return float(np.mean(R[:, 2, 2]))


# ----------------------------------------------------------------------------- labels
def log_params(log: FlightLog) -> QuadParams:
    """The nominal vehicle of ``log``: its embedded parameters, else the default vehicle with
    the log's mass (no nominal drag)."""
    if log.vehicle is not None:
        return QuadParams.from_dict(log.vehicle)
    return QuadParams(mass=log.mass)


def disturbance_measurement(log: FlightLog, track: str | None = None,
                            thrust: np.ndarray | None = None,
                            params: QuadParams | None = None) -> np.ndarray:
    """(T, 3) measured disturbance acceleration ``d_meas`` (m/s^2 world) by
    :mod:`metacal.symbolic.dmeas`: from the accelerometer on the ``imu`` track, from the
    velocity difference on the ``velocity`` track (default: ``imu`` when the log has accel).
    ``thrust`` (T,) N overrides the log's collective thrust (e.g. calibrated from throttle);
    ``params`` the nominal vehicle (default :func:`log_params`), whose nominal drag is part of
    the model, not of ``d``. Row 0 (velocity track) and invalid rows are NaN."""
    params = log_params(log) if params is None else params.replace(mass=log.mass)
    track = track or ("imu" if log.has_accel else "velocity")
    T = log.samples
    thr = log.collective_thrust() if thrust is None else np.asarray(thrust, dtype=float)
    out = np.full((T, 3), np.nan)
    if track == "imu":
        # the thrust applied over [t_{k-1}, t_k) acts at t_k
        thr_prev = np.concatenate([[np.nan], thr[:-1]])
        out = dmeas.from_imu(log["q"], log["accel"], thr_prev, params, log["v"])
    else:
        out[1:] = dmeas.from_velocity(log["v"][:-1], log["v"][1:], log["q"][:-1], thr[:-1],
                                      params, log.dt)
    out[~log.valid] = np.nan
    return out


REFERENCE_CUTOFF_HZ = 3.0
REFERENCE_ORDER = 2


def reference_disturbance(d_meas: np.ndarray, dt: float, cutoff: float = REFERENCE_CUTOFF_HZ
                          ) -> np.ndarray:
    """``d_ref`` (T, 3): the zero-phase low-pass of ``d_meas`` used to score logs without
    ``d_true``. Filter: Butterworth of order 2 at ``cutoff`` Hz applied forward and
    backward (``scipy.signal.filtfilt``, so order 4 in magnitude and no phase lag), over
    each run of finite samples separately (NaN elsewhere; runs shorter than 4 filter
    lengths are left NaN). Non-causal: for scoring and for training labels only."""
    from scipy import signal

    nyq = 0.5 / dt
    if not 0 < cutoff < nyq:
        raise MetacalError(f"reference cutoff {cutoff} Hz must be in (0, {nyq:g}) Hz")
    b, a = signal.butter(REFERENCE_ORDER, cutoff / nyq)
    out = np.full_like(d_meas, np.nan, dtype=float)
    ok = np.isfinite(d_meas).all(axis=1)
    pad = 3 * max(len(a), len(b))
    k = 0
    T = d_meas.shape[0]
    while k < T:
        if not ok[k]:
            k += 1
            continue
        j = k
        while j < T and ok[j]:
            j += 1
        if j - k > 4 * pad:
            out[k:j] = signal.filtfilt(b, a, d_meas[k:j], axis=0, padlen=pad)
        k = j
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
    return {"path": log.path, "version": log.info.get("version"),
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


REFERENCES = ("auto", "d_true", "d_ref")


def scoring_reference(log: FlightLog, kind: str = "auto",
                      cutoff: float = REFERENCE_CUTOFF_HZ) -> tuple[str, np.ndarray]:
    """The disturbance a log is scored against: ``(name, (T, 3) m/s^2 world)``.

    ``d_true`` when the log has it (``kind`` ``auto`` or ``d_true``), otherwise ``d_ref``:
    :func:`reference_disturbance` of :func:`disturbance_measurement` on the IMU track when
    the log has an accelerometer, else on the velocity track. Non-causal: never an
    estimator input. Invalid samples are NaN."""
    if kind not in REFERENCES:
        raise MetacalError(f"reference must be one of {REFERENCES}, got {kind!r}")
    if kind in ("auto", "d_true") and "d_true" in log:
        ref = np.where(log.valid[:, None], log["d_true"], np.nan)
        return "d_true", ref
    if kind == "d_true":
        raise MetacalError(f"{log.path}: no d_true in the log (use the reference d_ref)")
    return "d_ref", reference_disturbance(disturbance_measurement(log), log.dt, cutoff)
