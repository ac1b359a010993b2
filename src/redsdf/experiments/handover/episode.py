"""One handover episode: the phases (approach, final approach, retreat), the loop over control steps, and the
episode's numbers."""

from __future__ import annotations

import json
from dataclasses import asdict
from functools import lru_cache

import numpy as np

from redsdf.envs.hri import HAND
from redsdf.experiments.handover.scene import HandoverExperimentConfig, HandoverScene
from redsdf.experiments.handover.tracker import SimulatedTracker
from redsdf.experiments.runner import contact_record
from redsdf.motion.clip import clamp_to_limits
from redsdf.motion.handover import HandoverMotion
from redsdf.perception.ik import KeypointFitter


PHASES = ("approach", "final", "retreat")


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
    name, clip = episode_clip(c, seed)
    clip, clamped = clamp_to_limits(clip.for_body(env.human_body.joint_names), env.human_body.limits, name)
    tracker = SimulatedTracker(c.tracker, env.human_body, clip, seed, c.task.episode_s)
    q, _ = env.reset(clip)
    loop = scene.loop
    loop.switch(scene.controllers["approach"])
    loop.reset()
    phases = _Phases(scene)
    trace, reasons, contact = [], {}, None
    faults = fallback_steps = 0  # control steps the fail-safe stopped; steps the person's per-link fallback answered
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
        answered_before = scene.fallbacks
        result = loop.step(q, {HAND: target}, now)
        faults += bool(result.reason)
        fallback_steps += scene.fallbacks > answered_before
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
        what = next((w for w in ("human", "self") if outcome.contacts.get(w)), None)
        if what:
            contact = contact_record(what, outcome.contacts[what][0], (step + 1) * c.task.dt)
            break
    bar.close()
    record = summarise(trace, c, phases.handed_over_s, contact, reasons, scene.point_count)
    return {"method": "handover", "seed": seed, "clip": name, **record, "faults": faults, "fallbacks": fallback_steps,
            "clip_clamped": clamped.values, "trace": trace}


@lru_cache(maxsize=4)
def _motion(settings: str, height: float | None) -> HandoverMotion:
    """The handover motion of ``settings`` (a HandoverMotionConfig as JSON) for a person ``height`` metres tall."""
    from redsdf.geometry.articulated import load_human
    from redsdf.motion.handover import HandoverMotionConfig
    from redsdf.motion.pick_place import PickPlaceConfig, PickPlaceGenerator

    config = HandoverMotionConfig(**json.loads(settings))
    return HandoverMotion(config, PickPlaceGenerator(PickPlaceConfig(fps=config.fps), load_human(height)))


def episode_clip(config: HandoverExperimentConfig, seed: int):
    """(name, clip) the person plays in the episode of ``seed``: a generated handover, or the user's clip number
    (seed - first seed) mod their count (``config.clips``)."""
    if not config.clips:  # made for the person's size
        return f"handover {seed}", _motion(json.dumps(asdict(config.motion)), config.task.human_height).clip(seed)
    from redsdf.motion.clip import read_clips

    clips = read_clips(config.clips)  # InputError for a folder without clips
    return clips[(seed - config.seed) % len(clips)]


def _estimator(fitter: KeypointFitter):
    """The robot-side loop's estimator: a tracker frame (positions, confidences) -> (q, pose), or the reason
    there is none."""
    def estimate(frame, stamp: float):
        result = fitter.update(frame[0], frame[1], stamp)
        return result if isinstance(result, str) else (result[0], result[1])
    return estimate


def summarise(trace: list[dict], config: HandoverExperimentConfig, handed_over_s: float | None,
              contact: dict | None, reasons: dict, point_count: int) -> dict:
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
        "final_approach_s": next((r["t"] for r in final), None),
        "contact": None if contact is None else " - ".join(contact["links"]), "contact_detail": contact,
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
