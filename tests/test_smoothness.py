"""Smooth commands: pushes combined without jumps as an obstacle crosses kappa, the smooth profile's slope at kappa,
the rate bound on every step of an episode, and the smoothness split that adds up to the total."""

import numpy as np
import pytest
import torch

from conftest import assert_close
from redsdf.control.apf import Controller, Obstacle, PIDConfig, RepulsionConfig, repulsive_velocity
from redsdf.control.smoothness import RESCALING, RESIDUAL, Smoothness
from redsdf.model.field import Field


class Ball(Field):
    body_name = "ball"

    def __init__(self, centre, radius: float = 0.1):
        self.centre, self.radius = torch.tensor(centre, dtype=torch.float32), radius

    def _query(self, x, q):
        gap = x - self.centre
        norm = gap.norm(dim=1)
        return norm - self.radius, gap / norm.unsqueeze(1)


class _PointRobot:
    joint_names = ("x", "y", "z")

    def __call__(self, q):
        point = (torch.tensor(np.asarray(q, dtype=np.float64)[None]), torch.eye(3, dtype=torch.float64)[None])
        return {"point": point, "hand": point}


def _two_balls(combine: str, profile: str = "linear", hand: bool = False, **kwargs) -> Controller:
    """A point pushed by a ball below it (always within kappa) and one ahead of it, which it passes by; with
    ``hand`` it is also pulled to a target (a PID capped at 0.5 m/s)."""
    repulsion = RepulsionConfig(kappa=0.2, v_bar=1.0, profile=profile)
    obstacles = [Obstacle("below", Ball((0.0, 0.3, -0.2)), "point", ()),
                 Obstacle("ahead", Ball((0.0, 0.6, 0.0)), "point", ())]
    return Controller(_PointRobot(), {"hand": "hand"} if hand else {}, obstacles, -np.ones(3) * 9, np.ones(3) * 9,
                      np.ones(3) * 100, repulsion, pid=PIDConfig(max_speed=0.5), combine=combine, **kwargs)


def _largest_jump(combine: str, profile: str, step: float) -> float:
    """The largest change of the command between points ``step`` apart along y, as the ball ahead (its surface
    0.5 m from the start) comes within kappa at y = 0.3 m."""
    controller = _two_balls(combine, profile)
    path = np.arange(0.27, 0.33, step)
    commands = np.array([controller.step(np.array([0.0, y, 0.0]), {}).qdot for y in path])
    return float(np.abs(np.diff(commands, axis=0)).max())


def test_the_faded_combination_is_continuous_as_an_obstacle_crosses_kappa():
    """The active mean's divisor jumps from 1 to 2 at kappa: the command jumps by the same amount however fine the
    path; the faded mean's changes shrink with the step (continuous), the smooth profile's too."""
    for combine, profile in (("faded", "linear"), ("faded", "smooth"), ("mean", "smooth")):
        coarse, fine = _largest_jump(combine, profile, 1e-3), _largest_jump(combine, profile, 1e-4)
        assert fine < coarse / 5 and fine < 2e-3, f"{combine}/{profile}: {coarse:.2e} then {fine:.2e}"
    coarse, fine = _largest_jump("active", "linear", 1e-3), _largest_jump("active", "linear", 1e-4)
    assert fine > 0.1 and fine > coarse / 2, f"the active mean jumps: {coarse:.3f} and {fine:.3f}"


def test_the_smooth_profile_matches_eq_6_at_contact_and_leaves_kappa_flat():
    linear, smooth = RepulsionConfig(0.2, 1.0), RepulsionConfig(0.2, 1.0, profile="smooth")
    up = torch.tensor([[0.0, 0.0, 1.0]])

    def speed(d, config):
        return float(repulsive_velocity(torch.tensor([d]), up, config)[0, 2])

    assert speed(0.0, smooth) == speed(0.0, linear) == 1.0
    h = 1e-4
    assert (speed(0.2 - h, linear) - speed(0.2, linear)) / h == pytest.approx(1.0 / 0.2, rel=1e-3)
    assert (speed(0.2 - h, smooth) - speed(0.2, smooth)) / h < 1e-2  # no kink at kappa
    assert speed(0.1, smooth) == pytest.approx(0.25) and speed(0.25, smooth) == 0.0
    with pytest.raises(ValueError, match="profile"):
        RepulsionConfig(profile="cubic")


