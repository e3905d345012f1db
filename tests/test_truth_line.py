"""The robot acts on its own senses: the policy's modules cannot reach ground truth.

The code that decides what the robot does (controller, planning, skills, policy, the sensing
helpers, the waypoint geometry) may not import the world, the simulator, the evaluator or the
truth-based scoring, and may not name the handles through which truth would leak (body ids, the
world object, the simulator client, bunch lists, the runner's plant). ARCHITECTURE.md, "What the
robot knows".
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The modules that decide what the robot does.
POLICY_MODULES = (
    "harvest_sim/harvest/controller.py",
    "harvest_sim/harvest/clik_controller.py",
    "harvest_sim/harvest/planning.py",
    "harvest_sim/harvest/skills.py",
    "harvest_sim/harvest/policy.py",
    "harvest_sim/sensing.py",
    "harvest_sim/robot_profile.py",
    "harvest_sim/planner.py",
    "harvest_sim/harvest/drive.py",
    "harvest_sim/harvest/row_policy.py",
)
#: Modules they may not import (prefix match on the dotted name).
FORBIDDEN_IMPORTS = ("pybullet", "harvest_sim.world", "harvest_sim.harvest.evaluation",
                     "harvest_sim.harvest.episode", "harvest_sim.perception_eval",
                     "harvest_sim.oracle", "harvest_sim.detectors", "harvest_sim.sim.camera",
                     "harvest_sim.sim.robot", "harvest_sim.sim.robot_io")
#: Names through which truth would leak into a decision.
FORBIDDEN_NAMES = {"world", "_world", "body_id", "body", "bunches", "truth", "ground_truth",
                   "client", "plant", "runner", "grasping", "seg_body", "seg_link", "cut_point",
                   "bunch_speed"}


def truth_leaks(path: Path) -> list[str]:
    """Every forbidden import and name in ``path`` (file:line what)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        modules: list[str] = []
        if isinstance(node, ast.Import):
            modules = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            modules = [node.module]
        for mod in modules:
            if any(mod == f or mod.startswith(f + ".") for f in FORBIDDEN_IMPORTS):
                found.append(f"{path.name}:{node.lineno} imports {mod}")
        name = node.attr if isinstance(node, ast.Attribute) else \
            node.id if isinstance(node, ast.Name) else \
            node.arg if isinstance(node, ast.arg) else None
        if name in FORBIDDEN_NAMES:
            found.append(f"{path.name}:{node.lineno} names {name!r}")
    return found


@pytest.mark.parametrize("module", POLICY_MODULES)
def test_the_policy_cannot_see_ground_truth(module: str) -> None:
    leaks = truth_leaks(ROOT / module)
    assert not leaks, "ground truth within the policy's reach:\n" + "\n".join(leaks)


def test_the_checker_sees_a_leak(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("from harvest_sim.world.scene import World\n"
                   "def f(robot):\n    return robot._world.truth(0).cut_point\n")
    leaks = truth_leaks(bad)
    assert any("imports harvest_sim.world.scene" in x for x in leaks)
    assert any("'_world'" in x for x in leaks) and any("'truth'" in x for x in leaks)


def test_robot_io_gives_no_world_out() -> None:
    """The robot's interface keeps the world private: no public attribute or method returns it,
    and its camera frames carry no segmentation."""
    from harvest_sim.sim.robot_io import RobotIO

    public = [n for n in vars(RobotIO) if not n.startswith("_")]
    assert not set(public) & FORBIDDEN_NAMES, public
    source = (ROOT / "harvest_sim/sim/robot_io.py").read_text(encoding="utf-8")
    assert "to_rgbd(" in source  # frames leave as perception.RgbdFrame (RGB, depth, K, pose)
