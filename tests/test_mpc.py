import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from metacal import MetacalError
from metacal.mpc.batch import BatchMPC
from metacal.mpc.nlp import nlp_solver
from metacal.mpc.ocp import OCP, reduced_indices
from metacal.mpc.qp import QPBackend, make_qp
from metacal.mpc.rti import MPC
from metacal.mpc.settings import (
    QP_SOLVERS,
    STATUS_FALLBACK,
    STATUS_OK,
    STATUS_SHIFTED,
    HorizonReference,
    MPCSettings,
)
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import preset

P = preset("paper")
S = MPCSettings()
TIGHT = dict(qp_eps_abs=1e-8, qp_eps_rel=1e-8, qp_max_iter=20000, qp_polish=True)


def perturbed_hover(dp=(0.1, -0.05, 0.08), dv=(0.05, 0.02, -0.03), rpy=(0.03, -0.02, 0.05),
                    w=(0.1, -0.05, 0.02)):
    x = quad.hover_state()
    x[quad.STATE.p] += dp
    x[quad.STATE.v] += dv
    x[quad.STATE.q] = rot.quaternion_wxyz_from_euler_zyx(*rpy)
    x[quad.STATE.omega] += w
    return x


def linear_hover_model(dt):
    A, B, E = quad.linearize_hover(P, dt)
    xh, uh = quad.hover_state(), quad.hover_input(P)
    x, u, d = ca.SX.sym("x", 13), ca.SX.sym("u", 4), ca.SX.sym("d", 3)
    xn = xh + ca.mtimes(ca.DM(A), x - xh) + ca.mtimes(ca.DM(B), u - uh) + ca.mtimes(ca.DM(E), d)
    return ca.Function("linear_hover", [x, u, d], [xn])


def test_first_input_equals_discrete_lqr_on_linear_model():
    settings = S.replace(regularization=0.0, **TIGHT)
    mpc = MPC(P, settings, model=linear_hover_model(settings.dt))
    x0 = perturbed_hover()
    r = mpc.step(x0, HorizonReference.hover(settings.horizon + 1), np.zeros(3))
    assert r.status == STATUS_OK
    # independent LQR on the reduced state z = [p, v, q_xyz, omega]; e_R ~ 2 q_xyz at hover
    A, B, _ = quad.linearize_hover(P, settings.dt)
    idx = reduced_indices()
    Ar, Br = A[np.ix_(idx, idx)], B[idx]
    w = settings.stage_weights
    T = np.diag(np.r_[np.ones(6), 2 * np.ones(3), np.ones(3)])
    Q, R = T @ np.diag(w[:12]) @ T, np.diag(w[12:])
    Pare = scipy.linalg.solve_discrete_are(Ar, Br, Q, R)
    K = np.linalg.solve(R + Br.T @ Pare @ Br, Br.T @ Pare @ Ar)
    u_lqr = quad.hover_input(P) - K @ (x0 - quad.hover_state())[idx]
    assert np.max(np.abs(u_lqr - quad.hover_input(P))) > 0.05      # a non-trivial input
    np.testing.assert_allclose(r.u, u_lqr, atol=1e-6)


def test_thrust_limits_never_exceeded_on_aggressive_reference():
    mpc = MPC(P, S)
    plant = quad.build_discrete_dynamics(P, 0.02)
    x = quad.hover_state((0, 0, 1))
    ref = HorizonReference.hover(S.horizon + 1, (4.0, -4.0, 3.0), yaw=1.0)
    us = []
    for _ in range(60):
        r = mpc.step(x, ref, np.zeros(3), elapsed=0.02)
        us.append(r.u)
        x = np.array(plant(x, r.u, np.zeros(3))).ravel()
    us = np.array(us)
    assert np.all(us >= P.thrust_min - 1e-9) and np.all(us <= P.thrust_max + 1e-9)
    assert us.max() > P.thrust_max - 1e-3 and us.min() < P.thrust_min + 1e-3   # limits active


def test_repeated_rti_converges_to_ipopt_solution():
    mpc = MPC(P, S.replace(regularization=0.0, **TIGHT))
    x0 = perturbed_hover(dp=(0.6, -0.4, 0.3), rpy=(0.2, -0.15, 0.3))
    x0[quad.STATE.p] += (0, 0, 1)
    ref = HorizonReference.hover(S.horizon + 1, (0, 0, 1))
    d = np.array([0.5, -0.3, 0.2])
    U_ip, X_ip, st = mpc.solve_ipopt(x0, ref, d)
    assert st["success"]
    gaps = []
    for _ in range(20):
        mpc.iterate(x0, ref, d)
        gaps.append(np.max(np.abs(mpc.U - U_ip)))
    assert gaps[0] > 1e-2            # the first iterate is not yet the solution
    assert gaps[-1] < 1e-6, gaps   # Gauss-Newton converges linearly
    np.testing.assert_allclose(mpc.X, X_ip, atol=1e-6)


