"""Input guards and innovation gating, as CasADi expressions (so the generated C has them).

One bad sample must not disable an estimator or the controller. The step Functions of
:mod:`metacal.symbolic.observers` and the DFBC (:mod:`metacal.mpc.dfbc`) therefore treat as
*missing* (state held, last output repeated, counted) every sample that is

- not finite: any NaN or infinite entry in the signals it uses (:func:`all_finite`);
- physically impossible: a collective thrust outside ``[0, THRUST_MARGIN * 4 thrust_max]``
  (a 1e6 N sample is a logging fault, not a disturbance; :func:`plausible_thrust`) or a
  quaternion whose norm is off by more than :data:`QUAT_NORM_TOL` (:func:`plausible_quaternion`);
- an outlier: an estimator's *innovation* ``r_k`` (its disturbance measurement minus its last
  estimate, m/s^2) beyond :data:`GATE_SIGMA` times its running RMS (:func:`innovation_gate`).

The innovation gate keeps ``s2``, the running mean of ``||r||^2`` over accepted samples
(exponential, weight :data:`GATE_BETA` per sample, started at :data:`GATE_SCALE0` ^2), and
accepts a sample when ``||r||^2 <= GATE_SIGMA^2 (s2 + GATE_FLOOR^2)``. After
:data:`GATE_MAX_STREAK` consecutive rejections the next sample is accepted whatever its
innovation, so a real step change of the disturbance is followed after at most that many
samples (0.1 s at 50 Hz); the ``||r||^2`` that enters ``s2`` is capped at four times the
threshold, so one forced outlier widens the gate by a bounded factor only.
"""

from __future__ import annotations

import casadi as ca

from metacal.symbolic.types import CasadiExpr

FINITE_LIMIT = 1e300
"""Magnitudes above this count as non-finite (NaN fails every comparison)."""
THRUST_MARGIN = 2.0
"""Largest plausible collective thrust, as a multiple of the vehicle's ``4 thrust_max``."""
QUAT_NORM_TOL = 0.1
"""Largest plausible ``| ||q|| - 1 |`` of a measured attitude quaternion."""
GATE_SIGMA = 6.0
"""Innovation gate: multiple of the running innovation RMS beyond which a sample is rejected."""
GATE_FLOOR = 1.0
"""Innovation gate floor, m/s^2 (so a noise-free track still follows ordinary changes)."""
GATE_BETA = 0.02
"""Weight of one accepted sample in the running innovation scale (time constant 50 samples)."""
GATE_SCALE0 = 10.0
"""Running innovation RMS assumed before the first sample, m/s^2 (a wide initial gate)."""
GATE_MAX_STREAK = 5
"""Consecutive rejections after which the next sample is accepted whatever its innovation."""


def all_finite(*exprs) -> ca.SX:
    """1 when every entry of every expression is finite, else 0 (CasADi SX)."""
    ok = ca.SX(1)
    for e in exprs:
        for i in range(e.numel()):
            ok = ok * (ca.fabs(e[i]) <= FINITE_LIMIT)
    return ok


def plausible_thrust(thrust: CasadiExpr, thrust_max: float) -> ca.SX:
    """1 when the collective thrust (N) is in ``[0, THRUST_MARGIN * 4 * thrust_max]``."""
    return (thrust >= 0) * (thrust <= THRUST_MARGIN * 4.0 * thrust_max)


def plausible_quaternion(q: CasadiExpr) -> ca.SX:
    """1 when ``| ||q|| - 1 | <= QUAT_NORM_TOL``."""
    return ca.fabs(ca.norm_2(q) - 1) <= QUAT_NORM_TOL


def innovation_gate(r: CasadiExpr, s2: CasadiExpr, streak: CasadiExpr,
                    first: CasadiExpr) -> tuple[CasadiExpr, CasadiExpr]:
    """The gate of the module docstring on the innovation ``r`` (3,) m/s^2.

    ``s2`` the running mean of ``||r||^2`` ((m/s^2)^2; ignored when ``first`` is 1: the
    first sample uses ``GATE_SCALE0^2``), ``streak`` the current number of consecutive
    rejections. Returns ``(passed, s2_if_accepted)``: ``passed`` 1 to accept the sample.
    """
    s2 = ca.if_else(first, GATE_SCALE0**2, s2)
    r2 = ca.sumsqr(r)
    threshold = GATE_SIGMA**2 * (s2 + GATE_FLOOR**2)
    passed = ca.logic_or(r2 <= threshold, streak >= GATE_MAX_STREAK)
    return passed, s2 + GATE_BETA * (ca.fmin(r2, 4 * threshold) - s2)
