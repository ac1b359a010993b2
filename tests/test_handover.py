"""The perception loop end to end: the person offering a hand, the handover scene through the simulated tracker,
the keypoint IK and the watchdog (``redsdf handover``), and ``redsdf track`` from a keypoint file and a ROS bag."""

from __future__ import annotations

import json

import numpy as np
import pytest

from redsdf.experiments.store import read_episodes
from redsdf.geometry.articulated import load_articulated
from redsdf.motion.clip import read_clip
from redsdf.motion.handover import HandoverMotion, HandoverMotionConfig
from redsdf.motion.pick_place import GRASP_POINT
from redsdf.perception.ik import BodyPoints, KeypointFitter
from redsdf.perception.keypoints import FORMATS, Keypoints, write_keypoints
from test_cli import assert_one_line_error, run


def test_the_person_holds_out_a_hand_within_limits_and_free_of_self_collision():
    human = load_articulated("human")
    config = HandoverMotionConfig(duration_s=4.0)
    clip = HandoverMotion(config).clip(5)
    assert clip.frames == 120 and clip.fps == 30
    assert np.all((clip.q >= human.limits[:, 0] - 1e-6) & (clip.q <= human.limits[:, 1] + 1e-6))
    hand = BodyPoints(human, ["right_hand"], GRASP_POINT[None])
    start, end = (hand.at(clip.q[k][None], clip.root[k][None])[0, 0] for k in (0, -1))
    local = np.linalg.inv(clip.root[-1]) @ np.append(end, 1.0)
    assert config.offer_forward[0] - 0.01 <= local[0] <= config.offer_forward[1] + 0.01, "ahead of the person"
    assert end[2] - start[2] > 0.3, "the hand came up"
    assert not any(human.in_collision(q) for q in clip.q[::10])
    speeds = np.abs(np.diff(clip.q, axis=0)).max(axis=1) * clip.fps
    assert speeds.max() < 2.5, f"joint speed {speeds.max():.2f} rad/s"


def test_handover_end_to_end_keeps_out_of_the_20_cm_level_set(tmp_path, capsys):
    """Aim (issue 13): the object is handed over, no contact, and no point of interest inside the 20 cm level
    set before the final approach, by the exact distance at the person's true pose; the watchdog braked and
    stopped the robot during the tracker's outage."""
    code, out, err = run(capsys, "handover", "--out", tmp_path / "run", "--seconds", "6.5", "--quiet")
    assert code == 0, err
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())["summary"]
    assert summary["episodes"] == 1 and summary["handed_over"] == 1 and summary["contacts"] == 0
    assert summary["entered_keep_out_before_final"] == 0 and summary["points_of_interest"] == 132
    record = read_episodes(tmp_path / "run")[("handover", 0)]
    assert min(record["approach_min_exact"].values()) >= 0.20
    assert record["watchdog"]["braking"] > 0 and record["watchdog"]["stopped"] > 0
    trace = (tmp_path / "run" / "trace.csv").read_text().splitlines()
    outage = [row for row in trace[1:] if 3.5 <= float(row.split(",")[0]) <= 3.8]  # the last frame: 3.17 s
    assert outage and all(",stopped," in row for row in outage), "no frames: the robot stands"
    for picture in ("approach_strip.png", "distances.png", "level_set.png"):
        assert (tmp_path / "run" / picture).stat().st_size > 10_000
    assert "object handed over | 1/1" in out


def test_handover_refuses_bad_settings(tmp_path, capsys):
    code, _, err = run(capsys, "handover", "--out", tmp_path, "--dropout", "1.5", "--no-pictures", "--quiet")
    assert_one_line_error(code, err, "dropout")


@pytest.fixture(scope="module")
def recorded():
    """Keypoints of a person offering a hand, as a perfect Azure Kinect would report them, one missing."""
    human = load_articulated("human")
    clip = HandoverMotion(HandoverMotionConfig(duration_s=1.0)).clip(3)
    fitter = KeypointFitter(human, FORMATS["azure-kinect"], "azure-kinect")
    positions = fitter.landmark_positions(clip.q, clip.root)
    confidence = np.ones(positions.shape[:2])
    positions[:, 3] = np.nan  # NECK never seen
    return Keypoints(FORMATS["azure-kinect"], positions, confidence, np.arange(clip.frames) / clip.fps), clip


def test_track_turns_a_keypoint_file_into_a_clip(recorded, tmp_path, capsys):
    keypoints, truth = recorded
    path = write_keypoints(keypoints, tmp_path / "person.json")
    code, out, err = run(capsys, "track", path, "--out", tmp_path / "fit")
    assert code == 0, err
    fit = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert fit["solved"] == keypoints.frames and fit["mean_mm"] < 10
    assert "NECK" not in fit["per_keypoint_mm"] and "HAND_RIGHT" in fit["per_keypoint_mm"]
    clip = read_clip(tmp_path / "fit" / "clip.npz")
    assert clip.frames == truth.frames and abs(clip.fps - 30.0) < 1e-6
    assert f"{keypoints.frames} of {keypoints.frames} frames solved" in out


def test_track_reads_a_ros_bag_and_moves_it_into_the_world(recorded, tmp_path, capsys):
    """The Azure Kinect driver's markers in a ROS 2 bag, in a camera frame 2 m up; --transform brings them back."""
    from test_rosbag import _bag, _body

    keypoints, _ = recorded
    camera = np.eye(4)
    camera[2, 3] = 2.0  # world = camera @ x: the camera frame sits 2 m above the world's origin
    in_camera = keypoints.transformed(np.linalg.inv(camera))
    stamps = [1_700_000_000_000_000_000 + k * 33_333_333 for k in range(5)]
    messages = [(s, _body(1, np.nan_to_num(p, nan=0.0), skip=(3,))) for s, p in zip(stamps, in_camera.positions)]
    bag = _bag(tmp_path, "ros2", {"/body_tracking_data": messages})
    np.save(tmp_path / "camera.npy", camera)
    code, out, err = run(capsys, "track", bag, "--out", tmp_path / "fit", "--transform", tmp_path / "camera.npy")
    assert code == 0, err
    fit = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert fit["solved"] == 5 and fit["mean_mm"] < 10
    clip = read_clip(tmp_path / "fit" / "clip.npz")
    assert abs(clip.root[0, 2, 3] - 1.056) < 0.03, "the pelvis back at its height in the world"
    code, _, err = run(capsys, "track", tmp_path / "missing.bag", "--out", tmp_path / "x")
    assert_one_line_error(code, err, "missing.bag")
