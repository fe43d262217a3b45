"""The RTI step of the MPC for the generated C library.

``<prefix>mpc_step(x, X, U, REF, d, shift) -> (u0, X_next, U_next)`` performs, in one call,
what :meth:`metacal.mpc.rti.MPC.step` does on success: shift the previous solution by the
control period (``shift = 1``; ``0`` on the first call), build the condensed QP
(:mod:`metacal.mpc.condensing`), solve it and update the linearization trajectory. Layouts
(column-major, as CasADi stores them): ``x`` (13) the measured state, ``X`` (13, N+1) and
``U`` (4, N) the previous solution (the first call takes a cold start, e.g.
:meth:`~metacal.mpc.rti.MPC.cold_start`), ``REF`` (14, N+1) the reference
``[p, v, a, j, yaw, yaw_rate]`` at ``t + k dt``, ``d`` (3) m/s^2 world. ``u0`` (4) rotor
thrusts N.

It is four pieces: ``<prefix>mpc_shift`` and ``<prefix>mpc_data`` (CasADi-generated: the shift,
:func:`build_mpc_shift`, and the condensed QP data, written straight into the step's buffers),
a hand-written dense box-QP solver (:data:`BOXQP_C`: primal active set, Cholesky of the free
block, no heap; the QP scaled to ``max(diag H) = 1`` first) and ``<prefix>mpc_update``
(CasADi-generated, :func:`metacal.mpc.condensing.rti_update`), joined by the hand-written
``<prefix>mpc_step``
of :func:`mpc_c_glue`, which has the calling convention and metadata functions of a
CasADi-generated function (``_work``, ``_sparsity_in``, ...). It returns 0 only with finite
outputs, else one of :data:`STATUS_CODES` (an input not finite, the state or warm start outside
:data:`STATE_LIMITS`, non-finite QP data or a failed QP, a non-finite result) and leaves the
outputs untouched; the caller then keeps the shifted previous solution or falls back (the
chain of :mod:`metacal.mpc.rti`). Python reference: ``MPC`` with a condensed solver
(``qp_solver="daqp"`` or ``"qrqp"``): the same QP, solved exactly.
"""

from __future__ import annotations

import casadi as ca

from metacal import MetacalError
from metacal.mpc.condensing import condensed_data, normalize_node_quaternions, rti_update
from metacal.mpc.rti import shift_matrices
from metacal.mpc.settings import NREF, NU, NX, MPCSettings
from metacal.mpc.transcription import transcription
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.gains import DEFAULT_PERIOD
from metacal.symbolic.params import QuadParams

BOXQP_TOL = {"double": 1e-10, "single": 1e-5}
"""Dual tolerance of the box-QP solver per precision (float epsilon 1.2e-7): a bound is
released when its multiplier is below ``-tol``; the objective is scaled to
``max(diag H) = 1`` first, so the tolerance is relative to the curvature."""
BOXQP_MAX_ITER_PER_VAR = 4
"""Active-set iterations allowed per variable (80 variables at N = 20) before a failure."""
STATE_LIMITS = {"p": 1e5, "v": 1e3, "omega": 100.0}
"""|entry| limits of the measured state and of every node of the warm start that
``<prefix>mpc_step`` accepts (m, m/s, rad/s; the quaternion's squared norm must lie in
:data:`QUAT_NORM2_RANGE`). The rate limit is the one the single-precision build needs: the
stage Jacobians of the RK4 prediction grow with ``|omega| dt`` and the condensed Hessian with
their product over the horizon -- at 1000 rad/s its entries reach 1e100 (double) and overflow
float (3.4e38); at 100 rad/s (far beyond a gyro's 35 rad/s range) they stay below 1e24."""
QUAT_NORM2_RANGE = (0.25, 4.0)
"""Accepted squared norm of each quaternion (normalized before use)."""
STATUS_CODES = {0: "success", 1: "an input is missing or not finite",
                2: "the state or the warm start is outside STATE_LIMITS",
                3: "the QP data is not finite or the QP failed",
                4: "the result is not finite"}
"""Return values of ``<prefix>mpc_step``; on a nonzero one the outputs are not written."""


