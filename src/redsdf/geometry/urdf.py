"""Robots from URDF files: joints, link geometry in link frames, and the named robots the project knows."""

from __future__ import annotations

import fnmatch
import logging
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from redsdf.errors import InputError, MeshError
from redsdf.geometry.bodies import clean_part, closed_pieces, example_robot_data_root, resolve_package_uri
from redsdf.geometry.kinematics import MOVABLE, Joint


@dataclass(frozen=True)
class BodySpec:
    """How to build an articulated body from a URDF; JSON-able, so datasets and checkpoints can rebuild it.

    Link and joint names accept shell patterns (``arm_right_*``).
    """

    urdf: str  # a URDF path, or a name: a preset below or a robot of example-robot-data (ur5, panda...)
    name: str = ""  # defaults to the URDF's file name
    exclude: tuple[str, ...] = ()  # links removed with everything below them ("the robot without its right arm")
    joints: tuple[str, ...] | None = None  # the configuration q; None: every movable joint that moves geometry
    hull_below: tuple[str, ...] = ()  # links whose subtree becomes one convex hull, fixed to the link (hands)
    up: str = "z"  # "y" for models built y-up (example-robot-data's human): turned to z-up
    range_fraction: float = 1.0  # the configuration space: this fraction of each joint's range on either side
    # of the reference pose (zero clipped into the limits); 1 is the URDF's limits
    limits: tuple[tuple[str, float, float], ...] = ()  # (joint, lower, upper) radians or metres, set after
    # range_fraction and within the URDF's: a configuration space of one's own (the poses of motion clips)
    scale: float = 1.0  # every link and joint offset scaled by this about the chain's root (a taller person)
    segments: tuple[tuple[str, float], ...] = ()  # (rigid-group frame, ratio): that group's links, and the
    # offsets of the joints they carry, scaled by the ratio too (longer legs); ``articulated.link_ratios``

    def __post_init__(self) -> None:
        if self.up not in ("y", "z"):
            raise ValueError(f"up must be 'y' or 'z', got '{self.up}'")
        if not 0 < self.range_fraction <= 1:
            raise ValueError(f"range_fraction must be in (0, 1], got {self.range_fraction}")
        if not self.scale > 0 or any(not ratio > 0 for _, ratio in self.segments):
            raise ValueError(f"scale and segment ratios must be positive, got {self.scale} and {self.segments}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "BodySpec":
        values = {k: v for k, v in values.items() if k != "kind"}
        for key in ("exclude", "hull_below"):
            values[key] = tuple(values.get(key, ()))
        values["limits"] = tuple((str(n), float(lo), float(hi)) for n, lo, hi in values.get("limits", ()))
        values["segments"] = tuple((str(n), float(r)) for n, r in values.get("segments", ()))
        if values.get("joints") is not None:
            values["joints"] = tuple(values["joints"])
        return cls(**values)


_TIAGO = "tiago_description/robots/tiago_dual.urdf"
_TIAGO_HANDS = ("hand_left_palm_link", "hand_right_palm_link")
# TIAGo++ has 129 links, 98 of them in its two five-finger hands; pybullet holds at most 128. Each hand becomes
# its palm plus one convex hull of its fingers (open, as at zero), fixed to the palm: 33 links with geometry.
PRESETS: dict[str, BodySpec] = {
    "tiago": BodySpec(_TIAGO, "tiago", hull_below=_TIAGO_HANDS,
                      joints=("torso_lift_joint", "arm_left_?_joint", "arm_right_?_joint", "head_?_joint")),
    # The paper's self-collision model (III-B): body and left arm, conditioned on the torso lift and the seven
    # left-arm joints; the right arm's points query it directly, the left arm's through the mirror y -> -y.
    "tiago-self": BodySpec(_TIAGO, "tiago-self", hull_below=_TIAGO_HANDS,
                           exclude=("arm_right_1_link",), joints=("torso_lift_joint", "arm_left_?_joint")),
    # example-robot-data's human: 36 revolute joints, y-up, 1.79 m tall; visual meshes only.
    "human": BodySpec("human_description/robots/human.urdf", "human", up="y"),
}


def resolve_urdf(name_or_path: str) -> Path:
    """A URDF on disk from a path, a preset's robot, or a robot name of example-robot-data (``ur5``)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    robots = example_robot_data_root() / "robots"
    if (robots / name_or_path).is_file():  # a path inside example-robot-data, as the presets give
        return robots / name_or_path
    if path.suffix == ".urdf" or os.sep in name_or_path:
        raise MeshError(f"URDF file not found: {path}")
    matches = sorted(robots.glob(f"*/*/{name_or_path}.urdf"))
    if not matches:
        known = sorted({p.stem for p in robots.glob("*/*/*.urdf")})
        raise MeshError(f"no URDF named '{name_or_path}' (not a file, not in example-robot-data); "
                        f"presets: {', '.join(PRESETS)}; example-robot-data has e.g. {', '.join(known[:12])}")
    return matches[0]


def spec_for(name_or_path: str, **overrides) -> BodySpec:
    """The preset of that name with ``overrides``, or a plain spec for any other URDF."""
    if name_or_path in PRESETS:
        base = PRESETS[name_or_path]
        return BodySpec(**{**asdict(base), **{k: v for k, v in overrides.items() if v not in (None, ())}})
    return BodySpec(urdf=name_or_path, **{k: v for k, v in overrides.items() if v is not None})


@dataclass
class ParsedURDF:
    """What the articulated body needs from a URDF: its joints and each link's geometry in the link frame."""

    path: Path
    joints: list[Joint]
    geometry: dict[str, list[trimesh.Trimesh]] = field(default_factory=dict)


def parse_urdf(path: Path) -> ParsedURDF:
    """Joints and visual geometry (meshes, boxes, cylinders, spheres) of a URDF; MeshError if it does not
    parse or names a mesh file that is missing."""
    import yourdfpy  # imported here: only URDF bodies need it

    logging.getLogger("yourdfpy").setLevel(logging.CRITICAL)  # it logs an error for every URDF version attribute
    try:
        robot = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=False).robot
    except Exception as exc:  # yourdfpy and lxml raise many types for malformed files
        raise MeshError(f"cannot parse URDF {path}: {exc}") from None
    if robot is None or not robot.joints:
        raise MeshError(f"cannot parse URDF {path}: no robot with joints in it")
    joints = [_joint(j) for j in robot.joints]
    geometry = {}
    for link in robot.links:
        meshes = [piece for v in link.visuals for piece in _visual_pieces(v, link.name, path)]
        if meshes:
            geometry[link.name] = meshes
    if not geometry:
        raise MeshError(f"URDF {path} has no visual geometry")
    return ParsedURDF(path=path, joints=joints, geometry=geometry)


