"""LMI feasibility and bisection for the gain certificates, solved with Clarabel's PSD cone.

Each problem is a small semidefinite program in Clarabel's conic form
``min c^T x  s.t.  b - A x in K``, where ``K`` holds one positive-semidefinite cone per LMI
``F(x) = C + sum_i x_i G_i >= 0`` (so ``b = svec(C)``, column ``i`` of ``A`` is
``-svec(G_i)``). ``svec`` is Clarabel's triangle vectorisation: the upper triangle column by
column, off-diagonal entries times ``sqrt(2)``, so ``svec(S) . svec(T) = trace(S T)``. A
symmetric matrix variable ``P`` is held in the same coordinates, ``P = smat(x_P)``.

A bisection step counts as feasible only if the solver's matrix passes an eigenvalue check of
the inequalities (:func:`_certified`), whatever status the solver reports: a solve that does
not converge can make a decay rate smaller or a contraction larger, never wrong. Lyapunov
matrices are normalised to ``P >= I`` with a condition number at most :data:`KAPPA_MAX`.
clarabel is imported inside the solve, so importing :mod:`metacal.symbolic` never loads it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

KAPPA_MAX = 1e4
"""Largest condition number allowed for a Lyapunov matrix."""

LinearLMI = Callable[[np.ndarray], Sequence[np.ndarray]]
"""``P (n, n) symmetric -> [F_1(P), ...]``: symmetric matrices linear in ``P``; the LMIs
``F_j(P) >= 0``."""


def sym(x: np.ndarray) -> np.ndarray:
    """Symmetric part ``(x + x^T) / 2`` of a square array."""
    return (x + x.T) / 2


def _tri(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns and weights (1 or sqrt 2) of the svec entries of an (n, n) matrix."""
    col, row = np.tril_indices(n)          # (row, col) runs the upper triangle column-major
    return row, col, np.where(row == col, 1.0, math.sqrt(2.0))


def svec(S: np.ndarray) -> np.ndarray:
    """Scaled triangle vector of the symmetric matrices ``S`` (..., n, n) -> (..., n(n+1)/2)."""
    row, col, w = _tri(S.shape[-1])
    return S[..., row, col] * w


def smat(x: np.ndarray, n: int) -> np.ndarray:
    """The symmetric (n, n) matrix with ``svec = x`` (the inverse of :func:`svec`)."""
    row, col, w = _tri(n)
    S = np.zeros((n, n))
    S[row, col] = x / w
    S[col, row] = x / w
    return S


