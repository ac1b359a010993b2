"""A person standing in front of the robot who holds out a hand to take an object (the handover of paper Fig. 1):
standing at rest, then the hand comes up and forward to an offering point in front of the chest (a minimum-jerk
reach solved by the pick-and-place generator's inverse kinematics: arm, trunk and neck, eyes on the hand), then
held there. Varied by seed in where the person stands, how they are turned, when and where the hand comes.

World frame as in the shared workspace: z up, the robot at the origin facing +x, the person facing it (-x).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from redsdf.motion.clip import Clip
from redsdf.motion.pick_place import PickPlaceConfig, PickPlaceGenerator, made_for, minimum_jerk, root_height


@dataclass
class HandoverMotionConfig:
    """The person and their reach; metres (world frame, or the person's body frame: x forward, y left, z up from
    the pelvis), seconds, radians."""

    duration_s: float = 12.0
    fps: float = 30.0  # the rate a body tracker reports at (the authors replayed their human at 30 Hz)
    stand: tuple[float, float] = (1.20, -0.42)  # the pelvis in the world: in front of the robot's right arm
    stand_jitter: float = 0.05  # drawn per seed, along each axis
    turn: float = 0.10  # how far the person stands turned from facing the robot, drawn per seed
    wait_s: tuple[float, float] = (0.8, 1.6)  # standing before the hand comes up
    offer_forward: tuple[float, float] = (0.36, 0.44)  # the hand's grasp point ahead of the pelvis
    offer_side: tuple[float, float] = (-0.20, -0.12)  # to the side (negative: the right hand's side)
    offer_height: tuple[float, float] = (-0.02, 0.08)  # above the pelvis (it is 1.056 m above the floor); the
    # offsets from the pelvis are the default human's, scaled with a person of another size
    reach_s: tuple[float, float] = (1.0, 1.4)  # how long the hand takes to come up

    def __post_init__(self) -> None:
        if self.duration_s <= 0 or self.fps <= 0:
            raise ValueError("duration_s and fps must be positive")


class HandoverMotion:
    """``clip(seed)``: a person offering the right hand, a pure function of the seed; the person is the
    generator's body (the default human, or it scaled: ``PickPlaceGenerator(config, load_human(height))``)."""

    def __init__(self, config: HandoverMotionConfig | None = None, generator: PickPlaceGenerator | None = None):
        self.config = config or HandoverMotionConfig()
        self.generator = generator or PickPlaceGenerator(PickPlaceConfig(fps=self.config.fps))

    def clip(self, seed: int) -> Clip:
        c = self.config
        rng = np.random.default_rng([seed, 13])
        root = np.eye(4)
        yaw = np.pi + rng.uniform(-c.turn, c.turn)
        root[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        body = self.generator.body
        root[:3, 3] = (c.stand[0] + rng.uniform(-c.stand_jitter, c.stand_jitter),
                       c.stand[1] + rng.uniform(-c.stand_jitter, c.stand_jitter), root_height(body))
        rest = self.generator.preferred_pose(rng)
        scale = 1.0 if made_for(body) is None else body.size[0]
        offer = root @ np.array([scale * rng.uniform(*c.offer_forward), scale * rng.uniform(*c.offer_side),
                                 scale * rng.uniform(*c.offer_height), 1.0])
        offered = self.generator.reach(rest, "right", offer[:3], root, rest)
        if offered is None:
            raise RuntimeError(f"the person of seed {seed} cannot reach the offering point {offer[:3]}")
        total = int(np.ceil(c.duration_s * c.fps))
        wait = int(round(rng.uniform(*c.wait_s) * c.fps))
        frames = np.concatenate([np.repeat(rest[None], wait, axis=0),
                                 minimum_jerk(rest, offered, rng.uniform(*c.reach_s), c.fps)[1:]])
        frames = np.concatenate([frames, np.repeat(offered[None], max(0, total - len(frames)), axis=0)])[:total]
        return Clip(c.fps, body.joint_names, frames, np.repeat(root[None], len(frames), axis=0), body="human",
                    height_m=made_for(body))
