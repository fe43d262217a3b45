"""QP solvers of the real-time iteration, one interface: ``solve(z) -> QPSolution``.

Each backend owns its QP-data Function (evaluated into numpy buffers with no conversion) and
its solver workspace; ``z`` is the flat parameter of :class:`~metacal.mpc.transcription.
Transcription` (measured state, linearization trajectory, reference, disturbance).

- ``osqp``: the sparse QP of the transcription in OSQP form (ADMM; set up once, then only
  updated and warm-started). Solved to OSQP's tolerances, not exactly.
- ``hpipm``: the same QP in HPIPM's stage-structured form (CasADi ``conic`` plugin, Riccati
  recursion inside an interior-point method; options ``N``, ``nx``, ``nu``, ``ng``).
- ``qpoases``, ``daqp``, ``qrqp``: the condensed QP of :mod:`metacal.mpc.condensing` (dense,
  in the 80 input increments only, box constraints) by an active-set method; ``qrqp`` is
  CasADi's own, for which CasADi generates self-contained C (the MPC of the C library,
  :mod:`metacal.mpc.codegen`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from metacal import MetacalError
from metacal.mpc.settings import NU, NX, MPCSettings
from metacal.mpc.transcription import Transcription, maybe_compile


@dataclass
class QPSolution:
    """ok: a usable solution; dw (nw,) increments ``[dx_0, du_0, ..., dx_N]``; iterations;
    status: the solver's status string."""

    ok: bool
    dw: np.ndarray
    iterations: int
    status: str


@runtime_checkable
class QPBackend(Protocol):
    """What the real-time iteration calls on every backend :func:`make_qp` returns."""

    name: str

    def reset_warm_start(self) -> None:
        """Forget the warm start (the next solve starts cold)."""
        ...

    def cost(self) -> float:
        """Objective of the last QP-data evaluation (at the linearization point)."""
        ...

    def solve(self, z: np.ndarray) -> QPSolution:
        """The QP at the flat parameter ``z`` of the transcription."""
        ...


class _Buffered:
    """A Function evaluated through ``Function.buffer()`` on fixed numpy arrays."""

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.buf, self.eval = fn.buffer()
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self.res):
            self.buf.set_res(i, memoryview(a))


class OsqpQP:
    """OSQP on the sparse QP (see module docstring)."""

    name = "osqp"

    def __init__(self, tr: Transcription, settings: MPCSettings):
        self.tr, self.settings = tr, settings
        self.data = _Buffered(tr.qp_data)
        out, sl = self.data.res[0], tr.out_slices
        self._Px, self._Ax, self._q = out[sl["Px"]], out[sl["Ax"]], out[sl["q"]]
        self._l, self._u, self._cost = out[sl["l"]], out[sl["u"]], out[sl["cost"]]
        self._solver = None
        self._zero_w, self._zero_c = np.zeros(tr.nw), np.zeros(tr.nc)
        self._y = None

    def reset_warm_start(self) -> None:
        """Forget the duals of the previous solve."""
        self._y = None

    def cost(self) -> float:
        """Objective of the last QP-data evaluation (at the linearization point)."""
        return float(self._cost[0])

    def _setup(self) -> None:
        import osqp
        import scipy.sparse as sp

        tr, s = self.tr, self.settings
        P = sp.csc_matrix((self._Px.copy(), tr.P_indices, tr.P_indptr), shape=(tr.nw, tr.nw))
        A = sp.csc_matrix((self._Ax.copy(), tr.A_indices, tr.A_indptr), shape=(tr.nc, tr.nw))
        self._solver = osqp.OSQP()
        self._solver.setup(P, self._q.copy(), A, self._l.copy(), self._u.copy(), verbose=False,
                           eps_abs=s.qp_eps_abs, eps_rel=s.qp_eps_rel, max_iter=s.qp_max_iter,
                           rho=s.qp_rho, polishing=s.qp_polish, warm_starting=True,
                           check_termination=10, adaptive_rho=True, scaling=s.qp_scaling)

    def solve(self, z: np.ndarray) -> QPSolution:
        """Evaluate the QP data at ``z`` and solve (warm-started from the last duals)."""
        self.data.args[0][:] = z
        self.data.eval()
        if self._solver is None:
            self._setup()
        else:
            self._solver.update(q=self._q, l=self._l, u=self._u, Px=self._Px, Ax=self._Ax)
        self._solver.warm_start(x=self._zero_w, y=self._zero_c if self._y is None else self._y)
        res = self._solver.solve(raise_error=False)
        ok = res.info.status_val in (1, 2) and bool(np.all(np.isfinite(res.x)))
        self._y = res.y.copy() if ok else None
        return QPSolution(ok, res.x, int(res.info.iter), _osqp_status(res.info.status_val))


def _osqp_status(val: int) -> str:
    try:
        import osqp

        return osqp.SolverStatus(val).name.removeprefix("OSQP_").lower()
    except (ValueError, ImportError, AttributeError):
        return str(val)


