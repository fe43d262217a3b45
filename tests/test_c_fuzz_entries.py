"""Fuzz every entry point of the generated C library in both precisions: the estimator's
``step_checked``, ``dfbc_outer``, ``dfbc_inner`` and ``mpc_step``, compiled once per precision
with AddressSanitizer and UBSan (``float-divide-by-zero`` included) into one driver program.

Each entry point gets :data:`CALLS` calls mixing plausible samples, finite inputs uniform in
+-1e3 on every entry (state, warm start, reference, ``d_hat``; for the MPC step also the same
inside the envelope it accepts: unit-scale quaternions, rates within +-100 rad/s), finite
extremes of magnitude up to 1e30, and samples with NaN / Inf / denormal entries. The inputs
the caller feeds back (the estimator state, the DFBC's previous command and controller state)
are chained from the previous successful call, as in a real loop. A call that returns status
0 with a non-finite output, or any sanitizer report, fails the test. The ``l1`` library is
fuzzed as well with its run-time gain ``a_s`` set to 0 in part of the calls.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from metacal.clib import default_prefix, generate
from metacal.mpc.batch import BatchMPC
from metacal.mpc.rti import MPC
from metacal.mpc.settings import NX, MPCSettings
from metacal.sim import trajectories as trj
from metacal.sim.scenarios import initial_states
from metacal.symbolic import quadrotor as quad
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.params import preset

P = preset("paper")
S = MPCSettings()
CALLS = 2000
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

ENTRIES = ("step_checked", "dfbc_outer", "dfbc_inner", "mpc_step")
# (input, output) pairs fed back after a successful call
CHAINS = {"step_checked": ((0, 0),), "dfbc_outer": ((8, 0), (9, 1), (10, 2)),
          "dfbc_inner": ((4, 1), (5, 0)), "mpc_step": ()}

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include "metacal_gen.h"

typedef int (*fn_t)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);
typedef int (*work_t)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);
typedef casadi_int (*count_t)(void);
typedef const casadi_int* (*sp_t)(casadi_int);
#define DECL(n) int n(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int); \
  int n##_work(casadi_int*, casadi_int*, casadi_int*, casadi_int*); \
  casadi_int n##_n_in(void); casadi_int n##_n_out(void); \
  const casadi_int* n##_sparsity_in(casadi_int); const casadi_int* n##_sparsity_out(casadi_int);
DECLS_HERE
#define ENTRY(n) {#n, n, n##_work, n##_n_in, n##_n_out, n##_sparsity_in, n##_sparsity_out}
static const struct {
  const char* name; fn_t f; work_t work; count_t n_in, n_out; sp_t sp_in, sp_out;
} entries[] = { ENTRIES_HERE };
static casadi_real w[200000];
static casadi_int iw[20000];
static const casadi_real* arg[256];
static casadi_real* res[256];
static casadi_real buf_in[20000], buf_out[20000];

static casadi_int nnz(const casadi_int* sp) {
  return sp[2] == 1 ? sp[0] * sp[1] : sp[2 + sp[1]];
}

int main(int argc, char** argv) {
  /* argv: entry index, calls, input file, output file, chain pairs "in:out,..." */
  int e = atoi(argv[1]), n = atoi(argv[2]), k, i, status;
  casadi_int sz_arg, sz_res, sz_iw, sz_w, n_in, n_out, o_in[64], o_out[64], tot_in = 0, tot_out = 0;
  int chain_in[8], chain_out[8], n_chain = 0;
  FILE *fi = fopen(argv[3], "rb"), *fo = fopen(argv[4], "wb");
  char* c = argv[5];
  if (!fi || !fo) return 4;
  while (*c) { chain_in[n_chain] = atoi(c); while (*c && *c != ':') ++c;
               chain_out[n_chain++] = atoi(++c); while (*c && *c != ',') ++c; if (*c) ++c; }
  entries[e].work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_w > 200000 || sz_iw > 20000 || sz_arg > 256 || sz_res > 256) return 2;
  n_in = entries[e].n_in(); n_out = entries[e].n_out();
  for (i = 0; i < n_in; ++i) { o_in[i] = tot_in; tot_in += nnz(entries[e].sp_in(i)); }
  for (i = 0; i < n_out; ++i) { o_out[i] = tot_out; tot_out += nnz(entries[e].sp_out(i)); }
  printf("%ld\n", (long)tot_out);
  for (k = 0; k < n; ++k) {
    casadi_real st;
    casadi_real keep[20000];
    memcpy(keep, buf_in, sizeof(casadi_real) * (size_t)tot_in);
    if (fread(buf_in, sizeof(casadi_real), (size_t)tot_in, fi) != (size_t)tot_in) return 5;
    if (k > 0)                     /* fed back: the previous successful call's outputs */
      for (i = 0; i < n_chain; ++i)
        memcpy(buf_in + o_in[chain_in[i]], keep + o_in[chain_in[i]],
               sizeof(casadi_real) * (size_t)nnz(entries[e].sp_in(chain_in[i])));
    for (i = 0; i < n_in; ++i) arg[i] = buf_in + o_in[i];
    for (i = 0; i < tot_out; ++i) buf_out[i] = NAN;
    for (i = 0; i < n_out; ++i) res[i] = buf_out + o_out[i];
    status = entries[e].f(arg, res, iw, w, 0);
    if (status == 0)
      for (i = 0; i < n_chain; ++i)
        memcpy(buf_in + o_in[chain_in[i]], buf_out + o_out[chain_out[i]],
               sizeof(casadi_real) * (size_t)nnz(entries[e].sp_in(chain_in[i])));
    st = (casadi_real)status;
    fwrite(&st, sizeof(casadi_real), 1, fo);
    fwrite(buf_out, sizeof(casadi_real), (size_t)tot_out, fo);
  }
  fclose(fi); fclose(fo);
  return 0;
}
"""

