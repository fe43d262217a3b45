"""Cortex-M footprint of a written C library (:func:`cortex_m_report`): cross-compiled with
``arm-none-eabi-gcc``, code and data sizes, heap and soft-double symbols, worst-case stack per
entry point."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

from metacal import MetacalError

CORTEX_M_TARGETS = {
    "cortex-m4": ("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-mthumb"),
    "cortex-m7": ("-mcpu=cortex-m7", "-mfpu=fpv5-d16", "-mfloat-abi=hard", "-mthumb"),
}
"""Cross-compilation flags per target: the M4F's FPU is single precision only (double
arithmetic is a software library call there); the M7's ``fpv5-d16`` has double too."""
CROSS_CC = "arm-none-eabi-gcc"
CROSS_FLAGS = ("-O2", "-std=c99", "-fno-math-errno", "-ffunction-sections", "-fdata-sections")
HEAP_SYMBOLS = ("malloc", "calloc", "realloc", "free", "_sbrk", "_malloc_r")
_SOFT_DOUBLE = re.compile(r"^__aeabi_(d\w+|[fil]2d|ul2d)$")

FIRMWARE_MAIN = """/* Link check of the library on {target}: every entry point called once from
   static buffers (not meant to run). */
#include "metacal_gen.h"
static casadi_real w[{sz_w}];
static casadi_int iw[{sz_iw}];
static const casadi_real* arg[{sz_arg}];
static casadi_real* res[{sz_res}];
static casadi_real io[{sz_io}];
volatile int metacal_sink;
int main(void) {{
  int i;
  for (i = 0; i < {sz_arg}; ++i) arg[i] = io;
  for (i = 0; i < {sz_res}; ++i) res[i] = io;
{calls}  return 0;
}}
"""


def cross_tool(tool: str) -> str:
    """Path of the ``arm-none-eabi-<tool>`` executable; a one-line error where it is absent."""
    path = shutil.which(f"arm-none-eabi-{tool}")
    if path is None:
        raise MetacalError(f"arm-none-eabi-{tool} not found (Debian/Ubuntu: "
                           "apt-get install gcc-arm-none-eabi)")
    return path


def _call_graph(ci_text: str) -> tuple[dict[str, int], dict[str, bool], dict[str, list[str]]]:
    """Stack bytes, 'dynamic' flags and callees per function from gcc's ``-fcallgraph-info=su``
    (VCG) output; external functions (no stack figure) have no entry in the first two."""
    stack, dynamic, calls = {}, {}, {}
    for m in re.finditer(r'node: \{ title: "([^"]+)" label: "([^"]*)"', ci_text):
        title, label = m.groups()
        su = re.search(r"\\n(\d+) bytes \(([\w,]+)\)", label)
        name = title.split(":")[-1]
        calls.setdefault(name, [])
        if su:
            stack[name] = int(su.group(1))
            dynamic[name] = su.group(2) != "static"
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci_text):
        src, dst = (s.split(":")[-1] for s in m.groups())
        calls.setdefault(src, []).append(dst)
    return stack, dynamic, calls


def _worst_stack(entry: str, stack: dict[str, int], calls: dict[str, list[str]]) -> tuple[
        int, set[str]]:
    """Worst-case stack bytes of ``entry`` (its own frame plus the deepest chain of callees)
    and the set of functions it reaches; raises on recursion (no bound)."""
    memo: dict[str, int] = {}
    reached: set[str] = set()

    def visit(fn: str, path: tuple[str, ...]) -> int:
        if fn in path:
            raise MetacalError(f"recursion through {fn}: no stack bound")
        reached.add(fn)
        if fn not in memo:
            memo[fn] = stack.get(fn, 0) + max(
                (visit(c, (*path, fn)) for c in calls.get(fn, ())), default=0)
        return memo[fn]
    return visit(entry, ()), reached


