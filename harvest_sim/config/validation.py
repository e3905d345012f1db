"""Scenario section ``validation``: one of the seed's validation cases (owner: validation)."""

from __future__ import annotations

from harvest_sim.config.base import StrictModel


class ValidationConfig(StrictModel):
    """A validation case."""
