"""The Python API of ``import metacal`` and the README's quick start."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import metacal
from metacal.symbolic.estimators import build_estimator
from metacal.symbolic.measurement import Measurement

ROOT = Path(__file__).resolve().parents[1]
G = 9.81


def _readme_python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)


def test_readme_quick_start_runs(tmp_path):
    """The first code block of README.md, run as a user would (from an empty directory)."""
    code = _readme_python_blocks()[0]
    assert len(code.strip().splitlines()) <= 10
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, env=dict(os.environ, MPLBACKEND="Agg"))
    assert out.returncode == 0, out.stderr[-2000:]
    d_hat = re.search(r"d_hat = \[(.*?)\]", out.stdout).group(1).split()
    assert np.allclose([float(x) for x in d_hat], [0, 0, 0.5], atol=0.05), out.stdout
    rmse = float(re.search(r"estimation RMSE ([0-9.]+)", out.stdout).group(1))
    assert 0.05 < rmse < 0.5, out.stdout   # the mismatch is ~1 m/s^2; the estimate tracks it


def test_import_metacal_is_light():
    """With torch and mujoco installed, importing metacal, using its API and importing the
    estimate/verify/codegen commands loads neither."""
    code = """
import json, sys
import metacal
first = sorted(m for m in ("torch", "mujoco", "casadi", "metacal.sim") if m in sys.modules)
quad = metacal.vehicle("paper")
est = metacal.estimator("vanilla-nn", quad)
est.step([0, 0, 1], [0, 0, 0], [1, 0, 0, 0], [0, 0, 0], [0, 0, 9.81], thrust=quad.mass * 9.81)
import metacal.cli.estimate, metacal.cli.verify, metacal.cli.codegen, metacal.clib
print(json.dumps([first, sorted({"torch", "mujoco"} & set(sys.modules))]))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert json.loads(out.stdout) == [[], []]
    import importlib.util
    assert importlib.util.find_spec("torch") is not None   # the check above means something


def test_public_surface():
    assert sorted(metacal.__all__) == sorted(
        ["ESTIMATORS", "MetacalError", "SampleEstimator", "__version__", "estimator",
         "simulate", "vehicle"])
    for name in metacal.__all__:
        assert getattr(metacal, name) is not None
        if callable(getattr(metacal, name)):
            assert getattr(metacal, name).__doc__, name
    assert set(metacal.__all__) <= set(dir(metacal))
    assert {"meta-adapt-fc", "vanilla-nn", "do", "none"} <= set(metacal.ESTIMATORS)
    with pytest.raises(AttributeError):
        metacal.no_such_name  # noqa: B018


def test_vehicle_presets_and_files(tmp_path):
    quad = metacal.vehicle("crazyflie")
    assert quad.mass == pytest.approx(0.032)
    path = tmp_path / "v.toml"
    quad.replace(mass=0.04).save_toml(path)
    assert metacal.vehicle(path).mass == pytest.approx(0.04)
    assert metacal.vehicle(quad) is quad
    with pytest.raises(metacal.MetacalError, match="preset"):
        metacal.vehicle("jumbo")


def test_sample_estimator_measures_a_specific_force_offset():
    """At rest and level, an IMU reading 0.7 m/s^2 above the thrust acceleration is a
    disturbance of +0.7 m/s^2 along world z; DO converges to it."""
    quad = metacal.vehicle("paper")
    est = metacal.estimator("do", quad)
    assert (est.name, est.dt) == ("do", 0.02)
    for _ in range(200):
        d = est.step([0, 0, 1], [0, 0, 0], [1, 0, 0, 0], [0, 0, 0], [0, 0, G + 0.7],
                     thrust=quad.mass * G)
    assert d.shape == (3,)
    np.testing.assert_allclose(d, [0, 0, 0.7], atol=1e-3)
    # rotated 90 deg about z (body x = world y): a body-x specific force is a world-y d
    est.reset()
    qz = [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]
    for _ in range(200):
        d = est.step([0, 0, 1], [0, 0, 0], qz, [0, 0, 0], [0.4, 0, G], thrust=quad.mass * G)
    np.testing.assert_allclose(d, [0, 0.4, 0], atol=1e-3)


