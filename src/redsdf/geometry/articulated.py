"""Articulated bodies: link meshes moved by a kinematic chain, their exact distance, self-collision, and
configuration sampling.

Near 500 lines because a body's building (presets, hulls, rigid groups, scaling) and its posed exact distance
share one cached set of link meshes; the chain's own mathematics lives in ``geometry.kinematics``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import torch
import trimesh

from redsdf.errors import InputError
from redsdf.geometry.bodies import Body, Reach, fingerprint_grid
from redsdf.geometry.exact import ExactDistance
from redsdf.geometry.kinematics import MOVABLE, Chain
from redsdf.geometry.urdf import BodySpec, match_names, parse_urdf, resolve_urdf, spec_for
from redsdf.validation import check_points

# Self-collision: a link counts as penetrating another when some of its surface points lie deeper than this
# inside it. Meshes of neighbouring links often overlap by a fraction of a millimetre at their joints.
COLLISION_DEPTH = 0.002  # metres
_COLLISION_POINTS_PER_M2 = 4000  # surface points per square metre of each link tested against the others


@dataclass(frozen=True)
class RigidGroup:
    """Links that no value of q moves relative to each other, as one static body in the frame of ``frame``."""

    frame: str  # a link of the chain: the group's geometry is fixed in its frame
    links: tuple[str, ...]  # the links with geometry in the group
    body: Body  # their meshes in ``frame``'s frame, metres


class ArticulatedBody(Reach):
    """A robot or a human as link meshes on a kinematic chain; q holds the values of ``joint_names``.

    Built from a BodySpec: the URDF's links minus the excluded subtrees, with the subtrees in
    ``hull_below`` replaced by one convex hull fixed to their root link.
    """

    def __init__(self, spec: BodySpec):
        self.spec = spec
        parsed = parse_urdf(resolve_urdf(spec.urdf))
        self._joint_above = {j.child: j for j in parsed.joints}  # every URDF joint by its child link, for frames
        # fixed below the chain (``frame_offset``): parsing the URDF again costs a second per call
        full = Chain(parsed.joints, ())
        removed = set()
        for link in match_names(spec.exclude, full.link_names, "link"):
            removed.update(full.subtree(link))
        geometry = {k: list(v) for k, v in parsed.geometry.items()}
        default_poses = full.forward(torch.zeros(1, 0, dtype=torch.float64))[0].numpy()
        self.hulls: dict[str, int] = {}  # hull link: number of links folded into its hull
        self.hull_meshes: dict[str, trimesh.Trimesh] = {}  # hull link: the hull, in the link's frame
        for link in match_names(spec.hull_below, full.link_names, "link"):
            if link in removed:
                continue
            below = [b for b in full.subtree(link)[1:] if b in geometry]
            removed.update(full.subtree(link)[1:])
            if below:
                self.hull_meshes[link] = _hull(link, below, geometry, full, default_poses)
                geometry.setdefault(link, []).append(self.hull_meshes[link])
                self.hulls[link] = len(below)
        self.link_names = tuple(n for n in full.link_names if n in geometry and n not in removed)
        if not self.link_names:
            raise InputError(f"no link with geometry is left of {spec.urdf} after excluding {', '.join(spec.exclude)}")
        self.chain = full.restricted(list(self.link_names), self._configuration(spec, full))
        # A person of another size: each link scaled about its own frame, the joints' offsets with their parents
        frames = sorted({self.chain.rigid_frame(n) for n in self.link_names}, key=self.chain.link_index.get)
        self.link_ratio = link_ratios(self.chain, frames, spec.scale, dict(spec.segments))
        if spec.scale != 1 or spec.segments:
            self.chain = self.chain.scaled(self.link_ratio)
            geometry = {n: [_scaled(m, self.link_ratio[n]) for m in geometry[n]] for n in self.link_names}
            self.hull_meshes = {n: _scaled(m, self.link_ratio[n]) for n, m in self.hull_meshes.items()}
        if spec.range_fraction < 1:  # a smaller configuration space around the reference pose
            reference = np.clip(0.0, self.chain.lower, self.chain.upper)
            self.chain.lower = reference - spec.range_fraction * (reference - self.chain.lower)
            self.chain.upper = reference + spec.range_fraction * (self.chain.upper - reference)
        self._set_limits(spec.limits)
        self.links = tuple(Body(name, tuple(geometry[name])) for name in self.link_names)
        self._chain_index = np.array([self.chain.link_index[n] for n in self.link_names])
        self.name = spec.name or resolve_urdf(spec.urdf).stem
        self.base = np.eye(4)
        if spec.up == "y":
            self.base = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])

    def _set_limits(self, limits: tuple[tuple[str, float, float], ...]) -> None:
        """Narrow the joints named in ``limits`` to their (lower, upper), within the URDF's limits."""
        unknown = [name for name, _, _ in limits if name not in self.chain.joint_names]
        if unknown:
            raise InputError(f"limits for joints the body does not move: {', '.join(unknown)}; its joints are "
                             f"{', '.join(self.chain.joint_names)}")
        for name, lower, upper in limits:
            k = self.chain.joint_names.index(name)
            if lower > upper:
                raise InputError(f"joint '{name}': lower limit {lower} above upper limit {upper}")
            self.chain.lower[k] = max(self.chain.lower[k], lower)
            self.chain.upper[k] = min(self.chain.upper[k], upper)

    def _configuration(self, spec: BodySpec, full: Chain) -> tuple[str, ...]:
        movable = [j.name for j in full.joints.values() if j.type in MOVABLE and j.mimic is None]
        if spec.joints is not None:
            return tuple(match_names(spec.joints, movable, "joint"))
        # Every joint that moves at least one kept link.
        kept = set(self.link_names)
        return tuple(n for n in movable if kept & set(full.subtree(full.joints[n].child)))

    # --- the configuration space -------------------------------------------------------------------------------

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.chain.joint_names

    @property
    def dof(self) -> int:
        return self.chain.dof

    @property
    def limits(self) -> np.ndarray:
        """(dof, 2) lower and upper joint limits, radians (metres for prismatic joints)."""
        return np.stack([self.chain.lower, self.chain.upper], axis=1)

    @property
    def joint_units(self) -> list[str]:
        return [self.chain.joints[n].unit for n in self.joint_names]

    @property
    def default_q(self) -> np.ndarray:
        """(dof,) zero clipped into the limits: the reference pose."""
        return np.clip(0.0, self.chain.lower, self.chain.upper)

    def check_q(self, q) -> np.ndarray:
        """q as (B, dof) float64; InputError naming the joint for a value outside its limits."""
        return self.chain.check(q)

    def frame_offset(self, frame: str) -> tuple[str, np.ndarray]:
        """A URDF link rigidly fixed below a link of the chain (a grasping frame): that chain link, and the frame's
        origin (3,) metres in it. InputError if no fixed joints lead from the frame to the chain."""
        offset, link = np.eye(4), frame
        while link not in self.chain.link_index:
            joint = self._joint_above.get(link)
            if joint is None or joint.type != "fixed":
                raise InputError(f"frame '{frame}' is not fixed to a link of body '{self.name}'")
            offset, link = joint.origin @ offset, joint.parent
        return link, offset[:3, 3] * self.link_ratio[link]  # fixed below it: scaled with it

    # --- size --------------------------------------------------------------------------------------------------

    @cached_property
    def height(self) -> float:
        """Metres from the lowest to the highest point of the body at ``default_q`` (base frame z): a person's
        height, soles to crown (the default human: ``HUMAN_HEIGHT``)."""
        z = np.concatenate([part.vertices[:, 2] for part in self.posed(self.default_q).parts])
        return float(z.max() - z.min())

    @property
    def size(self) -> tuple[float, dict[str, float]]:
        """(scale, segments) of this body against the URDF's: ``field.scaled(*body.size)`` is a field of the
        URDF's body posed for this one (``LinkField.scaled``)."""
        return self.spec.scale, dict(self.spec.segments)

    @cached_property
    def sole_depth(self) -> float:
        """Metres from the chain's root down to the lowest point at ``default_q`` (base frame z): how high a
        person's root stands above the floor (the default human: 1.056 m, ``motion.pick_place.PELVIS_HEIGHT``)."""
        root = self.base[2, 3]
        return float(root - min(part.vertices[:, 2].min() for part in self.posed(self.default_q).parts))

    def scaled(self, scale: float = 1.0, segments: dict[str, float] | None = None) -> "ArticulatedBody":
        """This body ``scale`` times larger about its chain's root, each rigid group named in ``segments`` (group
        frame -> ratio) that much larger again about its frame (``link_ratios``); its exact distance is the
        rescaled meshes'. Scaling a scaled body multiplies the factors."""
        merged = dict(self.spec.segments)
        for name, ratio in (segments or {}).items():
            merged[name] = merged.get(name, 1.0) * ratio
        frames = sorted({self.chain.rigid_frame(n) for n in self.link_names}, key=self.chain.link_index.get)
        relative = link_ratios(self.chain, frames, scale, segments)
        # What the spec would build, without reading the URDF again: the meshes and offsets scaled further
        body = object.__new__(ArticulatedBody)
        body.__dict__ = {k: v for k, v in self.__dict__.items()
                         if not isinstance(getattr(ArticulatedBody, k, None), cached_property)}
        body.spec = replace(self.spec, scale=self.spec.scale * scale, segments=tuple(merged.items()))
        body.chain = self.chain.scaled(relative)
        body.link_ratio = {n: r * relative[n] for n, r in self.link_ratio.items()}
        body.links = tuple(Body(link.name, tuple(_scaled(p, relative[n]) for p in link.parts))
                           for n, link in zip(self.link_names, self.links))
        body.hull_meshes = {n: _scaled(m, relative[n]) for n, m in self.hull_meshes.items()}
        return body

    def placed(self, links: list[str], offsets: np.ndarray) -> np.ndarray:
        """Points (K, 3) metres fixed to ``links`` (K,), given in the link frames of this body at its own size
        (scale 1: a landmark of ``perception.keypoints``), in the link frames of this body as scaled."""
        ratios = np.array([self.link_ratio[link] for link in links], dtype=np.float64)
        return np.asarray(offsets, dtype=np.float64).reshape(-1, 3) * ratios[:, None]

    # --- geometry ------------------------------------------------------------------------------------------------

    def link_poses(self, q) -> np.ndarray:
        """(B, L, 4, 4) float64 poses of the links with geometry (``link_names``) for q (B, dof) or (dof,)."""
        q = self.check_q(q)
        poses = self.chain.forward(torch.from_numpy(q))[:, self._chain_index].numpy()
        return self.base @ poses

    def rigid_groups(self) -> list[RigidGroup]:
        """The links grouped by the frame that carries them (``Chain.rigid_frame``), in chain order: a base with
        its wheels and covers is one group, each arm link with what is fixed to it another."""
        chain_poses = self.chain.forward(torch.from_numpy(self.default_q[None]))[0].numpy()
        by_frame: dict[str, list[int]] = {}
        for k, name in enumerate(self.link_names):
            by_frame.setdefault(self.chain.rigid_frame(name), []).append(k)
        groups = []
        for frame in sorted(by_frame, key=self.chain.link_index.get):
            to_frame = np.linalg.inv(chain_poses[self.chain.link_index[frame]])
            parts = tuple(part.copy().apply_transform(to_frame @ chain_poses[self._chain_index[k]])
                          for k in by_frame[frame] for part in self.links[k].parts)
            links = tuple(self.link_names[k] for k in by_frame[frame])
            groups.append(RigidGroup(frame, links, Body(f"{self.name}:{frame}", parts)))
        return groups

    def posed(self, q) -> Body:
        """The body in configuration q (dof,) as a static Body, every link a part in the base frame."""
        poses = self.link_poses(q)[0]
        parts = tuple(part.copy().apply_transform(pose) for link, pose in zip(self.links, poses)
                      for part in link.parts)
        return Body(name=self.name, parts=parts)

    @cached_property
    def _reference_vertices(self) -> np.ndarray:
        """(V, 3) vertices of every link (subsampled) posed in 64 seeded configurations: the reach of the body."""
        rng = np.random.default_rng(0)
        q = rng.uniform(self.chain.lower, self.chain.upper, size=(64, self.dof))
        q[0] = self.default_q
        local = [link.vertices[rng.choice(len(link.vertices), min(200, len(link.vertices)), replace=False)]
                 for link in self.links]
        poses = self.link_poses(q)
        return np.concatenate([(poses[:, k, :3, :3] @ v.T).transpose(0, 2, 1).reshape(-1, 3)
                               + np.repeat(poses[:, k, :3, 3], len(v), axis=0) for k, v in enumerate(local)])

    @property
    def face_count(self) -> int:
        return int(sum(link.face_count for link in self.links))

    @cached_property
    def fingerprint(self) -> str:
        """sha256 of what the field depends on: the links' geometry, the joints (placement, axes, which are in q,
        their limits) and the base frame. Tells bodies apart in checkpoints."""
        digest = hashlib.sha256(json.dumps([self.link_names, self.joint_names]).encode())
        for link in self.links:
            digest.update(link.fingerprint.encode())
        digest.update(fingerprint_grid(self.limits, 6).tobytes())
        digest.update(fingerprint_grid(self.base, 6).tobytes())
        for name in sorted(self.chain.joints):  # where each joint sits and turns
            joint = self.chain.joints[name]
            digest.update(fingerprint_grid(np.concatenate([joint.origin.ravel(), joint.axis]), 6).tobytes())
        return digest.hexdigest()[:16]

    def describe(self) -> dict:
        """JSON-able summary stored with datasets and checkpoints; ``spec`` rebuilds the body."""
        return {"name": self.name, "kind": "urdf", "fingerprint": self.fingerprint, "centre": self.centre.tolist(),
                "radius": self.radius, "parts": len(self.links), "faces": self.face_count,
                "joint_names": list(self.joint_names), "joint_limits": self.limits.tolist(),
                "joint_units": self.joint_units, "links": list(self.link_names), "spec": self.spec.to_dict(),
                "hulls": self.hulls}

    # --- self-collision ------------------------------------------------------------------------------------------

    @cached_property
    def _parent_link(self) -> list[int]:
        """For each link, the index of its nearest ancestor with geometry (-1 for none)."""
        index = {n: k for k, n in enumerate(self.link_names)}
        parents = []
        for name in self.link_names:
            parent = self.chain.parent_of(name)
            while parent is not None and parent not in index:
                parent = self.chain.parent_of(parent)
            parents.append(-1 if parent is None else index[parent])
        return parents

    @cached_property
    def allowed_pairs(self) -> frozenset[tuple[int, int]]:
        """Link pairs never checked for collision: adjacent links (one joint apart, or rigidly fixed together),
        and pairs already touching in the reference pose, as MoveIt's default allowed-collision matrix does."""
        adjacent = {tuple(sorted((k, p))) for k, p in enumerate(self._parent_link) if p >= 0}
        touching = self._colliding_pairs(self.default_q, frozenset(adjacent), stop_at_first=False)
        return frozenset(adjacent | set(touching))

    @cached_property
    def _collision_points(self) -> list[np.ndarray]:
        """Per link, (P_k, 3) surface points in its frame (seeded), tested against the other links."""
        points = []
        for k, link in enumerate(self.links):
            mesh = link.as_mesh()
            count = int(np.clip(mesh.area * _COLLISION_POINTS_PER_M2, 32, 2000))
            sample, _ = trimesh.sample.sample_surface(mesh, count, seed=k)
            points.append(np.concatenate([sample, mesh.vertices[:: max(1, len(mesh.vertices) // 200)]]))
        return points

    def collisions(self, q) -> list[tuple[str, str]]:
        """Pairs of links penetrating each other deeper than COLLISION_DEPTH in configuration q (dof,)."""
        pairs = self._colliding_pairs(self.check_q(q)[0], self.allowed_pairs, stop_at_first=False)
        return [(self.link_names[a], self.link_names[b]) for a, b in sorted(pairs)]

    def in_collision(self, q) -> bool:
        """Whether configuration q (dof,) has a self-collision (stops at the first one found)."""
        return bool(self._colliding_pairs(self.check_q(q)[0], self.allowed_pairs, stop_at_first=True))

    def _colliding_pairs(self, q: np.ndarray, allowed: frozenset, stop_at_first: bool) -> set[tuple[int, int]]:
        exact = self.exact
        poses = self.link_poses(q)[0]
        centres, radii = exact.spheres(poses)
        found: set[tuple[int, int]] = set()
        for k, local in enumerate(self._collision_points):
            gap = np.linalg.norm(centres - centres[k], axis=1) - radii - radii[k]
            others = [j for j in np.flatnonzero(gap < 0) if j != k and tuple(sorted((k, j))) not in allowed]
            if not others:
                continue
            x = local @ poses[k, :3, :3].T + poses[k, :3, 3]
            distance, _, which = exact.query(x, poses, np.array(others), below=-COLLISION_DEPTH)
            hits = np.unique(which[distance < -COLLISION_DEPTH])
            found.update(tuple(sorted((k, int(j)))) for j in hits)
            if found and stop_at_first:
                break
        return found

    @cached_property
    def exact(self) -> "ArticulatedDistance":
        return ArticulatedDistance(self)


def _hull(link: str, below: list[str], geometry: dict, chain: Chain, poses: np.ndarray) -> trimesh.Trimesh:
    """One convex hull of the geometry of ``below`` posed at the reference configuration, in ``link``'s frame."""
    to_link = np.linalg.inv(poses[chain.link_index[link]])
    vertices = [mesh.vertices @ (to_link @ poses[chain.link_index[b]])[:3, :3].T
                + (to_link @ poses[chain.link_index[b]])[:3, 3] for b in below for mesh in geometry[b]]
    # Rounded to a nanometre first: the hull of nearly coplanar points (a finger's flat sides) changes its
    # triangles with the last bits of the kinematics' products, and with them the body's fingerprint
    return trimesh.convex.convex_hull(np.round(np.concatenate(vertices), 9))


def _scaled(mesh: trimesh.Trimesh, ratio: float) -> trimesh.Trimesh:
    """A copy of ``mesh`` scaled by ``ratio`` about its frame's origin (the mesh itself when the ratio is 1)."""
    return mesh if ratio == 1 else mesh.copy().apply_scale(ratio)


def link_ratios(chain: Chain, frames: list[str], scale: float = 1.0, segments: dict[str, float] | None = None
                ) -> dict[str, float]:
    """Per link of ``chain``, the factor its geometry and its child joints' offsets are scaled by: ``scale``
    times the ratio ``segments`` gives the nearest of ``frames`` (the rigid groups' frames) at or above the link
    (1 for a frame not named). A link between two frames (a shoulder's links without geometry) goes with the
    frame above it: the clavicle's offset to the shoulder is the thorax's width. InputError for a segment that is
    no frame."""
    segments = segments or {}
    unknown = [name for name in segments if name not in frames]
    if unknown:
        raise InputError(f"segment '{unknown[0]}' is not a rigid group's frame; they are {', '.join(frames)}")
    ratios: dict[str, float] = {}
    for link in chain.link_names:  # parents before children
        parent = chain.parent_of(link)
        if link in frames:
            ratios[link] = scale * segments.get(link, 1.0)
        else:
            ratios[link] = scale if parent is None else ratios[parent]
    return ratios


# The default human (example-robot-data's mannequin) from its soles to its crown at rest: ``ArticulatedBody.height``
HUMAN_HEIGHT = 1.787  # metres


def load_human(height: float | None = None, segments: dict[str, float] | None = None) -> ArticulatedBody:
    """The default human ``height`` metres tall (None: its own, ``HUMAN_HEIGHT``), its proportions changed by
    ``segments`` (group frame -> ratio, ``{"left_upperleg": 1.1, ...}``) before the whole is scaled to the height.
    InputError for a height outside 0.5 to 2.5 m."""
    if height is not None and not 0.5 <= height <= 2.5:
        raise InputError(f"a person's height must be 0.5 to 2.5 m, got {height}")
    body = load_articulated("human")
    target = body.height if height is None else height
    if segments:
        body = body.scaled(1.0, segments)
    return body if abs(target - body.height) < 1e-9 else body.scaled(target / body.height)


_ANCHORS = 64  # surface points per link for the upper bound of ArticulatedDistance.query


class ArticulatedDistance:
    """Exact signed distance to an articulated body in configuration q: the minimum over its links of the
    distance to each link's meshes, computed in the link's frame so that nothing is rebuilt per configuration."""

    def __init__(self, body: ArticulatedBody):
        self.body = body
        self._links = [ExactDistance(link) for link in body.links]
        self._centres = np.array([link.centre for link in body.links])  # (L, 3) link frame
        self._radii = np.array([link.radius for link in body.links])
        # A few points on each link's surface, in its frame: the distance to the nearest is an upper bound.
        self._anchors = [trimesh.sample.sample_surface(link.as_mesh(), _ANCHORS, seed=k)[0]
                         for k, link in enumerate(body.links)]

    def _anchor_bound(self, x: np.ndarray, poses: np.ndarray, links: np.ndarray) -> np.ndarray:
        """(N,) distance from x to the nearest anchor point of ``links``: at least the distance to the body."""
        if len(x) < 256:  # a tree costs more than it saves on few points
            return np.full(len(x), np.inf)
        from scipy.spatial import cKDTree

        anchors = np.concatenate([self._anchors[k] @ poses[k, :3, :3].T + poses[k, :3, 3] for k in links])
        return cKDTree(anchors).query(x)[0]

    def spheres(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounding spheres of the links posed by ``poses`` (L, 4, 4): centres (L, 3) and radii (L,), metres."""
        centres = np.einsum("lij,lj->li", poses[:, :3, :3], self._centres) + poses[:, :3, 3]
        return centres, self._radii

    def __call__(self, x: np.ndarray, q) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance and gradient of points x (N, 3) metres to the body in configuration q (dof,).

        Returns distance (N,) metres, positive outside, and unit gradients (N, 3).
        """
        x = check_points(x).astype(np.float64)
        poses = self.body.link_poses(q)[0]
        distance, gradient, _ = self.query(x, poses, np.arange(len(self._links)))
        return distance, gradient

    def query(self, x: np.ndarray, poses: np.ndarray, links: np.ndarray, below: float = np.inf
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance (N,), gradient (N, 3) and the attaining link (N,) over the links ``links`` posed by ``poses``.

        Branch and bound: the distance to a link is at least |x - c| - r of its bounding sphere (also inside
        it), and the distance to the body at most the distance to the nearest of a few surface points of
        the links; a link is queried only for the points where it could still hold the minimum. With
        ``below`` only distances under it are wanted: where the minimum is above it, ``distance`` is some
        value above it (or inf) rather than exact.
        """
        centres, radii = self.spheres(poses)
        gap = np.linalg.norm(x[:, None, :] - centres[None, links], axis=2)  # (N, K)
        lower = gap - radii[links]
        best = np.minimum((gap + radii[links]).min(axis=1), self._anchor_bound(x, poses, links))
        best = np.minimum(best, below)
        distance = np.full(len(x), np.inf)
        gradient = np.zeros((len(x), 3))
        which = np.full(len(x), -1)
        for column in np.argsort(lower.mean(axis=0)):  # nearest links first: the bound tightens fastest
            candidates = np.flatnonzero(lower[:, column] <= best)
            if len(candidates) == 0:
                continue
            link = links[column]
            rotation, translation = poses[link, :3, :3], poses[link, :3, 3]
            d, g = self._links[link]((x[candidates] - translation) @ rotation)
            better = d < distance[candidates]
            rows = candidates[better]
            distance[rows], gradient[rows], which[rows] = d[better], g[better] @ rotation.T, link
            best[rows] = np.minimum(best[rows], d[better])
        return distance, gradient, which


def load_articulated(name_or_path: str, **overrides) -> ArticulatedBody:
    """An articulated body from a preset name (tiago, tiago-self, human), a robot name of example-robot-data
    or a URDF path; ``overrides`` set BodySpec fields (exclude, joints, hull_below, up, name)."""
    return ArticulatedBody(spec_for(name_or_path, **overrides))


def body_from_spec(spec: dict):
    """The articulated body a recorded spec describes: a URDF body (BodySpec) or, with kind "smpl", a SMPL one."""
    if spec.get("kind") == "smpl":
        from redsdf.geometry.smpl import SmplBody, SmplSpec

        return SmplBody(SmplSpec.from_dict(spec))
    return ArticulatedBody(BodySpec.from_dict(spec))


def sample_configurations(body: ArticulatedBody, count: int, seed: int = 0, reject_collisions: bool = True,
                          max_attempts: int | None = None) -> tuple[np.ndarray, dict]:
    """Configurations drawn uniformly within the joint limits, without self-collision when asked; seeded.

    Returns (count, dof) float64 configurations and a record {attempts, accepted, rejected}.
    Raises InputError after max_attempts (default: 1000 per configuration asked for) without enough.
    """
    if count < 1:
        raise InputError(f"need at least one configuration, got {count}")
    max_attempts = max_attempts or 1000 * count
    rng = np.random.default_rng(seed)
    accepted, attempts = [], 0
    while len(accepted) < count:
        if attempts >= max_attempts:
            raise InputError(f"only {len(accepted)} of {attempts} sampled configurations of '{body.name}' are free "
                             f"of self-collision; narrow the joints or turn rejection off")
        q = rng.uniform(body.limits[:, 0], body.limits[:, 1])
        attempts += 1
        if not reject_collisions or not body.in_collision(q):
            accepted.append(q)
    return np.array(accepted).reshape(count, body.dof), {"attempts": attempts, "accepted": count,
                                                          "rejected": attempts - count}
