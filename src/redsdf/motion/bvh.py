"""BVH motion capture files (Biovision hierarchy): read through bvhio into arrays, posed by forward kinematics,
resampled to another frame rate, and the default human's clips written back as BVH of its own skeleton.

A BVH joint's rotation channels compose in the order they are listed, each about the joint's own axes after the
ones before (intrinsic), and its rotation turns the offsets of its children; the root's position channels place it
in the file's world. Units are the file's own (centimetres, inches, metres: the retargeting scales by height).

The exporter writes the default human with one BVH joint per group of its URDF joints at one place (``left_hip``
carries left_hip_Z, left_hip_X and left_hip_Y), y up, facing +x, in metres: the rest pose (every channel zero) is
the body's zero pose, so a clip -> BVH -> clip round trip returns the same joint values.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from redsdf.atomic import atomic_path
from redsdf.errors import InputError
from redsdf.motion.clip import Clip

AXIS_LETTERS = "XYZ"


@dataclass
class Recording:
    """A BVH file's skeleton and motion as arrays; J joints in the file's (depth-first) order, T frames."""

    names: tuple[str, ...]  # (J,) joint names as written in the file
    parents: np.ndarray  # (J,) int, each joint's parent index, -1 for the root; parents come before children
    offsets: np.ndarray  # (J, 3) rest offset of each joint in its parent's frame, file units
    tips: np.ndarray  # (J, 3) each joint's bone tip in its own frame: its one child's offset, the mean of its
    # children's, or its end site; zero where all of those are zero
    rotations: np.ndarray  # (T, J, 4) local rotations as quaternions (x, y, z, w), relative to the rest pose
    translations: np.ndarray  # (T, J, 3) local translations: the offset, or the joint's position channels
    fps: float  # frames per second

    @property
    def frames(self) -> int:
        return len(self.rotations)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def rest(self) -> "Recording":
        """The skeleton in its rest pose (every rotation channel zero), as a one-frame recording."""
        identity = np.tile([0.0, 0.0, 0.0, 1.0], (1, len(self.names), 1))
        return Recording(self.names, self.parents, self.offsets, self.tips, identity, self.offsets[None].copy(),
                         self.fps)

    def posed(self) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: world rotations (T, J, 3, 3) and world positions (T, J, 3) of every joint, file
        units; a bone runs from its joint to its child's position."""
        local = Rotation.from_quat(self.rotations.reshape(-1, 4)).as_matrix().reshape(self.frames, -1, 3, 3)
        world_rotation = np.empty_like(local)
        world_position = np.empty((self.frames, len(self.names), 3))
        for j, parent in enumerate(self.parents):
            if parent < 0:
                world_rotation[:, j], world_position[:, j] = local[:, j], self.translations[:, j]
                continue
            world_rotation[:, j] = world_rotation[:, parent] @ local[:, j]
            world_position[:, j] = world_position[:, parent] + np.einsum(
                "tab,tb->ta", world_rotation[:, parent], self.translations[:, j])
        return world_rotation, world_position

    def resampled(self, fps: float) -> "Recording":
        """The motion at ``fps`` frames per second: frame k at k / fps seconds for every such time within the
        recording (0 to (T - 1) / its fps); rotations slerped, translations interpolated linearly."""
        if not (np.isfinite(fps) and fps > 0):
            raise InputError(f"the frame rate to resample to must be positive, got {fps}")
        count = resampled_frames(self.frames, self.fps, fps)
        source_times = np.arange(self.frames) / self.fps
        times = np.minimum(np.arange(count) / fps, source_times[-1])
        if self.frames == 1:
            return Recording(self.names, self.parents, self.offsets, self.tips, np.repeat(self.rotations, count, 0),
                             np.repeat(self.translations, count, 0), fps)
        rotations = np.stack([Slerp(source_times, Rotation.from_quat(self.rotations[:, j]))(times).as_quat()
                              for j in range(len(self.names))], axis=1)
        position = times * self.fps
        below = np.minimum(np.floor(position).astype(int), self.frames - 2)
        weight = (position - below)[:, None, None]
        translations = (1 - weight) * self.translations[below] + weight * self.translations[below + 1]
        return Recording(self.names, self.parents, self.offsets, self.tips, rotations, translations, fps)


