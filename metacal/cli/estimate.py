"""``metacal estimate``: run an estimator causally over a flight log (``docs/formats.md``).

The log is read by :func:`metacal.formats.flightlog.load_flight_log` (resampled to a uniform
grid, gaps marked invalid, plausibility checked unless ``--no-checks``).
Writes ``DIR/estimates.npz`` (``t``, ``d_hat`` (T,3) m/s^2 world, ``valid`` (T,) the log's
valid mask) and
``DIR/metrics.json`` (``estimation_rmse`` against ``d_true`` when the log has it, else against
``d_ref``, :func:`metacal.formats.flightlog.scoring_reference`; ``reference`` names it) and
prints the RMSE. Gains made for another sample time are re-derived at the log's and
re-certified (:func:`gains_at_rate`). The sensing track is ``imu`` when the log has a finite
``accel`` array, otherwise ``velocity`` (or as given by ``--sensing``). The input applied over
``[t_{k-1}, t_k)`` is ``rotor_thrust[k-1]`` (or ``thrust[k-1] / 4`` per rotor); before the
first sample, hover thrust.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.cli.common import (
    LOG_TRACKS,
    add_model_flags,
    estimator_names,
    load_gains,
    load_vehicle,
    positive_float,
    progress,
    saves_config,
)
from metacal.formats.flightlog import REFERENCES, FlightLog, load_flight_log, scoring_reference
from metacal.formats.thrustmap import apply_calibration, load_calibration
from metacal.io import save_json, save_npz
from metacal.sim import metrics
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.measurement import Measurement


def add_arguments(p) -> None:
    p.add_argument("--log", type=Path, required=True, help="flight log .npz")
    p.add_argument("--estimator", required=True, help=f"one of {estimator_names()}")
    add_model_flags(p)
    p.add_argument("--gains", type=Path, default=None,
                   help="estimator gains TOML (default: the built-in defaults)")
    p.add_argument("--vehicle", default="paper", help="preset or vehicle TOML (mass from log)")
    p.add_argument("--sensing", choices=LOG_TRACKS, default=None,
                   help="measurement track (default: imu when the log has accel, else velocity)")
    p.add_argument("--reference", choices=REFERENCES, default="auto",
                   help="score against d_true (simulation) or d_ref (zero-phase low-pass of "
                        "the measured disturbance); auto: d_true when the log has it")
    add_log_arguments(p)
    p.add_argument("--out", type=Path, default=Path("results/estimate"))


def run_estimator_on_log(est, log: FlightLog, params, rotor: np.ndarray | None = None,
                         gains: list | None = None) -> np.ndarray:
    """Run ``est`` causally over ``log``: (T, 3) d_hat, m/s^2 world. Invalid samples are NaN
    in the log's measured signals, so the estimator holds its state there. ``rotor`` (T, 4) N
    overrides the log's rotor thrusts (e.g. calibrated from throttle). With ``gains`` (a list
    of B gain sets sharing dt and n_c) the log runs once per set as one batch and the result
    is (B, T, 3)."""
    T = log.samples
    rotor = log.rotor_thrust() if rotor is None else rotor
    B = 1 if gains is None else len(gains)
    hover = np.full((B, 4), params.hover_thrust)
    accel = log.get("accel") if est.track == "imu" else None
    est.reset(B, gains)
    out = np.zeros((B, T, 3))

    def rows(x, k):
        return np.repeat(x[k:k + 1], B, axis=0)

    for k in range(T):
        m = Measurement(float(log["t"][k]), rows(log["p"], k), rows(log["v"], k),
                        rows(log["q"], k), rows(log["omega"], k),
                        rows(accel, k) if accel is not None else None)
        out[:, k] = est.step(m, rows(rotor, k - 1) if k else hover)
    return out[0] if gains is None else out


def basis_size(method: str, model_dir) -> int | None:
    """The representation's k for the meta-* methods (their certificates need it)."""
    from metacal.symbolic import observers as obs

    if method not in obs.NEEDS_MODEL:
        return None
    from metacal.symbolic import representation as rp

    return rp.load_representation(model_dir or rp.default_model_dir()).k


def gains_at_rate(gains, dt: float, method: str, k: int | None, where: str = ""):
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


