"""Estimator gains (:class:`Gains`) and their TOML file.

All quantities are SI. The file has this schema (every section optional; missing sections
and keys take the defaults shown; unknown keys are rejected)::

    dt = 0.02                    # estimator sample time h, s
    [observer]                   # FC observer and first-order DO
    L = [4.0, 4.0, 4.0]          # diagonal (1/s) or a 3x3 nested list (general matrix gain)
    discretization = "euler"     # "euler": K = h L ; "exact": K = I - expm(-h L)
    share_noise = 0.0            # meta-*: noise variance of d_meas, (m/s^2)^2; 0 = no share
    share_tau = 2.0              # meta-*: averaging time of the residual variance, s
    share_corr = 0.0             # meta-*: correlation time of the model's residual, s (0: none)
    share_source = "filtered"    # meta-*: the measurement shared, "filtered" d_meas or "raw"
    [adaptive]                   # concurrent-learning law (meta-adapt*)
    P = 1.0                      # scalar, or list of length 3k (diagonal); units 1/(s (m/s^2)^0)
    n_c = 10                     # buffer length, samples
    leakage = 0.0                # sigma, 1/s (pull toward theta0 = 0)
    theta_max = 50.0             # projection radius on ||theta||_2 (inf = no projection)
    [l1]
    a_s = -2.0                   # predictor pole, 1/s, negative
    cutoff = 5.0                 # low-pass bandwidth, rad/s
    [ls]                         # meta-ls-fc: regularised recursive least squares
    lam = 0.01                   # ridge regularisation (dimensionless, on Phi^T Phi)
    forgetting = 0.98            # per-sample forgetting factor in (0, 1]
    cov_bound = 10.0             # covariance trace bound trace(P) <= cov_bound / lam

Unknown keys are refused. The run-time parameter blocks derived from these gains are listed
in :mod:`metacal.symbolic.registry`.

The discrete observer the estimators implement is ``w_{k+1} = w_k + K (d_meas_k - d_hat_k)``
with ``K = ObserverGains.discrete_gain(h)``; see :mod:`metacal.symbolic.stability` for the
certificates of these gains.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.io import read_toml, save_toml

DISCRETIZATIONS = ("euler", "exact")
SHARE_SOURCES = ("filtered", "raw")
"""The disturbance measurements a ``meta-*`` output can take a share of (``observer.share_source``):
the track's ``d_meas`` (filtered on the velocity track) or the raw one (the velocity difference
itself; on the IMU track both are the accelerometer's)."""
DEFAULT_PERIOD = 0.02
"""Default loop period (estimator and control sample time), s: 50 Hz."""


N_C_MAX = 50
"""Largest concurrent-learning buffer, samples: the buffer is part of the estimator state and
the compiled step grows superlinearly (n_c = 50 takes ~70 s to compile once; 100 does not
finish in minutes)."""


