"""``metacal bench sim``: closed-loop simulation speed and the DFBC lemniscate figures.

``--plant casadi`` (default): the lemniscate with the DFBC (outer loop 50 Hz, inner loops and
plant at 200 Hz) for a batch of 1 and of ``--batch`` rollouts, rollout-steps per second
(control steps times rollouts over wall time; the compiled Functions are built before
timing), plus the tracking RMSE on the nominal plant (after the first 0.5 s) and with the
paper mismatch.

``--plant mujoco``: the MuJoCo scenes ``payload`` (S1) and ``wind`` (S2) with ``--batch``
rollouts, the DFBC and the ``--estimator`` (default ``do``) in the loop at their own rates,
native batched rollouts (one ``mujoco.rollout`` call per inner period for the whole batch,
``--threads`` threads) beside the CasADi batch plant on the same work (same reference,
controller, estimator, batch and duration, without the scene's extra physics, which the
CasADi plant does not have), with the scene's physics integrated by RK4 (``mujoco``, the
default) and by ``implicitfast`` (``mujoco_implicitfast``, first order; the largest position
difference from the RK4 run on the same seeds is reported beside it), and, with RK4, the
batch split by seed over ``--processes`` worker processes of one rollout thread each
(``mujoco_processes``: the Python side of each shard runs beside the other's physics; timed
from the first shard's start to the last one's end, after the workers are warmed up).
Reports physics steps per second (rollouts times physics steps over wall time) and the mean
tracking RMSE for each, ``--repeat`` times (the best and all). The machine may be shared:
the 1-minute load average is recorded after every run.

Writes ``DIR/results.json``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from metacal.bench.provenance import save_results
from metacal.mpc.dfbc import DFBC
from metacal.sim import metrics, scenarios
from metacal.sim.runner import PlantSim, RunConfig, run_closed_loop
from metacal.sim.sensors import SensorConfig, Sensors
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.params import preset


def _timed(params, sc, plant, cfg, estimator, seeds):
    """-> (wall s, RunLog) of one closed-loop run."""
    ctrl = DFBC(params, cfg.dt_inner)
    t0 = time.perf_counter()
    log = run_closed_loop(params, sc.trajectory, ctrl, estimator, x0=sc.x0, config=cfg,
                          mismatch=sc.mismatch, force=sc.force, plant=plant, seeds=seeds,
                          sensors=Sensors(SensorConfig(track="imu")))
    return time.perf_counter() - t0, log


_WORKER: dict = {}   # per process: the scene, plant and estimator of a shard


def _shard_run(job: tuple) -> tuple[float, float]:
    """One shard of the split measurement, in a worker process: ``job = (scene, seeds,
    duration, estimator, warm)``; builds (once per process) and runs the closed loop ->
    (start, end) wall-clock times (s since the epoch) of the run alone."""
    from metacal.sim.mujoco_scenarios import build_scene_scenario

    name, seeds, duration, estimator, warm = job
    params = preset("paper")
    key = (name, tuple(seeds), duration, estimator)
    if key not in _WORKER:
        sc, plant = build_scene_scenario(name, params, seeds=seeds, duration=duration,
                                         nthread=1)
        _WORKER[key] = (sc, plant, build_estimator(estimator, params, "imu"))
    sc, plant, est = _WORKER[key]
    cfg = RunConfig(duration=0.1 if warm else duration)
    ctrl = DFBC(params, cfg.dt_inner)
    t0 = time.time()
    run_closed_loop(params, sc.trajectory, ctrl, est, x0=sc.x0, config=cfg,
                    mismatch=sc.mismatch, force=sc.force, plant=plant, seeds=np.asarray(seeds),
                    sensors=Sensors(SensorConfig(track="imu")))
    return t0, time.time()


def _split_rates(name: str, B: int, cfg: RunConfig, estimator: str, n: int, repeat: int
                 ) -> list[float]:
    """Wall time (s) of each of ``repeat`` runs of the batch split by seed over ``n`` worker
    processes (spawned and warmed up first): from the first shard's start to the last
    shard's end."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    shards = [s.tolist() for s in np.array_split(np.arange(B), n)]
    walls = []
    with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn")) as pool:
        list(pool.map(_shard_run, [(name, s, cfg.duration, estimator, True) for s in shards]))
        for _ in range(repeat):
            spans = list(pool.map(_shard_run, [(name, s, cfg.duration, estimator, False)
                                               for s in shards]))
            walls.append(max(e for _, e in spans) - min(t for t, _ in spans))
    return walls


