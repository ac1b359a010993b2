"""From a tracked person to the default human's pose: keypoint files and ROS bags of body trackers, the keypoint
inverse kinematics, and the refinement of a pose on a depth cloud with the learned human field."""

from redsdf.perception.ik import BodyPoints, KeypointFitConfig, KeypointFitter, KeypointTrack, pose_error
from redsdf.perception.keypoints import FORMATS, Keypoints, read_keypoints, write_keypoints
from redsdf.perception.refine import CloudFitConfig, refine_on_cloud, synthetic_cloud
from redsdf.perception.rosbag import read_marker_bag

__all__ = ["BodyPoints", "CloudFitConfig", "FORMATS", "KeypointFitConfig", "KeypointFitter", "KeypointTrack",
           "Keypoints", "pose_error", "read_keypoints", "read_marker_bag", "refine_on_cloud", "synthetic_cloud",
           "write_keypoints"]
