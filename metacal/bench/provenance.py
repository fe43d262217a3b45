"""Provenance of a benchmark result: which code, on which interpreter, with which dependencies.

Every ``results.json`` carries ``"provenance": provenance()`` (see ``docs/formats.md``)::

    {"metacal_version": "0.1.0",
     "git_commit": "e6943a5...",   # None outside a git checkout (e.g. an installed wheel)
     "git_dirty": False,           # None when unknown
     "python": "3.11.7", "platform": "Linux-...-x86_64",
     "dependencies": {"casadi": "3.8.2", "numpy": "...", ..., "torch": None}}  # None: not installed

Versions are read from the installed distributions' metadata (:mod:`importlib.metadata`), so
nothing heavy (torch, mujoco) is imported to report it. Nothing here raises: a missing git, a
missing distribution or a slow ``git`` call (timeout) gives ``None`` for that entry.
"""

from __future__ import annotations

import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

from metacal import __version__

DEPENDENCIES = ("casadi", "numpy", "scipy", "osqp", "matplotlib", "clarabel", "torch", "mujoco",
                "tqdm", "tomli-w")
"""Distributions whose versions are recorded (the runtime dependencies of the package)."""

_GIT_TIMEOUT_S = 5.0


def _source_dir() -> Path:
    """The directory the package was imported from (the repository root when editable)."""
    return Path(__file__).resolve().parents[2]


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True,
                             timeout=_GIT_TIMEOUT_S, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def git_state(path: str | Path | None = None) -> tuple[str | None, bool | None]:
    """``(commit, dirty)`` of the git checkout containing ``path`` (default: this package's
    source); ``(None, None)`` when it is not inside one (or git is unavailable). ``dirty`` is
    True when tracked files differ from the commit."""
    cwd = Path(path) if path is not None else _source_dir()
    if not cwd.is_dir():
        return None, None
    commit = _git(["rev-parse", "HEAD"], cwd)
    if not commit:
        return None, None
    status = _git(["status", "--porcelain", "--untracked-files=no"], cwd)
    return commit, (None if status is None else bool(status))


def dependency_versions(names=DEPENDENCIES) -> dict[str, str | None]:
    """Installed version of each distribution in ``names`` (None when not installed)."""
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def provenance(path: str | Path | None = None) -> dict:
    """The provenance record of the module docstring (JSON-serializable)."""
    commit, dirty = git_state(path)
    return {"metacal_version": __version__, "git_commit": commit, "git_dirty": dirty,
            "python": platform.python_version(), "platform": platform.platform(),
            "dependencies": dependency_versions()}


def save_results(path: str | Path, results: dict) -> None:
    """Write a benchmark's ``results.json`` (atomically) with its ``"provenance"`` record
    (:func:`provenance`) added."""
    from metacal.io import save_json

    save_json(path, {**results, "provenance": provenance()})


def relative_path(path, base: Path) -> str:
    """``path`` relative to ``base`` (the output directory) as shown in reports; ``none`` for
    None. Paths on another drive or root stay absolute."""
    if path is None:
        return "none"
    try:
        return os.path.relpath(Path(path).resolve(), Path(base).resolve())
    except ValueError:
        return str(path)
