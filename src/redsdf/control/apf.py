"""Reactive control by artificial potential fields (paper III-B, eq. 5-8): a PID per hand pulls it to its
target, points of interest are pushed away from obstacles along the distance field's gradient, both mapped to
joint velocities through Jacobian transposes, and the sum rescaled by one factor to respect the joint limits.

Knows no simulator: it reads q and targets, and returns joint velocities.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from redsdf.control.separation import BodyMotion, SeparationConfig, approach, reach_cutoff
from redsdf.model.field import Field

log = logging.getLogger(__name__)


@dataclass
class RepulsionConfig:
    """The obstacle-avoidance field of eq. 5-6."""

    kappa: float = 0.12  # metres: the distance beyond which an obstacle is ignored (the authors' WBC ReDSDF value)
    v_bar: float = 0.8  # m/s: the repulsive speed at d = 0 (the authors' WBC ReDSDF value)
    profile: str = "linear"  # the push's speed over distance: "linear", eq. 6's v_bar (1 - d / kappa), whose slope
    # jumps at kappa; or "smooth", v_bar (1 - d / kappa)^2, the same at d = 0 and continuous in its slope at kappa

    def __post_init__(self) -> None:
        if self.kappa <= 0 or self.v_bar < 0:
            raise ValueError(f"need kappa > 0 and v_bar >= 0, got kappa={self.kappa}, v_bar={self.v_bar}")
        if self.profile not in PROFILES:
            raise ValueError(f"profile must be one of {', '.join(PROFILES)}, got '{self.profile}'")


@dataclass
class PIDConfig:
    """The Cartesian PID of each hand (III-B); gains are the authors' whole-body ones (field notes)."""

    kp: float = 20.0  # 1/s (authors)
    ki: float = 5.0  # 1/s^2 (authors)
    kd: float = 0.2  # the authors' 1 is unstable at 60 Hz through a Jacobian transpose: for an eigenvalue lambda
    # of J J^T the error obeys e' = e (1 - lambda kp dt - lambda kd) + lambda kd e_prev, which diverges in a
    # period-2 oscillation once lambda kd >= 1 (TIAGo++'s arms reach lambda of about 1 to 2; tests/test_control.py)
    max_speed: float = 2.0  # m/s: the command's norm is capped here, and the integral frozen while it is


PROFILES = ("linear", "smooth")


def energy(distance: torch.Tensor, config: RepulsionConfig) -> torch.Tensor:
    """Eq. 5: E = v_bar / (2 kappa) (d - kappa)^2 for d <= kappa, 0 beyond; (P,) for distances (P,) metres. The
    smooth profile's: E = v_bar kappa / 3 (1 - d / kappa)^3."""
    gap = (config.kappa - distance).clamp(min=0)
    if config.profile == "smooth":
        return config.v_bar / (3 * config.kappa ** 2) * gap ** 3
    return config.v_bar / (2 * config.kappa) * gap * gap


def repulsive_velocity(distance: torch.Tensor, gradient: torch.Tensor, config: RepulsionConfig) -> torch.Tensor:
    """Eq. 6: -dE/dx = -(v_bar / kappa) (d - kappa) grad d, (P, 3) m/s for distances (P,) and gradients (P, 3).

    The paper defines no energy inside an obstacle (d < 0). A learned field can read below zero before the
    meshes touch, and a repulsion that vanished there would let the point move further in, so below zero the
    speed is held at its value at d = 0, v_bar, along the gradient.
    """
    share = (1 - distance.clamp(min=0) / config.kappa).clamp(min=0)
    speed = config.v_bar * (share * share if config.profile == "smooth" else share)
    return speed.unsqueeze(1) * gradient


