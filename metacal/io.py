"""Atomic file output: nothing already written is lost or half-overwritten by a failed run.

Every writer builds its output next to the target under a hidden, pid-named temporary name
(``.<name>.tmp-<pid>-<random>``) and renames it into place only when complete (``os.replace``
is atomic on one file system):

- :func:`atomic_path` / :func:`save_npz` / :func:`save_json` / :func:`save_toml` /
  :func:`save_text`: one file;
- :func:`atomic_dir`: a multi-file output (a model directory, a results directory). The new
  directory is built complete beside the target, then swapped in with one atomic exchange
  (``renameat2(RENAME_EXCHANGE)`` on Linux; elsewhere two renames). Files of the old directory
  that the new one does not write are carried over (hard links), so unrelated files are kept.

A process killed while writing leaves its temporary behind; the next write into the same
directory removes temporaries whose writing process is gone (:func:`clean_stale`).

Every failure to write (a file where a directory should be, a directory where a file should be,
no permission, disk full) is a one-line :class:`WriteError` (a :class:`metacal.MetacalError`
and an :class:`OSError`).

:func:`check_allocation` refuses, before allocating, array sizes the machine cannot hold.
The bounded readers of input files, :func:`read_toml` and :func:`read_npz`, live in
:mod:`metacal.readers` and are re-exported here.
"""

from __future__ import annotations

import ctypes
import errno
import json
import math
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.readers import read_npz, read_toml

__all__ = ["WriteError", "atomic_dir", "atomic_path", "available_memory", "check_allocation",
           "check_output_dir", "clean_stale", "ensure_dir", "read_npz", "read_toml",
           "save_json", "save_npz", "save_text", "save_toml"]

_TMP_RE = re.compile(r"^\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-")


def _pid_start_time(pid: int) -> float | None:
    """Start time of process ``pid`` (Unix seconds), ``None`` if it does not exist.
    Where ``/proc`` is unavailable, a live process is assumed to have started at time 0."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except (PermissionError, OSError):
        pass
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        ticks = int(stat.rsplit(")", 1)[1].split()[19])   # field 22: starttime
        btime = next(int(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                     if line.startswith("btime"))
        return btime + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return 0.0


def clean_stale(directory: str | Path, name: str | None = None) -> list[Path]:
    """Remove temporaries (``.<name>.tmp-<pid>-*``, ``.<name>.old-<pid>-*``) in ``directory``
    left by writers that were killed: the pid no longer runs, or the temporary is older than
    the process now holding that pid. ``name`` restricts to one target. Returns what was
    removed."""
    directory = Path(directory)
    removed = []
    try:
        entries = list(directory.iterdir())
    except OSError:
        return removed
    for entry in entries:
        m = _TMP_RE.match(entry.name)
        if not m or (name is not None and m["name"] != name):
            continue
        pid = int(m["pid"])
        start = _pid_start_time(pid)
        try:
            mtime = entry.lstat().st_mtime
        except OSError:
            continue
        if start is not None and mtime >= start - 1.0:
            continue     # a live writer (possibly this process)
        try:
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
            removed.append(entry)
        except OSError:
            pass
    return removed


class WriteError(MetacalError, OSError):
    """A failed write: a one-line :class:`~metacal.MetacalError` for the CLI that is also an
    :class:`OSError` for callers that handle I/O errors."""


def _os_error(path: Path, exc: OSError) -> WriteError:
    if isinstance(exc, WriteError):
        return exc
    reason = exc.strerror or str(exc) or type(exc).__name__
    if isinstance(exc, NotADirectoryError | FileExistsError) or exc.errno == errno.ENOTDIR:
        reason = "a file is in the way where a directory is needed"
    return WriteError(f"cannot write {path}: {reason}")


def ensure_dir(path: str | Path) -> Path:
    """Create directory ``path`` (and parents); a file in the way is a one-line error."""
    path = check_output_dir(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _os_error(path, exc) from None
    return path


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


@contextmanager
def atomic_path(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path in the target's directory; rename onto ``path`` on success.

    ``path`` may not be an existing directory, and its parents may not be files (one-line
    :class:`~metacal.MetacalError`)."""
    path = Path(path)
    if path.is_dir():
        raise MetacalError(f"cannot write {path}: it is an existing directory")
    ensure_dir(path.parent)
    clean_stale(path.parent, path.name)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-{os.getpid()}-",
                                   suffix=suffix or path.suffix, dir=path.parent)
        os.close(fd)
        os.chmod(tmp, 0o666 & ~_umask())   # mkstemp creates 0600; normal permissions
    except OSError as exc:
        raise _os_error(path, exc) from None
    try:
        try:
            yield Path(tmp)
            os.replace(tmp, path)
        except OSError as exc:
            raise _os_error(path, exc) from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _carry_over(old: Path, new: Path, drop: tuple[str, ...]) -> None:
    for entry in old.iterdir():
        dst = new / entry.name
        if entry.name in drop or dst.exists() or dst.is_symlink() or _TMP_RE.match(entry.name):
            continue
        if entry.is_symlink():
            os.symlink(os.readlink(entry), dst)
        elif entry.is_dir():
            shutil.copytree(entry, dst, symlinks=True, copy_function=_link_or_copy)
        else:
            _link_or_copy(str(entry), str(dst))


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Atomically exchange two paths (Linux ``renameat2``); False if unsupported."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


