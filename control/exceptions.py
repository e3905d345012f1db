"""Exceptions of the ``control`` package: one root, :class:`ControlError`."""

from __future__ import annotations


class ControlError(Exception):
    """Root of every error raised by ``control``."""


class UrdfError(ControlError):
    """A URDF file is missing, malformed or uses something the parser does not support."""


class FrameNotFound(ControlError, KeyError):
    """A frame (link) name is not part of the robot model."""

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return str(self.args[0]) if self.args else ""


class TaskDefinitionError(ControlError, ValueError):
    """A task was built with inconsistent arguments (shapes, names, ranges)."""


class TargetNotSet(ControlError):
    """A task was evaluated before its target was given."""


class NoSolutionFound(ControlError):
    """A QP level failed; carries the solver status."""

    def __init__(self, message: str, status: str | None = None) -> None:
        super().__init__(message)
        self.status = status


class TrajectoryError(ControlError):
    """Ruckig rejected a trajectory request (limits, input)."""
