"""What keeps a harvest cycle short: planning around the slowest joint, and the stall fallbacks.

A bunch near the right arm's reach (single-arm seed 0, its rightmost bunch): without these
choices the grasp posture raised the torso lift (0.07 m/s) 0.12 m over the 0.12 m approach (1.7 s
of lift motion in a 0.5 s segment) and the crate-side postures lowered it 0.17 m again (a 2.6 s
joint-space transport). A transit the controller's rollout does not reach goes in joint space to
the nearer of two postures; with the dual arm's support regulator it is still rolled out. The
tests check postures and decisions, not times on a clock.
"""

from __future__ import annotations

import numpy as np
import pytest
from one_bunch import one_bunch_episode

from control.spatial import matrix_to_quat, quat_error
from harvest_sim.harvest.planning import BOX_SIDE, PlanCache

# the single-arm scenario's geometry (robot placement, crate), one bunch, small images
_HARVEST = """\
  mode: single_arm
  prerelease_height_m: 0.12
"""
#: the scan's estimate of single-arm seed 0's rightmost bunch (world) [m] and its length [m]
FAR_CUT_POINT = np.array([0.758, -0.2018, 1.5071])
FAR_LENGTH_M = 0.195
#: the torso lift where that candidate started (the crate-side motions before it had lowered
#: it to near its lower limit) [m]
START_LIFT_M = 0.011


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    with one_bunch_episode(tmp_path_factory.mktemp("slow"), "slow_joint", _HARVEST) as ep:
        yield ep


def _plan(episode, **ik):
    planning = episode.planning
    saved = planning.ik_cfg
    planning.ik_cfg = saved.model_copy(update=ik)
    try:
        q = np.asarray(episode.ready_q, float).copy()
        q[episode.model.q_index(episode.profile.lift)] = START_LIFT_M
        return planning.plan(FAR_CUT_POINT, episode.crate(0), FAR_LENGTH_M, q, PlanCache())
    finally:
        planning.ik_cfg = saved


def _reaches(episode, wp, q) -> bool:
    pose = episode.model.frame_pose(episode.controller.tcp["right"], q)
    e_p = np.linalg.norm(pose[:3, 3] - wp.right.position)
    e_o = np.linalg.norm(quat_error(wp.right.quat, matrix_to_quat(pose[:3, :3])))
    return bool(e_p < 2e-3 and e_o < 2e-3)


def _lift(episode, q) -> float:
    return float(q[episode.model.q_index(episode.profile.lift)])


def test_near_the_reach_the_approach_is_the_arms_not_the_lifts(episode) -> None:
    jt = episode.controller.joint_time
    limit = episode.planning.ik_cfg.approach_max_joint_time_s
    assert limit == pytest.approx(0.5)
    old = _plan(episode, approach_max_joint_time_s=None, lift_held_alternative=False)
    # the case exists: solved from the pre-grasp posture, the grasp one raises the lift
    assert jt(old.postures[0], old.postures[1]) > limit
    assert _lift(episode, old.postures[1]) - _lift(episode, old.postures[0]) > 0.05
    new = _plan(episode)
    pre, grasp = new.postures[0], new.postures[1]
    assert _lift(episode, pre) == pytest.approx(_lift(episode, grasp), abs=1e-9)
    assert jt(pre, grasp) < jt(old.postures[0], old.postures[1])
    # the same tool poses, with the IK's clearances
    assert [w.name for w in new.waypoints] == [w.name for w in old.waypoints]
    assert _reaches(episode, new.waypoints[0], pre)
    assert float(np.min(episode.planning.constraints(False)(pre)[0])) >= -1e-3
    assert new.solutions["pre_grasp"][1] is pre


