"""``metacal calibrate --logs LOG... --vehicle V.toml``: fit the thrust map (hover throttle or
quadratic, battery-voltage compensated when the logs have voltage) and the delay between the
thrust command and the measured motion on the logs' in-air samples
(:func:`metacal.formats.thrustfit.fit_thrust_map`, robust loss).

A fit that fails a quality gate (too little time in the air or throttle variation, a
residual beyond the documented share of m g, an impossible curve, a delay at the edge of its
range) is refused (exit 2, with every reason) unless ``--force``, which keeps it and records
the failed gates in the file. Writes the calibration file (default ``V.calibration.toml``
beside the vehicle file, or ``--out``) atomically, never over an existing one without
``--force``. The vehicle file itself is left as it is.
"""

from __future__ import annotations

from pathlib import Path

from metacal import MetacalError


def add_arguments(p) -> None:
    p.add_argument("--logs", type=Path, nargs="+", required=True, help="flight logs .npz")
    p.add_argument("--vehicle", required=True, help="preset or vehicle TOML (mass)")
    p.add_argument("--thrust-map", choices=("auto", "hover", "quadratic"), default="auto",
                   help="thrust-map model: hover throttle only, quadratic in throttle, or auto "
                        "(default: quadratic when the in-air throttle spans at least 0.1, else "
                        "hover; the choice is printed and recorded)")
    p.add_argument("--no-voltage", action="store_true", help="no battery compensation")
    p.add_argument("--max-delay", type=float, default=0.2, help="delay search range, s")
    p.add_argument("--out", type=Path, default=None,
                   help="calibration TOML to write (default: V.calibration.toml beside "
                        "the vehicle file V.toml)")
    p.add_argument("--force", action="store_true",
                   help="keep a fit that fails a quality gate (recorded in the file) and "
                        "replace an existing calibration file")
    p.add_argument("--no-checks", action="store_true", help="skip plausibility checks")


def run(args) -> int:
    from metacal.api.vehicles import vehicle
    from metacal.formats.flightlog import load_flight_log
    from metacal.formats.thrustfit import fit_thrust_map

    params = vehicle(args.vehicle)
    if not 0 <= args.max_delay < 1:
        raise MetacalError("--max-delay must be in [0, 1) s")
    out = args.out
    if out is None:
        if not str(args.vehicle).endswith(".toml"):
            raise MetacalError("--out is needed with a vehicle preset")
        out = Path(str(args.vehicle)[:-5] + ".calibration.toml")
    if out.suffix != ".toml" or out.is_dir():
        raise MetacalError(f"--out must be a .toml file: {out}")
    if out.exists() and not args.force:
        raise MetacalError(f"{out} exists: pass --force to replace it (or choose --out)")
    from metacal.io import check_output_dir

    check_output_dir(out.parent)
    logs = [load_flight_log(p, check=not args.no_checks) for p in args.logs]
    rates = {round(1 / log.dt, 6) for log in logs}
    if len(rates) > 1:
        raise MetacalError(f"logs have different rates {sorted(rates)} Hz: resample them first")
    cal, failures = fit_thrust_map(logs, params.mass, args.thrust_map, not args.no_voltage,
                                   args.max_delay)
    if failures and not args.force:
        raise MetacalError("calibration refused: " + "; ".join(failures)
                           + " (--force keeps it anyway)")
    if failures:
        cal.fit["forced"] = failures
    cal.save(out)
    tm, fit = cal.thrust_map, cal.fit
    coef = (f"c1 = {tm.coefficients[0]:.4g} N, c2 = {tm.coefficients[1]:.4g} N, "
            if tm.model == "quadratic" else "")
    print(f"thrust map ({tm.model}): {coef}hover throttle {tm.hover_throttle:.4f}, delay "
          f"{1e3 * tm.delay:.0f} ms, voltage ref {tm.voltage_ref:.2f} V; residual "
          f"{fit['residual_rms']:.4f} N rms ({100 * fit['residual_rel']:.2f}% of m g, "
          f"{fit['samples']} in-air samples, {fit['in_air_s']:.1f} s in the air, throttle "
          f"span {fit['throttle_span']:.3f}, target {fit['target']}) -> {out}")
    if "model_choice" in fit:
        print(f"  thrust-map {fit['model_choice']}")
    for msg in failures:
        print(f"  FORCED: {msg}")
    return 0