def _hover_under_disturbance(d_true, d_hat, seconds=5.0):
    mpc = MPC(P, S)
    plant = quad.build_discrete_dynamics(P, 0.02)
    target = np.array([0.0, 0.0, 1.0])
    x = quad.hover_state(target)
    ref = HorizonReference.hover(S.horizon + 1, target)
    errs = []
    for _ in range(int(seconds / 0.02)):
        r = mpc.step(x, ref, d_hat, elapsed=0.02)
        assert r.status == STATUS_OK
        x = np.array(plant(x, r.u, d_true)).ravel()
        errs.append(np.linalg.norm(x[quad.STATE.p] - target))
    return np.mean(errs[-50:])       # last second


def test_constant_disturbance_offset_vanishes_only_with_estimate():
    d = np.array([1.0, -0.8, 0.6])
    err_with = _hover_under_disturbance(d, d)
    err_without = _hover_under_disturbance(d, np.zeros(3))
    assert err_with < 2e-3, err_with
    assert err_without > 0.03, err_without


def test_failed_solve_triggers_shift_then_fallback():
    calls = []

    def fallback(x, ref, d):
        calls.append(1)
        return np.full(4, 1.234)

    ref = HorizonReference.hover(S.horizon + 1, (0, 0, 1))
    x = perturbed_hover(dp=(0.2, 0.1, 1.0))
    # no previous solution: straight to the fallback controller
    bad = MPC(P, S.replace(qp_max_iter=1), fallback=fallback)
    r = bad.step(x, ref, np.zeros(3))
    assert r.status == STATUS_FALLBACK and r.status_name == "fallback"
    np.testing.assert_allclose(r.u, 1.234)
    assert calls == [1]
    # a good solve, then failures: shifted previous solution, then the fallback
    mpc = MPC(P, S.replace(max_shifted=2, qp_solver="osqp"), fallback=fallback)
    good = mpc.step(x, ref, np.zeros(3))
    assert good.status == STATUS_OK
    U_prev = mpc.U.copy()
    mpc.qp._solver.update_settings(max_iter=1)
    r1 = mpc.step(x, ref, np.zeros(3))
    assert r1.status == STATUS_SHIFTED
    np.testing.assert_allclose(r1.u, U_prev[1])
    r2 = mpc.step(x, ref, np.zeros(3))
    r3 = mpc.step(x, ref, np.zeros(3))
    assert (r2.status, r3.status) == (STATUS_SHIFTED, STATUS_FALLBACK)
    assert len(calls) == 2


class _ConstantController:
    def reset(self, batch):
        self.batch = batch

    def outer(self, t, x, ref, d_hat):
        return np.full((x.shape[0], 4), 2.5)

    def inner(self, x, cmd):
        return cmd, np.zeros(x.shape[0], dtype=bool)


