"""Scenario section ``camera``: the head RGB-D camera, the renderer and the scan (owner: world).

Defaults are D435-like (OSUrobotics/pybullet-tree-sim ``realsense_d435i.yaml``: depth 640×480 with
a 58° vertical field of view, near 0.105 m); far and the scan layout are the project's choices.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from harvest_sim.config.base import StrictModel


class ScanConfig(StrictModel):
    """Views of the row section taken by pointing the head at points along the row."""

    views: int = Field(3, ge=1, le=12, description="Number of views in a scan [-].")
    span_m: float = Field(
        0.9, ge=0.0, le=10.0,
        description="Along-row distance between the first and last look-at point, centred on the "
        "robot's along-row position [m].",
    )
    target_height_m: float = Field(
        1.60, gt=0.0, le=4.0, description="Height of the look-at points [m] (the bunch zone)."
    )
    target_offset_m: float = Field(
        0.0, ge=-2.0, le=2.0,
        description="Look-at points' offset across the row from the bunch line (y) [m]."
    )


class CameraConfig(StrictModel):
    """Head camera settings: image size, field of view, clip planes, renderer and scan."""

    width: int = Field(640, ge=16, le=4096, description="Image width [px].")
    height: int = Field(480, ge=16, le=4096, description="Image height [px].")
    vertical_fov_deg: float = Field(
        58.0, gt=1.0, lt=170.0, description="Vertical field of view [deg] (D435 depth: 58°)."
    )
    near_m: float = Field(
        0.1, gt=0.0, le=5.0, description="Near clip plane [m] (D435 min ~0.105 m)."
    )
    far_m: float = Field(6.0, gt=0.0, le=100.0, description="Far clip plane [m].")
    renderer: Literal["tiny", "egl"] = Field(
        "tiny",
        description="PyBullet renderer: tiny (CPU TinyRenderer) or egl (eglRenderer plugin; falls "
        "back to tiny with a warning when the plugin cannot load).",
    )
    frame: str = Field(
        "xtion_optical_frame",
        description="Robot link of the optical frame (z fwd, x right, y down)."
    )
    free_camera_height_m: float = Field(
        1.25, gt=0.1, le=4.0,
        description="Height of the camera when no robot is loaded (free camera at the base) [m].",
    )
    scan: ScanConfig = Field(default_factory=ScanConfig, description="Scan of the row section.")

    @model_validator(mode="after")
    def _clip_planes(self) -> CameraConfig:
        if self.far_m <= self.near_m:
            raise ValueError(f"far_m ({self.far_m}) must be greater than near_m ({self.near_m})")
        return self
