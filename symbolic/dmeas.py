"""Disturbance *measurements*: what the adaptive laws and the base learner regress on.

With the nominal model ``v_dot = a_nom + d``, ``a_nom = g + (T/m) R e3 + a_drag_nominal``
(:func:`metacal.symbolic.quadrotor.nominal_acceleration`, m/s^2, world):

- IMU track: the accelerometer reads the specific force ``f_b = R^T (v_dot - g)`` (body), so
  ``d_meas = R f_b + g - a_nom(q, v, T)`` -- no delay, noise = accelerometer noise (0.2 m/s^2
  by default) plus its bias, rotated.
- Velocity track: ``d_meas_k = (v_k - v_{k-1}) / h - a_nom(q_{k-1}, v_{k-1}, T_{k-1})``, the
  mean disturbance over the last interval: it lags by half a sample (h/2 = 0.01 s at 50 Hz) and
  its noise is ``sqrt(2) sigma_v / h`` (about 2.1 m/s^2 for 0.03 m/s at 50 Hz), so the
  estimators low-pass it (their own gains set the bandwidth).

``T`` is the collective thrust applied over the last interval (N); the nominal mass (kg) and
drag (1/s) come from ``params``. Both functions accept CasADi expressions or numpy arrays with
components on the last axis.
"""

from __future__ import annotations

import casadi as ca

from metacal.symbolic import rotations as rot
from metacal.symbolic.params import QuadParams
from metacal.symbolic.quadrotor import GRAVITY_W, nominal_acceleration, thrust_acceleration
from metacal.symbolic.types import Expr

__all__ = ["from_imu", "from_velocity", "thrust_acceleration"]


def _gravity(like: Expr) -> Expr:
    return ca.DM(GRAVITY_W) if isinstance(like, ca.SX | ca.MX | ca.DM) else GRAVITY_W


def from_imu(q: Expr, accel_b: Expr, thrust: Expr, params: QuadParams, v: Expr) -> Expr:
    """``R(q) f_b + g - a_nom(q, v, T)``; q wxyz, accel_b body specific force m/s^2,
    thrust N, v m/s world (for the nominal drag). Returns m/s^2 world."""
    return rot.rotate(q, accel_b) + _gravity(accel_b) - nominal_acceleration(q, v, thrust, params)


def from_velocity(v_prev: Expr, v: Expr, q_prev: Expr, thrust_prev: Expr, params: QuadParams,
                  dt: float) -> Expr:
    """``(v - v_prev)/dt - a_nom(q_prev, v_prev, T_prev)`` (see module docstring), m/s^2."""
    return (v - v_prev) / dt - nominal_acceleration(q_prev, v_prev, thrust_prev, params)
