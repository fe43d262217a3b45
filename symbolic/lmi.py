"""LMI feasibility and bisection for the gain certificates: the only user of cvxpy.

cvxpy is imported inside the functions (Clarabel first, SCS as a fallback), so importing
:mod:`metacal.symbolic` never loads it. Lyapunov matrices are normalised to ``P >= I`` with a
condition number at most :data:`KAPPA_MAX`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError

if TYPE_CHECKING:
    import cvxpy as cp

KAPPA_MAX = 1e4
"""Largest condition number allowed for a Lyapunov matrix."""


def _solve(problem: cp.Problem) -> None:
    import cvxpy as cp

    try:
        with warnings.catch_warnings():  # OPTIMAL_INACCURATE is accepted, no warning
            warnings.simplefilter("ignore")
            problem.solve(solver=cp.CLARABEL)
        if problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return
    except cp.SolverError:
        pass
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem.solve(solver=cp.SCS, eps=1e-7, max_iters=20000)
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise MetacalError(f"LMI solvers failed (status {problem.status})")


def sym(x: np.ndarray | cp.Expression) -> np.ndarray | cp.Expression:
    """Symmetric part ``(x + x^T) / 2`` (numpy array or cvxpy expression)."""
    return (x + x.T) / 2


class _ContinuousLMI:
    """min s s.t. A^T P + P A + 2 alpha P <= s I, I <= P <= kappa_max I (alpha a parameter)."""

    def __init__(self, A: np.ndarray):
        import cvxpy as cp

        n = A.shape[0]
        self.alpha = cp.Parameter(nonneg=False)
        self.P = cp.Variable((n, n), symmetric=True)
        self.s = cp.Variable()
        I = np.eye(n)
        self.prob = cp.Problem(cp.Minimize(self.s), [
            sym(A.T @ self.P + self.P @ A + 2 * self.alpha * self.P) << self.s * I,
            self.P >> I, self.P << KAPPA_MAX * I])
        self.scale = max(1.0, float(np.linalg.norm(A, 2)))

    def feasible(self, alpha: float) -> bool:
        self.alpha.value = alpha
        _solve(self.prob)
        return float(self.s.value) < -1e-6 * self.scale


class _DiscreteLMI:
    """min s s.t. M_v^T X M_v - rho^2 X <= s I for all vertices v, I <= X <= kappa_max I."""

    def __init__(self, vertices: Sequence[np.ndarray]):
        import cvxpy as cp

        n = vertices[0].shape[0]
        self.rho2 = cp.Parameter(nonneg=True)
        self.X = cp.Variable((n, n), symmetric=True)
        self.s = cp.Variable()
        I = np.eye(n)
        cons = [sym(M.T @ self.X @ M - self.rho2 * self.X) << self.s * I for M in vertices]
        cons += [self.X >> I, self.X << KAPPA_MAX * I]
        self.prob = cp.Problem(cp.Minimize(self.s), cons)

    def feasible(self, rho: float) -> bool:
        self.rho2.value = rho * rho
        _solve(self.prob)
        return float(self.s.value) < -1e-9


def lmi_decay_rate(A: np.ndarray, *, tol: float = 1e-4) -> tuple[float, np.ndarray | None]:
    """Largest ``alpha`` (1/s) with ``A^T P + P A + 2 alpha P < 0`` for some ``P >= I``.

    ``A``: (n, n). Stable (Hurwitz) iff the returned ``alpha > 0``. Bisection to ``tol``
    relative to ``||A||_2``. Returns ``(alpha, P)``. No eigenvalues are used.
    """
    A = np.asarray(A, dtype=float)
    lmi = _ContinuousLMI(A)
    lo, hi = -lmi.scale - 1.0, lmi.scale + 1.0  # P = I is feasible at lo; nothing at hi
    while hi - lo > tol * lmi.scale:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if lmi.feasible(mid) else (lo, mid)
    lmi.feasible(lo)
    return lo, np.array(lmi.P.value)


def lmi_contraction(vertices: np.ndarray | Sequence[np.ndarray], *, tol: float = 1e-4,
                    ) -> tuple[float, np.ndarray]:
    """Smallest ``rho`` with ``M_v^T X M_v <= rho^2 X`` for a common ``X >= I``.

    ``vertices``: one (n, n) array or a list of them (the vertices of a polytope of system
    matrices of ``x_{k+1} = M_k x_k``). ``rho < 1`` certifies exponential stability for any
    switching inside the polytope (Schur stability for a single matrix). Bisection to ``tol``.
    """
    if isinstance(vertices, np.ndarray) and vertices.ndim == 2:
        vertices = [vertices]
    vertices = [np.asarray(M, dtype=float) for M in vertices]
    lmi = _DiscreteLMI(vertices)
    lo, hi = 0.0, max(float(np.linalg.norm(M, 2)) for M in vertices) * (1 + 1e-6) + 1e-9
    if not lmi.feasible(hi):  # should not happen: X = I works
        hi *= 1.01
    while hi - lo > tol * max(hi, 1e-3):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if lmi.feasible(mid) else (mid, hi)
    if lo < 1.0 <= hi and lmi.feasible(1.0 - 1e-7):  # slow but contracting: resolve 1 - rho
        q_ok, q_bad = 1e-7, 1.0 - lo  # feasible at rho = 1 - q_ok, not at 1 - q_bad
        while q_bad / q_ok > 1.0 + tol:
            q = math.sqrt(q_ok * q_bad)
            q_ok, q_bad = (q, q_bad) if lmi.feasible(1.0 - q) else (q_ok, q)
        hi = 1.0 - q_ok
    lmi.feasible(hi)
    return hi, np.array(lmi.X.value)


def min_condition(constraint_builder: Callable, n: int) -> tuple[float, np.ndarray] | None:
    """``min kappa`` s.t. ``I <= P <= kappa I`` and the LMIs ``constraint_builder(P)`` (a list
    of cvxpy constraints on the (n, n) variable ``P``). Returns ``(kappa, P / lambda_min(P))``
    or ``None`` if infeasible."""
    import cvxpy as cp

    P = cp.Variable((n, n), symmetric=True)
    kappa = cp.Variable()
    prob = cp.Problem(cp.Minimize(kappa),
                      [P >> np.eye(n), P << kappa * np.eye(n), *constraint_builder(P)])
    try:
        _solve(prob)
    except MetacalError:
        return None
    if P.value is None:
        return None
    Pv = sym(np.array(P.value))
    w = np.linalg.eigvalsh(Pv)
    if w[0] <= 0:
        return None
    return float(w[-1] / w[0]), Pv / w[0]


def is_symmetric(M: np.ndarray) -> bool:
    """True if ``M`` equals its transpose to 1e-12 relative."""
    return bool(np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max())))
