"""Domain-randomized training data: batched DFBC closed-loop rollouts (docs/formats.md).

One call of :func:`generate` runs all rollouts of a preset as a single batch on
:func:`metacal.sim.runner.run_closed_loop` (compiled CasADi plant and controller):

- reference: random septic-spline trajectories through 2-4 waypoints in the box
  ``x, y in [-3, 3] m, z in [-2, 2] m``, 4-10 s, from and to rest (docs/paper.md section 5);
  rollouts of different lengths share the batch: the batch runs to the longest, and
  ``length[b]`` is the number of valid samples of rollout ``b`` (its trajectory's end);
- initial state: on the reference, perturbed uniformly by up to ``pos_perturb`` m,
  ``vel_perturb`` m/s, ``att_perturb_deg`` (each ZYX Euler angle) and ``rate_perturb`` rad/s;
- true plant per rollout (:class:`~metacal.sim.disturbances.PlantMismatch`): mass error
  uniform in ``+-mass_error`` (relative), inertia error ``+-inertia_error`` per axis, and with
  probability ``p_drag`` a drag ``-R D R^T v`` with ``D_ii`` uniform in ``[0, drag_max_i]`` 1/s;
- external force per rollout (N, world), the sum of
  a random Fourier series (constant plus sines at ``fourier_freqs`` Hz, amplitudes uniform in
  ``+-fourier_bounds``, docs/paper.md section 5), with probability ``p_payload`` a swinging
  payload (:class:`~metacal.sim.disturbances.PendulumForce`) and with probability ``p_gust``
  broadband gusts (:class:`~metacal.sim.disturbances.GustForce`);
- sensors: the benchmark sensor models (``imu`` track by default), noise seeded per rollout,
  plus the IMU realism settings ``gyro_bias_walk``, ``accel_bias_walk``, ``accel_vibration``,
  ``vibration_freq`` (:data:`metacal.sim.sensors.IMU_REALISM`, off by default).

Presets: ``meta-learn`` (500 rollouts; Fourier bounds [2, 2, 1, 0.5] N at 0.1, 0.25, 0.5 Hz)
and ``shifted`` (200 rollouts; larger *and* faster: [3, 3, 1.5, 0.75] N at 0.3, 0.9, 2 Hz, and
stronger, faster gusts), on the CasADi batch plant; ``payload`` and ``wind`` (200 rollouts
each) on the MuJoCo scenes of :mod:`metacal.sim.mujoco_scenarios` (``plant = "mujoco"``):
the same trajectories, mismatch and Fourier forces, with the payload body on its cable or
the fan/turbulence wind field, and motor lag, instead of the pendulum and gust force models.
The plant is recorded in ``config``. ``broad`` (1000 rollouts) is a mixture
(:mod:`metacal.sim.datamix`) whose constant force, frequency band and gusts reach those of
``shifted`` (Fourier bounds [3, 3, 1.5, 1, 0.75] N at 0.1, 0.3, 0.9, 2 Hz; gusts 0.2-1 N,
0.2-2 Hz; smaller amplitudes than ``shifted``'s at 0.3 and 0.9 Hz) on the batch plant with
the ``paper``,
``crazyflie`` and ``large`` vehicles (forces scaled by mass) and on both scenes with the
``paper`` vehicle, each on both sensing tracks: 10 components, 166 rollouts each on the IMU
track and 34 on the velocity track, a per-rollout ``mass`` and ``track = "mixed"``.

The measured disturbance (the label an estimator regresses on online) is stored as ``d_meas``:
IMU track ``d_meas_k = from_imu(q_k, accel_k, thrust_{k-1}, m)``, velocity track
``from_velocity(v_{k-1}, v_k, q_{k-1}, thrust_{k-1}, m, dt)`` (:mod:`metacal.symbolic.dmeas`),
where ``thrust_{k-1}`` (``thrust_prev[:, k]``) is the collective thrust applied over
``[t_{k-1}, t_k)`` (hover thrust before the first sample).

Dataset ``.npz`` (written atomically; ``B`` rollouts, ``T`` samples at ``dt``):

===============  ============  ================================================================
key              shape         content
===============  ============  ================================================================
format, version  ()            ``"metacal-dataset"``, :data:`DATASET_VERSION`
config           ()            JSON of the resolved :class:`DatagenConfig` (with the seed)
seed, dt, mass   ()            master seed; sample time s; nominal mass kg
track            ()            sensing track
t                (T,)          s
length           (B,)          valid samples per rollout (samples ``>= length[b]`` are padding)
p v omega        (B,T,3)       measured position m, velocity m/s (world), gyro rad/s (body)
q                (B,T,4)       measured attitude wxyz body->world
accel            (B,T,3)       measured specific force m/s^2 body (NaN on the velocity track)
thrust           (B,T)         collective thrust N applied over ``[t_k, t_{k+1})``
thrust_prev      (B,T)         collective thrust N applied over ``[t_{k-1}, t_k)``
rotor_thrust     (B,T,4)       mean rotor thrusts N over ``[t_k, t_{k+1})``
x_true           (B,T,13)      true state
d_true           (B,T,3)       true disturbance m/s^2 world at ``t_k``
d_meas           (B,T,3)       measured disturbance m/s^2 world at ``t_k`` (see above)
p_ref            (B,T,3)       reference position m
saturated        (B,T)         any rotor clipped during the period
plant_mass ...   (B,)/(B,3)    true mass, inertia, drag; payload mass; gust std (per rollout)
===============  ============  ================================================================
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.formats.dataset import DATASET_FORMAT, DATASET_VERSION, save_dataset
from metacal.sim import trajectories as tr
from metacal.sim.disturbances import (
    FourierForce,
    GridForce,
    GustForce,
    PendulumForce,
    PlantMismatch,
    SumForce,
)
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.scenarios import initial_states
from metacal.sim.sensors import IMU_REALISM, TRACKS, SensorConfig, Sensors
from metacal.symbolic import dmeas
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import QuadParams, preset

if TYPE_CHECKING:
    from metacal.sim.trajectories import Trajectory


@dataclass(frozen=True)
class DatagenConfig:
    """Resolved data-generation settings (units in the field comments)."""

    preset: str = "meta-learn"
    rollouts: int = 500
    seed: int = 0
    vehicle: str = "paper"
    track: str = "imu"
    dt: float = 0.02                                   # s
    inner_substeps: int = 4
    duration: tuple = (4.0, 10.0)                      # s, trajectory length range
    n_waypoints: tuple = (2, 4)
    box: tuple = ((-3.0, 3.0), (-3.0, 3.0), (-2.0, 2.0))  # m
    pos_perturb: float = 0.1                           # m
    vel_perturb: float = 0.5                           # m/s
    att_perturb_deg: float = 45.0                      # deg, per ZYX Euler angle
    rate_perturb: float = 5.0                          # rad/s
    fourier_bounds: tuple = (2.0, 2.0, 1.0, 0.5)       # N: constant, then one per frequency
    fourier_freqs: tuple = (0.1, 0.25, 0.5)            # Hz
    mass_error: float = 0.3                            # relative, uniform +-
    inertia_error: float = 0.2                         # relative, uniform +- per axis
    p_drag: float = 0.75                               # probability of drag
    drag_max: tuple = (0.6, 0.6, 0.2)                  # 1/s
    p_payload: float = 0.4
    payload_mass: tuple = (0.02, 0.15)                 # kg
    payload_length: tuple = (0.3, 1.0)                 # m
    payload_amp_deg: float = 25.0                      # deg
    payload_damping: tuple = (0.0, 0.1)
    p_gust: float = 0.5
    gust_std: tuple = (0.2, 0.6)                       # N
    gust_cutoff: tuple = (0.2, 1.0)                    # Hz
    plant: str = "casadi"                              # casadi | mujoco
    scene: str = ""                                    # MuJoCo scene (mujoco plant only)
    # a mixture (metacal.sim.datamix): "vehicle:scene:track" per component, scene "batch"
    # for the CasADi plant; empty for a single distribution
    mix: tuple = ()
    # IMU realism (metacal.sim.sensors.IMU_REALISM; off by default)
    gyro_bias_walk: float = 0.0                        # rad/s/sqrt(s)
    accel_bias_walk: float = 0.0                       # m/s^2/sqrt(s)
    accel_vibration: float = 0.0                       # m/s^2 RMS
    vibration_freq: float = 180.0                      # Hz

    def __post_init__(self):
        if self.mix:
            from metacal.sim.datamix import check_mix

            check_mix(self)
        elif self.track not in TRACKS:
            raise MetacalError(f"unknown sensing track {self.track!r}; choose from {TRACKS}")
        if self.plant not in ("casadi", "mujoco"):
            raise MetacalError(f"unknown plant {self.plant!r}; choose from casadi, mujoco")
        if (self.plant == "mujoco") != bool(self.scene):
            raise MetacalError(f"preset {self.preset!r} needs --plant "
                               f"{'mujoco' if self.scene else 'casadi'}")
        if int(self.rollouts) != self.rollouts or self.rollouts < 1:
            raise MetacalError(f"rollouts must be a positive integer, got {self.rollouts}")
        if len(self.fourier_bounds) != len(self.fourier_freqs) + 1:
            raise MetacalError("fourier_bounds needs one entry more than fourier_freqs")
        lo, hi = self.duration
        if not 0 < lo <= hi:
            raise MetacalError(f"duration range must satisfy 0 < lo <= hi, got {self.duration}")
        for name in ("p_drag", "p_payload", "p_gust"):
            if not 0 <= getattr(self, name) <= 1:
                raise MetacalError(f"{name} must be a probability")
        if not 0 <= self.mass_error < 1 or not 0 <= self.inertia_error < 1:
            raise MetacalError("mass_error and inertia_error must be in [0, 1)")
        self.sensor_config()   # validates the IMU settings

    def sensor_config(self) -> SensorConfig:
        """The sensors of the rollouts: the track and the IMU realism settings."""
        track = "imu" if self.mix else self.track   # a mixture: validates the IMU settings
        return SensorConfig(track=track, **{k: getattr(self, k) for k in IMU_REALISM})

    def to_dict(self) -> dict:
        """The configuration as a plain mapping (saved beside the data set)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> DatagenConfig:
        """Build from a mapping; unknown keys are rejected (:func:`metacal.config.from_mapping`)."""
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - fields)
        if unknown:
            raise MetacalError(f"unknown datagen config keys: {', '.join(unknown)}")
        clean = {k: (tuple(tuple(x) if isinstance(x, list) else x for x in v)
                     if isinstance(v, list) else v) for k, v in data.items()}
        return cls(**clean)


