"""Interrupted and failed writes never lose or half-overwrite earlier output (metacal.io)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from metacal import MetacalError
from metacal import io as mio
from metacal.symbolic import representation as rep


def _tree(path: Path) -> dict:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file()}


def test_atomic_dir_failure_leaves_old_directory_intact(tmp_path):
    out = tmp_path / "out"
    with mio.atomic_dir(out) as d:
        (d / "a.txt").write_text("old a")
        (d / "b.txt").write_text("old b")
    before = _tree(out)
    with pytest.raises(RuntimeError):
        with mio.atomic_dir(out) as d:
            (d / "a.txt").write_text("new a")
            raise RuntimeError("second file failed")
    assert _tree(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["out"]     # no temporaries left


def test_atomic_dir_replaces_written_files_keeps_others_drops_named(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "a.txt").write_text("old a")
    (out / "notes.md").write_text("mine")
    (out / "stale.casadi").write_text("old export")
    (out / "sub").mkdir()
    (out / "sub" / "x").write_text("x")
    with mio.atomic_dir(out, drop=("stale.casadi",)) as d:
        (d / "a.txt").write_text("new a")
    assert _tree(out) == {"a.txt": b"new a", "notes.md": b"mine", "sub/x": b"x"}


def test_file_in_the_way_is_one_line_error(tmp_path):
    f = tmp_path / "file"
    f.write_text("keep")
    for call in (lambda: mio.atomic_dir(f).__enter__(),
                 lambda: mio.save_json(f / "x.json", {}),
                 lambda: mio.save_npz(tmp_path, a=np.zeros(1)),
                 lambda: mio.ensure_dir(f / "a" / "b")):
        with pytest.raises(MetacalError) as info:
            call()
        assert len(str(info.value).splitlines()) == 1
    assert f.read_text() == "keep"


def test_save_json_never_writes_nan(tmp_path):
    mio.save_json(tmp_path / "m.json", {"a": float("nan"), "b": [1.0, float("inf")],
                                        "c": np.float64(2.5)})
    text = (tmp_path / "m.json").read_text()
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": 2.5}
    assert "NaN" not in text and "Infinity" not in text


WRITER = """
import sys, time
from metacal.io import atomic_path
with atomic_path(sys.argv[1], ".npz") as tmp:
    tmp.write_bytes(b"x" * 1000000)
    print("writing", flush=True)
    time.sleep(60)
"""


def test_sigkill_during_write_leaves_target_and_next_run_cleans_the_temp(tmp_path):
    target = tmp_path / "data.npz"
    mio.save_npz(target, a=np.arange(3.0))
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(target)],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    temps = [p for p in tmp_path.iterdir() if p.name.startswith(".data.npz.tmp-")]
    assert len(temps) == 1 and temps[0].stat().st_size == 1000000   # the killed write
    with np.load(target) as f:                                        # target untouched
        np.testing.assert_array_equal(f["a"], np.arange(3.0))
    mio.save_npz(target, a=np.arange(4.0))                            # the next run
    assert [p.name for p in tmp_path.iterdir()] == ["data.npz"]


def test_clean_stale_keeps_temporaries_of_live_writers(tmp_path):
    live = tmp_path / f".x.npz.tmp-{os.getppid()}-abc.npz"     # parent process: alive
    live.write_text("in progress")
    old = tmp_path / f".x.npz.tmp-{os.getpid()}-old.npz"      # this pid, but older than us
    old.write_text("stale")
    t = time.time() - 10 * 86400
    os.utime(old, (t, t))
    removed = mio.clean_stale(tmp_path)
    assert removed == [old] and live.exists()


def test_check_allocation_refuses_terabytes(monkeypatch):
    mio.check_allocation(1e6, "small")
    with pytest.raises(MetacalError, match="would need 2 TB"):
        mio.check_allocation(2e12, "the log")
    monkeypatch.setenv("METACAL_MAX_BYTES", "1000")
    with pytest.raises(MetacalError, match="1 KB available"):
        mio.check_allocation(2000, "x")


def test_failed_artifact_write_keeps_the_good_model(tmp_path, monkeypatch):
    """A run that fails while writing the model (here: meta.json) leaves the previous model
    loadable and byte-identical (before: weights.npz was already replaced -> mismatch)."""
    import shutil

    model = tmp_path / "model"
    shutil.copytree(rep.default_model_dir(), model)
    before = _tree(model)
    with np.load(model / "weights.npz") as f:
        w = {k: f[k] * 1.01 for k in f.files}
    meta = json.loads((model / "meta.json").read_text())

    def fail(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rep, "save_json", fail)
    with pytest.raises(OSError):
        rep.save_artifact(model, w, meta)
    assert _tree(model) == before
    rep.load_representation(model)


def test_verify_synthesize_writes_out_toml(tmp_path):
    from metacal.cli import main

    assert main(["verify", "--synthesize", str(tmp_path / "g"), "--no-joint-lmi"]) in (0, 1)
    assert [p.name for p in tmp_path.iterdir()] == ["g.toml"]
    from metacal.symbolic.gains import Gains

    Gains.load_toml(tmp_path / "g.toml")


def test_save_toml_round_trips_and_refuses_unwritable_values(tmp_path):
    from metacal.io import read_toml, save_toml

    path = tmp_path / "g.toml"
    data = {"dt": 0.02, "observer": {"L": [1.0, 2.5], "name": "do"}}
    save_toml(path, data)
    assert read_toml(path, "test file") == data
    with pytest.raises(MetacalError, match="cannot write as TOML"):
        save_toml(path, {"dt": None})
    assert read_toml(path, "test file") == data          # the old file is untouched
    assert [p.name for p in tmp_path.iterdir()] == ["g.toml"]


@pytest.mark.parametrize("text", ["lots", "inf", "nan", "-1"])
def test_environment_numbers_are_refused_in_one_line(monkeypatch, text):
    """METACAL_* overrides that are not finite numbers in range are one MetacalError each
    (METACAL_MAX_BYTES=inf used to end in an OverflowError)."""
    from metacal.backend import connect_timeout
    from metacal.io import available_memory
    from metacal.readers import npz_limit

    for name, read in (("METACAL_MAX_BYTES", available_memory),
                       ("METACAL_NPZ_MAX_BYTES", npz_limit),
                       ("METACAL_RAY_TIMEOUT", connect_timeout)):
        monkeypatch.setenv(name, text)
        with pytest.raises(MetacalError, match=f"{name} must be"):
            read()
        monkeypatch.delenv(name)
