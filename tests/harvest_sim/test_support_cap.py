"""The dual arm's supporting tool under a force cap (harvest.dual_arm.support_max_weight_share).

The support's height follows its wrist load through a slow admittance; a bunch that swings onto
it in a fast transport is squeezed between the tools faster than that admittance can follow
(unseen dual-arm seed 963: 17.8 N on a 7.3 N bunch, the harvesting wrist 4 % over its speed
limit). With the cap, a load above the bunch's weight makes the support drop away at
``support_retreat_mps``. The wrist loads are what the robot senses (its gripper readings),
replaced here by fixed readings.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from one_bunch import one_bunch_episode

_HARVEST = """\
  mode: single_arm
  dual_arm: {support_max_weight_share: 1.0}
"""
WEIGHT_N = 7.3   # the harvesting wrist's load after the cut


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    with one_bunch_episode(tmp_path_factory.mktemp("cap"), "support_cap", _HARVEST) as ep:
        yield ep


def _heights(episode, monkeypatch, left_n: float, right_n: float, cap: bool, ticks: int = 10):
    """The support target's height change [m] per call of the regulator over ``ticks`` calls
    with the wrist loads fixed at ``left_n`` and ``right_n`` [N]."""
    policy = episode.policy
    readings = {"left": SimpleNamespace(wrist_load_n=left_n),
                "right": SimpleNamespace(wrist_load_n=right_n)}
    monkeypatch.setattr(policy.s.robot, "gripper", lambda side: readings[side])
    if not cap:
        dual = policy.cfg.dual_arm.model_copy(update={"support_max_weight_share": None})
        monkeypatch.setattr(policy, "cfg", policy.cfg.model_copy(update={"dual_arm": dual}))
    regulate = policy._support_regulator(WEIGHT_N)
    u = episode.skills.u.copy()
    u.coordinated = True
    start = u.poses["left"].copy()
    z = []
    for _ in range(ticks):
        regulate(u)
        z.append(u.poses["left"][2, 3] - start[2, 3])
        assert np.array_equal(u.poses["left"][:2], start[:2])   # only the height moves
    return np.diff([0.0, *z])


def test_a_squeezing_support_drops_away_at_the_retreat_rate(episode, monkeypatch) -> None:
    dt = episode.skills.dt
    # 17.8 N on the support, more than the 7.3 N bunch weighs: away at 0.2 m/s
    steps = _heights(episode, monkeypatch, 17.8, 10.3, cap=True)
    np.testing.assert_allclose(steps, -0.2 * dt, rtol=0, atol=1e-12)


def test_below_the_cap_the_support_follows_its_admittance(episode, monkeypatch) -> None:
    d, dt = episode.policy.cfg.dual_arm, episode.skills.dt
    left, right = 5.0, 3.0   # touching, under the weight: the admittance towards the share
    steps = _heights(episode, monkeypatch, left, right, cap=True)
    expected = -d.support_admittance_m_per_ns * (left - d.support_share * (left + right)) * dt
    np.testing.assert_allclose(steps, expected, rtol=0, atol=1e-12)


def test_without_the_cap_a_squeeze_only_meets_the_admittance(episode, monkeypatch) -> None:
    d, dt = episode.policy.cfg.dual_arm, episode.skills.dt
    steps = _heights(episode, monkeypatch, 17.8, 10.3, cap=False)
    expected = -d.support_admittance_m_per_ns * (17.8 - d.support_share * 28.1) * dt
    np.testing.assert_allclose(steps, expected, rtol=0, atol=1e-12)
    assert abs(expected) < 0.2 * dt / 20   # twenty times slower than the capped retreat
