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
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca

from metacal import MetacalError
from metacal.mpc.settings import NU, NX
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


_ACADOS_LOADER = '''"""acados model of the metacal quadrotor (written by ``metacal export acados``).

``model()`` returns an ``acados_template.AcadosModel`` with states x (13), inputs u (4) rotor
thrusts N, parameters p ({n_p}: {p_doc}) and ``f_expl_expr`` / ``f_impl_expr`` from the
CasADi Function saved beside this file.
"""

from pathlib import Path

import casadi as ca

HERE = Path(__file__).resolve().parent


def dynamics() -> ca.Function:
    """f(x, u, p) -> x_dot."""
    return ca.Function.load(str(HERE / "dynamics.casadi"))


def model():
    from acados_template import AcadosModel

    f = dynamics()
    m = AcadosModel()
    m.name = "{name}"
    m.x = ca.SX.sym("x", 13)
    m.u = ca.SX.sym("u", 4)
    m.p = ca.SX.sym("p", {n_p})
    m.xdot = ca.SX.sym("xdot", 13)
    m.f_expl_expr = f(m.x, m.u, m.p)
    m.f_impl_expr = m.xdot - m.f_expl_expr
    return m
'''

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
    """Python source of the loader script for ``target`` (one of :data:`TARGETS`)."""
    if target not in TARGETS:
        raise MetacalError(f"unknown export target {target!r}; choose from {', '.join(TARGETS)}")
    n_p = fn.numel_in(2)
    p_doc = ("d, m/s^2 world" if representation is None else
             f"window z ({representation.n_z}) then theta ({representation.n_theta}), "
             "d = Phi(z) theta")
    src = _ACADOS_LOADER if target == "acados" else _DO_MPC_LOADER
    return src.format(n_p=n_p, p_doc=p_doc, name=fn.name())
