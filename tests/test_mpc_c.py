"""The MPC step of the generated C library against the Python MPC (the same condensed QP,
both solved exactly: DAQP in Python, the library's box-QP solver in C)."""

import shutil

import numpy as np
import pytest

from metacal.clib import CFunction, build_shared, generate
from metacal.mpc.batch import BatchMPC
from metacal.mpc.rti import MPC
from metacal.mpc.settings import STATUS_OK, MPCSettings
from metacal.sim import trajectories as trj
from metacal.sim.scenarios import initial_states
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.params import preset

P = preset("paper")
S = MPCSettings()
DT = 0.02
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    out = tmp_path_factory.mktemp("mpc_lib")
    generate(build_estimator("do", P, "imu"), P, out, mpc=S)
    return out, build_shared(out, ("-O0", "-std=c99", "-Wall", "-Wextra", "-Werror"))


def _closed_loop(step_fn, traj, steps, d=(0.3, -0.2, 0.1)):
    """Nominal plant with d (m/s^2) known to the MPC; returns the commands (steps, 4)."""
    refs = BatchMPC(P, S, trajectory=traj)
    plant = quad.build_discrete_dynamics(P, DT)
    d = np.asarray(d, dtype=float)
    x = initial_states(traj)[0]
    us = []
    state = {}
    for k in range(steps):
        ref = refs.horizon_reference(k * DT, traj)[0]
        u = step_fn(k, x, ref, d, state)
        us.append(u)
        x = np.array(plant(x, u, d)).ravel()
    return np.array(us)


def _loops(lib, traj, steps, d=(0.3, -0.2, 0.1)):
    """The same closed loop driven by the Python MPC and by the C step."""
    py = MPC(P, S)

    def python_step(k, x, ref, d, state):
        r = py.step(x, ref, d, elapsed=DT)
        assert r.status == STATUS_OK
        return r.u

    fn = CFunction(lib[1], "metacal_do_mpc_step")
    cold = MPC(P, S)

    def c_step_fn(k, x, ref, d, state):
        if k == 0:
            cold.cold_start(x, ref, d)
            state["X"], state["U"] = cold.X.T, cold.U.T
        status, (u0, X, U) = fn(x, state["X"], state["U"], ref.stacked().T, d, float(k > 0))
        assert status == 0, f"C step failed at {k}"
        state["X"], state["U"] = X, U
        return u0.ravel()

    return _closed_loop(python_step, traj, steps, d), _closed_loop(c_step_fn, traj, steps, d)


def test_c_mpc_closed_loop_matches_python(lib):
    u_py, u_c = _loops(lib, trj.lemniscate(), 40)
    assert np.ptp(u_py) > 0.3                         # a loop that moves the rotors
    np.testing.assert_allclose(u_c, u_py, atol=1e-6)


def test_c_mpc_step_equals_python_step_with_thrust_limits_active(lib):
    """Along the Python loop on an aggressive circle (38.6 m/s^2 centripetal, beyond the
    thrust), every C step from the same previous solution gives the Python command: the box
    QP's active set is exercised (rotors at both limits)."""
    traj = trj.circle(radius=2.5, period=1.6)
    refs = BatchMPC(P, S, trajectory=traj)
    plant = quad.build_discrete_dynamics(P, DT)
    fn = CFunction(lib[1], "metacal_do_mpc_step")
    py = MPC(P, S)
    x = initial_states(traj)[0]
    u_py, u_c = [], []
    for k in range(30):
        ref = refs.horizon_reference(k * DT, traj)[0]
        if k > 0:
            status, (u0, _, _) = fn(x, py.X.T, py.U.T, ref.stacked().T, np.zeros(3), 1.0)
            assert status == 0
            u_c.append(u0.ravel())
        r = py.step(x, ref, np.zeros(3), elapsed=DT)
        assert r.status == STATUS_OK
        if k > 0:
            u_py.append(r.u)
        x = np.array(plant(x, r.u, np.zeros(3))).ravel()
    u_py, u_c = np.array(u_py), np.array(u_c)
    assert np.any(np.isclose(u_py, P.thrust_max)) and np.any(np.isclose(u_py, P.thrust_min))
    np.testing.assert_allclose(u_c, u_py, atol=1e-6)


def test_c_mpc_step_rejects_non_finite_input(lib):
    fn = CFunction(lib[1], "metacal_do_mpc_step")
    traj = trj.lemniscate()
    ref = BatchMPC(P, S, trajectory=traj).horizon_reference(0.0, traj)[0]
    x = initial_states(traj)[0]
    cold = MPC(P, S)
    cold.cold_start(x, ref, np.zeros(3))
    good = (x, cold.X.T, cold.U.T, ref.stacked().T, np.zeros(3), 0.0)
    assert fn(*good)[0] == 0
    bad = list(good)
    bad[0] = x.copy()
    bad[0][3] = np.nan
    assert fn(*bad)[0] == 1


def test_generated_c_has_no_heap(lib):
    src = (lib[0] / "metacal_gen.c").read_text()
    assert "int metacal_do_mpc_step(" in src and "metacal_do_boxqp(" in src
    for call in ("malloc(", "calloc(", "realloc(", "free("):
        assert call not in src, call


def test_cli_codegen_adds_the_mpc_step(tmp_path, capsys):
    from metacal.cli import main as cli_main

    assert cli_main(["codegen", "--controller", "mpc", "--estimator", "do",
                     "--out", str(tmp_path)]) == 0
    header = (tmp_path / "metacal_gen.h").read_text()
    assert "int metacal_do_mpc_step(" in header and "int metacal_do_dfbc_outer(" in header
    assert "+ MPC" in capsys.readouterr().out
