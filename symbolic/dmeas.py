"""Disturbance *measurements*: what the adaptive laws and the base learner regress on.

With the nominal model ``v_dot = g + (T/m) R e3 + d`` (m/s^2, world):

- IMU track: the accelerometer reads the specific force ``f_b = R^T (v_dot - g)`` (body), so
  ``d_meas = R (f_b - (T/m) e3)`` -- no delay, noise = accelerometer noise (0.2 m/s^2 by
  default) plus its bias, rotated.
- Velocity track: ``d_meas_k = (v_k - v_{k-1}) / h - g - (T_{k-1}/m) R_{k-1} e3``, the mean
  disturbance over the last interval: it lags by half a sample (h/2 = 0.01 s at 50 Hz) and its
  noise is ``sqrt(2) sigma_v / h`` (about 2.1 m/s^2 for 0.03 m/s at 50 Hz), so the estimators
  low-pass it (their own gains set the bandwidth).

``T`` is the collective thrust applied over the last interval (N), ``m`` the nominal mass (kg).
Both functions accept CasADi expressions or numpy arrays with components on the last axis.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from metacal.symbolic import rotations as rot
from metacal.symbolic.quadrotor import GRAVITY_W


def _e3(scale, like):
    if isinstance(like, ca.SX | ca.MX | ca.DM) or isinstance(scale, ca.SX | ca.MX | ca.DM):
        return ca.vertcat(0, 0, scale)
    scale = np.asarray(scale, dtype=float)
    z = np.zeros(scale.shape + (3,))
    z[..., 2] = scale
    return z


def thrust_acceleration(q, thrust, mass: float):
    """``(T/m) R(q) e3``: the nominal thrust acceleration, m/s^2 world (the representation
    signal ``thrust_acc`` with the thrust applied over the last interval)."""
    return rot.rotate(q, _e3(thrust / mass, q))


def from_imu(q, accel_b, thrust, mass: float):
    """``R(q) (f_b - (T/m) e3)``; q wxyz, accel_b body specific force m/s^2, thrust N."""
    return rot.rotate(q, accel_b) - thrust_acceleration(q, thrust, mass)


def from_velocity(v_prev, v, q_prev, thrust_prev, mass: float, dt: float):
    """``(v - v_prev)/dt - g - (T_prev/m) R(q_prev) e3`` (see module docstring)."""
    g = ca.DM(GRAVITY_W) if isinstance(v, ca.SX | ca.MX | ca.DM) else GRAVITY_W
    return (v - v_prev) / dt - g - rot.rotate(q_prev, _e3(thrust_prev / mass, v))
