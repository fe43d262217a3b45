"""Meta-learning of the representation (paper Algorithm 1) and its export (docs/formats.md).

Per mini-batch of segments (:mod:`metacal.training.dataset`): encode the windows, solve the
ridge base learner on the support (measured labels), predict the query (true labels), and take
an Adam step on ``outer_loss + penalty * sum_W ||W||`` (L1 data term and L1 weight penalty as
the paper states; MSE / squared-L2 as options). Seeded (torch and numpy), tqdm progress,
a checkpoint after every epoch (``checkpoint.pt``, resumable), early stopping on the
validation query MSE (the best epoch's weights are exported).

Validation: ``--val FILE``, else a seeded 10 % of the training rollouts. The artifact
(:func:`metacal.symbolic.representation.save_artifact`) records architecture, signals,
window convention, normalization, the training config, the SHA-256 of the data, the
validation metrics beside the trivial predictors and the export check (CasADi vs torch).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from metacal import MetacalError
from metacal.formats.dataset import Dataset, load_dataset
from metacal.io import atomic_path
from metacal.symbolic import physics_features as pf
from metacal.symbolic import representation as rep
from metacal.training import dataset as ds
from metacal.training.meta import MLP, meta_predict, outer_loss, physics_raw

LOSSES = ("l1", "mse")


@dataclass(frozen=True)
class TrainConfig:
    """Meta-training configuration (``metacal train``; defaults are the paper's set-up)."""

    signals: tuple = ("v",)
    history: int = 3             # M
    support: int = 10            # N
    horizon: int = 0             # H
    stride: int = 2              # between training segment starts, steps
    hidden: tuple = (32,)
    k: int = 3                   # basis size (including the constant feature, if any)
    constant_feature: bool = False
    per_axis: bool = False       # one encoder shared by the axes (representation docstring)
    linear: int = 0              # linear-block features (per axis with per_axis), within k
    centered: bool = False       # the network sees the window minus its time mean
    physics: tuple = ()          # physics feature groups (symbolic/physics_features.py), within k
    offset: float = 0.0          # random constant offsets per training segment (see shift)
    prior: bool = False          # learn the prior theta0 the base learner pulls toward
    lam: float = 0.01            # ridge lambda of the base learner
    loss: str = "l1"
    penalty: float = 1e-5        # weight-penalty coefficient
    penalty_norm: str = "l1"
    lr: float = 1e-3
    epochs: int = 40
    batch_size: int = 256
    patience: int = 6            # epochs without validation improvement before stopping
    val_fraction: float = 0.1    # of the training rollouts, when no --val set is given
    seed: int = 0

    def __post_init__(self):
        rep.signal_dim(self.signals)
        ds.SegmentSpec(self.history, self.support, self.horizon, self.stride)
        if self.loss not in LOSSES or self.penalty_norm not in ("l1", "l2"):
            raise MetacalError(f"loss must be one of {LOSSES} and penalty_norm l1 or l2")
        if self.k < 1 or any(h < 1 for h in self.hidden) or self.epochs < 0:
            raise MetacalError("k and hidden sizes must be >= 1, epochs >= 0")
        if not (self.lam > 0 and self.lr > 0 and self.penalty >= 0 and self.batch_size >= 1):
            raise MetacalError("need lam > 0, lr > 0, penalty >= 0, batch_size >= 1")
        if not (0 <= self.offset < 1e3):
            raise MetacalError(f"offset must be in [0, 1000), got {self.offset}")
        if not 0 < self.val_fraction < 1:
            raise MetacalError("val_fraction must be in (0, 1)")
        n = self.k - self.constant_feature - pf.n_physics(self.physics)
        if self.physics:
            rep.physics_at(self.signals, self.history)
        if self.linear < 0:
            raise MetacalError(f"linear must be >= 0, got {self.linear}")
        if self.per_axis:
            rep.axis_indices(self.signals, self.history)
            if n < 3 or n % 3 or n // 3 <= self.linear:
                raise MetacalError(f"the per-axis encoder needs k{' - 1' * self.constant_feature}"
                                   + (f" - {pf.n_physics(self.physics)} (physics)"
                                      if self.physics else "")
                                   + " to be a positive multiple of 3 (features per axis) with "
                                   f"more than {self.linear} linear feature(s) per axis, "
                                   f"got k = {self.k}")
        elif n <= self.linear:
            raise MetacalError(f"k = {self.k} leaves no network feature beside {self.linear} "
                               "linear one(s)")

    @property
    def spec(self) -> ds.SegmentSpec:
        """The segment geometry (M, N, H, stride)."""
        return ds.SegmentSpec(self.history, self.support, self.horizon, self.stride)

    def to_dict(self) -> dict:
        """Plain mapping of the fields (for meta.json and checkpoints)."""
        return dataclasses.asdict(self)


@dataclass
class Segments:
    """Windows of every sample and the segment index of one dataset split."""

    Z: np.ndarray          # (B, T, n_z)
    d_meas: np.ndarray     # (B, T, 3)
    d_true: np.ndarray     # (B, T, 3)
    starts: np.ndarray     # (S, 2)

    def batch(self, idx: np.ndarray | slice, spec: ds.SegmentSpec
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Windows, support labels and query labels of segments ``idx``."""
        return ds.gather(self.Z, self.d_meas, self.d_true, self.starts[idx], spec)


def build_segments(data: Dataset, cfg: TrainConfig, rollouts: np.ndarray | None = None,
                   stride: int | None = None) -> Segments:
    """Segments of ``data`` (optionally only ``rollouts``), at ``stride`` (default cfg's)."""
    rollouts = np.arange(data.rollouts) if rollouts is None else np.asarray(rollouts)
    spec = dataclasses.replace(cfg.spec, stride=stride or cfg.stride)
    s = ds.signal_array({k: data[k][rollouts] for k in cfg.signals}, cfg.signals)
    Z = ds.windows(s, cfg.history)
    starts = ds.segment_starts(data["length"][rollouts], spec)
    return Segments(Z, data["d_meas"][rollouts], data["d_true"][rollouts], starts)


def normalization(seg: Segments, data: Dataset, cfg: TrainConfig, rollouts: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per signal component mean/std over valid samples, tiled over the window."""
    s = ds.signal_array({k: data[k][rollouts] for k in cfg.signals}, cfg.signals)
    L = data["length"][rollouts]
    valid = np.arange(s.shape[1])[None] < L[:, None]
    mean, std = s[valid].mean(axis=0), s[valid].std(axis=0)
    std = np.where(std > 1e-6, std, 1.0)
    return np.tile(mean, cfg.history + 1), np.tile(std, cfg.history + 1)


def physics_normalization(seg: Segments, data: Dataset, cfg: TrainConfig,
                          rollouts: np.ndarray, at: tuple | None
                          ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Mean/std of the physics features' raw values over the valid windows (None, None
    without physics features)."""
    if not cfg.physics:
        return None, None
    L = data["length"][rollouts]
    valid = np.arange(seg.Z.shape[1])[None] < L[:, None]
    with torch.no_grad():
        raw = physics_raw(torch.from_numpy(seg.Z[valid]), at, cfg.physics).numpy()
    std = raw.std(axis=0)
    return raw.mean(axis=0), np.where(std > 1e-6, std, 1.0)


def offset_shift(cfg: TrainConfig, scale: np.ndarray, rng: np.random.Generator,
                 z: np.ndarray, y_s: np.ndarray, y_q: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Training augmentation ``cfg.offset``: the same motion under an extra constant force.
    Since ``d_meas = v_dot - g - thrust_acc``, flying the same velocities under ``d + c``
    takes the thrust acceleration ``thrust_acc - c``: per segment and axis, ``c`` normal
    with standard deviation ``cfg.offset * scale`` (scale (3,): the training labels' RMS per
    axis) is added to the support and query labels and to every ``d_meas_prev`` sample of
    the windows and subtracted from every ``thrust_acc`` sample (``v`` is unchanged; other
    signals are left as they are). Unchanged when 0."""
    if cfg.offset == 0:
        return z, y_s, y_q
    c = rng.normal(size=(z.shape[0], 1, 3)) * cfg.offset * scale
    z = z.copy()
    n_s = rep.signal_dim(cfg.signals)
    for name, sign in (("d_meas_prev", 1.0), ("thrust_acc", -1.0)):
        if name in cfg.signals:
            at = rep.signal_offset(cfg.signals, name)
            for j in range(cfg.history + 1):
                z[..., j * n_s + at:j * n_s + at + 3] += sign * c
    return z, y_s + c, y_q + c


def evaluate_segments(predict_fn: Callable[[np.ndarray, np.ndarray], np.ndarray], seg: Segments,
                      spec: ds.SegmentSpec, batch: int = 4096) -> dict:
    """Query MSE of ``predict_fn(z, y_s) -> (S, H+1, 3)`` and of the trivial predictors."""
    sums = np.zeros(3)
    n = 0
    for i in range(0, seg.starts.shape[0], batch):
        z, y_s, y_q = seg.batch(slice(i, i + batch), spec)
        hold, mean = ds.trivial_predictions(y_s, spec.horizon)
        pred = predict_fn(z, y_s)
        for j, p in enumerate((pred, hold, mean)):
            sums[j] += np.sum((p - y_q) ** 2)
        n += y_q.size
    model, hold, mean = sums / n
    return {"model_mse": float(model), "hold_mse": float(hold), "mean_n_mse": float(mean),
            "segments": int(seg.starts.shape[0])}


def _torch_predictor(net: MLP, cfg: TrainConfig):
    def predict(z: np.ndarray, y_s: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return meta_predict(net, torch.from_numpy(z), torch.from_numpy(y_s), cfg.support,
                                cfg.lam).numpy()
    return predict


def _save_checkpoint(path: Path, state: dict) -> None:
    with atomic_path(path, ".pt") as tmp:
        torch.save(state, tmp)


CHECKPOINT_KEYS = {"config", "net", "opt", "state", "numpy_rng", "torch_rng"}


def load_checkpoint(path: Path, cfg: TrainConfig) -> dict:
    """Read and validate ``checkpoint.pt``: tensors and plain Python types only
    (``torch.load(weights_only=True)``: no code can run), with the expected structure and a
    training config equal to ``cfg`` except for the number of epochs."""
    import pickle

    try:
        saved = torch.load(path, weights_only=True, map_location="cpu")
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError, TypeError,
            AttributeError, ImportError, IndexError, KeyError, MemoryError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:120]
        raise MetacalError(f"{path}: not a valid metacal checkpoint (tensors and plain types "
                           f"only): {first}") from None
    if not isinstance(saved, dict) or set(saved) != CHECKPOINT_KEYS:
        raise MetacalError(f"{path}: not a metacal checkpoint (expected keys "
                           f"{sorted(CHECKPOINT_KEYS)})")
    st = saved["state"]
    ok = (isinstance(saved["config"], dict) and isinstance(saved["net"], dict)
          and isinstance(saved["opt"], dict) and isinstance(saved["numpy_rng"], dict)
          and isinstance(saved["torch_rng"], torch.Tensor)
          and saved["torch_rng"].dtype == torch.uint8
          and all(isinstance(v, torch.Tensor) for v in saved["net"].values())
          and isinstance(st, dict)
          and {"epoch", "best_val", "best_epoch", "bad", "history", "best_state"} <= set(st)
          and all(isinstance(st[k], int) and not isinstance(st[k], bool) and 0 <= st[k]
                  for k in ("epoch", "best_epoch", "bad"))
          and isinstance(st["best_val"], float) and isinstance(st["history"], list)
          and (st["best_state"] is None or isinstance(st["best_state"], dict)))
    if not ok:
        raise MetacalError(f"{path}: malformed checkpoint (wrong types or missing fields)")
    if st["epoch"] > cfg.epochs:
        raise MetacalError(f"{path}: checkpoint is at epoch {st['epoch']}, beyond --epochs "
                           f"{cfg.epochs}")
    same = {k: v for k, v in cfg.to_dict().items() if k != "epochs"}
    stored = {k: (tuple(v) if isinstance(v, list) else v)
              for k, v in saved["config"].items() if k != "epochs"}
    if stored != same:
        raise MetacalError(f"{path}: checkpoint was made with a different training config")
    return saved


def train(cfg: TrainConfig, data_path: str | Path, val_path: str | Path | None = None,
          out: str | Path | None = None, resume: bool = False, progress: bool = True,
          log: Callable[[str], None] = print) -> dict:
    """Train, export and (when ``out``) write the artifact; returns the result dict."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    data = load_dataset(data_path)
    if val_path is not None:
        val_data = load_dataset(val_path)
        train_roll, val_roll = np.arange(data.rollouts), np.arange(val_data.rollouts)
    else:
        if data.rollouts < 2:
            raise MetacalError("need at least 2 rollouts to split off a validation set")
        perm = rng.permutation(data.rollouts)
        n_val = max(1, int(round(cfg.val_fraction * data.rollouts)))
        val_data, val_roll, train_roll = data, np.sort(perm[:n_val]), np.sort(perm[n_val:])
    spec = cfg.spec
    tr_seg = build_segments(data, cfg, train_roll)
    va_seg = build_segments(val_data, cfg, val_roll, stride=max(cfg.stride, cfg.support))
    x_mean, x_std = normalization(tr_seg, data, cfg, train_roll)
    label_rms = np.sqrt(np.mean(tr_seg.d_true ** 2, axis=(0, 1)))
    n_z = rep.signal_dim(cfg.signals) * (cfg.history + 1)
    axes = rep.axis_indices(cfg.signals, cfg.history) if cfg.per_axis else None
    n_out = cfg.k - cfg.constant_feature - pf.n_physics(cfg.physics)
    at = rep.physics_at(cfg.signals, cfg.history) if cfg.physics else None
    p_mean, p_std = physics_normalization(tr_seg, data, cfg, train_roll, at)
    sizes = ([len(axes[0]), *cfg.hidden, n_out // 3 - cfg.linear] if axes
             else [n_z, *cfg.hidden, n_out - cfg.linear])

    def make_net() -> MLP:
        return MLP(sizes, x_mean, x_std, "tanh", constant_feature=cfg.constant_feature,
                   axes=axes, prior=cfg.prior, linear=cfg.linear,
                   center=(cfg.history + 1) * cfg.centered, physics=cfg.physics,
                   physics_at=at, p_mean=p_mean, p_std=p_std)

    net = make_net()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    state = {"epoch": 0, "best_val": np.inf, "best_epoch": 0, "bad": 0, "history": [],
             "best_state": None}
    out = Path(out) if out is not None else None
    ckpt = out / "checkpoint.pt" if out is not None else None
    if resume:
        if ckpt is None or not ckpt.is_file():
            raise MetacalError(f"--resume: no checkpoint {ckpt} to resume from "
                               f"(run without --resume to train from scratch)")
        saved = load_checkpoint(ckpt, cfg)
        try:
            net.load_state_dict(saved["net"])
            opt.load_state_dict(saved["opt"])
            rng.bit_generator.state = saved["numpy_rng"]
            torch.set_rng_state(saved["torch_rng"])
            if saved["state"]["best_state"] is not None:
                make_net().load_state_dict(saved["state"]["best_state"])
        except (RuntimeError, ValueError, KeyError, TypeError) as exc:
            raise MetacalError(f"{ckpt}: checkpoint does not fit this network "
                               f"({str(exc).splitlines()[0][:120]})") from None
        state = saved["state"]
        log(f"resuming from epoch {state['epoch']}")

    from tqdm import tqdm

    t0 = time.perf_counter()
    epochs = range(state["epoch"], cfg.epochs)
    bar = tqdm(epochs, desc="train", unit="epoch", disable=not progress, leave=False)
    S = tr_seg.starts.shape[0]
    for epoch in bar:
        if state["bad"] >= cfg.patience:
            break
        net.train()
        perm = rng.permutation(S)
        total = 0.0
        for i in range(0, S, cfg.batch_size):
            z, y_s, y_q = offset_shift(cfg, label_rms, rng,
                                       *tr_seg.batch(perm[i:i + cfg.batch_size], spec))
            pred = meta_predict(net, torch.from_numpy(z), torch.from_numpy(y_s), cfg.support,
                                cfg.lam)
            loss = outer_loss(pred, torch.from_numpy(y_q), cfg.loss)
            obj = loss + cfg.penalty * net.penalty(cfg.penalty_norm)
            opt.zero_grad()
            obj.backward()
            opt.step()
            total += float(loss.detach()) * len(z)
        net.eval()
        val = evaluate_segments(_torch_predictor(net, cfg), va_seg, spec)
        state["history"].append({"epoch": epoch + 1, "train_loss": total / S,
                                 "val_mse": val["model_mse"]})
        if val["model_mse"] < state["best_val"]:
            state.update(best_val=val["model_mse"], best_epoch=epoch + 1, bad=0,
                         best_state={k: v.clone() for k, v in net.state_dict().items()})
        else:
            state["bad"] += 1
        state["epoch"] = epoch + 1
        bar.set_postfix(loss=f"{total / S:.4f}", val=f"{val['model_mse']:.4f}",
                        hold=f"{val['hold_mse']:.4f}")
        if ckpt is not None:
            _save_checkpoint(ckpt, {"config": cfg.to_dict(), "net": net.state_dict(),
                                    "opt": opt.state_dict(), "state": state,
                                    "numpy_rng": rng.bit_generator.state,
                                    "torch_rng": torch.get_rng_state()})
    seconds = time.perf_counter() - t0
    if state["best_state"] is not None:
        net.load_state_dict(state["best_state"])
    net.eval()
    val = evaluate_segments(_torch_predictor(net, cfg), va_seg, spec)
    weights = net.weights()
    fn = rep.build_phi(weights, constant_feature=cfg.constant_feature, axes=axes,
                       center=(cfg.history + 1) * cfg.centered, physics=cfg.physics,
                       physics_at=at)
    check = _export_check(net, fn, va_seg, rng)
    meta = {
        "kind": "phi", "signals": list(cfg.signals), "signal_dim": rep.signal_dim(cfg.signals),
        "history": cfg.history, "k": cfg.k, "n_theta": 3 * cfg.k,
        "window": rep.WINDOW_CONVENTION, "theta_order": rep.THETA_ORDER,
        "architecture": {"layers": sizes, "activation": "tanh", "output_activation": "tanh",
                         "constant_feature": cfg.constant_feature, "per_axis": cfg.per_axis,
                         "linear": cfg.linear, "centered": cfg.centered,
                         "physics": list(pf.check_groups(cfg.physics))},
        "normalization": "phi sees (z - x_mean) / x_std (weights.npz), baked into phi",
        "support_labels": {"track": str(data["track"]),
                           "d_meas": "raw (unfiltered velocity difference on the velocity "
                                     "track, the accelerometer's on the imu track)"},
        "base_learner": {"type": "ridge", "lambda": float(torch.as_tensor(
                             net.base_lambda(cfg.lam)).detach()),
                         "support": cfg.support,
                         "horizon": cfg.horizon,
                         "toward": "theta0 (learned prior, weights.npz)" if cfg.prior else "0"},
        "training": {**cfg.to_dict(), "epochs_run": state["epoch"],
                     "best_epoch": state["best_epoch"], "seconds": seconds,
                     "history": state["history"]},
        "data": {"train": _data_info(data, data_path),
                 "val": _data_info(val_data, val_path) if val_path else "10 % split of train",
                 "val_rollouts": len(val_roll)},
        "metrics": {"val": val}, "export_check": check,
    }
    if out is not None:
        rep.save_artifact(out, weights, meta)
    return {"meta": meta, "net": net, "seconds": seconds}


def _data_info(data: Dataset, path: str | Path) -> dict:
    return {"path": str(path), "sha256": rep.file_sha256(path), "rollouts": data.rollouts,
            "preset": data.config.get("preset"), "seed": data.config.get("seed")}


def _export_check(net: MLP, fn: object, seg: Segments, rng: np.random.Generator,
                  n: int = 1000) -> dict:
    """CasADi phi vs the torch net on n windows of the validation data."""
    idx = rng.integers(0, seg.starts.shape[0], n)
    z = seg.Z[seg.starts[idx, 0], seg.starts[idx, 1]]
    with torch.no_grad():
        a = net(torch.from_numpy(z)).numpy()
    b = np.asarray(fn.map(n)(z.T)).T
    diff = float(np.max(np.abs(a - b)))
    if diff > 1e-9:
        raise MetacalError(f"export check failed: CasADi phi differs from torch by {diff:.2e}")
    return {"windows": n, "max_abs_diff": diff}
