"""The one-bunch test scenario several harvest tests share: the single-arm scenario's geometry
(robot placement, crate), one bunch in front of the right arm, few leaves, small images and one
scan view."""

from __future__ import annotations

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
