"""``metacal estimate``: run an estimator causally over a flight log (DESIGN.md section 5).

Writes ``DIR/estimates.npz`` (``t``, ``d_hat`` (T,3) m/s^2 world, ``valid`` (T,)) and
``DIR/metrics.json`` (``estimation_rmse`` against ``d_true`` when the log has it) and prints
the RMSE. The sensing track is ``imu`` when the log has a finite ``accel`` array, otherwise
``velocity`` (or as given by ``--sensing``). The input applied over ``[t_{k-1}, t_k)`` is
``rotor_thrust[k-1]`` (or ``thrust[k-1] / 4`` per rotor); before the first sample, hover thrust.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.cli.common import load_gains, load_vehicle
from metacal.io import save_json, save_npz
from metacal.sim import metrics
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.measurement import Measurement

REQUIRED = {"t": 1, "p": 2, "v": 2, "q": 2, "omega": 2}


def add_arguments(p) -> None:
    p.add_argument("--log", type=Path, required=True, help="flight log .npz")
    p.add_argument("--estimator", required=True)
    p.add_argument("--model", type=Path, default=None, help="representation artifact dir")
    p.add_argument("--gains", type=Path, default=None, help="estimator gains TOML")
    p.add_argument("--vehicle", default="paper", help="preset or vehicle TOML (mass from log)")
    p.add_argument("--sensing", choices=("imu", "velocity"), default=None)
    p.add_argument("--out", type=Path, default=Path("results/estimate"))


def load_flight_log(path: Path) -> dict:
    if not path.is_file():
        raise MetacalError(f"flight log not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            log = {k: np.asarray(data[k], dtype=float) for k in data.files}
    except (ValueError, OSError) as exc:
        raise MetacalError(f"{path}: not a readable .npz flight log ({exc})") from None
    missing = [k for k in (*REQUIRED, "mass") if k not in log]
    if "thrust" not in log and "rotor_thrust" not in log:
        missing.append("thrust or rotor_thrust")
    if missing:
        raise MetacalError(f"{path}: missing key(s): {', '.join(missing)}")
    T = log["t"].shape[0] if log["t"].ndim == 1 else -1
    if T < 2:
        raise MetacalError(f"{path}: 't' must be a 1-D array of at least 2 samples")
    shapes = {"p": (T, 3), "v": (T, 3), "q": (T, 4), "omega": (T, 3), "accel": (T, 3),
              "d_true": (T, 3), "thrust": (T,), "rotor_thrust": (T, 4)}
    for key, shape in shapes.items():
        if key in log and log[key].shape != shape:
            raise MetacalError(f"{path}: '{key}' has shape {log[key].shape}, expected {shape}")
    dt = np.diff(log["t"])
    if not np.all(np.isfinite(log["t"])) or np.any(dt <= 0) or np.ptp(dt) > 1e-6 * dt.mean():
        raise MetacalError(f"{path}: 't' must be finite, increasing and uniformly sampled (s)")
    mass = float(np.ravel(log["mass"])[0])
    if not mass > 0:
        raise MetacalError(f"{path}: 'mass' must be positive (kg), got {mass}")
    qn = np.linalg.norm(log["q"], axis=1)
    if np.nanmax(np.abs(qn - 1)) > 1e-3:
        raise MetacalError(f"{path}: 'q' must be unit quaternions [w, x, y, z]")
    if "accel" in log and np.nanmax(np.abs(log["accel"])) > 200:
        raise MetacalError(f"{path}: 'accel' beyond 200 m/s^2: expected m/s^2 specific force")
    return log


def run_estimator_on_log(est, log: dict, params) -> np.ndarray:
    T = log["t"].shape[0]
    rotor = log["rotor_thrust"] if "rotor_thrust" in log else np.repeat(
        log["thrust"][:, None] / 4, 4, axis=1)
    hover = np.full((1, 4), params.hover_thrust)
    accel = log.get("accel") if est.track == "imu" else None
    est.reset(1)
    out = np.zeros((T, 3))
    for k in range(T):
        m = Measurement(float(log["t"][k]), log["p"][k:k + 1], log["v"][k:k + 1],
                        log["q"][k:k + 1], log["omega"][k:k + 1],
                        accel[k:k + 1] if accel is not None else None)
        out[k] = est.step(m, rotor[k - 1:k] if k else hover)[0]
    return out


def run(args) -> int:
    log = load_flight_log(args.log)
    params = load_vehicle(args.vehicle)
    params = params.replace(mass=float(np.ravel(log["mass"])[0]))
    has_accel = "accel" in log and np.isfinite(log["accel"]).mean() > 0.5
    track = args.sensing or ("imu" if has_accel else "velocity")
    if track == "imu" and not has_accel:
        raise MetacalError(f"{args.log}: --sensing imu needs an 'accel' array")
    gains = load_gains(args.gains)
    dt = float(np.mean(np.diff(log["t"])))
    from metacal.symbolic.gains import DEFAULT_GAINS

    gains = (gains or DEFAULT_GAINS)
    if abs(gains.dt - dt) > 1e-9:
        gains = gains.replace(dt=dt)
    est = build_estimator(args.estimator, params, track, gains, args.model)
    d_hat = run_estimator_on_log(est, log, params)
    result = {"estimator": args.estimator, "track": track, "samples": int(len(d_hat)),
              "missing_samples": int(est.missing[0]), "log": str(args.log)}
    msg = f"{args.estimator} on {args.log} ({track} track, {est.missing[0]} missing samples)"
    if "d_true" in log:
        e = d_hat - log["d_true"]
        ok = np.all(np.isfinite(e), axis=1)
        result["estimation_rmse"] = float(metrics.rmse(e[ok]))
        result["estimation_rmse_paper"] = float(metrics.paper_metric(e[ok], 12))
        msg += f": estimation RMSE {result['estimation_rmse']:.4f} m/s^2"
    save_npz(args.out / "estimates.npz", t=log["t"], d_hat=d_hat)
    save_json(args.out / "metrics.json", result)
    print(msg + f" -> {args.out}")
    return 0
