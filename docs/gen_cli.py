"""Write ``docs/cli.md`` from the real argument parsers of the ``metacal`` command line.

Usage: ``python docs/gen_cli.py [--out docs/cli.md] [--check]``. Every subcommand (and every
``metacal bench`` target) listed in the COMMANDS / SUBCOMMANDS tables gets its ``--help`` text
verbatim, after a paragraph of prose from :data:`PROSE` (a command without prose gets its
one-line help only). ``--check`` exits 1 when the file on disk differs (for CI).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from pathlib import Path

WIDTH = "100"
# A help text citing a file that is not part of the project (an upper-case ``NAME.md`` with a
# section number) loses that citation in the reference.
_OUTSIDE_CITATION = re.compile(r",?\s*\b[A-Z]{4,}\.md(\s+(sections?\s+)?[0-9.]+(,\s*[0-9]+)*)?")

INTRO = """\
# Command line

One console script, `metacal`, with one subcommand per task. Conventions shared by every
subcommand:

- Bad input (a missing or malformed file, an unknown name, a value out of range) prints one
  line, `metacal <command>: error: <reason>`, and exits with status 2; never a traceback.
- Outputs are written atomically: a failed run leaves any existing output untouched.
- `--out` is the output directory (or file, for `datagen`); `--model` a representation
  artifact directory, `--drag-model` a drag-model artifact directory, `--gains` a
  [gains TOML](formats.md#gains-toml), `--vehicle` a preset name or a
  [vehicle TOML](formats.md#vehicle-toml), `--track` the measurement track
  (`imu`, `velocity`, `ideal`; see [Benchmark protocol](protocol.md)).
- A subcommand imports its own module only when it runs, so `metacal --help` is fast and a
  missing optional dependency (torch, mujoco) affects only the commands that need it.

Estimator names (`--estimator`, `--methods`): `none`, `hold`, `mean-n` (trivial predictors),
`do` (first-order disturbance observer), `l1` (L1 adaptive estimator), `vanilla-nn` (the DO on
a learned drag model), `meta-adapt` (learned basis, concurrent-learning law), `meta-adapt-fc`
(the same with the feedback-calibrated observer), `meta-ls-fc` (recursive ridge least squares
with forgetting plus the FC observer) and `meta-ls-window` (a per-step ridge solve over a
window, kept for comparison).

The help texts below are generated from the parsers by `python docs/gen_cli.py`.
"""

PROSE: dict[str, str] = {
    "": "The top level lists the subcommands.",
    "demo": (
        "The main job on the shipped models: `bench table1` on the IMU track, `bench push`, and "
        "(full mode) the reproduction mode on the ideal track and the paper's gains; writes "
        "`OUT/report.md` with the tables, paired differences to the DO with 95 % confidence "
        "intervals, figures and the protocol, and one directory per benchmark. `--quick` uses "
        "fewer seeds, shorter runs and coarse tuning grids."),
    "simulate": (
        "One closed-loop run of a named scenario (hover, circle, or the paper's lemniscate) with "
        "a controller, an estimator (its estimate fed forward unless `--no-feedforward`; the "
        "printed line says which) and a true plant that "
        "differs from the nominal model by the chosen mismatch. Writes `log.npz` (a flight log), "
        "`metrics.json` and `trajectory.png`, and prints the estimation and tracking RMSE."),
    "estimate": (
        "Runs an estimator causally over a flight log; the track is `imu` when the log has a "
        "mostly finite `accel`, else `velocity`. Writes `estimates.npz` and `metrics.json` "
        "(the RMSE against `d_true` when the log has it)."),
    "codegen": (
        "Writes the standalone C library of one estimator (representation inlined) and the "
        "DFBC: `metacal_gen.c/.h`, `metacal_config.h` (initial state, parameter vector from "
        "the gains, sizes) and `example_main.c`. No heap; work arrays are caller-provided."),
    "bench": (
        "Benchmarks. Each target prints its figures and writes `results.json` (with "
        "provenance) into `--out`."),
    "datagen": (
        "Domain-randomized training data as one batch of closed-loop rollouts -> a dataset "
        "`.npz`. Presets `meta-learn` (500 rollouts) and `shifted` (200 rollouts, larger and "
        "faster disturbances)."),
    "train": (
        "Meta-learns the representation (encoder + closed-form ridge base learner) from a "
        "dataset and writes an artifact directory; `--drag` trains the vanilla-NN drag model "
        "instead. Needs torch."),
    "evaluate": (
        "Offline query MSE of a representation on a dataset, beside the `hold` and `mean-n` "
        "trivial predictors."),
    "verify": (
        "Certifies estimator gains at the real sample time (see [Certificates]"
        "(certificates.md)). Exit status 0 when every certificate passes, 1 when one fails, "
        "2 on bad input. `--synthesize OUT` chooses the fastest certified gains under a "
        "noise-amplification limit and writes them."),
    "bench sim": "Simulator speed (rollout-steps per second) and the DFBC lemniscate figures.",
    "bench estimators": "The cost of one step of every estimator.",
    "bench mpc": "RTI-MPC step time and its tracking against a fully converged ipopt solution.",
    "bench table1": (
        "The paper's Table I scenario under the [fair protocol](protocol.md): every method, "
        "estimation run and control run, on `--seeds` evaluation seeds, gains tuned on "
        "separate tuning seeds (or the paper's with `--gains-source paper`)."),
    "bench push": (
        "Push-rod force estimation at hover: synthetic push profiles per seed, or a recorded "
        "profile with `--force-file`; estimation RMSE and lag per method."),
    "bench datagen": "Data-generation speed of a preset (warm cache, or `--cold`).",
    "bench train": "Training ablation over the window `M` and the support `N`.",
}


def _help(prog_argv: list[str]) -> str:
    """The --help text of ``metacal <prog_argv>`` from the real parser."""
    from metacal.cli import build_parser

    parser = build_parser(prog_argv)
    target = parser
    for name in prog_argv:
        sub = next(a for a in target._actions if isinstance(a, argparse._SubParsersAction))
        target = sub.choices[name]
    return _OUTSIDE_CITATION.sub("", target.format_help().rstrip())


def render() -> str:
    os.environ["COLUMNS"] = WIDTH
    from metacal.cli import COMMANDS

    parts = [INTRO, "## metacal\n", PROSE[""] + "\n", "```\n" + _help([]) + "\n```\n"]
    for name, (module, one_line) in COMMANDS.items():
        parts.append(f"## metacal {name}\n")
        parts.append(PROSE.get(name, one_line[:1].upper() + one_line[1:] + ".") + "\n")
        parts.append("```\n" + _help([name]) + "\n```\n")
        mod = importlib.import_module(module)
        for target, (_, t_help) in getattr(mod, "SUBCOMMANDS", {}).items():
            key = f"{name} {target}"
            parts.append(f"### metacal {key}\n")
            parts.append(PROSE.get(key, t_help[:1].upper() + t_help[1:] + ".") + "\n")
            parts.append("```\n" + _help([name, target]) + "\n```\n")
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("cli.md"))
    ap.add_argument("--check", action="store_true", help="exit 1 if the file is out of date")
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        current = args.out.read_text() if args.out.is_file() else ""
        if current != text:
            print(f"{args.out} is out of date; run python docs/gen_cli.py", file=sys.stderr)
            return 1
        return 0
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
