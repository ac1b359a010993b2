"""Points of interest: points fixed to a robot's links where the controller asks for distances (paper III-B),
and their positions and Jacobians for one configuration per control step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from redsdf.geometry.articulated import ArticulatedBody
from redsdf.geometry.kinematics import Chain
from redsdf.geometry.urdf import match_names


@dataclass(frozen=True)
class PointsOfInterest:
    """Points fixed to named links: ``links`` (P,) the link of each point, ``points`` (P, 3) metres in that
    link's frame."""

    links: tuple[str, ...]
    points: np.ndarray

    def __post_init__(self) -> None:
        if np.shape(self.points) != (len(self.links), 3):
            raise ValueError(f"points must have shape ({len(self.links)}, 3), one per link name, got "
                             f"{np.shape(self.points)}")

    def __len__(self) -> int:
        return len(self.links)


def on_links(body: ArticulatedBody, patterns: tuple[str, ...], count: int, seed: int = 0) -> PointsOfInterest:
    """``count`` points spread evenly over the surfaces of the links matching ``patterns``: a dense seeded sample
    of their surfaces thinned by farthest-point sampling, so no part of an arm is left without a point.

    Args:
        body: the robot; link names and meshes come from it.
        patterns: link names or shell patterns (``arm_right_[3-7]_link``).
        count: number of points.
    """
    names = match_names(patterns, list(body.link_names), "link")
    meshes = [body.links[body.link_names.index(n)].as_mesh() for n in names]
    dense = max(40 * count, 2000)
    areas = np.array([m.area for m in meshes])
    per_link = np.maximum(1, np.round(dense * areas / areas.sum())).astype(int)
    points, owner = [], []
    for k, (mesh, n) in enumerate(zip(meshes, per_link)):
        sample, _ = trimesh.sample.sample_surface(mesh, int(n), seed=seed + k)
        points.append(sample)
        owner.append(np.full(len(sample), k))
    local, owner = np.concatenate(points), np.concatenate(owner)
    poses = body.link_poses(body.default_q)[0]  # spacing is measured with the links posed, in one frame
    index = [body.link_names.index(n) for n in names]
    world = np.einsum("pij,pj->pi", poses[index][owner][:, :3, :3], local) + poses[index][owner][:, :3, 3]
    chosen = _farthest_points(world, count, seed)
    return PointsOfInterest(tuple(names[k] for k in owner[chosen]), local[chosen])


def _farthest_points(points: np.ndarray, count: int, seed: int) -> np.ndarray:
    """Indices of ``count`` of points (N, 3), each the farthest from those chosen before it."""
    if count >= len(points):
        return np.arange(len(points))
    chosen = [int(np.random.default_rng(seed).integers(len(points)))]
    nearest = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(count - 1):
        chosen.append(int(nearest.argmax()))
        nearest = np.minimum(nearest, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return np.array(chosen)


class PointKinematics:
    """Positions and Jacobians of named groups of points, all in one batched call per configuration.

    Args:
        chain: the robot's chain; it is restricted here to the links the points sit on, with q in
            ``joint_names`` order.
        joint_names: the controlled joints (q), radians or metres.
        groups: name -> PointsOfInterest.
        held: values of joints outside q, radians or metres (default: the chain's, zero).
    """

    def __init__(self, chain: Chain, joint_names: tuple[str, ...], groups: dict[str, PointsOfInterest],
                 held: dict[str, float] | None = None):
        if held:  # joints outside q that the robot holds at other values than zero (a tucked arm)
            chain = Chain(list(chain.joints.values()), chain.joint_names, {**chain.fixed_values, **held})
        links = {link for group in groups.values() for link in group.links}
        links |= {chain.joints[n].child for n in joint_names}  # every joint of q stays, even if it moves no point
        self.chain = chain.restricted(sorted(links), tuple(joint_names))
        self.joint_names = self.chain.joint_names
        self._links = np.concatenate([[self.chain.link_index[n] for n in g.links] for g in groups.values()]).astype(int)
        self._points = torch.from_numpy(np.concatenate([g.points for g in groups.values()]).astype(np.float64))
        ends = np.cumsum([len(g) for g in groups.values()])
        self._slices = {name: slice(end - len(g), end) for (name, g), end in zip(groups.items(), ends)}

    def __call__(self, q: np.ndarray) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """Per group, positions (P, 3) metres in the robot's base frame and Jacobians (P, 3, dof), float64, for
        q (dof,) in ``joint_names`` order."""
        q_t = torch.from_numpy(np.asarray(q, dtype=np.float64).reshape(1, -1))
        positions, jacobians = self.chain.point_jacobian(q_t, self._links, self._points)
        return {name: (positions[part], jacobians[part]) for name, part in self._slices.items()}
