"""The robot profile (robot.yaml ``profile:``): names and the palm centre, and bad files."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

from control.kinematics import RobotModel
from harvest_sim.exceptions import ScenarioError
from harvest_sim.robot_profile import RobotProfile


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load("farming_robot")


def _palm_box_origin(urdf: Path, link: str) -> tuple[float, ...]:
    """The origin of the flange link's collision box (the palm) in the URDF."""
    root = ET.parse(urdf).getroot()
    node = next(n for n in root.iter("link") if n.get("name") == link)
    for coll in node.iter("collision"):
        box = coll.find("geometry/box")
        if box is not None:
            return tuple(float(v) for v in coll.find("origin").get("xyz").split())
    raise AssertionError(f"{link} has no collision box")


def test_palm_centre_is_the_palm_collision_box(model):
    profile = RobotProfile.load(model)
    for side in ("left", "right"):
        expected = _palm_box_origin(Path(model.urdf_path), model.flange_frame(side))
        assert profile.hands[side].palm_centre_in_flange_m == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("bad", [[0.1, 0.0], ["x", 0.0, 0.0], [float("nan"), 0.0, 0.0]])
def test_bad_palm_centre_names_file_and_field(model, tmp_path, bad):
    data = yaml.safe_load((Path(model.urdf_path).parent / "robot.yaml").read_text())
    data["profile"]["hands"]["left"]["palm_centre_in_flange_m"] = bad
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ScenarioError) as err:
        RobotProfile.load(model, path)
    message = str(err.value)
    assert str(path) in message and "profile.hands.left.palm_centre_in_flange_m" in message
    assert "allowed: three finite numbers" in message and "\n" not in message
