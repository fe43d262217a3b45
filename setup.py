"""Package discovery for the ``package-dir`` layout (everything else is in pyproject.toml).

The repository's top-level folders are subpackages of one import namespace
(``symbolic/`` is ``metacal.symbolic``, ...). ``PACKAGE_DIRS`` is the only list to keep; every
folder below a root that holds an ``__init__.py`` is a package, so a new subpackage can never
be left out of the wheel (``tests/test_packaging.py`` checks the built wheel).
"""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

PACKAGE_DIRS = {
    "metacal": "metacal",
    "metacal.symbolic": "symbolic",
    "metacal.mpc": "mpc",
    "metacal.training": "training",
    "metacal.sim": "sim",
}


def find_packages_mapped(root: Path = Path(__file__).parent) -> list[str]:
    """Every package under the mapped roots: dotted names of folders holding ``__init__.py``."""
    names = set()
    for name, folder in PACKAGE_DIRS.items():
        base = root / folder
        for init in base.rglob("__init__.py"):
            rel = init.parent.relative_to(base)
            names.add(".".join((name, *rel.parts)))
    return sorted(names)


class BuildWithDocs(build_py):
    """Also puts the documentation pages (``docs/*.md`` and ``docs/img/``) into the build as
    ``metacal/docs/``, so that ``metacal docs`` finds them in a wheel; an editable install
    reads the checkout's ``docs/``."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        src = Path(__file__).parent / "docs"
        dst = Path(self.build_lib) / "metacal" / "docs"
        # the pages and their top-level figures (the demo's figures, docs/img/demo/, stay in
        # the repository: the results page is text)
        for page in [*src.glob("*.md"), *(p for p in src.glob("img/*") if p.is_file())]:
            target = dst / page.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            self.copy_file(str(page), str(target))


if __name__ == "__main__":
    setup(package_dir=PACKAGE_DIRS, packages=find_packages_mapped(),
          cmdclass={"build_py": BuildWithDocs})
