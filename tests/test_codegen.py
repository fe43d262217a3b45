"""Generated C equals the CasADi Functions it came from."""

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from metacal.clib import generate
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.measurement import Measurement
from metacal.symbolic.params import preset

P = preset("paper")
STRICT = ("-std=c99", "-Wall", "-Wextra", "-Werror")
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.mark.parametrize("name", ["meta-adapt-fc", "do", "mean-n"])
def test_generated_c_matches_python(tmp_path, name):
    est = build_estimator(name, P, "imu")
    generate(est, P, tmp_path, example_accel=(0.5, -0.2, 10.3), steps=150)
    src = (tmp_path / "metacal_gen.c").read_text()
    assert "malloc" not in src and "free(" not in src     # static memory only
    exe = tmp_path / "ex"
    subprocess.run(["gcc", "-O0", *STRICT, "-o", str(exe), str(tmp_path / "example_main.c"),
                    str(tmp_path / "metacal_gen.c"), "-lm"], check=True)
    c_out = np.array(subprocess.run([str(exe)], capture_output=True, text=True,
                                    check=True).stdout.split(), dtype=float)
    # the same 150 steps through the Python wrapper
    est.reset(1)
    m = Measurement(0.0, np.array([[0, 0, 1.5]]), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]),
                    np.zeros((1, 3)), np.array([[0.5, -0.2, 10.3]]))
    for _ in range(150):
        d = est.step(m, np.full((1, 4), P.hover_thrust))[0]
    np.testing.assert_allclose(c_out, d, rtol=1e-12, atol=1e-12)
    assert np.linalg.norm(d) > 0.1  # a non-trivial estimate was compared


def test_generated_dfbc_matches_casadi(tmp_path):
    est = build_estimator("do", P, "imu")
    generate(est, P, tmp_path)
    lib = tmp_path / "libgen.so"
    subprocess.run(["gcc", "-O2", "-fPIC", "-shared", "-o", str(lib),
                    str(tmp_path / "metacal_gen.c"), "-lm"], check=True)
    from metacal.mpc.dfbc import build_dfbc_inner, build_dfbc_outer

    rng = np.random.default_rng(0)
    for ref_fn in (build_dfbc_outer(P), build_dfbc_inner(P, 0.005)):
        ext = ca.external(f"metacal_do_{ref_fn.name()}", str(lib))
        for _ in range(5):
            args = [rng.normal(size=ref_fn.size_in(i)) for i in range(ref_fn.n_in())]
            q = rng.normal(size=4)
            args[0][6:10, 0] = q / np.linalg.norm(q)
            if ref_fn.name() == "dfbc_inner":
                args[1] = np.array([[8.0]])
            for a, b in zip(ref_fn(*args), ext(*args)):
                np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("name", ["meta-ls-fc", "l1"])
def test_generated_library_compiles_without_warnings(tmp_path, name):
    generate(build_estimator(name, P, "imu"), P, tmp_path)
    subprocess.run(["gcc", *STRICT, "-c", str(tmp_path / "metacal_gen.c"), "-o",
                    str(tmp_path / "gen.o")], check=True)


TWO_MAIN = """
#include <stdio.h>
#include "a/metacal_gen.h"
#include "b/metacal_gen.h"
int main(void) {
  casadi_int a0, a1, a2, a3, b0, b1, b2, b3;
  metacal_do_step_work(&a0, &a1, &a2, &a3);
  metacal_meta_adapt_fc_step_work(&b0, &b1, &b2, &b3);
  printf("%d %d\\n", (int) metacal_do_step_n_in(), (int) metacal_meta_adapt_fc_step_n_in());
  return 0;
}
"""


def test_two_generated_libraries_link_into_one_program(tmp_path):
    generate(build_estimator("do", P, "imu"), P, tmp_path / "a")
    generate(build_estimator("meta-adapt-fc", P, "imu"), P, tmp_path / "b")
    (tmp_path / "main.c").write_text(TWO_MAIN)
    exe = tmp_path / "two"
    subprocess.run(["gcc", *STRICT, "-I", str(tmp_path), "-o", str(exe), str(tmp_path / "main.c"),
                    str(tmp_path / "a" / "metacal_gen.c"), str(tmp_path / "b" / "metacal_gen.c"),
                    "-lm"], check=True)
    assert subprocess.run([str(exe)], capture_output=True, text=True,
                          check=True).stdout.split() == ["5", "5"]


