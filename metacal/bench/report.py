"""Tables, figures and the markdown report of the estimator benchmarks (``table1``, ``push``,
``metacal demo``). Everything here is computed from a results dict; the only numbers written
in this file are the paper's published ones (:data:`PAPER_TABLE1`, REFERENCE.md section 7),
set beside ours in the reproduction section.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from metacal.sim.plots import _plt, _save, plot_estimates

LABELS = {"none": "none (no estimator)", "hold": "hold last d_meas", "mean-n": "mean of last n",
          "do": "first-order DO", "vanilla-nn": "vanilla-NN (DO + drag net)", "l1": "L1-adapt",
          "meta-adapt": "meta-adapt", "meta-adapt-fc": "meta-adapt-FC",
          "meta-ls-fc": "meta-LS-FC", "meta-ls-window": "meta-LS-window"}

# REFERENCE.md section 7: (paper est., files est. [per-axis], paper trk., files trk. [per-axis])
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
PAPER_HOLD_EXACT = 0.031   # REFERENCE.md 8.2: hold with the exact acceleration, paper metric



def _gains_cell(r: dict) -> str:
    """The tuned or given gains of one method's result as ``k=v, ...`` (``–`` for none)."""
    vals = r.get("gains", {}).get("values") or {}
    return ", ".join(f"{k}={v:g}" for k, v in vals.items()) or "–"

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
    head = (f"Table I -- lemniscate, paper mismatch, {cfg['sensing']} sensing, "
            f"{cfg['controller']}, {cfg['duration']:g} s, {len(cfg['seeds'])} seeds, "
            f"gains {cfg['gains_source']}\n\n")
    rows = ["| method | est. RMSE (m/s²) | est. paper metric | trk. RMSE (m) | "
            "trk. paper metric | gains |", "|---|---|---|---|---|---|"]
    for name, r in res["methods"].items():
        if r.get("status") == "model not available":
            rows.append(f"| {name} | model not available | | | | |")
            continue
        g = _gains_cell(r)
        trk = _pm(r.get("tracking_rmse"), 4)
        if r.get("status") == "control run diverged":
            trk = "diverged"
        rows.append(f"| {name} | {_pm(r['estimation_rmse'])} | "
                    f"{_fmt(r.get('estimation_rmse_paper'))} | {trk} | "
                    f"{_fmt(r.get('tracking_rmse_paper'), 4)} | {g} |")
    return head + "\n".join(rows) + "\n\n" + goal_text(res["goal"]) + "\n" + fit_text(res)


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
    """Our ideal-sensing numbers beside REFERENCE.md section 7, and a short comparison."""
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
        notes.append(f"With ideal sensing the lowest estimation error (paper metric) is "
                     f"{best}'s {cand[best]:.3f}.")
    if hold.get("estimation_rmse_paper") is not None:
        notes.append(f"Holding the last exact disturbance measurement gives "
                     f"{hold['estimation_rmse_paper']:.3f} (REFERENCE.md 8.2 measured "
                     f"{PAPER_HOLD_EXACT} on the authors' code): with exact acceleration a "
                     f"trivial predictor is hard to beat, which is why the fair tracks add "
                     f"sensor noise.")
    for name, r in (("meta-adapt-fc", fc), ("meta-ls-fc", ls)):
        ours = r.get("estimation_rmse_paper")
        if ours is not None:
            ref = PAPER_TABLE1[name][0]
            notes.append(f"{name}: {ours:.3f} here vs {ref:.3f} in the paper "
                         f"({'lower' if ours < ref else 'higher'}; the paper's Meta-* results "
                         f"used a constant basis, REFERENCE.md 8.1).")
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
                 "and its Meta-* methods the exact acceleration (REFERENCE.md 8.2); our "
                 "meta-ls-fc is recursive least squares with forgetting, not a per-step window "
                 "solve; our representation is not the authors'.")
    dur = res["config"]["duration"]
    if abs(dur - 7.5) > 1e-9:
        notes.append(f"Our run lasts {dur:g} s; the paper's Table I is one 7.5 s period, "
                     f"so the start-up transient weighs less here.")
    return text + " ".join(notes) + "\n"


def table1_report(res: dict, figures: bool = True, prefix: str = "") -> str:
    cfg = res["config"]
    parts = [f"## Table I ({cfg['sensing']} sensing)\n", table1_markdown(res)]
    if cfg["sensing"] == "ideal":
        parts += ["\n### Reproduction: ideal sensing beside the paper (REFERENCE.md section 7)\n",
                  "Paper metric `mean_t ||e_t|| / sqrt(n)`, per-axis RMSE in brackets.\n\n",
                  reproduction_markdown(res)]
    if figures:
        parts.append(f"\n![3-D trajectories]({prefix}trajectory_3d.png)\n"
                     f"![error box plots]({prefix}error_boxes.png)\n"
                     f"![estimates]({prefix}estimates.png)\n")
    parts.append(protocol_text(cfg))
    return "\n".join(parts)


