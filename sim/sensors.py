"""Sensor models: motion capture (p, v, attitude) and IMU (specific force, gyro).

Defaults are realistic for a motion-capture arena and a MEMS IMU sampled at 50 Hz:

=================  ==========  ==========================================
signal             noise std   bias (std of a per-run constant)
=================  ==========  ==========================================
position           0.005 m     --
velocity           0.03 m/s    --
attitude           0.002 rad   --           (small rotation of the true q)
gyro               0.005 rad/s 0.002 rad/s
specific force     0.2 m/s^2   0.05 m/s^2   (body frame)
=================  ==========  ==========================================

Off by default (so the benchmark figures above are unchanged), the IMU can add

- a bias random walk: ``b_k = b_0 + sum_j sigma sqrt(dt) n_j`` with ``gyro_bias_walk``
  (rad/s/sqrt(s)) and ``accel_bias_walk`` (m/s^2/sqrt(s)), so ``Var(b_k - b_0) = sigma^2 k dt``;
- airframe vibration on the specific force: per axis a sinusoid at ``vibration_freq`` Hz
  (the rotor rate, aliased by the sampling) with a random phase and RMS ``accel_vibration``
  m/s^2, plus white noise of the same RMS (the broadband part).

:data:`IMU_REALISM` names these four settings with their units; ``metacal simulate`` and
``metacal datagen`` expose them as flags (``--gyro-bias-walk`` ...), validated here.

Tracks (docs/protocol.md): ``ideal`` (no noise, no bias, exact specific force),
``velocity`` (noisy mocap, no accelerometer: ``accel`` is None), ``imu`` (noisy mocap plus
noisy, biased accelerometer). ``latency_steps`` delays every signal by whole samples through
the ring buffers of :mod:`metacal.symbolic.window`. Noise is drawn per rollout from its own seed in
:meth:`Sensors.reset`, so runs are reproducible and a batch equals its rollouts run one by one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from metacal import MetacalError
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import rotations as rot
from metacal.symbolic import window
from metacal.symbolic.measurement import TRACKS, Measurement
from metacal.symbolic.types import Seeds

IMU_REALISM: dict[str, str] = {
    "gyro_bias_walk": "gyro bias random walk, rad/s/sqrt(s) (default 0)",
    "accel_bias_walk": "specific-force bias random walk, m/s^2/sqrt(s) (default 0)",
    "accel_vibration": "airframe vibration on the specific force, m/s^2 RMS of the "
                       "sinusoid and of the broadband part (default 0)",
    "vibration_freq": "vibration frequency, Hz (default 180, aliased by the sampling)",
}
"""The IMU realism settings of :class:`SensorConfig` (off by default) and their meaning."""


@dataclass(frozen=True)
class SensorConfig:
    """Sensor noise model (module docstring): the sensing ``track`` and the standard
    deviations of position (m), velocity (m/s), attitude (rad), gyro (rad/s) noise and gyro
    bias (rad/s)."""

    track: str = "imu"
    pos_noise: float = 0.005
    vel_noise: float = 0.03
    att_noise: float = 0.002
    gyro_noise: float = 0.005
    gyro_bias: float = 0.002
    accel_noise: float = 0.2
    accel_bias: float = 0.05
    latency_steps: int = 0
    gyro_bias_walk: float = 0.0     # rad/s/sqrt(s)
    accel_bias_walk: float = 0.0    # m/s^2/sqrt(s)
    accel_vibration: float = 0.0    # m/s^2 RMS of each vibration part
    vibration_freq: float = 180.0   # Hz

    def __post_init__(self):
        if self.track not in TRACKS:
            raise MetacalError(f"unknown sensing track {self.track!r}; choose from {TRACKS}")
        for k in ("pos_noise", "vel_noise", "att_noise", "gyro_noise", "gyro_bias",
                  "accel_noise", "accel_bias", "gyro_bias_walk", "accel_bias_walk",
                  "accel_vibration", "vibration_freq"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise MetacalError(f"sensor {k} must be a finite number >= 0, got {v!r}")
        if self.latency_steps < 0:
            raise MetacalError("latency_steps must be >= 0")

    def effective(self) -> SensorConfig:
        """The ideal track zeroes every noise and bias."""
        if self.track != "ideal":
            return self
        return replace(self, pos_noise=0.0, vel_noise=0.0, att_noise=0.0, gyro_noise=0.0,
                       gyro_bias=0.0, accel_noise=0.0, accel_bias=0.0, gyro_bias_walk=0.0,
                       accel_bias_walk=0.0, accel_vibration=0.0)


_N_RAW = 3 + 3 + 4 + 3 + 3  # p, v, q, omega, accel


class Sensors:
    """The sensors of a batch of rollouts: turn true states and specific forces into
    :class:`~metacal.symbolic.measurement.Measurement` s with seeded noise per rollout."""

    def __init__(self, config: SensorConfig = SensorConfig()):
        self.config = config.effective()
        self.reset([0], 1)

    def reset(self, seeds: Seeds, n_steps: int, dt: float = 0.02) -> None:
        """Draw every bias and noise sample up front, one generator per rollout, so rollout
        ``b`` of a batch sees exactly what a single run with seed ``seeds[b]`` sees.
        ``dt`` (s) is the sample time (for the bias random walk and the vibration)."""
        c = self.config
        scale = np.array([c.pos_noise] * 3 + [c.vel_noise] * 3 + [c.att_noise] * 3
                         + [c.gyro_noise] * 3 + [c.accel_noise] * 3)
        walk = np.array([c.gyro_bias_walk] * 3 + [c.accel_bias_walk] * 3) * np.sqrt(dt)
        t = np.arange(n_steps) * dt
        noise, bias, drift = [], [], []
        for seed in np.atleast_1d(seeds):
            rng = np.random.default_rng(int(seed))
            bias.append(rng.normal(0, 1, 6) * ([c.gyro_bias] * 3 + [c.accel_bias] * 3))
            n = rng.normal(0, 1, (n_steps, 15)) * scale
            # drawn after the above so the default sensors keep their samples
            d = np.zeros((n_steps, 6))
            if np.any(walk > 0):
                steps = rng.normal(0, 1, (n_steps - 1, 6)) * walk
                d[1:] = np.cumsum(steps, axis=0)
            if c.accel_vibration > 0:
                phase = rng.uniform(0, 2 * np.pi, 3)
                n[:, 12:15] += c.accel_vibration * (
                    np.sqrt(2.0) * np.sin(2 * np.pi * c.vibration_freq * t[:, None] + phase)
                    + rng.normal(0, 1, (n_steps, 3)))
            noise.append(n)
            drift.append(d)
        self._noise = np.stack(noise, axis=1)          # (T, B, 15)
        self._bias = np.stack(bias)                     # (B, 6)
        self._drift = np.stack(drift, axis=1)           # (T, B, 6) bias random walk
        self._k = 0
        self._delay = None

    def measure(self, t: float, x: np.ndarray, accel_b: np.ndarray) -> Measurement:
        """x (B,13) true state; accel_b (B,3) true specific force (body) -> Measurement.
        Call once per sample after :meth:`reset`."""
        c = self.config
        k = min(self._k, self._noise.shape[0] - 1)
        n, bias = self._noise[k], self._bias + self._drift[k]
        self._k += 1
        B = x.shape[0]
        p = x[:, quad.STATE.p] + n[:, 0:3]
        v = x[:, quad.STATE.v] + n[:, 3:6]
        q = x[:, quad.STATE.q]
        if c.att_noise > 0:
            dq = np.concatenate([np.ones((B, 1)), 0.5 * n[:, 6:9]], axis=1)
            q = rot.quat_normalize(rot.quat_multiply(q, dq))
        w = x[:, quad.STATE.omega] + bias[:, 0:3] + n[:, 9:12]
        acc = accel_b + bias[:, 3:6] + n[:, 12:15]
        raw = np.concatenate([p, v, q, w, acc], axis=1)
        if c.latency_steps > 0:
            if self._delay is None:
                self._delay = window.fill(raw, c.latency_steps + 1)
            self._delay = window.push(self._delay, raw)
            raw = window.oldest(self._delay, _N_RAW)
        accel = raw[:, 13:16] if c.track in ("imu", "ideal") else None
        return Measurement(t, raw[:, 0:3], raw[:, 3:6], raw[:, 6:10], raw[:, 10:13], accel)
