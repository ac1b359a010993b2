"""Reactive control (paper III-B, eq. 5-8) on toy kinematics with analytic obstacles: a point robot and a planar
two-link arm against a ball."""

import numpy as np
import pytest
import torch

from conftest import assert_close, assert_imports_none
from redsdf.control.apf import (PID, Controller, Obstacle, PIDConfig, RepulsionConfig, energy, rescale_to_limits,
                                repulsive_velocity)
from redsdf.control.poi import PointKinematics, PointsOfInterest, on_links
from redsdf.geometry.articulated import ArticulatedBody
from redsdf.geometry.urdf import BodySpec
from redsdf.model.field import Field


class Ball(Field):
    """A ball of radius 0.1 m at ``centre``: d = |x - c| - r, unit gradients."""

    body_name = "ball"

    def __init__(self, centre=(0.0, 0.0, 0.0), radius: float = 0.1):
        self.centre, self.radius = torch.tensor(centre, dtype=torch.float32), radius

    def _query(self, x, q):
        gap = x - self.centre
        norm = gap.norm(dim=1)
        return norm - self.radius, gap / norm.unsqueeze(1)


class Broken(Field):
    body_name = "broken"

    def _query(self, x, q):
        raise RuntimeError("the distance server is down")


def test_repulsion_points_away_from_the_obstacle_and_vanishes_beyond_kappa():
    config = RepulsionConfig(kappa=0.2, v_bar=1.0)
    x = torch.tensor([[0.15, 0, 0], [0.25, 0, 0], [0, 0.35, 0], [0, 0, 0.5]])  # d = 0.05, 0.15, 0.25, 0.4
    distance, gradient = Ball().distance(x)
    velocity = repulsive_velocity(distance, gradient, config)
    assert (torch.einsum("pk,pk->p", velocity[:2], x[:2]) > 0).all(), "the push must point away from the centre"
    assert_close(velocity[:2].norm(dim=1), [0.75, 0.25], 1e-6, "speed falls linearly from v_bar at d = 0")
    assert_close(velocity[2:], np.zeros((2, 3)), 0, "no push beyond kappa")
    assert_close(energy(distance, config), [1 / 0.4 * 0.15**2, 1 / 0.4 * 0.05**2, 0, 0], 1e-7, "eq. 5")
    inside = repulsive_velocity(torch.tensor([-0.02]), torch.tensor([[1.0, 0, 0]]), config)
    assert_close(inside, [[1.0, 0, 0]], 1e-7, "inside, the push stays at v_bar")


def test_rescaling_keeps_the_direction_and_every_limit():
    rng = np.random.default_rng(0)
    lower, upper, max_speed, dt = -np.ones(6), np.ones(6), np.array([0.5, 1, 1, 2, 2, 0.07]), 1 / 60
    for _ in range(200):
        q = rng.uniform(-0.99, 0.99, 6)
        qdot = rng.normal(scale=3, size=6)
        scaled, factor = rescale_to_limits(qdot, q, lower, upper, max_speed, dt)
        assert 0 < factor <= 1
        assert_close(scaled, factor * qdot, 1e-12, "one common factor, so the direction is kept")
        assert (np.abs(scaled) <= max_speed + 1e-12).all()
        assert ((q + scaled * dt >= lower - 1e-12) & (q + scaled * dt <= upper + 1e-12)).all()
    # a joint at its limit pushed further out is dropped instead of stopping every joint
    scaled, factor = rescale_to_limits(np.array([0.3, 2.0]), np.array([0.0, 1.0]), -np.ones(2), np.ones(2),
                                       np.ones(2), dt)
    assert_close(scaled, [0.3, 0.0], 1e-12, "at the upper limit, pushed up")


def test_pid_states_are_separate_and_saturation_freezes_the_integral():
    left, right = PID(PIDConfig(kp=1, ki=1, kd=0, max_speed=10)), PID(PIDConfig(kp=1, ki=1, kd=0, max_speed=10))
    for _ in range(10):
        left(np.array([0.1, 0, 0]), 0.1)
    assert_close(right(np.array([0.0, 0.2, 0]), 0.1), [0, 0.2 + 0.02, 0], 1e-12, "the other hand's history leaks")
    capped = PID(PIDConfig(kp=100, ki=1, kd=0, max_speed=2))
    command = capped(np.array([1.0, 0, 0]), 0.1)
    assert_close(np.linalg.norm(command), 2.0, 1e-12, "command norm capped")
    assert_close(capped.integral, np.zeros(3), 0, "no wind-up while saturated")


