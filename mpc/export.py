"""The nominal model in the forms other MPC stacks take (acados, do-mpc).

The exported dynamics are the continuous-time nominal model of
:func:`metacal.symbolic.quadrotor.build_dynamics` (the model the MPC predicts with): states
``x`` (13) ``[p (3) m, v (3) m/s, q (4) wxyz body->world, omega (3) rad/s body]`` (world ENU,
body FLU), inputs ``u`` (4) rotor thrusts N, and the disturbance as a parameter:

- without a representation: ``p = d`` (3) m/s^2 (world), e.g. the estimator's ``d_hat`` held
  over the horizon or one value per stage;
- with a representation: ``p = [z (n_z), theta (3k)]`` and ``d = Phi(z) theta`` (the learned
  features of the window ``z``, :mod:`metacal.symbolic.representation`, and the adapted
  coefficients).

:func:`acados_fields` gives the fields of an ``acados_template.AcadosModel`` as CasADi SX
objects (``x``, ``u``, ``p``, ``xdot``, ``f_expl_expr``, ``f_impl_expr = xdot - f``, ``name``);
:func:`dynamics_function` the same dynamics as one Function ``f(x, u, p) -> x_dot``, the form
that is saved for both tools (``casadi.Function.save``) and rebuilt by the loader scripts
:func:`loader_source` writes.

CasADi's own serialization is tied to its version (the CasADi that acados vendors cannot read
a file of a newer one), so the acados export is written as version-neutral graphs:
:func:`sx_graph` is the instruction list of an SX Function (operation names, work-register
indices, constants; plain JSON data, nothing executable), replayed with plain CasADi operations
by ``load_graph`` of the acados loader (:mod:`metacal.mpc.acados_loader`, copied next to the
data). :func:`ocp_functions` and :func:`ocp_problem` give the whole optimal-control problem of
:mod:`metacal.mpc.ocp` in that form (residuals, weights, LQR terminal weight, bounds), so
acados solves the same problem as metacal's MPC.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from metacal import MetacalError
from metacal.mpc.settings import NREF, NU, NX, MPCSettings
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.params import QuadParams

if TYPE_CHECKING:
    from metacal.symbolic.representation import Representation

TARGETS = ("acados", "do-mpc")


def dynamics_function(params: QuadParams, representation: Representation | None = None,
                      name: str = "metacal_quadrotor") -> ca.Function:
    """``f(x (13), u (4), p) -> x_dot (13)``: the nominal dynamics with the disturbance
    parameter ``p`` of the module docstring (3 entries, or ``n_z + 3k`` with a
    representation)."""
    f = quad.build_dynamics(params)
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    if representation is None:
        p = ca.SX.sym("d", 3)
        d = p
    else:
        n_z, n_theta = representation.n_z, representation.n_theta
        p = ca.SX.sym("p", n_z + n_theta)
        d = representation.predict(p[:n_z], p[n_z:])
    return ca.Function(name, [x, u, p], [f(x, u, d)], ["x", "u", "p"], ["x_dot"])


def _disturbance(p: ca.SX, representation: Representation | None) -> ca.SX:
    """d (3) m/s^2 from the dynamics parameter ``p`` of the module docstring."""
    if representation is None:
        return p[:3]
    n_z = representation.n_z
    return representation.predict(p[:n_z], p[n_z:n_z + representation.n_theta])


def ocp_functions(params: QuadParams, settings: MPCSettings,
                  representation: Representation | None = None) -> dict[str, ca.Function]:
    """The pieces of the MPC problem (:mod:`metacal.mpc.ocp`) as SX Functions, with the OCP
    parameter ``p_ocp = [p (n_p), ref (14)]`` per stage (``p`` the dynamics parameter):
    ``dynamics`` ``f(x, u, p)``, ``discrete`` ``F(x, u, p)`` (RK4 of ``settings.dt`` with the
    quaternion renormalized), ``stage_residual`` ``r(x, u, p_ocp)`` (16) and
    ``terminal_residual`` ``r_N(x, p_ocp)`` (12)."""
    from metacal.mpc.ocp import stage_residual

    f = dynamics_function(params, representation)
    n_p = f.numel_in(2)
    F = quad.build_discrete_dynamics(params, settings.dt)
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    p, p_ocp = ca.SX.sym("p", n_p), ca.SX.sym("p_ocp", n_p + NREF)
    ref, d = p_ocp[n_p:], _disturbance(p_ocp[:n_p], representation)
    return {
        "dynamics": ca.Function("dynamics", [x, u, p], [f(x, u, p)], ["x", "u", "p"],
                                ["x_dot"]),
        "discrete": ca.Function("discrete", [x, u, p],
                                [F(x, u, _disturbance(p, representation))], ["x", "u", "p"],
                                ["x_next"]),
        "stage_residual": ca.Function(
            "stage_residual", [x, u, p_ocp],
            [stage_residual(x, u, ref, d, params, terminal=False)], ["x", "u", "p_ocp"], ["r"]),
        "terminal_residual": ca.Function(
            "terminal_residual", [x, p_ocp],
            [stage_residual(x, u, ref, d, params, terminal=True)], ["x", "p_ocp"], ["r_N"]),
    }


def ocp_problem(params: QuadParams, settings: MPCSettings,
                representation: Representation | None = None) -> dict:
    """The numbers of the MPC problem (``ocp.json`` of the acados export): ``N``, ``dt`` s,
    ``W`` (16) the stage weights, ``P`` (12, 12) the terminal weight
    (:class:`metacal.mpc.ocp.OCP`), thrust bounds N, ``n_p``, ``x_hover`` (13)."""
    from metacal.mpc.ocp import OCP

    o = OCP(params, settings, None, None)
    n_p = 3 if representation is None else representation.n_z + representation.n_theta
    return {"N": settings.horizon, "dt": settings.dt,
            "W": settings.stage_weights.tolist(), "P": np.asarray(o.P_terminal).tolist(),
            "thrust_min": params.thrust_min, "thrust_max": params.thrust_max, "n_p": n_p,
            "x_hover": quad.hover_state().tolist(),
            "p_ocp": f"[p ({n_p}), ref (14): p, v, a, j, yaw, yaw_rate]"}


def sx_graph(fn: ca.Function) -> dict:
    """The version-neutral graph of ``fn`` (module docstring): inputs and outputs (names,
    shapes; all dense), the number of work registers and the instructions
    ``[operation, out, in, constant]``. An MX Function is expanded to SX first."""
    if not fn.is_a("SXFunction"):
        fn = fn.expand()
    ins = fn.sx_in()
    outs = [ca.densify(o) for o in fn.call(ins)]
    for i in range(fn.n_in()):
        if not fn.sparsity_in(i).is_dense():
            raise MetacalError(f"{fn.name()}: input {fn.name_in(i)} is sparse")
    g = ca.Function(fn.name(), ins, outs, fn.name_in(), fn.name_out())
    names = {getattr(ca, k): k[3:].lower() for k in dir(ca) if k.startswith("OP_")}
    code = []
    for k in range(g.n_instructions()):
        op = names[g.instruction_id(k)]
        const = float(g.instruction_constant(k)) if op == "const" else 0.0
        if not math.isfinite(const):
            raise MetacalError(f"{fn.name()}: non-finite constant in the expression graph")
        code.append([op, list(g.instruction_output(k)), list(g.instruction_input(k)), const])
    return {"format": "metacal-sx-graph", "version": 1, "name": g.name(),
            "inputs": [{"name": g.name_in(i), "nrow": g.size1_in(i), "ncol": g.size2_in(i)}
                       for i in range(g.n_in())],
            "outputs": [{"name": g.name_out(i), "nrow": g.size1_out(i), "ncol": g.size2_out(i)}
                        for i in range(g.n_out())],
            "n_work": g.sz_w(), "code": code}


def write_acados(out: Path, params: QuadParams, settings: MPCSettings,
                 representation: Representation | None = None) -> Path:
    """Write the acados export into the directory ``out`` (each file atomically): the graphs
    of :func:`ocp_functions` (``<name>.graph.json``), ``ocp.json`` (:func:`ocp_problem`) and
    the loader ``acados_model.py``; returns the loader's path."""
    from metacal.io import save_json, save_text

    out = Path(out)
    for name, fn in ocp_functions(params, settings, representation).items():
        save_json(out / f"{name}.graph.json", sx_graph(fn))
    save_json(out / "ocp.json", ocp_problem(params, settings, representation))
    loader = out / "acados_model.py"
    save_text(loader, loader_source("acados", dynamics_function(params, representation)))
    return loader


