"""The Monte-Carlo benchmarks and their tuning sweeps sharded by seed over a backend
(:mod:`metacal.backend`: local processes or a Ray cluster).

Every benchmark run is a batch call ``runner(est, gains_list, seeds, **kw)`` (one rollout
per entry: a seed and a gain set); the rollouts of a batch are independent (sensor noise,
turbulence, initial swing and push profiles are seeded per rollout, every compiled Function
is mapped column by column), so a batch split into shards by seed and put back together in
order is *bit for bit* the batch run in one piece. :class:`ShardedRunner` does that split:
the rollouts are grouped by seed (the order of first appearance), the groups cut into at
most ``workers`` contiguous shards, each shard run by :func:`run_shard` on the backend, and
the logs concatenated in the original order. A shard carries what rebuilds its runner and
estimator in the worker (:class:`Shard`: the runner's ``recipe``, the method, the gains, the
model paths); each worker process keeps the runners and models it built, so the compiled
Functions are built once per worker, not once per shard.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field

import numpy as np

from metacal import MetacalError
from metacal.backend import map_shards

RUNNERS = ("table1", "scenario", "push")


def build_runner(kind: str, kwargs: dict):
    """A benchmark runner from its recipe: ``kind`` in :data:`RUNNERS` and its constructor
    arguments."""
    if kind == "table1":
        from metacal.bench.table1 import Table1Runner

        return Table1Runner(**kwargs)
    if kind == "scenario":
        from metacal.bench.scenarios import SceneRunner

        return SceneRunner(**kwargs)
    if kind == "push":
        from metacal.bench.push import PushRunner

        return PushRunner(**kwargs)
    raise MetacalError(f"unknown runner {kind!r}; choose from {', '.join(RUNNERS)}")


@dataclass(frozen=True)
class Shard:
    """One shard of a batch call: the runner's recipe ``(kind, kwargs)``, the method (None:
    no estimator) with its vehicle, measurement track and model paths, the rollouts' gain sets
    and seeds, and the call's keyword arguments."""

    recipe: tuple
    method: str | None
    params: object
    track: str
    model_dir: str | None
    drag_dir: str | None
    gains: list
    seeds: list
    kwargs: dict = field(default_factory=dict)


_WORKER: dict = {}   # per process: runners and models built for earlier shards


def run_shard(shard: Shard):
    """Run one shard in this process -> its RunLog (the worker side of :class:`ShardedRunner`)."""
    from metacal.bench.common import Models

    key = pickle.dumps(shard.recipe)
    if ("runner", key) not in _WORKER:
        _WORKER[("runner", key)] = build_runner(*shard.recipe)
    runner = _WORKER[("runner", key)]
    est = None
    if shard.method is not None:
        mkey = ("models", pickle.dumps((shard.params, shard.model_dir, shard.drag_dir)))
        if mkey not in _WORKER:
            _WORKER[mkey] = Models.load(shard.params, shard.model_dir, shard.drag_dir)
        models = _WORKER[mkey]
        g0 = shard.gains[0]
        ekey = ("est", mkey[1], shard.method, shard.track, g0.dt, g0.adaptive.n_c)
        if ekey not in _WORKER:
            _WORKER[ekey] = models.make_estimator(shard.method, g0, shard.track)
        est = _WORKER[ekey]
    return runner(est, shard.gains, shard.seeds, **shard.kwargs)


def split_by_seed(seeds, workers: int) -> list[np.ndarray]:
    """Rollout indices of each shard: rollouts grouped by seed (order of first appearance),
    the groups cut into ``min(workers, number of seeds)`` contiguous shards of near-equal
    size; every rollout of a seed is in one shard."""
    seeds = np.asarray(seeds)
    _, first = np.unique(seeds, return_index=True)
    order = seeds[np.sort(first)]
    n = max(1, min(int(workers), len(order)))
    return [np.flatnonzero(np.isin(seeds, group)) for group in np.array_split(order, n)]


def merge_logs(logs: list, index: list[np.ndarray], batch: int):
    """One RunLog of ``batch`` rollouts from shard logs whose rollouts are ``index[i]``."""
    from metacal.sim.runner import RunLog

    first = logs[0]
    arrays = {}
    for key, arr in first.arrays.items():
        if arr is None:
            arrays[key] = None
            continue
        out = np.empty((batch,) + arr.shape[1:], dtype=arr.dtype)
        for lg, idx in zip(logs, index, strict=True):
            out[idx] = lg.arrays[key]
        arrays[key] = out
    theta = None
    if first.theta is not None:
        theta = np.empty((batch,) + first.theta.shape[1:])
        for lg, idx in zip(logs, index, strict=True):
            theta[idx] = lg.theta
    return RunLog(t=first.t, arrays=arrays, mass=first.mass, meta=dict(first.meta),
                  theta=theta)


