"""Confidence intervals of paired comparisons: the one Student-t interval (``scipy.stats``)
that every report of the package uses (``metacal evaluate --logs``, the benchmark reports,
the scenario tables, the leave-one-condition-out driver).

- :func:`mean_interval`: the mean of ``n`` values and its two-sided Student-t interval
  ``mean -+ t_{(1+level)/2, n-1} s / sqrt(n)`` (``scipy.stats.t.interval`` with the
  standard error ``scipy.stats.sem``).
- :func:`difference_interval`: :func:`mean_interval` of the paired differences ``a - b``.
- :func:`ratio_interval`: paired ratios ``a / b`` on the log scale: the interval of the mean
  of ``log(a / b)`` mapped back by ``exp``, so the centre is the geometric mean of the
  ratios and both bounds are positive.

Pairs with a non-finite value (or, for ratios, a non-positive one) are dropped. Fewer than
two pairs: the interval is undefined and ``low``/``high`` are None (the centre is still given
when there is one pair; nothing is given with none); a zero spread gives a zero-width
interval at the centre.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

Values = Iterable[float] | np.ndarray

LEVEL = 0.95
"""The confidence level of every reported interval."""


def mean_interval(values: Values, level: float = LEVEL) -> dict:
    """``{"mean", "low", "high", "n", "level"}`` of the finite ``values`` (module
    docstring); ``low``/``high`` None when fewer than two values are finite."""
    from scipy import stats

    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    out = {"mean": None, "low": None, "high": None, "n": int(v.size), "level": level}
    if v.size == 0:
        return out
    mean = float(np.mean(v))
    out["mean"] = mean
    if v.size < 2:
        return out
    sem = float(stats.sem(v))
    if sem == 0.0:
        out.update(low=mean, high=mean)
        return out
    low, high = stats.t.interval(level, v.size - 1, loc=mean, scale=sem)
    out.update(low=float(low), high=float(high))
    return out


def _pairs(a: Values, b: Values) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired values need equal lengths, got {a.size} and {b.size}")
    return a, b


def difference_interval(a: Values, b: Values, level: float = LEVEL) -> dict:
    """:func:`mean_interval` of the paired differences ``a - b``."""
    a, b = _pairs(a, b)
    ok = np.isfinite(a) & np.isfinite(b)
    return mean_interval(a[ok] - b[ok], level)


def ratio_interval(a: Values, b: Values, level: float = LEVEL) -> dict:
    """Paired ratios ``a / b`` on the log scale (module docstring): ``mean`` the geometric
    mean of the ratios, ``low``/``high`` the exponentiated interval of the mean log ratio
    (positive), ``n`` the pairs used."""
    a, b = _pairs(a, b)
    ok = np.isfinite(a) & np.isfinite(b) & (a > 0) & (b > 0)
    r = mean_interval(np.log(a[ok] / b[ok]), level)
    for key in ("mean", "low", "high"):
        if r[key] is not None:
            r[key] = float(np.exp(r[key]))
    return r


def format_interval(r: dict, digits: int = 3) -> str:
    """``mean [low, high]`` (``mean [n < 2]`` when undefined; ``n/a`` with no value)."""
    if r.get("mean") is None:
        return "n/a"
    if r.get("low") is None:
        return f"{r['mean']:.{digits}f} [n < 2]"
    return f"{r['mean']:.{digits}f} [{r['low']:.{digits}f}, {r['high']:.{digits}f}]"
