"""Separation that keeps up with a moving person, in the spirit of ISO/TS 15066 speed and separation monitoring.

Eq. 5-6 push by distance alone: a hand 15 cm away closing at 7 m/s gets the push of a still one, three control
periods before contact. ISO/TS 15066 keeps instead a protective separation distance that grows with the
person's and the robot's speeds and the robot's reaction and stopping times,

    S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z,

v_h the person's approach speed, v_r the robot's, T_r its reaction time, T_s its stopping time, S_s the distance
it travels while stopping, C the intrusion distance and Z the uncertainties. Here every term is per point of
interest: v_h is the rate at which the person's distance at that point shrinks (``Field.distance_rate`` through
the person's field, plus its base frame's motion), v_r the point's own speed towards the person under the last
attraction, S_s = v_r T_s / 2 (constant deceleration), C the field's safety margin (a conservative query) and Z the
person's estimate's error. A point is pushed as eq. 5-6 push a point at d - S_h - Z, the person where it will
be by the time the robot has stopped; the attraction to the target slows down as the smallest d - S_p falls
below ``slow_within_m`` (the push away from the person is never slowed: it is what opens the separation again).

The person's motion comes from filtered differences of successive estimates (``MotionEstimator``): a replayed
clip's frames or a tracker's fits alike. Knows no simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation


@dataclass
class SeparationConfig:
    """The protective separation distance's terms (module docstring); seconds and metres."""

    reaction_s: float = 0.05  # T_r: from the person's pose to the robot's response: a 30 Hz estimate's age (one
    # frame) plus the control period (1/60 s), rounded up
    stopping_s: float = 0.10  # T_s: a chosen value, not measured on a robot (TIAGo++'s arm would brake from its
    # 2 rad/s speed limit at 20 rad/s^2)
    estimate_error_m: float = 0.0  # Z: the person's pose estimate's error; 0 for a replayed clip, the keypoint
    # fit's measured error when tracking (docs/perception.md)
    slow_within_m: float | None = 0.10  # the attraction scales linearly from 1 at this separation beyond S_p to 0
    # at S_p (speed scaling); None: no speed scaling

    def __post_init__(self) -> None:
        if self.reaction_s < 0 or self.stopping_s < 0 or self.estimate_error_m < 0:
            raise ValueError("reaction_s, stopping_s and estimate_error_m must be non-negative")
        if self.slow_within_m is not None and self.slow_within_m <= 0:
            raise ValueError(f"slow_within_m must be positive or None, got {self.slow_within_m}")

    @property
    def look_ahead_s(self) -> float:
        """T_r + T_s: how long the person goes on closing before the robot has reacted and stopped."""
        return self.reaction_s + self.stopping_s

    def person_distance(self, person_speed: torch.Tensor) -> torch.Tensor:
        """S_h + Z (P,) metres for the person's approach speeds (P,) m/s (moving apart counts as 0): the push
        treats the person as this much nearer."""
        return person_speed.clamp(min=0) * self.look_ahead_s + self.estimate_error_m

    def robot_distance(self, robot_speed: torch.Tensor) -> torch.Tensor:
        """S_r + S_s (P,) metres for the robot's approach speeds (P,) m/s under its attraction (moving apart
        counts as 0): what speed scaling adds. Kept out of the push, where the robot's own speed would feed
        back into the command that makes it (a push that stops the approach removes its own cause, the next
        step approaches again: a period-2 oscillation)."""
        return robot_speed.clamp(min=0) * (self.reaction_s + self.stopping_s / 2)

    def protective_distance(self, person_speed: torch.Tensor, robot_speed: torch.Tensor) -> torch.Tensor:
        """S_p (P,) metres (module docstring); the safety margin C is the conservative query's, not added here."""
        return self.person_distance(person_speed) + self.robot_distance(robot_speed)

    def speed_scale(self, separation: float) -> float:
        """The factor on the attraction for the smallest d - S_p (metres): 1 beyond ``slow_within_m``, 0 at or
        below 0, linear between."""
        if self.slow_within_m is None:
            return 1.0
        return float(np.clip(separation / self.slow_within_m, 0.0, 1.0))


@dataclass
class BodyMotion:
    """How a moving body moves: its joints' velocities (its field's joint order, rad/s or m/s) and its base
    frame's twist in the robot's base frame (linear m/s of the frame's origin, angular rad/s)."""

    q_rate: np.ndarray
    linear: np.ndarray
    angular: np.ndarray

    @classmethod
    def still(cls, dof: int) -> "BodyMotion":
        return cls(np.zeros(dof), np.zeros(3), np.zeros(3))