def test_sample_estimator_matches_the_batched_estimator():
    """Same samples, same answers as symbolic.estimators.Estimator (scalar thrust = four
    equal rotor thrusts) with the gains the shipped model carries (the ones
    metacal.estimator takes without gains); NaN samples are counted as missing and the
    estimate held."""
    from metacal.api.vehicles import estimator_gains

    quad = metacal.vehicle("paper")
    one = metacal.estimator("meta-adapt-fc", quad)
    gains, source = estimator_gains("meta-adapt-fc", "imu", None)
    assert gains is not None and source.endswith("(the model's own)")
    batched = build_estimator("meta-adapt-fc", quad, "imu", gains)
    batched.reset(1)
    rng = np.random.default_rng(0)
    for k in range(30):
        p, v, w = rng.normal(size=3), rng.normal(size=3), 0.1 * rng.normal(size=3)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        f = np.array([0, 0, G]) + rng.normal(size=3)
        T = quad.mass * G * (1 + 0.1 * rng.normal())
        got = one.step(p, v, q, w, f, thrust=T if k % 2 else np.full(4, T / 4))
        want = batched.step(Measurement(k * 0.02, p[None], v[None], q[None], w[None], f[None]),
                            np.full((1, 4), T / 4))[0]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    held = one.step(p, v, q, w, [np.nan, 0, G], thrust=T)
    np.testing.assert_array_equal(held, got)
    assert one.missing == 1


def test_sample_estimator_refuses_bad_input():
    quad = metacal.vehicle("paper")
    est = metacal.estimator("do", quad)
    with pytest.raises(metacal.MetacalError, match="q must have 4"):
        est.step([0, 0, 1], [0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, G], thrust=1.0)
    with pytest.raises(metacal.MetacalError, match="needs accel"):
        est.step([0, 0, 1], [0, 0, 0], [1, 0, 0, 0], [0, 0, 0], thrust=1.0)
    with pytest.raises(metacal.MetacalError, match="thrust"):
        est.step([0, 0, 1], [0, 0, 0], [1, 0, 0, 0], [0, 0, 0], [0, 0, G], thrust=[1, 2])
    with pytest.raises(metacal.MetacalError, match="unknown estimator"):
        metacal.estimator("psychic", quad)


def test_simulate_is_the_cli_run(tmp_path):
    """metacal.simulate and `metacal simulate` fly the same flight, sample for sample."""
    from metacal.cli import main

    log = metacal.simulate("hover", estimator="do", duration=1.0, seed=3)
    assert main(["simulate", "--scenario", "hover", "--estimator", "do", "--duration", "1",
                 "--seed", "3", "--out", str(tmp_path)]) == 0
    with np.load(tmp_path / "log.npz", allow_pickle=False) as cli_log:
        np.testing.assert_array_equal(log["d_hat"][0], cli_log["d_hat"])
        np.testing.assert_array_equal(log["p"][0], cli_log["p"])
    assert log["d_hat"].shape == (1, 50, 3) and log.t.shape == (50,)


@pytest.mark.slow
def test_docs_site_builds_with_the_api_reference(tmp_path):
    """`mkdocs build --strict` with the project's mkdocs.yml (as `make docs`): every page of
    the nav is built and the API page carries the docstrings of the API and the libraries.
    Every page of the nav must exist."""
    import yaml

    cfg = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    docs, site = tmp_path / "docs", tmp_path / "site"
    docs.mkdir()
    for page in (ROOT / "docs").iterdir():
        (docs / page.name).symlink_to(page)
    pages = [next(iter(entry.values())) for entry in cfg["nav"]]
    missing = [p for p in pages if not (docs / p).exists()]
    assert not missing, f"nav pages without a file: {missing}"
    handler = cfg["plugins"][1]["mkdocstrings"]["handlers"]["python"]
    handler["paths"] = [str(ROOT / p) for p in handler["paths"]]
    cfg.update(docs_dir=str(docs), site_dir=str(site),
               hooks=[str(ROOT / h) for h in cfg["hooks"]])
    (tmp_path / "mkdocs.yml").write_text(yaml.safe_dump(cfg))
    out = subprocess.run([Path(sys.executable).parent / "mkdocs", "build", "--strict"],
                         cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]
    for page in pages:
        built = site / ("index.html" if page == "index.md" else f"{page[:-3]}/index.html")
        assert built.exists(), page
    api = (site / "api" / "index.html").read_text()
    for anchor in ("metacal.api.SampleEstimator.step", "metacal.api.simulate",
                   "metacal.symbolic.estimators.Estimator", "metacal.sim.runner.run_closed_loop",
                   "metacal.io.atomic_path"):
        assert f'id="{anchor}"' in api, anchor
    assert "<code>d_hat</code> (3,), m/s^2, world" in api


def test_cli_reference_is_current():
    """docs/cli.md is generated from the real parsers (docs/gen_cli.py): a flag added, renamed
    or re-documented without regenerating it fails here."""
    out = subprocess.run([sys.executable, str(ROOT / "docs" / "gen_cli.py"), "--check"],
                         capture_output=True, text=True)
    assert out.returncode == 0, (out.stdout + out.stderr)[-2000:]
