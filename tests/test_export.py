"""``metacal export``: the exported model evaluates to the package's own dynamics."""

import importlib.util
import sys
import types

import casadi as ca
import numpy as np
import pytest

from metacal.cli import main as cli_main
from metacal.mpc import export
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import representation as rp
from metacal.symbolic.params import preset

P = preset("paper")
RNG = np.random.default_rng(3)


def _points(n_p, n=5):
    for _ in range(n):
        x = quad.hover_state(RNG.normal(size=3))
        x[quad.STATE.v] = RNG.normal(size=3)
        q = RNG.normal(size=4)
        x[quad.STATE.q] = q / np.linalg.norm(q)
        x[quad.STATE.omega] = RNG.normal(size=3)
        yield x, RNG.uniform(0.5, 5.0, size=4), RNG.normal(size=n_p)


def _load(path):
    spec = importlib.util.spec_from_file_location(f"_export_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_acados_fields_equal_the_nominal_dynamics():
    f = quad.build_dynamics(P)
    m = export.acados_fields(P)
    fe = ca.Function("fe", [m["x"], m["u"], m["p"]], [m["f_expl_expr"]])
    fi = ca.Function("fi", [m["x"], m["u"], m["p"], m["xdot"]], [m["f_impl_expr"]])
    assert m["x"].shape == (13, 1) and m["u"].shape == (4, 1) and m["p"].shape == (3, 1)
    for x, u, d in _points(3):
        xdot = np.array(f(x, u, d)).ravel()
        np.testing.assert_allclose(np.array(fe(x, u, d)).ravel(), xdot, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.array(fi(x, u, d, xdot)).ravel(), 0.0, atol=1e-12)
        assert np.max(np.abs(np.array(fi(x, u, d, np.zeros(13))))) > 1.0   # not trivially 0


def test_learned_disturbance_parameters_give_phi_theta():
    rep = rp.load_representation(rp.default_model_dir())
    fn = export.dynamics_function(P, rep)
    f = quad.build_dynamics(P)
    assert fn.numel_in(2) == rep.n_z + rep.n_theta
    for x, u, p in _points(rep.n_z + rep.n_theta):
        z, theta = p[:rep.n_z], p[rep.n_z:]
        d = rep.predict(z, theta)
        np.testing.assert_allclose(np.array(fn(x, u, p)).ravel(),
                                   np.array(f(x, u, d)).ravel(), rtol=1e-10, atol=1e-10)


def test_cli_acados_loader_builds_the_model_fields(tmp_path, monkeypatch):
    assert cli_main(["export", "acados", "--out", str(tmp_path)]) == 0
    fake = types.ModuleType("acados_template")       # acados is not on the package index

    class AcadosModel:
        pass

    fake.AcadosModel = AcadosModel
    monkeypatch.setitem(sys.modules, "acados_template", fake)
    m = _load(tmp_path / "acados_model.py").model()
    fe = ca.Function("fe", [m.x, m.u, m.p], [m.f_expl_expr])
    f = quad.build_dynamics(P)
    for x, u, d in _points(3):
        np.testing.assert_allclose(np.array(fe(x, u, d)).ravel(), np.array(f(x, u, d)).ravel(),
                                   rtol=1e-12, atol=1e-12)
    assert m.name == "metacal_quadrotor"


def test_cli_do_mpc_model_evaluates_to_our_dynamics(tmp_path):
    import do_mpc  # noqa: F401  (a dev dependency; users of the export install it)
    assert cli_main(["export", "do-mpc", "--out", str(tmp_path), "--vehicle", "paper"]) == 0
    m = _load(tmp_path / "do_mpc_model.py").model()
    rhs = ca.Function("rhs", [m.x.cat, m.u.cat, m.tvp.cat], [m._rhs.cat])
    f = quad.build_dynamics(P)
    for x, u, d in _points(3):
        np.testing.assert_allclose(np.array(rhs(x, u, d)).ravel(), np.array(f(x, u, d)).ravel(),
                                   rtol=1e-12, atol=1e-12)


def test_cli_export_bad_target_is_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main(["export", "simulink", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert not list(tmp_path.iterdir())


def test_acados_export_graphs_replay_to_the_mpc_problem(tmp_path):
    """The version-neutral graphs, replayed by the shipped loader with plain CasADi
    operations, evaluate to metacal's own problem pieces; ocp.json has its numbers."""
    import json

    from metacal.mpc.ocp import OCP, stage_residual
    from metacal.mpc.settings import MPCSettings

    settings = MPCSettings()
    export.write_acados(tmp_path, P, settings)
    am = _load(tmp_path / "acados_model.py")
    fns = export.ocp_functions(P, settings)
    F = quad.build_discrete_dynamics(P, settings.dt)
    f = quad.build_dynamics(P)
    x_, u_, r_ = ca.SX.sym("x", 13), ca.SX.sym("u", 4), ca.SX.sym("r", 14)
    d_ = ca.SX.sym("d", 3)
    res = ca.Function("res", [x_, u_, r_, d_],
                      [stage_residual(x_, u_, r_, d_, P, False),
                       stage_residual(x_, u_, r_, d_, P, True)])
    for x, u, d in _points(3):
        ref = RNG.normal(size=14)
        p_ocp = np.r_[d, ref]
        r, rN = (np.array(v).ravel() for v in res(x, u, ref, d))
        got = {n: am.load_graph(tmp_path / f"{n}.graph.json") for n in fns}
        np.testing.assert_allclose(np.array(got["stage_residual"](x, u, p_ocp)).ravel(), r,
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.array(got["terminal_residual"](x, p_ocp)).ravel(), rN,
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.array(got["discrete"](x, u, d)).ravel(),
                                   np.array(F(x, u, d)).ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.array(got["dynamics"](x, u, d)).ravel(),
                                   np.array(f(x, u, d)).ravel(), rtol=1e-12, atol=1e-12)
        assert np.max(np.abs(r)) > 0.1                       # a non-trivial point
    pb = json.loads((tmp_path / "ocp.json").read_text())
    assert pb["N"] == settings.horizon and pb["dt"] == settings.dt
    np.testing.assert_allclose(pb["W"], settings.stage_weights)
    np.testing.assert_allclose(pb["P"], OCP(P, settings, None, None).P_terminal)
    assert (pb["thrust_min"], pb["thrust_max"]) == (P.thrust_min, P.thrust_max)


def test_graph_loader_rejects_unknown_operations(tmp_path):
    import json

    from metacal.mpc.settings import MPCSettings

    export.write_acados(tmp_path, P, MPCSettings())
    g = json.loads((tmp_path / "dynamics.graph.json").read_text())
    g["code"][5][0] = "system"
    (tmp_path / "bad.graph.json").write_text(json.dumps(g))
    am = _load(tmp_path / "acados_model.py")
    with pytest.raises(ValueError, match="unknown operation 'system'"):
        am.load_graph(tmp_path / "bad.graph.json")
