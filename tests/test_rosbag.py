"""Body-tracker bags: synthetic ROS 1 and ROS 2 recordings of MarkerArray topics, written with rosbags' writers."""

import sqlite3
from contextlib import closing

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from redsdf.errors import InputError
from redsdf.perception.keypoints import AZURE_KINECT, COCO_17
from redsdf.perception.rosbag import read_marker_bag

ARRAY, STRING = "visualization_msgs/msg/MarkerArray", "std_msgs/msg/String"
TYPESTORES = {"ros1": get_typestore(Stores.ROS1_NOETIC), "ros2": get_typestore(Stores.ROS2_HUMBLE)}
RECEIVED_NS = 500 * 10**9  # the k-th message of a topic is received at RECEIVED_NS + k * 0.1 s
DELETEALL = 3


def _marker_array(ts, stamp_ns: int, markers: dict, frame_id: str):
    """A MarkerArray of sphere markers {id: (x, y, z) metres, or None for a DELETEALL marker}, stamped stamp_ns."""
    T = ts.types
    ros1 = ts is TYPESTORES["ros1"]
    stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    header = T["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=stamp, frame_id=frame_id)
    ros2_only = {} if ros1 else dict(
        texture_resource="", uv_coordinates=[],
        texture=T["sensor_msgs/msg/CompressedImage"](header=header, format="", data=np.zeros(0, np.uint8)),
        mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)))

    def marker(marker_id, xyz):
        pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](*(xyz or (0.0, 0.0, 0.0))),
                                           orientation=T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0))
        return T["visualization_msgs/msg/Marker"](
            header=header, ns="joints", id=marker_id, type=2, action=DELETEALL if xyz is None else 0, pose=pose,
            scale=T["geometry_msgs/msg/Vector3"](0.05, 0.05, 0.05), color=T["std_msgs/msg/ColorRGBA"](1.0, 0, 0, 1),
            lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=250_000_000), frame_locked=False, points=[],
            colors=[], text="", mesh_resource="", mesh_use_embedded_materials=False, **ros2_only)

    return T[ARRAY](markers=[marker(i, xyz) for i, xyz in markers.items()])


def _bag(tmp_path, kind: str, topics: dict, frame_id: str = "depth_camera_link"):
    """Write a bag of ``kind`` (ros1, ros2, ros2-mcap, ros2-nodefs: without message definitions, as before Iron):
    ``topics`` maps a topic to its messages, each a str (a std_msgs/String) or (stamp ns, {marker id: xyz})."""
    ros1 = kind == "ros1"
    ts = TYPESTORES["ros1" if ros1 else "ros2"]
    path = tmp_path / ("markers.bag" if ros1 else "markers")
    plugin = StoragePlugin.MCAP if kind == "ros2-mcap" else StoragePlugin.SQLITE3
    tmp_path.mkdir(parents=True, exist_ok=True)
    with (Writer1(path) if ros1 else Writer2(path, version=9, storage_plugin=plugin)) as writer:
        for topic, messages in topics.items():
            msgtype = STRING if isinstance(messages[0], str) else ARRAY
            connection = writer.add_connection(topic, msgtype, typestore=ts)
            for k, message in enumerate(messages):
                msg = ts.types[STRING](data=message) if msgtype == STRING else _marker_array(ts, *message, frame_id)
                raw = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
                writer.write(connection, RECEIVED_NS + k * 10**8, raw)
    if kind == "ros2-nodefs":
        with closing(sqlite3.connect(next(path.glob("*.db3")))) as db, db:
            db.execute("DELETE FROM message_definitions")
    return path


def _body(body_id: int, positions: np.ndarray, skip=()) -> dict:
    """Markers {body_id * 100 + joint: xyz} for (K, 3) positions, without the joints in ``skip``."""
    return {body_id * 100 + j: tuple(map(float, p)) for j, p in enumerate(positions) if j not in skip}


