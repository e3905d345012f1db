"""Configuration of the grape detector: colour models per variety, geometry and scoring.

Every number in this module is the project's own choice (tuned on the simulated vineyard renders
and the synthetic test scenes), unless a comment names a source. Physical sizes are in metres so
that one configuration works at every camera distance: the detector converts them to pixels with
the focal length and the measured depth of each bunch.

Colours are described in CIE L*C*h (the cylindrical form of L*a*b*, D65, as OpenCV computes it
from 8-bit sRGB): lightness L* in [0, 100], chroma C* = hypot(a*, b*) in [0, ~180], hue angle
h = atan2(b*, a*) in degrees [0, 360). Shading scales L* and C* but leaves h nearly unchanged,
which is why hue is the main cue: white-green berries (h ~ 100-115 deg) and leaves (h ~ 125-150
deg) differ by hue although both are "green".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from perception.exceptions import PerceptionError

__all__ = [
    "VARIETIES",
    "ColorRange",
    "DetectorConfig",
    "StemModel",
    "VarietyModel",
]


class ConfigError(PerceptionError, ValueError):
    """A detector configuration value is out of its allowed range."""


def _check_range(owner: str, name: str, rng: tuple[float, float], lo: float, hi: float) -> None:
    if len(rng) != 2 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in rng):
        raise ConfigError(f"{owner}.{name} must be a pair of finite numbers; got {rng!r}")
    if not (lo <= rng[0] <= hi and lo <= rng[1] <= hi):
        raise ConfigError(f"{owner}.{name} = {rng!r} must lie in [{lo}, {hi}]")


def _check_positive(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ConfigError(f"{owner}.{name} must be a finite number > 0; got {value!r}")


@dataclass(frozen=True)
class ColorRange:
    """A region of CIE L*C*h colour space.

    Attributes:
        lightness: (min, max) L* in [0, 100].
        chroma: (min, max) C* in [0, 200].
        hue_deg: (start, end) hue angle in degrees in [0, 360]; if start > end the range wraps
            through 0 (e.g. (330, 40) for reds).
        achromatic_below: below this chroma the hue is too noisy to mean anything and is ignored
            (0 = never ignore the hue). Needed for near-black berries.
    """

    lightness: tuple[float, float]
    chroma: tuple[float, float]
    hue_deg: tuple[float, float]
    achromatic_below: float = 0.0

    def __post_init__(self) -> None:
        _check_range("ColorRange", "lightness", self.lightness, 0.0, 100.0)
        _check_range("ColorRange", "chroma", self.chroma, 0.0, 200.0)
        _check_range("ColorRange", "hue_deg", self.hue_deg, 0.0, 360.0)
        if self.lightness[0] > self.lightness[1] or self.chroma[0] > self.chroma[1]:
            raise ConfigError(
                f"ColorRange lightness and chroma need min <= max; got {self.lightness}, "
                f"{self.chroma}"
            )
        if not (0.0 <= self.achromatic_below <= 200.0):
            raise ConfigError(
                f"ColorRange.achromatic_below must be in [0, 200]; got {self.achromatic_below}"
            )


@dataclass(frozen=True)
class VarietyModel:
    """What the berries of one grape variety look like.

    Attributes:
        name: variety name reported in detections.
        colors: union of colour regions that berries fall in (lit and shaded sides).
        min_texture: minimum local standard deviation of L* (window ~ one berry) that a berry
            pixel must show; round, shiny berries give shading and highlights, flat leaves do not.
            0 disables the cue.
        berry_radius_m: typical berry radius [m] (sets morphology and texture window sizes).
            Table grapes: berries ~16-25 mm across (project's choice: 10 mm radius).
    """

    name: str
    colors: tuple[ColorRange, ...]
    min_texture: float = 0.0
    berry_radius_m: float = 0.010

    def __post_init__(self) -> None:
        if not self.name:
            raise ConfigError("VarietyModel.name must be a non-empty string")
        if not self.colors or not all(isinstance(c, ColorRange) for c in self.colors):
            raise ConfigError(
                f"VarietyModel.colors must be a non-empty tuple of ColorRange; got {self.colors!r}"
            )
        if not (0.0 <= self.min_texture <= 100.0):
            raise ConfigError(
                f"VarietyModel.min_texture must be in [0, 100]; got {self.min_texture}"
            )
        _check_positive("VarietyModel", berry_radius_m=self.berry_radius_m)


@dataclass(frozen=True)
class StemModel:
    """The peduncle (bunch stem): colour and shape, and where the cut point is put on it.

    Attributes:
        colors: colour regions of the stem (brownish green to brown).
        max_width_m: thicker structures are not the stem (the cane, leaves) [m].
        min_length_m: visible stem length needed to call it found [m].
        search_height_m: how far above the visible bunch top to look [m]; covers a stem
            above a leaf that hides the bunch's shoulders (detector ``_STEM_GAP_M``).
        search_half_width_m: half-width of the search window around the bunch top centre [m].
        radius_m: stem radius [m]; the visible surface is on average (pi/4) * radius_m in front of
            the stem axis (mean depth of the front half of a cylinder), which is added back.
        top_overlap_m: the stem's visible top reaches this far past its true top [m] (in the
            simulated world the peduncle cylinder extends 1 cm into the shoot it hangs from);
            subtracted from the visible length.
        cut_fraction: where the cut point is on the stem, from its top (0) to the bunch (1); the
            simulated world uses the same convention (scenario ``bunches.cut_fraction``).
        nominal_length_m: stem length assumed when its top is hidden or no stem is seen [m]
            (middle of the simulated 35-55 mm range).
        max_length_m: a visible stem longer than this has merged with something (a shoot) and
            the nominal length is used instead [m].
        max_depth_offset_m: stem pixels must be within this depth of the bunch centre [m].
        min_depth_samples: fewer valid stem depths than this and the bunch's own depth is used.
    """

    colors: tuple[ColorRange, ...]
    max_width_m: float = 0.018
    min_length_m: float = 0.012
    search_height_m: float = 0.16
    search_half_width_m: float = 0.05
    radius_m: float = 0.0035
    top_overlap_m: float = 0.01
    cut_fraction: float = 0.5
    nominal_length_m: float = 0.045
    max_length_m: float = 0.08
    max_depth_offset_m: float = 0.12
    min_depth_samples: int = 5

    def __post_init__(self) -> None:
        if not self.colors or not all(isinstance(c, ColorRange) for c in self.colors):
            raise ConfigError("StemModel.colors must be a non-empty tuple of ColorRange")
        _check_positive(
            "StemModel", max_width_m=self.max_width_m, min_length_m=self.min_length_m,
            search_height_m=self.search_height_m, search_half_width_m=self.search_half_width_m,
            max_depth_offset_m=self.max_depth_offset_m, nominal_length_m=self.nominal_length_m,
            max_length_m=self.max_length_m,
        )
        if (self.radius_m < 0 or self.top_overlap_m < 0 or self.min_depth_samples < 1
                or not 0.0 <= self.cut_fraction <= 1.0):
            raise ConfigError(
                "StemModel needs radius_m >= 0, top_overlap_m >= 0, min_depth_samples >= 1, "
                f"cut_fraction in [0, 1]; got {self.radius_m}, {self.top_overlap_m}, "
                f"{self.min_depth_samples}, {self.cut_fraction}"
            )


# --- colour presets (project's choice; tuned on the simulated renders) -------------------------

# Ranges measured on the simulated renders (harvest_sim TinyRenderer, randomized lighting; 1st-99th
# percentiles of the segmented pixels of 30 views, widened by a margin):
#   white berries L* 46-71, C* 27-43, h 107-119; red L* 15-26, C* 29-43, h 14-30;
#   black L* 4-11, C* 5-23, h 297-333; peduncle L* 26-53, C* 23-42, h 98-102;
#   leaves h 129-135 (C* 35-74); shoots h ~112 but L* <= 45 and thin; wood and ground h 51-76.
WHITE = VarietyModel(
    name="white",
    colors=(ColorRange(lightness=(38.0, 85.0), chroma=(20.0, 55.0), hue_deg=(104.0, 124.0)),),
    min_texture=1.0,
)
RED = VarietyModel(
    name="red",
    colors=(ColorRange(lightness=(9.0, 34.0), chroma=(22.0, 60.0), hue_deg=(2.0, 42.0)),),
)
BLACK = VarietyModel(
    name="black",
    colors=(
        ColorRange(
            lightness=(1.5, 17.0), chroma=(3.0, 32.0), hue_deg=(280.0, 350.0),
        ),
    ),
)

VARIETIES: dict[str, VarietyModel] = {m.name: m for m in (WHITE, RED, BLACK)}
"""Built-in variety models by name."""

DEFAULT_STEM = StemModel(
    colors=(ColorRange(lightness=(18.0, 62.0), chroma=(16.0, 50.0), hue_deg=(93.0, 107.0)),),
)


@dataclass(frozen=True)
class DetectorConfig:
    """Everything :class:`perception.GrapeDetector` needs; build one per variety with
    :meth:`for_variety`, adjust with :func:`dataclasses.replace`.

    Attributes:
        variety: the berry colour model.
        stem: the peduncle model.
        min_range_m, max_range_m: depth gate [m]; pixels outside are background (other rows,
            the ground far away) or too close to be measured.
        min_bunch_area_m2, max_bunch_area_m2: visible area of one bunch [m^2].
        stem_area_fraction: a bunch whose stem is found needs only this fraction of
            ``min_bunch_area_m2`` (a bunch mostly behind a leaf, only its shoulders and stem
            showing: the stem touching a berry cluster is the evidence the area would give).
        occlusion_margin_m: a pixel at least this much in front of the nearby berries occludes
            them (a leaf); occluded gaps inside a bunch are bridged [m].
        occlusion_bridge_m: widest occluded gap that is bridged [m].
        split_saddle_ratio: two distance-transform peaks of one blob are separate bunches when
            the distance along the line between them drops below this fraction of the smaller
            peak (the waist between two touching bunches).
        split_min_peak_m: a peak must be at least this far from the blob border [m] (half the
            width of the narrowest bunch).
        depth_split_m: a blob whose berry depths have a gap larger than this is split in depth
            (a bunch behind another) [m].
        min_confidence: detections below are dropped.
        confidence_weights: weights of (colour fill, stem found, depth valid, plausible size);
            they sum to 1.
        plausible_width_m, plausible_height_m: size ranges that score full plausibility [m].
    """

    variety: VarietyModel = WHITE
    stem: StemModel = DEFAULT_STEM
    min_range_m: float = 0.15
    max_range_m: float = 2.5
    min_bunch_area_m2: float = 0.0020
    max_bunch_area_m2: float = 0.12
    stem_area_fraction: float = 0.3
    occlusion_margin_m: float = 0.03
    occlusion_bridge_m: float = 0.06
    split_saddle_ratio: float = 0.72
    split_min_peak_m: float = 0.025
    depth_split_m: float = 0.08
    min_confidence: float = 0.35
    confidence_weights: tuple[float, float, float, float] = (0.4, 0.3, 0.2, 0.1)
    plausible_width_m: tuple[float, float] = (0.05, 0.30)
    plausible_height_m: tuple[float, float] = (0.06, 0.40)
    extra_varieties: tuple[VarietyModel, ...] = field(default=())

    def __post_init__(self) -> None:
        if not isinstance(self.variety, VarietyModel) or not isinstance(self.stem, StemModel):
            raise ConfigError("DetectorConfig.variety / .stem must be VarietyModel / StemModel")
        _check_positive(
            "DetectorConfig", min_range_m=self.min_range_m, max_range_m=self.max_range_m,
            min_bunch_area_m2=self.min_bunch_area_m2, max_bunch_area_m2=self.max_bunch_area_m2,
            occlusion_margin_m=self.occlusion_margin_m, split_min_peak_m=self.split_min_peak_m,
            depth_split_m=self.depth_split_m,
        )
        if self.min_range_m >= self.max_range_m:
            raise ConfigError(
                f"DetectorConfig needs min_range_m < max_range_m; got {self.min_range_m}, "
                f"{self.max_range_m}"
            )
        if self.min_bunch_area_m2 >= self.max_bunch_area_m2:
            raise ConfigError("DetectorConfig needs min_bunch_area_m2 < max_bunch_area_m2")
        if not (0.0 < self.stem_area_fraction <= 1.0):
            raise ConfigError(
                "DetectorConfig.stem_area_fraction must be in (0, 1]; got "
                f"{self.stem_area_fraction}"
            )
        if not (0.0 < self.split_saddle_ratio < 1.0):
            raise ConfigError(
                "DetectorConfig.split_saddle_ratio must be in (0, 1); got "
                f"{self.split_saddle_ratio}"
            )
        if self.occlusion_bridge_m < 0.0 or not (0.0 <= self.min_confidence <= 1.0):
            raise ConfigError(
                "DetectorConfig.occlusion_bridge_m must be >= 0 and min_confidence in [0, 1]"
            )
        w = self.confidence_weights
        if len(w) != 4 or any(x < 0 for x in w) or abs(sum(w) - 1.0) > 1e-9:
            raise ConfigError(
                f"DetectorConfig.confidence_weights must be 4 weights >= 0 summing to 1; got {w}"
            )
        if not all(isinstance(v, VarietyModel) for v in self.extra_varieties):
            raise ConfigError("DetectorConfig.extra_varieties must hold VarietyModel objects")

    @classmethod
    def for_variety(cls, name: str, **overrides: object) -> DetectorConfig:
        """The default configuration for a built-in variety (``"white"``, ``"red"``, ``"black"``).

        Keyword arguments override any other field.
        """
        if name not in VARIETIES:
            raise ConfigError(
                f"unknown grape variety {name!r}; allowed: {', '.join(sorted(VARIETIES))}"
            )
        return replace(cls(), variety=VARIETIES[name], **overrides)

    @classmethod
    def for_varieties(
        cls, names: tuple[str, ...] | list[str], **overrides: object
    ) -> DetectorConfig:
        """One configuration detecting several built-in varieties at once (a mixed row)."""
        names = list(names)
        if not names:
            raise ConfigError(f"need at least one variety; allowed: {', '.join(sorted(VARIETIES))}")
        base = cls.for_variety(names[0], **overrides)
        for n in names[1:]:
            cls.for_variety(n)  # validates the name
        return replace(base, extra_varieties=tuple(VARIETIES[n] for n in names[1:]))

    @property
    def varieties(self) -> tuple[VarietyModel, ...]:
        """The main variety followed by the extra ones."""
        return (self.variety, *self.extra_varieties)
