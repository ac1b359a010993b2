"""The sphere-based baseline of the paper (IV-B, Table I): a body approximated by spheres fixed to its links.

The authors' version returned |distance| (the sign lost in penetration) and non-unit normals; this one is signed
(negative inside a sphere) and its gradients are unit vectors.
"""

from __future__ import annotations

import numpy as np
import torch

from redsdf.model.field import Field

# The paper's TIAGo++ model: 30 spheres, 18 on the body, 6 on each arm (IV-B). Per group, (links pooled, sphere
# count, the authors' radii in metres): the authors' layout from their code (field notes), whose centres are not
# given there (placed here at k-means centres of each link's surface); the fitted layout keeps the links and counts
# but fits centres and radii to cover the surface tightly (``fit_covering_spheres``). Arm link 2 sits on the
# shoulder and has no sphere in either, as in the authors'.
TIAGO_BODY = ((("torso_fixed_link",), 2, (0.14, 0.14)),
              (("torso_lift_link",), 12, (0.15, 0.15, 0.08) + (0.06,) * 9),
              (("head_2_link",), 3, (0.09, 0.08, 0.08)),
              (("base_link",), 1, (0.30,)))
TIAGO_ARM = ((("arm_{side}_3_link",), 1, (0.06,)), (("arm_{side}_4_link",), 1, (0.08,)),
             (("arm_{side}_5_link",), 1, (0.07,)), (("arm_{side}_6_link",), 1, (0.06,)),
             (("hand_{side}_palm_link", "wrist_{side}_ft_link", "wrist_{side}_ft_tool_link"), 2, (0.06, 0.05)))
