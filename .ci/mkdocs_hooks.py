"""mkdocs hook: lay out the package as an install would, for the API reference.

The repository maps its folders onto one namespace (``symbolic/`` is ``metacal.symbolic``,
see ``setup.py``); mkdocstrings finds modules by their place on disk, so this hook builds
``build/api-src/metacal`` from symbolic links (mkdocs.yml points mkdocstrings there).
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TREE = ROOT / "build" / "api-src"


def _package_dirs() -> dict[str, str]:
    spec = importlib.util.spec_from_file_location("metacal_setup", ROOT / "setup.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.PACKAGE_DIRS


def build_tree(tree: Path = TREE) -> Path:
    """``tree/metacal/...`` linking every mapped folder at its dotted place; returns tree."""
    if tree.exists():
        shutil.rmtree(tree)
    dirs = _package_dirs()
    top = tree / "metacal"
    top.mkdir(parents=True)
    for child in (ROOT / dirs["metacal"]).iterdir():
        if child.name != "__pycache__":
            (top / child.name).symlink_to(child)
    for name, folder in dirs.items():
        if name != "metacal":
            (tree / Path(*name.split("."))).symlink_to(ROOT / folder)
    return tree


def on_startup(**_kwargs) -> None:
    build_tree()


def on_config(config, **_kwargs):
    build_tree()
    return config
