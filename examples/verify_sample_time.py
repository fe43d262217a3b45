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
# # Sample-time effects: stable in continuous time, unstable at 50 Hz
#
# `e_dot = -L e` is stable for every `L > 0`, but the euler-discretised observer
# `e_{k+1} = (I - h L) e_k` needs `|1 - h lambda| < 1`, i.e. `h lambda < 2`. At
# `h = 0.02 s` a gain `L = 120 1/s` gives contraction `|1 - 2.4| = 1.4`: rejected. The exact
# discretisation `K = I - expm(-h L)` is stable for any `L > 0`. We sweep `L` and plot the
# certified contraction per step and the ultimate bound for both discretisations.

# %%
import argparse
import os
import sys

import matplotlib.pyplot as plt
import numpy as np

from metacal.symbolic import stability as st
from metacal.symbolic.error_recursion import simulate_observer_error
from metacal.symbolic.gains import ObserverGains


# %%
def run(h: float = 0.02, gdot: float = 5.0, smoke: bool = False, out=None) -> dict:
    ls = np.linspace(1.0, 140.0, 15 if smoke else 70)
    res = {}
    for disc in ("euler", "exact"):
        rho, bound = [], []
        for lam in ls:
            c = st.certify_observer(ObserverGains([lam] * 3, disc), h, gdot)
            rho.append(c.contraction)
            bound.append(c.bounds["e_ultimate_m_s2"])
        res[disc] = (np.array(rho), np.array(bound))
    c120 = st.certify_observer(ObserverGains([120.0] * 3), h, gdot)
    cont = st.certify_observer_continuous(np.diag([120.0] * 3), gdot)
    e = simulate_observer_error(ObserverGains([120.0] * 3).discrete_gain(h),
                                   np.outer(np.arange(60) * h * gdot, [1.0, 0.0, 0.0]),
                                   d_hat0=np.array([0.1, 0.0, 0.0]))
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for disc, (rho, bound) in res.items():
        axes[0].plot(ls, rho, label=disc)
        axes[1].semilogy(ls, np.where(np.isfinite(bound), bound, np.nan), label=disc)
    axes[0].axhline(1.0, color="k", lw=0.8)
    axes[0].axvline(2 / h, color="r", ls=":", label="h L = 2")
    axes[0].set(xlabel="L [1/s]", ylabel="contraction per step")
    axes[1].set(xlabel="L [1/s]", ylabel="ultimate bound [m/s^2]")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.suptitle(f"h = {h} s, gdot = {gdot} m/s^3")
    if out:
        os.makedirs(out, exist_ok=True)
        fig.savefig(os.path.join(out, "verify_sample_time.png"), dpi=120)
    if "ipykernel" not in sys.modules:
        plt.close(fig)
    return {"L120_continuous_certified": cont.certified, "L120_euler_certified": c120.certified,
            "L120_euler_contraction": c120.contraction,
            "L120_error_after_60_steps": float(np.linalg.norm(e[-1])),
            "euler_limit_L": float(ls[np.argmax(res["euler"][0] >= 1)]),
            "exact_all_certified": bool(np.all(res["exact"][0] < 1))}


# %%
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="observer gain vs sample time")
    p.add_argument("--dt", type=float, default=0.02, help="sample time, s")
    p.add_argument("--smoke", action="store_true", help="short run for tests")
    p.add_argument("--out", help="directory for the figure")
    args = p.parse_args(argv)
    s = run(args.dt, smoke=args.smoke, out=args.out)
    print(s)
    return 0 if (s["L120_continuous_certified"] and not s["L120_euler_certified"]) else 1


# %%
if __name__ == "__main__":
    if "ipykernel" in sys.modules:  # executed as a notebook
        s = run(smoke=os.environ.get("METACAL_SMOKE") == "1")
        assert s["L120_continuous_certified"] and not s["L120_euler_certified"], s
        print(s)
    else:
        sys.exit(main())