def load_logs(paths, calibration=None, rate: float | None = None, check: bool = True
              ) -> list[FlightLog]:
    """Flight logs read onto one grid, throttle-only ones given thrust by ``calibration``
    (path or None); all must share one sample time."""
    cal = load_calibration(calibration)
    logs = [apply_calibration(load_flight_log(p, rate=rate, check=check), cal) for p in paths]
    dts = sorted({round(log.dt, 9) for log in logs})
    if len(dts) > 1:
        raise MetacalError(f"logs have different sample times {dts} s: pass --rate")
    return logs


def add_log_arguments(p) -> None:
    """The flags every command that reads flight logs shares."""
    p.add_argument("--calibration", type=Path, default=None,
                   help="thrust-map file (metacal calibrate) for logs with throttle only "
                        "(default: none)")
    p.add_argument("--rate", type=positive_float, default=None,
                   help="resampling rate of the logs, Hz (default: a uniform log as it is, "
                        "else its median rate)")
    p.add_argument("--no-checks", action="store_true",
                   help="skip the unit and quaternion-order plausibility checks")


def scored_logs(args):
    """``tune``/``evaluate --logs``: (logs, vehicle with the logs' mass, sensing track,
    reference name, [reference (T, 3)] per log) from the shared flags."""
    logs = load_logs(args.logs, args.calibration, args.rate, not args.no_checks)
    params = load_vehicle(args.vehicle).replace(mass=logs[0].mass)
    track = args.sensing or ("imu" if all(log.has_accel for log in logs) else "velocity")
    if track == "imu" and not all(log.has_accel for log in logs):
        raise MetacalError("--sensing imu needs an accelerometer in every log")
    refs = [scoring_reference(log, args.reference) for log in logs]
    names = {name for name, _ in refs}
    if len(names) > 1:
        raise MetacalError("some logs have d_true and some not: pass --reference d_ref")
    return logs, params, track, names.pop(), [r for _, r in refs]


def log_datasets(args) -> tuple[Path, Path]:
    """``train --logs``: the training and validation datasets (split by flight) written to
    ``OUT.data/{train,val}.npz``; returns their paths."""
    from metacal.training.logs import split_by_flight, write_log_datasets

    train_p, val_p = split_by_flight(args.logs, args.val_logs)
    logs = load_logs([*train_p, *val_p], args.calibration, args.rate, not args.no_checks)
    track = args.sensing or ("imu" if all(log.has_accel for log in logs) else "velocity")
    return write_log_datasets(logs[:len(train_p)], logs[len(train_p):],
                              Path(str(args.out) + ".data"), track, args.labels, args.chunk)


@saves_config()
def run(args) -> int:
    log = load_logs([args.log], args.calibration, args.rate, not args.no_checks)[0]
    params = load_vehicle(args.vehicle)
    params = params.replace(mass=log.mass)
    has_accel = log.has_accel
    track = args.sensing or ("imu" if has_accel else "velocity")
    if track == "imu" and not has_accel:
        raise MetacalError(f"{args.log}: --sensing imu needs an 'accel' array")
    gains, note = gains_at_rate(load_gains(args.gains), log.dt, args.estimator,
                                basis_size(args.estimator, args.model))
    if note:
        progress(note)
    est = build_estimator(args.estimator, params, track, gains, args.model, args.drag_model)
    d_hat = run_estimator_on_log(est, log, params)
    result = {"estimator": args.estimator, "track": track, "samples": int(len(d_hat)),
              "missing_samples": int(est.missing[0]), "invalid_log_samples":
              int((~log.valid).sum()), "log": str(args.log)}
    msg = f"{args.estimator} on {args.log} ({track} track, {est.missing[0]} missing samples)"
    ref_name, ref = scoring_reference(log, args.reference)
    e = d_hat - ref
    ok = np.all(np.isfinite(e), axis=1)
    if ok.any():
        result["reference"] = ref_name
        result["estimation_rmse"] = float(metrics.rmse(e[ok]))
        result["estimation_rmse_paper"] = float(metrics.paper_metric(e[ok], 12))
        msg += f": estimation RMSE {result['estimation_rmse']:.4f} m/s^2 against {ref_name}"
    save_npz(args.out / "estimates.npz", t=log.t, d_hat=d_hat, valid=log.valid)
    save_json(args.out / "metrics.json", result)
    print(msg + f" -> {args.out}")
    return 0
