"""Estimates scored against a reference, and method lists by name: what ``metacal tune`` and
``metacal evaluate --logs`` share with the distributed scoring of the benchmarks."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.api import logs as lg
from metacal.api.vehicles import vehicle
from metacal.formats.flightlog import FlightLog, scoring_reference

if TYPE_CHECKING:
    from metacal.symbolic.params import QuadParams

UNTUNED = ("none", "vanilla-nn")
"""Methods ``all`` leaves out of a tuning run: nothing to tune, or a learned model's gains."""


def method_names(spec: str, table: Iterable[str]) -> list[str]:
    """``all`` (every method of ``table`` except :data:`UNTUNED`) or a comma-separated list
    of names of ``table``."""
    table = list(table)
    if spec == "all":
        return [m for m in table if m not in UNTUNED]
    names = [s.strip() for s in spec.split(",") if s.strip()]
    bad = [n for n in names if n not in table]
    if bad or not names:
        raise MetacalError(f"unknown estimator(s) {', '.join(bad) or spec!r}; choose from "
                           f"{', '.join(table)}")
    return names


def scored(d_hat: np.ndarray, ref: np.ndarray) -> float:
    """RMSE (m/s^2) of ``d_hat`` (T, 3) against ``ref`` over the rows where both are finite;
    inf when the estimate is non-finite where the reference is not."""
    ok = np.isfinite(ref).all(axis=1)
    e = d_hat[ok] - ref[ok]
    if not ok.any():
        raise MetacalError("no scored sample (the reference is nowhere finite)")
    if not np.all(np.isfinite(e)):
        return float("inf")
    return float(np.sqrt(np.mean(e ** 2)))


def scored_logs(paths: Sequence[lg.PathLike], vehicle_spec: lg.PathLike = "paper", *,
                track: str | None = None, reference: str = "auto",
                calibration: lg.PathLike | None = None, rate: float | None = None,
                check: bool = True
                ) -> tuple[list[FlightLog], QuadParams, str, str, list[np.ndarray]]:
    """Flight logs ready for scoring: (logs, vehicle with the logs' mass, track, reference
    name, [reference (T, 3)] per log); see :func:`metacal.api.logs.load_logs` and
    :func:`metacal.formats.flightlog.scoring_reference`."""
    logs = lg.load_logs(paths, calibration, rate, check)
    params = vehicle(vehicle_spec).replace(mass=logs[0].mass)
    track = lg.log_track(logs, track)
    refs = [scoring_reference(log, reference) for log in logs]
    names = {name for name, _ in refs}
    if len(names) > 1:
        raise MetacalError("some logs have d_true and some not: pass --reference d_ref")
    return logs, params, track, names.pop(), [r for _, r in refs]


def paired_ratio(r: np.ndarray, r_do: np.ndarray) -> dict:
    """Per-log ratios ``r / r_do``: mean and 95 % Student-t interval of the mean."""
    from scipy import stats

    ratio = np.asarray(r, dtype=float) / np.asarray(r_do, dtype=float)
    m = float(np.mean(ratio))
    if ratio.size < 2:
        return {"mean": m, "ci95": [m, m]}
    half = float(stats.t.ppf(0.975, ratio.size - 1) * np.std(ratio, ddof=1)
                 / np.sqrt(ratio.size))
    return {"mean": m, "ci95": [m - half, m + half]}


def score_methods_on_logs(methods: Sequence[str], logs: Sequence[FlightLog], params: QuadParams,
                          track: str, refs: Sequence[np.ndarray],
                          gains_dir: lg.PathLike | None = None,
                          model: lg.PathLike | None = None,
                          drag_model: lg.PathLike | None = None) -> tuple[dict, dict, dict]:
    """Each method run over every log with the gains ``gains_dir/gains/<method>.toml`` of
    ``metacal tune`` (else the defaults; re-derived at the logs' sample time,
    :func:`metacal.api.logs.gains_at_rate`). Returns (method -> per-log RMSE array,
    method -> where its gains came from, method -> d_hat (T, 3) on the first log)."""
    from metacal.api.vehicles import gains as load_gains
    from metacal.symbolic.estimators import build_estimator

    per, gains_used, first = {}, {}, {}
    for m in methods:
        path = Path(gains_dir) / "gains" / f"{m}.toml" if gains_dir else None
        found = path is not None and path.is_file()
        g, note = lg.gains_at_rate(load_gains(path) if found else None, logs[0].dt, m,
                                   lg.basis_size(m, model), f"{path}: " if path else "")
        gains_used[m] = (str(path) if found else "defaults") + (f" ({note})" if note else "")
        est = build_estimator(m, params, track, g, model, drag_model)
        r = []
        for i, (log, ref) in enumerate(zip(logs, refs, strict=True)):
            d_hat = lg.run_estimator_on_log(est, log, params)
            r.append(scored(d_hat, ref))
            if i == 0:
                first[m] = d_hat
        per[m] = np.array(r)
    return per, gains_used, first
