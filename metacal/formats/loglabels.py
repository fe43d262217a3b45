"""Checks and disturbance labels of a flight log (:class:`metacal.formats.flightlog.FlightLog`).

Plausibility checks (units, quaternion order) with one-line hints; the measured disturbance
``d_meas`` of a log through the one nominal model (:mod:`metacal.symbolic.dmeas`); the
non-causal reference ``d_ref`` logs without ``d_true`` are scored against. Frames: world
ENU, body FLU, quaternions wxyz body->world; accelerations m/s^2, thrust N, time s.
All names are also importable from :mod:`metacal.formats.flightlog`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.symbolic import dmeas
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import GRAVITY, QuadParams

if TYPE_CHECKING:
    from metacal.formats.logdata import FlightLog


def _quat_kinematic_error(q: np.ndarray, omega: np.ndarray, dt: float) -> float:
    """Median |omega from consecutive quaternions - logged omega| (rad/s)."""
    dq = rot.quat_multiply(rot.quat_conjugate(q[:-1]), q[1:])
    dq = dq * np.where(dq[:, :1] < 0, -1.0, 1.0)
    w_q = 2 * dq[:, 1:] / dt
    w_m = 0.5 * (omega[:-1] + omega[1:])
    err = np.linalg.norm(w_q - w_m, axis=1)
    return float(np.nanmedian(err))


MAX_RATE = 35.0      # rad/s: 2000 deg/s, the largest full scale of common gyros


def plausibility(log: FlightLog) -> list[str]:
    """Unit and convention checks; each failed check is one line with a hint (empty: all
    pass). The checks of :func:`plausibility_checks`."""
    return [msg for _, msg in plausibility_checks(log)]


def plausibility_checks(log: FlightLog) -> list[tuple[str, str]]:
    """The failed checks as (what fixes it, one-line message with a hint). The first item
    names the column-map setting an importer's hint points at (``units.t``,
    ``units.thrust``, ``units.accel``, ``units.omega``, ``frames.quaternion``, ``frames``,
    ``columns.throttle``, ``vehicle.mass``). Checks: sample time in [0.5 ms, 0.5 s] (else
    ``t`` in ms or us); median collective thrust within [0.3, 3] m g (gram-force or
    normalized throttle otherwise); median |accel| within [0.3, 3] g (accel in g otherwise);
    body rates in rad/s: the 99th percentile of |omega| at most :data:`MAX_RATE`, and
    consecutive quaternions of a turning attitude (median rate above 0.1 rad/s) must not
    agree with ``omega`` read as deg/s much better than as rad/s; quaternion order from the
    gravity direction (the world thrust or specific-force direction must point up, z of
    R e3 > 0.5 on average) and from the kinematics (consecutive quaternions must agree with
    ``omega``)."""
    out = []
    dt, v = log.dt, log.valid
    if dt > 0.5:
        unit = "us" if dt > 500 else "ms"
        out.append(("units.t", f"sample time {dt:g} s is implausible: 't' looks like {unit}; "
                    "store seconds"))
    elif dt < 5e-4:
        out.append(("units.t", f"sample time {dt:g} s is implausible (< 0.5 ms): check the "
                    "units of 't'"))
    mg = log.mass * GRAVITY
    if "thrust" in log or "rotor_thrust" in log:
        thr = log.collective_thrust()[v]
        thr = thr[np.isfinite(thr)]
        med = float(np.median(thr)) if thr.size else np.nan
        if thr.size and not 0.3 * mg <= med <= 3 * mg:
            if 30 <= med / mg <= 300:
                key = "units.thrust"
                hint = "thrust looks like gram-force; store newtons (x 0.00981)"
            elif med <= 1.5 and np.max(thr) <= 1.0 + 1e-9:
                key, hint = ("columns.throttle",
                             "thrust looks like a normalized throttle; store it as 'throttle'")
            else:
                key, hint = "vehicle.mass", "check the thrust units (N) and the mass (kg)"
            out.append((key, f"median thrust {med:.4g} N vs m g = {mg:.4g} N: {hint}"))
    if "throttle" in log:
        thr = log["throttle"][v]
        if thr.size and (np.nanmin(thr) < -1e-6 or np.nanmax(thr) > 1 + 1e-6):
            out.append(("columns.throttle", "'throttle' outside [0, 1]: store a normalized "
                        "command"))
    if log.has_accel:
        a = log["accel"][v]
        a = a[np.isfinite(a).all(1)]
        med = float(np.median(np.linalg.norm(a, axis=1)))
        if not 0.3 * GRAVITY <= med <= 3 * GRAVITY:
            hint = ("accel looks like g units; store m/s^2 (x 9.81)" if 0.3 <= med <= 3
                    else "check the accel units (m/s^2 specific force)")
            out.append(("units.accel", f"median |accel| {med:.4g} m/s^2 vs g: {hint}"))
    q = log["q"]
    up = _up_z(log, q)
    up_alt = _up_z(log, q[:, [3, 0, 1, 2]])
    kin = kin_alt = kin_deg = turn = np.nan
    w = log["omega"]
    moving = np.nanstd(w[v]) > 0.05
    if moving:
        kin = _quat_kinematic_error(q, w, dt)
        kin_alt = _quat_kinematic_error(q[:, [3, 0, 1, 2]], w, dt)
        kin_deg = _quat_kinematic_error(q, w * np.pi / 180, dt)
        turn = _quat_kinematic_error(q, 0 * w, dt)       # median rate of the attitude itself
    rates = np.linalg.norm(w[v], axis=1)
    rates = rates[np.isfinite(rates)]
    p99 = float(np.percentile(rates, 99)) if rates.size else 0.0
    deg_hint = "omega looks like deg/s; store rad/s (x pi/180)"
    if p99 > MAX_RATE:
        out.append(("units.omega", f"99th percentile of |omega| {p99:.4g} rad/s exceeds "
                    f"{MAX_RATE:g} rad/s: {deg_hint}"))
    elif np.isfinite(kin) and kin > 0.3 and turn > 0.1 and kin_deg < 0.3 * kin:
        out.append(("units.omega", f"quaternion rates disagree with omega by {kin:.2f} rad/s "
                    f"and agree with omega in degrees ({kin_deg:.2f}): {deg_hint}"))
    hint = "'q' looks like [x, y, z, w] order; store [w, x, y, z]"
    if np.isfinite(up) and up < 0.5:
        if np.isfinite(up_alt) and up_alt > 0.5:
            out.append(("frames.quaternion", "gravity direction: the up-component of the "
                        f"thrust axis is {up:.2f}: " + hint))
        else:
            out.append(("frames", "gravity direction: the up-component of the thrust axis "
                        f"is {up:.2f}: check the frames (world ENU, body FLU)"))
    elif np.isfinite(kin) and kin > 0.3 and kin_alt < 0.3 * kin:
        out.append(("frames.quaternion",
                    f"quaternion rates disagree with omega by {kin:.2f} rad/s: " + hint))
    return out


def _up_z(log: FlightLog, q: np.ndarray) -> float:
    """Mean world z of the thrust axis R e3 (or of the unit specific force with accel)."""
    v = log.valid
    qv = q[v]
    qv = qv / np.linalg.norm(qv, axis=1, keepdims=True)
    if log.has_accel:
        a = log["accel"][v]
        ok = np.isfinite(a).all(1)
        f = rot.rotate(qv[ok], a[ok])
        n = np.linalg.norm(f, axis=1)
        return float(np.mean(f[:, 2] / np.maximum(n, 1e-9))) if ok.any() else np.nan
    R = rot.rotation_matrix_from_quaternion_wxyz(qv)
    return float(np.mean(R[:, 2, 2]))


# ----------------------------------------------------------------------------- labels
def log_params(log: FlightLog) -> QuadParams:
    """The nominal vehicle of ``log``: its embedded parameters, else the default vehicle with
    the log's mass (no nominal drag)."""
    if log.vehicle is not None:
        return QuadParams.from_dict(log.vehicle)
    return QuadParams(mass=log.mass)


