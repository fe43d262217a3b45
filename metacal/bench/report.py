"""Tables, figures and the markdown report of the estimator benchmarks (``table1``, ``push``,
``metacal demo``). Everything here is computed from a results dict; the paper's published
figures and the reproduction table are in :mod:`metacal.bench.paper`, the figures in
:mod:`metacal.bench.figures`.
"""

from __future__ import annotations

import numpy as np

from metacal.bench.cells import delta_cell, fmt, mean_of, pm
from metacal.bench.common import UNAVAILABLE
from metacal.bench.paper import PAPER_PUSH, reproduction_markdown
from metacal.symbolic import registry

# ------------------------------------------------------------------- paired differences

PAIRED_BASELINE = "do"
CONFIDENCE = 0.95


def paired_difference(a, b, level: float = CONFIDENCE) -> dict:
    """Paired difference ``a - b`` over shared seeds with the Student-t interval of
    :func:`metacal.api.intervals.difference_interval`.

    a, b: per-seed values of two methods on the same seeds (same length n). Returns ``mean``
    (of ``a_s - b_s``), ``low``/``high`` (the two-sided ``level`` interval; None with fewer
    than 2 finite pairs), ``relative`` (``mean`` over the mean of ``b``), ``n`` and ``tie``:
    True when the interval contains 0 (the difference is inside the seed-to-seed noise),
    False when it does not, None when it cannot be decided (fewer than 2 finite pairs; an
    interval of zero width that is not at 0 is not a tie). Pairs with a non-finite value are
    dropped.
    """
    from metacal.api.intervals import difference_interval

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired values need equal 1-D shapes, got {a.shape} and {b.shape}")
    ok = np.isfinite(a) & np.isfinite(b)
    out = difference_interval(a, b, level)
    out.update(relative=None, tie=None)
    if out["mean"] is None:
        return out
    ref = float(np.mean(b[ok]))
    out["relative"] = out["mean"] / ref if ref else None
    if out["low"] is not None:
        out["tie"] = bool(out["low"] <= 0 <= out["high"])
    return out


def paired_to_reference(methods: dict, key: str, ref: str = PAIRED_BASELINE) -> dict:
    """``{method: paired_difference(method, ref)}`` of the per-seed ``key + "_seeds"`` values
    (``key`` e.g. ``"estimation_rmse"``); methods without per-seed values are left out."""
    base = (methods.get(ref) or {}).get(f"{key}_seeds")
    if base is None:
        return {}
    return {n: paired_difference(r[f"{key}_seeds"], base) for n, r in methods.items()
            if n != ref and r.get(f"{key}_seeds") is not None
            and len(r[f"{key}_seeds"]) == len(base)}


def paired_note(ref: str = PAIRED_BASELINE, level: float = CONFIDENCE) -> str:
    return (f"Δ vs {ref}: the paired difference (method − {ref}) over the shared evaluation "
            f"seeds, mean [{100 * level:.0f} % confidence interval, Student t] (relative to "
            f"{ref}'s mean); negative is better; **tie** when the interval contains 0, i.e. "
            f"the difference is inside the seed-to-seed noise.\n")


# ------------------------------------------------------------------------ tuned gains


def grid_edges(method: str, r: dict, grid: str | None) -> list[str]:
    """The tuned gains of ``method``'s result ``r`` that sit at an end of their tuning grid
    (``r["gains"]["at_grid_edge"]`` when recorded, else computed from
    :data:`metacal.bench.tuning.GRIDS` at level ``grid``); empty for non-tuned gains."""
    g = r.get("gains") or {}
    if "at_grid_edge" in g:
        return list(g["at_grid_edge"])
    if not str(g.get("source", "")).startswith("tuned") or grid is None:
        return []
    from metacal.bench import tuning

    spec = tuning.GRIDS.get(method, {})
    edges = []
    for k, v in (g.get("values") or {}).items():
        axis = spec.get(k, ())
        if grid == "coarse":
            axis = axis[::2] + ((axis[-1],) if len(axis) % 2 == 0 else ())
        if len(axis) > 1 and v in (axis[0], axis[-1]):
            edges.append(k)
    return edges


def _gains_cell_flagged(name: str, r: dict, grid: str | None) -> str:
    g = r.get("gains", {})
    vals = g.get("values") or {}
    edges = set(grid_edges(name, r, grid))
    tag = " (bound)" if "bounds_reached" in g else " (grid edge)"
    return ", ".join(f"{k}={v:g}" + (tag if k in edges else "")
                     for k, v in vals.items()) or "–"


