"""The HQP on controller states of the harvest where DAQP used to fail a lower level.

``data/harvest_hqp_states.npz`` holds 20 states each of harvest_single_arm and harvest_dual_arm
seed 0 (q_d and every controller parameter by name), taken evenly from the 247 and 308 steps on
which the controller of commit 10b5de5 (frozen rows on locked DoFs, bands not nested, no proximal
term) reported "constraint violation ... > 1e-4" for the swivel or posture level and kept the
operational level's solution (best effort). The hierarchy below is the harvest's
(harvest_sim/episode.py) rebuilt from control alone: limits > deck wall and self-collision >
joint accelerations > operational tasks > swivel > rest posture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from control.hqp import Hierarchy, HqpController, Level
from control.kinematics import RobotModel
from control.tasks import (
    Coordinated,
    DofSwitch,
    JointAccelerationLimits,
    JointPositionLimits,
    JointVelocityLimits,
    Point,
    PoseTask,
    Posture,
    SelfCollision,
    Swivel,
    Uncoordinated,
    VirtualWall,
    forearm_pairs,
    seed_self_collision_pairs,
)

DATA = Path(__file__).parent / "data" / "harvest_hqp_states.npz"


def harvest_hierarchy(model, dual: bool) -> Hierarchy:
    """The harvest's levels and task names (values come from the stored parameters)."""
    joints = [n for n in model.zeta_names if n in model.q_names and not n.startswith("base_")]
    wall_points = [Point(f) for s in ("left", "right")
                   for f in (model.elbow_frame(s), model.wrist_frame(s), model.tcp_frame(s))]
    pairs = seed_self_collision_pairs(model) + (forearm_pairs(model, 0.03) if dual else [])
    return Hierarchy([
        Level([JointPositionLimits(), JointVelocityLimits(), DofSwitch(locked=("base",))],
              name="limits"),
        Level([VirtualWall("deck_wall", [[0, 0, 0.3], [1, 0, 0.3], [0, 1, 0.3]], wall_points,
                           frame="base_link"),
               SelfCollision("self_collision", pairs)], name="safety"),
        Level([JointAccelerationLimits(names=joints)], name="smoothness"),
        Level([PoseTask("right_pose", model.tcp_frame("right")), Uncoordinated("uncoordinated"),
               Coordinated("coordinated"), Posture("ready", joints=joints)], name="operational"),
        Level([Swivel("swivel_left", "left"), Swivel("swivel_right", "right")], name="swivel"),
        Level([Posture("rest", joints=joints)], name="posture"),
    ])


@pytest.fixture(scope="module")
def model():
    return RobotModel.load("farming_robot")


@pytest.mark.parametrize("mode", ["single", "dual"])
def test_every_level_is_solved_where_daqp_used_to_fail_one(model, mode):
    data = np.load(DATA)
    names = [str(n) for n in data[f"{mode}:param_names"]]
    states = data[f"{mode}:q_d"]
    # DAQP alone (no fallback backend re-solving what it fails)
    ctrl = HqpController(model, harvest_hierarchy(model, mode == "dual"), band=1e-7,
                         best_effort_from=4, fallback_solver=None)
    assert ctrl.param_names == names
    plain = HqpController(model, harvest_hierarchy(model, mode == "dual"), band=1e-7,
                          best_effort_from=4, prox=0.0, fallback_solver=None)
    failed_plain = 0
    for k, q_d in enumerate(states):
        params = {n: data[f"{mode}:p:{n}"][k] for n in names}
        res = ctrl.step(q_d, params)
        assert res.ok and res.failed_level is None, (k, res.status)
        failed_plain += plain.step(q_d, params).failed_level is not None
        # strict priority held: the operational task's residual is the one its own level
        # reaches (the levels below moved ζ only inside the frozen bands)
        with ctrl.scratch():
            ctrl.set_params({"swivel_left.enabled": 0.0, "swivel_right.enabled": 0.0,
                             "rest.enabled": 0.0})
            top = ctrl.step(q_d)
        assert res.level_slack_norms[3] == pytest.approx(top.level_slack_norms[3], abs=1e-6)
    assert not ctrl.level_failures.any()
    # without the proximal term (fixed columns eliminated and bands nested all the same) DAQP
    # still misses a level on some of these states: the fixture keeps covering the problem
    assert failed_plain > 0


@pytest.mark.parametrize("mode", ["single", "dual"])
def test_the_fallback_backend_solves_the_levels_daqp_misses(model, mode):
    """Without the proximal term DAQP misses a level on some of these harvest states; with the
    qpOASES fallback (the default) every step solves every level, and the fallback counts them."""
    data = np.load(DATA)
    names = [str(n) for n in data[f"{mode}:param_names"]]
    ctrl = HqpController(model, harvest_hierarchy(model, mode == "dual"), band=1e-7,
                         best_effort_from=4, prox=0.0)
    for k, q_d in enumerate(data[f"{mode}:q_d"]):
        res = ctrl.step(q_d, {n: data[f"{mode}:p:{n}"][k] for n in names})
        assert res.ok and res.failed_level is None, (k, res.status)
    assert not ctrl.level_failures.any() and ctrl.best_effort_steps == 0
    assert ctrl.fallback_steps > 0
