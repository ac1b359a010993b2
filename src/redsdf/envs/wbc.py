"""The whole-body reaching task of paper IV-B: TIAGo++ on a fixed base brings both hands to targets in front of
it, with torso lift and both arms (15 joints) at 60 Hz for 30 s; a self-contact on the meshes ends the episode."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from redsdf.envs.bullet import BulletRobot, Contact, ControlLoopConfig
from redsdf.geometry.articulated import ArticulatedBody, load_articulated

HANDS = ("left", "right")
JOINTS = ("torso_lift_joint",) + tuple(f"arm_{side}_{k}_joint" for side in HANDS for k in range(1, 8))


@dataclass
class WholeBodyTaskConfig(ControlLoopConfig):
    """The task; defaults are the paper's (IV-B) and, where it is silent, the authors' code (field notes)."""

    success_radius: float = 0.03  # metres: a hand within this of its target has reached it (IV-B)
    success_steps: int = 10  # consecutive steps both hands must hold it for the reach time (authors)
    start_torso: float = 0.0  # metres (authors)
    start_arm: tuple[float, ...] = (0.0, 0.0, np.pi / 2, np.pi / 2, 0.0, 0.0, 0.0)  # radians, both arms (authors)
    target_x: tuple[float, float] = (0.1, 0.6)  # metres, base frame; the authors' boxes: the arms cross
    target_y: dict | None = None  # per hand, (low, high); None: left (-0.3, 0), right (0, 0.3)
    target_z: tuple[float, float] = (0.6, 1.0)  # the authors': the middle of [0.4, 1.2] +- 0.2, for each hand
    second_x: float = 0.1  # metres: the second hand's target lies within this of the first's in x ("in the
    # vicinity of the first", IV-B); its y is drawn in its own box
    clearance: float = 0.10  # metres: targets nearer than this to the torso, base or head are rejected
    settle_s: float = 1.0  # an episode ends early once both hands have held their targets and the commanded speed
    # has stayed under settle_speed for this long: the rest of the 30 s would repeat the same still state; 0: never
    settle_speed: float = 1e-3  # rad/s (m/s for the torso), the largest joint speed of a still robot
    drive: str = "velocity"  # the joints follow the command (ControlLoopConfig.drive); the whole-body tables
    # of commit b2f81d0 and before were measured with "position" targets alone (the joints at 0.34 of the command)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.target_y is None:
            self.target_y = {"left": (-0.3, 0.0), "right": (0.0, 0.3)}


@dataclass
class StepResult:
    q: np.ndarray  # (15,) joint positions after the step
    hands: dict[str, np.ndarray]  # hand -> (3,) grasping-frame position, metres, base frame
    contacts: list[Contact]  # self-contacts between links that are not adjacent; any one ends the episode


class WholeBodyEnv:
    """TIAGo++ in pybullet for the whole-body task. Give it joint velocities; the motors follow them (``drive``,
    the period's end clipped to the limits) and it reports hands and self-contacts."""

    def __init__(self, config: WholeBodyTaskConfig | None = None, body: ArticulatedBody | None = None):
        self.config = config or WholeBodyTaskConfig()
        self.body = body or load_articulated("tiago")
        self.joint_names = JOINTS
        chain = self.body.chain.restricted(list(self.body.link_names), JOINTS)
        self.lower, self.upper = chain.lower, chain.upper
        self.robot = BulletRobot(self.body, JOINTS, dt=self.config.dt, substeps=self.config.substeps,
                                 collision=self.config.collision)
        self.exempt_at_start = self.robot.exempt_touching(self.start_q, self.held)
        self.hand_frames = {side: self.body.frame_offset(f"hand_{side}_grasping_frame") for side in HANDS}
        self.targets: dict[str, np.ndarray] = {}

    @property
    def start_q(self) -> np.ndarray:
        return np.array([self.config.start_torso, *self.config.start_arm, *self.config.start_arm])

    @property
    def start_body_q(self) -> np.ndarray:
        """(the body's dof,) the whole robot at the start: the task's joints at ``start_q``, the rest ``held``."""
        values = {**dict(zip(JOINTS, self.start_q)), **self.held}
        return np.array([values.get(n, 0.0) for n in self.body.joint_names])

    @property
    def held(self) -> dict[str, float]:
        """The joints that do not move in this task: the head looking ahead, the fingers as the URDF rests them."""
        return {n: 0.0 for n in self.body.joint_names if n not in JOINTS}

    @cached_property
    def _static_robot(self):
        """Exact distance to the parts of the robot that do not move in this task: base, torso, head."""
        return load_articulated("tiago", name="tiago-static", exclude=("arm_left_1_link", "arm_right_1_link"),
                                joints=("torso_lift_joint",))

    def sample_targets(self, seed: int) -> dict[str, np.ndarray]:
        """Targets (3,) metres per hand, seeded: the first hand's (chosen at random) anywhere in its box, the
        second's near it; a target in front of the head and torso or within ``clearance`` of them is drawn again."""
        c = self.config
        rng = np.random.default_rng(seed)
        first = HANDS[int(rng.integers(2))]
        second = HANDS[1 - HANDS.index(first)]
        while True:
            one = np.array([rng.uniform(*c.target_x), rng.uniform(*c.target_y[first]), rng.uniform(*c.target_z)])
            two = np.array([np.clip(one[0] + rng.uniform(-c.second_x, c.second_x), *c.target_x),
                            rng.uniform(*c.target_y[second]), rng.uniform(*c.target_z)])
            if self._acceptable(one) and self._acceptable(two):
                return {first: one, second: two}

    def _acceptable(self, target: np.ndarray) -> bool:
        x, y, z = target
        if x < 0.25 and abs(y) < 0.12 and z > 0.82:  # the authors' box around the head and upper torso
            return False
        distance, _ = self._static_robot.exact(target[None], np.array([self.config.start_torso]))
        return bool(distance[0] > self.config.clearance)

    def reset(self, seed: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Start pose, new targets for ``seed``; returns q (15,) and the targets."""
        self.robot.reset(self.start_q, self.held)
        self.targets = self.sample_targets(seed)
        return self.robot.q(), self.targets

    def step(self, qdot: np.ndarray) -> StepResult:
        """Apply joint velocities (15,) rad/s (m/s for the torso) for one control period."""
        self.robot.drive(qdot, self.lower, self.upper, self.config.drive)
        return StepResult(self.robot.q(), self.hands(), self.robot.contacts(self.config.contact_depth))

    def hands(self) -> dict[str, np.ndarray]:
        """The grasping frames' positions (3,) metres, base frame, as pybullet has them."""
        return {side: self.robot.point_on_link(link, offset) for side, (link, offset) in self.hand_frames.items()}

    def close(self) -> None:
        self.robot.close()