def edge_note(res: dict) -> str:
    """One line naming every method whose tuned gains ended at an end of the grid (plain
    grid search) or where the refined search reached a bound (with the reason)."""
    grid = res.get("config", {}).get("grid")
    refined = {n: (r.get("gains") or {}).get("bounds_reached") for n, r in res["methods"].items()}
    bounds = {n: b for n, b in refined.items() if b}
    hits = {n: grid_edges(n, r, grid) for n, r in res["methods"].items()
            if refined.get(n) is None}
    hits = {n: e for n, e in hits.items() if e}
    out = ""
    if bounds:
        names = "; ".join(f"{n} ({', '.join(f'{q}: {w}' for q, w in b.items())})"
                          for n, b in bounds.items())
        out += (f"Tuning refined past the grid stopped at a bound: {names}. A certified-region "
                f"bound is the best these gains may be; a search limit means the optimum may "
                f"lie further.\n")
    if hits:
        names = "; ".join(f"{n} ({', '.join(e)})" for n, e in hits.items())
        out += (f"Tuned at the edge of the grid: {names}. The best value may lie outside the "
                f"grid, so these methods may be under-tuned.\n")
    return out


# ----------------------------------------------------------------------------------- goal


def goal_check(methods: dict, method: str = "meta-adapt-fc", threshold: float = 0.30) -> dict:
    """The issue's goal: ``method`` has >= 30 % lower estimation and tracking RMSE than the
    best of ``do`` and ``l1``, and lower than ``hold`` and ``mean-n``. Computed, not asserted;
    ``passed`` is None when a needed row is missing."""
    out = {"method": method, "threshold": threshold}
    me = methods.get(method, {})
    ok = []
    for key, label in (("estimation_rmse", "estimation"), ("tracking_rmse", "tracking")):
        mine = mean_of(me, key)
        base = {b: mean_of(methods.get(b, {}), key) for b in ("do", "l1")}
        base = {b: v for b, v in base.items() if v is not None}
        triv = {b: mean_of(methods.get(b, {}), key) for b in ("hold", "mean-n")}
        rec = {"value": mine}
        if mine is None or not base:
            rec["passed"] = None
        else:
            best = min(base, key=base.get)
            red = 1 - mine / base[best]
            beats = {b: (None if v is None else bool(mine < v)) for b, v in triv.items()}
            rec.update(best_baseline=best, best_baseline_value=base[best], reduction=red,
                       beats_trivial=beats,
                       passed=bool(red >= threshold and all(v is not False for v in
                                                             beats.values())))
        out[label] = rec
        ok.append(rec["passed"])
    out["passed"] = None if None in ok else all(ok)
    return out


def goal_text(goal: dict) -> str:
    m = goal["method"]
    if goal.get("passed") is None:
        return f"Goal check ({m}): not decidable (a needed method is missing or diverged)."
    lines = [f"Goal check ({m} >= {100 * goal['threshold']:.0f} % below the best of do/l1 and "
             f"below hold and mean-n): **{'met' if goal['passed'] else 'not met'}**."]
    for label in ("estimation", "tracking"):
        r = goal[label]
        triv = ", ".join(f"{'beats' if v else 'does not beat'} {b}"
                         for b, v in r["beats_trivial"].items() if v is not None)
        lines.append(f"- {label}: {r['value']:.4g} vs {r['best_baseline']} "
                     f"{r['best_baseline_value']:.4g} -> {100 * r['reduction']:+.1f} % "
                     f"reduction" + (f"; {triv}." if triv else "."))
    return "\n".join(lines)


# --------------------------------------------------------------------------------- table1


def table1_markdown(res: dict) -> str:
    cfg = res["config"]
    grid = cfg.get("grid") if cfg.get("gains_source") == "tuned" else None
    head = (f"Table I -- lemniscate, paper mismatch, {cfg['track']} track, "
            f"{cfg['controller']}, {cfg['duration']:g} s, {len(cfg['seeds'])} seeds, "
            f"gains {cfg['gains_source']}\n\n")
    m = res["methods"]
    d_est = paired_to_reference(m, "estimation_rmse")
    d_trk = paired_to_reference(m, "tracking_rmse")
    rows = [f"| method | est. RMSE (m/s²) | Δ est. vs {PAIRED_BASELINE} | est. paper metric "
            f"| trk. RMSE (m) | Δ trk. vs {PAIRED_BASELINE} | trk. paper metric | gains |",
            "|---|---|---|---|---|---|---|---|"]
    for name, r in m.items():
        if r.get("status") == "model not available":
            rows.append(f"| {name} | model not available | | | | | | |")
            continue
        trk = pm(r.get("tracking_rmse"), 4)
        if r.get("status") == "control run diverged":
            trk = "diverged"
        rows.append(f"| {name} | {pm(r['estimation_rmse'])} | {delta_cell(d_est.get(name))} | "
                    f"{fmt(r.get('estimation_rmse_paper'))} | {trk} | "
                    f"{delta_cell(d_trk.get(name), 4)} | "
                    f"{fmt(r.get('tracking_rmse_paper'), 4)} | "
                    f"{_gains_cell_flagged(name, r, grid)} |")
    notes = [paired_note()] if d_est or d_trk else []
    edges = edge_note(res)
    if edges:
        notes.append(edges)
    return (head + "\n".join(rows) + "\n\n" + "\n".join(notes) + "\n"
            + goal_text(res["goal"]) + "\n" + goal_paired_text(res) + fit_text(res))


