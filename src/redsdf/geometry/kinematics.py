"""Batched, differentiable forward kinematics of a URDF tree in torch: link poses and point Jacobians."""

from __future__ import annotations

from dataclasses import dataclass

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

    @property
    def unit(self) -> str:
        return "m" if self.type == "prismatic" else "rad"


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
        self._origins = torch.from_numpy(np.stack([np.eye(4) if j is None else j.origin for j in self._joint_of]))
        self._axes = torch.from_numpy(np.stack([np.zeros(3) if j is None else j.axis for j in self._joint_of]))

    @property
    def dof(self) -> int:
        return len(self.joint_names)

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
                             f"'{joint.name}' [{joint.lower:.4g}, {joint.upper:.4g}]")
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
        return self._forward(q)[0]

    def _forward(self, q: torch.Tensor) -> tuple[torch.Tensor, dict[str, tuple[torch.Tensor, torch.Tensor]]]:
        """Link poses and, per movable joint, its axis (B, 3) and origin (B, 3) in the root frame."""
        values = self._values(q)
        origins = self._origins.to(q.dtype)
        axes = self._axes.to(q.dtype)
        eye = torch.eye(4, dtype=q.dtype, device=q.device).expand(q.shape[0], 4, 4)
        poses = [eye]
        joint_frames = {}
        for k in range(1, len(self.link_names)):
            joint = self._joint_of[k]
            frame = poses[self._parent[k]] @ origins[k]
            if joint.type in MOVABLE:
                axis = axes[k]
                motion = (_translation(axis, values[joint.name]) if joint.type == "prismatic"
                          else _rotation(axis, values[joint.name]))
                joint_frames[joint.name] = (frame[:, :3, :3] @ axis, frame[:, :3, 3])
                frame = frame @ motion
            poses.append(frame)
        return torch.stack(poses, dim=1), joint_frames

    def point_jacobian(self, q: torch.Tensor, links: np.ndarray, points: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions and Jacobians of points fixed to links, in closed form (no autograd).

        Args:
            q: (1, dof) one configuration (radians, metres).
            links: (P,) int index into ``link_names`` of the link each point is fixed to.
            points: (P, 3) the points in their link's frame, metres.
        Returns:
            positions (P, 3) metres in the root frame and Jacobians (P, 3, dof): d position / d q.
        """
        poses, frames = self._forward(q)
        poses = poses[0]
        rotation, translation = poses[links, :3, :3], poses[links, :3, 3]
        positions = (rotation @ points.unsqueeze(-1)).squeeze(-1) + translation
        jacobian = torch.zeros(len(links), 3, self.dof, dtype=q.dtype, device=q.device)
        ancestors = self._ancestor_joints()
        for column, name in enumerate(self.joint_names):
            for driven, factor in self._driven_by(name):
                moved = torch.from_numpy(ancestors[driven][links])
                if not moved.any():
                    continue
                axis, origin = frames[driven][0][0], frames[driven][1][0]
                if self.joints[driven].type == "prismatic":
                    column_values = axis.expand(len(links), 3)
                else:
                    column_values = torch.cross(axis.expand(len(links), 3), positions - origin, dim=1)
                jacobian[:, :, column] += factor * column_values * moved.unsqueeze(1).to(q.dtype)
        return positions, jacobian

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

    def subtree(self, link: str) -> list[str]:
        """``link`` and every link below it."""
        start = self.link_index[link]
        inside = np.zeros(len(self.link_names), dtype=bool)
        inside[start] = True
        for k in range(start + 1, len(self.link_names)):
            inside[k] = self._parent[k] >= 0 and inside[self._parent[k]]
        return [self.link_names[k] for k in np.flatnonzero(inside)]

    def parent_of(self, link: str) -> str | None:
        parent = self._parent[self.link_index[link]]
        return None if parent < 0 else self.link_names[parent]


def _rotation(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) rotation by ``angle`` (B,) radians about the unit ``axis`` (3,) (Rodrigues)."""
    x, y, z = axis
    zero = torch.zeros((), dtype=axis.dtype)
    skew = torch.stack([torch.stack([zero, -z, y]), torch.stack([z, zero, -x]), torch.stack([-y, x, zero])])
    sin, cos = torch.sin(angle)[:, None, None], torch.cos(angle)[:, None, None]
    rotation = torch.eye(3, dtype=axis.dtype) + sin * skew + (1 - cos) * (skew @ skew)
    out = torch.zeros(len(angle), 4, 4, dtype=axis.dtype, device=angle.device)
    out[:, :3, :3] = rotation
    out[:, 3, 3] = 1
    return out


def _translation(axis: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) translation by ``distance`` (B,) metres along the unit ``axis`` (3,)."""
    out = torch.eye(4, dtype=axis.dtype, device=distance.device).repeat(len(distance), 1, 1)
    out[:, :3, 3] = distance[:, None] * axis
    return out
