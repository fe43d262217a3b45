"""The in-air mask of a flight: which samples were flown, not spent on the ground.

:func:`detect_in_air` works on a log's arrays (times s, thrust N or throttle normalized,
altitude m up, body-z specific force m/s^2). The candidate samples are the flight
controller's own land detector when the log has one (PX4 ``vehicle_land_detected``,
ArduPilot's land/arm events), else the thrust test of steps 1-2; steps 3-5 apply to both
(a land detector typically reports "in air" from the spool-up on the ground). The importers
store the result as the flight-log key ``in_air``.

1. **level**: the collective thrust over ``m g`` when the log has thrust in N; with only a
   throttle, the throttle over its flight level ``u_fly`` = the median of the throttle
   samples at or above half its 99th percentile (the hover throttle of a log that flew).
   A throttle whose 99th percentile is below :data:`MIN_FLY_THROTTLE` never flies.
2. **hysteresis**: a sample enters the air when the level reaches :data:`ENTER` and stays
   in the air until the level drops below :data:`EXIT`.
3. **ground contact**: with an accelerometer, a sample whose thrust level is below
   :data:`CONTACT_LEVEL` while its body-z specific force is at least :data:`CONTACT_FORCE`
   g (both averaged over :data:`SMOOTH_S` s) is on the ground: something other than the
   rotors carries the weight (a flying vehicle at that thrust accelerates downwards);
4. **sustained**: an in-air run shorter than :data:`MIN_RUN_S` seconds is ground (unless it
   is the whole log);
5. **climb**: a run that starts after the first sample must rise at least :data:`MIN_CLIMB_M`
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
CONTACT_LEVEL = 0.8     # a level below this ...
CONTACT_FORCE = 0.95    # ... with a specific force of at least this many g is ground
SMOOTH_S = 0.2          # s: averaging window of the contact test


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


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    ok = np.isfinite(x)
    k = np.ones(n)
    num = np.convolve(np.where(ok, x, 0.0), k, mode="same")
    den = np.convolve(ok.astype(float), k, mode="same")
    return np.where(den > 0, num / np.maximum(den, 1), np.nan)


def detect_in_air(t: np.ndarray, z: np.ndarray, thrust: np.ndarray | None = None,
                  throttle: np.ndarray | None = None, mass: float | None = None,
                  accel_z: np.ndarray | None = None, detector: np.ndarray | None = None,
                  detector_name: str = "land detector") -> tuple[np.ndarray, str]:
    """(T,) bool in-air mask (module docstring) and a one-line description of the method.
    ``t`` s (uniform), ``z`` altitude m (up), ``thrust`` N (with ``mass`` kg) or
    ``throttle`` in [0, 1], ``accel_z`` body-z specific force m/s^2 (enables the contact
    test), ``detector`` (T,) bool the flight controller's in-air flag."""
    t = np.asarray(t, dtype=float)
    z = np.asarray(z, dtype=float)
    level, how = flight_level(thrust, throttle, mass)
    if detector is not None:
        cand = np.asarray(detector, dtype=bool).copy()
        how = detector_name
    else:
        cand = hysteresis(level)
        how = f"thrust test on {how}"
    if accel_z is not None and t.shape[0] > 1:
        n = max(1, int(round(SMOOTH_S / np.mean(np.diff(t)))))
        force = _smooth(np.asarray(accel_z, dtype=float), n) / GRAVITY
        cand &= ~((_smooth(level, n) < CONTACT_LEVEL) & (force >= CONTACT_FORCE))
        how += ", ground contact from the specific force"
    out = np.zeros_like(cand)
    for a, b in runs(cand):
        if t[b - 1] - t[a] < MIN_RUN_S and not (a == 0 and b == t.shape[0]):
            continue
        if a > 0:
            zr = z[a:b][np.isfinite(z[a:b])]
            if zr.size == 0 or np.max(zr) - zr[0] < MIN_CLIMB_M:
                continue
        out[a:b] = True
    return out, how


def seconds(t: np.ndarray, mask: np.ndarray) -> float:
    """Time covered by the True samples of ``mask`` on the uniform grid ``t`` (s)."""
    if t.shape[0] < 2:
        return 0.0
    return float(np.count_nonzero(mask) * np.mean(np.diff(t)))