def repulsive_slope(distance: torch.Tensor, config: RepulsionConfig) -> torch.Tensor:
    """(P,) 1/s: how fast the push's speed (``repulsive_velocity``) falls per metre of distance, at distances (P,)
    metres; zero below contact (the speed is held there) and beyond kappa."""
    inside = (distance > 0) & (distance < config.kappa)
    slope = config.v_bar / config.kappa * (2 * (1 - distance / config.kappa) if config.profile == "smooth" else 1.0)
    return torch.where(inside, slope, torch.zeros_like(distance))


COMBINATIONS = ("mean", "active", "faded")  # how a point's pushes from several obstacles add up (Controller)
LIMIT_MARGIN = 1e-3  # rad or m: a joint this close to a limit counts as at it (position control stops a few
# micro-radians short, which would otherwise scale every joint's speed to almost nothing)


def rescale_to_limits(qdot: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                      max_speed: np.ndarray, dt: float) -> tuple[np.ndarray, float]:
    """Joint velocities (dof,) scaled by one common factor in [0, 1] so that every joint stays within its speed
    limit and, over one period dt (s), within its position limits; the direction is kept (paper III-B: no
    per-joint clipping). A joint already at a limit and pushed further out cannot move, so that component is
    dropped first (within LIMIT_MARGIN of it); otherwise one joint at its limit would stop the whole robot.

    Returns the scaled velocities and the factor.
    """
    at_limit = ((q <= lower + LIMIT_MARGIN) & (qdot < 0)) | ((q >= upper - LIMIT_MARGIN) & (qdot > 0))
    qdot = np.where(at_limit, 0.0, qdot)
    room = np.where(qdot > 0, upper - q, lower - q) / dt  # the speed that reaches the limit in one period
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.concatenate([max_speed / np.abs(qdot), np.abs(room) / np.abs(qdot)])
    factor = float(min(1.0, np.nanmin(ratios, initial=np.inf)))
    return qdot * factor, factor


class PID:
    """A Cartesian PID with its own state (one per hand: the authors' code shared one between both hands)."""

    def __init__(self, config: PIDConfig):
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.integral = np.zeros(3)
        self.previous: np.ndarray | None = None

    def __call__(self, error: np.ndarray, dt: float, integrate: bool = True) -> np.ndarray:
        """Velocity (3,) m/s towards the target for the position error (3,) metres, target minus hand; the integral
        takes this error in only if ``integrate``."""
        c = self.config
        derivative = np.zeros(3) if self.previous is None else (error - self.previous) / dt
        self.previous = error
        command = c.kp * error + c.ki * (self.integral + error * dt) + c.kd * derivative
        norm = np.linalg.norm(command)
        if norm > c.max_speed:  # saturated: cap the norm, and do not wind the integral up
            return command * (c.max_speed / norm)
        if integrate:
            self.integral += error * dt
        return command


@dataclass
class Obstacle:
    """A distance field that one group of points of interest keeps away from.

    ``joints`` names, for each of the field's joints (``field.joint_names`` order), the robot joint that feeds
    it; a field joint the robot does not control takes its value from ``held``. ``clearance`` (P,) metres is
    subtracted from the field's distance (the radius of a sphere centred on each point, for the sphere model).
    ``repulsion`` is this obstacle's eq. 5-6 (None: the controller's). ``conservative`` reads the field's distance
    minus its measured safety margin (``Field.safety_margin``: for a learned field, the margin below which the true
    distance lies for 99.9 % of points near the body), so that the push starts that much earlier. A ``moving`` obstacle is something else
    than the robot (a person): its configuration (the field's q) and its pose come with every step
    (``Controller.step(..., observed=...)``), and ``joints`` stays empty. A moving obstacle with a ``separation``
    is kept at a protective separation distance that grows with its approach speed and the robot's
    (``control.separation``): it must then be observed with its motion too. An obstacle pushed ``by_part`` (a
    field with ``part_names``: a per-link model, spheres) pushes each point once per part within kappa, each part
    along its own gradient, and the pushes add up: the push of the minimum over parts turns over at once where
    two parts are equally near, so a point between a person's hands is pushed across that middle from one step
    to the next, which no linear model of the pushes (``Controller.implicit``) foresees.
    """

    name: str
    field: Field
    points: str
    joints: tuple[str, ...] = ()
    held: dict[str, float] = field(default_factory=dict)
    clearance: np.ndarray | None = None
    repulsion: RepulsionConfig | None = None
    moving: bool = False
    conservative: bool = False
    separation: SeparationConfig | None = None
    by_part: bool = False


