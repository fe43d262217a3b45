"""Bounded readers of input files: TOML (:func:`read_toml`) and ``.npz`` (:func:`read_npz`).

Every configuration, vehicle, gains, calibration and column-map file is read by
:func:`read_toml`, every flight log, dataset, force profile and model-weights file by
:func:`read_npz`; both are re-exported by :mod:`metacal.io`. Neither can hang, exhaust memory
or end in a traceback on a hostile file; every refusal is a one-line
:class:`~metacal.MetacalError` naming the file:

- only a regular file is opened (a FIFO, a device such as ``/dev/zero``, a directory or a
  socket is refused before it is opened, so nothing blocks);
- a TOML file is at most :data:`TOML_MAX_BYTES` long and nests tables and arrays at most
  :data:`TOML_MAX_DEPTH` deep; any parser failure (invalid syntax, bad encoding, a
  recursion too deep for the parser) is refused;
- an ``.npz`` holds only ``.npy`` members of plain numeric, boolean or string dtype (no
  object arrays: nothing in a data file can run code). Each member's shape and dtype are read
  from its ``.npy`` header, which sits at the start of the member, without decompressing the
  data; the declared sizes of all members together must stay within :data:`NPZ_MAX_BYTES`
  (``METACAL_NPZ_MAX_BYTES`` overrides it; a caller may pass a smaller ``max_bytes``) and
  within the available memory (:func:`metacal.io.check_allocation`) before one is read.
"""

from __future__ import annotations

import math
import os
import stat
import zipfile
from pathlib import Path

import numpy as np

from metacal import MetacalError

TOML_MAX_BYTES = 1 << 20
"""Largest TOML input, bytes (1 MiB: configuration files are a few kB)."""
TOML_MAX_DEPTH = 32
"""Deepest nesting of tables and arrays accepted in a TOML input (the deepest schema nests 3)."""
NPZ_MAX_BYTES = 4 << 30
"""Largest total size of the arrays of one ``.npz`` as declared by their headers, bytes
(4 GiB: an hour of 1 kHz flight log with 100 channels in float64 is 2.9 GB)."""
NPZ_DTYPE_KINDS = "biufcSU"
"""Accepted ``dtype.kind`` of ``.npz`` members: bool, integers, floats, complex, strings."""


def _regular_file(path: Path, what: str) -> int:
    """Size of ``path`` when it is a regular file; a one-line error otherwise (not opened)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise MetacalError(f"{what} not found: {path}") from None
    except OSError as exc:
        raise MetacalError(f"{what} {path}: cannot read ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise MetacalError(f"{what} is a directory: {path}")
    if not stat.S_ISREG(st.st_mode):
        raise MetacalError(f"{what} {path}: not a regular file (a FIFO, device or socket)")
    return st.st_size


def _depth(value: object) -> int:
    """Nesting depth of parsed TOML (a scalar 0, ``[1]`` 1, ``{a = [1]}`` 2), iteratively."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            stack.extend((x, d + 1) for x in v.values())
        elif isinstance(v, list):
            stack.extend((x, d + 1) for x in v)
        else:
            continue
        deepest = max(deepest, d + 1)
        if deepest > TOML_MAX_DEPTH:
            break
    return deepest


def read_toml(path: str | Path, what: str) -> dict:
    """Parse a TOML file (module docstring); every failure is a one-line MetacalError naming
    ``what`` (e.g. "gains file")."""
    import tomllib

    path = Path(path)
    size = _regular_file(path, what)
    if size > TOML_MAX_BYTES:
        raise MetacalError(f"{path}: {what} of {size} bytes, more than the {TOML_MAX_BYTES} "
                           "a TOML input may have")
    try:
        with open(path, "rb") as f:
            raw = f.read(TOML_MAX_BYTES + 1)
    except OSError as exc:
        raise MetacalError(f"{what} {path}: cannot read ({exc.strerror})") from None
    if len(raw) > TOML_MAX_BYTES:              # grew after the check
        raise MetacalError(f"{path}: {what} longer than {TOML_MAX_BYTES} bytes")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:120]
        raise MetacalError(f"{path}: not valid TOML ({first})") from None
    except RecursionError:
        raise MetacalError(f"{path}: not valid TOML (nested deeper than the parser can "
                           f"read; at most {TOML_MAX_DEPTH} levels are accepted)") from None
    if _depth(data) > TOML_MAX_DEPTH:
        raise MetacalError(f"{path}: {what} nests tables or arrays more than "
                           f"{TOML_MAX_DEPTH} levels deep")
    return data


def npz_limit() -> int:
    """:data:`NPZ_MAX_BYTES`, or ``METACAL_NPZ_MAX_BYTES`` when set."""
    from metacal.env import env_number

    return int(env_number("METACAL_NPZ_MAX_BYTES", NPZ_MAX_BYTES, "a number of bytes"))


def _member_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo, where: str
                   ) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype an ``.npy`` member declares (only its header is decompressed)."""
    fmt = np.lib.format
    with zf.open(info) as fp:
        try:
            version = fmt.read_magic(fp)
        except ValueError:
            raise MetacalError(f"{where}: member {info.filename!r} is not a .npy array") from None
        if version == (1, 0):
            shape, _, dtype = fmt.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, _, dtype = fmt.read_array_header_2_0(fp)
        else:
            raise MetacalError(f"{where}: member {info.filename!r} has .npy format "
                               f"{version}, not 1.0 or 2.0")
    return tuple(int(n) for n in shape), dtype


def read_npz(path: str | Path, what: str, max_bytes: int | None = None
             ) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file, each member's declared shape and dtype checked before
    anything is read (module docstring; ``max_bytes``: a lower limit than :func:`npz_limit`).
    A missing, empty, truncated, oversized or non-zip file is a one-line
    :class:`~metacal.MetacalError` naming ``what`` (e.g. "flight log")."""
    from metacal.io import check_allocation

    path = Path(path)
    _regular_file(path, what)
    limit = npz_limit() if max_bytes is None else min(int(max_bytes), npz_limit())
    try:
        with zipfile.ZipFile(path) as zf:
            total = 0
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    raise MetacalError(f"{path}: member {info.filename!r} of the {what} is "
                                       "not a .npy array")
                shape, dtype = _member_header(zf, info, str(path))
                if dtype.hasobject or dtype.kind not in NPZ_DTYPE_KINDS or dtype.fields:
                    raise MetacalError(f"{path}: array {info.filename[:-4]!r} of the {what} has "
                                       f"dtype {dtype}, not a plain number or string type")
                total += math.prod(shape) * dtype.itemsize
                if total > limit:
                    raise MetacalError(
                        f"{path}: the arrays of the {what} declare {total} bytes (array "
                        f"{info.filename[:-4]!r}, shape {shape}, {dtype}), more than the "
                        f"{limit} accepted (METACAL_NPZ_MAX_BYTES)")
            check_allocation(total, f"{path}: the {what}")
        with np.load(path, allow_pickle=False) as data:
            if not hasattr(data, "files"):
                raise MetacalError(f"{path}: not a readable .npz {what} (a bare .npy array)")
            return {k: data[k] for k in data.files}
    except MetacalError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError,
            NotImplementedError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:100]
        raise MetacalError(f"{path}: not a readable .npz {what} ({first})") from None
