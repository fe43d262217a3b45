"""MuJoCo scenes: the vehicle of :func:`metacal.sim.mujoco_plant.build_mjcf` plus a suspended
payload, a drag shell, rotor drag in a wind field, a mass change and a push-rod, stepped as
a batch with MuJoCo's native multi-threaded rollouts (:class:`ScenePlant`).

Physics (all from the same :class:`~metacal.symbolic.params.QuadParams`, SI units):

- **payload** (:class:`PayloadConfig`): a cable of ``length`` m from an attachment point
  ``attach`` m below the vehicle's centre of mass, made of ``n_links`` rigid segments joined
  by ball joints (a lumped-mass chain: each joint's child segment carries ``cable_mass /
  n_links`` kg at its lower end, the last one also the payload ``mass`` kg; with one link the
  cable is a massless taut rod and the payload a point mass, a spherical pendulum of period
  ``2 pi sqrt(length / g)``). Joint ``damping`` N m s/rad. The payload feels quadratic air
  drag ``-drag |v_rel| v_rel`` (N, ``drag`` N/(m/s)^2) in the wind at its own position; the
  cable pulls the vehicle at the attachment point, so the swing couples back into the
  vehicle's translation and attitude.
- **drag shell and rotor drag** (:class:`AeroConfig`): quadratic body drag with per-axis
  coefficients ``shell`` N/(m/s)^2 and the rotor H-force ``rotor_drag`` N s/m, both on the
  airspeed relative to the wind at the vehicle (:func:`metacal.sim.wind.body_aero_force`).
- **wind**: a :class:`~metacal.sim.wind.WindField` (steady fan jets plus Dryden turbulence,
  turbulence seeded per rollout).
- **mass change**: ``mass_change`` kg added to the vehicle body at ``mass_change_time`` s.
- **push-rod** (:class:`PushConfig`): a rod of ``rod_mass`` kg on a world slide joint along the
  horizontal unit ``direction``, its tip starting at the vehicle's side, driven by a force
  actuator with the commanded push (N, >= 0, a function of time); it acts on the vehicle
  only through MuJoCo contacts (box frame against capsule tip).
- **motors**: the rotors are MuJoCo ``filter`` actuators (RK4: 4th-order exact) with the rollout's
  ``motor_tau`` (first-order lag, ``ctrl`` = commanded thrust, activation = actual thrust).

Timing: the plant is called once per inner control period ``dt_inner`` for the whole batch
(``mujoco.rollout`` on a persistent thread pool, ``nstep = n_physics`` steps of
``dt_inner / n_physics`` of the plant's integrator, :data:`INTEGRATORS`, RK4 by default);
rotor commands, the aerodynamic forces (computed from the state at the start of the period)
and the external force are held over the period. The accelerometer (specific force at the
centre of mass, body frame) at a sample is a zero-length step of the same rollout (models
with ``timestep = 0`` and the Euler integrator: one forward evaluation, no motion).

Speed: rollouts with the same true parameters share one ``MjModel`` (per-rollout models
only when the mismatch differs between rollouts); the vehicle state and its rotation matrix
are computed once per period and the rollout buffers are preallocated. ``metacal bench sim
--plant mujoco`` measures the physics steps per second.
"""

from __future__ import annotations

import copy
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from metacal import MetacalError
from metacal.sim import wind as wind_mod
from metacal.sim.disturbances import PlantMismatch
from metacal.sim.mujoco_plant import _fmt, build_mjcf
from metacal.sim.runner import collective

# the scene's configuration (no mujoco needed to build one); importable from here too
from metacal.sim.scene_config import AeroConfig as AeroConfig
from metacal.sim.scene_config import PayloadConfig as PayloadConfig
from metacal.sim.scene_config import PushConfig as PushConfig
from metacal.sim.scene_config import SceneConfig
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import QuadParams
from metacal.symbolic.types import Seeds

INTEGRATORS = ("RK4", "implicitfast")
"""Integrators of the scene's physics steps: ``RK4`` (default; 4th order, the same scheme as
the CasADi plant) or ``implicitfast`` (first order, about 2.5x cheaper per step)."""


