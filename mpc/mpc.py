"""Nonlinear MPC tracker fed by the disturbance estimate, solved by real-time iteration.

Prediction model: the 13-state quadrotor of :mod:`metacal.symbolic.quadrotor` discretized by
its RK4 step ``x_{k+1} = F(x_k, u_k, d)`` with step ``dt`` (default 0.05 s), rotor thrusts
``u_k`` (4,) in N bounded by ``[thrust_min, thrust_max]`` of :class:`QuadParams`, and the
disturbance estimate ``d`` (3,) (m/s^2, world ENU) held constant over the horizon (or, as an
option, ``d_k = disturbance_model(x_k, theta)`` propagated along the predicted states).

Optimal-control problem over the horizon ``N`` (default 20), multiple shooting::

    min  sum_{k<N} 0.5 |r_k(x_k, u_k)|^2_W  +  0.5 |r_N(x_N)|^2_P
    s.t. x_0 = x_measured,  x_{k+1} = F(x_k, u_k, d),  thrust_min <= u_k <= thrust_max

with the residuals (reference ``p, v, a, j, yaw, yaw_rate`` at ``t + k dt``)::

    r_k = [p - p_ref, v - v_ref, e_R, omega - omega_ref, u - u_ff]    (17,)
    r_N = [p - p_ref, v - v_ref, e_R, omega - omega_ref]              (12,)
    e_R = 0.5 vee(R_ref^T R - R^T R_ref)         attitude error, ~ rotation angle (rad)

where ``R_ref``, ``omega_ref`` (body, rad/s) and the collective thrust ``m |a_ref - d - g|``
follow from differential flatness (:func:`metacal.symbolic.flatness.flat_attitude`) applied
to ``a_ref - d``: the reference attitude and the feed-forward thrust ``u_ff`` (per rotor, a
quarter of the collective) already compensate the estimated disturbance, so with a correct
``d`` the reference is an equilibrium of the model and tracking has no offset.
``W = diag(w_position, w_velocity, w_attitude, w_rate, w_input)``. ``P`` is either the stage
weights times ``terminal_scale`` or (default) the discrete-LQR cost-to-go of the
hover-linearized model in the reduced coordinates ``[p, v, e_R, omega]`` (the quaternion has
4 entries but 3 degrees of freedom; ``e_R ~ 2 q_xyz`` near hover, so the reduction is
``T = diag(I3, I3, 2 I3, I3)`` on ``[p, v, q_xyz, omega]``).

Real-time iteration (RTI): one Gauss-Newton SQP step per control step. Around the shifted
previous solution ``(X, U)``, the QP in ``w = [dx_0, du_0, dx_1, du_1, ..., dx_N]`` is::

    min 0.5 w^T H w + g^T w   s.t.  dx_0 = x_meas - X_0,
        dx_{k+1} - A_k dx_k - B_k du_k = F(X_k, U_k) - X_{k+1},
        thrust_min - U_k <= du_k <= thrust_max - U_k

with ``H = blockdiag(J_k^T W J_k) + reg I``, ``g_k = J_k^T W r_k`` and ``A_k, B_k`` the
Jacobians of ``F`` (all by CasADi AD). One CasADi Function (``mpc_qp_data``, optionally
compiled to C with gcc) evaluates every nonzero of ``H`` (upper triangle, CSC) and of the
constraint matrix, ``g`` and the bounds in one call; the sparsity is fixed at build time and
OSQP is set up once and then only updated and warm-started.

Limitations: the QP is solved to OSQP's (ADMM) tolerance, not exactly; no state
constraints; a solve that does not reach ``solved``/``solved inaccurate`` is a failure and
triggers the fallback chain (shifted previous solution for at most ``max_shifted`` steps,
then the caller's fallback controller, or hover thrust if none).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from metacal import MetacalError
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import rotations as rot
from metacal.symbolic.flatness import flat_attitude, flat_state
from metacal.symbolic.params import QuadParams

NX, NU = quad.NX, quad.NU
NR_STAGE, NR_TERMINAL = 17, 12
NREF = 14
"""Per-node reference vector: p (3), v (3), a (3), j (3), yaw (1), yaw_rate (1)."""

STATUS_OK, STATUS_SHIFTED, STATUS_FALLBACK = 0, 1, 2
STATUS_NAMES = {STATUS_OK: "ok", STATUS_SHIFTED: "shifted", STATUS_FALLBACK: "fallback"}


def _vec3(name: str, value) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.repeat(arr, 3)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise MetacalError(f"{name} must be 3 finite non-negative numbers, got {value!r}")
    return tuple(float(a) for a in arr)


@dataclass(frozen=True)
class MPCSettings:
    """MPC configuration (frozen; unknown keys rejected by :meth:`from_dict`).

    Weights are the diagonal of ``W`` in ``0.5 r^T W r`` (see module docstring), per axis:

    - ``w_position`` (3,) 1/m^2 on ``p - p_ref`` (world);
    - ``w_velocity`` (3,) s^2/m^2 on ``v - v_ref`` (world);
    - ``w_attitude`` (3,) 1/rad^2 on the attitude error ``e_R`` (body; roll, pitch, yaw);
    - ``w_rate`` (3,) s^2/rad^2 on ``omega - omega_ref`` (body);
    - ``w_input`` 1/N^2 on each rotor's deviation from the feed-forward thrust (= hover thrust
      at rest with ``d = 0``).

    ``terminal``: ``"lqr"`` (DARE cost-to-go of the hover linearization at step ``dt``) or
    ``"stage"`` (stage state weights times ``terminal_scale``). ``qp_*``: OSQP settings
    (``qp_scaling`` = OSQP's Ruiz scaling iterations: 0 by default because re-scaling on
    every matrix update costs ~0.3 ms here, more than the iterations it saves).
    ``max_shifted``: consecutive failed solves answered by the shifted previous solution
    before the fallback controller takes over. ``codegen``: compile the QP-data Function with
    gcc (cached in the temp directory; falls back to the interpreted Function without gcc).
    """

    horizon: int = 20
    dt: float = 0.05
    w_position: tuple[float, float, float] = (60.0, 60.0, 80.0)
    w_velocity: tuple[float, float, float] = (4.0, 4.0, 4.0)
    w_attitude: tuple[float, float, float] = (2.0, 2.0, 1.0)
    w_rate: tuple[float, float, float] = (0.05, 0.05, 0.05)
    w_input: float = 0.5
    terminal: str = "lqr"
    terminal_scale: float = 10.0
    regularization: float = 1e-8
    qp_eps_abs: float = 1e-3
    qp_eps_rel: float = 1e-3
    qp_max_iter: int = 200
    qp_rho: float = 0.1
    qp_polish: bool = False
    qp_scaling: int = 0
    max_shifted: int = 5
    codegen: bool = True

    def __post_init__(self):
        for key in ("w_position", "w_velocity", "w_attitude", "w_rate"):
            object.__setattr__(self, key, _vec3(key, getattr(self, key)))
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise MetacalError(f"horizon must be a positive integer, got {self.horizon!r}")
        for key in ("dt", "qp_eps_abs", "qp_eps_rel", "qp_rho", "terminal_scale"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val) \
                    or val <= 0:
                raise MetacalError(f"{key} must be a positive number, got {val!r}")
            object.__setattr__(self, key, float(val))
        for key in ("w_input", "regularization"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val) \
                    or val < 0:
                raise MetacalError(f"{key} must be a non-negative number, got {val!r}")
            object.__setattr__(self, key, float(val))
        for key in ("qp_max_iter", "max_shifted", "qp_scaling"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int) or val < 0:
                raise MetacalError(f"{key} must be a non-negative integer, got {val!r}")
        if self.qp_max_iter < 1:
            raise MetacalError("qp_max_iter must be at least 1")
        if self.terminal not in ("lqr", "stage"):
            raise MetacalError(f"terminal must be 'lqr' or 'stage', got {self.terminal!r}")

    def replace(self, **changes) -> MPCSettings:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, data: dict) -> MPCSettings:
        if not isinstance(data, dict):
            raise MetacalError("MPC settings must be a table")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise MetacalError(f"unknown MPC setting(s): {', '.join(unknown)}")
        return cls(**data)

    @property
    def stage_weights(self) -> np.ndarray:
        """(17,) diagonal of W."""
        return np.concatenate([self.w_position, self.w_velocity, self.w_attitude, self.w_rate,
                               np.full(NU, self.w_input)])


@dataclass(frozen=True)
class HorizonReference:
    """Reference at the ``N + 1`` horizon nodes ``t + k dt`` (world ENU, SI).

    p, v, a, j: (N+1, 3) in m, m/s, m/s^2, m/s^3; yaw, yaw_rate: (N+1,) rad, rad/s.
    """

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray

    def __post_init__(self):
        n = np.asarray(self.p).shape[0] if np.ndim(self.p) == 2 else -1
        for key in ("p", "v", "a", "j"):
            arr = np.asarray(getattr(self, key), dtype=float)
            if arr.ndim != 2 or arr.shape != (n, 3):
                raise MetacalError(f"reference {key} must have shape (N+1, 3), got {arr.shape}")
            object.__setattr__(self, key, arr)
        for key in ("yaw", "yaw_rate"):
            arr = np.asarray(getattr(self, key), dtype=float).reshape(-1)
            if arr.shape != (n,):
                raise MetacalError(f"reference {key} must have shape ({n},), got {arr.shape}")
            object.__setattr__(self, key, arr)
        if not all(np.all(np.isfinite(getattr(self, k))) for k in self.__dataclass_fields__):
            raise MetacalError("reference contains non-finite values")

    @property
    def nodes(self) -> int:
        return self.p.shape[0]

    def stacked(self) -> np.ndarray:
        """(N+1, 14) rows ``[p, v, a, j, yaw, yaw_rate]``."""
        return np.hstack([self.p, self.v, self.a, self.j, self.yaw[:, None],
                          self.yaw_rate[:, None]])

    @classmethod
    def hover(cls, nodes: int, position=(0.0, 0.0, 0.0), yaw: float = 0.0) -> HorizonReference:
        z = np.zeros((nodes, 3))
        return cls(np.tile(np.asarray(position, dtype=float), (nodes, 1)), z, z, z,
                   np.full(nodes, float(yaw)), np.zeros(nodes))

    @classmethod
    def from_samples(cls, samples) -> HorizonReference:
        """From a sequence of N+1 objects with fields p, v, a, j (3,), yaw, yaw_rate."""
        def get(k, shape):
            return np.array([np.reshape(np.asarray(getattr(s, k), dtype=float), shape)
                             for s in samples])
        return cls(get("p", 3), get("v", 3), get("a", 3), get("j", 3), get("yaw", ()),
                   get("yaw_rate", ()))


@dataclass
class MPCResult:
    """One control step: u (4,) rotor thrusts N; status (0 ok, 1 shifted, 2 fallback);
    qp_iter (OSQP iterations); qp_status (OSQP status string); solve_time (s, whole step)."""

    u: np.ndarray
    status: int
    qp_iter: int
    qp_status: str
    solve_time: float

    @property
    def status_name(self) -> str:
        return STATUS_NAMES[self.status]


# ----------------------------------------------------------------------------- symbolic part

def _stage_residual(x, u, ref, d, params: QuadParams, terminal: bool):
    """Residual r_k (17,) or r_N (12,) on CasADi expressions; ref (14,), d (3,)."""
    p_ref, v_ref, a_ref, j_ref = ref[0:3], ref[3:6], ref[6:9], ref[9:12]
    yaw, yaw_rate = ref[12], ref[13]
    R_ref, acc, omega_ref = flat_attitude(a_ref - d, yaw, j_ref, yaw_rate)
    R = rot.rotation_matrix_from_quaternion_wxyz(x[quad.STATE.q])
    e_R = 0.5 * rot.vee(ca.mtimes(R_ref.T, R) - ca.mtimes(R.T, R_ref))
    parts = [x[quad.STATE.p] - p_ref, x[quad.STATE.v] - v_ref, e_R,
             x[quad.STATE.omega] - omega_ref]
    if not terminal:
        u_ff = params.mass * acc / 4.0
        parts.append(u - u_ff)
    return ca.vertcat(*parts)


def _triu_nonzeros(H: ca.SX) -> ca.SX:
    """Upper-triangle nonzeros of a symmetric SX matrix, CSC order, as a dense column."""
    Hu = ca.triu(H)
    return ca.vertcat(*Hu.nonzeros()), Hu.sparsity()


def lqr_terminal_weight(params: QuadParams, settings: MPCSettings, model: ca.Function):
    """(12, 12) terminal weight on ``[p - p_ref, v - v_ref, e_R, omega]``: the DARE solution
    of the hover linearization of ``model`` (step ``dt``) with the stage weights, mapped from
    the reduced state ``[p, v, q_xyz, omega]`` via ``e_R ~ 2 q_xyz``."""
    import scipy.linalg

    A, B = _reduced_hover_linearization(params, model)
    w = settings.stage_weights
    T = np.diag(np.r_[np.ones(6), 2 * np.ones(3), np.ones(3)])
    Q = T @ np.diag(w[:12]) @ T
    R = np.diag(w[12:]) + 1e-12 * np.eye(NU)
    Pz = scipy.linalg.solve_discrete_are(A, B, Q, R)
    Ti = np.linalg.inv(T)
    return Ti @ Pz @ Ti


def reduced_indices() -> np.ndarray:
    """Indices of the reduced state ``[p, v, q_xyz, omega]`` (12,) in the 13-state vector."""
    return np.r_[0:6, 7:10, 10:13]


def _reduced_hover_linearization(params: QuadParams, model: ca.Function):
    x, u, d = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("d", 3)
    xn = model(x, u, d)
    lin = ca.Function("lin", [x, u, d], [ca.jacobian(xn, x), ca.jacobian(xn, u)])
    A, B = lin(quad.hover_state(), quad.hover_input(params), np.zeros(3))
    idx = reduced_indices()
    return np.array(A)[np.ix_(idx, idx)], np.array(B)[idx]


class _Problem:
    """The symbolic OCP, built once per (params, settings, model): QP-data Function, sparsity,
    and the NLP for the ipopt reference path."""

    def __init__(self, params: QuadParams, settings: MPCSettings, model: ca.Function | None,
                 disturbance_model: ca.Function | None):
        self.params, self.settings = params, settings
        N = self.N = settings.horizon
        self.model = model if model is not None else quad.build_discrete_dynamics(
            params, settings.dt, name="mpc_model")
        if self.model.n_in() != 3 or self.model.size1_in(0) != NX or \
                self.model.size1_in(1) != NU or self.model.size1_in(2) != 3:
            raise MetacalError("model must be a Function (x (13), u (4), d (3)) -> x_next (13)")
        self.disturbance_model = disturbance_model
        if disturbance_model is None:
            self.n_dpar = 3
        else:
            if disturbance_model.n_in() != 2 or disturbance_model.size1_in(0) != NX or \
                    disturbance_model.size_out(0) != (3, 1):
                raise MetacalError("disturbance_model must be a Function (x (13), theta) -> d (3)")
            self.n_dpar = disturbance_model.numel_in(1)

        W = ca.DM(settings.stage_weights)
        if settings.terminal == "lqr":
            P = lqr_terminal_weight(params, settings, self.model)
        else:
            P = np.diag(settings.stage_weights[:12]) * settings.terminal_scale
        self.P_terminal = P
        reg = settings.regularization

        x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
        ref, dpar = ca.SX.sym("ref", NREF), ca.SX.sym("dpar", self.n_dpar)
        d = self._disturbance(x, dpar)
        xu = ca.vertcat(x, u)
        xn = self.model(x, u, d)
        r = _stage_residual(x, u, ref, d, params, terminal=False)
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
        rN = _stage_residual(x, u, ref, d, params, terminal=True)
        JN = ca.jacobian(rN, x)
        PN = ca.DM(P)
        HN = ca.mtimes([JN.T, PN, JN]) + reg * ca.SX.eye(NX)
        HN_nz, self.H_term_sp = _triu_nonzeros(HN)
        gN = ca.mtimes(JN.T, ca.mtimes(PN, rN))
        costN = 0.5 * ca.dot(rN, ca.mtimes(PN, rN))
        self.terminal = ca.Function("mpc_terminal", [x, ref, dpar], [HN_nz, gN, costN],
                                    ["x", "ref", "dpar"], ["H_nz", "g", "cost"])

        # ---- index bookkeeping
        self.nw = (NX + NU) * N + NX
        self.nc = NX * (N + 1) + NU * N
        self.ix = np.array([k * (NX + NU) + np.arange(NX) for k in range(N + 1)])  # (N+1, 13)
        self.iu = np.array([k * (NX + NU) + NX + np.arange(NU) for k in range(N)])  # (N, 4)
        self._build_sparsity()
        self._build_qp_function()
        self._nlp = None

    def _disturbance(self, x, dpar):
        return dpar if self.disturbance_model is None else self.disturbance_model(x, dpar)

    # A_qp rows: [init (13); dyn_0..dyn_{N-1} (13 N); bounds (4 N)]; entries from the value
    # vector vals = [1, -A_nz (per stage), -B_nz (per stage)] through a fixed permutation.
    def _build_sparsity(self):
        import scipy.sparse as sp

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

    def _build_qp_function(self):
        """``mpc_qp_data(z) -> out`` with ``z = [x_meas, X, U, REF, dpar]`` (flat, column-major)
        and ``out = [Px, Ax, q, l, u, cost]``."""
        N, s = self.N, self.settings
        nz_in = NX + NX * (N + 1) + NU * N + NREF * (N + 1) + self.n_dpar
        z = ca.MX.sym("z", nz_in)
        o = 0
        x0 = z[o:o + NX]; o += NX                                              # noqa: E702
        X = ca.reshape(z[o:o + NX * (N + 1)], NX, N + 1); o += NX * (N + 1)    # noqa: E702
        U = ca.reshape(z[o:o + NU * N], NU, N); o += NU * N                    # noqa: E702
        REF = ca.reshape(z[o:o + NREF * (N + 1)], NREF, N + 1); o += NREF * (N + 1)  # noqa
        dpar = z[o:o + self.n_dpar]
        self.z_size = nz_in
        smap = self.stage.map(N, "serial")
        Xn, Anz, Bnz, Hnz, G, C = smap(X[:, :N], U, REF[:, :N], ca.repmat(dpar, 1, N))
        HN, gN, CN = self.terminal(X[:, N], REF[:, N], dpar)
        Px = ca.vertcat(ca.vec(Hnz), HN)
        vals = ca.vertcat(ca.MX(1.0), -ca.vec(Anz), -ca.vec(Bnz))
        Ax = vals[self.A_perm.tolist()]
        q = ca.vertcat(ca.vec(G), gN)
        eq = ca.vertcat(x0 - X[:, 0], ca.vec(Xn - X[:, 1:]))
        lo = ca.vertcat(eq, ca.vec(self.params.thrust_min - U))
        hi = ca.vertcat(eq, ca.vec(self.params.thrust_max - U))
        cost = ca.sum2(C) + CN
        out = ca.vertcat(Px, Ax, q, lo, hi, cost)
        self.out_slices = {}
        o = 0
        for name, n in (("Px", self.nnzP), ("Ax", self.nnzA), ("q", self.nw), ("l", self.nc),
                        ("u", self.nc), ("cost", 1)):
            self.out_slices[name] = slice(o, o + n)
            o += n
        self.out_size = o
        self.qp_data = ca.Function("mpc_qp_data", [z], [out], ["z"], ["out"])
        self.qp_data_compiled = False
        if s.codegen:
            compiled = _compile(self.qp_data)
            if compiled is not None:
                self.qp_data, self.qp_data_compiled = compiled, True

    # ---- ipopt reference path
    def nlp_solver(self):
        if self._nlp is None:
            N = self.N
            X = ca.MX.sym("X", NX, N + 1)
            U = ca.MX.sym("U", NU, N)
            x0 = ca.MX.sym("x0", NX)
            REF = ca.MX.sym("REF", NREF, N + 1)
            dpar = ca.MX.sym("dpar", self.n_dpar)
            xs, us = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
            rs, ds = ca.SX.sym("ref", NREF), ca.SX.sym("dpar", self.n_dpar)
            dd = self._disturbance(xs, ds)
            W = ca.DM(self.settings.stage_weights)
            r = _stage_residual(xs, us, rs, dd, self.params, terminal=False)
            rN = _stage_residual(xs, us, rs, dd, self.params, terminal=True)
            stage = ca.Function("nlp_stage", [xs, us, rs, ds],
                                [self.model(xs, us, dd), 0.5 * ca.dot(r, W * r)])
            PN = ca.DM(self.P_terminal)
            term = ca.Function("nlp_term", [xs, rs, ds], [0.5 * ca.dot(rN, ca.mtimes(PN, rN))])
            Xn, C = stage.map(N)(X[:, :N], U, REF[:, :N], ca.repmat(dpar, 1, N))
            J = ca.sum2(C) + term(X[:, N], REF[:, N], dpar)
            g = ca.vertcat(X[:, 0] - x0, ca.vec(Xn - X[:, 1:]))
            w = ca.vertcat(ca.vec(X), ca.vec(U))
            p = ca.vertcat(x0, ca.vec(REF), dpar)
            opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10,
                    "ipopt.sb": "yes", "expand": True}
            self._nlp = ca.nlpsol("mpc_nlp", "ipopt", {"x": w, "f": J, "g": g, "p": p}, opts)
        return self._nlp


def _compile(fn: ca.Function):
    """Generate C for ``fn``, compile with gcc -O2 into a cache dir; None if that fails."""
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    try:
        cache = Path(tempfile.gettempdir()) / f"metacal-mpc-{os.getuid()}"
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            cname = f"{fn.name()}.c"
            cg = ca.CodeGenerator(cname, {"with_header": False})
            cg.add(fn)
            cg.generate(tmp + os.sep)
            src = (Path(tmp) / cname).read_bytes()
            key = hashlib.sha256(src + ca.__version__.encode()).hexdigest()[:16]
            so = cache / f"{fn.name()}_{key}.so"
            if not so.exists():
                part = Path(tmp) / "out.so"
                subprocess.run([gcc, "-O2", "-fPIC", "-shared", str(Path(tmp) / cname), "-o",
                                str(part), "-lm"], check=True, capture_output=True, timeout=300)
                os.replace(part, so)     # atomic: concurrent builders never see half a file
        return ca.external(fn.name(), str(so))
    except (OSError, subprocess.SubprocessError, RuntimeError):
        return None


_PROBLEMS: dict = {}


def _problem(params, settings, model, disturbance_model) -> _Problem:
    """Problems are cached per (params, settings) when the default model is used."""
    if model is not None or disturbance_model is not None:
        return _Problem(params, settings, model, disturbance_model)
    key = (params, settings)
    if key not in _PROBLEMS:
        _PROBLEMS[key] = _Problem(params, settings, None, None)
    return _PROBLEMS[key]


# ----------------------------------------------------------------------------- numeric part

def _status_name(val) -> str:
    try:
        import osqp

        return osqp.SolverStatus(val).name.removeprefix("OSQP_").lower()
    except (ValueError, ImportError):
        return str(val)


class MPC:
    """One RTI-NMPC instance (own OSQP workspace and warm start; shared symbolic problem).

    - ``params``: nominal vehicle (prediction model and thrust limits).
    - ``model``: optional prediction model ``(x (13), u (4), d (3)) -> x_next (13)`` at step
      ``settings.dt`` (default: RK4 of the nominal dynamics). E.g. a linearization for tests.
    - ``disturbance_model``: optional ``(x (13), theta (n,)) -> d (3)`` (m/s^2, world); then
      the ``d_hat`` argument of :meth:`step` is ``theta`` and the disturbance is propagated
      along the predicted states.
    - ``fallback``: optional callable ``fallback(x (13,), ref, d_hat) -> u (4,)`` used after
      ``max_shifted`` consecutive failures (or on a failure with no previous solution).
    """

    def __init__(self, params: QuadParams, settings: MPCSettings = MPCSettings(), *,
                 model: ca.Function | None = None, disturbance_model: ca.Function | None = None,
                 fallback=None):
        if not isinstance(params, QuadParams):
            raise MetacalError("params must be a QuadParams")
        if not isinstance(settings, MPCSettings):
            raise MetacalError("settings must be an MPCSettings")
        self.params, self.settings, self.fallback = params, settings, fallback
        self.problem = pb = _problem(params, settings, model, disturbance_model)
        self.N = pb.N
        self._z = np.zeros(pb.z_size)
        self._out = np.zeros(pb.out_size)
        self._buf, self._eval = pb.qp_data.buffer()
        self._buf.set_arg(0, memoryview(self._z))
        self._buf.set_res(0, memoryview(self._out))
        o = 0
        self._z_x0 = slice(o, o + NX); o += NX                                  # noqa: E702
        self._z_X = slice(o, o + NX * (self.N + 1)); o += NX * (self.N + 1)     # noqa: E702
        self._z_U = slice(o, o + NU * self.N); o += NU * self.N                 # noqa: E702
        self._z_ref = slice(o, o + NREF * (self.N + 1)); o += NREF * (self.N + 1)  # noqa
        self._z_d = slice(o, o + pb.n_dpar)
        sl = pb.out_slices
        self._Px, self._Ax, self._q = self._out[sl["Px"]], self._out[sl["Ax"]], self._out[sl["q"]]
        self._l, self._u = self._out[sl["l"]], self._out[sl["u"]]
        self._solver = None
        self._shift_cache: dict = {}
        self._zero_w = np.zeros(pb.nw)
        self._zero_c = np.zeros(pb.nc)
        self.reset()

    # -- state
    def reset(self) -> None:
        """Forget the warm start and the failure counter."""
        self.X = None          # (N+1, 13) current linearization trajectory
        self.U = None          # (N, 4)
        self._y = None         # QP duals
        self._failures = 0
        self.last = None

    def _setup_solver(self):
        import osqp
        import scipy.sparse as sp

        pb, s = self.problem, self.settings
        P = sp.csc_matrix((self._Px.copy(), pb.P_indices, pb.P_indptr), shape=(pb.nw, pb.nw))
        A = sp.csc_matrix((self._Ax.copy(), pb.A_indices, pb.A_indptr), shape=(pb.nc, pb.nw))
        self._solver = osqp.OSQP()
        self._solver.setup(P, self._q.copy(), A, self._l.copy(), self._u.copy(), verbose=False,
                           eps_abs=s.qp_eps_abs, eps_rel=s.qp_eps_rel, max_iter=s.qp_max_iter,
                           rho=s.qp_rho, polishing=s.qp_polish, warm_starting=True,
                           check_termination=10, adaptive_rho=True, scaling=s.qp_scaling)

    def cold_start(self, x: np.ndarray, ref: HorizonReference, d_hat: np.ndarray) -> None:
        """Linearization trajectory from the flat states of the reference (with ``d``
        compensated, held d only) and the feed-forward thrusts."""
        d = np.asarray(d_hat, dtype=float)[:3] if self.problem.disturbance_model is None \
            else np.zeros(3)
        N = self.N
        X = np.empty((N + 1, NX))
        for k in range(N + 1):
            X[k] = flat_state(ref.p[k], ref.v[k], ref.a[k] - d, ref.yaw[k], ref.j[k],
                              ref.yaw_rate[k])
        acc = np.linalg.norm(ref.a[:N] - d - quad.GRAVITY_W, axis=1)
        U = np.repeat((self.params.mass * acc / 4.0)[:, None], NU, axis=1)
        self.X, self.U = X, np.clip(U, self.params.thrust_min, self.params.thrust_max)
        self._y = None

    def warm_start(self, X: np.ndarray, U: np.ndarray) -> None:
        """Set the linearization trajectory: X (N+1, 13), U (N, 4) N."""
        X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
        if X.shape != (self.N + 1, NX) or U.shape != (self.N, NU):
            raise MetacalError(f"warm start needs X ({self.N + 1}, 13) and U ({self.N}, 4)")
        self.X, self.U, self._y = X.copy(), U.copy(), None

    def _shift_tables(self, s: float):
        """Interpolation tables for a shift of ``s`` MPC steps (cached per s)."""
        key = round(s, 9)
        tab = self._shift_cache.get(key)
        if tab is None:
            N = self.N

            def table(n_nodes):
                tk = np.arange(n_nodes) + s
                i0 = np.minimum(np.floor(tk).astype(int), n_nodes - 1)
                i1 = np.minimum(i0 + 1, n_nodes - 1)
                a = np.where(i0 == i1, 0.0, tk - np.floor(tk))[:, None]
                return i0, i1, a

            tab = self._shift_cache[key] = (table(N + 1), table(N))
        return tab

    def shift(self, elapsed: float | None = None) -> None:
        """Advance the warm start by ``elapsed`` s (default one MPC step) by linear
        interpolation between nodes, holding the last node/input; quaternions renormalized."""
        if self.X is None:
            return
        s = 1.0 if elapsed is None else float(elapsed) / self.settings.dt
        if s <= 0:
            return
        (i0, i1, a), (j0, j1, b) = self._shift_tables(s)
        X = self.X[i0] + a * (self.X[i1] - self.X[i0])
        X[:, quad.STATE.q] /= np.sqrt(np.einsum("ij,ij->i", X[:, quad.STATE.q],
                                                X[:, quad.STATE.q]))[:, None]
        self.U = self.U[j0] + b * (self.U[j1] - self.U[j0])
        self.X = X

    # -- solve
    def _check(self, x, ref, d_hat):
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (NX,) or not np.all(np.isfinite(x)):
            raise MetacalError(f"state must be 13 finite numbers, got shape {x.shape}")
        if not isinstance(ref, HorizonReference) or ref.nodes != self.N + 1:
            raise MetacalError(f"reference must be a HorizonReference with {self.N + 1} nodes")
        d = np.asarray(d_hat, dtype=float).reshape(-1)
        if d.shape != (self.problem.n_dpar,) or not np.all(np.isfinite(d)):
            raise MetacalError(f"d_hat must be {self.problem.n_dpar} finite numbers, got {d.shape}")
        return x, d

    def iterate(self, x, ref: HorizonReference, d_hat) -> MPCResult:
        """One RTI (Gauss-Newton SQP) step on the current linearization, without shifting.

        x (13,) measured state; ref over the N+1 nodes; d_hat (3,) m/s^2 world (or theta).
        Returns the first input; on success the linearization trajectory becomes the new
        iterate. On failure: shifted previous solution, then the fallback.
        """
        t0 = time.perf_counter()
        x, d = self._check(x, ref, d_hat)
        if self.X is None:
            self.cold_start(x, ref, d)
        pb = self.problem
        z = self._z
        z[self._z_x0] = x
        z[self._z_X] = self.X.ravel()           # (N+1, 13) row-major == 13 x (N+1) col-major
        z[self._z_U] = self.U.ravel()
        z[self._z_ref] = ref.stacked().ravel()
        z[self._z_d] = d
        self._eval()
        if self._solver is None:
            self._setup_solver()
        else:
            self._solver.update(q=self._q, l=self._l, u=self._u, Px=self._Px, Ax=self._Ax)
        self._solver.warm_start(x=self._zero_w, y=self._zero_c if self._y is None else self._y)
        res = self._solver.solve(raise_error=False)
        status_val = res.info.status_val
        ok = status_val in (1, 2) and np.all(np.isfinite(res.x))  # solved / solved inaccurate
        if ok:
            dw = res.x
            self.X = self.X + dw[pb.ix]
            self.X[:, quad.STATE.q] /= np.linalg.norm(self.X[:, quad.STATE.q], axis=1,
                                                      keepdims=True)
            self.U = np.clip(self.U + dw[pb.iu], self.params.thrust_min, self.params.thrust_max)
            self._y = res.y.copy()
            self._failures = 0
            u, status = self.U[0].copy(), STATUS_OK
        else:
            self._failures += 1
            self._y = None
            if self.last is not None and self._failures <= self.settings.max_shifted \
                    and self.last.status != STATUS_FALLBACK:
                u, status = self.U[0].copy(), STATUS_SHIFTED   # already shifted by step()
            else:
                u, status = self._fallback(x, ref, d), STATUS_FALLBACK
                self.X = None                   # next success starts from the reference
        self.last = MPCResult(u, status, int(res.info.iter), _status_name(status_val),
                              time.perf_counter() - t0)
        return self.last

    def _fallback(self, x, ref, d):
        if self.fallback is not None:
            u = np.asarray(self.fallback(x, ref, d), dtype=float).reshape(NU)
        else:
            u = quad.hover_input(self.params)
        return np.clip(u, self.params.thrust_min, self.params.thrust_max)

    def step(self, x, ref: HorizonReference, d_hat, elapsed: float | None = None) -> MPCResult:
        """One control step: shift the previous solution by ``elapsed`` s (default ``dt``;
        not on the first call), then one RTI step. Returns :class:`MPCResult`."""
        if self.last is not None:
            self.shift(elapsed)
        return self.iterate(x, ref, d_hat)

    def cost(self) -> float:
        """Objective of the last QP data evaluation (at the linearization point)."""
        return float(self._out[self.problem.out_slices["cost"]][0])

    def solve_ipopt(self, x, ref: HorizonReference, d_hat, X0=None, U0=None):
        """Full NLP solve by ipopt on the same problem (exact Hessian).

        Returns ``(U (N, 4) N, X (N+1, 13), stats dict with 'success', 'time', 'iter')``.
        The initial guess is the current warm start, else the reference (cold start).
        """
        x, d = self._check(x, ref, d_hat)
        if X0 is None or U0 is None:
            saved = (self.X, self.U, self._y)
            if self.X is None:
                self.cold_start(x, ref, d)
            X0, U0 = self.X, self.U
            self.X, self.U, self._y = saved
        pb = self.problem
        nlp = pb.nlp_solver()
        N = self.N
        w0 = np.concatenate([np.asarray(X0).ravel(), np.asarray(U0).ravel()])
        lbw = np.full(w0.size, -np.inf)
        ubw = np.full(w0.size, np.inf)
        lbw[NX * (N + 1):] = self.params.thrust_min
        ubw[NX * (N + 1):] = self.params.thrust_max
        p = np.concatenate([x, ref.stacked().ravel(), d])
        t0 = time.perf_counter()
        sol = nlp(x0=w0, lbx=lbw, ubx=ubw, lbg=0, ubg=0, p=p)
        elapsed = time.perf_counter() - t0
        st = nlp.stats()
        w = np.array(sol["x"]).ravel()
        X = w[:NX * (N + 1)].reshape(N + 1, NX)
        U = w[NX * (N + 1):].reshape(N, NU)
        return U, X, {"success": bool(st["success"]), "time": elapsed,
                      "iter": int(st.get("iter_count", -1)), "cost": float(sol["f"])}


@dataclass
class MPCCommand:
    """Outer-loop output of :class:`BatchMPC` held over one control period (batch of B)."""

    u: np.ndarray                   # (B, 4) rotor thrusts from the MPC, N
    use_fallback: np.ndarray        # (B,) bool: rollouts whose solve fell back
    fallback_command: object = None  # the fallback controller's command (hot standby)


class BatchMPC:
    """B independent :class:`MPC` instances with the controller interface of
    :mod:`metacal.sim.runner`: ``reset(batch)``, ``outer(t, x (B, 13), ref, d_hat (B, 3)) ->
    MPCCommand``, ``inner(x (B, 13), command) -> (u (B, 4) N, saturated (B,) bool)``.

    The MPC needs the reference over its horizon, so it keeps the trajectory (``trajectory``
    argument or :meth:`set_trajectory`; an object with ``evaluate(t (B,)) -> sample`` with
    fields p, v, a, j (B, 3), yaw, yaw_rate (B,)); if ``ref`` passed to ``outer`` has an
    ``evaluate`` method it is used instead. Each step shifts the warm start by the time since
    the previous call (the control period, e.g. 0.02 s, is shorter than the MPC step).

    ``fallback`` is an optional controller with the same interface (e.g. the DFBC). It runs
    every step as a hot standby (so its integrators are current) and its rotor thrusts replace
    the MPC's in rollouts whose MPC status is ``fallback``. Without it the fallback is hover
    thrust. ``saturated`` means a rotor sits at a thrust limit (the MPC never exceeds them).
    ``status`` (B,), ``qp_iter`` (B,), ``solve_time`` (B,) s describe the last step.
    """

    name = "mpc"

    def __init__(self, params: QuadParams, settings: MPCSettings = MPCSettings(), *,
                 trajectory=None, fallback=None, batch: int = 1):
        self.params, self.settings, self.fallback = params, settings, fallback
        self.trajectory = trajectory
        self._instances: list[MPC] = []
        self.reset(batch)

    def set_trajectory(self, trajectory) -> None:
        self.trajectory = trajectory

    def reset(self, batch: int) -> None:
        if isinstance(batch, bool) or not isinstance(batch, int | np.integer) or batch < 1:
            raise MetacalError(f"batch must be a positive integer, got {batch!r}")
        while len(self._instances) < batch:
            self._instances.append(MPC(self.params, self.settings))
        del self._instances[batch:]
        for m in self._instances:
            m.reset()
        self.batch = int(batch)
        self._t_last = None
        self.status = np.zeros(batch, dtype=int)
        self.qp_iter = np.zeros(batch, dtype=int)
        self.solve_time = np.zeros(batch)
        if self.fallback is not None:
            self.fallback.reset(batch)

    def horizon_reference(self, t, traj) -> list[HorizonReference]:
        """Evaluate ``traj`` at ``t + k dt`` for k = 0..N, one reference per rollout."""
        N, dt, B = self.settings.horizon, self.settings.dt, self.batch
        t = np.broadcast_to(np.asarray(t, dtype=float), (B,))
        tk = (t[None, :] + dt * np.arange(N + 1)[:, None]).ravel()    # (N+1) * B, node-major
        try:
            s = traj.evaluate(tk)
            flat = True
            if any(np.shape(getattr(s, n)) != (tk.size, 3) for n in ("p", "v", "a", "j")) or \
                    any(np.shape(getattr(s, n)) != (tk.size,) for n in ("yaw", "yaw_rate")):
                raise ValueError
        except (ValueError, MetacalError):
            flat = False
        if flat:
            def stack(name, shape):
                arr = np.reshape(np.asarray(getattr(s, name), dtype=float), (N + 1, B) + shape)
                return np.swapaxes(arr, 0, 1)
        else:   # trajectories that insist on batch-sized time arrays
            samples = [traj.evaluate(t + k * dt) for k in range(N + 1)]

            def stack(name, shape):
                return np.stack([np.reshape(np.asarray(getattr(x, name), dtype=float),
                                            (B,) + shape) for x in samples], axis=1)
        p, v, a, j = (stack(n, (3,)) for n in ("p", "v", "a", "j"))
        yaw = stack("yaw", ())
        yaw_rate = stack("yaw_rate", ())
        return [HorizonReference(p[b], v[b], a[b], j[b], yaw[b], yaw_rate[b]) for b in range(B)]

    def outer(self, t, x: np.ndarray, ref, d_hat: np.ndarray) -> MPCCommand:
        x = np.asarray(x, dtype=float)
        d_hat = np.asarray(d_hat, dtype=float)
        if x.shape != (self.batch, NX) or d_hat.shape != (self.batch, 3):
            raise MetacalError(f"need x ({self.batch}, 13) and d_hat ({self.batch}, 3), got "
                               f"{x.shape} and {d_hat.shape}")
        traj = ref if hasattr(ref, "evaluate") else self.trajectory
        if traj is None:
            raise MetacalError("the MPC needs the trajectory: pass trajectory= or call "
                               "set_trajectory()")
        t_scalar = float(np.max(t))
        elapsed = None if self._t_last is None else t_scalar - self._t_last
        self._t_last = t_scalar
        refs = self.horizon_reference(t, traj)
        u = np.empty((self.batch, NU))
        for b, m in enumerate(self._instances):
            r = m.step(x[b], refs[b], d_hat[b], elapsed=elapsed)
            u[b] = r.u
            self.status[b], self.qp_iter[b] = r.status, r.qp_iter
            self.solve_time[b] = r.solve_time
        fb_cmd = None
        if self.fallback is not None:
            ref0 = ref if not hasattr(ref, "evaluate") else traj.evaluate(
                np.broadcast_to(np.asarray(t, dtype=float), (self.batch,)))
            fb_cmd = self.fallback.outer(t, x, ref0, d_hat)
        return MPCCommand(u, self.status == STATUS_FALLBACK, fb_cmd)

    def inner(self, x: np.ndarray, command: MPCCommand):
        u = command.u
        if self.fallback is not None:
            u_fb, _ = self.fallback.inner(x, command.fallback_command)
            u = np.where(command.use_fallback[:, None], u_fb, u)
        u = np.clip(u, self.params.thrust_min, self.params.thrust_max)
        tol = 1e-6 * max(1.0, self.params.thrust_max)
        sat = np.any((u <= self.params.thrust_min + tol) | (u >= self.params.thrust_max - tol),
                     axis=1)
        return u, sat