def test_point_robot_is_pushed_straight_away():
    """A point on a prismatic 3-axis 'robot' (its Jacobian is the identity) in front of a ball."""
    kinematics = _PointRobot()
    controller = Controller(kinematics, {}, [Obstacle("ball", Ball(), "point", ())], -np.ones(3) * 9,
                            np.ones(3) * 9, np.ones(3) * 100, RepulsionConfig(kappa=0.2, v_bar=1.0))
    step = controller.step(np.array([0.15, 0, 0]), {})
    assert step.reason == ""
    assert_close(step.qdot, [0.75, 0, 0], 1e-6, "J = I: the joint velocity is the push")
    assert_close(step.min_distance, 0.05, 1e-6, "nearest distance")


def test_a_conservative_obstacle_is_pushed_from_its_margin_on():
    """d - delta: a ball with a 5 cm margin pushes a point 0.15 m from its centre (5 cm from its surface) as if it
    were at the surface, and reaches a point beyond kappa that the plain query leaves alone."""
    class MarginBall(Ball):
        safety_margin = 0.05

    repulsion = RepulsionConfig(kappa=0.2, v_bar=1.0)
    limits = (-np.ones(3) * 9, np.ones(3) * 9, np.ones(3) * 100)
    plain = Controller(_PointRobot(), {}, [Obstacle("ball", MarginBall(), "point", ())], *limits, repulsion)
    careful = Controller(_PointRobot(), {}, [Obstacle("ball", MarginBall(), "point", (), conservative=True)], *limits,
                         repulsion)
    near = np.array([0.15, 0, 0])
    assert_close(plain.step(near, {}).qdot, [0.75, 0, 0], 1e-6, "plain: (kappa - 0.05) / kappa of v_bar")
    assert_close(careful.step(near, {}).qdot, [1.0, 0, 0], 1e-6, "conservative: as at d = 0, v_bar")
    assert_close(careful.step(near, {}).min_distance, 0.0, 1e-6, "the distance read, margin subtracted")
    beyond = np.array([0.32, 0, 0])  # 0.22 m from the surface: past kappa, within kappa + margin
    assert_close(plain.step(beyond, {}).qdot, [0, 0, 0], 1e-9, "plain: beyond kappa")
    assert_close(careful.step(beyond, {}).qdot, [0.15, 0, 0], 1e-6, "conservative: 0.17 m read, 0.03 m inside kappa")


class _PointRobot:
    joint_names = ("x", "y", "z")

    def __call__(self, q):
        return {"point": (torch.tensor(np.asarray(q, dtype=np.float64)[None]), torch.eye(3, dtype=torch.float64)[None])}


@pytest.fixture
def two_link(two_link_urdf):
    body = ArticulatedBody(BodySpec(str(two_link_urdf)))
    points = {"arm": on_links(body, ("fore", "upper"), 24, seed=1),
              "tip": PointsOfInterest(("fore",), np.array([[0.5, 0.0, 0.05]]))}
    return body, PointKinematics(body.chain, ("shoulder", "elbow"), points)


def test_jacobian_transpose_step_is_the_energy_descent_in_joint_space(two_link):
    """Eq. 6-8: sum_i J_i^T x_i with x_i = -grad_x E equals -dE/dq of the points' total energy (finite
    differences), for a planar arm next to a ball."""
    body, kinematics = two_link
    ball = Ball(centre=(0.55, 0.35, 0.55), radius=0.1)
    repulsion = RepulsionConfig(kappa=0.4, v_bar=1.0)
    controller = Controller(kinematics, {}, [Obstacle("ball", ball, "arm", ())], body.limits[:, 0],
                            body.limits[:, 1], np.full(2, 1e6), repulsion)
    q = np.array([0.3, 0.4])
    step = controller.step(q, {})

    def total_energy(q):
        x = kinematics(q)["arm"][0].float()
        return float(energy(ball.distance(x)[0], repulsion).double().sum())

    h = 1e-4
    numeric = [-(total_energy(q + h * e) - total_energy(q - h * e)) / (2 * h) for e in np.eye(2)]
    assert abs(numeric[0]) > 1e-3, "the test must put the arm within kappa of the ball"
    assert_close(step.qdot, numeric, 0.01 * np.abs(numeric).max(), "J^T step vs -dE/dq (float32 distances)")


