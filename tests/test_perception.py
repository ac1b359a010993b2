"""From a body tracker to the default human's pose: keypoint files, the formats' landmarks, the keypoint inverse
kinematics (known poses from their own keypoints, with noise and dropouts, frames too sparse to solve), and the
refinement on a depth cloud with the learned human field as the energy."""

import json

import numpy as np
import pytest
import torch
from conftest import assert_close, assert_imports_none
from redsdf.errors import InputError
from redsdf.geometry.articulated import load_articulated
from redsdf.motion.pick_place import PickPlaceGenerator
from redsdf.perception.ik import BodyPoints, KeypointFitConfig, KeypointFitter, pose_error
from redsdf.perception.keypoints import (FORMATS, LANDMARKS, MAPPINGS, Keypoints, landmarks_for, read_keypoints,
                                         write_keypoints)


@pytest.fixture(scope="module")
def human():
    return load_articulated("human")


@pytest.fixture(scope="module")
def motion(human):
    """A pick-and-place clip of a seed no model was trained on: frames of a person at work."""
    return PickPlaceGenerator(body=human).clip(2000031)


def test_every_format_maps_to_landmarks_on_the_default_human(human):
    assert {len(FORMATS[f]) for f in FORMATS} == {17, 33, 32}
    for fmt, names in FORMATS.items():
        marks = landmarks_for(names, fmt)
        assert len(set(marks)) == len(marks), f"{fmt}: two keypoints on one landmark"
        assert all(LANDMARKS[m][0] in human.chain.link_index for m in marks)
    assert MAPPINGS["azure-kinect"]["ELBOW_LEFT"] == "left_elbow"
    assert landmarks_for(["nose", "left_hip"]) == ["nose", "left_hip"]  # told by the names alone
    with pytest.raises(InputError, match="'left_tail'"):
        landmarks_for(["nose", "left_tail"], "coco17")


def test_landmarks_sit_on_the_joints_they_name(human):
    """Shoulders, elbows, wrists, hips, knees and ankles are the URDF's joint origins: at rest the left elbow
    lies 0.276 m below the left shoulder and the two hips 0.164 m apart."""
    points = BodyPoints.landmarks(human, ["left_shoulder", "left_elbow", "left_hip", "right_hip"])
    at = points.at(human.default_q[None], np.eye(4)[None])[0]
    assert_close(at[0] - at[1], [0.0, 0.0, 0.276], 1e-3, "shoulder - elbow")
    assert_close(np.linalg.norm(at[2] - at[3]), 0.164, 1e-3, "hip width")


def test_point_jacobians_match_finite_differences(human):
    """d(world position)/d(translation, turn, q) in closed form against central differences."""
    from redsdf.perception.ik import _rodrigues

    points = BodyPoints.landmarks(human, list(landmarks_for(FORMATS["coco17"], "coco17")))
    rng = np.random.default_rng(3)
    q = torch.from_numpy(human.default_q + rng.uniform(-0.2, 0.2, human.dof))[None]
    rotation = _rodrigues(torch.tensor([[0.2, -0.1, 2.5]], dtype=torch.float64))
    translation = torch.tensor([[1.0, -0.3, 1.05]], dtype=torch.float64)
    _, jacobian = points.world(q, rotation, translation)
    h = 1e-6
    for k in (0, 2, 3, 5, 6 + 16, 6 + 26):
        step = torch.zeros(1, 6 + human.dof, dtype=torch.float64)
        step[0, k] = h
        plus = points.world(q + step[:, 6:], _rodrigues(step[:, 3:6]) @ rotation, translation + step[:, :3], False)
        minus = points.world(q - step[:, 6:], _rodrigues(-step[:, 3:6]) @ rotation, translation - step[:, :3], False)
        assert_close(jacobian[0, :, :, k], ((plus - minus) / (2 * h))[0], 1e-6, f"column {k}")


