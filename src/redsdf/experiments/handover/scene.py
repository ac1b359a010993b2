"""The handover's set-up: its config, and the simulation, models, keypoint fitter and per-phase controllers."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np

from redsdf.control.apf import Controller, Obstacle, RepulsionConfig
from redsdf.control.loop import ReactiveLoop, WatchdogConfig
from redsdf.control.poi import PointKinematics, PointsOfInterest, on_links
from redsdf.envs.handover import HandoverConfig, HandoverEnv
from redsdf.envs.hri import HAND, JOINTS, LEFT_ARM
from redsdf.experiments.handover.tracker import TrackerConfig
from redsdf.experiments.methods import PERSON_LINKS, PoIConfig, fallbacks, person_field
from redsdf.motion.handover import HandoverMotionConfig
from redsdf.motion.pick_place import GRASP_POINT
from redsdf.perception.ik import BodyPoints, KeypointFitConfig, KeypointFitter
from redsdf.perception.keypoints import FORMATS


@dataclass
class HandoverExperimentConfig:
    """Handover episodes on seeds seed, seed + 1, ...; lengths in metres, speeds in m/s."""

    seed: int = 0
    episodes: int = 1
    task: HandoverConfig = field(default_factory=HandoverConfig)
    motion: HandoverMotionConfig = field(default_factory=HandoverMotionConfig)
    clips: str | None = None  # a folder of the user's clips (imported motion capture): episode k plays clip
    # (seed - first seed) mod their number instead of a generated handover; the person need not offer anything
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    fit: KeypointFitConfig = field(default_factory=lambda: KeypointFitConfig(frame_budget_s=None))  # iterations
    # capped by count, not time: an episode must come out the same on a loaded machine (its times are still timed)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    keep_out: float = 0.20  # the level set of the person's field no point of interest enters (paper Fig. 1)
    estimate_margin: float = 0.03  # added to it: the keypoint estimate's error at this tracker's noise (docs/perception.md)
    final_keep_out: float = 0.05  # the arm's points (not the gripper's) during the final approach
    gripper_clearance: float = 0.0  # the gripper's points during the final approach: touch-free only
    repulsion: RepulsionConfig = field(default_factory=lambda: RepulsionConfig(kappa=0.10, v_bar=1.5))  # the
    # person (beyond the clearance); the authors' HRI human: v_bar 1.5
    close_repulsion: RepulsionConfig = field(default_factory=lambda: RepulsionConfig(kappa=0.04, v_bar=1.0))
    # the right arm's points in the final approach: touch-free, not kept away
    self_repulsion: RepulsionConfig = field(default_factory=lambda: RepulsionConfig(kappa=0.05, v_bar=2.0))
    approach_gap: float = 0.30  # the approach point lies this far short of the handover point, towards the robot
    object_offset: float = 0.10  # the object's centre (the handover point) ahead of the person's grasp point
    still_speed: float = 0.05  # the person's hand counts as still below this speed...
    still_s: float = 0.5  # ...for this long
    success_radius: float = 0.03  # metres (IV-B)
    hold_steps: int = 30  # consecutive steps within it that hand the object over (the HRI task's rule)
    human_model: str = PERSON_LINKS  # per link: any pose within the URDF's limits (its groups do not depend on q)
    human_fallback: str = PERSON_LINKS  # answers where a single network d(x, q) as human_model ends its range
    self_model: str = "tiago-self-links"
    poi: PoIConfig = field(default_factory=PoIConfig)
    threads: int = 1

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"need at least one episode, got {self.episodes}")
        if not 0 <= self.final_keep_out <= self.keep_out or self.gripper_clearance < 0:
            raise ValueError("need 0 <= final_keep_out <= keep_out and gripper_clearance >= 0")

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))


class HandoverScene:
    """The simulation, the models, the fitter and the controllers of each phase."""

    def __init__(self, config: HandoverExperimentConfig):
        import torch

        import redsdf

        torch.set_num_threads(config.threads)
        self.config = c = config
        self.env = HandoverEnv(c.task)
        body, human = self.env.body, self.env.human_body
        from redsdf.model.scaled import for_body

        # the model is of the default human: posed for the person's size (HandoverConfig.human_height)
        self.human_field = for_body(person_field(c.human_model, c.human_fallback), human)
        self.exact = human.exact
        self.fitter = KeypointFitter(human, FORMATS[c.tracker.format], c.tracker.format, c.fit,
                                     limits=self.human_field.joint_limits)
        self.grasp = BodyPoints(human, ["right_hand"], human.placed(["right_hand"], GRASP_POINT[None]))
        self.points, self.slices = _points_of_interest(body, c.poi)
        self.kinematics = PointKinematics(body.chain, JOINTS, self.points, held=self.env.held)
        self_model = redsdf.load(c.self_model)
        held = dict(zip(LEFT_ARM, c.task.tucked_left))
        self._self = Obstacle("self", self_model, "right", ("torso_lift_joint",) + LEFT_ARM, held=held,
                              repulsion=c.self_repulsion)
        chain = body.chain.restricted(list(body.link_names), JOINTS)
        self._limits = chain.lower, chain.upper, chain.velocity
        self.controllers = {"approach": self._approach(), "final": self._final()}
        self.controllers["retreat"] = self.controllers["approach"]
        self.loop = ReactiveLoop(self.controllers["approach"], watchdog=c.watchdog)

    @property
    def fallbacks(self) -> int:
        """Queries of the person's field so far answered by its per-link fallback (``methods.person_field``)."""
        return fallbacks(self.human_field)

    @property
    def point_count(self) -> int:
        """Points of interest that keep away from the person (both arms)."""
        return len(self.points["both"])

    def _approach(self) -> Controller:
        """Every point of interest outside the keep-out level set (plus the estimate's margin)."""
        c = self.config
        clearance = np.full(self.point_count, c.keep_out + c.estimate_margin)
        human = Obstacle("human", self.human_field, "both", clearance=clearance, repulsion=c.repulsion, moving=True)
        return self._with([human])

    def _final(self) -> Controller:
        """The gripper close to the person's hand, the rest of the right arm at ``final_keep_out``, both by the
        close repulsion; the left arm still outside the keep-out level set."""
        c = self.config
        clearance = np.full(len(self.points["right"]), c.final_keep_out + c.estimate_margin)
        clearance[self.slices["gripper"]] = c.gripper_clearance
        left = np.full(len(self.points["left"]), c.keep_out + c.estimate_margin)
        return self._with([Obstacle("human", self.human_field, "right", clearance=clearance,
                                    repulsion=c.close_repulsion, moving=True),
                           Obstacle("human-left", self.human_field, "left", clearance=left, repulsion=c.repulsion,
                                    moving=True)])

    def _with(self, human: list[Obstacle]) -> Controller:
        return Controller(self.kinematics, {HAND: "hand"}, [self._self] + human, *self._limits,
                          repulsion=self.config.repulsion, dt=self.config.task.dt, combine="active")

    def person_hand(self, q: np.ndarray, root: np.ndarray) -> np.ndarray:
        """(3,) world position of the person's right grasp point at (q, root)."""
        return self.grasp.at(q[None], root[None])[0, 0]

    def handover_point(self, q: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the object passes, ``object_offset`` ahead of the person's hand towards the robot, and the unit
        (3,) horizontal direction from the hand to the robot (at the origin)."""
        hand = self.person_hand(q, root)
        towards = -hand.copy()
        towards[2] = 0.0
        towards /= max(np.linalg.norm(towards), 1e-9)
        return hand + self.config.object_offset * towards, towards

    def true_distances(self, q_robot: np.ndarray, q_human: np.ndarray, root: np.ndarray) -> dict[str, float]:
        """The smallest distance per point group to the person at the true pose: by the learned field and by the
        exact mesh distance, metres."""
        world = self.kinematics(q_robot)["both"][0].numpy()
        local = (world - root[:3, 3]) @ root[:3, :3]
        learned = np.asarray(self.human_field.distance_only(local.astype(np.float32), q_human.astype(np.float32)))
        exact = self.exact(local, q_human)[0]
        out = {}
        for group, part in self.slices.items():
            out[f"{group}_learned"], out[f"{group}_exact"] = float(learned[part].min()), float(exact[part].min())
        return out


GRIPPER_POINTS = 16  # of the right arm's 66 points of interest, those on the palm and its finger hull


def _points_of_interest(body, poi: PoIConfig) -> tuple[dict[str, PointsOfInterest], dict[str, slice]]:
    """The point groups the controllers ask for: the hand's grasping frame, the right arm's 66 points (its links,
    then the gripper's), both arms' 132 (the person's field asks these at once) and the left arm's; and where
    the arm, gripper and left-arm points sit in the 132."""
    link, offset = body.frame_offset(f"hand_{HAND}_grasping_frame")
    arm_links = tuple(p.format(side=HAND) for p in poi.links if "palm" not in p)
    groups = {"arm": on_links(body, arm_links, poi.per_arm - GRIPPER_POINTS, seed=poi.seed),
              "gripper": on_links(body, (f"hand_{HAND}_palm_link",), GRIPPER_POINTS, seed=poi.seed),
              "left": on_links(body, tuple(p.format(side="left") for p in poi.links), poi.per_arm, seed=poi.seed)}
    ends = np.cumsum([len(g) for g in groups.values()])
    slices = {name: slice(end - len(g), end) for (name, g), end in zip(groups.items(), ends)}
    right = _joined([groups["arm"], groups["gripper"]])
    points = {"hand": PointsOfInterest((link,), offset[None]), "right": right,
              "both": _joined([right, groups["left"]]), "left": groups["left"]}
    return points, slices


def _joined(groups: list[PointsOfInterest]) -> PointsOfInterest:
    return PointsOfInterest(tuple(n for g in groups for n in g.links), np.concatenate([g.points for g in groups]))
