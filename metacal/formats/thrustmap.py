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
    ...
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
        command at ``t - delay`` by linear interpolation (the first command before it)."""
        T = self.thrust(throttle, voltage)
        if self.delay == 0:
            return T
        return np.interp(t - self.delay, t, T)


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


def fit_thrust_map(logs: list[FlightLog], mass: float, model: str = "quadratic",
                   use_voltage: bool = True,
                   max_delay: float = 0.2, cutoff: float = 3.0) -> Calibration:
    """Fit a :class:`ThrustMap` and the command delay to flight logs with ``throttle``.

    Target: the collective thrust the motion implies, ``T_meas = m (R^T (a - g))_z`` from
    the accelerometer (body-z specific force) when the log has one, otherwise
    ``m ((a + g e3) . R e3)`` with ``a`` the central difference of the velocity. Target and
    command are both zero-phase low-passed at ``cutoff`` Hz (the ``d_ref`` filter) so noise
    does not bias the delay. For every delay on the grid ``0 .. max_delay`` (one sample
    steps), the map is fitted by least squares over the valid samples of all logs; the
    delay with the smallest residual wins. Returns the map with ``fit`` = {residual_rms (N),
    residual_rel (of m g), samples, throttle_span (5-95 % range of the command: below about
    0.15 a quadratic is poorly determined), delay_residual_rms, voltage_compensated}.
    """
    from metacal.formats.loglabels import reference_disturbance
    from metacal.symbolic import rotations as rot

    if model not in MODELS:
        raise MetacalError(f"model must be one of {MODELS}")
    rows = []
    for log in logs:
        if "throttle" not in log:
            raise MetacalError(f"{log.path}: no 'throttle' to calibrate")
        R = rot.rotation_matrix_from_quaternion_wxyz(np.where(log.valid[:, None], log["q"],
                                                              [1.0, 0, 0, 0]))
        if log.has_accel:
            target = mass * log["accel"][:, 2]
        else:
            a = np.full((log.samples, 3), np.nan)
            a[1:-1] = (log["v"][2:] - log["v"][:-2]) / (2 * log.dt)
            target = mass * np.einsum("ti,ti->t", a + np.array([0, 0, GRAVITY]), R[:, :, 2])
        target = reference_disturbance(target[:, None], log.dt, cutoff)[:, 0]
        volt = log.get("voltage") if use_voltage else None
        rows.append((log, target, volt))
    vref = 0.0
    if use_voltage and all(v is not None for _, _, v in rows):
        allv = np.concatenate([v[np.isfinite(v)] for _, _, v in rows])
        vref = float(np.median(allv)) if allv.size else 0.0
    dt = logs[0].dt
    delays = np.arange(0.0, max_delay + 1e-9, dt)
    results = []
    for delay in delays:
        X, y = [], []
        for log, target, volt in rows:
            u = ThrustMap(voltage_ref=vref).effective(log["throttle"], volt)
            u = np.interp(log.t - delay, log.t, u)
            u = reference_disturbance(u[:, None], log.dt, cutoff)[:, 0]
            ok = np.isfinite(target) & np.isfinite(u) & (log.t - delay >= log.t[0])
            X.append(np.stack([u[ok], u[ok] ** 2], 1) if model == "quadratic" else u[ok, None])
            y.append(target[ok])
        X, y = np.concatenate(X), np.concatenate(y)
        if y.size < 10:
            raise MetacalError("too few valid samples to calibrate the thrust map")
        coef, *_ = np.linalg.lstsq(X, y, rcond=None)
        res = y - X @ coef
        results.append((float(np.sqrt(np.mean(res ** 2))), coef, int(y.size)))
    best = int(np.argmin([r[0] for r in results]))
    rms, coef, n = results[best]
    mg = mass * GRAVITY
    if model == "hover":
        if not coef[0] > 0:
            raise MetacalError("thrust map fit failed: thrust does not grow with throttle")
        u_hover = mg / coef[0]
        tm = ThrustMap("hover", float(min(u_hover, 1.0)), mass, (), vref, float(delays[best]))
    else:
        c1, c2 = (float(c) for c in coef)
        # hover throttle: the positive root of c2 u^2 + c1 u = m g
        disc = c1 * c1 + 4 * c2 * mg
        if abs(c2) < 1e-12:
            u_hover = mg / c1 if c1 > 0 else np.nan
        else:
            u_hover = (-c1 + np.sqrt(max(disc, 0.0))) / (2 * c2)
        if not (np.isfinite(u_hover) and 0 < u_hover <= 1):
            raise MetacalError(f"thrust map fit failed: no hover throttle in (0, 1] "
                               f"(c1 = {c1:.3g}, c2 = {c2:.3g})")
        tm = ThrustMap("quadratic", float(u_hover), mass, (c1, c2), vref, float(delays[best]))
    u_all = np.concatenate([log["throttle"][log.valid] for log in logs])
    span = float(np.nanpercentile(u_all, 95) - np.nanpercentile(u_all, 5))
    fit = {"residual_rms": rms, "residual_rel": rms / mg, "samples": n, "throttle_span": span,
           "logs": [str(log.path) for log in logs], "voltage_compensated": vref > 0,
           "delay_grid_s": [float(d) for d in delays],
           "delay_residual_rms": [r[0] for r in results],
           "target": "accelerometer" if all(log.has_accel for log in logs) else "velocity",
           "cutoff_hz": cutoff}
    return Calibration(tm, fit)


def apply_calibration(log: FlightLog, calibration: Calibration | None) -> FlightLog:
    """Give a throttle-only :class:`~metacal.formats.flightlog.FlightLog` its ``thrust``
    (N, delay applied) from ``calibration``; a log with thrust is returned as it is. A
    throttle-only log without a calibration is a one-line error."""
    if "thrust" in log or "rotor_thrust" in log:
        return log
    if calibration is None:
        raise MetacalError(f"{log.path}: has throttle but no thrust in N; pass --calibration "
                           "(written by `metacal calibrate`)")
    thr = np.where(np.isfinite(log["throttle"]), log["throttle"], 0.0)
    log.arrays["thrust"] = calibration.thrust_map.thrust_on_grid(log.t, thr, log.get("voltage"))
    return log


def load_calibration(path: str | Path | None) -> Calibration | None:
    """:meth:`Calibration.load`, or None for ``path`` None."""
    return None if path is None else Calibration.load(path)
