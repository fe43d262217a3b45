"""The package a stranger installs: discovery, package data, version, plain install, layers.

The slow tests build the wheel once per session from a copy of the source tree; one installs
it without extras in a scratch venv (no torch, no mujoco) and runs the commands there, one
runs the import contracts of ``.importlinter`` against it (import-linter cannot see the
editable install's ``package-dir`` mapping, a regular install it can).
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import subprocess
import sys
import tomllib
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
# top-level folders that are not part of the package
NOT_PACKAGED = {"tests", "examples", "docs", "results", "build", "site"}
COPY_IGNORE = ("*.egg-info", "__pycache__", ".*", "build", "results", "site")


def _setup_module():
    spec = importlib.util.spec_from_file_location("metacal_setup", ROOT / "setup.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _package_folders() -> list[Path]:
    """Every folder of the repository holding an ``__init__.py``, outside tests/examples."""
    out = []
    for top in sorted(ROOT.iterdir()):
        if top.is_dir() and not top.name.startswith(".") and top.name not in NOT_PACKAGED:
            out += [init.parent for init in top.rglob("__init__.py")]
    return out


def _dotted(folder: Path, package_dirs: dict[str, str]) -> str:
    rel = folder.relative_to(ROOT)
    for name, root in package_dirs.items():
        if rel.parts[:1] == (root,):
            return ".".join((name, *rel.parts[1:]))
    raise AssertionError(f"{rel}/ holds __init__.py but is under no package-dir root of setup.py")


def test_every_package_folder_is_discovered():
    """Each folder with ``__init__.py`` maps to a package that setup.py hands to setuptools."""
    setup = _setup_module()
    expected = {_dotted(f, setup.PACKAGE_DIRS) for f in _package_folders()}
    assert {"metacal.cli", "metacal.bench", "metacal.formats", "metacal.symbolic"} <= expected
    assert set(setup.find_packages_mapped(ROOT)) == expected


def test_version_is_the_package_metadata():
    import metacal

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert metacal.__version__ == importlib.metadata.version("metacal") == version
    out = subprocess.run([BIN / "metacal", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == f"metacal {version}"


def test_shipped_models_are_package_data():
    from metacal.symbolic import representation as rp

    pkg = Path(importlib.util.find_spec("metacal").origin).parent
    assert rp.default_model_dir() == pkg / "models" / "default"
    assert rp.default_drag_dir() == pkg / "models" / "drag"
    rep = rp.load_representation(rp.default_model_dir())
    assert (rep.history, rep.signals, rep.k) == (10, ("v", "thrust_acc", "d_meas_prev"), 13)
    paper = rp.load_representation(pkg / "models" / "meta-learn")
    assert (paper.history, paper.signals, paper.k) == (3, ("v", "thrust_acc"), 8)
    assert not (ROOT / "models").exists()


# ----------------------------------------------------------------------------- built wheel

@pytest.fixture(scope="session")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built once per session from a copy of the source tree."""
    import shutil

    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*COPY_IGNORE))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", tmp, src],
                   check=True, capture_output=True)
    (whl,) = tmp.glob("metacal-*.whl")
    return whl


@pytest.mark.slow
def test_wheel_holds_every_package_and_the_models(wheel):
    setup = _setup_module()
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in _package_folders():
        dotted = _dotted(folder, setup.PACKAGE_DIRS)
        assert dotted.replace(".", "/") + "/__init__.py" in names, dotted
    models = sorted((ROOT / "metacal" / "models").rglob("*"))
    data = [m.relative_to(ROOT).as_posix() for m in models if m.is_file()]
    gains = {f"metacal/models/default/gains/{t}/{m}.toml" for t in ("imu", "velocity")
             for m in ("meta-adapt", "meta-adapt-fc", "meta-ls-fc")}
    assert set(data) == {f"metacal/models/{m}/{f}" for m in ("default", "drag", "meta-learn")
                         for f in ("meta.json", "weights.npz")} | gains
    assert not set(data) - names
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    requires = [line for line in zipfile.ZipFile(wheel).read(meta).decode().splitlines()
                if line.startswith("Requires-Dist:")]
    plain = [r for r in requires if "extra ==" not in r]
    for heavy in ("torch", "mujoco", "ray"):
        assert not any(heavy in r for r in plain), (heavy, plain)
        assert any(heavy in r and "extra ==" in r for r in requires), heavy


