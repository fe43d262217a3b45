r"""Gain certificates: Lyapunov/LMI checks of the estimators at the real sample time.

Every ``certify_*`` function returns a :class:`Certificate` (pass/fail, decay rate in 1/s,
per-step contraction, ultimate bounds with units, the limiting condition). Units: the
disturbance ``d`` and its errors are in m/s^2, ``gamma_dot`` in m/s^3, ``h`` (= ``dt``) in s,
``L`` in 1/s; ``phi`` is dimensionless (tanh output), ``theta`` in m/s^2.

1. FC observer / first-order DO (paper Theorem 1)
-------------------------------------------------
Discrete law (``K = ObserverGains.discrete_gain(h)``; the DO is the case ``d_model = 0``)::

    w_{k+1} = w_k + K (d_meas_k - d_hat_k),   d_hat_{k+1} = d_model_{k+1} + w_{k+1}

With ``d_meas_k = d_k + n_k`` and ``e_k = d_hat_k - d_k``::

    e_{k+1} = (I - K) e_k + (d_model_{k+1} - d_model_k) - (d_{k+1} - d_k) + K n_k.

With ``theta = theta*`` (``d = Phi theta* + gamma``) the middle terms are
``-(gamma_{k+1} - gamma_k)``, of norm ``<= h gdot`` where ``gdot = sup ||gamma_dot||``.

* Continuous time, ``e_dot = -L e - gamma_dot + L n``: for symmetric ``L > 0``,
  ``V = |e|^2`` gives decay rate ``lambda_min(L)`` and ultimate bound
  ``(gdot + ||L|| nbar) / lambda_min(L)``. For a general ``L``: the largest ``alpha`` with
  ``P >= I``, ``-L^T P - P L + 2 alpha P <= 0`` (bisection on ``alpha``), and the bound
  ``sqrt(cond P) (gdot + ||L|| nbar) / alpha`` minimised over a few ``alpha`` below the optimum.
* Discrete time (what runs): the smallest ``rho`` with ``A^T P A <= rho^2 P``, ``A = I - K``
  (bisection); certified iff ``rho < 1``. Then ``||e_k||_P <= rho^k ||e_0||_P + u_P / (1 - rho)``
  with ``u = h gdot + ||K|| nbar``, so ``||e||_2 <= sqrt(cond P) u / (1 - rho)``; the impulse-
  response sum ``sum_j ||A^j|| u`` (with a rigorous tail) is used when tighter. Euler with
  ``h lambda(L) >= 2`` is rejected here even though ``L > 0`` is stable in continuous time.

The estimators of :mod:`metacal.symbolic.observers` update with the current sample
(``d_hat_k = (I - K)(d_model_k + w_{k-1}) + K d_meas_k``); their error obeys
``e_{k+1} = (I - K)(e_k + Delta d_model - Delta d) + K n_{k+1}``: the same contraction, and
since ``||(I-K) x||_P <= rho ||x||_P`` the bounds below cover that timing too.

With velocity-difference measurements ``d_meas_k`` is the mean of ``d`` over
``[t_k, t_{k+1}]``; read ``d_k`` as that mean (it differs from ``d(t_k)`` by ``<= h gdot / 2``).

2. FC observer + concurrent learning (paper Theorem 2, ``gamma_track = 0``)
-------------------------------------------------------------------------
``Phi_k = blockdiag(phi_k^T, phi_k^T, phi_k^T)`` (3 x 3k), ``theta = [theta_x; theta_y; theta_z]``,
buffer ``B_k`` of the last ``n_c`` samples, ``S_k = sum_{i in B_k} Phi_i^T Phi_i = I_3 (x) G_k``
with ``G_k = sum_i phi_i phi_i^T`` (k x k)::

    theta_{k+1} = Proj( theta_k + h [P sum_i Phi_i^T (d_meas_i - Phi_i theta_k) - sigma theta_k] )

Write ``d_i = Phi_i theta*_k + gamma'_i`` with ``gamma'_i = gamma_i + Phi_i (theta*_i - theta*_k)``
(``||gamma'_i|| <= gbar + phibar_2 n_c h thdot``) and ``te_k = theta_k - theta*_k``. Without
active projection::

    te_{k+1} = A_th,k te_k + u_th,k,   A_th,k = I - h (P S_k + sigma I),
    u_th,k   = h P sum_i Phi_i^T (gamma'_i + n_i) - (theta*_{k+1} - theta*_k) - h sigma theta*_k.

The observer error picks up ``Phi_{k+1} te_{k+1} - Phi_k te_k`` (substitute
``d_model = Phi theta`` and ``d = Phi theta* + gamma`` in the error recursion of part 1)::

    e_{k+1} = (I - K) e_k + B_k te_k + Phi_{k+1} u_th,k - (gamma_{k+1} - gamma_k) + K n_k,
    B_k     = (Phi_{k+1} - Phi_k) - h Phi_{k+1} (P S_k + sigma I).

So ``[e; te]`` is block upper-triangular: the law uses ``d_meas``, not ``d_hat``.

* Parameter block: in ``V = te^T P^-1 te`` the matrix ``P^-1/2 A_th P^1/2`` is symmetric with
  eigenvalues in ``[1 - h (pmax smax + sigma), 1 - h (pmin smin + sigma)]`` for every
  ``smin I <= G_k <= smax I``: ``rho_th = max |.|`` of the two ends (exact, any Gram matrix).
  Projection onto ``||theta|| <= theta_max`` keeps this for scalar ``P`` (a Euclidean
  projection onto a convex set containing ``theta*`` is non-expansive); for a non-scalar
  diagonal ``P`` the bounds hold while the projection is inactive.
* Joint system: a common Lyapunov matrix ``X >= I`` with ``M_v^T X M_v <= rho^2 X`` at every
  vertex ``v`` of the polytope {``phi_{k+1}`` at the corners of ``|phi_j| <= phibar_j``,
  ``phi_{k+1} - phi_k`` at the corners of ``|.| <= h phidot``, ``G`` in ``{smin I, smax I}``}
  (cvxpy, Clarabel, SCS as fallback), bisection on ``rho``. ``M`` is multi-affine in these
  parameters, so the vertex LMIs hold on the whole polytope. The ``G`` segment is isotropic
  excitation; the cascade bounds below hold for any ``smin I <= G <= smax I``.
* Ultimate bounds (cascade, rigorous): ``||te||_{P^-1} <= u_th / (1 - rho_th)`` with
  ``u_th = h [sqrt(pmax n_c smax) (gbar' + nbar) + (thdot + sigma thstar) / sqrt(pmin)]``
  (``||sum_i Phi_i^T v_i|| <= sqrt(lambda_max(S) n_c) max ||v_i||``). The coupling
  telescopes: ``z = e - Phi te = w - gamma`` obeys
  ``z_{k+1} = (I - K) z_k + K (n_k - Phi_k te_k) - (gamma_{k+1} - gamma_k)``, so
  ``||z|| <= sum_j ||(I-K)^j K|| (nbar + phibar_2 te_ult) + sum_j ||(I-K)^j|| h gdot`` and
  ``||e|| <= ||z|| + phibar_2 te_ult`` (``phibar_2 = ||phi_bar||_2``).

3. Loop (DFBC)
--------------
Per axis ``[e_p; e_v]_dot = [[0, 1], [-kp, -kv]] [e_p; e_v] + [0; 1] e_d``: exponentially
stable iff ``kp, kv > 0``; the peak-to-peak (L-inf to L-inf) gain from ``e_d`` (m/s^2) to
``e_p`` (m) equals the L1 norm of the impulse response (>= the DC gain ``1/kp``, equal when
the response does not change sign). Attitude dynamics are neglected (Limitation).

Limitations: bounds are worst case over the stated assumptions (``gdot``, ``nbar``, ``gbar``,
``thdot``, ``phibar``, ``phidot``, ``smin``); excitation ``smin`` is a user assumption, not checked.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from metacal import MetacalError
from metacal.symbolic.gains import AdaptiveGains, Gains, ObserverGains

_KAPPA_MAX = 1e4  # largest condition number allowed for a Lyapunov matrix


# ---------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Certificate:
    """Outcome of one check.

    ``decay_rate``: 1/s (``-ln(contraction)/h`` in discrete time); ``contraction``: per step
    (``None`` in continuous time); ``bounds``: name -> value, units in the name;
    ``lyapunov``: the Lyapunov matrix (normalised ``>= I``) or ``None``.
    """

    name: str
    certified: bool
    decay_rate: float
    contraction: float | None
    bounds: dict = field(default_factory=dict)
    limiting: str = ""
    details: dict = field(default_factory=dict)
    lyapunov: np.ndarray | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        def clean(v):
            if isinstance(v, float | np.floating):
                v = float(v)
                return v if math.isfinite(v) else (None if math.isnan(v) else str(v))
            if isinstance(v, np.ndarray):
                return clean(v.tolist())
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, list | tuple):
                return [clean(x) for x in v]
            if isinstance(v, np.bool_):
                return bool(v)
            if isinstance(v, np.integer):
                return int(v)
            return v

        return clean({"name": self.name, "certified": bool(self.certified),
                      "decay_rate_1_s": self.decay_rate, "contraction_per_step": self.contraction,
                      "bounds": self.bounds, "limiting": self.limiting, "details": self.details})


@dataclass(frozen=True)
class Report:
    """All certificates of one gain set. ``certified`` iff every part is."""

    dt: float
    parts: tuple[Certificate, ...]
    assumptions: dict

    @property
    def certified(self) -> bool:
        return all(p.certified for p in self.parts)

    @property
    def limiting(self) -> str:
        failed = [p for p in self.parts if not p.certified]
        if failed:
            return "; ".join(f"{p.name}: {p.limiting}" for p in failed)
        slowest = min(self.parts, key=lambda p: p.decay_rate)
        return f"slowest part {slowest.name}: {slowest.limiting}"

    def part(self, name: str) -> Certificate:
        for p in self.parts:
            if p.name == name:
                return p
        raise KeyError(name)

    def to_dict(self) -> dict:
        return {"certified": self.certified, "dt_s": self.dt, "limiting": self.limiting,
                "assumptions": self.assumptions,
                "parts": {p.name: p.to_dict() for p in self.parts}}


# ---------------------------------------------------------------------------------------
# LMI machinery (cvxpy imported lazily)
# ---------------------------------------------------------------------------------------


def _solve(problem) -> None:
    import cvxpy as cp

    try:
        with warnings.catch_warnings():  # OPTIMAL_INACCURATE is accepted, no warning
            warnings.simplefilter("ignore")
            problem.solve(solver=cp.CLARABEL)
        if problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return
    except cp.SolverError:
        pass
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem.solve(solver=cp.SCS, eps=1e-7, max_iters=20000)
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise MetacalError(f"LMI solvers failed (status {problem.status})")


def _sym(x):
    return (x + x.T) / 2


class _ContinuousLMI:
    """min s s.t. A^T P + P A + 2 alpha P <= s I, I <= P <= kappa_max I (alpha a parameter)."""

    def __init__(self, A: np.ndarray):
        import cvxpy as cp

        n = A.shape[0]
        self.alpha = cp.Parameter(nonneg=False)
        self.P = cp.Variable((n, n), symmetric=True)
        self.s = cp.Variable()
        I = np.eye(n)
        self.prob = cp.Problem(cp.Minimize(self.s), [
            _sym(A.T @ self.P + self.P @ A + 2 * self.alpha * self.P) << self.s * I,
            self.P >> I, self.P << _KAPPA_MAX * I])
        self.scale = max(1.0, float(np.linalg.norm(A, 2)))

    def feasible(self, alpha: float) -> bool:
        self.alpha.value = alpha
        _solve(self.prob)
        return float(self.s.value) < -1e-6 * self.scale


class _DiscreteLMI:
    """min s s.t. M_v^T X M_v - rho^2 X <= s I for all vertices v, I <= X <= kappa_max I."""

    def __init__(self, vertices: Sequence[np.ndarray]):
        import cvxpy as cp

        n = vertices[0].shape[0]
        self.rho2 = cp.Parameter(nonneg=True)
        self.X = cp.Variable((n, n), symmetric=True)
        self.s = cp.Variable()
        I = np.eye(n)
        cons = [_sym(M.T @ self.X @ M - self.rho2 * self.X) << self.s * I for M in vertices]
        cons += [self.X >> I, self.X << _KAPPA_MAX * I]
        self.prob = cp.Problem(cp.Minimize(self.s), cons)

    def feasible(self, rho: float) -> bool:
        self.rho2.value = rho * rho
        _solve(self.prob)
        return float(self.s.value) < -1e-9


def lmi_decay_rate(A: np.ndarray, *, tol: float = 1e-4) -> tuple[float, np.ndarray | None]:
    """Largest ``alpha`` (1/s) with ``A^T P + P A + 2 alpha P < 0`` for some ``P >= I``.

    ``A``: (n, n). Stable (Hurwitz) iff the returned ``alpha > 0``. Bisection to ``tol``
    relative to ``||A||_2``. Returns ``(alpha, P)``. No eigenvalues are used.
    """
    A = np.asarray(A, dtype=float)
    lmi = _ContinuousLMI(A)
    lo, hi = -lmi.scale - 1.0, lmi.scale + 1.0  # P = I is feasible at lo; nothing at hi
    while hi - lo > tol * lmi.scale:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if lmi.feasible(mid) else (lo, mid)
    lmi.feasible(lo)
    return lo, np.array(lmi.P.value)


def lmi_contraction(vertices: np.ndarray | Sequence[np.ndarray], *, tol: float = 1e-4,
                    ) -> tuple[float, np.ndarray]:
    """Smallest ``rho`` with ``M_v^T X M_v <= rho^2 X`` for a common ``X >= I``.

    ``vertices``: one (n, n) array or a list of them (the vertices of a polytope of system
    matrices of ``x_{k+1} = M_k x_k``). ``rho < 1`` certifies exponential stability for any
    switching inside the polytope (Schur stability for a single matrix). Bisection to ``tol``.
    """
    if isinstance(vertices, np.ndarray) and vertices.ndim == 2:
        vertices = [vertices]
    vertices = [np.asarray(M, dtype=float) for M in vertices]
    lmi = _DiscreteLMI(vertices)
    lo, hi = 0.0, max(float(np.linalg.norm(M, 2)) for M in vertices) * (1 + 1e-6) + 1e-9
    if not lmi.feasible(hi):  # should not happen: X = I works
        hi *= 1.01
    while hi - lo > tol * max(hi, 1e-3):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if lmi.feasible(mid) else (mid, hi)
    if lo < 1.0 <= hi and lmi.feasible(1.0 - 1e-7):  # slow but contracting: resolve 1 - rho
        q_ok, q_bad = 1e-7, 1.0 - lo  # feasible at rho = 1 - q_ok, not at 1 - q_bad
        while q_bad / q_ok > 1.0 + tol:
            q = math.sqrt(q_ok * q_bad)
            q_ok, q_bad = (q, q_bad) if lmi.feasible(1.0 - q) else (q_ok, q)
        hi = 1.0 - q_ok
    lmi.feasible(hi)
    return hi, np.array(lmi.X.value)


def _min_condition(constraint_builder, n: int) -> tuple[float, np.ndarray] | None:
    """min kappa s.t. I <= P <= kappa I and the given LMIs in P; None if infeasible."""
    import cvxpy as cp

    P = cp.Variable((n, n), symmetric=True)
    kappa = cp.Variable()
    prob = cp.Problem(cp.Minimize(kappa),
                      [P >> np.eye(n), P << kappa * np.eye(n), *constraint_builder(P)])
    try:
        _solve(prob)
    except MetacalError:
        return None
    if P.value is None:
        return None
    Pv = _sym(np.array(P.value))
    w = np.linalg.eigvalsh(Pv)
    if w[0] <= 0:
        return None
    return float(w[-1] / w[0]), Pv / w[0]


def _is_symmetric(M: np.ndarray) -> bool:
    return bool(np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max())))


# ---------------------------------------------------------------------------------------
# 1. observer
# ---------------------------------------------------------------------------------------


def certify_observer_continuous(L: np.ndarray, gamma_dot_bar: float, noise_bar: float = 0.0,
                                ) -> Certificate:
    """Theorem 1 in continuous time: ``e_dot = -L e - gamma_dot + L n``.

    ``L``: (3, 3) or (n, n), 1/s; ``gamma_dot_bar``: m/s^3; ``noise_bar``: m/s^2.
    Bound ``e_ultimate_m_s2`` on ``||e||_2``.
    """
    L = np.asarray(L, dtype=float)
    u = gamma_dot_bar + float(np.linalg.norm(L, 2)) * noise_bar
    if _is_symmetric(L):
        lam = float(np.linalg.eigvalsh(_sym(L))[0])
        ok = lam > 0
        return Certificate(
            "observer_continuous", ok, lam, None,
            {"e_ultimate_m_s2": u / lam if ok else math.inf},
            f"lambda_min(L) = {lam:.4g} 1/s" + ("" if ok else " <= 0"),
            {"method": "closed form (symmetric L)"}, np.eye(L.shape[0]))
    alpha, P = lmi_decay_rate(-L)
    if alpha <= 0:
        return Certificate("observer_continuous", False, alpha, None,
                           {"e_ultimate_m_s2": math.inf},
                           f"no Lyapunov function: LMI decay rate {alpha:.4g} 1/s <= 0",
                           {"method": "LMI"}, P)
    best, bestP = math.inf, P
    for frac in (0.3, 0.5, 0.7, 0.85, 0.95):
        a = frac * alpha
        res = _min_condition(lambda X, a=a: [_sym(L.T @ X + X @ L - 2 * a * X) >> 0], L.shape[0])
        if res is not None and math.sqrt(res[0]) * u / a < best:
            best, bestP = math.sqrt(res[0]) * u / a, res[1]
    return Certificate("observer_continuous", True, alpha, None, {"e_ultimate_m_s2": best},
                       f"LMI decay rate {alpha:.4g} 1/s", {"method": "LMI + bisection"}, bestP)


def _impulse_sum(A: np.ndarray, kappa: float, rho: float, right: np.ndarray | None = None,
                 n_terms: int = 2000) -> float:
    """Rigorous upper bound of ``sum_{j>=0} ||A^j R||_2`` (``R = right``, default I) given
    ``||A^j|| <= sqrt(kappa) rho^j`` with ``rho < 1``."""
    R = np.eye(A.shape[0]) if right is None else right
    total, AjR = 0.0, R.copy()
    for _ in range(n_terms):
        total += float(np.linalg.norm(AjR, 2))
        AjR = A @ AjR
    return total + math.sqrt(kappa) * float(np.linalg.norm(R, 2)) * rho**n_terms / (1 - rho)


def certify_discrete_map(A: np.ndarray, u_bar: float, h: float, name: str = "discrete",
                         ) -> Certificate:
    """``x_{k+1} = A x_k + u_k`` with ``||u_k|| <= u_bar``: contraction, rate, ultimate bound.

    ``h``: sample time, s (for the rate in 1/s). Bound ``x_ultimate`` in the units of ``u``.
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    if _is_symmetric(A):
        rho, X, kappa = float(np.max(np.abs(np.linalg.eigvalsh(_sym(A))))), np.eye(n), 1.0
        method = "closed form (symmetric)"
    else:
        rho, X = lmi_contraction(A)
        w = np.linalg.eigvalsh(_sym(X))
        kappa, method = float(w[-1] / w[0]), "LMI + bisection"
    spectral_radius = float(np.max(np.abs(np.linalg.eigvals(A))))
    details = {"method": method, "spectral_radius": spectral_radius}
    if rho >= 1:
        return Certificate(name, False, -math.log(rho) / h if rho > 0 else math.inf, rho,
                           {"x_ultimate": math.inf}, f"contraction {rho:.4g} >= 1 per step",
                           details, X)
    bound = math.sqrt(kappa) * u_bar / (1 - rho)
    if method != "closed form (symmetric)":
        for frac in (0.2, 0.5, 0.8):  # trade rate for conditioning
            r = rho + frac * (1 - rho)
            res = _min_condition(lambda P, r=r: [_sym(r * r * P - A.T @ P @ A) >> 0], n)
            if res is not None and math.sqrt(res[0]) * u_bar / (1 - r) < bound:
                bound, X, kappa = math.sqrt(res[0]) * u_bar / (1 - r), res[1], res[0]
        bound = min(bound, _impulse_sum(A, kappa, rho) * u_bar)
    return Certificate(name, True, -math.log(max(rho, 1e-300)) / h, rho,
                       {"x_ultimate": bound, "kappa": kappa},
                       f"contraction {rho:.4g} per step", details, X)


