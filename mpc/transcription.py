"""QP transcription of one real-time iteration: Gauss-Newton data, sparsity, QP-data Function.

Around the shifted previous solution ``(X, U)``, the QP in the stage-interleaved increments
``w = [dx_0, du_0, dx_1, du_1, ..., dx_N]`` (nw = 17 N + 13) is::

    min 0.5 w^T H w + g^T w   s.t.  dx_0 = x_meas - X_0,
        dx_{k+1} - A_k dx_k - B_k du_k = F(X_k, U_k) - X_{k+1},
        thrust_min - U_k <= du_k <= thrust_max - U_k

with ``H = blockdiag(J_k^T W J_k) + reg I``, ``g_k = J_k^T W r_k`` and ``A_k, B_k`` the
Jacobians of ``F`` (all by CasADi AD; residuals and weights of :mod:`metacal.mpc.ocp`). One
CasADi Function (``mpc_qp_data``, compiled to native code by
:func:`metacal.symbolic.codegen.compile_shared` unless disabled) evaluates every nonzero of
``H`` (upper triangle, CSC), of the constraint matrix, ``g`` and the bounds in one call; the
sparsity is fixed at build time.

Constraint rows (OSQP form, ``l <= A w <= u``): ``[init (13); dyn_0..dyn_{N-1} (13 N);
input bounds (4 N)]``. The stage-structured form of the HPIPM solver uses only the dynamics
rows, written ``A_k dx_k + B_k du_k - dx_{k+1} = X_{k+1} - F(X_k, U_k)`` (the rows
``dyn`` negated), with the initial condition and the input bounds as simple bounds on ``w``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.sparse as sp

from metacal.mpc.ocp import OCP, stage_residual
from metacal.mpc.settings import NREF, NU, NX, MPCSettings
from metacal.symbolic.codegen import compile_enabled, compile_shared
from metacal.symbolic.params import QuadParams


def _triu_nonzeros(H: ca.SX) -> tuple[ca.SX, ca.Sparsity]:
    """Upper-triangle nonzeros of a symmetric SX matrix, CSC order, as a dense column."""
    Hu = ca.triu(H)
    return ca.vertcat(*Hu.nonzeros()), Hu.sparsity()


class Transcription:
    """The QP of one RTI step for an :class:`~metacal.mpc.ocp.OCP`: Gauss-Newton stage
    Functions, index bookkeeping (``ix`` (N+1, 13), ``iu`` (N, 4) positions of the state and
    input increments in ``w``), CSC patterns, and ``qp_data(z) -> out`` with
    ``z = [x_meas, X, U, REF, dpar]`` (flat, column-major) and
    ``out = [Px, Ax, q, l, u, cost]`` (slices in ``out_slices``)."""

    def __init__(self, ocp: OCP):
        self.ocp = ocp
        self.params, self.settings = ocp.params, ocp.settings
        N = self.N = ocp.N
        self.n_dpar = ocp.n_dpar
        W = ca.DM(self.settings.stage_weights)
        reg = self.settings.regularization
        x, u, ref, dpar = ocp.symbols()
        d = ocp.disturbance(x, dpar)
        xu = ca.vertcat(x, u)
        xn = ocp.model(x, u, d)
        r = stage_residual(x, u, ref, d, self.params, terminal=False)
        Jr = ca.jacobian(r, xu)
        H = ca.mtimes([Jr.T, ca.diag(W), Jr]) + reg * ca.SX.eye(NX + NU)
        H_nz, self.H_stage_sp = _triu_nonzeros(H)
        g = ca.mtimes(Jr.T, W * r)
        Ak, Bk = ca.jacobian(xn, x), ca.jacobian(xn, u)
        self.A_sp, self.B_sp = Ak.sparsity(), Bk.sparsity()
        cost = 0.5 * ca.dot(r, W * r)
        self.stage = ca.Function(
            "mpc_stage", [x, u, ref, dpar],
            [xn, ca.vertcat(*Ak.nonzeros()), ca.vertcat(*Bk.nonzeros()), H_nz, g, cost],
            ["x", "u", "ref", "dpar"], ["x_next", "A_nz", "B_nz", "H_nz", "g", "cost"])
        rN = stage_residual(x, u, ref, d, self.params, terminal=True)
        JN = ca.jacobian(rN, x)
        PN = ca.DM(ocp.P_terminal)
        HN = ca.mtimes([JN.T, PN, JN]) + reg * ca.SX.eye(NX)
        HN_nz, self.H_term_sp = _triu_nonzeros(HN)
        gN = ca.mtimes(JN.T, ca.mtimes(PN, rN))
        costN = 0.5 * ca.dot(rN, ca.mtimes(PN, rN))
        self.terminal = ca.Function("mpc_terminal", [x, ref, dpar], [HN_nz, gN, costN],
                                    ["x", "ref", "dpar"], ["H_nz", "g", "cost"])

        self.nw = (NX + NU) * N + NX
        self.nc = NX * (N + 1) + NU * N
        self.ix = np.array([k * (NX + NU) + np.arange(NX) for k in range(N + 1)])
        self.iu = np.array([k * (NX + NU) + NX + np.arange(NU) for k in range(N)])
        self.z_size = NX + NX * (N + 1) + NU * N + NREF * (N + 1) + self.n_dpar
        self._build_sparsity()
        self._build_qp_function()

    # entries of A from the value vector vals = [1, -A_nz (per stage), -B_nz (per stage)]
    # through a fixed permutation A_perm.
    def _build_sparsity(self) -> None:
        N = self.N
        nA, nB = self.A_sp.nnz(), self.B_sp.nnz()
        rows, cols, src = [], [], []
        for j in range(NX):                          # init: dx_0
            rows.append(j), cols.append(self.ix[0, j]), src.append(0)
        a_r, a_c = self.A_sp.get_triplet()
        b_r, b_c = self.B_sp.get_triplet()
        for k in range(N):
            r0 = NX * (k + 1)
            for j in range(NX):
                rows.append(r0 + j), cols.append(self.ix[k + 1, j]), src.append(0)
            for n, (i, j) in enumerate(zip(a_r, a_c)):
                rows.append(r0 + i), cols.append(self.ix[k, j]), src.append(1 + k * nA + n)
            for n, (i, j) in enumerate(zip(b_r, b_c)):
                rows.append(r0 + i), cols.append(self.iu[k, j]),
                src.append(1 + N * nA + k * nB + n)
            rb = NX * (N + 1) + NU * k
            for j in range(NU):
                rows.append(rb + j), cols.append(self.iu[k, j]), src.append(0)
        M = sp.coo_matrix((np.asarray(src, float) + 1.0, (rows, cols)),
                          shape=(self.nc, self.nw)).tocsc()
        M.sort_indices()
        if M.nnz != len(src):
            raise RuntimeError("duplicate entries in the QP constraint pattern")
        self.A_perm = (M.data - 1.0).astype(np.int64)
        self.A_indices, self.A_indptr = M.indices.copy(), M.indptr.copy()
        # P: block diagonal, stage blocks (17) then terminal (13) -- CSC of the upper
        # triangle is the concatenation of the blocks' own CSC upper triangles.
        blocks = [self.H_stage_sp] * N + [self.H_term_sp]
        Pr, Pc = [], []
        off = 0
        for spb in blocks:
            r_, c_ = spb.get_triplet()
            Pr += [off + i for i in r_]
            Pc += [off + j for j in c_]
            off += spb.size1()
        Pm = sp.csc_matrix((np.arange(len(Pr), dtype=float) + 1.0, (Pr, Pc)),
                           shape=(self.nw, self.nw))
        Pm.sort_indices()
        if not np.array_equal(Pm.data, np.arange(len(Pr), dtype=float) + 1.0):
            raise RuntimeError("unexpected Hessian nonzero order")
        self.P_indices, self.P_indptr = Pm.indices.copy(), Pm.indptr.copy()
        self.nnzP, self.nnzA = len(Pr), len(src)

    def P_sparsity(self) -> ca.Sparsity:
        """Upper-triangular CSC pattern of H (nw, nw)."""
        return ca.Sparsity(self.nw, self.nw, self.P_indptr.tolist(), self.P_indices.tolist())

    def A_sparsity(self) -> ca.Sparsity:
        """CSC pattern of the OSQP-form constraint matrix (nc, nw)."""
        return ca.Sparsity(self.nc, self.nw, self.A_indptr.tolist(), self.A_indices.tolist())

    def unpack(self, z: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX, ca.MX]:
        """Split the flat parameter ``z`` into ``x0 (13), X (13, N+1), U (4, N),
        REF (14, N+1), dpar``."""
        N, o = self.N, 0
        x0 = z[o:o + NX]
        o += NX
        X = ca.reshape(z[o:o + NX * (N + 1)], NX, N + 1)
        o += NX * (N + 1)
        U = ca.reshape(z[o:o + NU * N], NU, N)
        o += NU * N
        REF = ca.reshape(z[o:o + NREF * (N + 1)], NREF, N + 1)
        o += NREF * (N + 1)
        return x0, X, U, REF, z[o:o + self.n_dpar]

    def qp_expressions(self, z: ca.MX) -> dict[str, ca.MX]:
        """The QP of the module docstring at ``z`` as MX: ``Px`` (upper-triangle nonzeros of
        H), ``Ax`` (nonzeros of A, OSQP form), ``q``, ``l``, ``u`` and ``cost``."""
        N = self.N
        x0, X, U, REF, dpar = self.unpack(z)
        smap = self.stage.map(N, "serial")
        Xn, Anz, Bnz, Hnz, G, C = smap(X[:, :N], U, REF[:, :N], ca.repmat(dpar, 1, N))
        HN, gN, CN = self.terminal(X[:, N], REF[:, N], dpar)
        vals = ca.vertcat(ca.MX(1.0), -ca.vec(Anz), -ca.vec(Bnz))
        eq = ca.vertcat(x0 - X[:, 0], ca.vec(Xn - X[:, 1:]))
        return {"Px": ca.vertcat(ca.vec(Hnz), HN), "Ax": vals[self.A_perm.tolist()],
                "q": ca.vertcat(ca.vec(G), gN),
                "l": ca.vertcat(eq, ca.vec(self.params.thrust_min - U)),
                "u": ca.vertcat(eq, ca.vec(self.params.thrust_max - U)),
                "cost": ca.sum2(C) + CN}

    def _build_qp_function(self) -> None:
        z = ca.MX.sym("z", self.z_size)
        e = self.qp_expressions(z)
        self.out_slices, o = {}, 0
        for name, n in (("Px", self.nnzP), ("Ax", self.nnzA), ("q", self.nw), ("l", self.nc),
                        ("u", self.nc), ("cost", 1)):
            self.out_slices[name] = slice(o, o + n)
            o += n
        self.out_size = o
        out = ca.vertcat(*(e[k] for k in ("Px", "Ax", "q", "l", "u", "cost")))
        self.qp_data, self.qp_data_compiled = maybe_compile(
            ca.Function("mpc_qp_data", [z], [out], ["z"], ["out"]), self.settings)


def maybe_compile(fn: ca.Function, settings: MPCSettings,
                  flags: tuple[str, ...] = ("-O2",)) -> tuple[ca.Function, bool]:
    """``(compiled fn, True)`` when ``settings.codegen`` and compilation are enabled and a
    compiler works (C flags ``flags``), else ``(fn, False)``."""
    if settings.codegen and compile_enabled():
        compiled = compile_shared(fn, flags)
        if compiled is not None:
            return compiled, True
    return fn, False


_TRANSCRIPTIONS: dict = {}


def transcription(params: QuadParams, settings: MPCSettings, model: ca.Function | None = None,
                  disturbance_model: ca.Function | None = None) -> Transcription:
    """The :class:`Transcription` of ``(params, settings)``, cached when the default model
    and no disturbance model are used (building one takes about a second)."""
    if model is not None or disturbance_model is not None:
        return Transcription(OCP(params, settings, model, disturbance_model))
    key = (params, settings)
    if key not in _TRANSCRIPTIONS:
        _TRANSCRIPTIONS[key] = Transcription(OCP(params, settings, None, None))
    return _TRANSCRIPTIONS[key]