def build_scene_mjcf(params: QuadParams, dt_physics: float, scene: SceneConfig, *,
                     motor_tau: float = 0.0, free: bool = True, drag: bool = True) -> str:
    """MJCF of the scene (see module docstring); ``free=False`` holds the vehicle fixed;
    ``drag=False`` without the linear-drag actuators (no rollout has linear drag)."""
    arm = params.arm_length
    body, world, act = [], [], []
    pl = scene.payload
    if pl is not None:
        seg = pl.length / pl.n_links
        indent, closing = "      ", []
        for j in range(pl.n_links):
            last = j == pl.n_links - 1
            mass = pl.cable_mass / pl.n_links + (pl.mass if last else 0.0)
            name = "payload" if last else f"cable{j}"
            pos = (0.0, 0.0, -pl.attach) if j == 0 else (0.0, 0.0, -seg)
            body.append(f'{indent}<body name="{name}" pos="{_fmt(pos)}">')
            body.append(f'{indent}  <joint name="{name}_ball" type="ball" damping='
                        f'"{pl.damping!r}"/>')
            body.append(f'{indent}  <inertial pos="{_fmt((0, 0, -seg))}" mass="{mass!r}"'
                        f' diaginertia="1e-9 1e-9 1e-9"/>')
            body.append(f'{indent}  <geom type="capsule" fromto="0 0 0 0 0 {-seg!r}"'
                        ' size="0.003" contype="0" conaffinity="0" mass="0"'
                        ' rgba="0.1 0.1 0.1 1"/>')
            if last:
                body.append(f'{indent}  <geom type="sphere" pos="{_fmt((0, 0, -seg))}"'
                            ' size="0.04" contype="0" conaffinity="0" mass="0"'
                            ' rgba="0.9 0.5 0.1 1"/>')
            closing.append(f"{indent}</body>")
            indent += "  "
        body.extend(reversed(closing))
    if scene.push is not None:
        d = np.asarray(scene.push.direction, dtype=float)
        L = scene.push.rod_length
        tip = np.asarray(scene.start, dtype=float) - d * arm
        centre = tip - d * L / 2
        world.append(f'    <body name="rod" pos="{_fmt(centre)}">')
        world.append(f'      <joint name="push" type="slide" axis="{_fmt(d)}"'
                     f' damping="{scene.push.damping!r}"/>')
        world.append(f'      <inertial pos="0 0 0" mass="{scene.push.rod_mass!r}"'
                     ' diaginertia="1e-4 1e-4 1e-4"/>')
        world.append(f'      <geom name="rod" type="capsule" fromto="{_fmt(-d * L / 2)}'
                     f' {_fmt(d * L / 2)}" size="0.01" mass="0" rgba="0.8 0.1 0.1 1"/>')
        world.append("    </body>")
        act.append('    <motor name="push" joint="push" gear="1" ctrllimited="false"/>')
    world.append('    <geom name="floor" type="plane" size="10 10 0.1" pos="0 0 -0.5"'
                 ' contype="0" conaffinity="0" rgba="0.85 0.85 0.85 1"/>')
    world.append('    <camera name="side" mode="targetbody" target="quad" pos="0 -3.5 2.2"/>')
    world.append('    <light pos="0 0 6" dir="0 0 -1" directional="true"/>')
    return build_mjcf(params, dt_physics, motor_tau=motor_tau, free=free,
                      contact=scene.push is not None, body_extra="\n".join(body),
                      world_extra="\n".join(world), actuator_extra="\n".join(act),
                      sensor='    <accelerometer name="imu_acc" site="com"/>', drag=drag)


def _component_offset(m: mujoco.MjModel, bit: int) -> int:
    full = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return mujoco.mj_stateSize(m, full & (bit - 1))


