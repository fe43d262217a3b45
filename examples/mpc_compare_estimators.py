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
# # DFBC and MPC with every estimator
#
# The paper's lemniscate with the Table I plant mismatch (true mass 1.13 kg for the 0.83 kg
# nominal model, drag, a constant force), IMU-track sensors, 50 Hz control. Every estimator of
# the benchmark feeds its estimate `d_hat` (m/s^2, world ENU) forward to two trackers:
#
# - the DFBC (`metacal.mpc.dfbc`), which adds `d_hat` to its thrust request;
# - the RTI-NMPC (`metacal.mpc.rti`, horizon 20 x 0.05 s, DAQP), which holds `d_hat` in its
#   prediction model over the horizon, with the DFBC as its hot-standby fallback.
#
# Gains: the built-in defaults (`metacal.symbolic.gains.DEFAULT_GAINS`), the same for both
# trackers, so the comparison isolates the tracker (the tuned comparison is
# `metacal bench table1 --controller dfbc|mpc`). Printed: the tracking RMSE (m) and the
# estimation RMSE (m/s^2) per tracker and estimator; figures: both RMSEs per estimator, and
# the position error over time of the best and the worst estimator under each tracker.

# %%
import argparse
import os
import sys

import matplotlib.pyplot as plt
import numpy as np

from metacal.mpc.batch import BatchMPC
from metacal.mpc.dfbc import DFBC
from metacal.sim import metrics, scenarios
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic import registry
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.params import preset

CONTROLLERS = ("dfbc", "mpc")


# %%
def trackers(params, trajectory, dt_inner: float) -> dict:
    """The two trackers (built once, reset by every closed loop)."""
    dfbc = DFBC(params, dt_inner)
    return {"dfbc": dfbc, "mpc": BatchMPC(params, trajectory=trajectory, fallback=dfbc)}


def closed_loop(tracker, estimator: str, duration: float, params, sc) -> dict:
    """One closed loop of ``tracker`` on the scenario ``sc`` with ``d_hat`` fed forward;
    returns the flight log of rollout 0 (``t`` s, ``x_true`` (T, 13), ``p_ref`` (T, 3) m,
    ``d_hat``/``d_true`` (T, 3) m/s^2)."""
    cfg = RunConfig(duration=duration, feedforward=True)
    est = None if estimator == "none" else build_estimator(estimator, params, "imu")
    log = run_closed_loop(params, sc.trajectory, tracker, est, x0=sc.x0, config=cfg,
                          mismatch=sc.mismatch, force=sc.force,
                          sensors=Sensors(SensorConfig(track="imu")))
    return log.flight_log(0)


def run(smoke: bool = False, out: str | None = None) -> dict:
    """Every (tracker, estimator) pair; returns ``{tracker: {estimator: {"tracking_rmse",
    "estimation_rmse"}}}`` and draws the two figures (saved into ``out`` when given)."""
    duration = 0.6 if smoke else 7.5
    methods = list(registry.BENCHMARK_METHODS)
    params = preset("paper")
    sc = scenarios.build_scenario("lemniscate", params, "paper")
    tr = trackers(params, sc.trajectory, RunConfig().dt_inner)
    res, errs = {}, {}
    for controller in CONTROLLERS:
        res[controller], errs[controller] = {}, {}
        for m in methods:
            fl = closed_loop(tr[controller], m, duration, params, sc)
            e_p = fl["x_true"][:, 0:3] - fl["p_ref"]
            e_d = fl["d_hat"] - fl["d_true"]
            res[controller][m] = {"tracking_rmse": float(metrics.rmse(e_p)),
                                  "estimation_rmse": float(metrics.rmse(e_d))}
            errs[controller][m] = (fl["t"], np.linalg.norm(e_p, axis=1))
    fig1, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    x = np.arange(len(methods))
    for i, controller in enumerate(CONTROLLERS):
        for ax, key, unit in ((axes[0], "tracking_rmse", "m"),
                              (axes[1], "estimation_rmse", "m/s^2")):
            ax.bar(x + (i - 0.5) * 0.4, [res[controller][m][key] for m in methods], 0.4,
                   label=controller)
            ax.set(ylabel=f"{key.replace('_', ' ')} [{unit}]", yscale="log")
    for ax in axes:
        ax.set_xticks(x, methods, rotation=45, ha="right", fontsize=8)
        ax.legend(fontsize=8)
    fig1.suptitle(f"lemniscate, paper mismatch, IMU track, {duration:g} s, default gains")
    fig1.tight_layout()
    fig2, axes = plt.subplots(1, 2, figsize=(10, 3.2), sharey=True)
    for ax, controller in zip(axes, CONTROLLERS):
        ranked = sorted(methods, key=lambda m: res[controller][m]["tracking_rmse"])
        for m in (ranked[0], ranked[-1]):
            t, e = errs[controller][m]
            ax.plot(t, e, label=f"{m} ({res[controller][m]['tracking_rmse']:.3f} m)")
        ax.set(title=controller, xlabel="t [s]", ylabel="|p - p_ref| [m]")
        ax.legend(fontsize=8)
    fig2.tight_layout()
    if out:
        os.makedirs(out, exist_ok=True)
        fig1.savefig(os.path.join(out, "rmse_per_estimator.png"), dpi=110)
        fig2.savefig(os.path.join(out, "tracking_error_best_worst.png"), dpi=110)
    if "ipykernel" not in sys.modules:
        plt.close(fig1)
        plt.close(fig2)
    return res


def table(res: dict) -> str:
    """The printed table: tracking RMSE (m) and estimation RMSE (m/s^2) per tracker."""
    methods = list(next(iter(res.values())))
    lines = [f"{'estimator':14s} " + " ".join(f"{c + ' trk [m]':>13s} {c + ' est':>9s}"
                                              for c in res)]
    for m in methods:
        lines.append(f"{m:14s} " + " ".join(
            f"{res[c][m]['tracking_rmse']:13.4f} {res[c][m]['estimation_rmse']:9.3f}"
            for c in res))
    return "\n".join(lines)


# %%
def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description="DFBC and MPC with every estimator")
    p.add_argument("--smoke", action="store_true", help="short runs for tests")
    p.add_argument("--out", help="directory for the figures")
    args = p.parse_args(argv)
    res = run(args.smoke, args.out)
    print(table(res))
    return res


# %%
if __name__ == "__main__":
    if "ipykernel" in sys.modules:  # executed as a notebook
        results = run(smoke=os.environ.get("METACAL_SMOKE") == "1")
        print(table(results))
    else:
        main()
