"""Training segments cut from rollouts, the numpy ridge base learner and the trivial predictors.

numpy only (no torch), so offline evaluation of an exported representation needs no torch.

Segment convention (support ``N``, window ``M``, query horizon ``H >= 0``). A segment of
rollout ``b`` is fixed by its first support step ``k0``; with ``kN = k0 + N - 1``:

- support steps ``k0, ..., kN`` (``N`` steps): windows ``z_k`` and *measured* labels
  ``d_meas_k`` (what an estimator has online at ``t_k``, noisy);
- query steps ``kN, kN + 1, ..., kN + H`` (``H + 1`` steps): windows ``z_k`` and *true* labels
  ``d_true_k``. ``H = 0`` is the online task: estimate the disturbance *now* from the last
  ``N`` measured labels; ``H > 0`` adds ``H`` future steps predicted with theta frozen.
- window ``z_k = [s_{k-M}, ..., s_k]`` time-major, newest last (:mod:`metacal.symbolic.window`),
  with ``s`` the selected measured signals; a segment needs ``k0 >= max(M, 1)`` (step 0 has
  no measured label on the velocity track) and ``kN + H < length[b]``.

Base learner (paper eq. 9), with ``Phi = blockdiag(phi^T, phi^T, phi^T)`` over the support::

    theta* = (Phi^T Phi + lambda I)^-1 Phi^T Delta

Because ``Phi`` is block-diagonal, ``Phi^T Phi = blockdiag(G, G, G)`` with a single Gram matrix
``G = sum_i phi_i phi_i^T`` (k x k), so theta* is three k x k solves sharing ``G``:
``Theta = (G + lambda I)^-1 [sum_i phi_i d_i^T]`` (k x 3), ``theta = [Theta[:, 0]; Theta[:, 1];
Theta[:, 2]]`` (axis-major, as :mod:`metacal.symbolic.representation`).

Trivial predictors for the query steps: ``hold`` = the last measured support label
``d_meas_{kN}``; ``mean_n`` = the mean of the ``N`` measured support labels.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from metacal import MetacalError
from metacal.symbolic.representation import SIGNALS, signal_dim, theta_matrix


@dataclass(frozen=True)
class SegmentSpec:
    """Segment geometry: window M (history), support N, query horizon H, stride (samples)."""

    history: int = 3      # M
    support: int = 10     # N
    horizon: int = 0      # H
    stride: int = 1       # between consecutive segment starts, steps

    def __post_init__(self):
        if self.history < 0 or self.support < 1 or self.horizon < 0 or self.stride < 1:
            raise MetacalError("need history >= 0, support >= 1, horizon >= 0, stride >= 1")

    @property
    def steps(self) -> int:
        """Window end steps per segment: support plus the H steps after it."""
        return self.support + self.horizon


def signal_array(data: Mapping, signals: Sequence[str]) -> np.ndarray:
    """(B, T, signal_dim): the selected measured signals of a dataset, in order."""
    signal_dim(signals)
    parts = []
    for name in signals:
        arr = data[name]
        if arr.shape[-1] != SIGNALS[name] or not np.all(np.isfinite(arr)):
            raise MetacalError(f"dataset signal {name!r} missing or not finite "
                               "(e.g. accel on the velocity track)")
        parts.append(arr)
    return np.concatenate(parts, axis=-1)


def windows(s: np.ndarray, history: int) -> np.ndarray:
    """(B, T, n_s) samples -> (B, T, n_s (M+1)) windows ``z_k = [s_{k-M}, ..., s_k]``;
    entries with ``k < M`` repeat ``s_0`` (never used by segments)."""
    T = s.shape[1]
    lags = []
    for lag in range(history, -1, -1):          # oldest first
        idx = np.clip(np.arange(T) - lag, 0, None)
        lags.append(s[:, idx])
    return np.concatenate(lags, axis=-1)


def segment_starts(length: np.ndarray, spec: SegmentSpec, offset: int = 0) -> np.ndarray:
    """(S, 2) int rows ``(b, k0)`` of every segment (module docstring), ``k0 = first + j stride``.
    """
    first = max(spec.history, 1) + offset
    rows = []
    for b, L in enumerate(np.asarray(length)):
        last = int(L) - spec.steps                  # k0 + N - 1 + H <= L - 1
        if last >= first:
            k0 = np.arange(first, last + 1, spec.stride)
            rows.append(np.stack([np.full(k0.shape, b), k0], axis=1))
    if not rows:
        raise MetacalError(f"no rollout is long enough for segments of {spec.steps} steps "
                           f"with history {spec.history}")
    return np.concatenate(rows).astype(np.int64)


def gather(Z: np.ndarray, d_meas: np.ndarray, d_true: np.ndarray, starts: np.ndarray,
           spec: SegmentSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> z (S, N+H, n_z), y_support (S, N, 3) measured, y_query (S, H+1, 3) true."""
    b, k0 = starts[:, 0:1], starts[:, 1:2]
    steps = k0 + np.arange(spec.steps)[None]
    N = spec.support
    z = Z[b, steps]
    y_s = d_meas[b, steps[:, :N]]
    y_q = d_true[b, steps[:, N - 1:]]
    return z, y_s, y_q


def ridge_theta(phi_s: np.ndarray, y_s: np.ndarray, lam: float,
                theta0: np.ndarray | None = None) -> np.ndarray:
    """Batched base learner: phi_s (S, N, k), y_s (S, N, 3) -> Theta (S, k, 3), one shared
    Gram matrix per segment (module docstring); ridge toward the prior ``theta0`` ((3k,)
    axis-major, :mod:`metacal.symbolic.representation`) when given, else toward 0."""
    k = phi_s.shape[-1]
    G = np.einsum("snk,snj->skj", phi_s, phi_s) + lam * np.eye(k)
    rhs = np.einsum("snk,sni->ski", phi_s, y_s)
    if theta0 is not None:
        rhs = rhs + lam * theta_matrix(theta0, k)
    return np.linalg.solve(G, rhs)


def trivial_predictions(y_s: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """-> hold (S, H+1, 3), mean_n (S, H+1, 3) (module docstring)."""
    hold = np.repeat(y_s[:, -1:], horizon + 1, axis=1)
    mean = np.repeat(y_s.mean(axis=1, keepdims=True), horizon + 1, axis=1)
    return hold, mean


def mse(pred: np.ndarray, target: np.ndarray) -> float:
    """Mean squared error over every entry."""
    return float(np.mean((pred - target) ** 2))
