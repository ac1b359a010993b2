"""The handover of paper Fig. 1 through the whole perception loop, in simulation.

A person stands in front of TIAGo++ and holds out a hand (``motion.handover``). A simulated body tracker reports
the person's keypoints at 30 Hz (the true landmarks of the clip's pose, with noise, dropouts, latency and an
outage); the keypoint inverse kinematics turns each frame into the person's configuration and pose; the
robot-side loop (``control.loop``) poses the person's learned field from that estimate, queries it at 132 points
of interest (both arms) and feeds the controller, under a watchdog. The robot brings the object it holds to the
person's hand:

- *approach*: the hand goes to a point ``approach_gap`` short of the handover point while every point of interest
  keeps outside the ``keep_out`` level set of the person's field (20 cm, Fig. 1) plus ``estimate_margin``;
- *final approach*, once the hand is there and the person's hand has been still for ``still_s``: the gripper's
  points may come close (they keep only ``gripper_clearance``), the rest of the arm keeps ``final_keep_out``;
- *handed over* after ``hold_steps`` steps within ``success_radius`` of the handover point: the object passes to
  the person, and the hand *retreats* to the approach point under the full keep-out again.

Every step records, beside what the controller read, the true distances of the points of interest to the person
(the learned field and the exact mesh distance at the clip's true pose), the watchdog's state and each stage's
time.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from redsdf.control.apf import Controller, Obstacle, RepulsionConfig
from redsdf.control.loop import ReactiveLoop, WatchdogConfig
from redsdf.control.poi import PointKinematics, PointsOfInterest, on_links
from redsdf.envs.handover import HandoverConfig, HandoverEnv
from redsdf.envs.hri import HAND, JOINTS, LEFT_ARM
from redsdf.experiments.methods import PoIConfig
from redsdf.motion.handover import HandoverMotion, HandoverMotionConfig
from redsdf.motion.pick_place import GRASP_POINT
from redsdf.perception.ik import BodyPoints, KeypointFitConfig, KeypointFitter
from redsdf.perception.keypoints import FORMATS

PHASES = ("approach", "final", "retreat")


@dataclass
class TrackerConfig:
    """The simulated body tracker: what a depth camera's skeleton tracking delivers."""

    format: str = "azure-kinect"  # whose keypoints (perception.keypoints.FORMATS)
    rate_hz: float = 30.0  # frames per second (Azure Kinect: 30)
    noise: float = 0.02  # metres, standard deviation per axis of each keypoint
    dropout: float = 0.2  # probability that a keypoint is missing from a frame
    latency_s: float = 0.03  # from capture to the estimate's arrival
    outage: tuple[float, float] | None = (3.2, 3.8)  # seconds with no frames at all (the watchdog's test)

    def __post_init__(self) -> None:
        if self.format not in FORMATS:
            raise ValueError(f"unknown keypoint format '{self.format}'; known: {', '.join(FORMATS)}")
        if self.rate_hz <= 0 or self.noise < 0 or not 0 <= self.dropout < 1 or self.latency_s < 0:
            raise ValueError("need rate_hz > 0, noise >= 0, dropout in [0, 1) and latency_s >= 0")


