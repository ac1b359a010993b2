"""Whether two runs of an experiment, at different commits, played the same episodes the same way.

    python benchmarks/same_episodes.py runs/hri26 runs/hri28

For every (method, seed) that both folders hold, compares what the episode did (not its timings): the steps run,
the contact that ended it, the targets reached or the success, the smoothness and its split. Prints the count of
episodes alike and each that differs, and exits non-zero if any does: a change of code meant not to alter the
controller's behaviour (a new option, a faster query) is checked this way before episodes of the two commits are
set side by side (``benchmarks/paired.py``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from redsdf.experiments.runner import EPISODES_FILE, read_records

COMPARED = ("steps", "collision", "collision_detail", "success", "targets_reached", "smoothness", "smoothness_terms")


def differences(a: dict, b: dict) -> list[str]:
    """The fields of ``COMPARED`` in which two records of one episode differ (numbers to 1e-9 relative)."""
    def same(x, y) -> bool:
        if isinstance(x, dict) and isinstance(y, dict):
            return x.keys() == y.keys() and all(same(x[k], y[k]) for k in x)
        if isinstance(x, float) or isinstance(y, float):
            return isinstance(x, (int, float)) and isinstance(y, (int, float)) and math.isclose(x, y, rel_tol=1e-9)
        return x == y

    return [name for name in COMPARED if not same(a.get(name), b.get(name))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", type=Path)
    parser.add_argument("second", type=Path)
    args = parser.parse_args()
    for folder in (args.first, args.second):
        if not (folder / EPISODES_FILE).exists():
            raise SystemExit(f"{folder} holds no {EPISODES_FILE}")
    first, second = read_records(args.first / EPISODES_FILE), read_records(args.second / EPISODES_FILE)
    shared = sorted(set(first) & set(second))
    if not shared:
        raise SystemExit(f"{args.first} and {args.second} share no episode")
    differing = {key: differences(first[key], second[key]) for key in shared}
    differing = {key: fields for key, fields in differing.items() if fields}
    methods = sorted({m for m, _ in shared})
    print(f"{len(shared) - len(differing)} of {len(shared)} shared episodes alike ({', '.join(methods)})")
    for (method, seed), fields in differing.items():
        print(f"differs: {method}, seed {seed}: {', '.join(fields)}")
    sys.exit(1 if differing else 0)


if __name__ == "__main__":
    main()
