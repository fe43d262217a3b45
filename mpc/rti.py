"""Real-time iteration (RTI) of the NMPC: one Gauss-Newton SQP step per control step.

Each step shifts the previous solution by the elapsed time (linear interpolation between
nodes), evaluates the QP of :mod:`metacal.mpc.transcription` around it and solves it with the
backend of :mod:`metacal.mpc.qp` chosen by ``MPCSettings.qp_solver``. A solve that fails is
answered by the fallback chain: the shifted previous solution for at most ``max_shifted``
consecutive steps, then the caller's fallback controller (hover thrust if none). A step whose
state, ``d_hat`` or reference is not finite (a sensor dropout) is answered the same way
without a solve and counted in ``MPC.rejected``; the first step with finite inputs solves
again. No state constraints; the thrust limits are hard.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import casadi as ca
import numpy as np

from metacal import MetacalError
from metacal.mpc.nlp import solve_nlp
from metacal.mpc.qp import QPSolution, make_qp
from metacal.mpc.settings import (
    NREF,
    NU,
    NX,
    STATUS_FALLBACK,
    STATUS_OK,
    STATUS_SHIFTED,
    HorizonReference,
    MPCResult,
    MPCSettings,
)
from metacal.mpc.transcription import transcription
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.flatness import flat_state
from metacal.symbolic.params import QuadParams


def shift_matrices(N: int, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Interpolation matrices ``(M_x (N+1, N+1), M_u (N, N))`` of a shift by ``s`` MPC steps:
    node ``k`` takes the value at ``k + s`` (linear between nodes, the last node held), i.e.
    ``X_shifted = M_x X`` for ``X`` (N+1, 13) and ``U_shifted = M_u U``."""
    def matrix(n_nodes: int) -> np.ndarray:
        tk = np.arange(n_nodes) + s
        i0 = np.minimum(np.floor(tk).astype(int), n_nodes - 1)
        i1 = np.minimum(i0 + 1, n_nodes - 1)
        a = np.where(i0 == i1, 0.0, tk - np.floor(tk))
        M = np.zeros((n_nodes, n_nodes))
        M[np.arange(n_nodes), i0] += 1.0 - a
        M[np.arange(n_nodes), i1] += a
        return M

    return matrix(N + 1), matrix(N)


