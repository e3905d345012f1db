"""Exceptions of the ``perception`` package: one root, :class:`PerceptionError`."""

from __future__ import annotations


class PerceptionError(Exception):
    """Root of every error raised by ``perception``."""


class InvalidFrameError(PerceptionError, ValueError):
    """An RGB-D frame or intrinsics argument has the wrong shape, type or values."""