def test_crate_side_postures_keep_the_lift_where_the_arm_reaches(episode) -> None:
    jt = episode.controller.joint_time

    def crate_side(plan):
        names = [w.name for w in plan.waypoints]
        k = names.index("post_grasp")
        chain = plan.postures[k:]
        return (sum(jt(a, b) for a, b in zip(chain, chain[1:])),
                sum(abs(_lift(episode, b) - _lift(episode, a)) for a, b in zip(chain, chain[1:])),
                [(w, q) for w, q in zip(plan.waypoints, plan.postures) if w.name in BOX_SIDE])

    t_old, lift_old, _ = crate_side(_plan(episode, lift_held_alternative=False))
    t_new, lift_new, postures = crate_side(_plan(episode))
    assert t_new < t_old
    assert lift_new < lift_old
    assert lift_old > 0.05   # the case exists: the IK alone moves the lift on the crate side
    constraints = episode.planning.constraints(True)
    for wp, q in postures:
        assert _reaches(episode, wp, q), wp.name
        assert float(np.min(constraints(q)[0])) >= -1e-3, wp.name


def test_lift_held_keeps_the_lift_and_is_used_only_when_nearer(episode) -> None:
    planning, jt = episode.planning, episode.controller.joint_time
    plan = _plan(episode, lift_held_alternative=False)
    names = [w.name for w in plan.waypoints]
    k = names.index("transport")
    prev, found, wp = plan.postures[k - 1], plan.postures[k], plan.waypoints[k]
    held = planning.lift_held(wp, prev, found, free_left=True)
    if held is not found:
        assert _lift(episode, held) == pytest.approx(_lift(episode, prev), abs=1e-9)
        assert jt(prev, held) < jt(prev, found)
        assert _reaches(episode, wp, held)
    # a posture already nearer than any lift-held one is kept
    assert planning.lift_held(wp, found, found, free_left=True) is found
    saved = planning.ik_cfg
    planning.ik_cfg = saved.model_copy(update={"lift_held_alternative": False})
    try:
        assert planning.lift_held(wp, prev, found, free_left=True) is found
    finally:
        planning.ik_cfg = saved


def test_a_predicted_stall_goes_in_joint_space_to_the_nearer_posture(episode, monkeypatch) -> None:
    """When the controller's rollout does not reach a transit waypoint, the joint-space motion
    goes to a posture solved from where the arm is when that is nearer than the planned one (the
    arm may have left the planned branch on the way there)."""
    from harvest_sim.harvest.skills import Rollout
    from harvest_sim.planner import Pose, Waypoint

    skills, planning, jt = episode.skills, episode.planning, episode.controller.joint_time
    q_now = np.asarray(episode.robot.q_d, float).copy()
    tool = episode.model.frame_pose(episode.controller.tcp["right"], q_now)
    wp = Waypoint("transport", Pose.from_matrix(tool[:3, :3], tool[:3, 3] + [0.0, 0.0, -0.03]),
                  None, False, 0.02, 0.05)
    # the planned posture: the same tool pose with the torso turned 0.6 rad (1.2 s at the
    # torso yaw's 0.5 rad/s), the arm on another branch
    yaw = episode.model.q_index("torso_yaw_joint")
    start = q_now.copy()
    start[yaw] += 0.6
    res = planning.solve(wp, start, start, True, free_left=True, held=("torso_yaw_joint",))
    assert res.converged
    far = res.q
    assert jt(q_now, far) > 1.0
    goals = []
    monkeypatch.setattr(skills, "roll_out", lambda wp, ref, lead=None: Rollout(arrives=False))
    monkeypatch.setattr(skills, "move_joints", lambda goal, *args, **kwargs: goals.append(goal))
    skills.move_or_recover(wp, far)
    (goal,) = goals
    assert jt(q_now, goal) < jt(q_now, far)
    assert _reaches(episode, wp, goal)
    motion = skills.cfg.motion
    monkeypatch.setattr(skills, "cfg", skills.cfg.model_copy(update={
        "motion": motion.model_copy(update={"joint_space_from_here": False})}))
    skills.move_or_recover(wp, far)
    assert goals[-1] is far


