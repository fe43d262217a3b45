"""Vehicle parameters (:class:`QuadParams`), presets and TOML load/save.

All quantities are SI: mass in kg, inertia in kg m^2 (body frame FLU), arm length in m,
``yaw_coeff`` in m (rotor yaw torque = yaw_coeff * rotor thrust), rotor thrust limits in N,
``motor_tau`` in s, ``drag`` as the diagonal of ``D`` in 1/s for the drag acceleration
``a_drag = -R D R^T v`` (zero by default: the nominal model has no drag).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.io import read_toml, save_toml

GRAVITY = 9.81
"""Magnitude of gravity, m/s^2. World frame ENU: gravity vector is [0, 0, -GRAVITY]."""


def vec3(name: str, value: object, *, nonnegative: bool = False, scalar: bool = False
         ) -> tuple[float, float, float]:
    """``value`` as a 3-tuple of finite floats, or a one-line :class:`MetacalError` naming
    ``name``. ``nonnegative``: entries must be >= 0; ``scalar``: one number means three equal
    entries (e.g. a diagonal gain)."""
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise MetacalError(f"{name} must be 3 numbers, got {value!r}") from None
    if scalar and arr.size == 1:
        arr = np.repeat(arr, 3)
    if arr.shape != (3,):
        raise MetacalError(f"{name} must have 3 entries, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise MetacalError(f"{name} must be finite, got {value!r}")
    if nonnegative and np.any(arr < 0):
        raise MetacalError(f"{name} must be 3 non-negative numbers, got {value!r}")
    return tuple(float(a) for a in arr)


@dataclass(frozen=True)
class QuadParams:
    """Quadrotor parameters. Frozen; construct with keywords; validated on creation."""

    mass: float = 0.83
    inertia: tuple[float, float, float] = (3e-3, 3e-3, 4e-3)
    arm_length: float = 0.15
    yaw_coeff: float = 0.01
    thrust_min: float = 0.0
    thrust_max: float = 6.0
    motor_tau: float = 0.0
    drag: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: str = field(default="custom", compare=False)

    def __post_init__(self):
        object.__setattr__(self, "inertia", vec3("inertia", self.inertia))
        object.__setattr__(self, "drag", vec3("drag", self.drag))
        for key in ("mass", "arm_length", "yaw_coeff", "thrust_min", "thrust_max", "motor_tau"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val):
                raise MetacalError(f"{key} must be a finite number, got {val!r}")
            object.__setattr__(self, key, float(val))
        if self.mass <= 0:
            raise MetacalError(f"mass must be positive, got {self.mass}")
        if min(self.inertia) <= 0 or not all(math.isfinite(j) for j in self.inertia):
            raise MetacalError(f"inertia must be positive definite, got {self.inertia}")
        if self.arm_length <= 0:
            raise MetacalError(f"arm_length must be positive, got {self.arm_length}")
        if self.yaw_coeff <= 0:
            raise MetacalError(f"yaw_coeff must be positive, got {self.yaw_coeff}")
        if self.thrust_min < 0 or self.thrust_max <= self.thrust_min:
            raise MetacalError(
                f"need 0 <= thrust_min < thrust_max, got {self.thrust_min}, {self.thrust_max}")
        if 4 * self.thrust_max <= self.mass * GRAVITY:
            raise MetacalError("thrust_max too small to hover: 4*thrust_max <= mass*g")
        if self.motor_tau < 0:
            raise MetacalError(f"motor_tau must be >= 0, got {self.motor_tau}")
        if min(self.drag) < 0:
            raise MetacalError(f"drag coefficients must be >= 0, got {self.drag}")

    @property
    def J(self) -> np.ndarray:
        """Inertia matrix, (3, 3), kg m^2, body frame."""
        return np.diag(self.inertia)

    @property
    def hover_thrust(self) -> float:
        """Per-rotor thrust that balances gravity, N."""
        return self.mass * GRAVITY / 4.0

    def replace(self, **changes: object) -> QuadParams:
        """A copy with fields replaced (:func:`dataclasses.replace`)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """The parameters as a plain mapping (the keys of a ``[vehicle]`` table)."""
        d = dataclasses.asdict(self)
        d["inertia"] = list(self.inertia)
        d["drag"] = list(self.drag)
        return d

    @classmethod
    def from_dict(cls, data: dict) -> QuadParams:
        """Build from a plain mapping (a ``[vehicle]`` table); unknown keys are rejected
        (:func:`metacal.config.from_mapping`)."""
        from metacal.config import from_mapping

        return from_mapping(cls, data, "vehicle")

    def save_toml(self, path: str | Path) -> None:
        """Write a vehicle file (one ``[vehicle]`` table) atomically."""
        save_toml(path, {"vehicle": self.to_dict()})

    @classmethod
    def load_toml(cls, path: str | Path) -> QuadParams:
        """Read a vehicle file written by :meth:`save_toml`; errors are one line naming the file."""
        path = Path(path)
        data = read_toml(path, "parameter file")
        if set(data) != {"vehicle"}:
            raise MetacalError(f"{path}: expected exactly one table [vehicle]")
        try:
            return cls.from_dict(data["vehicle"])
        except MetacalError as exc:
            raise MetacalError(f"{path}: {exc}") from None


PRESETS: dict[str, QuadParams] = {
    # docs/paper.md section 1
    "paper": QuadParams(name="paper", mass=0.83, inertia=(3e-3, 3e-3, 4e-3), arm_length=0.15,
                        yaw_coeff=0.01, thrust_min=0.0, thrust_max=6.0, motor_tau=0.04),
    # Crazyflie 2.x sized (public datasheet-order values)
    "crazyflie": QuadParams(name="crazyflie", mass=0.032, inertia=(1.66e-5, 1.66e-5, 2.93e-5),
                            arm_length=0.046, yaw_coeff=0.006, thrust_min=0.0,
                            thrust_max=0.15, motor_tau=0.03),
    # a few-kg multirotor (thrust-to-weight about 2.9, slower motors)
    "large": QuadParams(name="large", mass=2.5, inertia=(0.02, 0.02, 0.035), arm_length=0.25,
                        yaw_coeff=0.016, thrust_min=0.0, thrust_max=18.0, motor_tau=0.05),
}


def preset(name: str) -> QuadParams:
    """The vehicle preset ``name`` of :data:`PRESETS`; an unknown name is a one-line
    :class:`~metacal.MetacalError` listing the presets."""
    try:
        return PRESETS[name]
    except KeyError:
        raise MetacalError(f"unknown vehicle preset {name!r}; "
                           f"choose from {sorted(PRESETS)}") from None
