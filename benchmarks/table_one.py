"""Table I as the README gives it: one row per method, the paper's columns, from kept experiment folders.

    python benchmarks/table_one.py results/whole-body --episodes 500 [--methods none perlink-task ...]
    python benchmarks/table_one.py results/shared-workspace results/shared-workspace-parts --episodes 200
    python benchmarks/table_one.py results/whole-body --episodes 500 --columns    # the docs' full table

Whole body (paper IV-B) or shared workspace (IV-C), told by the records. Every number comes from the experiment's
own ``summarise`` (the full tables in docs/ are its ``format_table``), over the first N seeds of each folder if
``--episodes N`` is given: success or targets reached, contacts at any depth (and by the 1 mm rule), smoothness
over the episodes without a contact (mean ± half-width of its 95 % interval), and the median control step.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Callable

from redsdf.experiments import hri, wbc
from redsdf.experiments.runner import plus_minus
from redsdf.experiments.store import read_episodes


def _records(folder: Path, episodes: int | None, methods: list[str] | None) -> list[dict]:
    """The folder's records of ``methods`` (all if None), of its first ``episodes`` seeds if given."""
    held = read_episodes(folder)
    first = min(seed for _, seed in held)
    return [r for r in held.values() if (episodes is None or r["seed"] < first + episodes)
            and (methods is None or r["method"] in methods)]


def _contacts(s: dict) -> str:
    return f"{s['collisions']} / {s['episodes']} ({'-' if s['collisions_deep'] is None else s['collisions_deep']})"


WHOLE_BODY = [("success", lambda s: f"{100 * s['success_rate']:.1f} %"),
              ("contacts, any depth (1 mm rule)", lambda s: _contacts(s)),
              ("final error (cm)", lambda s: plus_minus(s["final_error_cm"])),
              ("reach time (s)", lambda s: plus_minus(s["reach_time_s"]))]
SHARED_WORKSPACE = [("targets (of 9)", lambda s: plus_minus(s["targets"])),
                    ("all 9", lambda s: f"{100 * s['all_targets']:.1f} %"),
                    ("contacts, any depth (1 mm rule)", lambda s: _contacts(s)),
                    ("with the person", lambda s: str(s["collisions_with"]["human"]))]
BOTH = [("smoothness", lambda s: plus_minus(s["smoothness"])),
        ("control step (ms, median)", lambda s: f"{s['step_ms']:.2f}")]


def method_rows(summary: dict[str, dict], columns: list[tuple[str, Callable]]) -> list[str]:
    """Methods as rows (the transpose of the docs' tables): the episodes, then one column per (name, cell)."""
    lines = ["| method | episodes | " + " | ".join(name for name, _ in columns) + " |",
             "|---|" + "---:|" * (len(columns) + 1)]
    return lines + [f"| {method} | {s['episodes']} | " + " | ".join(cell(s) for _, cell in columns) + " |"
                    for method, s in summary.items()]


def table_one(folders: list[Path], episodes: int | None = None, methods: list[str] | None = None,
              columns: bool = False) -> str:
    """The markdown table of ``folders``' methods (one kind of experiment; ``methods`` only, in that order, if
    given), as the module docstring says; with ``columns`` the experiment's own table (``format_table``: methods as
    columns, every row), as the run writes it to its table.md."""
    records = [r for folder in folders for r in _records(folder, episodes, methods)]
    order = methods or [m for folder in folders for m in json.loads((folder / "methods.json").read_text())]
    records.sort(key=lambda r: (order.index(r["method"]), r["seed"]))
    if methods:
        missing = [m for m in methods if all(r["method"] != m for r in records)]
        if missing:
            raise SystemExit(f"no episodes of {', '.join(missing)} in {', '.join(map(str, folders))}")
    if not records:
        raise SystemExit(f"no episodes in {', '.join(map(str, folders))}")
    counts = {m: sum(r["method"] == m for r in records) for m in dict.fromkeys(r["method"] for r in records)}
    short = [f"{m} ({n})" for m, n in counts.items() if episodes is not None and n < episodes]
    if short:  # a table of fewer seeds than it says would pass unseen
        raise SystemExit(f"fewer than {episodes} episodes of {', '.join(short)} in {', '.join(map(str, folders))}")
    shared = "targets_reached" in records[0]
    if any(("targets_reached" in r) != shared for r in records):
        raise SystemExit("give folders of one experiment: whole body or shared workspace")
    experiment = hri if shared else wbc
    summary = experiment.summarise(records)
    if columns:
        threads = json.loads((folders[0] / "setup.json").read_text())["threads"]
        return experiment.format_table(summary, threads)
    return "\n".join(method_rows(summary, (SHARED_WORKSPACE if shared else WHOLE_BODY) + BOTH)) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, help="only the first N seeds of each folder (a table's)")
    parser.add_argument("--methods", nargs="+", help="these methods only, in this order (default: all)")
    parser.add_argument("--columns", action="store_true", help="the experiment's full table, methods as columns")
    args = parser.parse_args()
    print(table_one(args.folders, args.episodes, args.methods, args.columns))


if __name__ == "__main__":
    main()
