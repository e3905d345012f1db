"""Issue 16: a scenario may fix where a trunk and a post stand relative to the robot
(``world.row.trunk_offset_m``, ``post_offset_m``); without them the trellis phase is drawn from
the episode seed as before, and either way the later random draws are the same."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harvest_sim.config.world import WorldConfig
from harvest_sim.scenario import load_scenario
from harvest_sim.world.vineyard import sample_layout

ROOT = Path(__file__).resolve().parents[2]


def test_fixed_offsets_put_a_trunk_and_a_post_where_asked() -> None:
    cfg = WorldConfig.model_validate({"row": {"trunk_offset_m": -0.035, "post_offset_m": 0.465},
                                      "placement": {"along_row_m": 0.3}})
    for seed in range(5):
        layout = sample_layout(cfg, np.random.default_rng(seed), 0.3)
        assert np.min(np.abs(layout.trunk_x - (0.3 - 0.035))) < 1e-9
        assert np.min(np.abs(layout.post_x - (0.3 + 0.465))) < 1e-9
        assert np.allclose(np.diff(layout.trunk_x), cfg.row.vine_spacing_m)


def test_without_offsets_the_phase_is_random_and_the_draws_are_unchanged() -> None:
    free, fixed = WorldConfig(), WorldConfig.model_validate({"row": {"trunk_offset_m": 0.0}})
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    a, b = sample_layout(free, rng_a, 0.0), sample_layout(fixed, rng_b, 0.0)
    # the draws as before the option (canopy height, post phase, trunk phase)
    rng = np.random.default_rng(3)
    height = rng.uniform(*free.row.canopy_height_m)
    phase = rng.uniform(0.0, free.row.post_spacing_m)
    trunk_phase = rng.uniform(0.0, free.row.vine_spacing_m)
    x_min = -0.5 * free.row.length_m
    assert a.canopy_height == b.canopy_height == height
    assert np.allclose(a.post_x, np.arange(x_min + phase, -x_min, free.row.post_spacing_m))
    assert np.allclose(a.trunk_x, np.arange(x_min + trunk_phase, -x_min,
                                            free.row.vine_spacing_m))
    assert np.min(np.abs(b.trunk_x)) < 1e-9
    assert rng_a.random() == rng_b.random() == rng.random()  # the stream goes on alike


def test_the_coordinated_movo_section_lies_between_two_trunks() -> None:
    w = load_scenario(ROOT / "scenarios" / "movo_harvest_coordinated.yaml").world
    centre = w.placement.along_row_m + w.bunches.centre_offset_m
    layout = sample_layout(w, np.random.default_rng(0), w.placement.along_row_m
                           + w.row.centre_offset_m)
    near = np.min(np.abs(layout.trunk_x - centre))
    assert near - 0.5 * w.bunches.span_m >= 0.3  # the nearest trunk 0.3 m beyond the section
    assert np.min(np.abs(layout.post_x - centre)) - 0.5 * w.bunches.span_m >= 0.3