def disturbance_measurement(log: FlightLog, track: str | None = None,
                            thrust: np.ndarray | None = None,
                            params: QuadParams | None = None) -> np.ndarray:
    """(T, 3) measured disturbance acceleration ``d_meas`` (m/s^2 world) by
    :mod:`metacal.symbolic.dmeas`: from the accelerometer on the ``imu`` track, from the
    velocity difference on the ``velocity`` track (default: ``imu`` when the log has accel).
    ``thrust`` (T,) N overrides the log's collective thrust (e.g. calibrated from throttle);
    ``params`` the nominal vehicle (default :func:`log_params`), whose nominal drag is part of
    the model, not of ``d``. Row 0 (velocity track) and invalid rows are NaN."""
    params = log_params(log) if params is None else params.replace(mass=log.mass)
    track = track or ("imu" if log.has_accel else "velocity")
    T = log.samples
    thr = log.collective_thrust() if thrust is None else np.asarray(thrust, dtype=float)
    out = np.full((T, 3), np.nan)
    if track == "imu":
        # the thrust applied over [t_{k-1}, t_k) acts at t_k
        thr_prev = np.concatenate([[np.nan], thr[:-1]])
        out = dmeas.from_imu(log["q"], log["accel"], thr_prev, params, log["v"])
    else:
        out[1:] = dmeas.from_velocity(log["v"][:-1], log["v"][1:], log["q"][:-1], thr[:-1],
                                      params, log.dt)
    out[~log.valid] = np.nan
    return out


