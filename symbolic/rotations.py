"""Rotations: unit quaternions ``q = [w, x, y, z]`` (MuJoCo order), body->world.

Every function accepts either CasADi symbols/matrices (a single column vector) or numpy
arrays with the component on the last axis (so ``(..., 4)`` batches work), and returns the
same kind. Conventions:

- ``R_wb = rotation_matrix_from_quaternion_wxyz(q)`` maps body vectors to world: ``v_w = R_wb v_b``.
- Hamilton product, ``q_dot = 0.5 q (x) [0, omega_b]`` with ``omega_b`` the body angular rate.
- ZYX Euler angles ``(roll, pitch, yaw)``: ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (for interop
  with codes that use Euler angles; internally metacal uses quaternions only).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from metacal.symbolic.types import Expr

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


def _is_casadi(a: Expr) -> bool:
    return isinstance(a, _CASADI_TYPES)


def _parts(a: Expr, n: int) -> list:
    if _is_casadi(a):
        return [a[i] for i in range(n)]
    a = np.asarray(a, dtype=float)
    if a.shape[-1] != n:
        raise ValueError(f"expected last axis of length {n}, got shape {a.shape}")
    return [a[..., i] for i in range(n)]


def _vec(parts: list, like: Expr) -> Expr:
    if _is_casadi(like):
        return ca.vertcat(*parts)
    return np.stack(np.broadcast_arrays(*parts), axis=-1)


def _mat(rows: list[list], like: Expr) -> Expr:
    """rows: 3 lists of 3 entries."""
    if _is_casadi(like):
        return ca.vertcat(*[ca.horzcat(*r) for r in rows])
    return np.stack([np.stack(np.broadcast_arrays(*r), axis=-1) for r in rows], axis=-2)


def _sqrt(a: Expr) -> Expr:
    return ca.sqrt(a) if _is_casadi(a) else np.sqrt(a)


def quat_multiply(q1: Expr, q2: Expr) -> Expr:
    """Hamilton product ``q1 (x) q2``; shapes (4,) or (..., 4)."""
    w1, x1, y1, z1 = _parts(q1, 4)
    w2, x2, y2, z2 = _parts(q2, 4)
    return _vec([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ], q1)


def quat_conjugate(q: Expr) -> Expr:
    """``[w, -x, -y, -z]`` (the inverse of a unit quaternion); shapes (4,) or (..., 4)."""
    w, x, y, z = _parts(q, 4)
    return _vec([w, -x, -y, -z], q)


def quat_norm(q: Expr) -> Expr:
    """``|q|``: a scalar, or (...,) for (..., 4)."""
    w, x, y, z = _parts(q, 4)
    return _sqrt(w * w + x * x + y * y + z * z)


def quat_normalize(q: Expr) -> Expr:
    """``q / |q|``."""
    n = quat_norm(q)
    if _is_casadi(q):
        return q / n
    return np.asarray(q, dtype=float) / n[..., None]


def quat_derivative(q: Expr, omega_b: Expr) -> Expr:
    """``q_dot = 0.5 q (x) [0, omega_b]`` with ``omega_b`` in rad/s, body frame."""
    wx, wy, wz = _parts(omega_b, 3)
    zero = 0 * wx
    return 0.5 * quat_multiply(q, _vec([zero, wx, wy, wz], omega_b))


def rotation_matrix_from_quaternion_wxyz(q: Expr) -> Expr:
    """``R_wb`` (3, 3) or (..., 3, 3) from a unit quaternion (not renormalized here)."""
    w, x, y, z = _parts(q, 4)
    return _mat([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ], q)


def quaternion_wxyz_from_rotation_matrix(R: Expr) -> Expr:
    """Unit quaternion with ``w >= 0`` from ``R_wb``; numpy only, shape (3, 3) or (..., 3, 3).

    Shepperd's method: picks the largest of w, x, y, z to divide by, so it is accurate for
    every rotation.
    """
    R = np.asarray(R, dtype=float)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    tr = np.trace(R, axis1=1, axis2=2)
    diag = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    pick = np.argmax(diag, axis=1)
    q = np.empty((R.shape[0], 4))
    for i in range(R.shape[0]):
        m = R[i]
        k = pick[i]
        if k == 0:
            s = 2.0 * np.sqrt(1.0 + tr[i])
            q[i] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s,
                    (m[1, 0] - m[0, 1]) / s]
        elif k == 1:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            q[i] = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s,
                    (m[0, 2] + m[2, 0]) / s]
        elif k == 2:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            q[i] = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s,
                    (m[1, 2] + m[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            q[i] = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s,
                    (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(batch + (4,))


def quaternion_wxyz_from_euler_zyx(roll: Expr, pitch: Expr, yaw: Expr) -> Expr:
    """Quaternion of ``Rz(yaw) Ry(pitch) Rx(roll)``; angles in rad (scalars or arrays)."""
    if _is_casadi(roll) or _is_casadi(pitch) or _is_casadi(yaw):
        cos, sin = ca.cos, ca.sin
        like = ca.SX(1) if not any(isinstance(a, ca.MX) for a in (roll, pitch, yaw)) else ca.MX(1)
    else:
        cos, sin = np.cos, np.sin
        like = None
    cr, sr = cos(roll / 2), sin(roll / 2)
    cp, sp = cos(pitch / 2), sin(pitch / 2)
    cy, sy = cos(yaw / 2), sin(yaw / 2)
    parts = [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
             cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]
    return _vec(parts, like)


def euler_zyx_from_quaternion_wxyz(q: Expr) -> Expr:
    """``(roll, pitch, yaw)`` in rad of a unit quaternion; pitch in [-pi/2, pi/2]."""
    w, x, y, z = _parts(q, 4)
    if _is_casadi(q):
        atan2, asin, clip = ca.atan2, ca.asin, lambda a: ca.fmin(ca.fmax(a, -1), 1)
    else:
        atan2, asin, clip = np.arctan2, np.arcsin, lambda a: np.clip(a, -1, 1)
    roll = atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = asin(clip(2 * (w * y - z * x)))
    yaw = atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    if _is_casadi(q):
        return ca.vertcat(roll, pitch, yaw)
    return np.stack([roll, pitch, yaw], axis=-1)


def skew(v: Expr) -> Expr:
    """``[v]_x`` with ``skew(a) b = a x b``."""
    a, b, c = _parts(v, 3)
    zero = 0 * a
    return _mat([[zero, -c, b], [c, zero, -a], [-b, a, zero]], v)


def vee(S: Expr) -> Expr:
    """Inverse of :func:`skew` for a (3, 3) skew-symmetric matrix (casadi or numpy (...,3,3))."""
    if _is_casadi(S):
        return ca.vertcat(S[2, 1], S[0, 2], S[1, 0])
    S = np.asarray(S)
    return np.stack([S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]], axis=-1)


def rotate(q: Expr, v_b: Expr) -> Expr:
    """``R_wb(q) v_b``: a body vector in world coordinates (casadi (3,) or numpy (..., 3))."""
    R = rotation_matrix_from_quaternion_wxyz(q)
    if _is_casadi(q) or _is_casadi(v_b):
        return ca.mtimes(R, v_b)
    return np.einsum("...ij,...j->...i", R, np.asarray(v_b, dtype=float))


def quat_slerp(q0: Expr, q1: Expr, s: float | np.ndarray) -> Expr:
    """Spherical linear interpolation from ``q0`` (s = 0) to ``q1`` (s = 1); numpy only.

    q0, q1: (..., 4) unit quaternions wxyz; s: (...) fraction in [0, 1]. Takes the shorter
    arc (``q1`` is sign-flipped when ``q0 . q1 < 0``, the same rotation) and falls back to
    normalized linear interpolation for nearly equal quaternions. Returns (..., 4) unit
    quaternions.
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    s = np.asarray(s, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1 - s, np.sin((1 - s) * theta) / safe)
    w1 = np.where(small, s, np.sin(s * theta) / safe)
    return quat_normalize(w0 * q0 + w1 * q1)