STAMPS = [1_700_000_000_000_000_000 + k * 33_333_333 for k in range(3)]


@pytest.mark.parametrize("kind", ["ros1", "ros2", "ros2-mcap", "ros2-nodefs"])
def test_round_trip(tmp_path, kind, caplog):
    positions = np.random.default_rng(0).uniform(-2.0, 3.0, (3, 32, 3))
    frames = [(STAMPS[k], _body(1, positions[k], skip=(7,) if k == 1 else ())) for k in range(3)]
    path = _bag(tmp_path, kind, {"/body_tracking_data": frames}, frame_id="depth_camera_link")
    with caplog.at_level("INFO", logger="redsdf.perception.rosbag"):
        kp = read_marker_bag(path)
    assert kp.names == AZURE_KINECT and kp.positions.shape == (3, 32, 3)
    expected = positions.copy()
    expected[1, 7] = np.nan
    np.testing.assert_allclose(kp.positions, expected, atol=1e-6)
    assert np.isnan(kp.positions[1, 7]).all() and kp.confidence[1, 7] == 0.0
    assert kp.confidence.sum() == 3 * 32 - 1 and (np.delete(kp.confidence[1], 7) == 1.0).all()
    np.testing.assert_allclose(kp.timestamps, np.array(STAMPS) / 1e9, rtol=0, atol=1e-6)
    assert kp.timestamps[1] - kp.timestamps[0] == pytest.approx(0.033333333, abs=1e-6)
    assert "depth_camera_link" in caplog.text


def test_two_bodies_default_and_chosen(tmp_path):
    one, two = np.full((32, 3), 1.0), np.full((32, 3), 2.0)
    frames = [(STAMPS[0], {**_body(1, one), **_body(2, two)}),
              (STAMPS[1], _body(2, two)),
              (STAMPS[2], {**_body(2, two), 999: (9.0, 9.0, 9.0), 2300: (7.0, 7.0, 7.0)})]  # 999: joint 99, ignored
    path = _bag(tmp_path, "ros2", {"/body_tracking_data": frames})
    default = read_marker_bag(path)  # body 2 is in all three frames, body 1 in one
    assert default.frames == 3
    np.testing.assert_allclose(default.positions, np.broadcast_to(two, (3, 32, 3)))
    assert (default.confidence == 1.0).all()
    chosen = read_marker_bag(path, body=1)
    np.testing.assert_allclose(chosen.positions[0], one)
    assert np.isnan(chosen.positions[1:]).all() and (chosen.confidence[1:] == 0.0).all()
    other = read_marker_bag(path, body=23)  # marker 2300: joint 0 of body 23, in frame 3 only
    np.testing.assert_allclose(other.positions[2, 0], (7.0, 7.0, 7.0))
    assert other.confidence.sum() == 1.0
    with pytest.raises(InputError, match="body 5 never appears.*1, 2, 23"):
        read_marker_bag(path, body=5)


def test_empty_and_deleteall_frames_and_receive_times(tmp_path):
    pos = np.arange(96, dtype=float).reshape(32, 3) / 10
    frames = [(400 * 10**9, _body(1, pos)),
              (0, {}),  # empty: timed by its receive time (500.1 s), all NaN
              (0, {0: None}),  # a DELETEALL marker only: a frame at 500.2 s, all NaN
              (500_200_000_000, _body(1, pos + 5)),  # not later than the frame before: dropped
              (0, _body(1, pos + 1))]  # zero stamp: its receive time, 500.4 s
    path = _bag(tmp_path, "ros1", {"/body_tracking_data": frames})
    kp = read_marker_bag(path)
    np.testing.assert_allclose(kp.timestamps, [400.0, 500.1, 500.2, 500.4], rtol=0, atol=1e-9)
    np.testing.assert_allclose(kp.positions[0], pos, atol=1e-6)
    np.testing.assert_allclose(kp.positions[3], pos + 1, atol=1e-6)
    assert np.isnan(kp.positions[1:3]).all() and (kp.confidence[1:3] == 0).all()
    assert (kp.confidence[[0, 3]] == 1).all()


