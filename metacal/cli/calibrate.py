"""``metacal calibrate --logs LOG... --vehicle V.toml``: fit the thrust map (hover throttle or
quadratic, battery-voltage compensated when the logs have voltage) and the delay between the
thrust command and the measured motion (:func:`metacal.formats.thrustmap.fit_thrust_map`).

Writes the calibration file (default ``V.calibration.toml`` beside the vehicle file, or
``--out``) with the fit residuals, and prints them. The vehicle file itself is left as it
is: its ``[vehicle]`` table holds only the vehicle parameters.
"""

from __future__ import annotations

from pathlib import Path

from metacal import MetacalError


def add_arguments(p) -> None:
    p.add_argument("--logs", type=Path, nargs="+", required=True, help="flight logs .npz")
    p.add_argument("--vehicle", required=True, help="preset or vehicle TOML (mass)")
    p.add_argument("--thrust-map", choices=("hover", "quadratic"), default="quadratic",
                   help="thrust-map model: hover throttle only, or quadratic in throttle "
                        "(default: quadratic)")
    p.add_argument("--no-voltage", action="store_true", help="no battery compensation")
    p.add_argument("--max-delay", type=float, default=0.2, help="delay search range, s")
    p.add_argument("--out", type=Path, default=None,
                   help="calibration TOML to write (default: V.calibration.toml beside "
                        "the vehicle file V.toml)")
    p.add_argument("--no-checks", action="store_true", help="skip plausibility checks")


def run(args) -> int:
    from metacal.api.vehicles import vehicle
    from metacal.formats.flightlog import load_flight_log
    from metacal.formats.thrustmap import fit_thrust_map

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
    from metacal.io import check_output_dir

    check_output_dir(out.parent)
    logs = [load_flight_log(p, check=not args.no_checks) for p in args.logs]
    rates = {round(1 / log.dt, 6) for log in logs}
    if len(rates) > 1:
        raise MetacalError(f"logs have different rates {sorted(rates)} Hz: resample them first")
    cal = fit_thrust_map(logs, params.mass, args.thrust_map, not args.no_voltage, args.max_delay)
    cal.save(out)
    tm, fit = cal.thrust_map, cal.fit
    coef = (f"c1 = {tm.coefficients[0]:.4g} N, c2 = {tm.coefficients[1]:.4g} N, "
            if tm.model == "quadratic" else "")
    print(f"thrust map ({tm.model}): {coef}hover throttle {tm.hover_throttle:.4f}, delay "
          f"{1e3 * tm.delay:.0f} ms, voltage ref {tm.voltage_ref:.2f} V; residual "
          f"{fit['residual_rms']:.4f} N rms ({100 * fit['residual_rel']:.2f}% of m g, "
          f"{fit['samples']} samples, target {fit['target']}) -> {out}")
    if tm.model == "quadratic" and fit["throttle_span"] < 0.15:
        print(f"  note: the throttle spans only {fit['throttle_span']:.3f}: the curvature is "
              "poorly determined; consider --thrust-map hover or a log with climbs and descents")
    return 0