def certify_observer(observer: ObserverGains, h: float, gamma_dot_bar: float,
                     noise_bar: float = 0.0) -> Certificate:
    """Discrete-time Theorem 1 at sample time ``h`` (s) for the discretisation in ``observer``.

    ``gamma_dot_bar``: m/s^3, ``noise_bar``: m/s^2. Bound ``e_ultimate_m_s2`` on ``||e||_2``
    with ``u = h gamma_dot_bar + ||K|| noise_bar``.
    """
    K = observer.discrete_gain(h)
    u = h * gamma_dot_bar + float(np.linalg.norm(K, 2)) * noise_bar
    c = certify_discrete_map(np.eye(3) - K, u, h, "observer_discrete")
    lim = c.limiting
    if not c.certified:
        lam = np.linalg.eigvals(observer.L)
        if np.all(lam.real > 0) and observer.discretization == "euler":
            lim += (f" although L is stable in continuous time: h*max|eig(L)| = "
                    f"{h * np.max(np.abs(lam)):.3g} (euler needs |1 - h eig(L)| < 1)")
    return Certificate(c.name, c.certified, c.decay_rate, c.contraction,
                       {"e_ultimate_m_s2": c.bounds["x_ultimate"],
                        "kappa": c.bounds.get("kappa", math.inf),
                        "K_norm": float(np.linalg.norm(K, 2))},
                       lim, {**c.details, "discretization": observer.discretization}, c.lyapunov)


