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
any rotor command was clipped. Gains default to docs/paper.md section 2 (the paper's).
Every piece is a ``casadi.Function`` (``dfbc_outer``, ``dfbc_inner``) so the C generator can
compile it; :class:`DFBC` is the batched Python wrapper the simulator calls.

One bad input never latches the controller: the thrust request is clipped to at least
:data:`MIN_THRUST_ACC` upward (so ``z_des`` is defined even when ``a_des - d_hat`` passes
through ``g``); a non-finite input or result is rejected for that step inside the Functions
(the last good command is held, ``ok = 0``; the wrapper counts it in ``rejected``) and a
non-finite controller state restarts at zero.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from metacal import MetacalError
from metacal.symbolic import guard
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import rotations as rot
from metacal.symbolic.batch import BatchCache
from metacal.symbolic.flatness import flat_attitude
from metacal.symbolic.params import GRAVITY, QuadParams, vec3
from metacal.symbolic.types import FlatReference


@dataclass(frozen=True)
class DFBCGains:
    """Gains of docs/paper.md section 2 (units: 1/s^2, 1/s, 1/s, 1/s, 1/s^2, 1)."""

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


MIN_THRUST_ACC = 1.0
"""Least upward thrust acceleration the outer loop commands, m/s^2: a quadrotor cannot pull
down, and a request for less (e.g. ``d_hat_z = +g``) would leave the thrust direction
undefined; clipped to this, ``z_des`` stays well defined."""
MAX_THRUST_ACC = 1e4
"""Largest entry of the thrust acceleration request, m/s^2 (far beyond any rotor's reach): a
larger request is scaled down along its own direction, so its norm and the normalizations of
the thrust direction stay within single-precision range (the request's vertical entry is at
least ``MIN_THRUST_ACC + 9.81``, so the scale factor is defined)."""


def _hover_command(params: QuadParams):
    """(thrust N, R_des, omega_ff): level hover, the first "last good command"."""
    return params.mass * GRAVITY, np.eye(3), np.zeros(3)


def build_dfbc_outer(params: QuadParams, gains: DFBCGains = DFBCGains(),
                     name: str = "dfbc_outer") -> ca.Function:
    """``dfbc_outer(x, p_ref, v_ref, a_ref, j_ref, yaw_ref, yaw_rate_ref, d_hat, thrust_prev,
    R_des_prev, omega_ff_prev) -> (thrust, R_des, omega_ff, ok)``; thrust N, R_des (3,3)
    body->world, omega_ff (3,) rad/s in the desired body frame.

    Guard (:mod:`metacal.symbolic.guard`): when an input is not finite, the quaternion is
    implausible or the result is not finite, ``ok`` is 0 and the previous command
    (``*_prev``, the last good one) is returned instead.
    """
    x = ca.SX.sym("x", quad.NX)
    p_ref, v_ref, a_ref, j_ref = (ca.SX.sym(n, 3) for n in ("p_ref", "v_ref", "a_ref", "j_ref"))
    yaw_ref, yaw_rate_ref = ca.SX.sym("yaw_ref"), ca.SX.sym("yaw_rate_ref")
    d_hat = ca.SX.sym("d_hat", 3)
    T_prev, R_prev, w_prev = ca.SX.sym("thrust_prev"), ca.SX.sym("R_des_prev", 3, 3), \
        ca.SX.sym("omega_ff_prev", 3)
    p, v, q = x[quad.STATE.p], x[quad.STATE.v], x[quad.STATE.q]
    a_des = a_ref + ca.DM(gains.kp) * (p_ref - p) + ca.DM(gains.kv) * (v_ref - v)
    # what the thrust must add to the nominal model without thrust (g + a_drag) and d_hat
    a_free = quad.nominal_acceleration(q, v, 0.0, params)
    a_thrust = a_des - (a_free - ca.DM(quad.GRAVITY_W)) - d_hat
    a_thrust = ca.vertcat(a_thrust[0], a_thrust[1],
                          ca.fmax(a_thrust[2], MIN_THRUST_ACC + quad.GRAVITY_W[2]))
    # beyond MAX_THRUST_ACC the request keeps its direction (its norm stays in range)
    a_thrust = a_thrust * ca.fmin(1.0, MAX_THRUST_ACC / ca.mmax(ca.fabs(a_thrust)))
    R_des, _, omega_ff = flat_attitude(a_thrust, yaw_ref, j_ref, yaw_rate_ref)
    R = rot.rotation_matrix_from_quaternion_wxyz(q)
    thrust = params.mass * ca.dot(a_thrust - ca.DM(quad.GRAVITY_W), R[:, 2])
    thrust = ca.fmax(thrust, 0.0)
    ins = [x, p_ref, v_ref, a_ref, j_ref, yaw_ref, yaw_rate_ref, d_hat]
    ok = (guard.all_finite(*ins) * guard.plausible_quaternion(q)
          * guard.all_finite(thrust, R_des, omega_ff))
    return ca.Function(name, [*ins, T_prev, R_prev, w_prev],
                       [ca.if_else(ok, thrust, T_prev), ca.if_else(ok, R_des, R_prev),
                        ca.if_else(ok, omega_ff, w_prev), ok],
                       ["x", "p_ref", "v_ref", "a_ref", "j_ref", "yaw_ref", "yaw_rate_ref",
                        "d_hat", "thrust_prev", "R_des_prev", "omega_ff_prev"],
                       ["thrust", "R_des", "omega_ff", "ok"])


def build_dfbc_inner(params: QuadParams, dt_inner: float, gains: DFBCGains = DFBCGains(),
                     name: str = "dfbc_inner") -> ca.Function:
    """``dfbc_inner(x, thrust, R_des, omega_ff, ctrl_state, u_prev) -> (u, ctrl_state_next,
    saturated, ok)``.

    u (4,) rotor thrusts in N (clipped to the rotor limits), ctrl_state (6,), u_prev (4,) the
    last command. Guard: a non-finite controller state restarts at zero; when an input or the
    result is not finite, ``ok`` is 0, the state is held and ``u_prev`` (or, if that is not
    finite either, the hover thrust) is commanded again.
    """
    if dt_inner <= 0 or dt_inner >= gains.deriv_tau:
        raise MetacalError(f"dt_inner must be in (0, {gains.deriv_tau}), got {dt_inner}")
    x = ca.SX.sym("x", quad.NX)
    thrust, R_des = ca.SX.sym("thrust"), ca.SX.sym("R_des", 3, 3)
    omega_ff, cs_in = ca.SX.sym("omega_ff", 3), ca.SX.sym("ctrl_state", N_CTRL_STATE)
    u_prev = ca.SX.sym("u_prev", 4)
    cs = ca.if_else(guard.all_finite(cs_in), cs_in, ca.DM.zeros(N_CTRL_STATE))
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
    cs_next = ca.vertcat(integ_next, filt_next)
    ok = (guard.all_finite(x, thrust, R_des, omega_ff) * guard.plausible_quaternion(
        x[quad.STATE.q]) * guard.all_finite(u, cs_next))
    u_hold = ca.if_else(guard.all_finite(u_prev), u_prev, ca.DM(quad.hover_input(params)))
    return ca.Function(name, [x, thrust, R_des, omega_ff, cs_in, u_prev],
                       [ca.if_else(ok, u, u_hold), ca.if_else(ok, cs_next, cs),
                        ca.if_else(ok, saturated, 0), ok],
                       ["x", "thrust", "R_des", "omega_ff", "ctrl_state", "u_prev"],
                       ["u", "ctrl_state_next", "saturated", "ok"])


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
        self.reset(1)

    def reset(self, batch: int) -> None:
        """Zero controller state, the hover command as the last good one, zero counts."""
        T, R, w = _hover_command(self.params)
        self.state = np.zeros((batch, N_CTRL_STATE))
        self.last = DFBCCommand(np.full(batch, T), np.tile(R, (batch, 1, 1)),
                                np.zeros((batch, 3)) + w)
        self.u_last = np.tile(quad.hover_input(self.params), (batch, 1))
        self.rejected_outer = np.zeros(batch, dtype=int)
        self.rejected_inner = np.zeros(batch, dtype=int)

    @property
    def rejected(self) -> np.ndarray:
        """(B,) outer plus inner steps whose inputs were rejected (last good command held)."""
        return self.rejected_outer + self.rejected_inner

    def outer(self, t: float, x: np.ndarray, ref: FlatReference, d_hat: np.ndarray
              ) -> DFBCCommand:
        """x (B,13); ref a trajectory sample at t (fields p, v, a, j (B,3), yaw, yaw_rate (B,));
        d_hat (B,3) m/s^2 world (zeros for no feed-forward). A rejected step (non-finite
        input) repeats the last good command and is counted in ``rejected_outer``."""
        B = x.shape[0]
        last = self.last
        T, R, w, ok = self._outer(x, ref.p, ref.v, ref.a, ref.j, ref.yaw, ref.yaw_rate, d_hat,
                                  last.thrust, last.R_des.transpose(0, 2, 1).reshape(B, 9),
                                  last.omega_ff)
        self.rejected_outer += ok[:, 0] < 0.5
        self.last = DFBCCommand(T[:, 0], R.reshape(B, 3, 3).transpose(0, 2, 1), w)
        return self.last

    def inner(self, x: np.ndarray, cmd: DFBCCommand) -> tuple[np.ndarray, np.ndarray]:
        """-> (u (B,4) N, saturated (B,) bool); advances the controller state. A rejected step
        repeats the last rotor command and is counted in ``rejected_inner``."""
        B = x.shape[0]
        u, self.state, sat, ok = self._inner(x, cmd.thrust,
                                             cmd.R_des.transpose(0, 2, 1).reshape(B, 9),
                                             cmd.omega_ff, self.state, self.u_last)
        self.rejected_inner += ok[:, 0] < 0.5
        self.u_last = u
        return u, sat[:, 0] > 0.5