def goal_paired_text(res: dict) -> str:
    """The goal method against the best baseline per seed: is the difference in the noise?"""
    goal, m = res.get("goal") or {}, res["methods"]
    me = goal.get("method")
    lines = []
    for label, key in (("estimation", "estimation_rmse"), ("tracking", "tracking_rmse")):
        base = (goal.get(label) or {}).get("best_baseline")
        a = (m.get(me) or {}).get(f"{key}_seeds")
        b = (m.get(base) or {}).get(f"{key}_seeds")
        if base is None or a is None or b is None or len(a) != len(b):
            continue
        p = paired_difference(a, b)
        if p["tie"] is None:
            continue
        verdict = ("a tie: the interval contains 0, the difference is inside the seed-to-seed "
                   "noise" if p["tie"] else
                   f"{'lower' if p['mean'] < 0 else 'higher'} on the shared seeds, outside "
                   f"the noise")
        lines.append(f"- {label}, paired over {p['n']} seeds: {me} − {base} = "
                     f"{delta_cell(p, 4).replace(' **tie**', '')}, {verdict}.")
    return ("Paired check:\n" + "\n".join(lines) + "\n") if lines else ""


def fit_text(res: dict) -> str:
    fit = res.get("representation_fit")
    if not fit:
        return ""
    return (f"\nRepresentation check (oracle, seed 0 of the estimation run): one least-squares "
            f"theta explains the true disturbance (RMS {fit['d_true_rms']:.2f} m/s²) up to a "
            f"residual of {fit['phi_residual_rmse']:.3f} m/s² with the representation's basis phi, "
            f"{fit['phi_plus_constant_residual_rmse']:.3f} with phi plus a constant, and "
            f"{fit['reference_v_constant_residual_rmse']:.3f} with the reference basis "
            f"[v, 1]. A basis that cannot express this disturbance leaves the adaptive laws "
            f"to track it through fast theta changes, which the tuning then trades against "
            f"noise.\n")


THETA_METHODS = tuple(n for n in registry.NAMES if registry.needs(n, registry.REPRESENTATION))
"""The methods with adaptive parameters theta (those with a learned representation)."""
CERTIFICATE_TEXT = (
    "Certificate region at the loop's sample time: left, the observer map I − K over the "
    "bandwidth L (contraction per step, and the ultimate error bound per unit bound on the "
    "disturbance rate, metacal.symbolic.stability.certify_observer); right, the Euler step of "
    "the concurrent-learning law over P at each method's tuned n_c and the representation's k "
    "(contraction of the parameter error at full excitation). Shaded / solid: certified by "
    "metacal.symbolic.registry.sample_time_certified; small white circles: the tuning grid; "
    "coloured rings (L) and stars (P): the tuned gains (tuning.json).\n")


def table1_report(res: dict, figures: bool = True, prefix: str = "") -> str:
    cfg = res["config"]
    parts = [f"## Table I ({cfg['track']} track)\n", table1_markdown(res)]
    if cfg["track"] == "ideal":
        parts += ["\n### Reproduction: ideal track beside the paper (docs/paper.md section 7)\n",
                  "Paper metric `mean_t ||e_t|| / sqrt(n)`, per-axis RMSE in brackets.\n\n",
                  reproduction_markdown(res)]
    if figures:
        parts.append(f"\n![per-seed RMSE]({prefix}seed_rmse.png)\n"
                     f"![estimation error traces]({prefix}error_traces.png)\n"
                     f"![3-D trajectories]({prefix}trajectory_3d.png)\n"
                     f"![estimates]({prefix}estimates.png)\n")
        if any(n in THETA_METHODS and r.get("status") != UNAVAILABLE
               for n, r in res["methods"].items()):
            parts.append(f"θ(t) of the adaptive laws (estimation run, seed 0): one row per "
                         f"method, one panel per axis; each line one weight of the basis. "
                         f"meta-adapt and meta-adapt-FC run the same law on d_meas (the "
                         f"observer does not feed it), so with equal P and n_c their θ "
                         f"coincide.\n\n"
                         f"![theta(t)]({prefix}theta.png)\n")
        if cfg.get("gains_source") == "tuned":
            parts.append(CERTIFICATE_TEXT + f"\n![certificate region]({prefix}"
                         f"certificate_region.png)\n")
        parts.append("Every figure is also written as SVG (same name, `.svg`).\n")
    parts.append(protocol_text(cfg))
    return "\n".join(parts)


