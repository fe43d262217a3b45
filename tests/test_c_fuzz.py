"""Fuzz the generated C estimator: compiled with AddressSanitizer and UBSan, stepped 10^5 times
through ``<prefix>step_checked`` on a clean hover signal interleaved with bursts of random,
extreme, denormal, NaN and Inf samples (and bad ``valid`` flags). No sanitizer report, the state
stays finite at every step, and after the bad samples end the estimate returns to the clean
run's."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from metacal.clib import default_prefix, generate
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.params import preset

P = preset("paper")
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")]
STEPS = 100_000
TAIL = 5_000           # clean samples after the last bad one
N_IN = 21              # y (16) + u_prev (4) + valid
TOL = 0.02             # m/s^2, estimate vs the clean run over the last 1000 samples

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include "metacal_gen.h"
#include "metacal_config.h"

#define MAXW 65536
static casadi_real w[MAXW];
static casadi_int iw[MAXW];
static const casadi_real *arg[64];
static casadi_real *res[64];

int main(int argc, char **argv) {
  static casadi_real state[P_N_STATE], next[P_N_STATE], in[21];
  casadi_real d_hat[3];
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  long k, n = atol(argv[3]);
  int i;
  FILE *fi = fopen(argv[1], "rb"), *fo = fopen(argv[2], "wb");
  if (!fi || !fo || argc < 4) return 4;
  PFX_step_checked_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_w > MAXW || sz_iw > MAXW || sz_arg > 64 || sz_res > 64) return 2;
  memcpy(state, PFX_state0, sizeof(state));
  for (k = 0; k < n; ++k) {
    if (fread(in, sizeof(casadi_real), 21, fi) != 21) return 5;
    arg[0] = state; arg[1] = in; arg[2] = in + 16; arg[3] = PFX_params; arg[4] = in + 20;
    res[0] = next; res[1] = d_hat;
    if (PFX_step_checked(arg, res, iw, w, 0)) return 1;
    for (i = 0; i < P_N_STATE; ++i)
      if (!isfinite(next[i])) { printf("non-finite state at step %ld\n", k); return 3; }
    for (i = 0; i < 3; ++i)
      if (!isfinite(d_hat[i])) { printf("non-finite estimate at step %ld\n", k); return 3; }
    memcpy(state, next, sizeof(state));
    fwrite(d_hat, sizeof(casadi_real), 3, fo);
  }
  fclose(fi); fclose(fo);
  return 0;
}
"""


def clean_inputs(n: int) -> np.ndarray:
    """Hover at 1.5 m with a slowly varying specific force (m/s^2, body) and velocity."""
    t = np.arange(n) * 0.02
    x = np.zeros((n, N_IN))
    x[:, 2] = 1.5
    x[:, 3:6] = 0.05 * np.sin(0.5 * t)[:, None] * np.array([1.0, -0.5, 0.2])
    x[:, 6] = 1.0
    x[:, 13] = 0.5 + 0.2 * np.sin(0.3 * t)
    x[:, 14] = -0.2 + 0.1 * np.cos(0.2 * t)
    x[:, 15] = 10.3
    x[:, 16:20] = P.hover_thrust
    x[:, 20] = 1.0
    return x


SPECIALS = np.array([np.nan, np.inf, -np.inf, 1e308, -1e308, 5e-324, -5e-324, 2.2e-308, 0.0,
                     1e6, -1e6])


def fuzzed_inputs(n: int, seed: int = 0) -> tuple[np.ndarray, int]:
    """The clean inputs with bursts of bad samples over the first ``n - TAIL`` steps."""
    rng = np.random.default_rng(seed)
    x = clean_inputs(n)
    k = 200
    last = 0
    while k < n - TAIL - 400:
        length = int(rng.integers(1, 300))
        sl = slice(k, k + length)
        kind = rng.integers(0, 4)
        block = x[sl]
        if kind == 0:    # scattered special values (NaN, Inf, extreme, denormal)
            mask = rng.random(block.shape) < 0.2
            block[mask] = rng.choice(SPECIALS, mask.sum())
        elif kind == 1:  # random values on every entry, from tiny to huge
            block[:] = rng.normal(size=block.shape) * 10.0 ** rng.uniform(-320, 300,
                                                                           block.shape)
        elif kind == 2:  # random but plausible samples (accepted): wild, finite
            block[:, :16] = rng.uniform(-1, 1, (length, 16)) * np.r_[
                [50] * 3, [20] * 3, [1.0] * 4, [30] * 3, [100] * 3]
            block[:, 16:20] = rng.uniform(0, P.thrust_max, (length, 4))
        else:            # bad valid flags on clean data, plus NaN / Inf in u_prev
            block[:, 20] = rng.choice([np.nan, np.inf, 0.0, 2.0, -1.0], length)
            block[rng.random(length) < 0.5, 16] = np.nan
        last = k + length
        k += length + int(rng.integers(50, 1500))
    return x, last


def _build(name: str, tmp_path) -> tuple:
    est = build_estimator(name, P, "imu")
    d = tmp_path / name
    generate(est, P, d)
    pfx = default_prefix(name)
    src = DRIVER.replace("PFX_", pfx).replace("P_N_STATE", pfx.upper() + "N_STATE")
    (d / "fuzz.c").write_text(src)
    exe = d / "fuzz"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-O0",
                    "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                    "-fno-omit-frame-pointer", "-o", str(exe), str(d / "fuzz.c"),
                    str(d / "metacal_gen.c"), "-lm"], check=True, capture_output=True)
    return d, exe


def _run(exe, d, x: np.ndarray, tag: str) -> np.ndarray:
    fin, fout = d / f"{tag}.in", d / f"{tag}.out"
    x.astype(np.float64).tofile(fin)
    res = subprocess.run([str(exe), str(fin), str(fout), str(len(x))], capture_output=True,
                         text=True, timeout=600,
                         env={"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0",
                              "UBSAN_OPTIONS": "print_stacktrace=1"})
    assert "runtime error" not in res.stderr and "Sanitizer" not in res.stderr, res.stderr[:2000]
    assert res.returncode == 0, (res.returncode, res.stdout[:500], res.stderr[:500])
    return np.fromfile(fout).reshape(-1, 3)


@pytest.mark.parametrize("name", ["do", "meta-adapt-fc", "meta-ls-fc", "l1"])
def test_fuzzed_generated_estimator(name, tmp_path):
    d, exe = _build(name, tmp_path)
    x, last = fuzzed_inputs(STEPS)
    assert last < STEPS - TAIL and np.isnan(x).any() and np.isinf(x).any()
    clean = _run(exe, d, clean_inputs(STEPS), "clean")
    fuzz = _run(exe, d, x, "fuzz")
    err = np.abs(fuzz - clean).max(axis=1)
    assert np.abs(clean[-TAIL:]).max() > 0.02            # a non-trivial estimate is compared
    assert err[:last].max() > 0.1                        # the bursts did perturb the estimate
    # back within TOL of the clean run after the bad samples end, and still converging
    assert err[-1000:].max() < TOL, (err[last:].max(), err[-1000:].max())
    assert err[-1000:].max() <= err[last:last + 1000].max()
