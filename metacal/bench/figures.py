"""The figures of the estimator benchmarks (``table1``, ``push``, ``metacal demo``), PNG and
SVG, drawn by :mod:`metacal.sim.plots` from a benchmark's series or results dict; and the
sample-time certificate region of the tuned gains, computed by the certificate functions
themselves (:func:`metacal.symbolic.registry.sample_time_certified`,
:mod:`metacal.symbolic.stability`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from metacal.sim import plots
from metacal.symbolic import registry

SHOWN = ("hold", "do", "l1", "meta-adapt-fc", "meta-ls-fc")
"""The methods whose estimates a figure shows beside the truth (those present)."""
FLOWN = ("do", "l1", "meta-adapt-fc", "meta-ls-fc")
"""The methods whose control runs the 3-D trajectory figure shows (those present)."""


def order(names) -> list[str]:
    """``names`` in registry order; a name the registry does not know comes last, never
    dropped."""
    names = list(names)
    known = [n for n in registry.NAMES if n in names]
    return known + [n for n in names if n not in known]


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
    names = order(series)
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
    pick = [n for n in FLOWN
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
    show = [n for n in SHOWN if n in series]
    if show:
        ref = series[show[0]]
        plots.plot_estimates(ref["t"], {n: series[n]["d_hat"] for n in show}, ref["d_true"],
                             out / "estimates.png", f"estimation run, seed 0 {title}")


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


def certificate_figure(tuning: dict, k: int | None, grid: str, path: Path,
                       title: str = "") -> dict:
    """Write the ``certificate_region`` figure (PNG and SVG) of :func:`certificate_region`
    for the tuned gains in ``tuning`` (tuning.json content); returns the region."""
    region = certificate_region(tuning, k, grid)
    plots.plot_certificate_region(region, path, title)
    return region


# ------------------------------------------------------------------- certificate region

OBSERVER_METHODS = tuple(n for n, e in registry.REGISTRY.items() if "observer" in e.certificate)
"""Methods with the observer sample-time certificate (their tuned L goes in the figure)."""
CL_METHODS = tuple(n for n, e in registry.REGISTRY.items() if "cl" in e.certificate)
"""Methods with the concurrent-learning sample-time certificate (their tuned P)."""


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
