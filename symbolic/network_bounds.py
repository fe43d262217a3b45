"""Bounds of a trained feature network ``phi = net(z)`` for the adaptive-law certificate.

The representation artifact (:mod:`metacal.symbolic.representation`) is an MLP with tanh
hidden layers; :func:`network_bounds` gives a box on its outputs (interval propagation), a
Lipschitz constant (product of the layers' spectral norms) and from it a bound on the feature
rate, the assumptions ``phi_bar`` and ``phi_rate_bar`` of
:class:`metacal.symbolic.stability.AdaptiveAssumptions`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from metacal import MetacalError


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
