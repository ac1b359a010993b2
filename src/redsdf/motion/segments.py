"""The default human's body segments turned to follow recorded bones: per frame and segment (parents before
children), the goal orientation and the joint angles that reach it, analytically (see ``redsdf.motion.retarget``).

Every array here is in the body's own frame (x forward, y up, z to the right), T frames.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from redsdf.geometry.articulated import ArticulatedBody
from redsdf.motion.bvh import Recording, bone_tips


@dataclass(frozen=True)
class Segment:
    """A body segment of the default human (its link), turned by ``joints`` from its parent segment's link, and
    the recorded bone it follows: from the ``start`` role's joint to the ``end`` role's (or, missing that, to the
    tip of the ``tip`` role's bone), twisted as the ``turn`` role's joint."""

    link: str
    joints: tuple[str, ...]
    parent: str
    start: str
    end: str | None
    tip: str | None
    turn: str | None
    bone: str | None  # where the mannequin's bone ends: the URDF joint there, or the link whose ``bone_tips``
    # point it is (hands, feet); None: a relative segment (see the module)
    hinge: str | None = None  # the child segment hinged to this one (elbow, knee): its bend sets this one's twist


def _segments() -> tuple[Segment, ...]:
    spine = (Segment("middle_abdomen", ("middle_lumbar_Z", "middle_lumbar_X"), "middle_pelvis", "Hips", "Spine",
                     None, None, "middle_thoracic_Z"),
             Segment("middle_thorax", ("middle_thoracic_Z", "middle_thoracic_X", "middle_thoracic_Y"),
                     "middle_abdomen", "Spine", "Neck", None, "Chest", "middle_cervical_Z"),
             Segment("middle_head", ("middle_cervical_Z", "middle_cervical_X", "middle_cervical_Y"),
                     "middle_thorax", "Neck", None, "Head", "Head", None))
    sides = []
    for side, s in (("left", "Left"), ("right", "Right")):
        sides += [Segment(f"{side}_clavicle", (f"{side}_clavicle_joint_X",), "middle_thorax", f"{s}Shoulder",
                          f"{s}Arm", None, f"{s}Shoulder", None),
                  Segment(f"{side}_upperarm", tuple(f"{side}_shoulder_{a}" for a in "ZXY"), f"{side}_clavicle",
                          f"{s}Arm", f"{s}ForeArm", None, f"{s}Arm", f"{side}_elbow_Z", hinge=f"{side}_lowerarm"),
                  Segment(f"{side}_lowerarm", (f"{side}_elbow_Z", f"{side}_elbow_Y"), f"{side}_upperarm",
                          f"{s}ForeArm", f"{s}Hand", f"{s}ForeArm", f"{s}ForeArm", f"{side}_wrist_Z"),
                  Segment(f"{side}_hand", (f"{side}_wrist_Z", f"{side}_wrist_X"), f"{side}_lowerarm", f"{s}Hand",
                          None, f"{s}Hand", f"{s}Hand", f"{side}_hand"),
                  Segment(f"{side}_upperleg", tuple(f"{side}_hip_{a}" for a in "ZXY"), "middle_pelvis",
                          f"{s}UpLeg", f"{s}Leg", None, f"{s}UpLeg", f"{side}_knee_Z", hinge=f"{side}_lowerleg"),
                  Segment(f"{side}_lowerleg", (f"{side}_knee_Z",), f"{side}_upperleg", f"{s}Leg", f"{s}Foot", None,
                          f"{s}Leg", f"{side}_ankle_Z"),
                  Segment(f"{side}_foot", (f"{side}_ankle_Z", f"{side}_ankle_X"), f"{side}_lowerleg", f"{s}Foot",
                          f"{s}Toe", f"{s}Foot", f"{s}Foot", f"{side}_foot")]
    return spine + tuple(sides)


SEGMENTS = _segments()

def _tip_position(rotation: np.ndarray, position: np.ndarray, tips: np.ndarray, offsets: np.ndarray,
                  joint: int) -> np.ndarray:
    """(T, 3) where ``joint``'s bone ends: its tip, or where its incoming bone would go on (a leaf without an end
    site: the bone carries on straight, as in any rest pose)."""
    tip = tips[joint]
    scale = max(np.abs(offsets).max(), 1e-12)
    if np.linalg.norm(tip) < 1e-6 * scale:
        tip = offsets[joint]
    return position[:, joint] + np.einsum("tab,b->ta", rotation[:, joint], tip)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _shortest_turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) the smallest rotations taking unit vectors a to b (..., 3); about any perpendicular for
    opposite vectors."""
    a, b = np.broadcast_arrays(_unit(a), _unit(b))
    axis = np.cross(a, b)
    sine = np.linalg.norm(axis, axis=-1)
    cosine = np.sum(a * b, axis=-1)
    fallback = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    axis = np.where(sine[..., None] > 1e-9, axis, fallback)
    rotvec = _unit(axis) * np.arctan2(sine, cosine)[..., None]
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(a.shape[:-1] + (3, 3))




