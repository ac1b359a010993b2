"""Speed-aware separation (control/separation.py): the person's distance rate against finite differences along a
moving person, filtered motion estimates, and a point beside a person closing fast pushed harder than beside a
still one."""

import numpy as np
import pytest
import torch

from conftest import assert_close
from redsdf.control.apf import Controller, Obstacle, RepulsionConfig
from redsdf.control.separation import BodyMotion, MotionEstimator, SeparationConfig, approach
from redsdf.model.primitives import BoxField


def _pose(yaw: float, translation) -> np.ndarray:
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    pose[:3, 3] = translation
    return pose


@pytest.fixture(scope="module")
def person():
    import redsdf

    return redsdf.load("human-links")


def test_the_distance_rate_is_the_finite_difference_along_a_moving_person(person):
    """Joints, base translation and base turn all moving at once: the closed-form approach speed at fixed points
    equals minus the central difference of the distance along the motion."""
    limits = person.joint_limits
    rng = np.random.default_rng(3)
    q0 = np.clip(np.zeros(person.dof), limits[:, 0] + 0.3, limits[:, 1] - 0.3)
    q_rate = rng.uniform(-1.5, 1.5, person.dof)
    linear, angular = np.array([0.4, -0.2, 0.1]), np.array([0.0, 0.0, 0.8])

    def state(t: float) -> tuple[np.ndarray, torch.Tensor]:
        turn = _pose(angular[2] * t, [1.0, 0.2, 1.0])  # yaw about the pose's origin, which moves at ``linear``
        turn[:3, 3] += linear * t
        return q0 + q_rate * t, torch.tensor(turn, dtype=torch.float32)

    q, pose = state(0.0)
    body_points = (pose.numpy() @ np.c_[person.centre[None] + rng.normal(0, 0.3, (200, 3)), np.ones(200)].T).T[:, :3]
    x = torch.tensor(body_points, dtype=torch.float32)
    distance, _, speed = approach(person, x, q, pose, BodyMotion(q_rate, linear, angular))
    h = 2e-3

    def distance_at(t):
        q_t, pose_t = state(t)
        return approach(person, x, q_t, pose_t, BodyMotion.still(person.dof))[0]

    finite = -(distance_at(h) - distance_at(-h)) / (2 * h)
    near = distance.abs() < 0.3  # where the field is smooth and the nearest group does not switch within +-h
    switching = (distance_at(h) - distance_at(-h)).abs() > 0.05
    keep = near & ~switching
    assert keep.sum() > 50
    error = (speed[keep] - finite[keep]).abs()
    assert float(error.median()) < 0.01 and float(torch.quantile(error, 0.9)) < 0.05, \
        f"approach speed vs finite differences: median {float(error.median()):.4f}, p90 " \
        f"{float(torch.quantile(error, 0.9)):.4f} m/s (speeds up to {float(finite[keep].abs().max()):.2f})"


def test_a_generic_field_takes_the_rate_by_central_differences():
    """A box moved by its base frame alone: the approach speed is the box's velocity along the outward normal."""
    box = BoxField((0.0, 0.0, 0.0), (0.1, 0.1, 0.1))
    x = torch.tensor([[0.5, 0.0, 0.0], [0.0, -0.4, 0.0], [0.0, 0.0, 0.3]])
    _, _, speed = approach(box, x, np.zeros(0), torch.eye(4), BodyMotion(np.zeros(0), np.array([2.0, 1.0, 0.0]),
                                                                            np.zeros(3)))
    assert_close(speed, [2.0, -1.0, 0.0], 1e-5, "box moving at (2, 1, 0) m/s")


def test_the_estimator_differences_new_stamps_and_ignores_held_frames():
    estimator = MotionEstimator(time_constant_s=0.0)
    assert_close(estimator.update(np.zeros(2), _pose(0, [0, 0, 0]), 0.0).q_rate, [0, 0], 0, "first estimate: still")
    motion = estimator.update(np.array([0.1, -0.2]), _pose(0.05, [0.03, 0, 0]), 0.1)
    assert_close(motion.q_rate, [1.0, -2.0], 1e-9, "joint rate")
    assert_close(motion.linear, [0.3, 0, 0], 1e-9, "linear")
    assert_close(motion.angular, [0, 0, 0.5], 1e-9, "angular")
    held = estimator.update(np.array([0.1, -0.2]), _pose(0.05, [0.03, 0, 0]), 0.1)
    assert_close(held.q_rate, [1.0, -2.0], 0, "a frame held with its stamp changes nothing")
    smooth = MotionEstimator(time_constant_s=0.1)
    smooth.update(np.zeros(1), np.eye(4), 0.0)
    weight = 1 - np.exp(-0.1 / 0.1)
    assert_close(smooth.update(np.ones(1), np.eye(4), 0.1).q_rate, [10.0 * weight], 1e-9, "low-pass weight")


class _PointRobot:
    joint_names = ("x", "y", "z")

    def __call__(self, q):
        return {"point": (torch.tensor(np.asarray(q, dtype=np.float64)[None]), torch.eye(3, dtype=torch.float64)[None]),
                "hand": (torch.tensor(np.asarray(q, dtype=np.float64)[None]), torch.eye(3, dtype=torch.float64)[None])}