# ---------------------------------------------------------------------------------------
# network bounds
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NetworkBounds:
    """Bounds of ``phi = net(z)``: ``phi_bar`` (k,) per feature, ``lipschitz`` (2-norm,
    d phi / d z), ``phi_rate_bar`` = ``lipschitz * input_rate`` (1/s)."""

    phi_bar: np.ndarray
    lipschitz: float
    phi_rate_bar: float

    @property
    def k(self) -> int:
        return int(self.phi_bar.size)


def network_bounds(weights: Sequence[tuple[np.ndarray, np.ndarray]], input_rate: float,
                   output_activation: str = "tanh", input_scale: np.ndarray | float = 1.0,
                   ) -> NetworkBounds:
    """Bounds of an MLP ``y_{i+1} = tanh(W_i y_i + b_i)`` (last layer tanh or linear).

    ``weights``: list of ``(W (n_out, n_in), b (n_out,))``; ``input_rate``: bound on
    ``||z_dot||_2`` in input units per s; ``input_scale``: the network sees ``z / input_scale``
    (normalisation), so the Lipschitz constant gains ``1 / min(input_scale)``.
    """
    if not weights:
        raise MetacalError("network has no layers")
    if output_activation not in ("tanh", "linear"):
        raise MetacalError(f"output_activation must be 'tanh' or 'linear', "
                           f"got {output_activation!r}")
    lip = 1.0 / float(np.min(np.asarray(input_scale, dtype=float)))
    hidden_bar = None
    for i, (W, b) in enumerate(weights):
        W, b = np.asarray(W, dtype=float), np.asarray(b, dtype=float).reshape(-1)
        if W.ndim != 2 or b.shape != (W.shape[0],):
            raise MetacalError(f"layer {i}: W must be (n_out, n_in) and b (n_out,)")
        if hidden_bar is not None and W.shape[1] != hidden_bar.size:
            raise MetacalError(f"layer {i}: expects {W.shape[1]} inputs, got {hidden_bar.size}")
        lip *= float(np.linalg.norm(W, 2))
        last = i == len(weights) - 1
        if hidden_bar is None:  # unbounded input: only tanh bounds the first layer
            pre = np.full(W.shape[0], math.inf)
        else:
            pre = np.abs(W) @ hidden_bar + np.abs(b)
        linear = last and output_activation == "linear"
        hidden_bar = pre if linear else np.minimum(np.tanh(pre), 1.0)
    if not np.all(np.isfinite(hidden_bar)):
        raise MetacalError("a linear output layer on an unbounded input has no bound")
    return NetworkBounds(hidden_bar, lip, lip * float(input_rate))


