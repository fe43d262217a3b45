"""Resampling of time series onto a uniform grid (the flight-log reader and the importers).

Times in s, rates in Hz. :func:`resample_signal` is the one entry point: a source at most
:data:`ALIAS_FACTOR` times faster than the grid is interpolated directly (:func:`resample`:
``linear`` per component, ``slerp`` for wxyz quaternions, ``hold`` (zero-order hold) for
commands). A faster source is **anti-alias filtered** first (point samples of a 250 Hz IMU
at 50 Hz would fold its vibration into the flight band):

- vectors and quaternions: a Butterworth low-pass of order :data:`AA_ORDER` at
  :data:`AA_CUTOFF` times the grid rate, applied forward and backward on the source samples
  (``scipy.signal.sosfiltfilt``: no phase lag, so time alignment is kept), each run between
  gaps separately, then interpolated as above; quaternions are sign-aligned before and
  normalized after the filter;
- commands (``hold``): the mean of the source samples in ``[t_k, t_k + dt)``, the step over
  which the grid sample's command is applied (:func:`bin_mean`).

A source step longer than :data:`GAP_FACTOR` times the median step is a gap: no grid sample
in it is covered, whatever the method (``docs/formats.md``).
"""

from __future__ import annotations

import numpy as np

from metacal import MetacalError
from metacal.symbolic import rotations as rot

GAP_FACTOR = 2.5          # a source step longer than this many median steps is a gap
ALIAS_FACTOR = 1.2        # a source faster than this many times the grid rate is filtered
AA_ORDER = 4              # anti-alias Butterworth order (doubled by forward-backward)
AA_CUTOFF = 0.4           # anti-alias cutoff, times the grid rate (0.8 of its Nyquist)
AVERAGED = {"linear": "lowpass+linear", "slerp": "lowpass+slerp", "hold": "step mean"}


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



def bin_mean(t_src: np.ndarray, x: np.ndarray, t_grid: np.ndarray, lo: float, hi: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the finite rows of ``x`` (N, ...) at ``t_src`` inside ``[t_k + lo, t_k + hi)``
    for every grid time ``t_k`` (M,); returns (means (M, ...), count > 0 (M,))."""
    t_src = np.asarray(t_src, dtype=float)
    x = np.asarray(x, dtype=float)
    rows = np.isfinite(x.reshape(x.shape[0], -1)).all(axis=1) & np.isfinite(t_src)
    t_src, x = t_src[rows], x[rows]
    flat = x.reshape(x.shape[0], -1)
    cs = np.vstack([np.zeros((1, flat.shape[1])), np.cumsum(flat, axis=0)])
    a = np.searchsorted(t_src, t_grid + lo, side="left")
    b = np.searchsorted(t_src, t_grid + hi, side="left")
    n = b - a
    out = np.full((t_grid.shape[0], flat.shape[1]), np.nan)
    ok = n > 0
    out[ok] = (cs[b[ok]] - cs[a[ok]]) / n[ok, None]
    return out.reshape((t_grid.shape[0],) + x.shape[1:]), ok


def _sign_continuous(q: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4) with signs flipped so consecutive ones lie in one hemisphere."""
    if q.shape[0] < 2:
        return q
    flip = np.einsum("ij,ij->i", q[1:], q[:-1]) < 0
    sign = np.concatenate([[1.0], np.cumprod(np.where(flip, -1.0, 1.0))])
    return q * sign[:, None]


def lowpass_runs(t_src: np.ndarray, x: np.ndarray, cutoff: float, max_gap: float
                ) -> np.ndarray:
    """``x`` (N, ...) low-passed at ``cutoff`` Hz (module docstring), each run of samples
    between gaps (steps over ``max_gap`` s) separately; runs too short for the filter's
    padding are kept as they are."""
    from scipy import signal

    out = np.array(x, dtype=float, copy=True)
    fs = 1.0 / median_step(t_src)
    if not 0 < cutoff < 0.5 * fs:
        return out
    sos = signal.butter(AA_ORDER, cutoff, fs=fs, output="sos")
    pad = 3 * (2 * sos.shape[0] + 1)
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(t_src) > max_gap) + 1, [t_src.size]])
    for a, b in zip(cuts[:-1], cuts[1:]):
        if b - a > pad:
            out[a:b] = signal.sosfiltfilt(sos, out[a:b], axis=0, padlen=pad)
    return out


def resample_signal(t_src: np.ndarray, x: np.ndarray, t_grid: np.ndarray, method: str,
                    max_gap: float | None = None) -> tuple[np.ndarray, np.ndarray, str]:
    """Resample ``x`` (N, ...) at increasing ``t_src`` onto the uniform ``t_grid`` (M,) with
    ``method`` (``linear``, ``slerp`` or ``hold``), anti-alias filtered first when the source
    is faster than :data:`ALIAS_FACTOR` times the grid (module docstring). Returns (values,
    covered (M,) bool, the method used: ``method`` or its filtered form in
    :data:`AVERAGED`). Gaps (steps longer than ``max_gap``, default :data:`GAP_FACTOR`
    median steps) are uncovered and NaN."""
    t_src = np.asarray(t_src, dtype=float)
    x = np.asarray(x, dtype=float)
    fin = np.isfinite(x.reshape(x.shape[0], -1)).all(axis=1) & np.isfinite(t_src)
    if fin.sum() < 2 or t_grid.shape[0] < 2:
        val, covered = resample(t_src, x, t_grid, method, max_gap)
        return val, covered, method
    ts, xs = t_src[fin], x[fin]
    gap = GAP_FACTOR * median_step(ts) if max_gap is None else max_gap
    dt = float(np.median(np.diff(t_grid)))
    if 1.0 / median_step(ts) <= ALIAS_FACTOR / dt:
        val, covered = resample(ts, xs, t_grid, method, gap)
        return val, covered, method
    if method == "hold":
        _, covered = resample(ts, xs, t_grid, "hold", gap)
        mean, ok = bin_mean(ts, xs, t_grid, 0.0, dt)
        ok &= covered
        out = np.full_like(mean, np.nan)
        out[ok] = mean[ok]
        return out, ok, AVERAGED[method]
    if method == "slerp":
        xs = _sign_continuous(xs)
    xs = lowpass_runs(ts, xs, AA_CUTOFF / dt, gap)
    if method == "slerp":
        xs = xs / np.maximum(np.linalg.norm(xs, axis=1, keepdims=True), 1e-12)
    val, covered = resample(ts, xs, t_grid, method, gap)
    return val, covered, AVERAGED[method]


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
