"""Numbers read from the environment (``METACAL_*`` overrides): one parser, one error."""

from __future__ import annotations

import math
import os

from metacal import MetacalError


def env_number(name: str, default: float, what: str, *, low: float = 0.0,
               low_open: bool = False, high: float = math.inf) -> float:
    """The number in environment variable ``name``, else ``default`` when it is unset or
    empty; a value that is not a finite number in ``[low, high)`` (``(low, high)`` with
    ``low_open``) is a one-line error: ``{name} must be {what}, got '...'``."""
    text = os.environ.get(name)
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    ok = math.isfinite(value) and (value > low if low_open else value >= low) and value < high
    if not ok:
        raise MetacalError(f"{name} must be {what}, got {text!r}")
    return value