class _Hover:
    def evaluate(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        z = np.zeros((t.size, 3))
        p = z + [0.0, 0.0, 1.0]
        from types import SimpleNamespace
        return SimpleNamespace(p=p, v=z, a=z, j=z, s=z, yaw=np.zeros(t.size),
                               yaw_rate=np.zeros(t.size))


def test_batch_wrapper_runner_interface_and_fallback():
    x = np.stack([perturbed_hover(dp=(0.1, 0, 1.0)), perturbed_hover(dp=(-0.2, 0.1, 0.9))])
    c = BatchMPC(P, S, trajectory=_Hover(), batch=2)
    single = MPC(P, S)
    cmd = c.outer(0.0, x, None, np.zeros((2, 3)))
    u, sat = c.inner(x, cmd)
    assert u.shape == (2, 4) and sat.shape == (2,) and np.all(c.status == STATUS_OK)
    r = single.step(x[1], HorizonReference.hover(S.horizon + 1, (0, 0, 1)), np.zeros(3))
    np.testing.assert_allclose(u[1], r.u, atol=1e-9)
    failing = BatchMPC(P, S.replace(qp_max_iter=1), trajectory=_Hover(),
                       fallback=_ConstantController())
    failing.reset(2)
    u, _ = failing.inner(x, failing.outer(0.0, x, None, np.zeros((2, 3))))
    assert np.all(failing.status == STATUS_FALLBACK)
    np.testing.assert_allclose(u, 2.5)


def test_bad_input_raises_metacal_error():
    mpc = MPC(P, S)
    ref = HorizonReference.hover(S.horizon + 1)
    with pytest.raises(MetacalError):
        mpc.step(np.zeros(12), ref, np.zeros(3))
    with pytest.raises(MetacalError):
        mpc.step(quad.hover_state(), HorizonReference.hover(5), np.zeros(3))
    with pytest.raises(MetacalError):
        mpc.step(quad.hover_state(), ref, np.array([np.nan, 0, 0]))
    with pytest.raises(MetacalError):
        MPCSettings(horizon=0)
    with pytest.raises(MetacalError):
        MPCSettings.from_dict({"horizn": 10})
    with pytest.raises(MetacalError):
        MPCSettings(w_position=(1, -1, 1))


def _available(name):
    if name == "osqp":
        return True
    return ca.has_conic(name)


@pytest.mark.parametrize("name", [n for n in QP_SOLVERS if n != "osqp"])
def test_every_qp_solver_solves_the_same_qp(name):
    """Structure-exploiting and condensed solvers return the increments of the sparse QP
    (OSQP at tight tolerances) with input bounds active."""
    if not _available(name):
        pytest.skip(f"CasADi conic plugin {name} not in this build")
    mpc = MPC(P, S.replace(qp_solver="osqp", **TIGHT))
    plant = quad.build_discrete_dynamics(P, 0.02)
    x = quad.hover_state((0, 0, 1))
    ref = HorizonReference.hover(S.horizon + 1, (3.0, -3.0, 2.0), yaw=0.5)
    other = make_qp(mpc.problem, S.replace(qp_solver=name))
    assert isinstance(other, QPBackend) and other.name == name
    for _ in range(6):
        r = mpc.step(x, ref, np.array([0.3, -0.2, 0.1]), elapsed=0.02)
        x = np.array(plant(x, r.u, np.zeros(3))).ravel()
    z = mpc._z.copy()
    expected = make_qp(mpc.problem, S.replace(qp_solver="osqp", **TIGHT)).solve(z)
    got = other.solve(z)
    assert expected.ok and got.ok
    tr = mpc.problem
    o = 13 + 13 * (S.horizon + 1)                    # z = [x0, X, U, REF, d]
    U = z[o:o + 4 * S.horizon]                        # linearization inputs, stage-major
    du = got.dw[tr.iu].ravel()
    at_bound = np.isclose(U + du, P.thrust_max, atol=1e-6) | np.isclose(U + du, P.thrust_min,
                                                                      atol=1e-6)
    assert at_bound.sum() >= 4                              # the limits are active
    np.testing.assert_allclose(got.dw, expected.dw, atol=1e-5)


def test_tracking_scored_tuning_picks_the_best_tracker_and_survives_divergence():
    """tuning.tune(score="tracking") ranks by the control run's position RMSE (not by the
    estimation error), and a batch whose closed loop diverges is split so that only the
    divergent candidate scores infinite."""
    from metacal import MetacalError
    from metacal.bench import tuning

    cands = tuning.candidates("do")
    gains = [g for _, g in cands]
    last, best = len(cands) - 1, 1

    def run_batch(est, gains_list, seeds):
        i = np.array([gains.index(g) for g in gains_list], dtype=float)
        if last in i:
            raise MetacalError("closed loop diverged")
        ones = np.ones((len(i), 10, 3))
        return {"x_true": np.concatenate([np.abs(i - best)[:, None, None] * ones,
                                          np.zeros((len(i), 10, 10))], axis=2),
                "p_ref": 0 * ones, "d_hat": (1.0 / (i + 1))[:, None, None] * ones,
                "d_true": 0 * ones}      # the estimation error favours the last candidate

    res = tuning.tune("do", lambda m, g: _DummyEstimator(), run_batch, seeds=[0])
    assert res.best_values != cands[best][0]           # the estimation score: another one
    res = tuning.tune("do", lambda m, g: _DummyEstimator(), run_batch, seeds=[0],
                      score="tracking")
    assert res.best_values == cands[best][0] and res.score == "tracking"
    assert res.table[last]["score"] is None                     # diverged: infinite
    assert res.table[best]["score"] == 0.0 and res.table[0]["score"] == 1.0


class _DummyEstimator:
    pass


def test_fused_daqp_step_rejects_an_unconverged_solve():
    """With one active-set iteration DAQP cannot reach the optimum of a QP with active
    rotor limits: the fused step's optimality test (projected-gradient residual) rejects it
    and the fallback answers; with the default iteration limit the same step succeeds."""
    from metacal.mpc.batch import BatchMPC
    from metacal.mpc.settings import STATUS_FALLBACK
    from metacal.sim import trajectories as trj
    from metacal.sim.scenarios import initial_states

    traj = trj.circle(radius=2.5, period=1.6)
    x = initial_states(traj)[0]
    ref = BatchMPC(P, S, trajectory=traj).horizon_reference(0.0, traj)[0]
    for max_iter, status in ((1, STATUS_FALLBACK), (200, STATUS_OK)):
        mpc = MPC(P, S.replace(qp_solver="daqp", qp_max_iter=max_iter))
        assert mpc.step(x, ref, np.zeros(3)).status == status, max_iter


def test_the_ipopt_reference_is_built_once_per_ocp_and_kept_outside_it():
    mpc = MPC(P, S.replace(horizon=5))
    ocp = mpc.problem.ocp
    before = dict(vars(ocp))
    first = nlp_solver(ocp)
    assert nlp_solver(ocp) is first
    assert vars(ocp).keys() == before.keys()         # nothing written on the OCP
    other = OCP(P, S.replace(horizon=5), None, None)
    assert nlp_solver(other) is not first
