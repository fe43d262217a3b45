"""Differential-flatness-based controller (DFBC, Mellinger-type) fed by the disturbance estimate.

Outer loop (position, at the control rate, default 50 Hz)::

    a_des = a_ref + Kp (p_ref - p) + Kv (v_ref - v)                    (m/s^2, world)
    f     = a_des - a_drag_nominal(q, v) - d_hat - g     (what the thrust must supply, m/s^2)
    z_des = f / |f|,  R_des from z_des and yaw_ref                     (symbolic.flatness)
    T     = m_nominal f . (R e3)                                       (collective thrust, N)

with the nominal model of :func:`metacal.symbolic.quadrotor.nominal_acceleration`
(``v_dot = g + (T/m) R e3 + a_drag_nominal + d``).
    omega_ff from the reference jerk (flatness), expressed in the desired body frame

Inner loops (attitude and rate, at ``dt_inner``; may be faster than the outer loop)::

    e_R       = 0.5 vee(R_des^T R - R^T R_des)
    omega_des = R^T R_des omega_ff - K_att e_R
    e_w       = omega_des - omega
    alpha     = K_p e_w + K_i int(e_w) + K_d D(e_w)       D: first-order filtered derivative
    tau       = J alpha + omega x J omega                 (N m, body)
    u         = clip(A^-1 [T, tau], thrust_min, thrust_max)   rotor thrusts, N

The controller state is ``[int(e_w) (3), derivative-filter state (3)]``. ``saturated`` is 1 when
any rotor command was clipped. Gains default to REFERENCE.md section 2 (the paper's).
Every piece is a ``casadi.Function`` (``dfbc_outer``, ``dfbc_inner``) so the C generator can
compile it; :class:`DFBC` is the batched Python wrapper the simulator calls.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from metacal import MetacalError
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import rotations as rot
from metacal.symbolic.batch import BatchCache
from metacal.symbolic.flatness import flat_attitude
from metacal.symbolic.params import QuadParams, vec3


@dataclass(frozen=True)
class DFBCGains:
    """Gains of REFERENCE.md section 2 (units: 1/s^2, 1/s, 1/s, 1/s, 1/s^2, 1)."""

    kp: tuple = (2.0, 2.0, 1.4)
    kv: tuple = (8.0, 8.0, 5.6)
    k_att: tuple = (10.0, 10.0, 4.0)
    k_rate_p: tuple = (40.0, 40.0, 16.0)
    k_rate_i: tuple = (10.0, 10.0, 5.0)
    k_rate_d: tuple = (0.5, 0.5, 0.0)
    deriv_tau: float = 0.1
    integral_limit: float = 2.0
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        for name in ("kp", "kv", "k_att", "k_rate_p", "k_rate_i", "k_rate_d"):
            object.__setattr__(self, name, vec3(f"DFBC gain {name}", getattr(self, name),
                                                nonnegative=True))
        if self.deriv_tau <= 0 or self.integral_limit <= 0:
            raise MetacalError("deriv_tau and integral_limit must be positive")


N_CTRL_STATE = 6


def build_dfbc_outer(params: QuadParams, gains: DFBCGains = DFBCGains(),
                     name: str = "dfbc_outer") -> ca.Function:
    """``dfbc_outer(x, p_ref, v_ref, a_ref, j_ref, yaw_ref, yaw_rate_ref, d_hat)
    -> (thrust, R_des, omega_ff)``; thrust N, R_des (3,3) body->world, omega_ff (3,) rad/s
    in the desired body frame."""
    x = ca.SX.sym("x", quad.NX)
    p_ref, v_ref, a_ref, j_ref = (ca.SX.sym(n, 3) for n in ("p_ref", "v_ref", "a_ref", "j_ref"))
    yaw_ref, yaw_rate_ref = ca.SX.sym("yaw_ref"), ca.SX.sym("yaw_rate_ref")
    d_hat = ca.SX.sym("d_hat", 3)
    p, v, q = x[quad.STATE.p], x[quad.STATE.v], x[quad.STATE.q]
    a_des = a_ref + ca.DM(gains.kp) * (p_ref - p) + ca.DM(gains.kv) * (v_ref - v)
    # what the thrust must add to the nominal model without thrust (g + a_drag) and d_hat
    a_free = quad.nominal_acceleration(q, v, 0.0, params)
    a_thrust = a_des - (a_free - ca.DM(quad.GRAVITY_W)) - d_hat
    R_des, _, omega_ff = flat_attitude(a_thrust, yaw_ref, j_ref, yaw_rate_ref)
    R = rot.rotation_matrix_from_quaternion_wxyz(q)
    thrust = params.mass * ca.dot(a_thrust - ca.DM(quad.GRAVITY_W), R[:, 2])
    thrust = ca.fmax(thrust, 0.0)
    return ca.Function(name, [x, p_ref, v_ref, a_ref, j_ref, yaw_ref, yaw_rate_ref, d_hat],
                       [thrust, R_des, omega_ff],
                       ["x", "p_ref", "v_ref", "a_ref", "j_ref", "yaw_ref", "yaw_rate_ref",
                        "d_hat"], ["thrust", "R_des", "omega_ff"])


def build_dfbc_inner(params: QuadParams, dt_inner: float, gains: DFBCGains = DFBCGains(),
                     name: str = "dfbc_inner") -> ca.Function:
    """``dfbc_inner(x, thrust, R_des, omega_ff, ctrl_state) -> (u, ctrl_state_next, saturated)``.

    u (4,) rotor thrusts in N (clipped to the rotor limits), ctrl_state (6,)."""
    if dt_inner <= 0 or dt_inner >= gains.deriv_tau:
        raise MetacalError(f"dt_inner must be in (0, {gains.deriv_tau}), got {dt_inner}")
    x = ca.SX.sym("x", quad.NX)
    thrust, R_des = ca.SX.sym("thrust"), ca.SX.sym("R_des", 3, 3)
    omega_ff, cs = ca.SX.sym("omega_ff", 3), ca.SX.sym("ctrl_state", N_CTRL_STATE)
    R = rot.rotation_matrix_from_quaternion_wxyz(x[quad.STATE.q])
    w = x[quad.STATE.omega]
    e_R = 0.5 * rot.vee(ca.mtimes(R_des.T, R) - ca.mtimes(R.T, R_des))
    omega_des = ca.mtimes(ca.mtimes(R.T, R_des), omega_ff) - ca.DM(gains.k_att) * e_R
    e_w = omega_des - w
    integ, filt = cs[0:3], cs[3:6]
    deriv = (e_w - filt) / gains.deriv_tau
    lim = gains.integral_limit
    integ_next = ca.fmin(ca.fmax(integ + dt_inner * e_w, -lim), lim)
    filt_next = filt + dt_inner * deriv
    alpha = (ca.DM(gains.k_rate_p) * e_w + ca.DM(gains.k_rate_i) * integ
             + ca.DM(gains.k_rate_d) * deriv)
    J = ca.DM(params.J)
    tau = ca.mtimes(J, alpha) + ca.cross(w, ca.mtimes(J, w))
    u_raw = ca.mtimes(ca.DM(quad.mixer_inverse(params)), ca.vertcat(thrust, tau))
    u = ca.fmin(ca.fmax(u_raw, params.thrust_min), params.thrust_max)
    saturated = ca.mmax(ca.fabs(u - u_raw)) > 1e-9
    return ca.Function(name, [x, thrust, R_des, omega_ff, cs],
                       [u, ca.vertcat(integ_next, filt_next), saturated],
                       ["x", "thrust", "R_des", "omega_ff", "ctrl_state"],
                       ["u", "ctrl_state_next", "saturated"])


@dataclass
class DFBCCommand:
    """Outer-loop output held over one control period (batch of B)."""

    thrust: np.ndarray      # (B,) N
    R_des: np.ndarray       # (B, 3, 3)
    omega_ff: np.ndarray    # (B, 3) rad/s, desired body frame


class DFBC:
    """Batched DFBC: ``outer`` once per control step, ``inner`` once per inner step.

    Implements the controller interface of :mod:`metacal.sim.runner`.
    """

    name = "dfbc"

    def __init__(self, params: QuadParams, dt_inner: float, gains: DFBCGains = DFBCGains()):
        self.params, self.gains, self.dt_inner = params, gains, dt_inner
        self.outer_fn = build_dfbc_outer(params, gains)
        self.inner_fn = build_dfbc_inner(params, dt_inner, gains)
        self._outer, self._inner = BatchCache(self.outer_fn), BatchCache(self.inner_fn)
        self.state = np.zeros((1, N_CTRL_STATE))

    def reset(self, batch: int) -> None:
        self.state = np.zeros((batch, N_CTRL_STATE))

    def outer(self, t, x: np.ndarray, ref, d_hat: np.ndarray) -> DFBCCommand:
        """x (B,13); ref a trajectory sample at t (fields p, v, a, j (B,3), yaw, yaw_rate (B,));
        d_hat (B,3) m/s^2 world (zeros for no feed-forward)."""
        T, R, w = self._outer(x, ref.p, ref.v, ref.a, ref.j, ref.yaw, ref.yaw_rate, d_hat)
        B = x.shape[0]
        return DFBCCommand(T[:, 0], R.reshape(B, 3, 3).transpose(0, 2, 1), w)

    def inner(self, x: np.ndarray, cmd: DFBCCommand):
        """-> (u (B,4) N, saturated (B,) bool); advances the controller state."""
        B = x.shape[0]
        u, self.state, sat = self._inner(x, cmd.thrust, cmd.R_des.transpose(0, 2, 1).reshape(B, 9),
                                         cmd.omega_ff, self.state)
        return u, sat[:, 0] > 0.5
