"""Scenario section ``world``: the vine row, the bunches and the harvest box (owner: world)."""

from __future__ import annotations

from harvest_sim.config.base import StrictModel


class WorldConfig(StrictModel):
    """The vineyard world (fields filled in by the world module)."""