def load_bvhio():
    """The bvhio module, imported without PyGLM's notice that bvhio imports it by its old name."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        import bvhio
    return bvhio


def resampled_frames(frames: int, source_fps: float, fps: float) -> int:
    """How many frames at ``fps`` a recording of ``frames`` at ``source_fps`` covers: every k / fps up to its last
    frame's time. A frame time written with few digits (0.0333333 for 30 Hz) is forgiven a hundredth of a frame."""
    return int(np.floor((frames - 1) * fps / source_fps + 0.01)) + 1


# --- reading -----------------------------------------------------------------------------------------------------


def read_bvh(path: str | os.PathLike) -> Recording:
    """The BVH file ``path`` as a Recording; InputError naming the problem for a missing, empty, truncated or
    malformed file."""
    bvhio = load_bvhio()
    path = Path(path)
    _check_bvh_text(path)
    try:
        container = bvhio.readAsBvh(str(path))
    except SyntaxError as exc:  # bvhio's message, with the line number it keeps in the second argument
        where = exc.args[1][1] if len(exc.args) > 1 and isinstance(exc.args[1], tuple) else "?"
        raise InputError(f"{path} is not a valid BVH file: {exc.args[0]} (line {where})") from None
    except (ValueError, IndexError) as exc:
        raise InputError(f"{path} is not a valid BVH file: {type(exc).__name__}: {exc}") from None
    layout = [joint for joint, _, _ in container.Root.layout()]
    index = {id(joint): k for k, joint in enumerate(layout)}
    parents = np.full(len(layout), -1)
    for joint in layout:
        for child in joint.Children:
            parents[index[id(child)]] = index[id(joint)]
    offsets = np.array([tuple(joint.Offset) for joint in layout], dtype=np.float64)
    tips = np.array([_tip(joint) for joint in layout])
    rotations = np.array([[(k.Rotation.x, k.Rotation.y, k.Rotation.z, k.Rotation.w) for k in joint.Keyframes]
                          for joint in layout], dtype=np.float64).transpose(1, 0, 2)
    translations = np.array([[tuple(k.Position) for k in joint.Keyframes] for joint in layout],
                            dtype=np.float64).transpose(1, 0, 2)
    if not (np.isfinite(rotations).all() and np.isfinite(translations).all() and np.isfinite(offsets).all()):
        raise InputError(f"{path} holds NaN or infinite values")
    if not container.FrameTime > 0:
        raise InputError(f"{path} has frame time {container.FrameTime}; it must be positive")
    fps = 1.0 / container.FrameTime
    if abs(fps - round(fps)) < 1e-4 * fps:  # 0.033333 s, a frame time written with few digits, is 30 Hz
        fps = float(round(fps))
    return Recording(tuple(j.Name for j in layout), parents, offsets, tips, rotations, translations, fps)


def _check_bvh_text(path: Path) -> None:
    """What bvhio does not check before it reads (it loops for ever on a file that ends early): the file exists,
    is text, starts with HIERARCHY, has a MOTION section and at least as many frame lines as it announces."""
    if not path.is_file():
        raise InputError(f"BVH file not found: {path}")
    try:
        lines = [line.split() for line in path.read_text().splitlines()]
    except UnicodeDecodeError:
        raise InputError(f"{path} is not a BVH file (not text)") from None
    lines = [tokens for tokens in lines if tokens]
    if not lines or lines[0] != ["HIERARCHY"]:
        raise InputError(f"{path} is not a BVH file: it does not start with HIERARCHY")
    motion = next((k for k, tokens in enumerate(lines) if tokens == ["MOTION"]), None)
    if motion is None or len(lines) < motion + 3 or lines[motion + 1][0] != "Frames:":
        raise InputError(f"{path} is not a complete BVH file: no MOTION section with 'Frames: N'")
    try:
        frames = int(lines[motion + 1][1])
    except (IndexError, ValueError):
        raise InputError(f"{path}: cannot read the frame count '{' '.join(lines[motion + 1])}'") from None
    present = len(lines) - motion - 3
    if frames < 1 or present < frames:
        raise InputError(f"{path} announces {frames} frames but holds {present}: the file is truncated or empty")


