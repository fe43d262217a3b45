"""``metacal bench tune``: the time of ``metacal tune --logs`` on a set of flight logs.

The logs are synthetic (:func:`synthetic_logs`): a vehicle flying a slow horizontal circle
under a smooth disturbance made of a few sinusoids per axis, with the attitude, collective
thrust and accelerometer the nominal model needs to fly it exactly, plus white measurement
noise. The estimators' cost does not depend on what the log contains, so the timing is the
timing of the same number of real logs of that length and rate.

Each round times ``after``, what ``metacal tune`` does (:func:`metacal.bench.logtuning.tune_on_logs`
with the ``refine`` search, every candidate of a stage on every log as one batch, one call
per time step) and, with ``compare``, ``before``: the exhaustive grid run one log at a time
(the procedure before the batched refinement), alternating which runs first. The JSON holds
every round with the machine load, the medians and their ratio, and each method's best score
under both, so the speed-up is seen beside what it costs in tuning quality.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from metacal.symbolic import rotations as rot
from metacal.symbolic.params import GRAVITY


def synthetic_logs(directory: str | Path, n: int = 12, duration: float = 50.0,
                   rate: float = 50.0, seed: int = 0, mass: float = 0.83) -> list[Path]:
    """Write ``n`` flight logs of ``duration`` s at ``rate`` Hz (module docstring) to
    ``directory/log-XX.npz``; log ``i`` uses the seed ``seed + i``. Returns the paths."""
    from metacal.formats.flightlog import save_flight_log

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    t = np.arange(int(round(duration * rate)) + 1) / rate
    for i in range(n):
        rng = np.random.default_rng(seed + i)
        w = 2 * np.pi / rng.uniform(8.0, 14.0)
        r = rng.uniform(0.5, 1.5)
        p = np.stack([r * np.cos(w * t), r * np.sin(w * t), 1.0 + 0.1 * np.sin(0.5 * w * t)], 1)
        v = np.gradient(p, t, axis=0)
        a = np.gradient(v, t, axis=0)
        amp, freq, phase = (rng.uniform(0.2, 1.0, (3, 3)), rng.uniform(0.05, 1.5, (3, 3)),
                            rng.uniform(0, 2 * np.pi, (3, 3)))
        d = np.einsum("ij,tij->ti", amp, np.sin(2 * np.pi * freq * t[:, None, None] + phase))
        f = a + np.array([0.0, 0.0, GRAVITY]) - d          # thrust acceleration, world
        thrust = mass * np.linalg.norm(f, axis=1)
        z = f / np.linalg.norm(f, axis=1, keepdims=True)
        x = np.cross(np.cross(z, [1.0, 0.0, 0.0]), z)
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        R = np.stack([x, np.cross(z, x), z], axis=2)
        q = np.asarray(rot.quaternion_wxyz_from_rotation_matrix(R))
        q *= np.where(q[:, :1] < 0, -1.0, 1.0)
        accel = np.einsum("tji,tj->ti", R, f + d)         # body specific force
        noise = {"p": 0.002, "v": 0.01, "accel": 0.05}
        arrays = {"t": t, "p": p, "v": v, "q": q, "omega": np.zeros_like(p),
                  "accel": accel, "thrust": thrust, "mass": np.array(mass), "d_true": d}
        for k, s in noise.items():
            arrays[k] = arrays[k] + s * rng.standard_normal(arrays[k].shape)
        path = directory / f"log-{i:02d}.npz"
        save_flight_log(path, arrays)
        paths.append(path)
    return paths


def bench_tune(out: str | Path, *, logs: int = 12, duration: float = 50.0, rate: float = 50.0,
               estimators: str = "all", grid: str = "full", rounds: int = 1,
               compare: bool = True) -> dict:
    """Time ``tune --logs`` (module docstring); writes ``out/bench_tune.json``."""
    from metacal.api.progress import progress
    from metacal.api.scoring import method_names, scored_logs
    from metacal.bench.logtuning import tune_on_logs
    from metacal.bench.provenance import save_results
    from metacal.bench.tuning import GRIDS

    out = Path(out)
    paths = synthetic_logs(out / "logs", logs, duration, rate)
    read, params, track, _, refs = scored_logs(paths)
    methods = method_names(estimators, GRIDS)
    paths_run = {"after": {"batched": True, "search": "refine"},
                 "before": {"batched": False, "search": "grid"}}
    runs: dict[str, list] = {k: [] for k in (paths_run if compare else ["after"])}
    scores: dict[str, dict] = {}
    for r in range(rounds):
        order = list(runs) if r % 2 == 0 else list(reversed(runs))
        for name in order:
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            res = {}
            for m in methods:
                res[m] = tune_on_logs(m, read, refs, params, track, None, grid,
                                      **paths_run[name])
                progress(f"  {name} {m}: {res[m].best_score:.4f} with {res[m].best_values}")
            sec = time.perf_counter() - t0
            runs[name].append({"seconds": sec, "load_1min": load})
            scores[name] = {m: v.best_score for m, v in res.items()}
            progress(f"round {r + 1}/{rounds} {name}: {sec:.1f} s (load {load:.1f})")
    med = {k: float(np.median([x["seconds"] for x in v])) for k, v in runs.items()}
    result = {"case": {"logs": logs, "duration_s": duration, "rate_hz": rate, "track": track,
                       "estimators": methods, "grid": grid},
              "rounds": runs, "median_seconds": med, "best_scores": scores,
              "cpu_count": os.cpu_count()}
    if compare:
        result["speedup_before_over_after"] = med["before"] / med["after"]
        result["score_ratio_after_over_before"] = {
            m: scores["after"][m] / scores["before"][m] for m in methods}
    save_results(out / "bench_tune.json", result)
    return result
