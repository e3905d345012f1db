"""Scenario section ``camera``: the head RGB-D camera and the renderer (owner: world)."""

from __future__ import annotations

from harvest_sim.config.base import StrictModel


class CameraConfig(StrictModel):
    """Head camera settings."""