# ---------------------------------------------------------------------------------------
# 2. observer + adaptive law
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AdaptiveAssumptions:
    """Bounds the Theorem-2 certificate needs (all >= 0).

    ``phi_bar``: (k,) box ``|phi_j| <= phi_bar_j``; ``phi_rate_bar``: ``||phi_dot||_2``, 1/s;
    ``s_min`` / ``s_max``: excitation ``s_min I <= G_k <= s_max I`` (``s_max`` defaults to
    ``n_c ||phi_bar||^2``); ``gamma_bar``: ``||gamma||``, m/s^2; ``gamma_dot_bar``: m/s^3;
    ``theta_dot_bar``: ``||theta*_dot||``, m/s^3; ``theta_star_bar``: ``||theta*||``, m/s^2
    (defaults to ``theta_max``); ``noise_bar``: ``||n||``, m/s^2.
    """

    phi_bar: np.ndarray
    phi_rate_bar: float
    s_min: float
    gamma_bar: float
    gamma_dot_bar: float
    theta_dot_bar: float
    noise_bar: float = 0.0
    s_max: float | None = None
    theta_star_bar: float | None = None

    def to_dict(self) -> dict:
        return {"phi_bar": [float(x) for x in np.atleast_1d(self.phi_bar)],
                "phi_rate_bar_1_s": self.phi_rate_bar, "s_min": self.s_min, "s_max": self.s_max,
                "gamma_bar_m_s2": self.gamma_bar, "gamma_dot_bar_m_s3": self.gamma_dot_bar,
                "theta_dot_bar": self.theta_dot_bar, "theta_star_bar": self.theta_star_bar,
                "noise_bar_m_s2": self.noise_bar}


