"""Flight logs (``docs/formats.md``) read onto one grid and run causally through an estimator:
what ``metacal estimate``, ``tune``, ``evaluate --logs`` and ``train --logs`` share."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.api.vehicles import require_certified
from metacal.formats.flightlog import FlightLog, load_flight_log
from metacal.formats.thrustmap import apply_calibration, load_calibration
from metacal.symbolic.gains import Gains
from metacal.symbolic.measurement import Measurement

if TYPE_CHECKING:
    from metacal.symbolic.estimators import Estimator
    from metacal.symbolic.params import QuadParams

PathLike = str | Path

MIN_LOG_SAMPLES = 10
"""Fewest samples (on the log's grid) a flight log needs to be run and scored: below it no
estimator leaves its start-up and no error statistic means anything."""


def run_estimator_on_log(est: Estimator, log: FlightLog, params: QuadParams,
                         rotor: np.ndarray | None = None,
                         gains: list[Gains] | None = None) -> np.ndarray:
    """Run ``est`` causally over ``log``: (T, 3) d_hat, m/s^2 world. Invalid samples are NaN
    in the log's measured signals, so the estimator holds its state there. ``rotor`` (T, 4) N
    overrides the log's rotor thrusts (e.g. calibrated from throttle). With ``gains`` (a list
    of B gain sets sharing dt and n_c) the log runs once per set as one batch and the result
    is (B, T, 3). The input applied over ``[t_{k-1}, t_k)`` is ``rotor[k-1]``; before the
    first sample, hover thrust."""
    T = log.samples
    rotor = log.rotor_thrust() if rotor is None else rotor
    B = 1 if gains is None else len(gains)
    hover = np.full((B, 4), params.hover_thrust)
    accel = log.get("accel") if est.track == "imu" else None
    est.reset(B, gains)
    out = np.zeros((B, T, 3))

    def rows(x: np.ndarray, k: int) -> np.ndarray:
        return np.repeat(x[k:k + 1], B, axis=0)

    for k in range(T):
        m = Measurement(float(log["t"][k]), rows(log["p"], k), rows(log["v"], k),
                        rows(log["q"], k), rows(log["omega"], k),
                        rows(accel, k) if accel is not None else None)
        out[:, k] = est.step(m, rows(rotor, k - 1) if k else hover)
    return out[0] if gains is None else out


def run_estimator_on_logs(est: Estimator, logs: Sequence[FlightLog], params: QuadParams,
                          index: Sequence[int], gains: list[Gains]) -> np.ndarray:
    """Run ``est`` causally over several logs as one batch: entry ``b`` runs over
    ``logs[index[b]]`` with ``gains[b]`` (all sharing dt and n_c), so every candidate on
    every log costs one Function call per time step. Returns (B, T_max, 3) d_hat, m/s^2
    world; the rows past a log's end are NaN. The inputs are those of
    :func:`run_estimator_on_log` (which gives the same numbers one log at a time)."""
    index = np.asarray(index, dtype=int)
    if len(gains) != index.size:
        raise MetacalError(f"{len(gains)} gain sets for {index.size} batch entries")
    T = max(log.samples for log in logs)
    imu = est.track == "imu"

    def stacked(key_or_fn: str | Callable[[FlightLog], np.ndarray]) -> np.ndarray:
        rows = []
        for log in logs:
            x = key_or_fn(log) if callable(key_or_fn) else log[key_or_fn]
            pad = np.full((T - x.shape[0],) + x.shape[1:], np.nan)
            rows.append(np.concatenate([x, pad]))
        return np.stack(rows)

    sig = {k: stacked(k) for k in ("t", "p", "v", "q", "omega")}
    accel = stacked(lambda log: log["accel"]) if imu else None
    rotor = stacked(lambda log: log.rotor_thrust())
    B = index.size
    hover = np.full((B, 4), params.hover_thrust)
    est.reset(B, list(gains))
    out = np.full((B, T, 3), np.nan)
    ends = np.array([log.samples for log in logs])[index]
    for k in range(T):
        m = Measurement(float(np.nanmax(sig["t"][:, k])), sig["p"][index, k],
                        sig["v"][index, k], sig["q"][index, k], sig["omega"][index, k],
                        accel[index, k] if imu else None)
        out[:, k] = est.step(m, rotor[index, k - 1] if k else hover)
    out[np.arange(T)[None, :] >= ends[:, None]] = np.nan
    return out


def gains_at_rate(gains: Gains | None, dt: float, method: str, k: int | None,
                  where: str = "") -> tuple[Gains, str]:
    """``gains`` (or the defaults) at the log's sample time ``dt``. Gains made for another
    rate are re-derived at ``dt`` on purpose (the continuous-time gains kept) by
    :func:`metacal.symbolic.period.rederive_at_period`, which re-runs every sample-time
    certificate of ``method``: an uncertified result is a one-line error. Returns
    (gains, note or ""). Gains already at ``dt`` have the same certificates run there
    (:func:`require_certified`)."""
    from metacal.symbolic.gains import DEFAULT_GAINS
    from metacal.symbolic.period import rederive_at_period

    base = gains or DEFAULT_GAINS
    if abs(base.dt - dt) <= 1e-9 * max(dt, 1.0):
        require_certified(method, gains, k, where)
        return base, ""
    try:
        r = rederive_at_period(base, dt, where="the log's", method=method, k=k)
    except MetacalError as exc:
        raise MetacalError(f"{where}{exc}: re-tune with `metacal tune`") from None
    return r.gains, r.message


RATE_TOLERANCE = 0.01
"""Relative tolerance (1 %): logs whose longest and shortest sample times differ by at most
this fraction of the shortest count as one rate (time-stamp jitter), and :func:`load_logs`
resamples them to their median rate."""


def common_rate(dts: Sequence[float]) -> tuple[float, str]:
    """The rate (Hz) logs with sample times ``dts`` (s) are read at and the note to say on
    stderr (empty when they already share one sample time): within :data:`RATE_TOLERANCE`
    of each other, the median rate; otherwise the lowest rate (no log is upsampled)."""
    dts = np.asarray(dts, dtype=float)
    med = float(np.median(dts))
    if np.ptp(dts) <= 1e-9 * med:
        return 1.0 / med, ""
    if np.ptp(dts) <= RATE_TOLERANCE * float(dts.min()):
        return 1.0 / med, (f"the logs' sample times {dts.min():.6g}..{dts.max():.6g} s agree "
                           f"within {RATE_TOLERANCE:.0%}: resampled to one rate, "
                           f"{1 / med:.6g} Hz")
    rate = 1.0 / float(dts.max())
    return rate, (f"the logs have different sample times {dts.min():.6g}..{dts.max():.6g} s: "
                  f"resampled to the lowest rate, {rate:.6g} Hz (--rate to choose)")


def load_logs(paths: Sequence[PathLike], calibration: PathLike | None = None,
              rate: float | None = None,
              check: bool = True) -> list[FlightLog]:
    """Flight logs read onto one grid at ``rate`` Hz; by default at :func:`common_rate` of
    their recorded sample times (said once on stderr when a log is resampled for it).
    Throttle-only logs are given thrust by ``calibration`` (path or None); plausibility is
    checked unless ``check`` is false."""
    from metacal.api.progress import progress

    cal = load_calibration(calibration)
    logs = [load_flight_log(p, rate=rate, check=check) for p in paths]
    if rate is None and logs:
        common, note = common_rate([log.dt for log in logs])
        if note:
            progress(note)
            logs = [log if abs(log.dt * common - 1) <= 1e-9
                    else load_flight_log(p, rate=common, check=check)
                    for p, log in zip(paths, logs, strict=True)]
    for path, log in zip(paths, logs, strict=True):
        if len(log.t) < MIN_LOG_SAMPLES:
            raise MetacalError(f"{path}: {len(log.t)} samples, fewer than the "
                               f"{MIN_LOG_SAMPLES} a log needs to be scored")
    return [apply_calibration(log, cal) for log in logs]


def log_vehicle(logs: Sequence[FlightLog], spec: PathLike | None = None
                ) -> tuple[list[FlightLog], QuadParams]:
    """The vehicle of ``logs`` and the logs carrying it: ``spec`` (a preset or vehicle TOML,
    :func:`metacal.api.vehicles.vehicle`) when given, else the vehicle embedded in the logs
    (``vehicle``, else an existing ``vehicle_file``), else the ``paper`` preset; the mass is
    each log's own. A log whose embedded vehicle differs from ``spec`` (any parameter but
    the mass) is an error naming both. The returned logs embed the chosen vehicle, so every
    label and reference of them (:func:`metacal.formats.flightlog.log_params`) uses it.
    Returns (logs, the vehicle with the first log's mass)."""
    import dataclasses

    from metacal.api.vehicles import vehicle
    from metacal.symbolic.params import QuadParams as Params

    def embedded(log: FlightLog) -> tuple[Params | None, str]:
        if log.vehicle is not None:
            return Params.from_dict(log.vehicle), "the vehicle embedded in"
        if log.vehicle_file:
            if not Path(log.vehicle_file).is_file():
                if spec is None:
                    raise MetacalError(f"{log.path} refers to the vehicle file "
                                       f"{log.vehicle_file}, which does not exist: pass "
                                       "--vehicle")
                return None, ""
            return Params.load_toml(log.vehicle_file), f"its vehicle file {log.vehicle_file} of"
        return None, ""

    def differing(a: Params, b: Params) -> list[str]:
        da, db = a.to_dict(), b.to_dict()
        return [k for k in da if k not in ("mass", "name") and da[k] != db.get(k)]

    found = [(log, *embedded(log)) for log in logs]
    if spec is not None:
        base = vehicle(spec)
        for log, emb, what in found:
            if emb is not None and differing(base, emb):
                keys = differing(base, emb)
                raise MetacalError(
                    f"--vehicle {spec} conflicts with {what} {log.path} ({keys[0]} "
                    f"{getattr(base, keys[0])} vs {getattr(emb, keys[0])}): give the log's "
                    "vehicle or none")
    else:
        own = [(log, emb) for log, emb, _ in found if emb is not None]
        base = own[0][1] if own else vehicle("paper")
        for log, emb in own[1:]:
            if differing(base, emb):
                raise MetacalError(f"the logs {own[0][0].path} and {log.path} embed different "
                                   "vehicles: pass --vehicle")
    out = []
    for log in logs:
        try:
            p = base.replace(mass=log.mass)
        except MetacalError as exc:
            raise MetacalError(f"{log.path}: {exc} with the log's mass {log.mass:g} kg: pass "
                               "--vehicle (a preset or vehicle TOML)") from None
        out.append(dataclasses.replace(log, vehicle=p.to_dict()))
    return out, Params.from_dict(out[0].vehicle)


def log_track(logs: Sequence[FlightLog], track: str | None = None) -> str:
    """The measurement track for ``logs``: ``track`` if given (``imu`` needs an
    accelerometer in every log), else ``imu`` when every log has one, else ``velocity``."""
    every = all(log.has_accel for log in logs)
    if track is None:
        return "imu" if every else "velocity"
    if track == "imu" and not every:
        raise MetacalError("--track imu needs an accelerometer ('accel' array) in every log")
    return track


def log_datasets(logs: Sequence[PathLike], val_logs: Sequence[PathLike] | None,
                 directory: PathLike, *,
                 track: str | None = None, labels: str = "auto", chunk: int = 250,
                 calibration: PathLike | None = None, rate: float | None = None,
                 check: bool = True, vehicle: PathLike | None = None
                 ) -> tuple[Path, Path]:
    """Training and validation datasets from flight logs (split by flight,
    :func:`metacal.training.logs.split_by_flight`; labels with the vehicle of
    :func:`log_vehicle`) written to ``directory/{train,val}.npz``; returns their paths."""
    from metacal.training.logs import split_by_flight, write_log_datasets

    train_p, val_p = split_by_flight(logs, val_logs)
    read, _ = log_vehicle(load_logs([*train_p, *val_p], calibration, rate, check), vehicle)
    return write_log_datasets(read[:len(train_p)], read[len(train_p):], Path(directory),
                              log_track(read, track), labels, chunk)