class ScenePlant:
    """A batch of MuJoCo scenes stepped with ``mujoco.rollout`` (see module docstring).

    Use through :func:`metacal.sim.runner.run_closed_loop` (``plant=ScenePlant(...)``): the
    runner calls :meth:`start` and then the returned stepper once per inner period.
    """

    def __init__(self, params: QuadParams, dt_inner: float, scene: SceneConfig = SceneConfig(),
                 n_physics: int = 1, nthread: int = 2, integrator: str = "RK4"):
        if not dt_inner > 0 or int(n_physics) != n_physics or n_physics < 1:
            raise MetacalError("dt_inner must be positive and n_physics a positive integer")
        if integrator not in INTEGRATORS:
            raise MetacalError(f"unknown integrator {integrator!r}; choose from "
                               f"{', '.join(INTEGRATORS)}")
        self.integrator = integrator
        self.params, self.dt_inner, self.scene = params, float(dt_inner), scene
        self.n_physics = int(n_physics)
        self.dt_physics = self.dt_inner / self.n_physics
        self.nthread = int(nthread)
        self._pool = mj_rollout.Rollout(nthread=self.nthread)
        self._models: tuple = (None, [], [])    # (key, stepping models, zero-length models)
        self.physics_steps = 0
        self.record = False          # keep rollout 0's full MuJoCo state after every period
        self.recorded: list[np.ndarray] = []

    def close(self) -> None:
        """Stop the rollout thread pool."""
        self._pool.close()

    def start(self, x0: np.ndarray, mismatch: PlantMismatch, seeds: Seeds,
              n_inner: int) -> _SceneStepper:
        """Stepper for B = x0.shape[0] rollouts from vehicle states x0 (B,13) (payload hanging
        at rest below), true parameters ``mismatch``, turbulence ``seeds`` (B,), for
        ``n_inner`` inner periods."""
        return _SceneStepper(self, x0, mismatch, seeds, n_inner)

    def rollout_models(self, key: tuple, base: mujoco.MjModel, n: int) -> tuple[list, list]:
        """``n`` stepping copies of ``base`` (sensors off) and ``n`` zero-length ones (one
        forward evaluation each, for the accelerometer), kept for later runs with the same
        ``key`` (batch size and model structure); the caller sets their parameters."""
        if self._models[0] == key:
            return self._models[1], self._models[2]
        models, zero = [], []
        for _ in range(n):
            m = copy.deepcopy(base)
            z = copy.deepcopy(base)
            # a zero-length step is one forward evaluation (sensors included) with no
            # motion: Euler, not the four stages of RK4
            z.opt.timestep = 0.0
            z.opt.integrator = int(mujoco.mjtIntegrator.mjINT_EULER)
            # sensors (the accelerometer needs the costly post-constraint pass) only in
            # the zero-length steps that read them
            m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
            models.append(m)
            zero.append(z)
        self._models = (key, models, zero)
        return models, zero

    def xml(self, motors: bool, tau: np.ndarray, drag: bool) -> str:
        """The scene's MJCF with the rotor lag ``max(tau)`` s when ``motors``, with or without the
        aerodynamic drag actuators."""
        return build_scene_mjcf(self.params, self.dt_physics, self.scene,
                                motor_tau=float(np.max(tau)) if motors else 0.0, drag=drag)

    def compile(self, motor_tau: float, drag: bool = True) -> mujoco.MjModel:
        """The scene's MjModel (nominal parameters) with rotor lag ``motor_tau`` s and the
        plant's integrator (``implicitfast``: the rotor lag integrated exactly,
        ``filterexact``)."""
        m = mujoco.MjModel.from_xml_string(build_scene_mjcf(
            self.params, self.dt_physics, self.scene, motor_tau=motor_tau, drag=drag))
        if self.integrator == "implicitfast":
            m.opt.integrator = int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
            if motor_tau > 0:
                for i in range(quad.NU):
                    a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"thrust{i}")
                    m.actuator_dyntype[a] = int(mujoco.mjtDyn.mjDYN_FILTEREXACT)
        return m