def _phi_block(phi: np.ndarray, axes: int = 3) -> np.ndarray:
    """``blockdiag(phi^T, ...)`` with ``axes`` blocks: (axes, axes * k)."""
    k = phi.size
    out = np.zeros((axes, axes * k))
    for a in range(axes):
        out[a, a * k:(a + 1) * k] = phi
    return out


def joint_vertices(K: np.ndarray, Pm: np.ndarray, sigma: float, h: float, phi_bar: np.ndarray,
                   dphi_bar: float, s_values: Sequence[float], axes: int = 3) -> list[np.ndarray]:
    """Vertices ``M_v`` (axes * (1 + k) square) of ``[e; te]_{k+1} = M [e; te]_k``.

    ``K`` (axes, axes); ``Pm`` (axes k, axes k) diagonal; ``phi_bar`` (k,); ``dphi_bar``
    bound on each ``|phi_{k+1,j} - phi_{k,j}|`` per step; ``s_values``: isotropic Gram
    levels ``G = s I``. ``axes = 1`` gives one decoupled axis (diagonal ``K``).
    """
    k = phi_bar.size
    n = axes * k
    corners = [np.array(c) for c in itertools.product((-1.0, 1.0), repeat=k)]
    scalar_P = np.allclose(Pm, Pm[0, 0] * np.eye(n))
    out = []
    for s in s_values:
        A_th = np.eye(n) - h * (s * Pm + sigma * np.eye(n))
        if scalar_P:  # B = Phi(c phi + delta): one box of half-width |c| phi_bar + dphi
            c = h * (Pm[0, 0] * s + sigma)
            pairs = [(cr * (c * phi_bar + dphi_bar), None) for cr in corners]
        else:
            pairs = [(cp_ * phi_bar, cd * dphi_bar) for cp_ in corners for cd in corners]
        for phi, delta in pairs:
            if delta is None:
                B = _phi_block(phi, axes)
            else:
                B = (_phi_block(delta, axes)
                     - h * _phi_block(phi, axes) @ (s * Pm + sigma * np.eye(n)))
            M = np.zeros((axes + n, axes + n))
            M[:axes, :axes] = np.eye(axes) - K
            M[:axes, axes:] = B
            M[axes:, axes:] = A_th
            out.append(M)
    return out


