"""Condensed QP of the real-time iteration: the state increments eliminated, the inputs kept.

With ``dx_0 = x_meas - X_0`` fixed and ``dx_{k+1} = A_k dx_k + B_k du_k + c_k``
(``c_k = F(X_k, U_k) - X_{k+1}``), the stacked state increments are affine in the stacked
input increments ``du`` (4 N)::

    dx = f + Gamma du,   f_0 = dx_0,  f_{k+1} = A_k f_k + c_k,
    Gamma_{k+1} = [A_k Gamma_k[:, :4k], B_k]   (block lower triangular, 13 (N+1) x 4 N)

and the QP of :mod:`metacal.mpc.transcription` becomes the dense box-constrained QP::

    min 0.5 du^T Hc du + gc^T du   s.t.  thrust_min - U <= du <= thrust_max - U
    Hc = Gamma^T Q Gamma + Gamma^T S + S^T Gamma + R,   gc = Gamma^T (Q f + q) + S^T f + r

with ``Q``, ``S``, ``R`` the state, cross and input blocks of the stage Hessians (terminal
Hessian last in ``Q``) and ``q``, ``r`` the gradient blocks. One CasADi Function (compiled like
the QP data) evaluates ``Hc``, ``gc``, the bounds, ``Gamma`` and ``f``; the active-set solver
(qpOASES, hot-started, or DAQP) works on 4 N = 80 variables and the state increments are
recovered as ``f + Gamma du`` by a forward recursion through the stage Jacobians
(:func:`recover_increments`; ``Gamma`` itself is never formed, which keeps the work memory of
the data Function small).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from metacal.mpc.qp import ConicQP, QPSolution, _Buffered
from metacal.mpc.settings import NU, NX, MPCSettings
from metacal.mpc.transcription import Transcription, maybe_compile
from metacal.symbolic import quadrotor as quad


def _full(sparsity: ca.Sparsity, nz: ca.MX) -> ca.MX:
    """Symmetric matrix (sparse: the structural zeros of the stage Hessians, e.g. the empty
    state-input block, cost no work) from upper-triangle nonzeros."""
    Hu = ca.MX(sparsity, nz)
    return Hu + Hu.T - ca.diag(ca.diag(Hu))


def condensed_data(tr: Transcription) -> ca.Function:
    """``mpc_condensed_data(z) -> (h, g, a (0 x 4N), lba, uba, lbx, ubx, cost, A, B, f)``.

    ``A`` (nnz(A_k), N) and ``B`` (nnz(B_k), N): the nonzeros of the stage Jacobians, ``f``
    (13 (N+1)) the free response; with them :func:`recover_increments` (or
    :func:`state_increments`) forms ``dx = f + Gamma du`` by a forward recursion, so
    ``Gamma`` is never stored.

    O(N^2) condensing: with ``P_N = Q_N``, ``P_k = Q_k + A_k^T P_{k+1} A_k`` and
    ``Z_i = B_i^T P_{i+1} A_i + S_i^T``, the blocks are ``Hc_ii = R_i + B_i^T P_{i+1} B_i``,
    ``Hc_ij = Z_i Gamma_ij`` (i > j; ``Gamma_ij = A_{i-1} ... A_{j+1} B_j`` formed column by
    column, one at a time); with ``lam_N = Q_N f_N + q_N``,
    ``lam_k = Q_k f_k + q_k + A_k^T lam_{k+1}``: ``gc_j = B_j^T lam_{j+1} + S_j^T f_j + r_j``.
    """
    N, nu = tr.N, NU * tr.N
    z = ca.MX.sym("z", tr.z_size)
    x0, X, U, REF, dpar = tr.unpack(z)
    Xn, Anz, Bnz, Hnz, G, C = tr.stage.map(N, "serial")(X[:, :N], U, REF[:, :N],
                                                         ca.repmat(dpar, 1, N))
    HN, gN, CN = tr.terminal(X[:, N], REF[:, N], dpar)
    kernels = _kernels(tr)
    f = [x0 - X[:, 0]]
    for k in range(N):
        f.append(ca.mtimes(ca.MX(tr.A_sp, Anz[:, k]), f[k]) + Xn[:, k] - X[:, k + 1])
    QN = _full(tr.H_term_sp, HN)
    P, lam = ca.densify(QN), ca.mtimes(QN, f[N]) + gN
    blocks = [[None] * N for _ in range(N)]
    gc, Z = [None] * N, [None] * N
    for k in range(N - 1, -1, -1):     # backward: P_k, lam_k and the diagonal blocks
        blocks[k][k], Z[k], gc[k], P, lam = kernels["back"](
            Anz[:, k], Bnz[:, k], Hnz[:, k], G[:, k], f[k], P, lam)
    for j in range(N):           # column j: Gamma_{i,j} for i = j+1 .. N-1, one at a time
        gam = ca.densify(ca.MX(tr.B_sp, Bnz[:, j]))
        for i in range(j + 1, N):
            blocks[i][j], gam = kernels["column"](Z[i], Anz[:, i], gam)
            blocks[j][i] = blocks[i][j].T
    Hc = ca.densify(ca.horzcat(*[ca.vertcat(*[blocks[i][j] for i in range(N)])
                                 for j in range(N)]))
    lbx = ca.vec(tr.params.thrust_min - U)
    ubx = ca.vec(tr.params.thrust_max - U)
    empty = ca.MX(0, 1)
    return ca.Function("mpc_condensed_data", [z],
                       [Hc, ca.densify(ca.vertcat(*gc)), ca.MX(0, nu), empty, empty, lbx, ubx,
                        ca.sum2(C) + CN, Anz, Bnz, ca.densify(ca.vertcat(*f))],
                       ["z"], ["h", "g", "a", "lba", "uba", "lbx", "ubx", "cost", "A", "B",
                               "f"])


def _kernels(tr: Transcription) -> dict[str, ca.Function]:
    """The per-stage and per-block work of the condensing as small straight-line SX
    Functions (compiled with the data Function, called O(N) and O(N^2) times):

    - ``back(A, B, H, G, f_k, P_{k+1}, lam_{k+1}) -> (Hc_kk, Z_k, gc_k, P_k, lam_k)``;
    - ``column(Z_i, A_i, Gamma_ij) -> (Hc_ij = Z_i Gamma_ij, Gamma_{i+1,j} = A_i Gamma_ij)``.
    """
    a, b = ca.SX.sym("A", tr.A_sp.nnz()), ca.SX.sym("B", tr.B_sp.nnz())
    A, B = ca.SX(tr.A_sp, a), ca.SX(tr.B_sp, b)
    h, g = ca.SX.sym("H", tr.H_stage_sp.nnz()), ca.SX.sym("G", NX + NU)
    Hu = ca.SX(tr.H_stage_sp, h)
    H = Hu + Hu.T - ca.diag(ca.diag(Hu))
    Q, S, R = H[:NX, :NX], H[:NX, NX:], H[NX:, NX:]
    fk, P, lam = ca.SX.sym("f", NX), ca.SX.sym("P", NX, NX), ca.SX.sym("lam", NX)
    BP, AP = ca.mtimes(B.T, P), ca.mtimes(A.T, P)
    back = ca.Function("cond_back", [a, b, h, g, fk, P, lam], [
        ca.densify(R + ca.mtimes(BP, B)), ca.densify(ca.mtimes(BP, A) + S.T),
        ca.densify(ca.mtimes(B.T, lam) + ca.mtimes(S.T, fk) + g[NX:]),
        ca.densify(Q + ca.mtimes(AP, A)),
        ca.densify(ca.mtimes(Q, fk) + g[:NX] + ca.mtimes(A.T, lam))])
    z, gam = ca.SX.sym("Z", NU, NX), ca.SX.sym("gam", NX, NU)
    column = ca.Function("cond_column", [z, a, gam],
                         [ca.mtimes(z, gam), ca.densify(ca.mtimes(A, gam))])
    return {"back": back, "column": column}


def _forward_stage(tr: Transcription) -> ca.Function:
    """``(y_k, A_k, B_k, du_k, f_{k+1}) -> (y_{k+1}, dx_{k+1})`` of :func:`state_increments`
    as an SX Function (mapped over the stages: one loop body in generated C)."""
    y, a, b = ca.SX.sym("y", NX), ca.SX.sym("A", tr.A_sp.nnz()), ca.SX.sym("B", tr.B_sp.nnz())
    du, f = ca.SX.sym("du", NU), ca.SX.sym("f", NX)
    y_next = ca.mtimes(ca.SX(tr.A_sp, a), y) + ca.mtimes(ca.SX(tr.B_sp, b), du)
    return ca.Function("cond_forward", [y, a, b, du, f], [y_next, f + y_next])


def state_increments(tr: Transcription, Anz: ca.GenericCommonMX, Bnz: ca.GenericCommonMX,
                     f: ca.GenericCommonMX, du: ca.GenericCommonMX) -> ca.GenericCommonMX:
    """``[dx_0, ..., dx_N]`` (13, N+1) ``= f + Gamma du`` by the forward recursion
    ``y_0 = 0``, ``y_{k+1} = A_k y_k + B_k du_k`` (``dx_k = f_k + y_k``); symbolic (SX or MX)
    in the outputs ``A``, ``B``, ``f`` of :func:`condensed_data` and ``du`` (4 N)."""
    N = tr.N
    _, dx = _forward_stage(tr).mapaccum("cond_forward_acc", N)(
        0 * f[0:NX], Anz, Bnz, ca.reshape(du, NU, N), ca.reshape(f[NX:], NX, N))
    return ca.horzcat(f[0:NX], dx)


def recover_increments(tr: Transcription) -> ca.Function:
    """``mpc_condensed_recover(A, B, f, du) -> dw``: the increments ``[dx_0, du_0, ...,
    dx_N]`` (stage-major, :mod:`metacal.mpc.transcription`) of a condensed solution ``du``."""
    N = tr.N
    Anz, Bnz = ca.SX.sym("A", tr.A_sp.nnz(), N), ca.SX.sym("B", tr.B_sp.nnz(), N)
    f, du = ca.SX.sym("f", NX * (N + 1)), ca.SX.sym("du", NU * N)
    dx = state_increments(tr, Anz, Bnz, f, du)
    dw = ca.vertcat(*[ca.vertcat(dx[:, k], du[NU * k:NU * (k + 1)]) for k in range(N)],
                    dx[:, N])
    return ca.Function("mpc_condensed_recover", [Anz, Bnz, f, du], [dw],
                       ["A", "B", "f", "du"], ["dw"])


def normalize_node_quaternions(X: ca.GenericCommonMX) -> ca.GenericCommonMX:
    """``X`` (13, n) state trajectory (SX or MX) with every node's quaternion (wxyz) scaled
    to unit norm."""
    q = X[quad.STATE.q, :]
    q = q / ca.repmat(ca.sqrt(ca.sum1(q * q)), 4, 1)
    return ca.vertcat(X[:quad.STATE.q.start, :], q, X[quad.STATE.q.stop:, :])


def rti_update(tr: Transcription) -> ca.Function:
    """``mpc_rti_update(A, B, f, du, X, U) -> (X_next, U_next)``: the new linearization
    trajectory after a condensed solve ``du`` (4 N): ``X (13, N+1) + dx`` with every node's
    quaternion renormalized, ``U (4, N) + du`` clipped to the rotor limits (N). ``A``, ``B``,
    ``f``: the outputs of :func:`condensed_data`. The Python RTI step of
    :class:`FusedCondensedQP` and the generated C step (:mod:`metacal.mpc.codegen`) both use
    this update."""
    N = tr.N
    Anz, Bnz = ca.MX.sym("A", tr.A_sp.nnz(), N), ca.MX.sym("B", tr.B_sp.nnz(), N)
    f, du = ca.MX.sym("f", NX * (N + 1)), ca.MX.sym("du", NU * N)
    X, U = ca.MX.sym("X", NX, N + 1), ca.MX.sym("U", NU, N)
    Xn = normalize_node_quaternions(X + state_increments(tr, Anz, Bnz, f, du))
    Un = ca.fmin(ca.fmax(U + ca.reshape(du, NU, N), tr.params.thrust_min), tr.params.thrust_max)
    return ca.Function("mpc_rti_update", [Anz, Bnz, f, du, X, U], [Xn, Un],
                       ["A", "B", "f", "du", "X", "U"], ["X_next", "U_next"])


FUSED_RESIDUAL_TOL = 1e-6
"""Largest projected-gradient residual (N) of an accepted condensed solve (the fused step)."""


class FusedCondensedQP:
    """The whole RTI step on the condensed QP as one CasADi call (no Python between the
    pieces): ``z`` assembled from the inputs, the QP data (compiled), the conic solve, and
    :func:`rti_update` (compiled), evaluated through ``Function.buffer`` on fixed arrays.

    :meth:`iterate` takes ``x`` (13,), ``X`` (N+1, 13), ``U`` (N, 4), the stacked reference
    (N+1, 14) and ``d`` and returns ``(ok, X_next, U_next)`` (new arrays); a failed solve is
    ``ok = False``. A solve counts as failed unless its solution passes the optimality test
    of the box-constrained QP inside the same call: the projected-gradient residual
    ``max |du - clip(du - (Hc du + gc) / max(diag Hc), lbx, ubx)|`` at most
    :data:`FUSED_RESIDUAL_TOL` (N) -- independent of the solver's own status, which the call
    does not expose. Used for ``qp_solver="daqp"`` (the default); iteration counts are not
    reported (-1)."""

    def __init__(self, tr: Transcription, settings: MPCSettings, plugin: str, opts: dict):
        self.name = plugin
        self.tr = tr
        data = condensed_data(tr)
        data_fn, self.compiled = maybe_compile(data, settings, ("-O3",))
        update_fn, _ = maybe_compile(rti_update(tr), settings, ("-O3",))
        N = tr.N
        x, d = ca.MX.sym("x", NX), ca.MX.sym("d", tr.n_dpar)
        X, U = ca.MX.sym("X", NX, N + 1), ca.MX.sym("U", NU, N)
        REF = ca.MX.sym("REF", data.size1_in(0) - NX - NX * (N + 1) - NU * N - tr.n_dpar, 1)
        h, g, a, lba, uba, lbx, ubx, cost, Anz, Bnz, f = data_fn(
            ca.vertcat(x, ca.vec(X), ca.vec(U), REF, d))
        solver = ca.conic(f"mpc_{plugin}_fused", plugin,
                          {"h": data.sparsity_out(0), "a": data.sparsity_out(2)},
                          dict(opts, error_on_fail=False))
        du = solver(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)["x"]
        Xn, Un = update_fn(Anz, Bnz, f, du, X, U)
        step = (ca.mtimes(h, du) + g) / ca.mmax(ca.diag(h))
        residual = ca.mmax(ca.fabs(du - ca.fmin(ca.fmax(du - step, lbx), ubx)))
        self.fn = ca.Function("mpc_rti_fused", [x, X, U, REF, d],
                              [Xn, Un, cost, du, Anz, Bnz, f, residual])
        self._io = _Buffered(self.fn)
        self._cost = self._io.res[2]
        self._settings = settings
        self._recover = None
        self._split = np.cumsum([NX, NX * (N + 1), NU * N, REF.numel()])

    def reset_warm_start(self) -> None:
        """Nothing to forget: every solve starts cold."""

    def cost(self) -> float:
        """Objective of the last QP-data evaluation (at the linearization point)."""
        return float(self._cost[0])

    def solve(self, z: np.ndarray) -> QPSolution:
        """The QP alone at the flat parameter ``z`` of the transcription: its increments
        ``dw`` (for inspection; :meth:`iterate` is the RTI step)."""
        x, X, U, ref, d = np.split(np.asarray(z, dtype=float), self._split)
        ok, _, _ = self.iterate(x, X, U, ref, d)
        if self._recover is None:
            fn, _ = maybe_compile(recover_increments(self.tr), self._settings, ("-O3",))
            self._recover = fn
        io = self._io
        N = self.tr.N
        dw = np.array(self._recover(io.res[4].reshape(N, -1).T, io.res[5].reshape(N, -1).T,
                                    io.res[6], io.res[3])).ravel()
        return QPSolution(ok, dw, -1, "success" if ok else "failed")

    def iterate(self, x: np.ndarray, X: np.ndarray, U: np.ndarray, ref: np.ndarray,
                d: np.ndarray) -> tuple[bool, np.ndarray, np.ndarray]:
        """One RTI step (class docstring)."""
        io = self._io
        for buf, v in zip(io.args, (x, X, U, ref, d), strict=True):
            buf[:] = v.reshape(-1)            # row-major (N+1, 13) == col-major 13 x (N+1)
        io.eval()
        N = self.tr.N
        Xn, Un = io.res[0].reshape(N + 1, NX).copy(), io.res[1].reshape(N, NU).copy()
        self.residual = float(io.res[7][0])
        ok = self.residual <= FUSED_RESIDUAL_TOL    # False for NaN too
        return ok and bool(np.all(np.isfinite(Xn)) and np.all(np.isfinite(Un))), Xn, Un


def qrqp_options(settings: MPCSettings) -> dict:
    """Options of CasADi's ``qrqp`` conic for the condensed QP (silent)."""
    return {"max_iter": settings.qp_max_iter, "print_iter": False, "print_header": False,
            "print_info": False}


