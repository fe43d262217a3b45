"""``metacal bench push``: estimating push-rod forces at hover (docs/paper.md section 3).

Scenario: hover at ``[0, 0, 1.5]`` m, nominal plant (no model mismatch), DFBC, 50 Hz, for
42 s while an external force profile (N, world ENU) is applied:

- ``--force-file FILE``: a recorded profile (``.npz`` with an array ``force`` or ``.csv``; 3xT or
  Tx3; one sample per ``--dt`` s, default the control period; linearly interpolated, held
  after its end), the same for every seed (seeds then vary the sensor noise);
- default: a seeded synthetic profile per seed
  (:func:`metacal.sim.disturbances.synthetic_push_profile`: ~7 smooth pushes of 1.5-2.8 N,
  0.3-2.8 s, mostly horizontal, plus a drifting vertical offset of 0.8-1.7 N).

Estimation only (no feed-forward). Per method: estimation RMSE (per-axis RMSE of
``d_hat - d_true``, m/s^2) per seed -> mean and sample std, its per-axis breakdown, and the lag:
the delay in ``[-0.2, 1.0]`` s that best aligns estimate and truth
(:func:`metacal.sim.metrics.best_lag`), mean over seeds (None for ``none``).

Gains: tuned by :mod:`metacal.bench.tuning` on synthetic profiles of the tuning seeds (always
synthetic, so a recorded profile is never tuned on), or the paper's push-rod settings
(``--gains-source paper``; default for ``--track ideal``).

Outputs in ``--out``: ``results.json`` (``{"methods": {NAME: {"estimation_rmse": {"mean",
"std"}, "lag_s": ..}}, "config": ..}``), ``table.md``, ``report.md``, ``push_estimates.png``,
``gains/<method>.toml``, ``tuning.json``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.bench import common
from metacal.bench.provenance import save_results
from metacal.io import save_json, save_text
from metacal.sim import metrics
from metacal.sim import trajectories as tr
from metacal.sim.disturbances import GridForce, PlantMismatch, RecordedForce, synthetic_push_profile
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.scenarios import initial_states
from metacal.sim.sensors import SensorConfig, Sensors

DEFAULT_DURATION = 42.0
HOVER = (0.0, 0.0, 1.5)
LAG_RANGE = (-0.2, 1.0)
PROFILE_SEED_OFFSET = 7919   # profile draws use their own stream, not the noise seeds


def synthetic_forces(seeds, duration: float, dt: float) -> np.ndarray:
    """(B, T, 3) N: one synthetic profile per seed, sampled every ``dt`` s."""
    return np.stack([synthetic_push_profile(np.random.default_rng(int(s) + PROFILE_SEED_OFFSET),
                                            duration + 1.0, dt) for s in seeds])


class PushRunner:
    """Runs batches of the hover scenario under push forces (one rollout per seed / gain
    set): synthetic profiles sampled at the control period, or the ``recorded`` one."""

    def __init__(self, params, track, duration, recorded: RecordedForce | None = None):
        from metacal.mpc.dfbc import DFBC

        self.params, self.track, self.duration = params, track, duration
        self.recorded = recorded
        self.recipe = ("push", dict(params=params, track=track, duration=duration,
                                    recorded=recorded))   # rebuilds it in a worker
        self.cfg = RunConfig(duration=duration, feedforward=False)
        self.ctrl = DFBC(params, self.cfg.dt_inner)

    def force(self, seeds, synthetic: bool):
        B = len(seeds)
        if synthetic or self.recorded is None:
            dt = self.cfg.dt
            return GridForce(synthetic_forces(seeds, self.duration, dt), dt)
        return RecordedForce(self.recorded.force, self.recorded.dt, B)

    def __call__(self, est, gains_list, seeds, synthetic=True):
        B = len(seeds)
        traj = tr.hover(HOVER, B)
        if est is not None:
            est.reset(B, gains=list(gains_list))
        return run_closed_loop(self.params, traj, self.ctrl, est, x0=initial_states(traj),
                               config=self.cfg, mismatch=PlantMismatch.nominal(self.params, B),
                               force=self.force(seeds, synthetic),
                               sensors=Sensors(SensorConfig(track=self.track)),
                               seeds=np.asarray(seeds))


def run_push(params, *, force_file=None, force_dt: float | None = None, seeds=10,
             tuning_seeds=2, duration=DEFAULT_DURATION, track="imu", gains_source=None, grid="full",
             methods=common.METHODS, models=None, out: Path, log=None, figures=True,
             shard=None) -> dict:
    """Run the push-rod benchmark (module docstring), write every output into ``out``; returns
    the results dict. ``force_dt``: sample time of the recorded profile (default: the
    control period). ``log``: where progress lines go (default: the ``metacal`` logger);
    ``shard(runner)``: the batches sharded by seed on a backend (as in ``run_table1``)."""
    log = log or common.progress
    if seeds < 1:
        raise MetacalError("--seeds must be >= 1")
    gains_source = gains_source or ("paper" if track == "ideal" else "tuned")
    if gains_source == "tuned" and tuning_seeds < 1:
        raise MetacalError("--tuning-seeds must be >= 1 for tuned gains")
    common.check_batch_sizes(seeds, tuning_seeds, duration or DEFAULT_DURATION)
    force_dt = force_dt or RunConfig().dt
    recorded = RecordedForce.load(force_file, force_dt) if force_file else None
    models = models or common.Models.load(params)
    out = Path(out)
    t_start = time.perf_counter()
    local = PushRunner(params, track, duration, recorded)
    runner = shard(local) if shard is not None else local
    eval_seeds = list(range(seeds))
    tune_seeds = list(range(common.TUNING_SEED0, common.TUNING_SEED0 + tuning_seeds))
    dt = runner.cfg.dt
    results, tuning_record, shown = {}, {}, {}
    force_desc = (f"recorded profile {force_file}" if recorded is not None else
                  "synthetic push profiles (one per seed)")
    log(f"push: hover 1.5 m, {force_desc}, {track} track, {duration:g} s, {seeds} seeds, "
        f"gains {gains_source}")
    d_true0 = None
    for method in methods:
        t0 = time.perf_counter()
        setup = common.method_setup(method, models, track, runner, source=gains_source,
                                    scenario="push", seeds=tune_seeds, grid=grid, log=log)
        if setup is None:
            results[method] = {"estimation_rmse": {"mean": None, "std": None}, "lag_s": None,
                               "status": common.UNAVAILABLE, "reason": models.missing(method)}
            continue
        gains, record, est = setup
        tuning_record[method] = record
        lg = runner(est, [gains] * seeds, eval_seeds, synthetic=recorded is None)
        e = lg["d_hat"] - lg["d_true"]
        per_seed = metrics.rmse(e)
        lag = None if method == "none" else float(np.mean(
            metrics.best_lag(lg["d_hat"], lg["d_true"], dt, LAG_RANGE[1], LAG_RANGE[0])))
        results[method] = {
            "estimation_rmse": common.summary(per_seed),
            "lag_s": lag,
            "estimation_rmse_paper": float(np.mean(metrics.paper_metric(
                e, metrics.PAPER_N_ESTIMATION))),
            "estimation_rmse_axes": np.mean(metrics.rmse_axes(e), axis=0).tolist(),
            "estimation_rmse_seeds": per_seed.tolist(), "status": "ok",
            "gains": common.gains_entry(out, method, gains, record)}
        shown[method] = lg["d_hat"][0]
        d_true0, t0_log = lg["d_true"][0], lg.t
        r = results[method]
        log(f"  {method:14s} est {r['estimation_rmse']['mean']:7.3f} m/s^2   lag "
            f"{'   -' if lag is None else f'{lag:5.2f}'} s   ({time.perf_counter() - t0:4.1f} s)")
    from metacal.bench import figures, report

    config = {"benchmark": "push", "scenario": "hover", "hover_position": list(HOVER),
              "mismatch": "none", "force": force_desc,
              "force_file": None if force_file is None else str(force_file),
              "force_dt": force_dt, "track": track, "controller": "dfbc",
              "duration": duration, "dt": dt, "seeds": eval_seeds,
              "tuning_seeds": tune_seeds if gains_source == "tuned" else [],
              "tuning_profiles": "synthetic", "gains_source": gains_source, "grid": grid,
              "methods": list(methods), "lag_range_s": list(LAG_RANGE),
              "tuning_score": "mean estimation RMSE over tuning seeds (synthetic profiles)",
              "metrics": {"rmse": "sqrt(mean over axes and time of e^2), per seed",
                          "std": "sample std over seeds (ddof=1)",
                          "lag": "argmin over shifts of the RMSE of d_hat(t) - d_true(t - lag)"},
              "models": models.describe(out), "vehicle": params.to_dict()}
    res = {"methods": results, "config": config, "wall_time_s": time.perf_counter() - t_start}
    save_results(out / "results.json", res)
    save_json(out / "tuning.json", tuning_record)
    if figures and shown:
        f0 = local.force([0], recorded is None)
        force0 = np.stack([f0(t)[0] for t in t0_log])
        pick = {n: d for n, d in shown.items() if n in figures.SHOWN}
        figures.push_figure(t0_log, force0, d_true0, pick, out / "push_estimates.png",
                           f"push-rod forces, seed 0, {track} track")
    save_text(out / "table.md", report.push_markdown(res))
    save_text(out / "report.md", report.push_report(res, figures=figures))
    return res