def _plain_requirements(wheel: Path) -> set[str]:
    """The distributions a plain install of ``wheel`` pulls in: its Requires-Dist without
    extras, closed over the installed distributions' own requirements."""
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    zf = zipfile.ZipFile(wheel)
    meta = zf.read(next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA")))
    todo = [line.split(":", 1)[1] for line in meta.decode().splitlines()
            if line.startswith("Requires-Dist:")]
    seen: set[str] = set()
    while todo:
        req = Requirement(todo.pop())
        name = canonicalize_name(req.name)
        if (req.marker and not req.marker.evaluate({"extra": ""})) or name in seen:
            continue
        seen.add(name)
        todo += importlib.metadata.distribution(name).requires or []
    return seen


@pytest.fixture(scope="session")
def plain_venv(wheel, tmp_path_factory) -> Path:
    """A scratch venv holding the wheel and exactly the distributions of a plain install (no
    extras), linked from this environment instead of downloaded and copied (the CI job
    ``.ci/wheel-check`` does the full ``pip install``). Neither torch nor mujoco is in it."""
    env = tmp_path_factory.mktemp("plain") / "venv"
    venv.create(env, with_pip=False)
    (site,) = env.glob("lib/python3*/site-packages")
    for name in _plain_requirements(wheel):
        for top in {f.parts[0] for f in importlib.metadata.distribution(name).files or []
                    if f.parts and f.parts[0] not in ("..", "__pycache__")}:
            src = Path(importlib.metadata.distribution(name).locate_file(top))
            if src.exists() and not (site / top).exists():
                (site / top).symlink_to(src)
    subprocess.run([sys.executable, "-m", "pip", "--python", env / "bin" / "python", "install",
                    "-q", "--no-deps", "--no-index", wheel], check=True, capture_output=True)
    return env


_IMPORTS = """
import importlib.util, json, sys
import metacal
light = sorted({"torch", "mujoco"} & set(sys.modules))
import metacal.cli.estimate, metacal.cli.verify, metacal.cli.codegen
import metacal.symbolic.estimators, metacal.symbolic.stability, metacal.clib
print(json.dumps({"after_import_metacal": light,
                  "after_commands": sorted({"torch", "mujoco"} & set(sys.modules)),
                  "torch_installed": importlib.util.find_spec("torch") is not None,
                  "mujoco_installed": importlib.util.find_spec("mujoco") is not None,
                  "version": metacal.__version__}))
"""


@pytest.mark.slow
def test_plain_install_needs_no_torch_or_mujoco(plain_venv, tmp_path):
    """Without extras: importing metacal imports neither torch nor mujoco, and simulate,
    estimate (a learned estimator and the drag model), verify and codegen all work there."""
    env = dict(os.environ, MPLBACKEND="Agg")
    py, cli = plain_venv / "bin" / "python", plain_venv / "bin" / "metacal"
    info = json.loads(subprocess.run([py, "-c", _IMPORTS], cwd=tmp_path, env=env, check=True,
                                     capture_output=True, text=True).stdout)
    assert info == {"after_import_metacal": [], "after_commands": [], "torch_installed": False,
                    "mujoco_installed": False, "version": importlib.metadata.version("metacal")}

    def run(*args: str) -> str:
        out = subprocess.run([cli, *args], cwd=tmp_path, env=env, capture_output=True, text=True)
        assert out.returncode == 0, (args, out.stderr[-2000:])
        return out.stdout

    run("simulate", "--scenario", "hover", "--duration", "2", "--track", "imu", "--out", "sim")
    for name in ("meta-adapt-fc", "vanilla-nn"):
        assert "estimation RMSE" in run("estimate", "--log", "sim/log.npz", "--estimator", name,
                                        "--out", f"est-{name}")
    report = json.loads(run("verify", "--json"))
    assert report["certified"] is True
    run("codegen", "--estimator", "meta-adapt-fc", "--out", "c")
    assert {"metacal_gen.c", "metacal_gen.h"} <= {p.name for p in (tmp_path / "c").iterdir()}
    # a command needing an extra says which one, in one line
    out = subprocess.run([cli, "train", "--data", "x.npz", "--out", "m"], cwd=tmp_path, env=env,
                         capture_output=True, text=True)
    assert out.returncode == 2 and "metacal[train]" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr


# ----------------------------------------------------------------------------- import layers

def lint_imports(wheel: Path, target: Path, config: Path = ROOT / ".importlinter"):
    """Run import-linter's contracts against the wheel installed (no deps) into ``target``."""
    if not (target / "metacal").exists():
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                        target, wheel], check=True, capture_output=True)
    env = dict(os.environ, PYTHONPATH=str(target))
    return subprocess.run([BIN / "lint-imports", str(config), "--no-cache"], cwd=target,
                          env=env, capture_output=True, text=True)