@contextmanager
def atomic_dir(path: str | Path, drop: tuple[str, ...] = ()) -> Iterator[Path]:
    """Yield a new empty directory beside ``path``; on success it replaces ``path`` whole.

    Write every file of a multi-file output into the yielded directory. When the block
    finishes, entries of an existing ``path`` that were not written are carried over (except
    the names in ``drop``), then the new directory is swapped in atomically. An exception or a
    kill inside the block leaves ``path`` exactly as it was. ``path`` being an existing file
    is a one-line :class:`~metacal.MetacalError`."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise MetacalError(f"cannot write {path}: it exists and is not a directory")
    ensure_dir(path.parent)
    clean_stale(path.parent, path.name)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-{os.getpid()}-", dir=path.parent))
        os.chmod(tmp, 0o777 & ~_umask())
    except OSError as exc:
        raise _os_error(path, exc) from None
    try:
        yield tmp
        try:
            if path.is_dir():
                _carry_over(path, tmp, tuple(drop))
                if not _exchange(tmp, path):
                    old = path.parent / f".{path.name}.old-{os.getpid()}-{time.time_ns()}"
                    os.rename(path, old)
                    os.rename(tmp, path)
                    tmp = old
            else:
                os.rename(tmp, path)
        except OSError as exc:
            raise _os_error(path, exc) from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def save_npz(path: str | Path, **arrays) -> None:
    """Write arrays to an uncompressed ``.npz`` atomically (plain numeric arrays only:
    read back with ``allow_pickle=False``)."""
    with atomic_path(path, ".npz") as tmp:
        np.savez(tmp, **arrays)


def _default(o: object) -> object:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o)}")


def _finite(o: object) -> object:
    """JSON has no NaN/Inf: non-finite floats become ``null``."""
    if isinstance(o, float):
        return o if np.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    return o


def save_json(path: str | Path, data: object) -> None:
    """Write ``data`` as strict JSON atomically (numpy values converted; NaN/Inf -> null)."""
    text = json.dumps(_finite(json.loads(json.dumps(data, default=_default))), indent=2,
                      allow_nan=False)
    with atomic_path(path, ".json") as tmp:
        tmp.write_text(text + "\n")


def save_text(path: str | Path, text: str) -> None:
    """Write ``text`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def save_toml(path: str | Path, data: dict) -> None:
    """Write the mapping ``data`` (tables, numbers, strings, lists) as TOML atomically.

    The one TOML writer of the project (gains, vehicle, calibration and config files); read
    back with :func:`read_toml`. A value TOML cannot hold (``None``, an object) is a one-line
    :class:`metacal.MetacalError` and nothing is written.
    """
    import tomli_w

    try:
        text = tomli_w.dumps(data)
    except TypeError as exc:
        raise MetacalError(f"{path}: cannot write as TOML ({exc})") from None
    save_text(path, text)


def available_memory() -> int:
    """Bytes of memory available to this process (``METACAL_MAX_BYTES`` overrides;
    ``MemAvailable`` of ``/proc/meminfo`` on Linux; else 8 GiB)."""
    from metacal.env import env_number

    if os.environ.get("METACAL_MAX_BYTES"):
        return int(env_number("METACAL_MAX_BYTES", 0, "a number of bytes"))
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 8 << 30


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"


def check_allocation(n_bytes: float, what: str) -> None:
    """Refuse (one-line :class:`~metacal.MetacalError`) an allocation of ``n_bytes`` for
    ``what`` (e.g. "the simulation log (B=4, T=5e10)") that exceeds the limit, the available
    memory (:func:`available_memory`, ``METACAL_MAX_BYTES`` overrides). Every size a user
    gives (a flag, a config key, a file's declared shape) is checked here before the
    allocation; ``n_bytes = inf`` (a size beyond a float) is refused the same way."""
    if np.isnan(n_bytes) or n_bytes < 0:
        raise MetacalError(f"{what}: size is not a number of bytes ({n_bytes})")
    limit = available_memory()
    if math.isinf(n_bytes):
        raise MetacalError(f"{what} would need more memory than any machine has (more than "
                           f"the {_fmt_bytes(limit)} available): reduce the size")
    if n_bytes > limit:
        raise MetacalError(f"{what} would need {_fmt_bytes(n_bytes)} of memory, more than the "
                           f"{_fmt_bytes(limit)} available: reduce the size")


def check_output_dir(path: str | Path) -> Path:
    """Fail early (one-line :class:`~metacal.MetacalError`) when ``path`` cannot become an
    output directory: it, or one of its parents, is an existing non-directory."""
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists() or p.is_symlink():
            if not p.is_dir():
                raise MetacalError(f"cannot write {path}: {p} exists and is not a directory")
            break
    return path
