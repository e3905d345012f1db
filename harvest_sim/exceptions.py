"""Exceptions of the ``harvest_sim`` package: one root, :class:`HarvestSimError`."""

from __future__ import annotations


class HarvestSimError(Exception):
    """Root of every error raised by ``harvest_sim``."""


class AssetNotFound(HarvestSimError):
    """A named asset (robot, texture, scenario) does not exist; the message lists the known ones."""


class ScenarioError(HarvestSimError, ValueError):
    """A scenario file is missing, malformed, or has a field with a value that is not allowed.

    The message is one line: ``<file>: <field>: <what is wrong>; allowed: <what is allowed>``.
    """


class SimulationError(HarvestSimError):
    """The physics simulation reached a state it cannot continue from."""