SANITIZE = ("-fsanitize=address,undefined,float-divide-by-zero", "-fno-sanitize-recover=all",
            "-fno-omit-frame-pointer")
SPECIALS = np.array([np.nan, np.inf, -np.inf, 1e30, -1e30, 1e-45, -1e-45, 1e-40, 0.0])


def _hover_inputs(est) -> dict[str, list[np.ndarray]]:
    """A plausible value of every input of every entry point (near hover on a lemniscate)."""
    traj = trj.lemniscate()
    ref = BatchMPC(P, S, trajectory=traj).horizon_reference(0.0, traj)[0]
    x = initial_states(traj)[0]
    cold = MPC(P, S)
    cold.cold_start(x, ref, np.zeros(3))
    r = ref.stacked()[0]
    u = quad.hover_input(P)
    y = np.r_[x, 0.0, 0.0, 9.81]
    return {"step_checked": [est.spec.x0, y, u, est.pvec[0], np.ones(1)],
            "dfbc_outer": [x, r[0:3], r[3:6], r[6:9], r[9:12], r[12:13], r[13:14],
                           np.zeros(3), np.array([P.mass * 9.81]), np.eye(3).ravel(),
                           np.zeros(3)],
            "dfbc_inner": [x, np.array([P.mass * 9.81]), np.eye(3).ravel(), np.zeros(3),
                           np.zeros(6), u],
            # column-major (13, N+1), (4, N), (14, N+1): the row-major (N+1, 13) ... raveled
            "mpc_step": [x, cold.X.ravel(), cold.U.ravel(), ref.stacked().ravel(),
                         np.zeros(3), np.ones(1)]}


def fuzz_inputs(entry: str, nominal: list[np.ndarray], n: int, rng: np.random.Generator,
                zero_param: int | None = None) -> np.ndarray:
    """(n, total inputs) rows: call 0 nominal, then a mix of perturbed nominal samples,
    uniform +-1e3, finite extremes and special values (module docstring)."""
    base = np.concatenate([np.ravel(v) for v in nominal]).astype(float)
    sizes = [np.size(v) for v in nominal]
    offs = np.cumsum([0, *sizes])
    fixed = set()                  # not fuzzed: the run-time gains of the estimator
    if entry == "step_checked":
        fixed = set(range(offs[3], offs[4]))
    free = np.array([i for i in range(base.size) if i not in fixed])
    rows = np.tile(base, (n, 1))
    for k in range(1, n):
        row = rows[k]
        kind = rng.integers(0, 5)
        if kind == 4 and entry == "mpc_step":   # uniform +-1e3 inside the accepted envelope
            row[:offs[5]] = rng.uniform(-1e3, 1e3, offs[5])
            for x in row[:offs[2]].reshape(-1, NX):      # the state and the warm start nodes
                q = rng.normal(size=4)
                x[quad.STATE.q] = q / np.linalg.norm(q) * rng.uniform(0.6, 1.9)
                x[quad.STATE.omega] = rng.uniform(-100, 100, 3)
        elif kind == 0:              # plausible: the nominal sample perturbed by a few %
            row[free] *= 1 + 0.05 * rng.normal(size=free.size)
        elif kind in (1, 4):       # finite, uniform in +-1e3 on every entry
            row[free] = rng.uniform(-1e3, 1e3, free.size)
        elif kind == 2:            # finite extremes, magnitudes 1e-30 .. 1e30
            row[free] = rng.choice([-1, 1], free.size) * 10.0 ** rng.uniform(-30, 30, free.size)
        else:                      # special values scattered over the nominal sample
            mask = rng.random(free.size) < 0.15
            row[free[mask]] = rng.choice(SPECIALS, mask.sum())
        if entry == "mpc_step":    # the shift flag: 0 or 1 as a caller passes it
            row[offs[5]] = float(rng.integers(0, 2)) if kind != 3 else row[offs[5]]
        if entry == "step_checked" and kind != 3:
            row[offs[4]] = float(rng.integers(0, 2))
        if zero_param is not None and rng.random() < 0.3:
            row[offs[3] + zero_param] = 0.0
    return rows


