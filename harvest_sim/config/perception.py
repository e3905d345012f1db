"""Scenario section ``perception``: which detector runs, and its settings.

``detector`` picks the detector (docs/CONTRACTS.md §4a): ``builtin`` (``perception.GrapeDetector``
with the settings below), ``oracle`` (the simulator's truth with the noise model of ``oracle``;
:mod:`harvest_sim.oracle`), or a user's factory ``"package.module:factory"`` /
``"path/to/file.py:factory"`` called as ``factory(perception_config, **detector_options)``.
Only the builtin settings a user may reasonably change are here; the colour models and the
algorithm's internal constants stay in :mod:`perception.config` (project's choices, tuned on the
renders). Defaults equal :class:`perception.DetectorConfig`'s, so an empty section changes nothing.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from harvest_sim.config.base import StrictModel

Variety = Literal["white", "red", "black"]
#: A factory reference: ``package.module:factory`` or ``path/to/file.py:factory``.
_FACTORY = re.compile(r"^(?P<source>.+):(?P<name>[A-Za-z_]\w*)$")
FalsePositiveSource = Literal["leaf", "trellis", "bunch"]


def detector_kind(spec: str) -> str:
    """``builtin``, ``oracle``, ``file`` (a .py path) or ``module`` for a ``detector`` value."""
    if spec in ("builtin", "oracle"):
        return spec
    source = spec.rpartition(":")[0]
    return "file" if source.endswith(".py") or "/" in source or "\\" in source else "module"


def check_detector_spec(spec: str) -> str:
    """Validate the syntax of a ``detector`` value (loading happens when the episode starts)."""
    if spec in ("builtin", "oracle") or _FACTORY.match(spec):
        return spec
    raise ValueError(
        f"detector {spec!r}; allowed: builtin, oracle, 'package.module:factory' or "
        "'path/to/file.py:factory'")


class OracleConfig(StrictModel):
    """Noise model of the oracle detector (the true cut points of the bunches visible in a view).

    Per visible bunch (the visibility rule of ``harvest-sim perceive``), in the camera optical
    frame (x right, y down, z forward) at planar depth z [m]:
    ``p = p_true + bias_m + R^T (bias_world_m + S bias_sight_m) + N(0, diag(sigma_i(z)^2))``
    (S: the bunch's line-of-sight axes, see ``bias_sight_m``) with
    ``sigma_i(z) = sigma_m[i] * (z / reference_depth_m) ** depth_exponent[i]``; the bunch is
    missed with probability ``miss_base + miss_per_occlusion * occluded_fraction`` (clipped to
    [0, 1]); each view adds Poisson(``false_positives_per_view``) detections on pixels of leaves,
    the trellis (canes, trunks, posts, wires) or bunches' berries. Every draw comes from one
    generator seeded from the episode seed. The defaults are a perfect oracle (project's choice:
    the upper bound of the controller; set the noise to test it).
    """

    bias_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="Constant error added along the camera axes x, y, z [m].")
    bias_world_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="Constant error added along the world axes x, y, z [m].")
    bias_sight_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0),
        description="Constant error along each bunch's line-of-sight axes (approach, lateral, "
                    "vertical) [m]: approach = the horizontal unit vector from the camera to the "
                    "true cut point (+: beyond it, into the canopy; the tool's approach before its "
                    "tilt and yaw turn), lateral = up x approach (+: left seen from the robot; "
                    "the closing direction of fingers that approach along it), vertical = world "
                    "up (+: up, along the peduncle). `harvest-sim envelope` sets it.")
    sigma_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0),
        description="Standard deviation per camera axis at reference_depth_m [m].")
    reference_depth_m: float = Field(1.0, gt=0.0, le=10.0,
                                     description="Depth at which sigma_m applies [m].")
    depth_exponent: tuple[float, float, float] = Field(
        (1.0, 1.0, 2.0),
        description="Growth of sigma with depth per axis [-]: 1 for x, y (a pixel error scales "
                    "with z), 2 for z (stereo depth error grows with z^2).")
    miss_base: float = Field(0.0, ge=0.0, le=1.0,
                             description="Probability of missing an unoccluded visible bunch.")
    miss_per_occlusion: float = Field(
        0.0, ge=0.0, le=1.0,
        description="Added miss probability per unit occluded fraction of the bunch [-].")
    false_positives_per_view: float = Field(
        0.0, ge=0.0, le=20.0, description="Mean number of false detections per view [-].")
    false_positive_sources: list[FalsePositiveSource] = Field(
        default_factory=lambda: ["leaf", "trellis", "bunch"], min_length=1,
        description="Where false detections are put; allowed: leaf, trellis, bunch.")
    false_positive_confidence: float = Field(
        0.6, ge=0.0, le=1.0, description="Confidence of a false detection [-].")
    report_covariance: bool = Field(
        True, description="Give each detection its noise covariance (used by the fusion).")

    @field_validator("sigma_m", "depth_exponent")
    @classmethod
    def _non_negative(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(v < 0.0 for v in value):
            raise ValueError(f"values must be >= 0; got {list(value)}")
        return value

    @field_validator("bias_m", "bias_world_m", "bias_sight_m")
    @classmethod
    def _bounded(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(abs(v) > 1.0 for v in value):
            raise ValueError(f"values must be within [-1, 1] m; got {list(value)}")
        return value


class PerceptionConfig(StrictModel):
    """Detector choice and settings (units in the field names; see perception.config)."""

    detector: str = Field(
        "builtin",
        description="Detector: builtin, oracle, 'package.module:factory' or "
                    "'path/to/file.py:factory' (a path relative to the scenario file or the "
                    "current directory); `--detector` overrides it.")
    detector_options: dict[str, Any] = Field(
        default_factory=dict,
        description="Keyword arguments passed to a user's detector factory.")
    detector_timeout_s: float = Field(
        30.0, gt=0.0, le=3600.0,
        description="A user's detect(frame) that has not returned after this long is abandoned "
                    "[s]: that view gives no detections (a frame error, reason timeout) and, "
                    "while the call still hangs, later views are skipped (the run goes on). The "
                    "builtin and oracle detectors run inline, without it.")
    oracle: OracleConfig = Field(default_factory=OracleConfig,
                                 description="Noise model of the oracle detector.")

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

    @field_validator("detector")
    @classmethod
    def _detector_spec(cls, value: str) -> str:
        return check_detector_spec(value)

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
