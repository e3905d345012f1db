"""Dual arm, over the crate: with ``dual_arm.park_before_release`` the supporting tool reaches
its park pose before the harvesting tool descends to let go (movo_harvest_coordinated seed 0: it
left during a 0.21 m descent, the bunch came down on it and went off the crate with it)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from harvest_sim.harvest.policy import HarvestPolicy
from harvest_sim.harvest.skills import Skills
from harvest_sim.planner import Pose, Waypoint
from harvest_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


class FakeSkills:
    """Records the motions the policy asks for (no robot); the support's own moves are the
    real skills'."""

    drop_support = Skills.drop_support
    move_support = Skills.move_support

    def __init__(self, cfg) -> None:
        self.cfg = cfg
        self.calls: list[tuple] = []
        self.ctl = SimpleNamespace(dual=True)
        self.regulator = None
        self.phase = ""
        self.dt = 0.01

    def move(self, wp, reference=None, timeout_s=None, watch=None, lead=None) -> None:
        self.calls.append(("move", wp.name, wp.right, wp.left))

    def move_or_stop(self, wp, reference=None, lead=None) -> None:
        self.move(wp, reference, lead=lead)

    def move_or_recover(self, wp, ref, watch=None, lead=None) -> None:
        self.calls.append(("transit", wp.name, lead))

    def tool_pose(self, side: str) -> np.ndarray:
        return np.eye(4)

    def open_fingers(self, side: str, wait: bool = True) -> None:
        self.calls.append(("open", side))

    def hold(self, duration_s: float, until=None) -> bool:
        return True


def _carry(park_first: bool) -> tuple[list[tuple], Pose]:
    cfg = load_scenario(ROOT / "scenarios" / "movo_harvest_coordinated.yaml").harvest
    cfg = cfg.model_copy(update={"dual_arm": cfg.dual_arm.model_copy(
        update={"park_before_release": park_first})})
    skills = FakeSkills(cfg)
    policy = HarvestPolicy(skills, None, None, cfg, 0.05, [], None)
    over = Pose.from_matrix(np.eye(3), [0.0, -0.5, 1.1])
    park = Pose.from_matrix(np.eye(3), [-0.3, -0.5, 0.8])
    names = ("pre_grasp", "grasp", "post_grasp", "pre_release")
    wps = [Waypoint(n, over, over, True, 0.04, 0.06) for n in names]
    wps.append(Waypoint("release", over, park, False, 0.04, 0.06, action="release"))
    plan = SimpleNamespace(waypoints=wps, postures=[None] * len(wps))
    policy._carry(plan, watch=lambda: None)
    return skills.calls, park


def test_the_support_reaches_its_park_pose_before_the_descent() -> None:
    calls, park = _carry(True)
    names = [c[1] if c[0] != "open" else "open" for c in calls]
    assert names == ["post_grasp", "pre_release", "support_away", "support_park", "release",
                     "open"]
    parked = calls[names.index("support_park")]
    assert parked[2] is None and parked[3] is park  # the harvesting tool holds, the left goes
    assert calls[names.index("release")][2] == ("right",)


def test_without_it_the_support_leaves_during_the_descent() -> None:
    calls, _ = _carry(False)
    names = [c[1] if c[0] != "open" else "open" for c in calls]
    assert names == ["post_grasp", "pre_release", "support_away", "release", "open"]
