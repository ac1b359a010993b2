"""One control step of TIAGo++ self-collision avoidance: kinematics of the points of interest plus the distance
query, for the ReDSDF self-collision model and for the paper's 30-sphere baseline, on this CPU.

    python benchmarks/bench_control_step.py [--model tiago-self] [--threads 1] [--repeats 300] [--json FILE]

- points of interest: 132 points on the right arm's surface (fixed in their links' frames);
- kinematics: their positions and Jacobians (132, 3, 8) for the torso lift and the right arm, closed form;
- ReDSDF: distance and gradient of those points to body + left arm (FastQuery on the model's network);
- spheres: the paper's 30 spheres (18 on the body, 6 per arm), fitted here to the meshes by k-means and grown to
  cover their points; signed distance to the nearest of the 24 body and left-arm spheres with a unit normal,
  after the kinematics of the sphere centres;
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

ARM = ("arm_right_2_link", "arm_right_3_link", "arm_right_4_link", "arm_right_5_link", "arm_right_6_link",
       "hand_right_palm_link")
LEFT_ARM = tuple(n.replace("right", "left") for n in ARM)
BODY = ("base_link", "torso_fixed_link", "torso_lift_link", "head_2_link")


def _timed(call, repeats: int) -> dict:
    for _ in range(5):
        call()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return {"median_ms": float(np.median(times) * 1e3), "p99_ms": float(np.quantile(times, 0.99) * 1e3)}


def _surface(body, links, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(count,) link index into body.chain and (count, 3) points in those links' frames, spread by area."""
    names = [n for n in body.link_names if n in links]
    meshes = [body.links[body.link_names.index(n)].as_mesh() for n in names]
    per = np.random.default_rng(seed).multinomial(count, np.array([m.area for m in meshes]) / sum(m.area for m in meshes))
    index = np.concatenate([[body.chain.link_index[n]] * k for n, k in zip(names, per)]).astype(int)
    points = np.concatenate([trimesh.sample.sample_surface(m, k, seed=seed)[0] for m, k in zip(meshes, per)])
    return index, points


def _spheres(body, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """30 spheres: 18 over the body links by k-means, one on each of six links per arm; each grown to cover the
    surface points it was fitted to. Returns link index (30,), centre in the link frame (30, 3), radius (30,)."""
    from scipy.cluster.vq import kmeans2

    links, centres, radii = [], [], []
    index, local = _surface(body, BODY, 6000, seed)
    poses = body.chain.forward(torch.from_numpy(body.default_q[None]))[0].numpy()
    world = np.einsum("nij,nj->ni", poses[index, :3, :3], local) + poses[index, :3, 3]
    _, label = kmeans2(world, 18, seed=seed, minit="++")
    for k in range(18):
        member = label == k
        link = np.bincount(index[member]).argmax()  # the link most of its points are on
        own = member & (index == link)
        centre_world = world[member].mean(axis=0)
        to_link = np.linalg.inv(poses[link])
        links.append(link)
        centres.append(to_link[:3, :3] @ centre_world + to_link[:3, 3])
        radii.append(np.linalg.norm(world[own] - centre_world, axis=1).max())
    for name in ARM + LEFT_ARM:
        mesh = body.links[body.link_names.index(name)].as_mesh()
        centre = mesh.bounding_box.centroid
        links.append(body.chain.link_index[name])
        centres.append(centre)
        radii.append(np.linalg.norm(mesh.vertices - centre, axis=1).max())
    return np.array(links), np.array(centres), np.array(radii)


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

    sphere_links, sphere_local, sphere_radii = _spheres(tiago)
    obstacle = ~np.isin(np.array(tiago.chain.link_names)[sphere_links], ARM)  # body and left-arm spheres
    sphere_chain = tiago.chain.restricted(list({tiago.chain.link_names[k] for k in sphere_links[obstacle]}),
                                          left_joints)
    sphere_index = np.array([sphere_chain.link_index[tiago.chain.link_names[k]] for k in sphere_links[obstacle]])
    sphere_local_t = torch.from_numpy(sphere_local[obstacle])
    radii_t = torch.from_numpy(sphere_radii[obstacle]).float()
    q_left64 = q_left.double()[None]

    def sphere_distance(x, centres):
        gap = x[:, None, :] - centres[None, :, :]  # (N, S, 3)
        norm = torch.linalg.vector_norm(gap, dim=2)
        signed = norm - radii_t  # negative inside a sphere: the sign is kept, unlike the authors' |d|
        best, which = signed.min(dim=1)
        normal = gap[torch.arange(len(x)), which] / norm[torch.arange(len(x)), which].clamp_min(1e-9).unsqueeze(1)
        return best, normal

    def sphere_step():
        x, jacobian = arm_chain.point_jacobian(q_right, arm_index, local_t)
        centres, _ = sphere_chain.point_jacobian(q_left64, sphere_index, sphere_local_t)
        return sphere_distance(x.float(), centres.float()), jacobian

    centres_now = sphere_chain.point_jacobian(q_left64, sphere_index, sphere_local_t)[0].float()
    result = {"threads": args.threads, "points": 132, "model": f"random {args.hidden} x 5" if args.hidden else args.model, "width": net.config.hidden,
              "kinematics": _timed(kinematics, args.repeats), "redsdf_query": _timed(redsdf_query, args.repeats),
              "redsdf_step": _timed(redsdf_step, args.repeats), "sphere_step": _timed(sphere_step, args.repeats),
              "sphere_query": _timed(lambda: sphere_distance(positions, centres_now), args.repeats)}
    result["step_over_query"] = result["redsdf_step"]["median_ms"] / result["redsdf_query"]["median_ms"]
    growth = {}
    for n in (32, 128, 512, 1024, 4096):
        x = torch.from_numpy(rng.uniform(-1, 1, size=(n, 3)).astype(np.float32)) + positions.mean(dim=0)
        repeats = max(20, args.repeats // (n // 32))
        growth[n] = {"redsdf_ms": _timed(lambda: query(x, q_left), repeats)["median_ms"],
                     "spheres_ms": _timed(lambda: sphere_distance(x, centres_now), repeats)["median_ms"]}
    result["growth"] = growth
    print(json.dumps(result, indent=1))
    if args.json:
        from redsdf.atomic import write_text

        write_text(args.json, json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
