"""Properties of the command line over random input (``hypothesis``): random flag values and
random small files for every subcommand never give a traceback, a hang or a half-written
output. Beside them, the outputs' all-or-nothing swap under SIGKILL and the Ray start-up
failure path.

The random examples run in this process with a time limit each (``signal.alarm``; a hang
inside native code is caught when it returns to Python) under a memory limit
(``METACAL_MAX_BYTES``, so a size that slipped through cannot take the machine). The seed is
fixed (``derandomize``); the budget is ``METACAL_PROPERTY_EXAMPLES`` examples (default 20,
about a minute on 2 shared cores), more for a longer search.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from metacal.cli import build_parser
from metacal.cli import main as cli_main
from metacal.cli import settings as cli_settings

EXAMPLES = int(os.environ.get("METACAL_PROPERTY_EXAMPLES", "20"))
TIME_LIMIT = 60        # s per example: a run of the tiny base flags takes a few seconds
MAX_BYTES = 2 << 30    # the memory limit of every example (METACAL_MAX_BYTES)

# command -> (tiny valid argv after the command, kind of --out: "dir", a file suffix or None)
BASE: dict[str, tuple[list[str], str | None]] = {
    "simulate": (["--scenario", "hover", "--duration", "0.2"], "dir"),
    "estimate": (["--estimator", "do", "--log", "{log}"], "dir"),
    "codegen": (["--estimator", "do"], "dir"),
    "datagen": (["--preset", "meta-learn", "--rollouts", "1"], ".npz"),
    "train": (["--data", "{data}", "--epochs", "1", "--history", "1", "--support", "3",
               "--hidden", "4", "--no-progress"], "dir"),
    "evaluate": (["--data", "{data}"], "dir"),
    "verify": (["--no-joint-lmi"], None),
    "export": (["acados"], "dir"),
    "log": (["info", "{log}"], None),
    "import": (["csv", "{csv}", "--columns", "{cols}", "--vehicle", "paper"], ".npz"),
    "calibrate": (["--logs", "{log}", "--vehicle", "paper"], ".toml"),
    "tune": (["--estimators", "do", "--grid", "coarse", "--logs", "{log}"], "dir"),
    "bench sim": (["--batch", "1", "--duration", "0.1", "--repeat", "1"], "dir"),
    "bench estimators": (["--repeat", "1"], "dir"),
    "bench datagen": (["--rollouts", "1"], "dir"),
    "bench table1": (["--methods", "do", "--seeds", "1", "--tuning-seeds", "1",
                      "--gains-source", "paper", "--duration", "0.2"], "dir"),
    "bench push": (["--methods", "do", "--seeds", "1", "--tuning-seeds", "1",
                    "--gains-source", "paper", "--duration", "0.2"], "dir"),
}
# not drawn here (a valid draw runs for minutes): demo, bench mpc/train/scenarios, which
# tests/test_bench_targets.py runs with tiny sizes

NUMBERS = ["0", "-1", "1", "3", "0.5", "1e-300", "1e308", "-1e308", "nan", "inf", "-inf",
           "1000000000", "99999999999999999999", "", "abc", "1,2", "0x10", "--"]
NEVER_DRAWN = {"out", "force", "config", "backend", "workers", "address"}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A short simulated log, a tiny dataset, a CSV record and its column map."""
    from metacal.formats.dataset import save_dataset
    from metacal.sim import datagen

    root = tmp_path_factory.mktemp("prop")
    assert cli_main(["simulate", "--scenario", "hover", "--duration", "0.6", "--out",
                     str(root / "sim")]) == 0
    save_dataset(root / "data.npz", datagen.generate(datagen.preset_config(
        "meta-learn", rollouts=3, seed=0, duration=(1.0, 1.2))))
    with np.load(root / "sim" / "log.npz") as f:
        log = {k: f[k] for k in f.files}
    cols = {"t": "t", "p": ["x", "y", "z"], "v": ["vx", "vy", "vz"],
            "q": ["qw", "qx", "qy", "qz"], "omega": ["wx", "wy", "wz"], "thrust": "T"}
    table = np.column_stack([log["t"], log["p"], log["v"], log["q"], log["omega"],
                             log["thrust"]])
    header = ["t", *cols["p"], *cols["v"], *cols["q"], *cols["omega"], "T"]
    (root / "rec.csv").write_text(",".join(header) + "\n" + "\n".join(
        ",".join(f"{x:.9g}" for x in row) for row in table) + "\n")
    (root / "cols.toml").write_text("[columns]\n" + "\n".join(
        f"{k} = {json.dumps(v)}" for k, v in cols.items()) + "\n")
    return {"root": root, "log": str(root / "sim" / "log.npz"), "data": str(root / "data.npz"),
            "csv": str(root / "rec.csv"), "cols": str(root / "cols.toml"), "arrays": log}


