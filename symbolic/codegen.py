"""C code generation: CasADi Functions to standalone C and to loadable shared libraries.

:func:`generate_c` writes a ``.c`` file and header for a set of Functions (static memory,
no heap: CasADi's generated code works on caller-provided work vectors). :func:`compile_shared`
generates and compiles one Function with the system C compiler into a cache directory keyed by
the Function's serialized form, and loads it back as ``casadi.external`` -- the same numbers,
evaluated natively. Without a compiler (or with ``METACAL_NO_COMPILE`` set) it returns
``None`` and callers fall back to the CasADi virtual machine.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca


def cache_dir() -> Path:
    """The compile cache directory (``$METACAL_CACHE``, else ``$XDG_CACHE_HOME/metacal`` or
    ``~/.cache/metacal``, then ``codegen/``), created if missing."""
    root = os.environ.get("METACAL_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "metacal")
    path = Path(root) / "codegen"
    path.mkdir(parents=True, exist_ok=True)
    return path


def generate_c(functions: list[ca.Function], out_dir: str | Path, name: str,
               options: dict | None = None) -> Path:
    """Write ``out_dir/name.c`` and ``out_dir/name.h`` containing ``functions``
    (``options``: extra ``casadi.CodeGenerator`` options, e.g. ``prefix``)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": True, **(options or {})})
    for fn in functions:
        cg.add(fn)
    cg.generate(str(out_dir) + os.sep)
    return out_dir / f"{name}.c"


def compile_enabled() -> bool:
    """False when the environment variable ``METACAL_NO_COMPILE`` is set (non-empty): every
    caller then evaluates the interpreted Function (e.g. to rule out the compiler)."""
    return os.environ.get("METACAL_NO_COMPILE", "") == ""


def compile_shared(fn: ca.Function, flags: tuple[str, ...] = ("-O2",)) -> ca.Function | None:
    """Compile ``fn`` to a shared library (cached) and load it.

    ``None`` (callers keep the interpreted ``fn``) without a C compiler, when compilation
    fails, or when ``METACAL_NO_COMPILE`` is set. The cache key is the Function's serialized
    form, the flags and the CasADi version; the library is written under a temporary name
    and renamed, so concurrent builders never load half a file.
    """
    if not compile_enabled():
        return None
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        return None
    key = hashlib.sha1((fn.serialize() + " ".join(flags) + ca.__version__).encode()).hexdigest()
    lib = cache_dir() / f"{fn.name()}_{key[:16]}.so"
    try:
        if not lib.exists():
            with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
                src = generate_c([fn], tmp, f"{fn.name()}_{key[:16]}")
                tmp_lib = Path(tmp) / lib.name
                res = subprocess.run([cc, *flags, "-fPIC", "-shared", str(src), "-o",
                                      str(tmp_lib), "-lm"], capture_output=True, text=True,
                                     timeout=600)
                if res.returncode != 0:
                    return None
                os.replace(tmp_lib, lib)
        return ca.external(fn.name(), str(lib))
    except (OSError, subprocess.SubprocessError, RuntimeError):
        return None
