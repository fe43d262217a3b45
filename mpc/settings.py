"""MPC settings and the value types of one control step (reference over the horizon, result).

Units and frames follow the rest of the package: world ENU, body FLU, quaternions wxyz
body->world, SI units. The optimal-control problem these settings parametrize is described in
:mod:`metacal.mpc.ocp`; the real-time iteration in :mod:`metacal.mpc.rti`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from metacal import MetacalError
from metacal.config import from_mapping
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.params import vec3
from metacal.symbolic.types import FlatReference

NX, NU = quad.NX, quad.NU
NR_STAGE, NR_TERMINAL = 17, 12
NREF = 14
"""Per-node reference vector: p (3), v (3), a (3), j (3), yaw (1), yaw_rate (1)."""

STATUS_OK, STATUS_SHIFTED, STATUS_FALLBACK = 0, 1, 2
STATUS_NAMES = {STATUS_OK: "ok", STATUS_SHIFTED: "shifted", STATUS_FALLBACK: "fallback"}

QP_SOLVERS = ("osqp", "hpipm", "qpoases", "daqp", "qrqp")
"""QP solvers of the RTI step: ``osqp`` (sparse ADMM, OSQP's own interface), ``hpipm``
(Riccati-based interior point on the stage-structured QP, CasADi ``conic`` plugin), ``qpoases``
and ``daqp`` (active set on the condensed dense QP in the input increments only), ``qrqp``
(CasADi's active-set solver on the same condensed QP; the generated C solves that QP with its
own box-QP solver, :mod:`metacal.mpc.codegen`)."""


@dataclass(frozen=True)
class MPCSettings:
    """MPC configuration (frozen; unknown keys rejected by :meth:`from_dict`).

    Weights are the diagonal of ``W`` in ``0.5 r^T W r`` (see module docstring), per axis:

    - ``w_position`` (3,) 1/m^2 on ``p - p_ref`` (world);
    - ``w_velocity`` (3,) s^2/m^2 on ``v - v_ref`` (world);
    - ``w_attitude`` (3,) 1/rad^2 on the attitude error ``e_R`` (body; roll, pitch, yaw);
    - ``w_rate`` (3,) s^2/rad^2 on ``omega - omega_ref`` (body);
    - ``w_input`` 1/N^2 on each rotor's deviation from the feed-forward thrust (= hover thrust
      at rest with ``d = 0``).

    ``terminal``: ``"lqr"`` (DARE cost-to-go of the hover linearization at step ``dt``) or
    ``"stage"`` (stage state weights times ``terminal_scale``). ``qp_solver``: one of
    :data:`QP_SOLVERS`; the default ``daqp`` (exact active-set solution of the condensed
    QP) measured fastest in ``metacal bench mpc`` at N = 20 here. ``qp_max_iter`` bounds
    the iterations of every solver; the other ``qp_*`` are OSQP settings (``qp_scaling`` =
    OSQP's Ruiz scaling iterations: 0 by default because re-scaling on every matrix update
    costs ~0.3 ms here, more than the iterations it saves). ``max_shifted``: consecutive
    failed solves answered by the shifted previous solution before the fallback controller
    takes over. ``codegen``: compile the QP-data Function to native code
    (:func:`metacal.symbolic.codegen.compile_shared`; the interpreted Function without a C
    compiler or with ``METACAL_NO_COMPILE`` set).
    """

    horizon: int = 20
    dt: float = 0.05
    w_position: tuple[float, float, float] = (60.0, 60.0, 80.0)
    w_velocity: tuple[float, float, float] = (4.0, 4.0, 4.0)
    w_attitude: tuple[float, float, float] = (2.0, 2.0, 1.0)
    w_rate: tuple[float, float, float] = (0.05, 0.05, 0.05)
    w_input: float = 0.5
    terminal: str = "lqr"
    terminal_scale: float = 10.0
    regularization: float = 1e-8
    qp_eps_abs: float = 1e-3
    qp_eps_rel: float = 1e-3
    qp_max_iter: int = 200
    qp_rho: float = 0.1
    qp_polish: bool = False
    qp_scaling: int = 0
    max_shifted: int = 5
    codegen: bool = True
    qp_solver: str = "daqp"

    def __post_init__(self):
        for key in ("w_position", "w_velocity", "w_attitude", "w_rate"):
            value = vec3(key, getattr(self, key), nonnegative=True, scalar=True)
            object.__setattr__(self, key, value)
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or self.horizon < 1:
            raise MetacalError(f"horizon must be a positive integer, got {self.horizon!r}")
        for key in ("dt", "qp_eps_abs", "qp_eps_rel", "qp_rho", "terminal_scale"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val) \
                    or val <= 0:
                raise MetacalError(f"{key} must be a positive number, got {val!r}")
            object.__setattr__(self, key, float(val))
        for key in ("w_input", "regularization"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val) \
                    or val < 0:
                raise MetacalError(f"{key} must be a non-negative number, got {val!r}")
            object.__setattr__(self, key, float(val))
        for key in ("qp_max_iter", "max_shifted", "qp_scaling"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int) or val < 0:
                raise MetacalError(f"{key} must be a non-negative integer, got {val!r}")
        if self.qp_max_iter < 1:
            raise MetacalError("qp_max_iter must be at least 1")
        if self.terminal not in ("lqr", "stage"):
            raise MetacalError(f"terminal must be 'lqr' or 'stage', got {self.terminal!r}")
        if self.qp_solver not in QP_SOLVERS:
            raise MetacalError(f"qp_solver must be one of {', '.join(QP_SOLVERS)}, "
                               f"got {self.qp_solver!r}")

    def replace(self, **changes) -> MPCSettings:
        """A copy with ``changes`` applied (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain mapping (tuples as lists) that :meth:`from_dict` loads back."""
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, data: dict) -> MPCSettings:
        """Build from a mapping (e.g. a TOML table); unknown keys raise :class:`MetacalError`."""
        return from_mapping(cls, data, "MPC settings")

    @property
    def stage_weights(self) -> np.ndarray:
        """(17,) diagonal of W."""
        return np.concatenate([self.w_position, self.w_velocity, self.w_attitude, self.w_rate,
                               np.full(NU, self.w_input)])


@dataclass(frozen=True)
class HorizonReference:
    """Reference at the ``N + 1`` horizon nodes ``t + k dt`` (world ENU, SI).

    p, v, a, j: (N+1, 3) in m, m/s, m/s^2, m/s^3; yaw, yaw_rate: (N+1,) rad, rad/s.
    """

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray

    def __post_init__(self):
        n = np.asarray(self.p).shape[0] if np.ndim(self.p) == 2 else -1
        for key in ("p", "v", "a", "j"):
            arr = np.asarray(getattr(self, key), dtype=float)
            if arr.ndim != 2 or arr.shape != (n, 3):
                raise MetacalError(f"reference {key} must have shape (N+1, 3), got {arr.shape}")
            object.__setattr__(self, key, arr)
        for key in ("yaw", "yaw_rate"):
            arr = np.asarray(getattr(self, key), dtype=float).reshape(-1)
            if arr.shape != (n,):
                raise MetacalError(f"reference {key} must have shape ({n},), got {arr.shape}")
            object.__setattr__(self, key, arr)
        if not all(np.all(np.isfinite(getattr(self, k))) for k in self.__dataclass_fields__):
            raise MetacalError("reference contains non-finite values")

    @property
    def nodes(self) -> int:
        """Number of nodes N + 1."""
        return self.p.shape[0]

    def stacked(self) -> np.ndarray:
        """(N+1, 14) rows ``[p, v, a, j, yaw, yaw_rate]``."""
        return np.hstack([self.p, self.v, self.a, self.j, self.yaw[:, None],
                          self.yaw_rate[:, None]])

    @classmethod
    def hover(cls, nodes: int, position: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
              yaw: float = 0.0) -> HorizonReference:
        """A hover reference: ``nodes`` copies of ``position`` (m, world), heading ``yaw``
        (rad)."""
        z = np.zeros((nodes, 3))
        return cls(np.tile(np.asarray(position, dtype=float), (nodes, 1)), z, z, z,
                   np.full(nodes, float(yaw)), np.zeros(nodes))

    @classmethod
    def from_samples(cls, samples: Sequence[FlatReference]) -> HorizonReference:
        """From a sequence of N+1 objects with fields p, v, a, j (3,), yaw, yaw_rate."""
        def get(k: str, shape: int | tuple[int, ...]) -> np.ndarray:
            return np.array([np.reshape(np.asarray(getattr(s, k), dtype=float), shape)
                             for s in samples])
        return cls(get("p", 3), get("v", 3), get("a", 3), get("j", 3), get("yaw", ()),
                   get("yaw_rate", ()))


@dataclass
class MPCResult:
    """One control step: u (4,) rotor thrusts N; status (0 ok, 1 shifted, 2 fallback);
    qp_iter (QP solver iterations); qp_status (the solver's status string); solve_time (s,
    whole step)."""

    u: np.ndarray
    status: int
    qp_iter: int
    qp_status: str
    solve_time: float

    @property
    def status_name(self) -> str:
        """``ok``, ``shifted`` or ``fallback``."""
        return STATUS_NAMES[self.status]

