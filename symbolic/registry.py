"""Estimator registry: every fact about an estimator that is not its equations.

For each name (:data:`REGISTRY`, an :class:`EstimatorInfo`): what it needs besides the
measurement (a learned representation or drag model), the gain blocks of its step Function
(declared here once: the builder in :mod:`metacal.symbolic.observers` creates exactly these
symbols, in this order, and :func:`param_vector` fills them from
:class:`~metacal.symbolic.gains.Gains`), its tuning grid, the paper's gains per benchmark
scenario, a label for tables and the kind of sample-time certificate its discrete laws have.

Gain blocks (:data:`BLOCKS`; sizes may depend on the basis size ``k`` of the
representation; all values are derived from the gains at ``gains.dt``):

============= ======= ==========================================================================
block         size    value
============= ======= ==========================================================================
K             9       discrete observer gain, column-major 3x3: ``ObserverGains.discrete_gain``
P             3k      diagonal of the concurrent-learning adaptation gain ``adaptive.P``
leakage       1       sigma, 1/s
theta_max     1       projection radius on ``||theta||``; ``inf`` (no projection) is passed as
                      :data:`THETA_MAX_NUMERIC` so the generated C sees a finite number
a_s           1       L1 predictor pole, 1/s
lowpass_alpha 1       L1 output low-pass ``1 - exp(-cutoff dt)``
lam           1       ridge regularisation ``ls.lam``; the RLS covariance starts at ``I / lam``
forgetting    1       RLS forgetting factor per sample
p_max         1       RLS covariance trace bound ``ls.cov_bound / lam`` (``cov_bound`` = 10 by
                      default: ten times the initial per-feature variance ``1 / lam``)
share_noise   1       noise variance of ``d_meas`` that sets its share in a ``meta-*`` output,
                      ``observer.share_noise`` ((m/s^2)^2; 0 by default: no share; measured
                      by ``metacal tune --logs``)
share_alpha   1       the residual variance's averaging step ``min(1, dt / share_tau)``
share_phi     1       the residual's correlation per sample ``exp(-dt / share_corr)`` (0 at
                      ``share_corr = 0``: uncorrelated)
share_raw     1       1 when the shared measurement is the raw one (``share_source = "raw"``),
                      else 0
============= ======= ==========================================================================

Certificate kinds (:func:`sample_time_certified`): ``observer`` -- the observer map
``I - K`` is a contraction at ``dt`` (:func:`metacal.symbolic.stability.certify_observer`);
``cl`` -- the Euler step of the concurrent-learning law is a contraction for every admissible
feature value, ``dt (P s_max + sigma) < 2`` with ``s_max = n_c k`` (tanh features,
``|phi_j| <= 1``; the law scales its step back to that excitation when a feature exceeds the
bound, :mod:`metacal.symbolic.observers`, so it holds for a linear block too). Estimators
without gains, or whose laws are contractions by construction
(``mean-n``, the L1 predictor with ``a_s < 0``, RLS with forgetting), have none.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from metacal import MetacalError
from metacal.symbolic.gains import Gains

REPRESENTATION = "representation"
DRAG_MODEL = "drag_model"
THETA_MAX_NUMERIC = 1e12
"""``adaptive.theta_max = inf`` (no projection) as the finite number the step Function gets."""


@dataclass(frozen=True)
class GainBlock:
    """One run-time parameter block of an estimator step Function (module table).

    ``size(k)`` its length for a representation of ``k`` features (``k`` None without one);
    ``value(gains, size)`` the (size,) values from ``gains`` at ``gains.dt``.
    """

    name: str
    doc: str
    size: Callable[[int | None], int]
    value: Callable[[Gains, int], object]


def _one(fn: Callable[[Gains], object]) -> Callable[[Gains, int], list]:
    return lambda g, n: [fn(g)]


BLOCKS: dict[str, GainBlock] = {b.name: b for b in (
    GainBlock("K", "discrete observer gain (3x3, column-major), dimensionless",
              lambda k: 9, lambda g, n: g.observer.discrete_gain(g.dt).reshape(-1, order="F")),
    GainBlock("P", "concurrent-learning adaptation gain (diagonal, 3k)",
              lambda k: 3 * k, lambda g, n: np.diag(g.adaptive.P_matrix(n))),
    GainBlock("leakage", "leakage sigma, 1/s", lambda k: 1, _one(lambda g: g.adaptive.leakage)),
    GainBlock("theta_max", "projection radius on ||theta|| (inf -> THETA_MAX_NUMERIC)",
              lambda k: 1, _one(lambda g: min(g.adaptive.theta_max, THETA_MAX_NUMERIC))),
    GainBlock("a_s", "L1 predictor pole, 1/s", lambda k: 1, _one(lambda g: g.l1.a_s)),
    GainBlock("lowpass_alpha", "L1 output low-pass 1 - exp(-cutoff dt)", lambda k: 1,
              _one(lambda g: 1 - np.exp(-g.l1.cutoff * g.dt))),
    GainBlock("lam", "ridge regularisation; RLS covariance starts at I / lam", lambda k: 1,
              _one(lambda g: g.ls.lam)),
    GainBlock("forgetting", "RLS forgetting factor per sample", lambda k: 1,
              _one(lambda g: g.ls.forgetting)),
    GainBlock("p_max", "RLS covariance trace bound ls.cov_bound / lam", lambda k: 1,
              _one(lambda g: g.ls.cov_bound / g.ls.lam)),
    GainBlock("share_noise", "noise variance of d_meas for its share in the output, (m/s^2)^2",
              lambda k: 1, _one(lambda g: g.observer.share_noise)),
    GainBlock("share_alpha", "averaging step of the residual variance min(1, dt / share_tau)",
              lambda k: 1, _one(lambda g: min(1.0, g.dt / g.observer.share_tau))),
    GainBlock("share_phi", "residual correlation per sample exp(-dt / share_corr), 0 at 0",
              lambda k: 1, _one(lambda g: float(np.exp(-g.dt / g.observer.share_corr))
                                if g.observer.share_corr > 0 else 0.0)),
    GainBlock("share_raw", "1: the raw disturbance measurement is shared, 0: the filtered one",
              lambda k: 1, _one(lambda g: float(g.observer.share_source == "raw"))),
)}


@dataclass(frozen=True)
class EstimatorInfo:
    """Registry entry of one estimator (module docstring).

    ``needs``: None, :data:`REPRESENTATION` or :data:`DRAG_MODEL`; ``blocks``: gain block
    names of the step Function in parameter-vector order; ``grid``: tuning gain -> values
    (names of :meth:`metacal.symbolic.gains.Gains.with_values`); ``paper``: benchmark scenario ->
    the paper's gains; ``certificate``: kinds of sample-time certificate; ``benchmark``: part
    of the default method list of the benchmarks.
    """

    name: str
    label: str
    needs: str | None = None
    blocks: tuple[str, ...] = ()
    grid: dict = field(default_factory=dict)
    paper: dict = field(default_factory=dict)
    certificate: tuple[str, ...] = ()
    benchmark: bool = True


_L = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 48.0)          # observer bandwidth, 1/s
_P = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0)     # adaptation gain
_NC = (2, 5, 20)                                      # concurrent-learning buffer, samples
_CL = ("P", "leakage", "theta_max")
_RLS = ("lam", "forgetting", "p_max", "theta_max")
SHARE_BLOCKS = ("share_noise", "share_alpha", "share_phi", "share_raw")
"""The gain blocks of the measurement share of every ``meta-*`` output, in this order."""


def _paper(table1: dict, push: dict) -> dict:
    return {"table1": table1, "push": push}


# The paper's gains per benchmark (docs/paper.md). Their Meta-LS-FC solved a ridge problem over
# the 10-sample buffer every step; our meta-ls-fc is recursive, so a forgetting factor of 0.9
# (memory ~ 10 samples) stands in for it.
REGISTRY: dict[str, EstimatorInfo] = {e.name: e for e in (
    EstimatorInfo("none", "none (no estimator)", paper=_paper({}, {})),
    EstimatorInfo("hold", "hold last d_meas", paper=_paper({}, {})),
    EstimatorInfo("mean-n", "mean of last n", grid={"n_c": (2, 4, 8, 16, 32)},
                  paper=_paper({"n_c": 10}, {"n_c": 5})),
    EstimatorInfo("do", "first-order DO", blocks=("K",), grid={"L": _L},
                  paper=_paper({"L": 2.0}, {"L": 2.0}), certificate=("observer",)),
    EstimatorInfo("vanilla-nn", "vanilla-NN (DO + drag net)", DRAG_MODEL, ("K",),
                  {"L": _L}, _paper({"L": 2.0}, {"L": 2.0}), ("observer",)),
    EstimatorInfo("l1", "L1-adapt", blocks=("a_s", "lowpass_alpha"),
                  grid={"a_s": (-1.0, -2.0, -5.0, -10.0, -20.0, -40.0),
                        "cutoff": (1.0, 2.0, 5.0, 10.0, 20.0, 40.0)},
                  paper=_paper({"a_s": -2.0, "cutoff": 0.25}, {"a_s": -4.0, "cutoff": 0.25})),
    EstimatorInfo("meta-adapt", "meta-adapt", REPRESENTATION, (*_CL, *SHARE_BLOCKS),
                  {"P": _P, "n_c": _NC},
                  _paper({"P": 4.0, "n_c": 10}, {"P": 2.0, "n_c": 5}), ("cl",)),
    EstimatorInfo("meta-adapt-fc", "meta-adapt-FC", REPRESENTATION, (*_CL, "K", *SHARE_BLOCKS),
                  {"P": _P, "n_c": _NC, "L": _L},
                  _paper({"P": 4.0, "n_c": 10, "L": 2.0}, {"P": 2.0, "n_c": 5, "L": 2.0}),
                  ("observer", "cl")),
    EstimatorInfo("meta-ls-fc", "meta-LS-FC", REPRESENTATION, (*_RLS, "K", *SHARE_BLOCKS),
                  {"lam": (0.001, 0.01, 0.1, 1.0), "forgetting": (0.8, 0.9, 0.95, 0.98, 0.995),
                   "L": _L},
                  _paper({"lam": 0.01, "forgetting": 0.9, "L": 2.0},
                         {"lam": 0.01, "forgetting": 0.8, "L": 2.0}), ("observer",)),
    EstimatorInfo("meta-ls-window", "meta-LS-window", REPRESENTATION, ("lam", "K", *SHARE_BLOCKS),
                  {"lam": (0.01, 0.1, 1.0, 10.0), "n_c": (10, 30), "L": (1.0, 2.0, 8.0, 32.0)},
                  _paper({"lam": 0.01, "n_c": 10, "L": 2.0}, {"lam": 0.01, "n_c": 5, "L": 2.0}),
                  ("observer",), benchmark=False),
)}

NAMES: tuple[str, ...] = tuple(REGISTRY)
"""Every estimator name, in registry order."""
BENCHMARK_METHODS: tuple[str, ...] = tuple(n for n, e in REGISTRY.items() if e.benchmark)
"""The default method list of the estimator benchmarks."""
LABELS: dict[str, str] = {n: e.label for n, e in REGISTRY.items()}


def info(name: str) -> EstimatorInfo:
    """The registry entry of ``name``; unknown names raise :class:`MetacalError`."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise MetacalError(f"unknown estimator {name!r}; choose from {', '.join(NAMES)}") from None