def _build(name: str, precision: str, root, mpc: bool, recover: bool = False):
    est = build_estimator(name, P, "imu")
    d = root / f"{name}_{precision}"
    generate(est, P, d, precision=precision, mpc=S if mpc else None)
    pfx = default_prefix(name)
    entries = [e for e in ENTRIES if mpc or e != "mpc_step"]
    src = DRIVER.replace("ENTRIES_HERE", ", ".join(f"ENTRY({pfx}{e})" for e in entries))
    src = src.replace("DECLS_HERE", "\n".join(f"DECL({pfx}{e})" for e in entries))
    (d / "fuzz.c").write_text(src)
    exe = d / "fuzz"
    flags = SANITIZE[:1] + SANITIZE[2:] if recover else SANITIZE
    res = subprocess.run(["gcc", "-std=c99", "-O1", *flags, "-I", str(d), "-o", str(exe),
                          str(d / "fuzz.c"), str(d / "metacal_gen.c"), "-lm"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    return est, exe, entries


def run_entry(exe, workdir, index: int, entry: str, rows: np.ndarray, precision: str
              ) -> tuple[np.ndarray, np.ndarray, int]:
    """Run the driver on ``rows``; ``(status (n,), outputs (n, n_out), sanitizer reports)``
    (a driver built with ``recover=False`` stops at the first report, and this fails)."""
    dtype = np.float32 if precision == "single" else np.float64
    fin, fout = workdir / f"{entry}.in", workdir / f"{entry}.out"
    with np.errstate(over="ignore"):
        rows.astype(dtype).tofile(fin)
    chain = ",".join(f"{i}:{o}" for i, o in CHAINS[entry])
    res = subprocess.run([str(exe), str(index), str(len(rows)), str(fin), str(fout), chain],
                         capture_output=True, text=True, timeout=600,
                         env={"ASAN_OPTIONS": "detect_leaks=0", "UBSAN_OPTIONS":
                              "print_stacktrace=1"})
    reports = res.stderr.count("runtime error") + res.stderr.count("ERROR: AddressSanitizer")
    assert res.returncode == 0, (entry, precision, res.returncode, res.stderr[-3000:])
    n_out = int(res.stdout.split()[0])
    out = np.fromfile(fout, dtype=dtype).astype(float).reshape(len(rows), 1 + n_out)
    return out[:, 0], out[:, 1:], reports


def fuzz_counts(name: str, precision: str, root, mpc: bool, calls: int = CALLS,
                zero_param: int | None = None, seed: int = 0, recover: bool = False
                ) -> dict[str, dict[str, int]]:
    """``{entry: {"calls", "ok", "ok_nonfinite", "sanitizer"}}`` for one library (module
    docstring); ``recover``: the sanitizers report and go on (distinct reports counted)."""
    est, exe, entries = _build(name, precision, root, mpc, recover)
    nominal = _hover_inputs(est)
    rng = np.random.default_rng(seed)
    counts = {}
    for i, entry in enumerate(entries):
        rows = fuzz_inputs(entry, nominal[entry], calls, rng, zero_param)
        status, outs, reports = run_entry(exe, exe.parent, i, entry, rows, precision)
        ok = status == 0
        counts[entry] = {"calls": calls, "ok": int(ok.sum()),
                         "ok_nonfinite": int((ok & ~np.all(np.isfinite(outs), axis=1)).sum()),
                         "sanitizer": reports}
    return counts


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["double", "single"])
def test_every_entry_point_fuzzed(precision, tmp_path):
    counts = fuzz_counts("meta-ls-fc", precision, tmp_path, mpc=True)
    for entry, c in counts.items():
        assert c["ok_nonfinite"] == 0 and c["sanitizer"] == 0, (entry, c)
        assert c["ok"] > CALLS // 5, (entry, c)            # successes were checked
    # the MPC step refuses what it cannot solve: non-finite and out-of-envelope inputs
    assert counts["mpc_step"]["ok"] < CALLS


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["double", "single"])
def test_l1_with_zero_gain_fuzzed(precision, tmp_path):
    est = build_estimator("l1", P, "imu")
    a_s = est.spec.param_names.index("a_s")
    start = sum(est.spec.param_sizes[:a_s])
    counts = fuzz_counts("l1", precision, tmp_path, mpc=False, zero_param=start)
    for entry, c in counts.items():
        assert c["ok_nonfinite"] == 0 and c["sanitizer"] == 0, (entry, c)
        assert c["ok"] > CALLS // 5, (entry, c)
