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


# Where perlink-cautious came to rest on seed 2 under the earlier collision shapes (commit 97647ca): the tool link of
# the right arm in the fork of arm link 5, 15.5 mm from its mesh, where pybullet's V-HACD had made the link one
# convex hull (standing 19 mm out of the mesh) and the simulation reported a contact
FORK = np.array([0.0362, 1.081, -0.5474, 1.6409, 2.3039, 0.0206, -0.2135, 0.0151, 1.4724, 0.8005, 1.6407, 1.908,
                 -0.4669, 0.2964, -0.3383])


def test_the_collision_pieces_follow_the_meshes(env):
    """Arm link 5's convex hull stands far out of its fork; its pieces stay within 1 mm of the mesh, and in FORK the
    simulation finds the tool link where the meshes put it, 15.5 mm away (the exact mesh distance, less pybullet's
    collision margins: 13.5 mm), not touching."""
    from redsdf.envs.bullet import convex_pieces, surface_excess
    from redsdf.geometry.bodies import Body
    from redsdf.geometry.exact import ExactDistance

    body = env.body
    fork = body.links[body.link_names.index("arm_right_5_link")]
    assert surface_excess(fork.parts, [fork.as_mesh().convex_hull]).max() > 0.015
    assert surface_excess(fork.parts, convex_pieces(fork.parts)).max() < 0.001

    robot = env.robot
    robot.reset(FORK, _held(env))
    assert robot.contacts(min_depth=0.0) == []
    links = {name: robot._link_index[name] for name in ("arm_right_5_link", "arm_right_tool_link")}
    closest = robot.p.getClosestPoints(robot.robot, robot.robot, 0.05, *links.values(), physicsClientId=robot.client)
    simulated = min(point[8] for point in closest)
    full = env.start_body_q.copy()
    full[[body.joint_names.index(n) for n in JOINTS]] = FORK
    poses = body.link_poses(full)[0]
    tool = body.links[body.link_names.index("arm_right_tool_link")].as_mesh().copy()
    tool.apply_transform(poses[body.link_names.index("arm_right_tool_link")])
    posed_fork = Body("fork", tuple(p.copy().apply_transform(poses[body.link_names.index("arm_right_5_link")])
                                    for p in fork.parts))
    points = np.vstack([tool.vertices, tool.sample(20000, seed=0)])
    exact = ExactDistance(posed_fork)(points)[0].min()
    assert exact == pytest.approx(0.0155, abs=0.0005)
    assert exact - 0.0025 < simulated < exact, "pybullet's margins (about 1 mm per shape) and the pieces' excess"


def test_pieces_files_round_trip(tmp_path):
    """A pieces file keeps every piece apart (trimesh merges an OBJ's objects unless told not to: one merged hull
    would be all the simulation sees)."""
    import trimesh

    from redsdf.envs.bullet import _write_pieces, read_pieces

    boxes = [trimesh.creation.box((0.1, 0.1, 0.1)).apply_translation((0.3 * k, 0.0, 0.0)) for k in range(3)]
    _write_pieces(boxes, tmp_path / "pieces.obj")
    read = read_pieces(tmp_path / "pieces.obj")
    assert len(read) == 3
    assert sorted(round(float(p.bounds[0, 0]), 6) for p in read) == [-0.05, 0.25, 0.55]


def test_convex_pieces_are_cut_once_per_part(two_link_urdf, tmp_path):
    """``convex_pieces`` (the Makefile's ``pieces`` step, over every link) caches each part's pieces by content: a
    second call over the same links reads them back, rewriting nothing, and they cover each link's mesh."""
    from redsdf.envs.bullet import convex_pieces, surface_excess
    from redsdf.geometry.articulated import load_articulated

    links = [link for link in load_articulated(str(two_link_urdf)).links if link.parts]
    first = [convex_pieces(link.parts, tmp_path) for link in links]
    files = sorted((tmp_path / "pieces").iterdir())
    assert len(files) == sum(len(link.parts) for link in links)
    written = [f.stat().st_mtime_ns for f in files]
    again = [convex_pieces(link.parts, tmp_path) for link in links]
    assert [f.stat().st_mtime_ns for f in sorted((tmp_path / "pieces").iterdir())] == written
    for link, pieces, read in zip(links, first, again):
        assert surface_excess(link.parts, pieces).max() < 0.001
        assert [p.vertices.shape for p in read] == [p.vertices.shape for p in pieces]


def _connected() -> int:
    import pybullet

    return sum(pybullet.isConnected(client) for client in range(1024))  # pybullet's most clients


def test_a_simulation_goes_with_its_robot():
    """An environment a cache lets go, or a robot whose set-up fails, must not leave its simulation connected:
    each one holds the convex pieces of the robot, and a test process builds dozens."""
    import gc

    from redsdf.envs.bullet import BulletRobot
    from redsdf.errors import InputError

    before = _connected()
    env = WholeBodyEnv(WholeBodyTaskConfig(drive="velocity"))
    assert _connected() == before + 1
    body = env.body
    del env
    gc.collect()
    assert _connected() == before
    with pytest.raises(InputError, match="not_a_joint"):
        BulletRobot(body, ("not_a_joint",))
    gc.collect()
    assert _connected() == before
