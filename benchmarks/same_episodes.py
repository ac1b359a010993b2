"""Whether two runs of an experiment, at different commits, played the same episodes the same way.

    python benchmarks/same_episodes.py runs/hri26 runs/hri28

For every (method, seed) that both folders hold, compares what the episode did (not its timings): the steps run,
the contact that ended it, the targets reached or the success, the smoothness and its split. Prints the count of
episodes alike and each that differs, and exits non-zero if any does: a change of code meant not to alter the
controller's behaviour (a new option, a faster query) is checked this way before episodes of the two commits are
set side by side (``benchmarks/paired.py``); ``--carry-over N`` makes the same check
(``experiments.runner.episode_differences``) before other code continues a folder.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from redsdf.experiments.runner import episode_differences
from redsdf.experiments.store import holds_episodes, read_episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", type=Path)
    parser.add_argument("second", type=Path)
    args = parser.parse_args()
    for folder in (args.first, args.second):
        if not holds_episodes(folder):
            raise SystemExit(f"{folder} holds no episodes")
    first, second = read_episodes(args.first), read_episodes(args.second)
    shared = sorted(set(first) & set(second))
    if not shared:
        raise SystemExit(f"{args.first} and {args.second} share no episode")
    differing = {key: episode_differences(first[key], second[key]) for key in shared}
    differing = {key: fields for key, fields in differing.items() if fields}
    methods = sorted({m for m, _ in shared})
    print(f"{len(shared) - len(differing)} of {len(shared)} shared episodes alike ({', '.join(methods)})")
    for (method, seed), fields in differing.items():
        print(f"differs: {method}, seed {seed}: {', '.join(fields)}")
    sys.exit(1 if differing else 0)


if __name__ == "__main__":
    main()
