"""While the fingers close on a stem, the arm's redundancy is held (motion.hold_redundancy_at_stem).

The posture level pulls the joints towards the segment's IK posture in the null space of the tool
tasks; on dual-arm seed 814 that spun the wrist roll at its speed limit while the pads met the
stem, and the contact kicked it to 1.03x the limit. Held, the joints stay where the controller is.
"""

from __future__ import annotations

import numpy as np
import pytest
from one_bunch import one_bunch_episode

_HARVEST = """\
  mode: single_arm
  motion: {hold_redundancy_at_stem: true}
"""


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    with one_bunch_episode(tmp_path_factory.mktemp("hold"), "hold_redundancy", _HARVEST) as ep:
        yield ep


def _pull_posture(episode) -> np.ndarray:
    """Rest target with the right forearm and wrist rolls turned against each other [rad]."""
    s, m = episode.skills, episode.model
    ref = np.asarray(s.robot.q_d, float).copy()
    ref[m.q_index("arm_right_5_joint")] += 0.5
    ref[m.q_index("arm_right_7_joint")] -= 0.5
    ref[m.q_index("arm_right_3_joint")] += 0.3
    return ref[episode.controller.joint_idx]


def _arm_motion(episode, run) -> tuple[float, float]:
    """(largest joint change of q_d over the right arm [rad], tool drift [m]) during ``run()``."""
    s, m = episode.skills, episode.model
    arm = [m.q_index(f"arm_right_{k}_joint") for k in range(1, 8)]
    q0 = np.asarray(s.robot.q_d, float).copy()
    tool0 = s.tool_pose("right")[:3, 3].copy()
    run()
    q1 = np.asarray(s.robot.q_d, float)
    return float(np.max(np.abs(q1[arm] - q0[arm]))), float(
        np.linalg.norm(s.tool_pose("right")[:3, 3] - tool0))


def test_the_posture_level_moves_the_redundancy_unless_it_is_held(episode):
    s = episode.skills
    s.hold_here()
    s.u.rest_target = _pull_posture(episode)
    moved, drift = _arm_motion(episode, lambda: s.hold(0.4))
    assert moved > 0.02 and drift < 2e-3  # null-space motion: the joints turn, the tool stays
    s.u.rest_target = _pull_posture(episode)
    s.hold_redundancy()
    held, drift = _arm_motion(episode, lambda: s.hold(0.4))
    assert held < 0.1 * moved and drift < 2e-3


def test_closing_the_fingers_holds_the_redundancy(episode):
    s = episode.skills
    s.hold_here()
    s.u.rest_target = _pull_posture(episode)
    q_start = np.asarray(s.robot.q_d, float)[episode.controller.joint_idx].copy()
    held, _ = _arm_motion(episode, lambda: s.close_and_sense("right"))
    np.testing.assert_array_equal(s.u.rest_target, q_start)
    assert held < 5e-3
    s.open_fingers("right")
