"""The whole-body control step of every distance model on the same robot states, one torch thread, interleaved.

    python benchmarks/bench_wbc_step.py [--states 200] [--repeats 3] [--json FILE]

States: the configurations of a no-avoidance episode (seed 0), every few steps, so the arms are at the places an
episode visits. Per method, the median over states x repeats of the controller's distance queries (both arms) and
of the whole step (kinematics of 132 points of interest and both hands, queries, potential fields, PID, rescaling),
and their ratio. No simulation is timed.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from redsdf.envs.wbc import WholeBodyEnv
from redsdf.experiments.methods import TABLE_METHODS, WholeBodyControllers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    env = WholeBodyEnv()
    builder = WholeBodyControllers(env.body, env.config.dt)
    methods = [m for m in TABLE_METHODS if m != "none"]
    controllers = {m: builder.controller(m) for m in methods}
    q, targets = env.reset(0)
    walker = builder.controller("none")
    states = []
    for step in range(env.config.steps):
        q = env.step(walker.step(q, targets).qdot).q
        if step % max(1, env.config.steps // args.states) == 0:
            states.append(q.copy())
    times = {m: {"distance_ms": [], "step_ms": []} for m in methods}
    for controller in controllers.values():  # warm up
        for state in states[:5]:
            controller.step(state, targets)
    start = time.perf_counter()
    for _ in range(args.repeats):
        for state in states:
            for method, controller in controllers.items():
                result = controller.step(state, targets)
                if result.reason:
                    raise RuntimeError(f"{method}: {result.reason}")
                times[method]["distance_ms"].append(result.distance_ms)
                times[method]["step_ms"].append(result.step_ms)
    result = {"threads": args.threads, "states": len(states), "repeats": args.repeats,
              "wall_s": time.perf_counter() - start, "methods": {}}
    for method, t in times.items():
        distance, step = np.median(t["distance_ms"]), np.median(t["step_ms"])
        result["methods"][method] = {"distance_ms": float(distance), "step_ms": float(step),
                                     "step_p99_ms": float(np.quantile(t["step_ms"], 0.99)),
                                     "step_over_distance": float(step / distance)}
    print(json.dumps(result, indent=1))
    if args.json:
        from redsdf.atomic import write_text

        write_text(args.json, json.dumps(result, indent=1))
    env.close()


if __name__ == "__main__":
    main()
