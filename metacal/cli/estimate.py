"""``metacal estimate``: run an estimator causally over a flight log (``docs/formats.md``).

The log is read by :func:`metacal.formats.flightlog.load_flight_log` (resampled to a uniform
grid, gaps marked invalid, plausibility checked unless ``--no-checks``).
Writes ``DIR/estimates.npz`` (``t``, ``d_hat`` (T,3) m/s^2 world, ``valid`` (T,) the log's
valid mask) and
``DIR/metrics.json`` (``estimation_rmse`` against ``d_true`` when the log has it, else against
``d_ref``, :func:`metacal.formats.flightlog.scoring_reference`; ``reference`` names it) and
prints the RMSE. Gains made for another sample time are re-derived at the log's and
re-certified (:func:`metacal.api.logs.gains_at_rate`). The measurement track is ``imu`` when
the log has a finite ``accel`` array, otherwise ``velocity`` (or as given by ``--track``).
The input applied over ``[t_{k-1}, t_k)`` is ``rotor_thrust[k-1]`` (or ``thrust[k-1] / 4`` per
rotor); before the first sample, hover thrust.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from metacal.api.logs import (
    gains_at_rate,
    load_logs,
    log_track,
    log_vehicle,
    run_estimator_on_log,
)
from metacal.api.progress import progress
from metacal.api.vehicles import basis_size, estimator_gains
from metacal.cli.common import (
    LOG_TRACKS,
    add_log_arguments,
    add_model_flags,
    add_out_flags,
    estimator_names,
    final_out,
    saves_config,
)
from metacal.formats.flightlog import REFERENCES, scoring_reference
from metacal.io import save_json, save_npz
from metacal.sim import metrics
from metacal.symbolic.estimators import build_estimator


def add_arguments(p) -> None:
    p.add_argument("--log", type=Path, required=True, help="flight log .npz")
    p.add_argument("--estimator", required=True, help=f"one of {estimator_names()}")
    add_model_flags(p)
    p.add_argument("--gains", type=Path, default=None,
                   help="estimator gains TOML (default: the gains the model carries for the "
                        "estimator and track, else the built-in defaults)")
    p.add_argument("--vehicle", default=None,
                   help="preset or vehicle TOML (mass from the log; default: the log's "
                        "embedded vehicle, else paper; a conflict with it is an error)")
    p.add_argument("--track", choices=LOG_TRACKS, default=None,
                   help="measurement track (default: imu when the log has accel, else velocity)")
    p.add_argument("--reference", choices=REFERENCES, default="auto",
                   help="score against d_true (simulation) or d_ref (zero-phase low-pass of "
                        "the measured disturbance); auto: d_true when the log has it")
    add_log_arguments(p)
    add_out_flags(p, "results/estimate")


@saves_config()
def run(args) -> int:
    logs, params = log_vehicle(load_logs([args.log], args.calibration, args.rate,
                                         not args.no_checks), args.vehicle)
    log = logs[0]
    track = log_track([log], args.track)
    given, source = estimator_gains(args.estimator, track, args.gains, args.model)
    gains, note = gains_at_rate(given, log.dt, args.estimator,
                                basis_size(args.estimator, args.model))
    if args.gains is None and given is not None:
        progress(f"gains: {source}")
    if note:
        progress(note)
    est = build_estimator(args.estimator, params, track, gains, args.model, args.drag_model)
    d_hat = run_estimator_on_log(est, log, params)
    result = {"estimator": args.estimator, "track": track, "samples": int(len(d_hat)),
              "gains": source, "missing_samples": int(est.missing[0]), "invalid_log_samples":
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
    print(msg + f" -> {final_out(args)}")
    return 0
