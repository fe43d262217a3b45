"""The command lines of README.md and docs/ match the command line (tests/docs_commands.py):
every flag a synopsis names exists, every value list it offers is the flag's choices, and every
concrete line parses."""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import shutil
from pathlib import Path

import pytest
from docs_commands import DocCommand, concrete_commands, synopsis_commands

from metacal.cli import COMMANDS, _build

_BRACKETS = re.compile(r"[\[\]]")


def _heads(words: list[str]) -> list[tuple[list[str], list[str]]]:
    """The command paths a synopsis names (``bench sim|mpc`` is two) and the words after."""
    import importlib

    first = words[0]
    if first not in COMMANDS:
        return [([first], words[1:])]
    module = importlib.import_module(COMMANDS[first][0])
    if hasattr(module, "SUBCOMMANDS") and len(words) > 1:
        return [([first, t], words[2:]) for t in words[1].split("|")]
    return [([first], words[1:])]


def synopsis_problems(cmd: DocCommand) -> list[str]:
    """What in a synopsis line the command line does not offer (empty: it matches)."""
    words = [w for w in (_BRACKETS.sub("", w) for w in cmd.words) if w and w != "|"]
    problems, alt_flags, seen = [], set(), set()
    for head, rest in _heads(words):
        if head[0] not in COMMANDS:
            return [f"no command {head[0]!r}"]
        leaf = _build(head)[1]
        if leaf is None:
            problems.append(f"no command {' '.join(head)!r}")
            continue
        actions = leaf._option_string_actions
        positionals = [a for a in leaf._actions if not a.option_strings]
        for i, word in enumerate(rest):
            if word.startswith("-"):
                flag = word.split("=", 1)[0]
                if "|" in flag:   # --a|--b: each is a flag of one of the commands named
                    alt_flags.update(flag.split("|"))
                    seen.update(f for f in flag.split("|") if f in actions)
                    continue
                if flag not in actions:
                    problems.append(f"{' '.join(head)}: no flag {flag}")
                    continue
                action = actions[flag]
                value = rest[i + 1] if i + 1 < len(rest) else ""
                if action.choices and "|" in value:
                    bad = [v for v in value.split("|") if v not in action.choices]
                    if bad:
                        problems.append(f"{' '.join(head)} {flag}: {bad} not among "
                                        f"{sorted(action.choices)}")
            elif "|" in word and (i == 0 or not rest[i - 1].startswith("-")):
                alts = word.split("|")
                if not any(a.choices and all(v in a.choices for v in alts)
                           for a in positionals):
                    problems.append(f"{' '.join(head)}: {alts} are not the choices of a "
                                    f"positional argument")
    problems += [f"{words[0]}: no command takes {f}" for f in sorted(alt_flags - seen)]
    return problems


@pytest.mark.parametrize("cmd", synopsis_commands(), ids=str)
def test_synopsis_names_only_what_the_command_takes(cmd):
    assert synopsis_problems(cmd) == []


@pytest.mark.parametrize("cmd", concrete_commands(), ids=str)
def test_concrete_command_parses(cmd):
    parser, leaf = _build(cmd.words)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            args = parser.parse_args(cmd.words)
        except SystemExit as exc:
            pytest.fail(f"{cmd}: rejected by the parser ({exc.code}): {err.getvalue().strip()}")
    assert isinstance(args, argparse.Namespace) and args.command == cmd.words[0]


def test_the_check_catches_a_wrong_flag_and_a_wrong_choice():
    """The drift this guards against: a flag the command does not have, a value list that is
    not the flag's choices, a subcommand that does not exist."""
    wrong = [DocCommand("x", 1, "metacal calibrate --logs L... --vehicle V [--no-such-flag A]"),
             DocCommand("x", 2, "metacal simulate --scenario hover|spiral [--out DIR]"),
             DocCommand("x", 3, "metacal bench sim|nonexistent [--out DIR]"),
             DocCommand("x", 5, "metacal import ulog|csv FILE [--columns|--nonexistent M]")]
    for cmd in wrong:
        assert synopsis_problems(cmd), cmd
    assert synopsis_problems(DocCommand("x", 4, "metacal simulate --scenario hover|circle "
                                                "[--out DIR]")) == []
    assert synopsis_problems(DocCommand("x", 6, "metacal import csv|rosbag FILE "
                                                "[--columns|--topics M]")) == []


# ---- running every concrete command, page by page, with small sizes -------------------------

# Flags appended (when the command takes them and the line does not set them) so that a
# documented command runs in seconds; the command itself is the one the page shows.
SMALL = {"--duration": "2", "--seeds": "1", "--tuning-seeds": "1", "--rollouts": "6",
         "--epochs": "1", "--grid": "coarse", "--repeat": "1", "--batch": "4",
         "--quick": None}
# Lines left to their own tests (they take minutes, not seconds): cross-compilation and the
# emulated Cortex-M (tests/test_codegen.py, tests/test_bench_target.py), the acados comparison
# (tests/test_bench_acados.py), the MPC timing benchmark and the demo (tests/test_bench.py).
OWN_TESTS = ("--target", "--acados")
OWN_TEST_COMMANDS = (("bench", "target"), ("bench", "mpc"), ("demo",))
ROOT = Path(__file__).resolve().parents[1]
PX4_SAMPLE = ROOT / "tests" / "data" / "px4" / "sample_px4_events.ulg"   # a log that flew


