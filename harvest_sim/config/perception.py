"""Scenario section ``perception``: detector settings passed to ``perception.DetectorConfig``."""

from __future__ import annotations

from harvest_sim.config.base import StrictModel


class PerceptionConfig(StrictModel):
    """Detector settings."""
