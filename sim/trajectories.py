"""Reference trajectories with analytic derivatives up to snap, batched.

Every trajectory has a batch size ``B`` and ``evaluate(t)`` with ``t`` a scalar or ``(B,)``
array of times in s, returning a :class:`TrajectorySample` whose fields are ``(B, 3)`` arrays
(world ENU, m, m/s, m/s^2, m/s^3, m/s^4) and ``(B,)`` yaw (rad) and yaw rate (rad/s).

- :class:`SinusoidTrajectory` -- per-axis ``c + A sin(w t + phase)``: hover, circle, and the
  paper's lemniscate (:func:`lemniscate`, docs/paper.md section 3).
- :class:`WaypointTrajectory` -- piecewise septic (7th-order) polynomials through waypoints,
  with position, velocity, acceleration and jerk matched at every knot (so the reference is
  C^3 and snap is bounded); knot velocities from central differences, acceleration and jerk
  zero at knots, rest at both ends. Closed form: one constant 8x8 matrix, no optimization;
  vectorized over rollouts with different waypoint counts (padded by repeating the last).
  Past its final time a trajectory holds the last waypoint at rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from metacal import MetacalError


@dataclass(frozen=True)
class TrajectorySample:
    """A reference sample for B rollouts, world ENU: p (B, 3) m, v (B, 3) m/s, a (B, 3)
    m/s^2, j (B, 3) m/s^3, s (B, 3) m/s^4 (snap), yaw (B,) rad, yaw_rate (B,) rad/s (a
    :class:`~metacal.symbolic.types.FlatReference`)."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    s: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray

    def take(self, idx: int | slice | np.ndarray) -> TrajectorySample:
        """The sample of the rollouts ``idx`` (index into the batch axis)."""
        return TrajectorySample(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


class Trajectory:
    """Base of the reference trajectories (a
    :class:`~metacal.symbolic.types.ReferenceTrajectory`): ``evaluate(t)`` gives the
    :class:`TrajectorySample` of ``batch`` rollouts at ``t`` s; ``duration`` s."""

    batch: int = 1
    duration: float = math.inf

    def evaluate(self, t: float | np.ndarray) -> TrajectorySample:  # pragma: no cover - interface
        """The reference at time ``t`` s (a scalar, or (B,) one per rollout)."""
        raise NotImplementedError

    def _times(self, t: float | np.ndarray) -> np.ndarray:
        """The reference at time ``t`` s (a scalar or (B,))."""
        t = np.asarray(t, dtype=float)
        return np.broadcast_to(t, (self.batch,)).astype(float) if t.ndim == 0 else t


class SinusoidTrajectory(Trajectory):
    """``p_i(t) = offset_i + amp_i sin(omega_i t + phase_i)``; arrays broadcast to (B, 3)."""

    def __init__(self, offset: npt.ArrayLike, amp: npt.ArrayLike, omega: npt.ArrayLike,
                 phase: npt.ArrayLike, batch: int = 1, duration: float = math.inf,
                 yaw: float = 0.0):
        self.batch = batch
        self.duration = duration
        shape = (batch, 3)
        self.offset, self.amp, self.omega, self.phase = (
            np.broadcast_to(np.asarray(a, dtype=float), shape).copy()
            for a in (offset, amp, omega, phase))
        self.yaw0 = float(yaw)

    def evaluate(self, t: float | np.ndarray) -> TrajectorySample:
        """The reference at time ``t`` s (a scalar, or (B,) one per rollout)."""
        t = self._times(t)[:, None]
        arg = self.omega * t + self.phase
        derivs = [self.offset + self.amp * np.sin(arg)]
        for n in range(1, 5):
            derivs.append(self.amp * self.omega**n * np.sin(arg + n * np.pi / 2))
        zeros = np.zeros(self.batch)
        return TrajectorySample(*derivs, yaw=zeros + self.yaw0, yaw_rate=zeros)


def hover(position: npt.ArrayLike = (0.0, 0.0, 1.5), batch: int = 1) -> SinusoidTrajectory:
    """Hold ``position`` (3,) m world (yaw 0) for ``batch`` rollouts."""
    return SinusoidTrajectory(position, 0.0, 0.0, 0.0, batch=batch)


def circle(radius: float = 1.5, period: float = 5.0, altitude: float = 1.0,
           batch: int = 1) -> SinusoidTrajectory:
    """Counter-clockwise circle about the origin starting at (radius, 0, altitude)."""
    w = 2 * np.pi / period
    return SinusoidTrajectory((0, 0, altitude), (radius, radius, 0), w,
                              (np.pi / 2, 0, 0), batch=batch)


def lemniscate(batch: int = 1) -> SinusoidTrajectory:
    """docs/paper.md section 3:
    ``[3 sin(2 pi t/7.5), 3 sin(2 pi t/3.75), 0.5 - 0.5 cos(2 pi t/3.75)]`` m."""
    w1, w2 = 2 * np.pi / 7.5, 2 * np.pi / 3.75
    return SinusoidTrajectory((0, 0, 0.5), (3, 3, 0.5), (w1, w2, w2), (0, 0, -np.pi / 2),
                              batch=batch, duration=7.5)


def _septic_matrix() -> np.ndarray:
    """M with ``c = M @ [p0, v0, a0, j0, p1, v1, a1, j1]`` for p(s) = sum c_i s^i on [0, 1]."""
    rows = []
    for s in (0.0, 1.0):
        for d in range(4):
            row = np.zeros(8)
            for i in range(d, 8):
                row[i] = math.factorial(i) / math.factorial(i - d) * s ** (i - d)
            rows.append(row)
    return np.linalg.inv(np.array(rows))


_SEPTIC = _septic_matrix()


class WaypointTrajectory(Trajectory):
    """Septic splines through waypoints.

    waypoints (B, K, 3) m; knot_times (B, K) s, increasing, starting at 0. Rollouts with
    fewer waypoints repeat their last waypoint with a later time (zero-length pieces are
    never evaluated because the last knot time is where the trajectory ends).
    """

    def __init__(self, waypoints: npt.ArrayLike, knot_times: npt.ArrayLike, yaw: float = 0.0):
        wp = np.asarray(waypoints, dtype=float)
        tk = np.asarray(knot_times, dtype=float)
        if wp.ndim != 3 or wp.shape[-1] != 3 or tk.shape != wp.shape[:2] or wp.shape[1] < 2:
            raise MetacalError("waypoints must be (B, K>=2, 3) with knot_times (B, K)")
        if np.any(np.diff(tk, axis=1) < 0) or np.any(tk[:, 0] != 0):
            raise MetacalError("knot_times must start at 0 and not decrease")
        self.batch, K = wp.shape[:2]
        self.knots = tk
        self.waypoints = wp
        self.duration = float(tk[:, -1].min())
        self.end_times = tk[:, -1].copy()
        dur = np.diff(tk, axis=1)                       # (B, K-1)
        vel = np.zeros_like(wp)
        span = tk[:, 2:] - tk[:, :-2]
        with np.errstate(invalid="ignore", divide="ignore"):
            inner = (wp[:, 2:] - wp[:, :-2]) / span[..., None]
        vel[:, 1:-1] = np.where(span[..., None] > 0, inner, 0.0)
        # rest at the first and last knot, and at any knot next to a zero-length (padding) piece
        rest = np.zeros(wp.shape[:2], dtype=bool)
        rest[:, [0, -1]] = True
        rest[:, 1:] |= dur == 0
        rest[:, :-1] |= dur == 0
        vel[rest] = 0.0
        zeros = np.zeros_like(wp[:, :-1])
        T = np.where(dur > 0, dur, 1.0)[..., None]
        bnd = np.stack([wp[:, :-1], vel[:, :-1] * T, zeros, zeros,
                        wp[:, 1:], vel[:, 1:] * T, zeros, zeros], axis=-1)  # (B,K-1,3,8)
        self.coef = bnd @ _SEPTIC.T                      # (B, K-1, 3, 8)
        self.seg_dur = np.where(dur > 0, dur, 1.0)
        self.yaw0 = float(yaw)

    def evaluate(self, t: float | np.ndarray) -> TrajectorySample:
        """The reference at time ``t`` s (a scalar, or (B,) one per rollout)."""
        t = self._times(t)
        B = self.batch
        tc = np.clip(t, 0.0, self.end_times)
        idx = (tc[:, None] >= self.knots[:, 1:-1]).sum(axis=1)  # segment index
        rows = np.arange(B)
        T = self.seg_dur[rows, idx]
        s = np.clip((tc - self.knots[rows, idx]) / T, 0.0, 1.0)
        c = self.coef[rows, idx]                        # (B, 3, 8)
        out = []
        for d in range(5):
            acc = np.zeros((B, 3))
            for i in range(d, 8):
                k = math.factorial(i) / math.factorial(i - d)
                acc += k * c[..., i] * (s ** (i - d))[:, None]
            out.append(acc / (T ** d)[:, None])
        done = (t >= self.end_times)[:, None]
        for d in range(1, 5):
            out[d] = np.where(done, 0.0, out[d])
        zeros = np.zeros(B)
        return TrajectorySample(*out, yaw=zeros + self.yaw0, yaw_rate=zeros)


def random_waypoint_trajectories(rng: np.random.Generator, batch: int,
                                 n_waypoints: tuple[int, int] = (2, 4),
                                 duration: tuple[float, float] = (4.0, 10.0),
                                 box: tuple[tuple[float, float], ...] = ((-3, 3), (-3, 3),
                                                                         (-2, 2))
                                 ) -> WaypointTrajectory:
    """docs/paper.md section 5: 2-4 waypoints uniform in ``box`` (m), total 4-10 s, from and to
    rest. The first waypoint is the start; times are split proportional to distance."""
    lo, hi = n_waypoints
    counts = rng.integers(lo, hi + 1, size=batch)
    K = int(counts.max())
    box = np.asarray(box, dtype=float)
    wp = rng.uniform(box[:, 0], box[:, 1], size=(batch, K, 3))
    total = rng.uniform(*duration, size=batch)
    times = np.zeros((batch, K))
    for b in range(batch):
        n = counts[b]
        wp[b, n:] = wp[b, n - 1]
        dist = np.linalg.norm(np.diff(wp[b, :n], axis=0), axis=1) + 0.3
        times[b, 1:n] = np.cumsum(dist) / dist.sum() * total[b]
        times[b, n:] = total[b]
    return WaypointTrajectory(wp, times)
