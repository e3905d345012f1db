"""Scenario section ``world``: the vine row, the bunches, leaves, box, lighting, depth noise.

World frame (REP-103, z up): the vine row runs along +x, its centre line is ``y = 0``, the ground
is ``z = 0``. The robot stands on the ``-y`` side of the row and by default faces it (+y).

Ranges are written ``[low, high]`` and sampled uniformly from the episode's numpy Generator.
Every default is the project's own choice unless its description names a source. Table-grape
"tendone" (overhead pergola) geometry follows the CANOPIES field description in the seed
(Aprilia and UNICLAM vineyards, §3.2.2) only qualitatively: a horizontal canopy about 1.6–1.9 m
high with the bunches hanging below it.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import AfterValidator, Field, model_validator

from harvest_sim.config.base import StrictModel

Variety = Literal["white", "red", "black"]
VARIETIES: tuple[str, ...] = ("white", "red", "black")


def _ordered(value: tuple[float, float]) -> tuple[float, float]:
    low, high = value
    if low > high:
        raise ValueError(f"range must be [low, high] with low <= high; got [{low}, {high}]")
    return value


def _ordered_positive(value: tuple[float, float]) -> tuple[float, float]:
    _ordered(value)
    if value[0] <= 0.0:
        raise ValueError(
            f"range must be positive, [low, high] with 0 < low <= high; got {list(value)}"
        )
    return value


def _ordered_int(value: tuple[int, int]) -> tuple[int, int]:
    low, high = value
    if low > high or low < 0:
        raise ValueError(f"range must be [low, high] with 0 <= low <= high; got [{low}, {high}]")
    return value


#: A closed interval [low, high] of reals (any sign).
FloatRange = Annotated[tuple[float, float], AfterValidator(_ordered)]
#: A closed interval [low, high] with 0 < low.
PositiveRange = Annotated[tuple[float, float], AfterValidator(_ordered_positive)]
#: A closed interval of non-negative integers.
IntRange = Annotated[tuple[int, int], AfterValidator(_ordered_int)]


class RowConfig(StrictModel):
    """The trellis: posts, vine trunks, the overhead wire grid and the canes along it."""

    length_m: float = Field(
        4.0, gt=0.5, le=20.0, description="Length of the built row section [m]."
    )
    canopy_height_m: PositiveRange = Field(
        (1.70, 1.85), description="Height of the wire grid and canes [m] (seed field: ~1.6–1.9 m)."
    )
    canopy_width_m: float = Field(
        1.6, gt=0.2, le=4.0,
        description="Width of the leaf canopy across the row, centred on it [m]."
    )
    post_spacing_m: float = Field(2.5, gt=0.5, le=10.0, description="Distance between posts [m].")
    post_radius_m: float = Field(0.05, gt=0.005, le=0.2, description="Post radius [m].")
    vine_spacing_m: float = Field(1.0, gt=0.2, le=5.0, description="Distance between trunks [m].")
    trunk_radius_m: float = Field(0.03, gt=0.005, le=0.1, description="Vine trunk radius [m].")
    wires_across: int = Field(
        3, ge=1, le=9, description="Number of wires along the row, spread across the canopy width."
    )
    canes_per_vine: int = Field(4, ge=0, le=12, description="Canes tied along the wires per vine.")


class BunchConfig(StrictModel):
    """Grape bunches: how many, where they hang, their size, berries, mass and colour."""

    count: IntRange = Field((6, 6), description="Number of bunches in the section [-].")
    span_m: float = Field(
        1.3, gt=0.0, le=20.0,
        description="Length of row holding bunches, centred on the robot's along-row "
        "position plus centre_offset_m [m].",
    )
    centre_offset_m: float = Field(
        0.0, ge=-10.0, le=10.0,
        description="Along-row offset (world x) of the span's centre from the robot's along-row "
        "position [m]; with the robot facing the row (+y), positive is on its right, in front of "
        "the right arm (project's choice per scenario).",
    )
    min_spacing_m: float = Field(
        0.17, gt=0.0, le=2.0, description="Smallest along-row distance between two bunches [m]."
    )
    lateral_offset_m: FloatRange = Field(
        (-0.24, -0.12),
        description="Offset of a bunch across the row (y) from the trunk line [m]; negative is the "
        "robot's side (bunches hang over the inter-row, in front of the trunks).",
    )
    drop_m: FloatRange = Field(
        (0.02, 0.12),
        description="Drop from the cane to the top of the peduncle (a green shoot bridges it) [m].",
    )
    peduncle_length_m: PositiveRange = Field(
        (0.035, 0.055), description="Length of the peduncle (stem above the berries) [m]."
    )
    peduncle_radius_m: float = Field(0.0035, gt=0.0005, le=0.02, description="Peduncle radius [m].")
    cut_fraction: float = Field(
        0.5, gt=0.0, lt=1.0,
        description="Cut point along the peduncle, from its top (0) to the bunch (1) [-].",
    )
    length_m: PositiveRange = Field((0.15, 0.22), description="Bunch length (berries only) [m].")
    width_m: PositiveRange = Field((0.09, 0.13), description="Bunch width at the shoulders [m].")
    berry_radius_m: PositiveRange = Field((0.0085, 0.011), description="Berry radius [m].")
    berries: IntRange = Field((70, 110), description="Berries per bunch [-].")
    mass_kg: PositiveRange = Field(
        (0.3, 1.0), description="Bunch mass [kg] (task brief: 0.3–1 kg)."
    )
    varieties: list[Variety] = Field(
        default_factory=lambda: list(VARIETIES),
        min_length=1,
        description="Colour varieties a bunch is drawn from; allowed: white, red, black.",
    )
    colour_jitter: float = Field(
        0.07, ge=0.0, le=0.5, description="Per-berry colour jitter, fraction of full scale [-]."
    )

    @model_validator(mode="after")
    def _fits(self) -> BunchConfig:
        if self.count[1] > 1 and self.min_spacing_m * (self.count[1] - 1) > self.span_m + 1e-9:
            raise ValueError(
                f"count up to {self.count[1]} bunches at min_spacing_m {self.min_spacing_m} needs "
                f"span_m >= {self.min_spacing_m * (self.count[1] - 1):.3f}; got {self.span_m}"
            )
        return self


class LeavesConfig(StrictModel):
    """Leaves as flat green discs: a canopy layer and a few hanging in front of the bunches."""

    canopy_density_per_m2: float = Field(
        28.0, ge=0.0, le=400.0, description="Leaves per square metre of canopy [1/m²]."
    )
    near_bunch: IntRange = Field(
        (0, 1), description="Leaves hanging near each bunch, partly occluding it [-]."
    )
    size_m: PositiveRange = Field((0.10, 0.17), description="Leaf diameter [m].")
    near_bunch_offset_m: FloatRange = Field(
        (0.04, 0.12),
        description="How far in front of its bunch (towards -y, the robot's side) a leaf "
        "hangs [m].",
    )


class BoxConfig(StrictModel):
    """The open-top harvest box on the robot's base deck (moves with the base)."""

    size_m: tuple[float, float, float] = Field(
        (0.40, 0.30, 0.16), description="Outer size x, y, z of the box in base_link axes [m]."
    )
    wall_m: float = Field(0.008, gt=0.001, le=0.05, description="Wall and floor thickness [m].")
    offset_m: tuple[float, float] = Field(
        (-0.27, 0.0),
        description="Box centre (x, y) in base_link [m]; z is set so it rests on the deck.",
    )
    mass_kg: float = Field(1.0, gt=0.0, le=20.0, description="Box mass [kg].")
    colour: tuple[float, float, float] = Field(
        (0.10, 0.35, 0.70), description="RGB colour in [0, 1] (a blue plastic crate)."
    )

    @model_validator(mode="after")
    def _walls_fit(self) -> BoxConfig:
        if min(self.size_m) <= 2.0 * self.wall_m or min(self.size_m) <= 0.0:
            raise ValueError(
                f"size_m {list(self.size_m)} must be > 2 × wall_m ({2 * self.wall_m}) on every axis"
            )
        if any(not 0.0 <= c <= 1.0 for c in self.colour):
            raise ValueError(f"colour must be RGB in [0, 1]; got {list(self.colour)}")
        return self