def needs(name: str, what: str) -> bool:
    """True when estimator ``name`` needs ``what`` (:data:`REPRESENTATION` or
    :data:`DRAG_MODEL`)."""
    return info(name).needs == what


def block_size(block: str, k: int | None) -> int:
    """Length of gain block ``block`` for a representation of ``k`` features."""
    if block not in BLOCKS:
        raise MetacalError(f"unknown gain block {block!r}")
    if block == "P" and k is None:
        raise MetacalError("gain block P needs the representation's basis size k")
    return BLOCKS[block].size(k)


def param_vector(names: Sequence[str], sizes: Sequence[int], gains: Gains) -> np.ndarray:
    """The run-time parameter vector for blocks ``names`` of ``sizes`` from ``gains``."""
    out = []
    for name, size in zip(names, sizes):
        val = np.asarray(BLOCKS[name].value(gains, size), dtype=float).reshape(-1)
        if val.size != size:
            raise MetacalError(f"gain block {name} has {val.size} entries, expected {size}")
        out.append(val)
    return np.concatenate(out) if out else np.zeros(0)


def sample_time_certified(name: str, gains: Gains, k: int | None) -> tuple[bool, str]:
    """The sample-time certificates of estimator ``name`` at ``gains.dt`` (module docstring);
    ``k`` the basis size (needed by ``cl``). Returns (certified, one-line reason)."""
    kinds = info(name).certificate
    if "observer" in kinds:
        from metacal.symbolic import stability as st  # stability imports gains

        c = st.certify_observer(gains.observer, gains.dt, gamma_dot_bar=1.0)
        if not c.certified:
            return False, f"observer: {c.limiting}"
    if "cl" in kinds:
        if k is None:
            raise MetacalError(f"{name}: the basis size k is needed for its certificate")
        ad = gains.adaptive
        step = gains.dt * (float(np.max(np.diag(ad.P_matrix(3 * k)))) * ad.n_c * k + ad.leakage)
        if step >= 2:
            return False, f"concurrent learning: dt (P s_max + sigma) = {step:.3g} >= 2"
    return True, "certified" if kinds else "no sample-time condition"
