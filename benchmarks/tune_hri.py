"""Tune the shared-workspace presets (kappa, v_bar for the person) per distance model on seeds disjoint from the
evaluation's.

    python benchmarks/tune_hri.py --out runs/hri-tune [--episodes 8] [--seed 100000] [--drive D] [--combine C]
                                  [--count person|all] [--picks-only]

Runs every (kappa, v_bar) of the grid below for the hands and redsdf distance models (and no avoidance) on the
same seeded targets and generated clips, prints the table and the settings `choose_presets` picks: "task" the
one reaching the most targets, "cautious" the one reaching the most among those, repelling at least as strongly,
with the fewest collisions with the person (``--count person``, the default: the obstacle whose push the grid
sets; the table's push is fixed), or with ``--count all`` all of them. Resumable: rerun the same command to finish. With
``--picks-only`` it runs nothing and picks from the episodes the folder holds, whatever code ran them.
"""

from __future__ import annotations

import argparse
import json

from redsdf.envs.hri import SharedWorkspaceConfig
from redsdf.experiments.hri import HriExperimentConfig, format_table, run_experiment, summarise
from redsdf.experiments.runner import choose_presets, tuning_records

GRID = [(k, v) for k in (0.1, 0.15, 0.25, 0.35) for v in (1.5, 3.0)]
COUNTED = {"all": lambda row: row["collisions"], "person": lambda row: row["collisions_with"]["human"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--seed", type=int, default=100_000)
    parser.add_argument("--workers", type=int)
    parser.add_argument("--drive", default=SharedWorkspaceConfig.drive, choices=("position+velocity", "velocity"))
    parser.add_argument("--combine", default=HriExperimentConfig.combine, choices=("mean", "active"))
    parser.add_argument("--count", default="person", choices=tuple(COUNTED), help="the collisions the picks minimise")
    parser.add_argument("--picks-only", action="store_true", help="run nothing: pick from the folder's episodes")
    args = parser.parse_args()
    methods = ("none",) + tuple(f"{d}:{k}:{v}" for d in ("hands", "redsdf") for k, v in GRID)
    if args.picks_only:
        try:
            summary = summarise(tuning_records(args.out, methods, args.seed, args.episodes))
        except ValueError as error:
            parser.error(str(error))
    else:
        config = HriExperimentConfig(episodes=args.episodes, methods=methods, seed=args.seed, combine=args.combine,
                                     task=SharedWorkspaceConfig(drive=args.drive))
        summary = summarise(run_experiment(config, args.out, workers=args.workers))
    print(format_table(summary))
    print(json.dumps(choose_presets(summary, score="targets", collisions_of=COUNTED[args.count]), indent=1))


if __name__ == "__main__":
    main()
