"""Bounds of a trained feature network ``phi = net(z)`` for the adaptive-law certificate.

The representation artifact (:mod:`metacal.symbolic.representation`) is an MLP with tanh
hidden layers; :func:`network_bounds` gives a box on its outputs (interval propagation), a
Lipschitz constant (product of the layers' spectral norms) and from it a bound on the feature
rate, the assumptions ``phi_bar`` and ``phi_rate_bar`` of
:class:`metacal.symbolic.stability.AdaptiveAssumptions`. :func:`model_bounds` does it for a
whole trained basis (:mod:`metacal.symbolic.representation`): the per-axis blocks, the
constant and, inside an *envelope*, the linear block.

The linear block ``L0 h`` grows with the window, so it is bounded only where the window is:
with an envelope of ``S`` training standard deviations (every entry of the normalized window
``h = (z - x_mean) / x_std`` within ``[-S, S]``) a linear feature is at most
``S ||L0_i||_1``, and its Lipschitz constant is ``||L0||_2 / min(x_std)``. The network's and
the linear block's Jacobians stack, so the basis' constant is at most
``sqrt(lip_net^2 + lip_lin^2)`` (per axis the blocks see disjoint parts of the window and
the largest block's constant is the basis'). The certificate then holds while the flight stays
inside the envelope, which the report states.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from metacal import MetacalError

MAX_FEATURE_RATE = 1e12
"""Largest feature-rate bound (1/s) of a model that is certified: beyond it the LMI's numbers
are not representable (the bound of a network with weights scaled by 1e300 is infinite)."""


@dataclass(frozen=True)
class NetworkBounds:
    """Bounds of ``phi = net(z)``: ``phi_bar`` (k,) per feature, ``lipschitz`` (2-norm,
    d phi / d z), ``phi_rate_bar`` = ``lipschitz * input_rate`` (1/s)."""

    phi_bar: np.ndarray
    lipschitz: float
    phi_rate_bar: float

    @property
    def k(self) -> int:
        """Number of features."""
        return int(self.phi_bar.size)


def network_bounds(weights: Sequence[tuple[np.ndarray, np.ndarray]], input_rate: float,
                   output_activation: str = "tanh", input_scale: np.ndarray | float = 1.0,
                   ) -> NetworkBounds:
    """Bounds of an MLP ``y_{i+1} = tanh(W_i y_i + b_i)`` (last layer tanh or linear).

    ``weights``: list of ``(W (n_out, n_in), b (n_out,))``; ``input_rate``: bound on
    ``||z_dot||_2`` in input units per s; ``input_scale``: the network sees ``z / input_scale``
    (normalisation), so the Lipschitz constant gains ``1 / min(input_scale)``.
    """
    if not weights:
        raise MetacalError("network has no layers")
    if output_activation not in ("tanh", "linear"):
        raise MetacalError(f"output_activation must be 'tanh' or 'linear', "
                           f"got {output_activation!r}")
    lip = 1.0 / float(np.min(np.asarray(input_scale, dtype=float)))
    hidden_bar = None
    for i, (W, b) in enumerate(weights):
        W, b = np.asarray(W, dtype=float), np.asarray(b, dtype=float).reshape(-1)
        if W.ndim != 2 or b.shape != (W.shape[0],):
            raise MetacalError(f"layer {i}: W must be (n_out, n_in) and b (n_out,)")
        if hidden_bar is not None and W.shape[1] != hidden_bar.size:
            raise MetacalError(f"layer {i}: expects {W.shape[1]} inputs, got {hidden_bar.size}")
        lip *= float(np.linalg.norm(W, 2))
        last = i == len(weights) - 1
        if hidden_bar is None:  # unbounded input: only tanh bounds the first layer
            pre = np.full(W.shape[0], math.inf)
        else:
            pre = np.abs(W) @ hidden_bar + np.abs(b)
        linear = last and output_activation == "linear"
        hidden_bar = pre if linear else np.minimum(np.tanh(pre), 1.0)
    if not np.all(np.isfinite(hidden_bar)):
        raise MetacalError("a linear output layer on an unbounded input has no bound")
    return NetworkBounds(hidden_bar, lip, lip * float(input_rate))


def model_bounds(model_dir: str | Path, signal_rate: float, envelope: float | None = None
                 ) -> NetworkBounds:
    """Feature bounds of a trained representation artifact (validated by
    :func:`metacal.symbolic.representation.load_representation`; module docstring).

    ``signal_rate``: bound on ``||s_dot||`` of one window sample (e.g. acceleration, m/s^2,
    for a velocity window); the window of ``M + 1`` samples moves at most
    ``sqrt(M + 1) signal_rate`` and the network sees ``(z - x_mean) / x_std``. ``envelope``:
    the training standard deviations the normalized window stays within; required by a
    linear block (a one-line error names it), unused otherwise. Physics features are not
    bounded here (a one-line error).
    """

    from metacal.symbolic import representation as rp

    rep = rp.load_representation(model_dir)
    arch = rep.meta["architecture"]
    if arch["activation"] != "tanh":
        raise MetacalError(f"--model: feature bounds need tanh hidden layers, "
                           f"got {arch['activation']!r}")
    if arch.get("physics"):
        raise MetacalError("--model: the physics features (architecture physics "
                           f"{arch['physics']}) have no certified bound yet")
    with np.load(Path(model_dir) / "weights.npz", allow_pickle=False) as f:
        w = {k: np.asarray(f[k], dtype=float) for k in f.files}
    layers = [(w[f"W{i}"], w[f"b{i}"]) for i in range(rp.n_layers(w))]
    rate = math.sqrt(rep.history + 1) * signal_rate
    nb = network_bounds(layers, rate, output_activation=arch["output_activation"],
                        input_scale=w["x_std"])
    lip, net_bar = nb.lipschitz, nb.phi_bar
    lin_bar = np.zeros(0)
    if "L0" in w:
        if envelope is None:
            raise MetacalError("--model: the basis has a linear block, whose features are "
                               "bounded only while the window is: pass --envelope S (the "
                               "training standard deviations the window stays within)")
        if not (math.isfinite(envelope) and envelope > 0):
            raise MetacalError(f"--envelope must be a finite number > 0, got {envelope}")
        L0 = w["L0"]
        lin_bar = envelope * np.abs(L0).sum(axis=1)
        lip = math.hypot(lip, float(np.linalg.norm(L0, 2)) / float(np.min(w["x_std"])))
    # the basis in its order: [net (per axis: x, y, z); linear (per axis); (1)]
    reps = 3 if rep.per_axis else 1
    phi_bar = np.concatenate([np.tile(net_bar, reps), np.tile(lin_bar, reps)])
    if arch.get("constant_feature", False):
        phi_bar = np.append(phi_bar, 1.0)      # |1| <= 1, rate 0
    rate_bar = lip * rate
    if not (np.all(np.isfinite(phi_bar)) and math.isfinite(lip) and math.isfinite(rate_bar)
            and rate_bar < MAX_FEATURE_RATE):
        raise MetacalError(f"--model: the weights give no finite feature-rate bound (Lipschitz "
                           f"{lip:.3g}, rate {rate_bar:.3g} 1/s, limit "
                           f"{MAX_FEATURE_RATE:g}): the network cannot be certified")
    if phi_bar.size != rep.k:
        raise MetacalError(f"--model: feature bounds for {phi_bar.size} features, the basis "
                           f"has {rep.k}")
    return NetworkBounds(phi_bar, lip, rate_bar)
