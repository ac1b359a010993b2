"""Human motion: the clip format, the pick-and-place generator, AMASS clips, and data from clip poses."""

import numpy as np
import pytest
import trimesh

from redsdf.errors import InputError
from redsdf.geometry.articulated import load_articulated
from redsdf.motion import (Clip, PickPlaceConfig, PickPlaceGenerator, clip_poses, pose_limits, read_clip, resampled,
                           write_clip)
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
    assert back.height_m is None, "the default human's clip records no height"
    sized = read_clip(write_clip(Clip(clip.fps, clip.joint_names, clip.q, clip.root, height_m=1.6), tmp_path / "s.npz"))
    assert sized.height_m == 1.6
    assert np.array_equal(back.q, clip.q) and np.array_equal(back.root, clip.root)
    assert back.frame_at(0.0) == 0 and back.frame_at(1.0 / clip.fps + 1e-6) == 1
    assert back.frame_at(clip.duration + 0.5 / clip.fps) == 0  # loops
    assert back.frame_at(clip.duration + 1.0, loop=False) == clip.frames - 1


def test_a_resampled_clip_interpolates_between_its_frames():
    """A 30 fps clip of a joint moving 0.03 rad a frame and a root turning 0.1 rad a frame about z while moving
    1 cm a frame in x, played at 60 fps: halfway values between frames, the same duration, the last frame held."""
    from scipy.spatial.transform import Rotation

    frames = 10
    root = np.repeat(np.eye(4)[None], frames, axis=0)
    root[:, :3, :3] = Rotation.from_euler("z", 0.1 * np.arange(frames)[:, None]).as_matrix()
    root[:, 0, 3] = 0.01 * np.arange(frames)
    clip = Clip(30.0, ("a", "b"), np.stack([0.03 * np.arange(frames), np.full(frames, 0.5)], axis=1), root)
    fine = resampled(clip, 60.0)
    assert fine.fps == 60.0 and fine.frames == 2 * frames and fine.duration == clip.duration
    k = np.arange(2 * frames - 1)  # the last frame (past the clip's last time) holds it
    assert_close(fine.q[:-1, 0], 0.015 * k, 1e-6, "the joint halfway between frames")
    assert_close(fine.q[:, 1], np.full(2 * frames, 0.5), 1e-7, "a joint at rest stays")
    assert_close(fine.root[:-1, 0, 3], 0.005 * k, 1e-6, "the root's position")
    turned = Rotation.from_matrix(fine.root[:-1, :3, :3].astype(np.float64)).as_euler("xyz")
    assert_close(turned[:, 2], 0.05 * k, 1e-5, "the root's orientation, spherically")
    assert_close(fine.q[-1], clip.q[-1], 0, "past the last frame's time the last frame is held")
    assert_close(resampled(clip, 30.0).q, clip.q, 1e-7, "at its own rate the clip is unchanged")
    with pytest.raises(InputError, match="positive frame rate"):
        resampled(clip, 0.0)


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


@pytest.fixture(scope="module")
def fast_clip(human):
    from redsdf.motion.pick_place import fast_motion

    config = fast_motion(duration_s=8.0)
    return config, PickPlaceGenerator(config, human).clip(5)  # a seed with a side step and a swing in 8 s


def _hand_speeds(human, clip) -> np.ndarray:
    """(frames - 1,) m/s: the faster hand's grasp point between frames."""
    from redsdf.motion.pick_place import GRASP_POINT

    links = clip.root.astype(np.float64)[:, None] @ human.link_poses(clip.q.astype(np.float64))
    speeds = [np.linalg.norm(np.diff((links[:, human.link_names.index(f"{side}_hand")] @ np.append(GRASP_POINT, 1))
                                     [:, :3], axis=0), axis=1) * clip.fps for side in ("left", "right")]
    return np.max(speeds, axis=0)


def test_fast_motion_swings_steps_and_stays_human(human, fast_clip, short_clip):
    """The fast motions: hands swung at several m/s (at most the drawn 8 m/s), side steps that keep the person
    behind the table and along its length, within the joint limits and the raised speed and acceleration bounds,
    free of self-collision, and the same for the same seed; everyday pick-and-place stays far slower."""
    config, clip = fast_clip
    assert clip.fps == 60.0 and clip.frames == int(np.ceil(config.duration_s * config.fps))
    human.check_q(clip.q)
    speed = np.diff(clip.q.astype(np.float64), axis=0) * clip.fps
    assert np.abs(speed).max() <= config.max_speed * 1.01
    assert np.abs(np.diff(speed, axis=0) * clip.fps).max() <= config.max_acceleration * 1.05
    hands = _hand_speeds(human, clip)
    assert 3.0 < hands.max() <= 8.0 * 1.1, f"fastest hand {hands.max():.2f} m/s"
    everyday = _hand_speeds(human, short_clip[1])
    assert everyday.max() < 2.0 < hands.max()
    y = clip.root[:, 1, 3]
    assert np.ptp(y) > 0.1, "the person stepped along the table"
    low = config.table_centre[1] - config.table_half_extents[1]
    assert (y >= low + 0.1 - 1e-6).all() and (y <= low + 2 * config.table_half_extents[1] - 0.1 + 1e-6).all()
    far_edge = config.table_centre[0] + config.table_half_extents[0]
    assert (clip.root[:, 0, 3] > far_edge).all()
    colliding = [k for k, q in enumerate(clip.q[::6]) if human.in_collision(q.astype(np.float64))]
    assert not colliding, f"self-collision at frames {[6 * k for k in colliding[:5]]}"  # (the generator checks
    # every third frame itself; this is a sample of every sixth)
    assert np.array_equal(PickPlaceGenerator(config, human).clip(5).root, clip.root)


def test_motions_are_named():
    from redsdf.motion.pick_place import MOTIONS, motion_config

    assert motion_config("pick-place", 5.0) == PickPlaceConfig(duration_s=5.0)
    assert motion_config("fast").swing > 0 and set(MOTIONS) == {"pick-place", "fast"}
    with pytest.raises(InputError, match="unknown motion 'slow'"):
        motion_config("slow")
    with pytest.raises(ValueError, match="probability"):
        PickPlaceConfig(swing=1.5)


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
