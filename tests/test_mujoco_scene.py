"""MuJoCo scenes (sim/mujoco_scene.py, sim/wind.py): physics checks with closed-form answers."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from metacal import MetacalError
from metacal.mpc.dfbc import DFBC
from metacal.sim import scenarios
from metacal.sim.disturbances import PlantMismatch
from metacal.sim.mujoco_scene import (
    AeroConfig,
    PayloadConfig,
    PushConfig,
    SceneConfig,
    ScenePlant,
    build_scene_mjcf,
)
from metacal.sim.runner import PlantSim, RunConfig, run_closed_loop
from metacal.sim.wind import DrydenTurbulence, Fan, WindField
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import GRAVITY, preset

P = preset("paper")
DT = 0.005


def _held(scene: SceneConfig, dt: float = DT):
    m = mujoco.MjModel.from_xml_string(build_scene_mjcf(P, dt, scene, free=False))
    return m, mujoco.MjData(m)


def test_payload_small_swing_period_with_vehicle_held():
    """Point mass on a massless cable: T = 2 pi sqrt(l / g) within 2 %."""
    length = 0.6
    m, d = _held(SceneConfig(payload=PayloadConfig(length=length, drag=0.0)))
    jnt = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "payload_ball")
    adr = m.jnt_qposadr[jnt]
    th0 = np.deg2rad(3.0)
    d.qpos[adr:adr + 4] = [np.cos(th0 / 2), np.sin(th0 / 2), 0.0, 0.0]   # about body x
    angle, times = [], []
    for _ in range(int(6.0 / DT)):
        mujoco.mj_step(m, d)
        angle.append(d.qpos[adr + 1])
        times.append(d.time)
    angle, times = np.array(angle), np.array(times)
    up = np.where((angle[:-1] < 0) & (angle[1:] >= 0))[0]
    t_cross = times[up] - angle[up + 1] * DT / (angle[up + 1] - angle[up])   # interpolate
    period = np.mean(np.diff(t_cross))
    assert period == pytest.approx(2 * np.pi * np.sqrt(length / GRAVITY), rel=0.02)


def _stepper(scene: SceneConfig, x0=None, mismatch=None, B=1):
    plant = ScenePlant(P, DT, scene)
    x0 = np.tile(quad.hover_state((0, 0, 1.0)), (B, 1)) if x0 is None else x0
    mm = mismatch or PlantMismatch.nominal(P, B)
    return plant, plant.start(x0, mm, np.arange(B), 100)


@pytest.mark.parametrize("yaw", [0.0, np.pi / 2])
def test_wind_drag_at_constant_airspeed_equals_coefficients(yaw):
    """Vehicle at rest (hover thrust) in a steady wind w: drag shell -c_i |v_rel| v_rel_b,i and
    rotor H-force -c_h v_rel (in-plane, hover rotor speed) in the nominal model's terms."""
    shell, c_h = (0.05, 0.08, 0.11), 0.2
    w = np.array([3.0, 0.0, -2.0])
    scene = SceneConfig(aero=AeroConfig(shell=shell, rotor_drag=c_h),
                        wind=WindField(mean=tuple(w)))
    x0 = quad.hover_state((0, 0, 1.0), yaw=yaw)[None]
    _, st = _stepper(scene, x0)
    d_true, _ = st.outputs(np.tile(quad.hover_input(P), (1, 1)), np.zeros((1, 3)))
    v_rel_b = rot.rotate(rot.quat_conjugate(x0[0, 6:10]), -w)
    f_b = -np.array(shell) * np.linalg.norm(w) * v_rel_b
    f_b[0:2] -= c_h * v_rel_b[0:2]
    expected = rot.rotate(x0[0, 6:10], f_b) / P.mass
    assert d_true[0] == pytest.approx(expected, abs=1e-9)
    assert abs(expected[0]) > 0.1 and abs(expected[2]) > 0.1