def _tip(joint) -> tuple[float, float, float]:
    """(3,) where a bvhio joint's bone ends in its own frame: its child's offset (the mean of several) or its
    end site."""
    if joint.Children:
        return tuple(np.mean([tuple(child.Offset) for child in joint.Children], axis=0))
    return tuple(joint.EndSite)


# --- joint maps ------------------------------------------------------------------------------------------------

SIDES = ("Left", "Right")
REQUIRED = ("Hips", "Spine", "Neck", "Head") + tuple(f"{s}{p}" for s in SIDES for p in
                                                     ("Arm", "ForeArm", "UpLeg", "Leg", "Foot"))
OPTIONAL = ("Chest",) + tuple(f"{s}{p}" for s in SIDES for p in ("Shoulder", "Hand", "Toe"))
ROLES = REQUIRED + OPTIONAL  # what a joint map names: Spine is the mid back, Chest the joint the shoulders hang on


def _sided(names: dict, lower: bool = False) -> dict[str, tuple[str, ...]]:
    """A joint map from one side's names: '{s}' stands for Left or Right (left or right with ``lower``)."""
    out = {}
    for role, candidates in names.items():
        for side in SIDES if "{s}" in role else ("",):
            written = side.lower() if lower else side
            out[role.format(s=side)] = tuple(c.format(s=written) for c in candidates)
    return out


_LIMBS = {"{s}Arm": ("{s}Arm",), "{s}ForeArm": ("{s}ForeArm",), "{s}Hand": ("{s}Hand",), "{s}UpLeg": ("{s}UpLeg",),
          "{s}Leg": ("{s}Leg",), "{s}Foot": ("{s}Foot",), "{s}Shoulder": ("{s}Shoulder",)}
# Built-in joint maps (role -> the file's joint name, the first found of several), tried in this order; a name is
# matched without case and without a namespace prefix (mixamorig:Hips is Hips).
JOINT_MAPS = {
    "redsdf": _sided({"Hips": ("middle_pelvis",), "Spine": ("middle_thoracic",), "Chest": ("middle_thoracic",),
                      "Neck": ("middle_cervical",), "Head": ("middle_cervical",),
                      "{s}Shoulder": ("{s}_clavicle_joint",), "{s}Arm": ("{s}_shoulder",),
                      "{s}ForeArm": ("{s}_elbow",), "{s}Hand": ("{s}_wrist",), "{s}UpLeg": ("{s}_hip",),
                      "{s}Leg": ("{s}_knee",), "{s}Foot": ("{s}_ankle",)}, lower=True),
    "mixamo": _sided({"Hips": ("Hips",), "Spine": ("Spine1",), "Chest": ("Spine2",), "Neck": ("Neck",),
                      "Head": ("Head",), **_LIMBS, "{s}Toe": ("{s}ToeBase", "{s}Toe")}),
    "cmu": _sided({"Hips": ("Hips",), "Spine": ("Spine",), "Chest": ("Spine1",), "Neck": ("Neck",),
                   "Head": ("Head",), **_LIMBS, "{s}Toe": ("{s}ToeBase",)}),
    "biovision": _sided({"Hips": ("Hips",), "Spine": ("Chest2", "Chest"), "Chest": ("Chest2", "Chest"),
                         "Neck": ("Neck",), "Head": ("Head",), "{s}Shoulder": ("{s}Collar",),
                         "{s}Arm": ("{s}UpArm", "{s}Shoulder"), "{s}ForeArm": ("{s}LowArm", "{s}Elbow"),
                         "{s}Hand": ("{s}Hand", "{s}Wrist"), "{s}UpLeg": ("{s}UpLeg", "{s}Hip"),
                         "{s}Leg": ("{s}LowLeg", "{s}Knee"), "{s}Foot": ("{s}Foot", "{s}Ankle"),
                         "{s}Toe": ("{s}Toe", "{s}ToeBase")}),
}


