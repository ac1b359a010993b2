"""Reactive control on distance fields (paper III-B): points of interest and artificial potential fields."""

from redsdf.control.apf import Controller, ControlStep, Obstacle, PIDConfig, RepulsionConfig
from redsdf.control.poi import PointKinematics, PointsOfInterest, on_links

__all__ = ["ControlStep", "Controller", "Obstacle", "PIDConfig", "PointKinematics", "PointsOfInterest",
           "RepulsionConfig", "on_links"]