def test_the_pid_pulls_the_tip_to_its_target(two_link):
    body, kinematics = two_link
    controller = Controller(kinematics, {"tip": "tip"}, [], body.limits[:, 0], body.limits[:, 1], np.full(2, 2.0))
    target = kinematics(np.array([0.6, 0.8]))["tip"][0][0].numpy()
    q = np.array([0.0, 0.2])
    for _ in range(600):  # 10 s at 60 Hz, integrating the command exactly
        q = np.clip(q + controller.step(q, {"tip": target}).qdot / 60, body.limits[:, 0], body.limits[:, 1])
    assert np.linalg.norm(kinematics(q)["tip"][0][0].numpy() - target) < 0.01  # from 0.8 m
    speeds = [np.abs(controller.step(q, {"tip": target}).qdot).max() for _ in range(2)]
    assert max(speeds) < 0.05, f"still moving at {max(speeds):.3g} rad/s: the gains chatter"


def test_fail_safe_stops_on_nan_out_of_limit_q_and_a_failed_query(two_link, caplog):
    body, kinematics = two_link
    lower, upper = body.limits[:, 0], body.limits[:, 1]
    broken = Controller(kinematics, {}, [Obstacle("broken", Broken(), "arm", ())], lower, upper, np.ones(2))
    step = broken.step(np.array([0.1, 0.1]), {})
    assert_close(step.qdot, np.zeros(2), 0, "zero velocity")
    assert "distance server is down" in step.reason and "distance server is down" in caplog.text
    healthy = Controller(kinematics, {"tip": "tip"}, [Obstacle("ball", Ball((2.0, 0, 0)), "arm", ())], lower, upper,
                         np.ones(2))
    for q in (np.array([np.nan, 0.1]), np.array([0.1, upper[1] + 0.1])):
        step = healthy.step(q, {"tip": np.zeros(3)})
        assert step.reason and not step.qdot.any(), f"fail-safe on q = {q}"
    assert healthy.step(np.array([0.1, 0.1]), {"tip": np.array([np.nan, 0, 0])}).reason, "a NaN target"


def test_a_joint_past_its_limit_by_a_period_of_motion_is_read_at_the_limit(two_link):
    """A joint past its limit by what it moves in one period at its top speed (a motor's overshoot, a contact's
    push) is read at the limit, not a fault; farther past is a fault."""
    body, kinematics = two_link
    lower, upper = body.limits[:, 0], body.limits[:, 1]
    fast = Controller(kinematics, {"tip": "tip"}, [], lower, upper, np.array([1.0, 3.0]), dt=0.02)
    assert_close(fast.limit_tolerance, [0.02, 0.06], 1e-12, "at least 0.02, else a period at top speed")
    for past, faults in ((0.019, False), (0.059, False), (0.061, True)):
        step = fast.step(np.array([0.1, upper[1] + past]), {"tip": np.zeros(3)})
        assert bool(step.reason) == faults, f"joint 2 {past} rad past its limit: {step.reason or 'read at it'}"
    assert fast.step(np.array([upper[0] + 0.021, 0.1]), {"tip": np.zeros(3)}).reason, "joint 1 moves 0.02 a period"


def test_obstacle_joints_must_match_the_field():
    with pytest.raises(ValueError, match="one robot joint"):
        Controller(_PointRobot(), {}, [Obstacle("ball", Ball(), "point", ("x",))], -np.ones(3), np.ones(3),
                   np.ones(3))


def test_control_knows_no_simulator():
    """control/ reads the Field contract and geometry only: no pybullet, no environment, no pictures."""
    assert_imports_none(("redsdf.control.apf", "redsdf.control.poi", "redsdf.control.loop"),
                        ("pybullet", "redsdf.envs", "redsdf.experiments", "redsdf.perception", "matplotlib"))


