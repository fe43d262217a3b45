"""Ring buffers: fixed-size windows of past samples, time-major, newest last.

A window of ``L`` samples of an ``n``-vector is stored flat as ``[s_{k-L+1}, ..., s_{k-1}, s_k]``
(each ``s`` of length ``n``), i.e. ``buffer[i*n:(i+1)*n]`` is the sample ``L-1-i`` steps old.
This is the convention of the representation input ``z_k = [s_{k-M}, ..., s_k]`` (``L = M+1``),
of training segments, of label buffers and of sensor latency lines.

:func:`push` works on CasADi column vectors (shape ``(L*n, 1)``) and on numpy arrays whose
last axis is the flat window (``(..., L*n)``), so the same code runs in CasADi Functions,
generated C and batched numpy.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from metacal.symbolic.types import Expr


def push(buffer: Expr, sample: Expr) -> Expr:
    """Drop the oldest sample and append ``sample`` (length ``n``) as the newest."""
    if isinstance(buffer, ca.SX | ca.MX | ca.DM):
        n = sample.shape[0]
        return ca.vertcat(buffer[n:], sample)
    sample = np.asarray(sample)
    n = sample.shape[-1]
    return np.concatenate([buffer[..., n:], sample], axis=-1)


def fill(sample: Expr, length: int) -> Expr:
    """A window of ``length`` copies of ``sample`` (used to initialize consistently)."""
    if isinstance(sample, ca.SX | ca.MX | ca.DM):
        return ca.repmat(sample, length, 1)
    sample = np.asarray(sample, dtype=float)
    return np.concatenate([sample] * length, axis=-1)


def newest(buffer: Expr, n: int) -> Expr:
    """The newest sample of a flat window of ``n``-vectors."""
    if isinstance(buffer, ca.SX | ca.MX | ca.DM):
        return buffer[buffer.shape[0] - n:]
    return buffer[..., -n:]


def oldest(buffer: Expr, n: int) -> Expr:
    """The oldest sample of a flat window of ``n``-vectors."""
    return buffer[:n] if isinstance(buffer, ca.SX | ca.MX | ca.DM) else buffer[..., :n]


def as_samples(buffer: Expr, n: int) -> np.ndarray:
    """numpy view ``(..., L, n)`` of a flat window (oldest first)."""
    buffer = np.asarray(buffer)
    return buffer.reshape(buffer.shape[:-1] + (-1, n))