def _run_mujoco(*, batch, duration, estimator, threads, repeat, processes, out) -> dict:
    from metacal.sim.mujoco_scenarios import build_scene_scenario

    params = preset("paper")
    B = max(1, batch)
    cfg = RunConfig(duration=duration or 2.0)
    seeds = np.arange(B)
    est = build_estimator(estimator, params, "imu")
    res_all = {"config": {"plant": "mujoco", "batch": B, "duration": cfg.duration, "dt": cfg.dt,
                      "inner_substeps": cfg.inner_substeps, "estimator": estimator,
                      "controller": "dfbc", "threads": threads, "track": "imu",
                      "cpu_count": os.cpu_count(), "load_average_start": os.getloadavg()}}
    steps = B * cfg.n_steps * cfg.inner_substeps
    for name in ("payload", "wind"):
        plants = {}
        for label, integrator in (("mujoco", "RK4"), ("mujoco_implicitfast", "implicitfast")):
            sc, plants[label] = build_scene_scenario(
                name, params, seeds=seeds, dt_inner=cfg.dt_inner, duration=cfg.duration,
                nthread=threads, integrator=integrator)
        plants["casadi"] = PlantSim(params, cfg.dt_inner)
        warm = RunConfig(duration=0.1)
        for pl in plants.values():
            _timed(params, sc, pl, warm, est, seeds)
        res, logs = {}, {}
        labels = list(plants) + (["mujoco_processes"] if processes > 1 else [])
        for label in labels:
            walls, loads = [], []
            if label == "mujoco_processes":
                walls = _split_rates(name, B, cfg, estimator, processes, repeat)
                loads = [os.getloadavg()[0]] * len(walls)
            for _ in range(repeat if label in plants else 0):
                wall, logs[label] = _timed(params, sc, plants[label], cfg, est, seeds)
                walls.append(wall)
                loads.append(os.getloadavg()[0])
            rates = [steps / w for w in walls]
            res[label] = {"physics_steps": steps, "seconds": walls,
                          "physics_steps_per_s": rates, "best_physics_steps_per_s": max(rates),
                          "rollout_steps_per_s_best": B * cfg.n_steps / min(walls),
                          "load_average_1min": loads}
            if label in logs:
                e = logs[label]["x_true"][:, :, 0:3] - logs[label]["p_ref"]
                res[label]["tracking_rmse"] = float(np.mean(metrics.rmse(e)))
            print(f"{name:8s} {label:19s}: {steps} physics steps (B = {B}) -> "
                  + ", ".join(f"{r:,.0f}" for r in rates) + " physics steps/s "
                  f"(best {max(rates):,.0f}; load {', '.join(f'{x:.2f}' for x in loads)})")
        # what the first-order integrator costs in accuracy against RK4 (same seeds)
        dev = np.abs(logs["mujoco_implicitfast"]["x_true"][:, :, 0:3]
                     - logs["mujoco"]["x_true"][:, :, 0:3])
        res["implicitfast_vs_rk4_max_position_m"] = float(np.max(dev))
        print(f"{name:8s} implicitfast vs RK4: max position difference {np.max(dev):.2e} m; "
              f"tracking RMSE {res['mujoco']['tracking_rmse']:.4f} (RK4) vs "
              f"{res['mujoco_implicitfast']['tracking_rmse']:.4f} m")
        for pl in plants.values():
            if hasattr(pl, "close"):
                pl.close()
        res_all[name] = res
    res_all["config"]["load_average_end"] = os.getloadavg()
    print(f"load average {res_all['config']['load_average_start'][0]:.2f} -> "
          f"{res_all['config']['load_average_end'][0]:.2f} on {os.cpu_count()} cores")
    save_results(out / "results.json", res_all)
    return res_all


def bench_sim(*, plant: str = "casadi", duration: float | None = None, batch: int = 500,
              estimator: str = "do", threads: int = 2, repeat: int = 3, processes: int = 2,
              out: Path) -> dict:
    """Run the benchmark of the module docstring; writes ``out/results.json`` and returns
    its content."""
    if plant == "mujoco":
        return _run_mujoco(batch=batch, duration=duration, estimator=estimator,
                           threads=threads, repeat=repeat, processes=processes, out=out)
    params = preset("paper")
    cfg = RunConfig(duration=duration or 7.5)
    ctrl = DFBC(params, cfg.dt_inner)
    sim = PlantSim(params, cfg.dt_inner)
    res = {"config": {"duration": cfg.duration, "dt": cfg.dt,
                      "inner_substeps": cfg.inner_substeps, "track": "imu"}}
    for B in (1, max(1, batch)):
        sc = scenarios.build_scenario("lemniscate", params, "paper", B)
        kw = dict(x0=sc.x0, mismatch=sc.mismatch, force=sc.force, plant=sim,
                  sensors=Sensors(SensorConfig(track="imu")))
        run_closed_loop(params, sc.trajectory, ctrl, config=RunConfig(duration=0.1), **kw)
        t0 = time.perf_counter()
        run_closed_loop(params, sc.trajectory, ctrl, config=cfg, **kw)
        wall = time.perf_counter() - t0
        rate = B * cfg.n_steps / wall
        res[f"batch_{B}"] = {"rollouts": B, "steps": cfg.n_steps, "seconds": wall,
                             "rollout_steps_per_s": rate}
        print(f"batch {B:4d}: {B * cfg.n_steps} rollout-steps in {wall:.3f} s "
              f"-> {rate:,.0f} rollout-steps/s")
    for mismatch in ("none", "paper"):
        sc = scenarios.build_scenario("lemniscate", params, mismatch)
        log = run_closed_loop(params, sc.trajectory, ctrl, x0=sc.x0, config=cfg,
                              mismatch=sc.mismatch, force=sc.force, plant=sim,
                              sensors=Sensors(SensorConfig(track="imu")))
        e = log["x_true"][0, :, 0:3] - log["p_ref"][0]
        r = {"tracking_rmse": float(metrics.rmse(e)),
             "tracking_rmse_after_0.5s": float(metrics.rmse(metrics.skip(log.t, e, 0.5))),
             "tracking_rmse_paper": float(metrics.paper_metric(e, metrics.PAPER_N_TRACKING))}
        res[f"lemniscate_{mismatch}"] = r
        print(f"lemniscate, mismatch {mismatch:5s}: tracking RMSE {r['tracking_rmse']:.4f} m "
              f"(after 0.5 s {r['tracking_rmse_after_0.5s']:.4f}, paper metric "
              f"{r['tracking_rmse_paper']:.4f})")
    save_results(out / "results.json", res)
    return res