@dataclass
class ControlStep:
    """What one control step returns: joint velocities and what it took to make them."""

    qdot: np.ndarray  # (dof,) rad/s or m/s
    reason: str = ""  # why the fail-safe stopped the robot, "" when it did not
    distance_ms: float = 0.0  # wall time of the distance queries
    step_ms: float = 0.0  # wall time of the whole step: kinematics, queries, fields, rescaling
    min_distance: float = float("inf")  # metres: the smallest distance any point of interest read
    scale: float = 1.0  # the common factor of rescale_to_limits
    obstacle_ms: dict[str, float] = field(default_factory=dict)  # wall time of each obstacle's query
    nearest: dict[str, float] = field(default_factory=dict)  # metres: the smallest distance read per obstacle
    speed_scale: float = 1.0  # the factor speed and separation monitoring put on the attraction (1: none)
    approach: dict[str, float] = field(default_factory=dict)  # m/s: a moving obstacle's fastest approach to a
    # point of interest (obstacles with a separation only)
    parts: dict[str, np.ndarray] = field(default_factory=dict)  # (dof,) each: the command before rescaling, term
    # by term ("attraction" and each obstacle's push, weighted by joint speed): qdot = scale * sum + residual
    residual: np.ndarray | None = None  # (dof,) the rest: a joint held at its limit, the rate bound
    nearest_point: dict[str, int] = field(default_factory=dict)  # per obstacle, the point (of its group) nearest it
    stiffness: float = 0.0  # the pushes' gain per period (``Controller._largest_gain``): above 1 the explicit step
    # overshoots, above 2 its overshoot grows