def cortex_m_report(lib_dir: Path, target: str = "cortex-m4") -> dict:
    """Cross-compile the written library ``lib_dir`` for ``target`` (a key of
    :data:`CORTEX_M_TARGETS`) with ``arm-none-eabi-gcc`` and report its footprint.

    The library is compiled with ``-fstack-usage -fcallgraph-info=su`` and linked (newlib-nano,
    no system calls, unused sections dropped) into a firmware whose ``main`` calls every entry
    point from static buffers sized by the header's ``*_SZ_*`` macros. Returns::

        {"target", "cflags", "toolchain", "casadi_real",
         "object": {"text", "data", "bss"},          # the library alone, bytes
         "firmware": {"text", "data", "bss"},        # + libm/libc and the static work buffers
         "heap_symbols": [...],                      # malloc & co. linked (none expected)
         "soft_double_calls": [...],     # __aeabi_d* (double emulation) the library calls
         "firmware_soft_double": [...],  # ... linked at all (also by the toolchain's libm)
         "entry_points": {NAME: {"stack_bytes", "code_bytes", "work_bytes", "external_calls",
                                 "dynamic_stack"}}}

    ``stack_bytes`` is the worst case along the call graph (own frames of the generated code;
    the toolchain's libm leaves in ``external_calls`` add their own, small, frames);
    ``code_bytes`` the machine code of the functions the entry point reaches; ``work_bytes``
    the caller-provided buffers (``w``, ``iw``, ``arg``, ``res``) it needs.
    """
    import tempfile

    if target not in CORTEX_M_TARGETS:
        raise MetacalError(f"unknown target {target!r}; choose from "
                           f"{', '.join(CORTEX_M_TARGETS)}")
    cc, size_tool, nm_tool = cross_tool("gcc"), cross_tool("size"), cross_tool("nm")
    lib_dir = Path(lib_dir)
    header = (lib_dir / "metacal_gen.h").read_text()
    real = re.search(r"#define casadi_real (\w+)", header).group(1)
    int_t = re.search(r"#define casadi_int ([\w ]+)", header).group(1).strip()
    sz_real = 4 if real == "float" else 8
    sz_int = 8 if "long" in int_t else 4
    sizes: dict[str, dict[str, int]] = {}
    for m in re.finditer(r"#define (\w+)_SZ_(ARG|RES|IW|W) (\d+)", header):
        sizes.setdefault(m.group(1), {})[m.group(2)] = int(m.group(3))
    entries = re.findall(r"^int (\w+)\(const casadi_real\*\* arg", header, flags=re.M)
    for e in entries:             # the checked step has the work sizes of the raw step
        if e not in sizes and e.endswith("_checked"):
            sizes[e] = sizes[e[:-len("_checked")]]
    flags = (*CORTEX_M_TARGETS[target], *CROSS_FLAGS)

    def run(cmd: list[str]) -> str:
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            first = [ln for ln in res.stderr.splitlines() if "error" in ln][:1] or [
                res.stderr.strip()[-200:]]
            raise MetacalError(f"{Path(cmd[0]).name} failed: {' '.join(first)}")
        return res.stdout

    def size_of(path: Path) -> dict[str, int]:
        text, data, bss = run([size_tool, str(path)]).splitlines()[1].split()[:3]
        return {"text": int(text), "data": int(data), "bss": int(bss)}

    with tempfile.TemporaryDirectory() as tmp:
        obj = Path(tmp) / "metacal_gen.o"
        run([cc, *flags, "-fstack-usage", "-fcallgraph-info=su", "-I", str(lib_dir), "-c",
             str(lib_dir / "metacal_gen.c"), "-o", str(obj)])
        ci = next(Path(tmp).glob("*.ci")).read_text()
        code = {}
        for line in run([nm_tool, "-S", "--size-sort", str(obj)]).splitlines():
            parts = line.split()
            if len(parts) == 4 and parts[2].lower() == "t":
                code[parts[3]] = int(parts[1], 16)
        top = {k: max(v[k] for v in sizes.values()) for k in ("ARG", "RES", "IW", "W")}
        calls = "".join(f"  metacal_sink += {e}(arg, res, iw, w, 0);\n" for e in entries)
        main = Path(tmp) / "firmware_main.c"
        main.write_text(FIRMWARE_MAIN.format(
            target=target, sz_w=max(top["W"], 1), sz_iw=max(top["IW"], 1),
            sz_arg=max(top["ARG"], 1), sz_res=max(top["RES"], 1), sz_io=4096, calls=calls))
        elf = Path(tmp) / "firmware.elf"
        run([cc, *flags, "-I", str(lib_dir), "--specs=nano.specs", "--specs=nosys.specs",
             "-Wl,--gc-sections", str(main), str(obj), "-lm", "-o", str(elf)])
        linked = {ln.split()[-1] for ln in run([nm_tool, str(elf)]).splitlines() if ln.strip()}
        undefined = {ln.split()[-1] for ln in run([nm_tool, "-u", str(obj)]).splitlines()
                     if ln.strip()}
        report = {"target": target, "cflags": list(flags),
                  "toolchain": run([cc, "-dumpversion"]).strip(), "casadi_real": real,
                  "object": size_of(obj), "firmware": size_of(elf),
                  "heap_symbols": sorted(s for s in linked if s in HEAP_SYMBOLS),
                  "soft_double_calls": sorted(s for s in undefined if _SOFT_DOUBLE.match(s)),
                  "firmware_soft_double": sorted(s for s in linked if _SOFT_DOUBLE.match(s))}
    stack, dynamic, graph = _call_graph(ci)
    out = {}
    for e in entries:
        worst, reached = _worst_stack(e, stack, graph)
        sz = sizes.get(e, {"ARG": 0, "RES": 0, "IW": 0, "W": 0})
        out[e] = {"stack_bytes": worst,
                  "code_bytes": sum(code.get(f, 0) for f in reached),
                  "work_bytes": sz["W"] * sz_real + sz["IW"] * sz_int
                  + (sz["ARG"] + sz["RES"]) * 4,
                  "external_calls": sorted(f for f in reached if f not in stack),
                  "dynamic_stack": any(dynamic.get(f, False) for f in reached)}
    report["entry_points"] = out
    return report
