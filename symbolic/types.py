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


@runtime_checkable
class ReferenceTrajectory(Protocol):
    """A reference trajectory for B rollouts (e.g. :class:`metacal.sim.trajectories.Trajectory`).

    ``evaluate(t)`` at a time ``t`` (s; a scalar, or (B,) one per rollout) returns its
    :class:`FlatReference` (arrays (B, 3) and (B,)); ``batch`` is B; ``duration`` s.
    """

    batch: int
    duration: float

    def evaluate(self, t: float | np.ndarray) -> FlatReference:
        """The reference at time ``t`` s."""
        ...


@runtime_checkable
class Controller(Protocol):
    """A batched tracking controller as the closed-loop runner drives it (DFBC, BatchMPC).

    Per control period the runner calls ``outer`` once on the *measured* state, then
    ``inner`` ``inner_substeps`` times on the *true* state; the command is opaque to it.
    """

    def reset(self, batch: int) -> None:
        """Start ``batch`` rollouts from the controller's initial state."""
        ...

    def outer(self, t: float, x: np.ndarray, ref: FlatReference, d_hat: np.ndarray) -> object:
        """Outer loop at time ``t`` s: measured state x (B, 13) ``[p, v, q wxyz, omega]``
        (world ENU, body FLU, SI), the reference at ``t`` and the disturbance estimate
        ``d_hat`` (B, 3) m/s^2 world (zeros without feed-forward). Returns the command
        passed to :meth:`inner`."""
        ...

    def inner(self, x: np.ndarray, command: object) -> tuple[np.ndarray, np.ndarray]:
        """Inner loop on the true state x (B, 13): rotor thrusts u (B, 4) N and a (B,) bool
        flag of rotors at a thrust limit."""
        ...