PRESETS: dict[str, dict] = {
    "meta-learn": {},
    "shifted": dict(rollouts=200, fourier_bounds=(3.0, 3.0, 1.5, 0.75),
                    fourier_freqs=(0.3, 0.9, 2.0), gust_std=(0.3, 1.0), gust_cutoff=(0.5, 2.0)),
    # MuJoCo scenes (metacal.sim.mujoco_scenarios): the payload is a body on a cable and the
    # wind a field acting through the aerodynamics, instead of the force models; motor lag on
    "payload": dict(rollouts=200, plant="mujoco", scene="payload", p_payload=0.0, p_gust=0.0),
    "wind": dict(rollouts=200, plant="mujoco", scene="wind", p_payload=0.0, p_gust=0.0),
    # broad randomization (metacal.sim.datamix): a constant force, frequency band and gusts
    # reaching meta-learn's and shifted's (lower amplitudes than shifted's at 0.3, 0.9 Hz), on
    # three vehicle sizes (forces scaled by mass) on the batch plant and on
    # both MuJoCo scenes (sized for the paper vehicle); each on both tracks, the velocity
    # track with a fifth of the IMU's weight
    "broad": dict(rollouts=1000, track="mixed", fourier_bounds=(3.0, 3.0, 1.5, 1.0, 0.75),
                  fourier_freqs=(0.1, 0.3, 0.9, 2.0), gust_std=(0.2, 1.0),
                  gust_cutoff=(0.2, 2.0), mix=tuple(
        f"{v}:{s}:{t}" for t in ("imu", "velocity:0.2")
        for v, s in (("paper", "batch"), ("crazyflie", "batch"), ("large", "batch"),
                     ("paper", "payload"), ("paper", "wind")))),
}


