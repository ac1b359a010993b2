"""Contacts are read in every physics sub-step: a scripted arm driven into the body is detected in the sub-step it
first overlaps, at any depth, and the 1 mm rule is only a filter over the same record."""

import numpy as np
import pytest

pytest.importorskip("pybullet")

from redsdf.envs.bullet import CONTACT_DEPTH  # noqa: E402
from redsdf.envs.wbc import JOINTS, WholeBodyEnv, WholeBodyTaskConfig  # noqa: E402

# A configuration whose left arm is inside the base (found by sampling; its contacts are checked below)
INSIDE = np.array([0.149, 0.527, 1.557, 3.686, 0.872, 1.08, -0.007, 0.123, 0.982, -0.038, 2.676, 1.562, 1.81,
                   -1.089, 0.959])
SECONDS = 2.0  # the joint speed drives the start pose to INSIDE in this time


@pytest.fixture(scope="module")
def env():
    env = WholeBodyEnv(WholeBodyTaskConfig(drive="velocity"))
    yield env
    env.close()


def _held(env) -> dict[str, float]:
    return {n: 0.0 for n in env.body.joint_names if n not in JOINTS}


def _first_overlap(env, speed: np.ndarray, steps: int) -> int | None:
    """The first physics sub-step (counted over the whole run) in which ``env``'s robot, driven at ``speed`` from
    the start pose, overlaps anything; None if it never does."""
    env.robot.reset(env.start_q, _held(env))
    for step in range(steps):
        env.step(speed)
        found = env.robot.contacts(min_depth=0.0)
        if found:
            return step * env.config.substeps + min(c.substep for c in found)
    return None


def test_the_end_pose_overlaps_and_the_start_pose_does_not(env):
    env.robot.reset(INSIDE, _held(env))
    assert any("arm_left" in c.link_a + c.link_b for c in env.robot.contacts(min_depth=0.0))
    env.robot.reset(env.start_q, _held(env))
    assert env.robot.contacts(min_depth=0.0) == []


def test_a_driven_arm_is_caught_in_the_substep_it_first_overlaps(env):
    """The same physics (240 Hz) read once per sub-step by a twin whose control period is one physics step: the
    twin's first contact is the true sub-step, and the 60 Hz loop must name that one, not its period's end."""
    speed = (INSIDE - env.start_q) / SECONDS
    twin = WholeBodyEnv(WholeBodyTaskConfig(drive="velocity", control_hz=240.0, substeps=1))
    try:
        truth = _first_overlap(twin, speed, int(SECONDS * 240) + 8)
    finally:
        twin.close()
    caught = _first_overlap(env, speed, int(SECONDS * env.config.control_hz) + 2)
    assert truth is not None and caught == truth
    assert truth % env.config.substeps != env.config.substeps - 1, "pick a path whose contact begins mid-period"


def test_the_depth_rule_filters_the_same_record(env):
    env.robot.reset(INSIDE, _held(env))
    every = env.robot.contacts(min_depth=0.0)
    deep = env.robot.contacts()  # the default: deeper than CONTACT_DEPTH
    assert {(c.link_a, c.link_b) for c in deep} == {(c.link_a, c.link_b) for c in every if c.depth > CONTACT_DEPTH}
    assert [c.depth for c in every] == sorted((c.depth for c in every), reverse=True)
