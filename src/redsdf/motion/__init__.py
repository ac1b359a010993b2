"""Human motion: clips of joint angles and root poses, a pick-and-place generator, and AMASS clips for SMPL."""

from redsdf.motion.clip import (Clamped, ClipClampedWarning, Clip, clamp_to_limits, clip_poses, pose_limits, read_clip,
                                 read_clips, resampled, write_clip)
from redsdf.motion.pick_place import PickPlaceConfig, PickPlaceGenerator, minimum_jerk

__all__ = ["Clamped", "Clip", "ClipClampedWarning", "PickPlaceConfig", "PickPlaceGenerator", "clamp_to_limits",
           "clip_poses", "minimum_jerk", "pose_limits", "read_clip", "read_clips", "resampled", "write_clip"]