class LightingConfig(StrictModel):
    """Light randomization for the renderer (one directional light, PyBullet's model)."""

    azimuth_deg: FloatRange = Field(
        (-180.0, 180.0), description="Light direction azimuth about +z, from +x [deg]."
    )
    elevation_deg: FloatRange = Field(
        (35.0, 80.0), description="Light direction elevation above the horizon [deg]."
    )
    ambient: FloatRange = Field((0.55, 0.70), description="Ambient coefficient [-].")
    diffuse: FloatRange = Field((0.35, 0.55), description="Diffuse coefficient [-].")
    specular: FloatRange = Field((0.0, 0.10), description="Specular coefficient [-].")
    shadows: bool = Field(False, description="Render shadows (slower; Tiny shadows are coarse).")


class DepthNoiseConfig(StrictModel):
    """D435-like depth noise, applied to the metric depth image after rendering."""

    enabled: bool = Field(False, description="Apply the noise model.")
    sigma_z2_per_m: float = Field(
        0.001, ge=0.0, le=0.05,
        description="σ = sigma_z2_per_m · z² [m] (stereo error grows with z²; ~D435 at 1 m).",
    )
    quantization_m: float = Field(
        0.001, ge=0.0, le=0.05, description="Depth step [m] (D435: 1 mm)."
    )
    edge_threshold_m: float = Field(
        0.04, gt=0.0, le=1.0,
        description="Depth jump to a 4-neighbour that marks a pixel as a depth edge [m].",
    )
    edge_dropout: float = Field(
        0.5, ge=0.0, le=1.0, description="Probability that an edge pixel is missing (NaN) [-]."
    )
    random_dropout: float = Field(
        0.003, ge=0.0, le=0.5, description="Probability that any pixel is missing [-]."
    )
    max_range_m: float = Field(
        4.0, gt=0.1, le=50.0, description="Depth beyond this is missing (NaN) [m]."
    )


