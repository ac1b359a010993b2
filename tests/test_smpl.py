"""SMPL bodies through smplx, tested on a synthetic model file in SMPL's format (the real files are licence-gated):
24 boxes, each skinned rigidly to one joint of SMPL's kinematic tree."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import trimesh

from conftest import assert_close
from redsdf.errors import InputError
from test_cli import assert_one_line_error, run

smplx = pytest.importorskip("smplx", reason="SMPL support is optional: pip install smplx")

# SMPL's kinematic tree (parent of each of its 24 joints), and where the joints sit in its rest pose, y-up.
PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
VERTICES = 6890  # smplx picks extra joints at fixed vertex indices of the real mesh, so keep its vertex count


def _synthetic_smpl(path):
    rng = np.random.default_rng(0)
    joints = np.zeros((24, 3))
    for k in range(1, 24):
        joints[k] = joints[PARENTS[k]] + rng.uniform(-0.25, 0.25, size=3) * [1, 1, 0.3]
    boxes = [trimesh.creation.box(extents=(0.06, 0.06, 0.06)).apply_translation(j) for j in joints]
    vertices = np.concatenate([b.vertices for b in boxes])
    faces = np.concatenate([b.faces + 8 * k for k, b in enumerate(boxes)])
    owner = np.repeat(np.arange(24), 8)
    padding = np.arange(VERTICES - len(vertices)) % len(vertices)  # unreferenced copies of real vertices
    vertices, owner = np.concatenate([vertices, vertices[padding]]), np.concatenate([owner, owner[padding]])
    weights = np.eye(24)[owner]
    regressor = np.zeros((24, VERTICES))
    for k in range(24):
        regressor[k, np.flatnonzero(owner[:192] == k)] = 1 / 8
    model = {"v_template": vertices, "f": faces.astype(np.uint32), "weights": weights, "J_regressor": regressor,
             "kintree_table": np.array([[2**32 - 1] + PARENTS[1:], list(range(24))], dtype=np.int64),
             "shapedirs": np.zeros((VERTICES, 3, 10)), "posedirs": np.zeros((VERTICES, 3, 207))}
    (path / "smpl").mkdir()
    with open(path / "smpl" / "SMPL_NEUTRAL.pkl", "wb") as f:
        pickle.dump(model, f)
    return path


@pytest.fixture(scope="module")
def smpl_dir(tmp_path_factory):
    return _synthetic_smpl(tmp_path_factory.mktemp("smpl"))


def test_smpl_body_poses_its_mesh_and_gives_exact_distance(smpl_dir):
    from redsdf.geometry.smpl import SmplBody, SmplSpec

    body = SmplBody(SmplSpec(str(smpl_dir)))
    assert body.dof == 69 and body.joint_names[:3] == ("left_hip_x", "left_hip_y", "left_hip_z")
    rest, bent = body.vertices(body.default_q), body.vertices(np.r_[np.zeros(9), 0.4, 0, 0, np.zeros(57)])
    assert_close(rest[:8].mean(axis=0), [0, 0, 0], 1e-6, "the pelvis box stays at the origin")
    moved = np.abs(bent - rest).max(axis=1) > 1e-4
    assert moved[8 * 4:8 * 5].all() and not moved[:8].any()  # the left knee's box moves, the pelvis does not
    # The distance from a point above the pelvis box (z-up now) is known in closed form.
    d, _ = body.exact(np.array([[0.0, 0.0, 0.5]]), body.default_q)
    assert 0 < d[0] <= 0.5 - 0.03 + 1e-6
    with pytest.raises(InputError, match="left_knee_x"):
        body.check_q(np.r_[np.zeros(9), 2.0, np.zeros(59)])


def test_data_human_with_smpl_files(smpl_dir, tmp_path, capsys):
    from redsdf.data.dataset import Dataset

    code, out, err = run(capsys, "data", "human", "--smpl", smpl_dir, "--out", tmp_path / "data", "--configs", "2",
                         "--configs-per-shard", "1", "--points", "1000", "--workers", "1")
    assert code == 0, err
    dataset = Dataset(tmp_path / "data")
    assert dataset.configs.shape == (2, 69) and dataset.body["kind"] == "smpl"


def test_amass_clips_feed_the_smpl_body(smpl_dir, tmp_path, capsys):
    """An AMASS-style file becomes a clip of the SMPL body, and its frames become the data's poses."""
    from redsdf.data.dataset import Dataset
    from redsdf.motion import read_clip

    rng = np.random.default_rng(1)
    (tmp_path / "amass").mkdir()
    poses = np.zeros((12, 156))
    poses[:, 3:72] = rng.uniform(-0.3, 0.3, size=(12, 69))
    np.savez(tmp_path / "amass" / "walk.npz", poses=poses, trans=np.zeros((12, 3)), mocap_framerate=120.0)
    code, out, err = run(capsys, "clips", "--amass", tmp_path / "amass", "--smpl", smpl_dir, "--every", "2",
                         "--out", tmp_path / "clips")
    assert code == 0, err
    clip = read_clip(tmp_path / "clips" / "walk.npz")
    assert clip.body == "smpl" and clip.fps == 60.0 and clip.q.shape == (6, 69)
    code, out, err = run(capsys, "data", "human", "--smpl", smpl_dir, "--clips", tmp_path / "clips", "--out",
                         tmp_path / "data", "--configs", "3", "--configs-per-shard", "2", "--points", "500",
                         "--workers", "1")
    assert code == 0, err
    dataset = Dataset(tmp_path / "data")
    assert dataset.body["kind"] == "smpl"
    assert np.isin(dataset.configs.astype(np.float32), clip.q).all(axis=1).all()
    assert dataset.body["spec"]["pose_range"] == pytest.approx(np.abs(dataset.configs).max() + 0.1, abs=1e-5)


def test_missing_smpl_files_say_where_to_get_them(tmp_path, capsys):
    code, _, err = run(capsys, "data", "human", "--smpl", tmp_path, "--out", tmp_path / "data", "--configs", "2")
    assert_one_line_error(code, err, "SMPL_NEUTRAL.pkl", "licence")
