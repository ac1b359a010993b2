"""Median of the per-episode median control step, per method, over blocks of seeds: a folder grown on several
machines reads each machine's speed apart.

    python benchmarks/step_by_seeds.py results/whole-body 0-310 311-395 396-499
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from redsdf.experiments.store import read_episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("blocks", nargs="+", help="FIRST-LAST seeds")
    args = parser.parse_args()
    blocks = [tuple(int(v) for v in b.split("-")) for b in args.blocks]
    records = read_episodes(args.folder)
    for method in sorted({m for m, _ in records}):
        cells = []
        for first, last in blocks:
            steps = [r["step_ms"] for (m, s), r in records.items() if m == method and first <= s <= last]
            cells.append(f"{statistics.median(steps):.2f} ms (n={len(steps)})" if steps else "-")
        print(f"| {method} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
