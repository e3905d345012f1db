"""Scenario section ``perception``: detector settings passed to ``perception.DetectorConfig``.

Only the settings a user may reasonably change are here; the colour models and the algorithm's
internal constants stay in :mod:`perception.config` (project's choices, tuned on the renders).
Defaults equal :class:`perception.DetectorConfig`'s, so an empty section changes nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from pydantic import Field, model_validator

from harvest_sim.config.base import StrictModel

Variety = Literal["white", "red", "black"]


class PerceptionConfig(StrictModel):
    """Detector settings (units in the field names; see perception.config for the meaning)."""

    varieties: list[Variety] = Field(
        default_factory=lambda: ["white", "red", "black"], min_length=1,
        description="Colour varieties the detector looks for; allowed: white, red, black.",
    )
    min_range_m: float = Field(0.15, gt=0.0, le=20.0, description="Nearest depth considered [m].")
    max_range_m: float = Field(2.5, gt=0.0, le=20.0, description="Farthest depth considered [m].")
    min_bunch_area_m2: float = Field(
        0.002, gt=0.0, le=1.0,
        description="Smallest visible bunch area [m^2] (smaller blobs are noise).",
    )
    min_confidence: float = Field(
        0.35, ge=0.0, le=1.0, description="Detections below this confidence are dropped."
    )
    fusion_radius_m: float = Field(
        0.05, gt=0.0, le=0.2,
        description="Views' cut points closer than this are one bunch [m] (perception.fusion).",
    )
    cut_fraction: float = Field(
        0.5, ge=0.0, le=1.0,
        description="Cut point along the stem from its top (0) to the bunch (1); keep equal to "
                    "world.bunches.cut_fraction.",
    )

    @model_validator(mode="after")
    def _check(self) -> PerceptionConfig:
        if self.min_range_m >= self.max_range_m:
            raise ValueError(
                f"min_range_m ({self.min_range_m}) must be < max_range_m ({self.max_range_m})"
            )
        if len(set(self.varieties)) != len(self.varieties):
            raise ValueError(f"varieties must not repeat; got {self.varieties}")
        return self

    def to_detector_config(self, varieties: Sequence[str] | None = None):
        """The ``perception.DetectorConfig`` of these settings.

        Args:
            varieties: varieties to look for instead of ``self.varieties`` (e.g. the world's own
                list); None keeps the section's.
        """
        from dataclasses import replace

        from perception.config import DetectorConfig

        names = list(self.varieties if varieties is None else varieties)
        base = DetectorConfig.for_varieties(
            names, min_range_m=self.min_range_m, max_range_m=self.max_range_m,
            min_bunch_area_m2=self.min_bunch_area_m2, min_confidence=self.min_confidence,
        )
        return replace(base, stem=replace(base.stem, cut_fraction=self.cut_fraction))
