"""The measurement every estimator receives (docs/protocol.md: one stream for all).

Batched over B rollouts. World ENU, body FLU, SI units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TRACKS = ("imu", "velocity", "ideal")
"""The sensing tracks: ``imu`` (noisy motion capture plus a noisy, biased accelerometer),
``velocity`` (noisy motion capture, no accelerometer) and ``ideal`` (no noise, exact specific
force). Every estimator and the sensor models accept exactly these."""


@dataclass(frozen=True)
class Measurement:
    """One sample at time ``t`` (s).

    p (B,3) m and v (B,3) m/s world (motion capture); q (B,4) wxyz body->world;
    omega (B,3) rad/s body (gyro); accel (B,3) m/s^2 body specific force (IMU) or None on
    the velocity track. NaN entries mark missing data.
    """

    t: float
    p: np.ndarray
    v: np.ndarray
    q: np.ndarray
    omega: np.ndarray
    accel: np.ndarray | None = None

    @property
    def batch(self) -> int:
        """Number of rows B."""
        return self.p.shape[0]

    def state(self) -> np.ndarray:
        """(B, 13) measured state ``[p, v, q, omega]``."""
        return np.concatenate([self.p, self.v, self.q, self.omega], axis=1)
