"""Batched, differentiable forward kinematics of a URDF tree in torch: link poses and point Jacobians."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from redsdf.errors import InputError

MOVABLE = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class Joint:
    """One URDF joint. ``origin`` (4, 4) places the joint frame in the parent link's frame (metres)."""

    name: str
    type: str  # "revolute", "continuous", "prismatic" or "fixed"
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray  # (3,) unit axis in the joint frame
    lower: float  # radians or metres; continuous joints get (-pi, pi)
    upper: float
    mimic: tuple[str, float, float] | None = None  # (master joint, multiplier, offset)
    velocity: float = float("inf")  # the URDF's velocity limit, rad/s or m/s; inf where it gives none

    @property
    def unit(self) -> str:
        return "m" if self.type == "prismatic" else "rad"

    def to_dict(self) -> dict:
        """JSON-able: the origin as 16 numbers row by row, an infinite velocity limit as None."""
        return {"name": self.name, "type": self.type, "parent": self.parent, "child": self.child,
                "origin": np.asarray(self.origin, dtype=float).ravel().tolist(),
                "axis": np.asarray(self.axis, dtype=float).tolist(), "lower": self.lower, "upper": self.upper,
                "mimic": None if self.mimic is None else list(self.mimic),
                "velocity": None if np.isinf(self.velocity) else self.velocity}

    @classmethod
    def from_dict(cls, values: dict) -> "Joint":
        mimic = values.get("mimic")
        velocity = values.get("velocity")
        return cls(values["name"], values["type"], values["parent"], values["child"],
                   np.asarray(values["origin"], dtype=np.float64).reshape(4, 4),
                   np.asarray(values["axis"], dtype=np.float64), float(values["lower"]), float(values["upper"]),
                   None if mimic is None else (str(mimic[0]), float(mimic[1]), float(mimic[2])),
                   float("inf") if velocity is None else float(velocity))