class PlacementConfig(StrictModel):
    """Where the scenario puts the robot relative to the row."""

    distance_from_row_m: float = Field(
        1.05, gt=0.0, le=5.0, description="Base origin to the trunk line, across the row [m]."
    )
    along_row_m: float = Field(
        0.0, ge=-10.0, le=10.0, description="Base origin along the row (x) [m]."
    )
    yaw_deg: float = Field(
        0.0, ge=-180.0, le=180.0,
        description="Base yaw relative to facing the row (0 = base x axis points at the "
        "row) [deg].",
    )


class WorldConfig(StrictModel):
    """The vineyard world: one row section, its bunches and leaves, the box, light and noise.

    With ``appearance: field`` and no ``lighting`` section, the lighting defaults are the field
    preset's (harvest_sim/world/appearance.py FIELD_LIGHTING: a low sun from the far side of the
    row, less ambient light, shadows).
    """

    @model_validator(mode="before")
    @classmethod
    def _field_lighting(cls, data: object) -> object:
        if isinstance(data, dict) and data.get("appearance") == "field" and \
                "lighting" not in data:
            from harvest_sim.world.appearance import FIELD_LIGHTING

            data = {**data, "lighting": dict(FIELD_LIGHTING)}
        return data

    row: RowConfig = Field(default_factory=RowConfig, description="Trellis geometry.")
    bunches: BunchConfig = Field(default_factory=BunchConfig, description="Grape bunches.")
    leaves: LeavesConfig = Field(default_factory=LeavesConfig, description="Leaves.")
    box: BoxConfig = Field(default_factory=BoxConfig, description="Harvest box on the base deck.")
    lighting: LightingConfig = Field(default_factory=LightingConfig, description="Lights.")
    depth_noise: DepthNoiseConfig = Field(
        default_factory=DepthNoiseConfig, description="Depth sensor noise."
    )
    placement: PlacementConfig = Field(
        default_factory=PlacementConfig, description="Robot placement in the row."
    )
    gravity_m_s2: float = Field(9.81, ge=0.0, le=20.0, description="Gravity magnitude [m/s²].")
    appearance: Literal["clean", "field"] = Field(
        "clean",
        description="Look of the rendered images; allowed: clean (flat colours, no background), "
                    "field (textured leaves, bark, ground and bloomed berries, a sky and far rows, "
                    "shadows, low sun and backlight, more leaves round the bunches; "
                    "harvest_sim/world/appearance.py).")
