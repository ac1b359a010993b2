"""Every distance model the whole-body controller can use, on the same robot states, one torch thread, interleaved.

    python benchmarks/bench_wbc_step.py [--links MODEL] [--episodes 2] [--states 150] [--repeats 3]
        [--presets task cautious] [--voxels 0.005] [--json FILE]

States: the configurations that reaching episodes visit (seeds 0, 1, ...), driven by the exact-distance controller
(``--driver``), so that the arms come as near the body as avoidance lets them, every few steps. On each state every
provider's controller makes one step, in turn (interleaved, so that the machine's load falls on all alike):
- ``single``: the single network d(x, q) (``tiago-self``), the right arm's points on it, the left arm's on its mirror;
- ``per-link``: the per-link model (``--links``), the same way, its networks in one stacked pass;
- ``voxels``: the exact distance cached on a grid per rigid group (``--voxels`` metres), composed the same way;
- ``exact``: the exact mesh distance of each arm's points to body + other arm;
- ``spheres``: the paper's 30 spheres.
Per provider and preset (the preset's kappa is the cutoff beyond which no push is made, and so what a model may skip),
the median, p95 and mean of the controller's distance queries per step (both arms) and of the whole step. For the
per-link model also the candidate (point, network) pairs per point of interest, the stacked pass's padding and the
FLOPs per pair. No simulation is timed.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from redsdf.envs.wbc import WholeBodyEnv
from redsdf.experiments.methods import WholeBodyControllers


def control_states(env: WholeBodyEnv, builder: WholeBodyControllers, driver: str, episodes: int, every: int):
    """(states, targets per state): every ``every``-th configuration of ``episodes`` episodes of ``driver``."""
    states = []
    for seed in range(episodes):
        controller = builder.controller(driver)
        q, targets = env.reset(seed)
        for step in range(env.config.steps):
            q = env.step(controller.step(q, targets).qdot).q
            if step % every == 0:
                states.append((q.copy(), targets))
    return states


def summary(times: list[float]) -> dict:
    t = np.asarray(times)
    return {"median_ms": float(np.median(t)), "p95_ms": float(np.quantile(t, 0.95)), "mean_ms": float(t.mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--links", default="tiago-self-links", help="the per-link model (folder or shipped name)")
    parser.add_argument("--single", default="tiago-self", help="the single network (folder or shipped name)")
    parser.add_argument("--driver", default="exact-cautious", help="the method whose episodes give the states")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--states", type=int, default=150, help="states kept, over all episodes")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--presets", nargs="+", default=["task", "cautious"])
    parser.add_argument("--voxels", type=float, default=0.005, help="voxel spacing, metres (0: leave them out)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    import redsdf
    from redsdf.geometry.articulated import load_articulated
    from redsdf.model.voxels import voxel_link_field

    env = WholeBodyEnv()
    driver = WholeBodyControllers(env.body, env.config.dt)
    every = max(1, env.config.steps * args.episodes // args.states)
    states = control_states(env, driver, args.driver, args.episodes, every)
    env.close()
    models = {"single": args.single, "per-link": args.links}  # loaded per preset: its pass counts its own pairs
    if args.voxels:
        start = time.perf_counter()
        models["voxels"] = voxel_link_field(load_articulated("tiago-self"), spacing=args.voxels)
        voxel_build_s = time.perf_counter() - start
    controllers = {}
    for preset in args.presets:
        for name, model in models.items():
            model = redsdf.load(model) if name == "per-link" else model
            controllers[f"{name}-{preset}"] = WholeBodyControllers(env.body, env.config.dt, model=model).controller(
                f"redsdf-{preset}")
        for distance in ("exact", "spheres"):
            controllers[f"{distance}-{preset}"] = driver.controller(f"{distance}-{preset}")
    for controller in controllers.values():  # warm up
        for q, targets in states[:5]:
            controller.step(q, targets)
    stacks = {name: c.obstacles[0].field._stack for name, c in controllers.items() if name.startswith("per-link")}
    counts = {name: dict(stack.counts) for name, stack in stacks.items()}
    times = {m: {"distance_ms": [], "step_ms": []} for m in controllers}
    start = time.perf_counter()
    for _ in range(args.repeats):
        for q, targets in states:
            for method, controller in controllers.items():
                result = controller.step(q, targets)
                if result.reason:
                    raise RuntimeError(f"{method}: {result.reason}")
                times[method]["distance_ms"].append(result.distance_ms)
                times[method]["step_ms"].append(result.step_ms)
    points = sum(len(p.links) for p in driver.arm_points.values())
    result = {"threads": args.threads, "states": len(states), "repeats": args.repeats, "driver": args.driver,
              "episodes": args.episodes, "points_of_interest": points, "wall_s": time.perf_counter() - start,
              "load_average": os.getloadavg()[0], "torch": torch.__version__, "models": {
                  "single": args.single, "per-link": args.links, "voxels_m": args.voxels}, "methods": {}}
    if args.voxels:
        result["voxel_build_s"] = voxel_build_s
        result["voxel_bytes"] = models["voxels"].metadata["voxels"]["bytes"]
    for method, t in times.items():
        result["methods"][method] = {"distance": summary(t["distance_ms"]), "step": summary(t["step_ms"])}
    for name, stack in stacks.items():
        done = {k: stack.counts[k] - counts[name][k] for k in counts[name]}
        steps = args.repeats * len(states)
        result["methods"][name]["stacked"] = {
            "pairs_per_point": done["pairs"] / (steps * points), "passes_per_step": done["passes"] / steps,
            "padding": 1 - done["pairs"] / max(1, done["rows"]), "networks": stack.count, "width": stack.width,
            "flops_per_pair": stack.flops_per_pair(), "mflop_per_step": done["rows"] * stack.flops_per_pair()
            / steps / 1e6}
    print(json.dumps(result, indent=1))
    print(format_table(result))
    if args.json:
        from redsdf.atomic import write_text

        write_text(args.json, json.dumps(result, indent=1))


def format_table(result: dict) -> str:
    """The distance-query times as a markdown table, each against the exact distance's and the single network's in
    the same run and preset."""
    lines = ["| provider | preset | distance median (ms) | p95 | mean | x exact | x single | step median (ms) |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for method, row in result["methods"].items():
        name, preset = method.rsplit("-", 1)
        d = row["distance"]
        exact = result["methods"][f"exact-{preset}"]["distance"]["median_ms"]
        single = result["methods"][f"single-{preset}"]["distance"]["median_ms"]
        lines.append(f"| {name} | {preset} | {d['median_ms']:.2f} | {d['p95_ms']:.2f} | {d['mean_ms']:.2f} | "
                     f"{d['median_ms'] / exact:.2f} | {d['median_ms'] / single:.2f} | "
                     f"{row['step']['median_ms']:.2f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
