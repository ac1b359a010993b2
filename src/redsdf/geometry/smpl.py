"""SMPL humans through the ``smplx`` package, for users who have the licence-gated model files (never shipped).

The paper's human route ("Human-based data generation"): the posed SMPL mesh gives points and normals from its
triangles, and the body pose is the conditioning vector q: 23 joints x 3 axis-angle components, radians. The
global orientation and the shape stay at zero, as in the paper's single-subject models.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh

from redsdf.errors import InputError, MeshError
from redsdf.geometry.bodies import Body, Reach, fingerprint_grid

# SMPL's 23 body joints after the pelvis, in the order of its body_pose vector (SMPL paper, Fig. 2).
SMPL_JOINTS = ("left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle", "right_ankle",
               "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head", "left_shoulder",
               "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand")
_GET_FILES = "licence-gated: register at https://smpl.is.tue.mpg.de and download them; redsdf never ships them"


@dataclass(frozen=True)
class SmplSpec:
    """How to build a SMPL body; JSON-able, recorded in datasets and checkpoints (the path, not the file)."""

    model_dir: str  # folder holding smpl/SMPL_NEUTRAL.pkl (smplx's layout), or the .pkl itself
    gender: str = "neutral"
    pose_range: float = 0.5  # radians: each axis-angle component of q is drawn from [-pose_range, pose_range]
    name: str = "smpl"
    kind: str = "smpl"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "SmplSpec":
        return cls(**values)


def smpl_model_file(model_dir: str | Path, gender: str = "neutral") -> Path:
    """The SMPL model file for ``gender`` in ``model_dir`` (or ``model_dir`` itself); InputError naming what is
    missing and where to get it."""
    path = Path(model_dir)
    candidates = [path] if path.suffix in (".pkl", ".npz") else [
        path / "smpl" / f"SMPL_{gender.upper()}.pkl", path / f"SMPL_{gender.upper()}.pkl"]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise InputError(f"no SMPL model file: looked for {' and '.join(str(c) for c in candidates)} ({_GET_FILES})")


class SmplBody(Reach):
    """A SMPL human in body pose q (69,) radians, z-up, metres: the posed mesh as one closed part."""

    def __init__(self, spec: SmplSpec):
        try:
            import smplx
        except ImportError:
            raise InputError("SMPL bodies need the smplx package: pip install smplx") from None
        self.spec = spec
        self.name = spec.name
        file = smpl_model_file(spec.model_dir, spec.gender)
        try:
            self._model = smplx.SMPL(model_path=str(file), gender=spec.gender, batch_size=1)
        except Exception as exc:  # smplx reads a pickle; a wrong file fails in many ways
            raise MeshError(f"cannot load SMPL model {file}: {exc}") from None
        self.faces = np.asarray(self._model.faces, dtype=np.int64)
        self.joint_names = tuple(f"{joint}_{axis}" for joint in SMPL_JOINTS for axis in "xyz")
        self._y_up_to_z_up = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])[:3, :3]

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def limits(self) -> np.ndarray:
        """(69, 2) radians: the range poses are sampled from, and the model's valid input."""
        return np.tile([-self.spec.pose_range, self.spec.pose_range], (self.dof, 1))

    @property
    def joint_units(self) -> list[str]:
        return ["rad"] * self.dof

    @property
    def default_q(self) -> np.ndarray:
        return np.zeros(self.dof)

    def check_q(self, q) -> np.ndarray:
        """q as (B, 69) float64; InputError naming the component outside the pose range."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        if q.shape[1] != self.dof:
            raise InputError(f"q has {q.shape[1]} values, a SMPL body pose has {self.dof}")
        outside = np.abs(q) > self.spec.pose_range + 1e-6
        if outside.any() or not np.isfinite(q).all():
            row, col = np.argwhere(outside | ~np.isfinite(q))[0]
            raise InputError(f"q[{col}] = {q[row, col]:.4g} rad is outside the pose range of '{self.joint_names[col]}' "
                             f"[-{self.spec.pose_range:g}, {self.spec.pose_range:g}]")
        return q

    def vertices(self, q) -> np.ndarray:
        """(V, 3) float64 metres: the mesh in body pose q (69,), z-up."""
        import torch

        pose = torch.as_tensor(self.check_q(q)[:1], dtype=torch.float32)
        with torch.no_grad():
            vertices = self._model(body_pose=pose).vertices[0].numpy().astype(np.float64)
        return vertices @ self._y_up_to_z_up.T

    @cached_property
    def pelvis(self) -> np.ndarray:
        """(3,) metres: SMPL's rest pelvis joint in its canonical (y-up) frame, the centre its root rotates about
        (``redsdf.motion.amass``)."""
        import torch

        with torch.no_grad():
            return self._model(body_pose=torch.zeros(1, self.dof)).joints[0, 0].numpy().astype(np.float64)

    def posed(self, q) -> Body:
        return Body(self.name, (trimesh.Trimesh(self.vertices(q), self.faces, process=False),))

    def in_collision(self, q) -> bool:
        """SMPL poses are not tested for self-intersection (the paper took them from motion capture)."""
        return False

    def exact(self, x: np.ndarray, q) -> tuple[np.ndarray, np.ndarray]:
        """Exact signed distance (N,) and gradient (N, 3) of x (N, 3) metres to the body in pose q."""
        from redsdf.geometry.exact import ExactDistance

        return ExactDistance(self.posed(q))(x)

    @cached_property
    def _reference_vertices(self) -> np.ndarray:
        rng = np.random.default_rng(0)
        poses = rng.uniform(-self.spec.pose_range, self.spec.pose_range, size=(16, self.dof))
        poses[0] = 0
        return np.concatenate([self.vertices(q) for q in poses])

    @cached_property
    def fingerprint(self) -> str:
        digest = hashlib.sha256(json.dumps(self.spec.to_dict(), sort_keys=True).encode())
        digest.update(fingerprint_grid(self.vertices(self.default_q), 4).astype(np.float32).tobytes())
        return digest.hexdigest()[:16]

    def describe(self) -> dict:
        return {"name": self.name, "kind": "smpl", "fingerprint": self.fingerprint, "centre": self.centre.tolist(),
                "radius": self.radius, "parts": 1, "faces": int(len(self.faces)), "joint_names": list(self.joint_names),
                "joint_limits": self.limits.tolist(), "joint_units": self.joint_units, "spec": self.spec.to_dict()}
