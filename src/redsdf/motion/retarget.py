"""Recorded human motion (BVH) onto the default human: its joints found by name (built-in maps for CMU, Mixamo,
Biovision-style and redsdf's own skeletons, or a JSON map), each body segment turned to the recorded bone's
direction and twist, the root's path scaled by the skeletons' heights, and the person placed in the scene.

Per frame and segment, parents before children (pelvis, spine, head, clavicles, arms, hands, legs, feet), the
segment's goal is the recorded joint's rotation since a reference pose, turned the least so that the mannequin's
bone lies along the recorded bone. An upper arm's twist follows the plane its elbow bends in once it bends; a
thigh's too, then turned by the twist that best points both the shin and the foot (a small least-squares over
the leg's joints: the knee is a hinge and the ankle only pitches and rolls, so the thigh's twist turns the foot).
The joint angles that reach the goal from the parent segment as posed are solved analytically: three Euler angles
for a ball joint (hip, shoulder, thoracic and cervical spine), the elbow's swing and twist, one hinge angle (knee,
clavicle), two swing angles for the lumbar spine and wrist, the ankle's two with the roll nearer the recorded.
Of the two solutions and the turns by 2 pi, the one inside the body's limits, then the nearest the frame before,
is kept; what is still outside is clamped, counted and named in the report and a warning.

Most bones match the recorded direction itself: the spine's, the upper and lower arm's and leg's between joints,
the hand's from the wrist to the palm and the foot's from the ankle to its ball (``bvh.bone_tips``). The head and
the clavicles, whose ends sit where each skeleton's author put them, match it relative to the reference pose,
where their joints are zero. The reference pose is the file's rest pose if it stands upright, else the clip's
most upright frame (some exporters lay every bone along its own x axis at rest).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from redsdf.errors import InputError
from redsdf.geometry.articulated import ArticulatedBody, load_articulated, load_human
from redsdf.motion.bvh import SIDES, Recording, read_bvh, resolve_roles
from redsdf.motion.clip import Clip
from redsdf.motion.pick_place import PickPlaceConfig, made_for
from redsdf.motion.segments import SegmentSolver

log = logging.getLogger(__name__)

PLACES = ("recorded", "in-place", "table", "past-table")


@dataclass
class RetargetConfig:
    """How a recording becomes a clip of the default human."""

    fps: float = PickPlaceConfig.fps  # frames per second of the clip: the generated clips' (the authors' 30 Hz)
    place: str = "recorded"  # recorded: the file's floor and axes (its up axis to z, the actor's first facing to
    # +x); in-place: the pelvis kept over the origin; table: that, across the shared-workspace table facing the
    # robot where the generated clips stand; past-table: the path laid along the table's far side
    hinge_bend: tuple[float, float] = (0.17, 0.52)  # radians: an elbow or knee bent less than the first takes its
    # upper bone's twist from the recorded rotation, more than the second from the plane it bends in
    scene: PickPlaceConfig = field(default_factory=PickPlaceConfig)  # the table and where people stand at it

    def __post_init__(self) -> None:
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise InputError(f"the clip's frame rate must be positive, got {self.fps}")
        if self.place not in PLACES:
            raise InputError(f"place must be one of {', '.join(PLACES)}; got '{self.place}'")


@dataclass
class RetargetReport:
    """What an import did: the joint map used, the height ratio, the bone-direction error per segment and the joint
    values clamped to the body's limits."""

    joint_map: str
    scale: float  # metres of the default human per unit of the file
    source_fps: float
    frames: int
    reference: str  # "rest pose" or "frame K": the pose whose relative segments are the body's zero
    bone_error_deg: dict[str, tuple[float, float, float]]  # segment link: mean, 95th percentile and max, degrees
    clamped: dict[str, tuple[int, float]]  # joint: frames clamped, the most it was past its limit (radians)

    def to_dict(self) -> dict:
        return {"joint_map": self.joint_map, "scale": self.scale, "source_fps": self.source_fps,
                "frames": self.frames, "reference": self.reference,
                "bone_error_deg": {k: list(v) for k, v in self.bone_error_deg.items()},
                "clamped": {k: list(v) for k, v in self.clamped.items()}}


# --- the retargeting ---------------------------------------------------------------------------------------------


