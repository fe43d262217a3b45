"""The learned drag model of the ``vanilla-nn`` baseline: an MLP ``x (13,) -> d (3,)``.

Trained by regression on the same datasets: input the *measured* state ``[p, v, q, omega]``
(what the estimator has online), target the true disturbance ``d_true`` (m/s^2 world; offline
labels, as the representation's query labels). tanh hidden layers, linear output, input
normalization baked in, MSE loss plus a small squared-L2 weight penalty, Adam, seeded, early
stopping on a validation split. Exported as weights (the Function is rebuilt by
:func:`metacal.symbolic.representation.build_drag_model`).

Limitations: a state-to-disturbance map cannot represent time-varying forces (Fourier series,
payload swing, gusts); on this data it learns the mean disturbance per state, which is what the
paper's Vanilla-NN baseline does.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from metacal import MetacalError
from metacal.formats.dataset import Dataset, load_dataset
from metacal.symbolic import representation as rep
from metacal.training.meta import MLP


@dataclass(frozen=True)
class DragConfig:
    """Training configuration of the learned drag model (the ``vanilla-nn`` baseline)."""

    hidden: tuple = (32, 32)
    lr: float = 3e-3
    epochs: int = 30
    batch_size: int = 1024
    penalty: float = 1e-5
    patience: int = 5
    val_fraction: float = 0.1
    seed: int = 0

    def __post_init__(self):
        if any(h < 1 for h in self.hidden) or self.epochs < 0 or not self.lr > 0:
            raise MetacalError("drag model: hidden sizes >= 1, epochs >= 0, lr > 0")


def _samples(data: Dataset, rollouts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    L = data["length"][rollouts]
    valid = np.arange(data["t"].shape[0])[None] < L[:, None]
    x = np.concatenate([data[k][rollouts] for k in ("p", "v", "q", "omega")], axis=-1)
    return x[valid], data["d_true"][rollouts][valid]


def train_drag(cfg: DragConfig, data_path: str | Path, out: str | Path | None = None,
               progress: bool = True) -> dict:
    """Train the drag model ``x (13,) -> d (3,)`` on ``data_path`` and (when ``out``) write
    the artifact; returns ``{"meta": ..., "seconds": ...}``."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    data = load_dataset(data_path)
    perm = rng.permutation(data.rollouts)
    n_val = max(1, int(round(cfg.val_fraction * data.rollouts)))
    x_tr, y_tr = _samples(data, np.sort(perm[n_val:]))
    x_va, y_va = _samples(data, np.sort(perm[:n_val]))
    std = x_tr.std(axis=0)
    net = MLP([13, *cfg.hidden, 3], x_tr.mean(axis=0), np.where(std > 1e-6, std, 1.0),
              "linear")
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    xt, yt = torch.from_numpy(x_tr), torch.from_numpy(y_tr)
    xv, yv = torch.from_numpy(x_va), torch.from_numpy(y_va)
    best, best_state, bad = np.inf, None, 0
    from tqdm import tqdm

    t0 = time.perf_counter()
    for _ in tqdm(range(cfg.epochs), desc="train drag", disable=not progress, leave=False):
        order = torch.from_numpy(rng.permutation(len(xt)))
        for i in range(0, len(xt), cfg.batch_size):
            idx = order[i:i + cfg.batch_size]
            loss = ((net(xt[idx]) - yt[idx]) ** 2).mean() + cfg.penalty * net.penalty("l2")
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            val = float(((net(xv) - yv) ** 2).mean())
        if val < best:
            best, bad = val, 0
            best_state = {k: v.clone() for k, v in net.state_dict().items()}
        else:
            bad += 1
            if bad >= cfg.patience:
                break
    seconds = time.perf_counter() - t0
    if best_state is not None:
        net.load_state_dict(best_state)
    weights = net.weights()
    fn = rep.build_drag_model(weights)
    with torch.no_grad():
        a = net(xv[:1000]).numpy()
    diff = float(np.max(np.abs(a - np.asarray(fn.map(len(a))(x_va[:1000].T)).T)))
    if diff > 1e-9:
        raise MetacalError(f"drag export check failed: CasADi differs from torch by {diff:.2e}")
    zero_mse = float(np.mean(y_va ** 2))
    meta = {"kind": "drag_model", "input": "x = [p, v, q, omega] (13,) measured state",
            "output": "d (3,) m/s^2 world",
            "architecture": {"layers": [13, *cfg.hidden, 3], "activation": "tanh",
                             "output_activation": "linear"},
            "normalization": "(x - x_mean) / x_std (weights.npz), baked in",
            "training": {**dataclasses.asdict(cfg), "seconds": seconds},
            "data": {"path": str(data_path), "sha256": rep.file_sha256(data_path)},
            "metrics": {"val_mse": best, "zero_mse": zero_mse},
            "export_check": {"max_abs_diff": diff}}
    if out is not None:
        rep.save_artifact(Path(out), weights, meta)
    return {"meta": meta, "net": net, "seconds": seconds}
