"""The one import path every importer (ULog, CSV, DataFlash, rosbag) ends in.

An importer reads its file into :class:`Source` s (one per topic / message / column group:
time stamps in s and flight-log arrays already in frames ENU/FLU, wxyz, SI) and hands them
to :func:`build_log`, which

1. refuses a required signal whose source is slower than :data:`MIN_SOURCE_RATE` Hz (its
   steps could only be bridged by fabricating samples);
2. merges the sources on one uniform grid at ``rate`` Hz over the span all required sources
   cover (:func:`metacal.formats.flightlog.merge_sources`: interpolation, anti-alias
   filtering of faster sources, no sample bridged across a gap), trims the invalid samples
   at both ends and refuses more than :data:`MAX_SAMPLES` samples;
3. marks a sample valid when every required signal covers it;
4. stores the in-air mask: the flight controller's land detector when the importer found
   one, else the thrust test of :mod:`metacal.formats.inair`;
5. records the provenance (``provenance`` key, JSON): format, file, the topics and fields of
   every signal, their native rates and resampling methods, the in-air time and its source.

The importer's command then writes the log and reads it back with the plausibility checks
(:func:`check_hint` turns a failed check into a hint naming the setting that fixes it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.formats import flightlog as fl
from metacal.formats import inair
from metacal.formats.resampling import median_step

MIN_SOURCE_RATE = 2.0       # Hz: a required signal slower than this is refused
MAX_SAMPLES = 2_000_000     # output samples (11 h at 50 Hz)
REQUIRED = ("p", "v", "q", "omega")


@dataclass
class Source:
    """One topic of a file: ``t`` (N,) s, ``arrays`` {flight-log key: (N, ...)} and, per key,
    the fields it came from (for the provenance)."""

    name: str
    t: np.ndarray
    arrays: dict
    fields: dict = field(default_factory=dict)


def native_rate(t: np.ndarray) -> float:
    """1 / the median step of ``t`` (Hz); 0 for fewer than two samples."""
    t = np.asarray(t, dtype=float)
    t = t[np.isfinite(t)]
    if t.size < 2:
        return 0.0
    step = median_step(np.sort(t))
    return 1.0 / step if step > 0 else 0.0


def _hold_bool(t_src: np.ndarray, x: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The last source value at or before each grid time (False before the first)."""
    i = np.searchsorted(t_src, grid, side="right") - 1
    return np.where(i >= 0, np.asarray(x, dtype=bool)[np.clip(i, 0, None)], False)