def _turns(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations by ``angle`` (T,) radians about the unit ``axis`` (3,)."""
    return Rotation.from_rotvec(np.outer(angle, axis)).as_matrix()


def _about(axis: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(T,) the angle about ``axis`` (3,) that best turns ``v`` towards ``t`` ((T, 3) or (3,)): exact where t
    can be reached, else the nearest."""
    v, t = np.broadcast_arrays(v, t)
    return np.arctan2(np.cross(v, t) @ axis, np.sum(v * t, axis=-1) - (v @ axis) * (t @ axis))


def _two_swings(a1: np.ndarray, a2: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(T, 2, 2) both solutions (branch, angle) of Rot(a1, x1) Rot(a2, x2) v = t (T, 3) for perpendicular axes: x2
    makes v's component along a1 equal t's (a turn about a1 keeps it), then x1 turns it onto t."""
    big_a, big_b = v @ a1, np.cross(a2, v) @ a1
    radius, phase = np.hypot(big_a, big_b), np.arctan2(big_b, big_a)
    spread = np.arccos(np.clip((t @ a1) / max(radius, 1e-12), -1.0, 1.0))
    out = np.empty((len(t), 2, 2))
    for b, x2 in enumerate((phase + spread, phase - spread)):
        out[:, b, 1] = x2
        out[:, b, 0] = _about(a1, (_turns(a2, x2) @ v), t)
    return out


def _pitch_and_roll(pitch: np.ndarray, roll: np.ndarray, v: np.ndarray, t: np.ndarray, roll_limits: tuple,
                    preferred: np.ndarray | None = None) -> np.ndarray:
    """(T, 2) the ankle's angles (pitch, then roll nearly about the bone v) that best point v at t (T, 3): of the
    rolls of both exact solutions (and ``preferred``, the recorded one), each within ``roll_limits``, the one
    whose best pitch points the bone nearest (then nearest ``preferred``). The roll is solved within its
    limits: it stands in for the turn about the shin the body's ankle lacks, not for a recorded joint value."""
    rolls = [_two_swings(pitch, roll, v, t)[:, b, 1] for b in range(2)]
    rolls += [] if preferred is None else [preferred]
    best, best_cost = None, np.full(len(t), np.inf)
    for candidate in rolls:
        candidate = np.clip(np.angle(np.exp(1j * candidate)), *roll_limits)
        rolled = _turns(roll, candidate) @ v
        swing = _about(pitch, rolled, t)
        pointed = np.einsum("tab,tb->ta", _turns(pitch, swing), rolled)
        cost = np.arccos(np.clip(np.sum(pointed * t, axis=1), -1.0, 1.0))
        if preferred is not None:
            cost = cost + 1e-3 * np.abs(np.angle(np.exp(1j * (candidate - preferred))))
        better = cost < best_cost
        pair = np.stack([swing, candidate], axis=1)
        best = pair if best is None else np.where(better[:, None], pair, best)
        best_cost = np.minimum(cost, best_cost)
    return best


def _euler(axes: np.ndarray, local: np.ndarray) -> np.ndarray:
    """(T, 2, 3) both solutions of local (T, 3, 3) = Rot(a1, x1) Rot(a2, x2) Rot(a3, x3) for signed coordinate
    axes ``axes`` (3, 3): scipy's intrinsic Euler angles and their twin (x1 + pi, pi - x2, x3 + pi)."""
    which = np.argmax(np.abs(axes), axis=1)
    sign = axes[np.arange(3), which]
    with warnings.catch_warnings():  # at the middle angle's +-pi/2 (an arm raised sideways for the shoulder's
        # Z, X, Y) only the sum of the outer two is defined; scipy then sets the third to zero, which is a solution
        warnings.simplefilter("ignore", UserWarning)
        first = Rotation.from_matrix(local).as_euler("".join("XYZ"[k] for k in which))
    second = first + np.array([np.pi, 0.0, np.pi])
    second[:, 1] = np.pi - first[:, 1]
    return np.stack([first, second], axis=1) * sign


def _choose(candidates: np.ndarray, lower: np.ndarray, upper: np.ndarray, start: np.ndarray) -> np.ndarray:
    """(T, n) per frame, of candidate solutions (T, B, n) each angle turned by a multiple of 2 pi: the one least
    outside [lower, upper], then nearest the frame before (``start`` before the first)."""
    chosen = np.empty(candidates.shape[::2])
    previous = start
    for k, options in enumerate(candidates):
        base = options + 2 * np.pi * np.round((previous - options) / (2 * np.pi))  # (B, n) nearest the last
        turns = base[:, None, :] + 2 * np.pi * np.array([-1.0, 0.0, 1.0])[None, :, None]  # (B, 3, n)
        outside = np.maximum(lower - turns, 0) + np.maximum(turns - upper, 0)
        cost = 1e3 * outside + np.abs(turns - previous)
        pick = np.argmin(cost, axis=1)  # (B, n)
        best = np.take_along_axis(turns, pick[:, None, :], axis=1)[:, 0]  # (B, n)
        total = np.take_along_axis(cost, pick[:, None, :], axis=1)[:, 0].sum(axis=1)
        chosen[k] = previous = best[np.argmin(total)]
    return chosen


class SegmentSolver:
    """The per-segment retargeting of one recording (see the module docstring); every array in the body's y-up
    frame, T frames."""

    def __init__(self, body: ArticulatedBody, motion: Recording, roles: dict[str, int],
                 hinge_bend: tuple[float, float] = (0.17, 0.52)):
        self.body, self.motion, self.roles, self.hinge_bend = body, motion, roles, hinge_bend
        chain = body.chain
        self.column = {n: k for k, n in enumerate(body.joint_names)}
        self.axes = {n: np.asarray(chain.joints[n].axis, dtype=np.float64) for n in body.joint_names}
        self.segments = [s for s in SEGMENTS if s.start in roles and (s.end in roles or s.tip in roles)]
        self.vectors: dict[str, np.ndarray] = {}  # link -> (3,) unit bone in its frame, set by ``solve``
        self.calibration: dict[str, np.ndarray] = {}  # link -> (3, 3) the reference pose's turn (see ``solve``)
        self.tips = bone_tips(body)

    def direction(self, segment: Segment, rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
        """(T, 3) unit direction of the recorded bone of ``segment`` in poses (T, J, 3, 3) and (T, J, 3)."""
        start = position[:, self.roles[segment.start]]
        if segment.end in self.roles:
            end = position[:, self.roles[segment.end]]
        else:
            end = _tip_position(rotation, position, self.motion.tips, self.motion.offsets, self.roles[segment.tip])
        return _unit(end - start)

    def directions(self, rotation: np.ndarray, position: np.ndarray) -> dict[str, np.ndarray]:
        return {s.link: self.direction(s, rotation, position) for s in self.segments}

    def pelvis(self, rotation: np.ndarray, ref_rotation: np.ndarray, ref_position: np.ndarray) -> np.ndarray:
        """(T, 3, 3) the pelvis: the recorded hips' rotation since the reference pose, where the body's pelvis
        stands upright with its hip line along the recorded one."""
        right = ref_position[self.roles["RightUpLeg"]] - ref_position[self.roles["LeftUpLeg"]]
        right = _unit(right - right[1] * np.array([0.0, 1.0, 0.0]))
        upright = np.stack([np.cross([0.0, 1.0, 0.0], right), [0.0, 1.0, 0.0], right], axis=1)
        self.calibration["middle_pelvis"] = upright
        hips = self.roles["Hips"]
        return rotation[:, hips] @ ref_rotation[hips].T @ upright

    def solve(self, pelvis: np.ndarray, rotation: np.ndarray, position: np.ndarray, ref_rotation: np.ndarray,
              ref_position: np.ndarray) -> tuple[np.ndarray, dict[str, tuple[int, float]]]:
        """q (T, 36) radians and the clamped joints {name: (frames, most past the limit)}."""
        frames = len(pelvis)
        q = np.tile(self.body.default_q, (frames, 1))
        posed = {"middle_pelvis": pelvis}  # link -> (T, 3, 3) as solved and clamped
        clamped = {}
        for segment in SEGMENTS:
            parent = posed[segment.parent]
            if segment not in self.segments:  # no recorded bone: its joints stay at zero
                posed[segment.link] = parent
                self.calibration[segment.link] = self.calibration[segment.parent]
                continue
            target = self.direction(segment, rotation, position)
            self._calibrate(segment, self.direction(segment, ref_rotation[None], ref_position[None])[0])
            goal = self._orientation(segment, target, rotation, ref_rotation, position)
            columns = [self.column[j] for j in segment.joints]
            lower, upper = self.body.chain.lower[columns], self.body.chain.upper[columns]
            angles = _choose(self._angles(segment, parent, target, goal), lower, upper,
                             self.body.default_q[columns])
            past = np.maximum(lower - angles, 0) + np.maximum(angles - upper, 0)
            for j, name in enumerate(segment.joints):
                count = int(np.sum(past[:, j] > 1e-4))  # a ten-thousandth of a radian is the solver's rounding
                if count:
                    clamped[name] = (count, round(float(past[:, j].max()), 4))
            q[:, columns] = np.clip(angles, lower, upper)
            posed[segment.link] = parent
            for j, name in enumerate(segment.joints):
                posed[segment.link] = posed[segment.link] @ _turns(self.axes[name], q[:, columns[j]])
        return q, clamped

    def _calibrate(self, segment: Segment, reference: np.ndarray) -> None:
        """Set the segment's bone (link frame) and its reference turn: the bone's own direction for an absolute
        segment, turned the least onto the reference's; for a relative one its parent's turn, and the recorded
        reference bone turned back by it as its bone."""
        parent_turn = self.calibration[segment.parent]
        if segment.bone is None:
            self.calibration[segment.link] = parent_turn
            self.vectors[segment.link] = _unit(parent_turn.T @ reference)
            return
        joints = self.body.chain.joints
        bone = _unit(joints[segment.bone].origin[:3, 3] if segment.bone in joints else self.tips[segment.bone])
        self.vectors[segment.link] = bone
        self.calibration[segment.link] = _shortest_turn(bone, reference)

    def _orientation(self, segment: Segment, target: np.ndarray, rotation: np.ndarray, ref_rotation: np.ndarray,
                     position: np.ndarray) -> np.ndarray | None:
        """(T, 3, 3) the segment's goal: the recorded rotation since the reference, turned the least so the bone
        lies on ``target``; an upper arm or thigh twisted into its elbow's or knee's bending plane."""
        if segment.turn not in self.roles:
            return None
        j = self.roles[segment.turn]
        turned = rotation[:, j] @ ref_rotation[j].T @ self.calibration[segment.link]
        bone = self.vectors[segment.link]
        goal = _shortest_turn(turned @ bone, target) @ turned
        if segment.hinge is None:
            return goal
        child = next(s for s in self.segments if s.link == segment.hinge)
        lower = self.direction(child, rotation, position)
        axis = self.axes[child.joints[0]]  # the hinge in this segment's frame
        normal = np.cross(target, lower)
        bend = np.arctan2(np.linalg.norm(normal, axis=1), np.sum(target * lower, axis=1))
        along = goal @ axis  # (T, 3) the hinge where the recorded rotation puts it
        normal = _unit(normal) * np.sign(np.sum(normal * along, axis=1, keepdims=True) + 1e-12)
        start, full = self.hinge_bend
        weight = np.clip((bend - start) / (full - start), 0.0, 1.0)[:, None]
        wanted = weight * normal + (1 - weight) * along
        wanted -= np.sum(wanted * target, axis=1, keepdims=True) * target
        twist = np.arctan2(np.sum(np.cross(along, wanted) * target, axis=1), np.sum(along * wanted, axis=1))
        goal = Rotation.from_rotvec(target * twist[:, None]).as_matrix() @ goal
        foot = next((s for s in self.segments if s.parent == child.link and len(s.joints) == 2), None)
        return goal if foot is None else self._leg_twist(goal, target, child, lower, foot, rotation, position)

    def _leg_twist(self, goal: np.ndarray, target: np.ndarray, shin: Segment, shin_target: np.ndarray,
                   foot: Segment, rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
        """(T, 3, 3) the thigh's goal turned about its bone by the angle that best points both the shin and the
        foot, the knee and ankle solved as they will be: a hinge knee and an ankle that only pitches and rolls
        leave the thigh's twist to turn the foot (a small least-squares over the leg's joints: a grid of twists,
        then a parabola through the best three)."""
        foot_target = self.direction(foot, rotation, position)
        joints = self.body.chain.joints
        shin_bone, foot_bone = _unit(joints[shin.bone].origin[:3, 3]), _unit(self.tips[foot.bone])
        knee, (pitch, roll) = self.axes[shin.joints[0]], (self.axes[j] for j in foot.joints)
        limit = {n: (self.body.chain.lower[self.column[n]], self.body.chain.upper[self.column[n]])
                 for n in shin.joints + foot.joints}

        def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            return np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0))

        # each error weighed by its bone's length squared: the squared miss of the ankle and of the ball of the foot
        shin_weight = np.linalg.norm(joints[shin.bone].origin[:3, 3]) ** 2
        foot_weight = np.sum(self.tips[foot.bone] ** 2)

        def cost(twist: float) -> np.ndarray:  # (T,) the weighed squared shin and foot direction errors
            thigh = Rotation.from_rotvec(target * twist).as_matrix() @ goal
            bend = _about(knee, shin_bone, np.einsum("tba,tb->ta", thigh, shin_target))
            bend = np.clip(bend, *limit[shin.joints[0]])
            lower = thigh @ _turns(knee, bend)
            x = _pitch_and_roll(pitch, roll, foot_bone, np.einsum("tba,tb->ta", lower, foot_target),
                                limit[foot.joints[1]])
            pointed = lower @ _turns(pitch, np.clip(x[:, 0], *limit[foot.joints[0]])) @ _turns(roll, x[:, 1])
            foot_error = angle(pointed @ foot_bone, foot_target)
            return shin_weight * angle(lower @ shin_bone, shin_target) ** 2 + foot_weight * foot_error ** 2

        step = np.radians(5.0)
        grid = step * np.arange(-9, 10)  # +-45 degrees
        costs = np.stack([cost(t) for t in grid])  # (G, T)
        best = np.clip(np.argmin(costs, axis=0), 1, len(grid) - 2)
        frames = np.arange(costs.shape[1])
        left, middle, right = costs[best - 1, frames], costs[best, frames], costs[best + 1, frames]
        curvature = left - 2 * middle + right
        shift = np.where(curvature > 1e-12, 0.5 * (left - right) / np.maximum(curvature, 1e-12), 0.0)
        twist = grid[best] + step * np.clip(shift, -1.0, 1.0)
        twist = np.where(costs[9] <= middle + 1e-10, 0.0, twist)  # the knee's plane where it does as well
        return Rotation.from_rotvec(target * twist[:, None]).as_matrix() @ goal

    def _angles(self, segment: Segment, parent: np.ndarray, target: np.ndarray, goal: np.ndarray | None
                ) -> np.ndarray:
        """(T, B, n) candidate joint values that turn the parent's frame to ``goal`` (or the bone onto
        ``target`` where the segment has no twist)."""
        axes = np.array([self.axes[j] for j in segment.joints])
        bone = self.vectors[segment.link]
        local_target = np.einsum("tba,tb->ta", parent, target)  # parent^T target
        if len(axes) == 3:
            return _euler(axes, np.transpose(parent, (0, 2, 1)) @ goal)
        if len(axes) == 1:
            return _about(axes[0], bone, local_target)[:, None, None]
        if goal is not None and abs(axes[1] @ bone) > 0.99:  # a swing, then a twist about the bone (the elbow)
            swing = _about(axes[0], bone, local_target)
            frame = parent @ _turns(axes[0], swing)
            wanted = np.einsum("tba,tb->ta", frame, goal @ axes[0])
            return np.stack([swing, _about(axes[1], axes[0], wanted)], axis=1)[:, None]
        if goal is None or abs(axes[1] @ bone) < 0.5:  # two swings across the bone (lumbar spine, wrist)
            return _two_swings(axes[0], axes[1], bone, local_target)
        # the second axis rolls nearly about the bone (the ankle): the recorded roll, the goal's Euler angle about
        # the two axes and their normal, where it points the bone as well as the exact ones
        third = np.cross(axes[0], axes[1])
        roll = _euler(np.stack([axes[0], axes[1], third]), np.transpose(parent, (0, 2, 1)) @ goal)[:, 0, 1]
        column = self.column[segment.joints[1]]
        limits = (self.body.chain.lower[column], self.body.chain.upper[column])
        return _pitch_and_roll(axes[0], axes[1], bone, local_target, limits, roll)[:, None]
