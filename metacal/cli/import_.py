"""``metacal import ulog|csv|dataflash|rosbag FILE --out LOG.npz``: convert a PX4 ULog
(``pyulog``), a CSV table with a column map, an ArduPilot DataFlash log (``pymavlink``) or a
ROS 1 / ROS 2 bag with a topic map (``rosbags``) to a flight log (``docs/formats.md``);
prints the log summary. A log that fails a plausibility check is not written (exit 2, with
the setting that fixes it) unless ``--no-checks``."""

from __future__ import annotations

from pathlib import Path

from metacal import MetacalError

DEFAULT_RATE = 50.0


def add_arguments(p) -> None:
    from metacal.cli.common import positive_float

    p.add_argument("kind", choices=("ulog", "csv", "dataflash", "rosbag"), help="input format")
    p.add_argument("file", type=Path, help="the .ulg, .csv, .bin (DataFlash) file or the bag")
    p.add_argument("--out", type=Path, required=True, help="flight log .npz to write")
    p.add_argument("--vehicle", default=None,
                   help="preset or vehicle TOML (mass; embedded in the log; default: none, "
                        "csv/rosbag: the map's mass)")
    p.add_argument("--calibration", type=Path, default=None,
                   help="thrust-map file of `metacal calibrate`: also store thrust in N "
                        "(default: none)")
    p.add_argument("--columns", type=Path, default=None,
                   help="csv: column map TOML (required for csv)")
    p.add_argument("--topics", type=Path, default=None,
                   help="rosbag: topic map TOML (required for rosbag)")
    p.add_argument("--rate", type=positive_float, default=None,
                   help=f"output rate, Hz (default: {DEFAULT_RATE:g}; csv: the rows' rate)")
    p.add_argument("--rotors", type=int, default=4,
                   help="ulog/dataflash: motors averaged into the throttle")
    p.add_argument("--keep-flagged", action="store_true",
                   help="ulog: keep position/velocity samples PX4 flags invalid")
    p.add_argument("--no-checks", action="store_true",
                   help="write the log even when a plausibility check fails")


def _read(args, params, cal) -> dict:
    tmap = cal.thrust_map if cal else None
    veh = params.to_dict() if params is not None else None
    rate = args.rate
    if args.kind in ("ulog", "dataflash"):
        if params is None:
            raise MetacalError(f"import {args.kind} needs --vehicle (the mass is not in the log)")
        if not 1 <= args.rotors <= 12:
            raise MetacalError("--rotors must be in 1..12")
    if rate is not None and not rate <= 1000:
        raise MetacalError("--rate must be in (0, 1000] Hz")
    if args.kind == "ulog":
        from metacal.formats.ulog import read_ulog

        return read_ulog(args.file, params.mass, rate or DEFAULT_RATE, args.rotors, tmap, veh,
                         use_valid_flags=not args.keep_flagged)
    if args.kind == "dataflash":
        from metacal.formats.dataflash import read_dataflash

        return read_dataflash(args.file, params.mass, rate or DEFAULT_RATE, args.rotors, tmap,
                              veh)
    if args.kind == "rosbag":
        from metacal.formats.rosbag import load_topic_map, read_rosbag

        if args.topics is None:
            raise MetacalError("import rosbag needs --topics MAP.toml")
        arrays = read_rosbag(args.file, load_topic_map(args.topics),
                             params.mass if params else None, rate or DEFAULT_RATE)
    else:
        from metacal.formats.csvlog import load_column_map, read_csv

        if args.columns is None:
            raise MetacalError("import csv needs --columns MAP.toml")
        arrays = read_csv(args.file, load_column_map(args.columns),
                          params.mass if params else None, rate)
    if veh is not None:
        arrays["vehicle"] = veh
    if tmap is not None and "throttle" in arrays and "thrust" not in arrays:
        arrays["thrust"] = tmap.thrust(arrays["throttle"], arrays.get("voltage"))
    return arrays


def run(args) -> int:
    from metacal.api.vehicles import vehicle
    from metacal.formats import flightlog as fl
    from metacal.formats.importing import check_hint
    from metacal.formats.loglabels import plausibility_checks

    if args.out.suffix != ".npz":
        raise MetacalError("--out must be a .npz file")
    if args.out.is_dir():
        raise MetacalError(f"--out is a directory: {args.out}")
    params = vehicle(args.vehicle) if args.vehicle else None
    cal = None
    if args.calibration is not None:
        from metacal.formats.thrustmap import Calibration

        cal = Calibration.load(args.calibration)
    arrays = _read(args, params, cal)
    if args.vehicle and not (params.name in ("paper", "crazyflie") and args.vehicle == params.name):
        arrays["vehicle_file"] = str(args.vehicle)
    # written under a temporary name and read back first: a log the reader or a check
    # refuses never replaces anything at --out
    from metacal.io import atomic_path

    with atomic_path(args.out, ".npz") as tmp:
        fl.save_flight_log(tmp, arrays)
        log = fl.load_flight_log(tmp, check=False)
        log.path = str(args.out)
        failed = plausibility_checks(log)
        if failed and not args.no_checks:
            key, msg = failed[0]
            raise MetacalError(f"{args.file}: {msg}; {check_hint(args.kind, key, msg)} "
                               f"(nothing written to {args.out})")
    s = fl.summary(log)
    print(f"{args.file} -> {args.out}: {s['duration_s']:.2f} s at {s['rate_hz']:.1f} Hz, "
          f"{s['invalid_samples']} invalid samples, thrust signal {s['thrust_signal']}, "
          f"accel {'yes' if s['accel'] else 'no'}, in air {s['in_air_s']:.1f} s "
          f"({s['in_air_source']})")
    for _, msg in failed:
        print(f"  CHECK FAILED (--no-checks): {msg}")
    return 0