def preset_config(name: str, **overrides) -> DatagenConfig:
    """The preset ``name`` with ``overrides`` (None values ignored)."""
    if name not in PRESETS:
        raise MetacalError(f"unknown datagen preset {name!r}; choose from {', '.join(PRESETS)}")
    values = {"preset": name, **PRESETS[name]}
    values.update({k: v for k, v in overrides.items() if v is not None})
    return DatagenConfig(**values)


def _perturbed_initial_states(rng: np.random.Generator, traj: Trajectory,
                              cfg: DatagenConfig) -> np.ndarray:
    x0 = initial_states(traj)
    B = x0.shape[0]
    x0[:, 0:3] += rng.uniform(-1, 1, (B, 3)) * cfg.pos_perturb
    x0[:, 3:6] += rng.uniform(-1, 1, (B, 3)) * cfg.vel_perturb
    ang = np.deg2rad(cfg.att_perturb_deg) * rng.uniform(-1, 1, (B, 3))
    dq = rot.quaternion_wxyz_from_euler_zyx(ang[:, 0], ang[:, 1], ang[:, 2])
    x0[:, 6:10] = rot.quat_normalize(rot.quat_multiply(x0[:, 6:10], dq))
    x0[:, 10:13] += rng.uniform(-1, 1, (B, 3)) * cfg.rate_perturb
    return x0


