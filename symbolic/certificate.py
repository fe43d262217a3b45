"""Result types of the gain certificates (:mod:`metacal.symbolic.stability`).

A :class:`Certificate` is the outcome of one check (pass/fail, decay rate in 1/s, per-step
contraction, ultimate bounds whose units are in their names, the limiting condition); a
:class:`Report` gathers the certificates of one gain set. Both serialize to plain JSON-ready
mappings (non-finite numbers as strings or ``None``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Certificate:
    """Outcome of one check.

    ``decay_rate``: 1/s (``-ln(contraction)/h`` in discrete time); ``contraction``: per step
    (``None`` in continuous time); ``bounds``: name -> value, units in the name;
    ``lyapunov``: the Lyapunov matrix (normalised ``>= I``) or ``None``.
    """

    name: str
    certified: bool
    decay_rate: float
    contraction: float | None
    bounds: dict = field(default_factory=dict)
    limiting: str = ""
    details: dict = field(default_factory=dict)
    lyapunov: np.ndarray | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        """JSON-ready mapping (arrays as lists, infinities as strings, NaN as ``None``)."""

        def clean(v: object) -> object:
            if isinstance(v, float | np.floating):
                v = float(v)
                return v if math.isfinite(v) else (None if math.isnan(v) else str(v))
            if isinstance(v, np.ndarray):
                return clean(v.tolist())
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, list | tuple):
                return [clean(x) for x in v]
            if isinstance(v, np.bool_):
                return bool(v)
            if isinstance(v, np.integer):
                return int(v)
            return v

        return clean({"name": self.name, "certified": bool(self.certified),
                      "decay_rate_1_s": self.decay_rate, "contraction_per_step": self.contraction,
                      "bounds": self.bounds, "limiting": self.limiting, "details": self.details})


@dataclass(frozen=True)
class Report:
    """All certificates of one gain set. ``certified`` iff every part is."""

    dt: float
    parts: tuple[Certificate, ...]
    assumptions: dict

    @property
    def certified(self) -> bool:
        """True iff every part is certified."""
        return all(p.certified for p in self.parts)

    @property
    def limiting(self) -> str:
        """The failed parts' limiting conditions, else the slowest part's."""
        failed = [p for p in self.parts if not p.certified]
        if failed:
            return "; ".join(f"{p.name}: {p.limiting}" for p in failed)
        slowest = min(self.parts, key=lambda p: p.decay_rate)
        return f"slowest part {slowest.name}: {slowest.limiting}"

    def part(self, name: str) -> Certificate:
        """The certificate called ``name`` (KeyError if absent)."""
        for p in self.parts:
            if p.name == name:
                return p
        raise KeyError(name)

    def to_dict(self) -> dict:
        """JSON-ready mapping with every part's :meth:`Certificate.to_dict`."""
        return {"certified": self.certified, "dt_s": self.dt, "limiting": self.limiting,
                "assumptions": self.assumptions,
                "parts": {p.name: p.to_dict() for p in self.parts}}
