"""3D keypoints of a person from a body tracker, and where each tracker's keypoints sit on the default human.

A keypoint file (``.npz`` without pickle, or ``.json``) holds, for T frames of K named keypoints:

    format       str            "redsdf-keypoints"
    version      int            1
    names        (K,) str       the tracker's keypoint names (``FORMATS`` lists COCO-17, MediaPipe-33, Azure Kinect)
    positions    (T, K, 3) f32  metres, in one fixed frame (the camera's or the world's); NaN where not seen
    confidence   (T, K) f32     in [0, 1]; 0 where not seen
    timestamps   (T,) f64       seconds, increasing (the capture time of each frame)

JSON holds the same keys, ``positions`` as nested lists with ``null`` for a keypoint not seen.

Each format's names map to *landmarks* of the default human: a point fixed to one of its links (the URDF's
y-up link frames: x forward, y up along the limb's parent, z to the person's right), placed from the joint
origins (shoulders, elbows, wrists, hips, knees, ankles are exactly the URDF's joints) and the link meshes' extent
(the face, hands and feet).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from redsdf.atomic import atomic_path
from redsdf.errors import InputError

FORMAT, VERSION = "redsdf-keypoints", 1

# Landmark -> (link, offset in the link's frame, metres). Left and right differ in the sign of z.
_MIDDLE = {
    "pelvis": ("middle_pelvis", (0.0, 0.0, 0.0)),
    "spine_navel": ("middle_abdomen", (0.0, 0.10, 0.0)),
    "spine_chest": ("middle_thorax", (0.0, 0.12, 0.0)),
    "neck": ("middle_head", (0.0, 0.0, 0.0)),
    "head": ("middle_head", (0.0, 0.15, 0.0)),
    "nose": ("middle_head", (0.09, 0.12, 0.0)),
}
_SIDED = {  # offsets for the right side; the left mirrors z
    "clavicle": ("middle_thorax", (0.0, 0.10, 0.09)),
    "shoulder": ("{side}_upperarm", (0.0, 0.0, 0.0)),
    "elbow": ("{side}_lowerarm", (0.0, 0.0, 0.0)),
    "wrist": ("{side}_hand", (0.0, 0.0, 0.0)),
    "hand": ("{side}_hand", (0.01, -0.07, 0.0)),
    "handtip": ("{side}_hand", (0.01, -0.16, 0.0)),
    "thumb": ("{side}_hand", (0.045, -0.09, 0.0)),
    "index": ("{side}_hand", (0.03, -0.15, 0.0)),
    "pinky": ("{side}_hand", (-0.015, -0.13, 0.0)),
    "hip": ("{side}_upperleg", (0.0, 0.0, 0.0)),
    "knee": ("{side}_lowerleg", (0.0, 0.0, 0.0)),
    "ankle": ("{side}_foot", (0.0, 0.0, 0.0)),
    "heel": ("{side}_foot", (-0.05, -0.065, 0.0)),
    "toe": ("{side}_foot", (0.19, -0.065, 0.0)),
    "eye": ("middle_head", (0.075, 0.15, 0.032)),
    "eye_inner": ("middle_head", (0.08, 0.15, 0.018)),
    "eye_outer": ("middle_head", (0.07, 0.15, 0.048)),
    "ear": ("middle_head", (0.0, 0.13, 0.085)),
    "mouth": ("middle_head", (0.08, 0.085, 0.022)),
}


def _landmarks() -> dict[str, tuple[str, np.ndarray]]:
    marks = {name: (link, np.array(offset)) for name, (link, offset) in _MIDDLE.items()}
    for name, (link, offset) in _SIDED.items():
        for side, sign in (("left", -1.0), ("right", 1.0)):
            marks[f"{side}_{name}"] = (link.format(side=side), np.array(offset) * (1.0, 1.0, sign))
    return marks


LANDMARKS = _landmarks()

COCO_17 = ("nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder", "left_elbow",
           "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee",
           "left_ankle", "right_ankle")
MEDIAPIPE_33 = ("nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
                "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
                "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
                "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip", "right_hip",
                "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel", "right_heel",
                "left_foot_index", "right_foot_index")
# Azure Kinect Body Tracking SDK's k4abt_joint_id_t, in its order (the ROS driver's marker id is
# body * 100 + this index).
AZURE_KINECT = ("PELVIS", "SPINE_NAVEL", "SPINE_CHEST", "NECK", "CLAVICLE_LEFT", "SHOULDER_LEFT", "ELBOW_LEFT",
                "WRIST_LEFT", "HAND_LEFT", "HANDTIP_LEFT", "THUMB_LEFT", "CLAVICLE_RIGHT", "SHOULDER_RIGHT",
                "ELBOW_RIGHT", "WRIST_RIGHT", "HAND_RIGHT", "HANDTIP_RIGHT", "THUMB_RIGHT", "HIP_LEFT", "KNEE_LEFT",
                "ANKLE_LEFT", "FOOT_LEFT", "HIP_RIGHT", "KNEE_RIGHT", "ANKLE_RIGHT", "FOOT_RIGHT", "HEAD", "NOSE",
                "EYE_LEFT", "EAR_LEFT", "EYE_RIGHT", "EAR_RIGHT")

_RENAMED = {"mouth_left": "left_mouth", "mouth_right": "right_mouth", "left_foot_index": "left_toe",
            "right_foot_index": "right_toe", "FOOT_LEFT": "left_toe", "FOOT_RIGHT": "right_toe"}


def _landmark_of(name: str) -> str:
    """The landmark of a tracker's keypoint name: COCO and MediaPipe names are ours but for a few; Azure's
    ``ELBOW_LEFT`` is ``left_elbow``."""
    if name in _RENAMED:
        return _RENAMED[name]
    if name.isupper():
        parts = name.lower().split("_")
        if parts[-1] in ("left", "right"):
            return f"{parts[-1]}_{'_'.join(parts[:-1])}"
        return "_".join(parts) if "_".join(parts) in LANDMARKS else parts[-1]
    return name


FORMATS: dict[str, tuple[str, ...]] = {"coco17": COCO_17, "mediapipe33": MEDIAPIPE_33, "azure-kinect": AZURE_KINECT}
MAPPINGS: dict[str, dict[str, str]] = {fmt: {n: _landmark_of(n) for n in names} for fmt, names in FORMATS.items()}
assert all(m in LANDMARKS for mapping in MAPPINGS.values() for m in mapping.values())


def landmarks_for(names, format: str | None = None) -> list[str]:
    """The landmark of each keypoint name (K,), by ``format``'s mapping or, with None, by the first format
    that knows every name; InputError naming the first unknown name."""
    names = list(names)
    formats = [format] if format else list(MAPPINGS)
    if format and format not in MAPPINGS:
        raise InputError(f"unknown keypoint format '{format}'; known: {', '.join(MAPPINGS)}")
    for fmt in formats:
        unknown = [n for n in names if n not in MAPPINGS[fmt]]
        if not unknown:
            return [MAPPINGS[fmt][n] for n in names]
    raise InputError(f"keypoint '{unknown[0]}' is not in {'format ' + format if format else 'any known format'} "
                     f"({', '.join(MAPPINGS)})")


@dataclass
class Keypoints:
    """T frames of K named 3D keypoints: ``positions`` (T, K, 3) metres (NaN where not seen), ``confidence``
    (T, K) in [0, 1], ``timestamps`` (T,) seconds."""

    names: tuple[str, ...]
    positions: np.ndarray
    confidence: np.ndarray
    timestamps: np.ndarray

    def __post_init__(self) -> None:
        self.names = tuple(str(n) for n in self.names)
        self.positions = np.asarray(self.positions, dtype=np.float32)
        self.confidence = np.asarray(self.confidence, dtype=np.float32)
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64)
        frames, count = len(self.timestamps), len(self.names)
        if count == 0 or len(set(self.names)) != count:
            raise InputError(f"keypoints need distinct names, got {count} names with {len(set(self.names))} distinct")
        if self.positions.shape != (frames, count, 3) or self.confidence.shape != (frames, count):
            raise InputError(f"keypoint positions must be ({frames}, {count}, 3) and confidence ({frames}, {count}) "
                             f"for {frames} timestamps and {count} names; got {self.positions.shape} and "
                             f"{self.confidence.shape}")
        if frames == 0:
            raise InputError("keypoints need at least one frame")
        if not np.isfinite(self.timestamps).all() or np.any(np.diff(self.timestamps) <= 0):
            raise InputError("keypoint timestamps must be finite and increasing")
        if np.isinf(self.positions).any() or np.isnan(self.confidence).any():
            raise InputError("keypoint positions hold infinite values or confidence holds NaN")
        unseen = np.isnan(self.positions).any(axis=2)
        self.confidence = np.where(unseen, 0.0, np.clip(self.confidence, 0.0, 1.0)).astype(np.float32)

    @property
    def frames(self) -> int:
        return len(self.timestamps)

    def frame(self, k: int) -> "Keypoints":
        """Frame k alone."""
        return Keypoints(self.names, self.positions[k:k + 1], self.confidence[k:k + 1], self.timestamps[k:k + 1])

    def transformed(self, pose: np.ndarray) -> "Keypoints":
        """The keypoints in another frame: x' = pose @ x for a (4, 4) pose (the camera's pose in the world)."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise InputError(f"a transform must be a finite 4 x 4 matrix, got shape {pose.shape}")
        moved = self.positions.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
        return Keypoints(self.names, moved, self.confidence, self.timestamps)


