# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Certifying the concurrent-learning law with the FC observer (paper Theorem 2)
#
# `theta_{k+1} = Proj(theta_k + h [P sum_i Phi_i^T (d_meas_i - Phi_i theta_k) - sigma theta_k])`
# and the FC observer on top. The parameter error contracts at
# `max |1 - h (P s + sigma)|` over the excitation range `s_min <= eig(G) <= s_max`;
# the joint `[e; theta_err]` system is checked with a common Lyapunov LMI over the
# feature polytope. We measure the assumptions on a synthetic run (tanh features, slowly
# varying `theta*`, small residual `gamma`), certify, and plot errors against the bounds.
# A gain with `h P s_max > 2` is rejected, and the simulation shows why.

# %%
import argparse
import os
import sys

import matplotlib.pyplot as plt
import numpy as np

from metacal.symbolic import stability as st
from metacal.symbolic.error_recursion import simulate_adaptive_error
from metacal.symbolic.gains import DEFAULT_GAINS, AdaptiveGains

H = DEFAULT_GAINS.dt


# %%
def scenario(T: int, k: int = 2, seed: int = 0):
    """Features phi (T, k), theta* (T, 3k), residual gamma (T, 3) and d (T, 3), m/s^2."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * H
    z = np.stack([np.sin(2 * np.pi * f * t + p) for f, p in zip((2.3, 3.7, 1.1)[:k], (0, 1, 2))], 1)
    phi = np.tanh(1.5 * z + 0.3)
    theta_star = np.tile(rng.normal(size=3 * k), (T, 1)) + 0.3 * np.sin(0.2 * t)[:, None]
    gamma = 0.05 * np.stack([np.sin(1.7 * t), np.cos(1.3 * t), np.sin(0.9 * t)], 1)
    d = np.einsum("tai,ti->ta", np.stack([st.phi_block(p) for p in phi]), theta_star) + gamma
    return phi, theta_star, gamma, d


def measured_assumptions(phi, theta_star, gamma, n_c) -> st.AdaptiveAssumptions:
    grams = [sum(np.outer(p, p) for p in phi[j - n_c + 1:j + 1]) for j in range(n_c - 1, len(phi))]
    eig = np.array([np.linalg.eigvalsh(G) for G in grams])
    rate = lambda x: float(np.linalg.norm(np.diff(x, axis=0), axis=1).max() / H)  # noqa: E731
    return st.AdaptiveAssumptions(
        phi_bar=np.abs(phi).max(0), phi_rate_bar=rate(phi), s_min=float(eig[:, 0].min()),
        s_max=float(eig[:, -1].max()), gamma_bar=float(np.linalg.norm(gamma, axis=1).max()),
        gamma_dot_bar=rate(gamma), theta_dot_bar=rate(theta_star),
        theta_star_bar=float(np.linalg.norm(theta_star, axis=1).max()))


def run(P: float = 3.0, smoke: bool = False, out=None) -> dict:
    T = 600 if smoke else 4000
    phi, theta_star, gamma, d = scenario(T)
    gains = DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=P, n_c=10, theta_max=1e3))
    a = measured_assumptions(phi, theta_star, gamma, gains.adaptive.n_c)
    cert = st.certify_adaptive(gains, a)
    e, te = simulate_adaptive_error(gains, phi, d, theta_star)
    t = np.arange(T) * H
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    axes[0].semilogy(t, np.linalg.norm(te, axis=1), label="|theta error|")
    axes[1].semilogy(t, np.linalg.norm(e, axis=1), label="|e| (FC observer)")
    n0 = gains.adaptive.n_c
    summary = {"certified": cert.certified, "limiting": cert.limiting,
               "rho_theta": cert.details.get("rho_theta"),
               "rho_joint_lmi": cert.details.get("rho_joint_lmi"), "inside": None}
    if cert.certified:
        env = (cert.details["rho_theta"] ** np.arange(T - n0) * np.linalg.norm(te[n0])
               + cert.bounds["theta_err_ultimate"])
        axes[0].semilogy(t[n0:], env, "--", label="certified envelope")
        axes[1].axhline(cert.bounds["e_ultimate_m_s2"], ls="--", label="certified bound")
        summary["inside"] = bool(np.all(np.linalg.norm(te[n0:], axis=1) <= env)
                                 and np.linalg.norm(e[T // 2:], axis=1).max()
                                 <= cert.bounds["e_ultimate_m_s2"])
        summary.update(theta_bound=cert.bounds["theta_err_ultimate"],
                       e_bound=cert.bounds["e_ultimate_m_s2"],
                       e_final=float(np.linalg.norm(e[-50:], axis=1).max()))
    for ax in axes:
        ax.set_xlabel("t [s]")
        ax.legend(fontsize=7)
    fig.suptitle(f"P = {P}: {'certified' if cert.certified else 'NOT certified'}")
    if out:
        os.makedirs(out, exist_ok=True)
        fig.savefig(os.path.join(out, f"verify_adaptive_law_P{P:g}.png"), dpi=120)
    if "ipykernel" not in sys.modules:
        plt.close(fig)
    return summary


# %%
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="adaptive law: certified bounds vs simulation")
    p.add_argument("--P", type=float, default=3.0, help="adaptation gain (scalar)")
    p.add_argument("--smoke", action="store_true", help="short run for tests")
    p.add_argument("--out", help="directory for the figure")
    args = p.parse_args(argv)
    s = run(args.P, args.smoke, args.out)
    print(s)
    return 0 if (not s["certified"] or s["inside"]) else 1


# %%
if __name__ == "__main__":
    if "ipykernel" in sys.modules:  # executed as a notebook
        smoke = os.environ.get("METACAL_SMOKE") == "1"
        good = run(3.0, smoke)
        assert good["certified"] and good["inside"], good
        print(good)
        bad = run(20.0, smoke)  # h P s_max > 2
        assert not bad["certified"], bad
        print(bad)
    else:
        sys.exit(main())
