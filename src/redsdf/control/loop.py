"""The robot side of the perception loop: the latest estimate of a person's pose, a watchdog on its age, and the
controller fed with both, timed per stage.

Perception delivers a person's configuration and pose with the time its frame was captured. Each control step
the loop asks how old that estimate is:

- younger than ``fresh_s``: the controller runs on it (the person's field at the robot's points of interest);
- older: the robot brakes. The last command made on a fresh estimate is scaled down linearly to zero at
  ``stop_s`` (no new command is made from the old pose), and the robot then stands until a fresh estimate comes;
- none yet: the robot stands.

It knows no simulator and no tracker: ``perceive`` takes any estimator, a callable from an observation to
(q, pose) or to the reason it could not tell (a string).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from redsdf.control.apf import Controller, rescale_to_limits


@dataclass
class WatchdogConfig:
    """How old a person's estimate may be, seconds since its frame was captured."""

    fresh_s: float = 0.1  # up to this age the controller runs on it: three frames of a 30 Hz tracker
    stop_s: float = 0.3  # by this age the robot has braked to a standstill

    def __post_init__(self) -> None:
        if not 0 <= self.fresh_s < self.stop_s:
            raise ValueError(f"need 0 <= fresh_s < stop_s, got {self.fresh_s} and {self.stop_s}")

    def factor(self, age_s: float) -> float:
        """1 while fresh, falling linearly to 0 at ``stop_s``, 0 beyond (and for an estimate never received)."""
        if not np.isfinite(age_s) or age_s >= self.stop_s:
            return 0.0
        if age_s <= self.fresh_s:
            return 1.0
        return (self.stop_s - age_s) / (self.stop_s - self.fresh_s)


@dataclass
class Estimate:
    """A person's configuration (field joint order), pose (4, 4) in the robot's base frame, and capture time."""

    q: np.ndarray
    pose: np.ndarray
    stamp_s: float
    pose_ms: float = 0.0  # what making it cost (the pose update stage)


@dataclass
class LoopStep:
    """One control step of the loop: the joint velocities and what the stages cost."""

    qdot: np.ndarray  # (dof,) rad/s or m/s
    state: str  # "tracking", "braking" or "stopped"
    age_s: float  # of the estimate in use, inf if none
    pose_ms: float  # the pose update that made the estimate (counted once, at the first step using it)
    query_ms: float  # the person's field at the points of interest
    control_ms: float  # the rest of the control step: kinematics, the other fields, the potential fields
    reason: str = ""  # why the controller's fail-safe stopped the robot, if it did
    nearest: dict[str, float] = field(default_factory=dict)  # metres, per obstacle, as the controller read them

    @property
    def total_ms(self) -> float:
        return self.pose_ms + self.query_ms + self.control_ms


class ReactiveLoop:
    """``controller`` fed from perception: its moving obstacles are the person (each group of points may see it
    with its own clearance and repulsion), all posed from one estimate."""

    def __init__(self, controller: Controller, watchdog: WatchdogConfig | None = None):
        self.controller = controller
        self._check(controller)
        self.watchdog = watchdog or WatchdogConfig()
        self.estimate: Estimate | None = None
        self._last_fresh = np.zeros(len(controller.joint_names))
        self._counted = True  # the current estimate's pose update was counted in a step
        self._stopped = True  # the robot stands (no estimate yet, or the watchdog stopped it)

    @staticmethod
    def _check(controller: Controller) -> None:
        if not any(o.moving for o in controller.obstacles):
            raise ValueError("the controller has no moving obstacle for the person")

    @property
    def obstacles(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.controller.obstacles if o.moving)

    def switch(self, controller: Controller) -> None:
        """Go on with another controller (a task's next phase); its PIDs start afresh."""
        self._check(controller)
        if controller is not self.controller:
            controller.reset()
            self.controller = controller

    def reset(self) -> None:
        self.controller.reset()
        self.estimate, self._counted, self._stopped = None, True, True
        self._last_fresh = np.zeros(len(self.controller.joint_names))

    def observe(self, q: np.ndarray, pose: np.ndarray, stamp_s: float, pose_ms: float = 0.0) -> None:
        """A new estimate of the person (its configuration, pose and capture time); an older one is ignored."""
        if self.estimate is not None and stamp_s <= self.estimate.stamp_s:
            return
        self.estimate = Estimate(np.asarray(q, dtype=np.float64), np.asarray(pose, dtype=np.float64), stamp_s, pose_ms)
        self._counted = False

    def perceive(self, estimator: Callable, observation, stamp_s: float) -> str:
        """Run ``estimator(observation, stamp_s)`` (timed as the pose update) and keep its estimate; returns "" or
        the reason it gave for not making one."""
        start = time.perf_counter()
        result = estimator(observation, stamp_s)
        elapsed = (time.perf_counter() - start) * 1e3
        if isinstance(result, str):
            return result
        self.observe(result[0], result[1], stamp_s, elapsed)
        return ""

    def step(self, q: np.ndarray, targets: dict[str, np.ndarray], now_s: float) -> LoopStep:
        """Joint velocities for the robot at q (dof,) at time ``now_s`` (the perception clock's seconds)."""
        age = np.inf if self.estimate is None else now_s - self.estimate.stamp_s
        factor = self.watchdog.factor(age)
        pose_ms = 0.0 if self._counted or self.estimate is None else self.estimate.pose_ms
        self._counted = True
        if factor == 1.0:
            if self._stopped:  # resuming: the PIDs' memory is of a robot that has since stood still
                self.controller.reset()
            self._stopped = False
            estimate = self.estimate
            observed = {name: (estimate.q, estimate.pose) for name in self.obstacles}
            command = self.controller.step(q, targets, observed=observed)
            query = sum(command.obstacle_ms.get(name, 0.0) for name in self.obstacles)
            self._last_fresh = command.qdot.copy()
            return LoopStep(command.qdot, "tracking", age, pose_ms, query, command.step_ms - query, command.reason,
                            command.nearest)
        start = time.perf_counter()
        c = self.controller
        qdot = self._last_fresh * factor
        if factor > 0:  # braking: the last fresh command, scaled down, kept within the limits from here
            qdot, _ = rescale_to_limits(qdot, np.clip(q, c.lower, c.upper), c.lower, c.upper, c.max_speed, c.dt)
        else:
            self._last_fresh = np.zeros_like(qdot)
            self._stopped = True
        state = "braking" if factor > 0 else "stopped"
        return LoopStep(qdot, state, age, pose_ms, 0.0, (time.perf_counter() - start) * 1e3)