@pytest.mark.slow
def test_import_contracts_hold(wheel, tmp_path):
    """The layers of docs/architecture.md: every contract of .importlinter is kept."""
    out = lint_imports(wheel, tmp_path)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


@pytest.mark.slow
@pytest.mark.parametrize("module, line, contract", [
    ("symbolic/window.py", "import metacal.sim.metrics", "symbolic imports no mpc, sim"),
    ("symbolic/gains.py", "import clarabel", "clarabel is imported only by the LMI module"),
    ("cli/train.py", "import torch", "torch is imported only by modules of metacal.training"),
])
def test_a_wrong_import_breaks_its_contract(wheel, tmp_path, module, line, contract):
    """The contracts can fail: one forbidden import added to an installed copy breaks the
    contract that names it (and only that one, besides the layers contract when the import
    also goes up a layer)."""
    lint_imports(wheel, tmp_path, config=ROOT / "nonexistent")   # installs the copy
    path = tmp_path / "metacal" / module
    path.write_text(path.read_text() + f"\n{line}  # noqa\n")
    out = lint_imports(wheel, tmp_path)
    assert out.returncode != 0
    report = out.stdout.split("Broken contracts")[1]
    layers = "Layers of metacal" in report
    assert f"{1 + layers} broken" in out.stdout, out.stdout[-3000:]
    importer = "metacal." + module.removesuffix(".py").replace("/", ".")
    assert contract in report and f"{importer} -> {line.split()[1]}" in report, report


@pytest.mark.slow
@pytest.mark.parametrize("module, line, contract", [
    ("bench/common.py", "import metacal.cli.common", "bench, backend and api never import"),
    ("backend.py", "import metacal.cli", "bench, backend and api never import"),
    ("api/logs.py", "import metacal.bench.tuning", "api never imports the benchmarks"),
    ("backend.py", "import metacal.bench.common", "Layers of metacal"),
    ("clib/generate.py", "import metacal.api.vehicles", "Layers of metacal"),
    ("bench/common.py", "import metacal.bench.report", "Inside bench"),
    ("api/vehicles.py", "import metacal.api.logs", "Inside api"),
])
def test_a_wrong_import_breaks_a_wing_contract(wheel, tmp_path, module, line, contract):
    """The wing's contracts can fail: an import against the direction cli -> bench -> api ->
    libraries added to an installed copy breaks the contract that names it (a breach of a
    forbidden contract also breaks the layers, so several may break)."""
    lint_imports(wheel, tmp_path, config=ROOT / "nonexistent")   # installs the copy
    path = tmp_path / "metacal" / module
    path.write_text(path.read_text() + f"\n{line}  # noqa\n")
    out = lint_imports(wheel, tmp_path)
    assert out.returncode != 0
    report = out.stdout.split("Broken contracts")[1]
    importer = "metacal." + module.removesuffix(".py").replace("/", ".")
    assert contract in report and importer in report, report

