"""The README and docs/ stay true to the code: every `redsdf ...` command in them is accepted by the CLI's own
parser, every `python benchmarks/X.py` names a script that exists and takes the flags it is given, every relative
link and every repository path they name resolves, and the README's quick start runs end to end.

The quick start runs in a fresh folder, in document order (its Python blocks as they are, its commands through
``redsdf.cli.main`` in this process), with documented options that shrink each command to seconds: ``--budget
tiny`` in place of any other budget, one episode (``--episodes 1``) of half a second (``--episode-seconds 0.5``;
``--seconds 1`` for the handover) without pictures (``--no-pictures``), ``--workers 1``, and ``--points 2000
--no-chamfer`` for ``eval``. The commands are otherwise the README's own, so a renamed model, method or flag
fails here.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import shlex
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
SHELL = {"", "bash", "sh", "shell", "console"}
PLACEHOLDER = re.compile(r"[A-Z][A-Z0-9_]*(\.\w+)?")  # MESH, URDF_OR_NAME, REPORT.json: a synopsis, not a command
PATH_SPAN = re.compile(r"(src|tests|benchmarks|docs)/[\w./-]+")  # a repository path named in prose


@dataclass
class Block:
    """A fenced code block: its language, the file and line of its first line, its lines."""

    lang: str
    path: Path
    line: int
    lines: list[str]


@dataclass
class Command:
    """One command of a page: where it is, its words, and whether it is a synopsis (placeholders, [options])."""

    path: Path
    line: int
    words: list[str]
    synopsis: bool
    inline: bool = False  # a code span in prose, not a line of a shell block

    def __str__(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}: {' '.join(self.words)}"


def blocks(path: Path) -> list[Block]:
    found, current = [], None
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if line.startswith("```"):
            if current is None:
                current = Block(line[3:].strip(), path, number + 1, [])
            else:
                found.append(current)
                current = None
        elif current is not None:
            current.lines.append(line)
    assert current is None, f"{path.relative_to(ROOT)}:{current.line - 1}: code block never closed"
    return found


def prose(path: Path) -> str:
    """The page with its code blocks blanked (line numbers kept): what is rendered as text."""
    lines, inside = path.read_text().splitlines(), False
    for k, line in enumerate(lines):
        fence = line.startswith("```")
        if fence or inside:
            lines[k] = ""
        if fence:
            inside = not inside
    return "\n".join(lines)


def _line_of(text: str, offset: int) -> int:
    return text.count("\n", 0, offset) + 1


def _segments(words: list[str]) -> list[list[str]]:
    """A shell line's commands: split at &&, ||, ; and |."""
    out, current = [], []
    for word in words:
        if word in ("&&", "||", ";", "|"):
            out.append(current)
            current = []
        else:
            current.append(word)
    return [s for s in out + [current] if s]


def _commands_in(text: str, path: Path, line: int, inline: bool = False) -> list[Command]:
    try:
        words = shlex.split(text, comments=True)
    except ValueError:  # an unbalanced quote in prose: not a command
        return []
    found = []
    for segment in _segments(words):
        while segment and re.fullmatch(r"\w+=\S*", segment[0]):  # PYTHONPATH=src python3 ...
            segment = segment[1:]
        if segment:
            synopsis = any(PLACEHOLDER.fullmatch(w) or "[" in w or "|" in w or w.endswith("...") for w in segment)
            found.append(Command(path, line, segment, synopsis, inline))
    return found


def commands(path: Path) -> list[Command]:
    """Every command of a page: the lines of its shell blocks (continuations joined) and its inline code spans
    that start with a program (``redsdf``, ``python``, ``torchrun``, ``.venv/bin/...``)."""
    found = []
    for block in blocks(path):
        if block.lang not in SHELL:
            continue
        pending, start = "", block.line
        for k, line in enumerate(block.lines):
            if not pending:
                start = block.line + k
            if line.rstrip().endswith("\\"):
                pending += line.rstrip()[:-1] + " "
                continue
            found += _commands_in(pending + line, path, start)
            pending = ""
    text = prose(path)
    for match in re.finditer(r"`([^`]+)`", text):
        span = match.group(1).replace("\n", " ").replace("\\|", "|")
        if re.match(r"(redsdf|torchrun|python3?|\.venv/bin/\w+|make) ", span):
            found += _commands_in(span, path, _line_of(text, match.start()), inline=True)
    return found


def redsdf_argv(command: Command) -> list[str] | None:
    """The arguments a command hands redsdf's parser, or None if it is not a redsdf command."""
    words = command.words
    program = Path(words[0]).name
    if program == "redsdf":
        return words[1:]
    if "redsdf.cli" in words and (program == "torchrun" or program.startswith("python")):
        return words[words.index("redsdf.cli") + 1:]
    return None


def script_of(command: Command) -> str | None:
    """The benchmarks/ (or other) script a ``python X.py`` command runs."""
    if Path(command.words[0]).name.startswith("python") and len(command.words) > 1 and \
            command.words[1].endswith(".py"):
        return command.words[1]
    return None


