"""The learned representation ``phi_t(z)`` and the learned drag model as CasADi Functions.

Representation (paper eq. 7; docs/formats.md). A window of ``M + 1`` samples of the
selected measured signals (default: velocity), flat, *time-major, newest last*
(:mod:`metacal.symbolic.window`)::

    z_k = [s_{k-M}, ..., s_{k-1}, s_k],    s_k = [signal_1(t_k), signal_2(t_k), ...]

(``z`` has ``n_z = signal_dim (M + 1)`` entries, raw SI units). The encoder is an MLP with
the input normalization baked in::

    h_0 = (z - z_mean) / z_std,    h_{i+1} = tanh(W_i h_i + b_i),    phi = h_L  (k,)

and the disturbance model is ``d = Phi(z) theta`` with the block-diagonal regressor::

    Phi(z) = blockdiag(phi^T, phi^T, phi^T)   (3, 3k)
    theta  = [theta_x (k), theta_y (k), theta_z (k)]   (axis-major: theta[0:k] -> d_x,
                                                         theta[k:2k] -> d_y, theta[2k:3k] -> d_z)

Signals are named like the flight log (docs/formats.md): ``p`` (3, m, world), ``v``
(3, m/s, world), ``q`` (4, wxyz), ``omega`` (3, rad/s, body), ``accel`` (3, m/s^2, body
specific force), ``thrust_acc`` (3, m/s^2, world: ``(T_{k-1}/m) R_k e3``, the nominal thrust
acceleration of the input applied over the last interval, :func:`metacal.symbolic.dmeas.
thrust_acceleration` -- it lets the representation express mass and thrust errors),
``d_meas_prev`` (3, m/s^2 world: the previous sample's raw disturbance measurement
``d_meas_{k-1}`` of the sensing track, :meth:`metacal.symbolic.builder.Builder.raw_d_meas`;
on the velocity track zero at the first sample, and after a gap the measurement held over it
(:meth:`~metacal.symbolic.builder.Builder.held_d_meas`: the whole window restarts from it, as
it does from the IMU track's own measurement) -- strictly past measurements, so a basis of
them is a predictor of ``d_k`` and the online fit to ``d_meas_k`` is not a pass-through).

Physics features (``physics`` in the architecture, ``p_mean``/``p_std`` in ``weights.npz``):
the rotor-plane velocity, its product with the thrust and the thrust of the newest sample
(:mod:`metacal.symbolic.physics_features`), after the linear block and before the constant.

With ``constant_feature`` (``meta.json`` architecture) the basis is ``[MLP(z); 1]``: the last
feature is the constant 1, so the base learner can always represent a constant force.

Per-axis encoder (``per_axis`` in the architecture; only signals with one component per world
axis: :data:`PER_AXIS_SIGNALS`). One MLP ``psi`` (weights shared by the axes) sees the window
of one axis at a time, ``z^a = [s^a_{k-M}, ..., s^a_k]`` (the axis-``a`` components of every
signal, normalized with the full window's ``x_mean``/``x_std``), and the basis is::

    phi = [psi(z^x); psi(z^y); psi(z^z); (1)]    (k = 3 k_axis (+ 1))

so one learned filter serves the three axes (three times the data per weight) while theta,
still fitted per axis over all k features, can weight them per axis.

Linear block (``linear`` in the architecture, ``L0`` (n_lin, n_in) in ``weights.npz``):
``n_lin`` features linear in the normalized window, after the network's and before the
constant, ``[...; L0 h^x; L0 h^y; L0 h^z]`` per axis (``[...; L0 h]`` shared). Unlike the
tanh features they grow with the signals, so ``Phi theta`` extrapolates beyond the range of
the training data (a learned causal linear filter of the window). With ``centered`` the
network (not the linear block) sees the window minus its time mean per signal component:
the tanh features see the window's shape, its level enters only linearly.

Prior ``theta0`` (optional array of ``weights.npz``, (3k,) axis-major like theta; zero when
absent): the base learner and the online laws regularize toward it instead of toward 0
(ridge ``argmin ||Phi theta - d||^2 + lam ||theta - theta0||^2``; the adaptive laws start at
it and their leakage pulls toward it). A learned prior makes the representation a useful
predictor before any adaptation, which the adaptation then corrects.

Learned drag model (the ``vanilla-nn`` baseline): ``drag_model(x (13,)) -> d (3,)``, an MLP with
tanh hidden layers and a linear output, input normalization baked in, d in m/s^2 world.

Artifacts (docs/formats.md): a directory with ``weights.npz`` (``W0, b0, W1, b1, ...``,
``x_mean``, ``x_std``) and ``meta.json``. The weights are the only source of truth: loading
checks the SHA-256 of ``weights.npz`` against ``meta.json`` *before* parsing it (numeric arrays
only, ``allow_pickle=False``), validates ``meta.json`` (format, version, kind, field types,
shapes) and rebuilds the CasADi Function from the weights. No serialized CasADi file is ever
read from a model directory (a ``.casadi`` file can reference and load external shared
libraries), and none is written; ``.casadi`` files of older artifacts are ignored. Any
mismatch is a one-line :class:`~metacal.MetacalError`. To use the Function elsewhere, save
it from the loaded object (``load_representation(dir).phi.save(...)``).

Everything here depends on casadi and numpy only (no torch).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from metacal import MetacalError, __version__
from metacal.io import atomic_dir, read_npz, save_json
from metacal.symbolic import physics_features as pf
from metacal.symbolic.types import Expr

ARTIFACT_FORMAT = "metacal-model"
ARTIFACT_VERSION = 1
SIGNALS: dict[str, int] = {"p": 3, "v": 3, "q": 4, "omega": 3, "accel": 3, "thrust_acc": 3,
                           "d_meas_prev": 3}
WINDOW_CONVENTION = "time-major, newest last: z_k = [s_{k-M}, ..., s_k] (metacal.symbolic.window)"
THETA_ORDER = "axis-major: theta[0:k] -> d_x, theta[k:2k] -> d_y, theta[2k:3k] -> d_z"
ACTIVATIONS = ("tanh", "linear")
PER_AXIS_SIGNALS = ("p", "v", "thrust_acc", "d_meas_prev")
"""Signals with one component per world axis (ENU), usable by the per-axis encoder."""


def theta_matrix(theta: np.ndarray, k: int) -> np.ndarray:
    """An axis-major theta (3k,) (:data:`THETA_ORDER`) as the (k, 3) matrix ``Theta`` whose
    column ``a`` is ``theta_a`` (``d = phi^T Theta``)."""
    return np.asarray(theta, dtype=float).reshape(3, k).T


def theta_vector(Theta: np.ndarray) -> np.ndarray:
    """Matrices ``Theta`` (..., k, 3) as axis-major vectors (..., 3k) (:data:`THETA_ORDER`):
    the inverse of :func:`theta_matrix`."""
    Theta = np.asarray(Theta, dtype=float)
    return np.swapaxes(Theta, -1, -2).reshape(Theta.shape[:-2] + (-1,))


def axis_indices(signals: Sequence[str], history: int) -> list[list[int]]:
    """Indices into the flat window ``z`` of each axis' sub-window ``z^a`` (module docstring),
    time-major newest last like ``z``: three lists of ``len(signals) (M + 1)`` indices."""
    bad = [s for s in signals if s not in PER_AXIS_SIGNALS]
    if bad or not signals:
        raise MetacalError(f"the per-axis encoder takes only per-axis world signals "
                           f"({', '.join(PER_AXIS_SIGNALS)}), got {list(signals)}")
    n_s = signal_dim(signals)
    return [[j * n_s + 3 * i + a for j in range(history + 1) for i in range(len(signals))]
            for a in range(3)]


def shipped_model_dir(name: str) -> Path:
    """The folder of a trained model shipped as package data (``metacal/models/<name>``:
    ``default``, ``imu``, ``drag``), found with :mod:`importlib.resources`."""
    return Path(str(resources.files("metacal").joinpath("models", name)))


def default_model_dir() -> Path:
    """The shipped default representation (package data ``metacal/models/default``)."""
    return shipped_model_dir("default")


def default_drag_dir() -> Path:
    """The shipped default drag model (package data ``metacal/models/drag``)."""
    return shipped_model_dir("drag")


def signal_offset(signals: Sequence[str], name: str) -> int:
    """Where signal ``name`` starts inside one window sample of ``signals``."""
    i = list(signals).index(name)
    return signal_dim(signals[:i]) if i else 0


def physics_at(signals: Sequence[str], history: int) -> tuple[list[int], list[int]]:
    """Window indices of the newest ``v`` and ``thrust_acc`` (the physics features' inputs)."""
    missing = [s for s in ("v", "thrust_acc") if s not in signals]
    if missing:
        raise MetacalError(f"physics features need the signals v and thrust_acc in the "
                           f"window, missing {', '.join(missing)}")
    base = history * signal_dim(signals)
    return tuple([base + signal_offset(signals, s) + i for i in range(3)]
                 for s in ("v", "thrust_acc"))


def signal_dim(signals: Sequence[str]) -> int:
    """Entries per sample of the per-sample signals ``signals`` (names of :data:`SIGNALS`)."""
    unknown = [s for s in signals if s not in SIGNALS]
    if unknown or not signals:
        raise MetacalError(f"unknown or empty input signals {list(signals)}; "
                           f"choose from {', '.join(SIGNALS)}")
    return sum(SIGNALS[s] for s in signals)


def n_layers(weights: dict) -> int:
    """Number of dense layers ``W0, W1, ...`` in a weights mapping."""
    n = 0
    while f"W{n}" in weights:
        n += 1
    return n


def _mlp(h: ca.MX, weights: dict, hidden_act: str, output_act: str) -> ca.MX:
    L = n_layers(weights)
    for i in range(L):
        h = ca.mtimes(ca.DM(weights[f"W{i}"]), h) + ca.DM(weights[f"b{i}"])
        act = hidden_act if i < L - 1 else output_act
        if act == "tanh":
            h = ca.tanh(h)
    return h


def check_weights(weights: dict, n_in: int, n_out: int, n_norm: int | None = None
                  ) -> list[int]:
    """Validate an MLP weight dict; returns the layer sizes ``[n_in, h_1, ..., n_out]``.
    ``n_norm``: length of ``x_mean``/``x_std`` when it differs from ``n_in`` (per-axis)."""
    L = n_layers(weights)
    if L < 1:
        raise MetacalError("weights contain no layers (W0, b0, ...)")
    sizes = [n_in]
    for i in range(L):
        W, b = np.asarray(weights[f"W{i}"]), np.asarray(weights.get(f"b{i}", np.zeros(0)))
        if W.ndim != 2 or W.shape[1] != sizes[-1] or b.shape != (W.shape[0],):
            raise MetacalError(f"layer {i}: W{i} {W.shape} / b{i} {b.shape} do not chain "
                               f"from {sizes[-1]} inputs")
        sizes.append(W.shape[0])
    if sizes[-1] != n_out:
        raise MetacalError(f"network outputs {sizes[-1]} values, expected {n_out}")
    n_norm = n_in if n_norm is None else n_norm
    for key in ("x_mean", "x_std"):
        if np.asarray(weights.get(key, np.zeros(0))).shape != (n_norm,):
            raise MetacalError(f"{key} must have shape ({n_norm},)")
    if np.any(np.asarray(weights["x_std"]) <= 0):
        raise MetacalError("x_std must be positive")
    for key, arr in weights.items():
        if not np.all(np.isfinite(arr)):
            raise MetacalError(f"weights {key} are not finite")
    return sizes


def _centered(h: ca.MX, length: int) -> ca.MX:
    """A flat time-major window (n length,) minus its time mean per component."""
    H = ca.reshape(h, h.shape[0] // length, length)          # column j: sample j
    return ca.reshape(H - ca.repmat(ca.sum2(H) / length, 1, length), h.shape[0], 1)


def build_phi(weights: dict, *, activation: str = "tanh", output_activation: str = "tanh",
              constant_feature: bool = False, axes: list[list[int]] | None = None,
              center: int = 0, physics: Sequence[str] = (),
              physics_at: tuple[list[int], list[int]] | None = None,
              name: str = "phi") -> ca.Function:
    """``phi(z (n_z,)) -> phi (k,)`` from the weights (module docstring); ``z`` raw, unnormalized.
    With ``constant_feature`` the network's outputs are followed by a constant 1; with
    ``axes`` (:func:`axis_indices`) the network is the per-axis encoder ``psi``; an ``L0``
    in the weights adds the linear block; ``center`` (M + 1, or 0) centers the network's
    windows (module docstring); ``physics`` (groups of :mod:`metacal.symbolic.physics_features`,
    with ``physics_at`` the window indices of the newest ``v`` and ``thrust_acc`` and
    ``p_mean``/``p_std`` in the weights) adds the physics features after the linear block."""
    n_z = np.asarray(weights["x_mean"]).shape[0]
    k = np.asarray(weights[f"W{n_layers(weights) - 1}"]).shape[0]
    z = ca.MX.sym("z", n_z)
    h = (z - ca.DM(weights["x_mean"])) / ca.DM(weights["x_std"])
    L0 = weights.get("L0")
    def net(x: ca.MX) -> ca.MX:
        return _mlp(_centered(x, center) if center else x, weights, activation,
                    output_activation)

    if axes is None:
        check_weights(weights, n_z, k)
        out = net(h)
        lin = [] if L0 is None else [ca.mtimes(ca.DM(L0), h)]
    else:
        check_weights(weights, len(axes[0]), k, n_norm=n_z)
        out = ca.vertcat(*[net(h[idx]) for idx in axes])
        lin = [] if L0 is None else [ca.mtimes(ca.DM(L0), h[idx]) for idx in axes]
    out = ca.vertcat(out, *lin)
    if physics:
        raw = pf.physics_raw(z[physics_at[0]], z[physics_at[1]], physics)
        out = ca.vertcat(out, (raw - ca.DM(weights["p_mean"])) / ca.DM(weights["p_std"]))
    if constant_feature:
        out = ca.vertcat(out, 1)
    return ca.Function(name, [z], [out], ["z"], ["phi"])


def build_drag_model(weights: dict, name: str = "drag_model") -> ca.Function:
    """``drag_model(x (13,)) -> d (3,)``: tanh hidden layers, linear output, m/s^2 world."""
    check_weights(weights, 13, 3)
    x = ca.MX.sym("x", 13)
    h = (x - ca.DM(weights["x_mean"])) / ca.DM(weights["x_std"])
    return ca.Function(name, [x], [_mlp(h, weights, "tanh", "linear")], ["x"], ["d"])


def blockdiag_phi(phi: Expr) -> Expr:
    """``blockdiag(phi^T, phi^T, phi^T)``: casadi (k,) -> (3, 3k); numpy (..., k) -> (..., 3, 3k).
    """
    if isinstance(phi, ca.SX | ca.MX | ca.DM):
        row = ca.reshape(phi, 1, phi.numel())
        return ca.diagcat(row, row, row)
    phi = np.asarray(phi, dtype=float)
    k = phi.shape[-1]
    out = np.zeros(phi.shape[:-1] + (3, 3 * k))
    for i in range(3):
        out[..., i, i * k:(i + 1) * k] = phi
    return out


@dataclass(frozen=True)
class Representation:
    """A loaded representation (module docstring).

    phi: ``casadi.Function`` ``phi(z (n_z,)) -> phi (k,)`` on the raw window;
    history: M (the window holds M + 1 samples); signals: names of the per-sample signals in
    order; signal_dim: entries per sample; k: basis size; ``n_theta = 3 k``; theta0: the prior
    (3k,) axis-major (zeros when the artifact has none); per_axis: the per-axis encoder.
    """

    phi: ca.Function
    history: int
    signals: tuple
    signal_dim: int
    k: int
    meta: dict = field(default_factory=dict, compare=False, repr=False)
    theta0: np.ndarray | None = field(default=None, compare=False, repr=False)
    per_axis: bool = False

    @property
    def prior(self) -> np.ndarray:
        """The prior ``theta0`` (3k,), axis-major; zeros when the artifact has none."""
        return np.zeros(3 * self.k) if self.theta0 is None else np.asarray(self.theta0, float)

    @property
    def raw_velocity_labels(self) -> bool:
        """True when the base learner was trained on the velocity track's raw velocity
        differences (``meta.json`` ``support_labels.track == "velocity"``): the online laws
        then fit the raw measurement too (:mod:`metacal.symbolic.observers`). False for a
        model trained on the IMU track, on a mix of tracks, or that does not say."""
        labels = self.meta.get("support_labels")
        return isinstance(labels, dict) and labels.get("track") == "velocity"

    @property
    def n_theta(self) -> int:
        """Number of adapted parameters ``3 k``."""
        return 3 * self.k

    @property
    def window_length(self) -> int:
        """Samples in the window, ``M + 1``."""
        return self.history + 1

    @property
    def n_z(self) -> int:
        """Entries of the flat window ``z``: ``signal_dim (M + 1)``."""
        return self.signal_dim * (self.history + 1)

    def sample(self, meas: Mapping | object) -> Expr:
        """The per-sample signal vector ``s`` of one time step, ``(..., signal_dim)``.

        ``meas``: a mapping or an object with attributes named like the flight log
        (``p``, ``v``, ``q``, ``omega``, ``accel``), numpy arrays with components on the last
        axis (e.g. ``(B, 3)`` or ``(T, 3)``), or CasADi column vectors (returns a column)."""
        parts = []
        for name in self.signals:
            val = meas.get(name) if isinstance(meas, dict) else getattr(meas, name, None)
            if val is None:
                raise MetacalError(f"representation needs signal {name!r}, which is missing")
            parts.append(val)
        if any(isinstance(p, ca.SX | ca.MX | ca.DM) for p in parts):
            return ca.vertcat(*parts)
        parts = [np.asarray(p, dtype=float) for p in parts]
        for name, p in zip(self.signals, parts):
            if p.shape[-1] != SIGNALS[name]:
                raise MetacalError(f"signal {name!r} must have {SIGNALS[name]} components, "
                                   f"got shape {p.shape}")
        lead = np.broadcast_shapes(*[p.shape[:-1] for p in parts])
        return np.concatenate([np.broadcast_to(p, lead + p.shape[-1:]) for p in parts], axis=-1)

    def features(self, z: np.ndarray) -> np.ndarray:
        """``phi`` of a batch of windows: numpy ``(..., n_z)`` -> ``(..., k)``."""
        z = np.asarray(z, dtype=float)
        if z.shape[-1] != self.n_z:
            raise MetacalError(f"window must have {self.n_z} entries, got shape {z.shape}")
        flat = z.reshape(-1, self.n_z)
        if flat.shape[0] == 0:
            return np.zeros(z.shape[:-1] + (self.k,))
        out = np.asarray(self.phi.map(flat.shape[0])(flat.T)).T
        return out.reshape(z.shape[:-1] + (self.k,))

    def Phi(self, z: Expr) -> Expr:
        """The regressor ``blockdiag(phi^T, phi^T, phi^T)``: casadi ``z (n_z,)`` -> ``(3, 3k)``;
        numpy ``(..., n_z)`` -> ``(..., 3, 3k)``."""
        if isinstance(z, ca.SX | ca.MX | ca.DM):
            return blockdiag_phi(self.phi(z))
        return blockdiag_phi(self.features(z))

    def predict(self, z: Expr, theta: Expr) -> Expr:
        """``d = Phi(z) theta`` (m/s^2 world): casadi, or numpy ``(..., n_z)``, ``(..., 3k)``."""
        if isinstance(z, ca.SX | ca.MX | ca.DM) or isinstance(theta, ca.SX | ca.MX | ca.DM):
            return ca.mtimes(self.Phi(z), theta)
        phi = self.features(z)
        theta = np.asarray(theta, dtype=float)
        return np.einsum("...k,...ik->...i", phi, theta.reshape(theta.shape[:-1] + (3, self.k)))


# ---------------------------------------------------------------------------------------- I/O

def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


MAX_FILE_BYTES = 64 << 20      # refuse larger meta.json / weights.npz (a model is < 1 MB)
MAX_PARAMETERS = 10_000_000
ARTIFACT_FILES = ("weights.npz", "meta.json")
STALE_EXPORTS = ("phi.casadi", "drag_model.casadi")   # removed on save, never read
MODEL_GAINS = "gains"
"""The folder of a model directory holding gains tuned for it (``gains/<track>/<method>.toml``,
:func:`carried_gains`); dropped when the model is retrained."""


def carried_gains(model_dir: str | Path | None, method: str, track: str) -> Path | None:
    """The gains file the model directory ``model_dir`` (default: the shipped default model)
    carries for estimator ``method`` on ``track`` (``gains/<track>/<method>.toml``, tuned for
    that model; docs/formats.md), or None when it carries none."""
    path = Path(model_dir or default_model_dir()) / MODEL_GAINS / track / f"{method}.toml"
    return path if path.is_file() else None


def save_artifact(out: str | Path, weights: dict, meta: dict) -> None:
    """Write the artifact directory ``out``: ``weights.npz`` and ``meta.json`` (with the
    weights' SHA-256). The complete directory is built beside ``out`` and swapped in
    atomically (:func:`metacal.io.atomic_dir`): a failed or killed run leaves an existing
    model directory untouched. Other files already in ``out`` (e.g. ``checkpoint.pt``) are
    kept; stale ``.casadi`` exports and the gains tuned for the old weights
    (:data:`MODEL_GAINS`) are dropped. The loaders rebuild the CasADi Functions
    from the weights."""
    with atomic_dir(out, drop=(*STALE_EXPORTS, MODEL_GAINS)) as tmp:
        np.savez(tmp / "weights.npz", **{k: np.asarray(v, dtype=float) for k, v in weights.items()})
        digest = file_sha256(tmp / "weights.npz")
        meta = {"format": ARTIFACT_FORMAT, "version": ARTIFACT_VERSION,
                "metacal_version": __version__, **meta, "weights_sha256": digest}
        save_json(tmp / "meta.json", meta)


def _int_field(meta: dict, key: str, where: str, minimum: int) -> int:
    val = meta.get(key)
    if isinstance(val, bool) or not isinstance(val, int) or val < minimum or val > 10_000:
        raise MetacalError(f"{where}: '{key}' must be an integer in [{minimum}, 10000], "
                           f"got {val!r}")
    return val


def _read_artifact(path: str | Path, kind: str):
    """Validated ``(path, meta, weights)`` of an artifact directory (module docstring)."""
    path = Path(path)
    if not path.is_dir():
        raise MetacalError(f"model directory not found: {path}")
    meta_path, w_path = path / "meta.json", path / "weights.npz"
    for p in (meta_path, w_path):
        if not p.is_file():
            raise MetacalError(f"{path}: incomplete model artifact (no {p.name})")
        if p.stat().st_size > MAX_FILE_BYTES:
            raise MetacalError(f"{p}: larger than {MAX_FILE_BYTES >> 20} MB, not a model file")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
        raise MetacalError(f"{meta_path}: not valid JSON") from None
    if not isinstance(meta, dict) or meta.get("format") != ARTIFACT_FORMAT:
        raise MetacalError(f"{meta_path}: not a metacal model (format != {ARTIFACT_FORMAT!r})")
    if meta.get("version") != ARTIFACT_VERSION:
        raise MetacalError(f"{meta_path}: model version {meta.get('version')!r} unsupported "
                           f"(expected {ARTIFACT_VERSION})")
    if meta.get("kind") != kind:
        raise MetacalError(f"{path}: model kind {meta.get('kind')!r}, expected {kind!r}")
    digest = meta.get("weights_sha256")
    if not isinstance(digest, str) or digest != file_sha256(w_path):
        raise MetacalError(f"{w_path}: does not match meta.json (corrupt or from another run)")
    arch = meta.get("architecture")
    if not isinstance(arch, dict):
        raise MetacalError(f"{meta_path}: 'architecture' must be a table")
    for key in ("activation", "output_activation"):
        if arch.get(key) not in ACTIVATIONS:
            raise MetacalError(f"{meta_path}: architecture {key} must be one of {ACTIVATIONS}, "
                               f"got {arch.get(key)!r}")
    layers = arch.get("layers")
    if layers is not None and (not isinstance(layers, list) or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in layers)):
        raise MetacalError(f"{meta_path}: architecture layers must be a list of positive "
                           f"integers, got {layers!r}")
    if not isinstance(arch.get("constant_feature", False), bool):
        raise MetacalError(f"{meta_path}: architecture constant_feature must be true or false")
    # sizes checked from the headers before anything is decompressed (metacal.readers)
    arrays = read_npz(w_path, "model weights", max_bytes=8 * MAX_PARAMETERS)
    unknown = [n for n in arrays if not (n in ("x_mean", "x_std", "theta0", "L0", "p_mean",
                                               "p_std")
                                         or (n[:1] in "Wb" and n[1:].isdigit()))]
    if unknown:
        raise MetacalError(f"{w_path}: unexpected array(s) {unknown[:3]}")
    weights = {}
    for k, arr in arrays.items():
        if arr.dtype.kind not in "fiu" or arr.size > MAX_PARAMETERS:
            raise MetacalError(f"{w_path}: array {k!r} must be real numbers "
                               f"(dtype {arr.dtype}, {arr.size} entries)")
        weights[k] = np.asarray(arr, dtype=float)
    return path, meta, weights


def load_representation(path: str | Path) -> Representation:
    """Load and validate a representation artifact directory (module docstring)."""
    path, meta, weights = _read_artifact(path, "phi")
    where = f"{path}/meta.json"
    signals = meta.get("signals")
    if (not isinstance(signals, list) or not all(isinstance(s, str) for s in signals)
            or len(set(signals)) != len(signals)):
        raise MetacalError(f"{where}: 'signals' must be a list of distinct names, got {signals!r}")
    signals = tuple(signals)
    history, k = _int_field(meta, "history", where, 0), _int_field(meta, "k", where, 1)
    arch = meta["architecture"]
    act, out_act = arch["activation"], arch["output_activation"]
    n_s = signal_dim(signals)
    if meta.get("signal_dim", n_s) != n_s:
        raise MetacalError(f"{path}/meta.json: signal_dim does not match signals {signals}")
    n_z = n_s * (history + 1)
    constant = bool(arch.get("constant_feature", False))
    per_axis = arch.get("per_axis", False)
    if not isinstance(per_axis, bool):
        raise MetacalError(f"{where}: architecture per_axis must be true or false")
    theta0 = weights.pop("theta0", None)
    if theta0 is not None and (theta0.shape != (3 * k,) or not np.all(np.isfinite(theta0))):
        raise MetacalError(f"{path}: theta0 must be {3 * k} finite numbers, got shape "
                           f"{theta0.shape}")
    n_lin = arch.get("linear", 0)
    if isinstance(n_lin, bool) or not isinstance(n_lin, int) or n_lin < 0:
        raise MetacalError(f"{where}: architecture linear must be an integer >= 0")
    L0 = weights.pop("L0", None)
    centered = arch.get("centered", False)
    if not isinstance(centered, bool):
        raise MetacalError(f"{where}: architecture centered must be true or false")
    physics = arch.get("physics", [])
    if not isinstance(physics, list) or not all(isinstance(g, str) for g in physics):
        raise MetacalError(f"{where}: architecture physics must be a list of group names")
    p_stats = [weights.pop(key, None) for key in ("p_mean", "p_std")]
    axes, at = None, None
    try:
        physics = pf.check_groups(physics)
        n_phys = pf.n_physics(physics)
        if physics:
            at = physics_at(signals, history)
            if any(p is None or p.shape != (n_phys,) or not np.all(np.isfinite(p))
                   for p in p_stats) or np.any(p_stats[1] <= 0):
                raise MetacalError(f"physics features need p_mean and p_std of {n_phys} "
                                   "finite numbers (p_std > 0)")
            weights["p_mean"], weights["p_std"] = p_stats
        elif any(p is not None for p in p_stats):
            raise MetacalError("p_mean/p_std without physics features")
        n_net = k - constant - n_phys
        if per_axis:
            axes = axis_indices(signals, history)
            if n_net % 3 or n_net < 3:
                raise MetacalError(f"per-axis basis size k - constant - physics = {n_net} is "
                                   "not a positive multiple of 3")
            sizes = check_weights(weights, len(axes[0]), n_net // 3 - n_lin, n_norm=n_z)
        else:
            sizes = check_weights(weights, n_z, n_net - n_lin)
        if (L0 is None) != (n_lin == 0) or (L0 is not None and L0.shape != (n_lin, sizes[0])):
            raise MetacalError(f"linear block L0 must have shape ({n_lin}, {sizes[0]})")
        if L0 is not None:
            weights["L0"] = L0
    except MetacalError as exc:
        raise MetacalError(f"{path}: weights do not match meta.json ({exc})") from None
    if list(arch.get("layers", sizes)) != sizes:
        raise MetacalError(f"{path}: layer sizes {sizes} differ from meta.json {arch['layers']}")
    fn = build_phi(weights, activation=act, output_activation=out_act,
                   constant_feature=constant, axes=axes, center=(history + 1) * centered,
                   physics=physics, physics_at=at)
    return Representation(fn, history, signals, n_s, k, meta, theta0, per_axis)


def load_drag_model(path: str | Path) -> ca.Function:
    """Load and validate a drag-model artifact: ``drag_model(x (13,)) -> d (3,)``."""
    path, meta, weights = _read_artifact(path, "drag_model")
    try:
        check_weights(weights, 13, 3)
    except MetacalError as exc:
        raise MetacalError(f"{path}: weights do not match a drag model ({exc})") from None
    if meta["architecture"]["output_activation"] != "linear":
        raise MetacalError(f"{path}/meta.json: a drag model has a linear output layer")
    return build_drag_model(weights)
