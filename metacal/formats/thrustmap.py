"""The thrust calibration file (``metacal calibrate``): normalized command -> collective thrust.

Real logs carry a normalized throttle ``u`` in [0, 1], not newtons. The map is

- ``model = "hover"``: ``T = m g u_eff / u_hover`` (linear through zero, one parameter: the
  hover throttle ``u_hover``);
- ``model = "quadratic"``: ``T = c1 u_eff + c2 u_eff^2`` (N);

with ``u_eff = u V / V_ref`` when ``voltage_ref > 0`` and the log has ``voltage`` (battery
compensation: the motor speed scales with the applied voltage ``u V``; without voltage
``u_eff = u``), and the command acting ``delay`` s later (the thrust at ``t`` is the map of
the command at ``t - delay``: motor and ESC lag plus any time-stamp offset between command
and measured motion).

File (TOML, beside the vehicle file; ``docs/formats.md``)::

    [thrust_map]
    model = "quadratic"          # or "hover"
    coefficients = [c1, c2]      # N ("quadratic"); [] for "hover"
    hover_throttle = 0.42        # u_hover (always written: the hover point of the map)
    mass = 0.83                  # kg, the mass the map was fitted with
    voltage_ref = 0.0            # V; 0: no voltage compensation
    delay = 0.03                 # s
    [fit]                        # written by calibrate, informational
    residual_rms = 0.12          # N, collective thrust residual of the fit
    forced = ["..."]             # the failed quality gates, when kept with --force
    ...

The fit and its quality gates are :mod:`metacal.formats.thrustfit`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.config import from_mapping, to_mapping
from metacal.io import read_toml, save_toml
from metacal.symbolic.params import GRAVITY

if TYPE_CHECKING:
    from metacal.formats.logdata import FlightLog

MODELS = ("hover", "quadratic")


@dataclass(frozen=True)
class ThrustMap:
    """Normalized command -> collective thrust (module docstring). Units: N, V, s, kg."""

    model: str = "hover"
    hover_throttle: float = 0.5
    mass: float = 1.0
    coefficients: tuple = ()
    voltage_ref: float = 0.0
    delay: float = 0.0

    def __post_init__(self):
        if self.model not in MODELS:
            raise MetacalError(f"thrust_map.model must be one of {MODELS}, got {self.model!r}")
        for key in ("hover_throttle", "mass", "voltage_ref", "delay"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int | float) or not np.isfinite(val):
                raise MetacalError(f"thrust_map.{key} must be a finite number, got {val!r}")
        if not 0 < self.hover_throttle <= 1:
            raise MetacalError(f"thrust_map.hover_throttle must be in (0, 1], "
                               f"got {self.hover_throttle}")
        if self.mass <= 0 or self.voltage_ref < 0 or not 0 <= self.delay < 1:
            raise MetacalError("thrust_map: need mass > 0, voltage_ref >= 0, 0 <= delay < 1 s")
        c = tuple(float(x) for x in self.coefficients)
        if self.model == "quadratic" and len(c) != 2:
            raise MetacalError("thrust_map.coefficients must be [c1, c2] for 'quadratic'")
        if not all(np.isfinite(c)):
            raise MetacalError("thrust_map.coefficients must be finite")
        object.__setattr__(self, "coefficients", c)

    def effective(self, throttle: np.ndarray, voltage: np.ndarray | None = None) -> np.ndarray:
        """``u_eff`` (T,): the throttle, voltage-compensated when the map and log allow."""
        u = np.asarray(throttle, dtype=float)
        if self.voltage_ref > 0 and voltage is not None:
            volt = np.asarray(voltage, dtype=float)
            u = u * np.where(np.isfinite(volt), volt / self.voltage_ref, 1.0)
        return u

    def thrust(self, throttle: np.ndarray, voltage: np.ndarray | None = None) -> np.ndarray:
        """(T,) collective thrust, N, of the command (no delay applied)."""
        u = self.effective(throttle, voltage)
        if self.model == "hover":
            return self.mass * GRAVITY * u / self.hover_throttle
        c1, c2 = self.coefficients
        return c1 * u + c2 * u * u

    def thrust_on_grid(self, t: np.ndarray, throttle: np.ndarray,
                       voltage: np.ndarray | None = None) -> np.ndarray:
        """(T,) thrust at the sample times ``t`` (uniform, s) with the delay applied: the
        command at ``t - delay`` by linear interpolation (the first command before it). A
        missing command (NaN throttle: a gap in the log) gives NaN thrust, also where the
        delayed time falls next to it: no command is invented for a gap."""
        T = self.thrust(throttle, voltage)
        if self.delay == 0:
            return T
        t = np.asarray(t, dtype=float)
        ok = np.isfinite(T)
        if not ok.any():
            return np.full_like(T, np.nan)
        tq = t - self.delay
        out = np.interp(tq, t[ok], T[ok])
        right = np.clip(np.searchsorted(t, tq), 0, len(t) - 1)
        left = np.clip(right - 1, 0, len(t) - 1)
        out[~ok[left] | ~ok[right]] = np.nan      # an end of the interpolation is missing
        return out


@dataclass(frozen=True)
class Calibration:
    """A calibration file: the map and its fit report (free-form numbers)."""

    thrust_map: ThrustMap
    fit: dict = field(default_factory=dict)

    def save(self, path: str | Path) -> None:
        """Write the calibration file (TOML tables ``[thrust_map]`` and ``[fit]``)
        atomically."""
        data = {"thrust_map": to_mapping(self.thrust_map), "fit": to_mapping(self.fit)}
        save_toml(path, data)

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a calibration file written by :meth:`save`; unknown keys and a missing
        ``[thrust_map]`` are one-line :class:`~metacal.MetacalError` s."""
        data = read_toml(path, "calibration file")
        if "thrust_map" not in data or set(data) - {"thrust_map", "fit"}:
            raise MetacalError(f"{path}: expected tables [thrust_map] and optionally [fit]")
        tm = dict(data["thrust_map"])
        if "coefficients" in tm:
            tm["coefficients"] = tuple(tm["coefficients"])
        try:
            return cls(from_mapping(ThrustMap, tm, f"{path} [thrust_map]"),
                       dict(data.get("fit", {})))
        except MetacalError as exc:
            msg = str(exc)
            raise MetacalError(msg if str(path) in msg else f"{path}: {msg}") from None


def apply_calibration(log: FlightLog, calibration: Calibration | None) -> FlightLog:
    """Give a throttle-only :class:`~metacal.formats.flightlog.FlightLog` its ``thrust``
    (N, delay applied) from ``calibration``; a log with thrust is returned as it is. A
    throttle-only log without a calibration is a one-line error."""
    if "thrust" in log or "rotor_thrust" in log:
        return log
    if calibration is None:
        raise MetacalError(f"{log.path}: has throttle but no thrust in N; pass --calibration "
                           "(written by `metacal calibrate`)")
    log.arrays["thrust"] = calibration.thrust_map.thrust_on_grid(
        log.t, np.asarray(log["throttle"], dtype=float), log.get("voltage"))
    return log


def load_calibration(path: str | Path | None) -> Calibration | None:
    """:meth:`Calibration.load`, or None for ``path`` None."""
    return None if path is None else Calibration.load(path)
