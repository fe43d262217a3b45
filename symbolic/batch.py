"""Fast batched evaluation of a CasADi Function over B rollouts.

:class:`BatchFunction` maps a Function over B columns once, optionally compiles it to native
code (:func:`metacal.symbolic.codegen.compile_shared`), and binds numpy buffers through
``Function.buffer()`` so that a call costs one copy per input and no DM conversion. Inputs and
outputs are numpy arrays of shape ``(B, nnz)`` (row b = rollout b, entries column-major), e.g.
``(B, 13)`` for a state, ``(B, 3, 3)`` for a 3x3 matrix (row-major views are transposed
accordingly by the caller).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from metacal.symbolic.codegen import compile_enabled, compile_shared


class BatchFunction:
    """A CasADi Function evaluated on a batch of B rows (``fn.map(B)``, compiled when enabled
    by :func:`metacal.symbolic.codegen.compile_enabled`) through preallocated buffers:
    inputs (B, nnz_in(i)), outputs (B, nnz_out(i))."""

    def __init__(self, fn: ca.Function, batch: int, compiled: bool | None = None):
        compiled = compile_enabled() if compiled is None else compiled
        base = (compile_shared(fn) if compiled else None) or fn
        self.fn, self.batch = fn, batch
        self.compiled = base is not fn
        self.mapped = base.map(batch) if batch > 1 else base
        self._buf, self._eval = self.mapped.buffer()
        self._in = [np.zeros((batch, fn.nnz_in(i))) for i in range(fn.n_in())]
        self._out = [np.zeros((batch, fn.nnz_out(i))) for i in range(fn.n_out())]
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a))

    def evaluate_buffers(self) -> None:
        """Evaluate on the inputs already in the buffers (those of the last call), writing
        the output buffers: the bare compiled call, for timing it."""
        self._eval()

    def __call__(self, *args) -> list[np.ndarray]:
        """args: arrays broadcastable to (B, nnz_in(i)); returns copies (B, nnz_out(i))."""
        for dst, src in zip(self._in, args, strict=True):
            a = np.asarray(src, dtype=float)
            dst[...] = a.reshape(dst.shape) if a.size == dst.size else a
        self._eval()
        return [o.copy() for o in self._out]


class BatchCache:
    """BatchFunctions of one Function, one per batch size."""

    def __init__(self, fn: ca.Function, compiled: bool | None = None):
        self.fn, self.compiled, self._by_batch = fn, compiled, {}

    def for_batch(self, B: int) -> BatchFunction:
        """The BatchFunction of batch size ``B`` (made on first use)."""
        if B not in self._by_batch:
            self._by_batch[B] = BatchFunction(self.fn, B, self.compiled)
        return self._by_batch[B]

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        """As :meth:`BatchFunction.__call__` at the batch size ``B`` of the first argument
        (B, ...)."""
        return self.for_batch(np.shape(args[0])[0])(*args)
