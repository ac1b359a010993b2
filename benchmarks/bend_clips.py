"""Pick-and-place clips with the hips, knees and trunk moving, as recorded motion does (the generated clips keep
them at rest): each generated clip gets a slow bend, hips and knees flexed together with the root lowered so the
feet stay on the floor, the trunk leaning forward and to the side.

    python benchmarks/bend_clips.py OUT --count 4 --seed 0 --seconds 32
    python benchmarks/bend_clips.py OUT --count 1 --seed 4 --beyond 0.15   # knees 0.15 rad past straight

Every bend lies within the default human's URDF limits unless ``--beyond`` pushes the knees that far past their
lower limit (a hyperextended knee, common in motion capture), which a reader of the clip then clamps.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from redsdf.geometry.articulated import ArticulatedBody, load_articulated
from redsdf.motion.clip import Clip, write_clip
from redsdf.motion.pick_place import PickPlaceConfig, PickPlaceGenerator


@dataclass(frozen=True)
class Bend:
    """Peak angles added to a clip, radians; each rises and falls as (1 - cos) over ``period_s`` seconds."""

    hips: float = 0.7  # both hips flexed (hip_Z; URDF [-1.047, 3.142])
    knees: float = 0.9  # both knees flexed (knee_Z; URDF [0, 3.142])
    lean: float = 0.5  # the lower trunk forward (middle_lumbar_Z; URDF [-0.785, 3.142])
    upper_lean: float = 0.3  # the upper trunk forward (middle_thoracic_Z; URDF [-0.393, 1.047])
    side: float = 0.25  # the lower trunk to the side, either way (middle_lumbar_X; URDF [-0.785, 0.785])
    period_s: float = 8.0
    beyond: float = 0.0  # the knees this far below their lower limit at the bend's trough (0: within the URDF)


def bend(clip: Clip, body: ArticulatedBody, config: Bend) -> Clip:
    """``clip`` with the bend added (module docstring) and its root lowered by what the bend raises the left
    foot, so that the person squats rather than lifting the feet."""
    t = np.arange(clip.frames) / clip.fps
    rise = 0.5 * (1 - np.cos(2 * np.pi * t / config.period_s))  # 0 -> 1 -> 0
    q = clip.q.astype(np.float64).copy()
    column = {n: k for k, n in enumerate(clip.joint_names)}
    for side in ("left", "right"):
        q[:, column[f"{side}_hip_Z"]] += config.hips * rise
        q[:, column[f"{side}_knee_Z"]] += config.knees * rise - config.beyond * (1 - rise)
    q[:, column["middle_lumbar_Z"]] += config.lean * rise
    q[:, column["middle_thoracic_Z"]] += config.upper_lean * rise
    q[:, column["middle_lumbar_X"]] += config.side * np.sin(2 * np.pi * t / (2 * config.period_s))
    foot = list(body.link_names).index("left_foot")

    def foot_height(poses: np.ndarray) -> np.ndarray:  # (T,) metres, body frame, as the body can place the foot
        return body.link_poses(np.clip(poses, body.limits[:, 0], body.limits[:, 1]))[:, foot, 2, 3]

    drop = foot_height(q) - foot_height(clip.q.astype(np.float64))
    root = clip.root.astype(np.float64).copy()
    root[:, 2, 3] -= drop  # the body frame is z-up and the root turns about z only: body z is world z
    return Clip(clip.fps, clip.joint_names, q, root, clip.body)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--count", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0, help="the first generated clip's seed")
    parser.add_argument("--seconds", type=float, default=32.0, help="clip length")
    parser.add_argument("--beyond", type=float, default=0.0, help="radians the knees go past straight")
    args = parser.parse_args()
    body = load_articulated("human")
    generator = PickPlaceGenerator(PickPlaceConfig(duration_s=args.seconds))
    args.out.mkdir(parents=True, exist_ok=True)
    for seed in range(args.seed, args.seed + args.count):
        clip = bend(generator.clip(seed), body, Bend(beyond=args.beyond))
        path = write_clip(clip, args.out / f"bent_{seed:07d}.npz")
        print(path, {n: (round(float(clip.q[:, k].min()), 3), round(float(clip.q[:, k].max()), 3))
                     for k, n in enumerate(clip.joint_names) if n in ("left_hip_Z", "left_knee_Z", "middle_lumbar_Z",
                                                                      "middle_thoracic_Z", "middle_lumbar_X")})


if __name__ == "__main__":
    main()
