"""Figures of runs and benchmarks, written as PNG and SVG.

Figures are built with matplotlib's object API (:class:`matplotlib.figure.Figure`, no pyplot),
so plotting never selects, switches or opens a backend of the user's session and works without
a display. matplotlib is imported inside the functions only (``import metacal.sim`` does not
import it). :func:`save_figure` writes ``path`` (``.png``) and the same name with ``.svg``,
each atomically.

Units: time in s, positions in m (world ENU), disturbances and their errors in m/s^2 (world).
Every method keeps one colour in every figure (:func:`method_color`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

# fixed order, so a method has the same colour in every figure
METHOD_ORDER = ("none", "hold", "mean-n", "do", "vanilla-nn", "l1", "meta-adapt",
                "meta-adapt-fc", "meta-ls-fc", "meta-ls-window", "dfbc", "mpc")
AXIS_COLORS = ("#1f77b4", "#2ca02c", "#d62728")   # x, y, z


def method_color(name: str) -> str:
    """The colour of method ``name`` (tab10 by :data:`METHOD_ORDER`, grey for others)."""
    from matplotlib import colormaps

    if name not in METHOD_ORDER:
        return "#7f7f7f"
    return colormaps["tab10"](METHOD_ORDER.index(name) % 10)


def new_figure(width: float, height: float) -> Figure:
    """A :class:`matplotlib.figure.Figure` of ``width x height`` inches (no pyplot)."""
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def save_figure(fig: Figure, path: str | Path, dpi: int = 110) -> list[Path]:
    """Write ``fig`` to ``path`` with suffix ``.png`` and to the same name with ``.svg``,
    each atomically; returns both paths."""
    from metacal.io import atomic_path

    png = Path(path).with_suffix(".png")
    out = []
    for p, fmt in ((png, "png"), (png.with_suffix(".svg"), "svg")):
        with atomic_path(p, f".{fmt}") as tmp:
            fig.savefig(tmp, dpi=dpi, format=fmt)
        out.append(p)
    return out


def common_scale(values: dict, quantile: float, exclude: Sequence[str] = ()) -> float:
    """One scale for several methods' magnitudes: the largest ``quantile`` of ``|v|`` among
    the methods not in ``exclude`` whose quantile is within 10x the median method's, so that
    neither ``none`` nor a diverged run sets it. values: name -> array (any shape, same
    unit); returns that unit (1.0 when everything is zero)."""
    use = [n for n in values if n not in exclude] or list(values)
    q = {n: float(np.nanquantile(np.abs(np.asarray(values[n], dtype=float)), quantile))
         for n in use}
    typical = float(np.median(list(q.values())))
    return max((v for v in q.values() if v <= 10 * typical), default=typical) or 1.0


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


def plot_tracking(t: np.ndarray, p: np.ndarray, p_ref: np.ndarray, path: str | Path,
                  title: str = "") -> None:
    """3-D path coloured by tracking error, and the per-axis error over time.
    t (T,) s, p and p_ref (T,3) m."""
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3-D projection)

    err = np.asarray(p) - np.asarray(p_ref)
    fig = new_figure(11, 4.5)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(*np.asarray(p_ref).T, "k--", lw=1, label="reference")
    sc = ax.scatter(*np.asarray(p).T, c=np.linalg.norm(err, axis=1), s=4, cmap="viridis")
    fig.colorbar(sc, ax=ax, shrink=0.7, label="|p - p_ref| (m)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left")
    ax2 = fig.add_subplot(1, 2, 2)
    for i, name in enumerate("xyz"):
        ax2.plot(t, err[:, i], color=AXIS_COLORS[i], lw=1, label=f"e_{name}")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("position error (m)")
    ax2.grid(alpha=0.3)
    ax2.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    fig.suptitle(title)
    save_figure(fig, path)


def plot_estimates(t: np.ndarray, series: dict, d_true: np.ndarray | None, path: str | Path,
                   title: str = "",
                   force: np.ndarray | None = None, ref_label: str = "true") -> None:
    """Per-axis estimates against the reference ``d_true`` (T,3) (legend ``ref_label``).
    series: name -> (T,3) m/s^2; with ``force`` (T,3) N the applied external force in a panel
    on top. Legend beside the axes."""
    top = force is not None
    fig = new_figure(11, 8.5 if top else 7)
    axes = fig.subplots(3 + top, 1, sharex=True)
    if top:
        for i, n in enumerate("xyz"):
            axes[0].plot(t, force[:, i], color=AXIS_COLORS[i], label=f"F_{n}")
        axes[0].set_ylabel("force (N)")
        axes[0].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
        axes[0].grid(alpha=0.3)
    for i, ax in enumerate(axes[top:]):
        ax.plot(t, d_true[:, i], "k", lw=2, label=ref_label)
        for name, d in series.items():
            ax.plot(t, d[:, i], lw=0.8, color=method_color(name), label=name)
        ax.set_ylabel(f"d_{'xyz'[i]} (m/s²)")
        ax.grid(alpha=0.3)
    axes[int(top)].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    save_figure(fig, path)


def plot_error_traces(t: np.ndarray, errors: dict, path: str | Path, title: str = "",
                      ylabel: str = "d_hat - d_true (m/s²)", clip_quantile: float = 0.999
                      ) -> None:
    """Small multiples: one panel per method of its error over time, the three axes as thin
    lines, a common y scale, the RMSE in each panel's title.

    t (T,) s, or a dict name -> (T_n,) s of each panel's own times (e.g. one panel per
    log); errors: name -> (T,3) in the unit of ``ylabel``. The common scale is the
    ``clip_quantile`` of ``|e|`` over the methods whose errors stay within 10x the median
    method's; a method with more than 0.5 % of its samples beyond it is drawn clipped and says
    so in its title.
    """
    names = list(errors)
    if not names:
        return
    ts = {n: np.asarray(t[n] if isinstance(t, dict) else t) for n in names}
    errs = {n: np.asarray(errors[n], dtype=float) for n in names}
    lim = 1.05 * common_scale(errs, clip_quantile)
    rows = len(names)
    fig = new_figure(10, 0.4 + 1.25 * rows)
    axes = np.atleast_1d(fig.subplots(rows, 1, sharex=not isinstance(t, dict), sharey=True))
    for ax, n in zip(axes, names):
        e = errs[n]
        for i in range(3):
            ax.plot(ts[n], np.clip(e[:, i], -lim, lim), lw=0.7, color=AXIS_COLORS[i],
                    label=f"{'xyz'[i]}")
        clipped = bool(np.mean(np.abs(e) > lim) > 0.005)
        ax.set_title(f"{n}: RMSE {_rms(e):.3g}" + (" (clipped: exceeds the scale)"
                                                    if clipped else ""),
                     fontsize=9, loc="left", color=method_color(n), pad=2)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(-lim, lim)
    axes[-1].set_xlabel("t (s)")
    fig.supylabel(ylabel)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper right", ncol=3, fontsize=8,
               title="axis", title_fontsize=8)
    fig.suptitle(title)
    save_figure(fig, path)


def plot_seed_rmse(panels: list, path: str | Path, title: str = "") -> None:
    """Per-seed RMSE of every method: a box and the individual seeds as points, log y axis.

    panels: ``[(panel title, y label, {name: per-seed values}), ...]``, one panel each.
    Non-finite or non-positive values (a diverged run) are left out and counted in the tick
    label.
    """
    panels = [p for p in panels if p[2]]
    if not panels:
        return
    fig = new_figure(5.2 * len(panels), 4.2)
    axes = np.atleast_1d(fig.subplots(1, len(panels)))
    rng = np.random.default_rng(0)
    for ax, (ptitle, ylabel, data) in zip(axes, panels):
        names = list(data)
        ticks = []
        for i, n in enumerate(names):
            v = np.asarray(data[n], dtype=float)
            ok = v[np.isfinite(v) & (v > 0)]
            ticks.append(n if ok.size == v.size else f"{n}\n({v.size - ok.size} diverged)")
            if ok.size == 0:
                continue
            ax.boxplot([ok], positions=[i], widths=0.6, showfliers=False,
                       medianprops={"color": "k"}, boxprops={"color": "0.5"},
                       whiskerprops={"color": "0.5"}, capprops={"color": "0.5"})
            ax.scatter(i + rng.uniform(-0.18, 0.18, ok.size), ok, s=12, zorder=3,
                       color=method_color(n), edgecolor="k", linewidth=0.3)
        ax.set_yscale("log")
        ax.set_xticks(range(len(names)), ticks, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel(ylabel)
        ax.set_title(ptitle, fontsize=10)
        ax.grid(alpha=0.3, which="both", axis="y")
    fig.suptitle(title)
    save_figure(fig, path)


def plot_trajectories_3d(p_ref: np.ndarray, paths: dict, path: str | Path, title: str = "",
                         scale_exclude: Sequence[str] = ("none",)) -> None:
    """One 3-D panel per method: its path coloured by ``|p - p_ref|`` on one colour scale
    common to all panels. The scale is the largest 99th percentile of the error among the
    methods not in ``scale_exclude`` whose percentile is within 10x the median method's (so
    neither ``none`` nor a diverged run sets it); errors beyond it are drawn at the top colour,
    marked by the colour bar's arrow. p_ref (T,3) m; paths: name -> (T,3) m."""
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3-D projection)

    names = list(paths)
    if not names:
        return
    p_ref = np.asarray(p_ref)
    errs = {n: np.linalg.norm(np.asarray(paths[n]) - p_ref, axis=1) for n in names}
    vmax = common_scale(errs, 0.99, scale_exclude)
    fig = new_figure(4.2 * len(names), 4.4)
    sc = None
    for i, n in enumerate(names):
        ax = fig.add_subplot(1, len(names), i + 1, projection="3d")
        ax.plot(*p_ref.T, "k--", lw=0.8)
        sc = ax.scatter(*np.asarray(paths[n]).T, c=errs[n], s=3, cmap="viridis", vmin=0,
                        vmax=vmax)
        ax.set_title(f"{n}: RMSE {float(np.sqrt(np.mean(errs[n] ** 2 / 3))):.3g} m",
                     fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
    fig.colorbar(sc, ax=fig.axes, shrink=0.6, extend="max", label="|p - p_ref| (m)")
    fig.suptitle(title)
    save_figure(fig, path)


def plot_controllers(t: np.ndarray, p_ref: np.ndarray, runs: dict, path: str | Path,
                     title: str = "") -> None:
    """Controllers against each other on one reference: the top view (x, y) of every path and
    the tracking error norm over time. t (T,) s; p_ref (T,3) m; runs: name -> p (T,3) m."""
    if not runs:
        return
    p_ref = np.asarray(p_ref)
    fig = new_figure(11, 4.2)
    ax1, ax2 = fig.subplots(1, 2, width_ratios=(1, 1.5))
    ax1.plot(p_ref[:, 0], p_ref[:, 1], "k--", lw=1, label="reference")
    for n, p in runs.items():
        p = np.asarray(p)
        e = np.linalg.norm(p - p_ref, axis=1)
        ax1.plot(p[:, 0], p[:, 1], lw=1, color=method_color(n), label=n)
        ax2.plot(t, e, lw=1, color=method_color(n),
                 label=f"{n}: RMSE {float(np.sqrt(np.mean(e ** 2 / 3))):.3g} m")
    ax1.set_xlabel("x (m)")
    ax1.set_ylabel("y (m)")
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.grid(alpha=0.3)
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("|p - p_ref| (m)")
    ax2.grid(alpha=0.3)
    ax2.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    fig.suptitle(title)
    save_figure(fig, path)


def plot_learning_curve(history: list, path: str | Path, baselines: dict | None = None,
                        best_epoch: int | None = None, title: str = "",
                        loss_name: str = "training loss") -> None:
    """Training loss and validation query MSE per epoch (log y), with trivial predictors'
    validation MSE as horizontal lines. history: ``[{"epoch", "train_loss", "val_mse"}, ...]``;
    baselines: name -> MSE ((m/s^2)^2)."""
    if not history:
        return
    ep = [h["epoch"] for h in history]
    fig = new_figure(7.5, 3.8)
    ax = fig.subplots()
    ax.plot(ep, [h["train_loss"] for h in history], "o-", ms=3, label=loss_name)
    ax.plot(ep, [h["val_mse"] for h in history], "s-", ms=3, label="validation query MSE")
    for i, (n, v) in enumerate((baselines or {}).items()):
        ax.axhline(v, ls=("--", ":", "-.")[i % 3], color="k", lw=1, label=f"{n} (validation)")
    if best_epoch is not None:
        ax.axvline(best_epoch, color="0.5", lw=0.8, label=f"best epoch {best_epoch}")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss / MSE ((m/s²)²)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    fig.suptitle(title)
    save_figure(fig, path)


def plot_theta(t: np.ndarray, thetas: dict, path: str | Path, title: str = "") -> None:
    """Small multiples of the adaptive parameters over time: one row per method, one column
    per axis block (``theta_x``, ``theta_y``, ``theta_z``, the k weights of that axis' basis),
    one thin line per weight; each row has its own y scale.

    t (T,) s; thetas: name -> (T, 3k) theta (m/s^2 per unit of the dimensionless features;
    axis a in columns ``a k .. a k + k - 1``).
    """
    from matplotlib import colormaps

    names = [n for n in thetas if thetas[n] is not None]
    if not names:
        return
    t = np.asarray(t)
    fig = new_figure(11, 0.6 + 1.9 * len(names))
    axes = np.atleast_2d(fig.subplots(len(names), 3, sharex=True, squeeze=False))
    for r, n in enumerate(names):
        th = np.asarray(thetas[n], dtype=float)
        k = th.shape[1] // 3
        cmap = colormaps["viridis"]
        lim = 1.05 * float(np.nanmax(np.abs(th))) or 1.0
        for a in range(3):
            ax = axes[r, a]
            for j in range(k):
                ax.plot(t, th[:, a * k + j], lw=0.8, color=cmap(j / max(k - 1, 1)))
            ax.axhline(0.0, color="k", lw=0.5)
            ax.set_ylim(-lim, lim)
            ax.grid(alpha=0.3)
            ax.set_title(f"{n}: θ_{'xyz'[a]} ({k} weights)", fontsize=9, loc="left",
                         color=method_color(n), pad=2)
            if a == 0:
                ax.set_ylabel("θ (m/s²)")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    k = np.asarray(thetas[names[0]]).shape[1] // 3
    sm = ScalarMappable(Normalize(1, max(k, 2)), colormaps["viridis"])
    fig.colorbar(sm, ax=axes.ravel().tolist(), shrink=0.6, label="basis function index j")
    fig.suptitle(title)
    save_figure(fig, path)


def _shade_certified(ax: object, x: np.ndarray, certified: np.ndarray, color: str = "#2ca02c",
                     label: str | None = None) -> None:
    """Shade the x ranges where ``certified`` holds (between neighbouring samples)."""
    x, c = np.asarray(x), np.asarray(certified, dtype=bool)
    edges = np.sqrt(x[:-1] * x[1:])                 # geometric midpoints (log axes)
    lo = np.concatenate([[x[0]], edges])
    hi = np.concatenate([edges, [x[-1]]])
    first = True
    for i in np.flatnonzero(c):
        ax.axvspan(lo[i], hi[i], color=color, alpha=0.12, lw=0,
                   label=label if first else None)
        first = False


def plot_certificate_region(region: dict, path: str | Path, title: str = "") -> None:
    """The sample-time certificate region against the observer bandwidth L and the
    concurrent-learning gain P, with the tuning grid and the tuned gains marked.

    region: :func:`metacal.bench.report.certificate_region` (``observer``: L (n,) 1/s, rho (n,)
    contraction per step, bound (n,) ultimate error bound per unit gamma_dot_bar (s),
    certified (n,) bool, grid, tuned {method: L}; ``cl``: method -> P (n,), rho (n,),
    certified (n,), n_c, grid, tuned P; ``dt`` s; ``k``). Left: the observer map ``I - K``
    (contraction, bound); right: the Euler step of the concurrent-learning law at full
    excitation; the certified range shaded.
    """
    obs, cl = region["observer"], region.get("cl") or {}
    fig = new_figure(12, 6.2)
    ax = fig.subplot_mosaic([["rho", "cl"], ["bound", "cl"]], sharex=False)
    L, rho, cert = obs["L"], obs["rho"], obs["certified"]
    for key in ("rho", "bound"):
        _shade_certified(ax[key], L, cert, label="certified" if key == "rho" else None)
    ax["rho"].plot(L, rho, "k", lw=1.2, label="contraction ρ of I − K")
    ax["rho"].axhline(1.0, color="r", ls="--", lw=0.8, label="ρ = 1")
    grid = np.asarray(obs["grid"], dtype=float)
    ax["rho"].plot(grid, np.interp(np.log(grid), np.log(L), rho), "o", ms=5, mfc="white",
                   mec="k", label="tuning grid")
    bound = np.where(np.isfinite(obs["bound"]), obs["bound"], np.nan)
    ax["bound"].plot(L, bound, "k", lw=1.2, label="ultimate bound / γ̇ bound")
    ax["bound"].plot(grid, np.interp(np.log(grid), np.log(L), bound), "o", ms=5,
                     mfc="white", mec="k")
    for i, (m, v) in enumerate(obs["tuned"].items()):   # concentric rings: coinciding show
        for key, y in (("rho", rho), ("bound", bound)):
            ax[key].plot([v], [np.interp(np.log(v), np.log(L), y)], "o", ms=max(18 - 3.5 * i, 6),
                         mfc="none", mec=method_color(m), mew=2.2,
                         label=f"tuned {m} (L = {v:g})" if key == "rho" else None)
    ax["rho"].set_ylabel("contraction per step ρ")
    ax["rho"].set_title(f"observer map I − K (euler, dt = {region['dt']:g} s)", fontsize=10)
    ax["bound"].set_ylabel("ultimate |e| per unit γ̇ bound (s)")
    ax["bound"].set_yscale("log")
    for key in ("rho", "bound"):
        ax[key].set_xscale("log")
        ax[key].set_xlabel("observer bandwidth L (1/s)")
        ax[key].grid(alpha=0.3, which="both")
    h1, l1 = ax["rho"].get_legend_handles_labels()
    a = ax["cl"]
    for i, (m, c) in enumerate(cl.items()):   # later ones thinner: coinciding curves show
        col, lw = method_color(m), max(3.5 - 2.0 * i, 1.0)
        P, r, ok = c["P"], c["rho"], c["certified"]
        a.plot(P, np.where(ok, r, np.nan), "-", lw=lw, color=col,
               label=f"{m} (n_c = {c['n_c']}): certified")
        a.plot(P, np.where(ok, np.nan, r), ":", lw=lw, color=col, label=f"{m}: not certified")
        if ok.any() and not ok.all():
            a.axvline(P[np.flatnonzero(ok)[-1]], color=col, lw=0.8, ls="--")
        g = np.asarray(c["grid"], dtype=float)
        a.plot(g, np.interp(np.log(g), np.log(P), r), "o", ms=5, mfc="white", mec=col)
        a.plot([c["tuned"]], [np.interp(np.log(c["tuned"]), np.log(P), r)], "*",
               ms=max(20 - 7 * i, 8),
               color=col, mec="k", mew=0.5, label=f"tuned {m} (P = {c['tuned']:g})")
    a.axhline(1.0, color="r", ls="--", lw=0.8)
    a.set_xscale("log")
    a.set_ylim(0.0, 2.0)
    a.set_xlabel("adaptation gain P")
    a.set_ylabel("θ-error contraction per step |1 − dt (P n_c k + σ)|")
    a.set_title(f"concurrent-learning step, full excitation, k = {region.get('k')}\n"
                f"(o: tuning grid; dashed vertical: certified boundary; above 2 not shown)",
                fontsize=10)
    a.grid(alpha=0.3, which="both")
    h2, l2 = a.get_legend_handles_labels()
    fig.legend(h1 + h2, l1 + l2, loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle(title)
    save_figure(fig, path)
