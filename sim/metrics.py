"""Error metrics (docs/protocol.md).

- :func:`rmse`: per-axis RMSE ``sqrt(mean over axes and time of e^2)`` -- the primary metric.
- :func:`rmse_axes`: the RMSE of each axis separately, (3,).
- :func:`paper_metric`: ``mean_t ||e_t|| / sqrt(n)`` as in the paper's Table I, with
  ``n = 12`` for estimation and ``n = 3`` for tracking (docs/paper.md section 7).

``e`` has time on axis -2 and the 3 axes on axis -1; leading axes (rollouts) are kept.
"""

from __future__ import annotations

import numpy as np

PAPER_N_ESTIMATION = 12
PAPER_N_TRACKING = 3


def rmse(e: np.ndarray) -> np.ndarray:
    """Root-mean-square over time and axes of errors (..., T, 3): (...,), in the units of ``e``."""
    e = np.asarray(e, dtype=float)
    return np.sqrt(np.mean(e**2, axis=(-2, -1)))


def rmse_axes(e: np.ndarray) -> np.ndarray:
    """Root-mean-square over time per axis of errors (..., T, 3): (..., 3)."""
    return np.sqrt(np.mean(np.asarray(e, dtype=float) ** 2, axis=-2))


def paper_metric(e: np.ndarray, n: int) -> np.ndarray:
    """The paper's error metric: mean over time of ``||e||`` divided by ``sqrt(n)``, for errors
    (..., T, 3): (...,) (``n`` = :data:`PAPER_N_ESTIMATION` or :data:`PAPER_N_TRACKING`)."""
    return np.mean(np.linalg.norm(np.asarray(e, dtype=float), axis=-1), axis=-1) / np.sqrt(n)


def skip(t: np.ndarray, e: np.ndarray, t_skip: float) -> np.ndarray:
    """Drop the samples with ``t < t_skip`` (time on axis -2)."""
    return e[..., np.asarray(t) >= t_skip - 1e-12, :]


def best_lag(e_hat: np.ndarray, e_true: np.ndarray, dt: float, max_lag: float = 1.0,
             min_lag: float = 0.0) -> np.ndarray:
    """The delay (s) that best aligns an estimate with the truth: the shift ``s`` (whole
    samples, ``min_lag <= s dt <= max_lag``) minimizing the per-axis RMSE of
    ``e_hat[t] - e_true[t - s]`` over the overlapping samples. A positive lag means the
    estimate trails the truth. e_hat, e_true (..., T, 3) -> (...,) s."""
    e_hat, e_true = np.asarray(e_hat, dtype=float), np.asarray(e_true, dtype=float)
    T = e_hat.shape[-2]
    lo, hi = int(round(min_lag / dt)), int(round(max_lag / dt))
    lags = [s for s in range(lo, hi + 1) if abs(s) < T]
    scores = []
    for s in lags:
        if s >= 0:
            scores.append(rmse(e_hat[..., s:, :] - e_true[..., :T - s, :]))
        else:
            scores.append(rmse(e_hat[..., :T + s, :] - e_true[..., -s:, :]))
    best = np.argmin(np.stack(scores, axis=-1), axis=-1)
    return np.asarray(lags, dtype=float)[best] * dt
