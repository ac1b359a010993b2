"""An experiment folder's finished episodes: one JSON line per episode in ``episodes/<method>.jsonl``, appended as
each episode ends, so that an interrupted run resumes. One file per method keeps each file's size to that of one
method's episodes (a results folder kept in git holds thousands). Folders written before this layout hold a single
``episodes.jsonl`` for all methods: it is still read, and split into the per-method files (``split_single_file``)
when a run continues such a folder."""

from __future__ import annotations

import json
import os
from pathlib import Path
from urllib.parse import quote

EPISODES_DIR = "episodes"
SINGLE_FILE = "episodes.jsonl"  # the layout before EPISODES_DIR


def method_file(out: str | os.PathLike, method: str) -> Path:
    """The file of ``method``'s episodes in folder ``out`` (the name quoted: a tuning method holds ':')."""
    return Path(out) / EPISODES_DIR / f"{quote(method, safe='+-_.')}.jsonl"


def read_lines(path: Path) -> dict[tuple[str, int], dict]:
    """The records of one episode file by (method, seed); a line cut short by an interrupt is skipped (and the
    episode rerun)."""
    records = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            records[(record["method"], record["seed"])] = record
    return records


def read_episodes(out: str | os.PathLike) -> dict[tuple[str, int], dict]:
    """Every finished episode in folder ``out`` by (method, seed), of either layout; {} for none."""
    out = Path(out)
    records = read_lines(out / SINGLE_FILE)
    for path in sorted((out / EPISODES_DIR).glob("*.jsonl")):
        records.update(read_lines(path))
    return records


def holds_episodes(out: str | os.PathLike) -> bool:
    """Whether folder ``out`` has episode files of either layout."""
    out = Path(out)
    return (out / SINGLE_FILE).exists() or any((out / EPISODES_DIR).glob("*.jsonl"))


def split_single_file(out: str | os.PathLike) -> None:
    """Move the episodes of an ``episodes.jsonl`` into the per-method files, then remove it. Each file is
    rewritten whole under a temporary name first, so an interrupt leaves every episode readable (at worst twice,
    which ``read_episodes`` merges) and a second call finishes the move."""
    from redsdf.atomic import write_text

    single = Path(out) / SINGLE_FILE
    if not single.exists():
        return
    by_method: dict[str, dict[tuple[str, int], dict]] = {}
    for key, record in read_lines(single).items():
        by_method.setdefault(key[0], {})[key] = record
    for method, records in by_method.items():
        path = method_file(out, method)
        path.parent.mkdir(exist_ok=True)
        merged = {**records, **read_lines(path)}
        write_text(path, "".join(json.dumps(r) + "\n" for r in merged.values()))
    single.unlink()


class EpisodeLog:
    """Appends records to their method's file in a folder, one line each, flushed at once."""

    def __init__(self, out: str | os.PathLike):
        self.out = Path(out)
        self._files: dict[str, object] = {}

    def append(self, record: dict) -> None:
        method = record["method"]
        if method not in self._files:
            path = method_file(self.out, method)
            path.parent.mkdir(parents=True, exist_ok=True)
            log = open(path, "a+")
            if log.tell() and not _ends_with_newline(path):
                log.write("\n")  # an interrupt cut the last line: the next record starts a line of its own
            self._files[method] = log
        log = self._files[method]
        log.write(json.dumps(record) + "\n")
        log.flush()

    def close(self) -> None:
        for log in self._files.values():
            log.close()
        self._files.clear()

    def __enter__(self) -> EpisodeLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _ends_with_newline(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1) == b"\n"
