"""``metacal import ulog|csv FILE --out LOG.npz``: convert a PX4 ULog (``pyulog``) or a CSV
table with a column map to a flight log (``docs/formats.md``); prints the log summary."""

from __future__ import annotations

from pathlib import Path

from metacal import MetacalError


def add_arguments(p) -> None:
    from metacal.cli.common import positive_float

    p.add_argument("kind", choices=("ulog", "csv"), help="input format")
    p.add_argument("file", type=Path, help="the .ulg or .csv file")
    p.add_argument("--out", type=Path, required=True, help="flight log .npz to write")
    p.add_argument("--vehicle", default=None,
                   help="preset or vehicle TOML (mass; embedded in the log; default: none, "
                        "csv: the column map's mass)")
    p.add_argument("--calibration", type=Path, default=None,
                   help="thrust-map file of `metacal calibrate`: also store thrust in N "
                        "(default: none)")
    p.add_argument("--columns", type=Path, default=None,
                   help="csv: column map TOML (required for csv)")
    p.add_argument("--rate", type=positive_float, default=50.0, help="ulog: output rate, Hz")
    p.add_argument("--rotors", type=int, default=4, help="ulog: motors of actuator_motors")
    p.add_argument("--keep-flagged", action="store_true",
                   help="ulog: keep position/velocity samples PX4 flags invalid")


def run(args) -> int:
    from metacal.api.vehicles import vehicle
    from metacal.formats import flightlog as fl

    if args.out.suffix != ".npz":
        raise MetacalError("--out must be a .npz file")
    if args.out.is_dir():
        raise MetacalError(f"--out is a directory: {args.out}")
    params = vehicle(args.vehicle) if args.vehicle else None
    cal = None
    if args.calibration is not None:
        from metacal.formats.thrustmap import Calibration

        cal = Calibration.load(args.calibration)
    if args.kind == "ulog":
        from metacal.formats.ulog import read_ulog

        if params is None:
            raise MetacalError("import ulog needs --vehicle (the mass is not in the log)")
        if not (args.rate > 0 and args.rate <= 1000):
            raise MetacalError("--rate must be in (0, 1000] Hz")
        if not 1 <= args.rotors <= 12:
            raise MetacalError("--rotors must be in 1..12")
        arrays = read_ulog(args.file, params.mass, args.rate, args.rotors,
                           cal.thrust_map if cal else None, params.to_dict(),
                           use_valid_flags=not args.keep_flagged)
    else:
        from metacal.formats.csvlog import load_column_map, read_csv

        if args.columns is None:
            raise MetacalError("import csv needs --columns MAP.toml")
        arrays = read_csv(args.file, load_column_map(args.columns),
                          params.mass if params else None)
        if params is not None:
            arrays["vehicle"] = params.to_dict()
        if cal is not None and "throttle" in arrays and "thrust" not in arrays:
            arrays["thrust"] = cal.thrust_map.thrust(arrays["throttle"], arrays.get("voltage"))
    if args.vehicle and not (params.name in ("paper", "crazyflie") and args.vehicle == params.name):
        arrays["vehicle_file"] = str(args.vehicle)
    # written under a temporary name and read back first: a log the reader refuses never
    # replaces anything at --out
    from metacal.io import atomic_path

    with atomic_path(args.out, ".npz") as tmp:
        fl.save_flight_log(tmp, arrays)
        log = fl.load_flight_log(tmp, check=False)
        log.path = str(args.out)
    s = fl.summary(log)
    print(f"{args.file} -> {args.out}: {s['duration_s']:.2f} s at {s['rate_hz']:.1f} Hz, "
          f"{s['invalid_samples']} invalid samples, thrust signal {s['thrust_signal']}, "
          f"accel {'yes' if s['accel'] else 'no'}")
    for msg in s["plausibility"]:
        print(f"  CHECK FAILED: {msg}")
    return 0
