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


def _rest_joints() -> np.ndarray:
    """(24, 3) metres: the joints ``_synthetic_smpl`` places, y-up (the same draws from the same seed)."""
    rng = np.random.default_rng(0)
    joints = np.zeros((24, 3))
    for k in range(1, 24):
        joints[k] = joints[PARENTS[k]] + rng.uniform(-0.25, 0.25, size=3) * [1, 1, 0.3]
    return joints


def _z_up(v: np.ndarray) -> np.ndarray:
    """SMPL's y-up frame turned z-up by +90 degrees about x: (x, y, z) -> (x, -z, y)."""
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)


def _descendants(joint: int) -> list[int]:
    """The joint and every joint below it in SMPL's tree."""
    below = [joint]
    for k in range(joint + 1, 24):
        if PARENTS[k] in below:
            below.append(k)
    return below


def test_smpl_body_poses_its_mesh_and_gives_exact_distance(smpl_dir):
    """Each box is skinned rigidly to the joint at its centre, no shape or pose correctives: at rest the mesh is
    the template turned z-up, bending a joint turns its box and those below it rigidly about the joint, and the
    distance outside every box is the nearest cube's."""
    from redsdf.geometry.smpl import SmplBody, SmplSpec

    body = SmplBody(SmplSpec(str(smpl_dir)))
    assert body.dof == 69 and body.joint_names[:3] == ("left_hip_x", "left_hip_y", "left_hip_z")
    joints = _rest_joints()
    cube = trimesh.creation.box(extents=(0.06, 0.06, 0.06)).vertices  # (8, 3), the order _synthetic_smpl used
    rest_y_up = (joints[:, None] + cube[None]).reshape(-1, 3)  # (192, 3)
    assert_close(body.vertices(body.default_q)[:192], _z_up(rest_y_up), 1e-6, "rest pose")
    knee = 4  # SMPL's left knee; body_pose[9:12] is its axis-angle, in the pelvis' (= world) frame at rest
    angle = 0.4
    turn = trimesh.transformations.rotation_matrix(angle, [1, 0, 0])[:3, :3]
    bent_y_up = rest_y_up.reshape(24, 8, 3).copy()
    moving = _descendants(knee)
    assert moving == [4, 7, 10], "knee, ankle, foot"
    bent_y_up[moving] = (bent_y_up[moving] - joints[knee]) @ turn.T + joints[knee]
    bent = body.vertices(np.r_[np.zeros(9), angle, 0, 0, np.zeros(57)])[:192]
    assert_close(bent, _z_up(bent_y_up.reshape(-1, 3)), 1e-5, "knee bent 0.4 rad about x (float32 skinning)")
    # Outside every cube the distance to the union is the nearest cube's: |max(|x - c| - 0.03, 0)|.
    x = np.array([[0.0, 0.0, 0.5], [0.3, -0.2, 0.1], [-0.4, 0.1, -0.3]])
    centres = _z_up(joints)
    gap = np.maximum(np.abs(x[:, None] - centres[None]) - 0.03, 0.0)  # (3, 24, 3)
    assert (gap.max(axis=2) > 0).all(), "the points lie outside every cube"
    expected = np.linalg.norm(gap, axis=2).min(axis=1)
    d, _ = body.exact(x, body.default_q)
    assert_close(d, expected, 1e-6, "distance to the nearest cube")
    with pytest.raises(InputError, match="left_knee_x"):
        body.check_q(np.r_[np.zeros(9), 2.0, np.zeros(59)])


def _posed_cubes(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres (24, 3) metres and rotations (24, 3, 3) of the synthetic model's cubes in body pose q (69,), z-up:
    SMPL's rigid skinning down its tree, each joint turned by its axis-angle in its parent's frame."""
    joints = _rest_joints()
    rotations, centres = [np.eye(3)], [joints[0]]
    for k in range(1, 24):
        axis_angle = q[3 * (k - 1):3 * k]
        angle = np.linalg.norm(axis_angle)
        local = (trimesh.transformations.rotation_matrix(angle, axis_angle / angle)[:3, :3] if angle > 0
                 else np.eye(3))
        parent = PARENTS[k]
        centres.append(centres[parent] + rotations[parent] @ (joints[k] - joints[parent]))
        rotations.append(rotations[parent] @ local)
    z_up = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])[:3, :3]
    return np.array(centres) @ z_up.T, z_up @ np.array(rotations)


def test_data_human_with_smpl_files(smpl_dir, tmp_path, capsys):
    """Every surface point of the data lies on a face of one of the 24 cubes, posed by hand at its configuration."""
    from redsdf.data.dataset import Dataset

    code, out, err = run(capsys, "data", "human", "--smpl", smpl_dir, "--out", tmp_path / "data", "--configs", "2",
                         "--configs-per-shard", "1", "--points", "1000", "--workers", "1")
    assert code == 0, err
    dataset = Dataset(tmp_path / "data")
    assert dataset.configs.shape == (2, 69) and dataset.body["kind"] == "smpl"
    distance, config = dataset.column("distance"), dataset.column("config")
    x = dataset.column("x").astype(np.float64)
    surface = distance == 0
    for c, q in enumerate(dataset.configs):
        mine = x[surface & (config == c)]
        assert len(mine) >= 20, f"configuration {c}: {len(mine)} surface points"
        centres, rotations = _posed_cubes(q)
        local = np.einsum("kji,nkj->nki", rotations, mine[:, None] - centres[None])  # (N, 24, 3) in each cube
        off_faces = np.abs(np.abs(local).max(axis=2) - 0.03).min(axis=1)  # 0 on a face of the nearest cube
        assert off_faces.max() < 2e-5, f"configuration {c}: a point {off_faces.max():.2g} m off every cube"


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