def _controller(separation):
    person = BoxField((0.0, 0.0, 0.0), (0.1, 0.1, 0.1), "person")
    return Controller(_PointRobot(), {"hand": "hand"}, [Obstacle("person", person, "point", moving=True,
                                                                  separation=separation)],
                      -np.ones(3) * 9, np.ones(3) * 9, np.ones(3) * 100, RepulsionConfig(kappa=0.2, v_bar=1.0))


def test_a_person_closing_fast_pushes_harder_than_a_still_one():
    separation = SeparationConfig(reaction_s=0.05, stopping_s=0.1, slow_within_m=None)
    q = np.array([0.25, 0.0, 0.0])  # 0.15 m from the box's face: inside kappa
    still = _controller(separation).step(q, {"hand": q}, observed={"person": (np.zeros(0), np.eye(4),
                                                                              BodyMotion.still(0))})
    closing = BodyMotion(np.zeros(0), np.array([2.0, 0.0, 0.0]), np.zeros(3))  # towards the point at 2 m/s
    fast = _controller(separation).step(q, {"hand": q}, observed={"person": (np.zeros(0), np.eye(4), closing)})
    leaving = BodyMotion(np.zeros(0), np.array([-2.0, 0.0, 0.0]), np.zeros(3))
    away = _controller(separation).step(q, {"hand": q}, observed={"person": (np.zeros(0), np.eye(4), leaving)})
    # eq. 6 at d = 0.15: 1.0 / 0.2 * 0.05 = 0.25 m/s; closing, d - 2 * 0.15 < 0: the full 1.0 m/s
    assert_close(still.qdot, [0.25, 0, 0], 1e-5, "still person: eq. 6")
    assert_close(fast.qdot, [1.0, 0, 0], 1e-5, "closing at 2 m/s: pushed at v_bar")
    assert_close(away.qdot, still.qdot, 1e-6, "a person moving away counts as still")
    assert fast.approach["person"] == pytest.approx(2.0)


def test_speed_scaling_slows_the_attraction_not_the_push():
    """The attraction pulls the point towards the person: the separation beyond S_p (the person's 0.2 m/s and the
    robot's own approach under the attraction) sets the factor on the attraction; the push stays eq. 6's at d - S_h."""
    q = np.array([0.25, 0.0, 0.0])
    target = {"hand": q - np.array([0.01, 0.0, 0.0])}  # 1 cm towards the person: a slow attraction
    motion = BodyMotion(np.zeros(0), np.array([0.2, 0.0, 0.0]), np.zeros(3))  # S_h = 0.2 * 0.15 = 0.03 m
    observed = {"person": (np.zeros(0), np.eye(4), motion)}
    step = _controller(SeparationConfig(reaction_s=0.05, stopping_s=0.1, slow_within_m=0.2)).step(q, target, observed)
    unscaled = _controller(SeparationConfig(reaction_s=0.05, stopping_s=0.1, slow_within_m=None)).step(
        q, target, observed)
    push = 1.0 / 0.2 * (0.2 - 0.12)  # eq. 6 at d - S_h = 0.12 m
    attraction = unscaled.qdot[0] - push
    robot_speed = -attraction  # towards the box (-x)
    assert robot_speed > 0.1
    assert step.speed_scale == pytest.approx((0.15 - 0.03 - robot_speed * (0.05 + 0.1 / 2)) / 0.2, abs=1e-4)
    assert 0 < step.speed_scale < 1
    assert_close(step.qdot[0], push + step.speed_scale * attraction, 1e-5, "push kept, attraction scaled")


def test_the_speed_bound_holds_every_point_of_a_moving_person(person):
    """No point of the person's surface moves faster than ``speed_bound`` says, and the bound is not loose by
    more than a few times (it decides how far the controller must ask)."""
    body = person.groups
    rng = np.random.default_rng(5)
    q = np.clip(np.zeros(person.dof), person.joint_limits[:, 0] + 0.2, person.joint_limits[:, 1] - 0.2)
    q_rate = rng.uniform(-2, 2, person.dof)
    h = 1e-4
    poses = person._pose_chain.forward(torch.tensor(np.stack([q, q + h * q_rate]), dtype=torch.float64))
    fastest = 0.0
    for k, group in enumerate(body):
        if group.surface is None:
            continue
        frame = person._frames[k]
        local = torch.cat([group.surface.double(), torch.ones(len(group.surface), 1, dtype=torch.float64)], dim=1)
        moved = (poses[1, frame] @ local.T - poses[0, frame] @ local.T)[:3].T / h
        fastest = max(fastest, float(moved.norm(dim=1).max()))
    bound = person.speed_bound(q, q_rate)
    assert fastest <= bound <= 4 * fastest, f"fastest surface point {fastest:.2f} m/s, bound {bound:.2f}"
    assert person.speed_bound(q, np.zeros(person.dof)) == 0.0


def test_a_separation_without_the_persons_motion_stops_the_robot():
    step = _controller(SeparationConfig()).step(np.array([0.25, 0, 0]), {"hand": np.zeros(3)},
                                                observed={"person": (np.zeros(0), np.eye(4))})
    assert "motion" in step.reason and not step.qdot.any()