def _raw_and_checked(est, tmp_path):
    """The generated meta-adapt-fc library of ``est``, built as a shared object: its raw and
    checked step as casadi externals."""
    generate(est, P, tmp_path)
    lib = tmp_path / "lib.so"
    subprocess.run(["gcc", "-O0", "-fPIC", "-shared", "-o", str(lib),
                    str(tmp_path / "metacal_gen.c"), "-lm"], check=True)
    return (ca.external("metacal_meta_adapt_fc_step", str(lib)),
            ca.external("metacal_meta_adapt_fc_step_checked", str(lib)))


def test_checked_step_treats_non_finite_sample_as_missing(tmp_path):
    """One NaN with valid = 1: the checked step holds the state exactly (the step Function's own
    input guard also keeps it finite, counting the sample as invalid)."""
    est = build_estimator("meta-adapt-fc", P, "imu")
    raw, checked = _raw_and_checked(est, tmp_path)
    y = np.r_[0, 0, 1.5, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0.5, -0.2, 10.3]
    u, pv = np.full(4, P.hover_thrust), est.pvec[0]
    state = est.spec.x0
    for _ in range(50):
        state = np.asarray(checked(state, y, u, pv, 1)[0]).ravel()
    bad = y.copy()
    bad[4] = np.nan
    gap, n_inv, prev_ok = (est.spec.state_slices[n] for n in ("gap", "n_invalid", "prev_ok"))
    keep = np.ones(state.size, bool)
    keep[gap] = keep[prev_ok] = False

    def assert_held(nxt):
        """Every block held; the gap flag raised and no previous sample kept (a missing
        sample)."""
        np.testing.assert_array_equal(nxt[keep], state[keep])
        assert np.all(nxt[gap] == 1.0) and np.all(nxt[prev_ok] == 0.0)
    for fn, held in ((raw, False), (checked, True)):
        nxt, d = (np.asarray(v).ravel() for v in fn(state, bad, u, pv, 1))
        assert np.all(np.isfinite(nxt)) and np.all(np.isfinite(d))
        if held:
            assert_held(nxt)
    assert_held(np.asarray(checked(state, y, u, pv, np.nan)[0]).ravel())
    # a bad thrust alone: not used (held, counted invalid), its measurement kept (prev_ok)
    part = keep.copy()
    part[n_inv] = False
    for bad_u in (np.full(4, np.inf), np.full(4, 1e6)):
        nxt = np.asarray(checked(state, y, bad_u, pv, 1)[0]).ravel()
        np.testing.assert_array_equal(nxt[part], state[part])
        assert nxt[gap][0] == 1.0 and nxt[prev_ok][0] == 1.0
        assert nxt[n_inv][0] == state[n_inv][0] + 1


def test_checked_step_keeps_the_measurement_of_a_sample_without_thrust(tmp_path):
    """Velocity track: a usable measurement with a non-finite thrust through step_checked gives
    exactly the state the raw step gives for it with valid = 1 (the Python wrapper's call):
    nothing updated but the previous-sample blocks, which take the new velocity."""
    est = build_estimator("meta-adapt-fc", P, "velocity")
    raw, checked = _raw_and_checked(est, tmp_path)
    y = np.r_[0, 0, 1.5, 0.3, -0.1, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0]
    u, pv = np.full(4, P.hover_thrust), est.pvec[0]
    state = est.spec.x0
    for k in range(30):
        y[3] = 0.3 + 0.01 * k
        state = np.asarray(checked(state, y, u, pv, 1)[0]).ravel()
    y2 = y.copy()
    y2[3:6] = [0.7, 0.2, -0.1]
    nxt_c, d_c = (np.asarray(x).ravel() for x in checked(state, y2, np.full(4, np.nan), pv, 1))
    nxt_r = np.asarray(raw(state, y2, np.full(4, np.nan), pv, 1)[0]).ravel()
    np.testing.assert_array_equal(nxt_c, nxt_r)
    np.testing.assert_array_equal(nxt_c[est.spec.state_slices["prev_v"]], y2[3:6])
    assert nxt_c[est.spec.state_slices["prev_ok"]][0] == 1.0
    np.testing.assert_array_equal(d_c, state[est.spec.state_slices["d_last"]])


CROSS = shutil.which("arm-none-eabi-gcc")


@pytest.mark.skipif(CROSS is None, reason="arm-none-eabi-gcc absent (Debian: apt-get install "
                                          "gcc-arm-none-eabi): Cortex-M cross-compile skipped")
