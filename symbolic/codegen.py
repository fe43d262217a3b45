"""C code generation: CasADi Functions to standalone C and to loadable shared libraries.

:func:`generate_c` writes a ``.c`` file and header for a set of Functions (static memory,
no heap: CasADi's generated code works on caller-provided work vectors), in double or in single
precision (:func:`single_precision`: ``casadi_real`` = ``float``, float literals and the ``f``
math functions, so no double arithmetic is left for an FPU without double support).
:func:`compile_shared`
generates and compiles one Function with the system C compiler into a cache directory keyed by
the Function's serialized form, and loads it back as ``casadi.external`` -- the same numbers,
evaluated natively. Without a compiler (or with ``METACAL_NO_COMPILE`` set) it returns
``None`` and callers fall back to the CasADi virtual machine.
"""

from __future__ import annotations

import hashlib
import os
import re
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


PRECISIONS = ("double", "single")
"""Floating-point types of the generated C: ``casadi_real`` = ``double`` or ``float`` (the
single-precision build also takes ``casadi_int`` = ``int``, 32 bits on the embedded targets)."""

FLT_MAX = 3.4028234663852886e38
"""The largest finite IEEE-754 single-precision value."""

# C99 <math.h> functions with a float variant ``<name>f``
_MATH = ("sqrt", "fabs", "fmin", "fmax", "sin", "cos", "tan", "asin", "acos", "atan", "atan2",
         "sinh", "cosh", "tanh", "asinh", "acosh", "atanh", "exp", "expm1", "log", "log1p",
         "log10", "log2", "pow", "floor", "ceil", "round", "trunc", "fmod", "copysign", "erf",
         "hypot", "cbrt", "ldexp", "frexp", "remainder")
# a string or character literal or a comment (kept as is), else a floating-point literal
_TOKEN = re.compile(r'"(?:\\.|[^"\\\n])*"|\'(?:\\.|[^\'\\\n])*\'|/\*.*?\*/|//[^\n]*'
                    r"|(?<![\w.])((?:\d+\.\d*|\.\d+)(?:[eE][-+]?\d+)?|\d+[eE][-+]?\d+)"
                    r"(?![\w.])", re.S)
_MATH_CALL = re.compile(r"\b(" + "|".join(_MATH) + r")\s*\(")


def single_precision(src: str) -> str:
    """C source ``src`` rewritten for ``casadi_real`` = ``float``: every floating-point literal
    outside strings and comments gets the ``f`` suffix and every call of a double
    ``<math.h>`` function becomes its float variant (``sqrt`` -> ``sqrtf``), so the code
    compiles without one implicit float-to-double promotion (``-Wdouble-promotion``). A
    literal beyond the float range becomes :data:`FLT_MAX` (so a finiteness guard
    ``|x| <= 1e300`` stays one: ``|x| <= FLT_MAX``)."""
    def literal(m: re.Match) -> str:
        if m.group(1) is None:
            return m.group(0)
        if float(m.group(1)) > FLT_MAX:   # e.g. the 1e300 of a finiteness guard |x| <= 1e300
            return f"{FLT_MAX!r}f"
        return m.group(1) + "f"
    out = []
    pos = 0
    for m in _TOKEN.finditer(src):   # math calls are rewritten between the kept tokens only
        out.append(_MATH_CALL.sub(r"\1f(", src[pos:m.start()]))
        out.append(literal(m))
        pos = m.end()
    out.append(_MATH_CALL.sub(r"\1f(", src[pos:]))
    return "".join(out)


def generate_c(functions: list[ca.Function], out_dir: str | Path, name: str,
               options: dict | None = None, precision: str = "double") -> Path:
    """Write ``out_dir/name.c`` and ``out_dir/name.h`` containing ``functions``
    (``options``: extra ``casadi.CodeGenerator`` options, e.g. ``prefix``; ``precision``: one
    of :data:`PRECISIONS`, ``"single"`` through :func:`single_precision`)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    opts = {"with_header": True, **(options or {})}
    if precision == "single":
        opts.update(casadi_real="float", casadi_int="int")
    cg = ca.CodeGenerator(f"{name}.c", opts)
    for fn in functions:
        cg.add(fn)
    cg.generate(str(out_dir) + os.sep)
    if precision == "single":
        for path in (out_dir / f"{name}.c", out_dir / f"{name}.h"):
            path.write_text(single_precision(path.read_text()))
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
