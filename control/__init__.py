"""Kinematics and whole-body control of the dual-arm farming robot (numpy, CasADi, Ruckig).

Never imports ``pybullet``, ``harvest_sim`` or ``perception``.
"""

from control.exceptions import (
    ControlError,
    FrameNotFound,
    NoSolutionFound,
    TargetNotSet,
    TaskDefinitionError,
    TrajectoryError,
    UrdfError,
)
from control.kinematics import RobotModel

__all__ = [
    "ControlError",
    "FrameNotFound",
    "NoSolutionFound",
    "RobotModel",
    "TargetNotSet",
    "TaskDefinitionError",
    "TrajectoryError",
    "UrdfError",
]
