"""The main job of ``metacal demo``: Table I (IMU track), the push-rod forces, the
reproduction mode (ideal track, the paper's gains), the MPC against the DFBC and the report
(``report.md``, ``results.json``) into one directory, with the shipped (or given) models.
"""

from __future__ import annotations

import os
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
    :data:`FULL`); returns the table1, push and reproduction results and the wall time.
    Everything ``report.md`` shows is in the results files, so that the report (and the
    documentation page, :mod:`metacal.bench.demo_page`) can be rendered from them alone."""
    from metacal.bench import common, demo_page, report
    from metacal.bench.push import run_push
    from metacal.bench.table1 import run_table1
    from metacal.symbolic.params import preset

    log = log or progress
    out = Path(out)
    t0 = time.perf_counter()
    load_before = _load_average()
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
    learning = demo_figures(out, pu, models)
    controllers = compare_controllers(params, models, out, log=log, **s["controllers"])
    wall = time.perf_counter() - t0
    summary = {"report": "report.md", "mode": "quick" if quick else "full",
               "settings": s, "wall_time_s": wall,
               "machine": {"cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d"),
                           "load_average_before": load_before,
                           "load_average_after": _load_average()},
               "results": {k: f"{k}/results.json" for k, v in
                           (("table1", t1), ("push", pu), ("reproduction", rep)) if v},
               "paired_differences": {k: report.paired_summary(v) for k, v in
                                      (("table1", t1), ("push", pu)) if v},
               "learning_curve": learning, "controllers": controllers,
               "models": {"representation": relative_path(models.model_dir, out),
                          "drag": relative_path(models.drag_dir, out),
                          "representation_loaded": models.representation is not None,
                          "drag_loaded": models.drag_model is not None,
                          "representation_sha256": demo_page.artifact_digest(models.model_dir),
                          "drag_sha256": demo_page.artifact_digest(models.drag_dir)}}
    save_results(out / "results.json", summary)
    save_text(out / "report.md", demo_page.report_markdown(summary, t1, pu, rep))
    return {"table1": t1, "push": pu, "reproduction": rep, "wall_time_s": wall}


def _load_average() -> list[float] | None:
    """The 1, 5 and 15 min load averages (None where the platform has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def demo_figures(out: Path, push: dict, models) -> dict | None:
    """The demo's figures beyond the benchmarks' own: per-seed push-rod RMSE and the learning
    curve of the representation. Returns what the learning curve shows (``None`` when the
    model has no training history): the representation's name and the validation MSE of the
    trivial predictors at the best epoch."""
    from metacal.bench import figures
    from metacal.sim import plots

    figures.seed_figure(push, out / "push" / "push_seed_rmse.png",
                        "push-rod forces: per-seed estimation RMSE")
    rep = models.representation
    meta = getattr(rep, "meta", None) or {}
    hist = (meta.get("training") or {}).get("history") or []
    if not hist:
        return None
    val = (meta.get("metrics") or {}).get("val") or {}
    base = {k: val[f"{k}_mse"] for k in ("hold", "mean_n") if f"{k}_mse" in val}
    tr = meta["training"]
    name = Path(models.model_dir).name
    plots.plot_learning_curve(hist, out / "learning_curve.png", base, tr.get("best_epoch"),
                              f"training of the representation '{name}'",
                              f"training loss ({tr.get('loss', '?')} on the query set)")
    return {"representation": name, "best_epoch": tr.get("best_epoch"),
            "val_query_mse": val.get("query_mse"), "baselines_mse": base}


def compare_controllers(params, models, out: Path, seeds: int, duration: float,
                        log=None) -> dict | None:
    """The RTI-MPC against the DFBC on the Table I scenario (lemniscate, paper mismatch, IMU
    sensing), both fed the same estimator's ``d_hat`` (:data:`CONTROLLER_ESTIMATOR`, with the
    gains tuned by ``table1`` in ``out/table1/gains``) on the same seeds. Writes
    ``controllers.png`` (seed 0) and returns the per-seed tracking RMSE of each controller and
    the paired difference MPC - DFBC (``None`` when the estimator or its gains are missing)."""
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
        return None
    gains_file = out / "table1" / "gains" / f"{name}.toml"
    gains = Gains.load_toml(gains_file) if gains_file.is_file() else None
    if gains is None:
        return None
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
            return None
        e = lg["x_true"][..., 0:3] - lg["p_ref"]
        rmse[ctrl_name] = metrics.rmse(e)
        paths[ctrl_name], p_ref, t = lg["x_true"][0, :, 0:3], lg["p_ref"][0], lg.t
        log(f"  {ctrl_name:5s} + {name}: tracking {float(np.mean(rmse[ctrl_name])):.4f} m")
    plots.plot_controllers(t, p_ref, paths, out / "controllers.png",
                           f"RTI-MPC against DFBC, both fed {name} (seed 0), lemniscate, "
                           f"paper mismatch, imu sensing")
    return {"estimator": name, "scenario": "lemniscate", "mismatch": "paper", "track": "imu",
            "duration": duration, "seeds": list(range(seeds)),
            "tracking_rmse": {c: [float(x) for x in v] for c, v in rmse.items()},
            "paired_mpc_minus_dfbc": report.paired_difference(rmse["mpc"], rmse["dfbc"])}
