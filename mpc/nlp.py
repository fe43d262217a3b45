"""Reference solution of the MPC's optimal-control problem to convergence by ipopt.

The NLP is the multiple-shooting problem of :mod:`metacal.mpc.ocp` with the exact Hessian;
it serves as the ground truth the real-time iteration is compared with (tests, ``metacal bench
mpc``), not as a controller for real time.
"""

from __future__ import annotations

import time
import weakref

import casadi as ca
import numpy as np

from metacal.mpc.ocp import OCP
from metacal.mpc.settings import NREF, NU, NX

_SOLVERS: weakref.WeakKeyDictionary[OCP, ca.Function] = weakref.WeakKeyDictionary()
"""The ipopt solver of each live OCP (built on first use)."""


def nlp_solver(ocp: OCP) -> ca.Function:
    """ipopt solver over ``w = [vec(X) (13 (N+1)), vec(U) (4 N)]`` with parameter
    ``p = [x0 (13), vec(REF) (14 (N+1)), dpar]``; constraints ``g = 0`` (initial condition
    and shooting gaps). Built once per OCP (kept while the OCP lives)."""
    cached = _SOLVERS.get(ocp)
    if cached is not None:
        return cached
    N = ocp.N
    X = ca.MX.sym("X", NX, N + 1)
    U = ca.MX.sym("U", NU, N)
    x0 = ca.MX.sym("x0", NX)
    REF = ca.MX.sym("REF", NREF, N + 1)
    dpar = ca.MX.sym("dpar", ocp.n_dpar)
    stage, term = ocp.cost_functions()
    Xn, C = stage.map(N)(X[:, :N], U, REF[:, :N], ca.repmat(dpar, 1, N))
    J = ca.sum2(C) + term(X[:, N], REF[:, N], dpar)
    g = ca.vertcat(X[:, 0] - x0, ca.vec(Xn - X[:, 1:]))
    w = ca.vertcat(ca.vec(X), ca.vec(U))
    p = ca.vertcat(x0, ca.vec(REF), dpar)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10,
            "ipopt.sb": "yes", "expand": True}
    solver = _SOLVERS[ocp] = ca.nlpsol("mpc_nlp", "ipopt", {"x": w, "f": J, "g": g, "p": p},
                                       opts)
    return solver


def solve_nlp(ocp: OCP, x: np.ndarray, ref_stacked: np.ndarray, dpar: np.ndarray,
              X0: np.ndarray, U0: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """Solve from the initial guess ``X0 (N+1, 13), U0 (N, 4)``; x (13,) measured state,
    ref_stacked (N+1, 14), dpar (n_dpar,). Returns ``(U (N, 4) N, X (N+1, 13), stats)`` with
    stats ``success``, ``time`` (s), ``iter``, ``cost``."""
    N = ocp.N
    nlp = nlp_solver(ocp)
    w0 = np.concatenate([np.asarray(X0).ravel(), np.asarray(U0).ravel()])
    lbw = np.full(w0.size, -np.inf)
    ubw = np.full(w0.size, np.inf)
    lbw[NX * (N + 1):] = ocp.params.thrust_min
    ubw[NX * (N + 1):] = ocp.params.thrust_max
    p = np.concatenate([x, ref_stacked.ravel(), dpar])
    t0 = time.perf_counter()
    sol = nlp(x0=w0, lbx=lbw, ubx=ubw, lbg=0, ubg=0, p=p)
    elapsed = time.perf_counter() - t0
    st = nlp.stats()
    w = np.array(sol["x"]).ravel()
    X = w[:NX * (N + 1)].reshape(N + 1, NX)
    U = w[NX * (N + 1):].reshape(N, NU)
    return U, X, {"success": bool(st["success"]), "time": elapsed,
                  "iter": int(st.get("iter_count", -1)), "cost": float(sol["f"])}
