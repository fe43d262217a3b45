"""One gain-tuning procedure for every estimator (DESIGN.md section 7).

Procedure (the same for every method and benchmark):

1. Each method has a small grid over its *own* gains (:data:`GRIDS`; every other gain keeps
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

:data:`PAPER_GAINS` holds the authors' settings (REFERENCE.md section 4) for the
reproduction mode.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from metacal import MetacalError
from metacal.sim import metrics
from metacal.symbolic.gains import DEFAULT_GAINS, Gains

GRID_LEVELS = ("full", "coarse")
_L = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 48.0)          # observer bandwidth, 1/s (h L < 1)
_P = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0)     # adaptation gain
_NC = (2, 5, 20)                                      # concurrent-learning buffer, samples
GRIDS: dict[str, dict[str, tuple]] = {
    "none": {},
    "hold": {},
    "mean-n": {"n_c": (2, 4, 8, 16, 32)},
    "do": {"L": _L},
    "vanilla-nn": {"L": _L},
    "l1": {"a_s": (-1.0, -2.0, -5.0, -10.0, -20.0, -40.0),
           "cutoff": (1.0, 2.0, 5.0, 10.0, 20.0, 40.0)},
    "meta-adapt": {"P": _P, "n_c": _NC},
    "meta-adapt-fc": {"P": _P, "n_c": _NC, "L": _L},
    "meta-ls-fc": {"lam": (0.001, 0.01, 0.1, 1.0), "forgetting": (0.8, 0.9, 0.95, 0.98, 0.995),
                   "L": _L},
    "meta-ls-window": {"lam": (0.01, 0.1, 1.0), "n_c": (10, 30), "L": (2.0, 8.0, 32.0)},
}

# REFERENCE.md section 4. Their Meta-LS-FC solved a ridge problem over the 10-sample buffer
# every step; our meta-ls-fc is recursive, so forgetting 0.9 (memory ~ 10 samples) stands in.
PAPER_GAINS: dict[str, dict[str, dict]] = {
    "table1": {
        "none": {}, "hold": {}, "mean-n": {"n_c": 10},
        "do": {"L": 2.0}, "vanilla-nn": {"L": 2.0},
        "l1": {"a_s": -2.0, "cutoff": 0.25},
        "meta-adapt": {"P": 4.0, "n_c": 10},
        "meta-adapt-fc": {"P": 4.0, "n_c": 10, "L": 2.0},
        "meta-ls-fc": {"lam": 0.01, "forgetting": 0.9, "L": 2.0},
        "meta-ls-window": {"lam": 0.01, "n_c": 10, "L": 2.0},
    },
    "push": {
        "none": {}, "hold": {}, "mean-n": {"n_c": 5},
        "do": {"L": 2.0}, "vanilla-nn": {"L": 2.0},
        "l1": {"a_s": -4.0, "cutoff": 0.25},
        "meta-adapt": {"P": 2.0, "n_c": 5},
        "meta-adapt-fc": {"P": 2.0, "n_c": 5, "L": 2.0},
        "meta-ls-fc": {"lam": 0.01, "forgetting": 0.8, "L": 2.0},
        "meta-ls-window": {"lam": 0.01, "n_c": 5, "L": 2.0},
    },
}


def apply(base: Gains, **kw) -> Gains:
    """``base`` with the named gains replaced: ``L`` (observer, scalar diagonal 1/s), ``P``,
    ``n_c`` (adaptive), ``a_s``, ``cutoff`` (l1), ``lam``, ``forgetting`` (ls)."""
    obs, ada, l1, ls = base.observer, base.adaptive, base.l1, base.ls
    import dataclasses as dc

    for key, val in kw.items():
        if key == "L":
            obs = dc.replace(obs, L=[float(val)] * 3)
        elif key in ("P", "n_c", "leakage", "theta_max"):
            ada = dc.replace(ada, **{key: val})
        elif key in ("a_s", "cutoff"):
            l1 = dc.replace(l1, **{key: float(val)})
        elif key in ("lam", "forgetting"):
            ls = dc.replace(ls, **{key: float(val)})
        else:
            raise MetacalError(f"unknown tuning gain {key!r}")
    return base.replace(observer=obs, adaptive=ada, l1=l1, ls=ls)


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

    def to_dict(self) -> dict:
        return {"method": self.method, "best": self.best_values, "best_score": self.best_score,
                "seeds": list(self.seeds), "score": "mean estimation RMSE (m/s^2) over seeds",
                "at_grid_edge": list(self.at_edge),
                "candidates": self.table}


_OBSERVER_METHODS = ("do", "vanilla-nn", "meta-adapt-fc", "meta-ls-fc", "meta-ls-window")
_CL_METHODS = ("meta-adapt", "meta-adapt-fc")


def certified(method: str, gains: Gains, k: int | None) -> bool:
    """Worst-case certificate of ``method``'s discrete laws at ``gains.dt`` (module docstring);
    ``k`` the representation's basis size (needed by the concurrent-learning methods)."""
    from metacal.symbolic import stability as st

    if method in _OBSERVER_METHODS:
        if not st.certify_observer(gains.observer, gains.dt, gamma_dot_bar=1.0).certified:
            return False
    if method in _CL_METHODS:
        if k is None:
            raise MetacalError(f"{method}: the basis size k is needed for its certificate")
        ad = gains.adaptive
        s_max = ad.n_c * k
        if gains.dt * (float(np.max(np.diag(ad.P_matrix(3 * k)))) * s_max + ad.leakage) >= 2:
            return False
    return True


def tune(method: str, make_estimator, run_batch, seeds, base: Gains = DEFAULT_GAINS,
         grid: str = "full", k: int | None = None) -> TuningResult:
    """Run the procedure of the module docstring for ``method``.

    make_estimator(method, gains) -> an Estimator built for ``gains`` (its n_c);
    run_batch(estimator, gains_list, seeds) -> RunLog of the estimation run, one rollout per
    entry (estimator state reset to ``gains_list``); seeds: the tuning seeds.
    """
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
        log = run_batch(est, gains_list, seed_list)
        e = metrics.rmse(log["d_hat"] - log["d_true"]).reshape(len(idx), len(seeds))
        sc = np.mean(e, axis=1)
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
                        table, edge)
