"""Grape-bunch and peduncle perception on plain RGB-D arrays (numpy, OpenCV).

Never imports ``pybullet``, ``harvest_sim`` or ``control``.
"""

from perception.config import (
    VARIETIES,
    ColorRange,
    ConfigError,
    DetectorConfig,
    StemModel,
    VarietyModel,
)
from perception.depth import (
    deproject,
    depth_to_points,
    invert_transform,
    linearize_depth,
    project,
    transform_points,
)
from perception.detector import GrapeDetector
from perception.exceptions import InvalidFrameError, PerceptionError
from perception.fusion import FusedBunch, Observation, fuse_detections
from perception.guard import DetectorOutputError, Rejection, check_detections
from perception.types import BunchDetection, CameraIntrinsics, CutPointDetection, RgbdFrame

__all__ = [
    "VARIETIES",
    "BunchDetection",
    "CameraIntrinsics",
    "ColorRange",
    "ConfigError",
    "CutPointDetection",
    "DetectorConfig",
    "DetectorOutputError",
    "FusedBunch",
    "GrapeDetector",
    "InvalidFrameError",
    "Observation",
    "PerceptionError",
    "Rejection",
    "RgbdFrame",
    "StemModel",
    "VarietyModel",
    "deproject",
    "depth_to_points",
    "check_detections",
    "fuse_detections",
    "invert_transform",
    "linearize_depth",
    "project",
    "transform_points",
]
