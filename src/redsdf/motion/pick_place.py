"""Pick-and-place motions of the default human standing at a table (paper IV-C): reach, grasp, carry, place and
return, varied by seed in the objects' positions, the timing, the posture and the hand used.

A motion is a sequence of key poses solved by inverse kinematics (the hand's grasp point at an object, the trunk
bending and turning with it where the arm alone falls short, the head looking at the hand's goal), joined by
minimum-jerk profiles in joint space (zero speed and acceleration at every key pose, bell-shaped speeds between),
each segment long enough for a human's pace (a Fitts-like law on the hand's travel) and never faster than
``max_speed`` or ``max_acceleration`` on any joint. Every key pose and every ``check_every``-th frame is free of
self-collision (``ArticulatedBody.in_collision``); an object whose reach fails either test is drawn again.

The world frame is the scene's: z up, the table an axis-aligned box, the person on its far side facing -x (the
robot of the shared-workspace task stands at the origin facing +x).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from redsdf.errors import InputError
from redsdf.geometry.articulated import ArticulatedBody, load_articulated, load_human
from redsdf.motion.clip import Clip

PELVIS_HEIGHT = 1.056  # metres: the default human's soles lie this far below its pelvis (its root) at rest
GRASP_POINT = np.array([0.018, -0.07, 0.0])  # metres, hand link frame: the middle of the palm and fingers
EYES = np.array([0.06, 0.12, 0.0])  # metres, head link frame (the URDF's y-up frame: y is up, x forward)
LOOK = np.array([1.0, 0.0, 0.0])  # the head's forward axis in its link frame


def made_for(body: ArticulatedBody) -> float | None:
    """The height a clip of ``body`` records (``Clip.height_m``): None for the default human (or a body that has
    no size, SMPL's), else the body's height in metres."""
    return None if getattr(body, "size", (1.0, {})) == (1.0, {}) else float(body.height)


def same_height(a: float | None, b: float | None) -> bool:
    """Whether two recorded heights (``Clip.height_m``, None: the default human) name the same person."""
    return (a is None and b is None) or (a is not None and b is not None and abs(a - b) < 1e-4)


def root_height(body: ArticulatedBody) -> float:
    """Metres above the floor at which ``body``'s root stands, its soles on the floor: ``PELVIS_HEIGHT`` for the
    default human, the body's own ``sole_depth`` for another size."""
    return PELVIS_HEIGHT if made_for(body) is None else float(body.sole_depth)


@dataclass
class PickPlaceConfig:
    """The scene and the person's ways; lengths in metres, world frame, times in seconds."""

    duration_s: float = 32.0  # at least the shared-workspace episode's 30 s (IV-C)
    fps: float = 30.0  # the authors replayed their human at 30 Hz (field notes)
    table_centre: tuple[float, float, float] = (0.8, -0.15, 0.4)  # the authors' HRI table (field notes)
    table_half_extents: tuple[float, float, float] = (0.4, 0.4, 0.4)
    stand_gap: tuple[float, float] = (0.18, 0.24)  # from the table's far edge to the pelvis, drawn per clip
    stand_shift: float = 0.12  # the person stands up to this far along the table from its middle, per clip
    turn: float = 0.12  # radians: how far the person stands turned from facing the robot, per clip
    reach_depth: tuple[float, float] = (0.08, 0.45)  # how far into the table from its far edge objects lie
    reach_side: tuple[float, float] = (-0.10, 0.40)  # sideways from the person's middle, towards the hand's side
    object_height: tuple[float, float] = (0.03, 0.09)  # the grasp point above the table top
    lift: tuple[float, float] = (0.10, 0.22)  # how high an object is carried above its grasp height
    approach: float = 0.07  # the hand comes down onto an object from this far above it
    grasp_hold: tuple[float, float] = (0.25, 0.60)  # s: closing the hand on an object
    release_hold: tuple[float, float] = (0.20, 0.50)  # s: letting it go
    rest_pause: tuple[float, float] = (0.2, 1.5)  # s: hands down between two tasks
    back_to_rest: float = 0.6  # probability of returning the hand to the side between two tasks
    right_handed: float = 0.85  # probability that a person (a clip) prefers the right hand
    tempo: tuple[float, float] = (0.85, 1.25)  # per person: a factor on every segment's time
    max_speed: float = 2.5  # rad/s on any joint: well within everyday reaching (peaks of 1 to 3 rad/s)
    max_acceleration: float = 25.0  # rad/s^2 on any joint
    check_every: int = 3  # frames between self-collision checks of the interpolated motion (every key pose too)
    # Faster and sudden whole-body motion (``fast_motion``); all off by default, which leaves the clips as they were
    sudden: float = 0.0  # probability that a task goes at three times its pace (a sudden reach)
    step_along: float = 0.0  # probability, before a task, of a side step along the table (the body slides; the
    # legs are not animated)
    step_distance: tuple[float, float] = (0.15, 0.40)  # metres, a side step's length, kept on the table's length
    step_time: tuple[float, float] = (0.5, 0.9)  # seconds a side step takes
    swing: float = 0.0  # probability, before a task, of an arm swung out over the table towards the robot and back
    swing_speed: tuple[float, float] = (4.0, 8.0)  # m/s: the hand's peak speed in a swing, drawn per swing

    def __post_init__(self) -> None:
        if self.duration_s <= 0 or self.fps <= 0 or self.max_speed <= 0 or self.max_acceleration <= 0:
            raise ValueError("duration_s, fps, max_speed and max_acceleration must be positive")
        for name in ("sudden", "step_along", "swing", "back_to_rest", "right_handed"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} is a probability, got {getattr(self, name)}")

    @property
    def table_top(self) -> float:
        return self.table_centre[2] + self.table_half_extents[2]


# Joints the person moves: each arm's, the trunk's and the neck's; the legs stay planted.
ARM = ("clavicle_joint_X", "shoulder_Z", "shoulder_X", "shoulder_Y", "elbow_Z", "elbow_Y", "wrist_Z", "wrist_X")
# The trunk bends forward and turns; its side bends are left out: the model's thorax meets its pelvis at 0.1 rad.
TRUNK = ("middle_lumbar_Z", "middle_thoracic_Z", "middle_thoracic_Y")
NECK = ("middle_cervical_Z", "middle_cervical_X", "middle_cervical_Y")
# How much each joint resists moving in the inverse kinematics (per rad^2, against the hand's error in m^2): the
# shoulder and elbow do most of a reach, the trunk joins when the arm falls short.
STIFFNESS = {"clavicle_joint_X": 0.05, "shoulder_Z": 0.002, "shoulder_X": 0.004, "shoulder_Y": 0.01,
             "elbow_Z": 0.002, "elbow_Y": 0.01, "wrist_Z": 0.03, "wrist_X": 0.03,
             "middle_lumbar_Z": 0.05, "middle_thoracic_Z": 0.01, "middle_thoracic_Y": 0.03, "middle_cervical_Z": 0.01, "middle_cervical_X": 0.05,
             "middle_cervical_Y": 0.01}
# Tighter bounds than the URDF's where its rigid meshes meet: the thorax reaches the pelvis at 0.4 rad of lumbar bend.
BOUNDS = {"middle_lumbar_Z": (-0.1, 0.25)}


class PickPlaceGenerator:
    """Makes pick-and-place clips of ``body`` (the default human unless given): ``clip(seed)``."""

    def __init__(self, config: PickPlaceConfig | None = None, body: ArticulatedBody | None = None):
        self.config = config or PickPlaceConfig()
        self.body = body or load_articulated("human")
        names = list(self.body.joint_names)
        missing = [j for j in TRUNK + NECK if j not in names]
        if missing:
            raise InputError(f"pick-and-place motions need the default human's joints; missing {', '.join(missing)}")
        self.index = {n: k for k, n in enumerate(names)}
        chain = self.body.chain
        self._hand_links = {side: chain.link_index[f"{side}_hand"] for side in ("left", "right")}
        self._head_link = chain.link_index["middle_head"]
        self._to_root = np.linalg.inv(self.body.base)  # body frame (z-up) -> the chain's root frame (y-up)
        self._root_z = root_height(self.body)  # metres above the floor
        ratio = getattr(self.body, "link_ratio", {})  # a scaled body's links: their fixed points scale with them
        self._local = {side: np.stack([GRASP_POINT * ratio.get(f"{side}_hand", 1.0)] +
                                      [p * ratio.get("middle_head", 1.0) for p in (EYES, EYES + LOOK)])
                       for side in ("left", "right")}

    # --- one clip ------------------------------------------------------------------------------------------------

    def clip(self, seed: int) -> Clip:
        """A clip of at least ``duration_s`` seconds, a pure function of ``seed``."""
        c = self.config
        rng = np.random.default_rng([seed, 7])
        root = self._stance(rng)
        preferred = self.preferred_pose(rng)
        tempo = rng.uniform(*c.tempo)
        handed = "right" if rng.random() < c.right_handed else "left"
        frames, roots = [preferred[None]], [root[None]]
        current, frame_count = preferred, 1
        target_frames = int(np.ceil(c.duration_s * c.fps))
        for attempt in range(200):
            if frame_count >= target_frames:
                break
            if c.step_along and rng.random() < c.step_along:  # drawn only when asked: default clips unchanged
                path = self._side_step(rng, root)
                frames.append(np.repeat(current[None], len(path), axis=0))
                roots.append(path)
                root, frame_count = path[-1], frame_count + len(path)
            cycle = self._swing(rng, root, current, preferred, handed) if c.swing and rng.random() < c.swing \
                else None
            task = self._task(rng, root, current if cycle is None else cycle[-1], preferred, handed, tempo)
            for part in (cycle, task):
                if part is not None:
                    frames.append(part)
                    roots.append(np.repeat(root[None], len(part), axis=0))
                    frame_count += len(part)
                    current = part[-1]
        else:
            raise RuntimeError(f"could not make a {c.duration_s} s pick-and-place clip for seed {seed}")
        q = np.concatenate(frames)[:target_frames]
        return Clip(c.fps, self.body.joint_names, q, np.concatenate(roots)[:target_frames], body="human",
                    height_m=made_for(self.body))

    def _side_step(self, rng: np.random.Generator, root: np.ndarray) -> np.ndarray:
        """Root poses (F, 4, 4) of a side step along the table (world y) by a minimum-jerk profile, the body
        kept behind the table's far edge and within its length (10 cm in from each end)."""
        c = self.config
        low, high = c.table_centre[1] - c.table_half_extents[1] + 0.1, c.table_centre[1] + c.table_half_extents[1] - 0.1
        length = rng.uniform(*c.step_distance) * rng.choice([-1.0, 1.0])
        goal = float(np.clip(root[1, 3] + length, low, high))
        path = minimum_jerk(np.array([root[1, 3]]), np.array([goal]), rng.uniform(*c.step_time), c.fps)[1:]
        poses = np.repeat(root[None], len(path), axis=0)
        poses[:, 1, 3] = path[:, 0]
        return poses

    def _swing(self, rng, root, start, preferred, handed) -> np.ndarray | None:
        """Frames (F, dof) of an arm swung from ``start`` out over the table towards the robot, its hand's peak
        speed drawn from ``swing_speed``, and brought back to the preferred pose at a brisk pace; None if the
        drawn point cannot be reached cleanly."""
        c = self.config
        side = handed if rng.random() < 0.7 else ("left" if handed == "right" else "right")
        sign = 1.0 if side == "left" else -1.0
        edge = root[0, 3] - (c.table_centre[0] + c.table_half_extents[0])
        local = np.array([edge + rng.uniform(0.35, 0.6), sign * rng.uniform(-0.1, 0.35),
                          c.table_top - self._root_z + rng.uniform(0.15, 0.40), 1.0])
        goal = self.reach(start, side, (root @ local)[:3], root, preferred)
        if goal is None or self.body.in_collision(goal):
            return None
        travel = float(np.linalg.norm(self._hand(goal, side, root) - self._hand(start, side, root)))
        out = self._timed(start, goal, 1.875 * travel / rng.uniform(*c.swing_speed))
        back = self._timed(goal, preferred, 3 * 1.875 * travel / rng.uniform(*c.swing_speed))
        frames = np.concatenate([out, np.repeat(goal[None], int(round(rng.uniform(0.1, 0.3) * c.fps)), axis=0), back])
        if any(self.body.in_collision(f) for f in frames[:: c.check_every]):
            return None
        return frames

    def _timed(self, a: np.ndarray, b: np.ndarray, duration: float) -> np.ndarray:
        """Minimum-jerk frames (F, dof) from a to b after a, over ``duration`` seconds stretched to the joint
        limits of speed and acceleration (``_duration``'s bounds)."""
        c = self.config
        delta = float(np.abs(b - a).max())
        duration = max(duration, 1.875 * delta / c.max_speed, np.sqrt(5.774 * delta / c.max_acceleration),
                       2.0 / c.fps)
        return minimum_jerk(a, b, duration, c.fps)[1:]

    def _stance(self, rng: np.random.Generator) -> np.ndarray:
        """(4, 4) world pose of the body frame: behind the table's far edge, facing the robot (-x)."""
        c = self.config
        far_edge = c.table_centre[0] + c.table_half_extents[0]
        x = far_edge + rng.uniform(*c.stand_gap)
        y = c.table_centre[1] + rng.uniform(-c.stand_shift, c.stand_shift)
        yaw = np.pi + rng.uniform(-c.turn, c.turn)
        pose = np.eye(4)
        pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        pose[:3, 3] = (x, y, self._root_z)
        return pose

    def preferred_pose(self, rng: np.random.Generator) -> np.ndarray:
        """The person's resting posture: arms hanging a little out and bent, a slight stoop, eyes on the table."""
        q = self.body.default_q.copy()
        values = {"middle_lumbar_Z": rng.uniform(0.0, 0.08), "middle_cervical_Z": rng.uniform(0.25, 0.45)}
        for side in ("left", "right"):
            values[f"{side}_shoulder_X"] = rng.uniform(0.08, 0.18)
            values[f"{side}_elbow_Z"] = rng.uniform(0.1, 0.35)
        for name, value in values.items():
            q[self.index[name]] = value
        return np.clip(q, self.body.limits[:, 0], self.body.limits[:, 1])

    def _task(self, rng, root, start, preferred, handed, tempo) -> np.ndarray | None:
        """Frames (F, dof) of one pick and place from ``start``, or None if an object drawn cannot be reached
        cleanly (the caller draws again)."""
        c = self.config
        pick_world = self._object(rng, root)
        side = self._hand_for(pick_world, root, handed, rng)
        place_world = self._object(rng, root, side=side, away_from=pick_world)
        lift = rng.uniform(*c.lift)
        up = np.array([0.0, 0.0, 1.0])
        goals = [pick_world + c.approach * up, pick_world, pick_world + lift * up, place_world + lift * up,
                 place_world, place_world + c.approach * up]
        holds = {1: rng.uniform(*c.grasp_hold), 4: rng.uniform(*c.release_hold)}
        keys, q = [start], start
        for goal in goals:
            q = self.reach(q, side, goal, root, preferred)
            if q is None:
                return None
            keys.append(q)
        if rng.random() < c.back_to_rest:
            keys.append(preferred)
            holds[len(keys) - 2] = rng.uniform(*c.rest_pause)
        if any(self.body.in_collision(k) for k in keys[1:]):
            return None
        hand_path = [self._hand(k, side, root) for k in keys]
        pace = tempo / 3 if c.sudden and rng.random() < c.sudden else tempo
        frames = []
        for k in range(1, len(keys)):
            travel = float(np.linalg.norm(hand_path[k] - hand_path[k - 1]))
            duration = self._duration(keys[k - 1], keys[k], travel, pace * rng.uniform(0.9, 1.1))
            frames.append(minimum_jerk(keys[k - 1], keys[k], duration, c.fps)[1:])
            if k - 1 in holds:  # the hand stays on the object (or at the side) a moment
                frames.append(np.repeat(keys[k][None], int(round(holds[k - 1] * c.fps)), axis=0))
        frames = np.concatenate(frames)
        if any(self.body.in_collision(f) for f in frames[:: c.check_every]):
            return None
        return frames

    def _object(self, rng, root, side: str | None = None, away_from: np.ndarray | None = None) -> np.ndarray:
        """(3,) world position of an object's grasp point on the table, within the person's reach: ``reach_depth``
        into the table from its far edge, ``reach_side`` towards the ``side`` hand (either, when None), at least
        15 cm from ``away_from``."""
        c = self.config
        centre, half = np.array(c.table_centre), np.array(c.table_half_extents)
        edge = root[0, 3] - (centre[0] + half[0])  # from the pelvis to the far edge, along the person's facing
        point = None
        for _ in range(100):
            sign = rng.choice([-1.0, 1.0]) if side is None else (1.0 if side == "left" else -1.0)
            local = np.array([edge + rng.uniform(*c.reach_depth), sign * rng.uniform(*c.reach_side),
                              c.table_top - self._root_z + rng.uniform(*c.object_height), 1.0])
            point = (root @ local)[:3]
            on_table = np.all(np.abs(point[:2] - centre[:2]) <= half[:2] - 0.05)
            if on_table and (away_from is None or np.linalg.norm(point[:2] - away_from[:2]) > 0.15):
                return point
        return point

    def _hand_for(self, point: np.ndarray, root: np.ndarray, handed: str, rng) -> str:
        """The hand on the object's side; near the middle, the preferred one."""
        lateral = (np.linalg.inv(root) @ np.append(point, 1.0))[1]  # + is the person's left
        if abs(lateral) < 0.08:
            return handed
        return "left" if lateral > 0 else "right"

    def _duration(self, a: np.ndarray, b: np.ndarray, travel: float, tempo: float) -> float:
        """Seconds for one segment: a Fitts-like time for the hand's travel (m), scaled by the person's tempo,
        stretched so no joint exceeds max_speed or max_acceleration under the minimum-jerk profile (peak speed
        1.875 delta / T, peak acceleration 5.774 delta / T^2)."""
        c = self.config
        delta = float(np.abs(b - a).max())
        fitts = (0.30 + 0.22 * np.log2(1.0 + travel / 0.04)) * tempo
        return max(fitts, 1.875 * delta / c.max_speed, np.sqrt(5.774 * delta / c.max_acceleration), 2.0 / c.fps)

    # --- kinematics ----------------------------------------------------------------------------------------------

    def _points(self, q: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray]:
        """Root-frame positions (3, 3) and Jacobians (3, 3, dof) of the hand's grasp point, the eyes and a point
        one metre ahead of them, at q (dof,)."""
        links = np.array([self._hand_links[side], self._head_link, self._head_link])
        local = torch.tensor(self._local[side], dtype=torch.float64)
        positions, jacobians = self.body.chain.point_jacobian(torch.from_numpy(q[None]), links, local)
        return positions.numpy(), jacobians.numpy()

    def _hand(self, q: np.ndarray, side: str, root: np.ndarray) -> np.ndarray:
        """(3,) world position of the ``side`` hand's grasp point at q."""
        position = self._points(q, side)[0][0]
        return (root @ self.body.base @ np.append(position, 1.0))[:3]

    def reach(self, start: np.ndarray, side: str, goal_world: np.ndarray, root: np.ndarray,
               preferred: np.ndarray, iterations: int = 40, tolerance: float = 0.01) -> np.ndarray | None:
        """A pose that puts the ``side`` hand's grasp point at ``goal_world`` (3,) with the eyes on it, near the
        preferred pose: damped Gauss-Newton over the arm, trunk and neck, within the joint limits. None if the
        hand ends farther than ``tolerance`` metres from the goal."""
        goal = (self._to_root @ np.linalg.inv(root) @ np.append(goal_world, 1.0))[:3]
        moved = [self.index[f"{side}_{j}"] for j in ARM] + [self.index[j] for j in TRUNK + NECK]
        stiffness = np.array([STIFFNESS[self.body.joint_names[k].removeprefix(f"{side}_")] for k in moved])
        lower, upper = self.body.limits[moved, 0].copy(), self.body.limits[moved, 1].copy()
        for k, joint in enumerate(moved):
            low, high = BOUNDS.get(self.body.joint_names[joint], (-np.inf, np.inf))
            lower[k], upper[k] = max(lower[k], low), min(upper[k], high)
        q = start.copy()
        for _ in range(iterations):
            positions, jacobians = self._points(q, side)
            hand_error = goal - positions[0]
            gaze = positions[1] + (goal - positions[1]) / max(np.linalg.norm(goal - positions[1]), 1e-9)
            gaze_error = 0.3 * (gaze - positions[2])
            J = np.concatenate([jacobians[0][:, moved], 0.3 * jacobians[2][:, moved]])
            error = np.concatenate([hand_error, gaze_error])
            # The stiffness damps each step (a weighted least-norm step: stiff joints move last) and, a tenth as
            # strong, pulls towards the preferred pose, so the hand still gets to its goal.
            posture = preferred[moved] - q[moved]
            H = J.T @ J + np.diag(stiffness)
            step = np.linalg.solve(H, J.T @ error + 0.1 * stiffness * posture)
            q[moved] = np.clip(q[moved] + step, lower, upper)
            if np.linalg.norm(step) < 1e-4:
                break
        final = self._points(q, side)[0][0]
        return q if np.linalg.norm(goal - final) < tolerance else None


def fast_motion(duration_s: float = 32.0) -> PickPlaceConfig:
    """Faster and sudden whole-body motion at the same table: tempo up to 3 times the everyday pace, a third of the
    tasks sudden (three times faster again, bounded by the joints' limits), side steps along the table before a
    quarter of the tasks, and arm swings out towards the robot before a third, the hand's peak speed drawn from 4 to
    8 m/s for its straight-line travel (its joint-space path is longer: measured hands reach 11 m/s,
    docs/moving-person.md); at 60 frames per second, so that every 60 Hz control step sees a new pose. Joint bounds
    20 rad/s and 600 rad/s^2, far above everyday reaching."""
    return PickPlaceConfig(duration_s=duration_s, fps=60.0, tempo=(0.33, 1.0), sudden=0.3, step_along=0.25,
                           swing=0.3, max_speed=20.0, max_acceleration=600.0)


MOTIONS = ("pick-place", "fast")  # the generated motions by name: PickPlaceConfig() and fast_motion()


def motion_config(motion: str, duration_s: float = 32.0) -> PickPlaceConfig:
    """The generator's configuration of a motion named in ``MOTIONS``; InputError for another name."""
    if motion == "pick-place":
        return PickPlaceConfig(duration_s=duration_s)
    if motion == "fast":
        return fast_motion(duration_s)
    raise InputError(f"unknown motion '{motion}'; motions are {', '.join(MOTIONS)}")


def minimum_jerk(a: np.ndarray, b: np.ndarray, duration: float, fps: float) -> np.ndarray:
    """Frames (F, dof) from pose a to pose b (dof,) over ``duration`` seconds at ``fps``, first and last
    included: q(t) = a + (b - a)(10 s^3 - 15 s^4 + 6 s^5), s = t / duration (Flash and Hogan's profile)."""
    count = max(2, int(round(duration * fps)) + 1)
    s = np.linspace(0.0, 1.0, count)[:, None]
    return a + (b - a) * (10 * s**3 - 15 * s**4 + 6 * s**5)


_GENERATORS: dict[str, PickPlaceGenerator] = {}  # per worker process, by config


def _generated(config: dict, seed: int, path: str, height: float | None = None) -> str:
    """Make and write the clip of ``seed`` for a person ``height`` metres tall (a worker task)."""
    import json

    from redsdf.motion.clip import write_clip

    key = json.dumps([config, height], sort_keys=True)
    if key not in _GENERATORS:
        _GENERATORS[key] = PickPlaceGenerator(PickPlaceConfig(**config), load_human(height))
    write_clip(_GENERATORS[key].clip(seed), path)
    return path


def clip_file(folder, seed: int, motion: str = "pick-place"):
    """The file name a generated clip of ``seed`` and ``motion`` (``MOTIONS``) gets in ``folder``."""
    from pathlib import Path

    return Path(folder) / f"{motion}-{seed:07d}.npz"


def _check_heights(paths: list, height: float | None) -> None:
    """InputError if a clip already in the folder was made for another person's height than ``height``."""
    from redsdf.geometry.articulated import HUMAN_HEIGHT
    from redsdf.motion.clip import read_clip

    for path in paths[:1] + paths[-1:]:  # one folder, one height: its first and last clip tell
        held = read_clip(path).height_m
        if not same_height(held, height):  # a clip made for ``height`` records that body's height, to 1e-9
            raise InputError(f"{path} was made for a person {held or HUMAN_HEIGHT} m tall, not "
                             f"{height or HUMAN_HEIGHT} m; use another folder")


def write_clips(folder, seeds: list[int], config: PickPlaceConfig | None = None, workers: int = 1,
                progress: bool = True, motion: str = "pick-place", height: float | None = None) -> list:
    """Clips of ``seeds`` in ``folder`` (``clip_file``), made by ``config`` (default: ``motion_config(motion)``)
    for a person ``height`` metres tall (the default human scaled; None: its own 1.787 m); clips already there
    are kept, so a run resumes, and InputError if they were made for another height. Returns their paths in seed
    order."""
    import sys
    from dataclasses import asdict
    from pathlib import Path

    from tqdm.auto import tqdm

    from redsdf.parallel import map_unordered

    Path(folder).mkdir(parents=True, exist_ok=True)
    values = asdict(config or motion_config(motion))
    paths = [clip_file(folder, s, motion) for s in seeds]
    _check_heights([p for p in paths if p.is_file()], height)
    pending = [(values, s, str(p), height) for s, p in zip(seeds, paths) if not p.is_file()]
    bar = tqdm(total=len(paths), initial=len(paths) - len(pending), desc="clips", unit="clip", disable=not progress,
               file=sys.stderr, dynamic_ncols=True)
    for _ in map_unordered(_generated, pending, workers=workers):
        bar.update(1)
    bar.close()
    return paths