class MPC:
    """One RTI-NMPC instance (own QP workspace and warm start; shared symbolic problem).

    - ``params``: nominal vehicle (prediction model and thrust limits).
    - ``model``: optional prediction model ``(x (13), u (4), d (3)) -> x_next (13)`` at step
      ``settings.dt`` (default: RK4 of the nominal dynamics). E.g. a linearization for tests.
    - ``disturbance_model``: optional ``(x (13), theta (n,)) -> d (3)`` (m/s^2, world); then
      the ``d_hat`` argument of :meth:`step` is ``theta`` and the disturbance is propagated
      along the predicted states.
    - ``fallback``: optional callable ``fallback(x (13,), ref, d_hat) -> u (4,)`` used after
      ``max_shifted`` consecutive failures (or on a failure with no previous solution); it
      may see non-finite ``x`` or ``d_hat`` (a rejected step), and a non-finite command it
      returns is replaced by the last command (hover thrust before the first).

    ``rejected`` counts the steps whose inputs were not finite (module docstring).
    """

    def __init__(self, params: QuadParams, settings: MPCSettings | None = None, *,
                 model: ca.Function | None = None, disturbance_model: ca.Function | None = None,
                 fallback: Callable[[np.ndarray, HorizonReference, np.ndarray], np.ndarray]
                 | None = None):
        if not isinstance(params, QuadParams):
            raise MetacalError("params must be a QuadParams")
        settings = MPCSettings() if settings is None else settings
        if not isinstance(settings, MPCSettings):
            raise MetacalError("settings must be an MPCSettings")
        self.params, self.settings, self.fallback = params, settings, fallback
        self.problem = pb = transcription(params, settings, model, disturbance_model)
        self.N = pb.N
        self.qp = make_qp(pb, settings)
        self._z = np.zeros(pb.z_size)
        o = 0
        self._z_x0 = slice(o, o + NX)
        o += NX
        self._z_X = slice(o, o + NX * (self.N + 1))
        o += NX * (self.N + 1)
        self._z_U = slice(o, o + NU * self.N)
        o += NU * self.N
        self._z_ref = slice(o, o + NREF * (self.N + 1))
        o += NREF * (self.N + 1)
        self._z_d = slice(o, o + pb.n_dpar)
        self._shift_cache: dict = {}
        self.reset()

    # -- state
    def reset(self) -> None:
        """Forget the warm start and the failure counter."""
        self.X = None          # (N+1, 13) current linearization trajectory
        self.U = None          # (N, 4)
        self.qp.reset_warm_start()
        self._failures = 0
        self.last = None
        self.rejected = 0

    def cold_start(self, x: np.ndarray, ref: HorizonReference, d_hat: np.ndarray) -> None:
        """Linearization trajectory from the flat states of the reference (with ``d``
        compensated, held d only) and the feed-forward thrusts."""
        d = np.asarray(d_hat, dtype=float)[:3] if self.problem.ocp.disturbance_model is None \
            else np.zeros(3)
        N = self.N
        X = np.empty((N + 1, NX))
        for k in range(N + 1):
            X[k] = flat_state(ref.p[k], ref.v[k], ref.a[k] - d, ref.yaw[k], ref.j[k],
                              ref.yaw_rate[k])
        acc = np.linalg.norm(ref.a[:N] - d - quad.GRAVITY_W, axis=1)
        U = np.repeat((self.params.mass * acc / 4.0)[:, None], NU, axis=1)
        self.X, self.U = X, np.clip(U, self.params.thrust_min, self.params.thrust_max)
        self.qp.reset_warm_start()

    def warm_start(self, X: np.ndarray, U: np.ndarray) -> None:
        """Set the linearization trajectory: X (N+1, 13), U (N, 4) N."""
        X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
        if X.shape != (self.N + 1, NX) or U.shape != (self.N, NU):
            raise MetacalError(f"warm start needs X ({self.N + 1}, 13) and U ({self.N}, 4)")
        self.X, self.U = X.copy(), U.copy()
        self.qp.reset_warm_start()

    def _shift_matrices(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """:func:`shift_matrices` of this horizon, cached per s."""
        key = round(s, 9)
        mats = self._shift_cache.get(key)
        if mats is None:
            mats = self._shift_cache[key] = shift_matrices(self.N, s)
        return mats

    def shift(self, elapsed: float | None = None) -> None:
        """Advance the warm start by ``elapsed`` s (default one MPC step) by linear
        interpolation between nodes, holding the last node/input; quaternions renormalized."""
        if self.X is None:
            return
        s = 1.0 if elapsed is None else float(elapsed) / self.settings.dt
        if s <= 0:
            return
        Mx, Mu = self._shift_matrices(s)
        X = Mx @ self.X
        q = X[:, quad.STATE.q]
        q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
        self.U = Mu @ self.U
        self.X = X

    # -- solve
    def _check(self, x: np.ndarray, ref: HorizonReference, d_hat: np.ndarray) -> tuple[np.ndarray,
               np.ndarray]:
        """``(x, d)`` as float vectors; a wrong shape or type raises (a programming error),
        non-finite values do not (the step is rejected instead)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (NX,):
            raise MetacalError(f"state must be 13 numbers, got shape {x.shape}")
        if not isinstance(ref, HorizonReference) or ref.nodes != self.N + 1:
            raise MetacalError(f"reference must be a HorizonReference with {self.N + 1} nodes")
        d = np.asarray(d_hat, dtype=float).reshape(-1)
        if d.shape != (self.problem.n_dpar,):
            raise MetacalError(f"d_hat must be {self.problem.n_dpar} numbers, got {d.shape}")
        return x, d

    def iterate(self, x: np.ndarray, ref: HorizonReference, d_hat: np.ndarray) -> MPCResult:
        """One RTI (Gauss-Newton SQP) step on the current linearization, without shifting.

        x (13,) measured state; ref over the N+1 nodes; d_hat (3,) m/s^2 world (or theta).
        Returns the first input; on success the linearization trajectory becomes the new
        iterate. On failure, or when an input is not finite (counted in ``rejected``, no
        solve): shifted previous solution, then the fallback.
        """
        t0 = time.perf_counter()
        x, d = self._check(x, ref, d_hat)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(d))
                and np.all(np.isfinite(ref.stacked()))):
            self.rejected += 1
            return self._failed(x, ref, d, QPSolution(False, None, 0, "non-finite input"), t0)
        if self.X is None:
            self.cold_start(x, ref, d)
        pb = self.problem
        z = self._z
        z[self._z_x0] = x
        z[self._z_X] = self.X.ravel()           # (N+1, 13) row-major == 13 x (N+1) col-major
        z[self._z_U] = self.U.ravel()
        z[self._z_ref] = ref.stacked().ravel()
        z[self._z_d] = d
        if hasattr(self.qp, "iterate"):        # the fused RTI step (condensing)
            ok, X, U = self.qp.iterate(x, self.X, self.U, ref.stacked(), d)
            sol = QPSolution(ok, None, -1, "success" if ok else "failed")
            if ok:
                self.X, self.U = X, U
        else:
            sol = self.qp.solve(z)
        if sol.ok and sol.dw is None:
            self._failures = 0
            u, status = self.U[0].copy(), STATUS_OK
        elif sol.ok:
            dw = sol.dw
            self.X = self.X + dw[pb.ix]
            self.X[:, quad.STATE.q] /= np.linalg.norm(self.X[:, quad.STATE.q], axis=1,
                                                      keepdims=True)
            self.U = np.clip(self.U + dw[pb.iu], self.params.thrust_min, self.params.thrust_max)
            self._failures = 0
            u, status = self.U[0].copy(), STATUS_OK
        else:
            return self._failed(x, ref, d, sol, t0)
        self.last = MPCResult(u, status, sol.iterations, sol.status, time.perf_counter() - t0)
        return self.last

    def _failed(self, x: np.ndarray, ref: HorizonReference, d: np.ndarray, sol: QPSolution,
                t0: float) -> MPCResult:
        """The fallback chain of a failed or rejected step (module docstring)."""
        self._failures += 1
        self.qp.reset_warm_start()
        if self.last is not None and self.X is not None and \
                self._failures <= self.settings.max_shifted and \
                self.last.status != STATUS_FALLBACK:
            u, status = self.U[0].copy(), STATUS_SHIFTED   # already shifted by step()
        else:
            u, status = self._fallback(x, ref, d), STATUS_FALLBACK
            self.X = None                   # next success starts from the reference
        self.last = MPCResult(u, status, sol.iterations, sol.status, time.perf_counter() - t0)
        return self.last

    def _fallback(self, x: np.ndarray, ref: HorizonReference, d: np.ndarray) -> np.ndarray:
        if self.fallback is not None:
            u = np.asarray(self.fallback(x, ref, d), dtype=float).reshape(NU)
        else:
            u = quad.hover_input(self.params)
        if not np.all(np.isfinite(u)):
            u = self.last.u if self.last is not None else quad.hover_input(self.params)
        return np.clip(u, self.params.thrust_min, self.params.thrust_max)

    def step(self, x: np.ndarray, ref: HorizonReference, d_hat: np.ndarray,
             elapsed: float | None = None) -> MPCResult:
        """One control step: shift the previous solution by ``elapsed`` s (default ``dt``;
        not on the first call), then one RTI step. Returns :class:`MPCResult`."""
        if self.last is not None:
            self.shift(elapsed)
        return self.iterate(x, ref, d_hat)

    def cost(self) -> float:
        """Objective of the last QP data evaluation (at the linearization point)."""
        return self.qp.cost()

    def solve_ipopt(self, x: np.ndarray, ref: HorizonReference, d_hat: np.ndarray,
                    X0: np.ndarray | None = None, U0: np.ndarray | None = None) -> tuple[np.ndarray,
                    np.ndarray, dict]:
        """Full NLP solve by ipopt on the same problem (exact Hessian).

        Returns ``(U (N, 4) N, X (N+1, 13), stats dict with 'success', 'time', 'iter')``.
        The initial guess is the current warm start, else the reference (cold start).
        """
        x, d = self._check(x, ref, d_hat)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(d))):
            raise MetacalError("solve_ipopt needs a finite state and d_hat")
        if X0 is None or U0 is None:
            saved = (self.X, self.U)
            if self.X is None:
                self.cold_start(x, ref, d)
            X0, U0 = self.X, self.U
            self.X, self.U = saved
        return solve_nlp(self.problem.ocp, x, ref.stacked(), d, X0, U0)
