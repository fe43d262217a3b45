"""``metacal log info FILE``: where the log came from (format, file, every signal's topic,
native rate and resampling), duration, rates, gaps, in-air time, ranges and plausibility of
a flight log (``docs/formats.md``); ``--json`` prints the summary as JSON."""

from __future__ import annotations

import json
from pathlib import Path

from metacal import MetacalError
from metacal.cli.common import positive_float


def add_arguments(p) -> None:
    p.add_argument("action", choices=("info",), help="what to do with the log")
    p.add_argument("file", type=Path, help="flight log .npz")
    p.add_argument("--rate", type=positive_float, default=None,
                   help="resampling rate, Hz (default: the log's own)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _fmt_range(r) -> str:
    return f"[{r[0]:.3g}, {r[1]:.3g}]"


def run(args) -> int:
    from metacal.formats.flightlog import load_flight_log, summary

    if args.rate is not None and not args.rate > 0:
        raise MetacalError("--rate must be positive (Hz)")
    s = summary(load_flight_log(args.file, rate=args.rate, check=False))
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    src = (f"resampled from {s['source_samples']} samples (median step "
           f"{1e3 * s['source_median_step_s']:.2f} ms, max {1e3 * s['source_max_step_s']:.1f} ms)"
           if s["resampled"] else "stored on a uniform grid")
    origin = (f"  from {s['source']} file {s['file']}" if s["source"] else
              "  from: not recorded (no provenance in the log)")
    lines = [f"{s['path']}: flight log v{s['version']}", origin,
             f"  duration {s['duration_s']:.2f} s, {s['samples']} samples at "
             f"{s['rate_hz']:.2f} Hz ({src})",
             f"  invalid samples {s['invalid_samples']} in {len(s['gaps'])} gap(s)"
             + ("" if not s["gaps"] else ": " + ", ".join(
                 f"{a:.2f}-{b:.2f} s" for a, b in s["gaps"][:5])
                + (" ..." if len(s["gaps"]) > 5 else "")),
             f"  mass {s['mass_kg']:g} kg, thrust signal {s['thrust_signal']}, accel "
             f"{'yes' if s['accel'] else 'no'}, d_true {'yes' if s['d_true'] else 'no'}, "
             f"vehicle {s['vehicle'] or 'none'}, events {s['events']}"]
    for k, sig in s["signals"].items():
        lines.append(f"  {k:<13} {sig['source']} ({sig['fields']}) at {sig['rate_hz']:g} Hz, "
                     f"{sig['method']}")
    lines.append(f"  in air {s['in_air_s']:.1f} s ({s['in_air_source']})")
    lines += [f"  {k:<13} {_fmt_range(r)}" for k, r in s["ranges"].items()]
    if s["plausibility"]:
        lines += [f"  CHECK FAILED: {m}" for m in s["plausibility"]]
    else:
        lines.append("  plausibility checks: all passed")
    print("\n".join(lines))
    return 0