def build_log(fmt: str, path: str | Path, sources: list[Source], rate: float, mass: float,
              command: tuple[str, ...] = ("throttle",),
              land: tuple[np.ndarray, np.ndarray, str] | None = None,
              events: list[tuple[float, str]] | None = None) -> dict:
    """Flight-log arrays for :func:`~metacal.formats.flightlog.save_flight_log` (module
    docstring). ``command``: the thrust keys of the sources (required, one at least);
    ``land``: (t s, in_air bool, source name) from the flight controller, or None;
    ``events``: [(t s, text)] on the sources' clock."""
    path = Path(path)
    if not (rate > 0 and np.isfinite(rate)):
        raise MetacalError(f"resampling rate must be a positive number (Hz), got {rate}")
    by_key = {k: s for s in sources for k in s.arrays}
    have_cmd = [k for k in command if k in by_key]
    missing = [k for k in REQUIRED if k not in by_key] + ([] if have_cmd else
                                                           [" or ".join(command)])
    if missing:
        raise MetacalError(f"{path}: no {', '.join(missing)} signal found")
    required = [k for k in (*REQUIRED, *have_cmd)]
    rates = {}
    for k in required:
        s = by_key[k]
        fin = np.isfinite(np.asarray(s.arrays[k], dtype=float).reshape(len(s.t), -1)).all(1)
        rates[k] = native_rate(np.asarray(s.t)[fin])
        if fin.sum() < 2:
            hint = (" (PX4 flags it invalid without a position fix: --keep-flagged imports it "
                    "anyway)" if fmt == "ulog" else "")
            raise MetacalError(f"{path}: {k} from {s.name} has {int(fin.sum())} valid "
                               f"sample(s) of {len(fin)}{hint}")
        if rates[k] < MIN_SOURCE_RATE:
            step = 1 / rates[k] if rates[k] else float("inf")
            unit = "looks like us" if step > 500 else "looks like ms"
            hint = (f" (if 't' is not in seconds: {check_hint(fmt, 'units.t', unit)})"
                    if fmt == "csv" else "")
            raise MetacalError(f"{path}: {k} from {s.name} has a median step of {step:.3g} s "
                               f"({rates[k]:.3g} Hz, below {MIN_SOURCE_RATE:g} Hz): too sparse "
                               f"to resample without fabricating samples{hint}")
    req_src = {id(by_key[k]): by_key[k] for k in required}.values()
    t_start = max(float(np.nanmin(s.t)) for s in req_src)
    t_end = min(float(np.nanmax(s.t)) for s in req_src)
    if t_end - t_start < 2.0 / rate:
        raise MetacalError(f"{path}: the required signals do not overlap in time")
    n = int(np.floor((t_end - t_start) * rate)) + 1
    if n > MAX_SAMPLES:
        raise MetacalError(f"{path}: {t_end - t_start:.4g} s at {rate:g} Hz would be {n} "
                           f"samples (more than {MAX_SAMPLES}): check the time stamps or lower "
                           "--rate")
    srcs = {s.name: (np.asarray(s.t, dtype=float), s.arrays) for s in sources}
    grid, arrays, covered, methods = fl.merge_sources(srcs, rate, t_start, t_end)
    valid = np.ones(grid.shape[0], dtype=bool)
    for k in required:
        valid &= covered[k] & np.isfinite(arrays[k].reshape(grid.shape[0], -1)).all(axis=1)
    if not valid.any():
        raise MetacalError(f"{path}: no sample where {', '.join(required)} are all valid")
    first, last = np.flatnonzero(valid)[[0, -1]]
    keep = slice(first, last + 1)
    grid, valid = grid[keep], valid[keep]
    if grid.shape[0] < 2:
        raise MetacalError(f"{path}: fewer than two valid samples")
    out = {"t": grid - grid[0], "mass": np.array(float(mass)), "valid": valid,
           "source": f"{fmt}:{path.name}"}
    for k, x in arrays.items():
        x = x[keep]
        if k in required or covered[k][keep].mean() > 0.5:
            out[k] = x
    thrust = out.get("thrust")
    if thrust is None and "rotor_thrust" in out:
        thrust = out["rotor_thrust"].sum(axis=1)
    detector, det_name = None, ""
    if land is not None:
        lt = np.asarray(land[0], dtype=float)
        order = np.argsort(lt, kind="stable")
        detector = _hold_bool(lt[order], np.asarray(land[1])[order], grid)
        det_name = land[2]
    acc_z = out["accel"][:, 2] if "accel" in out else None
    in_air, air_src = inair.detect_in_air(out["t"], out["p"][:, 2], thrust,
                                          out.get("throttle"), mass, acc_z, detector, det_name)
    out["in_air"] = in_air
    for k in have_cmd:
        out[k] = np.where(np.isfinite(out[k]), out[k], 0.0)
    signals = {}
    for s in sources:
        for k, x in s.arrays.items():
            if k in out:
                fin = np.isfinite(np.asarray(x, dtype=float).reshape(len(s.t), -1)).all(1)
                signals[k] = {"source": s.name, "fields": s.fields.get(k, k),
                              "rate_hz": round(native_rate(np.asarray(s.t)[fin]), 3),
                              "method": methods[k]}
    out["provenance"] = {
        "format": fmt, "file": str(path), "rate_hz": float(rate), "signals": signals,
        "in_air": {"source": air_src, "seconds": inair.seconds(out["t"], in_air & valid)},
        "trimmed_s": [float(grid[0] - t_start), float(t_end - grid[-1])]}
    if events:
        ev = [(a - grid[0], b) for a, b in events if grid[0] <= a <= grid[-1]]
        if ev:
            out["event_t"] = np.array([a for a, _ in ev], dtype=float)
            out["event_name"] = np.array([b for _, b in ev], dtype=str)
    return out


CSV_HINTS = {"units.omega": 'set [units] omega = "deg/s"',
             "units.accel": 'set [units] accel = "g"',
             "units.thrust": 'set [units] thrust = "gf"',
             "frames.quaternion": 'set [frames] quaternion = "xyzw"',
             "frames": 'set [frames] world = "NED" and body = "FRD" (or ENU/FLU)',
             "columns.throttle": "map the column as [columns] throttle, not thrust",
             "vehicle.mass": "check [vehicle] mass (or --vehicle)"}


def check_hint(fmt: str, key: str, message: str) -> str:
    """The fix of a failed plausibility check (``key`` of
    :func:`~metacal.formats.loglabels.plausibility_checks`) for a file of format ``fmt``:
    the column-map / topic-map setting for ``csv`` and ``rosbag``, else ``--no-checks``."""
    if fmt == "rosbag":
        if key in ("frames", "frames.quaternion"):     # ROS names the quaternion's fields
            return 'set [frames] convention = "NED/FRD" (or "ENU/FLU") in the topic map'
        if key == "columns.throttle":
            return 'set [command] kind = "throttle" in the topic map'
        if key == "vehicle.mass":
            return 'check [command] kind and [vehicle] mass (or --vehicle)'
    if fmt == "csv":
        if key == "units.t":
            unit = "us" if "looks like us" in message else "ms"
            return f'set [units] t = "{unit}"'
        if key in CSV_HINTS:
            return CSV_HINTS[key]
    return "check the file; pass --no-checks to import it anyway"
