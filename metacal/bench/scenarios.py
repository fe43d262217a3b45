"""``metacal bench scenarios``: the estimator benchmark on the MuJoCo scenes S1 (``payload``)
and S2 (``wind``) (and ``push``), in the ``bench table1`` schema.

For each scenario of ``--scenarios`` (default ``payload,wind``) this runs
:func:`metacal.bench.table1.run_table1` -- the same methods, the same tuning procedure
(:mod:`metacal.bench.tuning`, on the tuning seeds), the trivial predictors (``none``,
``hold``, ``mean-n``), estimation runs without feed-forward and control runs with it, on the
evaluation seeds ``0 .. K-1`` -- with the scenario's MuJoCo plant
(:mod:`metacal.sim.mujoco_scenarios`: reference, payload / wind physics, motor lag; the seed
drives the sensor noise, the initial swing, the turbulence and the push profile) instead of
the lemniscate, and writes into ``DIR/<scenario>/``:

- ``results.json`` (the ``bench table1`` schema, ``config.scenario`` the scene; plus
  ``paired``: for every method, the per-seed differences of its estimation and tracking RMSE
  to those of the best tuned ``do``/``l1`` (lower mean estimation RMSE), as mean and 95 %
  confidence interval (Student t over seeds), and the ratio of the means), ``table.md``,
  ``report.md``, the figures of ``bench table1``;
- ``flight.png``: an offscreen MuJoCo render (``MUJOCO_GL=egl``) of seed 0 flown with the
  ``none`` estimator, six frames side by side.
"""

from __future__ import annotations

import logging
import os

import numpy as np

from metacal.bench.provenance import save_results
from metacal.io import save_text
from metacal.sim.runner import RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors


class SceneRunner:
    """Batches of one MuJoCo scenario (one rollout per seed / gain set), with the call of the
    ``bench table1`` runner: ``runner(est, gains_list, seeds, feedforward=, controller=)``."""

    def __init__(self, name: str, params, track: str, duration: float | None,
                 controller: str, nthread: int = 2):
        from metacal.sim.mujoco_scenarios import build_scene_scenario

        self.name, self.params, self.track, self.controller = name, params, track, controller
        self.recipe = ("scenario", dict(name=name, params=params, track=track,
                                        duration=duration, controller=controller,
                                        nthread=nthread))   # rebuilds it in a worker
        sc, self.plant = build_scene_scenario(name, params, seeds=[0], duration=duration,
                                              nthread=nthread)
        self.duration = sc.duration
        self._ctrl = {}

    def scenario(self, seeds):
        from metacal.sim.mujoco_scenarios import build_scene_scenario, scene_config

        sc, _ = build_scene_scenario(self.name, self.params, seeds=seeds, duration=self.duration,
                                     nthread=0)
        # one plant (thread pool, compiled models) for every batch; the scene's seeded parts
        self.plant.scene = scene_config(self.name, self.params, seeds, self.duration)
        return sc

    def __call__(self, est, gains_list, seeds, *, feedforward=False, controller="dfbc",
                 record=False):
        from metacal.api.vehicles import controller as build

        seeds = np.asarray(seeds)
        B = len(seeds)
        sc = self.scenario(seeds)
        cfg = RunConfig(duration=self.duration, feedforward=feedforward)
        if controller not in self._ctrl:
            self._ctrl[controller] = build(controller, self.params, cfg, sc.trajectory)
        ctrl = self._ctrl[controller]
        if hasattr(ctrl, "set_trajectory"):
            ctrl.set_trajectory(sc.trajectory)
        if est is not None:
            est.reset(B, gains=list(gains_list))
        self.plant.record = record
        try:
            return run_closed_loop(self.params, sc.trajectory, ctrl, est, x0=sc.x0, config=cfg,
                                   mismatch=sc.mismatch, force=sc.force, plant=self.plant,
                                   sensors=Sensors(SensorConfig(track=self.track)),
                                   seeds=seeds)
        finally:
            self.plant.record = False


def _ci95(diff: np.ndarray) -> list:
    """The 95 % interval of the mean difference (:func:`metacal.api.intervals.mean_interval`;
    [None, None] with fewer than two seeds)."""
    from metacal.api.intervals import mean_interval

    r = mean_interval(diff)
    return [r["low"], r["high"]]