def _episode(controller: Controller, steps: int = 240) -> tuple[np.ndarray, Smoothness]:
    """The point pulled to a target beyond the balls at 60 Hz, integrated: commands (steps, 3), and the split."""
    q, dt = np.array([0.0, 0.15, 0.0]), 1 / 60
    smoothness, commands = Smoothness(60.0), []
    for k in range(steps):
        target = np.array([0.3, 0.9, 0.1]) if k < steps // 2 else np.array([-0.3, 0.2, 0.0])  # a switch
        command = controller.step(q, {"hand": target})
        smoothness.add(command.qdot, command.parts, command.scale, command.residual)
        commands.append(command.qdot)
        q = q + command.qdot * dt
    return np.array(commands), smoothness


def test_the_rate_bound_holds_on_every_step_of_an_episode():
    commands, _ = _episode(_two_balls("faded", "smooth", hand=True, max_acceleration=4.0, max_jerk=300.0))
    change = np.diff(np.vstack([np.zeros(3), commands]), axis=0)
    assert np.abs(change).max() <= 4.0 / 60 + 1e-9, "acceleration bound"
    assert np.abs(np.diff(change, axis=0)).max() <= 300.0 / 60 ** 2 + 1e-9, "jerk bound"
    unbounded, _ = _episode(_two_balls("faded", "smooth", hand=True))
    assert np.abs(np.diff(unbounded, axis=0)).max() > 4.0 / 60 * 3, "the bound is what keeps the changes small"


def test_the_smoothness_split_adds_up_to_the_total():
    commands, smoothness = _episode(_two_balls("active", "linear", hand=True))
    expected = float(np.sum((np.diff(commands, axis=0) * 60) ** 2))
    assert smoothness.total == pytest.approx(expected, rel=1e-9)
    assert sum(smoothness.terms.values()) == pytest.approx(smoothness.total, rel=1e-9)
    assert {"attraction", "below", "ahead", RESCALING, RESIDUAL} <= set(smoothness.terms)
    total, terms = smoothness.per_step()
    assert total == pytest.approx(smoothness.total / (len(commands) - 1))
    assert sum(terms.values()) == pytest.approx(total)
    stop = Smoothness(60.0)  # a fail-safe stop: no terms; the drop to zero is the rescaling's
    stop.add(np.ones(3), {"attraction": np.ones(3)})
    stop.add(np.zeros(3))
    assert_close(np.array([stop.total, stop.terms[RESCALING]]), [3 * 3600.0, 3 * 3600.0], 1e-9, "stop")


class _Floor(Field):
    """The half-space z < 0: d = z, gradient up."""

    body_name = "floor"

    def _query(self, x, q):
        return x[:, 2].clone(), torch.tensor([0.0, 0.0, 1.0]).expand(len(x), 3)


class _ManyPoints(_PointRobot):
    """A point robot whose one point counts ``copies`` times among the pushed points (an arm's points that meet
    an obstacle together)."""

    def __init__(self, copies: int):
        self.copies = copies

    def __call__(self, q):
        position, jacobian = super().__call__(q)["point"]
        return {"points": (position.expand(self.copies, 3), jacobian.expand(self.copies, 3, 3)),
                "hand": (position, jacobian)}