def import_bvh(path: str | os.PathLike, config: RetargetConfig | None = None, joint_map: dict[str, str] | None = None,
               body: ArticulatedBody | None = None) -> tuple[Clip, RetargetReport]:
    """The BVH file ``path`` as a clip of the default human and the import's report."""
    recording = read_bvh(path)
    return retarget(recording, config, joint_map, body, source=str(path))


def import_bvh_files(source: str | os.PathLike, out: str | os.PathLike, config: RetargetConfig | None = None,
                     joint_map: dict[str, str] | None = None,
                     height: float | None = None) -> list[tuple[Path, RetargetReport]]:
    """Every BVH file ``source`` names (a file, or a folder's ``*.bvh``) as a clip ``out``/<its name>.npz of the
    default human scaled to ``height`` metres (None: its own 1.787 m), and the reports with the config in
    ``out``/bvh-import.json. Returns (clip path, report) per file."""
    from dataclasses import asdict

    from redsdf.atomic import write_text
    from redsdf.motion.clip import write_clip

    config = config or RetargetConfig()
    source, out = Path(source), Path(out)
    files = sorted(source.glob("*.bvh")) + sorted(source.glob("*.BVH")) if source.is_dir() else [source]
    if not files:
        raise InputError(f"no BVH files (*.bvh) in {source}")
    body = load_human(height)
    done = []
    for file in files:
        clip, report = import_bvh(file, config, joint_map, body)
        done.append((write_clip(clip, out / f"{file.stem}.npz"), report))
    settings = {k: v for k, v in asdict(config).items() if k != "scene"}
    record_path = out / "bvh-import.json"  # one entry per clip, kept across imports into the same folder
    try:
        record = json.loads(record_path.read_text())
    except (OSError, ValueError):
        record = {}
    clips = record.get("clips", {}) if isinstance(record, dict) else {}
    for file, (path, report) in zip(files, done):
        clips[path.name] = {"bvh": str(file), "config": settings, **report.to_dict()}
        if joint_map is not None:  # the roles given rather than the built-in map's name
            clips[path.name]["joint_map"] = joint_map
    write_text(record_path, json.dumps({"clips": clips}, indent=1))
    return done


def retarget(recording: Recording, config: RetargetConfig | None = None, joint_map: dict[str, str] | None = None,
             body: ArticulatedBody | None = None, source: str = "the recording") -> tuple[Clip, RetargetReport]:
    """``recording`` resampled to the config's rate and retargeted onto ``body`` (the default human)."""
    config = config or RetargetConfig()
    body = body or load_articulated("human")
    map_name, roles = resolve_roles(recording, joint_map, source)
    motion = recording.resampled(config.fps)
    world_rotation, world_position = motion.posed()
    rest_rotation, rest_position = recording.rest().posed()
    up = _up_axis(world_position, roles)
    reference, rest_stands = _reference(rest_position[0], world_position, roles, up)
    ref_rotation = rest_rotation[0] if rest_stands else world_rotation[reference]
    ref_position = rest_position[0] if rest_stands else world_position[reference]
    turn = _to_chain(up, ref_position, roles)  # (3, 3) the file's world -> the body's y-up, x-forward frame
    rotation = turn @ world_rotation  # (T, J, 3, 3) each joint's frame (the file's axes) -> the body's frame
    position = world_position @ turn.T  # (T, J, 3) file units
    ref_rotation, ref_position = turn @ ref_rotation, ref_position @ turn.T
    solver = SegmentSolver(body, motion, roles, config.hinge_bend)
    pelvis = solver.pelvis(rotation, ref_rotation, ref_position)
    q, clamped = solver.solve(pelvis, rotation, position, ref_rotation, ref_position)
    scale = _height(body) / _source_height(recording, roles)
    root = _root(body, pelvis, position, roles, scale)
    root = place(root, config)
    errors = bone_errors(body, q, pelvis, solver.directions(rotation, position), solver.vectors)
    clip = Clip(config.fps, body.joint_names, q, root, body="human", height_m=made_for(body))
    report = RetargetReport(map_name, float(scale), float(recording.fps), clip.frames,
                            "rest pose" if rest_stands else f"frame {reference}", errors, clamped)
    if clamped:
        log.warning("%s: clamped to the body's limits: %s", source, ", ".join(
            f"{j} in {n} of {clip.frames} frames (up to {m:.2f} rad past)" for j, (n, m) in clamped.items()))
    return clip, report