def condensed_qp(tr: Transcription, settings: MPCSettings) -> ConicQP | FusedCondensedQP:
    """qpOASES, DAQP or qrqp (``settings.qp_solver``) on the condensed QP (DAQP as the
    :class:`FusedCondensedQP` step)."""
    name = settings.qp_solver
    if name == "qpoases":
        opts = {"printLevel": "none", "sparse": False, "hessian_type": "posdef",
                "nWSR": settings.qp_max_iter}
    elif name == "qrqp":
        opts = qrqp_options(settings)
    else:
        return FusedCondensedQP(tr, settings, "daqp",
                                {"daqp": {"iter_limit": settings.qp_max_iter}})
    qp = ConicQP(name, condensed_data(tr), name, opts, settings, flags=("-O3",))
    fn, _ = maybe_compile(recover_increments(tr), settings, ("-O3",))
    rec = _Buffered(fn)
    # the recursion reads the data Function's outputs A, B, f directly (no copies)
    for i, out in enumerate((8, 9, 10)):
        rec.args[i] = qp.data.res[out]
        rec.buf.set_arg(i, memoryview(rec.args[i]))

    def recover(du: np.ndarray) -> np.ndarray:
        rec.args[3][:] = du
        rec.eval()
        return rec.res[0]

    qp.set_recovery(recover)
    return qp