def protocol_text(cfg: dict, runs: str | None = None) -> str:
    src = cfg["gains_source"]
    gains = (f"Gains: tuned by one procedure for every method (metacal.bench.tuning): a grid over "
             f"each method's own gains ({cfg['grid']} grid"
             + ("; then extended past its edges until a certified-region bound or a search "
                "limit, reported" if cfg["grid"] == "full" else "")
             + "), every candidate run as one batch on "
             f"tuning seeds {cfg['tuning_seeds']} (distinct from the evaluation seeds), scored "
             f"by {cfg['tuning_score']}; saved in gains/*.toml, the full record in tuning.json."
             if src == "tuned" else
             "Gains: the authors' settings (docs/paper.md section 4), not tuned.")
    runs = runs or ("estimation figures from the estimation run (no feed-forward, same path "
                    "for all), tracking figures from the control run (d_hat fed forward)")
    return (f"\nProtocol: every estimator receives the same {cfg['track']} measurement stream "
            f"and starts from d_hat = 0; {runs}; "
            f"evaluation seeds {cfg['seeds'][0]}..{cfg['seeds'][-1]}; "
            f"RMSE = {cfg['metrics']['rmse']}, ± = {cfg['metrics']['std']}. {gains}\n")


# ----------------------------------------------------------------------------------- push


def push_markdown(res: dict) -> str:
    cfg = res["config"]
    grid = cfg.get("grid") if cfg.get("gains_source") == "tuned" else None
    head = (f"Push-rod forces -- hover at 1.5 m, no mismatch, {cfg['force']}, {cfg['track']} "
            f"track, {cfg['duration']:g} s, {len(cfg['seeds'])} seeds, gains "
            f"{cfg['gains_source']}\n\n")
    d_est = paired_to_reference(res["methods"], "estimation_rmse")
    rows = [f"| method | est. RMSE (m/s²) | Δ vs {PAIRED_BASELINE} | per-axis [x, y, z] | "
            f"lag (s) | paper (files) | gains |", "|---|---|---|---|---|---|---|"]
    for name, r in res["methods"].items():
        if r.get("status") == "model not available":
            rows.append(f"| {name} | model not available | | | | | |")
            continue
        ax = r.get("estimation_rmse_axes")
        axs = "–" if ax is None else "[" + ", ".join(f"{a:.3f}" for a in ax) + "]"
        rows.append(f"| {name} | {pm(r['estimation_rmse'])} | {delta_cell(d_est.get(name))} | "
                    f"{axs} | {fmt(r.get('lag_s'), 2)} | {fmt(PAPER_PUSH.get(name))} | "
                    f"{_gains_cell_flagged(name, r, grid)} |")
    notes = ([paired_note()] if d_est else []) + ([edge_note(res)] if edge_note(res) else [])
    return head + "\n".join(rows) + "\n" + ("\n" + "\n".join(notes) if notes else "")


def push_report(res: dict, figures: bool = True, prefix: str = "",
                seed_figure: bool = False) -> str:
    cfg = res["config"]
    parts = ["## Push-rod forces\n", push_markdown(res),
             "\nLag: the delay (s) that best aligns the estimate with the truth "
             f"(shift minimizing the RMSE, searched over {cfg['lag_range_s']}). The paper's "
             "figures (per-axis RMSE from the authors' files, their own recorded profile and "
             "their unfair sensing) are shown for orientation only.\n"]
    if figures:
        if seed_figure:
            parts.append(f"\n![per-seed RMSE]({prefix}push_seed_rmse.png)\n")
        parts.append(f"\n![push estimation errors]({prefix}push_errors.png)\n"
                     f"![push estimates]({prefix}push_estimates.png)\n")
    parts.append(protocol_text(cfg, "estimation only (no feed-forward)"))
    return "\n".join(parts)


# ----------------------------------------------------------------------------------- demo


def paired_summary(res: dict) -> dict:
    """Paired differences to the DO of a table1/push results dict, for results.json:
    ``{"estimation_rmse": {method: paired_difference}, "tracking_rmse": {...}}``."""
    out = {}
    for key in ("estimation_rmse", "tracking_rmse"):
        d = paired_to_reference(res["methods"], key)
        if d:
            out[key] = d
    return {"baseline": PAIRED_BASELINE, "level": CONFIDENCE, **out}
