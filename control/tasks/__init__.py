"""Tasks of the whole-body controllers (math.md §B.9): rows ``A ζ = b`` / ``A ζ <= b`` / bounds."""

from control.tasks.base import (
    Bounds,
    BuildContext,
    Equality,
    Inequality,
    LinearTask,
    Midpoint,
    ParameterRegistry,
    Point,
    SegmentPoint,
    SetBased,
    Task,
    TaskOutput,
)
from control.tasks.frames import (
    Coordinated,
    PoseTask,
    Uncoordinated,
    absolute_relative,
    coordinated_targets,
    uncoordinated_targets,
)
from control.tasks.limits import (
    DofSwitch,
    JointAccelerationLimits,
    JointPositionLimits,
    JointVelocityLimits,
)
from control.tasks.posture import Posture
from control.tasks.self_collision import (
    SEED_JOINT_TO_ARM_JOINT,
    SelfCollision,
    forearm_capsule,
    forearm_pairs,
    seed_arm_points,
    seed_point,
    seed_self_collision_pairs,
    upper_arm_capsule,
    upper_arm_pairs,
)
from control.tasks.swivel import Swivel, swivel_angle, swivel_point_gradients
from control.tasks.walls import VirtualWall

__all__ = [
    "SEED_JOINT_TO_ARM_JOINT",
    "Bounds",
    "BuildContext",
    "Coordinated",
    "DofSwitch",
    "Equality",
    "Inequality",
    "JointPositionLimits",
    "JointAccelerationLimits",
    "JointVelocityLimits",
    "LinearTask",
    "Midpoint",
    "ParameterRegistry",
    "Point",
    "PoseTask",
    "Posture",
    "SegmentPoint",
    "SelfCollision",
    "SetBased",
    "Swivel",
    "Task",
    "TaskOutput",
    "Uncoordinated",
    "VirtualWall",
    "absolute_relative",
    "coordinated_targets",
    "forearm_capsule",
    "forearm_pairs",
    "seed_arm_points",
    "seed_point",
    "seed_self_collision_pairs",
    "upper_arm_capsule",
    "upper_arm_pairs",
    "swivel_angle",
    "swivel_point_gradients",
    "uncoordinated_targets",
]