def build_mpc_shift(params: QuadParams, settings: MPCSettings | None = None,
                    control_dt: float = DEFAULT_PERIOD, name: str = "mpc_shift") -> ca.Function:
    """``mpc_shift(x, X, U, REF, d, shift) -> (z, X_lin, U_lin)``: the previous solution
    shifted by ``control_dt`` s (when ``shift`` = 1), with every node's quaternion normalized
    and the thrusts clipped to the rotor limits (the solution :meth:`MPC.step
    <metacal.mpc.rti.MPC.step>` linearizes about is always so), and the flat parameter ``z``
    of the condensed QP data at it (:func:`metacal.mpc.condensing.condensed_data`)."""
    settings = settings or MPCSettings()
    if not (control_dt > 0):
        raise MetacalError(f"control_dt must be positive, got {control_dt}")
    N = settings.horizon
    x = ca.MX.sym("x", NX)
    X = ca.MX.sym("X", NX, N + 1)
    U = ca.MX.sym("U", NU, N)
    REF = ca.MX.sym("REF", NREF, N + 1)
    d = ca.MX.sym("d", 3)
    shift = ca.MX.sym("shift")
    Mx, Mu = shift_matrices(N, control_dt / settings.dt)
    X_lin = normalize_node_quaternions(ca.if_else(shift, ca.mtimes(X, ca.DM(Mx.T)), X))
    U_lin = ca.fmin(ca.fmax(ca.if_else(shift, ca.mtimes(U, ca.DM(Mu.T)), U),
                            params.thrust_min), params.thrust_max)
    z = ca.vertcat(x, ca.vec(X_lin), ca.vec(U_lin), ca.vec(REF), d)
    return ca.Function(name, [x, X, U, REF, d, shift], [z, X_lin, U_lin],
                       ["x", "X", "U", "REF", "d", "shift"], ["z", "X_lin", "U_lin"])


def mpc_c_functions(params: QuadParams, settings: MPCSettings | None = None,
                    control_dt: float = DEFAULT_PERIOD) -> list[ca.Function]:
    """The generated pieces of the MPC step: ``[mpc_shift, mpc_data, mpc_update]`` (the
    shift, :func:`~metacal.mpc.condensing.condensed_data` and
    :func:`~metacal.mpc.condensing.rti_update`)."""
    settings = settings or MPCSettings()
    tr = transcription(params, settings)

    def named(fn: ca.Function, name: str) -> ca.Function:
        ins = fn.mx_in()
        return ca.Function(name, ins, fn.call(ins), fn.name_in(), fn.name_out())
    return [build_mpc_shift(params, settings, control_dt),
            named(condensed_data(tr), "mpc_data"), named(rti_update(tr), "mpc_update")]


