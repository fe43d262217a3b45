"""The main job of ``metacal demo``: Table I (IMU track), the push-rod forces, the
reproduction mode (ideal track, the paper's gains), the MPC against the DFBC and the report
(``report.md``, ``results.json``) into one directory, with the shipped (or given) models.
"""

from __future__ import annotations

import time
from pathlib import Path

from metacal.api.progress import progress
from metacal.bench.provenance import relative_path, save_results
from metacal.io import save_text

FULL = {"table1": {"seeds": 10, "tuning_seeds": 2, "duration": 22.5, "grid": "full"},
        "push": {"seeds": 10, "tuning_seeds": 2, "duration": 42.0, "grid": "full"},
        "reproduction": {"seeds": 1, "duration": 7.5},   # ideal sensing: deterministic
        "controllers": {"seeds": 5, "duration": 7.5}}
QUICK = {"table1": {"seeds": 3, "tuning_seeds": 1, "duration": 7.5, "grid": "coarse"},
         "push": {"seeds": 2, "tuning_seeds": 1, "duration": 21.0, "grid": "coarse"},
         "reproduction": None, "controllers": {"seeds": 2, "duration": 7.5}}
CONTROLLER_ESTIMATOR = "meta-adapt-fc"   # fed forward in the MPC-against-DFBC comparison



def run_demo(out: Path, quick: bool = False, model_dir=None, drag_dir=None, log=None) -> dict:
    """The demo of the module docstring into ``out`` (``quick``: :data:`QUICK` sizes, else
    :data:`FULL`); returns the table1, push and reproduction results and the wall time."""
    from metacal.bench import common, report
    from metacal.bench.push import run_push
    from metacal.bench.table1 import run_table1
    from metacal.symbolic.params import preset

    log = log or progress
    out = Path(out)
    t0 = time.perf_counter()
    params = preset("paper")
    models = common.Models.load(params, model_dir, drag_dir)
    models.require(common.METHODS)     # every method of the demo must be able to run
    s = QUICK if quick else FULL
    t1 = run_table1(params, track="imu", models=models, out=out / "table1", log=log,
                    **s["table1"])
    pu = run_push(params, track="imu", models=models, out=out / "push", log=log, **s["push"])
    rep = None
    if s["reproduction"]:
        rep = run_table1(params, track="ideal", gains_source="paper", models=models,
                         out=out / "reproduction", log=log, **s["reproduction"])
    figures = demo_figures(out, pu, models)
    figures += compare_controllers(params, models, out, log=log, **s["controllers"])
    wall = time.perf_counter() - t0
    save_text(out / "report.md", report.demo_report(out, t1, pu, rep, models, quick, wall,
                                                    extra=figures))
    summary = {"report": "report.md", "mode": "quick" if quick else "full",
               "wall_time_s": wall,
               "results": {k: f"{k}/results.json" for k, v in
                           (("table1", t1), ("push", pu), ("reproduction", rep)) if v},
               "paired_differences": {k: report.paired_summary(v) for k, v in
                                      (("table1", t1), ("push", pu)) if v},
               "models": {"representation": relative_path(models.model_dir, out),
                          "drag": relative_path(models.drag_dir, out)}}
    save_results(out / "results.json", summary)
    return {"table1": t1, "push": pu, "reproduction": rep, "wall_time_s": wall}


def demo_figures(out: Path, push: dict, models) -> str:
    """The demo's figures beyond the benchmarks' own: per-seed push-rod RMSE and the learning
    curve of the shipped representation. Returns their markdown section."""
    from metacal.bench import figures
    from metacal.sim import plots

    figures.seed_figure(push, out / "push" / "push_seed_rmse.png",
                        "push-rod forces: per-seed estimation RMSE")
    rep = models.representation
    meta = getattr(rep, "meta", None) or {}
    hist = (meta.get("training") or {}).get("history") or []
    if not hist:
        return ""
    val = (meta.get("metrics") or {}).get("val") or {}
    base = {k: val[f"{k}_mse"] for k in ("hold", "mean_n") if f"{k}_mse" in val}
    tr = meta["training"]
    plots.plot_learning_curve(hist, out / "learning_curve.png", base, tr.get("best_epoch"),
                              f"training of the representation '{Path(models.model_dir).name}'",
                              f"training loss ({tr.get('loss', '?')} on the query set)")
    return ("## Representation training\n\nLearning curve of the representation used above: "
            "training loss and validation query MSE per epoch, beside the validation MSE of "
            "the trivial predictors (hold the last label, mean of the support).\n\n"
            "![learning curve](learning_curve.png)\n")


