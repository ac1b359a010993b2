"""Data generation rate for an articulated body, in configurations per second per core.

    python benchmarks/bench_generate.py [--body tiago-self] [--configs 16] [--points 10000] [--json FILE]

Times ``make_shard`` (sampling with self-collision rejection, surface points, augmentation, far rows and
exact labels) in this one process, with one torch thread, after building the body once. The authors needed
about 2.5 h for 10,000 TIAGo configurations on 12 cores (field notes): 0.09 configurations per second per core.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict

import numpy as np

from redsdf.data.generate import ArticulatedDataConfig, human_data_config, make_shard
from redsdf.geometry.urdf import spec_for

AUTHORS_RATE = 10_000 / (2.5 * 3600 * 12)  # configurations per second per core


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--body", default="tiago-self", help="preset or URDF (default: tiago-self)")
    parser.add_argument("--configs", type=int, default=16, help="configurations timed (in shards of 4)")
    parser.add_argument("--points", type=int, default=10_000, help="surface points per configuration (authors: ~10k)")
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args()

    make = human_data_config if args.body == "human" else ArticulatedDataConfig
    config = make(configs=args.configs, surface_points=args.points, configs_per_shard=4)
    spec = spec_for(args.body).to_dict()
    start = time.perf_counter()
    make_shard(spec, asdict(config), 0)  # builds and caches the body; its time is reported apart
    first = time.perf_counter() - start
    seconds, rows, attempts = [], 0, 0
    for index in range(1, config.shards):
        start = time.perf_counter()
        _, shard, configs, record = make_shard(spec, asdict(config), index)
        seconds.append((time.perf_counter() - start) / len(configs))
        rows += len(shard)
        attempts += record["attempts"]
    rate = 1 / float(np.median(seconds))
    result = {"body": args.body, "points_per_config": args.points, "configs_timed": len(seconds) * 4,
              "first_shard_seconds_with_setup": round(first, 2), "seconds_per_config_median": float(np.median(seconds)),
              "configs_per_second_per_core": rate, "rows_per_config": rows / (len(seconds) * 4),
              "acceptance": len(seconds) * 4 / attempts, "authors_configs_per_second_per_core": AUTHORS_RATE,
              "speedup_over_authors": rate / AUTHORS_RATE}
    print(json.dumps(result, indent=1))
    if args.json:
        from redsdf.atomic import write_text

        write_text(args.json, json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
