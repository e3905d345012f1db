"""The one-bunch test scenario several harvest tests share: the single-arm scenario's geometry
(robot placement, crate), one bunch in front of the right arm, few leaves, small images and one
scan view."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

from harvest_sim.harvest.episode import HarvestEpisode
from harvest_sim.scenario import load_scenario

_HEAD = """schema: harvest-sim/scenario/1
name: {name}
robot: farming_robot
world:
  row: {{canopy_height_m: [1.70, 1.80]}}
  box: {{size_m: [0.30, 0.40, 0.16], offset_m: [0.62, -0.17]}}
  bunches: {{count: [1, 1], span_m: 0.2, centre_offset_m: 0.15, lateral_offset_m: [-0.2, -0.16],
            drop_m: [0.20, 0.32]}}
  leaves: {{canopy_density_per_m2: 5.0, near_bunch: [0, 0]}}
  placement: {{distance_from_row_m: 0.95, along_row_m: 0.0}}
camera: {{width: 320, height: 240, vertical_fov_deg: 58.0, renderer: tiny,
         scan: {{views: 1, span_m: 0.0, target_height_m: 1.40}}}}
harvest:
"""


def one_bunch_scenario(name: str, harvest: str) -> str:
    """The scenario's YAML text named ``name`` with ``harvest`` (indented lines) as its harvest
    section."""
    return _HEAD.format(name=name) + harvest


@contextlib.contextmanager
def one_bunch_episode(directory: Path, name: str, harvest: str,
                      seed: int = 0) -> Iterator[HarvestEpisode]:
    """A built (not run) episode of the one-bunch scenario on its own DIRECT client, without
    recording; the scenario file is written into ``directory``."""
    import pybullet as p

    path = Path(directory) / f"{name}.yaml"
    path.write_text(one_bunch_scenario(name, harvest))
    client = p.connect(p.DIRECT)
    try:
        yield HarvestEpisode(load_scenario(path), seed, client, record=False)
    finally:
        p.disconnect(client)
