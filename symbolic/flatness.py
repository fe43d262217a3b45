"""Differential flatness of the quadrotor: attitude and body rates from a desired acceleration.

For ``v_dot = g + (T/m) R e3`` (world ENU, gravity ``g = [0, 0, -9.81]``), a desired
acceleration ``a`` and heading ``yaw`` give the thrust direction ``z_b = (a - g)/|a - g|``, then
``y_b = z_b x x_c / |z_b x x_c|`` with ``x_c = [cos yaw, sin yaw, 0]`` and ``x_b = y_b x z_b``;
``R_des = [x_b, y_b, z_b]`` (body->world). The body-rate feed-forward from the jerk ``j``:
``h = (j - (z_b . j) z_b) / |a - g|``, ``omega = [-h . y_b, h . x_b, yaw_rate * e3 . z_b]``
(desired body frame, rad/s).

Written on CasADi expressions; :func:`build_flat_attitude` wraps it as a Function for numeric use.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from metacal.symbolic.quadrotor import GRAVITY_W
from metacal.symbolic.types import CasadiExpr


def flat_attitude(a_w: CasadiExpr, yaw: CasadiExpr | float, j_w: CasadiExpr | None = None,
                  yaw_rate: CasadiExpr | float = 0.0) -> tuple[CasadiExpr, CasadiExpr, CasadiExpr]:
    """(R_des (3,3), |a - g| in m/s^2, omega_ff_b (3,) rad/s) from CasADi expressions."""
    thrust_vec = a_w - ca.DM(GRAVITY_W)
    acc = ca.norm_2(thrust_vec)
    z_b = thrust_vec / acc
    x_c = ca.vertcat(ca.cos(yaw), ca.sin(yaw), 0)
    y_b = ca.cross(z_b, x_c)
    y_b = y_b / ca.norm_2(y_b)
    x_b = ca.cross(y_b, z_b)
    R = ca.horzcat(x_b, y_b, z_b)
    if j_w is None:
        omega = ca.DM.zeros(3)
    else:
        h = (j_w - ca.dot(z_b, j_w) * z_b) / acc
        omega = ca.vertcat(-ca.dot(h, y_b), ca.dot(h, x_b), yaw_rate * z_b[2])
    return R, acc, omega


def build_flat_attitude(name: str = "flat_attitude") -> ca.Function:
    """``flat_attitude(a, yaw, j, yaw_rate) -> (R_des, acc, omega_ff)``."""
    a, j = ca.SX.sym("a", 3), ca.SX.sym("j", 3)
    yaw, yaw_rate = ca.SX.sym("yaw"), ca.SX.sym("yaw_rate")
    R, acc, omega = flat_attitude(a, yaw, j, yaw_rate)
    return ca.Function(name, [a, yaw, j, yaw_rate], [R, acc, omega],
                       ["a", "yaw", "j", "yaw_rate"], ["R_des", "acc", "omega_ff"])


_FLAT = None


def flat_state(p: np.ndarray, v: np.ndarray, a: np.ndarray, yaw: float, j: np.ndarray | None = None,
               yaw_rate: float = 0.0) -> np.ndarray:
    """(13,) state on a reference: position, velocity, flat attitude and body rates."""
    from metacal.symbolic import quadrotor as quad
    from metacal.symbolic import rotations as rot

    global _FLAT
    if _FLAT is None:
        _FLAT = build_flat_attitude()
    j = np.zeros(3) if j is None else j
    R, _, omega = _FLAT(a, yaw, j, yaw_rate)
    x = np.zeros(quad.NX)
    x[quad.STATE.p] = p
    x[quad.STATE.v] = v
    x[quad.STATE.q] = rot.quaternion_wxyz_from_rotation_matrix(np.array(R))
    x[quad.STATE.omega] = np.array(omega).ravel()
    return x
