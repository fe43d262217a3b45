"""``metacal bench target --target cortex-m4|cortex-m7``: the single-precision C library run on
an emulated Cortex-M (QEMU), in a closed loop on recorded inputs, against the host double build.

1. Writes the library of ``metacal codegen --precision single --controller mpc --estimator
   meta-adapt-fc`` (estimator, MPC step, DFBC; :func:`metacal.clib.generate`) and the same
   library in double for the host.
2. Records the inputs: a closed loop on the host with the double library (the chain of
   ``firmware/main.c``: checked estimator step, MPC step, DFBC outer and inner loop; the MPC's
   first input flies metacal's nominal plant at the control period with a constant external
   acceleration :data:`D_TRUE`, the estimator sees the exact state and the body specific
   force), ``steps`` control steps on the lemniscate.
3. Builds a bare-metal image for the board (``mps2-an386``: Cortex-M4, ``mps2-an500``:
   Cortex-M7) from the project's start-up file, linker script, semihosting calls and main
   (``metacal/bench/firmware/``), the library and the recorded inputs (``bench_case.h``),
   and runs it in ``qemu-system-arm -icount shift=S``: every executed instruction advances
   the virtual clock by ``2**S`` ns, and the board's timer (CMSDK timer 0 at the board clock)
   measures each call. Instructions per call = (ticks - empty interval) / ticks per
   instruction, the latter calibrated in the same image on a loop of known length.
4. Compares every output of the emulated single build with the host double build on the same
   inputs (maximum absolute deviation per output, equal return codes) and writes
   ``results.json``: deviations, statuses, instructions per entry point (median, max) and the
   time they imply at the board clock and at a typical part's clock for an assumed
   cycles-per-instruction figure (``--cpi``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

from metacal import MetacalError
from metacal.bench.target_case import D_TRUE, ENTRY_POINTS, case_header, record, work_sizes

BOARDS = {"cortex-m4": ("mps2-an386", "cortex-m4"), "cortex-m7": ("mps2-an500", "cortex-m7")}
"""QEMU machine and CPU per target."""
BOARD_CLOCK_HZ = 25e6
"""The MPS2 FPGA images' system clock (timer clock) in QEMU."""
TYPICAL_CLOCK_HZ = {"cortex-m4": 168e6, "cortex-m7": 216e6}
"""A typical flight-controller part's clock (STM32F405 M4, STM32F745 M7)."""
DEFAULT_CPI = {"cortex-m4": 1.5, "cortex-m7": 1.0}
"""Assumed cycles per instruction (zero-wait-state memory; the M7 dual-issues)."""
ICOUNT_SHIFT = 6
SPIN_ITER = 100000
OUTPUTS = (("d_hat", 3), ("u0", 4), ("thrust", 1), ("R_des", 9), ("omega_ff", 3),
           ("ok_outer", 1), ("u", 4), ("saturated", 1), ("ok_inner", 1))
FIRMWARE = Path(__file__).with_name("firmware")
APT = "apt-get install -y qemu-system-arm gcc-arm-none-eabi libnewlib-arm-none-eabi"


def check_tools() -> tuple[str, str]:
    """``(qemu-system-arm, arm-none-eabi-gcc)`` paths; a one-line error with the apt command
    when one of them or newlib is missing."""
    qemu, gcc = shutil.which("qemu-system-arm"), shutil.which("arm-none-eabi-gcc")
    if qemu is None or gcc is None:
        raise MetacalError(f"qemu-system-arm or arm-none-eabi-gcc not found (Debian/Ubuntu: {APT})")
    libc = subprocess.run([gcc, "-print-file-name=libc.a"], capture_output=True, text=True)
    if not os.path.isabs(libc.stdout.strip()):
        raise MetacalError(f"newlib for arm-none-eabi not found (Debian/Ubuntu: {APT})")
    return qemu, gcc