def hpipm_data(tr: Transcription) -> ca.Function:
    """``mpc_hpipm_data(z) -> (h, g, a, lba, uba, lbx, ubx, cost)``: the QP in the
    stage-structured form (H full symmetric, only the dynamics rows in ``a``; the initial
    condition and the input bounds are simple bounds)."""
    z = ca.MX.sym("z", tr.z_size)
    e = tr.qp_expressions(z)
    N = tr.N
    Hu = ca.MX(tr.P_sparsity(), e["Px"])
    H = Hu + Hu.T - ca.diag(ca.diag(Hu))
    A = -ca.MX(tr.A_sparsity(), e["Ax"])[NX:NX * (N + 1), :]
    b = -e["l"][NX:NX * (N + 1)]
    lbx = -np.inf * ca.MX.ones(tr.nw)
    ubx = np.inf * ca.MX.ones(tr.nw)
    ix0, iu = tr.ix[0].tolist(), tr.iu.ravel().tolist()
    bound_lo, bound_hi = e["l"][NX * (N + 1):], e["u"][NX * (N + 1):]
    lbx[ix0], ubx[ix0] = e["l"][:NX], e["u"][:NX]
    lbx[iu], ubx[iu] = bound_lo, bound_hi
    return ca.Function("mpc_hpipm_data", [z], [H, e["q"], A, b, b, lbx, ubx, e["cost"]],
                       ["z"], ["h", "g", "a", "lba", "uba", "lbx", "ubx", "cost"])


class ConicQP:
    """A CasADi ``conic`` solver on a data Function ``(z) -> (h, g, a, lba, uba, lbx, ubx,
    cost)``; the solver's variables are the increments unless :meth:`set_recovery` maps
    them."""

    def __init__(self, name: str, data: ca.Function, plugin: str, opts: dict,
                 settings: MPCSettings, buffered: bool = True,
                 flags: tuple[str, ...] = ("-O2",)):
        self.name = name
        fn, self.compiled = maybe_compile(data, settings, flags)
        self.data = _Buffered(fn)
        self._keys = ("h", "g", "a", "lba", "uba", "lbx", "ubx")
        self._sp = [data.sparsity_out(i) for i in range(len(self._keys))]
        qp = {"h": self._sp[0], "a": self._sp[2]}
        self.solver = ca.conic(f"mpc_{name}", plugin, qp, dict(opts, error_on_fail=False))
        self.buffered = buffered
        self.qp = _Buffered(self.solver)
        names = self.solver.name_in()
        # the solver reads the data Function's output arrays directly (no copies)
        for key, arr in zip(self._keys, self.data.res, strict=False):
            i = names.index(key)
            self.qp.args[i] = arr
            self.qp.buf.set_arg(i, memoryview(arr))
        self._x = self.qp.res[self.solver.name_out().index("x")]
        self._cost = self.data.res[7]
        self._recover: Callable[[np.ndarray], np.ndarray] | None = None

    def set_recovery(self, recover: Callable[[np.ndarray], np.ndarray]) -> None:
        """Map the solver's variables ``x`` to the increments ``dw = recover(x)`` after each
        solve (e.g. condensed input increments to all increments; ``recover`` may read the
        outputs of :attr:`data`)."""
        self._recover = recover

    def reset_warm_start(self) -> None:
        """Nothing to forget: the solve starts from zero increments."""

    def cost(self) -> float:
        """Objective of the last QP-data evaluation (at the linearization point)."""
        return float(self._cost[0])

    def solve(self, z: np.ndarray) -> QPSolution:
        """Evaluate the QP data at ``z`` and solve."""
        self.data.args[0][:] = z
        self.data.eval()
        if self.buffered:
            self.qp.eval()
            st = self.qp.buf.stats()
            x = self._x
        else:
            args = {k: ca.DM(sp, arr) for k, sp, arr in zip(self._keys, self._sp, self.data.res,
                                                             strict=False)}
            x = np.array(self.solver.call(args)["x"]).ravel()
            st = self.solver.stats()
        x = x if self._recover is None else self._recover(x)
        ok = bool(st.get("success", False)) and bool(np.all(np.isfinite(x)))
        return QPSolution(ok, x, int(st.get("iter_count", -1)), str(st.get("return_status", "")))


def make_qp(tr: Transcription, settings: MPCSettings) -> QPBackend:
    """The QP backend named by ``settings.qp_solver`` for the transcription ``tr``."""
    name = settings.qp_solver
    if name == "osqp":
        return OsqpQP(tr, settings)
    if name == "hpipm":
        N = tr.N
        # "inf": the interface turns the free state increments into boxes of +-inf; with the
        # default 1e8 the interior point never meets its tolerances (state increments are
        # far below 1e3 in any solve that matters). Called through DM arguments: through
        # Function.buffer() the CasADi 3.8 HPIPM interface returns wrong solutions from the
        # second call on.
        opts = {"N": N, "nx": [NX] * (N + 1), "nu": [NU] * N + [0], "ng": [0] * (N + 1),
                "inf": 1e3, "hpipm": {"iter_max": settings.qp_max_iter, "mode": "speed"}}
        return ConicQP("hpipm", hpipm_data(tr), "hpipm", opts, settings, buffered=False)
    if name in ("qpoases", "daqp", "qrqp"):
        from metacal.mpc.condensing import condensed_qp

        return condensed_qp(tr, settings)
    raise MetacalError(f"unknown QP solver {name!r}")