def certify_adaptive(gains: Gains, assumptions: AdaptiveAssumptions, *, h: float | None = None,
                     joint_lmi: bool = True) -> Certificate:
    """Theorem 2 at sample time ``h`` (default ``gains.dt``): FC observer + concurrent learning.

    Bounds: ``theta_err_ultimate`` (2-norm, units of theta), ``e_ultimate_m_s2``.
    ``joint_lmi=False`` skips the polytopic LMI (the cascade result alone).
    """
    h = gains.dt if h is None else float(h)
    ad: AdaptiveGains = gains.adaptive
    a = assumptions
    phi_bar = np.atleast_1d(np.asarray(a.phi_bar, dtype=float))
    k = phi_bar.size
    n = 3 * k
    Pm = ad.P_matrix(n)
    pd = np.diag(Pm)
    pmin, pmax = float(pd.min()), float(pd.max())
    sigma, n_c = ad.leakage, ad.n_c
    phi2 = float(np.linalg.norm(phi_bar))
    s_max = n_c * phi2**2 if a.s_max is None else float(a.s_max)
    s_min = float(a.s_min)
    if not 0 <= s_min <= s_max:
        raise MetacalError(f"need 0 <= s_min <= s_max, got {s_min}, {s_max}")
    th_star = ad.theta_max if a.theta_star_bar is None else float(a.theta_star_bar)
    if math.isinf(th_star) and sigma > 0:
        raise MetacalError("leakage > 0 needs a finite theta_star_bar (or theta_max)")
    ends = (1 - h * (pmin * s_min + sigma), 1 - h * (pmax * s_max + sigma))
    rho_th = max(abs(ends[0]), abs(ends[1]))
    K = gains.observer.discrete_gain(h)
    obs = certify_discrete_map(np.eye(3) - K, 1.0, h, "observer")
    rho_e = obs.contraction
    kappa_e = obs.bounds.get("kappa", math.inf)
    details = {"n_theta": n, "s_min": s_min, "s_max": s_max, "rho_theta": rho_th,
               "rho_observer": rho_e, "theta_eigen_range": list(ends),
               "projection_nonexpansive": bool(pmin == pmax)}
    bounds = {"theta_err_ultimate": math.inf, "e_ultimate_m_s2": math.inf}
    if rho_th >= 1 or rho_e >= 1:
        if rho_e >= 1:
            lim = f"observer contraction {rho_e:.4g} >= 1"
        elif abs(ends[1]) >= 1 and abs(ends[1]) >= abs(ends[0]):
            lim = (f"h*(P*s_max + leakage) = {h * (pmax * s_max + sigma):.3g} >= 2: the Euler "
                   f"step of the concurrent-learning law overshoots at full excitation "
                   f"(P <= {(2 / h - sigma) / s_max:.3g} needed)")
        else:
            lim = (f"no excitation or leakage: h*(P*s_min + leakage) = "
                   f"{h * (pmin * s_min + sigma):.3g} (theta error does not contract)")
        rate = -math.log(max(rho_th, rho_e, 1e-300)) / h
        return Certificate("adaptive", False, rate, max(rho_th, rho_e), bounds, lim, details)
    # cascade bounds
    g_eff = a.gamma_bar + phi2 * n_c * h * a.theta_dot_bar
    u_th = h * (math.sqrt(pmax * n_c * s_max) * (g_eff + a.noise_bar)
                + (a.theta_dot_bar + sigma * th_star) / math.sqrt(pmin))
    te_ult = math.sqrt(pmax) * u_th / (1 - rho_th)  # ||te||_2 <= sqrt(pmax) ||te||_{P^-1}
    # z = e - Phi te = w - gamma:  z+ = (I-K) z + K (n - Phi te) - (gamma_{k+1} - gamma_k)
    A_e = np.eye(3) - K
    sum_K = _impulse_sum(A_e, kappa_e, rho_e, K)
    sum_I = min(_impulse_sum(A_e, kappa_e, rho_e), math.sqrt(kappa_e) / (1 - rho_e))
    z_ult = sum_K * (a.noise_bar + phi2 * te_ult) + sum_I * h * a.gamma_dot_bar
    e_ult = z_ult + phi2 * te_ult
    bounds = {"theta_err_ultimate": te_ult, "e_ultimate_m_s2": e_ult,
              "residual_tracking_ultimate_m_s2": z_ult, "gamma_eff_m_s2": g_eff}
    rho = max(rho_th, rho_e)
    lim = (f"parameter error contraction {rho_th:.4g} per step" if rho_th >= rho_e
           else f"observer contraction {rho_e:.4g} per step")
    lyap = None
    if joint_lmi:
        s_vals = sorted({s_min, s_max})
        dphi = h * a.phi_rate_bar
        if np.count_nonzero(K - np.diag(np.diag(K))) == 0:  # decoupled axes: (1+k) per axis
            rho_joint, n_v = 0.0, 0
            for ax in sorted({(float(K[i, i]), tuple(pd[i * k:(i + 1) * k])) for i in range(3)}):
                verts = joint_vertices(np.array([[ax[0]]]), np.diag(ax[1]), sigma, h, phi_bar,
                                       dphi, s_vals, axes=1)
                r, X = lmi_contraction(verts, tol=1e-4)
                if r >= rho_joint:
                    rho_joint, lyap = r, X
                n_v += len(verts)
        else:
            verts = joint_vertices(K, Pm, sigma, h, phi_bar, dphi, s_vals)
            rho_joint, lyap = lmi_contraction(verts, tol=1e-4)
            n_v = len(verts)
        details["rho_joint_lmi"] = rho_joint
        details["n_vertices"] = n_v
        if rho_joint >= 1:
            return Certificate("adaptive", False, -math.log(rho_joint) / h, rho_joint, bounds,
                               f"no common Lyapunov function: joint LMI contraction "
                               f"{rho_joint:.4g} >= 1", details, lyap)
        rho = max(rho, rho_joint)
    return Certificate("adaptive", True, -math.log(max(rho, 1e-300)) / h, rho, bounds, lim,
                       details, lyap)