def test_a_rollout_counts_the_arrival_of_the_leading_tool_only(episode) -> None:
    """A release ends when the harvesting tool is there (the other goes on to its park pose):
    the rollout that predicts a stall asks the same of the tools it rolls out."""
    from harvest_sim.planner import Pose, Waypoint

    skills = episode.skills
    q_now = np.asarray(episode.robot.q_d, float).copy()
    right, left = episode.model.frame_poses([episode.controller.tcp[s] for s in ("right", "left")],
                                            q_now)
    # single arm: the left arm is locked, so its tool never reaches a target 5 cm away
    wp = Waypoint("release", Pose.from_matrix(right[:3, :3], right[:3, 3] + [0.0, 0.0, -0.03]),
                  Pose.from_matrix(left[:3, :3], left[:3, 3] + [0.0, 0.05, 0.0]), False, 0.01,
                  0.03, action="release")
    assert not skills.roll_out(wp, q_now).arrives
    assert skills.roll_out(wp, q_now, lead=("right",)).arrives


def test_a_regulated_transit_is_rolled_out_and_a_predicted_stall_goes_in_joint_space(
        episode, monkeypatch) -> None:
    """Dual arm, carrying: the support follows its wrist load (a regulator), so the rollout is
    not replayed, but a stall it predicts still sends the transit into joint space at once
    instead of after the stalled segment and ``motion.transit_stall_s``."""
    from harvest_sim.harvest.skills import InputRegulator, Rollout
    from harvest_sim.planner import Pose, Waypoint

    skills = episode.skills
    q_now = np.asarray(episode.robot.q_d, float).copy()
    tool = episode.model.frame_pose(episode.controller.tcp["right"], q_now)
    wp = Waypoint("transport", Pose.from_matrix(tool[:3, :3], tool[:3, 3] + [0.0, 0.0, -0.03]),
                  None, False, 0.02, 0.05)
    calls: list[str] = []
    monkeypatch.setattr(skills, "regulator", InputRegulator(lambda u: None))
    monkeypatch.setattr(skills, "roll_out",
                        lambda wp, ref, lead=None: calls.append("roll_out") or Rollout(arrives=False))
    monkeypatch.setattr(skills, "move_joints", lambda goal, phase, *a, **k: calls.append(phase))
    monkeypatch.setattr(skills, "move", lambda *a, **k: calls.append("move"))
    skills.move_or_recover(wp, q_now)
    assert calls == ["roll_out", "transport_joint_space"]
    calls.clear()
    motion = skills.cfg.motion
    monkeypatch.setattr(skills, "cfg", skills.cfg.model_copy(update={
        "motion": motion.model_copy(update={"predict_regulated_stalls": False})}))
    skills.move_or_recover(wp, q_now)
    assert calls == ["move"]


def test_a_regulator_that_leaves_the_move_alone_lets_its_rollout_be_replayed(
        episode, monkeypatch) -> None:
    """The support regulator acts only while the tools move coordinated: on an uncoordinated
    transit (the release, the support parking) the rollout is what the robot will do, so the
    move replays it; on a coordinated one it steps live."""
    from harvest_sim.harvest.skills import InputRegulator, Rollout
    from harvest_sim.planner import Pose, Waypoint

    skills = episode.skills
    q_now = np.asarray(episode.robot.q_d, float).copy()
    tool = episode.model.frame_pose(episode.controller.tcp["right"], q_now)
    pose = Pose.from_matrix(tool[:3, :3], tool[:3, 3] + [0.0, 0.0, -0.03])
    rollout = Rollout(arrives=True)
    replayed: list[object] = []
    monkeypatch.setattr(skills, "regulator", InputRegulator(lambda u: None, coordinated_only=True))
    monkeypatch.setattr(skills, "roll_out", lambda wp, ref, lead=None: rollout)
    monkeypatch.setattr(skills, "move", lambda *a, **k: replayed.append(skills._rollout))
    for coordinated, expected in ((False, rollout), (True, None)):
        replayed.clear()
        skills.move_or_recover(Waypoint("transport", pose, None, coordinated, 0.02, 0.05), q_now)
        assert replayed == [expected]
    # a regulator that is not coordinated-only acts on every move
    assert InputRegulator(lambda u: None).acts_on(
        Waypoint("transport", pose, None, False, 0.02, 0.05))


