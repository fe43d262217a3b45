"""Table cells of the benchmark reports (numbers as text)."""

from __future__ import annotations


def mean_of(row: dict, key: str):
    """``row[key]``, or its ``mean`` when it is a {mean, std} dict."""
    v = row.get(key)
    if isinstance(v, dict):
        v = v.get("mean")
    return v


def fmt(x, nd: int = 3) -> str:
    """``x`` with ``nd`` decimals; a dash for None."""
    return "–" if x is None else f"{x:.{nd}f}"


def pm(d: dict | None, nd: int = 3) -> str:
    """``mean ± std`` of a {mean, std} dict; a dash when missing."""
    if not d or d.get("mean") is None:
        return "–"
    return f"{d['mean']:.{nd}f} ± {d['std']:.{nd}f}"


def delta_cell(p: dict | None, nd: int = 3) -> str:
    """``+0.012 [+0.010, +0.014] (+5.1 %)``, ``... tie`` when the interval contains 0."""
    if not p or p.get("mean") is None:
        return "–"
    rel = "" if p.get("relative") is None else f" ({100 * p['relative']:+.1f} %)"
    if p.get("low") is None:
        return f"{p['mean']:+.{nd}f}{rel}"
    cell = f"{p['mean']:+.{nd}f} [{p['low']:+.{nd}f}, {p['high']:+.{nd}f}]{rel}"
    return cell + (" **tie**" if p["tie"] else "")
