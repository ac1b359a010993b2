"""What a folder of clips holds: length, joint speeds and accelerations, self-collision, where the hands go and how fast.

    python benchmarks/clip_stats.py runs/heldout-clips [--every 10]

Speeds and accelerations are finite differences at the clip's rate; self-collision is checked on every
``--every``-th frame of every clip (``ArticulatedBody.in_collision``); the hands' grasp points are reported in
the world (the scene's frame: the table's far edge at x = 1.2 m, its top at 0.8 m) on every third frame, and their
speeds between consecutive frames.
"""

from __future__ import annotations

import argparse

import numpy as np

from redsdf.geometry.articulated import load_articulated
from redsdf.motion import read_clips
from redsdf.motion.pick_place import GRASP_POINT


def hand_points(body, clip) -> np.ndarray:
    """(frames, 2, 3) metres, world: the left and right hands' grasp points in every frame of ``clip``."""
    links = clip.root.astype(np.float64)[:, None] @ body.link_poses(clip.q.astype(np.float64))
    point = np.append(GRASP_POINT, 1.0)
    return np.stack([(links[:, body.link_names.index(f"{side}_hand")] @ point)[:, :3] for side in ("left", "right")],
                    axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder")
    parser.add_argument("--every", type=int, default=10)
    args = parser.parse_args()
    body = load_articulated("human")
    clips = read_clips(args.folder)
    speeds, accelerations, checked, colliding, outside, hands, hand_speeds = [], [], 0, 0, 0, [], []
    for _, clip in clips:
        q = clip.q.astype(np.float64)
        speed = np.diff(q, axis=0) * clip.fps
        speeds.append(np.abs(speed).max(axis=1))
        accelerations.append(np.abs(np.diff(speed, axis=0) * clip.fps).max(axis=1))
        outside += int(((q < body.limits[:, 0] - 1e-6) | (q > body.limits[:, 1] + 1e-6)).any(axis=1).sum())
        for frame in q[:: args.every]:
            checked += 1
            colliding += bool(body.in_collision(frame))
        points = hand_points(body, clip)
        hands.append(points[::3])
        hand_speeds.append(np.linalg.norm(np.diff(points, axis=0), axis=2).max(axis=1) * clip.fps)
    speeds, accelerations, hands = np.concatenate(speeds), np.concatenate(accelerations), np.concatenate(hands)
    hand_speeds = np.concatenate(hand_speeds)
    frames = sum(c.frames for _, c in clips)
    print(f"{len(clips)} clips, {frames} frames, {frames / clips[0][1].fps:.0f} s")
    print(f"largest joint speed per frame: median {np.median(speeds):.2f}, p99 {np.percentile(speeds, 99):.2f}, "
          f"max {speeds.max():.2f} rad/s")
    print(f"largest joint acceleration per frame: p99 {np.percentile(accelerations, 99):.1f}, "
          f"max {accelerations.max():.1f} rad/s^2")
    print(f"faster hand per frame: median {np.median(hand_speeds):.2f}, p99 {np.percentile(hand_speeds, 99):.2f}, "
          f"max {hand_speeds.max():.2f} m/s")
    print(f"frames outside the joint limits: {outside}; self-colliding frames: {colliding} of {checked} checked")
    over = hands[..., 0] < 1.2
    inside = hands[..., 0] < 1.15  # more than 5 cm in from the far edge
    dips = over & (hands[..., 2] < 0.8)
    print(f"a hand over the table in {100 * over.any(axis=1).mean():.1f} % of the time; hands' x over the table: "
          f"min {hands[..., 0][over].min():.2f}, median {np.median(hands[..., 0][over]):.2f} m; lowest hand more "
          f"than 5 cm in from the far edge: {hands[..., 2][inside].min():.3f} m (the top: 0.8 m); a hand below the "
          f"top within the table's outline in {100 * dips.any(axis=1).mean():.1f} % of the time, at most "
          f"{1.2 - hands[..., 0][dips].min() if dips.any() else 0:.3f} m in from the edge")


if __name__ == "__main__":
    main()