REFERENCE_CUTOFF_HZ = 3.0
REFERENCE_ORDER = 2


def reference_disturbance(d_meas: np.ndarray, dt: float, cutoff: float = REFERENCE_CUTOFF_HZ
                          ) -> np.ndarray:
    """``d_ref`` (T, 3): the zero-phase low-pass of ``d_meas`` used to score logs without
    ``d_true``. Filter: Butterworth of order 2 at ``cutoff`` Hz applied forward and
    backward (``scipy.signal.filtfilt``, so order 4 in magnitude and no phase lag), over
    each run of finite samples separately (NaN elsewhere; runs shorter than 4 filter
    lengths are left NaN). Non-causal: for scoring and for training labels only."""
    from scipy import signal

    nyq = 0.5 / dt
    if not 0 < cutoff < nyq:
        raise MetacalError(f"reference cutoff {cutoff} Hz must be in (0, {nyq:g}) Hz")
    b, a = signal.butter(REFERENCE_ORDER, cutoff / nyq)
    out = np.full_like(d_meas, np.nan, dtype=float)
    ok = np.isfinite(d_meas).all(axis=1)
    pad = 3 * max(len(a), len(b))
    k = 0
    T = d_meas.shape[0]
    while k < T:
        if not ok[k]:
            k += 1
            continue
        j = k
        while j < T and ok[j]:
            j += 1
        if j - k > 4 * pad:
            out[k:j] = signal.filtfilt(b, a, d_meas[k:j], axis=0, padlen=pad)
        k = j
    return out



REFERENCES = ("auto", "d_true", "d_ref")


def scoring_reference(log: FlightLog, kind: str = "auto",
                      cutoff: float = REFERENCE_CUTOFF_HZ) -> tuple[str, np.ndarray]:
    """The disturbance a log is scored against: ``(name, (T, 3) m/s^2 world)``.

    ``d_true`` when the log has it (``kind`` ``auto`` or ``d_true``), otherwise ``d_ref``:
    :func:`reference_disturbance` of :func:`disturbance_measurement` on the IMU track when
    the log has an accelerometer, else on the velocity track. Non-causal: never an
    estimator input. Invalid samples are NaN."""
    if kind not in REFERENCES:
        raise MetacalError(f"reference must be one of {REFERENCES}, got {kind!r}")
    if kind in ("auto", "d_true") and "d_true" in log:
        ref = np.where(log.valid[:, None], log["d_true"], np.nan)
        return "d_true", ref
    if kind == "d_true":
        raise MetacalError(f"{log.path}: no d_true in the log (use the reference d_ref)")
    return "d_ref", reference_disturbance(disturbance_measurement(log), log.dt, cutoff)
