"""Offline evaluation of an exported representation (numpy + CasADi, no torch).

Query MSE ((m/s^2)^2, mean over segments, query steps and axes) of the representation with
the ridge base learner on the support (measured labels) against the true query labels, beside
the trivial predictors ``hold`` (last measured label) and ``mean_n`` (mean of the N measured
support labels); segment convention of :mod:`metacal.training.dataset`. The features are
computed by the exported CasADi Function, so this scores exactly what the estimators run.
"""

from __future__ import annotations

import numpy as np

from metacal.formats.dataset import Dataset
from metacal.symbolic.representation import Representation
from metacal.training import dataset as ds


def evaluate(model: Representation, data: Dataset, support: int | None = None,
             horizon: int | None = None, lam: float | None = None, stride: int | None = None
             ) -> dict:
    """-> {model_mse, hold_mse, mean_n_mse, segments, support, horizon, history, lambda}.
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
    Theta = ds.ridge_theta(phi[:, :N], y_s, lam)
    pred = phi[:, N - 1:] @ Theta
    hold, mean = ds.trivial_predictions(y_s, H)
    return {"model_mse": ds.mse(pred, y_q), "hold_mse": ds.mse(hold, y_q),
            "mean_n_mse": ds.mse(mean, y_q), "segments": int(starts.shape[0]),
            "support": N, "horizon": H, "history": model.history, "lambda": lam}
