"""The shared workspace: the box field, moving obstacles in the controller, the person in pybullet, episodes
and the hri command."""

import json

import numpy as np
import pytest
import torch

from redsdf.control.apf import Controller, Obstacle, RepulsionConfig
from redsdf.model.primitives import BoxField
from redsdf.motion import PickPlaceConfig, PickPlaceGenerator, write_clip
from conftest import assert_close


@pytest.fixture(scope="module")
def clip_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clips")
    return write_clip(PickPlaceGenerator(PickPlaceConfig(duration_s=3.0)).clip(0), folder / "walk.npz")


def test_box_field_is_exact():
    box = BoxField([0.5, 0.0, 0.2], [0.3, 0.2, 0.1])
    x = np.array([[1.0, 0.0, 0.2], [0.5, 0.0, 0.2], [0.5, 0.15, 0.2], [1.0, 0.5, 0.2], [0.5, 0.0, -0.1]])
    distance, gradient = box.distance(x)
    assert_close(distance, [0.2, -0.1, -0.05, np.hypot(0.2, 0.3), 0.2], 1e-6, "distance")
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.5, 1.5, size=(200, 3))
    d, g = box.distance(points)
    step = 1e-3
    for axis in range(3):
        shift = np.zeros(3)
        shift[axis] = step
        numeric = (box.distance(points + shift)[0] - box.distance(points - shift)[0]) / (2 * step)
        smooth = np.abs(numeric - g[:, axis]) < 0.05  # away from the box's medial planes
        assert smooth.mean() > 0.95
    assert_close(np.linalg.norm(g, axis=1), np.ones(len(g)), 1e-5, "unit gradient")



def test_moving_obstacle_is_posed_and_must_be_observed():
    from redsdf.control.poi import PointsOfInterest

    class Kinematics:  # one point at the origin of a 1-dof robot that moves it along x
        joint_names = ("slide",)

        def __call__(self, q):
            position = torch.tensor([[float(q[0]), 0.0, 0.0]], dtype=torch.float64)
            jacobian = torch.tensor([[[1.0], [0.0], [0.0]]], dtype=torch.float64)
            return {"hand": (position, jacobian), "arm": (position, jacobian)}

    person = BoxField([0.0, 0.0, 0.0], [0.1, 0.1, 0.1], "person")
    obstacle = Obstacle("person", person, "arm", repulsion=RepulsionConfig(kappa=0.5, v_bar=1.0), moving=True)
    controller = Controller(Kinematics(), {"h": "hand"}, [obstacle], np.array([-5.0]), np.array([5.0]),
                            np.array([10.0]), dt=0.01)
    pose = np.eye(4)
    pose[:3, 3] = [0.3, 0.0, 0.0]  # the person's box centred 0.3 m ahead: the point is 0.2 m from its face
    step = controller.step(np.zeros(1), {"h": np.zeros(3)}, observed={"person": (np.zeros(0), pose)})
    assert not step.reason
    assert step.min_distance == pytest.approx(0.2, abs=1e-6)
    assert step.qdot[0] < 0  # pushed away, towards -x
    turned = pose.copy()
    turned[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # a turned cube is the same cube: the same distance
    assert controller.step(np.zeros(1), {"h": np.zeros(3)}, observed={"person": (np.zeros(0), turned)}
                           ).min_distance == pytest.approx(0.2, abs=1e-6)
    blind = controller.step(np.zeros(1), {"h": np.zeros(3)})
    assert "not observed" in blind.reason and not blind.qdot.any()


def test_person_in_pybullet_follows_the_clip(clip_file):
    """Every link of the simulated person sits where the clip's kinematics put it."""
    from redsdf.envs.hri import SharedWorkspaceEnv
    from redsdf.motion import read_clip

    env = SharedWorkspaceEnv()
    try:
        clip = read_clip(clip_file)
        env.reset(0, clip)
        for _ in range(40):
            env.step(np.zeros(8))
        frame = clip.frame_at(env.time_s)
        expected = clip.root[frame].astype(np.float64) @ env.human_body.link_poses(clip.q[frame].astype(np.float64))[0]
        for k, link in enumerate(env.human_body.link_names):
            assert_close(env.human.link_frame(link), expected[k], 1e-5, link)
    finally:
        env.close()


def test_episodes_run_and_record(clip_file):
    """A few seconds of each kind of method: records with the table's metrics, the same clip and targets."""
    from redsdf.envs.hri import SharedWorkspaceConfig
    from redsdf.experiments.hri import HriExperimentConfig, _setup, format_table, run_episode, summarise

    config = HriExperimentConfig(episodes=1, methods=("none", "hands-task", "redsdf-cautious"),
                                 task=SharedWorkspaceConfig(episode_s=2.0))
    setup = _setup(config, {"files": [str(clip_file)]})
    records = [run_episode(setup, method, 0, trace=(method == "none")) for method in config.methods]
    for record in records:
        assert record["steps"] == 120 or record["collision"]
        assert 0 <= record["targets_reached"] <= 9 and record["clip"] == "walk"
        assert record["faults"] == 0, record["first_fault"]
        assert record["step_ms"] > record["distance_ms"] > 0
    assert len(records[0]["trace"]["hand_error_m"]) == records[0]["steps"]
    assert records[0]["trace"]["hand_error_m"][-1] < records[0]["trace"]["hand_error_m"][0]  # it reaches
    table = format_table(summarise(records))
    assert "# targets (of 9)" in table and "redsdf-cautious" in table


def test_hri_command_end_to_end(tmp_path, capsys, clip_file):
    from redsdf.cli import main

    out = tmp_path / "hri"
    code = main(["hri", "--episodes", "1", "--methods", "none,redsdf-task", "--episode-seconds", "0.5",
                 "--clips", str(clip_file.parent), "--out", str(out), "--workers", "1", "--quiet"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "# collisions" in printed and "redsdf-task" in printed
    for name in ("episodes.jsonl", "episodes.csv", "table.md", "summary.json", "targets.png", "scene_level_set.png",
                 "episode_strip.png"):
        assert (out / name).is_file(), name
    assert main(["hri", "--episodes", "1", "--methods", "bogus", "--out", str(tmp_path / "bad")]) == 2
    assert main(["hri", "--episodes", "1", "--clips", str(tmp_path / "nothing"), "--out", str(tmp_path / "b")]) == 2