BOXQP_C = r"""
/* min 0.5 x'Hx + g'x  s.t.  lb <= x <= ub  (H n x n column-major, positive definite;
   lb <= 0 <= ub). Primal active set from x = 0: st[i] = -1/+1 at the lower/upper bound,
   0 free; each iteration solves the free block by Cholesky (L: n*n, r, p: n; idx: n).
   Returns the iterations, or -1 (not positive definite / iteration limit). */
static int {prefix}boxqp(casadi_int n, const casadi_real* H, const casadi_real* g,
                         const casadi_real* lb, const casadi_real* ub, casadi_real* x,
                         casadi_int* st, casadi_int* idx, casadi_real* L, casadi_real* r,
                         casadi_real* p, casadi_int max_iter, casadi_real tol) {{
  casadi_int i, j, k, nf, it, blk;
  casadi_real s, t, alpha, worst;
  for (i = 0; i < n; ++i) {{
    st[i] = lb[i] >= 0 ? -1 : (ub[i] <= 0 ? 1 : 0);   /* a bound at 0 starts active */
    x[i] = st[i] < 0 ? lb[i] : (st[i] > 0 ? ub[i] : 0);
  }}
  for (it = 0; it < max_iter; ++it) {{
    nf = 0;
    for (i = 0; i < n; ++i) if (!st[i]) idx[nf++] = i;
    for (k = 0; k < nf; ++k) {{          /* r = -(H x + g) on the free set */
      i = idx[k];
      s = g[i];
      for (j = 0; j < n; ++j) s += H[i + j * n] * x[j];
      r[k] = -s;
    }}
    for (k = 0; k < nf; ++k)             /* L = chol(H_FF), lower triangle */
      for (j = k; j < nf; ++j) L[j + k * nf] = H[idx[j] + idx[k] * n];
    for (k = 0; k < nf; ++k) {{
      s = L[k + k * nf];
      for (j = 0; j < k; ++j) s -= L[k + j * nf] * L[k + j * nf];
      if (!(s > 0)) return -1;
      s = sqrt(s);
      L[k + k * nf] = s;
      for (i = k + 1; i < nf; ++i) {{
        t = L[i + k * nf];
        for (j = 0; j < k; ++j) t -= L[i + j * nf] * L[k + j * nf];
        L[i + k * nf] = t / s;
      }}
    }}
    for (k = 0; k < nf; ++k) {{          /* p = L^-T L^-1 r */
      s = r[k];
      for (j = 0; j < k; ++j) s -= L[k + j * nf] * p[j];
      p[k] = s / L[k + k * nf];
    }}
    for (k = nf - 1; k >= 0; --k) {{
      s = p[k];
      for (j = k + 1; j < nf; ++j) s -= L[j + k * nf] * p[j];
      p[k] = s / L[k + k * nf];
    }}
    alpha = 1;                           /* the longest feasible step along p, <= 1 */
    blk = -1;
    for (k = 0; k < nf; ++k) {{
      i = idx[k];
      if (p[k] < 0 && x[i] + alpha * p[k] < lb[i]) {{ alpha = (lb[i] - x[i]) / p[k]; blk = k; }}
      else if (p[k] > 0 && x[i] + alpha * p[k] > ub[i]) {{
        alpha = (ub[i] - x[i]) / p[k]; blk = k; }}
    }}
    for (k = 0; k < nf; ++k) x[idx[k]] += alpha * p[k];
    if (blk >= 0) {{                     /* a bound blocks: it becomes active */
      i = idx[blk];
      st[i] = p[blk] < 0 ? -1 : 1;
      x[i] = st[i] < 0 ? lb[i] : ub[i];
      continue;
    }}
    worst = -tol;                        /* the minimizer on this face: multipliers */
    j = -1;
    for (i = 0; i < n; ++i) {{
      if (!st[i]) continue;
      s = g[i];
      for (k = 0; k < n; ++k) s += H[i + k * n] * x[k];
      s = st[i] < 0 ? s : -s;
      if (s < worst) {{ worst = s; j = i; }}
    }}
    if (j < 0) return (int)(it + 1);
    st[j] = 0;                           /* release the most negative multiplier */
  }}
  return -1;
}}
"""