def _up_axis(position: np.ndarray, roles: dict[str, int]) -> np.ndarray:
    """(3,) the file's up axis: the signed coordinate axis nearest the mean direction from the feet to the neck."""
    feet = (position[:, roles["LeftFoot"]] + position[:, roles["RightFoot"]]) / 2
    rise = position[:, roles["Neck"]] - feet
    mean = (rise / np.maximum(np.linalg.norm(rise, axis=1, keepdims=True), 1e-12)).mean(axis=0)
    return _snap(mean)


def _snap(vector: np.ndarray, exclude: int | None = None) -> np.ndarray:
    """The signed coordinate axis nearest ``vector`` (3,), other than axis ``exclude``."""
    magnitude = np.abs(vector).astype(float)
    if exclude is not None:
        magnitude[exclude] = -1
    k = int(np.argmax(magnitude))
    axis = np.zeros(3)
    axis[k] = 1.0 if vector[k] >= 0 else -1.0
    return axis


def _standing(position: np.ndarray, roles: dict[str, int], up: np.ndarray) -> np.ndarray:
    """(T,) how upright poses (T, J, 3) stand: the least, over the trunk (hips to neck, up) and each thigh and
    shin (down), of the bone's cosine with the vertical; 1 for a person standing straight."""
    def along(start: str, end: str, sign: float) -> np.ndarray:
        bone = position[:, roles[end]] - position[:, roles[start]]
        return sign * (bone @ up) / np.maximum(np.linalg.norm(bone, axis=1), 1e-12)

    parts = [along("Hips", "Neck", 1.0)] + [along(f"{s}{a}", f"{s}{b}", -1.0) for s in SIDES
                                            for a, b in (("UpLeg", "Leg"), ("Leg", "Foot"))]
    return np.min(parts, axis=0)


def _reference(rest: np.ndarray, position: np.ndarray, roles: dict[str, int], up: np.ndarray) -> tuple[int, bool]:
    """(the most upright frame, whether the rest pose stands upright: cosines of 0.9 and more)."""
    rest_stands = bool(_standing(rest[None], roles, up)[0] > 0.9)
    return int(np.argmax(_standing(position, roles, up))), rest_stands


def _to_chain(up: np.ndarray, ref_position: np.ndarray, roles: dict[str, int]) -> np.ndarray:
    """(3, 3) rotation from the file's world to the body's own frame (x forward, y up, z to the right): the up
    axis to y, and the coordinate axis nearest the reference pose's facing (up x the hips' left-to-right) to x."""
    right = ref_position[roles["RightUpLeg"]] - ref_position[roles["LeftUpLeg"]]
    forward = _snap(np.cross(up, right), exclude=int(np.argmax(np.abs(up))))
    turn = np.stack([forward, up, np.cross(forward, up)])
    if np.linalg.det(turn) < 0:  # a left-handed file: not one BVH writes
        raise InputError("the file's axes are left-handed; BVH's are right-handed")
    return turn


def _height(body: ArticulatedBody) -> float:
    """Metres from the default human's ankles to the base of its neck: leg bones, hip joints to the pelvis, spine."""
    origin = {n: body.chain.joints[n].origin[:3, 3] for n in body.chain.joints}
    leg = np.mean([np.linalg.norm(origin[f"{s}_knee_Z"]) + np.linalg.norm(origin[f"{s}_ankle_Z"])
                   for s in ("left", "right")])
    hips = np.linalg.norm((origin["left_hip_Z"] + origin["right_hip_Z"]) / 2)
    spine = sum(np.linalg.norm(origin[n]) for n in ("middle_lumbar_Z", "middle_thoracic_Z", "middle_cervical_Z"))
    return float(leg + hips + spine)


def _source_height(recording: Recording, roles: dict[str, int]) -> float:
    """The same span of the recorded skeleton, in its units, from its bones' lengths (the rest offsets)."""
    def path(start: str, end: str) -> np.ndarray:  # (k, 3) the offsets from role ``start`` down to ``end``
        steps, joint = [], roles[end]
        while joint != roles[start]:
            if joint < 0:
                raise InputError(f"the joint map's {end} ({recording.names[roles[end]]}) is not below its {start} "
                                 f"({recording.names[roles[start]]})")
            steps.append(recording.offsets[joint])
            joint = recording.parents[joint]
        return np.array(steps).reshape(-1, 3)

    leg = np.mean([np.linalg.norm(path(f"{s}UpLeg", f"{s}Foot"), axis=1).sum() for s in SIDES])
    hips = np.linalg.norm((path("Hips", "LeftUpLeg").sum(axis=0) + path("Hips", "RightUpLeg").sum(axis=0)) / 2)
    spine = np.linalg.norm(path("Hips", "Neck"), axis=1).sum()
    height = float(leg + hips + spine)
    if not height > 0:
        raise InputError("the recorded skeleton has no length from its feet to its neck")
    return height


