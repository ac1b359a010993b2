"""Tune the whole-body presets (kappa, v_bar) per distance model on seeds disjoint from the evaluation's.

    python benchmarks/tune_wbc.py --out runs/wbc-tune [--episodes 6] [--seed 100000]

Runs every (kappa, v_bar) of the grid below for the single-network (redsdf), per-link (perlink) and fitted-sphere
(spheres) distance models on the same seeded targets, prints the table, and the settings `choose_presets` picks:
"task" the most successful, "cautious" the most successful among those with the fewest collisions (contacts at any
depth), both among the settings whose push at contact (v_bar) is at least the PID's cap (2 m/s): a weaker push lets
a hand driven at the cap into the other hand or the body. The exact distance takes the per-link presets, the
authors' spheres the fitted spheres'. Resumable: rerun the same command to finish. With ``--picks-only`` it runs
nothing and picks from the episodes the folder holds (each setting's first ``--episodes`` seeds, or all it has),
whatever code ran them.
"""

from __future__ import annotations

import argparse
import json

from redsdf.control.apf import PIDConfig
from redsdf.experiments.runner import choose_presets, tuning_records
from redsdf.experiments.wbc import WholeBodyExperimentConfig, format_table, run_experiment, summarise

LEARNED = [(k, v) for k in (0.05, 0.08, 0.12) for v in (0.8, 2.0)]
GRID = {"redsdf": LEARNED, "perlink": LEARNED, "spheres": [(k, v) for k in (0.03, 0.05, 0.1) for v in (1.0, 2.0)]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--seed", type=int, default=100_000)
    parser.add_argument("--workers", type=int)
    parser.add_argument("--picks-only", action="store_true", help="run nothing: pick from the folder's episodes")
    args = parser.parse_args()
    methods = tuple(f"{d}:{k}:{v}" for d, grid in GRID.items() for k, v in grid)
    if args.picks_only:
        try:
            summary = summarise(tuning_records(args.out, methods, args.seed, args.episodes))
        except ValueError as error:
            parser.error(str(error))
    else:
        config = WholeBodyExperimentConfig(episodes=args.episodes, methods=methods, seed=args.seed)
        summary = summarise(run_experiment(config, args.out, workers=args.workers))
    print(format_table(summary))
    print(json.dumps(choose_presets(summary, holding_speed=PIDConfig().max_speed), indent=1))


if __name__ == "__main__":
    main()
