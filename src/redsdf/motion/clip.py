"""Human motion clips: joint angles and the root pose per frame, one small ``.npz`` file per clip.

The format (version 1), every array without pickle so any NumPy reads it:

    format       str          "redsdf-clip"
    version      int          1
    fps          float        frames per second
    joint_names  (J,) str     the body's joints, in its ``joint_names`` order (the default human: 36)
    q            (T, J) f32   joint angles per frame, radians (metres for a prismatic joint)
    root         (T, 4, 4) f32  per frame, the pose of the body's base frame in the world: world = root @ body
    body         str          the body the clip is for ("human": example-robot-data's; "smpl": a SMPL body)

The body frame is the one ``ArticulatedBody.link_poses`` answers in (the default human turned z-up, facing +x,
the pelvis at the origin, the soles 1.056 m below it).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from redsdf.atomic import atomic_path
from redsdf.errors import InputError

FORMAT, VERSION = "redsdf-clip", 1
SUFFIX = ".npz"
LIMIT_TOLERANCE = 1e-6  # radians or metres past a limit that still count as on it, as the kinematics' own check (a
# float32 clip holds a limit to about 1e-7)


@dataclass
class Clip:
    """One motion: ``q`` (T, J) joint values in ``joint_names`` order and ``root`` (T, 4, 4) world poses of the
    body's base frame, at ``fps`` frames per second; ``height_m``, the height of the person it was made for (the
    default human scaled, ``geometry.articulated.load_human``), None for the body's own."""

    fps: float
    joint_names: tuple[str, ...]
    q: np.ndarray
    root: np.ndarray
    body: str = "human"
    height_m: float | None = None

    def __post_init__(self) -> None:
        self.joint_names = tuple(str(n) for n in self.joint_names)
        self.q = np.asarray(self.q, dtype=np.float32)
        self.root = np.asarray(self.root, dtype=np.float32)
        frames = len(self.q)
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise InputError(f"a clip needs a positive frame rate, got {self.fps}")
        if self.q.ndim != 2 or self.q.shape[1] != len(self.joint_names) or frames == 0:
            raise InputError(f"clip q must be (frames, {len(self.joint_names)}) for its {len(self.joint_names)} "
                             f"joint names, with at least one frame; got {self.q.shape}")
        if self.root.shape != (frames, 4, 4):
            raise InputError(f"clip root must be ({frames}, 4, 4), one pose per frame; got {self.root.shape}")
        if not (np.isfinite(self.q).all() and np.isfinite(self.root).all()):
            raise InputError("clip q or root holds NaN or infinite values")
        if self.height_m is not None and not (np.isfinite(self.height_m) and self.height_m > 0):
            raise InputError(f"a clip's person height must be positive metres, got {self.height_m}")

    @property
    def frames(self) -> int:
        return len(self.q)

    @property
    def duration(self) -> float:
        """Seconds the clip covers (frames / fps)."""
        return self.frames / self.fps

    def frame_at(self, time_s: float, loop: bool = True) -> int:
        """The frame shown at ``time_s`` seconds when played at the clip's own rate (each frame held for 1 / fps);
        past the end the clip starts over with ``loop``, else its last frame stays."""
        k = int(np.floor(time_s * self.fps + 1e-9))
        return k % self.frames if loop else min(k, self.frames - 1)

    def for_body(self, joint_names) -> "Clip":
        """The clip with its joints checked against a body's (same names, same order); InputError naming the
        first mismatch."""
        joint_names = tuple(joint_names)
        if joint_names != self.joint_names:
            missing = [n for n in joint_names if n not in self.joint_names]
            extra = [n for n in self.joint_names if n not in joint_names]
            detail = (f"missing {', '.join(missing[:4])}" if missing else f"unknown {', '.join(extra[:4])}" if extra
                      else "the same joints in another order")
            raise InputError(f"the clip's joints are not the body's: {detail}")
        return self


def resampled(clip: Clip, fps: float) -> Clip:
    """``clip`` played at ``fps`` frames per second over the same duration: joint values and the root's position
    interpolated linearly between the neighbouring frames, its orientation spherically; past the last frame's time
    the last frame is held (as ``frame_at`` holds it). A clip recorded at 30 Hz and posed at a 60 Hz control rate
    otherwise moves in steps every other period, which a controller reads as jumps of the person's distance.

    Args:
        clip: the motion at its own rate.
        fps: the new rate, frames per second (> 0).
    """
    from scipy.spatial.transform import Rotation, Slerp

    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"a clip needs a positive frame rate, got {fps}")
    recorded = np.arange(clip.frames) / clip.fps
    times = np.minimum(np.arange(max(int(round(clip.duration * fps)), 1)) / fps, recorded[-1])

    def between(values: np.ndarray) -> np.ndarray:  # (frames, K) -> (len(times), K), linearly
        return np.stack([np.interp(times, recorded, column) for column in values.T.astype(np.float64)], axis=1)

    root = np.repeat(np.eye(4)[None], len(times), axis=0)
    root[:, :3, 3] = between(clip.root[:, :3, 3])
    rotations = Rotation.from_matrix(clip.root[:, :3, :3].astype(np.float64))
    root[:, :3, :3] = (Slerp(recorded, rotations)(times) if clip.frames > 1 else rotations[[0] * len(times)]
                       ).as_matrix()
    return replace(clip, fps=float(fps), q=between(clip.q), root=root)


class ClipClampedWarning(UserWarning):
    """A clip held joint values beyond its body's limits, and they were clamped onto the limits."""