def test_keypoint_files_round_trip_with_missing_keypoints(tmp_path):
    rng = np.random.default_rng(0)
    positions = rng.normal(size=(3, 17, 3))
    positions[1, 4] = np.nan
    confidence = rng.uniform(0.5, 1.0, (3, 17))
    keypoints = Keypoints(FORMATS["coco17"], positions, confidence, [0.0, 0.033, 0.067])
    assert keypoints.confidence[1, 4] == 0, "a keypoint not seen has no confidence"
    for suffix in (".npz", ".json"):
        back = read_keypoints(write_keypoints(keypoints, tmp_path / f"k{suffix}"))
        assert back.names == keypoints.names
        assert_close(np.nan_to_num(back.positions, nan=9.0), np.nan_to_num(keypoints.positions, nan=9.0), 1e-6,
                     suffix)
        assert_close(back.confidence, keypoints.confidence, 1e-6, suffix)
    (tmp_path / "bad.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(InputError, match="not a keypoint file|cannot read"):
        read_keypoints(tmp_path / "bad.json")
    with pytest.raises(InputError, match="increasing"):
        Keypoints(FORMATS["coco17"], positions, confidence, [0.0, 0.0, 0.1])
    with pytest.raises(InputError, match="no keypoint file"):
        read_keypoints(tmp_path / "missing.npz")


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_known_poses_are_recovered_from_their_own_keypoints(human, motion, fmt):
    """Aim (issue 13): under 1 cm mean keypoint error, each frame solved from a cold start."""
    frames = np.arange(0, motion.frames, 60)
    fitter = KeypointFitter(human, FORMATS[fmt], fmt)
    truth = fitter.landmark_positions(motion.q[frames], motion.root[frames])
    q, root, residual = fitter.fit(truth)
    error = np.linalg.norm(fitter.landmark_positions(q, root) - truth, axis=2)
    assert error.mean() < 0.01, f"{fmt}: mean keypoint error {1e3 * error.mean():.1f} mm"
    assert_close(residual, error, 1e-6, "the residual reported is the fit error")
    assert np.all((q >= human.limits[:, 0] - 1e-9) & (q <= human.limits[:, 1] + 1e-9)), "within the joint limits"


@pytest.mark.parametrize("fmt", ["coco17", "azure-kinect"])
def test_tracking_stays_within_3_cm_with_2_cm_noise_and_a_fifth_missing(human, motion, fmt):
    """Aim (issue 13): 2 cm noise per axis and 20 % of keypoints missing, warm-started and smoothed frame by
    frame: the fitted landmarks (all of them, missing ones too) stay under 3 cm from the truth on average."""
    frames = np.arange(0, 90)
    fitter = KeypointFitter(human, FORMATS[fmt], fmt)
    truth = fitter.landmark_positions(motion.q[frames], motion.root[frames])
    rng = np.random.default_rng(7)
    seen = rng.random(truth.shape[:2]) >= 0.2
    observed = np.where(seen[..., None], truth + rng.normal(0.0, 0.02, truth.shape), np.nan)
    track = fitter.track(Keypoints(FORMATS[fmt], observed, seen.astype(float), frames / motion.fps))
    assert track.solved.all()
    error = np.linalg.norm(fitter.landmark_positions(track.q, track.root) - truth, axis=2)
    assert error.mean() < 0.03, f"{fmt}: mean error {1e3 * error.mean():.1f} mm"
    assert np.isnan(track.residual[~seen]).all() and np.isfinite(track.residual[seen]).all()


def test_a_frame_with_too_few_keypoints_is_reported_not_guessed(human, motion):
    fitter = KeypointFitter(human, FORMATS["coco17"], "coco17", KeypointFitConfig(min_keypoints=6))
    truth = fitter.landmark_positions(motion.q[:4], motion.root[:4])
    confidence = np.ones(truth.shape[:2])
    confidence[2, 5:] = 0.1  # frame 2: five confident keypoints left
    track = fitter.track(Keypoints(FORMATS["coco17"], truth, confidence, np.arange(4) / 30))
    assert list(track.reasons) == [2] and "5 confident keypoints" in track.reasons[2]
    assert np.isnan(track.q[2]).all() and track.solved[[0, 1, 3]].all()
    summary = track.summary()
    assert summary["solved"] == 3 and summary["mean_mm"] < 10
    clip = track.to_clip()
    assert_close(clip.q[2], clip.q[1], 0, "the clip holds the last solved pose over the frame not solved")
    with pytest.raises(InputError, match="fewer than 6"):
        fitter.fit(truth[2:3], confidence[2:3])


def test_the_depth_cloud_refinement_lowers_the_keypoint_solutions_error(human, motion):
    """From the keypoint solution at 2 cm noise, the observed points pulled onto the learned field's 0-level (the
    floor and a box in view) bring the body's surface closer to the truth."""
    import redsdf
    from redsdf.perception.refine import refine_on_cloud, synthetic_cloud

    field = redsdf.load("human-motion-links").with_limits(human.limits)
    fitter = KeypointFitter(human, FORMATS["coco17"], "coco17")
    surface = BodyPoints.surface(human, per_link=32)
    rng = np.random.default_rng(11)
    before, after = [], []
    for frame in (150, 450):
        q, root = motion.q[frame].astype(np.float64), motion.root[frame].astype(np.float64)
        truth = fitter.landmark_positions(q[None], root[None])
        q_kp, root_kp, _ = fitter.fit(truth + rng.normal(0.0, 0.02, truth.shape))
        cloud = synthetic_cloud(human, q, root, seed=frame)
        fit = refine_on_cloud(field, cloud, q_kp[0], root_kp[0])
        before.append(pose_error(human, q_kp, root_kp, q[None], root[None], surface)[0])
        after.append(pose_error(human, fit.q[None], fit.root[None], q[None], root[None], surface)[0])
        assert fit.mean_abs_distance < fit.start_mean_abs_distance
    assert np.mean(after) < 0.8 * np.mean(before), f"surface error {before} -> {after} m"


def test_refinement_refuses_a_cloud_that_misses_the_person(human):
    import redsdf
    from redsdf.perception.refine import refine_on_cloud

    field = redsdf.load("human-motion-links")
    far = np.random.default_rng(0).normal(size=(200, 3)) * 0.1 + 10.0
    with pytest.raises(InputError, match="same frame"):
        refine_on_cloud(field, far, human.default_q, np.eye(4))


def test_perception_knows_no_simulator_and_no_controller():
    """perception/ reads geometry and the Field contract: no pybullet, no control, no environment."""
    assert_imports_none(("redsdf.perception.ik", "redsdf.perception.refine", "redsdf.perception.rosbag"),
                        ("pybullet", "redsdf.envs", "redsdf.control", "redsdf.experiments", "matplotlib"))
