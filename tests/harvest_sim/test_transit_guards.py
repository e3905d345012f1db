"""Two guards of the transits (harvest.motion): the move to the ready posture made Cartesian first
(``ready_cartesian_first``), and a pre-grasp that the controller's rollout stops far short of
given up before the robot moves (``pre_grasp_stall_abandon_m``).

movo_harvest_coordinated seed 0: a straight joint line from a posture with the supporting tool
under the harvesting one brought the tools inside their safety sets, and the ready moves stayed
stuck there until their timeouts (15-36 s); a pre-grasp stalled 4 cm short, its joint-space
recovery crossed the arms, and every later grasp timed out."""

from __future__ import annotations

import numpy as np
import pytest
from one_bunch import one_bunch_episode

from harvest_sim.harvest.skills import StallPredicted
from harvest_sim.planner import Pose, Waypoint

_HARVEST = """\
  mode: single_arm
  motion: {ready_cartesian_first: true, pre_grasp_stall_abandon_m: 0.02}
"""


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    with one_bunch_episode(tmp_path_factory.mktemp("guards"), "transit_guards", _HARVEST) as ep:
        yield ep


def _away(episode) -> np.ndarray:
    """The ready posture with the right arm's shoulder and elbow turned [rad]."""
    m = episode.model
    q = np.asarray(episode.ready_q, float).copy()
    q[m.q_index("arm_right_1_joint")] += 0.25
    q[m.q_index("arm_right_4_joint")] -= 0.25
    return q


def test_the_ready_move_goes_cartesian_first_then_reaches_the_ready_posture(episode):
    s = episode.skills
    idx = episode.controller.joint_idx
    s.move_joints(_away(episode), "away")
    assert s.phase_time.get("ready_transit", 0.0) == 0.0
    tool_ready = episode.model.frame_pose(episode.controller.tcp["right"], episode.ready_q)
    s.move_ready()
    assert s.phase_time.get("ready_transit", 0.0) > 0.0
    q = episode.robot.joint_state()
    assert float(np.max(np.abs(q[idx] - episode.ready_q[idx]))) < \
        episode.cfg.motion.ready_tolerance
    assert float(np.linalg.norm(s.tool_pose("right")[:3, 3] - tool_ready[:3, 3])) < 0.01


def test_without_the_option_the_ready_move_is_one_joint_line(episode):
    s = episode.skills
    s.move_joints(_away(episode), "away")
    before = s.phase_time.get("ready_transit", 0.0)
    cfg = s.cfg
    s.cfg = cfg.model_copy(update={"motion": cfg.motion.model_copy(
        update={"ready_cartesian_first": False})})
    try:
        s.move_ready()
    finally:
        s.cfg = cfg
    assert s.phase_time.get("ready_transit", 0.0) == before


def test_a_pre_grasp_far_beyond_the_rollout_is_given_up_before_the_robot_moves(episode):
    s = episode.skills
    s.move_ready()
    q_before = np.asarray(s.robot.q_d, float).copy()
    t_before = s.t
    tool = s.tool_pose("right")
    # 1.5 m ahead of the tool: beyond the arm's reach, the rollout stops far short
    goal = Pose.from_matrix(tool[:3, :3], tool[:3, 3] + [0.0, 1.5, 0.0])
    th = episode.cfg.thresholds
    wp = Waypoint("pre_grasp", goal, None, False, th.transit_position_m, th.transit_orientation)
    with pytest.raises(StallPredicted, match="not tried") as info:
        s.move_or_recover(wp, episode.ready_q)
    assert info.value.outcome == "timeout"
    np.testing.assert_array_equal(np.asarray(s.robot.q_d, float), q_before)
    assert s.t == t_before  # no tick: the robot never moved


def _recovery_peak(episode, carrying: bool) -> tuple[float, float]:
    """(the recovery speed fraction, the peak |q̇_d|/q̇_max) of a joint-space recovery from the
    ready posture to :func:`_away`, with or without a bunch in the hand."""
    s = episode.skills
    m, idx = episode.model, episode.controller.joint_idx
    s.move_ready()
    s.carrying = carrying
    steps = [np.asarray(s.robot.q_d, float).copy()]
    orig_tick = s.tick

    def tick(*args, **kwargs):
        ctx = orig_tick(*args, **kwargs)
        steps.append(np.asarray(s.robot.q_d, float).copy())
        return ctx

    s.tick = tick
    try:
        frac = s._recovery_speed()
        s.move_joints(_away(episode), "away_recovery", 5.0, frac, trapezoid=True)
    finally:
        s.tick = orig_tick
        s.carrying = False
    rates = np.abs(np.diff(np.array(steps)[:, idx], axis=0)) / s.dt / m.qdot_max[idx]
    return frac, float(rates.max())


def test_a_recovery_with_a_bunch_in_the_hand_moves_at_its_own_speed(episode):
    """``motion.carrying_recovery_speed_fraction``: a joint-space recovery while carrying peaks at
    that fraction of the speed limits, an empty-handed one at ``recovery_speed_fraction``."""
    s = episode.skills
    cfg = s.cfg
    s.cfg = cfg.model_copy(update={"motion": cfg.motion.model_copy(
        update={"carrying_recovery_speed_fraction": 0.3})})
    try:
        carrying, empty = _recovery_peak(episode, True), _recovery_peak(episode, False)
    finally:
        s.cfg = cfg
    assert carrying[0] == 0.3 and empty[0] == cfg.motion.recovery_speed_fraction
    assert carrying[1] == pytest.approx(0.3, abs=0.03)
    # the empty-handed one is faster (its 0.8 is not reached on this short move: the trapezoid's
    # acceleration limit)
    assert empty[1] > 1.5 * carrying[1]