def _pressed_on_the_floor(implicit: bool, copies: int = 10, steps: int = 300) -> tuple[np.ndarray, list]:
    """Heights (steps,) m of a point pulled down into the floor at 0.5 m/s and pushed up by ``copies`` points
    (kappa 0.1 m, v_bar 3 m/s: a gain of copies * 30 / s, 5 per period at 60 Hz), and the steps' results."""
    controller = Controller(_ManyPoints(copies), {"hand": "hand"}, [Obstacle("floor", _Floor(), "points", ())],
                            -np.ones(3) * 9, np.ones(3) * 9, np.ones(3) * 100, RepulsionConfig(0.1, 3.0),
                            pid=PIDConfig(max_speed=0.5), implicit=implicit)
    q, heights, results = np.array([0.0, 0.0, 0.3]), [], []
    for _ in range(steps):
        result = controller.step(q, {"hand": np.array([0.0, 0.0, -5.0])})
        q = q + result.qdot / 60
        heights.append(q[2])
        results.append(result)
    return np.array(heights), results


def test_the_implicit_step_rests_where_the_explicit_one_oscillates():
    """Ten points pushed together at a gain of 5 per period: the explicit step overshoots the resting height
    every time it comes near, and bounces by centimetres for good; the implicit one settles at the resting height,
    where the pull of 0.5 m/s equals the pushes, 10 * 3 (1 - d / 0.1), and reports the gain 5."""
    rest = 0.1 * (1 - 0.5 / 30)
    explicit, _ = _pressed_on_the_floor(implicit=False)
    assert np.ptp(explicit[-60:]) > 0.02 and np.abs(np.diff(explicit[-60:])).max() > 0.02, "it never settles"
    implicit, results = _pressed_on_the_floor(implicit=True)
    assert np.abs(implicit[-60:] - rest).max() < 1e-6
    # no bounce: it enters kappa once, at most one period's pull (0.5 / 60 m) past the rest, and rises back to it
    lowest = int(implicit.argmin())
    assert implicit[lowest] > rest - 0.5 / 60 - 1e-6 and np.all(np.diff(implicit[lowest:]) > -1e-7)
    assert results[-1].stiffness == pytest.approx(10 * 3.0 / 0.1 / 60, rel=1e-5)


def test_the_implicit_step_is_the_explicit_one_where_nothing_is_pushed():
    far, near = np.array([0.0, 0.0, 0.3]), np.array([0.0, 0.0, 0.05])
    for q, same in ((far, True), (near, False)):
        explicit, implicit = (Controller(_ManyPoints(3), {"hand": "hand"}, [Obstacle("floor", _Floor(), "points", ())],
                                         -np.ones(3) * 9, np.ones(3) * 9, np.ones(3) * 100, RepulsionConfig(0.1, 3.0),
                                         implicit=flag).step(q, {"hand": np.array([0.3, 0.0, 0.3])})
                              for flag in (False, True))
        assert np.allclose(explicit.qdot, implicit.qdot) == same
        assert sum(implicit.parts.values()) == pytest.approx(implicit.qdot / implicit.scale - implicit.residual)


def _held_short_of_the_floor(hold_integral: bool, steps: int = 600) -> np.ndarray:
    """Heights (steps,) m of a point pulled to a target 2 cm inside the floor (kappa 0.1 m, v_bar 1 m/s; the PID
    capped at 2 m/s, as the whole-body one), over 10 s."""
    controller = Controller(_ManyPoints(1), {"hand": "hand"}, [Obstacle("floor", _Floor(), "points", ())],
                            -np.ones(3) * 9, np.ones(3) * 9, np.ones(3) * 100, RepulsionConfig(0.1, 1.0),
                            pid=PIDConfig(max_speed=2.0), hold_integral=hold_integral)
    q, heights = np.array([0.0, 0.0, 0.3]), []
    for _ in range(steps):
        q = q + controller.step(q, {"hand": np.array([0.0, 0.0, -0.02])}).qdot / 60
        heights.append(q[2])
    return np.array(heights)


def test_a_held_integral_keeps_a_blocked_hand_off_the_obstacle():
    """The paper's PID winds its integral up while the push holds the point short of its target, until the pull
    outgrows the push (capped at v_bar at contact) and presses the point into the floor; held while the push
    drives the point back, the integral stays put and the point rests where the proportional pull, 20 (d + 0.02),
    meets the push, 1 - d / 0.1: d = 2 cm."""
    wound_up = _held_short_of_the_floor(hold_integral=False)
    assert wound_up[-1] < 0, "the paper's integral should press the point in"
    held = _held_short_of_the_floor(hold_integral=True)
    assert held.min() > 0.015 and abs(held[-1] - 0.02) < 2e-3 and np.ptp(held[-60:]) < 1e-6