GLUE_C = r"""
/* ---- hand-written (metacal.mpc.codegen): {prefix}mpc_step = {prefix}mpc_shift +
   {prefix}mpc_data + box QP + {prefix}mpc_update, with the calling convention of a
   generated function ---- */
static const casadi_int {prefix}mpc_u0_sparsity[3] = {{{nu}, 1, 1}};
static const casadi_real {prefix}mpc_state_limit[{nx}] = {{{state_limits}}};

CASADI_SYMBOL_EXPORT int {prefix}mpc_step(const casadi_real** arg, casadi_real** res,
                                          casadi_int* iw, casadi_real* w, int mem) {{
  static const casadi_int n_in[6] = {{{n_in_sizes}}};
  casadi_real *z = w + {o_z}, *h = w + {o_h}, *g = w + {o_g}, *lb = w + {o_lb};
  casadi_real *ub = w + {o_ub};
  casadi_real *A = w + {o_A}, *B = w + {o_B}, *f = w + {o_f}, *Xl = w + {o_Xl};
  casadi_real *Ul = w + {o_Ul}, *du = w + {o_du}, *L = w + {o_L}, *r = w + {o_r};
  casadi_real *p = w + {o_p}, *Xn = w + {o_Xn}, *Un = w + {o_Un}, *wk = w + {o_wk};
  casadi_int *st = iw, *idx = iw + {nv}, *iwk = iw + {o_iwk};
  casadi_int i, j;
  casadi_real scale = 0, qn;
  const casadi_real* s;
  int flag;
  for (i = 0; i < 6; ++i) {{               /* a non-finite input: no step */
    if (!arg[i]) return 1;
    for (j = 0; j < n_in[i]; ++j) if (!isfinite(arg[i][j])) return 1;
  }}
  for (j = 0; j < {nodes} + 1; ++j) {{       /* the state, then every node of the warm start */
    s = j ? arg[1] + (j - 1) * {nx} : arg[0];
    for (i = 0; i < {nx}; ++i)
      if ({prefix}mpc_state_limit[i] > 0 && !(fabs(s[i]) <= {prefix}mpc_state_limit[i])) return 2;
    qn = s[{q0}] * s[{q0}] + s[{q0} + 1] * s[{q0} + 1] + s[{q0} + 2] * s[{q0} + 2]
         + s[{q0} + 3] * s[{q0} + 3];
    if (!(qn >= {qn_lo} && qn <= {qn_hi})) return 2;
  }}
  res[3] = z; res[4] = Xl; res[5] = Ul;
  if ({prefix}mpc_shift(arg, res + 3, iwk, wk, mem)) return 1;
  arg[6] = z;                              /* data outputs: h g a lba uba lbx ubx cost A B f */
  res[3] = h; res[4] = g; res[5] = 0; res[6] = 0; res[7] = 0; res[8] = lb; res[9] = ub;
  res[10] = 0; res[11] = A; res[12] = B; res[13] = f;
  if ({prefix}mpc_data(arg + 6, res + 3, iwk, wk, mem)) return 3;
  for (i = 0; i < {nv} * {nv}; ++i) if (!isfinite(h[i])) return 3;
  for (i = 0; i < {nv}; ++i) if (!isfinite(g[i]) || !isfinite(lb[i]) || !isfinite(ub[i])) return 3;
  for (i = 0; i < {n_abf}; ++i) if (!isfinite(A[i])) return 3;   /* A, B, f are contiguous */
  for (i = 0; i < {nv}; ++i) if (h[i * ({nv} + 1)] > scale) scale = h[i * ({nv} + 1)];
  if (!(scale > 0)) return 3;
  scale = 1 / scale;                       /* the objective scaled to max(diag h) = 1 */
  for (i = 0; i < {nv} * {nv}; ++i) h[i] *= scale;
  for (i = 0; i < {nv}; ++i) g[i] *= scale;
  flag = {prefix}boxqp({nv}, h, g, lb, ub, du, st, idx, L, r, p, {max_iter}, {tol});
  if (flag < 0) return 3;
  for (i = 0; i < {nv}; ++i) if (!isfinite(du[i])) return 3;
  arg[6] = A; arg[7] = B; arg[8] = f; arg[9] = du; arg[10] = Xl; arg[11] = Ul;
  res[3] = Xn; res[4] = Un;
  if ({prefix}mpc_update(arg + 6, res + 3, iwk, wk, mem)) return 4;
  for (i = 0; i < {nxt}; ++i) if (!isfinite(Xn[i])) return 4;   /* fail over, never NaN out */
  for (i = 0; i < {nv}; ++i) if (!isfinite(Un[i])) return 4;
  for (i = 0; i < {nu}; ++i) if (res[0]) res[0][i] = Un[i];
  for (i = 0; i < {nxt}; ++i) if (res[1]) res[1][i] = Xn[i];
  for (i = 0; i < {nv}; ++i) if (res[2]) res[2][i] = Un[i];
  return 0;
}}

CASADI_SYMBOL_EXPORT casadi_int {prefix}mpc_step_n_in(void) {{ return 6; }}
CASADI_SYMBOL_EXPORT casadi_int {prefix}mpc_step_n_out(void) {{ return 3; }}
CASADI_SYMBOL_EXPORT const char* {prefix}mpc_step_name_in(casadi_int i) {{
  return {prefix}mpc_shift_name_in(i); }}
CASADI_SYMBOL_EXPORT const char* {prefix}mpc_step_name_out(casadi_int i) {{
  static const char* names[3] = {{"u0", "X_next", "U_next"}};
  return i >= 0 && i < 3 ? names[i] : 0; }}
CASADI_SYMBOL_EXPORT const casadi_int* {prefix}mpc_step_sparsity_in(casadi_int i) {{
  return {prefix}mpc_shift_sparsity_in(i); }}
CASADI_SYMBOL_EXPORT const casadi_int* {prefix}mpc_step_sparsity_out(casadi_int i) {{
  if (i == 0) return {prefix}mpc_u0_sparsity;
  return i < 3 ? {prefix}mpc_update_sparsity_out(i - 1) : 0; }}
CASADI_SYMBOL_EXPORT int {prefix}mpc_step_work(casadi_int *sz_arg, casadi_int* sz_res,
                                               casadi_int *sz_iw, casadi_int *sz_w) {{
  if (sz_arg) *sz_arg = {sz_arg};
  if (sz_res) *sz_res = {sz_res};
  if (sz_iw) *sz_iw = {sz_iw};
  if (sz_w) *sz_w = {sz_w};
  return 0; }}
"""