class _CountingBall(Ball):
    """A ball that counts how often it is asked: a moving obstacle for the robot-side loop."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls = 0

    def _query(self, x, q):
        self.calls += 1
        return super()._query(x, q)


def _looped(watchdog=None):
    from redsdf.control.loop import ReactiveLoop

    ball = _CountingBall(radius=0.1)
    controller = Controller(_PointRobot(), {}, [Obstacle("person", ball, "point", moving=True)], -np.ones(3) * 9,
                            np.ones(3) * 9, np.ones(3) * 100, RepulsionConfig(kappa=0.2, v_bar=1.0))
    return ReactiveLoop(controller, watchdog), ball


def test_watchdog_brakes_then_stops_on_stale_input_and_never_uses_the_old_pose():
    from redsdf.control.loop import WatchdogConfig

    loop, ball = _looped(WatchdogConfig(fresh_s=0.1, stop_s=0.3))
    q = np.array([0.15, 0.0, 0.0])  # 5 cm from the ball's surface: pushed at 0.75 m/s along +x
    assert loop.step(q, {}, now_s=0.0).state == "stopped", "no estimate yet: the robot stands"
    assert ball.calls == 0
    loop.observe(np.zeros(0), np.eye(4), stamp_s=1.0, pose_ms=2.5)
    fresh = loop.step(q, {}, now_s=1.05)
    assert fresh.state == "tracking" and fresh.pose_ms == 2.5 and ball.calls == 1
    assert_close(fresh.qdot, [0.75, 0, 0], 1e-6, "a fresh estimate: the controller's push")
    assert loop.step(q, {}, now_s=1.06).pose_ms == 0.0, "a pose update counts once"
    calls = ball.calls
    braking = loop.step(q, {}, now_s=1.2)  # 0.2 s old: halfway from fresh to stop
    assert braking.state == "braking" and ball.calls == calls, "a stale pose is not asked again"
    assert_close(braking.qdot, [0.375, 0, 0], 1e-6, "the last fresh command, scaled down")
    stopped = loop.step(q, {}, now_s=1.31)
    assert stopped.state == "stopped" and not stopped.qdot.any() and ball.calls == calls
    loop.observe(np.zeros(0), np.eye(4), stamp_s=0.5)  # older than the one held: ignored
    assert loop.step(q, {}, now_s=1.4).state == "stopped"
    loop.observe(np.zeros(0), np.eye(4), stamp_s=1.38)
    assert loop.step(q, {}, now_s=1.4).state == "tracking", "a fresh estimate resumes"


def test_perceive_times_the_estimator_and_keeps_its_reason():
    loop, _ = _looped()
    assert loop.perceive(lambda frame, stamp: "3 keypoints, fewer than 6", None, 0.0) == "3 keypoints, fewer than 6"
    assert loop.estimate is None
    assert loop.perceive(lambda frame, stamp: (np.zeros(0), np.eye(4)), None, 0.5) == ""
    assert loop.estimate.stamp_s == 0.5 and loop.estimate.pose_ms >= 0


def test_active_combination_keeps_a_far_obstacle_from_diluting_a_near_one():
    """Eq. 7 averages a point's pushes over every obstacle of its group; 'active' over those within kappa."""
    near, far = Ball((0.0, 0.0, 0.0)), Ball((5.0, 0.0, 0.0))
    obstacles = [Obstacle("near", near, "point", ()), Obstacle("far", far, "point", ())]
    args = (-np.ones(3) * 9, np.ones(3) * 9, np.ones(3) * 100, RepulsionConfig(kappa=0.2, v_bar=1.0))
    q = np.array([0.15, 0.0, 0.0])
    mean = Controller(_PointRobot(), {}, obstacles, *args).step(q, {})
    active = Controller(_PointRobot(), {}, obstacles, *args, combine="active").step(q, {})
    assert_close(mean.qdot, [0.375, 0, 0], 1e-6, "eq. 7: half the push")
    assert_close(active.qdot, [0.75, 0, 0], 1e-6, "only the near ball counts")
    assert set(active.obstacle_ms) == {"near", "far"} and active.nearest["near"] < active.nearest["far"]