def test_topic_choice_and_errors(tmp_path):
    pos = np.zeros((32, 3))
    one = _bag(tmp_path / "one", "ros1", {"/chatter": ["hi", "there"], "/status": ["ok"],
                                          "/body_tracking_data": [(STAMPS[0], _body(1, pos))]})
    assert read_marker_bag(one).frames == 1
    assert read_marker_bag(one, topic="/body_tracking_data").frames == 1
    with pytest.raises(InputError, match="topic '/chatter' .* is std_msgs/msg/String, not"):
        read_marker_bag(one, topic="/chatter")
    with pytest.raises(InputError, match="topic '/nope' is not in .*/body_tracking_data"):
        read_marker_bag(one, topic="/nope")
    two = _bag(tmp_path / "two", "ros2", {"/body_tracking_data": [(STAMPS[0], _body(1, pos))],
                                          "/left/body_tracking_data": [(STAMPS[0], _body(2, pos + 1))]})
    with pytest.raises(InputError, match="several .*/body_tracking_data, /left/body_tracking_data"):
        read_marker_bag(two)
    left = read_marker_bag(two, topic="/left/body_tracking_data")
    np.testing.assert_allclose(left.positions[0], pos + 1)
    strings = _bag(tmp_path / "strings", "ros2", {"/chatter": ["hi"]})
    with pytest.raises(InputError, match=r"no visualization_msgs/msg/MarkerArray topic; it has /chatter \(std_msgs"):
        read_marker_bag(strings)
    empty = _bag(tmp_path / "empty", "ros2", {"/body_tracking_data": [(STAMPS[0], {}), (STAMPS[1], {0: None})]})
    with pytest.raises(InputError, match="holds no azure-kinect joint markers \\(2 messages\\)"):
        read_marker_bag(empty)
    with pytest.raises(InputError, match="no ROS bag at"):
        read_marker_bag(tmp_path / "missing.bag")
    (tmp_path / "junk.bag").write_text("not a bag")
    with pytest.raises(InputError, match="cannot read ROS bag .*junk.bag"):
        read_marker_bag(tmp_path / "junk.bag")
    with pytest.raises(InputError, match="cannot read ROS bag"):
        read_marker_bag(tmp_path)  # a folder without metadata.yaml
    with pytest.raises(InputError, match="unknown keypoint format 'openpose'"):
        read_marker_bag(one, format="openpose")
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    with pytest.raises(InputError, match="cannot read ROS bag .*broken") as broken:
        read_marker_bag(tmp_path / "broken")
    assert "\n" not in str(broken.value)  # rosbags' YAML error spans lines; ours is one


def test_coco17(tmp_path):
    pos = np.random.default_rng(1).normal(size=(17, 3))
    markers = {**_body(3, pos), 317: (5.0, 5.0, 5.0), 331: (6.0, 6.0, 6.0)}  # joints 17 and 31: not COCO, ignored
    path = _bag(tmp_path, "ros2", {"/keypoints": [(STAMPS[0], markers), (STAMPS[1], _body(3, pos[::-1]))]},
                frame_id="camera_color_optical_frame")
    kp = read_marker_bag(path, format="coco17")
    assert kp.names == COCO_17 and kp.names[0] == "nose" and kp.positions.shape == (2, 17, 3)
    np.testing.assert_allclose(kp.positions, [pos, pos[::-1]], atol=1e-6)
    assert (kp.confidence == 1).all()
    azure = read_marker_bag(path)  # read as Azure Kinect: joints 17 and 31 are now in range
    np.testing.assert_allclose(azure.positions[0, [17, 31]], [(5.0, 5.0, 5.0), (6.0, 6.0, 6.0)])
    assert azure.confidence[1].sum() == 17
