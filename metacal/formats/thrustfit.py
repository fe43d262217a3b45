"""Fitting the thrust map (:class:`~metacal.formats.thrustmap.ThrustMap`) to flight logs, with
quality gates (``metacal calibrate``).

Samples: the in-air samples of every log (:meth:`~metacal.formats.logdata.FlightLog.in_air_mask`,
``valid & in_air``): time on the ground (throttle near zero, accelerometer at 1 g) says
nothing about the thrust map.

Target: the collective thrust the motion implies, ``T_meas = m a_z`` from the accelerometer
(body-z specific force) when the log has one, otherwise ``m ((a + g e3) . R e3)`` with ``a``
the central difference of the velocity. Target and command are both zero-phase low-passed at
``cutoff`` Hz (the ``d_ref`` filter) so noise does not bias the delay.

Fit: for every delay on the grid ``0 .. max_delay`` (one sample steps) the map is fitted by
``scipy.optimize.least_squares`` with the robust ``soft_l1`` loss (scale :data:`LOSS_SCALE`
of ``m g``: a gust or a touch-down costs linearly, not quadratically); the delay with the
smallest robust cost wins.

Model ``auto`` (the default of ``metacal calibrate``): the quadratic map when the in-air
throttle spans at least ``MIN_SPAN["quadratic"]`` (enough climbs and descents to fix its
curvature), else the hover map; the choice and its reason are recorded in ``fit``
(``model_choice``) and printed.

Gates (:data:`GATES`; a failed gate refuses the fit unless forced):

- ``in_air_s``: at least :data:`MIN_IN_AIR_S` s in the air over all logs;
- ``throttle_span``: the 5-95 % range of the in-air throttle at least :data:`MIN_SPAN`
  (per model: a quadratic needs climbs and descents to fix its curvature, the hover map a
  little variation to fix the delay);
- ``residual_rel``: the rms thrust residual at most :data:`MAX_RESIDUAL_REL` of ``m g``;
- ``monotone``: thrust positive and increasing over the used throttle range (5-95 %);
- ``hover_throttle``: the throttle that gives ``m g`` inside (0, 1];
- ``delay_edge``: the best delay not at the top of its search range (a delay there is
  the search range's, not the vehicle's).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from metacal import MetacalError
from metacal.formats.thrustmap import MODELS, Calibration, ThrustMap
from metacal.symbolic.params import GRAVITY

if TYPE_CHECKING:
    from metacal.formats.logdata import FlightLog

MIN_IN_AIR_S = 5.0             # s: 250 samples at 50 Hz, many 3 Hz filter lengths
MIN_SPAN = {"hover": 0.02, "quadratic": 0.10}
MAX_RESIDUAL_REL = 0.15
LOSS_SCALE = 0.05
GATES = ("in_air_s", "throttle_span", "residual_rel", "monotone", "hover_throttle",
         "delay_edge")


def _target(log: FlightLog, mass: float, cutoff: float) -> np.ndarray:
    from metacal.formats.loglabels import reference_disturbance
    from metacal.symbolic import rotations as rot

    if log.has_accel:
        target = mass * log["accel"][:, 2]
    else:
        R = rot.rotation_matrix_from_quaternion_wxyz(np.where(log.valid[:, None], log["q"],
                                                              [1.0, 0, 0, 0]))
        a = np.full((log.samples, 3), np.nan)
        a[1:-1] = (log["v"][2:] - log["v"][:-2]) / (2 * log.dt)
        target = mass * np.einsum("ti,ti->t", a + np.array([0, 0, GRAVITY]), R[:, :, 2])
    return reference_disturbance(target[:, None], log.dt, cutoff)[:, 0]


def _robust_fit(X: np.ndarray, y: np.ndarray, scale: float) -> tuple[np.ndarray, float]:
    from scipy.optimize import least_squares

    x0, *_ = np.linalg.lstsq(X, y, rcond=None)
    res = least_squares(lambda c: X @ c - y, x0, loss="soft_l1", f_scale=scale,
                        method="trf")
    return res.x, float(res.cost)


def _hover_throttle(model: str, coef: np.ndarray, mg: float) -> float:
    if model == "hover":
        return mg / coef[0] if coef[0] > 0 else np.nan
    c1, c2 = (float(c) for c in coef)
    if abs(c2) < 1e-12:
        return mg / c1 if c1 > 0 else np.nan
    disc = c1 * c1 + 4 * c2 * mg
    if disc < 0:
        return np.nan
    roots = [(-c1 + s * np.sqrt(disc)) / (2 * c2) for s in (1, -1)]
    pos = [r for r in roots if r > 0 and c1 + 2 * c2 * r > 0]
    return float(min(pos)) if pos else np.nan


def fit_thrust_map(logs: list[FlightLog], mass: float, model: str = "quadratic",
                   use_voltage: bool = True, max_delay: float = 0.2, cutoff: float = 3.0
                   ) -> tuple[Calibration, list[str]]:
    """Fit a :class:`ThrustMap` and the command delay to the in-air samples of flight logs
    with ``throttle`` (module docstring). Returns the calibration (``fit`` = residual_rms
    (N), residual_rel (of m g), samples, in_air_s, throttle_span, throttle_range, the delay
    scan, the gates with their values and limits) and the reasons of the failed gates
    (empty: all passed)."""
    from metacal.formats.loglabels import reference_disturbance

    if model not in (*MODELS, "auto"):
        raise MetacalError(f"model must be one of {MODELS} or auto")
    if not logs:
        raise MetacalError("calibration needs at least one log")
    mg = mass * GRAVITY
    rows = []
    for log in logs:
        if "throttle" not in log:
            raise MetacalError(f"{log.path}: no 'throttle' to calibrate")
        volt = log.get("voltage") if use_voltage else None
        rows.append((log, _target(log, mass, cutoff), volt, log.in_air_mask()))
    in_air_s = float(sum(m.sum() * log.dt for log, _, _, m in rows))
    vref = 0.0
    if use_voltage and all(v is not None for _, _, v, _ in rows):
        allv = np.concatenate([v[m & np.isfinite(v)] for _, _, v, m in rows])
        vref = float(np.median(allv)) if allv.size else 0.0
    u_air = np.concatenate([log["throttle"][m] for log, _, _, m in rows])
    u_air = u_air[np.isfinite(u_air)]
    if u_air.size < 10:
        raise MetacalError(f"calibration refused: {in_air_s:.1f} s in the air over "
                           f"{len(logs)} log(s) (at least {MIN_IN_AIR_S:g} s needed): the "
                           "logs barely flew")
    u_lo, u_hi = (float(x) for x in np.percentile(u_air, [5, 95]))
    choice = None
    if model == "auto":
        model = "quadratic" if u_hi - u_lo >= MIN_SPAN["quadratic"] else "hover"
        choice = (f"auto: {model} (in-air throttle span {u_hi - u_lo:.3f} "
                  f"{'>=' if model == 'quadratic' else '<'} {MIN_SPAN['quadratic']:g})")
    dt = logs[0].dt
    delays = np.arange(0.0, max_delay + 1e-9, dt)
    scan = []
    for delay in delays:
        X, y = [], []
        for log, target, volt, mask in rows:
            u = ThrustMap(voltage_ref=vref).effective(log["throttle"], volt)
            u = np.interp(log.t - delay, log.t, u)
            u = reference_disturbance(u[:, None], log.dt, cutoff)[:, 0]
            ok = mask & np.isfinite(target) & np.isfinite(u) & (log.t - delay >= log.t[0])
            X.append(np.stack([u[ok], u[ok] ** 2], 1) if model == "quadratic" else u[ok, None])
            y.append(target[ok])
        X, y = np.concatenate(X), np.concatenate(y)
        if y.size < 10:
            raise MetacalError("calibration refused: fewer than 10 in-air samples with a "
                               "finite target and command")
        coef, cost = _robust_fit(X, y, LOSS_SCALE * mg)
        res = y - X @ coef
        scan.append((cost, float(np.sqrt(np.mean(res ** 2))), coef, int(y.size)))
    best = int(np.argmin([s[0] for s in scan]))
    _, rms, coef, n = scan[best]
    delay = float(delays[best])
    u_hover = _hover_throttle(model, coef, mg)
    if model == "hover":
        slope = [float(coef[0])] * 2
        t_lo = float(coef[0] * u_lo)
    else:
        c1, c2 = (float(c) for c in coef)
        slope = [c1 + 2 * c2 * u_lo, c1 + 2 * c2 * u_hi]
        t_lo = c1 * u_lo + c2 * u_lo ** 2
    span = u_hi - u_lo
    gates = {
        "in_air_s": (in_air_s, MIN_IN_AIR_S, in_air_s >= MIN_IN_AIR_S,
                     f"{in_air_s:.1f} s in the air (at least {MIN_IN_AIR_S:g} s needed): the "
                     "logs barely flew"),
        "throttle_span": (span, MIN_SPAN[model], span >= MIN_SPAN[model],
                          f"the in-air throttle spans only {span:.3f} (5-95 %; at least "
                          f"{MIN_SPAN[model]:g} for --thrust-map {model}): too little "
                          "excitation" + ("; try --thrust-map hover" if model == "quadratic"
                                          else "")),
        "residual_rel": (rms / mg, MAX_RESIDUAL_REL, rms / mg <= MAX_RESIDUAL_REL,
                         f"the fit leaves {100 * rms / mg:.1f} % of m g unexplained (at most "
                         f"{100 * MAX_RESIDUAL_REL:g} %)"),
        "monotone": (min(slope), 0.0, min(slope) > 0 and t_lo > 0,
                     f"thrust is not positive and increasing over the throttle range "
                     f"[{u_lo:.3f}, {u_hi:.3f}] (slope {min(slope):.3g} N, thrust "
                     f"{t_lo:.3g} N at {u_lo:.3f}): a physically impossible curve"),
        "hover_throttle": (u_hover, 1.0, bool(np.isfinite(u_hover) and 0 < u_hover <= 1),
                           f"no hover throttle in (0, 1] (got {u_hover:.3g})"),
        "delay_edge": (delay, float(delays[-1]), len(delays) < 2 or best < len(delays) - 1,
                       f"the best delay {1e3 * delay:.0f} ms is at the edge of the search "
                       "range: raise --max-delay or check the time stamps"),
    }
    failures = [g[3] for g in gates.values() if not g[2]]
    u_map = float(u_hover) if np.isfinite(u_hover) and 0 < u_hover <= 1 else 1.0
    if model == "hover":
        tm = ThrustMap("hover", u_map, mass, (), vref, delay)
    else:
        tm = ThrustMap("quadratic", u_map, mass, tuple(float(c) for c in coef), vref, delay)
    fit = {"residual_rms": rms, "residual_rel": rms / mg, "samples": n, "in_air_s": in_air_s,
           "throttle_span": span, "throttle_range": [u_lo, u_hi],
           "logs": [str(log.path) for log in logs], "voltage_compensated": vref > 0,
           "loss": "soft_l1", "loss_scale_n": LOSS_SCALE * mg,
           "delay_grid_s": [float(d) for d in delays],
           "delay_residual_rms": [s[1] for s in scan],
           "target": "accelerometer" if all(log.has_accel for log in logs) else "velocity",
           "cutoff_hz": cutoff, **({"model_choice": choice} if choice else {}),
           "gates": {k: {"value": float(g[0]), "limit": float(g[1]), "passed": bool(g[2])}
                     for k, g in gates.items()}}
    return Calibration(tm, fit), failures
