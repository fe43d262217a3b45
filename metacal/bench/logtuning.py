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
noise variance of each measurement that can be shared on the same logs (about the reference),
scores the residual's correlation times and keeps the best when it lowers the score.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from metacal.api.logs import run_estimator_on_log, run_estimator_on_logs
from metacal.api.scoring import scored
from metacal.api.vehicles import basis_size
from metacal.bench import tuning
from metacal.symbolic import registry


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
    if "share_noise" in registry.info(method).blocks and np.isfinite(res.best_score):
        res = fit_share(res, make, logs, refs, params, basis_size(method, model), track)
    return res


SHARE_CORR = (0.0, 0.03, 0.1, 0.2, 0.4)
"""``observer.share_corr`` values (s) :func:`fit_share` tries first; doubled past the largest
while the largest is the best, up to :data:`SHARE_CORR_MAX`."""
SHARE_CORR_MAX = 6.4
SHARE_SCALE = (0.25, 0.5, 1.0, 2.0)
"""Multiples of a measurement's noise variance (about the reference) :func:`fit_share` tries as
``observer.share_noise``; halved below the smallest or doubled past the largest while that end
is the best, within :data:`SHARE_SCALE_RANGE`."""
SHARE_SCALE_RANGE = (1 / 64, 16.0)


def fit_share(res: tuning.TuningResult, make, logs, refs, params, k: int | None = None,
              track: str | None = None) -> tuning.TuningResult:
    """``res`` with its best gains' measurement share fitted (:mod:`metacal.symbolic.observers`)
    when that lowers the mean RMSE over the logs, else ``res`` unchanged.

    Per shared measurement -- the track's ``d_meas`` (``hold``'s output) and, on the velocity
    track, the raw velocity difference (:func:`metacal.formats.loglabels.disturbance_measurement`)
    -- ``n`` is that measurement's variance about the reference over every log's scored samples
    (all axes). The search is by coordinates: ``share_corr`` over :data:`SHARE_CORR` with
    ``share_noise = n``, then ``share_noise`` over :data:`SHARE_SCALE` times ``n`` at the best
    correlation time, then ``share_corr`` again at the best noise (each grid extended while
    its end is the best; ``bounds`` says where that stopped at a limit, for the measurement
    kept). The measured variance is a starting point, not the answer: the filtered ``d_meas``
    is low-passed, so its error is not the white noise the filter models. Every candidate is
    a table row with its certificate for the basis size ``k``; the best is kept when it beats
    ``res``."""
    from metacal.formats.loglabels import disturbance_measurement

    def estimates(method, gains_list):
        est = make(method, gains_list[0])
        index = [i for _ in gains_list for i in range(len(logs))]
        d = run_estimator_on_logs(est, logs, params, index,
                                  [g for g in gains_list for _ in logs])
        return [x[:logs[i].samples] for x, i in zip(d, index, strict=True)]

    def variance(meas):
        sq = [((d - ref) ** 2)[np.isfinite(ref).all(axis=1) & np.isfinite(d).all(axis=1)]
              for d, ref in zip(meas, refs, strict=True)]
        return float(np.mean(np.concatenate(sq))) if sum(x.size for x in sq) else 0.0

    def score_all(gains_list):
        d = estimates(res.method, gains_list)
        n = len(logs)
        return [float(np.mean([scored(x, ref) for x, ref in
                               zip(d[j * n:(j + 1) * n], refs, strict=True)]))
                for j in range(len(gains_list))]

    sources = {"filtered": estimates("hold", [res.best])}
    if track == "velocity":
        sources["raw"] = [disturbance_measurement(log, "velocity", params=params) for log in logs]
    rows, best, best_bounds = [], None, {}
    for source, meas in sources.items():
        noise = variance(meas)
        if not noise > 0:
            continue
        scores, bounds = {}, {}   # (share_corr, noise scale) -> mean RMSE
        tried = {}                # (share_corr, noise scale) -> (gains, values)

        def score_points(points, source=source, noise=noise, scores=scores, tried=tried):
            todo = [p for p in points if p not in scores]
            for c, s in todo:
                tried[(c, s)] = (res.best.with_values(share_noise=noise * s, share_corr=c,
                                                      share_source=source),
                                 {**res.best_values, "share_noise": noise * s,
                                  "share_corr": c, "share_source": source})
            cands = [tried[p][0] for p in todo]
            for p, sc in zip(todo, score_all(cands) if cands else [], strict=True):
                scores[p] = sc
                g, values = tried[p]
                rows.append({"values": values, "score": sc,
                             "certified": tuning.certified(res.method, g, k)})

        def line(axis, values, fixed, lo, hi, name, scores=scores, bounds=bounds):
            """Best value along one axis (0: share_corr, 1: noise scale) with the other fixed;
            the grid doubled past its largest value while that is the best, and halved below
            its smallest while that is the best (when ``lo > 0``), within ``[lo, hi]``."""
            def point(v):
                return (v, fixed) if axis == 0 else (fixed, v)

            values = list(values)
            while True:
                score_points([point(v) for v in values])
                # on a tie the value nearest the start (scale 1: the measured variance)
                top = min(values, key=lambda v: (scores[point(v)],
                                                 abs(np.log2(v)) if axis == 1 else 0.0))
                step = (2 * top if top == max(values) else
                        top / 2 if top == min(values) and lo > 0 else None)
                if step is not None and lo <= step <= hi:
                    values.append(step)
                    continue
                if step is None:
                    bounds.pop(name, None)
                else:
                    unit = " s" if axis == 0 else " x the measured variance"
                    bounds[name] = (f"largest tried ({top:g}{unit})" if step > top
                                    else f"smallest tried ({top:g}{unit})")
                return top

        corr = line(0, SHARE_CORR, 1.0, 0.0, SHARE_CORR_MAX, "share_corr")
        scale = line(1, SHARE_SCALE, corr, *SHARE_SCALE_RANGE, "share_noise")
        if scale != 1.0:
            corr = line(0, SHARE_CORR, scale, 0.0, SHARE_CORR_MAX, "share_corr")
        sc = scores[(corr, scale)]
        if sc < res.best_score and (best is None or sc < best[2]):
            best = (*tried[(corr, scale)], sc)
            best_bounds = dict(bounds)
    if best is None:
        return res
    gains, values, score = best
    return dataclasses.replace(res, best=gains, best_values=values, best_score=score,
                               table=[*res.table, *rows], bounds={**res.bounds, **best_bounds})