def test_contact_push_equals_commanded_force_in_steady_state():
    F = 2.0
    push = PushConfig(profile=lambda t: np.array([F]), direction=(-1.0, 0.0, 0.0))
    m, d = _held(SceneConfig(push=push))
    act = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "push")
    d.ctrl[act] = F
    for _ in range(int(3.0 / DT)):
        mujoco.mj_step(m, d)
    quad_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "quad")
    total = np.zeros(3)
    for i in range(d.ncon):
        c = d.contact[i]
        f6 = np.zeros(6)
        mujoco.mj_contactForce(m, d, i, f6)
        f_world = c.frame.reshape(3, 3).T @ f6[0:3]       # contact frame -> world
        # force on geom2's body from geom1's; orient it as the force on the vehicle
        sign = 1.0 if m.geom_bodyid[c.geom[1]] == quad_body else -1.0
        total += sign * f_world
    assert d.ncon >= 1
    assert total == pytest.approx([-F, 0.0, 0.0], abs=0.01 * F)


def test_scene_plant_without_effects_agrees_with_casadi_in_closed_loop():
    cfg = RunConfig(duration=1.0)
    sc = scenarios.build_scenario("lemniscate", P, "paper", 2)
    kw = dict(x0=sc.x0, config=cfg, mismatch=sc.mismatch, force=sc.force)
    a = run_closed_loop(P, sc.trajectory, DFBC(P, cfg.dt_inner), plant=PlantSim(P, DT), **kw)
    b = run_closed_loop(P, sc.trajectory, DFBC(P, cfg.dt_inner), plant=ScenePlant(P, DT), **kw)
    for key in ("x_true", "d_true", "accel"):
        assert np.abs(a[key] - b[key]).max() < 1e-8, key


def test_mujoco_motor_lag_time_constant():
    """filter rotors commanded 0 -> T_c: T(tau) = T_c (1 - e^-1) and the closed-form v_z."""
    tau, Tc = P.motor_tau, 3.0
    mm = PlantMismatch.nominal(P, 1, motors=True)
    plant, st = _stepper(SceneConfig(), mismatch=mm)
    st.state[:, st.o_act:st.o_act + 4] = 0.0
    n = int(round(tau / DT))
    for k in range(n):
        x = st.step(np.full((1, 4), Tc), np.zeros((1, 3)), k * DT)
    t = n * DT
    assert st.rotor_thrust(None) == pytest.approx(np.full((1, 4), Tc * (1 - np.exp(-1.0))),
                                                  rel=1e-3)
    vz = 4 * Tc / P.mass * (t - tau * (1 - np.exp(-t / tau))) - GRAVITY * t
    assert x[0, 5] == pytest.approx(vz, rel=1e-3)


def test_mass_change_mid_flight():
    dm = 0.1
    _, st = _stepper(SceneConfig(mass_change=dm, mass_change_time=0.01))
    u = np.tile(quad.hover_input(P), (1, 1))
    d0, _ = st.outputs(u, np.zeros((1, 3)))
    for k in range(4):
        st.step(u, np.zeros((1, 3)), k * DT)
    d1, _ = st.outputs(u, np.zeros((1, 3)))
    T = 4 * P.hover_thrust
    assert d0[0, 2] == pytest.approx(0.0, abs=1e-9)
    assert d1[0, 2] == pytest.approx(T / (P.mass + dm) - T / P.mass, abs=1e-9)


def test_dryden_turbulence_unit_variance_and_correlation():
    tb = DrydenTurbulence(sigma0=1.0, length=2.0, airspeed=4.0)
    dt, lag = 0.005, 20
    n = tb.unit_noise(np.arange(300), 400, dt)          # (T, B, 3)
    assert np.var(n[-1]) == pytest.approx(1.0, rel=0.1)
    rho = np.mean(n[-1] * n[-1 - lag]) / np.mean(n[-1] ** 2)
    assert rho == pytest.approx(np.exp(-4.0 * lag * dt / 2.0), abs=0.06)
    again = tb.unit_noise([7], 50, dt)
    assert np.array_equal(again[:, 0], n[:50, 7])         # seeded per rollout


def test_fan_jet_closed_form():
    fan = Fan(position=(0, 0, 0), direction=(1, 0, 0), speed=6.0, radius=0.3, core=0.5,
              spread=0.1)
    p = np.array([[2.0, 0.0, 0.0], [2.0, 0.4, 0.0], [-1.0, 0.0, 0.0]])
    v = fan.velocity(p)
    b = 0.3 + 0.1 * 2.0
    assert v[0] == pytest.approx([6.0 * 0.5 / 2.0, 0, 0])
    assert v[1] == pytest.approx([6.0 * 0.25 * np.exp(-(0.4 / b) ** 2), 0, 0])
    assert v[2] == pytest.approx([0, 0, 0])


