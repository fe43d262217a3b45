"""Figures (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_tracking(t, p, p_ref, path: str | Path, title: str = "") -> None:
    """3-D path coloured by tracking error, and the per-axis error over time.
    t (T,), p and p_ref (T,3) m."""
    plt = _plt()
    err = p - p_ref
    fig = plt.figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(*p_ref.T, "k--", lw=1, label="reference")
    sc = ax.scatter(*p.T, c=np.linalg.norm(err, axis=1), s=4, cmap="viridis")
    fig.colorbar(sc, ax=ax, shrink=0.7, label="|p - p_ref| (m)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left")
    ax2 = fig.add_subplot(1, 2, 2)
    for i, name in enumerate("xyz"):
        ax2.plot(t, err[:, i], label=f"e_{name}")
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("position error (m)")
    ax2.grid(alpha=0.3)
    ax2.legend()
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def plot_estimates(t, series: dict, d_true, path: str | Path, title: str = "",
                   force=None) -> None:
    """Per-axis estimate time series. series: name -> (T,3) m/s^2; d_true (T,3); with
    ``force`` (T,3) N the applied external force in a panel on top."""
    plt = _plt()
    top = force is not None
    fig, axes = plt.subplots(3 + top, 1, figsize=(11 if top else 10, 9 if top else 7),
                             sharex=True)
    if top:
        for i, n in enumerate("xyz"):
            axes[0].plot(t, force[:, i], label=f"F_{n}")
        axes[0].set_ylabel("force (N)")
        axes[0].legend(ncol=3, fontsize=8)
        axes[0].grid(alpha=0.3)
    for i, ax in enumerate(axes[top:]):
        ax.plot(t, d_true[:, i], "k", lw=2, label="true")
        for name, d in series.items():
            ax.plot(t, d[:, i], lw=1, label=name)
        ax.set_ylabel(f"d_{'xyz'[i]} (m/s^2)")
        ax.grid(alpha=0.3)
    axes[int(top)].legend(ncol=5 if top else 4, fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def _save(fig, path):
    from metacal.io import atomic_path

    plt = _plt()
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
