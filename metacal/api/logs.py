"""Flight logs (``docs/formats.md``) read onto one grid and run causally through an estimator:
what ``metacal estimate``, ``tune``, ``evaluate --logs`` and ``train --logs`` share."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.formats.flightlog import FlightLog, load_flight_log
from metacal.formats.thrustmap import apply_calibration, load_calibration
from metacal.symbolic.gains import Gains
from metacal.symbolic.measurement import Measurement

if TYPE_CHECKING:
    from metacal.symbolic.estimators import Estimator
    from metacal.symbolic.params import QuadParams

PathLike = str | Path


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


def basis_size(method: str, model_dir: PathLike | None) -> int | None:
    """The representation's k for the methods that need one (their certificates need it);
    None for the others."""
    from metacal.symbolic import registry

    if not registry.needs(method, registry.REPRESENTATION):
        return None
    from metacal.symbolic import representation as rp

    return rp.load_representation(model_dir or rp.default_model_dir()).k


def gains_at_rate(gains: Gains | None, dt: float, method: str, k: int | None,
                  where: str = "") -> tuple[Gains, str]:
    """``gains`` (or the defaults) at the log's sample time ``dt``. Gains made for another
    rate are re-derived at ``dt`` on purpose (the continuous-time gains kept) by
    :func:`metacal.symbolic.period.rederive_at_period`, which re-runs every sample-time
    certificate of ``method``: an uncertified result is a one-line error. Returns
    (gains, note or "")."""
    from metacal.symbolic.gains import DEFAULT_GAINS
    from metacal.symbolic.period import rederive_at_period

    base = gains or DEFAULT_GAINS
    if abs(base.dt - dt) <= 1e-9 * max(dt, 1.0):
        return base, ""
    try:
        r = rederive_at_period(base, dt, where="the log's", method=method, k=k)
    except MetacalError as exc:
        raise MetacalError(f"{where}{exc}: re-tune with `metacal tune`") from None
    return r.gains, r.message


def load_logs(paths: Sequence[PathLike], calibration: PathLike | None = None,
              rate: float | None = None,
              check: bool = True) -> list[FlightLog]:
    """Flight logs read onto one grid (``rate`` Hz, default: as recorded), throttle-only
    ones given thrust by ``calibration`` (path or None), plausibility checked unless
    ``check`` is false; all must share one sample time."""
    cal = load_calibration(calibration)
    logs = [apply_calibration(load_flight_log(p, rate=rate, check=check), cal) for p in paths]
    dts = sorted({round(log.dt, 9) for log in logs})
    if len(dts) > 1:
        raise MetacalError(f"logs have different sample times {dts} s: pass --rate")
    return logs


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
                 out: PathLike, *,
                 track: str | None = None, labels: str = "auto", chunk: int = 250,
                 calibration: PathLike | None = None, rate: float | None = None,
                 check: bool = True
                 ) -> tuple[Path, Path]:
    """Training and validation datasets from flight logs (split by flight,
    :func:`metacal.training.logs.split_by_flight`) written to ``OUT.data/{train,val}.npz``;
    returns their paths."""
    from metacal.training.logs import split_by_flight, write_log_datasets

    train_p, val_p = split_by_flight(logs, val_logs)
    read = load_logs([*train_p, *val_p], calibration, rate, check)
    return write_log_datasets(read[:len(train_p)], read[len(train_p):],
                              Path(str(out) + ".data"), log_track(read, track), labels, chunk)
