"""``metacal docs [PAGE] [--path]``: the documentation pages that come with the install.

Without ``PAGE``: where the pages are and a line per page (its name and title). With ``PAGE``
(e.g. ``real-data``, ``cli``): the page's markdown on stdout, or its file with ``--path``.
A wheel carries the pages as package data (``metacal/docs/``); a checkout reads ``docs/``.
"""

from __future__ import annotations

from pathlib import Path

from metacal import MetacalError

_HERE = Path(__file__).resolve().parents[1]          # the metacal package folder


def docs_folder() -> Path:
    """The folder of the installed pages: the wheel's package data, else the checkout's."""
    for folder in (_HERE / "docs", _HERE.parent / "docs"):
        if (folder / "index.md").is_file():
            return folder
    raise MetacalError("no documentation pages in this install (expected metacal/docs/)")


def pages(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.glob("*.md"))}


def _title(path: Path) -> str:
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("# "):
            return line[2:].strip()
    return ""


def add_arguments(p) -> None:
    p.add_argument("page", nargs="?", default=None,
                   help="page name, e.g. real-data or cli (default: list the pages)")
    p.add_argument("--path", action="store_true",
                   help="print the page's file instead of its text (default: the text)")


def run(args) -> int:
    folder = docs_folder()
    found = pages(folder)
    if args.page is None:
        print(f"documentation pages in {folder} (metacal docs PAGE prints one):")
        for name, path in found.items():
            print(f"  {name:14s} {_title(path)}")
        return 0
    name = args.page.removesuffix(".md")
    if name not in found:
        raise MetacalError(f"no page {args.page!r} (pages: {', '.join(found)})")
    print(found[name] if args.path else found[name].read_text(encoding="utf-8"), end=""
          if not args.path else "\n")
    return 0
