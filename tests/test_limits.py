"""Joint limits: the per-link human answers at any pose within the URDF's limits, a single network asked beyond its
trained range inside a controller falls back to it (counted, no fail-safe stop), clips beyond the body's limits
are clamped as they are read, and the per-link human's former names still load."""

import logging

import numpy as np
import pytest
import torch

import redsdf
from redsdf.control.apf import Controller, Obstacle, RepulsionConfig
from redsdf.errors import InputError
from redsdf.experiments.methods import fallbacks, person_field
from redsdf.model.fallback import WithFallback
from redsdf.model.field import MirroredField
from redsdf.model.links import LinkField, kinematic_limits
from redsdf.motion.clip import Clip, ClipClampedWarning, clamp_to_limits

BENT = {"left_hip_Z": 0.9, "right_hip_Z": 0.9, "left_knee_Z": 1.2, "right_knee_Z": 1.2,  # a deep squat
        "middle_lumbar_Z": 0.6, "middle_thoracic_Z": 0.7, "middle_lumbar_X": 0.3}  # leaning forward, to the side


@pytest.fixture(scope="module")
def human():
    from redsdf.geometry.articulated import load_articulated

    return load_articulated("human")


@pytest.fixture(scope="module")
def links():
    return redsdf.load("human-links")


@pytest.fixture(scope="module")
def network():
    return redsdf.load("human-motion")  # one d(x, q), trained on the poses of generated pick-and-place clips


def _bent(human) -> np.ndarray:
    q = human.default_q.copy()
    for name, value in BENT.items():
        q[human.joint_names.index(name)] = value
    return q


def _near(human, q, count=600, seed=0) -> np.ndarray:
    """(count, 3) points within 5 cm of the body's surface at q (or fewer): drawn around its links' frames, kept
    by their exact distance."""
    origins = human.link_poses(q[None])[0, :, :3, 3]
    rng = np.random.default_rng(seed)
    x = origins[rng.integers(len(origins), size=8 * count)] + rng.uniform(-0.25, 0.25, (8 * count, 3))
    return x[np.abs(human.exact(x, q)[0]) < 0.05][:count]


def test_a_per_link_human_answers_beyond_every_clip_range_as_the_exact_distance(human, links, network):
    q = _bent(human)
    trained = network.joint_limits  # each joint's range over the generated clips' poses, plus 0.1 rad
    bent = [human.joint_names.index(n) for n in BENT]
    assert ((q[bent] < trained[bent, 0]) | (q[bent] > trained[bent, 1])).all()
    with pytest.raises(InputError, match="outside the limits"):
        network.distance(np.zeros((1, 3)), q)
    np.testing.assert_array_equal(links.joint_limits, human.limits)  # the URDF's own
    x = _near(human, q)
    d, g = links.distance(x, q)
    d_exact, _ = human.exact(x, q)
    error = np.abs(d - d_exact)
    # The shipped report: 0.84 mm mean within 3 cm over 200 poses drawn within the URDF's limits
    assert error.mean() < 2e-3 and np.quantile(error, 0.99) < 1e-2, (error.mean(), np.quantile(error, 0.99))
    assert np.abs(np.linalg.norm(g, axis=1) - 1).mean() < 0.1


def test_narrowed_limits_are_the_callers_and_a_checkpoint_loads_with_the_urdfs(links, human):
    narrow = np.stack([human.default_q - 0.1, human.default_q + 0.1], axis=1)
    narrowed = links.with_limits(narrow)
    np.testing.assert_allclose(narrowed.joint_limits, np.clip(narrow, human.limits[:, :1], human.limits[:, 1:]))
    with pytest.raises(InputError, match="outside the limits"):
        narrowed.distance(np.zeros((1, 3)), _bent(human))
    np.testing.assert_array_equal(kinematic_limits(narrowed.chain), human.limits)


class _Point:
    """One point of interest at (q, 0, 1) on a 1-dof robot that moves it along x: in front of the person."""

    joint_names = ("slide",)

    def __call__(self, q):
        position = torch.tensor([[float(q[0]), 0.0, 1.0]], dtype=torch.float64)
        return {"arm": (position, torch.tensor([[[1.0], [0.0], [0.0]]], dtype=torch.float64))}


def _controller(field) -> Controller:
    person = Obstacle("human", field, "arm", repulsion=RepulsionConfig(kappa=0.3, v_bar=1.0), moving=True)
    return Controller(_Point(), {}, [person], np.array([-5.0]), np.array([5.0]), np.array([10.0]), dt=0.01)