def acados_fields(params: QuadParams, representation: Representation | None = None,
                  name: str = "metacal_quadrotor") -> dict:
    """The ``AcadosModel`` fields (explicit and implicit forms) as CasADi SX objects."""
    f = dynamics_function(params, representation, name)
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    p = ca.SX.sym("p", f.numel_in(2))
    xdot = ca.SX.sym("xdot", NX)
    f_expl = f(x, u, p)
    return {"name": name, "x": x, "u": u, "p": p, "xdot": xdot, "f_expl_expr": f_expl,
            "f_impl_expr": xdot - f_expl}


_DO_MPC_LOADER = '''"""do-mpc model of the metacal quadrotor (written by ``metacal export do-mpc``).

``model()`` returns a set-up continuous ``do_mpc.model.Model`` with the state ``x`` (13),
the input ``u`` (4) rotor thrusts N and the time-varying parameter ``p`` ({n_p}: {p_doc})
from the CasADi Function saved beside this file.
"""

from pathlib import Path

import casadi as ca

HERE = Path(__file__).resolve().parent


def dynamics() -> ca.Function:
    """f(x, u, p) -> x_dot."""
    return ca.Function.load(str(HERE / "dynamics.casadi"))


def model():
    import do_mpc

    f = dynamics()
    m = do_mpc.model.Model("continuous", "SX")
    x = m.set_variable("_x", "x", shape=(13, 1))
    u = m.set_variable("_u", "u", shape=(4, 1))
    p = m.set_variable("_tvp", "p", shape=({n_p}, 1))
    m.set_rhs("x", f(x, u, p))
    m.setup()
    return m
'''


def loader_source(target: str, fn: ca.Function, representation: Representation | None = None
                  ) -> str:
    """Python source of the loader script for ``target`` (one of :data:`TARGETS`); the acados
    loader is :mod:`metacal.mpc.acados_loader` itself."""
    if target not in TARGETS:
        raise MetacalError(f"unknown export target {target!r}; choose from {', '.join(TARGETS)}")
    if target == "acados":
        return Path(__file__).with_name("acados_loader.py").read_text()
    n_p = fn.numel_in(2)
    p_doc = ("d, m/s^2 world" if representation is None else
             f"window z ({representation.n_z}) then theta ({representation.n_theta}), "
             "d = Phi(z) theta")
    return _DO_MPC_LOADER.format(n_p=n_p, p_doc=p_doc, name=fn.name())
