"""Encoder network and the differentiable batched ridge base learner (torch).

The encoder is the torch twin of :func:`metacal.symbolic.representation.build_phi`:
``phi = tanh(W_L ... tanh(W_0 (z - x_mean) / x_std + b_0) ... + b_L)`` on the raw window
(normalization held as buffers and exported with the weights). The base learner is the
closed-form ridge solve of :mod:`metacal.training.dataset`, batched: one k x k Gram matrix per
segment shared by the three axes, ``torch.linalg.solve`` over the batch, no Python loops over
samples. Gradients flow through the solve into the encoder (paper eq. 8-9).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from metacal.symbolic import physics_features as pf
from metacal.symbolic.representation import theta_vector


def physics_raw(z: torch.Tensor, at: tuple[Sequence[int], Sequence[int]],
                groups: Sequence[str]) -> torch.Tensor:
    """Torch twin of :func:`metacal.symbolic.physics_features.physics_raw` on raw windows
    ``z (..., n_z)``; ``at``: window indices of the newest ``v`` and ``thrust_acc``."""
    v, a = z[..., list(at[0])], z[..., list(at[1])]
    norm = torch.sqrt((a * a).sum(-1, keepdim=True) + pf.SOFTENING)
    b3 = a / norm
    perp = v - (b3 * v).sum(-1, keepdim=True) * b3
    values = {"drag": perp, "rotor": norm * perp / pf.G0, "thrust": norm / pf.G0}
    return torch.cat([values[g] for g in pf.check_groups(groups)], dim=-1)


class MLP(nn.Module):
    """sizes [n_in, h_1, ..., n_out]; tanh after hidden layers; ``output_activation`` tanh
    (encoder, as the paper) or linear (drag model); ``constant_feature`` appends a constant 1
    to the output (the basis then has n_out + 1 features); ``axes`` (three index lists into
    the window, :func:`metacal.symbolic.representation.axis_indices`) makes it the per-axis
    encoder (one network applied to each axis' sub-window, outputs stacked x, y, z: 3 n_out
    features); ``linear`` adds that many features ``L h`` linear in the normalized window
    ``h`` (per axis with ``axes``; no bias, no activation), after the network's; ``center``
    (the window length M + 1, or 0) feeds the network the window minus its time mean per
    signal component (the linear block keeps the window itself); ``physics`` (groups, with
    ``physics_at`` and the normalization ``p_mean``/``p_std``) appends the physics features
    (:mod:`metacal.symbolic.physics_features`) after the linear block; ``prior``
    adds a learned ``theta0`` (k, 3) the ridge base learner pulls toward."""

    def __init__(self, sizes: Sequence[int], x_mean: np.ndarray, x_std: np.ndarray,
                 output_activation: str = "tanh", constant_feature: bool = False,
                 axes: Sequence[Sequence[int]] | None = None, prior: bool = False,
                 linear: int = 0, center: int = 0, physics: Sequence[str] = (),
                 physics_at: tuple | None = None, p_mean: np.ndarray | None = None,
                 p_std: np.ndarray | None = None):
        super().__init__()
        self.center = center
        self.constant_feature = constant_feature
        self.axes = None if axes is None else torch.as_tensor(np.asarray(axes), dtype=torch.long)
        self.physics, self.physics_at = pf.check_groups(physics), physics_at
        n_feat = ((sizes[-1] + linear) * (3 if axes is not None else 1) + int(constant_feature)
                  + pf.n_physics(self.physics))
        if self.physics:
            self.register_buffer("p_mean", torch.as_tensor(np.asarray(p_mean), dtype=torch.float64))
            self.register_buffer("p_std", torch.as_tensor(np.asarray(p_std), dtype=torch.float64))
        self.linear = (nn.Linear(sizes[0], linear, bias=False, dtype=torch.float64) if linear
                       else None)
        self.theta0 = (nn.Parameter(torch.zeros(n_feat, 3, dtype=torch.float64)) if prior
                       else None)
        # with a prior, how strongly the base learner pulls toward it is learned too
        self.log_lam = nn.Parameter(torch.zeros((), dtype=torch.float64)) if prior else None

        self.sizes = list(sizes)
        self.layers = nn.ModuleList(nn.Linear(a, b, dtype=torch.float64)
                                    for a, b in zip(sizes[:-1], sizes[1:]))
        self.register_buffer("x_mean", torch.as_tensor(np.asarray(x_mean), dtype=torch.float64))
        self.register_buffer("x_std", torch.as_tensor(np.asarray(x_std), dtype=torch.float64))
        self.output_activation = output_activation

    def base_lambda(self, lam: float) -> torch.Tensor | float:
        """The ridge lambda of the base learner: ``lam`` times the learned factor (prior)."""
        return lam if self.log_lam is None else lam * torch.exp(self.log_lam)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """Features ``(..., k)`` of raw windows ``z (..., n_z)``."""
        phys = (None if not self.physics else
                (physics_raw(z, self.physics_at, self.physics) - self.p_mean) / self.p_std)
        h = (z - self.x_mean) / self.x_std
        if self.axes is not None:
            h = h[..., self.axes]                       # (..., 3, n_in): one row per axis
        lin = None if self.linear is None else self.linear(h)
        if self.center:                                  # the window's shape, not its level
            w = h.reshape(h.shape[:-1] + (self.center, -1))
            h = (w - w.mean(dim=-2, keepdim=True)).reshape(h.shape)
        for i, layer in enumerate(self.layers):
            h = layer(h)
            if i < len(self.layers) - 1 or self.output_activation == "tanh":
                h = torch.tanh(h)
        if self.axes is not None:
            h = h.reshape(h.shape[:-2] + (-1,))          # [psi(z^x); psi(z^y); psi(z^z)]
        if lin is not None:                              # [...; L h^x; L h^y; L h^z]
            h = torch.cat([h, lin.reshape(lin.shape[:-2] + (-1,)) if self.axes is not None
                           else lin], dim=-1)
        if phys is not None:
            h = torch.cat([h, phys], dim=-1)
        if self.constant_feature:
            h = torch.cat([h, torch.ones(h.shape[:-1] + (1,), dtype=h.dtype)], dim=-1)
        return h

    def weights(self) -> dict:
        """float64 numpy weights in the artifact layout (W0, b0, ..., x_mean, x_std)."""
        out = {}
        for i, layer in enumerate(self.layers):
            out[f"W{i}"] = layer.weight.detach().cpu().double().numpy().copy()
            out[f"b{i}"] = layer.bias.detach().cpu().double().numpy().copy()
        if self.linear is not None:
            out["L0"] = self.linear.weight.detach().cpu().double().numpy().copy()
        out["x_mean"] = self.x_mean.cpu().numpy().copy()
        out["x_std"] = self.x_std.cpu().numpy().copy()
        if self.physics:
            out["p_mean"] = self.p_mean.cpu().numpy().copy()
            out["p_std"] = self.p_std.cpu().numpy().copy()
        if self.theta0 is not None:
            out["theta0"] = theta_vector(self.theta0.detach().cpu().double().numpy())
        return out

    def penalty(self, norm: str) -> torch.Tensor:
        """Sum over weight matrices (the linear block's too) of ``||W||_1`` (``l1``, the
        paper's) or ``||W||_F^2``."""
        mats = [layer.weight for layer in self.layers]
        if self.linear is not None:
            mats.append(self.linear.weight)
        terms = [w.abs().sum() if norm == "l1" else (w ** 2).sum() for w in mats]
        return torch.stack(terms).sum()


def ridge_theta(phi_s: torch.Tensor, y_s: torch.Tensor, lam: float,
                theta0: torch.Tensor | None = None) -> torch.Tensor:
    """phi_s (S, N, k), y_s (S, N, 3) -> Theta (S, k, 3) = (G + lam I)^-1 (phi_s^T y_s +
    lam theta0): ridge toward the prior theta0 (k, 3), or toward 0 without one."""
    k = phi_s.shape[-1]
    G = phi_s.transpose(1, 2) @ phi_s + lam * torch.eye(k, dtype=phi_s.dtype)   # lam: float or 0-d
    rhs = phi_s.transpose(1, 2) @ y_s
    if theta0 is not None:
        rhs = rhs + lam * theta0
    return torch.linalg.solve(G, rhs)


def meta_predict(net: MLP, z: torch.Tensor, y_s: torch.Tensor, support: int,
                 lam: float) -> torch.Tensor:
    """z (S, N+H, n_z) windows of support then future steps; y_s (S, N, 3) measured labels ->
    query predictions (S, H+1, 3) at steps kN, ..., kN+H."""
    phi = net(z)
    Theta = ridge_theta(phi[:, :support], y_s, net.base_lambda(lam), net.theta0)
    return phi[:, support - 1:] @ Theta


def outer_loss(pred: torch.Tensor, target: torch.Tensor, kind: str) -> torch.Tensor:
    """Mean absolute (``l1``) or squared (``mse``) query error."""
    err = pred - target
    return err.abs().mean() if kind == "l1" else (err ** 2).mean()
