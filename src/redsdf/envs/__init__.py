"""Simulated environments (pybullet, headless): a robot from its URDF, and the tasks of the paper."""

from redsdf.envs.bullet import BulletRobot, Contact, bullet_urdf
from redsdf.envs.wbc import WholeBodyEnv, WholeBodyTaskConfig

__all__ = ["BulletRobot", "Contact", "WholeBodyEnv", "WholeBodyTaskConfig", "bullet_urdf"]
