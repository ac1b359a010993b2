"""Rewrite the tables of the README and docs/ that a command of benchmarks/ prints, from that command, or check
that they are what it prints now.

    python benchmarks/refresh_tables.py            # rewrite every generated table
    python benchmarks/refresh_tables.py --check    # list the tables their command no longer prints; exit 1 if any

A generated table sits between ``<!-- table: the command above -->`` and ``<!-- end table -->``; its command is
the last fenced code block before the first marker, a ``python benchmarks/X.py ...`` line (continued with
backslashes), and the table is the lines of its output that begin with "|". The commands run in this process,
from the repository root, so they read the kept folders of results/ as a reader of the page would.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import runpy
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- table: the command above -->", "<!-- end table -->"


@dataclass
class Generated:
    """One generated table of a page: its command's words and the line numbers (0-based) of its two markers."""

    page: Path
    words: list[str]
    start: int
    end: int


def _last_command(lines: list[str], before: int, page: Path) -> list[str]:
    """The words of the last fenced block's command before line ``before``."""
    fences = [k for k in range(before) if lines[k].startswith("```")]
    if len(fences) < 2:
        raise SystemExit(f"{page.relative_to(ROOT)}:{before + 1}: a generated table with no command block above")
    commands, current = [], ""
    for line in lines[fences[-2] + 1:fences[-1]]:  # a command continued with backslashes is one
        current += line.rstrip()
        if current.endswith("\\"):
            current = current[:-1] + " "
        elif current.strip():
            commands.append(current)
            current = ""
    words = shlex.split(commands[0]) if len(commands) == 1 else []
    if len(words) < 2 or words[0] != "python" or not words[1].startswith("benchmarks/"):
        raise SystemExit(f"{page.relative_to(ROOT)}:{before + 1}: the block above is not one python benchmarks/... "
                         "command")
    return words


def generated_tables(page: Path) -> list[Generated]:
    lines = page.read_text().splitlines()
    found = []
    for start, line in enumerate(lines):
        if line.strip() == START:
            end = next((k for k in range(start + 1, len(lines)) if lines[k].strip() == END), None)
            if end is None:
                raise SystemExit(f"{page.relative_to(ROOT)}:{start + 1}: a generated table never ended ({END})")
            found.append(Generated(page, _last_command(lines, start, page), start, end))
    return found


def printed_table(words: list[str]) -> list[str]:
    """The table lines ``python benchmarks/X.py ARGS`` prints, run here from the repository root."""
    out, argv = io.StringIO(), sys.argv
    with contextlib.chdir(ROOT), contextlib.redirect_stdout(out):
        sys.argv = words[1:]
        try:
            runpy.run_path(str(ROOT / words[1]), run_name="__main__")
        finally:
            sys.argv = argv
    return [line for line in out.getvalue().splitlines() if line.startswith("|")]


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def refresh(check: bool) -> list[str]:
    """Rewrite (or with ``check`` only compare) every generated table; returns where one was stale."""
    stale = []
    for page in pages():
        lines = page.read_text().splitlines()
        before = len(stale)
        for table in reversed(generated_tables(page)):  # from the end, so earlier line numbers hold
            printed = printed_table(table.words)
            if lines[table.start + 1:table.end] != printed:
                stale.append(f"{page.relative_to(ROOT)}:{table.start + 1}: {' '.join(table.words)}")
                lines[table.start + 1:table.end] = printed
        if len(stale) > before and not check:
            tmp = page.with_suffix(".md.tmp")
            tmp.write_text("\n".join(lines) + "\n")
            tmp.replace(page)
    return stale


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only list the stale tables; exit 1 if any")
    args = parser.parse_args()
    stale = refresh(args.check)
    print("\n".join(stale) if stale else "every generated table is what its command prints")
    if stale and args.check:
        sys.exit(1)


if __name__ == "__main__":
    main()