def _randomize(rng: np.random.Generator, params: QuadParams, cfg: DatagenConfig, horizon: float
               ) -> tuple[PlantMismatch, GridForce, dict]:
    """Per-rollout plant mismatch and external force (module docstring)."""
    B = cfg.rollouts
    mass = params.mass * (1 + rng.uniform(-cfg.mass_error, cfg.mass_error, B))
    inertia = np.asarray(params.inertia) * (
        1 + rng.uniform(-cfg.inertia_error, cfg.inertia_error, (B, 3)))
    has_drag = rng.uniform(size=B) < cfg.p_drag
    drag = rng.uniform(0, 1, (B, 3)) * np.asarray(cfg.drag_max) * has_drag[:, None]
    mismatch = PlantMismatch(mass, inertia, drag)

    fourier = FourierForce.random(rng, B, cfg.fourier_bounds, cfg.fourier_freqs)
    has_payload = rng.uniform(size=B) < cfg.p_payload
    pendulum = PendulumForce(
        mass=rng.uniform(*cfg.payload_mass, B) * has_payload,
        length=rng.uniform(*cfg.payload_length, B),
        amp=np.deg2rad(cfg.payload_amp_deg) * rng.uniform(-1, 1, (B, 2)),
        phase=rng.uniform(0, 2 * np.pi, (B, 2)),
        damping=rng.uniform(*cfg.payload_damping, B))
    has_gust = rng.uniform(size=B) < cfg.p_gust
    gust = GustForce.random(rng, B, horizon + cfg.dt,
                            std=rng.uniform(*cfg.gust_std, B) * has_gust,
                            cutoff=rng.uniform(*cfg.gust_cutoff, B))
    extra = {"payload_mass": pendulum.mass, "gust_std": np.std(gust.grid, axis=(1, 2))}
    # tabulated at the plant's integration step: exact at every time the runner asks for
    force = GridForce.from_signal(SumForce(fourier, pendulum, gust), horizon + cfg.dt,
                                  cfg.dt / cfg.inner_substeps)
    return mismatch, force, extra


def generate(cfg: DatagenConfig,
             progress: Callable[[Iterable[int]], Iterable[int]] | None = None) -> dict:
    """Run the preset; returns the dataset dict (module docstring). Deterministic in
    ``cfg.seed``. A mixture (``cfg.mix``) runs its components one after the other
    (:func:`metacal.sim.datamix.generate_mix`)."""
    if cfg.mix:
        from metacal.sim.datamix import generate_mix

        return generate_mix(cfg, progress)
    params = preset(cfg.vehicle)
    rng = np.random.default_rng(cfg.seed)
    B = cfg.rollouts
    traj = tr.random_waypoint_trajectories(rng, B, n_waypoints=cfg.n_waypoints,
                                           duration=cfg.duration, box=cfg.box)
    horizon = float(traj.end_times.max())
    run_cfg = RunConfig(dt=cfg.dt, inner_substeps=cfg.inner_substeps, duration=horizon,
                        feedforward=False)
    T = run_cfg.n_steps
    x0 = _perturbed_initial_states(rng, traj, cfg)
    mismatch, force, extra = _randomize(rng, params, cfg, horizon)
    seeds = rng.integers(0, 2**31 - 1, B)
    from metacal.mpc.dfbc import DFBC

    plant = None  # the CasADi batch plant
    if cfg.plant == "mujoco":
        from metacal.sim.mujoco_scenarios import scene_config
        from metacal.sim.mujoco_scene import ScenePlant

        plant = ScenePlant(params, run_cfg.dt_inner,
                           scene_config(cfg.scene, params, seeds, horizon))
        mismatch = mismatch.with_motors(params.motor_tau)
    log = run_closed_loop(params, traj, DFBC(params, run_cfg.dt_inner), x0=x0, config=run_cfg,
                          mismatch=mismatch, force=force,
                          sensors=Sensors(cfg.sensor_config()), seeds=seeds,
                          progress=progress, plant=plant)
    thrust = log["thrust"]
    # the runner starts from the hover input: collective thrust of quad.hover_input
    hover_collective = float(quad.mixer_matrix(params)[0] @ quad.hover_input(params))
    thrust_prev = np.concatenate([np.full((B, 1), hover_collective), thrust[:, :-1]], axis=1)
    if cfg.track == "velocity":
        accel = np.full((B, T, 3), np.nan)
        d_meas = np.empty((B, T, 3))
        d_meas[:, 1:] = dmeas.from_velocity(log["v"][:, :-1], log["v"][:, 1:], log["q"][:, :-1],
                                            thrust[:, :-1], params, cfg.dt)
        d_meas[:, 0] = d_meas[:, 1]
    else:
        accel = log["accel"]
        d_meas = dmeas.from_imu(log["q"], accel, thrust_prev, params, log["v"])
    length = np.minimum(np.round(traj.end_times / cfg.dt).astype(int) + 1, T)
    return {
        "format": np.array(DATASET_FORMAT), "version": np.array(DATASET_VERSION),
        "config": np.array(json.dumps(cfg.to_dict())), "seed": np.array(cfg.seed),
        "dt": np.array(cfg.dt), "mass": np.array(params.mass), "track": np.array(cfg.track),
        "t": log.t, "length": length,
        "p": log["p"], "v": log["v"], "q": log["q"], "omega": log["omega"], "accel": accel,
        "thrust": thrust, "thrust_prev": thrust_prev, "rotor_thrust": log["rotor_thrust"],
        "x_true": log["x_true"], "d_true": log["d_true"], "d_meas": d_meas,
        "p_ref": log["p_ref"], "saturated": log["saturated"].astype(bool),
        "plant_mass": mismatch.mass, "plant_inertia": mismatch.inertia,
        "plant_drag": mismatch.drag, **extra,
    }