def protocol_text(cfg: dict, runs: str | None = None) -> str:
    src = cfg["gains_source"]
    gains = (f"Gains: tuned by one procedure for every method (metacal.bench.tuning): a grid over "
             f"each method's own gains ({cfg['grid']} grid), every candidate run as one batch on "
             f"tuning seeds {cfg['tuning_seeds']} (distinct from the evaluation seeds), scored "
             f"by {cfg['tuning_score']}; saved in gains/*.toml, the full record in tuning.json."
             if src == "tuned" else
             "Gains: the authors' settings (REFERENCE.md section 4), not tuned.")
    runs = runs or ("estimation figures from the estimation run (no feed-forward, same path "
                    "for all), tracking figures from the control run (d_hat fed forward)")
    return (f"\nProtocol: every estimator receives the same {cfg['sensing']} measurement stream "
            f"and starts from d_hat = 0; {runs}; "
            f"evaluation seeds {cfg['seeds'][0]}..{cfg['seeds'][-1]}; "
            f"RMSE = {cfg['metrics']['rmse']}, ± = {cfg['metrics']['std']}. {gains}\n")


def _order(series):
    return [n for n in LABELS if n in series]


def table1_figures(series: dict, out: Path, title: str = "") -> None:
    """``trajectory_3d.png`` (control runs, seed 0, coloured by tracking error),
    ``error_boxes.png`` (|e_t| pooled over seeds and time, per method) and ``estimates.png``
    (per-axis estimates of the estimation run, seed 0)."""
    plt = _plt()
    names = _order(series)
    # 3-D trajectories of up to four methods
    pick = [n for n in ("none", "do", "l1", "meta-adapt-fc", "meta-ls-fc")
            if n in series and series[n]["p"] is not None][:4] or \
        [n for n in names if series[n]["p"] is not None][:4]
    if pick:
        fig = plt.figure(figsize=(4.2 * len(pick), 4.2))
        errs = [np.linalg.norm(series[n]["p"] - series[n]["p_ref"], axis=1) for n in pick]
        vmax = max(float(np.max(e)) for e in errs)
        for i, (n, e) in enumerate(zip(pick, errs)):
            ax = fig.add_subplot(1, len(pick), i + 1, projection="3d")
            ax.plot(*series[n]["p_ref"].T, "k--", lw=0.8)
            sc = ax.scatter(*series[n]["p"].T, c=e, s=3, cmap="viridis", vmin=0, vmax=vmax)
            ax.set_title(f"{n}: rms {np.sqrt(np.mean(e**2)):.3f} m", fontsize=9)
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.set_zlabel("z (m)")
        fig.colorbar(sc, ax=fig.axes, shrink=0.6, label="|p - p_ref| (m)")
        fig.suptitle(f"control runs (seed 0) {title}")
        _save(fig, out / "trajectory_3d.png")
    # box plots
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, key, ylab in ((axes[0], "est_err", "|d_hat - d_true| (m/s²)"),
                          (axes[1], "trk_err", "|p - p_ref| (m)")):
        ns = [n for n in names if series[n][key] is not None]
        ax.boxplot([series[n][key] for n in ns], showfliers=False)
        ax.set_xticks(range(1, len(ns) + 1), ns, rotation=35, ha="right")
        ax.set_ylabel(ylab)
        ax.grid(alpha=0.3)
    axes[0].set_title("estimation error (estimation runs)")
    axes[1].set_title("tracking error (control runs)")
    fig.suptitle(f"per-sample errors, all seeds {title}")
    fig.tight_layout()
    _save(fig, out / "error_boxes.png")
    # estimate time series
    show = [n for n in ("hold", "do", "l1", "meta-adapt-fc", "meta-ls-fc") if n in series]
    if show:
        ref = series[show[0]]
        plot_estimates(ref["t"], {n: series[n]["d_hat"] for n in show}, ref["d_true"],
                       out / "estimates.png", f"estimation run, seed 0 {title}")


# ----------------------------------------------------------------------------------- push


def push_markdown(res: dict) -> str:
    cfg = res["config"]
    head = (f"Push-rod forces -- hover at 1.5 m, no mismatch, {cfg['force']}, {cfg['sensing']} "
            f"sensing, {cfg['duration']:g} s, {len(cfg['seeds'])} seeds, gains "
            f"{cfg['gains_source']}\n\n")
    rows = ["| method | est. RMSE (m/s²) | per-axis [x, y, z] | lag (s) | paper (files) | gains |",
            "|---|---|---|---|---|---|"]
    for name, r in res["methods"].items():
        if r.get("status") == "model not available":
            rows.append(f"| {name} | model not available | | | | |")
            continue
        g = _gains_cell(r)
        ax = r.get("estimation_rmse_axes")
        axs = "–" if ax is None else "[" + ", ".join(f"{a:.3f}" for a in ax) + "]"
        rows.append(f"| {name} | {_pm(r['estimation_rmse'])} | {axs} | "
                    f"{_fmt(r.get('lag_s'), 2)} | {_fmt(PAPER_PUSH.get(name))} | {g} |")
    return head + "\n".join(rows) + "\n"


def push_report(res: dict, figures: bool = True, prefix: str = "") -> str:
    cfg = res["config"]
    parts = ["## Push-rod forces\n", push_markdown(res),
             "\nLag: the delay (s) that best aligns the estimate with the truth "
             f"(shift minimizing the RMSE, searched over {cfg['lag_range_s']}). The paper's "
             "figures (per-axis RMSE from the authors' files, their own recorded profile and "
             "their unfair sensing) are shown for orientation only.\n"]
    if figures:
        parts.append(f"\n![push estimates]({prefix}push_estimates.png)\n")
    parts.append(protocol_text(cfg, "estimation only (no feed-forward)"))
    return "\n".join(parts)


def push_figure(t, force, d_true, d_hats: dict, path: Path, title: str = "") -> None:
    """Applied force and estimate against truth per axis (seed 0)."""
    plot_estimates(t, d_hats, d_true, path, title, force=force)
