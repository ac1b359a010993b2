"""The sphere-based baseline of the paper (IV-B, Table I): a body approximated by spheres fixed to its links.

The authors' version returned |distance| (the sign lost in penetration) and non-unit normals; this one is signed
(negative inside a sphere) and its gradients are unit vectors.
"""

from __future__ import annotations

import numpy as np
import torch

from redsdf.model.field import Field

# The paper's TIAGo++ model: 30 spheres, 18 on the body, 6 on each arm (IV-B).
TIAGO_BODY_LINKS = ("base_link", "torso_fixed_link", "torso_lift_link", "head_2_link")
TIAGO_ARM_LINKS = ("arm_{side}_2_link", "arm_{side}_3_link", "arm_{side}_4_link", "arm_{side}_5_link",
                   "arm_{side}_6_link", "hand_{side}_palm_link")


class SphereField(Field):
    """Signed distance to the nearest of spheres fixed to the links of an articulated body.

    Args:
        body: the ArticulatedBody whose chain moves the spheres; q is in its joint order.
        links: (S,) names of the link each sphere is fixed to.
        centres: (S, 3) sphere centres in their links' frames, metres.
        radii: (S,) radii, metres.
    """

    def __init__(self, body, links: list[str], centres: np.ndarray, radii: np.ndarray):
        self.body_name = f"{body.name} spheres"
        self.joint_names = body.joint_names
        self.joint_limits = body.limits
        self.chain = body.chain.restricted(sorted(set(links)))  # only the joints that move some sphere
        self._columns = [body.joint_names.index(n) for n in self.chain.joint_names]
        self.sphere_links = list(links)
        self.links = np.array([self.chain.link_index[n] for n in links])
        self.centres = torch.as_tensor(np.asarray(centres), dtype=torch.float64)
        self.radii = torch.as_tensor(np.asarray(radii), dtype=torch.float32)
        self.base = torch.as_tensor(body.base, dtype=torch.float64)

    def world_centres(self, q) -> torch.Tensor:
        """(S, 3) float32 sphere centres in the base frame for one configuration q (dof,) of the body."""
        q = torch.as_tensor(np.asarray(q, dtype=np.float64).reshape(-1)[self._columns]).reshape(1, -1)
        poses = self.base @ self.chain.forward(q)[0, self.links]  # (S, 4, 4); no Jacobians: obstacles only
        return ((poses[:, :3, :3] @ self.centres.unsqueeze(-1)).squeeze(-1) + poses[:, :3, 3]).float()

    def _query(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if len(x) == 0:
            return torch.zeros(0), torch.zeros(0, 3)
        return sphere_distance(x, self.world_centres(q[0].double().numpy()), self.radii)


def sphere_distance(x: torch.Tensor, centres: torch.Tensor, radii: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Signed distance (N,) metres of points x (N, 3) to the union of spheres (S, 3), (S,), and unit normals
    (N, 3) away from the nearest sphere's centre."""
    gap = x[:, None, :] - centres[None, :, :]  # (N, S, 3)
    norm = torch.linalg.vector_norm(gap, dim=2)
    distance, nearest = (norm - radii).min(dim=1)
    rows = torch.arange(len(x))
    normal = gap[rows, nearest] / norm[rows, nearest].clamp_min(1e-9).unsqueeze(1)
    return distance, normal


def fit_spheres(body, links: tuple[str, ...], count: int, seed: int = 0, points: int = 6000
                ) -> tuple[list[str], np.ndarray, np.ndarray]:
    """``count`` spheres covering the surface of ``links`` in the reference pose: k-means centres of surface
    points, each sphere fixed to the link most of its points lie on and grown to hold those points.

    Returns link names (count,), centres (count, 3) in the links' frames and radii (count,), metres.
    """
    from scipy.cluster.vq import kmeans2

    from redsdf.data.surface import sample_dense

    names = [n for n in body.link_names if n in links]
    poses = body.link_poses(body.default_q)[0]
    world, owner = [], []
    for name in names:
        k = body.link_names.index(name)
        part = body.links[k]
        local, _ = sample_dense(part, max(50, points // len(names)), seed=seed)
        world.append(local @ poses[k, :3, :3].T + poses[k, :3, 3])
        owner.append(np.full(len(local), k))
    world, owner = np.concatenate(world), np.concatenate(owner)
    _, label = kmeans2(world, count, seed=seed, minit="++")
    sphere_links, centres, radii = [], [], []
    for cluster in range(count):
        member = label == cluster
        if not member.any():
            continue
        centre = world[member].mean(axis=0)
        link = int(np.bincount(owner[member]).argmax())
        to_link = np.linalg.inv(poses[link])
        sphere_links.append(body.link_names[link])
        centres.append(to_link[:3, :3] @ centre + to_link[:3, 3])
        radii.append(float(np.linalg.norm(world[member] - centre, axis=1).max()))
    return sphere_links, np.array(centres), np.array(radii)


def tiago_sphere_groups(body, arms: tuple[str, ...] = ("left", "right")) -> dict[str, SphereField]:
    """The paper's 30-sphere TIAGo++ model on ``body`` (the ``tiago`` preset) in its three groups (IV-B):
    ``body`` with 18 spheres, and one group of 6 per arm (one per link from the second arm link to the palm)."""
    groups = {"body": fit_spheres(body, TIAGO_BODY_LINKS, 18)}
    for side in arms:
        fitted = [fit_spheres(body, (pattern.format(side=side),), 1) for pattern in TIAGO_ARM_LINKS]
        groups[side] = (sum((f[0] for f in fitted), []), np.concatenate([f[1] for f in fitted]),
                        np.concatenate([f[2] for f in fitted]))
    return {name: SphereField(body, *group) for name, group in groups.items()}


def tiago_spheres(body, arms: tuple[str, ...] = ("left", "right")) -> SphereField:
    """The 30 spheres of ``tiago_sphere_groups`` as one field: the distance to the nearest of them."""
    groups = tiago_sphere_groups(body, arms).values()
    links = [link for group in groups for link in group.sphere_links]
    return SphereField(body, links, np.concatenate([g.centres.numpy() for g in groups]),
                       np.concatenate([g.radii.numpy() for g in groups]))