# ---------------------------------------------------------------------------------------
# 3. loop
# ---------------------------------------------------------------------------------------

DFBC_KP = (2.0, 2.0, 1.4)
DFBC_KV = (8.0, 8.0, 5.6)
"""DFBC position/velocity gains, 1/s^2 and 1/s (REFERENCE.md section 2)."""


def second_order_peak_gain(kp: float, kv: float) -> float:
    """Peak-to-peak gain (s^2) of ``e_p'' + kv e_p' + kp e_p = e_d``: the L1 norm of its impulse
    response. Real poles: the response keeps its sign, so it is the DC gain ``1/kp``; complex
    poles ``-a +- i w``: ``coth(pi a / (2 w)) / kp`` (sum over the half-periods of
    ``e^{-a t} |sin(w t)| / w``). Requires ``kp, kv > 0``.
    """
    a, disc = kv / 2.0, kv * kv / 4.0 - kp
    if disc >= 0:
        return 1.0 / kp
    w = math.sqrt(-disc)
    return 1.0 / (kp * math.tanh(math.pi * a / (2 * w)))


def certify_loop(kp: Sequence[float] = DFBC_KP, kv: Sequence[float] = DFBC_KV,
                 e_d_bound: float | None = None) -> Certificate:
    """ISS of the DFBC translational error loop driven by the estimation error ``e_d``.

    ``kp`` (1/s^2), ``kv`` (1/s): per-axis gains. Reports per axis the LMI decay rate (1/s),
    the DC gain ``1/kp`` (s^2, a lower bound) and the peak-to-peak gain ``e_d -> e_p`` (s^2);
    with ``e_d_bound`` (m/s^2, a bound on ``||e_d||_2``) also ``e_p_ultimate_m``.
    """
    rates, gains, dc = [], [], []
    for kpa, kva in zip(kp, kv, strict=True):
        A = np.array([[0.0, 1.0], [-kpa, -kva]])
        alpha, _ = lmi_decay_rate(A, tol=1e-5)
        rates.append(alpha)
        dc.append(1.0 / kpa if kpa != 0 else math.inf)
        gains.append(second_order_peak_gain(kpa, kva) if alpha > 0 else math.inf)
    ok = min(rates) > 0
    bounds = {"peak_gain_e_d_to_e_p_s2": gains, "dc_gain_s2": dc}
    if e_d_bound is not None:
        bounds["e_p_ultimate_m"] = (float(np.linalg.norm(gains)) * e_d_bound if ok else math.inf)
    slow = int(np.argmin(rates))
    lim = f"axis {'xyz'[slow]} decay rate {rates[slow]:.4g} 1/s" + ("" if ok else " <= 0")
    return Certificate("loop", ok, min(rates), None, bounds, lim,
                       {"kp": list(kp), "kv": list(kv), "axis_decay_rate_1_s": rates})


# ---------------------------------------------------------------------------------------
# synthesis
# ---------------------------------------------------------------------------------------


def synthesize_gains(h: float, *, k_max: float = 0.5, s_min: float | None = None,
                     s_max: float | None = None, base: Gains | None = None,
                     discretization: str = "euler") -> Gains:
    """Choose ``L = l I`` (and scalar ``P``) maximising the decay rate at sample time ``h``.

    Noise amplification limit: ``||K||_2 <= k_max`` (``0 < k_max <= 1``; the white-noise
    variance gain of each axis is ``k / (2 - k)``). For the observer the decay rate
    ``-ln|1 - k| / h`` increases with ``k = ||K||`` up to 1, so ``K = k_max I``. With the
    excitation range ``[s_min, s_max]``, ``P`` maximises the parameter contraction rate
    ``max |1 - h (P s + sigma)|`` subject to ``h P s_max <= k_max`` (the same limit on the
    per-step parameter correction). Returns ``base`` (default ``DEFAULT_GAINS``) with these.
    """
    from metacal.symbolic.gains import DEFAULT_GAINS

    if not 0 < k_max <= 1:
        raise MetacalError(f"k_max must be in (0, 1], got {k_max}")
    base = DEFAULT_GAINS.replace(dt=h) if base is None else base.replace(dt=h)
    if discretization == "euler":
        l = k_max / h
    else:
        l = -math.log(1 - k_max) / h if k_max < 1 else 1e3 / h
    out = base.replace(observer=ObserverGains(np.full(3, l), discretization))
    if s_max is not None:
        sigma = base.adaptive.leakage
        s_lo = 0.0 if s_min is None else s_min
        p_opt = 2 * (1 / h - sigma) / (s_lo + s_max)
        p = min(p_opt, k_max / (h * s_max))
        if p <= 0:
            raise MetacalError("no positive P satisfies the limits")
        import dataclasses

        out = out.replace(adaptive=dataclasses.replace(base.adaptive, P=p))
    return out