class Chain:
    """The kinematic tree of a robot, evaluated for a batch of configurations at once.

    The configuration q holds the values of ``joint_names`` (radians or metres) in that order; every other
    movable joint stays at its value in ``fixed_values`` (mimic joints follow their master).
    """

    def __init__(self, joints: list[Joint], joint_names: tuple[str, ...], fixed_values: dict[str, float] | None = None):
        children = {j.child for j in joints}
        roots = {j.parent for j in joints} - children
        if len(roots) != 1:
            raise InputError(f"URDF must form one tree, found roots {sorted(roots)}")
        self.root = roots.pop()
        by_parent: dict[str, list[Joint]] = {}
        for joint in joints:
            by_parent.setdefault(joint.parent, []).append(joint)
        # Links in tree order (parents before children), with the joint that carries each.
        self.link_names: list[str] = [self.root]
        self._joint_of: list[Joint | None] = [None]
        stack = [self.root]
        while stack:
            for joint in reversed(by_parent.get(stack.pop(), [])):
                self.link_names.append(joint.child)
                self._joint_of.append(joint)
                stack.append(joint.child)
        self.link_index = {name: k for k, name in enumerate(self.link_names)}
        self._parent = [-1] + [self.link_index[j.parent] for j in self._joint_of[1:]]
        self.joints = {j.name: j for j in joints}
        unknown = [n for n in joint_names if n not in self.joints or self.joints[n].type not in MOVABLE]
        if unknown:
            raise InputError(f"not movable joints of this URDF: {', '.join(unknown)}")
        self.joint_names = tuple(joint_names)
        self.fixed_values = {j.name: float(np.clip(0.0, j.lower, j.upper)) for j in joints if j.type in MOVABLE}
        self.fixed_values.update(fixed_values or {})
        self.lower = np.array([self.joints[n].lower for n in joint_names])
        self.upper = np.array([self.joints[n].upper for n in joint_names])
        self.velocity = np.array([self.joints[n].velocity for n in joint_names])  # (dof,) rad/s or m/s
        self._origins = torch.from_numpy(np.stack([np.eye(4) if j is None else j.origin for j in self._joint_of]))
        self._axes = torch.from_numpy(np.stack([np.zeros(3) if j is None else j.axis for j in self._joint_of]))
        # Per link, the constant parts of its joint's motion as 4x4 matrices: a rotation by t about axis a is
        # I + sin(t) K + (1 - cos(t)) K^2 with K the cross-product matrix of a; a translation is I + t A.
        generators = np.zeros((len(self._joint_of), 2, 4, 4))
        for k, joint in enumerate(self._joint_of):
            if joint is None or joint.type not in MOVABLE:
                continue
            if joint.type == "prismatic":
                generators[k, 0, :3, 3] = joint.axis
            else:
                x, y, z = joint.axis
                skew = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
                generators[k, 0, :3, :3], generators[k, 1, :3, :3] = skew, skew @ skew
        self._generators = torch.from_numpy(generators)
        moving = [k for k, j in enumerate(self._joint_of) if j is not None and j.type in MOVABLE]
        self._moving = (torch.tensor(moving, dtype=torch.long), [self._joint_of[k].name for k in moving])
        self._prismatic = torch.tensor([self._joint_of[k].type == "prismatic" for k in moving],
                                       dtype=torch.float64)[:, None, None]

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def to_dict(self) -> dict:
        """JSON-able description that ``from_dict`` rebuilds exactly, limits included (a checkpoint's kinematics,
        so that a model needs no URDF to answer queries)."""
        return {"joints": [j.to_dict() for j in self.joints.values()], "joint_names": list(self.joint_names),
                "fixed_values": self.fixed_values, "lower": self.lower.tolist(), "upper": self.upper.tolist()}

    @classmethod
    def from_dict(cls, values: dict) -> "Chain":
        chain = cls([Joint.from_dict(j) for j in values["joints"]], tuple(values["joint_names"]),
                    {k: float(v) for k, v in values["fixed_values"].items()})
        chain.lower = np.asarray(values["lower"], dtype=np.float64)
        chain.upper = np.asarray(values["upper"], dtype=np.float64)
        return chain

    def check(self, q: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
        """q as a float64 (B, dof) array; raises InputError naming the first joint outside its limits."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        if q.shape[1] != self.dof:
            raise InputError(f"q has {q.shape[1]} values, this body has {self.dof} joints "
                             f"({', '.join(self.joint_names)})")
        if not np.isfinite(q).all():
            raise InputError("q contains NaN or infinite values")
        outside = (q < self.lower - tolerance) | (q > self.upper + tolerance)
        if outside.any():
            row, col = np.argwhere(outside)[0]
            joint = self.joints[self.joint_names[col]]
            raise InputError(f"q[{col}] = {q[row, col]:.4g} {joint.unit} is outside the limits of joint "
                             f"'{joint.name}' [{self.lower[col]:.4g}, {self.upper[col]:.4g}]")
        return q

    def _values(self, q: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B,) value of every movable joint: from q, fixed, or following its mimic master."""
        batch = q.shape[0]
        values = {name: q[:, k] for k, name in enumerate(self.joint_names)}
        for name, value in self.fixed_values.items():
            if name not in values and self.joints[name].mimic is None:
                values[name] = torch.full((batch,), value, dtype=q.dtype, device=q.device)
        for joint in self.joints.values():
            if joint.mimic is not None and joint.name not in values:
                master, multiplier, offset = joint.mimic
                values[joint.name] = multiplier * values[master] + offset
        return values

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        """Poses of all links in the root frame.

        Args:
            q: (B, dof) joint values in ``joint_names`` order (radians, metres for prismatic joints).
        Returns:
            (B, L, 4, 4) homogeneous transforms, link order ``link_names``; differentiable in q.
        """
        return self._forward(q, joints=False)[0]

    def _forward(self, q: torch.Tensor, joints: bool = True) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Link poses (B, L, 4, 4) and, per movable joint (``self._moving``), its axis (B, K, 3) and origin
        (B, K, 3) in the root frame (None without ``joints``). Every joint's motion is built in one batched step; the walk down the tree
        is one matrix product per movable joint, and every other link follows in one batched product, as its
        pose is a constant transform of its nearest moving ancestor's (``_walk``)."""
        walk = self._walk(q.dtype, q.device)
        value = torch.addmm(walk["offset"], q, walk["from_q"].T)[:, :, None, None]  # (B, K, 1, 1)
        prismatic, generators = walk["prismatic"], walk["generators"]
        turn = 1 - prismatic
        motion = (walk["eye"] + (prismatic * value + turn * torch.sin(value)) * generators[:, 0]
                  + turn * (1 - torch.cos(value)) * generators[:, 1])
        local = walk["before"] @ motion  # (B, K, 4, 4): each moving link in its moving ancestor's frame
        moved = [walk["eye"].expand(q.shape[0], 4, 4)]  # the root, then the moving links in tree order
        for k, parent in enumerate(walk["parents"]):
            moved.append(moved[parent] @ local[:, k])
        poses = torch.stack(moved, dim=1)[:, walk["anchor"]] @ walk["after"]  # (B, L, 4, 4)
        if not joints:
            return poses, None, None
        # A joint's axis is fixed by its own motion, and a revolute joint's origin is its child's: both can be
        # read from the child's pose (a prismatic joint's origin is never used).
        moving = self._moving[0]
        axes = (poses[:, moving, :3, :3] @ walk["axes"].unsqueeze(-1)).squeeze(-1)
        return poses, axes, poses[:, moving, :3, 3]

    def _walk(self, dtype: torch.dtype, device: torch.device) -> dict:
        """The constant tensors of ``_forward`` in ``dtype`` on ``device``, made once per kind:
        from_q (K, dof) and offset (K,): every movable joint's value as an affine map of q (mimics included);
        before (K, 4, 4): from the nearest moving ancestor's frame to the joint's; parents (K,): that ancestor's
        place in the walk (0 the root); anchor (L,) and after (L, 4, 4): each link as a constant transform of its
        nearest moving ancestor (or itself)."""
        key = (dtype, device)
        cache = self.__dict__.setdefault("_walk_cache", {})
        if key in cache:
            return cache[key]
        moving, names = self._moving
        zero = torch.zeros(1, self.dof, dtype=torch.float64)
        basis = torch.cat([zero, torch.eye(self.dof, dtype=torch.float64)])
        values = self._values(basis)
        table = torch.stack([values[n] for n in names], dim=1) if names else torch.zeros(self.dof + 1, 0,
                                                                                        dtype=torch.float64)
        offset, from_q = table[0], (table[1:] - table[0]).T  # (K,), (K, dof)
        origins = self._origins.numpy()
        place = {0: 0}  # link -> its place in the walk
        for k, link in enumerate(moving.tolist()):
            place[link] = k + 1
        anchor, after = [0] * len(self.link_names), [np.eye(4)] * len(self.link_names)
        before = []
        for k in range(1, len(self.link_names)):
            parent = self._parent[k]
            if k in place:
                before.append(after[parent] @ origins[k])
                anchor[k], after[k] = place[k], np.eye(4)
            else:
                anchor[k], after[k] = anchor[parent], after[parent] @ origins[k]
        parents = [anchor[self._parent[k]] for k in moving.tolist()]

        def put(t) -> torch.Tensor:
            return torch.as_tensor(np.asarray(t) if not isinstance(t, torch.Tensor) else t).to(device, dtype)

        cache[key] = {"from_q": put(from_q), "offset": put(offset), "prismatic": put(self._prismatic),
                      "generators": put(self._generators[moving]), "eye": torch.eye(4, dtype=dtype, device=device),
                      "before": put(np.stack(before) if before else np.zeros((0, 4, 4))), "parents": parents,
                      "anchor": torch.tensor(anchor, device=device), "after": put(np.stack(after)),
                      "axes": put(self._axes[moving])}
        return cache[key]

    def point_jacobian(self, q: torch.Tensor, links: np.ndarray, points: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions and Jacobians of points fixed to links at one configuration q (1, dof): positions (P, 3)
        metres in the root frame and Jacobians (P, 3, dof). ``point_jacobians`` for a batch."""
        positions, jacobians = self.point_jacobians(q[:1], links, points)
        return positions[0], jacobians[0]

    def point_jacobians(self, q: torch.Tensor, links: np.ndarray, points: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions and Jacobians of points fixed to links, in closed form (no autograd), for a batch.

        Args:
            q: (B, dof) configurations (radians, metres).
            links: (P,) int index into ``link_names`` of the link each point is fixed to.
            points: (P, 3) the points in their link's frame, metres.
        Returns:
            positions (B, P, 3) metres in the root frame and Jacobians (B, P, 3, dof): d position / d q.
        """
        poses, joint_axes, joint_origins = self._forward(q)
        rotation, translation = poses[:, links, :3, :3], poses[:, links, :3, 3]
        positions = (rotation @ points.unsqueeze(-1)).squeeze(-1) + translation  # (B, P, 3)
        masks, factors, joints, columns, prismatic = self._jacobian_columns(links)
        axis, origin = joint_axes[:, joints], joint_origins[:, joints]  # (B, C, 3) each
        lever = positions.unsqueeze(2) - origin.unsqueeze(1)  # (B, P, C, 3)
        axis = axis.unsqueeze(1).expand_as(lever)
        velocity = torch.where(prismatic[None, None, :, None], axis, torch.cross(axis, lever, dim=3))
        velocity = velocity * (masks.to(q.dtype) * factors.to(q.dtype)).unsqueeze(2)  # (B, P, C, 3)
        jacobian = torch.zeros(len(q), len(links), self.dof, 3, dtype=q.dtype, device=q.device)
        jacobian.index_add_(2, columns, velocity)
        return positions, jacobian.transpose(2, 3)

    def _jacobian_columns(self, links: np.ndarray) -> tuple[torch.Tensor, ...]:
        """For every joint moved by q (a configuration joint or one of its mimics): (P, C) bool masks of the points
        it moves, (C,) multipliers, (C,) index among the movable joints, (C,) column of q, (C,) bool prismatic.
        Cached per set of links, as a controller asks for the same points every step."""
        key = links.tobytes()
        cache = self.__dict__.setdefault("_columns_cache", {})
        if key not in cache:
            ancestors = self._ancestor_joints()
            position = {name: k for k, name in enumerate(self._moving[1])}
            pairs = [(column, driven, factor) for column, name in enumerate(self.joint_names)
                     for driven, factor in self._driven_by(name)]
            cache[key] = (torch.from_numpy(np.stack([ancestors[d][links] for _, d, _ in pairs], axis=1)),
                          torch.tensor([f for _, _, f in pairs]), torch.tensor([position[d] for _, d, _ in pairs]),
                          torch.tensor([c for c, _, _ in pairs]),
                          torch.tensor([self.joints[d].type == "prismatic" for _, d, _ in pairs]))
        return cache[key]

    def _driven_by(self, name: str) -> list[tuple[str, float]]:
        """Joints moved by configuration joint ``name``: itself, and its mimics with their multipliers."""
        driven = [(name, 1.0)]
        driven += [(j.name, j.mimic[1]) for j in self.joints.values()
                   if j.mimic is not None and j.mimic[0] == name and j.name not in self.joint_names]
        return driven

    def _ancestor_joints(self) -> dict[str, np.ndarray]:
        """For every movable joint, (L,) bool: which links it moves."""
        if not hasattr(self, "_ancestors"):
            moved = {name: np.zeros(len(self.link_names), dtype=bool) for name in self.joints}
            for k in range(1, len(self.link_names)):
                joint = self._joint_of[k]
                parent_moved = {name: m[self._parent[k]] for name, m in moved.items()}
                for name in moved:
                    moved[name][k] = parent_moved[name] or name == joint.name
            self._ancestors = moved
        return self._ancestors

    def restricted(self, links: list[str], joint_names: tuple[str, ...] | None = None) -> "Chain":
        """The chain of the joints from the root to ``links`` only, for fast kinematics of a few links (an arm);
        q holds ``joint_names`` (default: this chain's joints that move them)."""
        needed = set()
        for link in links:
            while link is not None and link not in needed:
                needed.add(link)
                link = self.parent_of(link)
        joints = [j for j in self.joints.values() if j.child in needed]
        if not joints:
            return self
        names = {j.name for j in joints}
        if joint_names is None:
            joint_names = tuple(n for n in self.joint_names if n in names)
        return Chain(joints, joint_names, {k: v for k, v in self.fixed_values.items() if k in names})

    def scaled(self, ratios: dict[str, float]) -> "Chain":
        """The chain of a body whose every link is scaled about its own frame by ``ratios[link]`` (1 for a link
        not named): each joint's origin moves by the ratio of its parent link (the joint sits on the parent),
        its rotation and axis stay, and so do q, the limits and the fixed values."""
        joints = []
        for joint in self.joints.values():
            origin = np.array(joint.origin, dtype=np.float64)
            origin[:3, 3] *= ratios.get(joint.parent, 1.0)
            joints.append(replace(joint, origin=origin))
        chain = Chain(joints, self.joint_names, self.fixed_values)
        chain.lower, chain.upper = self.lower.copy(), self.upper.copy()
        return chain

    def subtree(self, link: str) -> list[str]:
        """``link`` and every link below it."""
        start = self.link_index[link]
        inside = np.zeros(len(self.link_names), dtype=bool)
        inside[start] = True
        for k in range(start + 1, len(self.link_names)):
            inside[k] = self._parent[k] >= 0 and inside[self._parent[k]]
        return [self.link_names[k] for k in np.flatnonzero(inside)]

    def rigid_frame(self, link: str) -> str:
        """The nearest link at or above ``link`` whose joint q moves (the root if none): no value of q moves
        ``link`` relative to it."""
        moved = {driven for name in self.joint_names for driven, _ in self._driven_by(name)}
        k = self.link_index[link]
        while self._parent[k] >= 0 and self._joint_of[k].name not in moved:
            k = self._parent[k]
        return self.link_names[k]

    def parent_of(self, link: str) -> str | None:
        parent = self._parent[self.link_index[link]]
        return None if parent < 0 else self.link_names[parent]
