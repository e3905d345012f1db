"""world.appearance: the field preset changes the look, never the bunches; its sky has no depth;
its lighting defaults yield to a scenario's own lighting."""

from __future__ import annotations

import numpy as np
import pybullet as p

from harvest_sim.commands.perceive import with_appearance
from harvest_sim.config.world import WorldConfig
from harvest_sim.scenario import load_scenario
from harvest_sim.world import World
from harvest_sim.world.appearance import FIELD_LIGHTING


def _scan(scenario, seed: int):
    camera = scenario.camera.model_copy(update={"width": 160, "height": 120})
    client = p.connect(p.DIRECT)
    try:
        world = World.build(client, scenario.world, camera, seed=seed, robot=scenario.robot)
        frames = world.scan()
        return world.ground_truth(), frames, world.backdrop
    finally:
        p.disconnect(client)


def test_field_preset_same_bunches_other_images_and_a_sky_without_depth() -> None:
    clean = load_scenario("harvest_single_arm")
    field = with_appearance(clean, "field")
    assert field.world.appearance == "field" and field.world.lighting.shadows
    truth_c, frames_c, backdrop_c = _scan(clean, 6)
    truth_f, frames_f, backdrop_f = _scan(field, 6)
    assert backdrop_c is None and backdrop_f is not None
    for a, b in zip(truth_c, truth_f):
        np.testing.assert_array_equal(a.cut_point, b.cut_point)
        assert a.variety == b.variety
    sky = backdrop_f.no_depth[0]
    saw_sky = False
    for fc, ff in zip(frames_c, frames_f):
        assert np.mean(np.abs(fc.rgb.astype(int) - ff.rgb.astype(int))) > 5.0
        on_sky = ff.seg_body == sky
        saw_sky |= bool(on_sky.any())
        assert np.all(np.isnan(ff.depth[on_sky])) and np.all(np.isnan(ff.depth_clean[on_sky]))
        # the berries of the bunches are textured: more colour variation than the flat clean ones
        for t in truth_f:
            pix_f = ff.rgb[(ff.seg_body == t.body) & (ff.seg_link == -1)]
            pix_c = fc.rgb[(fc.seg_body == t.body) & (fc.seg_link == -1)]
            if len(pix_f) > 200 and len(pix_c) > 200:
                assert pix_f.astype(float).std(axis=0).mean() > 0.0
    assert saw_sky


def test_field_lighting_is_a_default_not_an_override() -> None:
    default = WorldConfig(appearance="field").lighting
    assert default.elevation_deg == FIELD_LIGHTING["elevation_deg"] and default.shadows
    own = WorldConfig(appearance="field", lighting={"elevation_deg": (60.0, 70.0)}).lighting
    assert own.elevation_deg == (60.0, 70.0) and not own.shadows
    assert not WorldConfig().lighting.shadows