def test_cli_simulate_scene_scenarios(tmp_path, capsys):
    import json

    from metacal.cli import main as cli_main

    out = tmp_path / "wind"
    assert cli_main(["simulate", "--plant", "mujoco", "--scenario", "wind", "--estimator", "do",
                     "--duration", "0.4", "--out", str(out)]) == 0
    res = json.loads((out / "metrics.json").read_text())
    assert res["config"]["plant"] == "mujoco" and res["config"]["scenario"] == "wind"
    assert cli_main(["simulate", "--scenario", "payload", "--out", str(tmp_path / "x")]) == 2
    assert "needs --plant mujoco" in capsys.readouterr().err


def test_paired_differences_closed_form():
    from scipy import stats

    from metacal.bench.scenarios import paired_differences

    do = [1.0, 2.0, 3.0]
    meta = [0.5, 1.5, 2.0]
    rows = {"do": {"estimation_rmse": {"mean": 2.0}, "estimation_rmse_seeds": do},
            "l1": {"estimation_rmse": {"mean": 2.5}, "estimation_rmse_seeds": [2.5] * 3},
            "meta-adapt": {"estimation_rmse": {"mean": 4 / 3}, "estimation_rmse_seeds": meta}}
    pr = paired_differences(rows)
    assert pr["baseline"] == "do"
    d = np.array(meta) - np.array(do)                  # [-0.5, -0.5, -1.0]
    half = stats.t.ppf(0.975, 2) * np.std(d, ddof=1) / np.sqrt(3)
    e = pr["meta-adapt"]["estimation_rmse"]
    assert e["mean_difference"] == pytest.approx(-2 / 3)
    assert e["ci95"] == pytest.approx([-2 / 3 - half, -2 / 3 + half])
    assert e["ratio_of_means"] == pytest.approx((4.0 / 3) / 2.0)
    assert pr["do"]["estimation_rmse"]["mean_difference"] == 0.0


@pytest.mark.slow
def test_cli_bench_scenarios_schema(tmp_path):
    import json

    from metacal.cli import main as cli_main

    out = tmp_path / "sc"
    assert cli_main(["bench", "scenarios", "--scenarios", "payload", "--seeds", "2",
                     "--tuning-seeds", "1", "--grid", "coarse", "--duration", "0.4",
                     "--methods", "none,hold,do", "--no-render", "--out", str(out)]) == 0
    res = json.loads((out / "payload" / "results.json").read_text())
    assert res["config"]["scenario"] == "payload" and res["config"]["plant"] == "mujoco"
    rows = res["methods"]
    assert set(rows) == {"none", "hold", "do"}
    # the none estimator's estimation error is the disturbance itself: its RMSE > 0 is the
    # payload weight (about m_p g / (m + m_p) on z at least at the start)
    assert rows["none"]["estimation_rmse"]["mean"] > 0.5
    assert res["paired"]["baseline"] == "do"
    d = np.array(rows["hold"]["estimation_rmse_seeds"]) - np.array(
        rows["do"]["estimation_rmse_seeds"])
    assert res["paired"]["hold"]["estimation_rmse"]["mean_difference"] == pytest.approx(
        float(np.mean(d)))