class _TwoBalls(Field):
    """Two balls of radius 0.05 m at x = -0.15 and +0.15 m; its parts are the balls (``Field.parts``)."""

    body_name = "two balls"
    part_names = ("left", "right")
    centres = torch.tensor([[-0.15, 0.0, 0.0], [0.15, 0.0, 0.0]])

    def _query_parts(self, x, q, cutoff):
        gap = x[None] - self.centres[:, None]
        norm = gap.norm(dim=2)
        return norm - 0.05, gap / norm.unsqueeze(2)

    def _query(self, x, q):
        d, g = self._query_parts(x, q, float("inf"))
        nearest = d.argmin(dim=0)
        rows = torch.arange(len(x))
        return d[nearest, rows], g[nearest, rows]


def _between_balls(by_part: bool, hand: bool = False, implicit: bool = False) -> Controller:
    return Controller(_PointRobot(), {"hand": "hand"} if hand else {},
                      [Obstacle("balls", _TwoBalls(), "point", (), by_part=by_part)], -np.ones(3) * 9,
                      np.ones(3) * 9, np.ones(3) * 100, RepulsionConfig(kappa=0.2, v_bar=1.0),
                      pid=PIDConfig(max_speed=0.5), implicit=implicit)


def test_a_push_by_part_turns_smoothly_where_two_parts_are_equally_near():
    """Across the plane halfway between the balls the minimum's push turns over at once, however fine the path;
    by part the two balls' pushes add up, and the command's changes shrink with the step."""
    def largest_jump(by_part: bool, step: float) -> float:
        controller = _between_balls(by_part)
        path = np.arange(-0.01, 0.01, step)
        commands = np.array([controller.step(np.array([x, 0.0, 0.1]), {}).qdot for x in path])
        return float(np.abs(np.diff(commands, axis=0)).max())

    coarse, fine = largest_jump(True, 1e-3), largest_jump(True, 1e-4)
    assert fine < coarse / 5 and fine < 1e-3, f"by part: {coarse:.2e} then {fine:.2e}"
    assert largest_jump(False, 1e-4) > 0.5, "the minimum's push turns over in one step"
    with pytest.raises(ValueError, match="is one piece"):
        Controller(_PointRobot(), {}, [Obstacle("ball", Ball((0.0, 0.0, 0.0)), "point", (), by_part=True)],
                   -np.ones(3) * 9, np.ones(3) * 9, np.ones(3) * 100)


def test_between_two_parts_the_implicit_step_settles_only_by_part():
    """A point held by its PID at a target between the balls, started 1 cm off the middle: under the minimum's push
    the implicit step carries it across the middle and back every period (the push turns over there, which its
    linear model of the pushes does not see); pushed by part it creeps into the middle from one side."""
    def sideways(by_part: bool) -> np.ndarray:
        controller, q = _between_balls(by_part, hand=True, implicit=True), np.array([0.01, 0.0, 0.12])
        offsets = []
        for _ in range(240):
            q = q + controller.step(q, {"hand": np.array([0.0, 0.0, 0.12])}).qdot / 60
            offsets.append(q[0])
        return np.array(offsets[-60:])  # the last second

    by_minimum, by_part = sideways(False), sideways(True)
    assert np.all(np.sign(by_minimum[1:]) != np.sign(by_minimum[:-1])), "the minimum: across the middle every step"
    assert np.abs(by_minimum).min() > 1e-3
    assert np.all(np.sign(by_part) == np.sign(by_part[0])), "by part: it stays on one side"
    assert np.all(np.diff(np.abs(by_part)) < 0) and np.abs(by_part).max() < 1e-4, "and comes to the middle"