def _number(name: str, value: object, *, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MetacalError(f"{name} must be a number, got {value!r}")
    if integer:
        if isinstance(value, float) and not value.is_integer():
            raise MetacalError(f"{name} must be an integer, got {value!r}")
        return int(value)
    if math.isnan(value):
        raise MetacalError(f"{name} must be a number, got nan")
    return float(value)


def _finite(name: str, value: object) -> float:
    v = _number(name, value)
    if not math.isfinite(v):
        raise MetacalError(f"{name} must be finite, got {v}")
    return v


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of a square array (numpy only: scaling and squaring + Taylor)."""
    a = np.asarray(a, dtype=float)
    norm = np.linalg.norm(a, 1)
    s = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    x = a / (2.0**s)
    term = np.eye(a.shape[0])
    out = term.copy()
    for j in range(1, 20):  # ||x|| <= 0.25: truncation error < 0.25^20/20! ~ 1e-31
        term = term @ x / j
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def _gain_matrix(value: object) -> np.ndarray:
    """Observer gain from a scalar, a length-3 diagonal or a 3x3 nested list; (3, 3), 1/s."""
    if isinstance(value, bool):
        raise MetacalError(f"observer.L must be numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise MetacalError(f"observer.L must be 3 numbers or a 3x3 nested list, "
                           f"got {value!r}") from None
    if arr.ndim == 0 or arr.shape == (3,):
        if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise MetacalError(f"observer.L diagonal entries must be positive and finite, "
                               f"got {value!r}")
        mat = np.diag(np.broadcast_to(arr, (3,)))
    elif arr.shape == (3, 3):
        if not np.all(np.isfinite(arr)):
            raise MetacalError("observer.L entries must be finite")
        eig = np.linalg.eigvals(arr)
        if np.any(eig.real <= 0):
            # like a non-positive diagonal entry: the continuous observer e_dot = -L e diverges
            raise MetacalError(f"observer.L must have eigenvalues with positive real part (a "
                               f"stable observer), got {np.round(eig, 6).tolist()}")
        mat = arr.copy()
    else:
        raise MetacalError(f"observer.L must be 3 numbers or a 3x3 nested list, "
                           f"got shape {arr.shape}")
    mat.setflags(write=False)
    return mat


@dataclass(frozen=True, eq=False)
class ObserverGains:
    """FC observer / first-order DO gain. ``L``: (3, 3) array, 1/s (read-only copy).

    Accepts a scalar, 3 diagonal entries or a 3x3 matrix for ``L``. ``share_noise``
    ((m/s^2)^2, >= 0; 0: off), ``share_tau`` (s, > 0), ``share_corr`` (s, >= 0) and
    ``share_source`` (:data:`SHARE_SOURCES`), the ``meta-*`` estimators only: the variance of
    the shared measurement's noise, the averaging time of the residual's variance, the
    correlation time of the model's residual (0: uncorrelated, a share of this sample's
    residual only) and which disturbance measurement is shared (the velocity track's filtered
    ``d_meas`` or its raw velocity difference) -- the measurement's share in the output
    (:mod:`metacal.symbolic.observers`).
    """

    L: np.ndarray = field(default_factory=lambda: np.diag([4.0, 4.0, 4.0]))
    discretization: str = "euler"
    share_noise: float = 0.0
    share_tau: float = 2.0
    share_corr: float = 0.0
    share_source: str = "filtered"

    def __post_init__(self):
        object.__setattr__(self, "L", _gain_matrix(self.L))
        n = _finite("observer.share_noise", self.share_noise)
        if n < 0:
            raise MetacalError(f"observer.share_noise must be >= 0, got {n}")
        tau = _finite("observer.share_tau", self.share_tau)
        if tau <= 0:
            raise MetacalError(f"observer.share_tau must be positive, got {tau}")
        corr = _finite("observer.share_corr", self.share_corr)
        if corr < 0:
            raise MetacalError(f"observer.share_corr must be >= 0, got {corr}")
        if self.share_source not in SHARE_SOURCES:
            raise MetacalError(f"observer.share_source must be one of {list(SHARE_SOURCES)}, "
                               f"got {self.share_source!r}")
        object.__setattr__(self, "share_noise", n)
        object.__setattr__(self, "share_tau", tau)
        object.__setattr__(self, "share_corr", corr)
        if self.discretization not in DISCRETIZATIONS:
            raise MetacalError(f"observer.discretization must be one of {list(DISCRETIZATIONS)}, "
                               f"got {self.discretization!r}")

    @property
    def is_diagonal(self) -> bool:
        """True when ``L`` is diagonal (saved as a list of 3 entries)."""
        return bool(np.all(self.L == np.diag(np.diag(self.L))))

    def discrete_gain(self, dt: float) -> np.ndarray:
        """Discrete gain K, (3, 3), dimensionless: ``dt L`` (euler) or ``I - expm(-dt L)``."""
        dt = _finite("dt", dt)
        if dt <= 0:
            raise MetacalError(f"dt must be positive, got {dt}")
        if self.discretization == "euler":
            return dt * np.array(self.L)
        return np.eye(3) - expm(-dt * np.array(self.L))

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, ObserverGains) and self.discretization == other.discretization
                and np.array_equal(self.L, other.L) and self._share() == other._share())

    def _share(self) -> tuple:
        return self.share_noise, self.share_tau, self.share_corr, self.share_source

    def __hash__(self):
        return hash((self.L.tobytes(), self.discretization, self._share()))

    def __repr__(self):
        share = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items()
                          if k.startswith("share_"))
        return (f"ObserverGains(L={self.to_dict()['L']!r}, discretization={self.discretization!r}, "
                f"{share})")

    def to_dict(self) -> dict:
        """This section as a plain mapping (the keys of its TOML table)."""
        L = [float(v) for v in np.diag(self.L)] if self.is_diagonal else self.L.tolist()
        return {"L": L, "discretization": self.discretization, "share_noise": self.share_noise,
                "share_tau": self.share_tau, "share_corr": self.share_corr,
                "share_source": self.share_source}


@dataclass(frozen=True)
class AdaptiveGains:
    """Concurrent-learning law gains (SI; see module docstring for units)."""

    P: float | tuple[float, ...] = 1.0
    n_c: int = 10
    leakage: float = 0.0
    theta_max: float = 50.0

    def __post_init__(self):
        if isinstance(self.P, list | tuple | np.ndarray):
            flat = np.asarray(self.P, dtype=object).reshape(-1)
            p = tuple(_finite("adaptive.P", v) for v in flat)
            if len(p) == 0 or len(p) % 3:
                raise MetacalError(f"adaptive.P list must have length 3k (k >= 1), got {len(p)}")
            if min(p) <= 0:
                raise MetacalError("adaptive.P entries must be positive")
        else:
            p = _finite("adaptive.P", self.P)
            if p <= 0:
                raise MetacalError(f"adaptive.P must be positive, got {p}")
        object.__setattr__(self, "P", p)
        n_c = _number("adaptive.n_c", self.n_c, integer=True)
        if not 1 <= n_c <= N_C_MAX:
            raise MetacalError(f"adaptive.n_c must be in [1, {N_C_MAX}] samples, got {n_c}")
        object.__setattr__(self, "n_c", n_c)
        v = _finite("adaptive.leakage", self.leakage)
        if v < 0:
            raise MetacalError(f"adaptive.leakage must be >= 0, got {v}")
        object.__setattr__(self, "leakage", v)
        tm = _number("adaptive.theta_max", self.theta_max)
        if tm <= 0:
            raise MetacalError(f"adaptive.theta_max must be positive (inf = no projection), "
                               f"got {tm}")
        object.__setattr__(self, "theta_max", tm)

    def P_matrix(self, n_theta: int) -> np.ndarray:
        """Adaptation gain as a diagonal (n_theta, n_theta) array."""
        if isinstance(self.P, tuple):
            if len(self.P) != n_theta:
                raise MetacalError(f"adaptive.P has {len(self.P)} entries, the model has "
                                   f"{n_theta} parameters")
            return np.diag(self.P)
        return self.P * np.eye(n_theta)

    def to_dict(self) -> dict:
        """This section as a plain mapping (the keys of its TOML table)."""
        d = dataclasses.asdict(self)
        if isinstance(self.P, tuple):
            d["P"] = list(self.P)
        return d


@dataclass(frozen=True)
class L1Gains:
    """L1 adaptive estimator: predictor pole ``a_s`` (1/s, < 0), low-pass ``cutoff`` (rad/s)."""

    a_s: float = -2.0
    cutoff: float = 5.0

    def __post_init__(self):
        a_s, cutoff = _finite("l1.a_s", self.a_s), _finite("l1.cutoff", self.cutoff)
        if a_s >= 0:
            raise MetacalError(f"l1.a_s must be negative, got {a_s}")
        if cutoff <= 0:
            raise MetacalError(f"l1.cutoff must be positive, got {cutoff}")
        object.__setattr__(self, "a_s", a_s)
        object.__setattr__(self, "cutoff", cutoff)

    def to_dict(self) -> dict:
        """This section as a plain mapping (the keys of its TOML table)."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class LSGains:
    """Regularised recursive least squares: ridge ``lam`` (> 0), ``forgetting`` in (0, 1],
    covariance bound ``trace(P) <= cov_bound / lam`` (``cov_bound`` > 0; the covariance starts
    at ``I / lam``, so the default 10 allows ten times the initial per-feature variance)."""

    lam: float = 0.01
    forgetting: float = 0.98
    cov_bound: float = 10.0

    def __post_init__(self):
        lam, lf = _finite("ls.lam", self.lam), _finite("ls.forgetting", self.forgetting)
        cb = _finite("ls.cov_bound", self.cov_bound)
        if lam <= 0:
            raise MetacalError(f"ls.lam must be positive, got {lam}")
        if not 0 < lf <= 1:
            raise MetacalError(f"ls.forgetting must be in (0, 1], got {lf}")
        if cb <= 0:
            raise MetacalError(f"ls.cov_bound must be positive, got {cb}")
        object.__setattr__(self, "lam", lam)
        object.__setattr__(self, "forgetting", lf)
        object.__setattr__(self, "cov_bound", cb)

    def to_dict(self) -> dict:
        """This section as a plain mapping (the keys of its TOML table)."""
        return dataclasses.asdict(self)


