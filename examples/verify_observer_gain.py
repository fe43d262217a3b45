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
# # Certifying the FC observer gain (paper Theorem 1)
#
# The discrete FC observer / DO runs `w_{k+1} = w_k + K (d_meas_k - d_hat_k)` with
# `K = h L` (euler). Its error obeys `e_{k+1} = (I - K) e_k - (gamma_{k+1} - gamma_k) + K n_k`.
# `metacal.symbolic.stability.certify_observer` returns the contraction of `I - K` and the
# ultimate bound `(h gdot + ||K|| nbar) / (1 - rho)` (m/s^2). Here we plot the certified
# envelope against the simulated error for a disturbance with bounded rate `gdot` (m/s^3).

# %%
import argparse
import os
import sys

import matplotlib.pyplot as plt
import numpy as np

from metacal.symbolic import stability as st
from metacal.symbolic.error_recursion import simulate_observer_error
from metacal.symbolic.gains import DEFAULT_GAINS, Gains, ObserverGains


# %%
def disturbance(T: int, h: float, gdot: float, seed: int = 0) -> np.ndarray:
    """(T, 3) disturbance, m/s^2: a ramp (the worst case) then smooth sines, rate <= gdot."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * h
    d = np.zeros((T, 3))
    for f in (0.2, 0.7, 1.5):
        d += rng.normal(size=3) * np.sin(2 * np.pi * f * t[:, None] + rng.uniform(0, 6, 3))
    d *= h * gdot / np.linalg.norm(np.diff(d, axis=0), axis=1).max()
    ramp = np.outer(np.minimum(t, t[T // 2]) * gdot, [1.0, 0.0, 0.0])  # rate gdot, then hold
    d[: T // 2] = ramp[: T // 2] + d[0]
    d[T // 2:] += ramp[T // 2] + d[0] - d[T // 2]
    return d


def run(gains: Gains = DEFAULT_GAINS, gdot: float = 5.0, smoke: bool = False, out=None) -> dict:
    h = gains.dt
    T = 300 if smoke else 1500
    d = disturbance(T, h, gdot)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    summary = {}
    for label, obs in (("L = diag(gains)", gains.observer),
                       ("L general", ObserverGains([[5.0, 2.0, 0.0], [-1.0, 4.0, 1.0],
                                                    [0.0, 0.5, 3.0]])),
                       ("L = 2 (outside the first certificate)", ObserverGains([2.0] * 3))):
        cert = st.certify_observer(obs, h, gdot)
        e = np.linalg.norm(simulate_observer_error(obs.discrete_gain(h), d), axis=1)
        env = (np.sqrt(cert.bounds["kappa"]) * cert.contraction ** np.arange(T) * e[0]
               + cert.bounds["e_ultimate_m_s2"])
        summary[label] = {"certified": cert.certified, "bound": cert.bounds["e_ultimate_m_s2"],
                          "max_error": float(e.max()), "inside": bool(np.all(e <= env + 1e-9))}
        line, = ax.plot(np.arange(T) * h, e, label=f"{label}: |e|")
        ax.axhline(cert.bounds["e_ultimate_m_s2"], ls="--", color=line.get_color())
    ax.set(xlabel="t [s]", ylabel="|e| [m/s^2]", title=f"FC observer error vs certified bound, "
           f"gdot = {gdot} m/s^3, h = {h} s")
    ax.legend(fontsize=7)
    if out:
        os.makedirs(out, exist_ok=True)
        fig.savefig(os.path.join(out, "verify_observer_gain.png"), dpi=120)
    if "ipykernel" not in sys.modules:
        plt.close(fig)
    return summary


# %%
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="FC observer gain: certified bound vs simulation")
    p.add_argument("--gains", help="gains TOML")
    p.add_argument("--gamma-dot", type=float, default=5.0, help="disturbance rate bound, m/s^3")
    p.add_argument("--smoke", action="store_true", help="short run for tests")
    p.add_argument("--out", help="directory for the figure")
    args = p.parse_args(argv)
    gains = Gains.load_toml(args.gains) if args.gains else DEFAULT_GAINS
    summary = run(gains, args.gamma_dot, args.smoke, args.out)
    for k, v in summary.items():
        print(f"{k:40s} certified={v['certified']} bound={v['bound']:.3f} "
              f"max|e|={v['max_error']:.3f} inside={v['inside']}")
    return 0 if all(v["inside"] for v in summary.values() if v["certified"]) else 1


# %%
if __name__ == "__main__":
    if "ipykernel" in sys.modules:  # executed as a notebook
        summary = run(smoke=os.environ.get("METACAL_SMOKE") == "1")
        assert all(v["inside"] for v in summary.values() if v["certified"]), summary
        print(summary)
    else:
        sys.exit(main())
