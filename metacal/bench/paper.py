"""The paper's published figures (docs/paper.md sections 7 and 8.2) and the reproduction
table that sets our ideal-track numbers beside them. These are the only numbers written in
the benchmark code; everything else is computed from a results dict."""

from __future__ import annotations

from metacal.bench.cells import fmt, mean_of
from metacal.bench.figures import CL_METHODS, order
from metacal.symbolic import registry
from metacal.symbolic.gains import DEFAULT_GAINS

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


def reproduction_markdown(res: dict) -> str:
    """Our ideal-track numbers beside the paper's (docs/paper.md section 7), and a short
    comparison."""
    m = res["methods"]
    rows = ["| method | ours est. paper metric [per-axis] | paper est. | files est. [per-axis] "
            "| ours trk. paper metric [per-axis] | paper trk. | files trk. [per-axis] |",
            "|---|---|---|---|---|---|---|"]
    names = order(m)   # every method run, with dashes where the paper has no figure
    for name in names:
        r = m[name]
        ref = PAPER_TABLE1.get(name, (None,) * 6)
        ours_e = (f"{fmt(r.get('estimation_rmse_paper'))} [{fmt(mean_of(r, 'estimation_rmse'))}]"
                  if mean_of(r, "estimation_rmse") is not None else r.get("status", "–"))
        ours_t = (f"{fmt(r.get('tracking_rmse_paper'), 3)} [{fmt(mean_of(r, 'tracking_rmse'))}]"
                  if mean_of(r, "tracking_rmse") is not None else r.get("status", "–"))
        files_e = "–" if ref[1] is None else f"{ref[1]:.3f} [{ref[2]:.3f}]"
        files_t = "–" if ref[4] is None else f"{ref[4]:.3f} [{ref[5]:.3f}]"
        rows.append(f"| {name} | {ours_e} | {fmt(ref[0])} | {files_e} | {ours_t} | "
                    f"{fmt(ref[3])} | {files_t} |")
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
    dt = (res.get("config") or {}).get("dt", DEFAULT_GAINS.dt)
    for name in CL_METHODS:
        vals = ((m.get(name) or {}).get("gains") or {}).get("values") or {}
        if k and "P" in vals and "n_c" in vals:
            ok, why = registry.sample_time_certified(
                name, DEFAULT_GAINS.replace(dt=dt).with_values(**vals), k)
            if not ok:
                notes.append(f"{name} with the paper's P = {vals['P']:g}, n_c = {vals['n_c']} on "
                             f"our k = {k} basis at dt = {dt:g} s is not certified ({why}): "
                             f"its Euler step is not a contraction (metacal verify rejects it) "
                             f"and it diverges; the authors' constant basis hid this.")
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
