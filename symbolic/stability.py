r"""Gain certificates: Lyapunov/LMI checks of the estimators at the real sample time.

Modules: result types :mod:`~metacal.symbolic.certificate`, LMI solving
:mod:`~metacal.symbolic.lmi` (Clarabel's semidefinite cone), linear discrete maps
:mod:`~metacal.symbolic.contraction`, the adaptive law
:mod:`~metacal.symbolic.adaptive_certificate`, feature-network bounds
:mod:`~metacal.symbolic.network_bounds`; this module holds the observer and loop
certificates, the gain synthesis and :func:`certify` (all of them for one gain set).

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

2. FC observer + concurrent learning (paper Theorem 2): see
:mod:`metacal.symbolic.adaptive_certificate`.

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

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from metacal import MetacalError
from metacal.symbolic.adaptive_certificate import (
    AdaptiveAssumptions,
    certify_adaptive,
    joint_vertices,
    phi_block,
)
from metacal.symbolic.certificate import Certificate, Report
from metacal.symbolic.contraction import certify_discrete_map
from metacal.symbolic.gains import Gains, ObserverGains
from metacal.symbolic.lmi import (
    is_symmetric,
    lmi_contraction,
    lmi_decay_rate,
    min_condition,
    sym,
)

__all__ = ["AdaptiveAssumptions", "Certificate", "LoopGains", "Report", "certify",
           "certify_adaptive", "certify_discrete_map", "certify_loop", "certify_observer",
           "certify_observer_continuous", "joint_vertices", "lmi_contraction", "lmi_decay_rate",
           "phi_block", "second_order_peak_gain", "synthesize_gains"]



def certify_observer_continuous(L: np.ndarray, gamma_dot_bar: float, noise_bar: float = 0.0,
                                ) -> Certificate:
    """Theorem 1 in continuous time: ``e_dot = -L e - gamma_dot + L n``.

    ``L``: (3, 3) or (n, n), 1/s; ``gamma_dot_bar``: m/s^3; ``noise_bar``: m/s^2.
    Bound ``e_ultimate_m_s2`` on ``||e||_2``.
    """
    L = np.asarray(L, dtype=float)
    u = gamma_dot_bar + float(np.linalg.norm(L, 2)) * noise_bar
    if is_symmetric(L):
        lam = float(np.linalg.eigvalsh(sym(L))[0])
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
        res = min_condition(lambda X, a=a: [sym(L.T @ X + X @ L - 2 * a * X)], L.shape[0])
        if res is not None and math.sqrt(res[0]) * u / a < best:
            best, bestP = math.sqrt(res[0]) * u / a, res[1]
    return Certificate("observer_continuous", True, alpha, None, {"e_ultimate_m_s2": best},
                       f"LMI decay rate {alpha:.4g} 1/s", {"method": "LMI + bisection"}, bestP)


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
# 3. loop
# ---------------------------------------------------------------------------------------

class LoopGains(Protocol):
    """The translational gains of the tracker under certification (e.g.
    :class:`metacal.mpc.dfbc.DFBCGains`): ``kp`` (3,) 1/s^2 and ``kv`` (3,) 1/s per axis."""

    kp: Sequence[float]
    kv: Sequence[float]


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


def certify_loop(dfbc: LoopGains, e_d_bound: float | None = None) -> Certificate:
    """ISS of the DFBC translational error loop driven by the estimation error ``e_d``.

    ``dfbc``: the controller's own gains object (``kp`` 1/s^2, ``kv`` 1/s per axis). Reports
    per axis the LMI decay rate (1/s), the DC gain ``1/kp`` (s^2, a lower bound) and the
    peak-to-peak gain ``e_d -> e_p`` (s^2); with ``e_d_bound`` (m/s^2, a bound on
    ``||e_d||_2``) also ``e_p_ultimate_m``.
    """
    kp = [float(v) for v in np.asarray(dfbc.kp, dtype=float).reshape(-1)]
    kv = [float(v) for v in np.asarray(dfbc.kv, dtype=float).reshape(-1)]
    if len(kp) != 3 or len(kv) != 3:
        raise MetacalError(f"loop gains need 3 kp and 3 kv, got {len(kp)} and {len(kv)}")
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


def certify(gains: Gains, *, dfbc: LoopGains, gamma_dot_bar: float = 5.0,
            noise_bar: float = 0.0, adaptive: AdaptiveAssumptions | None = None,
            joint_lmi: bool = True) -> Report:
    """All certificates of ``gains`` at ``gains.dt`` with the tracker gains ``dfbc``.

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
    parts.append(certify_loop(dfbc, e_bound if math.isfinite(e_bound) else None))
    return Report(gains.dt, tuple(parts), assumptions)
