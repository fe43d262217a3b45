"""``metacal bench table1``: the paper's Table I, fairly (docs/protocol.md).

Scenario (docs/paper.md section 3): the lemniscate with the paper's plant mismatch (true mass
1.13 kg for the 0.83 kg nominal model, drag ``D = diag(0.6, 0.6, 0.1)`` 1/s, constant force
``[1, 1, 0]`` N), starting on the trajectory at speed; default duration three periods
(22.5 s; ``--duration 7.5`` is the paper's single period). Controller DFBC (or the RTI-MPC),
50 Hz. Every estimator gets the same measurement stream of one measurement track (``imu``,
``velocity`` or ``ideal``) and starts from ``d_hat = 0``.

Per method, on the evaluation seeds ``0 .. K-1`` (sensor noise):

- **estimation run**: no feed-forward, so every method flies the same path; estimation error
  ``d_hat - d_true`` (m/s^2, world);
- **control run**: ``d_hat`` fed forward; tracking error ``p_true - p_ref`` (m).

Metrics (:mod:`metacal.sim.metrics`, whole run): per-axis RMSE ``sqrt(mean over axes and time
of e^2)`` per seed, reported as mean and sample std over seeds, its per-axis breakdown, and the
paper-compatible ``mean_t ||e_t|| / sqrt(n)`` (n = 12 estimation, 3 tracking; mean over seeds).

Gains: ``--gains-source tuned`` (default for ``imu``/``velocity``) runs the one procedure of
:mod:`metacal.bench.tuning` for every method on the tuning seeds (estimation run, DFBC, same
track and duration); ``paper`` (default for ``ideal``: the reproduction mode) uses the
authors' settings. The gains used are saved as ``gains/<method>.toml``, the whole tuning
record as ``tuning.json``.

Outputs in ``--out``: ``results.json`` (schema in the issue: ``methods.NAME.estimation_rmse
{mean, std}``, ``tracking_rmse {mean, std}``, ``estimation_rmse_paper``,
``tracking_rmse_paper``, plus per-axis figures, per-seed values, status and gains; and
``config``), ``table.md``, ``report.md``, ``trajectory_3d.png``, ``error_boxes.png``,
``estimates.png``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.bench import common
from metacal.bench.provenance import save_results
from metacal.io import save_json, save_text
from metacal.sim import metrics, scenarios
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors

DEFAULT_DURATION = 22.5


class Table1Runner:
    """Runs batches of the lemniscate scenario (one rollout per seed / gain set)."""

    def __init__(self, params, track: str, duration: float, controller: str):
        self.params, self.track, self.duration = params, track, duration
        self.controller = controller
        self._ctrl = {}   # controller name -> controller, built once
        self.recipe = ("table1", dict(params=params, track=track, duration=duration,
                                      controller=controller))   # rebuilds it in a worker

    def _controller(self, name, cfg, traj):
        from metacal.api.vehicles import controller

        if name not in self._ctrl:
            self._ctrl[name] = controller(name, self.params, cfg, traj)
        ctrl = self._ctrl[name]
        if hasattr(ctrl, "set_trajectory"):
            ctrl.set_trajectory(traj)
        return ctrl

    def __call__(self, est, gains_list, seeds, *, feedforward=False, controller="dfbc"):
        B = len(seeds)
        sc = scenarios.build_scenario("lemniscate", self.params, "paper", B)
        cfg = RunConfig(duration=self.duration, feedforward=feedforward)
        ctrl = self._controller(controller, cfg, sc.trajectory)
        if est is not None:
            est.reset(B, gains=list(gains_list))
        return run_closed_loop(self.params, sc.trajectory, ctrl, est, x0=sc.x0, config=cfg,
                               mismatch=sc.mismatch, force=sc.force,
                               sensors=Sensors(SensorConfig(track=self.track)),
                               seeds=np.asarray(seeds))


def _metrics_est(log) -> dict:
    e = log["d_hat"] - log["d_true"]
    per_seed = metrics.rmse(e)
    return {"estimation_rmse": common.summary(per_seed),
            "estimation_rmse_paper": float(np.mean(metrics.paper_metric(
                e, metrics.PAPER_N_ESTIMATION))),
            "estimation_rmse_axes": np.mean(metrics.rmse_axes(e), axis=0).tolist(),
            "estimation_rmse_seeds": per_seed.tolist()}


def _metrics_trk(log) -> dict:
    e = log["x_true"][..., 0:3] - log["p_ref"]
    per_seed = metrics.rmse(e)
    return {"tracking_rmse": common.summary(per_seed),
            "tracking_rmse_paper": float(np.mean(metrics.paper_metric(
                e, metrics.PAPER_N_TRACKING))),
            "tracking_rmse_axes": np.mean(metrics.rmse_axes(e), axis=0).tolist(),
            "tracking_rmse_seeds": per_seed.tolist(),
            "saturation_fraction": float(np.mean(log["saturated"]))}


EMPTY = {"estimation_rmse": {"mean": None, "std": None},
         "tracking_rmse": {"mean": None, "std": None},
         "estimation_rmse_paper": None, "tracking_rmse_paper": None}


def run_table1(params, *, track="imu", seeds=10, tuning_seeds=2, duration=DEFAULT_DURATION,
               controller="dfbc", gains_source=None, grid="full", methods=common.METHODS,
               models=None, out: Path, log=None, figures=True, runner=None,
               scenario: dict | None = None, shard=None,
               tuning_score: str = "estimation") -> dict:
    """Run the benchmark (module docstring), write every output into ``out``; returns the
    results dict (the content of results.json). ``runner`` (same call as :class:`Table1Runner`) and
    ``scenario`` (config entries) replace the lemniscate (``metacal bench scenarios``);
    ``shard(runner)`` wraps the runner to run its batches sharded by seed on a backend
    (:func:`metacal.bench.distributed.sharding`; same results).
    ``log``: where progress lines go (default: the ``metacal`` logger, stderr).
    ``tuning_score``: ``"tracking"`` tunes on the control run with ``controller`` in the loop
    (:func:`metacal.bench.tuning.tune`)."""
    log = log or common.progress
    if seeds < 1:
        raise MetacalError("--seeds must be >= 1")
    gains_source = gains_source or ("paper" if track == "ideal" else "tuned")
    if gains_source == "tuned" and tuning_seeds < 1:
        raise MetacalError("--tuning-seeds must be >= 1 for tuned gains")
    common.check_batch_sizes(seeds, tuning_seeds, duration or DEFAULT_DURATION)
    models = models or common.Models.load(params)
    out = Path(out)
    t_start = time.perf_counter()
    runner = runner or Table1Runner(params, track, duration, controller)
    runner = shard(runner) if shard is not None else runner
    eval_seeds = list(range(seeds))
    tune_seeds = list(range(common.TUNING_SEED0, common.TUNING_SEED0 + tuning_seeds))
    results, tuning_record, series = {}, {}, {}
    where = (f"scenario {scenario['scenario']}" if scenario else
             "lemniscate, paper mismatch")
    log(f"table1: {where}, {track} track, {controller}, "
        f"{duration:g} s, {seeds} seeds, gains {gains_source}")
    for method in methods:
        t0 = time.perf_counter()
        tune_runner = runner if tuning_score == "estimation" else (
            lambda est, g, s: runner(est, g, s, feedforward=True, controller=controller))
        setup = common.method_setup(method, models, track, tune_runner, source=gains_source,
                                    scenario="table1", seeds=tune_seeds, grid=grid, log=log,
                                    score=tuning_score)
        if setup is None:
            results[method] = dict(EMPTY, status=common.UNAVAILABLE,
                                   reason=models.missing(method))
            continue
        gains, record, est = setup
        tuning_record[method] = record
        log_est = runner(est, [gains] * seeds, eval_seeds, feedforward=False,
                         controller=controller)
        row = {"status": "ok", **_metrics_est(log_est)}
        if method == "none":
            log_ctl = fit_log = log_est        # nothing to feed forward
        else:
            try:
                log_ctl = runner(est, [gains] * seeds, eval_seeds, feedforward=True,
                                 controller=controller)
            except MetacalError as exc:        # the closed loop diverged with this estimate
                log_ctl = None
                row.update(status="control run diverged", reason=str(exc),
                           tracking_rmse={"mean": None, "std": None}, tracking_rmse_paper=None)
        if log_ctl is not None:
            row.update(_metrics_trk(log_ctl))
        row["gains"] = common.gains_entry(out, method, gains, record)
        results[method] = row
        series[method] = {
            "d_hat": log_est["d_hat"][0], "d_true": log_est["d_true"][0],
            "est_err": np.linalg.norm(log_est["d_hat"] - log_est["d_true"], axis=-1).ravel(),
            "p": None if log_ctl is None else log_ctl["x_true"][0, :, 0:3],
            "p_ref": log_est["p_ref"][0],
            "trk_err": None if log_ctl is None else np.linalg.norm(
                log_ctl["x_true"][..., 0:3] - log_ctl["p_ref"], axis=-1).ravel(),
            "t": log_est.t,
            "theta": None if log_est.theta is None else log_est.theta[0]}
        e, tr = row["estimation_rmse"]["mean"], row.get("tracking_rmse", {}).get("mean")
        log(f"  {method:14s} est {e:7.3f} m/s^2   trk "
            f"{'  diverged' if tr is None else f'{tr:7.4f} m'}   "
            f"({time.perf_counter() - t0:4.1f} s)")
    from metacal.bench import figures as figures_
    from metacal.bench import report

    config = {"benchmark": "table1", "scenario": "lemniscate", "mismatch": "paper",
              "track": track, "controller": controller, "duration": duration,
              "dt": RunConfig().dt, "inner_substeps": RunConfig().inner_substeps,
              "seeds": eval_seeds, "tuning_seeds": tune_seeds if gains_source == "tuned" else [],
              "gains_source": gains_source, "grid": grid, "methods": list(methods),
              "tuning_score": ("mean estimation RMSE over tuning seeds (estimation run, DFBC)"
                               if tuning_score == "estimation" else
                               f"mean tracking RMSE over tuning seeds (control run, "
                               f"{controller})"),
              "metrics": {"rmse": "sqrt(mean over axes and time of e^2), per seed",
                          "std": "sample std over seeds (ddof=1)",
                          "paper": "mean_t ||e_t|| / sqrt(n), n=12 est, n=3 trk, mean over seeds"},
              "models": models.describe(out), "vehicle": params.to_dict(), **(scenario or {})}
    fit = None
    if models.representation is not None and "none" in series:
        fit = common.representation_fit(models.representation, fit_log)
    res = {"methods": results, "goal": report.goal_check(results), "config": config,
           "representation_fit": fit,
           "wall_time_s": time.perf_counter() - t_start}
    save_results(out / "results.json", res)
    save_json(out / "tuning.json", tuning_record)
    if figures and series:
        figures_.table1_figures(series, out, title=f"{track} track, {controller}")
        if gains_source == "tuned":
            rep = models.representation
            figures_.certificate_figure(tuning_record, None if rep is None else rep.k, grid,
                                      out / "certificate_region.png",
                                      "sample-time certificates and the tuned gains")
    save_text(out / "table.md", report.table1_markdown(res))
    save_text(out / "report.md", report.table1_report(res, figures=figures))
    return res