def paired_differences(methods: dict) -> dict:
    """Per method, the per-seed RMSE differences to the best tuned ``do``/``l1`` (see the
    module docstring); empty when neither baseline has a result."""
    base = [m for m in ("do", "l1") if methods.get(m, {}).get("estimation_rmse_seeds")]
    if not base:
        return {}
    best = min(base, key=lambda m: methods[m]["estimation_rmse"]["mean"])
    out = {"baseline": best}
    for name, row in methods.items():
        entry = {}
        for key in ("estimation_rmse", "tracking_rmse"):
            a, b = row.get(f"{key}_seeds"), methods[best].get(f"{key}_seeds")
            if not a or not b:
                continue
            d = np.asarray(a) - np.asarray(b)
            entry[key] = {"mean_difference": float(np.mean(d)), "ci95": _ci95(d),
                          "ratio_of_means": float(np.mean(a) / np.mean(b))}
        out[name] = entry
    return out


def scenario_names(text: str) -> list[str]:
    """Scene names from a comma-separated list; unknown ones are a one-line error."""
    from metacal.config import names_from_list
    from metacal.sim.mujoco_scenarios import SCENE_SCENARIOS

    return names_from_list(text, SCENE_SCENARIOS, "scenario")


def run_scenarios(params, names, *, models, methods, out, track: str = "imu",
                  controller: str = "dfbc", seeds: int = 10, tuning_seeds: int = 2,
                  duration: float | None = None, grid: str = "full", threads: int = 2,
                  render: bool = True, shard=None, backend: dict | None = None) -> dict:
    """The benchmark of the module docstring for each scene of ``names`` into
    ``out/<scene>/``; returns scene -> results. ``shard``: as in
    :func:`metacal.bench.table1.run_table1`; ``backend``: recorded in each config."""
    if render:  # the GL backend is chosen when mujoco is first imported
        os.environ.setdefault("MUJOCO_GL", "egl")
    return {name: run_scenario(name, params, models=models, methods=methods, out=out / name,
                               track=track, controller=controller, seeds=seeds,
                               tuning_seeds=tuning_seeds, duration=duration, grid=grid,
                               threads=threads, render=render, shard=shard,
                               backend=backend or {})
            for name in names}


def run_scenario(name, params, *, models, methods, out, track, controller, seeds,
                 tuning_seeds, duration, grid, threads, render, shard, backend) -> dict:
    """One scene of :func:`run_scenarios`: the benchmark, the paired differences, the
    render; writes into ``out`` and prints the table."""
    from metacal.bench import report
    from metacal.bench.table1 import run_table1

    runner = SceneRunner(name, params, track, duration, controller, threads)
    res = run_table1(params, track=track, seeds=seeds, tuning_seeds=tuning_seeds,
                     duration=runner.duration, controller=controller, grid=grid,
                     methods=methods, models=models, out=out, runner=runner, shard=shard,
                     scenario={"benchmark": "scenarios", "scenario": name,
                               "plant": "mujoco", "mismatch": "scene (see scenario)",
                               **backend})
    res["paired"] = paired_differences(res["methods"])
    table = report.table1_markdown(res).replace(
        "lemniscate, paper mismatch", f"MuJoCo scenario {name}")
    save_text(out / "table.md", table)
    if render:
        from metacal.sim.mujoco_scene import render_strip

        runner(None, [None], [0], record=True)
        try:
            render_strip(runner.plant, out / "flight.png")
            res["render"] = "flight.png"
        except Exception as exc:  # no OpenGL here: the numbers stand without the picture
            res["render"] = f"not rendered: {type(exc).__name__}: {exc}".splitlines()[0]
            logging.getLogger("metacal").warning(f"note: {res['render']}")
    save_results(out / "results.json", res)
    print()
    print(table)
    pr = res["paired"]
    for m in report.THETA_METHODS:
        e = pr.get(m, {}).get("estimation_rmse")
        if e:
            lo, hi = e["ci95"]
            ci = "n < 2" if lo is None else f"[{lo:+.3f}, {hi:+.3f}]"
            print(f"  {m:14s} / {pr['baseline']}: estimation RMSE x{e['ratio_of_means']:.2f}"
                  f" (paired diff {e['mean_difference']:+.3f}, 95% CI {ci} m/s^2)")
    print(f"{name}: {res['wall_time_s']:.1f} s")
    runner.plant.close()
    return res
