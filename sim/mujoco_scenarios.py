"""The MuJoCo scenarios ``payload`` (S1), ``wind`` (S2) and ``push``: a reference, the true
plant and a :class:`~metacal.sim.mujoco_scene.SceneConfig` (this module itself does not import
mujoco; :func:`build_scene_scenario` imports the scene module when called).

- ``payload`` (S1): circle of radius 1.5 m in 5 s at 1 m altitude; a 0.1 kg payload (12 % of
  the 0.83 kg vehicle) on a 0.5 m cable (one ball-jointed rigid segment, attached 3 cm below
  the centre of mass, payload drag 0.005 N/(m/s)^2), initial swing up to 10 deg per seed; a
  drag shell ``(0.03, 0.03, 0.05)`` N/(m/s)^2 and rotor drag 0.15 N s/m in still air.
- ``wind`` (S2): the same circle across three fans at ``y = -2.5 m`` blowing along +y
  (nozzle speeds 5, 6, 4 m/s, radius 0.35 m, core 0.6 m, spread 0.12), Dryden turbulence
  (0.3 m/s plus 15 % of the local speed, 2 m length scale), body drag
  ``(0.01, 0.01, 0.02)`` N/(m/s)^2, rotor drag 0.15 N s/m; 0.1 kg added at t = 2 s.
- ``push``: hover at (0, 0, 1.5) m for 20 s while a rod on the +x side pushes along -x with
  the horizontal magnitude of a synthetic push-rod profile
  (:func:`~metacal.sim.disturbances.synthetic_push_profile`, seeded), through contacts.

All three have first-order motor dynamics with the vehicle's ``motor_tau`` and the nominal
mass, inertia and (zero) linear drag; the estimator's model knows none of the above.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.sim import trajectories as tr
from metacal.sim.disturbances import PlantMismatch, ZeroForce, synthetic_push_profile
from metacal.sim.scenarios import Scenario, initial_states
from metacal.sim.scene_config import SceneConfig
from metacal.symbolic.params import QuadParams

if TYPE_CHECKING:
    from metacal.sim.mujoco_scene import ScenePlant

SCENE_SCENARIOS = ("payload", "wind", "push")
DT_INNER = 0.005


def scene_config(name: str, params: QuadParams, seeds: Sequence[int] | np.ndarray,
                 duration: float) -> SceneConfig:
    """The :class:`~metacal.sim.mujoco_scene.SceneConfig` of scenario ``name``."""
    from metacal.sim import mujoco_scene as ms
    from metacal.sim import wind

    if name == "payload":
        return ms.SceneConfig(payload=ms.PayloadConfig(mass=0.1, length=0.5, drag=0.005),
                              aero=ms.AeroConfig(shell=(0.03, 0.03, 0.05), rotor_drag=0.15),
                              payload_swing=np.deg2rad(10.0))
    if name == "wind":
        fans = tuple(wind.Fan(position=(x, -2.5, 1.0), direction=(0.0, 1.0, 0.0), speed=s,
                              radius=0.35, core=0.6, spread=0.12)
                     for x, s in ((-1.5, 5.0), (0.0, 6.0), (1.5, 4.0)))
        field = wind.WindField(fans=fans, turbulence=wind.DrydenTurbulence(
            sigma0=0.3, intensity=0.15, length=2.0, airspeed=3.0))
        return ms.SceneConfig(wind=field, aero=ms.AeroConfig(shell=(0.01, 0.01, 0.02),
                                                             rotor_drag=0.15),
                              mass_change=0.1 * params.mass / 0.83, mass_change_time=2.0)
    dt = 0.02
    profiles = np.stack([np.linalg.norm(synthetic_push_profile(
        np.random.default_rng(int(s)), duration=duration, dt=dt)[:, 0:2], axis=1)
        for s in np.atleast_1d(seeds)])                      # (B, T) N
    times = np.arange(profiles.shape[1]) * dt

    def profile(t: float) -> np.ndarray:
        return np.array([np.interp(t, times, f) for f in profiles])

    return ms.SceneConfig(push=ms.PushConfig(profile=profile, direction=(-1.0, 0.0, 0.0)),
                          start=(0.0, 0.0, 1.5))


def build_scene_scenario(name: str, params: QuadParams, plant: str = "mujoco",
                         seeds: Sequence[int] | np.ndarray = (0,),
                         dt_inner: float = DT_INNER, duration: float | None = None,
                         nthread: int = 2, integrator: str = "RK4"
                         ) -> tuple[Scenario, ScenePlant]:
    """-> (Scenario, ScenePlant) for ``name`` in :data:`SCENE_SCENARIOS` with one rollout per
    seed (the seeds drive the initial swing, the turbulence and the push profile);
    ``integrator`` one of :data:`metacal.sim.mujoco_scene.INTEGRATORS`."""
    if name not in SCENE_SCENARIOS:
        raise MetacalError(f"unknown scene scenario {name!r}; choose from "
                           f"{', '.join(SCENE_SCENARIOS)}")
    if plant != "mujoco":
        raise MetacalError(f"scenario {name!r} needs --plant mujoco")
    seeds = np.atleast_1d(np.asarray(seeds, dtype=int))
    B = seeds.shape[0]
    if name == "push":
        traj, default = tr.hover((0.0, 0.0, 1.5), B), 20.0
    else:
        traj, default = tr.circle(batch=B), 10.0
    duration = duration or default
    scene = scene_config(name, params, seeds, duration)
    from metacal.sim.mujoco_scene import ScenePlant

    mm = PlantMismatch.nominal(params, B, motors=params.motor_tau > 0)
    sc = Scenario(name, traj, mm, ZeroForce(B), initial_states(traj), duration)
    return sc, ScenePlant(params, dt_inner, scene, nthread=nthread, integrator=integrator)