class MotionEstimator:
    """A body's motion from successive estimates of its pose: differences between estimates with new stamps,
    low-pass filtered with ``time_constant_s`` (each new difference weighs 1 - exp(-dt / tau)), so that a
    tracker's jitter is damped while a swing is followed within a frame or two.

    An estimate with the stamp of the last one (a replayed frame held for two control steps) changes nothing.
    """

    def __init__(self, time_constant_s: float = 0.02):
        if time_constant_s < 0:
            raise ValueError(f"time_constant_s must be non-negative, got {time_constant_s}")
        self.time_constant_s = time_constant_s
        self.reset()

    def reset(self) -> None:
        self._last: tuple[np.ndarray, np.ndarray, float] | None = None
        self.motion: BodyMotion | None = None

    def update(self, q: np.ndarray, pose: np.ndarray, stamp_s: float) -> BodyMotion:
        """The motion after an estimate: q (dof,), pose (4, 4) of the body's base frame in the robot's, captured
        at ``stamp_s`` seconds; a body seen once is still."""
        q, pose = np.asarray(q, dtype=np.float64), np.asarray(pose, dtype=np.float64)
        if self._last is None:
            self._last, self.motion = (q, pose, stamp_s), BodyMotion.still(len(q))
            return self.motion
        last_q, last_pose, last_stamp = self._last
        dt = stamp_s - last_stamp
        if dt <= 0:
            return self.motion
        turn = Rotation.from_matrix(pose[:3, :3] @ last_pose[:3, :3].T).as_rotvec()
        raw = BodyMotion((q - last_q) / dt, (pose[:3, 3] - last_pose[:3, 3]) / dt, turn / dt)
        weight = 1.0 if self.time_constant_s == 0 else 1.0 - np.exp(-dt / self.time_constant_s)
        m = self.motion
        self.motion = BodyMotion(*(a + weight * (b - a) for a, b in ((m.q_rate, raw.q_rate),
                                                                      (m.linear, raw.linear),
                                                                      (m.angular, raw.angular))))
        self._last = (q, pose, stamp_s)
        return self.motion


def reach_cutoff(field, q: np.ndarray, motion: BodyMotion, base: float, config: SeparationConfig) -> float:
    """Metres: beyond this distance no point of interest can be pushed this step, however the body moves within
    its bound: ``base`` (kappa and any margins) plus the fastest any point of the body can close
    (``LinkField.speed_bound`` and the base frame's twist over the body's reach) times T_r + T_s, plus Z. Infinite
    for a field without a speed bound (every point is then asked)."""
    bound = getattr(field, "speed_bound", None)
    if bound is None:
        return float("inf")
    reach = float(np.linalg.norm(field.centre)) + float(field.radius)
    carried = float(np.linalg.norm(motion.linear)) + float(np.linalg.norm(motion.angular)) * reach
    return base + (bound(q, motion.q_rate) + carried) * config.look_ahead_s + config.estimate_error_m


def approach(field, x: torch.Tensor, q: np.ndarray, pose: torch.Tensor, motion: BodyMotion,
             conservative: bool = False, cutoff: float | None = None
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A moving body's distance to points x (P, 3) of the robot's base frame, and how fast it closes on them.

    Args:
        field: the body's field (any ``Field``; a per-link one answers the rate in closed form).
        x: (P, 3) metres, robot base frame, float32.
        q: (dof,) the body's configuration; pose: (4, 4) float32, its base frame in the robot's.
        motion: its joints' velocities and its base frame's twist (``MotionEstimator``).
        conservative: subtract the field's safety margin from the distance.
        cutoff: as for ``Field.distance``: beyond it a cheaper answer, at least the cutoff, with rate 0
            (``reach_cutoff``).
    Returns:
        distance (P,) metres, gradient (P, 3) in the robot's base frame, and approach speed (P,) m/s: -d distance
        / dt at each (still) point, positive where the body closes on it.
    """
    rotation, translation = pose[:3, :3], pose[:3, 3]
    distance, gradient, rate = field.distance_rate((x - translation) @ rotation, q, motion.q_rate,
                                                   conservative=conservative, cutoff=cutoff)
    gradient = gradient @ rotation.T
    # the base frame's motion carries the whole body: the body point now at x moves at linear + angular x (x - origin)
    linear = torch.as_tensor(np.asarray(motion.linear, dtype=np.float32))
    angular = torch.as_tensor(np.asarray(motion.angular, dtype=np.float32))
    carried = linear + torch.cross(angular.expand_as(x), x - translation, dim=1)
    return distance, gradient, (gradient * carried).sum(dim=1) - rate
