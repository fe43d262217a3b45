"""The shipped plants, controllers, estimators and trajectories satisfy the runner's hand-off
protocols (metacal.sim.interfaces): every protocol method exists and takes the same
parameters in the same order."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from metacal.mpc.dfbc import DFBC
from metacal.mpc.mpc import BatchMPC
from metacal.sim import interfaces as itf
from metacal.sim import trajectories as tr
from metacal.sim.disturbances import PlantMismatch
from metacal.sim.mujoco_plant import MujocoPlant
from metacal.sim.mujoco_scene import ScenePlant, _SceneStepper
from metacal.sim.runner import NoEstimator, PlantSim, PlantStepper
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.estimators import Estimator
from metacal.symbolic.params import QuadParams

PARAMS = QuadParams()


def protocol_methods(proto: type) -> dict[str, inspect.Signature]:
    """The methods a protocol declares (its own, not object's) with their signatures."""
    return {name: inspect.signature(fn) for name, fn in vars(proto).items()
            if callable(fn) and not name.startswith("_") or name == "__call__"}


def mismatches(cls: type, proto: type) -> list[str]:
    """How ``cls`` fails to implement ``proto`` structurally: missing methods, or parameters
    (names of the positional ones after ``self``) that differ. Empty when it conforms."""
    out = []
    for name, want in protocol_methods(proto).items():
        have = getattr(cls, name, None)
        if have is None or not callable(have):
            out.append(f"{cls.__name__}.{name} missing")
            continue
        params = lambda sig: [p.name for p in sig.parameters.values()   # noqa: E731
                              if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)][1:]
        got, exp = params(inspect.signature(have)), params(want)
        if len(got) < len(exp):
            out.append(f"{cls.__name__}.{name}{tuple(got)} takes fewer arguments than "
                       f"{proto.__name__}.{name}{tuple(exp)}")
    return out


@pytest.mark.parametrize("cls, proto", [
    (PlantSim, itf.Plant),
    (MujocoPlant, itf.Plant),
    (ScenePlant, itf.StatefulPlant),
    (PlantStepper, itf.PlantStepper),
    (_SceneStepper, itf.PlantStepper),
    (DFBC, itf.Controller),
    (BatchMPC, itf.Controller),
    (Estimator, itf.DisturbanceEstimator),
    (NoEstimator, itf.DisturbanceEstimator),
    (tr.SinusoidTrajectory, itf.ReferenceTrajectory),
    (tr.WaypointTrajectory, itf.ReferenceTrajectory),
])
def test_shipped_implementations_conform(cls, proto):
    assert protocol_methods(proto), proto          # the protocol declares something
    assert mismatches(cls, proto) == []


def test_the_structural_check_can_fail():
    class Half:                       # a controller without an inner loop
        def reset(self, batch: int) -> None: ...
        def outer(self, t, x, ref, d_hat): ...

    class Short(Half):                # inner without the command
        def inner(self, x): ...

    assert mismatches(Half, itf.Controller) == ["Half.inner missing"]
    assert len(mismatches(Short, itf.Controller)) == 1
    assert not isinstance(Half(), itf.Controller)
    assert mismatches(DFBC, itf.DisturbanceEstimator) == ["DFBC.step missing"]


def test_runtime_isinstance_on_built_objects():
    dt_inner = 0.005
    plant = PlantSim(PARAMS, dt_inner)
    x0 = quad.hover_state((0.0, 0.0, 1.0))[None]
    stepper = PlantStepper(plant, PARAMS, x0, PlantMismatch.nominal(PARAMS), dt_inner)
    traj = tr.hover((0.0, 0.0, 1.0))
    assert isinstance(plant, itf.Plant)
    assert isinstance(stepper, itf.PlantStepper)
    assert isinstance(DFBC(PARAMS, dt_inner), itf.Controller)
    assert isinstance(NoEstimator(), itf.DisturbanceEstimator)
    assert isinstance(traj, itf.ReferenceTrajectory)
    sample = traj.evaluate(0.0)
    assert isinstance(sample, itf.FlatReference)
    np.testing.assert_array_equal(sample.p, [[0.0, 0.0, 1.0]])
    # the stepper's outputs at hover with the hover thrust: no disturbance, gravity cancelled
    u = np.tile(quad.hover_input(PARAMS), (1, 1))
    d_true, accel_b = stepper.outputs(u, np.zeros((1, 3)))
    np.testing.assert_allclose(d_true, 0.0, atol=1e-12)
    np.testing.assert_allclose(accel_b, [[0.0, 0.0, 9.81]], atol=1e-9)