@dataclass
class HandoverExperimentConfig:
    """Handover episodes on seeds seed, seed + 1, ...; lengths in metres, speeds in m/s."""

    seed: int = 0
    episodes: int = 1
    task: HandoverConfig = field(default_factory=HandoverConfig)
    motion: HandoverMotionConfig = field(default_factory=HandoverMotionConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    fit: KeypointFitConfig = field(default_factory=KeypointFitConfig)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    keep_out: float = 0.20  # the level set of the person's field no point of interest enters (paper Fig. 1)
    estimate_margin: float = 0.03  # added to it: the keypoint estimate's error at this tracker's noise (README)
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
    human_model: str = "human-motion-links"  # asked within the URDF's limits: its groups do not depend on q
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


class SimulatedTracker:
    """A body tracker watching a clip: every 1 / rate_hz (none during the outage) it captures the format's
    landmarks at the clip's true pose, with noise and dropouts, seeded, and delivers the frame ``latency_s``
    later."""

    def __init__(self, config: TrackerConfig, body, clip, seed: int, until_s: float):
        from redsdf.perception.keypoints import landmarks_for

        self.config, self.clip = config, clip
        self.names = FORMATS[config.format]
        self.landmarks = BodyPoints.landmarks(body, landmarks_for(self.names, config.format))
        self.rng = np.random.default_rng([seed, 21])
        times = np.arange(0.0, until_s, 1.0 / config.rate_hz)
        if config.outage is not None:
            times = times[(times < config.outage[0]) | (times >= config.outage[1])]
        self._captures = list(times)
        self._pending: list[tuple[float, tuple[np.ndarray, np.ndarray]]] = []  # (capture time, frame) on the way

    def arrived(self, now_s: float) -> list[tuple[float, tuple[np.ndarray, np.ndarray]]]:
        """The frames delivered by ``now_s``, oldest first: (capture time s, (positions (K, 3) metres with NaN
        where dropped, confidences (K,)))."""
        while self._captures and self._captures[0] <= now_s + 1e-9:
            stamp = self._captures.pop(0)
            frame = self.clip.frame_at(stamp, loop=False)
            self._pending.append((stamp, self.frame(self.clip.q[frame].astype(np.float64),
                                                    self.clip.root[frame].astype(np.float64))))
        due = [p for p in self._pending if p[0] + self.config.latency_s <= now_s + 1e-9]
        self._pending = self._pending[len(due):]
        return due

    def frame(self, q: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (K, 3) metres (NaN where dropped) and confidences (K,) of one frame at pose (q, root)."""
        c = self.config
        positions = self.landmarks.at(q[None], root[None])[0] + self.rng.normal(0.0, c.noise, (len(self.names), 3))
        seen = self.rng.random(len(self.names)) >= c.dropout
        return np.where(seen[:, None], positions, np.nan), seen.astype(np.float64)


class HandoverScene:
    """The simulation, the models, the fitter and the controllers of each phase."""

    def __init__(self, config: HandoverExperimentConfig):
        import torch

        import redsdf

        torch.set_num_threads(config.threads)
        self.config = c = config
        self.env = HandoverEnv(c.task)
        body, human = self.env.body, self.env.human_body
        self.human_field = redsdf.load(c.human_model)
        if hasattr(self.human_field, "with_limits"):
            self.human_field = self.human_field.with_limits(human.limits)
        self.exact = human.exact
        self.fitter = KeypointFitter(human, FORMATS[c.tracker.format], c.tracker.format, c.fit,
                                     limits=self.human_field.joint_limits)
        self.grasp = BodyPoints(human, ["right_hand"], GRASP_POINT[None])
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


class _Phases:
    """Which phase the handover is in, and the hand's target, from the robot's hand and the person's estimate.

    The estimate jitters with the tracker's noise, so the handover point is low-pass filtered (time constant
    ``SMOOTHING_S``) and the person's hand counts as still when every estimate of it over the last ``still_s``
    lies within ``STILL_RADIUS`` of their mean.
    """

    SMOOTHING_S = 0.2
    STILL_RADIUS = 0.04

    def __init__(self, scene: HandoverScene):
        self.scene, self.config = scene, scene.config
        self.phase, self.within = "approach", 0
        self.handed_over_s: float | None = None
        self._seen: list[tuple[float, np.ndarray]] = []  # (capture time, the estimate's hand)
        self._point: np.ndarray | None = None
        self._direction = np.array([-1.0, 0.0, 0.0])
        self._time = None

    def _follow(self, estimate, time_s: float) -> None:
        if self._seen and estimate.stamp_s <= self._seen[-1][0]:
            return
        handover, self._direction = self.scene.handover_point(estimate.q, estimate.pose)
        self._seen = [(t, h) for t, h in self._seen if t >= estimate.stamp_s - self.config.still_s - 1e-9]
        self._seen.append((estimate.stamp_s, handover))
        if self._point is None:
            self._point = handover
        else:
            blend = 1.0 - np.exp(-(estimate.stamp_s - self._time) / self.SMOOTHING_S)
            self._point = self._point + blend * (handover - self._point)
        self._time = estimate.stamp_s

    def _still(self) -> bool:
        if not self._seen or self._seen[-1][0] - self._seen[0][0] < self.config.still_s - 0.05:
            return False
        hands = np.stack([h for _, h in self._seen])
        return bool(np.linalg.norm(hands - hands.mean(axis=0), axis=1).max() < self.STILL_RADIUS)

    def update(self, time_s: float, robot_hand: np.ndarray, estimate) -> np.ndarray:
        """The hand's target now (3,) metres; moves the phase on."""
        c = self.config
        self._follow(estimate, time_s)
        approach = self._point + c.approach_gap * self._direction
        target = self._point if self.phase == "final" else approach
        close = np.linalg.norm(robot_hand - target) < (c.success_radius if self.phase == "final" else 0.04)
        self.within = self.within + 1 if close else 0
        if self.phase == "approach" and self.within >= 5 and self._still():
            self.phase, self.within = "final", 0
        elif self.phase == "final" and self.within >= c.hold_steps:
            self.phase, self.within, self.handed_over_s = "retreat", 0, time_s
        return self._point if self.phase == "final" else approach


def run_handover(config: HandoverExperimentConfig, seed: int, scene: HandoverScene | None = None, observer=None,
                 progress: bool = False) -> dict:
    """The episode of ``seed`` (the person and the tracker's noise); returns its record with a per-step trace.
    ``observer(step, scene, q, row)`` is called after every step with that step's trace row (pictures)."""
    from tqdm.auto import tqdm

    scene = scene or HandoverScene(config)
    env, c = scene.env, config
    clip = HandoverMotion(c.motion).clip(seed)
    tracker = SimulatedTracker(c.tracker, env.human_body, clip, seed, c.task.episode_s)
    q, _ = env.reset(clip)
    loop = scene.loop
    loop.switch(scene.controllers["approach"])
    loop.reset()
    phases = _Phases(scene)
    trace, reasons, contact = [], {}, None
    bar = tqdm(total=c.task.steps, desc="handover", unit="step", disable=not progress, dynamic_ncols=True)
    for step in range(c.task.steps):
        now = step * c.task.dt
        for stamp, frame in tracker.arrived(now):
            reason = loop.perceive(_estimator(scene.fitter), frame, stamp)
            if reason:
                reasons[f"{stamp:.3f}"] = reason
        hand = env.hand()
        target = phases.update(now, hand, loop.estimate) if loop.estimate is not None else hand
        loop.switch(scene.controllers[phases.phase])
        result = loop.step(q, {HAND: target}, now)
        carried = phases.handed_over_s is None
        outcome = env.step(result.qdot, carried=carried)
        if not carried:  # the object is in the person's hand
            pose = np.eye(4)
            pose[:3, 3] = scene.handover_point(*outcome.human)[0]
            env.carry(pose)
        distances = scene.true_distances(outcome.q, *outcome.human)
        trace.append({"t": round(now, 4), "phase": phases.phase, "state": result.state, "age_s": result.age_s,
                      "pose_ms": result.pose_ms, "query_ms": result.query_ms, "control_ms": result.control_ms,
                      "hand_error": float(np.linalg.norm(outcome.hand - target)),
                      "hand_speed": float(np.linalg.norm(outcome.hand - hand) / c.task.dt), **distances})
        q = outcome.q
        if observer is not None:
            observer(step + 1, scene, q, trace[-1])
        bar.update(1)
        hit = outcome.contacts.get("human") or outcome.contacts.get("self")
        if hit:
            contact = f"{hit[0].link_a} - {hit[0].link_b}"
            break
    bar.close()
    record = summarise(trace, c, phases.handed_over_s, contact, reasons, scene.point_count)
    return {"method": "handover", "seed": seed, **record, "trace": trace}


def _estimator(fitter: KeypointFitter):
    """The robot-side loop's estimator: a tracker frame (positions, confidences) -> (q, pose), or the reason
    there is none."""
    def estimate(frame, stamp: float):
        result = fitter.update(frame[0], frame[1], stamp)
        return result if isinstance(result, str) else (result[0], result[1])
    return estimate


def summarise(trace: list[dict], config: HandoverExperimentConfig, handed_over_s: float | None,
              contact: str | None, reasons: dict, point_count: int) -> dict:
    """The episode's numbers: did the object pass, how close the points came to the person before the final
    approach (true pose: learned field and exact distance), what the watchdog did, and what each stage took."""
    before = [r for r in trace if r["phase"] == "approach"]
    final = [r for r in trace if r["phase"] == "final"]
    after = [r for r in trace if r["phase"] == "retreat"]

    def smallest(rows, key):
        return round(min((r[key] for r in rows), default=float("nan")), 4)

    def groups(rows, kind):
        return {g: smallest(rows, f"{g}_{kind}") for g in ("arm", "gripper", "left")}

    perceived = [r for r in trace if r["pose_ms"] > 0]
    tracking = [r for r in trace if r["state"] == "tracking"]

    def median(rows, key):
        return round(float(np.median([r[key] for r in rows])), 3) if rows else None

    def p95(rows, key):
        return round(float(np.percentile([r[key] for r in rows], 95)), 3) if rows else None

    loop_ms = [r["pose_ms"] + r["query_ms"] + r["control_ms"] for r in tracking if r["pose_ms"] > 0]
    return {
        "handed_over": handed_over_s is not None,
        "handed_over_s": None if handed_over_s is None else round(handed_over_s, 3),
        "final_approach_s": next((r["t"] for r in final), None), "contact": contact,
        "steps": len(trace),
        "approach_min_learned": groups(before, "learned"), "approach_min_exact": groups(before, "exact"),
        "final_min_exact": groups(final, "exact"), "retreat_min_exact": groups(after, "exact"),
        "keep_out": config.keep_out,
        "entered_keep_out_before_final": bool(any(min(r[f"{g}_exact"], r[f"{g}_learned"]) < config.keep_out
                                                  for r in before for g in ("arm", "gripper", "left"))),
        "watchdog": {s: sum(r["state"] == s for r in trace) for s in ("tracking", "braking", "stopped")},
        "frames_not_solved": len(reasons),
        "timing_ms": {"pose_update": {"median": median(perceived, "pose_ms"), "p95": p95(perceived, "pose_ms")},
                      "field_query": {"median": median(tracking, "query_ms"), "p95": p95(tracking, "query_ms")},
                      "control_step": {"median": median(tracking, "control_ms"), "p95": p95(tracking, "control_ms")},
                      "perception_to_velocity": {"median": round(float(np.median(loop_ms)), 3) if loop_ms else None,
                                                 "p95": round(float(np.percentile(loop_ms, 95)), 3) if loop_ms
                                                 else None}},
        "points_of_interest": point_count,
    }


SCENE_CAMERA = {"eye": (0.45, -1.95, 1.45), "look_at": (0.72, -0.32, 1.0), "fov": 45.0}
TRACE_COLUMNS = ("t", "phase", "state", "age_s", "pose_ms", "query_ms", "control_ms", "hand_error", "hand_speed",
                 "arm_learned", "arm_exact", "gripper_learned", "gripper_exact", "left_learned", "left_exact")


@lru_cache(maxsize=1)
def _scene(setup: str) -> HandoverScene:
    """A worker process's scene, made once per set-up (a JSON string)."""
    return HandoverScene(_config(setup))


def _config(setup: str) -> HandoverExperimentConfig:
    values = json.loads(setup)
    return HandoverExperimentConfig(
        task=HandoverConfig(**values.pop("task")), motion=HandoverMotionConfig(**values.pop("motion")),
        tracker=TrackerConfig(**values.pop("tracker")),
        fit=KeypointFitConfig(**values.pop("fit")), watchdog=WatchdogConfig(**values.pop("watchdog")),
        repulsion=RepulsionConfig(**values.pop("repulsion")), close_repulsion=RepulsionConfig(**values.pop(
            "close_repulsion")), self_repulsion=RepulsionConfig(**values.pop("self_repulsion")),
        poi=PoIConfig(**values.pop("poi")), **values)


def _setup(config: HandoverExperimentConfig) -> str:
    """What every episode shares, as a JSON string: all of the config but the seeds and their number."""
    values = config.to_dict()
    values.pop("seed"), values.pop("episodes")
    return json.dumps(values, sort_keys=True)


def handover_episode(setup: str, method: str, seed: int, trace: bool) -> dict:
    """One episode for the runner (``experiments.runner.run_episodes``): its record, the trace if asked."""
    record = run_handover(_config(setup), seed, _scene(setup))
    if not trace:
        record.pop("trace")
    return record


def run_and_report(config: HandoverExperimentConfig, out: str | os.PathLike, workers: int | None = None,
                   pictures: bool = True, progress: bool = True) -> dict:
    """The episodes and what they leave in ``out``: episodes.jsonl (resumable) and .csv, summary.json, table.md,
    the first episode's trace.csv and, with ``pictures``, its approach strip, distances over time and the
    person's keep-out level set as a red cloud in the scene (paper Fig. 1). Returns the summary."""
    from redsdf.atomic import write_text
    from redsdf.experiments import report
    from redsdf.experiments.runner import run_episodes

    out = Path(out)
    seeds = list(range(config.seed, config.seed + config.episodes))
    records = run_episodes(handover_episode, _setup(config), ["handover"], seeds, out,
                           workers=workers or min(os.cpu_count() or 1, config.episodes), progress=progress)
    first = next(r for r in records if r["seed"] == config.seed)
    report.write_csv(first["trace"], out / "trace.csv", columns=TRACE_COLUMNS)
    summary = summarise_episodes(records, config)
    table = format_table(summary)
    report.write_csv(records, out / "episodes.csv", columns=EPISODE_COLUMNS)
    report.write_summary(summary, table, out, config.to_dict())
    if pictures:
        plot_distances(first["trace"], config, out / "distances.png")
        picture_episode(config, out)
    return summary


EPISODE_COLUMNS = ("seed", "handed_over", "handed_over_s", "final_approach_s", "contact",
                   "entered_keep_out_before_final", "frames_not_solved", "steps")


def summarise_episodes(records: list[dict], config: HandoverExperimentConfig) -> dict:
    """Over the episodes: how many handed the object over, touched, or let a point into the keep-out level set
    before the final approach; the closest approach before it; the time to hand over; each stage's time (the
    median of the episodes' medians)."""
    from redsdf.experiments.runner import mean_ci

    count = len(records)
    closest = [min(r["approach_min_exact"].values()) for r in records]
    times = [r["handed_over_s"] for r in records if r["handed_over"]]
    timing = {stage: {q: round(float(np.median([r["timing_ms"][stage][q] for r in records
                                                  if r["timing_ms"][stage][q] is not None])), 3)
                      for q in ("median", "p95")} for stage in records[0]["timing_ms"]}
    return {"episodes": count, "handed_over": sum(r["handed_over"] for r in records),
            "contacts": sum(r["contact"] is not None for r in records),
            "entered_keep_out_before_final": sum(r["entered_keep_out_before_final"] for r in records),
            "closest_before_final_m": {"min": round(min(closest), 4), "median": round(float(np.median(closest)), 4)},
            "closest_in_final_m": {g: {"min": round(min(r["final_min_exact"][g] for r in records), 4),
                                       "median": round(float(np.median([r["final_min_exact"][g] for r in records])),
                                                       4)} for g in ("gripper", "arm", "left")},
            "handed_over_s": {"median": round(float(np.median(times)), 3) if times else None,
                              "mean_ci": [round(v, 3) for v in mean_ci(times)] if times else None},
            "watchdog_steps": {s: int(sum(r["watchdog"][s] for r in records)) for s in ("tracking", "braking",
                                                                                        "stopped")},
            "keep_out": config.keep_out, "points_of_interest": records[0]["points_of_interest"],
            "timing_ms": timing}


def format_table(summary: dict) -> str:
    """The episodes' numbers as Markdown."""
    n, timing = summary["episodes"], summary["timing_ms"]
    closest = summary["closest_before_final_m"]
    rows = [("episodes", str(n)),
            ("object handed over", f"{summary['handed_over']}/{n}"),
            ("contact with the person or itself", f"{summary['contacts']}/{n}"),
            (f"a point inside the {100 * summary['keep_out']:.0f} cm level set before the final approach (exact "
             "distance, true pose)", f"{summary['entered_keep_out_before_final']}/{n}"),
            ("closest point of interest before the final approach: min / median (cm)",
             f"{100 * closest['min']:.1f} / {100 * closest['median']:.1f}"),
            ("closest in the final approach, gripper / rest of the right arm / left arm: min (cm)",
             " / ".join(f"{100 * summary['closest_in_final_m'][g]['min']:.1f}" for g in ("gripper", "arm", "left"))),
            ("time to hand over: median (s)", str(summary["handed_over_s"]["median"])),
            ("control steps tracking / braking / stopped", " / ".join(str(v) for v in
                                                                      summary["watchdog_steps"].values())),
            ("points of interest", str(summary["points_of_interest"]))]
    for stage, label in (("pose_update", "pose update (keypoints to the person's q and pose)"),
                         ("field_query", "the person's field at the points of interest"),
                         ("control_step", "the rest of the control step"),
                         ("perception_to_velocity", "perception to joint velocity")):
        rows.append((f"{label}, ms, 1 thread: median / p95", f"{timing[stage]['median']} / {timing[stage]['p95']}"))
    return "| | |\n|---|---|\n" + "".join(f"| {a} | {b} |\n" for a, b in rows)


def picture_episode(config: HandoverExperimentConfig, out: Path) -> None:
    """The first episode again in this process, with pictures: a strip of the approach and, when the final
    approach begins, the scene with the person's keep-out level set (as perceived) as a red cloud."""
    from redsdf.envs.bullet import project
    from redsdf.experiments import report

    scene = _scene(_setup(config))
    frames, shown, level = [], {round(t * config.task.control_hz) for t in (0.5, 2.0, 3.5, 4.5, 6.0, 9.0)}, []

    def observe(step: int, scene: HandoverScene, q: np.ndarray, row: dict) -> None:
        if step in shown:
            image, camera = scene.env.robot.render(**SCENE_CAMERA)
            pixels, _ = project(camera, scene.kinematics(q)["both"][0].numpy())
            frames.append((step * config.task.dt, image, pixels))
        if not level and row["phase"] == "final" and scene.loop.estimate is not None:
            level.append(_level_set_frame(scene, config, step * config.task.dt))

    run_handover(config, config.seed, scene, observer=observe)
    report.episode_strip(frames, out / "approach_strip.png", f"handover, seed {config.seed}: the points of interest "
                         "in blue")
    if level:
        report.episode_strip(level, out / "level_set.png", f"{100 * config.keep_out:.0f} cm level set of the "
                             f"perceived person ({config.human_model})", colour="tab:red", size=1)


def _level_set_frame(scene: HandoverScene, config: HandoverExperimentConfig, time_s: float):
    """(time, image, pixels) of the scene now with the keep-out level set of the person's estimate."""
    from redsdf.envs.bullet import project
    from redsdf.pictures import level_set_points

    estimate, field = scene.loop.estimate, scene.human_field
    radius = float(getattr(field, "radius", None) or field.metadata["body"]["radius"])
    local = level_set_points(field, field.centre, radius, estimate.q, level=config.keep_out, count=15000)
    world = local @ estimate.pose[:3, :3].T + estimate.pose[:3, 3]
    image, camera = scene.env.robot.render(**SCENE_CAMERA)
    return time_s, image, project(camera, world)[0]


def plot_distances(trace: list[dict], config: HandoverExperimentConfig, path: Path) -> None:
    """The closest exact distance of each point group to the person over time, the keep-out level, the phases
    and the watchdog's stops."""
    from redsdf.experiments.report import _figure, _save

    plt, figure, axes = _figure(1, 1, (7.5, 3.2))
    axis = axes[0][0]
    t = np.array([r["t"] for r in trace])
    for group, colour in (("arm", "tab:blue"), ("gripper", "tab:orange"), ("left", "tab:green")):
        axis.plot(t, [100 * r[f"{group}_exact"] for r in trace], color=colour, label=f"{group} (exact)")
    axis.axhline(100 * config.keep_out, color="tab:red", linestyle="--", label=f"{100 * config.keep_out:.0f} cm level")
    final = [r["t"] for r in trace if r["phase"] == "final"]
    if final:
        axis.axvspan(final[0], final[-1], color="0.9", label="final approach")
    stopped = t[[r["state"] != "tracking" for r in trace]]
    if len(stopped):
        axis.scatter(stopped, np.zeros(len(stopped)), marker="|", color="black", label="watchdog: braking/stopped")
    axis.set_xlabel("time (s)")
    axis.set_ylabel("closest distance to the person (cm)")
    axis.legend(fontsize=7, loc="upper right")
    axis.grid(alpha=0.3)
    figure.tight_layout()
    _save(plt, figure, path)
