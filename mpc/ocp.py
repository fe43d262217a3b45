"""The optimal-control problem of the MPC: residuals, weights, terminal cost, stage Functions.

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
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg

from metacal import MetacalError
from metacal.mpc.settings import NREF, NU, NX, MPCSettings
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import rotations as rot
from metacal.symbolic.flatness import flat_attitude
from metacal.symbolic.params import QuadParams
from metacal.symbolic.types import CasadiExpr


def stage_residual(x: CasadiExpr, u: CasadiExpr, ref: CasadiExpr, d: CasadiExpr, params: QuadParams,
                   terminal: bool) -> ca.SX:
    """Residual r_k (17,) or, with ``terminal``, r_N (12,) on CasADi expressions.

    x (13,) state, u (4,) rotor thrusts N, ref (14,) ``[p, v, a, j, yaw, yaw_rate]`` (world,
    SI), d (3,) disturbance m/s^2 (world).
    """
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


def reduced_indices() -> np.ndarray:
    """Indices of the reduced state ``[p, v, q_xyz, omega]`` (12,) in the 13-state vector."""
    return np.r_[0:6, 7:10, 10:13]


def reduced_hover_linearization(params: QuadParams,
                                model: ca.Function) -> tuple[np.ndarray, np.ndarray]:
    """``(A (12, 12), B (12, 4))`` of ``model`` at hover (``d = 0``) on the reduced state."""
    x, u, d = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("d", 3)
    xn = model(x, u, d)
    lin = ca.Function("lin", [x, u, d], [ca.jacobian(xn, x), ca.jacobian(xn, u)])
    A, B = lin(quad.hover_state(), quad.hover_input(params), np.zeros(3))
    idx = reduced_indices()
    return np.array(A)[np.ix_(idx, idx)], np.array(B)[idx]


def lqr_terminal_weight(params: QuadParams, settings: MPCSettings,
                        model: ca.Function) -> np.ndarray:
    """(12, 12) terminal weight on ``[p - p_ref, v - v_ref, e_R, omega]``: the DARE solution
    of the hover linearization of ``model`` (step ``dt``) with the stage weights, mapped from
    the reduced state ``[p, v, q_xyz, omega]`` via ``e_R ~ 2 q_xyz``."""
    A, B = reduced_hover_linearization(params, model)
    w = settings.stage_weights
    T = np.diag(np.r_[np.ones(6), 2 * np.ones(3), np.ones(3)])
    Q = T @ np.diag(w[:12]) @ T
    R = np.diag(w[12:]) + 1e-12 * np.eye(NU)
    Pz = scipy.linalg.solve_discrete_are(A, B, Q, R)
    Ti = np.linalg.inv(T)
    return Ti @ Pz @ Ti


class OCP:
    """The problem of the module docstring for one vehicle and settings.

    ``model``: prediction ``(x (13), u (4), d (3)) -> x_next (13)`` at step ``settings.dt``
    (default: RK4 of the nominal dynamics). ``disturbance_model``: optional
    ``(x (13), theta (n,)) -> d (3)`` m/s^2 (world); the disturbance parameter ``dpar`` of
    every Function is then ``theta`` (n,), else ``d`` (3,).
    """

    def __init__(self, params: QuadParams, settings: MPCSettings, model: ca.Function | None,
                 disturbance_model: ca.Function | None):
        self.params, self.settings = params, settings
        self.N = settings.horizon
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
        if settings.terminal == "lqr":
            self.P_terminal = lqr_terminal_weight(params, settings, self.model)
        else:
            self.P_terminal = np.diag(settings.stage_weights[:12]) * settings.terminal_scale

    def disturbance(self, x: CasadiExpr, dpar: CasadiExpr) -> CasadiExpr:
        """d (3,) m/s^2 at state x from the disturbance parameter (CasADi expressions)."""
        return dpar if self.disturbance_model is None else self.disturbance_model(x, dpar)

    def symbols(self) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        """Fresh symbols ``x (13), u (4), ref (14), dpar (n_dpar)``."""
        return (ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("ref", NREF),
                ca.SX.sym("dpar", self.n_dpar))

    def cost_functions(self) -> tuple[ca.Function, ca.Function]:
        """``stage(x, u, ref, dpar) -> (x_next, cost)`` and ``terminal(x, ref, dpar) -> cost``
        (exact costs, for the NLP)."""
        x, u, ref, dpar = self.symbols()
        d = self.disturbance(x, dpar)
        W = ca.DM(self.settings.stage_weights)
        r = stage_residual(x, u, ref, d, self.params, terminal=False)
        rN = stage_residual(x, u, ref, d, self.params, terminal=True)
        PN = ca.DM(self.P_terminal)
        stage = ca.Function("nlp_stage", [x, u, ref, dpar],
                            [self.model(x, u, d), 0.5 * ca.dot(r, W * r)])
        term = ca.Function("nlp_term", [x, ref, dpar], [0.5 * ca.dot(rN, ca.mtimes(PN, rN))])
        return stage, term
