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
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.mark.parametrize("name", ["meta-adapt-fc", "do", "mean-n"])
def test_generated_c_matches_python(tmp_path, name):
    est = build_estimator(name, P, "imu")
    generate(est, P, tmp_path, example_accel=(0.5, -0.2, 10.3), steps=150)
    src = (tmp_path / "metacal_gen.c").read_text()
    assert "malloc" not in src and "free(" not in src     # static memory only
    exe = tmp_path / "ex"
    subprocess.run(["gcc", "-O2", "-std=c99", "-Wall", "-Werror=implicit-function-declaration",
                    "-o", str(exe), str(tmp_path / "example_main.c"),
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
        ext = ca.external(ref_fn.name(), str(lib))
        for _ in range(5):
            args = [rng.normal(size=ref_fn.size_in(i)) for i in range(ref_fn.n_in())]
            q = rng.normal(size=4)
            args[0][6:10, 0] = q / np.linalg.norm(q)
            if ref_fn.name() == "dfbc_inner":
                args[1] = np.array([[8.0]])
            for a, b in zip(ref_fn(*args), ext(*args)):
                np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-13, atol=1e-13)