def _build_image(gcc: str, target: str, lib_single: Path, build: Path) -> Path:
    from metacal.clib.cortex import CORTEX_M_TARGETS, CROSS_FLAGS

    for f in FIRMWARE.iterdir():
        if f.suffix in (".c", ".h", ".ld"):
            shutil.copy(f, build / f.name)
    elf = build / "bench.elf"
    cmd = [gcc, *CORTEX_M_TARGETS[target], *CROSS_FLAGS, "-I", str(lib_single), "-I",
           str(build), "-nostartfiles", "-T", str(build / "link.ld"), "-Wl,--gc-sections",
           "--specs=nano.specs", "--specs=nosys.specs",
           *(str(build / n) for n in ("startup.c", "semihost.c", "main.c")),
           str(lib_single / "metacal_gen.c"), "-lm", "-o", str(elf)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        first = [ln for ln in res.stderr.splitlines() if "error" in ln][:1] or ["failed"]
        raise MetacalError(f"building the {target} image failed: {first[0]}")
    return elf


def _run_qemu(qemu: str, target: str, elf: Path, timeout: float) -> str:
    """Run the image; the semihosting console goes to a file beside it (its text)."""
    machine, cpu = BOARDS[target]
    console = elf.with_name("semihosting.txt")
    cmd = [qemu, "-machine", machine, "-cpu", cpu, "-nographic", "-monitor", "none",
           "-serial", "none", "-chardev", f"file,id=sh0,path={console}",
           "-semihosting-config", "enable=on,target=native,chardev=sh0",
           "-icount", f"shift={ICOUNT_SHIFT},align=off,sleep=off", "-kernel", str(elf)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                             stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as exc:
        raise MetacalError(f"QEMU did not finish within {timeout:.0f} s") from exc
    text = console.read_text() if console.exists() else ""
    if res.returncode != 0 or "FAULT" in text:
        tail = (text + res.stderr).strip().splitlines()[-1:] or ["no output"]
        raise MetacalError(f"the {target} image failed in QEMU (exit {res.returncode}): "
                           f"{tail[0]}")
    return text


def _parse(text: str, steps: int) -> dict:
    calib, outs, status, ticks = None, {}, {}, {}
    for ln in text.splitlines():
        f = ln.split()
        if not f:
            continue
        if f[0] == "C":
            calib = (int(f[1]), int(f[2]))
        elif f[0] == "O":
            k = int(f[1])
            status[k] = (int(f[2]), int(f[3]))
            outs[k] = np.array([int(v, 16) for v in f[4:]], dtype=np.uint32).view(
                np.float32).astype(float)
        elif f[0] == "T":
            ticks[int(f[1])] = [int(v) for v in f[2:]]
    if calib is None or len(outs) != steps or len(ticks) != steps:
        raise MetacalError(f"incomplete output from the image ({len(outs)} of {steps} steps)")
    return {"calib": calib, "out": np.array([outs[k] for k in range(steps)]),
            "status": np.array([status[k] for k in range(steps)]),
            "ticks": np.array([ticks[k] for k in range(steps)], dtype=float)}


def reference_step(step, name: str):
    """The estimator step in the form the library had before its SX entry points were
    generated directly: an MX Function wrapping the SX step (a call with copies of the
    inputs and outputs), as the baseline of :func:`host_step_timing`."""
    import casadi as ca

    ins = step.mx_in()
    return ca.Function(name, ins, step.call(ins), step.name_in(), step.name_out())


def host_step_timing(step, lib_double: Path, build: Path, prefix: str) -> dict:
    """ns per call (median, min, max over interleaved passes) of ``<prefix>step`` and of
    :func:`reference_step` (``<prefix>ref_step``), both compiled at -O2 by the host compiler,
    on the recorded inputs of ``build/bench_case.h`` (``firmware/host_timing.c``)."""
    from metacal.symbolic.codegen import generate_c

    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise MetacalError("no C compiler found (set CC)")
    generate_c([reference_step(step, f"{prefix}ref_step")], build / "ref", "ref_gen",
               {"prefix": f"{prefix}ref_cg_"})
    exe = build / "host_timing"
    timed = {"step": f"{prefix}step", "ref_step": f"{prefix}ref_step"}
    cmd = [cc, "-O2", "-std=gnu11", "-I", str(lib_double), "-I", str(build), "-I",
           str(build / "ref"), f"-DBENCH_TIMED={','.join(timed.values())}",
           "-DBENCH_TIMED_NAMES=" + ",".join(f'"{n}"' for n in timed),
           '-include', "ref_gen.h", str(FIRMWARE / "host_timing.c"),
           str(lib_double / "metacal_gen.c"), str(build / "ref" / "ref_gen.c"), "-lm", "-o",
           str(exe)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        first = [ln for ln in res.stderr.splitlines() if "error" in ln][:1] or ["failed"]
        raise MetacalError(f"building the host timing failed: {first[0]}")
    res = subprocess.run([str(exe)], capture_output=True, text=True, timeout=600)
    if res.returncode != 0:
        raise MetacalError(f"the host timing failed (exit {res.returncode})")
    out = {}
    for ln in res.stdout.splitlines():
        f = ln.split()
        if f and f[0] == "H":
            out[f[1]] = {"ns_median": float(f[2]), "ns_min": float(f[3]),
                         "ns_max": float(f[4])}
    out["ratio_step_to_ref_step"] = out["step"]["ns_median"] / out["ref_step"]["ns_median"]
    out["loadavg"] = list(os.getloadavg())
    return out


def _summary(target: str, rec: dict, fw: dict, cpi: float, elf_sizes: dict) -> dict:
    empty, spin = fw["calib"]
    tpi = (spin - empty) / (2 * SPIN_ITER)          # timer ticks per instruction
    host, emu = rec["out"], fw["out"]
    dev, o = {}, 0
    for name, n in OUTPUTS:
        dev[name] = float(np.max(np.abs(emu[:, o:o + n] - host[:, o:o + n])))
        o += n
    entries = {}
    for i, name in enumerate(ENTRY_POINTS):
        ins = (fw["ticks"][:, i] - empty) / tpi
        med = float(np.median(ins))
        entries[name] = {
            "instructions_median": med, "instructions_max": float(np.max(ins)),
            "instructions_min": float(np.min(ins)),
            "time_us_at_board_clock": med * cpi / BOARD_CLOCK_HZ * 1e6,
            "time_us_at_typical_clock": med * cpi / TYPICAL_CLOCK_HZ[target] * 1e6,
            "max_time_us_at_typical_clock": float(np.max(ins)) * cpi
            / TYPICAL_CLOCK_HZ[target] * 1e6}
    st_h, st_e = rec["status"], fw["status"]
    return {
        "target": target, "qemu_machine": BOARDS[target][0], "steps": int(len(host)),
        "max_abs_deviation": dev,
        "status": {"equal_steps": int(np.sum(np.all(st_h == st_e, axis=1))),
                   "mpc_failed_emulated": int(np.sum(st_e[:, 1] != 0)),
                   "mpc_failed_host": int(np.sum(st_h[:, 1] != 0)),
                   "other_nonzero_emulated": int(np.sum(st_e[:, 0] != 0)),
                   "other_nonzero_host": int(np.sum(st_h[:, 0] != 0))},
        "entry_points": entries,
        "counting": {"method": f"qemu -icount shift={ICOUNT_SHIFT} (virtual clock "
                               f"{2 ** ICOUNT_SHIFT} ns per instruction), CMSDK timer 0 at "
                               "the board clock; instructions = (ticks - empty) / "
                               "ticks_per_instruction",
                     "ticks_per_instruction": tpi,
                     "expected_ticks_per_instruction": 2 ** ICOUNT_SHIFT * 1e-9 * BOARD_CLOCK_HZ,
                     "empty_interval_ticks": empty},
        "cpi_assumed": cpi, "board_clock_hz": BOARD_CLOCK_HZ,
        "typical_clock_hz": TYPICAL_CLOCK_HZ[target], "image": elf_sizes,
        "d_true": list(D_TRUE)}


def _elf_sizes(elf: Path) -> dict:
    from metacal.clib import cross_tool

    out = subprocess.run([cross_tool("size"), "-A", str(elf)], capture_output=True,
                         text=True).stdout
    sizes = {}
    for ln in out.splitlines():
        f = ln.split()
        if len(f) >= 2 and f[0] in (".text", ".data", ".bss"):
            sizes[f[0][1:]] = int(f[1])
    return sizes


def run_target(target: str, out: Path, steps: int = 750, cpi: float | None = None,
               timeout: float = 1800, model=None) -> dict:
    """The bench of the module docstring; writes ``out/results.json`` and returns it.
    ``model``: the representation's artifact directory (default: the shipped model)."""
    from metacal.bench.provenance import save_results
    from metacal.clib import build_shared, default_prefix, generate
    from metacal.io import atomic_dir
    from metacal.mpc.settings import MPCSettings
    from metacal.symbolic.estimators import build_estimator
    from metacal.symbolic.gains import DEFAULT_PERIOD
    from metacal.symbolic.params import preset

    if target not in BOARDS:
        raise MetacalError(f"--target {target}: bench target runs the library on an emulated "
                           f"Cortex-M; choose {' or '.join(BOARDS)}")
    if steps < 1:
        raise MetacalError(f"--steps must be >= 1, got {steps}")
    cpi = DEFAULT_CPI[target] if cpi is None else float(cpi)
    if not (np.isfinite(cpi) and cpi > 0):
        raise MetacalError(f"--cpi must be a positive number, got {cpi}")
    qemu, gcc = check_tools()
    params, settings = preset("paper"), MPCSettings()
    est = build_estimator("meta-adapt-fc", params, "imu", model_dir=model, period=DEFAULT_PERIOD)
    prefix = default_prefix("meta-adapt-fc")
    t0 = time.perf_counter()
    with atomic_dir(out) as tmp:
        single, double, build = tmp / "lib-single", tmp / "lib-double", tmp / "image"
        generate(est, params, single, precision="single", mpc=settings)
        generate(est, params, double, precision="double", mpc=settings)
        lib = build_shared(double, ("-O2",))
        rec = record(params, settings, steps, lib, prefix)
        build.mkdir()
        sizes = work_sizes(lib, prefix)
        ref = reference_step(est.spec.step, "ref")
        for key, v in (("ARG", ref.sz_arg()), ("RES", ref.sz_res()), ("IW", ref.sz_iw()),
                       ("W", ref.sz_w())):
            sizes[key] = max(sizes[key], int(v))
        (build / "bench_case.h").write_text(case_header(rec, prefix, sizes, est.spec.n_state))
        elf = _build_image(gcc, target, single, build)
        print(f"{target}: image built ({time.perf_counter() - t0:.0f} s); running "
              f"{steps} steps in QEMU {BOARDS[target][0]}", flush=True)
        text = _run_qemu(qemu, target, elf, timeout)
        result = _summary(target, rec, _parse(text, steps), cpi, _elf_sizes(elf))
        result["host_estimator_step"] = host_step_timing(est.spec.step, double, build, prefix)
        save_results(tmp / "results.json", result)
    _print(result, out)
    return result


def _print(r: dict, out: Path) -> None:
    c = r["counting"]
    print(f"ticks per instruction {c['ticks_per_instruction']:.4f} (expected "
          f"{c['expected_ticks_per_instruction']:.4f}); CPI assumed {r['cpi_assumed']}")
    for name, e in r["entry_points"].items():
        print(f"  {name:13s} {e['instructions_median']:10.0f} instructions (max "
              f"{e['instructions_max']:.0f}) -> {e['time_us_at_board_clock']:9.1f} us at "
              f"{r['board_clock_hz'] / 1e6:.0f} MHz, {e['time_us_at_typical_clock']:8.1f} us "
              f"at {r['typical_clock_hz'] / 1e6:.0f} MHz")
    dev = ", ".join(f"{k} {v:.2e}" for k, v in r["max_abs_deviation"].items())
    st = r["status"]
    print(f"max |single (emulated) - double (host)|: {dev}")
    print(f"status codes equal on {st['equal_steps']} of {r['steps']} steps (MPC failures: "
          f"emulated {st['mpc_failed_emulated']}, host {st['mpc_failed_host']})")
    h = r["host_estimator_step"]
    print(f"host estimator step (-O2, double): {h['step']['ns_median']:.0f} ns, the MX-wrapped "
          f"form {h['ref_step']['ns_median']:.0f} ns (ratio {h['ratio_step_to_ref_step']:.2f})")
