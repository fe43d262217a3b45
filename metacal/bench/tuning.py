"""One gain-tuning procedure for every estimator (docs/protocol.md).

Procedure (the same for every method and benchmark):

1. Each method has a small grid over its *own* gains (:data:`GRIDS`, declared with the rest of
   the method in :mod:`metacal.symbolic.registry`; every other gain keeps
   its default from :data:`~metacal.symbolic.gains.DEFAULT_GAINS`). The grids span one and a
   half to two decades of each gain on a roughly logarithmic spacing; for the discrete laws
   they reach beyond the sample-time stability limits (``h L < 2``, ``h P n_c |phi|^2 < 2``),
   so an unstable candidate simply scores badly.
2. Every candidate runs the benchmark's *estimation run* (no feed-forward, so every method
   flies the same path) on the *tuning seeds* -- sensor noise and disturbance draws distinct
   from the evaluation seeds. All candidates sharing a buffer length ``n_c`` run as one batch
   (:meth:`Estimator.reset` with one gain set per rollout).
3. A candidate's score is its estimation RMSE (per-axis RMSE of ``d_hat - d_true`` over the
   whole run, m/s^2), averaged over the tuning seeds; non-finite scores count as infinite.
   The lowest score among the *certified* candidates wins (ties: the first in grid order).
   Certified (:func:`certified`) means that the discrete laws are contractions at the sample
   time for every admissible feature value (:mod:`metacal.symbolic.stability`): the observer
   map ``I - K`` and, for the concurrent-learning law, ``h (P s_max + sigma) < 2`` with
   ``s_max = n_c k`` (tanh features, ``|phi_j| <= 1``). A gain that happens to work on the
   tuning runs but can diverge under stronger excitation is never chosen.

Methods without gains (``none``, ``hold``) have a single candidate. ``grid="coarse"`` keeps
every other grid value (used by ``metacal demo --quick``).

:data:`PAPER_GAINS` holds the authors' settings (docs/paper.md section 4) for the
reproduction mode.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from metacal import MetacalError
from metacal.sim import metrics
from metacal.symbolic import registry
from metacal.symbolic.gains import DEFAULT_GAINS, Gains

GRID_LEVELS = ("full", "coarse")
GRIDS: dict[str, dict[str, tuple]] = {n: e.grid for n, e in registry.REGISTRY.items()}
"""Tuning grid per method (declared in :mod:`metacal.symbolic.registry`)."""
PAPER_GAINS: dict[str, dict[str, dict]] = {
    scenario: {n: e.paper[scenario] for n, e in registry.REGISTRY.items()}
    for scenario in ("table1", "push")}
"""The paper's gains per benchmark scenario and method (from the registry)."""


def apply(base: Gains, **kw) -> Gains:
    """``base`` with the named gains replaced (:meth:`Gains.with_values`)."""
    return base.with_values(**kw)


def candidates(method: str, base: Gains = DEFAULT_GAINS, grid: str = "full"
               ) -> list[tuple[dict, Gains]]:
    """The grid of ``method`` as ``[(tuned values, Gains)]`` in grid order."""
    if method not in GRIDS:
        raise MetacalError(f"no tuning grid for method {method!r}")
    if grid not in GRID_LEVELS:
        raise MetacalError(f"unknown grid level {grid!r}; choose from {GRID_LEVELS}")
    spec = GRIDS[method]
    axes = {k: (v[::2] + ((v[-1],) if len(v) % 2 == 0 else ()) if grid == "coarse" else v)
            for k, v in spec.items()}
    keys = list(axes)
    out = []
    for combo in itertools.product(*(axes[k] for k in keys)):
        vals = dict(zip(keys, combo))
        out.append((vals, apply(base, **vals)))
    return out


def paper_gains(method: str, scenario: str = "table1", base: Gains = DEFAULT_GAINS
                ) -> tuple[dict, Gains]:
    vals = PAPER_GAINS[scenario].get(method, {})
    return dict(vals), apply(base, **vals)


