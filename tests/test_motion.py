"""Human motion: the clip format, the pick-and-place generator, AMASS clips, and data from clip poses."""

import numpy as np
import pytest
import trimesh

from redsdf.errors import InputError
from redsdf.geometry.articulated import load_articulated
from redsdf.motion import Clip, PickPlaceConfig, PickPlaceGenerator, clip_poses, pose_limits, read_clip, write_clip
from redsdf.motion.amass import amass_clip
from conftest import assert_close


@pytest.fixture(scope="module")
def human():
    return load_articulated("human")


@pytest.fixture(scope="module")
def short_clip(human):
    config = PickPlaceConfig(duration_s=6.0)
    return config, PickPlaceGenerator(config, human).clip(3)


def test_clip_round_trip(tmp_path, short_clip):
    _, clip = short_clip
    path = write_clip(clip, tmp_path / "one.npz")
    back = read_clip(path)
    assert back.joint_names == clip.joint_names and back.fps == clip.fps and back.body == "human"
    assert np.array_equal(back.q, clip.q) and np.array_equal(back.root, clip.root)
    assert back.frame_at(0.0) == 0 and back.frame_at(1.0 / clip.fps + 1e-6) == 1
    assert back.frame_at(clip.duration + 0.5 / clip.fps) == 0  # loops
    assert back.frame_at(clip.duration + 1.0, loop=False) == clip.frames - 1


def test_bad_clips_are_refused(tmp_path, short_clip):
    _, clip = short_clip
    with pytest.raises(InputError, match="not found"):
        read_clip(tmp_path / "missing.npz")
    truncated = tmp_path / "cut.npz"
    truncated.write_bytes(write_clip(clip, tmp_path / "whole.npz").read_bytes()[:200])
    with pytest.raises(InputError, match="cannot read clip"):
        read_clip(truncated)
    np.savez(tmp_path / "other.npz", q=np.zeros((3, 2)))
    with pytest.raises(InputError, match="not a redsdf clip"):
        read_clip(tmp_path / "other.npz")
    with pytest.raises(InputError, match=r"\(frames, 2\)"):
        Clip(30.0, ("a", "b"), np.zeros((4, 3)), np.tile(np.eye(4), (4, 1, 1)))
    with pytest.raises(InputError, match="missing"):
        clip.for_body(clip.joint_names[:-1] + ("elsewhere",))


def test_generated_motion_is_human(human, short_clip):
    """Within the joint limits, at human joint speeds and accelerations, free of self-collision on every frame,
    and the same for the same seed."""
    config, clip = short_clip
    assert clip.frames == int(np.ceil(config.duration_s * config.fps))
    human.check_q(clip.q)  # raises if a frame is outside the limits
    speed = np.diff(clip.q.astype(np.float64), axis=0) * clip.fps
    acceleration = np.diff(speed, axis=0) * clip.fps
    assert np.abs(speed).max() <= config.max_speed * 1.01
    assert np.abs(acceleration).max() <= config.max_acceleration * 1.05
    assert np.abs(speed).max() > 0.3  # it does move
    colliding = [k for k, q in enumerate(clip.q) if human.in_collision(q.astype(np.float64))]
    assert not colliding, f"self-collision at frames {colliding[:5]}"
    again = PickPlaceGenerator(config, human).clip(3)
    assert np.array_equal(again.q, clip.q)


def test_generated_motion_reaches_the_table(human, short_clip):
    """The hands go to objects on the table top and the person stands across it, facing the robot."""
    config, clip = short_clip
    generator = PickPlaceGenerator(config, human)
    root = clip.root[0].astype(np.float64)
    assert root[0, 3] > config.table_centre[0] + config.table_half_extents[0]
    assert root[0, 0] < -0.9  # facing -x
    hands = np.array([[generator._hand(q.astype(np.float64), side, root) for side in ("left", "right")]
                      for q in clip.q])
    lowest = hands[..., 2].min()
    far_edge = config.table_centre[0] + config.table_half_extents[0]
    on_table = hands[..., 0] < far_edge - 0.05
    assert on_table.any() and config.table_top < lowest + 0.2
    assert hands[on_table][:, 2].min() > config.table_top  # above the top where over the table


def test_amass_root_matches_smpl(rng=np.random.default_rng(0)):
    """root @ (Rx v) equals SMPL's R (v - j0) + j0 + trans for canonical points v."""
    rotvec, trans, pelvis = rng.normal(size=3), rng.normal(size=3), np.array([0.0, -0.2, 0.02])
    poses = np.zeros((2, 156))
    poses[1, :3] = rotvec
    poses[:, 3:72] = rng.normal(scale=0.1, size=(2, 69))
    clip = amass_clip(poses, np.stack([np.zeros(3), trans]), 120.0, pelvis, [f"j{k}" for k in range(69)], every=1)
    assert clip.body == "smpl" and clip.q.shape == (2, 69)
    assert_close(clip.q, poses[:, 3:72], 1e-6, "body pose")
    v = rng.normal(size=(5, 3))
    turn = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])[:3, :3]
    rotation = trimesh.transformations.rotation_matrix(np.linalg.norm(rotvec), rotvec)[:3, :3]
    expected = (v - pelvis) @ rotation.T + pelvis + trans
    z_up = v @ turn.T
    got = z_up @ clip.root[1, :3, :3].T.astype(np.float64) + clip.root[1, :3, 3]
    assert_close(got, expected, 1e-5, "posed points")
    assert amass_clip(poses, np.zeros((2, 3)), 120.0, pelvis, [f"j{k}" for k in range(69)], every=2).fps == 60.0


def test_pose_limits_narrow_the_body(short_clip):
    _, clip = short_clip
    poses = clip_poses([clip], 20, seed=0)
    assert poses.shape == (20, 36)
    limits = pose_limits(poses, clip.joint_names, margin=0.05)
    body = load_articulated("human", limits=limits)
    k = body.joint_names.index("right_shoulder_Z")
    assert body.limits[k, 1] <= poses[:, k].max() + 0.05 + 1e-4
    body.check_q(poses)
    outside = poses[0].copy()
    outside[k] = body.limits[k, 1] + 0.1
    with pytest.raises(InputError, match=f"{body.limits[k, 1]:.4g}"):
        body.check_q(outside)
    with pytest.raises(InputError, match="does not move"):
        load_articulated("human", limits=(("no_such_joint", 0.0, 1.0),))


def test_data_from_clip_poses(tmp_path, short_clip):
    """The data's configurations are the given poses, in order, and their file is part of the identity."""
    from redsdf.data.generate import ArticulatedDataConfig, build_articulated

    _, clip = short_clip
    poses = clip_poses([clip], 3, seed=1)
    np.save(tmp_path / "poses.npy", poses)
    body = load_articulated("human", limits=pose_limits(poses, clip.joint_names))
    config = ArticulatedDataConfig(configs=3, surface_points=200, configs_per_shard=2, poses=str(tmp_path / "poses.npy"))
    dataset = build_articulated(body, tmp_path / "data", config, workers=1, progress=False)
    assert_close(dataset.configs, poses, 1e-12, "configurations")
    assert dataset.meta["info"]["poses_sha256"]
