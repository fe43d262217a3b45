"""Wind fields and relative-airspeed aerodynamics (numpy; used by the MuJoCo scenes).

Wind field (:class:`WindField`, world ENU, m/s): a steady ``mean`` wind, plus steady round
fan jets (:class:`Fan`), plus Dryden turbulence (:class:`DrydenTurbulence`) whose intensity
scales with the local mean speed, so the field varies in space (the jets) and in time (the
turbulence)::

    w(t, p) = mean + sum_f jet_f(p) + (sigma_0 + I |mean + sum_f jet_f(p)|) n(t) / sigma_n

Fan jet (a free round jet): at axial distance ``s`` from the nozzle along ``direction`` and
radial distance ``r``, speed ``U(s) exp(-(r / b(s))^2)`` along ``direction``, with half-width
``b(s) = radius + spread s`` and centreline speed ``U(s) = speed * min(1, core / s)``
(potential core of length ``core``, then the 1/s decay of a round jet); zero behind the fan.

Turbulence: each axis is a Dryden longitudinal-form process (first-order shaping filter of
white noise, length scale ``length`` m, mean airspeed ``airspeed`` m/s), discretized
exactly on the sample grid: ``n_{k+1} = a n_k + sqrt(1 - a^2) e_k`` with
``a = exp(-airspeed dt / length)``, so ``n`` is stationary with unit variance and
autocorrelation ``exp(-airspeed tau / length)``. One generator per rollout seed.

Aerodynamics (:func:`body_aero_force`), relative airspeed ``v_rel = v - w`` (m/s, world):

- quadratic body drag in the body frame: ``F_b,i = -c_i |v_rel| (R^T v_rel)_i`` with
  ``c`` (3,) N/(m/s)^2 (the drag shell);
- rotor H-force: each rotor's in-plane drag proportional to its speed times the in-plane
  airspeed; with rotor speed ``Omega_i ∝ sqrt(T_i)``,
  ``F_H = -c_h mean_i(sqrt(T_i / T_hover)) P v_rel``, ``P = R (I - e3 e3^T) R^T``, ``c_h``
  N s/m the H-force coefficient of the four rotors together at hover;
- point-mass drag (the payload): ``F = -c |v_rel| v_rel``, c N/(m/s)^2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from metacal import MetacalError
from metacal.symbolic import rotations as rot
from metacal.symbolic.types import Seeds


@dataclass(frozen=True)
class Fan:
    """A steady round jet: nozzle ``position`` m (world), unit ``direction``, nozzle
    ``speed`` m/s, ``radius`` m, potential-core length ``core`` m, ``spread`` (dimensionless
    growth of the half-width per metre)."""

    position: tuple[float, float, float]
    direction: tuple[float, float, float]
    speed: float
    radius: float = 0.3
    core: float = 1.0
    spread: float = 0.1

    def __post_init__(self):
        d = np.asarray(self.direction, dtype=float)
        if d.shape != (3,) or np.linalg.norm(d) == 0 or np.shape(self.position) != (3,):
            raise MetacalError("fan position and direction need 3 entries (direction nonzero)")
        if not (self.speed >= 0 and self.radius > 0 and self.core > 0 and self.spread >= 0):
            raise MetacalError("fan needs speed >= 0, radius > 0, core > 0, spread >= 0")

    def velocity(self, p: np.ndarray) -> np.ndarray:
        """Jet velocity at points p (..., 3) m world -> (..., 3) m/s."""
        d = np.asarray(self.direction, dtype=float)
        d = d / np.linalg.norm(d)
        rel = p - np.asarray(self.position, dtype=float)
        s = np.sum(rel * d, axis=-1)   # row-wise: the same for any batch size
        r2 = np.sum(rel**2, axis=-1) - s**2
        ahead = s > 0
        s_pos = np.where(ahead, s, 1.0)
        b = self.radius + self.spread * s_pos
        u = self.speed * np.minimum(1.0, self.core / s_pos) * np.exp(-np.maximum(r2, 0.0) / b**2)
        return np.where(ahead, u, 0.0)[..., None] * d


@dataclass(frozen=True)
class DrydenTurbulence:
    """Turbulence intensity ``sigma0`` m/s plus ``intensity`` times the local mean speed;
    Dryden length scale ``length`` m at mean airspeed ``airspeed`` m/s (see module doc)."""

    sigma0: float = 0.0
    intensity: float = 0.0
    length: float = 2.0
    airspeed: float = 2.0

    def __post_init__(self):
        if not (self.sigma0 >= 0 and self.intensity >= 0 and self.length > 0
                and self.airspeed > 0):
            raise MetacalError("turbulence needs sigma0, intensity >= 0, length, airspeed > 0")

    def unit_noise(self, seeds: Seeds, n_steps: int, dt: float) -> np.ndarray:
        """(T, B, 3) unit-variance Dryden noise, one generator per rollout seed."""
        a = np.exp(-self.airspeed * dt / self.length)
        e = np.stack([np.random.default_rng([int(seed), 0x77696E64]).normal(size=(n_steps, 3))
                      for seed in np.atleast_1d(seeds)], axis=1)
        out, c = e.copy(), np.sqrt(1.0 - a * a)
        for k in range(1, n_steps):
            out[k] = a * out[k - 1] + c * e[k]
        return out


@dataclass(frozen=True)
class WindField:
    """Mean wind (3,) m/s world + fan jets + turbulence (see module docstring)."""

    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fans: tuple[Fan, ...] = ()
    turbulence: DrydenTurbulence = field(default_factory=DrydenTurbulence)

    def steady(self, p: np.ndarray) -> np.ndarray:
        """Steady part (mean + jets) at points p (..., 3) m -> (..., 3) m/s."""
        w = np.broadcast_to(np.asarray(self.mean, dtype=float), np.shape(p)).copy()
        for fan in self.fans:
            w += fan.velocity(p)
        return w

    def velocity(self, p: np.ndarray, unit_noise: np.ndarray | None = None) -> np.ndarray:
        """Wind at points p (B, 3) or (B, n, 3) m with the unit turbulence sample
        unit_noise (B, 3) of the current step (None: steady only) -> same shape, m/s."""
        w = self.steady(p)
        tb = self.turbulence
        if unit_noise is None or (tb.sigma0 == 0 and tb.intensity == 0):
            return w
        sigma = tb.sigma0 + tb.intensity * np.linalg.norm(w, axis=-1, keepdims=True)
        n = unit_noise if w.ndim == 2 else unit_noise[:, None, :]
        return w + sigma * n


def body_aero_force(q: np.ndarray, v_rel: np.ndarray, rotor_thrust: np.ndarray,
                    hover_thrust: float, shell: np.ndarray, rotor_drag: float, *,
                    R: np.ndarray | None = None) -> np.ndarray:
    """Quadratic body drag plus rotor H-force on the vehicle (see module docstring).

    q (B,4) wxyz body->world; v_rel (B,3) m/s world airspeed of the body; rotor_thrust
    (B,4) N; hover_thrust N per rotor; shell (3,) N/(m/s)^2 body axes; rotor_drag N s/m;
    R (B,3,3) ``R_wb(q)`` when the caller has it (else computed from q).
    Returns (B,3) N world.
    """
    if R is None:
        R = rot.rotation_matrix_from_quaternion_wxyz(q)
    v_b = np.einsum("bji,bj->bi", R, v_rel)                 # R^T v_rel
    speed = np.linalg.norm(v_rel, axis=-1, keepdims=True)
    f_b = -np.asarray(shell, dtype=float) * speed * v_b
    if rotor_drag:
        omega = np.mean(np.sqrt(np.clip(rotor_thrust, 0.0, None) / hover_thrust), axis=-1)
        f_b[:, 0:2] -= rotor_drag * omega[:, None] * v_b[:, 0:2]
    return np.einsum("bij,bj->bi", R, f_b)


def point_drag_force(v_rel: np.ndarray, coeff: float) -> np.ndarray:
    """``-c |v_rel| v_rel`` (..., 3) N for airspeed v_rel (..., 3) m/s, c N/(m/s)^2."""
    return -coeff * np.linalg.norm(v_rel, axis=-1, keepdims=True) * v_rel
