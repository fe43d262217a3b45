"""Disturbances as input signals to the true plant, batched over rollouts.

The true plant (:func:`metacal.symbolic.quadrotor.build_plant_step`) differs from the nominal
model by a named :class:`PlantMismatch` (true mass, inertia, drag coefficients per rollout)
and an external force signal ``f_ext(t) -> (B, 3)`` in N, world frame, held over each
integration step. The resulting true disturbance in the nominal model's terms,
``d = v_dot_true - g - (T/m_nominal) R e3`` (m/s^2), is reported by the plant and logged.

Force signals: :class:`ConstantForce`, :class:`FourierForce` (random Fourier series, constant
plus sines), :class:`RecordedForce` (a sampled profile, linearly interpolated, from ``.npz`` with
an array ``force`` or ``.csv``; 3xT or Tx3, N, world ENU), and :class:`SumForce`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.symbolic.params import QuadParams


@dataclass(frozen=True)
class PlantMismatch:
    """True plant parameters per rollout: mass (B,) kg, inertia (B,3) kg m^2, drag (B,3) 1/s."""

    mass: np.ndarray
    inertia: np.ndarray
    drag: np.ndarray

    @property
    def batch(self) -> int:
        return self.mass.shape[0]

    @staticmethod
    def nominal(params: QuadParams, batch: int = 1) -> PlantMismatch:
        return PlantMismatch(np.full(batch, params.mass), np.tile(params.inertia, (batch, 1)),
                             np.tile(params.drag, (batch, 1)))

    @staticmethod
    def paper(params: QuadParams, batch: int = 1) -> PlantMismatch:
        """REFERENCE.md section 3: true mass 1.13 kg for the 0.83 kg paper vehicle (scaled by
        the same ratio for other vehicles), drag D = diag(0.6, 0.6, 0.1) 1/s."""
        return PlantMismatch(np.full(batch, params.mass * 1.13 / 0.83),
                             np.tile(params.inertia, (batch, 1)),
                             np.tile((0.6, 0.6, 0.1), (batch, 1)))


class ForceSignal:
    batch: int = 1

    def __call__(self, t: float) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


class ConstantForce(ForceSignal):
    def __init__(self, force, batch: int = 1):
        self.force = np.broadcast_to(np.asarray(force, dtype=float), (batch, 3)).copy()
        self.batch = batch

    def __call__(self, t):
        return self.force


class FourierForce(ForceSignal):
    """``F_i(t) = c_i + sum_j A_ij sin(2 pi f_j t + phi_ij)`` (N).

    const (B,3) N; amps (B,3,J) N; freqs (J,) Hz or (B,3,J); phases (B,3,J) rad.
    """

    def __init__(self, const, amps, freqs, phases):
        self.const = np.asarray(const, dtype=float)
        self.amps = np.asarray(amps, dtype=float)
        self.freqs = np.broadcast_to(np.asarray(freqs, dtype=float), self.amps.shape)
        self.phases = np.asarray(phases, dtype=float)
        self.batch = self.const.shape[0]

    def __call__(self, t):
        return self.const + np.sum(
            self.amps * np.sin(2 * np.pi * self.freqs * t + self.phases), axis=-1)

    @staticmethod
    def random(rng: np.random.Generator, batch: int, bounds, freqs) -> FourierForce:
        """Amplitudes uniform in +-bounds; bounds = [B_const, B_1, ..., B_J] (N) for
        frequencies ``freqs`` (Hz) (REFERENCE.md section 5)."""
        bounds = np.asarray(bounds, dtype=float)
        J = len(freqs)
        const = rng.uniform(-bounds[0], bounds[0], size=(batch, 3))
        amps = rng.uniform(-1, 1, size=(batch, 3, J)) * bounds[1:]
        phases = rng.uniform(0, 2 * np.pi, size=(batch, 3, J))
        return FourierForce(const, amps, np.asarray(freqs, dtype=float), phases)


class RecordedForce(ForceSignal):
    """A force profile sampled every ``dt`` s, (T, 3) N world; linear interpolation, held
    after its end. The same profile for every rollout of the batch."""

    def __init__(self, force, dt: float, batch: int = 1):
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
        return float(self.times[-1])

    def __call__(self, t):
        f = np.array([np.interp(t, self.times, self.force[:, i]) for i in range(3)])
        return np.broadcast_to(f, (self.batch, 3))

    @staticmethod
    def load(path: str | Path, dt: float, batch: int = 1) -> RecordedForce:
        path = Path(path)
        if not path.is_file():
            raise MetacalError(f"force file not found: {path}")
        try:
            if path.suffix == ".npz":
                with np.load(path) as data:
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
    def __init__(self, *signals: ForceSignal):
        self.signals = signals
        self.batch = max(s.batch for s in signals)

    def __call__(self, t):
        return sum(np.broadcast_to(s(t), (self.batch, 3)) for s in self.signals)


class ZeroForce(ConstantForce):
    def __init__(self, batch: int = 1):
        super().__init__(0.0, batch)