def sym_basis(n: int) -> np.ndarray:
    """The (m, n, n) symmetric matrices ``B_i`` with ``svec(B_i) = e_i``, m = n(n+1)/2."""
    return np.stack([smat(e, n) for e in np.eye(n * (n + 1) // 2)])


def _clarabel(c: np.ndarray, blocks: Sequence[tuple[np.ndarray, np.ndarray, int]],
              equilibrate: bool) -> tuple[bool, np.ndarray]:
    import clarabel
    from scipy import sparse

    A = sparse.csc_matrix(np.vstack([blk[1] for blk in blocks]))
    b = np.concatenate([blk[0] for blk in blocks])
    cones = [clarabel.PSDTriangleConeT(blk[2]) for blk in blocks]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.max_threads = 1
    settings.equilibrate_enable = equilibrate
    n_x = c.size
    sol = clarabel.DefaultSolver(sparse.csc_matrix((n_x, n_x)), np.asarray(c, dtype=float),
                                 A, b, cones, settings).solve()
    ok = sol.status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
    return ok, np.array(sol.x, dtype=float)


def _solve(c: np.ndarray, blocks: Sequence[tuple[np.ndarray, np.ndarray, int]]
           ) -> tuple[bool, np.ndarray]:
    """``min c^T x`` s.t. ``b_j - A_j x`` in the PSD cone of size ``q_j`` for every block
    ``(b_j, A_j, q_j)``. Returns ``(solved, x)``: ``x`` is Clarabel's last iterate, also
    when it did not converge (a second try without equilibration first)."""
    ok, x = _clarabel(c, blocks, True)
    if not ok:
        ok, x = _clarabel(c, blocks, False)
    return ok, x


def _certified(P: np.ndarray, lmi_max: Callable[[np.ndarray], float], tol: float) -> bool:
    """True if the candidate ``P`` proves the LMI by eigenvalues alone, whatever the solver
    reported: ``P > 0`` with ``cond P <= KAPPA_MAX`` (1e-6 relative) and
    ``lmi_max(P / lambda_min(P)) < -tol``."""
    if not np.all(np.isfinite(P)):
        return False
    w = np.linalg.eigvalsh(P)
    if w[0] <= 0 or w[-1] > KAPPA_MAX * (1 + 1e-6) * w[0]:
        return False
    return lmi_max(P / w[0]) < -tol


def _box_blocks(n: int, kappa: float | None) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """``P - I >= 0`` and ``kappa I - P >= 0`` on ``x = [svec P, t]`` (``kappa`` None: the
    last variable ``t`` is kappa)."""
    m = n * (n + 1) // 2
    vI = svec(np.eye(n))
    lower = (-vI, np.hstack([-np.eye(m), np.zeros((m, 1))]), n)
    if kappa is None:
        upper = (np.zeros(m), np.hstack([np.eye(m), -vI[:, None]]), n)
    else:
        upper = (kappa * vI, np.hstack([np.eye(m), np.zeros((m, 1))]), n)
    return [lower, upper]


class _ContinuousLMI:
    """min s s.t. A^T P + P A + 2 alpha P <= s I, I <= P <= kappa_max I (alpha a parameter)."""

    def __init__(self, A: np.ndarray):
        n = self.n = A.shape[0]
        self.A = A
        Bs = sym_basis(n)
        self.lyap = svec(np.transpose(A) @ Bs + Bs @ A).T      # svec(A^T B_i + B_i A), column i
        self.vI = svec(np.eye(n))
        self.box = _box_blocks(n, KAPPA_MAX)
        self.c = np.zeros(self.lyap.shape[1] + 1)
        self.c[-1] = 1.0
        self.scale = max(1.0, float(np.linalg.norm(A, 2)))
        self.P: np.ndarray | None = None

    def feasible(self, alpha: float) -> bool:
        m = self.lyap.shape[0]
        A_lmi = np.hstack([self.lyap + 2 * alpha * np.eye(m), -self.vI[:, None]])
        _, x = _solve(self.c, [(np.zeros(m), A_lmi, self.n), *self.box])
        P, A = smat(x[:-1], self.n), self.A
        ok = _certified(P, lambda P: float(np.linalg.eigvalsh(
            sym(A.T @ P + P @ A + 2 * alpha * P))[-1]), 1e-6 * self.scale)
        self.P = P if ok else self.P       # the last matrix that certified a rate
        return ok


class _DiscreteLMI:
    """min s s.t. M_v^T X M_v - rho^2 X <= s I for all vertices v, I <= X <= kappa_max I."""

    def __init__(self, vertices: Sequence[np.ndarray]):
        n = self.n = vertices[0].shape[0]
        self.vertices = vertices
        Bs = sym_basis(n)
        # svec(M_v^T B_i M_v) as column i, per vertex
        self.congr = [svec(np.transpose(M) @ Bs @ M).T for M in vertices]
        self.vI = svec(np.eye(n))
        self.box = _box_blocks(n, KAPPA_MAX)
        self.c = np.zeros(self.vI.size + 1)
        self.c[-1] = 1.0
        self.X: np.ndarray | None = None

    def feasible(self, rho: float) -> bool:
        m = self.vI.size
        shift = rho * rho * np.eye(m)
        blocks = [(np.zeros(m), np.hstack([T - shift, -self.vI[:, None]]), self.n)
                  for T in self.congr]
        _, x = _solve(self.c, blocks + self.box)
        X = smat(x[:-1], self.n)
        ok = _certified(X, lambda X: max(float(np.linalg.eigvalsh(
            sym(M.T @ X @ M - rho * rho * X))[-1]) for M in self.vertices), 1e-9)
        self.X = X if ok else self.X       # the last matrix that certified a contraction
        return ok


def lmi_decay_rate(A: np.ndarray, *, tol: float = 1e-4) -> tuple[float, np.ndarray]:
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
    return lo, lmi.P if lmi.P is not None else np.eye(lmi.n)   # P = I certifies the first lo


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
    return hi, lmi.X if lmi.X is not None else np.eye(lmi.n)   # X = I: hi > max ||M_v||


def min_condition(lmis: LinearLMI, n: int) -> tuple[float, np.ndarray] | None:
    """``min kappa`` s.t. ``I <= P <= kappa I`` and ``F_j(P) >= 0`` for the matrices
    ``lmis(P)`` (:data:`LinearLMI`) on the (n, n) variable ``P``. Returns
    ``(kappa, P / lambda_min(P))`` or ``None`` if infeasible or unsolved."""
    Bs = sym_basis(n)
    images = [lmis(B) for B in Bs]                 # images[i][j] = F_j(B_i)
    blocks = _box_blocks(n, None)
    for j in range(len(images[0])):
        G = np.stack([np.asarray(im[j], dtype=float) for im in images])
        Gv = svec(G).T                                    # column i: svec(F_j(B_i))
        blocks.append((np.zeros(Gv.shape[0]), np.hstack([-Gv, np.zeros((Gv.shape[0], 1))]),
                       G.shape[-1]))
    c = np.zeros(Bs.shape[0] + 1)
    c[-1] = 1.0
    solved, x = _solve(c, blocks)
    if not solved:
        return None
    Pv = smat(x[:-1], n)
    w = np.linalg.eigvalsh(Pv)
    if w[0] <= 0:
        return None
    return float(w[-1] / w[0]), Pv / w[0]


def is_symmetric(M: np.ndarray) -> bool:
    """True if ``M`` equals its transpose to 1e-12 relative."""
    return bool(np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max())))
