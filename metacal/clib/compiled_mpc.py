"""The generated C MPC step as a Python controller: :class:`CompiledMPC`.

The same RTI step as :class:`metacal.mpc.rti.MPC` with a condensed solver (DAQP, QRQP): shift
the previous solution by the control period, condense, solve the box QP, update
(:mod:`metacal.mpc.codegen`), compiled once with the host C compiler at ``-O3`` in double
precision (the library of :func:`metacal.clib.generate`, cached under
:func:`metacal.symbolic.codegen.cache_dir` by a hash of the vehicle, the settings and the
control period) and called through ctypes on buffers allocated once: one step costs the C
step plus a few array copies, without the argument conversions of
:class:`metacal.clib.CFunction`.

Layouts (SI, world ENU, quaternion wxyz): ``x`` (13), ``ref`` the reference at the N + 1
nodes as a :class:`~metacal.mpc.settings.HorizonReference` or its ``stacked()`` array
(N+1, 14), ``d`` (3) m/s^2. On a failed step (non-finite input, QP failure) the previous
solution is kept and its first input returned with the C status (nonzero); the caller's
fallback chain takes it from there (:mod:`metacal.mpc.rti`).
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.mpc.settings import NREF, NU, NX, HorizonReference, MPCSettings
from metacal.symbolic.params import QuadParams

PREFIX = "metacal_cmpc_"


def _library(params: QuadParams, settings: MPCSettings, control_dt: float) -> Path:
    """Path of the compiled library (built on first use, then cached)."""
    from metacal.clib import build_shared, generate
    from metacal.io import atomic_dir
    from metacal.symbolic.codegen import cache_dir
    from metacal.symbolic.estimators import build_estimator

    key = hashlib.sha256(json.dumps([params.to_dict(), settings.to_dict(), control_dt,
                                     Path(__file__).stat().st_size],
                                    sort_keys=True, default=str).encode()).hexdigest()[:16]
    lib_dir = cache_dir() / f"cmpc-{key}"
    lib = lib_dir / "libmetacal_gen.so"
    if not lib.exists():
        with atomic_dir(lib_dir) as tmp:
            generate(build_estimator("do", params, "imu"), params, tmp / "src", prefix=PREFIX,
                     mpc=settings)
            built = build_shared(tmp / "src", ("-O3",))
            shutil.copy(built, tmp / "libmetacal_gen.so")
    return lib


class CompiledMPC:
    """The compiled RTI step (module docstring) for ``params`` and ``settings`` at the control
    period ``control_dt`` s (the shift between two calls of :meth:`step`)."""

    def __init__(self, params: QuadParams, settings: MPCSettings | None = None,
                 control_dt: float = 0.02):
        settings = MPCSettings() if settings is None else settings
        if not control_dt > 0:
            raise MetacalError(f"control_dt must be positive, got {control_dt}")
        self.params, self.settings, self.N = params, settings, settings.horizon
        self.library = _library(params, settings, control_dt)
        """Path of the compiled library (symbols ``metacal_cmpc_*``)."""
        self.lib = ctypes.CDLL(str(self.library))
        name = f"{PREFIX}mpc_step"
        self._fn = getattr(self.lib, name)
        self._fn.restype = ctypes.c_int
        sizes = [ctypes.c_longlong() for _ in range(4)]
        getattr(self.lib, f"{name}_work")(*[ctypes.byref(v) for v in sizes])
        n_arg, n_res, n_iw, n_w = (max(int(v.value), 1) for v in sizes)
        N = self.N
        self._x, self._d, self._shift = np.zeros(NX), np.zeros(3), np.zeros(1)
        self._ref = np.zeros(NREF * (N + 1))
        self._u = np.zeros(NU)
        self._XU = [(np.zeros(NX * (N + 1)), np.zeros(NU * N)) for _ in range(2)]
        self._cur = 0
        self._arg = (ctypes.c_void_p * n_arg)()
        self._res = (ctypes.c_void_p * n_res)()
        self._iw = np.zeros(n_iw, np.int64)
        self._w = np.zeros(n_w)
        self._call = (self._arg, self._res, ctypes.c_void_p(self._iw.ctypes.data),
                      ctypes.c_void_p(self._w.ctypes.data), 0)
        for i, a in ((0, self._x), (3, self._ref), (4, self._d), (5, self._shift)):
            self._arg[i] = a.ctypes.data
        self._res[0] = self._u.ctypes.data
        self._bind()
        self.started = False

    def _bind(self) -> None:
        (X, U), (Xn, Un) = self._XU[self._cur], self._XU[1 - self._cur]
        self._arg[1], self._arg[2] = X.ctypes.data, U.ctypes.data
        self._res[1], self._res[2] = Xn.ctypes.data, Un.ctypes.data

    @property
    def X(self) -> np.ndarray:
        """(N+1, 13) the current linearization trajectory (a copy)."""
        return self._XU[self._cur][0].reshape(self.N + 1, NX).copy()

    @property
    def U(self) -> np.ndarray:
        """(N, 4) the current input trajectory, N (a copy)."""
        return self._XU[self._cur][1].reshape(self.N, NU).copy()

    def warm_start(self, X: np.ndarray, U: np.ndarray) -> None:
        """Set the solution the next step starts from, unshifted: X (N+1, 13), U (N, 4)
        (e.g. :meth:`metacal.mpc.rti.MPC.cold_start`'s)."""
        X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
        if X.shape != (self.N + 1, NX) or U.shape != (self.N, NU):
            raise MetacalError(f"warm start needs X ({self.N + 1}, 13) and U ({self.N}, 4)")
        Xb, Ub = self._XU[self._cur]
        Xb[:], Ub[:] = X.ravel(), U.ravel()     # row-major (N+1, 13) == column-major (13, N+1)
        self.started = False

    def step(self, x: np.ndarray, ref: HorizonReference | np.ndarray, d: np.ndarray
             ) -> tuple[np.ndarray, int]:
        """One control step: ``(u (4,) N, status)`` (module docstring); the first call after
        :meth:`warm_start` does not shift."""
        self._x[:] = x
        self._ref[:] = (ref.stacked() if isinstance(ref, HorizonReference) else ref).ravel()
        self._d[:] = d
        self._shift[0] = 1.0 if self.started else 0.0
        status = self._fn(*self._call)
        if status == 0:
            self._cur = 1 - self._cur
            self._bind()
            self.started = True
            return self._u.copy(), 0
        return self._XU[self._cur][1][:NU].copy(), int(status)
