"""The loaded flight log (:class:`FlightLog`): arrays on a uniform grid, validity, in-air mask.

The file format, its reader and writer are :mod:`metacal.formats.flightlog`; the checks and
labels (:mod:`metacal.formats.loglabels`) take a :class:`FlightLog`. This module imports
neither, so the three import one way: ``flightlog -> loglabels -> logdata``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from metacal import MetacalError
from metacal.formats import inair


@dataclass
class FlightLog:
    """A loaded flight log on a uniform grid (module docstring).

    ``arrays`` holds the per-sample arrays under the schema's keys (``t`` included);
    ``valid`` (T,) bool; ``dt`` the sample time (s); ``mass`` (kg); ``vehicle`` the embedded
    vehicle parameters (dict) or None; ``vehicle_file`` a referenced vehicle TOML or None;
    ``events`` [(t s, name)]; ``info`` what the reader did (version, resampling, gaps);
    ``in_air`` the stored in-air mask (T,) bool or None (see :meth:`in_air_mask`);
    ``provenance`` what the importer read (format, file, signals and their native rates).
    """

    arrays: dict
    valid: np.ndarray
    dt: float
    mass: float
    vehicle: dict | None = None
    vehicle_file: str | None = None
    events: list = field(default_factory=list)
    info: dict = field(default_factory=dict)
    path: str = ""
    in_air: np.ndarray | None = None
    provenance: dict = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    def __contains__(self, key: str) -> bool:
        return key in self.arrays

    def get(self, key: str, default: np.ndarray | None = None) -> np.ndarray | None:
        """The array of ``key`` (module docstring), or ``default`` when the log lacks it."""
        return self.arrays.get(key, default)

    @property
    def t(self) -> np.ndarray:
        """(T,) sample times on the uniform grid, s."""
        return self.arrays["t"]

    @property
    def samples(self) -> int:
        """Number of samples T."""
        return int(self.arrays["t"].shape[0])

    @property
    def has_accel(self) -> bool:
        """True when more than half the samples have a finite accelerometer reading."""
        return "accel" in self.arrays and bool(np.isfinite(self.arrays["accel"]).all(1).mean()
                                               > 0.5)

    def collective_thrust(self) -> np.ndarray:
        """(T,) collective thrust applied from each sample on, N (``thrust`` or the sum of
        ``rotor_thrust``); a log with only ``throttle`` needs :func:`apply_thrust_map`."""
        if "thrust" in self.arrays:
            return self.arrays["thrust"]
        if "rotor_thrust" in self.arrays:
            return self.arrays["rotor_thrust"].sum(axis=1)
        raise MetacalError(f"{self.path or 'log'}: has throttle but no thrust in N; run "
                           "`metacal calibrate` and pass the calibrated vehicle")

    def rotor_thrust(self) -> np.ndarray:
        """(T, 4) per-rotor thrust, N (``thrust / 4`` per rotor when only the collective)."""
        if "rotor_thrust" in self.arrays:
            return self.arrays["rotor_thrust"]
        return np.repeat(self.collective_thrust()[:, None] / 4, 4, axis=1)

    def in_air_detected(self) -> tuple[np.ndarray, str]:
        """(T,) bool in-air mask and its source: the stored ``in_air`` (the flight
        controller's land detector, or the importer's test) when the log has one, else the
        thrust test of :mod:`metacal.formats.inair` on this log's thrust or throttle."""
        if self.in_air is not None:
            return self.in_air.copy(), str(self.provenance.get("in_air", {}).get(
                "source", "stored in the log"))
        thrust = None
        if "thrust" in self.arrays or "rotor_thrust" in self.arrays:
            thrust = self.collective_thrust()
        z = self.arrays["p"][:, 2]
        acc_z = self.arrays["accel"][:, 2] if self.has_accel else None
        return inair.detect_in_air(self.t, z, thrust, self.arrays.get("throttle"), self.mass,
                                   acc_z)

    def in_air_mask(self) -> np.ndarray:
        """(T,) bool: the samples to fit and score on, ``valid & in_air``
        (:meth:`in_air_detected`)."""
        return self.valid & self.in_air_detected()[0]

    def to_arrays(self) -> dict:
        """The arrays to write back (:func:`save_flight_log`), valid mask included."""
        out = dict(self.arrays)
        out["valid"] = self.valid
        out["mass"] = np.array(self.mass)
        if self.vehicle is not None:
            out["vehicle"] = self.vehicle
        if self.vehicle_file is not None:
            out["vehicle_file"] = self.vehicle_file
        if self.in_air is not None:
            out["in_air"] = self.in_air
        if self.provenance:
            out["provenance"] = json.dumps(self.provenance)
        if self.events:
            out["event_t"] = np.array([e[0] for e in self.events], dtype=float)
            out["event_name"] = np.array([e[1] for e in self.events], dtype=str)
        return out


