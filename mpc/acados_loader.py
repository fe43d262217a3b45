"""acados model and optimal-control problem of the metacal quadrotor (``metacal export acados``).

This file is copied next to the exported data as ``acados_model.py`` and runs in the Python
that has ``acados_template`` (and the CasADi it vendors); it imports neither metacal nor
``acados_template`` at module level. The expressions come from the version-neutral graph files
of :mod:`metacal.mpc.export` (``*.graph.json``: the instruction list of a CasADi SX Function,
replayed here by :func:`load_graph` with plain CasADi operations, so any CasADi 3.x rebuilds
them; no code is executed from the data):

- ``dynamics.graph.json``: ``f(x (13), u (4), p) -> x_dot (13)`` (continuous nominal model);
- ``discrete.graph.json``: ``F(x, u, p) -> x_next`` (metacal's own RK4 step of the MPC
  period with the quaternion renormalized, the map the metacal MPC predicts with);
- ``stage_residual.graph.json``: ``r(x, u, p_ocp) -> (16)``, ``terminal_residual.graph.json``:
  ``r_N(x, p_ocp) -> (12)``, the residuals of :mod:`metacal.mpc.ocp`;
- ``ocp.json``: horizon, step, weights ``W`` (16), terminal weight ``P`` (12, 12), thrust
  bounds, parameter sizes.

The OCP parameter per stage is ``p_ocp = [p (n_p), ref (14)]``: the dynamics parameter of
``model.json`` (the disturbance) then the reference ``[p, v, a, j, yaw, yaw_rate]`` at the
node. :func:`model` gives the ``AcadosModel`` with parameter ``p`` alone (as before),
:func:`ocp` the whole problem with parameter ``p_ocp``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

HERE = Path(__file__).resolve().parent


_OPS = {
    "add": lambda a, b: a + b, "sub": lambda a, b: a - b, "mul": lambda a, b: a * b,
    "div": lambda a, b: a / b, "neg": lambda a: -a, "exp": ca.exp, "log": ca.log,
    "pow": lambda a, b: a ** b, "constpow": lambda a, b: a ** b, "sqrt": ca.sqrt,
    "sq": lambda a: a * a, "twice": lambda a: 2 * a, "sin": ca.sin, "cos": ca.cos,
    "tan": ca.tan, "asin": ca.asin, "acos": ca.acos, "atan": ca.atan,
    "lt": lambda a, b: a < b, "le": lambda a, b: a <= b, "eq": lambda a, b: a == b,
    "ne": lambda a, b: a != b, "not": ca.logic_not, "and": ca.logic_and, "or": ca.logic_or,
    "floor": ca.floor, "ceil": ca.ceil, "fmod": ca.fmod, "fabs": ca.fabs,
    "sign": ca.sign, "copysign": ca.copysign,
    "if_else_zero": lambda c, a: ca.if_else(c, a, 0), "erf": ca.erf,
    "fmin": ca.fmin, "fmax": ca.fmax, "inv": lambda a: 1 / a,
    "sinh": ca.sinh, "cosh": ca.cosh, "tanh": ca.tanh, "asinh": ca.asinh, "acosh": ca.acosh,
    "atanh": ca.atanh, "atan2": ca.atan2, "assign": lambda a: a,
}
"""Operations a graph may use (the CasADi operation names, lower case)."""


def load_graph(path: str | Path) -> ca.Function:
    """The CasADi Function of one ``*.graph.json`` file (SX, dense inputs and outputs)."""
    g = json.loads(Path(path).read_text())
    if g.get("format") != "metacal-sx-graph" or g.get("version") != 1:
        raise ValueError(f"{path}: not a metacal SX graph (version 1)")
    ins = [ca.SX.sym(a["name"], a["nrow"], a["ncol"]) for a in g["inputs"]]
    in_nz = [ca.vec(a).nz for a in ins]
    out_nz = [[ca.SX(0)] * (o["nrow"] * o["ncol"]) for o in g["outputs"]]
    work = [None] * g["n_work"]
    for op, out, args, const in g["code"]:
        if op == "input":
            work[out[0]] = in_nz[args[0]][args[1]]
        elif op == "output":
            out_nz[out[0]][out[1]] = work[args[0]]
        elif op == "const":
            work[out[0]] = ca.SX(const)
        elif op in _OPS:
            work[out[0]] = _OPS[op](*[work[a] for a in args])
        else:
            raise ValueError(f"{path}: unknown operation {op!r}")
    outs = [ca.reshape(ca.vertcat(*nz), o["nrow"], o["ncol"])
            for nz, o in zip(out_nz, g["outputs"])]
    return ca.Function(g["name"], ins, outs, [a["name"] for a in g["inputs"]],
                       [o["name"] for o in g["outputs"]])


def dynamics() -> ca.Function:
    """f(x, u, p) -> x_dot."""
    return load_graph(HERE / "dynamics.graph.json")


def problem() -> dict:
    """The contents of ``ocp.json`` (horizon, step, weights, bounds, sizes)."""
    return json.loads((HERE / "ocp.json").read_text())


def model() -> Any:
    """``AcadosModel`` of the continuous nominal dynamics with parameter ``p``."""
    from acados_template import AcadosModel

    f = dynamics()
    m = AcadosModel()
    m.name = "metacal_quadrotor"
    m.x = ca.SX.sym("x", 13)
    m.u = ca.SX.sym("u", 4)
    m.p = ca.SX.sym("p", f.numel_in(2))
    m.xdot = ca.SX.sym("xdot", 13)
    m.f_expl_expr = f(m.x, m.u, m.p)
    m.f_impl_expr = m.xdot - m.f_expl_expr
    return m


def ocp(qp_solver: str = "PARTIAL_CONDENSING_HPIPM", cond_N: int | None = None,
        integrator: str = "ERK", name: str = "metacal_mpc") -> Any:
    """``AcadosOcp`` of metacal's MPC problem: multiple shooting over ``N`` steps of ``dt``,
    nonlinear least squares ``0.5 |r_k|^2_W`` per stage and ``0.5 |r_N|^2_P`` at the end,
    thrust bounds, SQP_RTI with the Gauss-Newton Hessian.

    acados multiplies each stage cost by the step length, so the stage weight given to it is
    ``W / dt`` (the same cost as metacal's). ``integrator``: ``"ERK"`` (acados' RK4, one
    step, 4 stages, on ``f``; it does not renormalize the quaternion) or ``"DISCRETE"``
    (metacal's own discrete map ``F``, the identical prediction). ``qp_solver`` and
    ``cond_N`` (partial condensing horizon; default ``N``) are acados options."""
    from acados_template import AcadosOcp

    pb = problem()
    N, dt, n_p = pb["N"], pb["dt"], pb["n_p"]
    f, r, rN = (load_graph(HERE / f"{n}.graph.json")
                for n in ("dynamics", "stage_residual", "terminal_residual"))
    o = AcadosOcp()
    m = o.model
    m.name = name
    m.x, m.u = ca.SX.sym("x", 13), ca.SX.sym("u", 4)
    m.p = ca.SX.sym("p", n_p + 14)
    m.xdot = ca.SX.sym("xdot", 13)
    if integrator == "DISCRETE":
        m.disc_dyn_expr = load_graph(HERE / "discrete.graph.json")(m.x, m.u, m.p[:n_p])
    elif integrator == "ERK":
        m.f_expl_expr = f(m.x, m.u, m.p[:n_p])
        m.f_impl_expr = m.xdot - m.f_expl_expr
    else:
        raise ValueError(f"integrator must be ERK or DISCRETE, got {integrator!r}")
    m.cost_y_expr = r(m.x, m.u, m.p)
    m.cost_y_expr_e = rN(m.x, m.p)
    o.dims.N = N
    o.cost.cost_type = o.cost.cost_type_e = "NONLINEAR_LS"
    o.cost.W = np.diag(np.asarray(pb["W"], dtype=float)) / dt
    o.cost.W_e = np.asarray(pb["P"], dtype=float)
    o.cost.yref, o.cost.yref_e = np.zeros(len(pb["W"])), np.zeros(len(pb["P"]))
    o.constraints.idxbu = np.arange(4)
    o.constraints.lbu = np.full(4, pb["thrust_min"])
    o.constraints.ubu = np.full(4, pb["thrust_max"])
    o.constraints.x0 = np.asarray(pb["x_hover"], dtype=float)
    o.parameter_values = np.zeros(n_p + 14)
    s = o.solver_options
    s.tf = N * dt
    s.integrator_type = integrator
    if integrator == "ERK":
        s.sim_method_num_stages, s.sim_method_num_steps = 4, 1
    s.nlp_solver_type = "SQP_RTI"
    s.hessian_approx = "GAUSS_NEWTON"
    s.qp_solver = qp_solver
    if cond_N is not None:
        s.qp_solver_cond_N = int(cond_N)
    return o