class Controller:
    """The whole-body controller of paper III-B.

    Args:
        kinematics: positions and Jacobians of the point groups (``PointKinematics``), in the robot's joints.
        hands: hand name -> the point group holding its one end-effector point.
        obstacles: the fields to keep away from, each queried by one point group.
        lower, upper: (dof,) joint position limits; max_speed (dof,) velocity limits (rad/s, m/s).
        repulsion: eq. 5-6; pid: the attractor; dt: the control period, seconds.
        weigh_by_speed: weigh each joint's command by its speed limit over the fastest joint's (see below);
            False gives the paper's plain Jacobian transpose.
        combine: how a point's pushes from several obstacles add up: "mean" over every obstacle of its group (eq.
            7), or "active", the mean over the obstacles within their kappa of it, so that an obstacle far away
            does not dilute a near one's push (a keep-out distance then holds whatever else the point avoids);
            or "faded", the active mean with each obstacle counted by a weight that fades from 1 at half its kappa
            to 0 at kappa, so that the divisor does not jump as an obstacle crosses kappa.
        max_acceleration, max_jerk: (dof,) or one value, rad/s^2 and rad/s^3 (m/s^2, m/s^3 for prismatic
            joints), or None: each joint's command changes from one step to the next by no more than they allow.
        implicit: take the pushes' step implicitly (backward Euler): solve (I + dt H) qdot = u, u the paper's
            command and H the pushes' stiffness in joint space (the sum over pushed points of
            slope / divisor * W J^T g g^T J, W the speed weights, g the gradient). The paper's explicit step moves
            the pushed points by dt H per unit of distance, and H grows with the number of points pushed together;
            once an eigenvalue of dt H passes 1 the step overshoots where push and pull balance and the distance
            alternates from step to step, past 2 growing (as for the PID's kd). The implicit step has the same
            resting points (qdot = 0 where u = 0) and is the explicit one where nothing is pushed.
        hold_integral: a hand's PID integral stops growing while the pushes drive that hand back against its
            attraction (conditional integration, against wind-up). The paper's PID integrates always: a hand held
            short of its target by a push winds its integral up until the attraction outgrows the push, whose
            speed is capped at v_bar at contact, and presses the hand into the obstacle wherever v_bar is below
            the PID's cap (docs/wbc_tuning.md). The decision uses the last step's pushes.
    """

    LIMIT_TOLERANCE = 0.02  # rad or m: q this close outside a limit is read at the limit, and so is q within what
    # the joint moves in one period at its top speed (``limit_tolerance``). Position control carried
    # arm_left_6_joint 1e-3 past its limit in a plain reaching episode, which a tolerance of 1e-3 turned into a fault
    # that stopped the robot for good; a contact pressed it 0.020 rad past (1.76 rad/s moves it 0.029 rad in a
    # period), which 0.02 alone turned into a fault holding the robot in the contact: an overshoot a motor or a
    # push makes within a period is not a broken sensor, a reading beyond it is

    def __init__(self, kinematics, hands: dict[str, str], obstacles: list[Obstacle], lower: np.ndarray,
                 upper: np.ndarray, max_speed: np.ndarray, repulsion: RepulsionConfig | None = None,
                 pid: PIDConfig | None = None, dt: float = 1 / 60, weigh_by_speed: bool = True,
                 combine: str = "mean", max_acceleration=None, max_jerk=None, implicit: bool = False,
                 hold_integral: bool = False):
        self.implicit, self.hold_integral = implicit, hold_integral
        self._driven_back: dict[str, bool] = {}  # hand -> the last step's pushes drove it back (``hold_integral``)
        if combine not in COMBINATIONS:
            raise ValueError(f"combine must be one of {', '.join(COMBINATIONS)}, got '{combine}'")
        self.combine = combine
        self.max_acceleration = None if max_acceleration is None else np.broadcast_to(
            np.asarray(max_acceleration, dtype=np.float64), (len(lower),))
        self.max_jerk = None if max_jerk is None else np.broadcast_to(np.asarray(max_jerk, dtype=np.float64),
                                                                     (len(lower),))
        self._history: tuple[np.ndarray, np.ndarray] = (np.zeros(len(lower)), np.zeros(len(lower)))  # the last two
        # commands, for the rate bound
        self.kinematics, self.hands, self.obstacles = kinematics, dict(hands), list(obstacles)
        self.joint_names = tuple(kinematics.joint_names)
        self.lower, self.upper, self.max_speed = (np.asarray(a, dtype=np.float64) for a in (lower, upper, max_speed))
        self.repulsion, self.dt = repulsion or RepulsionConfig(), dt
        self.limit_tolerance = np.maximum(self.LIMIT_TOLERANCE, np.where(np.isfinite(self.max_speed),
                                                                         self.max_speed * dt, 0.0))
        # J^T v weighted by each joint's share of the fastest joint's speed limit. Plain J^T gives TIAGo++'s torso
        # lift (0.07 m/s) as large a command as an arm joint (about 2 rad/s), so the one common factor of
        # rescale_to_limits would slow every joint to the torso's pace. A positive diagonal weight keeps each
        # term a descent direction of its energy, so the convergence of the transpose method is kept.
        finite = np.isfinite(self.max_speed)
        self.weights = np.ones(len(self.max_speed))
        if weigh_by_speed and finite.any():
            self.weights = np.where(finite, self.max_speed / self.max_speed[finite].max(), 1.0)
        self.pids = {hand: PID(pid or PIDConfig()) for hand in self.hands}
        self._last_fault = ""
        for o in self.obstacles:
            if o.by_part and not o.field.part_names:
                raise ValueError(f"obstacle '{o.name}': its field ({o.field.body_name}) is one piece and cannot push "
                                 f"by part; a per-link model or spheres can")
            if o.by_part and o.separation is not None:
                raise ValueError(f"obstacle '{o.name}': a push by part keeps no speed-aware separation")
        self._field_q = [None if o.moving else self._q_map(o) for o in self.obstacles]
        self._clearance = [None if o.clearance is None else torch.as_tensor(o.clearance, dtype=torch.float32)
                           for o in self.obstacles]
        # beyond kappa (plus a point's clearance, plus the margin a conservative query subtracts) nothing pushes: a
        # field may answer there by a cheaper value (Field.distance's cutoff)
        # (a separation's push reaches farther, as far as the person's speed takes it: ``reach_cutoff`` each step)
        self._cutoffs = [(o.repulsion or self.repulsion).kappa
                         + (0.0 if o.clearance is None else float(np.max(o.clearance)))
                         + (o.field.safety_margin if o.conservative else 0.0) for o in self.obstacles]

    def _q_map(self, obstacle: Obstacle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Template (field dof,), columns of the field fed from q, and the q indices feeding them."""
        names = obstacle.field.joint_names
        unknown = [n for n in obstacle.joints if n not in self.joint_names and n not in obstacle.held]
        if len(obstacle.joints) != len(names) or unknown:
            raise ValueError(f"obstacle '{obstacle.name}': needs one robot joint (or a held value) per field joint "
                             f"({len(names)}), got {len(obstacle.joints)}; not robot joints: {unknown}")
        template = np.array([obstacle.held.get(n, 0.0) for n in names], dtype=np.float32)
        fed = [k for k, j in enumerate(obstacle.joints) if j not in obstacle.held]
        return template, np.array(fed, dtype=int), np.array([self.joint_names.index(obstacle.joints[k]) for k in fed])

    def reset(self, pids_only: bool = False) -> None:
        """Start afresh: the PIDs and, unless ``pids_only`` (a new target in the same episode), the memory of the
        last commands that the rate bound keeps (a robot at rest)."""
        for pid in self.pids.values():
            pid.reset()
        self._driven_back = {}
        if not pids_only:
            self._history = (np.zeros(len(self.joint_names)), np.zeros(len(self.joint_names)))

    def step(self, q: np.ndarray, targets: dict[str, np.ndarray],
             observed: dict[str, tuple[np.ndarray, np.ndarray]] | None = None) -> ControlStep:
        """Joint velocities for configuration q (dof,) and hand targets (3,) metres in the base frame.

        ``observed`` gives each moving obstacle by name its configuration (its field's q, field joint order) and
        its pose (4, 4) in the robot's base frame (x_base = pose @ x_field), and for one with a separation its
        motion third (``separation.BodyMotion``).

        Never raises: a NaN, a q outside its limits, a moving obstacle not observed or a failed distance query
        gives zero velocity, with the reason in the result and in the log.
        """
        start = time.perf_counter()
        try:
            q = self._checked(np.asarray(q, dtype=np.float64))
            step = self._step(q, targets, observed or {})
        except Exception as exc:  # the fail-safe: any fault stops the robot, the loop goes on
            reason = f"{type(exc).__name__}: {exc}"
            if reason != self._last_fault:  # once per fault, not 60 times a second
                log.warning("control step stopped the robot: %s", reason)
            self._last_fault = reason
            return ControlStep(np.zeros(len(self.joint_names)), reason=reason,
                               step_ms=(time.perf_counter() - start) * 1e3)
        step.step_ms = (time.perf_counter() - start) * 1e3
        self._last_fault = ""
        self._history = (self._history[1], step.qdot.copy())
        return step

    def _checked(self, q: np.ndarray) -> np.ndarray:
        if q.shape != (len(self.joint_names),) or not np.isfinite(q).all():
            raise ValueError(f"q must be {len(self.joint_names)} finite values, got {q}")
        outside = (q < self.lower - self.limit_tolerance) | (q > self.upper + self.limit_tolerance)
        if outside.any():
            k = int(np.flatnonzero(outside)[0])
            raise ValueError(f"q[{k}] = {q[k]:.4g} is outside the limits of {self.joint_names[k]} "
                             f"[{self.lower[k]:.4g}, {self.upper[k]:.4g}]")
        return np.clip(q, self.lower, self.upper)

    def _step(self, q: np.ndarray, targets: dict[str, np.ndarray], observed: dict) -> ControlStep:
        points = self.kinematics(q)
        attraction = np.zeros(len(q))
        pulls = {}  # hand -> (its PID's velocity (3,) m/s, its Jacobian (3, dof))
        for hand, group in self.hands.items():
            position, jacobian = points[group]
            velocity = self.pids[hand](np.asarray(targets[hand], dtype=np.float64) - position[0].numpy(), self.dt,
                                       integrate=not self._driven_back.get(hand, False))
            hand_jacobian = jacobian[0].numpy()
            pulls[hand] = velocity, hand_jacobian
            attraction += hand_jacobian.T @ velocity
        query_start = time.perf_counter()
        pushes: dict[str, list[tuple[str, torch.Tensor, torch.Tensor]]] = {}
        obstacle_ms, nearest, nearest_point, closing, speed_scale = {}, {}, {}, {}, 1.0
        q32 = torch.from_numpy(q.astype(np.float32))
        for obstacle, q_map, clearance, cutoff in zip(self.obstacles, self._field_q, self._clearance, self._cutoffs):
            start_query = time.perf_counter()
            repulsion = obstacle.repulsion or self.repulsion
            distance, gradient, person_speed = self._read(obstacle, points[obstacle.points][0].float(), q_map,
                                                          clearance, cutoff, q32, observed)
            if obstacle.by_part:  # (K, P) and (K, P, 3): each part's own; the nearest part's for the rest
                parts_read = (distance, gradient)
                distance, nearest_part = distance.min(dim=0)
                gradient = gradient[nearest_part, torch.arange(len(distance))]
            obstacle_ms[obstacle.name] = (time.perf_counter() - start_query) * 1e3
            nearest[obstacle.name] = float(distance.min()) if len(distance) else float("inf")
            nearest_point[obstacle.name] = int(distance.argmin()) if len(distance) else -1
            if person_speed is not None and len(distance):  # the person where it will be once the robot stopped
                separation = obstacle.separation
                distance = distance - separation.person_distance(person_speed)
                robot_speed = self._approach_speed(points[obstacle.points][1], gradient, self.weights * attraction)
                margin = float((distance - separation.robot_distance(robot_speed)).min())
                speed_scale = min(speed_scale, separation.speed_scale(margin))
                closing[obstacle.name] = float(person_speed.max())
            if obstacle.by_part:  # the parts that push, each (P,), (P, 3)
                reads = [(d, g) for d, g in zip(*parts_read) if bool((d < repulsion.kappa).any())]
                velocity = sum((repulsive_velocity(d, g, repulsion) for d, g in reads), torch.zeros_like(gradient))
            else:
                reads, velocity = [(distance, gradient)], repulsive_velocity(distance, gradient, repulsion)
            pushes.setdefault(obstacle.points, []).append(
                (obstacle.name, velocity, self._counted(distance, repulsion.kappa),
                 [(repulsive_slope(d, repulsion), g) for d, g in reads]))
        distance_ms = (time.perf_counter() - query_start) * 1e3
        parts = {"attraction": self.weights * speed_scale * attraction}
        stiffness = np.zeros((len(q), len(q)))  # H = W A of ``implicit``, (dof, dof) 1/s
        for group, pushed in pushes.items():
            jacobian = points[group][1]  # (P, 3, dof)
            divisor = (torch.full((jacobian.shape[0],), float(len(pushed))) if self.combine == "mean"  # eq. 7
                       else torch.stack([p[2] for p in pushed]).sum(dim=0).clamp(min=1))  # (P,)
            for name, velocity, _, slopes in pushed:  # eq. 8: the sum of J_i^T x_i, obstacle by obstacle
                share = torch.einsum("pkd,pk->d", jacobian, (velocity / divisor.unsqueeze(1)).double()).numpy()
                parts[name] = parts.get(name, 0.0) + self.weights * share
                for slope, gradient in slopes:  # one per part of an obstacle pushed by part
                    stiffness += self.weights[:, None] * self._stiffness(jacobian, gradient, slope / divisor)
        pushed = bool(stiffness.any())  # else H = 0: the implicit step is the explicit one, and the gain 0
        if self.implicit and pushed:
            damped = np.linalg.inv(np.eye(len(q)) + self.dt * stiffness)  # each term through the same linear map
            parts = {name: damped @ part for name, part in parts.items()}
        qdot = sum(parts.values())
        if self.hold_integral:
            pushing = qdot - parts["attraction"]  # (dof,) the pushes' share of the command
            self._driven_back = {hand: float((jacobian @ pushing) @ velocity) < 0
                                 for hand, (velocity, jacobian) in pulls.items()}
        if not np.isfinite(qdot).all():
            raise ValueError("the joint velocity is not finite")
        qdot, scale = rescale_to_limits(qdot, q, self.lower, self.upper, self.max_speed, self.dt)
        if self.max_acceleration is not None or self.max_jerk is not None:
            qdot, _ = rescale_to_limits(self._rate_bounded(qdot), q, self.lower, self.upper, self.max_speed, self.dt)
        return ControlStep(qdot, distance_ms=distance_ms, min_distance=min(nearest.values(), default=float("inf")),
                           scale=scale, obstacle_ms=obstacle_ms, nearest=nearest, speed_scale=speed_scale,
                           approach=closing, parts=parts, residual=qdot - scale * sum(parts.values()),
                           nearest_point=nearest_point,
                           stiffness=self._largest_gain(stiffness / self.weights[:, None]) if pushed else 0.0)

    @staticmethod
    def _stiffness(jacobian: torch.Tensor, gradient: torch.Tensor, slope: torch.Tensor) -> np.ndarray | float:
        """A = sum over points of J^T g slope g^T J, (dof, dof) 1/s, for Jacobians (P, 3, dof), gradients (P, 3)
        and slopes (P,) 1/s (H = W A: how fast the pushes' joint command falls per unit of joint motion); 0.0
        where no point is pushed, which is most steps."""
        inside = slope > 0
        if not inside.any():
            return 0.0
        along = torch.einsum("pkd,pk->pd", jacobian[inside], gradient[inside].double())  # d(distance)/dq
        return (along.T @ (slope[inside].double().unsqueeze(1) * along)).numpy()

    def _largest_gain(self, stiffness: np.ndarray) -> float:
        """The largest eigenvalue of dt H for A = ``stiffness`` (H = W A, similar to the symmetric W^1/2 A W^1/2):
        above 1 the explicit step of the pushes overshoots, above 2 the overshoot grows from step to step."""
        root = np.sqrt(self.weights)
        return float(self.dt * np.linalg.eigvalsh(root[:, None] * stiffness * root).max())

    def _read(self, obstacle: Obstacle, x: torch.Tensor, q_map, clearance, cutoff: float, q32: torch.Tensor,
              observed: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """An obstacle's distance (P,) and gradient (P, 3) at its points x (P, 3), less their clearance, and for a
        moving obstacle with a separation its approach speed (P,) m/s (else None). Pushed by part, each part's:
        distance (K, P) and gradient (K, P, 3), a part left out beyond the cutoff read at the cutoff."""
        person_speed = None
        if obstacle.moving:
            distance, gradient, person_speed = self._moving_distance(obstacle, x, observed, cutoff)
        else:
            template, fed, index = q_map
            field_q = torch.from_numpy(template.copy())
            field_q[fed] = q32[index]
            ask = obstacle.field.parts if obstacle.by_part else obstacle.field.distance
            distance, gradient = ask(x, field_q, cutoff=cutoff, conservative=obstacle.conservative)
        if obstacle.by_part:  # the cutoff bounds a part left out from below, and pushes nothing
            distance = torch.where(torch.isinf(distance) & (distance > 0), torch.full_like(distance, cutoff), distance)
        if clearance is not None:
            distance = distance - clearance
        if not (torch.isfinite(distance).all() and torch.isfinite(gradient).all()):
            raise ValueError(f"obstacle '{obstacle.name}' returned NaN or infinite distances")
        return distance, gradient, person_speed

    def _counted(self, distance: torch.Tensor, kappa: float) -> torch.Tensor:
        """(P,) how much each point's obstacle counts in the divisor of ``combine``."""
        if self.combine == "faded":
            return (2 * (1 - distance / kappa)).clamp(0, 1)
        return (distance < kappa).float()

    def _rate_bounded(self, qdot: np.ndarray) -> np.ndarray:
        """qdot (dof,) with each joint's change from the last command clipped to what ``max_acceleration`` allows
        in one period and its change of change to what ``max_jerk`` allows: always feasible, since the last change
        kept within the acceleration bound (joint by joint, as a joint trajectory controller bounds them; the
        direction may turn a little)."""
        before, last = self._history
        low, high = np.full(len(qdot), -np.inf), np.full(len(qdot), np.inf)
        if self.max_acceleration is not None:
            low, high = -self.max_acceleration * self.dt, self.max_acceleration * self.dt
        if self.max_jerk is not None:
            previous, room = last - before, self.max_jerk * self.dt ** 2
            low, high = np.maximum(low, previous - room), np.minimum(high, previous + room)
        return last + np.clip(qdot - last, low, np.maximum(low, high))

    @staticmethod
    def _approach_speed(jacobian: torch.Tensor, gradient: torch.Tensor, qdot: np.ndarray) -> torch.Tensor:
        """(P,) m/s: how fast each point closes on an obstacle under joint velocities qdot (dof,), from the
        points' Jacobians (P, 3, dof) and the obstacle's distance gradients (P, 3) there."""
        velocity = torch.einsum("pkd,d->pk", jacobian, torch.from_numpy(qdot)).float()
        return -(velocity * gradient).sum(dim=1)

    @staticmethod
    def _moving_distance(obstacle: Obstacle, x: torch.Tensor, observed: dict, cutoff: float
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Distance (P,) and gradient (P, 3), base frame, of points x (P, 3) to a moving obstacle as observed, and
        for an obstacle with a separation the speed (P,) m/s at which it closes on each point (else None)."""
        if obstacle.name not in observed:
            raise ValueError(f"moving obstacle '{obstacle.name}' was not observed this step")
        field_q, pose, *rest = observed[obstacle.name]
        pose = torch.as_tensor(np.asarray(pose, dtype=np.float64), dtype=torch.float32)
        rotation, translation = pose[:3, :3], pose[:3, 3]
        local = (x - translation) @ rotation
        if obstacle.separation is None:
            ask = obstacle.field.parts if obstacle.by_part else obstacle.field.distance
            distance, gradient = ask(local, np.asarray(field_q), cutoff=cutoff, conservative=obstacle.conservative)
            return distance, gradient @ rotation.T, None
        if not rest or not isinstance(rest[0], BodyMotion):
            raise ValueError(f"moving obstacle '{obstacle.name}' keeps a separation by its speed: observe its "
                             f"motion too (q, pose, BodyMotion)")
        field_q, motion = np.asarray(field_q), rest[0]
        cutoff = reach_cutoff(obstacle.field, field_q, motion, cutoff, obstacle.separation)
        return approach(obstacle.field, x, field_q, pose, motion, conservative=obstacle.conservative,
                        cutoff=None if cutoff == float("inf") else cutoff)