def test_a_single_network_beyond_its_range_in_the_controller_falls_back_and_counts(human, links, network, caplog):
    pose = np.eye(4)
    pose[:3, 3] = [-0.5, 0.0, 0.8]  # the person faces +x: the robot's point is 0.5 m before the pelvis, 0.2 m up
    q_robot, bent = np.zeros(1), _bent(human)
    stopped = _controller(network).step(q_robot, {}, observed={"human": (bent, pose)})
    assert "outside the limits" in stopped.reason and not stopped.qdot.any()  # what a bare network does

    person = person_field("human-motion")
    assert isinstance(person, WithFallback) and person.fallback.body_name == "human"
    assert isinstance(person_field("human-links"), LinkField)  # a per-link field needs no fallback
    controller = _controller(person)
    with caplog.at_level(logging.WARNING, logger="redsdf.model.fallback"):
        steps = [controller.step(q_robot, {}, observed={"human": (bent, pose)}) for _ in range(3)]
    assert all(not s.reason for s in steps) and fallbacks(person) == 3
    assert sum("outside the range" in r.getMessage() for r in caplog.records) == 1  # logged once, counted always
    point = np.array([[0.5, 0.0, 0.2]])  # the point of interest in the person's frame, 8 cm from the bent body
    assert steps[0].min_distance == pytest.approx(float(links.distance(point, bent)[0][0]), abs=1e-5)
    assert steps[0].min_distance < 0.3 and steps[0].qdot[0] > 0  # within kappa: pushed away from the person

    rest = network.joint_limits.mean(axis=1)  # the middle of the trained range
    within = controller.step(q_robot, {}, observed={"human": (rest, pose)})
    assert not within.reason and fallbacks(person) == 3  # within the range the network answers
    assert within.min_distance == pytest.approx(float(network.distance(point, rest)[0][0]), abs=1e-5)


def test_each_point_is_answered_by_the_field_whose_range_holds_its_q(human, links, network):
    person = WithFallback(network, links)
    rest = network.joint_limits.mean(axis=1)
    x = _near(human, rest, count=40)[:8]
    q = np.tile(rest, (8, 1))
    q[1::2] = _bent(human)  # every other point at the bent pose
    d, g = person.distance(x, q)
    d_network, g_network = network.distance(x[::2], q[::2])
    d_links, g_links = links.distance(x[1::2], q[1::2])
    np.testing.assert_allclose(d[::2], d_network, atol=1e-6)
    np.testing.assert_allclose(d[1::2], d_links, atol=1e-6)
    np.testing.assert_allclose(g[1::2], g_links, atol=1e-6)
    assert person.fallbacks == 1 and fallbacks(MirroredField(person)) == 1  # counted through a wrapper too
    with pytest.raises(ValueError, match="same body"):
        WithFallback(network, redsdf.load("tiago-self-links"))


def test_a_clip_beyond_the_limits_is_clamped_with_the_count_and_the_joint_named(human):
    q = np.tile(human.default_q, (10, 1))
    knee, hip = human.joint_names.index("left_knee_Z"), human.joint_names.index("right_hip_X")
    q[2:5, knee] = -0.15  # hyperextended, as motion capture gives it: 0 is straight
    q[4, hip] = human.limits[hip, 1] + 0.3
    clip = Clip(30.0, human.joint_names, q, np.tile(np.eye(4), (10, 1, 1)))
    with pytest.raises(InputError, match="left_knee_Z"):
        human.link_poses(clip.q)  # what the episode refused before
    with pytest.warns(ClipClampedWarning, match=r"'walk': 4 joint values in 3 frames clamped: right_hip_X by up to 0\.3"):
        clamped, moved = clamp_to_limits(clip, human.limits, "walk")
    assert moved.values == 4 and moved.frames == 3
    assert moved.joints == pytest.approx({"left_knee_Z": 0.15, "right_hip_X": 0.3}, abs=1e-6)
    assert clamped.q[3, knee] == 0.0 and clamped.q[4, hip] == pytest.approx(human.limits[hip, 1])
    np.testing.assert_array_equal(np.delete(clamped.q, [knee, hip], axis=1), np.delete(clip.q, [knee, hip], axis=1))
    human.link_poses(clamped.q)  # the body takes it now
    same, nothing = clamp_to_limits(clamped, human.limits)
    assert same is clamped and nothing.values == 0


@pytest.mark.parametrize("old", ["human-urdf-links", "human-motion-links"])
def test_the_former_names_load_the_one_per_link_human_with_a_warning(old, links):
    with pytest.warns(DeprecationWarning, match=f"'{old}' is now 'human-links'"):
        model = redsdf.load(old)
    assert isinstance(model, LinkField) and model.metadata["body"]["fingerprint"] == \
        links.metadata["body"]["fingerprint"]
    np.testing.assert_array_equal(model.joint_limits, links.joint_limits)
    for mine, theirs in zip(model.groups, links.groups):
        for a, b in zip(mine.net.state_dict().values(), theirs.net.state_dict().values()):
            assert torch.equal(a, b)
