"""Scenario section ``world``: the vine row, the bunches, leaves, box, lighting, depth noise.

World frame (REP-103, z up): the vine row runs along +x, its centre line is ``y = 0``, the ground
is ``z = 0``. The robot stands on the ``-y`` side of the row and by default faces it (+y).

Ranges are written ``[low, high]`` and sampled uniformly from the episode's numpy Generator.
Every default is the project's own choice unless its description names a source, and so are
the bounds of every field (generous ranges round the shipped scenarios that keep a world
buildable). Table-grape
"tendone" (overhead pergola) geometry follows the CANOPIES field description in the seed
(Aprilia and UNICLAM vineyards, §3.2.2) only qualitatively: a horizontal canopy about 1.6–1.9 m
high with the bunches hanging below it.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from harvest_sim.config.base import StrictModel, interval, vector

Variety = Literal["white", "red", "black"]
VARIETIES: tuple[str, ...] = ("white", "red", "black")

#: A closed interval [low, high] of reals (any sign, finite).
FloatRange = interval(None, None)
#: A closed interval [low, high] with 0 < low.
PositiveRange = interval(0.0, None, open_lo=True)
#: A closed interval of non-negative integers.
IntRange = interval(0, None, integer=True)

# Limits of the world builder (harvest_sim.world), mirrored here so that a scenario which cannot
# be built fails validation instead of the episode (tests/harvest_sim/test_faults.py checks that
# they equal the builder's own constants).
#: Colours in one world: every berry, leaf and trellis part takes one texel of the palette
#: texture (harvest_sim.world.meshes.PALETTE_SIDE², 128 × 128).
WORLD_COLOURS_MAX = 128 * 128
#: Vertices and triangle indices of one PyBullet visual mesh (harvest_sim.world.meshes
#: MAX_MESH_VERTICES, MAX_MESH_INDICES).
MESH_VERTICES_MAX, MESH_INDICES_MAX = 131_072, 524_288
#: Vertices and triangle indices of one berry (an icosphere of 1 subdivision: 42 vertices, 80
#: triangles; harvest_sim.world.grapes) and of one leaf (a double-sided 20-sample lobed disc:
#: 21 vertices, 40 triangles; harvest_sim.world.meshes.leaf_polygon).
BERRY_VERTICES, BERRY_INDICES = 42, 240
LEAF_VERTICES, LEAF_INDICES = 21, 120
#: Most berries in one bunch (one mesh): 2184, set by the index limit.
BERRIES_MAX = min(MESH_VERTICES_MAX // BERRY_VERTICES, MESH_INDICES_MAX // BERRY_INDICES)
#: Most leaves in one world (one mesh): 4369, set by the index limit.
LEAVES_MAX = min(MESH_VERTICES_MAX // LEAF_VERTICES, MESH_INDICES_MAX // LEAF_INDICES)
#: Segments of a trunk (6 points) and of a cane (7 points) in harvest_sim.world.vineyard.
TRUNK_SEGMENTS, CANE_SEGMENTS = 5, 6
#: Canopy leaves are Poisson distributed: the budget counts mean + this many standard
#: deviations (project's choice: exceeded once in ~10⁹ worlds).
LEAF_COUNT_SIGMAS = 6.0


class RowConfig(StrictModel):
    """The trellis: posts, vine trunks, the overhead wire grid and the canes along it."""

    length_m: float = Field(
        4.0, gt=0.5, le=20.0, description="Length of the built row section [m]."
    )
    canopy_height_m: interval(0.3, 4.0) = Field(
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
    centre_offset_m: float = Field(
        0.0, ge=-25.0, le=25.0, description="Along-row offset (world x) of the built row's centre "
        "from the robot's along-row position [m] (a whole row: the robot starts at one end).")


class BunchConfig(StrictModel):
    """Grape bunches: how many, where they hang, their size, berries, mass and colour."""

    count: IntRange = Field(
        (6, 6), description="Number of bunches in the section [-] (at most what the world's "
        "colour palette holds, with their berries, leaves and trellis: 16,384 colours)."
    )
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
    lateral_offset_m: interval(-2.0, 2.0) = Field(
        (-0.24, -0.12),
        description="Offset of a bunch across the row (y) from the trunk line [m]; negative is the "
        "robot's side (bunches hang over the inter-row, in front of the trunks).",
    )
    drop_m: interval(0.0, 1.5) = Field(
        (0.02, 0.12),
        description="Drop from the cane to the top of the peduncle (a green shoot bridges it) [m].",
    )
    peduncle_length_m: interval(0.0, 0.2, open_lo=True) = Field(
        (0.035, 0.055), description="Length of the peduncle (stem above the berries) [m]."
    )
    peduncle_radius_m: float = Field(0.0035, gt=0.0005, le=0.02, description="Peduncle radius [m].")
    cut_fraction: float = Field(
        0.5, gt=0.0, lt=1.0,
        description="Cut point along the peduncle, from its top (0) to the bunch (1) [-].",
    )
    length_m: interval(0.0, 0.6, open_lo=True) = Field(
        (0.15, 0.22), description="Bunch length (berries only) [m]."
    )
    width_m: interval(0.0, 0.4, open_lo=True) = Field(
        (0.09, 0.13), description="Bunch width at the shoulders [m]."
    )
    berry_radius_m: interval(0.0, 0.03, open_lo=True) = Field(
        (0.0085, 0.011), description="Berry radius [m]."
    )
    berries: interval(1, BERRIES_MAX, integer=True) = Field(
        (70, 110), description="Berries per bunch [-] (at most 2184: a bunch is one mesh, of "
        "at most 524,288 triangle indices)."
    )
    mass_kg: interval(0.0, 5.0, open_lo=True) = Field(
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
    near_bunch: interval(0, 20, integer=True) = Field(
        (0, 1), description="Leaves hanging near each bunch, partly occluding it [-]."
    )
    size_m: interval(0.0, 0.5, open_lo=True) = Field(
        (0.10, 0.17), description="Leaf diameter [m]."
    )
    near_bunch_offset_m: interval(-0.5, 0.5) = Field(
        (0.04, 0.12),
        description="How far in front of its bunch (towards -y, the robot's side) a leaf "
        "hangs [m].",
    )


class BoxConfig(StrictModel):
    """The open-top harvest box on the robot's base deck (moves with the base)."""

    size_m: vector(3, 0.0, 1.5) = Field(
        (0.40, 0.30, 0.16),
        description="Outer size x, y, z of the box in base_link axes [m] (each at most 1.5 m; "
        "the farming base's deck is 1.0 × 0.7 m).",
    )
    wall_m: float = Field(0.008, gt=0.001, le=0.05, description="Wall and floor thickness [m].")
    offset_m: vector(2, -1.5, 1.5) = Field(
        (-0.27, 0.0),
        description="Box centre (x, y) in base_link [m], each within ±1.5 m; z is set so it "
        "rests on the deck.",
    )
    mass_kg: float = Field(1.0, gt=0.0, le=20.0, description="Box mass [kg].")
    colour: vector(3, 0.0, 1.0) = Field(
        (0.10, 0.35, 0.70), description="RGB colour in [0, 1] (a blue plastic crate)."
    )

    @model_validator(mode="after")
    def _walls_fit(self) -> BoxConfig:
        if min(self.size_m) <= 2.0 * self.wall_m:
            raise ValueError(
                f"size_m {list(self.size_m)} must be > 2 × wall_m ({2 * self.wall_m}) on every axis"
            )
        return self


