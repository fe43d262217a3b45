"""The error recursions the gain certificates bound, in numpy (for checking certificates).

They run the laws of :mod:`metacal.symbolic.stability`'s docstring directly on the estimation
errors, so a certificate (:func:`~metacal.symbolic.stability.certify_observer`,
:func:`~metacal.symbolic.stability.certify_adaptive`) can be checked against a simulated
error trajectory independently of the CasADi estimators (the gain-verification notebooks in
``examples/`` and the tests do). They are not estimators. Accelerations in m/s^2 (world),
sample time in s.
"""

from __future__ import annotations

import numpy as np

from metacal.symbolic.gains import Gains
from metacal.symbolic.stability import phi_block


def simulate_observer_error(K: np.ndarray, d: np.ndarray, noise: np.ndarray | None = None,
                            d_model: np.ndarray | None = None, d_hat0: np.ndarray | None = None,
                            ) -> np.ndarray:
    """Run ``w_{k+1} = w_k + K (d_k + n_k - d_hat_k)``, ``d_hat = d_model + w``.

    ``d``, ``noise``, ``d_model``: (T, 3), m/s^2. Returns ``e = d_hat - d`` (T, 3). This is
    the recursion the estimators implement, for checking certificates; it is not an estimator.
    """
    d = np.asarray(d, dtype=float)
    T = d.shape[0]
    noise = np.zeros_like(d) if noise is None else np.asarray(noise, dtype=float)
    d_model = np.zeros_like(d) if d_model is None else np.asarray(d_model, dtype=float)
    d_hat = np.zeros(3) if d_hat0 is None else np.asarray(d_hat0, dtype=float)
    w = d_hat - d_model[0]
    e = np.empty_like(d)
    for k in range(T):
        d_hat = d_model[k] + w
        e[k] = d_hat - d[k]
        w = w + K @ (d[k] + noise[k] - d_hat)
    return e


def simulate_adaptive_error(gains: Gains, phi: np.ndarray, d: np.ndarray, theta_star: np.ndarray,
                            noise: np.ndarray | None = None, h: float | None = None,
                            ) -> tuple[np.ndarray, np.ndarray]:
    """FC observer + concurrent learning, as in :mod:`metacal.symbolic.stability`.

    ``phi``: (T, k) features; ``d``: (T, 3) true disturbance, m/s^2; ``theta_star``: (T, 3k);
    ``noise``: (T, 3). Buffer: the last ``n_c`` samples up to and including k. Starts from
    ``theta = 0``, ``d_hat = 0``. Returns ``(e (T, 3), theta_err (T, 3k))``.
    """
    h = gains.dt if h is None else h
    ad = gains.adaptive
    T, k = phi.shape
    Pm = ad.P_matrix(3 * k)
    K = gains.observer.discrete_gain(h)
    noise = np.zeros_like(d) if noise is None else noise
    Phis = np.stack([phi_block(p) for p in phi])  # (T, 3, 3k)
    dm = d + noise
    theta = np.zeros(3 * k)
    w = np.zeros(3)
    e = np.empty((T, 3))
    te = np.empty((T, 3 * k))
    for j in range(T):
        d_model = Phis[j] @ theta
        d_hat = d_model + w
        e[j], te[j] = d_hat - d[j], theta - theta_star[j]
        lo = max(0, j - ad.n_c + 1)
        Ph, Dm = Phis[lo:j + 1], dm[lo:j + 1]
        grad = np.einsum("tai,ta->i", Ph, Dm - Ph @ theta)
        w = w + K @ (dm[j] - d_hat)
        theta_new = theta + h * (Pm @ grad - ad.leakage * theta)
        nrm = np.linalg.norm(theta_new)
        if nrm > ad.theta_max:
            theta_new *= ad.theta_max / nrm
        theta = theta_new
    return e, te
