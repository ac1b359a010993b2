"""The handover scene of paper Fig. 1 in simulation: TIAGo++ holds an object in its right hand and a person standing
in front of it holds out a hand for it. The robot controls its torso lift and right arm (8 joints) at 60 Hz by
pybullet's velocity control; its left arm stays tucked. The person replays a clip (``motion.handover``) and does
not react; the object is a picture only (it collides with nothing).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from redsdf.envs.bullet import BulletRobot, Contact, ControlLoopConfig
from redsdf.envs.hri import HAND, JOINTS, SharedWorkspaceConfig, held_joints
from redsdf.envs.person import ReplayedPerson
from redsdf.geometry.articulated import ArticulatedBody, load_articulated, load_human
from redsdf.motion.clip import Clip

_SHARED = SharedWorkspaceConfig()


@dataclass
class HandoverConfig(ControlLoopConfig):
    """The scene; the robot starts as in the shared workspace (the authors' HRI pose)."""

    episode_s: float = 10.0
    start_torso: float = _SHARED.start_torso  # metres
    start_right: tuple[float, ...] = _SHARED.start_right  # radians
    tucked_left: tuple[float, ...] = _SHARED.tucked_left  # radians, held
    object_radius: float = 0.035  # metres: a bottle, held upright at the gripper's grasping frame
    object_length: float = 0.20
    human_height: float | None = None  # metres: the person, the default human scaled (None: its own 1.787 m)


@dataclass
class HandoverStep:
    """What one step reports."""

    q: np.ndarray  # (8,) robot joints after the step
    hand: np.ndarray  # (3,) metres, the right grasping frame
    human: tuple[np.ndarray, np.ndarray]  # the person's true q (36,) and base pose (4, 4) now
    contacts: dict[str, list[Contact]] = field(default_factory=dict)  # "human", "self"


class HandoverEnv:
    """TIAGo++ and a person in pybullet: ``reset(clip)``, then ``step(qdot)`` 60 times a second."""

    def __init__(self, config: HandoverConfig | None = None, robot: ArticulatedBody | None = None,
                 human: ArticulatedBody | None = None):
        self.config = config or HandoverConfig()
        c = self.config
        self.body = robot or load_articulated("tiago")
        self.human_body = human or load_human(c.human_height)
        self.joint_names = JOINTS
        chain = self.body.chain.restricted(list(self.body.link_names), JOINTS)
        self.lower, self.upper = chain.lower, chain.upper
        self.robot = BulletRobot(self.body, JOINTS, dt=c.dt, substeps=c.substeps, collision=c.collision)
        self.exempt_at_start = self.robot.exempt_touching(self.start_q, self.held)
        self.person = ReplayedPerson(self.robot, self.human_body, loop=False)
        self.human = self.person.posed
        self.hand_frame = self.body.frame_offset(f"hand_{HAND}_grasping_frame")
        self.object = self.robot.add_cylinder(c.object_radius, c.object_length)
        self.object_pose = np.eye(4)
        self.time_s = 0.0

    @property
    def clip(self) -> Clip | None:
        """The clip the person plays, as this body plays it (``envs.person.played_by``); None before ``reset``."""
        return self.person.clip

    @property
    def start_q(self) -> np.ndarray:
        return np.array([self.config.start_torso, *self.config.start_right])

    @property
    def held(self) -> dict[str, float]:
        return held_joints(self.body, self.config.tucked_left)

    def reset(self, clip: Clip) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """The start pose and the person at the clip's start: q (8,) and the person's (q, pose)."""
        self.person.reset(clip)
        self.robot.reset(self.start_q, self.held)
        human = self.pose_human(0.0)
        self.carry()
        return self.robot.q(), human

    def pose_human(self, time_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Put the person at the clip's frame for ``time_s`` seconds (its last frame stays once it ends); returns
        its q (36,) and base pose (4, 4)."""
        self.time_s = time_s
        return self.person.pose(time_s)

    def carry(self, pose: np.ndarray | None = None) -> None:
        """Put the object upright at the gripper (default) or at a world pose (4, 4) (in the person's hand)."""
        if pose is None:
            pose = np.eye(4)
            pose[:3, 3] = self.hand()
        self.object_pose = np.asarray(pose, dtype=np.float64)
        self.robot.move(self.object, self.object_pose)

    def step(self, qdot: np.ndarray, carried: bool = True) -> HandoverStep:
        """Apply joint velocities (8,) for one control period, the object still in the gripper if ``carried``,
        then move the person on to the clip's frame at the new time."""
        self.robot.step_velocity(np.asarray(qdot, dtype=np.float64))
        depth = self.config.contact_depth
        contacts = {"human": self.person.with_speeds(self.robot.contacts_with(self.person.names, depth)),
                    "self": self.robot.contacts(depth)}
        human = self.pose_human(self.time_s + self.config.dt)
        if carried:
            self.carry()
        return HandoverStep(self.robot.q(), self.hand(), human, contacts)

    def hand(self) -> np.ndarray:
        """(3,) metres, the right grasping frame as simulated."""
        return self.robot.point_on_link(*self.hand_frame)

    def close(self) -> None:
        self.robot.close()
