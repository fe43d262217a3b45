"""Quadrotor rigid-body model: the CasADi expression of the dynamics, defined here only.

World frame ENU (z up), body frame FLU, quaternion ``q = [w, x, y, z]`` body->world.
State ``x = [p_w(3), v_w(3), q(4), omega_b(3)]`` (13, see :data:`STATE`), input ``u`` = four
rotor thrusts in N, disturbance ``d`` = unmodelled translational acceleration, m/s^2, world::

    p_dot     = v
    v_dot     = g + (T / m) R e3 + a_drag + d,     g = [0, 0, -9.81],  a_drag = -R D R^T v
    q_dot     = 0.5 q (x) [0, omega]
    omega_dot = J^-1 (tau - omega x J omega)

``[T, tau_x, tau_y, tau_z] = A u`` is the X-configuration mixer (:func:`mixer_matrix`).
Rotors are numbered counter-clockwise seen from above, starting front-left:

====== =================== ========== =====================
rotor  position (x, y)     yaw sign   effect of more thrust
====== =================== ========== =====================
0      (+a, +a) front-left   +1       roll +, pitch -, yaw +
1      (-a, +a) back-left    -1       roll +, pitch +, yaw -
2      (-a, -a) back-right   +1       roll -, pitch +, yaw +
3      (+a, -a) front-right  -1       roll -, pitch -, yaw -
====== =================== ========== =====================

with ``a = arm_length / sqrt(2)``; ``tau = r x [0, 0, f]`` so ``tau_x = y f``,
``tau_y = -x f``; yaw torque ``tau_z = sign * yaw_coeff * f``. (Roll/pitch signs: positive
roll lifts the left side (+y), so it needs more thrust on the left rotors; positive
pitch lowers the nose, so it needs more thrust on the back rotors.)

The translational model is written once, in :func:`translational_acceleration`
(``g + (T/m) R e3 + a_drag``, the acceleration without ``d``); :func:`rhs` uses it with mass,
inertia and drag as arguments so that the nominal model (numbers baked in) and the simulated
true plant (per-rollout values as Function inputs) are the same expression.
:func:`nominal_acceleration` is that expression with the *nominal* vehicle: it defines what
``d`` means everywhere -- the plant's ``d_true``, the disturbance measurements
(:mod:`metacal.symbolic.dmeas`), the observers' predictors and the DFBC -- so a nominal drag
(``QuadParams.drag``) is part of the model and never part of ``d``.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from metacal.symbolic import rotations as rot
from metacal.symbolic.integrators import rk4_step
from metacal.symbolic.params import GRAVITY, QuadParams
from metacal.symbolic.types import CasadiExpr, Expr

NX, NU, ND = 13, 4, 3
GRAVITY_W = np.array([0.0, 0.0, -GRAVITY])
YAW_SIGNS = np.array([1.0, -1.0, 1.0, -1.0])


class StateLayout:
    """Named slices of the 13-state vector (no magic indices elsewhere)."""

    __slots__ = ()
    p = slice(0, 3)
    v = slice(3, 6)
    q = slice(6, 10)
    omega = slice(10, 13)
    size = NX


STATE = StateLayout()


def rotor_positions(params: QuadParams) -> np.ndarray:
    """(4, 2) rotor positions (x, y) in body FLU, m."""
    a = params.arm_length / np.sqrt(2.0)
    return np.array([[a, a], [-a, a], [-a, -a], [a, -a]])


def mixer_matrix(params: QuadParams) -> np.ndarray:
    """(4, 4) matrix A with ``[T, tau_x, tau_y, tau_z] = A @ rotor_thrusts``."""
    r = rotor_positions(params)
    return np.vstack([np.ones(4), r[:, 1], -r[:, 0], params.yaw_coeff * YAW_SIGNS])


def mixer_inverse(params: QuadParams) -> np.ndarray:
    """(4, 4) inverse of :func:`mixer_matrix`: rotor thrusts from ``[T, tau]``."""
    return np.linalg.inv(mixer_matrix(params))


def _is_casadi(*args) -> bool:
    return any(isinstance(a, ca.SX | ca.MX | ca.DM) for a in args)


def _translational(R: Expr, v: Expr, thrust: Expr, mass: float | Expr, drag_diag: Expr) -> Expr:
    """``g + (T/m) R e3 - R D R^T v`` from the rotation matrix (casadi or numpy batched)."""
    if _is_casadi(R, v, thrust, mass, drag_diag):
        a_drag = -ca.mtimes(R, drag_diag * ca.mtimes(R.T, v))
        return ca.DM(GRAVITY_W) + thrust / mass * R[:, 2] + a_drag
    R, v = np.asarray(R, dtype=float), np.asarray(v, dtype=float)
    v_b = np.einsum("...ji,...j->...i", R, v)
    a_drag = -np.einsum("...ij,...j->...i", R, np.asarray(drag_diag, dtype=float) * v_b)
    scale = np.asarray(thrust, dtype=float) / np.asarray(mass, dtype=float)
    return GRAVITY_W + scale[..., None] * R[..., :, 2] + a_drag


def translational_acceleration(q: Expr, v: Expr, thrust: Expr, mass: float | Expr,
                               drag_diag: Expr) -> Expr:
    """The translational model without the disturbance: ``g + (T/m) R(q) e3 - R D R^T v``.

    q wxyz body->world, v m/s world, thrust collective N, mass kg, drag_diag (3,) 1/s.
    CasADi expressions ((4,), (3,), scalars) or numpy arrays with components on the last axis
    (q (..., 4), v (..., 3), thrust (...)). Returns m/s^2, world.
    """
    return _translational(rot.rotation_matrix_from_quaternion_wxyz(q), v, thrust, mass,
                          drag_diag)


def nominal_acceleration(q: Expr, v: Expr, thrust: Expr, params: QuadParams) -> Expr:
    """The nominal translational model ``v_dot - d = g + (T/m) R e3 + a_drag_nominal``.

    :func:`translational_acceleration` with the nominal ``params.mass`` and ``params.drag``:
    this defines the disturbance ``d`` (m/s^2, world) for the whole package. Shapes as there.
    """
    drag = ca.DM(params.drag) if _is_casadi(q, v, thrust) else np.asarray(params.drag)
    return translational_acceleration(q, v, thrust, params.mass, drag)


def thrust_acceleration(q: Expr, thrust: Expr, mass: float) -> Expr:
    """``(T/m) R(q) e3``: the thrust part of the model, m/s^2 world (the representation
    signal ``thrust_acc``); q wxyz, thrust N (casadi scalar or numpy (...)), mass kg."""
    R = rot.rotation_matrix_from_quaternion_wxyz(q)
    if _is_casadi(q, thrust):
        return thrust / mass * R[:, 2]
    return (np.asarray(thrust, dtype=float) / mass)[..., None] * np.asarray(R)[..., :, 2]


def rhs(x: Expr, u: Expr, d: Expr, mass: float | Expr, inertia_diag: Expr, drag_diag: Expr,
        mixer: Expr) -> CasadiExpr:
    """Continuous-time dynamics on CasADi expressions (see module docstring).

    x (13,), u (4,) N, d (3,) m/s^2 world; mass kg; inertia_diag (3,) kg m^2;
    drag_diag (3,) 1/s; mixer (4, 4). Returns x_dot (13,).
    """
    v, q, w = x[STATE.v], x[STATE.q], x[STATE.omega]
    wrench = ca.mtimes(mixer, u)
    thrust, tau = wrench[0], wrench[1:4]
    R = rot.rotation_matrix_from_quaternion_wxyz(q)
    J = ca.diag(inertia_diag)
    v_dot = _translational(R, v, thrust, mass, drag_diag) + d
    q_dot = rot.quat_derivative(q, w)
    w_dot = (tau - ca.cross(w, ca.mtimes(J, w))) / inertia_diag
    return ca.vertcat(v, v_dot, q_dot, w_dot)


def _sym(name: str, n: int):
    return ca.SX.sym(name, n)


def build_dynamics(params: QuadParams, name: str = "dynamics") -> ca.Function:
    """``dynamics(x, u, d) -> x_dot`` with the nominal parameters baked in."""
    x, u, d = _sym("x", NX), _sym("u", NU), _sym("d", ND)
    xdot = rhs(x, u, d, params.mass, ca.DM(params.inertia), ca.DM(params.drag),
               ca.DM(mixer_matrix(params)))
    return ca.Function(name, [x, u, d], [xdot], ["x", "u", "d"], ["x_dot"])


def normalize_state_quaternion(x: Expr) -> CasadiExpr:
    """Return x with its quaternion slice divided by its norm (CasADi expression)."""
    q = x[STATE.q]
    return ca.vertcat(x[STATE.p], x[STATE.v], q / ca.norm_2(q), x[STATE.omega])


def build_discrete_dynamics(params: QuadParams, dt: float, name: str = "discrete_dynamics"
                            ) -> ca.Function:
    """``discrete_dynamics(x, u, d) -> x_next``: one RK4 step of ``dt`` s with u, d held,
    then quaternion renormalization."""
    f = build_dynamics(params)
    x, u, d = _sym("x", NX), _sym("u", NU), _sym("d", ND)
    x_next = normalize_state_quaternion(rk4_step(f, x, u, dt, d))
    return ca.Function(name, [x, u, d], [x_next], ["x", "u", "d"], ["x_next"])


def _plant(params: QuadParams, dt: float | None):
    """Symbols and outputs of the true plant (see :func:`build_plant_step`); without ``dt``
    only the outputs at the start of the step."""
    x, u, f_ext = _sym("x", NX), _sym("u", NU), _sym("f_ext", 3)
    mass, inertia, drag = _sym("mass", 1), _sym("inertia", 3), _sym("drag", 3)
    mix = ca.DM(mixer_matrix(params))

    def f(xx: Expr, uu: Expr) -> CasadiExpr:
        return rhs(xx, uu, f_ext / mass, mass, inertia, drag, mix)

    v_dot = f(x, u)[STATE.v]
    R = rot.rotation_matrix_from_quaternion_wxyz(x[STATE.q])
    thrust = ca.mtimes(mix[0, :], u)
    nominal = nominal_acceleration(x[STATE.q], x[STATE.v], thrust, params)
    outs = [v_dot - nominal, ca.mtimes(R.T, v_dot - ca.DM(GRAVITY_W))]
    if dt is not None:
        outs.insert(0, normalize_state_quaternion(rk4_step(f, x, u, dt)))
    return [x, u, f_ext, mass, inertia, drag], outs


_PLANT_IN = ["x", "u", "f_ext", "mass", "inertia", "drag"]


def build_plant_step(params: QuadParams, dt: float, name: str = "plant_step") -> ca.Function:
    """The simulated true plant, with its parameters as inputs so rollouts can differ.

    ``plant_step(x, u, f_ext, mass, inertia, drag) -> (x_next, d_true, accel_b)``

    - f_ext (3,) external force on the body, N, world frame, held over the step;
    - mass, inertia (3,), drag (3,): the *true* values (the nominal ones are in ``params``);
    - d_true (3,): the true disturbance at the start of the step in the nominal model's terms,
      ``v_dot_true - nominal_acceleration`` (m/s^2, world; nominal mass and drag);
    - accel_b (3,): the true specific force ``R^T (v_dot - g)`` at the start of the step,
      m/s^2, body frame (what an ideal accelerometer reads).

    The true plant is :func:`rhs` with ``d = f_ext / mass``.
    """
    ins, outs = _plant(params, dt)
    return ca.Function(name, ins, outs, _PLANT_IN, ["x_next", "d_true", "accel_b"])


def build_plant_output(params: QuadParams, name: str = "plant_output") -> ca.Function:
    """``plant_output(x, u, f_ext, mass, inertia, drag) -> (d_true, accel_b)``: the outputs of
    :func:`build_plant_step` without integrating (what the sensors see at a sample)."""
    ins, outs = _plant(params, None)
    return ca.Function(name, ins, outs, _PLANT_IN, ["d_true", "accel_b"])


def hover_state(position: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
                yaw: float = 0.0) -> np.ndarray:
    """(13,) state at rest at ``position`` (m, world) with heading ``yaw`` (rad)."""
    x = np.zeros(NX)
    x[STATE.p] = position
    x[STATE.q] = rot.quaternion_wxyz_from_euler_zyx(0.0, 0.0, yaw)
    return x


def hover_input(params: QuadParams) -> np.ndarray:
    """(4,) rotor thrusts that hold the nominal vehicle at rest, N."""
    return np.full(NU, params.hover_thrust)


def build_linearization(params: QuadParams, dt: float | None = None,
                        name: str = "linearization") -> ca.Function:
    """``linearization(x, u, d) -> (A, B, E)``: Jacobians of the continuous dynamics
    (or, with ``dt``, of the RK4 map) with respect to x, u and d."""
    fn = build_dynamics(params) if dt is None else build_discrete_dynamics(params, dt)
    x, u, d = _sym("x", NX), _sym("u", NU), _sym("d", ND)
    out = fn(x, u, d)
    return ca.Function(name, [x, u, d],
                       [ca.jacobian(out, x), ca.jacobian(out, u), ca.jacobian(out, d)],
                       ["x", "u", "d"], ["A", "B", "E"])


def linearize_hover(params: QuadParams, dt: float | None = None) -> tuple[np.ndarray, np.ndarray,
                    np.ndarray]:
    """Numeric (A, B, E) at hover (origin, yaw 0, hover thrust, d = 0), numpy arrays."""
    lin = build_linearization(params, dt)
    A, B, E = lin(hover_state(), hover_input(params), np.zeros(ND))
    return np.array(A), np.array(B), np.array(E)