GLUE_H = """
/* the MPC step (metacal.mpc.codegen): work sizes as for the generated functions */
#define {prefix}mpc_step_SZ_ARG {sz_arg}
#define {prefix}mpc_step_SZ_RES {sz_res}
#define {prefix}mpc_step_SZ_IW {sz_iw}
#define {prefix}mpc_step_SZ_W {sz_w}
int {prefix}mpc_step(const casadi_real** arg, casadi_real** res, casadi_int* iw,
                     casadi_real* w, int mem);
int {prefix}mpc_step_work(casadi_int *sz_arg, casadi_int* sz_res, casadi_int *sz_iw,
                          casadi_int *sz_w);
casadi_int {prefix}mpc_step_n_in(void);
casadi_int {prefix}mpc_step_n_out(void);
const char* {prefix}mpc_step_name_in(casadi_int i);
const char* {prefix}mpc_step_name_out(casadi_int i);
const casadi_int* {prefix}mpc_step_sparsity_in(casadi_int i);
const casadi_int* {prefix}mpc_step_sparsity_out(casadi_int i);
"""


def mpc_c_glue(prefix: str, functions: list[ca.Function], precision: str = "double") -> tuple[
        str, str]:
    """``(C source, header declarations)`` of the box-QP solver and ``<prefix>mpc_step`` for
    the generated ``[mpc_shift, mpc_data, mpc_update]`` of :func:`mpc_c_functions` (work
    sizes from theirs; ``precision`` picks :data:`BOXQP_TOL`)."""
    sh, data, up = functions
    nv = data.nnz_out(1)
    nxt = sh.nnz_out(1)
    sizes = {"z": sh.nnz_out(0), "h": data.nnz_out(0), "g": nv, "lb": nv, "ub": nv,
             "A": data.nnz_out(8), "B": data.nnz_out(9), "f": data.nnz_out(10), "Xl": nxt,
             "Ul": nv, "du": nv, "L": nv * nv, "r": nv, "p": nv, "Xn": nxt, "Un": nv}
    offsets, o = {}, 0
    for key, n in sizes.items():
        offsets[f"o_{key}"] = o
        o += n
    offsets["o_wk"] = o
    fns = (sh, data, up)
    sz = {"sz_arg": 6 + max(f.sz_arg() for f in fns),
          "sz_res": 3 + max(f.sz_res() for f in fns),
          "sz_iw": 2 * nv + max(f.sz_iw() for f in fns),
          "sz_w": o + max(f.sz_w() for f in fns)}
    limits = [0.0] * NX
    for key, lim in STATE_LIMITS.items():
        sl = getattr(quad.STATE, key)
        limits[sl] = [lim] * (sl.stop - sl.start)
    if not offsets["o_B"] == offsets["o_A"] + sizes["A"] == offsets["o_f"] - sizes["B"]:
        raise MetacalError("mpc_step: A, B and f must be contiguous in the work vector")
    src = BOXQP_C.format(prefix=prefix) + GLUE_C.format(
        prefix=prefix, nu=NU, nv=nv, nxt=nxt, o_iwk=2 * nv, nx=NX, nodes=nxt // NX,
        q0=quad.STATE.q.start, qn_lo=repr(QUAT_NORM2_RANGE[0]), qn_hi=repr(QUAT_NORM2_RANGE[1]),
        state_limits=", ".join(repr(float(v)) for v in limits),
        n_abf=sizes["A"] + sizes["B"] + sizes["f"],
        n_in_sizes=", ".join(str(sh.nnz_in(i)) for i in range(6)),
        max_iter=BOXQP_MAX_ITER_PER_VAR * nv, tol=repr(BOXQP_TOL[precision]), **offsets, **sz)
    return src, GLUE_H.format(prefix=prefix, **sz)