class LightingConfig(StrictModel):
    """Light randomization for the renderer (one directional light, PyBullet's model)."""

    azimuth_deg: interval(-360.0, 360.0) = Field(
        (-180.0, 180.0), description="Light direction azimuth about +z, from +x [deg]."
    )
    elevation_deg: interval(-90.0, 90.0) = Field(
        (35.0, 80.0), description="Light direction elevation above the horizon [deg]."
    )
    ambient: interval(0.0, 1.0) = Field((0.55, 0.70), description="Ambient coefficient [-].")
    diffuse: interval(0.0, 1.0) = Field((0.35, 0.55), description="Diffuse coefficient [-].")
    specular: interval(0.0, 1.0) = Field((0.0, 0.10), description="Specular coefficient [-].")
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

    @model_validator(mode="after")
    def _buildable(self) -> WorldConfig:
        colours, leaves = world_budget(self)
        if colours > WORLD_COLOURS_MAX:
            b = self.bunches
            raise ValueError(
                f"the world needs up to {colours} colours (bunches.count up to {b.count[1]} × "
                f"bunches.berries up to {b.berries[1]}, leaves, trellis); allowed: at most "
                f"{WORLD_COLOURS_MAX} colours per world (the palette texture), e.g. fewer "
                "bunches, berries or leaves"
            )
        if leaves > LEAVES_MAX:
            raise ValueError(
                f"the world needs up to {leaves} leaves (leaves.canopy_density_per_m2 over the "
                f"row, leaves.near_bunch per bunch); allowed: at most {LEAVES_MAX} (the leaves "
                "are one mesh of at most 524,288 triangle indices)"
            )
        return self


def world_budget(cfg: WorldConfig) -> tuple[int, int]:
    """(colours, leaves): upper bounds of the palette colours and of the leaves that
    :meth:`harvest_sim.world.World.build` may use for ``cfg`` (one colour per berry, leaf,
    post, trunk or cane segment, wire and shoot)."""
    row, bunches, leaves_cfg = cfg.row, cfg.bunches, cfg.leaves
    posts = math.floor(row.length_m / row.post_spacing_m) + 1
    trunks = math.floor(row.length_m / row.vine_spacing_m) + 1
    n_bunches = bunches.count[1]
    trellis = (posts + trunks * (TRUNK_SEGMENTS + row.canes_per_vine * CANE_SEGMENTS)
               + row.wires_across + n_bunches)
    mean = leaves_cfg.canopy_density_per_m2 * row.length_m * row.canopy_width_m
    leaves = math.ceil(mean + LEAF_COUNT_SIGMAS * math.sqrt(mean)) \
        + n_bunches * leaves_cfg.near_bunch[1]
    return n_bunches * bunches.berries[1] + trellis + leaves, leaves
