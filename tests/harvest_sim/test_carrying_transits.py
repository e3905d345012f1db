"""Transits with a cut bunch in the hand (harvest.motion, harvest.dual_arm).

- ``motion.pre_release_stall_accept_m``: a pre-release over the crate that stalls near its pose
  is left where the tool stopped (the descent starts there) instead of a joint-space recovery
  with the bunch in the hand (movo_harvest_coordinated seed 1707: a 3.9 s recovery from 5 cm
  short swung a tool 0.31 m towards the row and the fingers lost the bunch).
- ``dual_arm.support_drop_before_joint_moves``: before a joint-space move with the bunch in the
  hand the supporting tool drops out from under it and the move's goal keeps it that much lower
  (a joint line holds no relative pose between the tools: seeds 1700, 1702 and 1708, the
  support pushed the bunch out of the pinch). Neither is set by a scenario (README status)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from one_bunch import one_bunch_episode

from harvest_sim.harvest.skills import Abandon, Rollout, Skills
from harvest_sim.planner import Pose, Waypoint
from harvest_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
ACCEPT_M = 0.05
_HARVEST = f"""\
  mode: single_arm
  motion: {{pre_release_stall_accept_m: {ACCEPT_M}}}
"""


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    with one_bunch_episode(tmp_path_factory.mktemp("carrying"), "carrying_transits",
                           _HARVEST) as ep:
        yield ep


def _stalled_pre_release(episode, monkeypatch, goal_offset_m: float,
                         rollout_short_m: float) -> list[str]:
    """A pre-release ``goal_offset_m`` to the side of the tool (at the ready pose) whose rollout
    stalls ``rollout_short_m`` short and whose Cartesian move stalls where the tool is; returns
    the phases of the joint-space moves it made."""
    s = episode.skills
    s.move_ready()
    tool = s.tool_pose("right")
    goal = Pose.from_matrix(tool[:3, :3], tool[:3, 3] + [goal_offset_m, 0.0, 0.0])
    th = episode.cfg.thresholds
    wp = Waypoint("pre_release", goal, None, False, th.transit_position_m, th.transit_orientation)
    monkeypatch.setattr(s, "roll_out", lambda *a, **k: Rollout(arrives=False,
                                                               shortfall_m=rollout_short_m))

    def stalls(*args, **kwargs) -> None:
        raise Abandon("timeout", "pre_release not reached (test)")

    joint_moves: list[str] = []
    monkeypatch.setattr(s, "move", stalls)
    monkeypatch.setattr(s, "move_joints", lambda goal, phase, *a, **k: joint_moves.append(phase))
    monkeypatch.setattr(s.planning, "recovery_posture", lambda wp, ref, q: ref)
    s.move_or_recover(wp, episode.ready_q)
    return joint_moves


def test_a_pre_release_stalled_near_its_pose_is_left_where_it_stopped(episode, monkeypatch):
    s = episode.skills
    before = s.pre_releases_accepted
    assert _stalled_pre_release(episode, monkeypatch, 0.03, 0.03) == []
    assert s.pre_releases_accepted == before + 1


def test_a_pre_release_stalled_farther_gets_its_joint_space_recovery(episode, monkeypatch):
    s = episode.skills
    before = s.pre_releases_accepted
    # the rollout stops near it, the real move farther than the limit: a recovery after the stall
    assert _stalled_pre_release(episode, monkeypatch, 0.08, 0.03) == ["pre_release_recovery"]
    # the rollout stops farther than the limit: in joint space from the start
    assert _stalled_pre_release(episode, monkeypatch, 0.08, 0.08) == ["pre_release_joint_space"]
    assert s.pre_releases_accepted == before


class _Carrier:
    """The support's moves of the real skills on a recorder (no robot): the left tool at a fixed
    pose, the moves recorded with the regulator in force during each."""

    support_clear_for_joint_move = Skills.support_clear_for_joint_move
    drop_support = Skills.drop_support
    move_support = Skills.move_support
    LEFT = np.array([0.1, -0.5, 1.0])

    def __init__(self, cfg, carrying: bool, dual: bool) -> None:
        self.cfg, self.carrying = cfg, carrying
        self.ctl = SimpleNamespace(dual=dual)
        self.regulator = "support regulator"
        self.moves: list[tuple] = []

    def tool_pose(self, side: str) -> np.ndarray:
        pose = np.eye(4)
        pose[:3, 3] = self.LEFT
        return pose

    def move_or_stop(self, wp, reference=None, lead=None) -> None:
        self.moves.append((wp, self.regulator))


def _coordinated_harvest(drop_first: bool):
    cfg = load_scenario(ROOT / "scenarios" / "movo_harvest_coordinated.yaml").harvest
    return cfg.model_copy(update={"dual_arm": cfg.dual_arm.model_copy(
        update={"support_drop_before_joint_moves": drop_first})})


def _pre_release() -> Waypoint:
    right = Pose.from_matrix(np.eye(3), [0.2, -0.55, 1.2])
    left = Pose.from_matrix(np.eye(3), [0.2, -0.55, 0.95])
    return Waypoint("pre_release", right, left, True, 0.02, 0.05)


def test_the_support_drops_before_a_joint_move_with_the_bunch_and_the_goal_keeps_it_low():
    cfg = _coordinated_harvest(True)
    drop = cfg.dual_arm.support_drop_m
    carrier = _Carrier(cfg, carrying=True, dual=True)
    wp = _pre_release()
    out = carrier.support_clear_for_joint_move(wp)
    (moved, regulator), = carrier.moves
    assert moved.right is None  # the harvesting tool holds the bunch where it is
    np.testing.assert_allclose(moved.left.position, _Carrier.LEFT - [0.0, 0.0, drop])
    assert regulator is None and carrier.regulator == "support regulator"
    np.testing.assert_allclose(out.left.position, wp.left.position - [0.0, 0.0, drop])
    np.testing.assert_array_equal(out.left.rotation, wp.left.rotation)
    assert out.right is wp.right and out.name == wp.name


@pytest.mark.parametrize(("drop_first", "carrying", "dual"),
                         [(False, True, True), (True, False, True), (True, True, False)])
def test_no_drop_without_the_option_a_bunch_or_a_second_arm(drop_first, carrying, dual):
    carrier = _Carrier(_coordinated_harvest(drop_first), carrying=carrying, dual=dual)
    wp = _pre_release()
    assert carrier.support_clear_for_joint_move(wp) is wp
    assert carrier.moves == []