def test_cortex_m4_build_is_single_precision_without_heap(tmp_path):
    """On the M4F (single-precision FPU) the float library links without one software-double
    helper and without malloc; the double build needs the helpers (the check can fail)."""
    from metacal.clib import cortex_m_report

    est = build_estimator("do", P, "imu")
    reports = {}
    for precision in ("single", "double"):
        generate(est, P, tmp_path / precision, precision=precision)
        reports[precision] = cortex_m_report(tmp_path / precision, "cortex-m4")
    single = reports["single"]
    assert single["casadi_real"] == "float" and single["soft_double_calls"] == []
    assert "__aeabi_dmul" in reports["double"]["soft_double_calls"]
    assert single["firmware_soft_double"] == []              # nor does the M4 libm
    assert single["heap_symbols"] == [] and single["object"]["data"] == 0
    assert single["object"]["bss"] == 0                    # all state in the caller's buffers
    for name in ("step_checked", "step", "dfbc_outer", "dfbc_inner"):
        e = single["entry_points"][f"metacal_do_{name}"]
        assert not e["dynamic_stack"] and 0 < e["stack_bytes"] < 4096
        assert e["code_bytes"] > 0
    # the checked step calls the raw step: at least its frame deeper
    ep = single["entry_points"]
    assert ep["metacal_do_step_checked"]["stack_bytes"] > ep["metacal_do_step"]["stack_bytes"]


def test_cortex_target_without_toolchain_is_one_line_error(tmp_path, monkeypatch, capsys):
    """Without arm-none-eabi-gcc, --target cortex-m4 fails before writing anything."""
    from metacal.cli import main as cli_main

    real_which = shutil.which
    monkeypatch.setattr(shutil, "which",
                        lambda name: None if name.startswith("arm-none-eabi") else real_which(name))
    out = tmp_path / "lib"
    assert cli_main(["codegen", "--estimator", "do", "--target", "cortex-m4",
                     "--out", str(out)]) == 2
    assert "arm-none-eabi-gcc not found" in capsys.readouterr().err
    assert not out.exists()


def test_the_library_runs_at_the_period_of_its_gains(tmp_path):
    """One owner of the sample time: the gains' dt. With dt = 0.01 s the header states it,
    the MPC shifts its solution by it and the DFBC inner loop integrates over dt / 4."""
    from metacal.clib import CFunction, build_shared
    from metacal.mpc.codegen import build_mpc_shift
    from metacal.mpc.dfbc import build_dfbc_inner
    from metacal.mpc.settings import MPCSettings
    from metacal.symbolic.gains import Gains

    S = MPCSettings()
    est = build_estimator("do", P, "imu", Gains(dt=0.01))
    generate(est, P, tmp_path, mpc=S)
    cfg = (tmp_path / "metacal_config.h").read_text()
    assert "#define METACAL_DO_DT 0.01 " in cfg and "#define METACAL_DO_DT_INNER 0.0025 " in cfg
    lib = build_shared(tmp_path, ("-O0",))
    rng = np.random.default_rng(0)
    N = S.horizon
    X = np.tile(np.r_[0.0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0], (N + 1, 1)).T.copy()
    X[0:6] += rng.normal(size=(6, N + 1))
    args = (X[:, 0], X, rng.uniform(1, 5, (4, N)), rng.normal(size=(14, N + 1)),
            np.zeros(3), 1.0)
    _, (_, X_c, _) = CFunction(lib, "metacal_do_mpc_shift")(*args)
    for dt, same in ((0.01, True), (0.02, False)):
        X_py = np.array(build_mpc_shift(P, S, dt)(*args)[1])
        assert np.allclose(X_c, X_py, atol=1e-12) == same, dt
    ins = (X[:, 0], 9.0, np.eye(3), np.array([0.1, 0.2, 0.3]), np.ones(6), np.full(4, 2.0))
    _, (_, cs_c, _, _) = CFunction(lib, "metacal_do_dfbc_inner")(*ins)
    for dt_inner, same in ((0.0025, True), (0.005, False)):
        cs_py = np.array(build_dfbc_inner(P, dt_inner)(*ins)[1])
        assert np.allclose(cs_c, cs_py, atol=1e-12) == same, dt_inner


def test_cli_codegen_takes_the_period_of_the_gains_file(tmp_path, capsys):
    from metacal.cli import main as cli_main

    g = tmp_path / "g.toml"
    g.write_text("dt = 0.01\n")
    out = tmp_path / "lib"
    assert cli_main(["codegen", "--estimator", "do", "--gains", str(g), "--out", str(out)]) == 0
    assert "dt = 0.01 s" in capsys.readouterr().out
    assert "#define METACAL_DO_DT 0.01 " in (out / "metacal_config.h").read_text()
