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

``search="refine"`` (what ``metacal tune`` and, from the full grid, the simulated benchmarks
use; :func:`tune_refined`) evaluates only certified candidates: the coarse grid (or the full
grid) first, then the full-grid neighbours of the best until
it stops moving, then, while the best value of a gain is at an end of its range, one more
step beyond that end (the ratio of the grid's last two values; for a gain bounded above,
:data:`CEILINGS`, the ratio of their distances to the bound) -- until the step leaves the
certified region (or the gain's admissible values), or after :data:`MAX_EXTEND` steps. Each
gain where that happened is reported in ``bounds`` with the reason, so no tuned gain stops at
a grid edge unsaid.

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
    bounds: dict = field(default_factory=dict)   # gain -> why the search stopped at its best
    search: str = "grid"                         # one of SEARCHES

    def to_dict(self) -> dict:
        return {"method": self.method, "best": self.best_values, "best_score": self.best_score,
                "seeds": list(self.seeds), "score": ("mean estimation RMSE (m/s^2) over seeds"
                                                  if self.score == "estimation" else
                                                  "mean tracking RMSE (m) over seeds"),
                "at_grid_edge": list(self.at_edge), "search": self.search,
                "bounds_reached": dict(self.bounds), "candidates": self.table}

    def stop_note(self) -> str:
        """Where the search stopped, for a progress line: ``bound reached: gain: why; ...``
        (refined search), ``at grid edge: gain, ...`` (grid search) or empty."""
        if self.bounds:
            return "bound reached: " + "; ".join(f"{q}: {why}" for q, why in self.bounds.items())
        return f"at grid edge: {', '.join(self.at_edge)}" if self.at_edge else ""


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


SEARCHES = ("grid", "refine")
"""Tuning searches: the exhaustive grid, or the refinement of the module docstring."""
MAX_EXTEND = 4
"""Steps the refinement may take beyond either end of a gain's grid."""


CEILINGS = {"forgetting": 1.0}
"""Gains bounded above (the forgetting factor is at most 1): the refinement steps toward the
ceiling geometrically in the distance to it (0.98, 0.995 -> 0.99875, ...), never past it."""


def _beyond(vals: list, up: bool, ceiling: float | None = None):
    """The next value past the end of the sorted ``vals`` (same ratio as the last step, or,
    with a ``ceiling``, the same ratio of the distances to it); None when it cannot be
    formed."""
    a, b = (vals[-2], vals[-1]) if up else (vals[1], vals[0])
    if len(vals) < 2:
        return None
    if ceiling is not None and a < ceiling and b < ceiling:
        return ceiling - (ceiling - b) ** 2 / (ceiling - a)
    if a == 0:
        return None
    nxt = b * (b / a)
    if isinstance(b, int):
        nxt = int(round(nxt))
        if nxt == b or nxt < 1:
            return None
    return nxt


def tune_refined(method: str, make_estimator, run_batch, seeds, base: Gains = DEFAULT_GAINS,
                 k: int | None = None, score: str = "estimation",
                 on_stage=None, start: str = "coarse") -> TuningResult:
    """The ``refine`` search of the module docstring (the arguments of :func:`tune`);
    ``on_stage(text)`` is told each stage (progress). ``start``: ``"coarse"`` (the coarse
    grid, then the full grid's neighbours of the best) or ``"full"`` (the whole full grid
    first, so the result is never worse than :func:`tune` on it; the simulated benchmarks)."""
    if start not in ("coarse", "full"):
        raise MetacalError(f"start must be 'coarse' or 'full', got {start!r}")
    seeds = tuple(int(s) for s in seeds)
    if method not in GRIDS:
        raise MetacalError(f"no tuning grid for method {method!r}")
    spec = {key: sorted(v) for key, v in GRIDS[method].items()}
    keys = list(spec)
    axes = {key: list(v) for key, v in spec.items()}
    seen: dict[tuple, tuple] = {}      # values -> (score, certified)
    bounds: dict[str, str] = {}

    def gains_of(vals: tuple):
        try:
            g = apply(base, **dict(zip(keys, vals)))
            return g if certified(method, g, k) else "uncertified"
        except (MetacalError, ValueError):
            return "invalid"

    def evaluate(combos) -> None:
        todo, groups = [], {}
        for c in combos:
            if c in seen:
                continue
            g = gains_of(c)
            if isinstance(g, str):
                seen[c] = (np.inf, False)
                continue
            todo.append((c, g))
            groups.setdefault(g.adaptive.n_c, []).append(len(todo) - 1)
        for idx in groups.values():
            est = make_estimator(method, todo[idx[0]][1])
            gl = [todo[i][1] for i in idx for _ in seeds]
            sl = [s for _ in idx for s in seeds]
            sc = _group_scores(est, run_batch, gl, sl, len(idx), score)
            for i, v in zip(idx, sc, strict=True):
                seen[todo[i][0]] = (float(v) if np.isfinite(v) else np.inf, True)

    def best() -> tuple | None:
        ok = [(v[0], c) for c, v in seen.items() if v[1]]
        return min(ok, key=lambda x: x[0])[1] if ok else None

    coarse = [v[::2] + ([v[-1]] if len(v) % 2 == 0 else []) for v in (axes[q] for q in keys)]
    if on_stage:
        on_stage(f"{start} grid")
    evaluate(list(itertools.product(*(coarse if start == "coarse" else
                                      [axes[q] for q in keys]))))
    if best() is None:       # nothing certified on the coarse grid: the full grid
        evaluate(list(itertools.product(*(axes[q] for q in keys))))
    if best() is None:
        raise MetacalError(f"{method}: no candidate of the tuning grid is certified")
    steps = {q: [0, 0] for q in keys}
    while True:                        # pattern search on the (extended) grid
        b = best()
        todo = []
        for j, q in enumerate(keys):
            vals, i = axes[q], axes[q].index(b[j])
            for up, nb in ((False, i - 1), (True, i + 1)):
                if 0 <= nb < len(vals):
                    todo.append(b[:j] + (vals[nb],) + b[j + 1:])
                    continue
                if len(vals) < 2:
                    continue
                side = "above" if up else "below"
                nxt = _beyond(vals, up, CEILINGS.get(q))
                if nxt is None or steps[q][up] >= MAX_EXTEND:
                    bounds[q] = (f"search limit {side} {b[j]:g}" if nxt is not None
                                 else f"no admissible value {side} {b[j]:g}")
                    continue
                cand = b[:j] + (nxt,) + b[j + 1:]
                why = gains_of(cand)
                if isinstance(why, str):
                    bounds[q] = (f"uncertified {side} {b[j]:g} (certified region bound)"
                                 if why == "uncertified" else f"invalid {side} {b[j]:g}")
                    seen[cand] = (np.inf, False)
                    continue
                steps[q][up] += 1
                axes[q] = vals + [nxt] if up else [nxt] + vals
                todo.append(cand)
        todo = [c for c in dict.fromkeys(todo) if c not in seen]
        if not todo:
            break
        if on_stage:
            on_stage(f"{len(todo)} candidate(s) around {dict(zip(keys, b))}")
        evaluate(todo)
        if best() == b:
            break
    b = best()
    vals = dict(zip(keys, b))
    table = [{"values": dict(zip(keys, c)), "score": v[0] if np.isfinite(v[0]) else None,
              "certified": v[1]} for c, v in seen.items()]
    bounds = {q: why for q, why in bounds.items() if vals[q] in (axes[q][0], axes[q][-1])}
    return TuningResult(method, vals, apply(base, **vals), seen[b][0], seeds, table,
                        tuple(bounds), score, bounds, "refine")