_SECTIONS = {"observer": ObserverGains, "adaptive": AdaptiveGains, "l1": L1Gains, "ls": LSGains}


@dataclass(frozen=True)
class Gains:
    """All estimator gains plus the sample time ``dt`` (s). Frozen; validated on creation."""

    dt: float = DEFAULT_PERIOD
    observer: ObserverGains = field(default_factory=ObserverGains)
    adaptive: AdaptiveGains = field(default_factory=AdaptiveGains)
    l1: L1Gains = field(default_factory=L1Gains)
    ls: LSGains = field(default_factory=LSGains)

    def __post_init__(self):
        dt = _finite("dt", self.dt)
        if dt <= 0:
            raise MetacalError(f"dt must be positive, got {dt}")
        object.__setattr__(self, "dt", dt)
        for name, cls in _SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise MetacalError(f"{name} must be a table [{name}] (an {cls.__name__})")

    def replace(self, **changes: object) -> Gains:
        """A copy with sections (or ``dt``) replaced (:func:`dataclasses.replace`)."""
        return dataclasses.replace(self, **changes)

    def with_values(self, **values: float) -> Gains:
        """These gains with named gains replaced (the names of the tuning grids): ``L``
        (observer, one scalar for the diagonal, 1/s), ``share_noise``, ``share_tau``,
        ``share_corr``, ``share_source`` (observer), ``P``, ``n_c``, ``leakage``,
        ``theta_max`` (adaptive), ``a_s``, ``cutoff`` (l1), ``lam``, ``forgetting``,
        ``cov_bound`` (ls)."""
        sections = {"observer": {}, "adaptive": {}, "l1": {}, "ls": {}}
        for key, val in values.items():
            if key == "L":
                sections["observer"]["L"] = [float(val)] * 3
                continue
            for name, cls in _SECTIONS.items():
                if key in {f.name for f in dataclasses.fields(cls)}:
                    sections[name][key] = val
                    break
            else:
                raise MetacalError(f"unknown gain {key!r}")
        return self.replace(**{name: dataclasses.replace(getattr(self, name), **kw)
                               for name, kw in sections.items() if kw})

    def to_dict(self) -> dict:
        """This section as a plain mapping (the keys of its TOML table)."""
        d: dict = {"dt": self.dt}
        for name in _SECTIONS:
            d[name] = getattr(self, name).to_dict()
        return d

    @classmethod
    def from_dict(cls, data: dict) -> Gains:
        """Build from a plain mapping (a gains file's tables); unknown keys are rejected
        (:func:`metacal.config.from_mapping`)."""
        from metacal.config import from_mapping

        if not isinstance(data, dict):
            raise MetacalError("gains must be a table")
        unknown = sorted(set(data) - {"dt", *_SECTIONS})
        if unknown:
            raise MetacalError(f"unknown gains key(s): {', '.join(map(str, unknown))}; "
                               f"allowed: dt, {', '.join(_SECTIONS)}")
        return from_mapping(cls, data, "gains")

    def save_toml(self, path: str | Path) -> None:
        """Write the gains file (module docstring) atomically (:func:`metacal.io.save_toml`)."""
        save_toml(path, self.to_dict())

    @classmethod
    def load_toml(cls, path: str | Path) -> Gains:
        """Read a gains file; every error is one line naming the file."""
        path = Path(path)
        data = read_toml(path, "gains file")
        try:
            return cls.from_dict(data)
        except MetacalError as exc:
            raise MetacalError(f"{path}: {exc}") from None


DEFAULT_GAINS = Gains()
"""The shipped defaults (the schema values in the module docstring)."""


# the sample-time checks live in metacal.symbolic.period; importable from here too
from metacal.symbolic.period import Rederived as Rederived  # noqa: E402
from metacal.symbolic.period import check_period as check_period  # noqa: E402
from metacal.symbolic.period import rederive_at_period as rederive_at_period  # noqa: E402
