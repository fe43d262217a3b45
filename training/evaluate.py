"""Offline evaluation of an exported representation (numpy + CasADi, no torch).

Query MSE ((m/s^2)^2, mean over segments, query steps and axes) of the representation with
the ridge base learner on the support (measured labels) against the true query labels, beside
the trivial predictors ``hold`` (last measured label) and ``mean_n`` (mean of the N measured
support labels); segment convention of :mod:`metacal.training.dataset`. With ``filter_grid``
also the *tuned filter*: the disturbance observer's first-order low-pass of the measured
labels (``y_k = y_{k-1} + K (d_meas_k - y_{k-1})``, ``K`` the observer's discrete gain for
bandwidth ``L``, :meth:`~metacal.symbolic.gains.ObserverGains.discrete_gain`) run causally over
each whole rollout, its value at the last support step held over the query steps, with the
``L`` of the grid that scores best on this data (an oracle choice: the fair, not the
strawman, baseline on the velocity track, where ``hold`` is the raw velocity difference).
The features are computed by the exported CasADi Function, so this scores exactly what the
estimators run.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from metacal.formats.dataset import Dataset
from metacal.symbolic.representation import Representation
from metacal.training import dataset as ds


def filtered_labels(d_meas: np.ndarray, length: np.ndarray, L: float, dt: float) -> np.ndarray:
    """(B, T, 3) causal first-order low-pass of ``d_meas`` with the observer gain of
    bandwidth ``L`` (1/s); starts at step 1 (step 0 may have no measured label)."""
    import dataclasses

    from metacal.symbolic.gains import DEFAULT_GAINS

    K = dataclasses.replace(DEFAULT_GAINS.observer, L=[float(L)] * 3).discrete_gain(dt)[0, 0]
    out = np.zeros_like(d_meas)
    y = d_meas[:, 1].copy()
    out[:, :2] = y[:, None]
    for k in range(2, d_meas.shape[1]):
        y = y + K * (d_meas[:, k] - y)
        out[:, k] = y
    return out


def evaluate(model: Representation, data: Dataset, support: int | None = None,
             horizon: int | None = None, lam: float | None = None, stride: int | None = None,
             filter_grid: Sequence[float] | None = None) -> dict:
    """-> {model_mse, hold_mse, mean_n_mse, [filter_mse, filter_L], segments, support,
    horizon, history, lambda}.
    Defaults (support, horizon, lambda) from the model's training; segments non-overlapping
    in their support (stride N) unless ``stride`` is given."""
    base = model.meta.get("base_learner", {})
    N = int(support or base.get("support", 10))
    H = int(base.get("horizon", 0) if horizon is None else horizon)
    lam = float(lam or base.get("lambda", 0.01))
    spec = ds.SegmentSpec(model.history, N, H, stride or N)
    s = ds.signal_array(data.arrays, model.signals)
    Z = ds.windows(s, model.history)
    starts = ds.segment_starts(data["length"], spec)
    # features once per needed sample, by the exported CasADi Function
    B, T = Z.shape[:2]
    need = np.zeros((B, T), dtype=bool)
    steps = starts[:, 1:2] + np.arange(spec.steps)[None]
    need[starts[:, 0:1].repeat(spec.steps, 1), steps] = True
    phi_all = np.zeros((B, T, model.k))
    phi_all[need] = model.features(Z[need])
    phi, y_s, y_q = ds.gather(phi_all, data["d_meas"], data["d_true"], starts, spec)
    Theta = ds.ridge_theta(phi[:, :N], y_s, lam, model.prior)
    pred = phi[:, N - 1:] @ Theta
    hold, mean = ds.trivial_predictions(y_s, H)
    res = {"model_mse": ds.mse(pred, y_q), "hold_mse": ds.mse(hold, y_q),
           "mean_n_mse": ds.mse(mean, y_q), "segments": int(starts.shape[0]),
           "support": N, "horizon": H, "history": model.history, "lambda": lam}
    if filter_grid:
        best = None
        for L in filter_grid:
            f = filtered_labels(data["d_meas"], data["length"], L, data.dt)
            _, f_s, _ = ds.gather(phi_all[..., :0], f, data["d_true"], starts, spec)
            held = np.repeat(f_s[:, -1:], H + 1, axis=1)
            m = ds.mse(held, y_q)
            if best is None or m < best[0]:
                best = (m, float(L))
        res["filter_mse"], res["filter_L"] = best
    return res
