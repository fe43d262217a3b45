"""Resampling of time series onto a uniform grid (the flight-log reader and the importers).

Times in s, rates in Hz. ``linear`` interpolation per component, ``slerp`` for wxyz
quaternions, ``hold`` (zero-order hold) for commands; a source step longer than
:data:`GAP_FACTOR` times the median step is a gap (``docs/formats.md``).
"""

from __future__ import annotations

import numpy as np

from metacal import MetacalError
from metacal.symbolic import rotations as rot

GAP_FACTOR = 2.5          # a source step longer than this many median steps is a gap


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
