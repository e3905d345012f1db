"""Lint of the robot asset folders (docs/CONTRACTS.md section 1), in the spirit of MuJoCo
Menagerie's model_dir_test: files present, contract names, primitive collisions, physical
inertials, home inside the limits, generated files up to date."""

from __future__ import annotations

import importlib.util
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
ROBOTS_DIR = ROOT / "assets" / "robots"
ROBOTS = ["farming_robot", "tiago_farming", "movo"]
SIDES = ("left", "right")


def _urdf(name: str) -> ET.Element:
    return ET.parse(ROBOTS_DIR / name / f"{name}.urdf").getroot()


def _joints(root: ET.Element) -> dict[str, ET.Element]:
    return {j.get("name"): j for j in root.findall("joint")}


def _links(root: ET.Element) -> dict[str, ET.Element]:
    return {link.get("name"): link for link in root.findall("link")}


def _config(name: str) -> dict:
    return yaml.safe_load((ROBOTS_DIR / name / "robot.yaml").read_text())


def test_robot_folders_are_exactly_the_three_platforms():
    found = sorted(p.name for p in ROBOTS_DIR.iterdir() if p.is_dir())
    assert found == sorted(ROBOTS)


@pytest.mark.parametrize("name", ROBOTS)
def test_folder_has_every_file(name):
    folder = ROBOTS_DIR / name
    for fname in (f"{name}.urdf", "robot.yaml", "README.md", "home.png"):
        assert (folder / fname).is_file(), f"{folder} lacks {fname}"
    assert (folder / "home.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (ROOT / "assets" / "README.md").is_file()


def test_generated_files_are_up_to_date():
    spec = importlib.util.spec_from_file_location("make_robots", ROOT / "tools" / "make_robots.py")
    make_robots = importlib.util.module_from_spec(spec)
    sys.modules["make_robots"] = make_robots  # dataclasses look their module up
    spec.loader.exec_module(make_robots)
    differ = [path for name in ROBOTS for path in make_robots.write_robot(name, check=True)]
    assert differ == [], f"run tools/make_robots.py: {differ} differ from the generator"


@pytest.mark.parametrize("name", ROBOTS)
def test_contract_names_and_joint_types(name):
    root = _urdf(name)
    joints, links = _joints(root), _links(root)
    assert root.get("name") == name
    # planar base chain from the root link `world`
    children = {j.find("child").get("link") for j in joints.values()}
    roots = [n for n in links if n not in children]
    assert roots == ["world"]
    for jname, jtype, axis, parent, child in [
        ("base_x", "prismatic", "1 0 0", "world", "base_x_link"),
        ("base_y", "prismatic", "0 1 0", "base_x_link", "base_y_link"),
        ("base_yaw", "continuous", "0 0 1", "base_y_link", "base_footprint"),
        ("torso_lift_joint", "prismatic", "0 0 1", "torso_fixed_link", "torso_lift_link"),
    ]:
        j = joints[jname]
        assert j.get("type") == jtype
        assert j.find("axis").get("xyz") == axis
        assert j.find("parent").get("link") == parent
        assert j.find("child").get("link") == child
    assert "base_link" in links
    carrier = "torso_yaw_link" if name == "farming_robot" else "torso_lift_link"
    assert ("torso_yaw_joint" in joints) == (name == "farming_robot")
    for side in SIDES:
        for k in range(1, 8):
            j = joints[f"arm_{side}_{k}_joint"]
            assert j.get("type") in ("revolute", "continuous")
            assert j.find("child").get("link") == f"arm_{side}_{k}_link"
        for marker in ("mount", "shoulder", "elbow", "wrist", "tcp"):
            link = links[f"arm_{side}_{marker}_link"]
            assert link.find("visual") is None and link.find("collision") is None
        assert joints[f"arm_{side}_tool_joint"].find("parent").get("link") == f"arm_{side}_7_link"
        for finger in SIDES:
            j = joints[f"gripper_{side}_{finger}_finger_joint"]
            lim = j.find("limit")
            assert j.get("type") == "prismatic"
            assert float(lim.get("lower")) == 0.0 and float(lim.get("upper")) > 0.0
        assert f"gripper_{side}_blade_link" in links  # every robot harvests (issue 16)
    # arms and head hang from the link the torso yaw turns (or the lift link)
    if name != "movo":
        assert joints["arm_left_1_joint"].find("parent").get("link") == carrier
    assert joints["head_1_joint"].find("parent").get("link") in (carrier, "head_base_link")
    assert joints["head_2_joint"].find("parent").get("link") == "head_1_link"
    for frame in ("xtion_link", "xtion_optical_frame"):
        assert frame in links


@pytest.mark.parametrize("name", ROBOTS)
def test_limits_are_complete(name):
    for jname, j in _joints(_urdf(name)).items():
        if j.get("type") == "fixed":
            continue
        lim = j.find("limit")
        assert lim is not None, jname
        assert float(lim.get("velocity")) > 0 and float(lim.get("effort")) > 0, jname
        if j.get("type") != "continuous":
            assert float(lim.get("lower")) < float(lim.get("upper")), jname


@pytest.mark.parametrize("name", ROBOTS)
def test_collisions_are_primitives_and_kept_apart_from_visuals(name):
    for lname, link in _links(_urdf(name)).items():
        for col in link.findall("collision"):
            geom = list(col.find("geometry"))
            assert len(geom) == 1 and geom[0].tag in ("box", "cylinder", "sphere"), lname
            assert col.find("material") is None, lname
        for vis in link.findall("visual"):
            geom = list(vis.find("geometry"))
            assert len(geom) == 1 and geom[0].tag in ("box", "cylinder", "sphere"), lname


@pytest.mark.parametrize("name", ROBOTS)
def test_inertials_are_physical(name):
    for lname, link in _links(_urdf(name)).items():
        if lname == "world":
            continue
        inertial = link.find("inertial")
        assert inertial is not None, f"{lname} has no inertial"
        mass = float(inertial.find("mass").get("value"))
        assert mass > 0, lname
        i = {k: float(v) for k, v in inertial.find("inertia").attrib.items()}
        tensor = np.array([[i["ixx"], i["ixy"], i["ixz"]],
                           [i["ixy"], i["iyy"], i["iyz"]],
                           [i["ixz"], i["iyz"], i["izz"]]])
        moments = np.linalg.eigvalsh(tensor)
        assert moments.min() > 0, f"{lname}: inertia not positive definite {moments}"
        a, b, c = moments
        assert a + b >= c * (1 - 1e-9), f"{lname}: principal moments {moments} break a+b>=c"


@pytest.mark.parametrize("name", ROBOTS)
def test_robot_yaml_matches_urdf(name):
    cfg = _config(name)
    joints, links = _joints(_urdf(name)), _links(_urdf(name))
    assert cfg["base"] == ("omnidirectional" if name == "movo" else "unicycle")
    assert cfg["base_velocity_limits"]["linear"] > 0 and cfg["base_velocity_limits"]["angular"] > 0
    assert cfg["camera_frame"] == "xtion_optical_frame"
    for jname, value in cfg["home"].items():
        j = joints[jname]
        assert j.get("type") != "fixed", jname
        if j.get("type") != "continuous":
            lim = j.find("limit")
            assert float(lim.get("lower")) <= value <= float(lim.get("upper")), jname
    for pname, prim in cfg["self_collision_primitives"].items():
        assert prim["link"] in links, pname
        assert len(prim["a"]) == 3 and len(prim["b"]) == 3 and prim["radius"] > 0, pname
    assert set(cfg["self_collision_primitives"]) >= {"torso", "head"}


@pytest.mark.parametrize("name", ["farming_robot", "tiago_farming"])
def test_tiago_home_is_pal_home(name):
    home = _config(name)["home"]
    pal = [-1.1, 1.4679, 2.714, 1.7095, -1.5708, 1.37, 0.0]
    for side in SIDES:
        assert [home[f"arm_{side}_{k}_joint"] for k in range(1, 8)] == pal
    assert home["torso_lift_joint"] == 0.15


@pytest.mark.parametrize("name", ["farming_robot", "tiago_farming"])
def test_tiago_arm_numbers_are_the_source_ones(name):
    """A few joint origins and limits of robots.md A.2/A.3, read back from the URDF."""
    joints = _joints(_urdf(name))

    def origin(jname):
        o = joints[jname].find("origin")
        return (np.array(o.get("xyz").split(), float), np.array(o.get("rpy").split(), float))

    xyz, rpy = origin("arm_left_1_joint")
    np.testing.assert_allclose(xyz, [0.02556, 0.19, -0.171])
    np.testing.assert_allclose(rpy, [np.pi, 0, np.pi / 2])
    xyz, _ = origin("arm_right_4_joint")
    np.testing.assert_allclose(xyz, [-0.02, -0.027, -0.222])
    xyz, _ = origin("arm_left_5_joint")
    np.testing.assert_allclose(xyz, [0.162, -0.02, -0.027])
    lim = joints["arm_right_3_joint"].find("limit")
    assert float(lim.get("lower")) == -0.7854 and float(lim.get("upper")) == 3.9270
    assert float(lim.get("velocity")) == 2.35
    lim = joints["torso_lift_joint"].find("limit")
    assert (float(lim.get("upper")), float(lim.get("velocity"))) == (0.35, 0.07)


def test_movo_jaco_limits():
    joints = _joints(_urdf("movo"))
    for side in SIDES:
        for k in (1, 3, 5, 7):
            assert joints[f"arm_{side}_{k}_joint"].get("type") == "continuous"
        for k, bound in ((2, 2.238), (4, 2.809), (6, 2.78)):
            lim = joints[f"arm_{side}_{k}_joint"].find("limit")
            assert (float(lim.get("lower")), float(lim.get("upper"))) == (-bound, bound)
        for k in range(1, 8):
            vel = float(joints[f"arm_{side}_{k}_joint"].find("limit").get("velocity"))
            assert vel == (0.691150384 if k <= 4 else 0.921533845)
    lim = joints["torso_lift_joint"].find("limit")
    assert (float(lim.get("lower")), float(lim.get("upper")), float(lim.get("velocity"))) == (
        0.0, 0.472, 0.20)