class _SceneStepper:
    def __init__(self, plant: ScenePlant, x0: np.ndarray, mismatch: PlantMismatch, seeds: Seeds,
                 n_inner: int):
        p = plant
        self.p, sc = p, p.scene
        x0 = np.asarray(x0, dtype=float)
        B = x0.shape[0]
        tau = mismatch.tau
        self.motors = bool(np.any(tau > 0))
        has_drag = bool(np.any(np.asarray(mismatch.drag) > 0))
        base = p.compile(float(np.max(tau)) if self.motors else 0.0, has_drag)
        if self.motors and np.any(tau <= 0):
            raise MetacalError("the MuJoCo scene needs motor_tau > 0 for all or no rollouts")
        self.body = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_BODY, "quad")
        self.payload = (mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_BODY, "payload")
                        if sc.payload is not None else -1)
        drag_ids = [mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_ACTUATOR, f"drag_{a}")
                    for a in "xyz"]
        self.motor_ids = np.array([mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_ACTUATOR,
                                                     f"thrust{i}") for i in range(quad.NU)])
        self.push_id = (mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_ACTUATOR, "push")
                        if sc.push is not None else -1)
        self.scratch = mujoco.MjData(base)
        mass = np.broadcast_to(np.asarray(mismatch.mass, dtype=float).reshape(-1), (B,))
        inertia = np.broadcast_to(np.asarray(mismatch.inertia, dtype=float), (B, 3))
        drag = np.broadcast_to(np.asarray(mismatch.drag, dtype=float), (B, 3))
        tau_b = np.broadcast_to(np.asarray(tau, dtype=float).reshape(-1), (B,))
        # rollouts with the same true parameters share one model (one model in the cache
        # instead of B: the common case of the scenarios, and faster)
        rows = np.column_stack([mass, inertia, drag, tau_b])
        shared = bool(np.all(rows == rows[0]))
        n_models = 1 if shared else B
        # per-rollout models (stepping, and zero-length for the accelerometer), reused by
        # later runs of the same plant with the same batch size and model structure
        key = (B, shared, self.motors, has_drag, p.xml(self.motors, tau, has_drag))
        models, zero = p.rollout_models(key, base, n_models)
        self.unique = models + zero   # each model once
        for b in range(n_models):
            for m in (models[b], zero[b]):
                m.body_mass[self.body] = mass[b]
                m.body_inertia[self.body] = inertia[b]
                if has_drag:
                    m.actuator_biasprm[drag_ids, 2] = -mass[b] * drag[b]
                if self.motors:
                    m.actuator_dynprm[self.motor_ids, 0] = tau_b[b]
                mujoco.mj_setConst(m, self.scratch)
        self.models, self.zero = (models * B, zero * B) if shared else (models, zero)
        self.datas = [mujoco.MjData(base) for _ in range(max(1, p.nthread))]
        full = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self.nstate = mujoco.mj_stateSize(base, full)
        self.o_qpos = _component_offset(base, int(mujoco.mjtState.mjSTATE_QPOS))
        self.o_qvel = _component_offset(base, int(mujoco.mjtState.mjSTATE_QVEL))
        self.o_act = _component_offset(base, int(mujoco.mjtState.mjSTATE_ACT))
        self.nq, self.nv, self.nu, self.nbody = base.nq, base.nv, base.nu, base.nbody
        self.nsens = base.nsensordata
        d = mujoco.MjData(base)
        mujoco.mj_resetData(base, d)
        s0 = np.empty(self.nstate)
        mujoco.mj_getState(base, d, s0, full)
        self.state = np.tile(s0, (B, 1))
        S, qp, qv = self.state, self.o_qpos, self.o_qvel
        S[:, qp:qp + 3] = x0[:, quad.STATE.p]
        S[:, qp + 3:qp + 7] = x0[:, quad.STATE.q]
        S[:, qv:qv + 3] = x0[:, quad.STATE.v]
        S[:, qv + 3:qv + 6] = x0[:, quad.STATE.omega]
        if self.motors:
            S[:, self.o_act:self.o_act + quad.NU] = p.params.hover_thrust
        if sc.payload is not None and sc.payload_swing > 0:
            # first cable joint tilted by a seeded angle about a seeded horizontal axis
            for b, seed in enumerate(np.atleast_1d(seeds)):
                rng = np.random.default_rng([int(seed), 0x70617931])
                ang, az = rng.uniform(0, sc.payload_swing), rng.uniform(0, 2 * np.pi)
                S[b, qp + 7:qp + 11] = [np.cos(ang / 2), np.sin(ang / 2) * np.cos(az),
                                        np.sin(ang / 2) * np.sin(az), 0.0]
        self.B, self.k, self.t = B, 0, 0.0
        self.base = base
        p.recorded = [self.state[0].copy()] if p.record else []
        self.mass_changed = sc.mass_change == 0.0
        self.noise = None
        if sc.wind is not None:
            self.noise = sc.wind.turbulence.unit_noise(seeds, n_inner + 1, p.dt_inner)
        self.mixer_T = quad.mixer_matrix(p.params)[0]
        # preallocated buffers and the vehicle state (and its rotation) cached per state
        self._control = np.zeros((B, self.nu + 6 * self.nbody))
        self._out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._spec = (int(mujoco.mjtState.mjSTATE_CTRL)
                      | int(mujoco.mjtState.mjSTATE_XFRC_APPLIED))
        self._x: np.ndarray | None = None
        self._R: np.ndarray | None = None

    # -- state access ---------------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """(B, 13) vehicle state [p_w, v_w, q_wxyz, omega_b] (a copy, refreshed per step)."""
        if self._x is None:
            S, qp, qv = self.state, self.o_qpos, self.o_qvel
            x = np.empty((self.B, quad.NX))
            x[:, quad.STATE.p] = S[:, qp:qp + 3]
            x[:, quad.STATE.v] = S[:, qv:qv + 3]
            x[:, quad.STATE.q] = S[:, qp + 3:qp + 7]
            x[:, quad.STATE.omega] = S[:, qv + 3:qv + 6]
            self._x = x
        return self._x.copy()

    def _vehicle(self) -> tuple[np.ndarray, np.ndarray]:
        """The vehicle state (B,13) (not a copy: read only) and R_wb (B,3,3) at it, once per
        state."""
        if self._R is None:
            self.x  # noqa: B018 (fills self._x)
            self._R = rot.rotation_matrix_from_quaternion_wxyz(self._x[:, quad.STATE.q])
        return self._x, self._R

    def rotor_thrust(self, u_cmd: np.ndarray) -> np.ndarray:
        """(B,4) actual rotor thrusts N (the activations with motor dynamics)."""
        if self.motors:
            return self.state[:, self.o_act:self.o_act + quad.NU]
        return u_cmd

    def payload_kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """Payload position (B,3) m and velocity (B,3) m/s world, by forward kinematics of
        the ball-joint chain from the state (ball-joint rates in the child frame)."""
        pl = self.p.scene.payload
        S, qp, qv = self.state, self.o_qpos, self.o_qvel
        x, R = self._vehicle()
        arm = -pl.attach * R[:, :, 2]                  # R [0, 0, -attach]
        w = np.einsum("bij,bj->bi", R, x[:, quad.STATE.omega])
        pos = x[:, quad.STATE.p] + arm
        vel = x[:, quad.STATE.v] + np.cross(w, arm)
        seg = pl.length / pl.n_links
        q = x[:, quad.STATE.q]
        for j in range(pl.n_links):
            q = rot.quat_multiply(q, S[:, qp + 7 + 4 * j:qp + 11 + 4 * j])
            Rj = rot.rotation_matrix_from_quaternion_wxyz(q)
            w = w + np.einsum("bij,bj->bi", Rj, S[:, qv + 6 + 3 * j:qv + 9 + 3 * j])
            r = -seg * Rj[:, :, 2]                     # Rj [0, 0, -seg]
            pos, vel = pos + r, vel + np.cross(w, r)
        return pos, vel

    # -- forces ---------------------------------------------------------------------------
    def control(self, u_cmd: np.ndarray, f_ext: np.ndarray, t: float) -> np.ndarray:
        """(B, 1, nu + 6 nbody): rotor commands, push command, xfrc_applied (N, world).

        Returns a buffer of the stepper, overwritten by the next call."""
        sc, B = self.p.scene, self.B
        out = self._control
        out[:] = 0.0
        out[:, self.motor_ids] = u_cmd
        if self.push_id >= 0:
            out[:, self.push_id] = np.clip(np.broadcast_to(sc.push.profile(t), (B,)), 0, None)
        xfrc = out[:, self.nu:].reshape(B, self.nbody, 6)    # a view
        xfrc[:, self.body, 0:3] = f_ext
        k = min(self.k, self.noise.shape[0] - 1) if self.noise is not None else 0
        n = self.noise[k] if self.noise is not None else None
        aero = sc.aero
        if sc.wind is not None or any(aero.shell) or aero.rotor_drag:
            x, R = self._vehicle()
            v_rel = x[:, quad.STATE.v]
            if sc.wind is not None:
                v_rel = v_rel - sc.wind.velocity(x[:, quad.STATE.p], n)
            xfrc[:, self.body, 0:3] += wind_mod.body_aero_force(
                x[:, quad.STATE.q], v_rel, self.rotor_thrust(u_cmd),
                self.p.params.hover_thrust, np.asarray(aero.shell), aero.rotor_drag, R=R)
        if sc.payload is not None and sc.payload.drag > 0:
            pos, vel = self.payload_kinematics()
            w = sc.wind.velocity(pos, n) if sc.wind is not None else 0.0
            xfrc[:, self.payload, 0:3] += wind_mod.point_drag_force(vel - w, sc.payload.drag)
        return out[:, None, :]

    def _roll(self, models: list[mujoco.MjModel], control: np.ndarray, nstep: int
              ) -> tuple[np.ndarray, np.ndarray]:
        """One native rollout call for the batch: control (B, 1, nc) held for nstep steps.
        Returns buffers (B, nstep, nstate) and (B, nstep, nsens), overwritten by the next
        call with the same nstep."""
        if nstep not in self._out:
            self._out[nstep] = (np.empty((self.B, nstep, self.nstate)),
                                np.empty((self.B, nstep, self.nsens)))
        state, sens = self._out[nstep]
        if nstep > 1:
            control = np.ascontiguousarray(np.broadcast_to(control, (self.B, nstep,
                                                                     control.shape[-1])))
        self.p._pool.rollout(models, self.datas, self.state, control,
                             control_spec=self._spec, nstep=nstep, skip_checks=True,
                             state=state, sensordata=sens)
        return state, sens

    def outputs(self, u_prev: np.ndarray, f_ext: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """-> d_true (B,3) m/s^2 world in the nominal model's terms of the commanded thrust
        u_prev (B,4) N, accel_b (B,3) m/s^2 body: a zero-length step (forward evaluation)."""
        _, sens = self._roll(self.zero, self.control(u_prev, f_ext, self.t), 1)
        acc_b = sens[:, 0, 0:3].copy()
        x, R = self._vehicle()
        q, v = x[:, quad.STATE.q], x[:, quad.STATE.v]
        d_true = np.einsum("bij,bj->bi", R, acc_b) + quad.GRAVITY_W - quad.nominal_acceleration(
            q, v, collective(u_prev, self.mixer_T), self.p.params)
        return d_true, acc_b

    def step(self, u_cmd: np.ndarray, f_ext: np.ndarray, t: float) -> np.ndarray:
        """Advance one inner period with rotor commands u_cmd (B,4) N and the external force
        f_ext (B,3) N world held; returns the vehicle state (B,13)."""
        sc = self.p.scene
        if not self.mass_changed and t >= sc.mass_change_time:
            for m in self.unique:
                m.body_mass[self.body] += sc.mass_change
                mujoco.mj_setConst(m, self.scratch)
            self.mass_changed = True
        ctrl = self.control(u_cmd, f_ext, t)
        states, _ = self._roll(self.models, ctrl, self.p.n_physics)
        self.state = states[:, -1].copy()   # the buffer is reused by the next call
        self._x = self._R = None
        if self.p.record:
            self.p.recorded.append(self.state[0].copy())
        self.k += 1
        self.t = t + self.p.dt_inner
        self.p.physics_steps += self.B * self.p.n_physics
        return self.x


def render_strip(plant: ScenePlant, path: str | Path, n_frames: int = 6, width: int = 320,
                 height: int = 240) -> None:
    """Offscreen render (set ``MUJOCO_GL=egl`` for headless machines) of ``n_frames`` evenly
    spaced states of the recorded rollout 0 (``plant.record = True`` during a run) from the
    ``side`` camera, side by side in one PNG at ``path``."""
    from PIL import Image

    if len(plant.recorded) < 2:
        raise MetacalError("nothing recorded to render (set plant.record before the run)")
    model = plant.compile(0.0, drag=False)
    data = mujoco.MjData(model)
    full = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
    n_state = mujoco.mj_stateSize(model, full)
    frames = []
    with mujoco.Renderer(model, height, width) as renderer:
        for i in np.linspace(0, len(plant.recorded) - 1, n_frames).round().astype(int):
            st = plant.recorded[i]
            # the render model has no rotor activations: copy time, qpos and qvel
            s = np.zeros(n_state)
            n = 1 + model.nq + model.nv
            s[:n] = st[:n]
            mujoco.mj_setState(model, data, s, full)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera="side")
            frames.append(renderer.render().copy())
    Image.fromarray(np.concatenate(frames, axis=1)).save(path)
