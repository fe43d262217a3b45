"""The single-precision C library (``casadi_real`` = ``float``) against the double build.

One library per precision with the estimator, the DFBC and the MPC step, compiled with the
host compiler (the float build with ``-Wdouble-promotion -Werror``: no double arithmetic left)
and called through :class:`metacal.clib.CFunction`. Closed loops on the lemniscate with a
constant external force, the estimator estimating it, driven entirely by C: estimator + MPC
and estimator + DFBC (outer loop at 50 Hz, inner at 200 Hz). Stated tolerances of the float
build against the double build: rotor thrusts within 2e-3 N at every step (the first, cold
MPC step included; measured 4.1e-4 N over 3 s), positions within 5e-5 m, disturbance
estimates within 1e-3 m/s^2: the thrust tolerance over the mass, 2.4e-3 m/s^2, bounds what
thrust differences feed into the measured disturbance (measured 2e-6 m and 9e-7 m/s^2 with
the former 8-feature default model; with the shipped 13-feature one and its carried gains
the MPC loop's estimates differ by up to 1.4e-4 m/s^2).
"""

import re
import shutil
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from metacal.clib import CFunction, build_shared, generate
from metacal.mpc.batch import BatchMPC
from metacal.mpc.rti import MPC
from metacal.mpc.settings import MPCSettings
from metacal.sim import trajectories as trj
from metacal.sim.scenarios import initial_states
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.params import preset

P = preset("paper")
S = MPCSettings()
DT, DT_INNER = 0.02, 0.005
F_EXT = np.array([0.25, -0.15, 0.1])      # N, world: what the estimator has to find
ESTIMATOR = "meta-adapt-fc"
PREFIX = "metacal_meta_adapt_fc_"
WARN = ("-std=c99", "-Wall", "-Wextra", "-Werror")

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.fixture(scope="module")
def libs(tmp_path_factory):
    est = build_estimator(ESTIMATOR, P, "imu")
    root = tmp_path_factory.mktemp("clib")

    def build(precision):
        out = root / precision
        generate(est, P, out, precision=precision, mpc=S)
        flags = ("-O0", *WARN) + (("-Wdouble-promotion",) if precision == "single" else ())
        return precision, build_shared(out, flags)
    with ThreadPoolExecutor(2) as pool:       # the two compilations side by side
        built = dict(pool.map(build, ("double", "single")))
    return est, built


def _loop(est, lib, precision, controller, steps):
    """Closed loop driven by the C library; returns (u (steps,4), p (steps,3), d_hat)."""
    fn = {n: CFunction(lib, PREFIX + n, precision)
          for n in ("step_checked", "mpc_step", "dfbc_outer", "dfbc_inner")}
    plant_outer = quad.build_plant_step(P, DT)
    plant_inner = quad.build_plant_step(P, DT_INNER)
    output = quad.build_plant_output(P)
    true = (F_EXT, P.mass, P.inertia, P.drag)
    traj = trj.lemniscate()
    refs = BatchMPC(P, S, trajectory=traj)
    x = initial_states(traj)[0]
    u = quad.hover_input(P)
    state = est.spec.x0
    cold = MPC(P, S)
    T, R_des, w_ff = P.mass * 9.81, np.eye(3), np.zeros(3)
    cs = np.zeros(6)
    us, ps, ds = [], [], []
    for k in range(steps):
        _, accel = (np.asarray(v).ravel() for v in output(x, u, *true))
        y = np.r_[x[0:13], accel]
        status, (state, d_hat) = fn["step_checked"](state, y, u, est.pvec[0], 1.0)
        assert status == 0
        d_hat = d_hat.ravel()
        ref = refs.horizon_reference(k * DT, traj)[0]
        if controller == "mpc":
            if k == 0:
                cold.cold_start(x, ref, d_hat)
                X, U = cold.X.T, cold.U.T
            status, (u0, X, U) = fn["mpc_step"](x, X, U, ref.stacked().T, d_hat, float(k > 0))
            assert status == 0, f"QP failed at step {k}"
            u = u0.ravel()
            x = np.asarray(plant_outer(x, u, *true)[0]).ravel()
        else:
            r = ref.stacked()[0]
            status, (T, R_des, w_ff, ok) = fn["dfbc_outer"](
                x, r[0:3], r[3:6], r[6:9], r[9:12], r[12], r[13], d_hat, T, R_des, w_ff)
            assert status == 0 and ok[0, 0] == 1
            for _ in range(round(DT / DT_INNER)):
                status, (u0, cs, _, ok) = fn["dfbc_inner"](x, T, R_des, w_ff, cs, u)
                assert status == 0 and ok[0, 0] == 1
                u = u0.ravel()
                x = np.asarray(plant_inner(x, u, *true)[0]).ravel()
        us.append(u)
        ps.append(x[0:3])
        ds.append(d_hat)
    return np.array(us), np.array(ps), np.array(ds)


@pytest.mark.parametrize("controller", ["mpc", "dfbc"])
def test_single_precision_closed_loop_matches_double(libs, controller):
    est, built = libs
    u_d, p_d, d_d = _loop(est, built["double"], "double", controller, 60)
    u_s, p_s, d_s = _loop(est, built["single"], "single", controller, 60)
    assert np.ptp(u_d) > 0.3                        # the rotors move
    assert np.linalg.norm(d_d[-1] - F_EXT / P.mass) < 0.1   # the force is estimated
    np.testing.assert_allclose(u_s, u_d, atol=2e-3)
    np.testing.assert_allclose(p_s, p_d, atol=5e-5)
    np.testing.assert_allclose(d_s, d_d, atol=1e-3)


def test_single_precision_source_is_float_throughout(libs, tmp_path):
    """The float build compiled (with -Wdouble-promotion -Werror in the fixture) and its
    source names no double type nor a double math function."""
    est, _ = libs
    generate(est, P, tmp_path, precision="single")
    src = (tmp_path / "metacal_gen.c").read_text()
    assert "#define casadi_real float" in src
    assert re.search(r"\bsqrtf\(", src)
    assert not re.search(r"\bdouble\b|\b(sqrt|fabs|fmin|fmax|tanh|exp|sin|cos)\(", src)