def _root(body: ArticulatedBody, pelvis: np.ndarray, position: np.ndarray, roles: dict[str, int],
          scale: float) -> np.ndarray:
    """(T, 4, 4) world poses (z up) of the body frame: the mannequin's hip centre where the recorded one is,
    scaled about the file's origin (its floor stays the floor)."""
    origin = body.chain.joints
    hips_local = (origin["left_hip_Z"].origin[:3, 3] + origin["right_hip_Z"].origin[:3, 3]) / 2  # pelvis frame
    hips = scale * (position[:, roles["LeftUpLeg"]] + position[:, roles["RightUpLeg"]]) / 2  # (T, 3) y up
    pelvis_origin = hips - pelvis @ hips_local
    base = body.base[:3, :3]
    root = np.tile(np.eye(4), (len(pelvis), 1, 1))
    root[:, :3, :3] = base @ pelvis @ base.T
    root[:, :3, 3] = pelvis_origin @ base.T
    return root


def place(root: np.ndarray, config: RetargetConfig) -> np.ndarray:
    """Root poses (T, 4, 4), world z up, moved as ``config.place`` says (see RetargetConfig)."""
    root = root.copy()
    if config.place == "recorded":
        return root
    if config.place in ("in-place", "table"):
        root[:, :2, 3] = 0.0
    if config.place == "in-place":
        return root
    scene = config.scene
    stance = np.array([scene.table_centre[0] + scene.table_half_extents[0] + np.mean(scene.stand_gap),
                       scene.table_centre[1]])
    if config.place == "table":  # facing -x, the robot, at the first frame
        forward = root[0, :2, 0]
        yaw = np.pi - np.arctan2(forward[1], forward[0])
        centre = np.zeros(2)
    else:  # the travel from the first to the last frame along the far side, whichever way needs less turn
        travel = root[-1, :2, 3] - root[0, :2, 3]
        if np.linalg.norm(travel) < 0.5:
            raise InputError(f"past-table needs a clip that travels: this one's pelvis moves "
                             f"{np.linalg.norm(travel):.2f} m from its first to its last frame (at least 0.5)")
        heading = np.arctan2(travel[1], travel[0])
        yaw = min((np.pi / 2 - heading, -np.pi / 2 - heading), key=lambda a: abs(np.angle(np.exp(1j * a))))
        centre = (root[0, :2, 3] + root[-1, :2, 3]) / 2
    turn = np.eye(4)
    turn[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    root = turn @ root
    centre = turn[:2, :2] @ centre
    root[:, :2, 3] += stance - centre
    return root


def bone_errors(body: ArticulatedBody, q: np.ndarray, pelvis: np.ndarray, directions: dict[str, np.ndarray],
                vectors: dict[str, np.ndarray]) -> dict[str, tuple[float, float, float]]:
    """Per segment link: mean, 95th percentile and max over frames of the angle (degrees) between the body's bone
    (``vectors``, link frame) posed by its own kinematics at ``q`` (T, 36) with the pelvis turned by ``pelvis``
    (T, 3, 3) and the recorded bone ``directions`` (T, 3), both in the y-up frame."""
    poses = body.chain.forward(torch.from_numpy(np.asarray(q, dtype=np.float64))).numpy()  # (T, L, 4, 4) pelvis frame
    errors = {}
    for link, direction in directions.items():
        bone = pelvis @ poses[:, body.chain.link_index[link], :3, :3] @ vectors[link]
        cosine = np.clip(np.sum(bone * direction, axis=1), -1.0, 1.0)
        angle = np.degrees(np.arccos(cosine))
        errors[link] = (round(float(angle.mean()), 3), round(float(np.percentile(angle, 95)), 3),
                        round(float(angle.max()), 3))
    return errors
