"""The 30-sphere TIAGo++ baseline: how well each layout covers the links it stands for, and its radii.

    python benchmarks/sphere_fit.py [--configurations 20]

For the fitted layout (the default of the spheres methods) and the authors' (field notes), per group: the fraction
of the links' surface inside a sphere and how far the rest lies outside (p95, max), at the whole-body task's start
and over random configurations (spheres are fixed to links, so the random ones agree), the radii, and the nearest
gap between groups that avoid each other at the start. Prints a markdown table.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from redsdf.envs.wbc import WholeBodyEnv
from redsdf.model.spheres import LAYOUTS, TIAGO_ARM_LINKS, TIAGO_BODY_LINKS, coverage, tiago_sphere_groups


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configurations", type=int, default=20)
    args = parser.parse_args()
    env = WholeBodyEnv()
    body, start = env.body, env.start_body_q
    env.close()
    rng = np.random.default_rng(0)
    random_q = rng.uniform(body.chain.lower, body.chain.upper, size=(args.configurations, len(body.joint_names)))
    print("| layout | group | spheres | radii (cm) | inside at the start | outside p95 / max (mm) | inside, random "
          "configurations (mean) | nearest gap to what it avoids at the start (cm) |")
    print("|---|---|---:|---|---:|---:|---:|---:|")
    for layout in LAYOUTS:
        groups = tiago_sphere_groups(body, layout=layout, start=start)
        for name, group in groups.items():
            links = TIAGO_BODY_LINKS if name == "body" else tuple(n.format(side=name) for n in TIAGO_ARM_LINKS)
            at_start = coverage(group, body, links, start)
            anywhere = np.mean([coverage(group, body, links, q)["inside"] for q in random_q])
            others = [g for other, g in groups.items() if other != name and (name == "body") != (other == "body")
                      or {name, other} == {"left", "right"}]
            gaps = [float((torch.cdist(group.world_centres(start).double(), o.world_centres(start).double())
                           - group.radii.double()[:, None] - o.radii.double()[None]).min()) for o in others]
            radii = ", ".join(f"{100 * r:.1f}" for r in group.radii.tolist())
            print(f"| {layout} | {name} | {len(group.radii)} | {radii} | {100 * at_start['inside']:.1f} % | "
                  f"{1000 * at_start['outside_p95_m']:.1f} / {1000 * at_start['outside_max_m']:.1f} | "
                  f"{100 * anywhere:.1f} % | {100 * min(gaps):.1f} |")


if __name__ == "__main__":
    main()