def run_datagen(cfg: DatagenConfig, out: str | Path,
                progress: Callable[[Iterable[int]], Iterable[int]] | None = None) -> dict:
    """Generate and write; returns timing figures ``{rollouts, steps, seconds, ...}``."""
    t0 = time.perf_counter()
    data = generate(cfg, progress=progress)
    t1 = time.perf_counter()
    save_dataset(out, data)
    t2 = time.perf_counter()
    return {"rollouts": cfg.rollouts, "steps": int(data["length"].sum()),
            "simulated_steps": int(data["length"].shape[0] * data["t"].shape[0]),
            "seconds": t1 - t0, "write_seconds": t2 - t1}


def shard_configs(cfg: DatagenConfig, n_shards: int) -> list[DatagenConfig]:
    """Split ``cfg`` into ``n_shards`` configs of about equal rollout counts, each with its
    own seed (shard 0 keeps ``cfg.seed``, shard k > 0 a seed derived from (seed, k)), so that
    :func:`merge_shards` of their datasets depends only on ``(cfg, n_shards)``, not on where
    the shards ran (``--backend``)."""
    if int(n_shards) != n_shards or not 1 <= n_shards <= cfg.rollouts:
        raise MetacalError(f"shards must be an integer in [1, rollouts], got {n_shards}")
    counts = np.full(n_shards, cfg.rollouts // n_shards)
    counts[:cfg.rollouts % n_shards] += 1
    seeds = [cfg.seed] + [int(np.random.SeedSequence([cfg.seed, k]).generate_state(1)[0])
                          for k in range(1, n_shards)]
    return [dataclasses.replace(cfg, rollouts=int(n), seed=s) for n, s in zip(counts, seeds)]


def merge_shards(cfg: DatagenConfig, parts: list[dict]) -> dict:
    """One dataset from the shard datasets of :func:`shard_configs` (rollouts concatenated in
    shard order, time padded to the longest shard by repeating the last sample: padding
    lies beyond every rollout's ``length``); ``config`` is ``cfg`` plus the shard seeds."""
    if len(parts) == 1:
        return parts[0]
    from metacal.sim.datamix import concat_rollouts

    out = concat_rollouts(parts)
    seeds = [int(p["seed"]) for p in parts]
    out["config"] = np.array(json.dumps({**cfg.to_dict(), "shards": len(parts),
                                         "shard_seeds": seeds}))
    return out


def run_sharded(cfg: DatagenConfig, out: str | Path, n_shards: int,
                mapper: Callable[[Callable, list], list]) -> dict:
    """:func:`run_datagen` with the rollouts in ``n_shards`` seeded shards run by
    ``mapper(fn, shards) -> results`` (local processes or Ray, chosen by the caller)."""
    t0 = time.perf_counter()
    parts = mapper(generate, shard_configs(cfg, n_shards))
    data = merge_shards(cfg, parts)
    t1 = time.perf_counter()
    save_dataset(out, data)
    return {"rollouts": cfg.rollouts, "steps": int(data["length"].sum()),
            "simulated_steps": int(sum(p["length"].shape[0] * p["t"].shape[0] for p in parts)),
            "seconds": t1 - t0, "write_seconds": time.perf_counter() - t1}
