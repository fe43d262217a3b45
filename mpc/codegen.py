"""The RTI step of the MPC as one CasADi Function, for the generated C library.

``mpc_step(x, X, U, REF, d, shift) -> (u0, X_next, U_next)`` performs, in one call, what
:meth:`metacal.mpc.rti.MPC.step` does on success: shift the previous solution by the control
period (``shift = 1``; ``0`` on the first call), build the condensed QP
(:mod:`metacal.mpc.condensing`), solve it with CasADi's ``qrqp`` active-set solver and update
the linearization trajectory. Layouts (column-major, as CasADi stores them): ``x`` (13) the
measured state, ``X`` (13, N+1) and ``U`` (4, N) the previous solution (the first call takes
a cold start, e.g. :meth:`~metacal.mpc.rti.MPC.cold_start`), ``REF`` (14, N+1) the reference
``[p, v, a, j, yaw, yaw_rate]`` at ``t + k dt``, ``d`` (3) m/s^2 world. ``u0`` (4) rotor
thrusts N.

CasADi generates self-contained C for this Function (the QP solver included): static memory,
no heap, work arrays sized by the ``*_work`` function. A failed QP solve makes the generated
function return nonzero; the caller then keeps the shifted previous solution or falls back
(the chain of :mod:`metacal.mpc.rti`). Python reference: ``MPC`` with ``qp_solver="qrqp"``.
"""

from __future__ import annotations

import casadi as ca

from metacal import MetacalError
from metacal.mpc.condensing import (
    condensed_data,
    normalize_node_quaternions,
    qrqp_options,
    rti_update,
)
from metacal.mpc.rti import shift_matrices
from metacal.mpc.settings import NREF, NU, NX, MPCSettings
from metacal.mpc.transcription import transcription
from metacal.symbolic.params import QuadParams

SINGLE_QP = {"constr_viol_tol": 1e-5, "dual_inf_tol": 1e-6}
"""qrqp tolerances of the single-precision build (float epsilon 1.2e-7): the objective is
scaled to ``max(diag H) = 1`` first, so the dual tolerance is relative to the curvature; the
constraint tolerance is on the rotor thrust bounds, N. The defaults (1e-8) are below what float
arithmetic resolves, and qrqp then fails on cold starts."""


def build_mpc_step(params: QuadParams, settings: MPCSettings | None = None,
                   control_dt: float = 0.02, name: str = "mpc_step",
                   precision: str = "double") -> ca.Function:
    """The Function of the module docstring for ``params``, ``settings`` (its ``qp_solver``
    is ignored: qrqp) and a control period ``control_dt`` s (the shift); ``precision`` of the
    C it is generated into (``"single"``: :data:`SINGLE_QP`)."""
    settings = (settings or MPCSettings()).replace(qp_solver="qrqp")
    if not (control_dt > 0):
        raise MetacalError(f"control_dt must be positive, got {control_dt}")
    tr = transcription(params, settings)
    N = tr.N
    x = ca.MX.sym("x", NX)
    X = ca.MX.sym("X", NX, N + 1)
    U = ca.MX.sym("U", NU, N)
    REF = ca.MX.sym("REF", NREF, N + 1)
    d = ca.MX.sym("d", 3)
    shift = ca.MX.sym("shift")
    Mx, Mu = shift_matrices(N, control_dt / settings.dt)
    Xs = normalize_node_quaternions(ca.mtimes(X, ca.DM(Mx.T)))
    X_lin = ca.if_else(shift, Xs, X)
    U_lin = ca.if_else(shift, ca.mtimes(U, ca.DM(Mu.T)), U)
    z = ca.vertcat(x, ca.vec(X_lin), ca.vec(U_lin), ca.vec(REF), d)
    data = condensed_data(tr)
    h, g, a, lba, uba, lbx, ubx, _, Anz, Bnz, f = data(z)
    opts = dict(qrqp_options(settings), error_on_fail=True)
    if precision == "single":
        scale = 1.0 / ca.mmax(ca.diag(h))   # the objective scaled to max(diag h) = 1
        h, g = h * scale, g * scale
        opts.update(SINGLE_QP)
    elif precision != "double":
        raise MetacalError(f"precision must be 'double' or 'single', got {precision!r}")
    qp = ca.conic("mpc_qrqp", "qrqp", {"h": data.sparsity_out(0), "a": data.sparsity_out(2)},
                  opts)
    du = qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)["x"]
    X_next, U_next = rti_update(tr)(Anz, Bnz, f, du, X_lin, U_lin)
    return ca.Function(name, [x, X, U, REF, d, shift], [U_next[:, 0], X_next, U_next],
                       ["x", "X", "U", "REF", "d", "shift"], ["u0", "X_next", "U_next"])


def mpc_c_functions(params: QuadParams, settings: MPCSettings | None = None,
                    control_dt: float = 0.02, precision: str = "double") -> list[ca.Function]:
    """The Functions the C library adds for ``--controller mpc`` (in ``precision``)."""
    return [build_mpc_step(params, settings, control_dt, precision=precision)]



