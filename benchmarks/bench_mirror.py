"""The TIAGo++ self-collision model seen through the mirror (paper III-B), against exact body + right arm.

    python benchmarks/bench_mirror.py [--model tiago-self] [--configs 200] [--json FILE]

The model learns body + left arm on (torso lift, left arm joints). Body + right arm at the same joint values is
its mirror image through y = 0 up to the asymmetry of the URDF's meshes, so the left arm's points of interest
query MirroredField(model) with the right arm's joints. This evaluates that mirrored field against the exact
distance to body + right arm on held-out configurations, and, in the same bands, the exact mirrored field
(the asymmetry alone) and the unmirrored model against body + left arm.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

import redsdf
from redsdf.evaluation.evaluate import EvalConfig, evaluate_configurations, format_report
from redsdf.geometry.articulated import load_articulated, sample_configurations
from redsdf.model.field import ExactField, MirroredField


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="tiago-self")
    parser.add_argument("--configs", type=int, default=200)
    parser.add_argument("--points", type=int, default=100_000, help="near-band points over all configurations")
    parser.add_argument("--json", help="also write the reports here")
    args = parser.parse_args()
    torch.set_num_threads(1)

    model = redsdf.load(args.model)
    left = load_articulated("tiago-self")
    right = load_articulated("tiago", name="tiago-right", exclude=("arm_left_1_link",),
                             joints=("torso_lift_joint", "arm_right_?_joint"))
    configs, _ = sample_configurations(left, args.configs, seed=[7, 1_000_003])  # unseen by training
    config = EvalConfig(near_points=args.points, mid_points=args.points // 2, far_points=args.points // 2,
                        chamfer_resolution=0)
    reports = {
        "mirrored model vs body + right arm": evaluate_configurations(MirroredField(model), right, configs, config,
                                                                       progress=True),
        "mirrored exact field vs body + right arm": evaluate_configurations(MirroredField(ExactField(left)), right,
                                                                            configs, config, progress=True),
        "model vs body + left arm": evaluate_configurations(model, left, configs, config, progress=True)}
    for name, report in reports.items():
        print(f"## {name}\n\n{format_report(report)}")
    if args.json:
        from redsdf.atomic import write_text

        write_text(args.json, json.dumps(reports, indent=1))


if __name__ == "__main__":
    main()