ALL_COMMANDS = [c for page in PAGES for c in commands(page)]


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    from redsdf.cli import build_parser

    return build_parser()


def _parse_error(parser: argparse.ArgumentParser, argv: list[str]) -> str | None:
    """argparse's message for ``argv``, or None where it is accepted; nothing is run."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            parser.parse_args(argv)
    except SystemExit as stop:
        if stop.code:
            return err.getvalue().strip().splitlines()[-1] if err.getvalue().strip() else f"exit {stop.code}"
    return None


def _subparser(parser: argparse.ArgumentParser, words: list[str]) -> argparse.ArgumentParser:
    """The sub-parser that a command's leading words select (``data urdf`` -> the parser of `redsdf data urdf`)."""
    current = parser
    for word in words:
        actions = [a for a in current._actions if isinstance(a, argparse._SubParsersAction)]
        if not actions or word not in actions[0].choices:
            break
        current = actions[0].choices[word]
    return current


def _unknown_flags(parser: argparse.ArgumentParser, argv: list[str]) -> list[str] | None:
    """The --flags of ``argv`` (a synopsis: ``[--route dense|sensor]``) that its sub-command does not take; None
    where its words name no sub-command."""
    sub = _subparser(parser, argv)
    if sub is parser:
        return None
    flags = [w.lstrip("[").split("=")[0].rstrip("].") for w in argv]
    return [f for f in flags if f.startswith("--") and f not in sub._option_string_actions]


def test_the_pages_have_redsdf_commands_to_check():
    """The walk finds the commands (a parser change that hid them all would make every other check vacuous)."""
    assert sum(1 for c in ALL_COMMANDS if redsdf_argv(c) is not None and not c.synopsis) >= 40
    assert sum(1 for c in ALL_COMMANDS if script_of(c)) >= 15


def test_every_redsdf_command_is_accepted_by_the_parser(parser):
    wrong = []
    for command in ALL_COMMANDS:
        argv = redsdf_argv(command)
        if argv is None:
            continue
        if command.synopsis:  # placeholders and [options]: the subcommand and every flag must exist
            unknown = _unknown_flags(parser, argv)
            if unknown:
                wrong.append(f"{command}: unknown flags {', '.join(unknown)}")
            elif unknown is None:
                wrong.append(f"{command}: unknown command")
        elif (message := _parse_error(parser, argv)) is not None:
            if command.inline and "arguments are required" in message:
                # prose naming a command and some of its options (`redsdf wbc --episodes 2`), not a whole line
                unknown = _unknown_flags(parser, argv)
                if unknown == []:
                    continue
                message = f"unknown flags {', '.join(unknown)}" if unknown else message
            wrong.append(f"{command}: {message}")
    assert not wrong, "commands the CLI refuses:\n" + "\n".join(wrong)


def test_every_script_named_exists_and_takes_its_flags():
    wrong = []
    for command in ALL_COMMANDS:
        script = script_of(command)
        if script is None:
            continue
        path = ROOT / script
        if PLACEHOLDER.fullmatch(path.stem):  # `python benchmarks/X.py`: any script
            continue
        if not path.is_file():
            wrong.append(f"{command}: no script {script}")
            continue
        source = path.read_text()
        unknown = [w.split("=")[0] for w in command.words[2:] if w.startswith("--")
                   and f'"{w.split("=")[0]}"' not in source]
        if unknown:
            wrong.append(f"{command}: {script} has no {', '.join(unknown)}")
    for page in PAGES:  # scripts named in prose, e.g. `benchmarks/bench_wbc_step.py`
        text = prose(page)
        for match in re.finditer(r"benchmarks/([\w-]+)\.py", text):
            if not PLACEHOLDER.fullmatch(match.group(1)) and not (ROOT / match.group(0)).is_file():
                wrong.append(f"{page.relative_to(ROOT)}:{_line_of(text, match.start())}: no {match.group(0)}")
    assert not wrong, "\n".join(wrong)


def test_make_targets_named_exist():
    targets = set(re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(), flags=re.M))
    wrong = [str(c) for c in ALL_COMMANDS if c.words[0] == "make" and not set(c.words[1:2]) <= targets]
    assert not wrong, "make targets that do not exist:\n" + "\n".join(wrong)


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    return {_slug(m.group(1)) for m in re.finditer(r"^#{1,6} (.+)$", prose(path), flags=re.M)}


def test_relative_links_and_paths_resolve():
    wrong = []
    for page in PAGES:
        text = prose(page)
        for match in re.finditer(r"\]\(([^)\s]+)\)", text):
            target = match.group(1)
            if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
                continue
            where = f"{page.relative_to(ROOT)}:{_line_of(text, match.start())}"
            file, _, anchor = target.partition("#")
            resolved = (page.parent / file).resolve() if file else page
            if not resolved.exists():
                wrong.append(f"{where}: {target} does not exist")
            elif anchor and resolved.suffix == ".md" and anchor not in _anchors(resolved):
                wrong.append(f"{where}: {target}: no heading '{anchor}' in {resolved.name}")
        for match in re.finditer(r"`([^`\s]+)`", text):  # a path alone in a code span names a file of the repo
            path = match.group(1).rstrip("/")
            if PATH_SPAN.fullmatch(path) and not PLACEHOLDER.fullmatch(Path(path).stem) and not (ROOT / path).exists():
                wrong.append(f"{page.relative_to(ROOT)}:{_line_of(text, match.start())}: no {match.group(1)}")
    assert not wrong, "links and paths that point nowhere:\n" + "\n".join(wrong)