def test_a_stalled_descent_lets_the_bunch_go_from_above(episode, monkeypatch) -> None:
    """When the rollout of the descent into the crate stalls, the hand stays at its pre-release
    pose (``motion.release_from_above_on_stall``): no joint-space detour, no Cartesian segment;
    switched off, the joint-space motion runs; a stalled transport is never let go."""
    from harvest_sim.harvest.skills import Rollout
    from harvest_sim.planner import Pose, Waypoint

    skills = episode.skills
    q_now = np.asarray(episode.robot.q_d, float).copy()
    tool = episode.model.frame_pose(episode.controller.tcp["right"], q_now)
    below = Pose.from_matrix(tool[:3, :3], tool[:3, 3] + [0.0, 0.0, -0.08])
    release = Waypoint("release", below, None, False, 0.01, 0.03, action="release")
    transport = Waypoint("transport", below, None, False, 0.02, 0.05)
    calls: list[str] = []
    monkeypatch.setattr(skills, "roll_out", lambda wp, ref, lead=None: Rollout(arrives=False))
    monkeypatch.setattr(skills, "move_joints", lambda goal, phase, *a, **k: calls.append(phase))
    monkeypatch.setattr(skills, "move", lambda *a, **k: calls.append("move"))

    def run(wp: Waypoint, on: bool) -> list[str]:
        calls.clear()
        motion = skills.cfg.motion.model_copy(update={"release_from_above_on_stall": on})
        monkeypatch.setattr(skills, "cfg", skills.cfg.model_copy(update={"motion": motion}))
        before = skills.releases_from_above
        skills.move_or_recover(wp, q_now)
        assert skills.releases_from_above == before + (calls == [])
        return list(calls)

    assert run(release, True) == []
    assert run(release, False) == ["release_joint_space"]
    assert run(transport, True) == ["transport_joint_space"]


def test_a_dual_arm_release_from_above_still_parks_the_supporting_tool(episode, monkeypatch):
    """Let go from above, the harvesting hand stays put but the supporting tool still goes to
    its park pose, out from under the bunch (dual-arm seed 919: left under it, the released
    bunch fell on its blade and kicked its wrist past the speed limit)."""
    from harvest_sim.harvest.skills import Rollout
    from harvest_sim.planner import Pose, Waypoint

    skills = episode.skills
    q_now = np.asarray(episode.robot.q_d, float).copy()
    tool = episode.model.frame_pose(episode.controller.tcp["right"], q_now)
    below = Pose.from_matrix(tool[:3, :3], tool[:3, 3] + [0.0, 0.0, -0.08])
    park = Pose.from_matrix(tool[:3, :3], tool[:3, 3] + [0.0, 0.35, -0.3])
    release = Waypoint("release", below, park, False, 0.01, 0.03, action="release")
    moves: list[tuple] = []
    monkeypatch.setattr(skills, "roll_out", lambda wp, ref, lead=None: Rollout(arrives=False))
    monkeypatch.setattr(skills, "move_joints", lambda *a, **k: moves.append(("joints",)))
    monkeypatch.setattr(skills, "move", lambda wp, *a, **k: moves.append((wp, k.get("lead"))))
    motion = skills.cfg.motion.model_copy(update={"release_from_above_on_stall": True})
    monkeypatch.setattr(skills, "cfg", skills.cfg.model_copy(update={"motion": motion}))
    skills.move_or_recover(release, q_now, lead=("right",))
    assert len(moves) == 1
    wp, lead = moves[0]
    assert wp.right is None and wp.left is park and wp.action is None and lead == ("left",)
    moves.clear()
    skills.move_or_recover(Waypoint("release", below, None, False, 0.01, 0.03,
                                    action="release"), q_now, lead=("right",))
    assert moves == []  # single arm: nothing moves
