"""The true plant in MuJoCo, built from the same :class:`QuadParams` (the only module that
imports mujoco).

:class:`MujocoPlant` has the call signature of :class:`metacal.sim.runner.PlantSim`, so
``run_closed_loop(..., plant=MujocoPlant(params, dt_inner))`` works unchanged. The model
(:func:`build_mjcf`) is one free-joint body with its centre of mass at the body origin and:

- four rotor sites at the mixer's rotor positions, each driving a ``motor`` actuator
  (``ctrl`` = rotor thrust, N) with site gear ``[0, 0, 1, 0, 0, yaw]``: a force along body z
  at the rotor and a yaw torque ``yaw = mixer[3, i]``, so the body wrench is ``A u`` of
  :func:`metacal.symbolic.quadrotor.mixer_matrix` (lever arm ``r x [0, 0, f]``);
- three drag actuators on a site at the centre of mass, gear along body x, y, z, with an
  affine velocity bias ``-m D_ii (R^T v)_i``: the drag force ``-m R D R^T v``;
- the external force ``f_ext`` (world, N) in ``xfrc_applied`` at the centre of mass.

Because every force above is a function of the state inside MuJoCo, its RK4 integrator
evaluates them at each stage, as :func:`metacal.symbolic.quadrotor.build_plant_step` does,
so the two plants integrate the same ODE. Frames: MuJoCo world z-up = ENU; free-joint
``qpos = [p_w, q_wxyz]``, ``qvel = [v_w, omega_b]`` (linear velocity in the world frame,
angular velocity in the body frame, checked in ``tests/test_mujoco_plant.py``).

Batching: one ``MjModel``/``MjData`` pair per rollout, created on first use (grown with B);
the true mass, inertia and drag of each rollout (:class:`PlantMismatch`) are written into
its model before every step. ``d_true`` and ``accel_b`` are the outputs of the CasADi plant
step at the state and input (one source of truth for their definition). Motor dynamics
(``motor_tau``) come from the runner's exact motor lag in front of the plant, as for the
CasADi plant (:class:`metacal.sim.runner.PlantStepper`); the scenes of
:mod:`metacal.sim.mujoco_scene` build on :func:`build_mjcf` and step natively in batches.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import mujoco
import numpy as np
import numpy.typing as npt

from metacal import MetacalError
from metacal.sim.disturbances import PlantMismatch
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.batch import BatchCache
from metacal.symbolic.params import GRAVITY, QuadParams

_BAD = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
        mujoco.mjtWarning.mjWARN_BADQACC)


def _fmt(values: npt.ArrayLike) -> str:
    return " ".join(repr(float(v)) for v in np.atleast_1d(values))


def build_mjcf(params: QuadParams, dt_inner: float, *, motor_tau: float = 0.0,
               free: bool = True, contact: bool = False, body_extra: str = "",
               world_extra: str = "", actuator_extra: str = "", sensor: str = "",
               drag: bool = True) -> str:
    """MJCF text of the vehicle with its nominal mass, inertia and drag (see module docstring).

    Rotor site i sits at ``(x, y) = (-A[2, i], A[1, i])`` with A the mixer matrix (``tau_x =
    y f``, ``tau_y = -x f``) and its yaw gear is ``A[3, i]``; rotor geometry and yaw signs come from
    the mixer alone.

    Scene hooks (:mod:`metacal.sim.mujoco_scene`): ``motor_tau > 0`` s makes each rotor a
    first-order lag (``dyntype="filter"``: ``ctrl`` = commanded thrust, the activation
    = actual thrust, N); ``free=False`` holds the vehicle fixed in the world (tests);
    ``contact`` enables contacts and constraints (the vehicle's box collides); the extra
    strings are inserted in the vehicle body, the world body, the actuators and sensors;
    ``drag=False`` leaves out the drag actuators (a plant without linear drag: they cost
    as much as the rest of an RK4 step).
    """
    A = quad.mixer_matrix(params)
    if not np.allclose(A[0], 1.0):
        raise MetacalError("MuJoCo plant expects a mixer with unit thrust row")
    arm = params.arm_length
    rotors, motors = [], []
    for i in range(quad.NU):
        x, y = -A[2, i], A[1, i]
        rotors.append(f'      <site name="rotor{i}" pos="{_fmt((x, y, 0.0))}"'
                      f' size="{0.2 * arm!r}"/>')
        gear = _fmt((0.0, 0.0, 1.0, 0.0, 0.0, A[3, i]))
        if motor_tau > 0:
            motors.append(f'    <general name="thrust{i}" site="rotor{i}" gear="{gear}"'
                          f' dyntype="filter" dynprm="{float(motor_tau)!r}" gainprm="1"'
                          ' ctrllimited="false" forcelimited="false" actlimited="false"/>')
        else:
            motors.append(f'    <motor name="thrust{i}" site="rotor{i}" gear="{gear}"'
                          ' ctrllimited="false" forcelimited="false"/>')
    drags = []
    for j, axis in enumerate("xyz" if drag else ""):
        gear = np.zeros(6)
        gear[j] = 1.0
        bias = -params.mass * params.drag[j]
        drags.append(f'    <general name="drag_{axis}" site="com" gear="{_fmt(gear)}" gainprm="0"'
                     f' biastype="affine" biasprm="0 0 {bias!r}" ctrllimited="false"'
                     ' forcelimited="false"/>')
    nl = "\n"
    flags = "" if contact else '\n    <flag contact="disable" constraint="disable"/>'
    col = 1 if contact else 0
    joint = '      <freejoint name="root"/>' if free else ""
    return f"""<mujoco model="metacal_{params.name}">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option integrator="RK4" timestep="{float(dt_inner)!r}" gravity="0 0 {-GRAVITY!r}"
          density="0" viscosity="0">{flags}
  </option>
  <worldbody>
    <body name="quad" pos="0 0 0">
{joint}
      <inertial pos="0 0 0" mass="{params.mass!r}" diaginertia="{_fmt(params.inertia)}"/>
      <geom name="frame" type="box" size="{_fmt((arm, arm, 0.1 * arm))}" contype="{col}"
            conaffinity="{col}" mass="0" rgba="0.2 0.3 0.8 1"/>
      <site name="com" pos="0 0 0" size="{0.1 * arm!r}"/>
{nl.join(rotors)}
{body_extra}
    </body>
{world_extra}
  </worldbody>
  <actuator>
{nl.join(motors)}
{nl.join(drags)}
{actuator_extra}
  </actuator>
  <sensor>
{sensor}
  </sensor>
</mujoco>
"""


class MujocoPlant:
    """The true plant in MuJoCo, batched over rollouts; same call as ``PlantSim``."""

    def __init__(self, params: QuadParams, dt_inner: float):
        if not dt_inner > 0:
            raise MetacalError("dt_inner must be positive")
        self.params, self.dt_inner = params, float(dt_inner)
        self.xml = build_mjcf(params, dt_inner)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "quad")
        self.drag_ids = np.array([mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_ACTUATOR,
                                                    f"drag_{a}") for a in "xyz"])
        self.motor_ids = np.array([mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_ACTUATOR,
                                                     f"thrust{i}") for i in range(quad.NU)])
        # one source of truth for d_true / accel_b: the CasADi plant step
        self._truth = BatchCache(quad.build_plant_output(params))
        self._pairs: list[tuple[mujoco.MjModel, mujoco.MjData]] = []
        self._applied: list[np.ndarray | None] = []   # (mass, inertia) last set per rollout

    def pairs(self, batch: int) -> list[tuple[mujoco.MjModel, mujoco.MjData]]:
        """The (MjModel, MjData) of each rollout, created on first use."""
        while len(self._pairs) < batch:
            m = copy.deepcopy(self.model)
            self._pairs.append((m, mujoco.MjData(m)))
            self._applied.append(None)
        return self._pairs[:batch]

    def set_parameters(self, b: int, mass: float, inertia: npt.ArrayLike,
                       drag: Sequence[float]) -> None:
        """Write rollout b's true mass (kg), inertia diagonal and drag (1/s) into its model.

        MuJoCo precomputes constant fields from the body mass and inertia (the mass matrix of
        a simple free body among them), so a change of either is followed by ``mj_setConst``.
        """
        m, d = self._pairs[b]
        key = np.concatenate([[mass], inertia])
        if self._applied[b] is None or not np.array_equal(self._applied[b], key):
            m.body_mass[self.body] = mass
            m.body_inertia[self.body] = inertia
            mujoco.mj_setConst(m, d)
            self._applied[b] = key
        m.actuator_biasprm[self.drag_ids, 2] = -mass * np.asarray(drag, dtype=float)

    def load(self, pair: tuple[mujoco.MjModel, mujoco.MjData], x: np.ndarray, u: np.ndarray,
             f_ext: np.ndarray) -> None:
        """Put state x (13,), rotor thrusts u (4,) N and external force f_ext (3,) N world
        into the MjData of ``pair``."""
        _, d = pair
        d.qpos[0:3] = x[quad.STATE.p]
        d.qpos[3:7] = x[quad.STATE.q]
        d.qvel[0:3] = x[quad.STATE.v]
        d.qvel[3:6] = x[quad.STATE.omega]
        d.ctrl[:] = 0.0
        d.ctrl[self.motor_ids] = u
        d.xfrc_applied[:] = 0.0
        d.xfrc_applied[self.body, 0:3] = f_ext

    def __call__(self, x: np.ndarray, u: np.ndarray, f_ext: np.ndarray, mm: PlantMismatch):
        """-> x_next (B,13), d_true (B,3), accel_b (B,3) (see build_plant_step)."""
        x = np.asarray(x, dtype=float)
        B = x.shape[0]
        u = np.broadcast_to(np.asarray(u, dtype=float), (B, quad.NU))
        f_ext = np.broadcast_to(np.asarray(f_ext, dtype=float), (B, 3))
        mass = np.broadcast_to(np.asarray(mm.mass, dtype=float).reshape(-1), (B,))
        inertia = np.broadcast_to(np.asarray(mm.inertia, dtype=float), (B, 3))
        drag = np.broadcast_to(np.asarray(mm.drag, dtype=float), (B, 3))
        x_next = np.full((B, quad.NX), np.nan)
        for b, pair in enumerate(self.pairs(B)):
            if not np.all(np.isfinite(x[b])):
                continue
            m, d = pair
            self.set_parameters(b, mass[b], inertia[b], drag[b])
            self.load(pair, x[b], u[b], f_ext[b])
            d.time = 0.0
            for w in _BAD:
                d.warning[w].number = 0
            mujoco.mj_step(m, d)
            if any(d.warning[w].number for w in _BAD):
                continue  # MuJoCo reset the state: report divergence as NaN
            x_next[b, quad.STATE.p] = d.qpos[0:3]
            x_next[b, quad.STATE.q] = d.qpos[3:7]
            x_next[b, quad.STATE.v] = d.qvel[0:3]
            x_next[b, quad.STATE.omega] = d.qvel[3:6]
        d_true, accel_b = self._truth(x, u, f_ext, mass, inertia, drag)
        return x_next, d_true, accel_b

    def outputs(self, x: np.ndarray, u: np.ndarray, f_ext: np.ndarray,
                mm: PlantMismatch) -> tuple[np.ndarray, np.ndarray]:
        """-> d_true (B,3), accel_b (B,3) at the current state, without stepping."""
        B = np.shape(x)[0]
        return self._truth(x, u, f_ext, np.broadcast_to(mm.mass, (B,)),
                           np.broadcast_to(mm.inertia, (B, 3)), np.broadcast_to(mm.drag, (B, 3)))