def compare_controllers(params, models, out: Path, seeds: int, duration: float,
                        log=None) -> str:
    """The RTI-MPC against the DFBC on the Table I scenario (lemniscate, paper mismatch, IMU
    sensing), both fed the same estimator's ``d_hat`` (:data:`CONTROLLER_ESTIMATOR`, with the
    gains tuned by ``table1`` in ``out/table1/gains``) on the same seeds. Writes
    ``controllers.png`` (seed 0) and returns the markdown section with the per-seed tracking
    RMSE and the paired difference MPC - DFBC."""
    log = log or progress
    import numpy as np

    from metacal import MetacalError
    from metacal.api.vehicles import controller
    from metacal.bench import report
    from metacal.sim import metrics, plots, scenarios
    from metacal.sim.runner import RunConfig, run_closed_loop
    from metacal.sim.sensors import SensorConfig, Sensors
    from metacal.symbolic.gains import Gains

    name = CONTROLLER_ESTIMATOR
    if models.missing(name):
        return ""
    gains_file = out / "table1" / "gains" / f"{name}.toml"
    gains = Gains.load_toml(gains_file) if gains_file.is_file() else None
    if gains is None:
        return ""
    cfg = RunConfig(duration=duration, feedforward=True)
    rmse, paths, p_ref, t = {}, {}, None, None
    for ctrl_name in ("dfbc", "mpc"):
        sc = scenarios.build_scenario("lemniscate", params, "paper", seeds)
        est = models.make_estimator(name, gains, "imu")
        try:
            ctrl = controller(ctrl_name, params, cfg, sc.trajectory)
            lg = run_closed_loop(params, sc.trajectory, ctrl, est, x0=sc.x0, config=cfg,
                                 mismatch=sc.mismatch, force=sc.force,
                                 sensors=Sensors(SensorConfig(track="imu")),
                                 seeds=np.arange(seeds))
        except (MetacalError, ImportError) as exc:
            log(f"demo: {ctrl_name} comparison run failed ({exc})")
            return ""
        e = lg["x_true"][..., 0:3] - lg["p_ref"]
        rmse[ctrl_name] = metrics.rmse(e)
        paths[ctrl_name], p_ref, t = lg["x_true"][0, :, 0:3], lg["p_ref"][0], lg.t
        log(f"  {ctrl_name:5s} + {name}: tracking {float(np.mean(rmse[ctrl_name])):.4f} m")
    plots.plot_controllers(t, p_ref, paths, out / "controllers.png",
                           f"RTI-MPC against DFBC, both fed {name} (seed 0), lemniscate, "
                           f"paper mismatch, imu sensing")
    p = report.paired_difference(rmse["mpc"], rmse["dfbc"])
    rows = ["| controller | trk. RMSE (m), mean ± std | per seed |", "|---|---|---|"]
    for c in ("dfbc", "mpc"):
        v = rmse[c]
        sd = float(np.std(v, ddof=1)) if v.size > 1 else 0.0
        rows.append(f"| {c} | {float(np.mean(v)):.4f} ± {sd:.4f} | "
                    + ", ".join(f"{x:.4f}" for x in v) + " |")
    return (f"## MPC against DFBC\n\nThe lemniscate with the paper's mismatch, IMU sensing, "
            f"{duration:g} s, seeds 0..{seeds - 1}; both controllers are fed the estimate of "
            f"{name} with the gains tuned above. Paired difference MPC − DFBC: "
            f"{report.delta_cell(p, 4)} m.\n\n" + "\n".join(rows)
            + "\n\n![MPC against DFBC](controllers.png)\n")