TIAGO_BODY_LINKS = tuple(link for links, _, _ in TIAGO_BODY for link in links)
TIAGO_ARM_LINKS = tuple(link for links, _, _ in TIAGO_ARM for link in links)
LAYOUTS = ("fitted", "authors")
SURFACE_DENSITY = 10000  # surface points per m^2 a fit covers (one per square centimetre)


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

    @property
    def part_names(self) -> tuple[str, ...]:
        """Each sphere's link (``parts``: one part per sphere)."""
        return tuple(self.sphere_links)

    def _query(self, x: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if len(x) == 0:
            return torch.zeros(0), torch.zeros(0, 3)
        return sphere_distance(x, self.world_centres(q[0].double().numpy()), self.radii)

    def _query_parts(self, x: torch.Tensor, q: torch.Tensor, cutoff: float) -> tuple[torch.Tensor, torch.Tensor]:
        if len(x) == 0:
            return torch.zeros(len(self.radii), 0), torch.zeros(len(self.radii), 0, 3)
        gap = x[None, :, :] - self.world_centres(q[0].double().numpy())[:, None, :]  # (S, N, 3)
        norm = torch.linalg.vector_norm(gap, dim=2)
        return norm - self.radii[:, None], gap / norm.clamp_min(1e-9).unsqueeze(2)


def sphere_distance(x: torch.Tensor, centres: torch.Tensor, radii: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Signed distance (N,) metres of points x (N, 3) to the union of spheres (S, 3), (S,), and unit normals
    (N, 3) away from the nearest sphere's centre."""
    gap = x[:, None, :] - centres[None, :, :]  # (N, S, 3)
    norm = torch.linalg.vector_norm(gap, dim=2)
    distance, nearest = (norm - radii).min(dim=1)
    rows = torch.arange(len(x))
    normal = gap[rows, nearest] / norm[rows, nearest].clamp_min(1e-9).unsqueeze(1)
    return distance, normal


def minimax_spheres(points: np.ndarray, count: int, seed: int = 0, rounds: int = 10
                    ) -> tuple[np.ndarray, np.ndarray]:
    """``count`` spheres that together hold every point of ``points`` (P, 3), the largest radius made small: k-means
    centres to start, then rounds of assigning each point to its nearest centre and moving each centre to the
    middle of its smallest enclosing ball (Badoiu-Clarkson). Returns centres (count, 3) and radii (count,), the
    radius of each the distance to its farthest assigned point."""
    from scipy.cluster.vq import kmeans2

    points = np.asarray(points, dtype=np.float64)
    centres = points.mean(axis=0, keepdims=True) if count == 1 else kmeans2(points, count, seed=seed,
                                                                             minit="++")[0]
    for _ in range(rounds):
        label = np.linalg.norm(points[:, None] - centres[None], axis=2).argmin(axis=1)
        centres = np.stack([_enclosing_centre(points[label == k]) if (label == k).any() else centres[k]
                            for k in range(count)])
    label = np.linalg.norm(points[:, None] - centres[None], axis=2).argmin(axis=1)
    radii = np.array([np.linalg.norm(points[label == k] - centres[k], axis=1).max() if (label == k).any() else 0.0
                      for k in range(count)])
    return centres, radii


def _enclosing_centre(points: np.ndarray, iterations: int = 100) -> np.ndarray:
    """(3,) the centre of a near-smallest ball around points (P, 3): step towards the farthest point by 1 / (i + 1)
    (Badoiu and Clarkson's core-set iteration, within 1 / sqrt(iterations) of the optimum radius)."""
    centre = points.mean(axis=0)
    for i in range(1, iterations + 1):
        farthest = points[np.linalg.norm(points - centre, axis=1).argmax()]
        centre = centre + (farthest - centre) / (i + 1)
    return centre


def _surface(body, links: tuple[str, ...], q: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Surface points (P, 3) of ``links`` posed at q, in the base frame, by area, and the link index of each."""
    from redsdf.data.surface import sample_dense

    poses = body.link_poses(q)[0]
    world, owner = [], []
    for name in links:
        k = body.link_names.index(name)
        part = body.links[k]
        local, _ = sample_dense(part, max(50, int(part.as_mesh().area * SURFACE_DENSITY)), seed=seed)
        world.append(local @ poses[k, :3, :3].T + poses[k, :3, 3])
        owner.append(np.full(len(local), k))
    return np.concatenate(world), np.concatenate(owner)


def _fix_to_link(body, q, link: str, centres: np.ndarray) -> np.ndarray:
    """Centres (S, 3) in the base frame at q, expressed in ``link``'s frame."""
    to_link = np.linalg.inv(body.link_poses(q)[0, body.link_names.index(link)])
    return centres @ to_link[:3, :3].T + to_link[:3, 3]


def fit_covering_spheres(body, groups, q: np.ndarray, layout: str = "fitted", seed: int = 0
                         ) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Spheres fixed to links, per group of ``groups`` ((links pooled, count, the authors' radii), as
    ``TIAGO_BODY``) on the surface of its links posed at q (body's dof,): ``fitted``, ``minimax_spheres`` of the
    surface (every sampled point inside a sphere, the largest radius small); ``authors``, k-means centres with the
    authors' radii, the largest radius to the largest cluster. Each sphere is fixed to its group's first link.

    Returns link names (S,), centres (S, 3) in those links' frames and radii (S,), metres.
    """
    from scipy.cluster.vq import kmeans2

    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, got '{layout}'")
    names, centres, radii = [], [], []
    for links, count, authors in groups:
        points, _ = _surface(body, links, q, seed)
        if layout == "fitted":
            centre, radius = minimax_spheres(points, count, seed=seed)
        else:
            centre, label = (points.mean(axis=0, keepdims=True), np.zeros(len(points), int)) if count == 1 else \
                kmeans2(points, count, seed=seed, minit="++")
            by_size = np.argsort(-np.bincount(label, minlength=count))
            radius = np.empty(count)
            radius[by_size] = sorted(authors, reverse=True)
        names += [links[0]] * count
        centres.append(_fix_to_link(body, q, links[0], centre))
        radii.append(radius)
    return names, np.concatenate(centres), np.concatenate(radii)


def separate_at(fields: dict[str, "SphereField"], pairs: list[tuple[str, str]], q: np.ndarray,
                gap: float = 0.0) -> dict[str, int]:
    """Shrink spheres of groups that must keep apart (``pairs`` of names of ``fields``) until no two of a pair
    come nearer than ``gap`` metres at q (the body's dof,): each overlap taken half from each sphere, repeated until
    none is left. Changes the fields' radii in place; returns how many spheres of each group shrank."""
    shrunk = {name: set() for name in fields}
    for _ in range(50):
        worst = 0.0
        for a, b in pairs:
            ca, cb = fields[a].world_centres(q).double(), fields[b].world_centres(q).double()
            ra, rb = fields[a].radii.double(), fields[b].radii.double()
            overlap = ra[:, None] + rb[None, :] + gap - torch.cdist(ca, cb)  # (Sa, Sb), metres
            i, j = torch.nonzero(overlap > 1e-6, as_tuple=True)
            for i_, j_ in zip(i.tolist(), j.tolist()):
                cut = float(overlap[i_, j_]) / 2 + 1e-6
                fields[a].radii[i_] = max(float(fields[a].radii[i_]) - cut, 0.0)
                fields[b].radii[j_] = max(float(fields[b].radii[j_]) - cut, 0.0)
                shrunk[a].add(i_)
                shrunk[b].add(j_)
            worst = max(worst, float(overlap.max()))
        if worst <= 1e-6:
            break
    return {name: len(found) for name, found in shrunk.items()}


def coverage(field: "SphereField", body, links: tuple[str, ...], q: np.ndarray, seed: int = 1) -> dict:
    """How well ``field`` covers the surface of ``links`` at q (the body's dof,): the fraction of surface points
    (by area) inside a sphere, and how far the others lie outside, p95 and max in metres."""
    points, _ = _surface(body, links, q, seed)
    distance, _ = field.distance(points, q)
    outside = np.clip(np.asarray(distance), 0, None)
    return {"inside": float(np.mean(outside == 0)), "outside_p95_m": float(np.quantile(outside, 0.95)),
            "outside_max_m": float(outside.max())}


def tiago_sphere_groups(body, arms: tuple[str, ...] = ("left", "right"), layout: str = "fitted",
                        start: np.ndarray | None = None) -> dict[str, SphereField]:
    """The paper's 30-sphere TIAGo++ model on ``body`` (the ``tiago`` preset) in its three groups (IV-B):
    ``body`` with 18 spheres, and one group of 6 per arm, fitted (``fit_covering_spheres``) at ``start`` (the
    body's dof,; default its reference pose), where then no sphere of an arm overlaps the body's or the other
    arm's (``separate_at``): at the start pose nothing pushes that the meshes do not cause."""
    q = body.default_q if start is None else np.asarray(start, dtype=np.float64)
    groups = {"body": SphereField(body, *fit_covering_spheres(body, TIAGO_BODY, q, layout))}
    for side in arms:
        arm = tuple((tuple(n.format(side=side) for n in links), count, radii) for links, count, radii in TIAGO_ARM)
        groups[side] = SphereField(body, *fit_covering_spheres(body, arm, q, layout))
    if layout == "fitted":  # the authors' layout is kept as they had it, overlaps and all
        pairs = [(side, "body") for side in arms] + ([("left", "right")] if len(arms) == 2 else [])
        separate_at(groups, pairs, q)
    return groups


def tiago_spheres(body, arms: tuple[str, ...] = ("left", "right"), layout: str = "fitted",
                  start: np.ndarray | None = None) -> SphereField:
    """The 30 spheres of ``tiago_sphere_groups`` as one field: the distance to the nearest of them."""
    groups = tiago_sphere_groups(body, arms, layout, start).values()
    links = [link for group in groups for link in group.sphere_links]
    return SphereField(body, links, np.concatenate([g.centres.numpy() for g in groups]),
                       np.concatenate([g.radii.numpy() for g in groups]))