def _flags(command: str) -> dict[str, argparse.Action]:
    words = command.split()
    parser = build_parser([*words, "--help"])
    leaf = parser
    for word in words:   # walk down to the leaf parser
        sub = next(a for a in leaf._actions if isinstance(a, argparse._SubParsersAction))
        leaf = sub.choices[word]
    return {d: a for d, a in cli_settings(leaf).items() if d not in NEVER_DRAWN}


@st.composite
def random_file(draw, root: Path, arrays: dict) -> str:
    """A small file: random bytes, random TOML, a random .npz of flight-log keys, a
    flight log with one array replaced, or a missing path."""
    kind = draw(st.sampled_from(["bytes", "toml", "npz", "log", "missing"]))
    path = root / f"f{draw(st.integers(0, 10**9))}"
    if kind == "missing":
        return str(path / "missing.npz")
    if kind == "bytes":
        path = path.with_suffix(draw(st.sampled_from([".npz", ".toml", ".csv", ""])))
        path.write_bytes(draw(st.binary(max_size=200)))
    elif kind == "toml":
        path = path.with_suffix(".toml")
        keys = st.sampled_from(["mass", "inertia", "drag", "dt", "seeds", "version", "hidden",
                                "vehicle", "columns", "t", "observer", "L", "n_c"])
        values = st.one_of(st.integers(-10**12, 10**12), st.floats(allow_nan=False),
                           st.text(max_size=8), st.lists(st.floats(-1e3, 1e3), max_size=4))
        table = draw(st.dictionaries(keys, values, max_size=4))
        lines = [f"{k} = {json.dumps(v)}" for k, v in table.items()]
        head = draw(st.sampled_from(["", "[vehicle]\n", "[observer]\n", "[columns]\n"]))
        path.write_text(head + "\n".join(lines) + "\n")
    else:
        path = path.with_suffix(".npz")
        out = dict(arrays) if kind == "log" else {}
        for key in draw(st.lists(st.sampled_from(sorted(arrays)), min_size=1, max_size=3)):
            shape = tuple(draw(st.lists(st.integers(0, 5), max_size=2)))
            dtype = draw(st.sampled_from(["f8", "i4", "U2", "c16", "bool"]))
            fill = draw(st.sampled_from([0, 1, np.nan, np.inf, 1e300]))
            out[key] = np.full(shape, fill).astype(dtype) if dtype != "U2" else np.full(
                shape, "2")
        np.savez(path, **out)
    return str(path)


