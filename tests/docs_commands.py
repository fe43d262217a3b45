"""The command lines shown in README.md and docs/*.md, read from their fenced code blocks.

A line is a command when it starts with ``metacal`` (after an optional ``$ ``). Two kinds:

- a *synopsis* (it holds ``[``, ``|``, ``...`` or ``…``): a pattern of what the command takes;
  every flag it names must exist on the command, every ``a|b|c`` value list must be choices of
  the flag, and every ``a|b|c`` subcommand list must be subcommands;
- a *concrete* line: the arguments exactly as a user would type them; the parser must accept
  them, and :func:`concrete_commands` hands them to the test that runs them.

``docs/cli.md`` is generated from the parsers themselves and is not read here.
"""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GENERATED = {"cli.md"}
_FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)
_SYNOPSIS = re.compile(r"[\[\]|]|\.\.\.|…")


@dataclass(frozen=True)
class DocCommand:
    """One command line of a page: where it is and its words after ``metacal``."""

    page: str
    line: int
    text: str

    @property
    def synopsis(self) -> bool:
        return bool(_SYNOPSIS.search(self.text))

    @property
    def words(self) -> list[str]:
        return shlex.split(self.text)[1:]

    def __str__(self) -> str:
        return f"{self.page}:{self.line}: {self.text}"


def doc_pages() -> list[Path]:
    """README.md and every hand-written page under docs/."""
    pages = [ROOT / "README.md"]
    pages += [p for p in sorted((ROOT / "docs").glob("*.md")) if p.name not in GENERATED]
    return pages


def _strip_comment(line: str) -> str:
    """The line without a trailing shell comment (``  # ...``) or a prose tail after two or
    more spaces that follows a synopsis (``[...]          MuJoCo scenes``)."""
    out, quote = [], None
    for i, ch in enumerate(line):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            break
        out.append(ch)
    parts = re.split(r"\s{3,}", "".join(out).strip())
    if (len(parts) > 1 and re.search(r"\s-|\[", " ".join(parts[:-1]))
            and not re.search(r"(^|\s)-|[\[|]", parts[-1])):
        parts = parts[:-1]          # prose beside an aligned synopsis
    return " ".join(parts)


def page_commands(page: Path) -> list[DocCommand]:
    """The command lines of one page, continuation lines (``\\`` or an indented synopsis
    continuation) joined."""
    text = page.read_text()
    found = []
    for block in _FENCE.finditer(text):
        start = text.count("\n", 0, block.start(1)) + 1
        lines = block.group(1).splitlines()
        i = 0
        while i < len(lines):
            raw = lines[i].strip()
            raw = raw[2:] if raw.startswith("$ ") else raw
            if not re.match(r"metacal(\s+[\w-]+)*(\s|$)", raw) or re.match(r"metacal\s+\S+:", raw):
                i += 1
                continue
            first = i
            cmd = _strip_comment(raw)
            while cmd.endswith("\\") and i + 1 < len(lines):
                i += 1
                cmd = cmd[:-1].rstrip() + " " + _strip_comment(lines[i].strip())
            # an aligned synopsis continues on lines that start with spaces and a bracket/flag
            while (_SYNOPSIS.search(cmd) and i + 1 < len(lines)
                   and re.match(r"\s{4,}[\[-]", lines[i + 1])):
                i += 1
                cmd += " " + _strip_comment(lines[i].strip())
            found.append(DocCommand(page.relative_to(ROOT).as_posix(), start + first, cmd))
            i += 1
    return found


def all_commands() -> list[DocCommand]:
    return [c for page in doc_pages() for c in page_commands(page)]


def concrete_commands() -> list[DocCommand]:
    return [c for c in all_commands() if not c.synopsis]


def synopsis_commands() -> list[DocCommand]:
    return [c for c in all_commands() if c.synopsis]