@dataclass(frozen=True)
class TuningResult:
    method: str
    best_values: dict
    best: Gains
    best_score: float
    seeds: tuple
    table: list = field(default_factory=list)   # [{"values": {...}, "score": float}]
    at_edge: tuple = ()                          # tuned gains whose best value is a grid end
    score: str = "estimation"                    # one of SCORES

    def to_dict(self) -> dict:
        return {"method": self.method, "best": self.best_values, "best_score": self.best_score,
                "seeds": list(self.seeds), "score": ("mean estimation RMSE (m/s^2) over seeds"
                                                  if self.score == "estimation" else
                                                  "mean tracking RMSE (m) over seeds"),
                "at_grid_edge": list(self.at_edge),
                "candidates": self.table}


SCORES = ("estimation", "tracking")
"""Tuning scores: the estimation RMSE of the estimation run (m/s^2; the default) or the
tracking RMSE of the control run (m)."""


def _group_scores(est, run_batch, gains_list, seed_list, n_cand: int, score: str) -> np.ndarray:
    """Mean score over the seeds of each of ``n_cand`` candidates run as one batch."""
    try:
        log = run_batch(est, gains_list, seed_list)
    except MetacalError:
        if n_cand == 1:
            return np.array([np.inf])
        per = len(seed_list) // n_cand
        return np.concatenate([_group_scores(est, run_batch, gains_list[i * per:(i + 1) * per],
                                             seed_list[i * per:(i + 1) * per], 1, score)
                               for i in range(n_cand)])
    e = (log["d_hat"] - log["d_true"]) if score == "estimation" else (
        log["x_true"][..., 0:3] - log["p_ref"])
    return np.mean(metrics.rmse(e).reshape(n_cand, -1), axis=1)


def certified(method: str, gains: Gains, k: int | None) -> bool:
    """Worst-case sample-time certificate of ``method``'s discrete laws at ``gains.dt``
    (:func:`metacal.symbolic.registry.sample_time_certified`); ``k`` the representation's
    basis size (needed by the concurrent-learning methods)."""
    return registry.sample_time_certified(method, gains, k)[0]


def tune(method: str, make_estimator, run_batch, seeds, base: Gains = DEFAULT_GAINS,
         grid: str = "full", k: int | None = None, score: str = "estimation") -> TuningResult:
    """Run the procedure of the module docstring for ``method``.

    make_estimator(method, gains) -> an Estimator built for ``gains`` (its n_c);
    run_batch(estimator, gains_list, seeds) -> RunLog of the estimation run, one rollout per
    entry (estimator state reset to ``gains_list``); seeds: the tuning seeds. ``score``
    (:data:`SCORES`): ``"tracking"`` scores the position RMSE ``p_true - p_ref`` (m) of the
    runs instead (``run_batch`` then runs the control run, ``d_hat`` fed forward, e.g. with
    the MPC in the loop); a group whose closed loop diverges is rerun one candidate at a
    time and the divergent candidates score infinite.
    """
    if score not in SCORES:
        raise MetacalError(f"unknown tuning score {score!r}; choose from {', '.join(SCORES)}")
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise MetacalError("tuning needs at least one seed")
    cands = candidates(method, base, grid)
    scores = np.full(len(cands), np.inf)
    groups: dict[int, list[int]] = {}
    for i, (_, g) in enumerate(cands):
        groups.setdefault(g.adaptive.n_c, []).append(i)
    for idx in groups.values():
        est = make_estimator(method, cands[idx[0]][1])
        gains_list = [cands[i][1] for i in idx for _ in seeds]
        seed_list = [s for _ in idx for s in seeds]
        sc = _group_scores(est, run_batch, gains_list, seed_list, len(idx), score)
        scores[idx] = np.where(np.isfinite(sc), sc, np.inf)
    ok = np.array([certified(method, g, k) for _, g in cands])
    if not ok.any():
        raise MetacalError(f"{method}: no candidate of the tuning grid is certified")
    best = int(np.argmin(np.where(ok, scores, np.inf)))
    table = [{"values": v, "score": float(s) if np.isfinite(s) else None,
              "certified": bool(c)} for (v, _), s, c in zip(cands, scores, ok)]
    spec = GRIDS[method]
    edge = tuple(k for k, v in cands[best][0].items()
                 if len(spec[k]) > 1 and v in (spec[k][0], spec[k][-1]))
    return TuningResult(method, cands[best][0], cands[best][1], float(scores[best]), seeds,
                        table, edge, score)
