"""Latency and throughput of the fast distance-and-gradient query against autograd, a matmul roofline and the mesh.

    .venv/bin/python benchmarks/bench_query.py --threads 1 2 --repeats 200 --mesh table --json query.json

A thin shell over ``redsdf.evaluation.bench.benchmark`` (see there for what is timed and how); it prints markdown
tables and, with ``--json``, saves the numbers. Run it on a quiet machine: other jobs on the same cores
make every number, and above all the 99th percentiles and the two-thread times, larger and erratic.
"""

from __future__ import annotations

import argparse
import json

from redsdf.atomic import write_text
from redsdf.evaluation.bench import SIZES, benchmark, format_benchmark


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts, in turn")
    parser.add_argument("--repeats", type=int, default=200, help="timed calls per method at --points")
    parser.add_argument("--points", type=int, default=132, help="points per latency query (paper: 132)")
    parser.add_argument("--hidden", type=int, default=512, help="width of the random network")
    parser.add_argument("--layers", type=int, default=5, help="hidden layers of the random network")
    parser.add_argument("--dof", type=int, default=0, help="joint values of the random network")
    parser.add_argument("--model", default=None, help="checkpoint folder to time instead of a random network")
    parser.add_argument("--mesh", default=None, choices=["table", "human"], help="also time the exact distance")
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="N of the growth table")
    parser.add_argument("--throughput-points", type=int, default=100_000)
    parser.add_argument("--throughput-repeats", type=int, default=3)
    parser.add_argument("--chunk", type=int, default=4096, help="rows per call in the throughput measurement")
    parser.add_argument("--json", default=None, help="write the numbers to this file")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if min(args.threads) < 1 or args.repeats < 1 or args.points < 1 or min(args.sizes) < 1:
        parser.error("--threads, --repeats, --points and --sizes must be positive")
    result = benchmark(threads=tuple(args.threads), repeats=args.repeats, points=args.points, hidden=args.hidden,
                       layers=args.layers, dof=args.dof, model=args.model, mesh=args.mesh, sizes=tuple(args.sizes),
                       throughput_points=args.throughput_points, throughput_repeats=args.throughput_repeats,
                       chunk=args.chunk, seed=args.seed)
    print(format_benchmark(result))
    if args.json:
        write_text(args.json, json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