@dataclass(frozen=True)
class Clamped:
    """What ``clamp_to_limits`` moved: how many joint values, in how many frames, and per joint moved the largest
    excess over its limit (radians, metres for a prismatic joint)."""

    values: int = 0
    frames: int = 0
    joints: dict[str, float] = field(default_factory=dict)

    def __str__(self) -> str:
        worst = sorted(self.joints.items(), key=lambda item: -item[1])
        named = ", ".join(f"{name} by up to {excess:.3g}" for name, excess in worst[:4])
        more = f" and {len(worst) - 4} more joints" if len(worst) > 4 else ""
        return f"{self.values} joint values in {self.frames} frames clamped: {named}{more}"


def clamp_to_limits(clip: Clip, limits: np.ndarray, name: str = "") -> tuple[Clip, Clamped]:
    """``clip`` with every joint value beyond the body's limits moved onto them, and what moved.

    Recorded motion (motion capture, a keypoint fit) bends joints a little past a model's limits (a knee past
    straight); the body, its kinematics and every field of it refuse such poses, so a clip is clamped once, when
    it is read in, rather than refused frame by frame. A ``ClipClampedWarning`` naming the clip (``name``) and the
    joints is issued when anything moved.

    Args:
        clip: the motion, its joints in the body's order (``Clip.for_body``).
        limits: (J, 2) lower and upper limit per joint, radians (metres for a prismatic joint), the body's own
            (``ArticulatedBody.limits``).
    """
    limits = np.asarray(limits, dtype=np.float64)
    if limits.shape != (len(clip.joint_names), 2):
        raise InputError(f"limits must be ({len(clip.joint_names)}, 2), one row per joint of the clip; got "
                         f"{limits.shape}")
    q = clip.q.astype(np.float64)
    excess = np.maximum(limits[:, 0] - q, q - limits[:, 1])  # (T, J) > 0 where beyond a limit
    beyond = excess > LIMIT_TOLERANCE
    if not beyond.any():
        return clip, Clamped()
    moved = np.flatnonzero(beyond.any(axis=0))
    clamped = Clamped(int(beyond.sum()), int(beyond.any(axis=1).sum()),
                      {clip.joint_names[k]: round(float(excess[:, k].max()), 6) for k in moved})
    warnings.warn(ClipClampedWarning(f"clip{' ' + repr(name) if name else ''}: {clamped}"), stacklevel=2)
    q = np.clip(q, limits[:, 0], limits[:, 1])  # stored as float32: within the tolerance of the limit
    return Clip(clip.fps, clip.joint_names, q, clip.root, clip.body, clip.height_m), clamped


def write_clip(clip: Clip, path: str | os.PathLike) -> Path:
    """Write ``clip`` to ``path`` (.npz, the module's format), atomically."""
    path = Path(path)
    if path.suffix != SUFFIX:
        raise InputError(f"a clip file ends in {SUFFIX}, got {path.name}")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            np.savez_compressed(handle, format=np.array(FORMAT), version=np.array(VERSION),
                                fps=np.array(float(clip.fps)), joint_names=np.array(clip.joint_names),
                                q=clip.q, root=clip.root, body=np.array(clip.body),
                                **({} if clip.height_m is None else {"height_m": np.array(float(clip.height_m))}))
    return path


def read_clip(path: str | os.PathLike) -> Clip:
    """The clip in ``path``; InputError naming the problem for a missing, truncated or foreign file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"clip file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            values = {k: data[k] for k in data.files}
    except Exception as exc:  # a truncated zip raises one of several errors
        raise InputError(f"cannot read clip {path}: {type(exc).__name__}: {exc}") from None
    if str(values.get("format", "")) != FORMAT:
        raise InputError(f"{path} is not a redsdf clip (no format '{FORMAT}')")
    if int(values.get("version", -1)) > VERSION:
        raise InputError(f"{path} is clip format version {int(values['version'])}; this redsdf reads up to {VERSION}")
    missing = [k for k in ("fps", "joint_names", "q", "root") if k not in values]
    if missing:
        raise InputError(f"clip {path} lacks {', '.join(missing)}")
    height = float(values["height_m"]) if "height_m" in values else None  # clips before it: the body's own
    return Clip(float(values["fps"]), tuple(values["joint_names"].tolist()), values["q"], values["root"],
                str(values.get("body", "human")), height)


def read_clips(folder: str | os.PathLike) -> list[tuple[str, Clip]]:
    """Every clip in ``folder`` (``*.npz``), sorted by file name, as (name, clip); InputError if there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"clip folder not found: {folder}")
    files = sorted(folder.glob(f"*{SUFFIX}"))
    if not files:
        raise InputError(f"no clips (*{SUFFIX}) in {folder}")
    return [(f.stem, read_clip(f)) for f in files]


def clip_poses(clips: list[Clip], count: int, seed: int = 0) -> np.ndarray:
    """(count, J) float64 poses drawn uniformly from all frames of ``clips`` (without repeats while they last)."""
    q = np.concatenate([c.q for c in clips]).astype(np.float64)
    rng = np.random.default_rng(seed)
    return q[rng.choice(len(q), size=count, replace=count > len(q))]


def pose_limits(poses: np.ndarray, joint_names, margin: float = 0.1) -> tuple[tuple[str, float, float], ...]:
    """Per joint, the range (name, lower, upper) of ``poses`` (C, J) widened by ``margin`` radians on each side:
    the configuration space a model trained on those poses is asked within (``BodySpec.limits``)."""
    poses = np.asarray(poses, dtype=np.float64)
    low, high = poses.min(axis=0) - margin, poses.max(axis=0) + margin
    return tuple((str(n), round(float(lo), 4), round(float(hi), 4)) for n, lo, hi in zip(joint_names, low, high))