class ShardedRunner:
    """A benchmark runner (the call ``runner(est, gains_list, seeds, **kw)``) whose batches run
    sharded by seed on a backend (module docstring). ``runner`` is the local runner (its
    ``recipe`` rebuilds it in a worker); ``models`` the benchmark's :class:`Models`."""

    def __init__(self, runner, models, track: str, *, backend: str = "ray", workers: int = 1,
                 address: str | None = None):
        if getattr(runner, "recipe", None) is None:
            raise MetacalError("this benchmark runner cannot be sharded (no recipe)")
        self.local, self.models, self.track = runner, models, track
        self.backend, self.workers, self.address = backend, workers, address
        self.shards_run = 0

    def __getattr__(self, name):
        # the local runner's attributes (duration, plant, scenario, ...) for the caller
        return getattr(self.__dict__["local"], name)

    def __call__(self, est, gains_list, seeds, **kw):
        seeds = [int(s) for s in seeds]
        gains_list = list(gains_list)
        if len(gains_list) != len(seeds):
            raise MetacalError(f"{len(gains_list)} gain sets for {len(seeds)} seeds")
        if kw.get("record"):          # a recorded flight stays in this process
            return self.local(est, gains_list, seeds, **kw)
        index = split_by_seed(seeds, self.workers)
        method = None if est is None else est.name
        shards = [Shard(self.local.recipe, method, self.models.params, self.track,
                        self.models.model_dir, self.models.drag_dir,
                        [gains_list[i] for i in idx], [seeds[i] for i in idx], dict(kw))
                  for idx in index]
        logs = map_shards(run_shard, shards, backend=self.backend, workers=self.workers,
                          address=self.address)
        self.shards_run += len(shards)
        return merge_logs(logs, index, len(seeds))


def sharding(models, backend: str = "local", workers: int = 1, address: str | None = None):
    """The ``shard`` argument of ``run_table1`` / ``run_push`` for a backend
    (:mod:`metacal.backend`): None (batches run in this process) unless it is Ray or several
    workers."""
    from metacal import backend as be

    be.check(backend, workers, address)
    if not be.distributed(backend, workers):
        return None

    def wrap(runner):
        return ShardedRunner(runner, models, runner.track, backend=backend, workers=workers,
                             address=address)
    return wrap


@dataclass(frozen=True)
class LogShard:
    """Flight logs of ``metacal tune`` scored in a worker: the method and how its estimator
    is built (vehicle, track, model paths), per log the gain sets, the log and its
    reference (T, 3)."""

    method: str
    params: object
    track: str
    model: object
    drag_model: object
    gains: list
    logs: list
    refs: list


def score_log_shard(shard: LogShard) -> list[np.ndarray]:
    """Per log of the shard, the estimation RMSE (m/s^2) of each gain set against the log's
    reference (:func:`metacal.api.scoring.scored`, one batch per log as the local run)."""
    from metacal.api.logs import run_estimator_on_log
    from metacal.api.scoring import scored
    from metacal.symbolic.estimators import build_estimator

    out = []
    for gains, log, ref in zip(shard.gains, shard.logs, shard.refs, strict=True):
        g0 = gains[0]
        key = ("log-est", pickle.dumps((shard.method, shard.params, shard.track, shard.model,
                                        shard.drag_model, g0.dt, g0.adaptive.n_c)))
        if key not in _WORKER:
            _WORKER[key] = build_estimator(shard.method, shard.params, shard.track, g0,
                                           shard.model, shard.drag_model)
        d_hat = run_estimator_on_log(_WORKER[key], log, shard.params, gains=list(gains))
        out.append(np.array([scored(d, ref) for d in d_hat]))
    return out


def score_logs(method: str, params, track: str, model, drag_model, gains_list, seeds, logs,
               refs, *, backend: str = "local", workers: int = 1,
               address: str | None = None) -> np.ndarray:
    """The per-entry scores of :func:`metacal.bench.logtuning.tune_on_logs` (entry i: gain
    set ``gains_list[i]`` on log ``seeds[i]``) with the logs sharded over the backend, at most
    ``workers`` shards; the same numbers as the local loop."""
    seeds = np.asarray(seeds)
    by_log = {int(s): np.flatnonzero(seeds == s) for s in np.unique(seeds)}
    groups = np.array_split(np.array(list(by_log)), max(1, min(workers, len(by_log))))
    shards = [LogShard(method, params, track, model, drag_model,
                       [[gains_list[i] for i in by_log[int(s)]] for s in g],
                       [logs[int(s)] for s in g], [refs[int(s)] for s in g]) for g in groups]
    score = np.zeros(len(gains_list))
    for g, res in zip(groups, map_shards(score_log_shard, shards, backend=backend,
                                         workers=workers, address=address),
                      strict=True):
        for s, sc in zip(g, res, strict=True):
            score[by_log[int(s)]] = sc
    return score
