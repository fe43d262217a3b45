"""The in-air mask of a flight: which samples were flown, not spent on the ground.

A flight controller's own land detector wins when the log has one (PX4
``vehicle_land_detected``, ArduPilot's land/arm events; the importers store it as the
flight-log key ``in_air``). Otherwise :func:`detect_in_air` applies the thrust test below to
the log's arrays (times s, thrust N, throttle normalized, altitude m up):

1. **level**: the collective thrust over ``m g`` when the log has thrust in N; with only a
   throttle, the throttle over its flight level ``u_fly`` = the median of the throttle
   samples at or above half its 99th percentile (the hover throttle of a log that flew).
   A throttle whose 99th percentile is below :data:`MIN_FLY_THROTTLE` never flies.
2. **hysteresis**: a sample enters the air when the level reaches :data:`ENTER` and stays
   in the air until the level drops below :data:`EXIT`.
3. **sustained**: an in-air run shorter than :data:`MIN_RUN_S` seconds is ground.
4. **climb**: a run that starts after the first sample must rise at least :data:`MIN_CLIMB_M`
   above its starting altitude (a vehicle spinning its motors on the ground does not); a run
   that starts with the log (recorded from the air) is kept without it.

A missing (NaN) level keeps the state it interrupts; the mask every command applies,
:meth:`metacal.formats.logdata.FlightLog.in_air_mask`, is ``valid & in_air``.
"""

from __future__ import annotations

import numpy as np

from metacal.symbolic.params import GRAVITY

ENTER = 0.5             # level (of m g, or of u_fly) at which a sample enters the air
EXIT = 0.3              # level below which it leaves the air again
MIN_RUN_S = 1.0         # s: shorter in-air runs are ground
MIN_CLIMB_M = 0.2       # m: a run from the ground must climb this much
MIN_FLY_THROTTLE = 0.05  # a throttle that never exceeds this never flies


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True in ``mask`` as [(first, last + 1)] sample indices."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def hysteresis(level: np.ndarray, enter: float = ENTER, leave: float = EXIT) -> np.ndarray:
    """(T,) bool: True from a sample with ``level >= enter`` until ``level < leave``; a
    non-finite level (a missing sample) keeps the state."""
    level = np.asarray(level, dtype=float)
    out = np.zeros(level.shape[0], dtype=bool)
    state = False
    for k, x in enumerate(level):
        if not np.isfinite(x):
            pass
        elif state:
            state = x >= leave
        else:
            state = x >= enter
        out[k] = state
    return out


def flight_level(thrust: np.ndarray | None, throttle: np.ndarray | None,
                 mass: float | None) -> tuple[np.ndarray, str]:
    """(T,) the thrust level of step 1 (module docstring) and how it was formed."""
    if thrust is not None and mass:
        return np.asarray(thrust, dtype=float) / (mass * GRAVITY), "thrust / (m g)"
    u = np.asarray(throttle, dtype=float)
    fin = u[np.isfinite(u)]
    if fin.size == 0 or np.percentile(fin, 99) < MIN_FLY_THROTTLE:
        return np.zeros_like(u), "throttle (never above idle)"
    top = np.percentile(fin, 99)
    u_fly = float(np.median(fin[fin >= 0.5 * top]))
    return u / u_fly, f"throttle / u_fly ({u_fly:.3f})"


def detect_in_air(t: np.ndarray, z: np.ndarray, thrust: np.ndarray | None = None,
                  throttle: np.ndarray | None = None, mass: float | None = None
                  ) -> tuple[np.ndarray, str]:
    """(T,) bool in-air mask by the thrust test (module docstring) and a one-line
    description of the method. ``t`` s, ``z`` altitude m (up), ``thrust`` N or
    ``throttle`` in [0, 1], ``mass`` kg (needed with ``thrust``)."""
    t = np.asarray(t, dtype=float)
    z = np.asarray(z, dtype=float)
    level, how = flight_level(thrust, throttle, mass)
    cand = hysteresis(level)
    out = np.zeros_like(cand)
    for a, b in runs(cand):
        if t[b - 1] - t[a] < MIN_RUN_S:
            continue
        if a > 0:
            zr = z[a:b][np.isfinite(z[a:b])]
            if zr.size == 0 or np.max(zr) - zr[0] < MIN_CLIMB_M:
                continue
        out[a:b] = True
    return out, f"thrust test on {how}"


def seconds(t: np.ndarray, mask: np.ndarray) -> float:
    """Time covered by the True samples of ``mask`` on the uniform grid ``t`` (s)."""
    if t.shape[0] < 2:
        return 0.0
    return float(np.count_nonzero(mask) * np.mean(np.diff(t)))