def _plain(name: str) -> str:
    return name.rsplit(":", 1)[-1].lower()


def read_joint_map(path: str | os.PathLike) -> dict[str, str]:
    """A JSON joint map: an object from roles (``ROLES``) to the file's joint names."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"joint map not found: {path}")
    try:
        values = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"joint map {path} is not JSON: {exc}") from None
    if not isinstance(values, dict) or not all(isinstance(v, str) for v in values.values()):
        raise InputError(f"joint map {path} must be a JSON object of role: joint name")
    unknown = sorted(set(values) - set(ROLES))
    if unknown:
        raise InputError(f"joint map {path} names unknown roles {', '.join(unknown)}; roles are {', '.join(ROLES)}")
    return values


def resolve_roles(recording: Recording, joint_map: dict[str, str] | None = None, source: str = "the file"
                  ) -> tuple[str, dict[str, int]]:
    """(map name, role -> joint index) for ``recording``: ``joint_map`` if given, else the first built-in map
    whose roles it all has (hands, toes and clavicles may be missing); InputError listing its joints if none."""
    by_name = {_plain(n): k for k, n in enumerate(recording.names)}
    if joint_map is not None:
        missing = [r for r in REQUIRED if r not in joint_map]
        absent = [n for n in joint_map.values() if _plain(n) not in by_name]
        if missing or absent:
            detail = f"lacks roles {', '.join(missing)}" if missing else f"names joints {', '.join(absent)} not in it"
            raise InputError(f"the joint map does not fit {source}: it {detail}; the file's joints are "
                             f"{', '.join(recording.names)}")
        return "given", {role: by_name[_plain(n)] for role, n in joint_map.items()}
    for name, candidates in JOINT_MAPS.items():
        found = {role: next((by_name[_plain(c)] for c in names if _plain(c) in by_name), None)
                 for role, names in candidates.items()}
        if all(found[r] is not None for r in found if r not in OPTIONAL or r == "Chest"):
            return name, {role: k for role, k in found.items() if k is not None}
    raise InputError(f"no built-in joint map ({', '.join(JOINT_MAPS)}) fits {source}; its joints are "
                     f"{', '.join(recording.names)}; give --joint-map FILE, a JSON object from the roles "
                     f"{', '.join(ROLES)} to those names")


# --- writing the default human -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExportJoint:
    """One BVH joint of the default human: the URDF joints it carries (at one place, in chain order)."""

    name: str  # the URDF joints' common name, without the axis letter (left_hip for left_hip_Z, _X, _Y)
    joints: tuple[str, ...]
    parent: int  # index of the BVH joint above, -1 for the root
    offset: np.ndarray  # (3,) metres, in the parent's frame (y up)
    link: str  # the link this joint's rotations turn (its last URDF joint's child)


def export_skeleton(body) -> list[ExportJoint]:
    """The default human's BVH skeleton: its root link as the root joint, then one joint per group of URDF joints
    that share a place and a name (``left_hip_Z``, ``left_hip_X``, ``left_hip_Y`` -> ``left_hip``)."""
    chain = body.chain
    root = chain.root
    skeleton = [ExportJoint(root, (), -1, np.zeros(3), root)]
    by_link = {root: 0}  # link -> the BVH joint that turns it (and the links fixed to it)
    for name in chain.joint_names:  # chain order: a joint's parent link is posed by joints listed before it
        joint = chain.joints[name]
        group = name.rsplit("_", 1)[0] if name[-2:] in ("_X", "_Y", "_Z") else name
        if joint.axis.tolist() not in ([1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]):
            raise InputError(f"joint {name} turns about {joint.axis}: BVH channels turn about the x, y or z axis")
        previous = skeleton[by_link[joint.parent]] if joint.parent in by_link else None
        if previous is not None and previous.name == group and not np.any(joint.origin[:3, 3]):
            skeleton[by_link[joint.parent]] = ExportJoint(group, previous.joints + (name,), previous.parent,
                                                          previous.offset, joint.child)
            by_link[joint.child] = by_link[joint.parent]
        else:
            skeleton.append(ExportJoint(group, (name,), by_link[joint.parent], joint.origin[:3, 3].copy(),
                                        joint.child))
            by_link[joint.child] = len(skeleton) - 1
    return skeleton


def write_bvh(clip: Clip, path: str | os.PathLike, body=None) -> Path:
    """Write ``clip`` of the default human (or ``body``) to ``path`` as BVH of its own skeleton, atomically: y up,
    the person facing +x at zero yaw, metres, the clip's frame rate."""
    bvhio = load_bvhio()
    from pyglm import glm
    from SpatialTransform import Pose

    from redsdf.geometry.articulated import load_articulated

    body = body or load_articulated("human")
    clip = clip.for_body(body.joint_names)
    path = Path(path)
    skeleton = export_skeleton(body)
    index = {n: k for k, n in enumerate(body.joint_names)}
    to_y_up = body.base[:3, :3].T  # the clip's world is z up; BVH's y up is the body's own (URDF) frame
    roots = clip.root.astype(np.float64)
    pelvis_rotation = to_y_up @ roots[:, :3, :3] @ body.base[:3, :3]  # (T, 3, 3) the root link in the y-up world
    pelvis_position = roots[:, :3, 3] @ to_y_up.T
    joints = []
    for k, part in enumerate(skeleton):
        bvh_joint = bvhio.BvhJoint(part.name, glm.vec3(*part.offset))
        if k == 0:
            rotation = pelvis_rotation
            bvh_joint.Channels = ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
        else:
            rotation = np.tile(np.eye(3), (clip.frames, 1, 1))
            for name in part.joints:
                axis = body.chain.joints[name].axis
                rotation = rotation @ Rotation.from_rotvec(np.outer(clip.q[:, index[name]], axis)).as_matrix()
            letters = [AXIS_LETTERS[int(np.argmax(np.abs(body.chain.joints[n].axis)))] for n in part.joints]
            # all three channels: bvhio writes Euler angles of its own choosing, which may need the third axis
            bvh_joint.Channels = [f"{a}rotation" for a in letters + [a for a in AXIS_LETTERS if a not in letters]]
        quats = Rotation.from_matrix(rotation).as_quat()
        positions = pelvis_position if k == 0 else np.repeat(part.offset[None], clip.frames, axis=0)
        bvh_joint.Keyframes = [Pose(glm.vec3(*p), glm.quat(w, x, y, z)) for p, (x, y, z, w) in zip(positions, quats)]
        bvh_joint.EndSite = glm.vec3(*_end_site(body, part.link))
        if part.parent >= 0:
            joints[part.parent].Children.append(bvh_joint)
        joints.append(bvh_joint)
    with atomic_path(path) as tmp:
        bvhio.writeBvh(str(tmp), bvhio.BvhContainer(joints[0], clip.frames, 1.0 / clip.fps), percision=9)
    return path


def _end_site(body, link: str) -> np.ndarray:
    """(3,) metres in ``link``'s frame: where a leaf bone of the default human ends (``bone_tips``), zero for the
    others."""
    return bone_tips(body).get(link, np.zeros(3))


def bone_tips(body) -> dict[str, np.ndarray]:
    """Where the default human's head, hands and feet end, (3,) metres in each link's frame: the top of the head,
    the middle of the palm and fingers (the grasp point), and the ball of the foot (on the sole, seven tenths of
    the way from the heel to the toes): the points the recorded head end, hand and toe joints stand for."""
    from redsdf.motion.pick_place import GRASP_POINT

    tips = {}
    for link, part in zip(body.link_names, body.links):
        vertices = part.vertices
        if link.endswith("head"):
            tips[link] = vertices[np.argmax(vertices[:, 1])].astype(np.float64)
        elif link.endswith("hand"):
            tips[link] = GRASP_POINT.astype(np.float64)
        elif link.endswith("foot"):
            heel, toes = vertices[:, 0].min(), vertices[:, 0].max()
            tips[link] = np.array([heel + 0.7 * (toes - heel), vertices[:, 1].min(), 0.0])
    return tips
