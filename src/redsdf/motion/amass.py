"""AMASS motion-capture clips (SMPL or SMPL-H fits, ``.npz``) as redsdf clips of a SMPL body, for users who have
AMASS and the SMPL model files (both licence-gated; redsdf ships neither).

An AMASS file holds ``poses`` (T, 72 or 156) axis-angle radians, the first three the root orientation and the
next 69 SMPL's 23 body joints; ``trans`` (T, 3) metres; ``mocap_framerate``. SMPL rotates the body about its
pelvis joint j0 and then translates it, in a y-up canonical frame that AMASS's root orientation turns into its
z-up world; ``SmplBody`` answers in the canonical frame turned z-up (Rx(90 deg)). So a clip's root pose is

    root = T(trans + j0) R(root_orient) T(-j0) Rx(90 deg)^T.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from redsdf.errors import InputError
from redsdf.motion.clip import Clip

BODY_POSE = slice(3, 72)  # SMPL's 23 body joints x 3 in an AMASS poses row (SMPL-H's hands follow, unused)


def amass_clip(poses: np.ndarray, trans: np.ndarray, fps: float, pelvis: np.ndarray, joint_names,
               every: int = 1) -> Clip:
    """A clip of a SMPL body from AMASS arrays: ``poses`` (T, >= 72) radians, ``trans`` (T, 3) metres, ``fps``
    frames per second, ``pelvis`` (3,) SMPL's rest pelvis joint in its canonical frame, metres; every
    ``every``-th frame kept (120 Hz capture -> 30 Hz with 4)."""
    poses, trans = np.asarray(poses, dtype=np.float64), np.asarray(trans, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] < 72 or trans.shape != (len(poses), 3):
        raise InputError(f"AMASS poses must be (T, 72 or more) with trans (T, 3); got {poses.shape} and {trans.shape}")
    if every < 1:
        raise InputError(f"every must be a positive frame step, got {every}")
    poses, trans = poses[::every], trans[::every]
    turn = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])  # canonical y-up -> z-up
    pelvis = np.asarray(pelvis, dtype=np.float64)
    roots = np.empty((len(poses), 4, 4))
    for k, (rotvec, shift) in enumerate(zip(poses[:, :3], trans)):
        rotate = np.eye(4)
        rotate[:3, :3] = _rotation(rotvec)
        roots[k] = _translation(shift + pelvis) @ rotate @ _translation(-pelvis) @ turn.T
    return Clip(fps / every, tuple(joint_names), poses[:, BODY_POSE], roots, body="smpl")


def read_amass(path: str | os.PathLike, body, every: int = 1) -> Clip:
    """The AMASS file ``path`` as a clip of ``body`` (a ``SmplBody`` built from the user's model files)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"AMASS file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            poses, trans = data["poses"], data["trans"]
            fps = float(data["mocap_framerate"] if "mocap_framerate" in data.files else data["mocap_frame_rate"])
    except KeyError as exc:
        raise InputError(f"{path} is not an AMASS clip: it lacks {exc}") from None
    except Exception as exc:
        raise InputError(f"cannot read AMASS file {path}: {type(exc).__name__}: {exc}") from None
    return amass_clip(poses, trans, fps, body.pelvis, body.joint_names, every)


def _rotation(rotvec: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of an axis-angle vector (3,) radians (Rodrigues)."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    return trimesh.transformations.rotation_matrix(angle, rotvec / angle)[:3, :3]


def _translation(shift: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = shift
    return pose
