"""Type aliases and protocols used in the libraries' signatures.

- :data:`Expr`: a CasADi expression or matrix (``SX``, ``MX``, ``DM``) or a numpy array; the
  functions of :mod:`metacal.symbolic.rotations`, :mod:`metacal.symbolic.quadrotor` and
  :mod:`metacal.symbolic.dmeas` accept either and return the same kind.
- :data:`Seeds`: random seeds, one per rollout of a batch.
- :class:`FlatReference`: a reference sample in flat outputs (what a trajectory's
  ``evaluate(t)`` returns and what the controllers track).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, TypeAlias, runtime_checkable

import casadi as ca
import numpy as np

CasadiExpr: TypeAlias = ca.SX | ca.MX | ca.DM
"""A CasADi symbolic expression or numeric matrix."""

Expr: TypeAlias = ca.SX | ca.MX | ca.DM | np.ndarray
"""A CasADi expression/matrix or a numpy array (components on the last axis)."""

Seeds: TypeAlias = Sequence[int] | np.ndarray
"""Random seeds, one per rollout: (B,) integers."""


@runtime_checkable
class FlatReference(Protocol):
    """A reference sample in flat outputs for a batch of B rollouts, world ENU.

    ``p`` (B, 3) m, ``v`` (B, 3) m/s, ``a`` (B, 3) m/s^2, ``j`` (B, 3) m/s^3, ``yaw`` (B,)
    rad, ``yaw_rate`` (B,) rad/s.
    """

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
