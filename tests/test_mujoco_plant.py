"""The MuJoCo plant (sim/mujoco_plant.py) against the CasADi plant (build_plant_step)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

import mujoco  # noqa: E402

from metacal.cli import main as cli_main  # noqa: E402
from metacal.mpc.dfbc import DFBC  # noqa: E402
from metacal.sim import scenarios  # noqa: E402
from metacal.sim.disturbances import PlantMismatch  # noqa: E402
from metacal.sim.mujoco_plant import MujocoPlant, build_mjcf  # noqa: E402
from metacal.sim.runner import PlantSim, RunConfig, run_closed_loop  # noqa: E402
from metacal.symbolic import quadrotor as quad  # noqa: E402
from metacal.symbolic import rotations as rot  # noqa: E402
from metacal.symbolic.params import GRAVITY, preset  # noqa: E402

P = preset("paper")
DT = 0.005
S = quad.STATE


@pytest.fixture(scope="module")
def plants():
    return MujocoPlant(P, DT), PlantSim(P, DT)


def attitude_error(q1, q2):
    """Rotation angle between unit quaternions (..., 4), rad (atan2 form: exact near 0)."""
    dq = rot.quat_multiply(rot.quat_conjugate(q1), q2)
    return 2.0 * np.arctan2(np.linalg.norm(dq[..., 1:], axis=-1), np.abs(dq[..., 0]))


def roll_out(plant, x0, u, f_ext, mm, n):
    xs, x = [x0], x0
    for _ in range(n):
        x, _, _ = plant(x, u, f_ext, mm)
        xs.append(x)
    return np.stack(xs, axis=1)


def random_states(rng, B):
    x = np.zeros((B, quad.NX))
    x[:, S.p] = rng.normal(size=(B, 3))
    x[:, S.v] = 2.0 * rng.normal(size=(B, 3))
    q = rng.normal(size=(B, 4))
    x[:, S.q] = q / np.linalg.norm(q, axis=1, keepdims=True)
    x[:, S.omega] = 3.0 * rng.normal(size=(B, 3))
    return x


def test_mjcf_compiles_with_rk4_and_rotor_sites():
    m = mujoco.MjModel.from_xml_string(build_mjcf(P, DT))
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert m.opt.timestep == DT
    np.testing.assert_allclose(m.opt.gravity, [0, 0, -GRAVITY])
    r = quad.rotor_positions(P)
    for i in range(4):
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"rotor{i}")
        np.testing.assert_allclose(m.site_pos[sid], [r[i, 0], r[i, 1], 0.0], atol=1e-15)


def test_free_fall_matches_casadi_and_closed_form(plants):
    mj, ca_plant = plants
    x0 = quad.hover_state((0.0, 0.0, 2.0), yaw=0.3)[None].repeat(2, axis=0)
    x0[1, S.q] = rot.quaternion_wxyz_from_euler_zyx(0.4, -0.2, 1.0)
    x0[1, S.v] = (0.5, -0.3, 1.0)
    mm = PlantMismatch.nominal(P, 2)
    u, f = np.zeros((2, 4)), np.zeros((2, 3))
    n = 200
    a, c = roll_out(mj, x0, u, f, mm, n), roll_out(ca_plant, x0, u, f, mm, n)
    np.testing.assert_allclose(a, c, atol=1e-9)
    t = n * DT
    expect = x0[:, S.p] + x0[:, S.v] * t + 0.5 * quad.GRAVITY_W * t**2
    np.testing.assert_allclose(a[:, -1, S.p], expect, atol=1e-9)
    np.testing.assert_allclose(a[:, -1, S.q], x0[:, S.q], atol=1e-12)


def test_hover_matches_casadi(plants):
    mj, ca_plant = plants
    x0 = quad.hover_state((1.0, -2.0, 1.5), yaw=-0.7)[None]
    mm = PlantMismatch.nominal(P)
    u = quad.hover_input(P)[None]
    a = roll_out(mj, x0, u, np.zeros((1, 3)), mm, 200)
    c = roll_out(ca_plant, x0, u, np.zeros((1, 3)), mm, 200)
    np.testing.assert_allclose(a, c, atol=1e-10)
    np.testing.assert_allclose(a[0, -1], x0[0], atol=1e-10)
    # nonzero hover disturbance under the paper mismatch is the same in both
    mm_p = PlantMismatch.paper(P)
    _, d_mj, acc_mj = mj(x0, u, np.zeros((1, 3)), mm_p)
    _, d_ca, acc_ca = ca_plant(x0, u, np.zeros((1, 3)), mm_p)
    np.testing.assert_allclose(d_mj, d_ca, atol=1e-12)
    np.testing.assert_allclose(acc_mj, acc_ca, atol=1e-12)


def test_one_step_random_states_per_rollout_parameters(plants):
    """Random attitudes, rates, inputs, forces and a different true plant per rollout: the
    body-frame angular velocity, the drag frame and the per-rollout mass/inertia all enter."""
    mj, ca_plant = plants
    rng = np.random.default_rng(0)
    B = 4
    x = random_states(rng, B)
    u = rng.uniform(0.5, 5.0, size=(B, 4))
    f = rng.normal(size=(B, 3))
    mm = PlantMismatch(rng.uniform(0.6, 1.4, B), rng.uniform(2e-3, 6e-3, (B, 3)),
                       rng.uniform(0.0, 1.0, (B, 3)))
    a, c = mj(x, u, f, mm), ca_plant(x, u, f, mm)
    for got, want in zip(a, c, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-8)
    # MuJoCo's own acceleration at the state equals the CasADi specific force + gravity
    for b, (m, d) in enumerate(mj.pairs(B)):
        mj.set_parameters(b, mm.mass[b], mm.inertia[b], mm.drag[b])
        mj.load((m, d), x[b], u[b], f[b])
        mujoco.mj_forward(m, d)
        R = rot.rotation_matrix_from_quaternion_wxyz(x[b, S.q])
        np.testing.assert_allclose(R.T @ (d.qacc[0:3] - quad.GRAVITY_W), c[2][b], atol=1e-9)


def test_torque_signs_per_rotor_match_mixer(plants):
    mj, _ = plants
    A = quad.mixer_matrix(P)
    m, d = mj.pairs(1)[0]
    mj.set_parameters(0, P.mass, P.inertia, P.drag)
    x = quad.hover_state(yaw=0.9)
    x[S.q] = rot.quaternion_wxyz_from_euler_zyx(0.3, -0.2, 0.9)
    R = rot.rotation_matrix_from_quaternion_wxyz(x[S.q])
    dyn = quad.build_dynamics(P)
    for i in range(4):
        u = np.zeros(4)
        u[i] = 1.0
        mj.load((m, d), x, u, np.zeros(3))
        mujoco.mj_forward(m, d)
        tau_b = np.array(P.inertia) * d.qacc[3:6]      # omega = 0: J omega_dot = tau
        force_w = P.mass * (d.qacc[0:3] - quad.GRAVITY_W)
        np.testing.assert_allclose(tau_b, A[1:, i], atol=1e-12)
        np.testing.assert_allclose(force_w, R[:, 2] * A[0, i], atol=1e-12)
        xdot = np.array(dyn(x, u, np.zeros(3))).ravel()
        np.testing.assert_allclose(d.qacc[3:6], xdot[S.omega], atol=1e-10)
        signs = np.sign(tau_b)
        expect = {0: (1, -1, 1), 1: (1, 1, -1), 2: (-1, 1, 1), 3: (-1, -1, -1)}[i]
        assert tuple(signs) == expect  # roll/pitch/yaw table of symbolic/quadrotor.py


def test_closed_loop_lemniscate_agrees(plants):
    mj, _ = plants
    sc = scenarios.build_scenario("lemniscate", P, "paper")
    cfg = RunConfig(duration=2.0)
    assert cfg.dt_inner == DT
    logs = {}
    for name, plant in (("mujoco", mj), ("casadi", None)):
        logs[name] = run_closed_loop(P, sc.trajectory, DFBC(P, cfg.dt_inner), x0=sc.x0,
                                     config=cfg, mismatch=sc.mismatch, force=sc.force,
                                     plant=plant)
    xa, xc = logs["mujoco"]["x_true"][0], logs["casadi"]["x_true"][0]
    dp = np.max(np.linalg.norm(xa[:, S.p] - xc[:, S.p], axis=1))
    dq = np.max(attitude_error(xa[:, S.q], xc[:, S.q]))
    assert dp < 1e-6, dp
    assert dq < 1e-6, dq
    np.testing.assert_allclose(logs["mujoco"]["d_true"], logs["casadi"]["d_true"], atol=1e-5)
    # the run really flew: it moved and the mismatch gave a sizeable disturbance
    assert np.ptp(xc[:, 0]) > 1.0
    assert np.max(np.abs(logs["casadi"]["d_true"])) > 1.0


def test_divergence_reported_as_nan(plants):
    mj, _ = plants
    x = quad.hover_state()[None]
    x[0, S.v] = np.nan
    x_next, _, _ = mj(x, quad.hover_input(P)[None], np.zeros((1, 3)), PlantMismatch.nominal(P))
    assert np.all(np.isnan(x_next))


def test_cli_simulate_plant_mujoco(tmp_path, capsys):
    metrics = {}
    for plant in ("mujoco", "casadi"):
        out = tmp_path / plant
        code = cli_main(["simulate", "--scenario", "lemniscate", "--duration", "1",
                         "--plant", plant, "--out", str(out)])
        assert code == 0 and "tracking RMSE" in capsys.readouterr().out
        metrics[plant] = json.loads((out / "metrics.json").read_text())
        assert metrics[plant]["config"]["plant"] == plant
    assert metrics["mujoco"]["tracking_rmse"] == pytest.approx(
        metrics["casadi"]["tracking_rmse"], abs=1e-8)


def test_motor_lag_step_response_in_mujoco_plant(plants):
    """The runner's exact motor lag in front of the MuJoCo plant: v_z(t) closed form."""
    from metacal.sim.runner import MotorLag

    mj, _ = plants
    tau, Tc = P.motor_tau, 3.0
    mm = PlantMismatch.nominal(P, 1, motors=True)
    lag = MotorLag(mm.tau, DT, np.zeros((1, 4)))
    x = quad.hover_state()[None]
    n = 2 * int(round(tau / DT))
    for _ in range(n):
        x, _, _ = mj(x, lag.step(np.full((1, 4), Tc)), np.zeros((1, 3)), mm)
    t = n * DT
    vz = 4 * Tc / P.mass * (t - tau * (1 - np.exp(-t / tau))) - GRAVITY * t
    assert x[0, 5] == pytest.approx(vz, abs=1e-9)