@st.composite
def invocation(draw, files) -> tuple[str, list[str], str | None]:
    command = draw(st.sampled_from(sorted(BASE)))
    base, out_kind = BASE[command]
    flags = _flags(command)
    argv = [*command.split(), *(a.format(**files) for a in base)]
    root = files["root"]
    for dest in draw(st.lists(st.sampled_from(sorted(flags)), min_size=1, max_size=3,
                              unique=True)):
        action = flags[dest]
        name = max(action.option_strings, key=len)
        if action.nargs == 0:
            argv.append(name)
            continue
        n = action.nargs if isinstance(action.nargs, int) else 1
        pool = st.sampled_from(NUMBERS)
        if action.choices:
            pool = st.one_of(st.sampled_from([str(c) for c in action.choices]), pool)
        if action.type in (Path, None) or dest.endswith(("file", "log", "logs", "model")):
            pool = st.one_of(pool, random_file(root, files["arrays"]))
        argv += [name, *(draw(pool) for _ in range(n))]
    out = None
    if out_kind is not None:
        # a fresh name for every example (hypothesis replays draws while it shrinks)
        out = str(root / f"out{draw(st.integers(0, 10**9))}-{next(_FRESH)}")
        out += "" if out_kind == "dir" else out_kind
        argv += ["--out", out]
        if out_kind == "dir" and draw(st.booleans()):   # an earlier run's results
            Path(out).mkdir()
            (Path(out) / "results.json").write_text('{"old": true}\n')
            argv.append("--force")
    return command, argv, out


_FRESH = itertools.count()


def _snapshot(path: str | None) -> dict | None:
    if path is None or not os.path.lexists(path):
        return None
    p = Path(path)
    if p.is_file():
        return {"": p.read_bytes()}
    return {str(f.relative_to(p)): f.read_bytes() for f in sorted(p.rglob("*")) if f.is_file()}


class _Hang(Exception):
    pass


def _alarm(*_):
    raise _Hang(f"no answer within {TIME_LIMIT} s")


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                 HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_random_flags_and_files_never_crash_hang_or_half_write(files, data, capsys,
                                                               monkeypatch):
    command, argv, out = data.draw(invocation(files))
    monkeypatch.setenv("METACAL_MAX_BYTES", str(MAX_BYTES))
    before = _snapshot(out)
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(TIME_LIMIT)
    try:
        try:
            code = cli_main(argv)
        except SystemExit as exc:    # argparse
            code = exc.code
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    err = [line for line in capsys.readouterr().err.replace("\r", "\n").splitlines()
           if line.strip()]
    assert code in (0, 1, 2), (argv, err)
    assert not any("Traceback" in line for line in err), (argv, err)
    if code == 2:
        assert err and err[-1].startswith(f"metacal {argv[0]}"), (argv, err)
        assert _snapshot(out) == before, (argv, "a refused run changed --out")
    if out is not None:
        left = [p.name for p in Path(out).parent.iterdir()
                if p.name.startswith(f".{Path(out).name}.")]
        assert not left, (argv, left)


# ---------------------------------------------------------------- SIGKILL over an output

