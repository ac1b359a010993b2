"""The articulated-body commands end to end on tiny budgets: a robot the project was never tuned on goes through
data, training, held-out evaluation and pictures with no code change; the human; and the errors a user can cause."""

from __future__ import annotations

import json
from pathlib import Path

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
    held_out = json.loads((tmp_path / "t.json").read_text())["configurations"]
    # Four configurations split 0.8 / 0.1 / 0.1 by whole configurations: one for validation, one for test.
    assert held_out["count"] == 1
    configs = Dataset(ur5_model / "data").configs
    assert np.any(np.all(np.isclose(configs, held_out["worst_q"], rtol=0, atol=1e-12), axis=1)), (
        f"the evaluated configuration {held_out['worst_q']} is not one of the data's {configs.tolist()}")
    code, out, _ = run(capsys, "plot", ur5_model, "--out", tmp_path / "pictures", "--resolution", "24",
                       "--mesh-resolution", "24", "--q", "0.3", "-1.0", "1.2", "0", "0.5", "0")
    assert code == 0 and (tmp_path / "pictures" / "zero_level.png").exists()


def _urdf_visual_vertices_at_zero(urdf: Path, package_root: Path) -> np.ndarray:
    """(V, 3) metres: every visual mesh's vertices of a URDF with all joints at 0, in its base frame, by walking the
    joint origins from the XML here (URDF: rpy is fixed-axis roll, pitch, yaw; the mesh scale applies first)."""
    import xml.etree.ElementTree as ET

    import trimesh

    def origin(element) -> np.ndarray:
        found = element.find("origin")
        xyz = [float(v) for v in found.get("xyz", "0 0 0").split()] if found is not None else [0.0] * 3
        rpy = [float(v) for v in found.get("rpy", "0 0 0").split()] if found is not None else [0.0] * 3
        transform = trimesh.transformations.euler_matrix(*rpy, "sxyz")
        transform[:3, 3] = xyz
        return transform

    robot = ET.parse(urdf).getroot()
    joint_to = {j.find("child").get("link"): j for j in robot.findall("joint")}

    def link_pose(link: str) -> np.ndarray:
        joint = joint_to.get(link)
        return np.eye(4) if joint is None else link_pose(joint.find("parent").get("link")) @ origin(joint)

    vertices = []
    for link in robot.findall("link"):
        for visual in link.findall("visual"):
            mesh_element = visual.find("geometry/mesh")
            path = mesh_element.get("filename").replace("package://example-robot-data", str(package_root))
            mesh = trimesh.load(path, force="mesh")
            mesh.apply_scale([float(v) for v in mesh_element.get("scale", "1 1 1").split()])
            vertices.append(trimesh.transform_points(mesh.vertices, link_pose(link.get("name")) @ origin(visual)))
    return np.concatenate(vertices)


def test_data_human_conditions_on_its_36_joints(tmp_path, capsys):
    from redsdf.geometry.articulated import body_from_spec
    from redsdf.geometry.bodies import example_robot_data_root

    code, out, _ = run(capsys, "data", "human", "--out", tmp_path / "human", *TINY_DATA, "--configs", "1",
                       "--points", "1000")
    assert code == 0, out
    dataset = Dataset(tmp_path / "human")
    assert len(dataset.joint_names) == 36 and dataset.configs.shape == (1, 36)
    assert dataset.meta["info"]["config"]["downsample"] == 0.1  # the authors' human settings
    # The URDF is built y-up, 1.79 m tall along its y; the data's body, turned z-up, stands 1.79 m along z.
    root = example_robot_data_root()
    urdf = _urdf_visual_vertices_at_zero(root / "robots" / "human_description" / "robots" / "human.urdf", root)
    expected = urdf.max(axis=0) - urdf.min(axis=0)  # (3,) x, y (up), z extents
    assert expected[1] == pytest.approx(1.787, abs=5e-4), "the URDF's height"
    body = body_from_spec(dataset.body["spec"])
    assert not body.default_q.any(), "the reference configuration is the zero pose"
    lower, upper = body.posed(body.default_q).bounds
    assert upper - lower == pytest.approx(expected[[0, 2, 1]], abs=1e-6), "z-up: height along z, depth along y"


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