def test_shared_model_and_per_rollout_models_agree():
    """Rollouts with equal parameters share one model; giving one rollout another mass
    (per-rollout models) leaves the others' runs unchanged, and a mass change mid-flight
    is applied once to the shared model (closed form as above, for every rollout)."""
    scene = SceneConfig(payload=PayloadConfig(), aero=AeroConfig(shell=(0.03, 0.03, 0.05)),
                        mass_change=0.1, mass_change_time=0.01)
    u = np.tile(quad.hover_input(P), (3, 1))
    f = np.zeros((3, 3))
    runs = []
    for masses in ((P.mass,) * 3, (P.mass, P.mass, 1.2 * P.mass)):
        mm = PlantMismatch.nominal(P, 3)
        mm = PlantMismatch(mass=np.array(masses), inertia=mm.inertia, drag=mm.drag)
        _, st = _stepper(scene, x0=np.tile(quad.hover_state((0, 0, 1.0)), (3, 1)),
                         mismatch=mm, B=3)
        assert (len(set(map(id, st.models))) == 1) == (masses[2] == P.mass)
        xs = [st.step(u + 0.1 * k, f, k * DT) for k in range(20)]
        runs.append((np.array(xs), st.outputs(u, f)[0]))
    (xa, da), (xb, db) = runs
    assert np.abs(xa[:, :2] - xb[:, :2]).max() < 1e-12
    assert np.abs(xa[:, 2] - xb[:, 2]).max() > 1e-4
    assert np.abs(da[:2] - db[:2]).max() < 1e-12
    T = 4 * P.hover_thrust
    _, st = _stepper(SceneConfig(mass_change=0.1, mass_change_time=0.01), B=2)
    for k in range(4):
        st.step(u[:2], f[:2], k * DT)
    d1, _ = st.outputs(u[:2], f[:2])
    assert d1[:, 2] == pytest.approx(np.full(2, T / (P.mass + 0.1) - T / P.mass), abs=1e-9)


def test_implicitfast_integrator_keeps_the_motor_time_constant():
    """implicitfast steps integrate the rotor lag exactly (filterexact): T(tau) = T_c (1 - 1/e)
    (a first-order Euler filter would miss it by ~4 % at 5 ms / 40 ms); unknown names fail."""
    tau, Tc = P.motor_tau, 3.0
    mm = PlantMismatch.nominal(P, 1, motors=True)
    plant = ScenePlant(P, DT, SceneConfig(), integrator="implicitfast")
    st = plant.start(np.tile(quad.hover_state((0, 0, 1.0)), (1, 1)), mm, np.arange(1), 100)
    st.state[:, st.o_act:st.o_act + 4] = 0.0
    for k in range(int(round(tau / DT))):
        st.step(np.full((1, 4), Tc), np.zeros((1, 3)), k * DT)
    assert st.rotor_thrust(None) == pytest.approx(np.full((1, 4), Tc * (1 - np.exp(-1.0))),
                                                  rel=1e-9)
    with pytest.raises(MetacalError, match="unknown integrator"):
        ScenePlant(P, DT, SceneConfig(), integrator="rk45")


def test_cli_bench_sim_mujoco_schema(tmp_path):
    """``bench sim --plant mujoco``: every plant on the same work (B rollouts x control steps
    x 4 inner steps), rates = steps / seconds, RK4 against implicitfast reported."""
    import json

    from metacal.cli import main

    assert main(["bench", "sim", "--plant", "mujoco", "--batch", "2", "--duration", "0.1",
                 "--repeat", "1", "--processes", "1", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "results.json").read_text())
    for scene in ("payload", "wind"):
        r = res[scene]
        assert set(r) == {"mujoco", "mujoco_implicitfast", "casadi",
                          "implicitfast_vs_rk4_max_position_m"}
        for label in ("mujoco", "mujoco_implicitfast", "casadi"):
            assert r[label]["physics_steps"] == 2 * 5 * 4
            assert r[label]["physics_steps_per_s"][0] == pytest.approx(
                40 / r[label]["seconds"][0])
        assert 0 < r["implicitfast_vs_rk4_max_position_m"] < 1e-3


def test_a_later_run_of_the_same_plant_reuses_its_rollout_models():
    """The plant keeps the models of its last batch structure: a second start with the same
    batch reuses them (parameters set anew), another batch size builds new ones."""
    plant, st1 = _stepper(SceneConfig(), B=2)
    x0 = np.tile(quad.hover_state((0, 0, 1.0)), (2, 1))
    st2 = plant.start(x0, PlantMismatch.nominal(P, 2), np.arange(2), 100)
    assert st2.unique == st1.unique and all(a is b for a, b in zip(st1.unique, st2.unique))
    st3 = plant.start(x0[:1], PlantMismatch.nominal(P, 1), np.arange(1), 100)
    assert not any(m is st1.unique[0] for m in st3.unique)
    stepping, zero = st3.unique                       # B = 1 (shared): one of each
    sensors_off = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    assert zero.opt.timestep == 0.0 and not zero.opt.disableflags & sensors_off
    assert stepping.opt.disableflags & sensors_off