def _shrunk(words: list[str], leaf: argparse.ArgumentParser) -> list[str]:
    out = list(words)
    for flag, value in SMALL.items():
        if flag in leaf._option_string_actions and flag not in out:
            out += [flag] if value is None else [flag, value]
    return out


def _csv_flight(folder: Path) -> None:
    """A CSV record and its column map (ms, NED/FRD, xyzw quaternion, thrust in N)."""
    import numpy as np

    t = np.arange(0.0, 6.0, 0.02)
    rows = ["time_ms,n,e,d,vn,ve,vd,qx,qy,qz,qw,gx,gy,gz,thr,ax,ay,az"]
    rng = np.random.default_rng(0)
    for tk in t:
        w = rng.normal(0, 0.02, 3)
        rows.append(",".join(f"{x:.6g}" for x in (
            tk * 1000, 0.1 * np.sin(tk), 0.0, -1.0, 0.1 * np.cos(tk), 0, 0, 0, 0, 0, 1,
            *w, 0.83 * 9.81 * (1 + 0.05 * np.sin(3 * tk)), 0, 0, -9.81)))
    (folder / "flight.csv").write_text("\n".join(rows) + "\n")
    (folder / "columns.toml").write_text(
        '[columns]\nt = "time_ms"\np = ["n", "e", "d"]\nv = ["vn", "ve", "vd"]\n'
        'q = ["qx", "qy", "qz", "qw"]\nomega = ["gx", "gy", "gz"]\nthrust = "thr"\n'
        'accel = ["ax", "ay", "az"]\n[units]\nt = "ms"\naccel = "m/s^2"\n'
        '[frames]\nworld = "NED"\nbody = "FRD"\nquaternion = "xyzw"\n[vehicle]\nmass = 0.83\n')


def _sandbox(folder: Path) -> None:
    """The files the pages' commands read: a PX4 ULog, a CSV record and its map, a vehicle
    file, simulated flight logs for training and testing, and their thrust calibration."""

    from metacal.cli import main
    from metacal.symbolic.params import preset

    shutil.copy(PX4_SAMPLE, folder / "flight.ulg")
    for repo_path in ("examples", "metacal/models"):      # paths the pages cite in the repo
        (folder / repo_path).parent.mkdir(parents=True, exist_ok=True)
        (folder / repo_path).symlink_to(ROOT / repo_path)
    _csv_flight(folder)
    from test_import_dataflash import _flight as dataflash_flight
    from test_import_rosbag import _map as topic_map
    from test_import_rosbag import write_bag

    dataflash_flight(folder / "flight.bin")
    write_bag(folder / "flight_bag", "sqlite3")
    topic_map(folder)
    preset("paper").save_toml(folder / "my-quad.toml")
    for split, seeds in (("train", (0, 1)), ("test", (2, 7))):
        (folder / "logs" / split).mkdir(parents=True, exist_ok=True)
        for seed in seeds:
            name = f"flight{seed}.npz"
            assert main(["simulate", "--scenario", "lemniscate", "--duration", "8",
                         "--seed", str(seed), "--export-log",
                         str(folder / "logs" / split / name),
                         "--out", str(folder / "sim" / f"{split}{seed}")]) == 0
    logs = sorted(str(p) for p in (folder / "logs").rglob("*.npz"))
    assert main(["calibrate", "--logs", *logs, "--vehicle", "my-quad.toml",
                 "--out", str(folder / "cal.toml")]) == 0


def _expanded(words: list[str], cwd: Path) -> list[str]:
    """Shell globs (``logs/train/*.npz``) expanded in ``cwd``, as the shell would."""
    out = []
    for w in words:
        hits = sorted(str(p.relative_to(cwd)) for p in cwd.glob(w)) if "*" in w else []
        out += hits or [w]
    return out


@pytest.mark.slow
def test_every_documented_command_runs(tmp_path, monkeypatch):
    """Each concrete command line of README.md and docs/ runs to exit 0 in a sandbox that
    holds the files the pages name, with the sizes of :data:`SMALL`; the lines of
    :data:`OWN_TESTS` and :data:`OWN_TEST_COMMANDS` are left to their own tests."""
    from metacal.cli import main

    # interpreted Functions: on a cold compile cache (a fresh CI machine) building the ~20
    # native steps these commands use took 130 s of the test's time against 50 s
    # interpreted; the compiled paths are checked by the codegen and C tests
    monkeypatch.setenv("METACAL_NO_COMPILE", "1")
    monkeypatch.chdir(tmp_path)
    _sandbox(tmp_path)
    failures, ran = [], 0
    for cmd in concrete_commands():
        words = _expanded(cmd.words, tmp_path)
        if (any(w in words for w in OWN_TESTS)
                or any(tuple(words[:len(c)]) == c for c in OWN_TEST_COMMANDS)):
            continue
        if words[0] == "import":   # the page's alternatives name one output: the first keeps it
            i = words.index("--out") + 1
            if (tmp_path / words[i]).exists():
                words[i] = str(Path(words[i]).with_name(f"import-{ran}.npz"))
        words = _shrunk(words, _build(words)[1])
        code = main(words)
        ran += 1
        if code != 0:
            failures.append(f"{cmd} -> exit {code} (ran: {' '.join(words)})")
    assert ran >= 20 and failures == []
