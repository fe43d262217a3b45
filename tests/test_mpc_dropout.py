"""NaN bursts in the measured state and in ``d_hat`` never abort an MPC loop: the step is
rejected and counted, answered by the shifted previous solution for ``max_shifted`` steps,
then by the fallback, and the MPC solves again once the inputs are finite -- in Python
(:class:`~metacal.mpc.rti.MPC`, :class:`~metacal.mpc.batch.BatchMPC` in the closed-loop
runner with the DFBC as fallback) and in the generated C step."""

import shutil

import numpy as np
import pytest

from metacal.mpc.batch import BatchMPC
from metacal.mpc.dfbc import DFBC
from metacal.mpc.rti import MPC
from metacal.mpc.settings import STATUS_FALLBACK, STATUS_OK, STATUS_SHIFTED, MPCSettings
from metacal.sim import trajectories as trj
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.scenarios import initial_states
from metacal.sim.sensors import Sensors
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.params import preset

P = preset("paper")
S = MPCSettings()
DT = 0.02
D = np.array([0.3, -0.2, 0.1])
BURST = slice(30, 45)                      # 15 control steps, 0.3 s


def _loop(step, steps=90, nan_state=False, nan_d=False):
    """Nominal plant on the lemniscate, d known; ``step(k, x_meas, ref, d) -> (u, status)``.
    Returns (u (steps, 4), status (steps,), position error (steps,) m)."""
    traj = trj.lemniscate()
    refs = BatchMPC(P, S, trajectory=traj)
    plant = quad.build_discrete_dynamics(P, DT)
    x = initial_states(traj)[0]
    us, sts, err = [], [], []
    for k in range(steps):
        ref = refs.horizon_reference(k * DT, traj)[0]
        xm, d = x.copy(), D.copy()
        if BURST.start <= k < BURST.stop:
            if nan_state:
                xm[0:3] = np.nan           # a position dropout
            if nan_d:
                d[:] = np.nan
        u, st = step(k, xm, ref, d)
        assert u.shape == (4,) and np.all(np.isfinite(u)), k
        us.append(u)
        sts.append(st)
        x = np.array(plant(x, u, D)).ravel()
        err.append(np.linalg.norm(x[0:3] - traj.evaluate(np.array([(k + 1) * DT])).p[0]))
    return np.array(us), np.array(sts), np.array(err)


def _python_step(mpc):
    def step(k, x, ref, d):
        r = mpc.step(x, ref, d, elapsed=DT)
        return r.u, r.status
    return step


@pytest.mark.parametrize("where", ["state", "d_hat"])
def test_python_mpc_rides_through_a_nan_burst(where):
    hover = quad.hover_input(P)
    mpc = MPC(P, S, fallback=lambda x, ref, d: hover)
    u, st, err = _loop(_python_step(mpc), nan_state=where == "state", nan_d=where == "d_hat")
    n = BURST.stop - BURST.start
    assert mpc.rejected == n
    assert np.all(st[:BURST.start] == STATUS_OK)
    expected = [STATUS_SHIFTED] * S.max_shifted + [STATUS_FALLBACK] * (n - S.max_shifted)
    np.testing.assert_array_equal(st[BURST], expected)
    np.testing.assert_allclose(u[BURST.start + S.max_shifted:BURST.stop], np.tile(hover, (
        n - S.max_shifted, 1)))
    assert np.all(st[BURST.stop:] == STATUS_OK)              # solves again at once
    assert err[:BURST.start].max() < 0.05
    assert err[-10:].max() < 0.05, err[-10:]                  # and tracks again


def test_nan_burst_in_the_closed_loop_runner_hands_over_to_the_dfbc():
    """The runner's MPC with the DFBC as hot standby: a position dropout in the measurement
    (what ``simulate --controller mpc`` feeds it) neither aborts nor diverges the run."""
    cfg = RunConfig(duration=1.6)
    traj = trj.lemniscate()

    class DropoutSensors(Sensors):
        def measure(self, t, x, acc_b):
            m = super().measure(t, x, acc_b)
            k = int(round(float(np.max(t)) / cfg.dt))
            if BURST.start <= k < BURST.stop:
                m.p[:] = np.nan
            return m

    def run(sensors):
        mpc = BatchMPC(P, S, trajectory=traj, fallback=DFBC(P, cfg.dt_inner))
        log = run_closed_loop(P, traj, mpc, x0=initial_states(traj)[:1], config=cfg,
                              sensors=sensors)
        return mpc, log
    mpc, log = run(DropoutSensors())
    clean_mpc, clean = run(Sensors())
    n = BURST.stop - BURST.start
    assert mpc.rejected[0] == n and clean_mpc.rejected[0] == 0
    assert mpc.fallback.rejected_outer[0] == n           # the DFBC held its command too
    assert np.all(np.isfinite(log["rotor_thrust"])) and np.all(np.isfinite(log["x_true"]))
    e = np.linalg.norm(log["x_true"][0, :, 0:3] - log["p_ref"][0], axis=1)
    e_clean = np.linalg.norm(clean["x_true"][0, :, 0:3] - clean["p_ref"][0], axis=1)
    assert e_clean.max() < 0.05
    assert e.max() < 0.05 and e[-10:].max() < 0.02       # measured 0.011 and 0.008 m
    assert mpc.status[0] == STATUS_OK                    # the MPC solves again


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
@pytest.mark.parametrize("where", ["state", "d_hat"])
def test_generated_c_step_refuses_a_nan_burst_and_recovers(where, tmp_path):
    """The C step returns 1 (outputs untouched) for every sample of the burst; the caller
    holds the last good solution, and the step succeeds and tracks again after it."""
    from metacal.clib import CFunction, build_shared, generate
    from metacal.symbolic.estimators import build_estimator

    generate(build_estimator("do", P, "imu"), P, tmp_path, mpc=S)
    fn = CFunction(build_shared(tmp_path, ("-O1",)), "metacal_do_mpc_step")
    cold = MPC(P, S)
    memo = {}

    def step(k, x, ref, d):
        if k == 0:
            cold.cold_start(x, ref, d)
            memo["X"], memo["U"], memo["u"] = cold.X.T, cold.U.T, cold.U[0]
        status, (u0, X, U) = fn(x, memo["X"], memo["U"], ref.stacked().T, d, float(k > 0))
        if status == 0:
            memo["X"], memo["U"], memo["u"] = X, U, u0.ravel()
        return memo["u"], status

    u, st, err = _loop(step, nan_state=where == "state", nan_d=where == "d_hat")
    assert np.all(st[BURST] == 1)
    assert np.all(st[:BURST.start] == 0) and np.all(st[BURST.stop:] == 0)
    assert err[-10:].max() < 0.05, err[-10:]
