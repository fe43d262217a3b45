"""Named scenarios: a reference trajectory, the true plant's mismatch and external force,
the initial state and a default duration (docs/paper.md section 3).

``--mismatch paper`` is the Table I plant: true mass 1.13 kg (nominal 0.83 kg), drag
``D = diag(0.6, 0.6, 0.1)`` 1/s and a constant external force ``[1, 1, 0]`` N (world).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metacal import MetacalError
from metacal.sim import trajectories as tr
from metacal.sim.disturbances import ConstantForce, ForceSignal, PlantMismatch, ZeroForce
from metacal.symbolic.flatness import flat_state
from metacal.symbolic.params import QuadParams

SCENARIOS = ("hover", "circle", "lemniscate")
MISMATCHES = ("paper", "none")
PAPER_FORCE = (1.0, 1.0, 0.0)


@dataclass(frozen=True)
class Scenario:
    """A named closed-loop scenario for B rollouts: reference trajectory, true-plant
    parameters, external force (N, world), initial states x0 (B, 13) and duration (s)."""

    name: str
    trajectory: tr.Trajectory
    mismatch: PlantMismatch
    force: ForceSignal
    x0: np.ndarray          # (B, 13)
    duration: float         # s


def initial_states(trajectory: tr.Trajectory, t0: float = 0.0) -> np.ndarray:
    """(B, 13): on the reference at t0, at its speed, with the flat attitude and rates."""
    s = trajectory.evaluate(t0)
    return np.stack([flat_state(s.p[b], s.v[b], s.a[b], s.yaw[b], s.j[b], s.yaw_rate[b])
                     for b in range(trajectory.batch)])


def build_scenario(name: str, params: QuadParams, mismatch: str = "paper", batch: int = 1
                   ) -> Scenario:
    """The named scenario of :data:`SCENARIOS` (reference, true-plant mismatch of
    :data:`MISMATCHES`, external force, initial states on the reference) for ``batch`` rollouts."""
    if name not in SCENARIOS:
        raise MetacalError(f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)}")
    if mismatch not in MISMATCHES:
        raise MetacalError(f"unknown mismatch {mismatch!r}; choose from {', '.join(MISMATCHES)}")
    if name == "hover":
        traj, duration = tr.hover((0.0, 0.0, 1.5), batch), 10.0
    elif name == "circle":
        traj, duration = tr.circle(batch=batch), 10.0
    else:
        traj, duration = tr.lemniscate(batch), 7.5
    if mismatch == "paper":
        mm = PlantMismatch.paper(params, batch)
        force = ConstantForce(np.array(PAPER_FORCE) * params.mass / 0.83, batch)
    else:
        mm, force = PlantMismatch.nominal(params, batch), ZeroForce(batch)
    return Scenario(name, traj, mm, force, initial_states(traj), duration)
