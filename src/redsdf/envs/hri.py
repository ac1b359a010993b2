"""The shared-workspace task of paper IV-C: TIAGo++ at a table reaches a sequence of targets with its right hand
while a person across the table does pick-and-place from a motion clip, paying the robot no attention; a contact
of the robot with the person, the table or itself ends the episode.

The robot controls its torso lift and right arm (8 joints) at 60 Hz for 30 s; its left arm stays tucked. The
person is posed every control step from the clip at the clip's own rate, or interpolated between its frames
(``SharedWorkspaceConfig.interpolate_person``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from redsdf.envs.bullet import BulletRobot, Contact, ControlLoopConfig
from redsdf.envs.person import ReplayedPerson
from redsdf.geometry.articulated import ArticulatedBody, load_articulated, load_human
from redsdf.motion.clip import Clip

JOINTS = ("torso_lift_joint",) + tuple(f"arm_right_{k}_joint" for k in range(1, 8))
LEFT_ARM = tuple(f"arm_left_{k}_joint" for k in range(1, 8))
HAND = "right"


def held_joints(body: ArticulatedBody, tucked_left) -> dict[str, float]:
    """Joints the robot holds while its torso and right arm move: the left arm tucked at ``tucked_left`` (7,)
    radians and the head looking ahead."""
    values = dict(zip(LEFT_ARM, tucked_left))
    values.update({n: 0.0 for n in body.joint_names if n.startswith("head_")})
    return values


@dataclass
class SharedWorkspaceConfig(ControlLoopConfig):
    """The task; defaults are the paper's (IV-C) and, where it is silent, the authors' code (field notes)."""

    table_centre: tuple[float, float, float] = (0.8, -0.15, 0.4)  # metres, robot base frame (authors)
    table_half_extents: tuple[float, float, float] = (0.4, 0.4, 0.4)  # the top at 0.8 m (authors)
    targets: int = 9  # per episode, the next active once the current one is reached (IV-C)
    # Three boxes over the table (centre, half extents; metres) the targets are drawn from in turn, the way a
    # pick-and-place would go: near the robot, then two where the person's hands work too (they reach 0.84 to
    # 1.15 m in x). Their bottoms lie 13 cm or more above the table top, which the gripper's fingers (5 to 10 cm
    # below the grasping frame) then clear by more than the table field's reach.
    target_boxes: tuple = (((0.60, -0.40, 1.00), (0.07, 0.07, 0.05)), ((0.80, -0.15, 1.02), (0.06, 0.08, 0.05)),
                           ((0.88, -0.36, 0.98), (0.04, 0.08, 0.05)))
    success_radius: float = 0.03  # metres (IV-B)
    success_steps: int = 30  # consecutive steps within the radius that reach a target (authors)
    start_torso: float = 0.3  # metres (authors)
    start_right: tuple[float, ...] = (0.0, 0.0, np.pi / 2, np.pi / 2, np.pi / 2, 0.0, 0.0)  # radians (authors)
    tucked_left: tuple[float, ...] = (0.0, np.pi / 2, np.pi / 2, np.pi / 2, 0.0, -1.41, 0.0)  # radians, held: the
    # authors', but for joint 6, whose -pi/2 lies outside its limit (+-1.414)
    human_start_s: float = 0.0  # where in the clip an episode starts
    human_height: float | None = None  # metres: the person, the default human scaled (None: its own 1.787 m);
    # the clips are the default human's, played with the root's height scaled (``played_by``)
    interpolate_person: bool = False  # pose the person at the control rate, interpolated between the clip's frames
    # (``motion.clip.resampled``); False: each frame held until the next, as the authors replayed their 30 Hz clip,
    # so that at 60 Hz the person moves in steps every other control period

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.targets < 1:
            raise ValueError(f"need at least one target, got {self.targets}")


@dataclass
class SharedStep:
    """What one step reports."""

    q: np.ndarray  # (8,) robot joints after the step
    hand: np.ndarray  # (3,) metres, the right grasping frame
    human: tuple[np.ndarray, np.ndarray]  # the person's q (36,) and base pose (4, 4) for the next control step
    contacts: dict[str, list[Contact]] = field(default_factory=dict)  # "human", "table", "self": any ends it

    @property
    def collision(self) -> tuple[str, Contact] | None:
        """The contact that ends the episode (the person's first, then the table's, then the robot's own)."""
        return self.deeper_than(-1.0)

    def deeper_than(self, depth: float) -> tuple[str, Contact] | None:
        """As ``collision``, of the contacts deeper than ``depth`` metres only."""
        for what in ("human", "table", "self"):
            found = [c for c in self.contacts.get(what, []) if c.depth > depth]
            if found:
                return what, found[0]
        return None


class SharedWorkspaceEnv:
    """TIAGo++, the table and a person in pybullet. ``reset(seed, clip)``, then ``step(qdot)`` 60 times a second;
    the person moves on by the clip between steps."""

    def __init__(self, config: SharedWorkspaceConfig | None = None, robot: ArticulatedBody | None = None,
                 human: ArticulatedBody | None = None):
        self.config = config or SharedWorkspaceConfig()
        c = self.config
        self.body = robot or load_articulated("tiago")
        self.human_body = human or load_human(c.human_height)
        self.joint_names = JOINTS
        chain = self.body.chain.restricted(list(self.body.link_names), JOINTS)
        self.lower, self.upper = chain.lower, chain.upper
        self.robot = BulletRobot(self.body, JOINTS, dt=c.dt, substeps=c.substeps, collision=c.collision)
        self.exempt_at_start = self.robot.exempt_touching(self.start_q, self.held)
        self.table = self.robot.add_box(c.table_half_extents, c.table_centre)
        self.person = ReplayedPerson(self.robot, self.human_body, loop=True,
                                     fps=self.config.control_hz if self.config.interpolate_person else None)
        self.human = self.person.posed
        self.human.ignore(self.table)
        self.hand_frame = self.body.frame_offset(f"hand_{HAND}_grasping_frame")
        self.targets = np.zeros((c.targets, 3))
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

    def sample_targets(self, seed: int) -> np.ndarray:
        """(targets, 3) metres: target k uniform in box k mod 3, seeded."""
        rng = np.random.default_rng([seed, 12])
        boxes = self.config.target_boxes
        return np.array([rng.uniform(np.subtract(boxes[k % len(boxes)][0], boxes[k % len(boxes)][1]),
                                     np.add(boxes[k % len(boxes)][0], boxes[k % len(boxes)][1]))
                         for k in range(self.config.targets)])

    def reset(self, seed: int, clip: Clip) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """Start pose, the targets of ``seed``, the person at the clip's start: returns q (8,), targets (T, 3)
        and the person's (q, pose)."""
        self.person.reset(clip)
        self.robot.reset(self.start_q, self.held)
        self.targets = self.sample_targets(seed)
        human = self.pose_human(self.config.human_start_s)
        return self.robot.q(), self.targets, human

    def pose_human(self, time_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Put the person at the clip's frame for ``time_s`` seconds; returns its q (36,) and base pose (4, 4)."""
        self.time_s = time_s
        return self.person.pose(time_s)

    def step(self, qdot: np.ndarray) -> SharedStep:
        """Apply joint velocities (8,) rad/s (m/s for the torso) for one control period, then move the person
        on to the clip's frame at the new time."""
        self.robot.drive(qdot, self.lower, self.upper, self.config.drive)
        depth = self.config.contact_depth
        contacts = {"human": self.person.with_speeds(self.robot.contacts_with(self.person.names, depth)),
                    "table": self.robot.contacts_with({self.table: "table"}, depth),
                    "self": self.robot.contacts(depth)}
        human = self.pose_human(self.time_s + self.config.dt)
        return SharedStep(self.robot.q(), self.hand(), human, contacts)

    def hand(self) -> np.ndarray:
        """(3,) metres, the right grasping frame as simulated."""
        return self.robot.point_on_link(*self.hand_frame)

    def close(self) -> None:
        self.robot.close()