# ---------------------------------------------------------------------------------------
# everything
# ---------------------------------------------------------------------------------------


def certify(gains: Gains, *, gamma_dot_bar: float = 5.0, noise_bar: float = 0.0,
            adaptive: AdaptiveAssumptions | None = None, kp: Sequence[float] = DFBC_KP,
            kv: Sequence[float] = DFBC_KV, joint_lmi: bool = True) -> Report:
    """All certificates of ``gains`` at ``gains.dt``.

    ``gamma_dot_bar`` (m/s^3) and ``noise_bar`` (m/s^2) bound the disturbance rate and the
    measurement noise; ``adaptive`` adds the Theorem-2 certificate. The loop bound uses the
    observer (or joint) ultimate error bound.
    """
    parts = [certify_observer_continuous(gains.observer.L, gamma_dot_bar, noise_bar),
             certify_observer(gains.observer, gains.dt, gamma_dot_bar, noise_bar)]
    e_bound = parts[1].bounds["e_ultimate_m_s2"]
    assumptions = {"gamma_dot_bar_m_s3": gamma_dot_bar, "noise_bar_m_s2": noise_bar}
    if adaptive is not None:
        ad = certify_adaptive(gains, adaptive, joint_lmi=joint_lmi)
        parts.append(ad)
        e_bound = ad.bounds["e_ultimate_m_s2"]
        assumptions["adaptive"] = adaptive.to_dict()
    parts.append(certify_loop(kp, kv, e_bound if math.isfinite(e_bound) else None))
    return Report(gains.dt, tuple(parts), assumptions)


# ---------------------------------------------------------------------------------------
# reference recursions (to check certificates against simulated errors)
# ---------------------------------------------------------------------------------------


def simulate_observer_error(K: np.ndarray, d: np.ndarray, noise: np.ndarray | None = None,
                            d_model: np.ndarray | None = None, d_hat0: np.ndarray | None = None,
                            ) -> np.ndarray:
    """Run ``w_{k+1} = w_k + K (d_k + n_k - d_hat_k)``, ``d_hat = d_model + w``.

    ``d``, ``noise``, ``d_model``: (T, 3), m/s^2. Returns ``e = d_hat - d`` (T, 3). This is
    the recursion the estimators implement, for checking certificates; it is not an estimator.
    """
    d = np.asarray(d, dtype=float)
    T = d.shape[0]
    noise = np.zeros_like(d) if noise is None else np.asarray(noise, dtype=float)
    d_model = np.zeros_like(d) if d_model is None else np.asarray(d_model, dtype=float)
    d_hat = np.zeros(3) if d_hat0 is None else np.asarray(d_hat0, dtype=float)
    w = d_hat - d_model[0]
    e = np.empty_like(d)
    for k in range(T):
        d_hat = d_model[k] + w
        e[k] = d_hat - d[k]
        w = w + K @ (d[k] + noise[k] - d_hat)
    return e


def simulate_adaptive_error(gains: Gains, phi: np.ndarray, d: np.ndarray, theta_star: np.ndarray,
                            noise: np.ndarray | None = None, h: float | None = None,
                            ) -> tuple[np.ndarray, np.ndarray]:
    """FC observer + concurrent learning (``gamma_track = 0``), as in the module docstring.

    ``phi``: (T, k) features; ``d``: (T, 3) true disturbance, m/s^2; ``theta_star``: (T, 3k);
    ``noise``: (T, 3). Buffer: the last ``n_c`` samples up to and including k. Starts from
    ``theta = 0``, ``d_hat = 0``. Returns ``(e (T, 3), theta_err (T, 3k))``.
    """
    h = gains.dt if h is None else h
    ad = gains.adaptive
    T, k = phi.shape
    Pm = ad.P_matrix(3 * k)
    K = gains.observer.discrete_gain(h)
    noise = np.zeros_like(d) if noise is None else noise
    Phis = np.stack([_phi_block(p) for p in phi])  # (T, 3, 3k)
    dm = d + noise
    theta = np.zeros(3 * k)
    w = np.zeros(3)
    e = np.empty((T, 3))
    te = np.empty((T, 3 * k))
    for j in range(T):
        d_model = Phis[j] @ theta
        d_hat = d_model + w
        e[j], te[j] = d_hat - d[j], theta - theta_star[j]
        lo = max(0, j - ad.n_c + 1)
        Ph, Dm = Phis[lo:j + 1], dm[lo:j + 1]
        grad = np.einsum("tai,ta->i", Ph, Dm - Ph @ theta)
        w = w + K @ (dm[j] - d_hat)
        theta_new = theta + h * (Pm @ grad - ad.leakage * theta)
        nrm = np.linalg.norm(theta_new)
        if nrm > ad.theta_max:
            theta_new *= ad.theta_max / nrm
        theta = theta_new
    return e, te
