"""The bounded readers (:mod:`metacal.readers`) through the commands that use them: deeply
nested, oversized or non-regular TOML inputs, and ``.npz`` files whose members declare more
than the limit or a dtype that is not plain data, give one line and exit 2 -- fast, without
reading the data."""

from __future__ import annotations

import os
import signal
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from metacal import MetacalError
from metacal.cli import main as cli_main
from metacal.readers import NPZ_MAX_BYTES, TOML_MAX_BYTES, TOML_MAX_DEPTH, read_npz, read_toml

DEEP = "x = " + "[" * 4000 + "]" * 4000 + "\n"


@pytest.fixture
def time_limit():
    """A case that hangs (e.g. blocked opening a FIFO) fails after 30 s."""
    def _raise(*_):
        raise TimeoutError("did not finish within 30 s")

    old = signal.signal(signal.SIGALRM, _raise)
    signal.alarm(30)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def _one_line_exit_2(argv, capsys, fragment):
    code = cli_main([str(a) for a in argv])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 2 and len(err) == 1, (code, err)
    assert fragment in err[0] and "Traceback" not in err[0], err


@pytest.fixture(scope="module")
def toml_files(tmp_path_factory):
    root = tmp_path_factory.mktemp("toml")
    files = {"deep": root / "deep.toml", "big": root / "big.toml",
             "moderate": root / "moderate.toml", "fifo": root / "fifo.toml",
             "dev": root / "zero.toml"}
    files["deep"].write_text(DEEP)
    files["big"].write_text("# " + "x" * TOML_MAX_BYTES + "\n")
    # parses (Python's parser manages 40 levels) but nests beyond TOML_MAX_DEPTH
    files["moderate"].write_text("x = " + "[" * 40 + "]" * 40 + "\n")
    os.mkfifo(files["fifo"])
    os.symlink("/dev/zero", files["dev"])        # a device under a .toml name
    return files


@pytest.mark.parametrize("kind, fragment", [
    ("deep", "nested deeper"), ("moderate", f"more than {TOML_MAX_DEPTH} levels"),
    ("big", "more than"), ("fifo", "not a regular file"), ("dev", "not a regular file")])
@pytest.mark.parametrize("flag", ["config", "vehicle", "gains", "columns"])
def test_every_toml_input_refuses_hostile_files(flag, kind, fragment, toml_files, tmp_path,
                                                capsys, time_limit):
    path = toml_files[kind]
    out = tmp_path / "out"
    argv = {"config": ["simulate", "--config", path, "--out", out],
            "vehicle": ["simulate", "--scenario", "hover", "--vehicle", path, "--out", out],
            "gains": ["codegen", "--estimator", "do", "--gains", path, "--out", out],
            "columns": ["import", "csv", toml_files["big"].parent / "none.csv",
                        "--columns", path, "--out", tmp_path / "out.npz"]}[flag]
    if flag == "columns":     # a CSV to import, so only the column map can fail
        Path(argv[2]).write_text("t,x\n0,1\n")
    t0 = time.perf_counter()
    _one_line_exit_2(argv, capsys, fragment)
    assert time.perf_counter() - t0 < 20
    assert not out.exists() and not (tmp_path / "out.npz").exists()


def test_read_toml_accepts_a_normal_file(tmp_path):
    (tmp_path / "a.toml").write_text("a = 1\n[b]\nc = [[1, 2], [3]]\n")
    assert read_toml(tmp_path / "a.toml", "x") == {"a": 1, "b": {"c": [[1, 2], [3]]}}


def _npy_header(shape, dtype="<f8") -> bytes:
    """A .npy member: the header declaring ``shape`` and a few bytes of data."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False,
                                               "shape": shape})
    return buf.getvalue() + b"\0" * 64


@pytest.fixture(scope="module")
def npz_files(tmp_path_factory, ):
    root = tmp_path_factory.mktemp("npz")
    sim = root / "sim"
    assert cli_main(["simulate", "--scenario", "hover", "--duration", "0.4", "--out",
                     str(sim)]) == 0
    files = {"good": sim / "log.npz"}
    with np.load(files["good"]) as f:
        log = {k: f[k] for k in f.files}

    def crafted(name, member, data):
        path = root / f"{name}.npz"
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
            for k, v in log.items():
                if k != member:
                    with z.open(f"{k}.npy", "w") as fp:
                        np.lib.format.write_array(fp, v)
            z.writestr(f"{member}.npy", data)
        files[name] = path
    crafted("huge_shape", "v", _npy_header((10**15, 3)))
    crafted("over_limit", "v", _npy_header((NPZ_MAX_BYTES // 24 + 1, 3)))
    crafted("object", "v", _npy_header((3,), "|O"))
    crafted("not_npy", "v", b"just bytes, not an array")
    # a real, compressible 64 MB member: refused under a lowered limit before it is inflated
    big = root / "zeros.npz"
    with zipfile.ZipFile(big, "w", zipfile.ZIP_DEFLATED) as z:
        for k, v in log.items():
            with z.open(f"{k}.npy", "w") as fp:
                np.lib.format.write_array(fp, v if k != "v" else np.zeros((8 << 20) // 3 * 3)
                                          .reshape(-1, 3))
    files["zeros"] = big
    return files


@pytest.mark.parametrize("kind, fragment", [
    ("huge_shape", "more than"), ("over_limit", "more than"), ("object", "dtype object"),
    ("not_npy", "not a .npy array")])
@pytest.mark.parametrize("command", ["log-info", "estimate"])
def test_flight_log_npz_limits(command, kind, fragment, npz_files, tmp_path, capsys,
                               time_limit):
    path = npz_files[kind]
    argv = (["log", "info", path] if command == "log-info" else
            ["estimate", "--log", path, "--estimator", "do", "--out", tmp_path / "o"])
    t0 = time.perf_counter()
    _one_line_exit_2(argv, capsys, fragment)
    assert time.perf_counter() - t0 < 20


def test_npz_limit_from_the_environment(npz_files, monkeypatch, capsys):
    assert set(read_npz(npz_files["zeros"], "flight log")) >= {"t", "v"}   # under the default
    monkeypatch.setenv("METACAL_NPZ_MAX_BYTES", str(32 << 20))
    _one_line_exit_2(["log", "info", npz_files["zeros"]], capsys, "METACAL_NPZ_MAX_BYTES")
    with pytest.raises(MetacalError, match="more than"):
        read_npz(npz_files["good"], "flight log", max_bytes=100)
    monkeypatch.setenv("METACAL_NPZ_MAX_BYTES", "lots")
    with pytest.raises(MetacalError, match="must be a number"):
        read_npz(npz_files["good"], "flight log")


def test_good_log_still_reads(npz_files, capsys):
    assert cli_main(["log", "info", str(npz_files["good"])]) == 0
