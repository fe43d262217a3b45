"""``metacal bench train``: the ablation of the paper's Fig. 2 on our data.

Datasets (generated into ``DIR/data`` unless present with the same config): ``meta-learn``
training set (seed 0, 500 rollouts by default), a ``meta-learn`` validation set (seed 1, 100
rollouts, early stopping only) and two held-out test sets, ``meta-learn`` (seed 2, 200) and
``shifted`` (seed 3, 200). For every window M in {0, 1, 3, 5} and support N in {5, 10, 20}
a representation is meta-trained (default encoder, a bounded number of epochs: ``--epochs``,
default 8, so the whole bench takes a few minutes on 2 cores; the shipped default model is
trained longer) and scored offline (:mod:`metacal.training.evaluate`, exported CasADi phi) by
query MSE on both held-out sets beside the trivial predictors ``hold`` and ``mean of last N``.

Writes ``results.json`` (one row per (M, N) and set) and ``fig2.png``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from metacal.api.progress import progress
from metacal.bench.provenance import save_results

HISTORIES = (0, 1, 3, 5)
SUPPORTS = (5, 10, 20)
SETS = {"train": ("meta-learn", 0, 500), "val": ("meta-learn", 1, 100),
        "meta-learn": ("meta-learn", 2, 200), "shifted": ("shifted", 3, 200)}


def _ensure(path: Path, preset: str, seed: int, rollouts: int, log) -> None:
    from metacal import MetacalError
    from metacal.formats.dataset import load_dataset, preset_config, run_datagen

    cfg = preset_config(preset, seed=seed, rollouts=rollouts)
    if path.is_file():
        try:
            if load_dataset(path).config == json.loads(json.dumps(cfg.to_dict())):
                return
        except MetacalError:
            pass
    stats = run_datagen(cfg, path)
    log(f"  generated {path.name}: {preset}, seed {seed}, {rollouts} rollouts "
        f"in {stats['seconds']:.1f} s")


def _figure(rows, histories, supports, path: Path) -> None:
    from metacal.sim.plots import new_figure, save_figure

    fig = new_figure(10, 4)
    axes = fig.subplots(1, 2, sharey=False)
    for ax, set_name in zip(axes, ("meta-learn", "shifted")):
        sel = [r for r in rows if r["set"] == set_name]
        for M in histories:
            ys = [next(r["model_mse"] for r in sel if r["history"] == M and r["support"] == N)
                  for N in supports]
            ax.plot(supports, ys, "o-", label=f"meta, M={M}")
        ref = [r for r in sel if r["history"] == histories[0]]
        ax.plot(supports, [next(r["hold_mse"] for r in ref if r["support"] == N)
                           for N in supports], "k--", label="hold last")
        ax.plot(supports, [next(r["mean_n_mse"] for r in ref if r["support"] == N)
                           for N in supports], "k:", label="mean of last N")
        ax.set_yscale("log")
        ax.set_xlabel("support N")
        ax.set_ylabel("query MSE (m/s$^2$)$^2$")
        ax.set_title(f"held-out {set_name}")
        ax.set_xticks(list(supports))
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    save_figure(fig, path, dpi=120)


def bench_train(*, epochs: int = 8, histories=HISTORIES, supports=SUPPORTS,
                train_rollouts: int = 500, out: Path) -> dict:
    """Run the ablation of the module docstring over windows ``histories`` and supports
    ``supports``; writes ``out/results.json`` and ``fig2.png``, returns the results."""
    from metacal.formats.dataset import load_dataset
    from metacal.symbolic import representation as rep
    from metacal.training.evaluate import evaluate
    from metacal.training.runtime import set_threads
    from metacal.training.train import TrainConfig, train

    set_threads(1)
    out = Path(out)
    histories, supports = tuple(histories), tuple(supports)
    t_start = time.perf_counter()
    paths = {}
    for name, (preset, seed, n) in SETS.items():
        n = train_rollouts if name == "train" else n
        paths[name] = out / "data" / f"{name}.npz"
        _ensure(paths[name], preset, seed, n, progress)
    tests = {s: load_dataset(paths[s]) for s in ("meta-learn", "shifted")}
    rows = []
    for M in histories:
        for N in supports:
            cfg = TrainConfig(history=M, support=N, epochs=epochs)
            res = train(cfg, paths["train"], paths["val"], out=None, progress=False,
                        log=lambda *a: None)
            weights = res["net"].weights()
            model = rep.Representation(rep.build_phi(weights), M, cfg.signals,
                                       rep.signal_dim(cfg.signals), cfg.k,
                                       meta={"base_learner": {"support": N, "horizon": 0,
                                                              "lambda": cfg.lam}})
            for set_name, data in tests.items():
                r = evaluate(model, data)
                rows.append({"history": M, "support": N, "set": set_name,
                             "model_mse": r["model_mse"], "hold_mse": r["hold_mse"],
                             "mean_n_mse": r["mean_n_mse"], "segments": r["segments"],
                             "train_seconds": res["seconds"],
                             "best_epoch": res["meta"]["training"]["best_epoch"]})
                print(f"  M={M} N={N:2d} {set_name:10s} model {r['model_mse']:.4f}  "
                      f"hold {r['hold_mse']:.4f}  mean-N {r['mean_n_mse']:.4f}")
    seconds = time.perf_counter() - t_start
    result = {"rows": rows, "seconds": seconds,
              "config": {"epochs": epochs, "histories": histories, "supports": supports,
                         "sets": {k: {"preset": p, "seed": s,
                                      "rollouts": train_rollouts if k == "train" else n}
                                  for k, (p, s, n) in SETS.items()},
                         "encoder": TrainConfig().to_dict(),
                         "note": "epochs bounded for run time; query labels true, support "
                                 "labels measured (IMU track), H = 0"}}
    save_results(out / "results.json", result)
    _figure(rows, histories, supports, out / "fig2.png")
    print(f"bench train: {len(rows) // 2} models in {seconds:.0f} s -> {out}")
    return result
