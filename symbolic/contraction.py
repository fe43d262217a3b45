"""Certificate of a linear discrete map ``x_{k+1} = A x_k + u_k`` with ``||u_k|| <= u_bar``.

The building block of the observer and adaptive-law certificates: the per-step contraction
``rho`` in a Lyapunov norm (closed form for a symmetric ``A``, else the LMI bisection of
:func:`metacal.symbolic.lmi.lmi_contraction`), the decay rate ``-ln(rho) / h`` (1/s) and the
ultimate bound ``sqrt(cond P) u_bar / (1 - rho)``, tightened by the impulse-response sum
``sum_j ||A^j|| u_bar`` with a rigorous tail.
"""

from __future__ import annotations

import math

import numpy as np

from metacal.symbolic.certificate import Certificate
from metacal.symbolic.lmi import is_symmetric, lmi_contraction, min_condition, sym


def impulse_sum(A: np.ndarray, kappa: float, rho: float, right: np.ndarray | None = None,
                 n_terms: int = 2000) -> float:
    """Rigorous upper bound of ``sum_{j>=0} ||A^j R||_2`` (``R = right``, default I) given
    ``||A^j|| <= sqrt(kappa) rho^j`` with ``rho < 1``."""
    R = np.eye(A.shape[0]) if right is None else right
    total, AjR = 0.0, R.copy()
    for _ in range(n_terms):
        total += float(np.linalg.norm(AjR, 2))
        AjR = A @ AjR
    return total + math.sqrt(kappa) * float(np.linalg.norm(R, 2)) * rho**n_terms / (1 - rho)


def certify_discrete_map(A: np.ndarray, u_bar: float, h: float, name: str = "discrete",
                         ) -> Certificate:
    """``x_{k+1} = A x_k + u_k`` with ``||u_k|| <= u_bar``: contraction, rate, ultimate bound.

    ``h``: sample time, s (for the rate in 1/s). Bound ``x_ultimate`` in the units of ``u``.
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    if is_symmetric(A):
        rho, X, kappa = float(np.max(np.abs(np.linalg.eigvalsh(sym(A))))), np.eye(n), 1.0
        method = "closed form (symmetric)"
    else:
        rho, X = lmi_contraction(A)
        w = np.linalg.eigvalsh(sym(X))
        kappa, method = float(w[-1] / w[0]), "LMI + bisection"
    spectral_radius = float(np.max(np.abs(np.linalg.eigvals(A))))
    details = {"method": method, "spectral_radius": spectral_radius}
    if rho >= 1:
        return Certificate(name, False, -math.log(rho) / h if rho > 0 else math.inf, rho,
                           {"x_ultimate": math.inf}, f"contraction {rho:.4g} >= 1 per step",
                           details, X)
    bound = math.sqrt(kappa) * u_bar / (1 - rho)
    if method != "closed form (symmetric)":
        for frac in (0.2, 0.5, 0.8):  # trade rate for conditioning
            r = rho + frac * (1 - rho)
            res = min_condition(lambda P, r=r: [sym(r * r * P - A.T @ P @ A)], n)
            if res is not None and math.sqrt(res[0]) * u_bar / (1 - r) < bound:
                bound, X, kappa = math.sqrt(res[0]) * u_bar / (1 - r), res[1], res[0]
        bound = min(bound, impulse_sum(A, kappa, rho) * u_bar)
    return Certificate(name, True, -math.log(max(rho, 1e-300)) / h, rho,
                       {"x_ultimate": bound, "kappa": kappa},
                       f"contraction {rho:.4g} per step", details, X)
