"""Configuration of a MuJoCo scene (:class:`SceneConfig`: payload, aerodynamics, wind,
mass change, push-rod), validated on construction; the physics each field drives is described
in :mod:`metacal.sim.mujoco_scene`. SI units; vectors in the world frame (ENU). Building a
config does not import mujoco.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from metacal import MetacalError
from metacal.sim import wind as wind_mod


@dataclass(frozen=True)
class PayloadConfig:
    """Suspended payload (see module docstring): kg, m, N/(m/s)^2, N m s/rad."""

    mass: float = 0.1
    length: float = 0.5
    n_links: int = 1
    cable_mass: float = 0.0
    drag: float = 0.005
    damping: float = 0.0
    attach: float = 0.03

    def __post_init__(self):
        if not (self.mass > 0 and self.length > 0 and self.attach >= 0 and self.drag >= 0
                and self.damping >= 0 and self.cable_mass >= 0):
            raise MetacalError("payload needs mass, length > 0 and attach, drag, damping, "
                               "cable_mass >= 0")
        if int(self.n_links) != self.n_links or self.n_links < 1:
            raise MetacalError("payload n_links must be a positive integer")
        if self.n_links > 1 and self.cable_mass <= 0:
            raise MetacalError("a cable of several links needs cable_mass > 0")


@dataclass(frozen=True)
class AeroConfig:
    """Drag shell ``shell`` (3,) N/(m/s)^2 (body axes) and rotor H-force ``rotor_drag`` N s/m."""

    shell: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotor_drag: float = 0.0

    def __post_init__(self):
        if len(self.shell) != 3 or min(self.shell) < 0 or self.rotor_drag < 0:
            raise MetacalError("aero: shell (3 entries) and rotor_drag must be >= 0")


@dataclass(frozen=True)
class PushConfig:
    """Push-rod: ``profile(t) -> (B,)`` commanded push N (>= 0) along the horizontal unit
    ``direction`` (world); rod of ``rod_mass`` kg, ``rod_length`` m, slide damping N s/m."""

    profile: Callable[[float], np.ndarray]
    direction: tuple[float, float, float] = (-1.0, 0.0, 0.0)
    rod_mass: float = 0.05
    rod_length: float = 0.4
    damping: float = 4.0

    def __post_init__(self):
        d = np.asarray(self.direction, dtype=float)
        if d.shape != (3,) or abs(np.linalg.norm(d) - 1) > 1e-9 or abs(d[2]) > 1e-9:
            raise MetacalError("push direction must be a horizontal unit vector")
        if not (self.rod_mass > 0 and self.rod_length > 0 and self.damping >= 0):
            raise MetacalError("push rod needs rod_mass, rod_length > 0 and damping >= 0")


@dataclass(frozen=True)
class SceneConfig:
    """What the scene adds to the vehicle (all off by default: the plain vehicle)."""

    payload: PayloadConfig | None = None
    aero: AeroConfig = field(default_factory=AeroConfig)
    wind: wind_mod.WindField | None = None
    mass_change: float = 0.0
    mass_change_time: float = 0.0
    push: PushConfig | None = None
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)   # vehicle position for the rod, m
    payload_swing: float = 0.0   # max initial cable angle from the vertical, rad (per seed)
