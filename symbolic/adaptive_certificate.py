r"""Certificate of the FC observer with the concurrent-learning law (paper Theorem 2).

Notation, the error recursion of the observer alone and the bounds it gives are in
:mod:`metacal.symbolic.stability` (part 1); units as there (``d`` m/s^2, ``h`` s, ``phi``
dimensionless, ``theta`` m/s^2).

2. FC observer + concurrent learning (paper Theorem 2)
------------------------------------------------------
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
  (:func:`~metacal.symbolic.lmi.lmi_contraction`), bisection on ``rho``. ``M`` is
  multi-affine in these parameters, so the vertex LMIs hold on the whole polytope. The ``G``
  segment is isotropic excitation; the cascade bounds below hold for any
  ``smin I <= G <= smax I``.
* Ultimate bounds (cascade, rigorous): ``||te||_{P^-1} <= u_th / (1 - rho_th)`` with
  ``u_th = h [sqrt(pmax n_c smax) (gbar' + nbar) + (thdot + sigma thstar) / sqrt(pmin)]``
  (``||sum_i Phi_i^T v_i|| <= sqrt(lambda_max(S) n_c) max ||v_i||``). The coupling
  telescopes: ``z = e - Phi te = w - gamma`` obeys
  ``z_{k+1} = (I - K) z_k + K (n_k - Phi_k te_k) - (gamma_{k+1} - gamma_k)``, so
  ``||z|| <= sum_j ||(I-K)^j K|| (nbar + phibar_2 te_ult) + sum_j ||(I-K)^j|| h gdot`` and
  ``||e|| <= ||z|| + phibar_2 te_ult`` (``phibar_2 = ||phi_bar||_2``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from metacal import MetacalError
from metacal.io import check_allocation
from metacal.symbolic.certificate import Certificate
from metacal.symbolic.contraction import certify_discrete_map, impulse_sum
from metacal.symbolic.gains import AdaptiveGains, Gains
from metacal.symbolic.lmi import lmi_contraction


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
        """The bounds as a plain mapping (JSON-ready; units in the key names)."""
        return {"phi_bar": [float(x) for x in np.atleast_1d(self.phi_bar)],
                "phi_rate_bar_1_s": self.phi_rate_bar, "s_min": self.s_min, "s_max": self.s_max,
                "gamma_bar_m_s2": self.gamma_bar, "gamma_dot_bar_m_s3": self.gamma_dot_bar,
                "theta_dot_bar": self.theta_dot_bar, "theta_star_bar": self.theta_star_bar,
                "noise_bar_m_s2": self.noise_bar}


def phi_block(phi: np.ndarray, axes: int = 3) -> np.ndarray:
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
                B = phi_block(phi, axes)
            else:
                B = (phi_block(delta, axes)
                     - h * phi_block(phi, axes) @ (s * Pm + sigma * np.eye(n)))
            M = np.zeros((axes + n, axes + n))
            M[:axes, :axes] = np.eye(axes) - K
            M[:axes, axes:] = B
            M[axes:, axes:] = A_th
            out.append(M)
    return out


def certificate_bytes(k: int, joint_lmi: bool = True) -> float:
    """Memory (bytes) :func:`certify_adaptive` needs for a basis of ``k`` features: the dense
    ``3k`` square gain and error matrices and, with the joint LMI, its vertices (``2^k`` sign
    corners per Gram level, two levels, ``3 (1 + k)`` square each); ``inf`` when ``2^k``
    exceeds a float."""
    dense = 4 * 8.0 * (3.0 * k) ** 2
    if not joint_lmi:
        return dense
    corners = math.inf if k > 1000 else 2.0 ** k
    return dense + 2 * corners * 8.0 * (3.0 * (1 + k)) ** 2


MAX_JOINT_VERTICES = 2048
"""The most vertices the joint LMI is attempted with. Its polytope has ``2^k`` sign corners
per Gram level (``4^k`` with a diagonal, non-scalar ``P``), so the SDP grows exponentially with
the basis: a basis of 8 features (512 vertices) takes about a minute here, one of 13 (16 384)
did not finish in 10 minutes and took 9 GB. Above the limit the certificate is refused in one
line instead of hanging; the cascade result (``joint_lmi=False``) stays available."""


def joint_vertex_count(k: int, scalar_P: bool, levels: int = 2) -> float:
    """The joint LMI's vertex count for a basis of ``k`` features (:func:`joint_vertices`)."""
    return levels * (2.0 if scalar_P else 4.0) ** min(k, 1000)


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
    check_allocation(certificate_bytes(k, joint_lmi),
                     f"the adaptive certificate of a basis of {k} features")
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
    sum_K = impulse_sum(A_e, kappa_e, rho_e, K)
    sum_I = min(impulse_sum(A_e, kappa_e, rho_e), math.sqrt(kappa_e) / (1 - rho_e))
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
        n_vert = joint_vertex_count(k, bool(np.allclose(Pm, Pm[0, 0] * np.eye(n))), len(s_vals))
        if n_vert > MAX_JOINT_VERTICES:
            raise MetacalError(
                f"the cascade certificate holds, but the joint LMI of a basis of {k} features "
                f"has {n_vert:.4g} vertices (limit {MAX_JOINT_VERTICES}), an SDP that does not "
                "finish: certify without it (`metacal verify --no-joint-lmi`, the cascade "
                "certificate alone)")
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
