"""Disturbances as input signals to the true plant, batched over rollouts.

The true plant (:func:`metacal.symbolic.quadrotor.build_plant_step`) differs from the nominal
model by a named :class:`PlantMismatch` (true mass, inertia, drag coefficients per rollout)
and an external force signal ``f_ext(t) -> (B, 3)`` in N, world frame, held over each
integration step. The resulting true disturbance in the nominal model's terms,
``d = v_dot_true - g - (T/m_nominal) R e3`` (m/s^2), is reported by the plant and logged.

Force signals: :class:`ConstantForce`, :class:`FourierForce` (random Fourier series, constant
plus sines), :class:`RecordedForce` (a sampled profile, linearly interpolated, from ``.npz`` with
an array ``force`` or ``.csv``; 3xT or Tx3, N, world ENU), :class:`PendulumForce` (the tether
force of a swinging payload), :class:`GustForce` (broadband gusts: low-pass filtered noise,
precomputed per rollout on a time grid) and :class:`SumForce`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from metacal import MetacalError
from metacal.symbolic.params import GRAVITY, QuadParams


@dataclass(frozen=True)
class PlantMismatch:
    """True plant parameters per rollout: mass (B,) kg, inertia (B,3) kg m^2, drag (B,3) 1/s,
    and the rotor time constant ``motor_tau`` (B,) s of the first-order motor lag
    ``dT_i/dt = (T_cmd_i - T_i) / motor_tau`` (``None`` or 0: rotors follow the command
    instantly, the default, so runs without it are unchanged)."""

    mass: np.ndarray
    inertia: np.ndarray
    drag: np.ndarray
    motor_tau: np.ndarray | None = None

    @property
    def batch(self) -> int:
        """Number of rollouts B."""
        return self.mass.shape[0]

    @property
    def tau(self) -> np.ndarray:
        """(B,) rotor time constants, s (zeros without motor dynamics)."""
        if self.motor_tau is None:
            return np.zeros(self.batch)
        tau = np.broadcast_to(np.asarray(self.motor_tau, dtype=float).reshape(-1), (self.batch,))
        if not np.all(np.isfinite(tau)) or np.any(tau < 0):
            raise MetacalError("motor_tau must be finite and >= 0")
        return tau

    def with_motors(self, motor_tau: float | npt.ArrayLike) -> PlantMismatch:
        """The same plant with rotor time constant(s) ``motor_tau`` (s, scalar or (B,))."""
        return dataclasses.replace(self, motor_tau=np.broadcast_to(
            np.asarray(motor_tau, dtype=float).reshape(-1), (self.batch,)).copy())

    @staticmethod
    def nominal(params: QuadParams, batch: int = 1, motors: bool = False) -> PlantMismatch:
        """The nominal vehicle; with ``motors`` its rotors lag by ``params.motor_tau``."""
        mm = PlantMismatch(np.full(batch, params.mass), np.tile(params.inertia, (batch, 1)),
                           np.tile(params.drag, (batch, 1)))
        return mm.with_motors(params.motor_tau) if motors else mm

    @staticmethod
    def paper(params: QuadParams, batch: int = 1) -> PlantMismatch:
        """docs/paper.md section 3: true mass 1.13 kg for the 0.83 kg paper vehicle (scaled by
        the same ratio for other vehicles), drag D = diag(0.6, 0.6, 0.1) 1/s."""
        return PlantMismatch(np.full(batch, params.mass * 1.13 / 0.83),
                             np.tile(params.inertia, (batch, 1)),
                             np.tile((0.6, 0.6, 0.1), (batch, 1)))


class ForceSignal:
    """An external force on the vehicle, a function of time: ``signal(t)`` (B, 3) N world
    ENU at the centre of mass, one row per rollout of the batch."""

    batch: int = 1

    def __call__(self, t: float) -> np.ndarray:  # pragma: no cover - interface
        """The external force at time ``t`` s: (B, 3) N, world ENU, at the centre of mass."""
        raise NotImplementedError

    def sample(self, times: npt.ArrayLike) -> np.ndarray:
        """The signal at each of ``times`` (G,) s: (G, B, 3) N. Subclasses vectorize this."""
        return np.stack([np.broadcast_to(self(float(t)), (self.batch, 3)) for t in times])


class ConstantForce(ForceSignal):
    """A constant force (3,) or (B, 3) N world."""

    def __init__(self, force: npt.ArrayLike, batch: int = 1):
        self.force = np.broadcast_to(np.asarray(force, dtype=float), (batch, 3)).copy()
        self.batch = batch

    def __call__(self, t: float):
        """The force at time ``t`` s: (B, 3) N world."""
        return self.force


class FourierForce(ForceSignal):
    """``F_i(t) = c_i + sum_j A_ij sin(2 pi f_j t + phi_ij)`` (N).

    const (B,3) N; amps (B,3,J) N; freqs (J,) Hz or (B,3,J); phases (B,3,J) rad.
    """

    def __init__(self, const: npt.ArrayLike, amps: npt.ArrayLike, freqs: npt.ArrayLike,
                 phases: npt.ArrayLike):
        self.const = np.asarray(const, dtype=float)
        self.amps = np.asarray(amps, dtype=float)
        self.freqs = np.broadcast_to(np.asarray(freqs, dtype=float), self.amps.shape)
        self.phases = np.asarray(phases, dtype=float)
        self.batch = self.const.shape[0]

    def __call__(self, t: float):
        """The force at time ``t`` s: (B, 3) N world."""
        return self.const + np.sum(
            self.amps * np.sin(2 * np.pi * self.freqs * t + self.phases), axis=-1)

    def sample(self, times: npt.ArrayLike) -> np.ndarray:
        """The signal at each of ``times`` (G,) s: (G, B, 3) N world (vectorized)."""
        t = np.asarray(times, dtype=float)
        f = self.freqs.reshape(-1, self.freqs.shape[-1])
        if np.all(f == f[0]):
            # shared frequencies: sin(a + phi) = sin a cos phi + cos a sin phi, as two products
            arg = 2 * np.pi * t[:, None] * f[0]                   # (G, J)
            return (self.const + np.einsum("gj,bij->gbi", np.sin(arg), self.amps * np.cos(
                self.phases)) + np.einsum("gj,bij->gbi", np.cos(arg),
                                          self.amps * np.sin(self.phases)))
        return self.const + np.sum(self.amps * np.sin(
            2 * np.pi * self.freqs * t[:, None, None, None] + self.phases), axis=-1)

    @staticmethod
    def random(rng: np.random.Generator, batch: int, bounds: npt.ArrayLike,
               freqs: npt.ArrayLike) -> FourierForce:
        """Amplitudes uniform in +-bounds; bounds = [B_const, B_1, ..., B_J] (N) for
        frequencies ``freqs`` (Hz) (docs/paper.md section 5)."""
        bounds = np.asarray(bounds, dtype=float)
        J = len(freqs)
        const = rng.uniform(-bounds[0], bounds[0], size=(batch, 3))
        amps = rng.uniform(-1, 1, size=(batch, 3, J)) * bounds[1:]
        phases = rng.uniform(0, 2 * np.pi, size=(batch, 3, J))
        return FourierForce(const, amps, np.asarray(freqs, dtype=float), phases)


class RecordedForce(ForceSignal):
    """A force profile sampled every ``dt`` s, (T, 3) N world; linear interpolation, held
    after its end. The same profile for every rollout of the batch."""

    def __init__(self, force: npt.ArrayLike, dt: float, batch: int = 1):
        force = np.asarray(force, dtype=float)
        if force.ndim != 2 or 3 not in force.shape:
            raise MetacalError(f"force profile must be 3xT or Tx3, got shape {force.shape}")
        if force.shape[1] != 3:
            force = force.T
        if force.shape[0] < 2 or not np.all(np.isfinite(force)):
            raise MetacalError("force profile needs at least 2 finite samples")
        if not dt > 0:
            raise MetacalError(f"force sample time must be positive, got {dt}")
        self.force, self.dt, self.batch = force, float(dt), batch
        self.times = np.arange(force.shape[0]) * dt

    @property
    def duration(self) -> float:
        """Length of the profile, s (the force is held after it)."""
        return float(self.times[-1])

    def __call__(self, t: float):
        """The force at time ``t`` s: (B, 3) N world."""
        f = np.array([np.interp(t, self.times, self.force[:, i]) for i in range(3)])
        return np.broadcast_to(f, (self.batch, 3))

    @staticmethod
    def load(path: str | Path, dt: float, batch: int = 1) -> RecordedForce:
        """Read a profile (T, 3) N sampled every ``dt`` s from ``.npz`` (array ``force``) or
        ``.csv`` (three columns); errors are one-line :class:`~metacal.MetacalError` s."""
        path = Path(path)
        if not path.is_file():
            raise MetacalError(f"force file not found: {path}")
        try:
            if path.suffix == ".npz":
                from metacal.io import read_npz

                data = read_npz(path, "force profile")
                if "force" not in data:
                    raise MetacalError(f"{path}: no array 'force'")
                force = data["force"]
            elif path.suffix == ".csv":
                force = np.loadtxt(path, delimiter=",", ndmin=2)
            else:
                raise MetacalError(f"{path}: force file must be .npz or .csv")
        except (ValueError, OSError) as exc:
            if isinstance(exc, MetacalError):
                raise
            raise MetacalError(f"{path}: cannot read force profile ({exc})") from None
        return RecordedForce(force, dt, batch)


class SumForce(ForceSignal):
    """The sum of several force signals (broadcast to the largest batch)."""

    def __init__(self, *signals: ForceSignal):
        self.signals = signals
        self.batch = max(s.batch for s in signals)

    def __call__(self, t: float):
        """The force at time ``t`` s: (B, 3) N world."""
        return sum(np.broadcast_to(s(t), (self.batch, 3)) for s in self.signals)

    def sample(self, times: npt.ArrayLike) -> np.ndarray:
        """The signal at each of ``times`` (G,) s: (G, B, 3) N world (vectorized)."""
        return sum(np.broadcast_to(s.sample(times), (len(times), self.batch, 3))
                   for s in self.signals)


class ZeroForce(ConstantForce):
    """No external force."""

    def __init__(self, batch: int = 1):
        super().__init__(0.0, batch)


class PendulumForce(ForceSignal):
    """Tether force of a payload-like pendulum (N, world), prescribed (not coupled to the
    vehicle's motion): payload mass ``m_p`` on a rope of length ``L`` swinging at
    ``w = sqrt(g / L)`` in two planes with angles from the vertical

        theta_i(t) = A_i exp(-zeta w t) sin(w t + phi_i),    i in {x, y}

    and the rope pulling the vehicle towards the payload with the tension of the swing,
    ``F = m_p (g + L |theta_dot|^2) [sin theta_x, sin theta_y, -c]``,
    ``c = sqrt(1 - sin^2 theta_x - sin^2 theta_y)``. So the vehicle feels the payload's weight
    plus a horizontal oscillation at ``w`` and a vertical ripple at ``2 w``.

    mass (B,) kg (0 = no payload); length (B,) m; amp (B,2) rad (|amp| < 45 deg);
    phase (B,2) rad; damping (B,) ratio zeta >= 0.
    """

    def __init__(self, mass: npt.ArrayLike, length: npt.ArrayLike, amp: npt.ArrayLike,
                 phase: npt.ArrayLike, damping: npt.ArrayLike):
        self.mass = np.asarray(mass, dtype=float)
        self.length = np.asarray(length, dtype=float)
        self.amp = np.asarray(amp, dtype=float)
        self.phase = np.asarray(phase, dtype=float)
        self.damping = np.asarray(damping, dtype=float)
        self.batch = self.mass.shape[0]
        if (self.length.shape != (self.batch,) or self.amp.shape != (self.batch, 2)
                or self.phase.shape != (self.batch, 2) or self.damping.shape != (self.batch,)):
            raise MetacalError("pendulum: mass, length, damping (B,) and amp, phase (B, 2)")
        if np.any(self.length <= 0) or np.any(np.abs(self.amp) >= np.pi / 4):
            raise MetacalError("pendulum: length must be > 0 and |amp| < 45 deg")
        self.omega = np.sqrt(GRAVITY / self.length)

    def __call__(self, t: float):
        """The force at time ``t`` s: (B, 3) N world."""
        return self.sample(np.array([float(t)]))[0]

    def sample(self, times: npt.ArrayLike) -> np.ndarray:
        """The signal at each of ``times`` (G,) s: (G, B, 3) N world (vectorized)."""
        t = np.asarray(times, dtype=float)[:, None, None]          # (G, 1, 1)
        out = np.zeros((t.shape[0], self.batch, 3))
        on = self.mass > 0                                         # rollouts with a payload
        w = self.omega[on, None]
        zeta = self.damping[on, None]
        env = self.amp[on] * np.exp(-zeta * w * t)                 # (G, B_on, 2)
        arg = w * t + self.phase[on]
        sin_arg, cos_arg = np.sin(arg), np.cos(arg)
        th = env * sin_arg
        th_dot = env * w * (cos_arg - zeta * sin_arg)
        s = np.sin(th)
        c = np.sqrt(np.clip(1.0 - np.sum(s**2, axis=-1), 0.0, 1.0))
        tension = self.mass[on] * (GRAVITY + self.length[on] * np.sum(th_dot**2, axis=-1))
        out[:, on] = tension[..., None] * np.stack([s[..., 0], s[..., 1], -c], axis=-1)
        return out


class GridForce(ForceSignal):
    """A force profile per rollout on a uniform time grid (B, G, 3) N world, sample time
    ``dt``; linear interpolation, held after its end. :meth:`from_signal` tabulates any
    signal once (vectorized over time) so that a long batched run pays one interpolation
    per call instead of re-evaluating sums of sines."""

    def __init__(self, grid: npt.ArrayLike, dt: float):
        self.grid = np.asarray(grid, dtype=float)
        if self.grid.ndim != 3 or self.grid.shape[2] != 3 or self.grid.shape[1] < 2:
            raise MetacalError(f"gust grid must be (B, G>=2, 3), got {self.grid.shape}")
        if not dt > 0:
            raise MetacalError(f"gust sample time must be positive, got {dt}")
        self.dt, self.batch = float(dt), self.grid.shape[0]

    def __call__(self, t: float):
        """The force at time ``t`` s: (B, 3) N world."""
        G = self.grid.shape[1]
        s = min(max(t / self.dt, 0.0), G - 1.0)
        i = min(int(s), G - 2)
        a = s - i
        return (1.0 - a) * self.grid[:, i] + a * self.grid[:, i + 1]

    def sample(self, times: npt.ArrayLike) -> np.ndarray:
        """The signal at each of ``times`` (G,) s: (G, B, 3) N world (vectorized)."""
        G = self.grid.shape[1]
        s = np.clip(np.asarray(times, dtype=float) / self.dt, 0.0, G - 1.0)
        i = np.minimum(s.astype(int), G - 2)
        a = (s - i)[:, None, None]
        g = self.grid.transpose(1, 0, 2)                           # (G, B, 3)
        return (1.0 - a) * g[i] + a * g[i + 1]

    @staticmethod
    def from_signal(signal: ForceSignal, duration: float, dt: float) -> GridForce:
        """``signal`` tabulated at ``0, dt, ..., >= duration`` (exact at the grid times)."""
        G = int(np.ceil(duration / dt - 1e-9)) + 2
        return GridForce(signal.sample(np.arange(G) * dt).transpose(1, 0, 2), dt)


class GustForce(GridForce):
    """Broadband gusts: low-pass filtered white noise tabulated per rollout (:meth:`random`)."""

    @staticmethod
    def random(rng: np.random.Generator, batch: int, duration: float, std: float | npt.ArrayLike,
               cutoff: float | npt.ArrayLike,
               dt: float = 0.01) -> GustForce:
        """Second-order low-pass filtered white noise per rollout and axis: two cascaded
        first-order (Ornstein-Uhlenbeck) stages ``g_{n+1} = a g_n + sqrt(1 - a^2) u_n``,
        ``a = exp(-2 pi f_c dt)``, the second driven by the first, scaled to standard
        deviation ``std`` and started stationary. The spectrum is flat below the cutoff f_c
        and falls at 40 dB/decade above it, so the force is continuous with a bounded rate
        (a first-order filter would give a non-differentiable, sample-to-sample rough force).
        std (B,) N and cutoff (B,) Hz (broadcast from scalars)."""
        std = np.broadcast_to(np.asarray(std, dtype=float), (batch,))
        cutoff = np.broadcast_to(np.asarray(cutoff, dtype=float), (batch,))
        if np.any(std < 0) or np.any(cutoff <= 0):
            raise MetacalError("gust std must be >= 0 and cutoff > 0")
        G = int(np.ceil(duration / dt)) + 2
        a = np.exp(-2 * np.pi * cutoff * dt)[:, None]
        b = np.sqrt(1 - a**2)
        w = rng.standard_normal((G, batch, 3))
        # start (near) stationary: a burn-in of 5 time constants of the slowest rollout
        burn = int(np.ceil(5.0 / (2 * np.pi * cutoff.min() * dt)))
        g1 = rng.standard_normal((batch, 3))
        g2 = g1.copy()
        for _ in range(burn):
            g1 = a * g1 + b * rng.standard_normal((batch, 3))
            g2 = a * g2 + b * g1
        grid = np.empty((G, batch, 3))
        for n in range(G):
            g1 = a * g1 + b * w[n]
            g2 = a * g2 + b * g1
            grid[n] = g2
        # stationary variance of stage 2 (stage 1 has unit variance): (1 + a^2) / (1 - a^2)
        scale = np.sqrt((1 + a**2) / (1 - a**2))
        return GustForce((grid / scale * std[:, None]).transpose(1, 0, 2), dt)


def synthetic_push_profile(rng: np.random.Generator, duration: float = 42.0, dt: float = 0.02,
                           n_pushes: int = 7, amplitude: tuple[float, float] = (1.5, 2.8),
                           push_duration: tuple[float, float] = (0.3, 2.8),
                           vertical_offset: tuple[float, float] = (0.8, 1.7),
                           max_rate: float = 14.0) -> np.ndarray:
    """A push-rod-like force profile (T, 3) N, world ENU, one sample per ``dt`` s, in the
    manner of the paper's recording (docs/paper.md section 3; used by ``metacal bench push``).

    - ``n_pushes`` pushes, one at a random time in each of ``n_pushes`` equal slots of
      ``[2 s, duration - 3 s]``; amplitude uniform in ``amplitude`` (N); width at half
      height uniform in ``push_duration`` (s); direction mostly horizontal (azimuth uniform,
      elevation uniform in +-15 deg). Each push is a plateau between raised-cosine ramps
      whose rise time keeps ``|dF/dt| <= max_rate`` (N/s), so the profile is smooth.
    - A slowly drifting vertical offset between ``vertical_offset`` (N, magnitude; sign
      random per profile): ``c + a sin(2 pi f t + phase)`` with ``f`` in [0.01, 0.04] Hz,
      faded in with a raised cosine over the first 2 s.
    """
    T = int(round(duration / dt))
    t = np.arange(T) * dt
    force = np.zeros((T, 3))
    lo, hi = 2.0, max(duration - 3.0, 2.5)
    edges = np.linspace(lo, hi, n_pushes + 1)
    for i in range(n_pushes):
        amp = rng.uniform(*amplitude)
        width = rng.uniform(*push_duration)
        rise = max(np.pi * amp / (2 * max_rate), 0.05)   # raised cosine: peak rate pi A / (2 r)
        plateau = max(width - rise, 0.0)                  # half height at the ramps' middles
        total = plateau + 2 * rise
        start = rng.uniform(edges[i], max(edges[i + 1] - total, edges[i]))
        az, el = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(-15, 15))
        direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        s = t - start
        shape = np.where(s < 0, 0.0, np.where(
            s < rise, 0.5 * (1 - np.cos(np.pi * s / rise)), np.where(
                s < rise + plateau, 1.0, np.where(
                    s < total, 0.5 * (1 + np.cos(np.pi * (s - rise - plateau) / rise)), 0.0))))
        force += amp * shape[:, None] * direction
    v_lo, v_hi = vertical_offset
    centre, swing = 0.5 * (v_lo + v_hi), 0.5 * (v_hi - v_lo)
    freq, phase = rng.uniform(0.01, 0.04), rng.uniform(0, 2 * np.pi)
    sign = rng.choice([-1.0, 1.0])
    fade = np.where(t < 2.0, 0.5 * (1 - np.cos(np.pi * np.minimum(t, 2.0) / 2.0)), 1.0)
    force[:, 2] += sign * fade * (centre + swing * np.sin(2 * np.pi * freq * t + phase))
    return force
