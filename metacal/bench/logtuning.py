"""Gain tuning on flight logs (``metacal tune``): the benchmarks' procedure
(:mod:`metacal.bench.tuning`: same grids, certified gains only) with each log as one tuning
seed.

A candidate's score on a log is its estimation RMSE (m/s^2, all axes) over the log's scored
samples (valid, reference finite) against the reference (``d_true``, else ``d_ref``;
:func:`metacal.formats.flightlog.scoring_reference`), and its score is the mean over the logs.
The base gains are the defaults at the logs' sample time, so every certificate is checked at
that sample time.

Then, for the estimators whose output takes a share of the measurement (``observer.share_noise``,
the ``meta-*`` ones; :mod:`metacal.symbolic.observers`), :func:`fit_share` measures the
measurement's noise variance on the same logs (``hold``'s output about the reference) and
keeps it when it lowers the score.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from metacal.api.logs import run_estimator_on_log, run_estimator_on_logs
from metacal.api.scoring import scored
from metacal.api.vehicles import basis_size
from metacal.bench import tuning


def tune_on_logs(method: str, logs, refs, params, track: str, model, grid: str = "full",
                 drag_model=None, *, backend: str = "local", workers: int = 1,
                 address: str | None = None, batched: bool = True,
                 search: str = "refine", on_stage=None) -> tuning.TuningResult:
    """:func:`metacal.bench.tuning.tune` with each log as one tuning seed (module docstring);
    ``backend``, ``workers``, ``address`` (:mod:`metacal.backend`) shard the logs' scoring
    (local with one worker: in this process; the same scores either way). ``batched``: every
    candidate of a group on every log as one batch
    (:func:`metacal.api.logs.run_estimator_on_logs`); false: one log at a time (the
    reference path of ``metacal bench tune``; the same scores). ``search``
    (:data:`metacal.bench.tuning.SEARCHES`): ``refine`` (:func:`metacal.bench.tuning.tune_refined`,
    ``on_stage`` told each stage) or the exhaustive ``grid`` (at the ``grid`` level)."""
    from metacal.backend import distributed
    from metacal.symbolic.estimators import build_estimator
    from metacal.symbolic.gains import DEFAULT_GAINS

    base = DEFAULT_GAINS.replace(dt=logs[0].dt)
    sharded = distributed(backend, workers)

    def make(m, gains):
        return build_estimator(m, params, track, gains, model, drag_model)

    def run_batch(est, gains_list, seed_list):
        score = np.zeros(len(gains_list))
        seeds = np.asarray(seed_list)
        if sharded:   # the logs sharded over the backend: the same scores
            from metacal.bench.distributed import score_logs

            score = score_logs(method, params, track, model, drag_model, gains_list, seeds,
                               logs, refs, backend=backend, workers=workers, address=address)
        if not sharded and batched:
            d_hat = run_estimator_on_logs(est, logs, params, seeds, list(gains_list))
            score = np.array([scored(d[:logs[s].samples], refs[s])
                              for d, s in zip(d_hat, seeds, strict=True)])
        for s in () if sharded or batched else np.unique(seeds):
            idx = np.flatnonzero(seeds == s)
            d_hat = run_estimator_on_log(est, logs[s], params,
                                         gains=[gains_list[i] for i in idx])
            score[idx] = [scored(d, refs[s]) for d in d_hat]
        # tuning.tune scores rmse(d_hat - d_true) per entry: hand it the per-log RMSE itself
        return {"d_hat": score[:, None, None], "d_true": np.zeros((len(score), 1, 1))}

    if search == "refine":
        res = tuning.tune_refined(method, make, run_batch, range(len(logs)), base,
                                  basis_size(method, model), on_stage=on_stage)
    else:
        res = tuning.tune(method, make, run_batch, range(len(logs)), base, grid,
                          basis_size(method, model))
    from metacal.symbolic import registry

    if "share_noise" in registry.info(method).blocks and np.isfinite(res.best_score):
        res = fit_share(res, make, logs, refs, params, basis_size(method, model))
    return res


def fit_share(res: tuning.TuningResult, make, logs, refs, params, k: int | None = None
              ) -> tuning.TuningResult:
    """``res`` with its best gains' ``observer.share_noise`` set to the variance of the
    disturbance measurement about the reference over every log's scored samples (the ``hold``
    estimator's output, all axes; module docstring), kept (a row added to the table, with its
    certificate for the basis size ``k``) when the mean RMSE over the logs falls, else
    ``res`` unchanged."""

    def estimates(method, gains):
        est = make(method, gains)
        d = run_estimator_on_logs(est, logs, params, range(len(logs)), [gains] * len(logs))
        return [x[:log.samples] for x, log in zip(d, logs, strict=True)]

    sq = [((d - ref) ** 2)[np.isfinite(ref).all(axis=1) & np.isfinite(d).all(axis=1)]
          for d, ref in zip(estimates("hold", res.best), refs, strict=True)]
    noise = float(np.mean(np.concatenate(sq))) if sum(x.size for x in sq) else 0.0
    if not noise > 0:
        return res
    gains = res.best.with_values(share_noise=noise)
    score = float(np.mean([scored(d, ref) for d, ref in
                           zip(estimates(res.method, gains), refs, strict=True)]))
    if not score < res.best_score:
        return res
    values = {**res.best_values, "share_noise": noise}
    row = {"values": values, "score": score,
           "certified": tuning.certified(res.method, gains, k)}
    return dataclasses.replace(res, best=gains, best_values=values, best_score=score,
                               table=[*res.table, row])