_KILL_BETWEEN_WRITES = """
import os, signal, sys
import metacal.cli.simulate as sim
def save_json(path, data):   # die after log.npz is written, before metrics.json
    os.kill(os.getpid(), signal.SIGKILL)
sim.save_json = save_json
from metacal.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _run(argv, timeout=300, script=None, **kw):
    cmd = [sys.executable, "-c", script, *argv] if script else [sys.executable, "-m",
                                                               "metacal", *argv]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)


def _state(out: Path) -> tuple:
    """What identifies a run's output: the log's bytes, the metrics (but the wall time) and
    the seed of the saved settings."""
    files = {p.name: p for p in out.iterdir()}
    metrics = json.loads(files["metrics.json"].read_text()) if "metrics.json" in files else {}
    metrics.pop("wall_time_s", None)
    seed = [line for line in files["config.toml"].read_text().splitlines()
            if line.startswith("seed")] if "config.toml" in files else None
    log = files["log.npz"].read_bytes() if "log.npz" in files else None
    return log, json.dumps(metrics, sort_keys=True), seed


def test_sigkill_of_simulate_leaves_the_old_or_the_new_output(tmp_path):
    """``simulate --force`` over an earlier output, killed between its writes and at several
    moments of its run: ``--out`` holds the old files or the new ones, never a mix, and
    nothing of the killed run is left once the next run is done."""
    sim = ["simulate", "--scenario", "hover", "--duration", "0.4"]
    out, ref = tmp_path / "out", tmp_path / "ref"
    assert _run([*sim, "--seed", "1", "--out", str(out)]).returncode == 0
    assert _run([*sim, "--seed", "2", "--out", str(ref)]).returncode == 0
    old, new = _state(out), _state(ref)
    assert old != new and None not in old and None not in new
    res = _run([*sim, "--seed", "2", "--out", str(out), "--force"],
               script=_KILL_BETWEEN_WRITES)
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert _state(out) == old
    for delay in (1.0, 3.0, 6.0):
        proc = subprocess.Popen([sys.executable, "-m", "metacal", *sim, "--seed", "2",
                                 "--out", str(out), "--force"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        assert _state(out) in (old, new)
    assert _run([*sim, "--seed", "2", "--out", str(out), "--force"]).returncode == 0
    assert _state(out) == new
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_export_log_checked_before_the_first_write(tmp_path):
    """``simulate --export-log BAD --out W/old`` refuses before writing anything."""
    out = tmp_path / "old"
    out.mkdir()
    (out / "results.json").write_text("{}\n")
    (tmp_path / "dir.npz").mkdir()
    for bad in (tmp_path / "dir.npz", tmp_path / "x.txt", out / "results.json" / "x.npz"):
        code = cli_main(["simulate", "--scenario", "hover", "--duration", "0.2", "--out",
                         str(out), "--force", "--export-log", str(bad)])
        assert code == 2
        assert sorted(p.name for p in out.iterdir()) == ["results.json"]
        assert not (tmp_path / "x.txt").exists()


# ---------------------------------------------------------------- Ray start-up

def test_a_ray_that_fails_to_start_is_one_line(monkeypatch):
    """``ray.init`` raises a bare ``Exception`` when a local Ray does not start in time."""
    ray = pytest.importorskip("ray")
    from metacal import MetacalError, backend

    def init(**_):
        raise Exception("The current node timed out during startup.\nmore detail")

    monkeypatch.setattr(ray, "init", init)
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    with pytest.raises(MetacalError, match="timed out during startup") as info:
        backend._ray_start(1, None)
    assert "\n" not in str(info.value)


def test_ray_address_without_a_listener_is_refused_fast(monkeypatch):
    import socket
    import time

    from metacal import MetacalError, backend

    with socket.socket() as s:   # a port that was free a moment ago
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(MetacalError, match="cannot reach Ray"):
        backend.probe_address(f"127.0.0.1:{port}")
    with pytest.raises(MetacalError, match="cannot reach Ray"):
        backend.probe_address(f"ray://127.0.0.1:{port}")
    assert time.monotonic() - t0 < backend.RAY_CONNECT_TIMEOUT
    monkeypatch.setenv("METACAL_RAY_TIMEOUT", "-3")
    with pytest.raises(MetacalError, match="METACAL_RAY_TIMEOUT"):
        backend.probe_address(f"127.0.0.1:{port}")


# ---------------------------------------------------------------- CSV rows reordered

def test_csv_rows_sorted_and_duplicates_dropped_are_said(files, tmp_path, capsys):
    lines = Path(files["csv"]).read_text().splitlines()
    header, rows = lines[0], lines[1:]
    rows[3], rows[4] = rows[4], rows[3]        # one step backwards
    rows.insert(8, rows[7])                     # one duplicate time stamp
    (tmp_path / "r.csv").write_text("\n".join([header, *rows]) + "\n")
    out = tmp_path / "l.npz"
    assert cli_main(["import", "csv", str(tmp_path / "r.csv"), "--columns", files["cols"],
                     "--vehicle", "paper", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "1 time steps backwards: rows sorted by time" in err, err
    assert "1 rows with a duplicate time stamp dropped" in err, err
    with np.load(out) as f:
        assert f["t"].shape[0] == len(lines) - 1
        assert np.all(np.diff(f["t"]) > 0)
    capsys.readouterr()
    assert cli_main(["import", "csv", files["csv"], "--columns", files["cols"], "--vehicle",
                     "paper", "--out", str(tmp_path / "clean.npz")]) == 0
    assert "dropped" not in capsys.readouterr().err