# --- the README's quick start, run -----------------------------------------------------------------------------


def quick_start() -> list[tuple[int, str, object]]:
    """The quick start's steps in order: (line, "python", code) and (line, "redsdf", Command)."""
    lines = README.read_text().splitlines()
    start = lines.index("## Quick start") + 1
    end = next(k for k in range(start, len(lines)) if lines[k].startswith("## "))
    steps = []
    for block in blocks(README):
        if not start < block.line <= end:
            continue
        if block.lang == "python":
            steps.append((block.line, "python", "\n".join(block.lines)))
        elif block.lang in SHELL:
            for command in commands_in_block(block):
                steps.append((command.line, "redsdf", command))
    return steps


def commands_in_block(block: Block) -> list[Command]:
    return [c for c in commands(block.path) if block.line <= c.line < block.line + len(block.lines)
            and redsdf_argv(c) is not None]


def shrunk(argv: list[str], parser: argparse.ArgumentParser) -> list[str]:
    """``argv`` with the documented options that make it take seconds (the module docstring lists them)."""
    argv = list(argv)
    options = _subparser(parser, argv)._option_string_actions

    def put(flag: str, *value: str) -> None:
        if flag not in options:
            return
        if flag in argv:
            k = argv.index(flag)
            del argv[k:k + 1 + len(value)]
        argv.extend([flag, *value])

    if "--budget" in argv:
        put("--budget", "tiny")
    if argv[0] in ("wbc", "hri"):
        put("--episodes", "1")
        put("--episode-seconds", "0.5")
    if argv[0] == "handover":
        put("--episodes", "1")
        put("--seconds", "1")
    if argv[0] == "eval":
        put("--points", "2000")
        put("--no-chamfer")
    for flag in ("--no-pictures", "--quiet"):
        put(flag)
    put("--workers", "1")
    return argv


@pytest.fixture(scope="module")
def quick_start_run(tmp_path_factory, parser) -> dict[int, str | None]:
    """Every quick-start step run in one fresh folder, in order: line -> None, or what went wrong."""
    from redsdf.cli import main

    folder, results, here = tmp_path_factory.mktemp("quick-start"), {}, os.getcwd()
    os.chdir(folder)
    try:
        for line, kind, step in quick_start():
            out, err = io.StringIO(), io.StringIO()
            try:
                with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                    if kind == "python":
                        exec(compile(step, f"README.md:{line}", "exec"), {"__name__": "quick_start"})
                        code = 0
                    else:
                        code = main(shrunk(redsdf_argv(step), parser))
                results[line] = None if code == 0 else f"exit {code}: {err.getvalue().strip()[-500:]}"
            except Exception as exc:  # noqa: BLE001 - reported as the step's failure, with its line
                results[line] = f"{type(exc).__name__}: {exc}"
    finally:
        os.chdir(here)
    return results


STEPS = quick_start()


def test_the_quick_start_has_python_and_command_line_steps():
    kinds = [kind for _, kind, _ in STEPS]
    assert kinds.count("python") >= 5 and kinds.count("redsdf") >= 6, kinds


@pytest.mark.parametrize("line", [line for line, _, _ in STEPS], ids=[f"README.md:{line}" for line, _, _ in STEPS])
def test_quick_start_step_runs(quick_start_run, line):
    assert quick_start_run[line] is None, f"README.md:{line}: {quick_start_run[line]}"


def test_the_kept_result_folders_read_and_stay_small():
    """Every folder under results/ holds a set-up and episodes that read back, in files a repository keeps (one
    file per method: none near the 6 MB a tracked file may have)."""
    from redsdf.experiments.store import holds_episodes, read_episodes

    folders = [f for f in (ROOT / "results").iterdir() if f.is_dir()]
    assert folders
    for folder in folders:
        assert (folder / "setup.json").exists() and holds_episodes(folder), folder
        assert read_episodes(folder), folder
    for path in (ROOT / "results").rglob("*"):
        assert not path.is_file() or path.stat().st_size < 5_000_000, path


def test_every_generated_table_is_what_its_command_prints():
    """The tables of the pages marked as a command's (``benchmarks/refresh_tables.py``: Table I and the full
    tables of the kept folders) are what that command prints from results/ with this checkout's code: a change to
    how a table is summed, or to the kept episodes, fails here until the tables are rewritten."""
    import runpy

    refresh = runpy.run_path(str(ROOT / "benchmarks" / "refresh_tables.py"))
    assert sum(len(refresh["generated_tables"](page)) for page in refresh["pages"]()) >= 3
    stale = refresh["refresh"](check=True)
    assert not stale, "tables their command no longer prints (python benchmarks/refresh_tables.py):\n" + \
        "\n".join(stale)
