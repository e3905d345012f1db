"""Fixtures of the perception tests."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator: every random choice in a test comes from it."""
    return np.random.default_rng(20240607)
