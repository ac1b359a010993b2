"""One control step of TIAGo++ self-collision avoidance: kinematics of the points of interest plus the distance
query, for the ReDSDF self-collision model and for the paper's 30-sphere baseline, on this CPU.

    python benchmarks/bench_control_step.py [--model tiago-self] [--threads 1] [--repeats 300] [--json FILE]

- points of interest: 132 points on the right arm's surface (fixed in their links' frames);
- kinematics: their positions and Jacobians (132, 3, 8) for the torso lift and the right arm, closed form;
- ReDSDF: distance and gradient of those points to body + left arm (FastQuery on the model's network);
- spheres: the paper's 30 spheres (18 on the body, 6 per arm; redsdf.model.spheres), fitted to the meshes by
  k-means and grown to cover their points; signed distance to the nearest of the 24 body and left-arm spheres
  with a unit normal, after the kinematics of the sphere centres;
- growth: both distance queries from 32 to 4096 points.
Medians and 99th percentiles of wall-clock time, torch threads pinned.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
import trimesh

from redsdf.geometry.articulated import load_articulated
import redsdf
from redsdf.model.fast import FastQuery
from redsdf.model.spheres import TIAGO_ARM_LINKS, sphere_distance, tiago_spheres

ARM = tuple(pattern.format(side="right") for pattern in TIAGO_ARM_LINKS)


def _timed(calls: dict, repeats: int) -> dict:
    """Median and 99th percentile (ms) of each call, the calls interleaved so that they share the machine's load."""
    for call in calls.values():
        for _ in range(5):
            call()
    times = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - start)
    return {name: {"median_ms": float(np.median(t) * 1e3), "p99_ms": float(np.quantile(t, 0.99) * 1e3)}
            for name, t in times.items()}


def _surface(body, links, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(count,) link index into body.chain and (count, 3) points in those links' frames, spread by area."""
    names = [n for n in body.link_names if n in links]
    meshes = [body.links[body.link_names.index(n)].as_mesh() for n in names]
    per = np.random.default_rng(seed).multinomial(count, np.array([m.area for m in meshes]) / sum(m.area for m in meshes))
    index = np.concatenate([[body.chain.link_index[n]] * k for n, k in zip(names, per)]).astype(int)
    points = np.concatenate([trimesh.sample.sample_surface(m, k, seed=seed)[0] for m, k in zip(meshes, per)])
    return index, points


def _network(model: str, hidden: int | None):
    """The checkpoint's network, or a random one of the self-collision model's shape (8 joints)."""
    if not hidden:
        return redsdf.load(model).net
    from redsdf.model.redsdf import ReDSDFConfig, ReDSDFNet

    torch.manual_seed(0)
    return ReDSDFNet(ReDSDFConfig(hidden=hidden), dof=8).eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="tiago-self", help="TIAGo self-collision checkpoint (default: shipped)")
    parser.add_argument("--hidden", type=int, help="time a random network of this width instead (5 layers, 8 "
                        "joints, as the paper's at 512)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    tiago = load_articulated("tiago")
    right_joints = ("torso_lift_joint",) + tuple(f"arm_right_{k}_joint" for k in range(1, 8))
    left_joints = ("torso_lift_joint",) + tuple(f"arm_left_{k}_joint" for k in range(1, 8))
    arm_chain = tiago.chain.restricted(list(ARM), right_joints)
    index, local = _surface(tiago, ARM, 132, seed=1)
    arm_index = np.array([arm_chain.link_index[tiago.chain.link_names[k]] for k in index])
    local_t = torch.from_numpy(local)
    rng = np.random.default_rng(2)
    q_right = torch.from_numpy(rng.uniform(arm_chain.lower, arm_chain.upper)[None])
    q_left = torch.from_numpy(rng.uniform(arm_chain.lower, arm_chain.upper).astype(np.float32))

    net = _network(args.model, args.hidden)
    query = FastQuery(net)

    def kinematics():
        return arm_chain.point_jacobian(q_right, arm_index, local_t)

    positions = kinematics()[0].float()

    def redsdf_query():
        return query(positions, q_left)

    def redsdf_step():
        x, jacobian = arm_chain.point_jacobian(q_right, arm_index, local_t)
        return query(x.float(), q_left), jacobian

    # The obstacles of the right arm's points: the 24 spheres on the body and the left arm.
    spheres = tiago_spheres(tiago, arms=("left",))
    radii_t = spheres.radii
    q_full = tiago.default_q.copy()  # the whole robot's q: the left arm's values, the head at rest
    q_full[[tiago.joint_names.index(n) for n in left_joints]] = q_left.double().numpy()

    def sphere_step():
        x, jacobian = arm_chain.point_jacobian(q_right, arm_index, local_t)
        return sphere_distance(x.float(), spheres.world_centres(q_full), radii_t), jacobian

    centres_now = spheres.world_centres(q_full)
    name = f"random {args.hidden} x 5" if args.hidden else args.model
    result = {"threads": args.threads, "points": 132, "model": name, "width": net.config.hidden}
    result.update(_timed({"kinematics": kinematics, "redsdf_query": redsdf_query, "redsdf_step": redsdf_step,
                          "sphere_step": sphere_step,
                          "sphere_query": lambda: sphere_distance(positions, centres_now, radii_t)}, args.repeats))
    result["step_over_query"] = result["redsdf_step"]["median_ms"] / result["redsdf_query"]["median_ms"]
    growth = {}
    for n in (32, 128, 512, 1024, 4096):
        x = torch.from_numpy(rng.uniform(-1, 1, size=(n, 3)).astype(np.float32)) + positions.mean(dim=0)
        repeats = max(20, args.repeats // (n // 32))
        timed = _timed({"redsdf": lambda: query(x, q_left),
                        "spheres": lambda: sphere_distance(x, centres_now, radii_t)}, repeats)
        growth[n] = {f"{name}_ms": t["median_ms"] for name, t in timed.items()}
    result["growth"] = growth
    print(json.dumps(result, indent=1))
    if args.json:
        from redsdf.atomic import write_text

        write_text(args.json, json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
