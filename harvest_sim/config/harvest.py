"""Scenario section ``harvest``: the harvesting plan (owner: harvest loop)."""

from __future__ import annotations

from harvest_sim.config.base import StrictModel


class HarvestConfig(StrictModel):
    """The harvesting plan."""