def write_keypoints(keypoints: Keypoints, path: str | os.PathLike) -> Path:
    """Write ``.npz`` or ``.json`` (by the suffix), under a temporary name renamed when complete."""
    path = Path(path)
    with atomic_path(path) as tmp:
        if path.suffix == ".json":
            positions = [[None if np.isnan(v).any() else v.tolist() for v in frame] for frame in keypoints.positions]
            values = {"format": FORMAT, "version": VERSION, "names": list(keypoints.names), "positions": positions,
                      "confidence": keypoints.confidence.tolist(), "timestamps": keypoints.timestamps.tolist()}
            tmp.write_text(json.dumps(values))
        elif path.suffix == ".npz":
            with open(tmp, "wb") as handle:
                np.savez(handle, format=FORMAT, version=VERSION, names=np.array(keypoints.names),
                         positions=keypoints.positions, confidence=keypoints.confidence,
                         timestamps=keypoints.timestamps)
        else:
            raise InputError(f"a keypoint file ends in .npz or .json, got '{path.name}'")
    return path


def read_keypoints(path: str | os.PathLike) -> Keypoints:
    """Read a keypoint file written by ``write_keypoints`` (or by hand in its format); one-line InputError for
    a missing, truncated or foreign file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"no keypoint file at {path}")
    try:
        if path.suffix == ".json":
            values = json.loads(path.read_text())
            positions = np.array([[[np.nan] * 3 if v is None else v for v in frame] for frame in values["positions"]],
                                 dtype=np.float64).reshape(len(values["timestamps"]), len(values["names"]), 3)
        else:
            with np.load(path, allow_pickle=False) as data:
                values = {k: data[k] for k in data.files}
            positions = values["positions"]
        if str(values["format"]) != FORMAT:
            raise InputError(f"{path} is not a keypoint file (format '{values['format']}')")
        return Keypoints(tuple(values["names"]), positions, np.asarray(values["confidence"], dtype=np.float64),
                         np.asarray(values["timestamps"], dtype=np.float64))
    except InputError:
        raise
    except Exception as exc:  # zip, JSON or key errors: a truncated or foreign file
        raise InputError(f"cannot read keypoint file {path}: {type(exc).__name__}: {exc}") from None
