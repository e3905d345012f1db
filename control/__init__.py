"""Kinematics and whole-body control of the dual-arm farming robot (numpy, CasADi, Ruckig).

Never imports ``pybullet``, ``harvest_sim`` or ``perception``.
"""

from control.clik import SetBasedClik, Thresholds
from control.exceptions import (
    ControlError,
    FrameNotFound,
    NoSolutionFound,
    TargetNotSet,
    TaskDefinitionError,
    TrajectoryError,
    UrdfError,
)
from control.hqp import Damping, Hierarchy, HqpController, Level
from control.kinematics import RobotModel
from control.solution import HqpResult
from control.tasks import (
    Coordinated,
    DofSwitch,
    JointPositionLimits,
    JointVelocityLimits,
    PoseTask,
    Posture,
    SelfCollision,
    Swivel,
    Uncoordinated,
    VirtualWall,
)
from control.trajectory import CartesianTrajectory

__all__ = [
    "CartesianTrajectory",
    "ControlError",
    "Coordinated",
    "Damping",
    "DofSwitch",
    "FrameNotFound",
    "Hierarchy",
    "HqpController",
    "HqpResult",
    "JointPositionLimits",
    "JointVelocityLimits",
    "Level",
    "NoSolutionFound",
    "PoseTask",
    "Posture",
    "RobotModel",
    "SelfCollision",
    "SetBasedClik",
    "Swivel",
    "TargetNotSet",
    "TaskDefinitionError",
    "Thresholds",
    "TrajectoryError",
    "Uncoordinated",
    "UrdfError",
    "VirtualWall",
]
