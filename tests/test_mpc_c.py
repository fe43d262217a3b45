"""The MPC step of the generated C library against the Python MPC (same QP, same solver)."""

import numpy as np
import pytest

from metacal.mpc.batch import BatchMPC
from metacal.mpc.codegen import build_mpc_step
from metacal.mpc.rti import MPC
from metacal.mpc.settings import STATUS_OK, MPCSettings
from metacal.sim import trajectories as trj
from metacal.sim.scenarios import initial_states
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.codegen import compile_shared, generate_c
from metacal.symbolic.params import preset

P = preset("paper")
S = MPCSettings(qp_solver="qrqp")
DT = 0.02


@pytest.fixture(scope="module")
def c_step():
    fn = build_mpc_step(P, S, DT)
    lib = compile_shared(fn)
    if lib is None:
        pytest.skip("no C compiler (or METACAL_NO_COMPILE set)")
    return fn, lib


def _closed_loop(step_fn, steps=40):
    """Nominal plant on the lemniscate with d = [0.3, -0.2, 0.1] m/s^2 known to the MPC."""
    traj = trj.lemniscate()
    refs = BatchMPC(P, S, trajectory=traj)
    plant = quad.build_discrete_dynamics(P, DT)
    d = np.array([0.3, -0.2, 0.1])
    x = initial_states(traj)[0]
    us = []
    state = {}
    for k in range(steps):
        ref = refs.horizon_reference(k * DT, traj)[0]
        u = step_fn(k, x, ref, d, state)
        us.append(u)
        x = np.array(plant(x, u, d)).ravel()
    return np.array(us)


def test_c_mpc_closed_loop_matches_python(c_step):
    fn, lib = c_step
    py = MPC(P, S)

    def python_step(k, x, ref, d, state):
        r = py.step(x, ref, d, elapsed=DT)
        assert r.status == STATUS_OK
        return r.u

    cold = MPC(P, S)

    def c_step_fn(k, x, ref, d, state):
        if k == 0:
            cold.cold_start(x, ref, d)
            state["X"], state["U"] = cold.X.T, cold.U.T
        u0, X, U = lib(x, state["X"], state["U"], ref.stacked().T, d, float(k > 0))
        state["X"], state["U"] = np.array(X), np.array(U)
        return np.array(u0).ravel()

    u_py = _closed_loop(python_step)
    u_c = _closed_loop(c_step_fn)
    assert np.ptp(u_py) > 0.3                         # a loop that moves the rotors
    np.testing.assert_allclose(u_c, u_py, atol=1e-6)


def test_generated_c_has_no_heap(c_step, tmp_path):
    fn, _ = c_step
    src = generate_c([fn], tmp_path, "mpc_gen").read_text()
    assert "int mpc_step_work(" in src and "casadi_qrqp_" in src   # the QP solver inlined
    for call in ("malloc(", "calloc(", "realloc(", "free("):
        assert call not in src, call


def test_cli_codegen_adds_the_mpc_step(tmp_path, capsys):
    from metacal.cli import main as cli_main

    assert cli_main(["codegen", "--controller", "mpc", "--estimator", "do",
                     "--out", str(tmp_path)]) == 0
    header = (tmp_path / "metacal_gen.h").read_text()
    assert "int metacal_do_mpc_step(" in header and "int metacal_do_dfbc_outer(" in header
    assert "+ MPC" in capsys.readouterr().out
