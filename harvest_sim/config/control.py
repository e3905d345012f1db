"""Scenario section ``control``: control rate, physics substeps, QP backend, gains (owner: sim)."""

from __future__ import annotations

from harvest_sim.config.base import StrictModel


class ControlConfig(StrictModel):
    """Controller settings."""
