"""Body-tracker keypoints from a recorded ROS bag's ``visualization_msgs/MarkerArray`` topic.

The convention is the Azure Kinect ROS driver's (``/body_tracking_data``): each message is one camera frame, with
one ``visualization_msgs/Marker`` per joint of each tracked body,

    marker.id             body_id * 100 + joint_index (the index into ``FORMATS[format]``; k4abt's joint order)
    marker.pose.position  metres, in ``marker.header.frame_id`` (the driver's: ``depth_camera_link``)
    marker.header.stamp   the capture time

and the other formats are read by the same convention, the index into their keypoint names. ROS 1 ``.bag`` files
and ROS 2 bag folders (``metadata.yaml`` with ``.db3`` or ``.mcap``) are read with ``rosbags``, no ROS install.
"""

from __future__ import annotations

import logging
import os
from collections import Counter
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from redsdf.errors import InputError
from redsdf.perception.keypoints import FORMATS, Keypoints

log = logging.getLogger(__name__)

MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
_ADD = 0  # Marker.ADD (= MODIFY); DELETE (2) and DELETEALL (3) markers place no joint


def _marker_connections(reader: AnyReader, path: Path, topic: str | None) -> tuple[str, list]:
    """The topic to read (``topic``, or the bag's only MarkerArray topic) and its connections."""
    types = {name: info.msgtype for name, info in reader.topics.items()}
    arrays = [name for name, msgtype in types.items() if msgtype == MARKER_ARRAY]
    listing = ", ".join(f"{name} ({msgtype})" for name, msgtype in list(types.items())[:8]) or "no topics"
    if topic is None:
        if not arrays:
            raise InputError(f"{path} has no {MARKER_ARRAY} topic; it has {listing}")
        if len(arrays) > 1:
            raise InputError(f"{path} has several {MARKER_ARRAY} topics ({', '.join(arrays)}); pick one with topic")
        topic = arrays[0]
    elif topic not in types:
        raise InputError(f"topic '{topic}' is not in {path}; it has {listing}")
    elif types[topic] != MARKER_ARRAY:
        raise InputError(f"topic '{topic}' in {path} is {types[topic]}, not {MARKER_ARRAY}")
    return topic, reader.topics[topic].connections


def read_marker_bag(path: str | os.PathLike, topic: str | None = None, format: str = "azure-kinect",
                    body: int | None = None) -> Keypoints:
    """The T frames of one tracked body's K = len(FORMATS[format]) joints on a bag's MarkerArray topic.

    ``topic`` None reads the bag's only MarkerArray topic; ``body`` None keeps the body id present in the most
    messages (another person, or one re-identified under a new id, is dropped). Each message is a frame, timed by
    its first marker's ``header.stamp`` (seconds) or, when that is zero or the message holds no marker, by the
    bag's receive time; a message not later than the previous frame is dropped. A joint the message does not
    place (or the whole body, when absent) is NaN with confidence 0; present joints have confidence 1. The
    markers' frame id is logged. Returns ``Keypoints(FORMATS[format], positions (T, K, 3) metres,
    confidence (T, K), timestamps (T,) seconds)``; one-line InputError for a missing or unreadable bag, a
    missing or ambiguous topic, no markers, or a ``body`` never seen.
    """
    if format not in FORMATS:
        raise InputError(f"unknown keypoint format '{format}'; known: {', '.join(FORMATS)}")
    names, path = FORMATS[format], Path(path)
    if not path.exists():
        raise InputError(f"no ROS bag at {path}")
    times: list[float] = []
    frames: list[dict[int, dict[int, tuple[float, float, float]]]] = []  # per message: body -> joint -> xyz
    frame_ids: dict[int, Counter] = {}
    try:  # ROS 1 bags always carry their message definitions; ROS 2 bags before Iron do not
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            topic, connections = _marker_connections(reader, path, topic)
            for connection, received_ns, raw in reader.messages(connections):
                markers = reader.deserialize(raw, connection.msgtype).markers
                stamp = markers[0].header.stamp if markers else None
                time = stamp.sec + stamp.nanosec * 1e-9 if stamp and (stamp.sec or stamp.nanosec) else received_ns / 1e9
                if times and time <= times[-1]:
                    log.warning("%s: dropped a message at %.6f s, not after the previous frame", topic, time)
                    continue
                bodies: dict[int, dict[int, tuple[float, float, float]]] = {}
                for marker in markers:
                    body_id, joint = divmod(marker.id, 100)
                    if marker.action == _ADD and marker.id >= 0 and joint < len(names):
                        point = marker.pose.position
                        bodies.setdefault(body_id, {})[joint] = (point.x, point.y, point.z)
                        frame_ids.setdefault(body_id, Counter())[marker.header.frame_id] += 1
                times.append(time)
                frames.append(bodies)
    except InputError:
        raise
    except Exception as exc:  # rosbags' reader, typestore and deserialisation errors: a truncated or foreign bag
        detail = (str(exc).strip().splitlines() or [""])[0]
        raise InputError(f"cannot read ROS bag {path}: {type(exc).__name__}: {detail}") from None

    counts = Counter(body_id for bodies in frames for body_id in bodies)
    if not counts:
        raise InputError(f"topic '{topic}' in {path} holds no {format} joint markers ({len(frames)} messages)")
    if body is None:
        body = min(counts, key=lambda b: (-counts[b], b))  # the most frames; ties to the lowest id
    elif body not in counts:
        raise InputError(f"body {body} never appears on topic '{topic}' in {path}; bodies seen: "
                         f"{', '.join(map(str, sorted(counts)))}")
    positions = np.full((len(frames), len(names), 3), np.nan)
    for k, bodies in enumerate(frames):
        for joint, xyz in bodies.get(body, {}).items():
            positions[k, joint] = xyz
    positions[~np.isfinite(positions).all(axis=2)] = np.nan
    confidence = (~np.isnan(positions).any(axis=2)).astype(np.float64)
    log.info("read %d frames of body %d (in %d) from %s in frame '%s'", len(frames), body, counts[body], topic,
             "', '".join(frame_ids[body]))
    return Keypoints(names, positions, confidence, np.array(times))