def _joint(j) -> Joint:
    origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=np.float64)
    axis = np.array([1.0, 0, 0]) if j.axis is None else np.asarray(j.axis, dtype=np.float64)
    axis = axis / max(np.linalg.norm(axis), 1e-12)
    lower, upper = -np.pi, np.pi
    if j.type in ("revolute", "prismatic") and j.limit is not None and j.limit.lower is not None:
        lower, upper = float(j.limit.lower), float(j.limit.upper)
    mimic = None
    if j.mimic is not None:
        mimic = (j.mimic.joint, float(j.mimic.multiplier if j.mimic.multiplier is not None else 1.0),
                 float(j.mimic.offset or 0.0))
    kind = j.type if j.type in MOVABLE else "fixed"
    velocity = float("inf")
    if j.limit is not None and j.limit.velocity is not None and j.limit.velocity > 0:
        velocity = float(j.limit.velocity)
    return Joint(j.name, kind, j.parent, j.child, origin, axis, lower, upper, mimic, velocity)


def _visual_pieces(visual, link: str, urdf: Path) -> list[trimesh.Trimesh]:
    """One visual in its link's frame as its closed pieces, cleaned, open ones as their convex hulls
    (``closed_pieces``); none for geometry without faces."""
    geometry = visual.geometry
    if geometry.mesh is not None:
        file = Path(resolve_package_uri(geometry.mesh.filename, urdf.parent))
        if not file.is_file():
            raise MeshError(f"URDF {urdf}: link '{link}' names mesh {geometry.mesh.filename}, not found at {file}")
        mesh = trimesh.load(file, force="mesh", process=False)
        if geometry.mesh.scale is not None:
            mesh.apply_scale(np.broadcast_to(np.asarray(geometry.mesh.scale, dtype=np.float64), (3,)))
    elif geometry.box is not None:
        mesh = trimesh.creation.box(extents=geometry.box.size)
    elif geometry.cylinder is not None:
        mesh = trimesh.creation.cylinder(radius=geometry.cylinder.radius, height=geometry.cylinder.length)
    elif geometry.sphere is not None:
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=geometry.sphere.radius)
    else:
        return []
    if visual.origin is not None:
        mesh.apply_transform(np.asarray(visual.origin, dtype=np.float64))
    return closed_pieces(clean_part(mesh), hull_open=True)


def match_names(patterns: tuple[str, ...], names: list[str], what: str) -> list[str]:
    """Names matching any pattern, in ``names`` order; InputError for a pattern that matches none."""
    for pattern in patterns:
        if not fnmatch.filter(names, pattern):
            shown = ", ".join(names[:12]) + (f", ... ({len(names)} in all)" if len(names) > 12 else "")
            raise InputError(f"no {what} matches '{pattern}'; {what}s are: {shown}")
    return [n for n in names if any(fnmatch.fnmatchcase(n, p) for p in patterns)]
