"""The articulated-body commands end to end on tiny budgets: a robot the project was never tuned on goes through
data, training, held-out evaluation and pictures with no code change; the human; and the errors a user can cause."""

from __future__ import annotations

import json

import numpy as np
import pytest

import redsdf
from redsdf.data.dataset import Dataset
from redsdf.errors import InputError
from test_cli import assert_one_line_error, run

TINY_DATA = ["--configs", "3", "--configs-per-shard", "1", "--points", "1500", "--workers", "1"]


@pytest.fixture(scope="module")
def ur5_model(tmp_path_factory):
    """UR5 (example-robot-data's ur5_robot.urdf, Collada meshes) through ``fit urdf`` at the tiny budget."""
    from redsdf.cli import main

    out = tmp_path_factory.mktemp("ur5") / "model"
    assert main(["fit", "urdf", "ur5_robot", "--out", str(out), "--budget", "tiny", "--quiet", "--workers", "1"]) == 0
    return out


def test_fit_urdf_runs_a_new_robot_end_to_end(ur5_model):
    model = redsdf.load(ur5_model)
    assert model.joint_names == ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                                 "wrist_2_joint", "wrist_3_joint")
    report = json.loads((ur5_model / "eval.json").read_text())
    assert report["configurations"]["count"] == 2 and report["near"]["points"] > 0
    assert (ur5_model / "pictures" / "slice_z.png").stat().st_size > 0
    assert Dataset(ur5_model / "data").configs.shape == (4, 6)


def test_eval_and_plot_take_held_out_configurations(ur5_model, tmp_path, capsys):
    code, out, _ = run(capsys, "eval", ur5_model, "--configs", "2", "--points", "600", "--json", tmp_path / "e.json")
    assert code == 0 and "Over 2 configurations" in out
    code, _, _ = run(capsys, "eval", ur5_model, "--test-split", "--points", "600", "--json", tmp_path / "t.json")
    assert code == 0
    test_configs = json.loads((tmp_path / "t.json").read_text())["configurations"]["count"]
    assert test_configs >= 1  # one configuration of four held out by the 0.8 / 0.1 / 0.1 split
    code, out, _ = run(capsys, "plot", ur5_model, "--out", tmp_path / "pictures", "--resolution", "24",
                       "--mesh-resolution", "24", "--q", "0.3", "-1.0", "1.2", "0", "0.5", "0")
    assert code == 0 and (tmp_path / "pictures" / "zero_level.png").exists()


def test_data_human_conditions_on_its_36_joints(tmp_path, capsys):
    code, out, _ = run(capsys, "data", "human", "--out", tmp_path / "human", *TINY_DATA)
    assert code == 0, out
    dataset = Dataset(tmp_path / "human")
    assert len(dataset.joint_names) == 36 and dataset.configs.shape == (3, 36)
    assert dataset.meta["info"]["config"]["downsample"] == 0.1  # the authors' human settings
    # z-up: the human stands along z, 1.79 m tall.
    body = dataset.body
    assert body["spec"]["up"] == "y"


def test_bad_input_gives_one_line_errors(tmp_path, capsys, two_link_urdf):
    broken = tmp_path / "broken.urdf"
    broken.write_text("this is not xml")
    code, _, err = run(capsys, "data", "urdf", broken, "--out", tmp_path / "a", *TINY_DATA)
    assert_one_line_error(code, err, "cannot parse URDF")
    code, _, err = run(capsys, "data", "urdf", "tiago", "--exclude", "arm_middle_1_link", "--out", tmp_path / "b",
                       *TINY_DATA)
    assert_one_line_error(code, err, "arm_middle_1_link")
    missing = tmp_path / "missing.urdf"
    missing.write_text(two_link_urdf.read_text().replace('<box size="0.5 0.1 0.1"/>', '<mesh filename="gone.stl"/>'))
    code, _, err = run(capsys, "data", "urdf", missing, "--out", tmp_path / "c", *TINY_DATA)
    assert_one_line_error(code, err, "gone.stl", "upper")
    code, _, err = run(capsys, "data", "urdf", "no_such_robot", "--out", tmp_path / "d", *TINY_DATA)
    assert_one_line_error(code, err, "no_such_robot")
    code, _, err = run(capsys, "fit", "urdf", "--out", tmp_path / "e")
    assert_one_line_error(code, err, "fit urdf needs")


def test_learned_field_names_the_joint_outside_its_limits(ur5_model):
    model = redsdf.load(ur5_model)
    x = np.zeros((4, 3))
    q = np.zeros(6)
    q[2] = 7.0
    with pytest.raises(InputError, match="elbow_joint"):
        model.distance(x, q)
    with pytest.raises(InputError, match="another body"):
        model.distance(x, np.zeros(8))  # the q of a TIAGo self-collision model


def test_human_over_clip_poses_end_to_end(tmp_path, capsys):
    """Clips, data from their frames (the body narrowed to their range), a tiny training, and the model evaluated
    on poses of other clips; a pose outside the range is refused with the joint named."""
    code, _, err = run(capsys, "clips", "--count", "1", "--seconds", "3", "--out", tmp_path / "train-clips",
                       "--workers", "1", "--quiet")
    assert code == 0, err
    code, _, err = run(capsys, "clips", "--count", "1", "--seed", "2000000", "--seconds", "3", "--out",
                       tmp_path / "held-out", "--workers", "1", "--quiet")
    assert code == 0, err
    code, out, err = run(capsys, "data", "human", "--clips", tmp_path / "train-clips", "--out", tmp_path / "data",
                         "--pose-margin", "1.5", *TINY_DATA)
    assert code == 0, err
    dataset = Dataset(tmp_path / "data")
    limits = dict(zip(dataset.joint_names, dataset.body["joint_limits"]))
    assert limits["left_knee_Z"] == pytest.approx([0.0, 1.5])  # the legs stand still: 0 + the margin (URDF: 3.14)
    assert dataset.meta["info"]["poses_sha256"]
    code, _, err = run(capsys, "train", tmp_path / "data", "--out", tmp_path / "model", "--epochs", "1",
                       "--steps-per-epoch", "5", "--batch-size", "256", "--quiet")
    assert code == 0, err
    code, out, err = run(capsys, "eval", tmp_path / "model", "--clips", tmp_path / "held-out", "--configs", "2",
                         "--points", "600", "--no-chamfer", "--json", tmp_path / "e.json")
    assert code == 0, err  # another person's poses, within the training clip's range widened by 1.5 rad
    assert json.loads((tmp_path / "e.json").read_text())["configurations"]["count"] == 2
    model = redsdf.load(tmp_path / "model")
    outside = model.joint_limits[:, 1].copy()
    outside[0] += 0.5
    with pytest.raises(InputError, match=model.joint_names[0]):
        model.distance(np.zeros((1, 3)), outside)
