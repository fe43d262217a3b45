"""Host build of a written C library (:func:`build_shared`) and calls into it from Python
(:class:`CFunction`, through ctypes): how the generated code is tested."""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from metacal import MetacalError
from metacal.symbolic.codegen import PRECISIONS


def build_shared(lib_dir: Path, flags: Sequence[str] = ("-O2",)) -> Path:
    """Compile the written library ``lib_dir/metacal_gen.c`` with the host C compiler
    (``$CC``, else gcc or cc) into ``lib_dir/libmetacal_gen.so`` and return its path."""
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise MetacalError("no C compiler found (set CC)")
    lib = Path(lib_dir) / "libmetacal_gen.so"
    res = subprocess.run([cc, *flags, "-fPIC", "-shared", "-o", str(lib),
                          str(Path(lib_dir) / "metacal_gen.c"), "-lm"],
                         capture_output=True, text=True)
    if res.returncode != 0:
        first = [ln for ln in res.stderr.splitlines() if "error" in ln or "warning" in ln][:1]
        raise MetacalError(f"compiling {lib_dir}/metacal_gen.c failed: {' '.join(first)}")
    return lib


class CFunction:
    """One entry point of a compiled library, called from Python through ctypes.

    ``CFunction(lib, name, precision)``: ``lib`` the shared library path (or a loaded
    ``ctypes.CDLL``), ``name`` the full symbol (e.g. ``metacal_do_mpc_step``), ``precision``
    the library's (``"double"``: ``casadi_real`` = double, ``casadi_int`` = long long;
    ``"single"``: float and int). Calling it with one array per input (any float dtype,
    column-major like CasADi, cast to the library's type) returns ``(status, outputs)``:
    the C return code (0 = success) and one float64 array per output of shape
    ``(nrow, ncol)``. Work arrays are allocated once, at construction."""

    def __init__(self, lib: Path | ctypes.CDLL, name: str, precision: str = "double") -> None:
        if precision not in PRECISIONS:
            raise MetacalError(f"precision must be one of {', '.join(PRECISIONS)}")
        self.lib = lib if isinstance(lib, ctypes.CDLL) else ctypes.CDLL(str(lib))
        self.dtype = np.float32 if precision == "single" else np.float64
        c_int = ctypes.c_int if precision == "single" else ctypes.c_longlong
        self._fn = getattr(self.lib, name)
        self._fn.restype = ctypes.c_int
        sizes = [c_int() for _ in range(4)]
        getattr(self.lib, f"{name}_work")(*[ctypes.byref(v) for v in sizes])
        sz_arg, sz_res, sz_iw, sz_w = (int(v.value) for v in sizes)
        for suffix in ("n_in", "n_out"):
            getattr(self.lib, f"{name}_{suffix}").restype = c_int
        sp_fns = [getattr(self.lib, f"{name}_sparsity_{io}") for io in ("in", "out")]
        for f in sp_fns:
            f.restype = ctypes.POINTER(c_int)
            f.argtypes = [c_int]

        def shape(f: ctypes._CFuncPtr, i: int) -> tuple[int, int]:
            sp = f(i)
            nrow, ncol = int(sp[0]), int(sp[1])
            nnz = nrow * ncol if int(sp[2]) == 1 else int(sp[2 + ncol])
            if nnz != nrow * ncol:
                raise MetacalError(f"{name}: sparse argument {i} is not supported")
            return nrow, ncol
        self.shapes_in = [shape(sp_fns[0], i) for i in range(getattr(self.lib, f"{name}_n_in")())]
        self.shapes_out = [shape(sp_fns[1], i)
                           for i in range(getattr(self.lib, f"{name}_n_out")())]
        self._in = [np.zeros(r * c, self.dtype) for r, c in self.shapes_in]
        self._out = [np.zeros(r * c, self.dtype) for r, c in self.shapes_out]
        self._arg = (ctypes.c_void_p * max(sz_arg, 1))()
        self._res = (ctypes.c_void_p * max(sz_res, 1))()
        for i, a in enumerate(self._in):
            self._arg[i] = a.ctypes.data
        for i, a in enumerate(self._out):
            self._res[i] = a.ctypes.data
        self._iw = np.zeros(max(sz_iw, 1), np.int32 if precision == "single" else np.int64)
        self._w = np.zeros(max(sz_w, 1), self.dtype)
        self.work_bytes = self._w.nbytes + self._iw.nbytes

    def __call__(self, *inputs: npt.ArrayLike) -> tuple[int, list[np.ndarray]]:
        """``(status, outputs)`` for one value per input (class docstring)."""
        if len(inputs) != len(self._in):
            raise MetacalError(f"expected {len(self._in)} inputs, got {len(inputs)}")
        for buf, v, (r, c) in zip(self._in, inputs, self.shapes_in):
            a = np.asarray(v, dtype=float)
            if a.size != buf.size:
                raise MetacalError(f"input of {a.size} values, expected {r}x{c}")
            buf[:] = a.reshape(-1, order="F") if a.ndim == 2 else a.ravel()
        status = self._fn(self._arg, self._res, self._iw.ctypes.data_as(ctypes.c_void_p),
                          self._w.ctypes.data_as(ctypes.c_void_p), 0)
        return int(status), [o.astype(float).reshape(r, c, order="F")
                             for o, (r, c) in zip(self._out, self.shapes_out)]
