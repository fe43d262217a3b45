"""Tables, figures and the markdown report of the estimator benchmarks (``table1``, ``push``,
``metacal demo``). Everything here is computed from a results dict; the only numbers written
in this file are the paper's published ones (:data:`PAPER_TABLE1`, docs/paper.md section 7),
set beside ours in the reproduction section.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from metacal.bench.provenance import relative_path
from metacal.sim import plots

LABELS = {"none": "none (no estimator)", "hold": "hold last d_meas", "mean-n": "mean of last n",
          "do": "first-order DO", "vanilla-nn": "vanilla-NN (DO + drag net)", "l1": "L1-adapt",
          "meta-adapt": "meta-adapt", "meta-adapt-fc": "meta-adapt-FC",
          "meta-ls-fc": "meta-LS-FC", "meta-ls-window": "meta-LS-window"}

# docs/paper.md section 7: (paper est., files est. [per-axis], paper trk., files trk. [per-axis])
PAPER_TABLE1 = {
    "none": (None, 1.372, 2.769, 0.705, 0.776, 0.843),
    "do": (0.738, 0.718, 1.806, 0.209, 0.184, 0.203),
    "vanilla-nn": (0.493, 0.468, 1.272, 0.199, 0.171, 0.186),
    "l1": (0.799, 0.765, 2.170, 0.167, 0.152, 0.176),
    "meta-adapt": (0.245, 0.241, 0.538, 0.158, 0.151, 0.161),
    "meta-adapt-fc": (0.159, 0.156, 0.386, 0.083, 0.086, 0.091),
    "meta-ls-fc": (0.151, 0.149, 0.372, 0.074, 0.076, 0.080),
}
PAPER_PUSH = {"do": 0.285, "l1": 0.285, "meta-adapt": 0.155, "meta-adapt-fc": 0.104,
              "meta-ls-fc": 0.060}
# docs/paper.md section 8.2: hold with the exact acceleration, paper metric
PAPER_HOLD_EXACT = 0.031



def _mean(row, key):
    v = row.get(key)
    if isinstance(v, dict):
        v = v.get("mean")
    return v


def _fmt(x, nd=3):
    return "–" if x is None else f"{x:.{nd}f}"


def _pm(d, nd=3):
    if not d or d.get("mean") is None:
        return "–"
    return f"{d['mean']:.{nd}f} ± {d['std']:.{nd}f}"


# ------------------------------------------------------------------- paired differences

PAIRED_BASELINE = "do"
CONFIDENCE = 0.95


def paired_difference(a, b, level: float = CONFIDENCE) -> dict:
    """Paired difference ``a - b`` over shared seeds with a Student-t confidence interval.

    a, b: per-seed values of two methods on the same seeds (same length n). Returns ``mean``
    (of ``a_s - b_s``), ``low``/``high`` (the two-sided ``level`` interval
    ``mean -+ t_{(1+level)/2, n-1} sd / sqrt(n)``, sd the sample std), ``relative`` (``mean``
    over the mean of ``b``), ``n`` and ``tie``: True when the interval contains 0 (the
    difference is inside the seed-to-seed noise), False when it does not, None when it cannot
    be decided (fewer than 2 finite pairs; an interval of zero width that is not at 0 is not a
    tie). Pairs with a non-finite value are dropped.
    """
    from scipy import stats

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired values need equal 1-D shapes, got {a.shape} and {b.shape}")
    ok = np.isfinite(a) & np.isfinite(b)
    d, n = a[ok] - b[ok], int(ok.sum())
    out = {"mean": None, "low": None, "high": None, "relative": None, "n": n, "tie": None,
           "level": level}
    if n == 0:
        return out
    mean = float(np.mean(d))
    ref = float(np.mean(b[ok]))
    out.update(mean=mean, relative=mean / ref if ref else None)
    if n < 2:
        return out
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * np.std(d, ddof=1) / math.sqrt(n))
    out.update(low=mean - half, high=mean + half, tie=bool(mean - half <= 0 <= mean + half))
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


def delta_cell(p: dict | None, nd: int = 3) -> str:
    """``+0.012 [+0.010, +0.014] (+5.1 %)``, ``... tie`` when the interval contains 0."""
    if not p or p.get("mean") is None:
        return "–"
    rel = "" if p.get("relative") is None else f" ({100 * p['relative']:+.1f} %)"
    if p.get("low") is None:
        return f"{p['mean']:+.{nd}f}{rel}"
    cell = f"{p['mean']:+.{nd}f} [{p['low']:+.{nd}f}, {p['high']:+.{nd}f}]{rel}"
    return cell + (" **tie**" if p["tie"] else "")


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
    vals = r.get("gains", {}).get("values") or {}
    edges = set(grid_edges(name, r, grid))
    return ", ".join(f"{k}={v:g}" + (" (grid edge)" if k in edges else "")
                     for k, v in vals.items()) or "–"


def edge_note(res: dict) -> str:
    """One line naming every method whose tuned gains ended at an end of the grid."""
    grid = res.get("config", {}).get("grid")
    hits = {n: grid_edges(n, r, grid) for n, r in res["methods"].items()}
    hits = {n: e for n, e in hits.items() if e}
    if not hits:
        return ""
    names = "; ".join(f"{n} ({', '.join(e)})" for n, e in hits.items())
    return (f"Tuned at the edge of the grid: {names}. The best value may lie outside the "
            f"grid, so these methods may be under-tuned.\n")


# ----------------------------------------------------------------------------------- goal


def goal_check(methods: dict, method: str = "meta-adapt-fc", threshold: float = 0.30) -> dict:
    """The issue's goal: ``method`` has >= 30 % lower estimation and tracking RMSE than the
    best of ``do`` and ``l1``, and lower than ``hold`` and ``mean-n``. Computed, not asserted;
    ``passed`` is None when a needed row is missing."""
    out = {"method": method, "threshold": threshold}
    me = methods.get(method, {})
    ok = []
    for key, label in (("estimation_rmse", "estimation"), ("tracking_rmse", "tracking")):
        mine = _mean(me, key)
        base = {b: _mean(methods.get(b, {}), key) for b in ("do", "l1")}
        base = {b: v for b, v in base.items() if v is not None}
        triv = {b: _mean(methods.get(b, {}), key) for b in ("hold", "mean-n")}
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
        trk = _pm(r.get("tracking_rmse"), 4)
        if r.get("status") == "control run diverged":
            trk = "diverged"
        rows.append(f"| {name} | {_pm(r['estimation_rmse'])} | {delta_cell(d_est.get(name))} | "
                    f"{_fmt(r.get('estimation_rmse_paper'))} | {trk} | "
                    f"{delta_cell(d_trk.get(name), 4)} | "
                    f"{_fmt(r.get('tracking_rmse_paper'), 4)} | "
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


def reproduction_markdown(res: dict) -> str:
    """Our ideal-track numbers beside the paper's (docs/paper.md section 7), and a short
    comparison."""
    m = res["methods"]
    rows = ["| method | ours est. paper metric [per-axis] | paper est. | files est. [per-axis] "
            "| ours trk. paper metric [per-axis] | paper trk. | files trk. [per-axis] |",
            "|---|---|---|---|---|---|---|"]
    names = [n for n in m if n in PAPER_TABLE1 or n in ("hold", "mean-n")]
    for name in names:
        r = m[name]
        ref = PAPER_TABLE1.get(name, (None,) * 6)
        ours_e = (f"{_fmt(r.get('estimation_rmse_paper'))} [{_fmt(_mean(r, 'estimation_rmse'))}]"
                  if _mean(r, "estimation_rmse") is not None else r.get("status", "–"))
        ours_t = (f"{_fmt(r.get('tracking_rmse_paper'), 3)} [{_fmt(_mean(r, 'tracking_rmse'))}]"
                  if _mean(r, "tracking_rmse") is not None else r.get("status", "–"))
        files_e = "–" if ref[1] is None else f"{ref[1]:.3f} [{ref[2]:.3f}]"
        files_t = "–" if ref[4] is None else f"{ref[4]:.3f} [{ref[5]:.3f}]"
        rows.append(f"| {name} | {ours_e} | {_fmt(ref[0])} | {files_e} | {ours_t} | "
                    f"{_fmt(ref[3])} | {files_t} |")
    text = "\n".join(rows) + "\n\n"
    # A short comparison, generated from the numbers.
    notes = []
    fc, ls = m.get("meta-adapt-fc", {}), m.get("meta-ls-fc", {})
    hold = m.get("hold", {})
    best = None
    cand = {n: r.get("estimation_rmse_paper") for n, r in m.items()
            if r.get("estimation_rmse_paper") is not None and n != "none"}
    if cand:
        best = min(cand, key=cand.get)
        notes.append(f"On the ideal track the lowest estimation error (paper metric) is "
                     f"{best}'s {cand[best]:.3f}.")
    if hold.get("estimation_rmse_paper") is not None:
        notes.append(f"Holding the last exact disturbance measurement gives "
                     f"{hold['estimation_rmse_paper']:.3f} (docs/paper.md section 8.2: "
                     f"{PAPER_HOLD_EXACT} on the authors' code): with exact acceleration a "
                     f"trivial predictor is hard to beat, which is why the fair tracks add "
                     f"sensor noise.")
    for name, r in (("meta-adapt-fc", fc), ("meta-ls-fc", ls)):
        ours = r.get("estimation_rmse_paper")
        if ours is not None:
            ref = PAPER_TABLE1[name][0]
            notes.append(f"{name}: {ours:.3f} here vs {ref:.3f} in the paper "
                         f"({'lower' if ours < ref else 'higher'}; the paper's Meta-* results "
                         f"used a constant basis, docs/paper.md section 8.1).")
        elif r.get("status"):
            notes.append(f"{name}: {r['status']}.")
    do = m.get("do", {})
    if do.get("estimation_rmse_paper") is not None:
        notes.append(f"The first-order DO with the paper's L = 2: "
                     f"{do['estimation_rmse_paper']:.3f} vs {PAPER_TABLE1['do'][0]:.3f} "
                     f"in the paper.")
    ratios = [f"{n} {r['estimation_rmse_paper'] / PAPER_TABLE1[n][0]:.2f}"
              for n, r in m.items() if n in PAPER_TABLE1 and PAPER_TABLE1[n][0]
              and r.get("estimation_rmse_paper") is not None]
    if ratios:
        notes.append("Ratio of our estimation figure to the paper's: " + ", ".join(ratios) + ".")
    k = ((res.get("config") or {}).get("models") or {}).get("representation") or {}
    k = k.get("k") if isinstance(k, dict) else None
    for name in ("meta-adapt", "meta-adapt-fc"):
        vals = ((m.get(name) or {}).get("gains") or {}).get("values") or {}
        if k and "P" in vals and "n_c" in vals:
            step = 0.02 * vals["P"] * vals["n_c"] * k
            if step >= 2:
                notes.append(f"{name} with the paper's P = {vals['P']:g}, n_c = {vals['n_c']} on "
                             f"our k = {k} basis has h P n_c k = {step:.2g} >= 2: its Euler step "
                             f"is not a contraction at 50 Hz (metacal verify rejects it) and it "
                             f"diverges; the authors' constant basis hid this.")
    notes.append("Differences to expect: here every method gets the same exact stream (the DO "
                 "in accelerometer form), whereas the paper gave the baselines velocity only "
                 "and its Meta-* methods the exact acceleration (docs/paper.md section 8.2); our "
                 "meta-ls-fc is recursive least squares with forgetting, not a per-step window "
                 "solve; our representation is not the authors'.")
    dur = res["config"]["duration"]
    if abs(dur - 7.5) > 1e-9:
        notes.append(f"Our run lasts {dur:g} s; the paper's Table I is one 7.5 s period, "
                     f"so the start-up transient weighs less here.")
    return text + " ".join(notes) + "\n"


THETA_METHODS = ("meta-adapt", "meta-adapt-fc", "meta-ls-fc", "meta-ls-window")
CERTIFICATE_TEXT = (
    "Certificate region at the loop's sample time: left, the observer map I − K over the "
    "bandwidth L (contraction per step, and the ultimate error bound per unit bound on the "
    "disturbance rate, metacal.symbolic.stability.certify_observer); right, the Euler step of "
    "the concurrent-learning law over P at each method's tuned n_c and the representation's k "
    "(contraction of the parameter error at full excitation). Shaded / solid: certified by "
    "metacal.symbolic.registry.sample_time_certified; small white circles: the tuning grid; "
    "coloured rings (L) and stars (P): the tuned gains (tuning.json).\n")


def certificate_figure(tuning: dict, k: int | None, grid: str, path: Path,
                       title: str = "") -> dict:
    """Write the ``certificate_region`` figure (PNG and SVG) of :func:`certificate_region`
    for the tuned gains in ``tuning`` (tuning.json content); returns the region."""
    region = certificate_region(tuning, k, grid)
    plots.plot_certificate_region(region, path, title)
    return region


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
        from metacal.bench.common import UNAVAILABLE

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
             f"each method's own gains ({cfg['grid']} grid), every candidate run as one batch on "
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


def _order(series):
    return [n for n in LABELS if n in series]


def seeds_from_series(err_norm: np.ndarray | None, n_t: int) -> np.ndarray | None:
    """Per-seed per-axis RMSE from pooled error norms ``|e_t|`` (B*T,) of B seeds x T samples:
    ``sqrt(mean_t |e_t|^2 / 3)`` per seed, (B,)."""
    if err_norm is None:
        return None
    e = np.asarray(err_norm, dtype=float).reshape(-1, n_t)
    return np.sqrt(np.mean(e**2, axis=1) / 3.0)


def table1_figures(series: dict, out: Path, title: str = "") -> None:
    """Figures of the Table I benchmark, PNG and SVG, into ``out``:

    - ``seed_rmse``: per-seed estimation and tracking RMSE of every method (box + points,
      log axis);
    - ``error_traces``: estimation error ``d_hat - d_true`` of the estimation run (seed 0),
      one panel per method;
    - ``trajectory_3d``: control runs (seed 0) of up to four methods, coloured by tracking
      error on one scale (not set by ``none``);
    - ``theta``: the adaptive parameters theta(t) of the methods that have them (estimation
      run, seed 0), one row per method, one panel per axis block;
    - ``estimates``: per-axis estimates of a few methods against the truth (seed 0).
    """
    out = Path(out)
    names = _order(series)
    est = {n: seeds_from_series(series[n]["est_err"], len(series[n]["t"])) for n in names}
    trk = {n: seeds_from_series(series[n]["trk_err"], len(series[n]["t"])) for n in names}
    plots.plot_seed_rmse(
        [("estimation (estimation runs)", "per-axis RMSE of d_hat − d_true (m/s²)",
          {n: v for n, v in est.items() if v is not None}),
         ("tracking (control runs)", "per-axis RMSE of p − p_ref (m)",
          {n: v for n, v in trk.items() if v is not None and n != "none"})],
        out / "seed_rmse.png", f"per-seed RMSE {title}")
    plots.plot_error_traces(
        series[names[0]]["t"],
        {n: series[n]["d_hat"] - series[n]["d_true"] for n in names if n != "none"},
        out / "error_traces.png", f"estimation error, estimation run, seed 0 {title}")
    pick = [n for n in ("do", "l1", "meta-adapt-fc", "meta-ls-fc")
            if n in series and series[n]["p"] is not None] or \
        [n for n in names if series[n]["p"] is not None and n != "none"][:4]
    if pick:
        plots.plot_trajectories_3d(series[pick[0]]["p_ref"],
                                   {n: series[n]["p"] for n in pick},
                                   out / "trajectory_3d.png", f"control runs (seed 0) {title}")
    thetas = {n: series[n].get("theta") for n in names if series[n].get("theta") is not None}
    if thetas:
        plots.plot_theta(series[next(iter(thetas))]["t"], thetas, out / "theta.png",
                         f"adaptive parameters θ(t), estimation run, seed 0 {title}")
    show = [n for n in ("hold", "do", "l1", "meta-adapt-fc", "meta-ls-fc") if n in series]
    if show:
        ref = series[show[0]]
        plots.plot_estimates(ref["t"], {n: series[n]["d_hat"] for n in show}, ref["d_true"],
                             out / "estimates.png", f"estimation run, seed 0 {title}")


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
        rows.append(f"| {name} | {_pm(r['estimation_rmse'])} | {delta_cell(d_est.get(name))} | "
                    f"{axs} | {_fmt(r.get('lag_s'), 2)} | {_fmt(PAPER_PUSH.get(name))} | "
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


def push_figure(t, force, d_true, d_hats: dict, path: Path, title: str = "") -> None:
    """``path`` (push_estimates): the applied force and the estimates against the truth per
    axis; and beside it ``push_errors``: the estimation error, one panel per method (seed 0).
    t (T,) s, force (T,3) N, d_true and each d_hat (T,3) m/s^2. PNG and SVG."""
    path = Path(path)
    plots.plot_estimates(t, d_hats, d_true, path, title, force=force)
    plots.plot_error_traces(t, {n: d - d_true for n, d in d_hats.items()},
                            path.with_name("push_errors.png"), f"estimation error, {title}")


def seed_figure(res: dict, path: Path, title: str = "") -> None:
    """Per-seed estimation (and, when present, tracking) RMSE of every method of a results
    dict (``estimation_rmse_seeds``, ``tracking_rmse_seeds``), box + points on a log axis."""
    m = res["methods"]
    panels = [("estimation", "per-axis RMSE of d_hat − d_true (m/s²)",
               {n: r["estimation_rmse_seeds"] for n, r in m.items()
                if r.get("estimation_rmse_seeds") is not None})]
    trk = {n: r["tracking_rmse_seeds"] for n, r in m.items()
           if r.get("tracking_rmse_seeds") is not None and n != "none"}
    if trk:
        panels.append(("tracking", "per-axis RMSE of p − p_ref (m)", trk))
    plots.plot_seed_rmse(panels, path, title)


# ----------------------------------------------------------------------------------- demo


def demo_report(out: Path, table1: dict, push: dict, reproduction: dict | None, models,
                quick: bool, wall_time_s: float, extra: str = "") -> str:
    """The markdown of ``metacal demo``'s ``report.md``: header (mode, wall time, models with
    paths relative to ``out``), the Table I, push-rod and reproduction sections, ``extra``."""
    rep_state = "loaded" if models.representation is not None else "not available"
    drag_state = "loaded" if models.drag_model is not None else "not available"
    text = ["# metacal demo report\n",
            f"Mode: {'quick' if quick else 'full'}; wall time {wall_time_s:.0f} s. Model: "
            f"{relative_path(models.model_dir, out)} ({rep_state}); drag model "
            f"{relative_path(models.drag_dir, out)} ({drag_state}). Paths are relative to this "
            f"report's directory; provenance (version, commit, dependencies) in results.json.\n",
            table1_report(table1, prefix="table1/"),
            push_report(push, prefix="push/", seed_figure=True)]
    if reproduction is not None:
        text.append(table1_report(reproduction, prefix="reproduction/").replace(
            "## Table I (ideal track)", "## Reproduction mode: Table I on the ideal track and "
            "the paper's gains"))
    if extra:
        text.append(extra)
    return "\n".join(text)


def paired_summary(res: dict) -> dict:
    """Paired differences to the DO of a table1/push results dict, for results.json:
    ``{"estimation_rmse": {method: paired_difference}, "tracking_rmse": {...}}``."""
    out = {}
    for key in ("estimation_rmse", "tracking_rmse"):
        d = paired_to_reference(res["methods"], key)
        if d:
            out[key] = d
    return {"baseline": PAIRED_BASELINE, "level": CONFIDENCE, **out}


# ------------------------------------------------------------------- certificate region

OBSERVER_METHODS = ("do", "vanilla-nn", "meta-adapt-fc", "meta-ls-fc")
CL_METHODS = ("meta-adapt", "meta-adapt-fc")


def certificate_region(tuning: dict, k: int | None, grid: str = "full",
                       L_range: tuple[float, float] = (0.5, 200.0),
                       P_range: tuple[float, float] = (3e-3, 100.0), n: int = 121,
                       n_P: int = 31) -> dict:
    """The sample-time certificates over the observer bandwidth L and the adaptation gain P,
    for the figure ``certificate_region`` (:func:`metacal.sim.plots.plot_certificate_region`).

    tuning: the content of a benchmark's ``tuning.json`` (method -> ``{"values": ...}``);
    k: basis size of the representation (None: no concurrent-learning panel); grid: the
    tuning grid level; ``n`` / ``n_P`` log-spaced samples of L / P (each P sample is one
    cascade certificate, ~0.1 s). Every value comes from the certificate functions themselves:

    - ``observer``: over ``L`` (1/s, a diagonal ``L I``) at the default discretization and
      ``dt``, the contraction per step and the ultimate bound per unit ``gamma_dot_bar`` (s)
      of :func:`metacal.symbolic.stability.certify_observer`, and ``certified`` from
      :func:`metacal.symbolic.registry.sample_time_certified` (``do``); ``grid`` the L grid,
      ``tuned`` method -> tuned L.
    - ``cl``: per concurrent-learning method with a tuned ``n_c``, over ``P`` the parameter
      error contraction at full excitation ``G = n_c k I`` (``rho_theta`` of
      :func:`metacal.symbolic.adaptive_certificate.certify_adaptive`, the quantity the ``cl``
      sample-time certificate bounds) and ``certified`` from ``sample_time_certified`` of
      the method with its other tuned gains; ``grid`` the P grid, ``tuned`` the tuned P.
    """
    from metacal.bench import tuning as tun
    from metacal.symbolic import registry
    from metacal.symbolic import stability as st
    from metacal.symbolic.gains import DEFAULT_GAINS

    L = np.geomspace(*L_range, n)
    obs = [st.certify_observer(DEFAULT_GAINS.with_values(L=float(v)).observer, DEFAULT_GAINS.dt,
                               gamma_dot_bar=1.0) for v in L]
    out = {"dt": DEFAULT_GAINS.dt, "k": k, "observer": {
        "L": L, "rho": np.array([c.contraction for c in obs]),
        "bound": np.array([c.bounds["e_ultimate_m_s2"] for c in obs]),
        "certified": np.array([registry.sample_time_certified(
            "do", DEFAULT_GAINS.with_values(L=float(v)), None)[0] for v in L]),
        "grid": sorted({vals["L"] for vals, _ in tun.candidates("do", grid=grid)}),
        "tuned": {m: float(tuning[m]["values"]["L"]) for m in OBSERVER_METHODS
                  if "L" in ((tuning.get(m) or {}).get("values") or {})}}, "cl": {}}
    if k is None:
        return out
    for m in CL_METHODS:
        vals = (tuning.get(m) or {}).get("values") or {}
        if "P" not in vals or "n_c" not in vals:
            continue
        p_grid = sorted({v["P"] for v, _ in tun.candidates(m, grid=grid)})
        P = np.unique(np.concatenate([np.geomspace(*P_range, n_P), p_grid, [vals["P"]]]))
        others = {key: v for key, v in vals.items() if key != "P"}
        gains = [DEFAULT_GAINS.with_values(**others, P=float(p)) for p in P]
        s_full = float(gains[0].adaptive.n_c * k)
        ass = st.AdaptiveAssumptions(phi_bar=np.ones(k), phi_rate_bar=0.0, s_min=s_full,
                                     s_max=s_full, gamma_bar=0.0, gamma_dot_bar=0.0,
                                     theta_dot_bar=0.0)
        rho = [st.certify_adaptive(g, ass, joint_lmi=False).details["rho_theta"] for g in gains]
        out["cl"][m] = {
            "P": P, "rho": np.array(rho), "n_c": int(vals["n_c"]),
            "certified": np.array([registry.sample_time_certified(m, g, k)[0] for g in gains]),
            "grid": p_grid, "tuned": float(vals["P"])}
    return out
