"""Where the self-collision model is wrong for control: its error at the right arm's points of interest, grouped by
the link of body + left arm that is truly nearest, over random configurations of both arms.

    python benchmarks/bench_wbc_field_error.py [--model tiago-self] [--configs 300] [--json FILE]

For each configuration (torso and both arms uniform within their limits) the 66 points of interest of the right
arm (the controller's) are queried against the exact distance to body + left arm and against the model at the
left arm's joints; points truly within 15 cm are kept. Reported per nearest link: points, median and 90th
percentile of learned minus exact distance (positive: the model says farther than it is, the dangerous side).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

import redsdf
from redsdf.control.poi import PointKinematics
from redsdf.envs.wbc import JOINTS
from redsdf.experiments.methods import WholeBodyControllers
from redsdf.geometry.articulated import load_articulated


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="tiago-self")
    parser.add_argument("--configs", type=int, default=300)
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    tiago, rest = load_articulated("tiago"), load_articulated("tiago-self")
    model = redsdf.load(args.model)
    points = WholeBodyControllers(tiago, 1 / 60).arm_points
    kinematics = PointKinematics(tiago.chain, JOINTS, {"right_arm": points["right_arm"]})
    lower, upper = kinematics.chain.lower, kinematics.chain.upper
    rng = np.random.default_rng(2024)
    left = [JOINTS.index(n) for n in rest.joint_names]
    errors: dict[str, list[float]] = {}
    for q in rng.uniform(lower, upper, size=(args.configs, len(JOINTS))):
        x = kinematics(q)["right_arm"][0].numpy()
        poses = rest.link_poses(q[left])[0]
        exact, _, link = rest.exact.query(x, poses, np.arange(len(rest.link_names)))
        learned, _ = model.distance(x.astype(np.float32), q[left].astype(np.float32))
        for k in np.flatnonzero(exact < 0.15):
            errors.setdefault(rest.link_names[link[k]], []).append(float(learned[k] - exact[k]))
    table = {name: {"points": len(e), "median_mm": float(np.median(e) * 1e3),
                    "p90_mm": float(np.quantile(e, 0.9) * 1e3), "mean_abs_mm": float(np.mean(np.abs(e)) * 1e3)}
             for name, e in sorted(errors.items(), key=lambda item: -len(item[1]))}
    print("| nearest link | points | learned - exact, median (mm) | p90 (mm) | mean abs (mm) |")
    print("|---|---:|---:|---:|---:|")
    for name, row in table.items():
        print(f"| {name} | {row['points']} | {row['median_mm']:.1f} | {row['p90_mm']:.1f} | {row['mean_abs_mm']:.1f} |")
    if args.json:
        from redsdf.atomic import write_text

        write_text(args.json, json.dumps({"model": args.model, "configs": args.configs, "links": table}, indent=1))


if __name__ == "__main__":
    main()
