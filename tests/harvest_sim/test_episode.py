"""`harvest-sim run`: reports on failures, interruption and bad input; the harvest itself."""

from __future__ import annotations

import contextlib
import dataclasses
import json
from pathlib import Path

import imageio.v2 as iio
import numpy as np
import pytest

from harvest_sim.api import run_episode
from harvest_sim.cli import main
from harvest_sim.harvest.episode import HarvestEpisode
from harvest_sim.harvest.policy import HarvestPolicy
from harvest_sim.harvest.skills import Abandon, trapezoid_scaling
from harvest_sim.scenario import load_scenario
from harvest_sim.sim.runner import TICK_PARTS

# One bunch, small images, one scan view: keeps each episode to a few seconds.
_SMALL = """
world:
  row: {{canopy_height_m: [1.70, 1.80]}}
  box: {{size_m: [0.30, 0.40, 0.16], offset_m: {box}}}
  bunches: {{count: [1, 1], span_m: 0.2, centre_offset_m: {centre}, lateral_offset_m: [-0.2, -0.16],
             drop_m: [0.20, 0.32]}}
  leaves: {{canopy_density_per_m2: 5.0, near_bunch: [0, 0]}}
  placement: {{distance_from_row_m: {distance}, along_row_m: 0.0}}
camera: {{width: 320, height: 240, vertical_fov_deg: 58.0, renderer: tiny,
          scan: {{views: 1, span_m: 0.0, target_height_m: 1.40}}}}
harvest:
  mode: {mode}
  prerelease_height_m: {prerelease}
  video: {{width: 320, height: 180, inset_width: 96}}
"""
# the geometry of scenarios/harvest_<mode>.yaml: (box offset, section centre offset, pre-release)
_GEOMETRY = {"single_arm": ([0.62, -0.17], 0.15, 0.12), "dual_arm": ([0.66, 0.0], 0.0, 0.18)}


def _scenario(tmp_path: Path, mode: str = "single_arm", distance: float = 0.95) -> Path:
    path = tmp_path / f"small_{mode}.yaml"
    box, centre, prerelease = _GEOMETRY[mode]
    path.write_text(f"schema: harvest-sim/scenario/1\nname: small_{mode}\nrobot: farming_robot\n"
                    + _SMALL.format(mode=mode, distance=distance, box=box, centre=centre,
                                    prerelease=prerelease))
    return path


def _report(run_dir: Path) -> dict:
    return json.loads((run_dir / "report.json").read_text())


def test_bad_scenario_exits_2_with_one_line(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema: harvest-sim/scenario/1\nname: bad\nharvest: {mode: triple_arm}\n")
    assert main(["run", str(bad), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    assert "harvest.mode" in err and "single_arm" in err
    assert main(["run", "no_such_scenario"]) == 2
    assert "no such scenario" in capsys.readouterr().err


def test_unreachable_bunch_is_skipped_with_the_reason(tmp_path: Path) -> None:
    status, report = run_episode(_scenario(tmp_path, distance=2.2), 0, tmp_path / "far")
    assert status == 1
    assert report["outcome"] == "failed"
    (row,) = report["bunches"]
    assert row["detected"] and row["reachable"] is False
    assert row["failure"] == "unreachable"
    assert "workspace sphere" in row["reason"]
    # the robot decided it from its own estimate, and did not move for it
    (cand,) = report["candidates"]
    assert cand["outcome"] == "unreachable" and cand["matched_bunch"] == 0
    assert "workspace sphere" in cand["reason"]
    assert report["safety"]["violations_count"] == 0
    assert _report(tmp_path / "far")["schema"] == "harvest-sim/report/1"
    assert (tmp_path / "far" / "timeseries.npz").is_file()


def test_interrupted_run_leaves_a_valid_report_and_video(tmp_path: Path, monkeypatch) -> None:
    def interrupt(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(HarvestPolicy, "_harvest", interrupt)
    out = tmp_path / "int"
    status, _ = run_episode(_scenario(tmp_path), 0, out, video=True, frames_every=10)
    assert status == 130
    report = _report(out)
    assert report["outcome"] == "interrupted"
    assert "Ctrl-C" in report["error"]
    assert report["bunches"] and report["summary"]["bunches"] == 1
    reader = iio.get_reader(str(out / report["video"]))
    n = sum(1 for _ in reader)
    reader.close()
    assert n == report["video_frames"] > 0


def test_error_inside_the_episode_is_reported(tmp_path: Path, monkeypatch) -> None:
    def boom(self, *args, **kwargs):
        raise RuntimeError("simulated fault")

    monkeypatch.setattr(HarvestPolicy, "_harvest", boom)
    status, report = run_episode(_scenario(tmp_path), 0, tmp_path / "err")
    assert status == 1
    assert _report(tmp_path / "err")["outcome"] == "error"
    assert "simulated fault" in report["error"]


def test_same_seed_same_report(tmp_path: Path) -> None:
    path = _scenario(tmp_path, distance=2.2)
    _, a = run_episode(path, 3, tmp_path / "a")
    _, b = run_episode(path, 3, tmp_path / "b")
    for key in ("bunches", "candidates", "safety"):
        assert a[key] == b[key]
    timing = {"wall_time_s", "real_time_factor", "cpu_time_s", "real_time_factor_cpu"}
    assert {k: v for k, v in a["summary"].items() if k not in timing} == \
        {k: v for k, v in b["summary"].items() if k not in timing}


@pytest.mark.parametrize("mode", ["single_arm", "dual_arm"])
def test_bunch_ends_in_the_box_with_safety_held(tmp_path: Path, mode: str) -> None:
    status, report = run_episode(_scenario(tmp_path, mode=mode), 0, tmp_path / mode)
    (row,) = report["bunches"]
    assert row["grasped"] and row["cut"] and row["in_box"], row
    assert report["safety"]["violations_count"] == 0
    assert status == 0
    # where the time went: the runner's parts and the rest add up to the episode's wall time
    stages = report["controller"]["tick_wall_ms"]
    assert set(TICK_PARTS) | {"outside_runner"} == set(stages)
    per_tick_ms = 1e3 * report["summary"]["wall_time_s"] / report["controller"]["ticks"]
    assert sum(stages.values()) == pytest.approx(per_tick_ms, rel=1e-3, abs=1e-3)
    assert min(stages.values()) >= 0.0
    # the CPU-time real-time factor: this process's work only (a shared machine's wall clock
    # also counts the other jobs)
    summ = report["summary"]
    assert summ["cpu_time_s"] > 0.0
    assert summ["real_time_factor_cpu"] == pytest.approx(summ["sim_time_s"] / summ["cpu_time_s"])
    # no tool-sweep limit in this scenario: no joint-space move was rerouted for it
    assert summ["tool_sweep_moves"] == {"through_ready": 0, "cartesian_first": 0}
    (cand,) = report["candidates"]
    assert cand["outcome"] == "released" and cand["matched_bunch"] == 0
    assert cand["bunches_held"] == [0] and cand["bunches_cut"] == [0]
    if mode == "dual_arm":
        # seed §3.2.1: coordinated from the grasp to the pre-release with the relative pose
        # held (the left tool under the right one), uncoordinated while the left one leaves
        series = np.load(tmp_path / mode / "timeseries.npz")
        phase, coordinated = series["phase"], series["coordinated"][:, 0]
        rel = series["tcp_right_position"] - series["tcp_left_position"]
        held = np.isin(phase, ["grasp", "post_grasp", "transport", "pre_release"])
        assert held.sum() > 100 and np.all(coordinated[held] == 1.0)
        # held within the transit waypoints' ε_P (1 cm) across; along the vertical the support
        # follows its wrist load (it rises until it feels the bunch) within its travel
        drift = rel[held] - rel[held][0]
        assert np.max(np.linalg.norm(drift[:, :2], axis=1)) < 0.01
        lo, hi = load_scenario(_scenario(tmp_path, mode=mode)).harvest.dual_arm.support_travel_m
        assert -hi - 0.01 < np.min(drift[:, 2]) and np.max(drift[:, 2]) < -lo + 0.01
        assert rel[held][0][2] > 0.2  # the supporting tool is a bunch length below
        release = phase == "release"
        assert np.all(coordinated[release] == 0.0)
        assert np.max(np.linalg.norm(rel[release] - rel[held][0], axis=1)) > 0.2


def test_harvest_scenarios_load() -> None:
    assert load_scenario("harvest_single_arm").harvest.mode == "single_arm"
    assert load_scenario("harvest_dual_arm").harvest.mode == "dual_arm"


def test_unusable_head_view_gives_no_detections(tmp_path: Path, monkeypatch) -> None:
    """A render with no valid depth (the arm right in front of the lens) is a view with nothing
    seen, so the bunch falls back on its scan estimate instead of the episode failing."""
    import pybullet as p

    from harvest_sim.exceptions import SimulationError

    scenario = load_scenario(_scenario(tmp_path))
    client = p.connect(p.DIRECT)
    try:
        episode = HarvestEpisode(scenario, 0, client)

        def broken(*args, **kwargs):
            raise SimulationError("rendered depth has no valid pixel")

        monkeypatch.setattr(episode.world.camera, "render", broken)
        t0 = episode.t
        assert episode.skills.look(episode.world.scan_targets()[0]) == []
        assert episode.t > t0  # the head still moved and waited through the loop
    finally:
        p.disconnect(client)


@pytest.mark.parametrize(("rate_max", "accel_max"), [(0.4, 2.0), (3.0, 2.0)])
def test_trapezoid_time_scaling_is_the_shortest_within_its_limits(rate_max: float,
                                                                   accel_max: float) -> None:
    """The stall recoveries' joint profile: rest to rest from s = 0 to 1, ṡ and s̈ within the
    limits (cruising, and a triangle when it never reaches ṡ_max), ṡ the derivative of s, and
    as short as the limits allow."""
    duration, scaling = trapezoid_scaling(rate_max, accel_max)
    t = np.linspace(0.0, duration, 2001)
    s, rate = np.array([scaling(x) for x in t]).T
    assert s[0] == 0.0 and rate[0] == 0.0
    assert s[-1] == pytest.approx(1.0, abs=1e-12) and rate[-1] == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diff(s) >= 0.0) and rate.max() <= rate_max + 1e-12
    np.testing.assert_allclose(np.gradient(s, t), rate, atol=2e-3 * max(rate.max(), 1.0))
    assert np.max(np.abs(np.diff(rate) / np.diff(t))) <= accel_max * (1 + 1e-9)
    shortest = 1.0 / rate_max + rate_max / accel_max if rate_max ** 2 < accel_max \
        else 2.0 / np.sqrt(accel_max)
    assert duration == pytest.approx(shortest)
    assert scaling(duration + 1.0) == scaling(duration)


def _episode_with_waypoint(tmp_path: Path, mode: str, shift_m: float):
    """A small episode at its ready pose and a transit waypoint ``shift_m`` [m] forward and
    0.1 m down from each active tool (a left tool held where it is in the single-arm mode),
    and the waypoint back from there."""
    import pybullet as p

    from harvest_sim.planner import Pose, Waypoint

    client = p.connect(p.DIRECT)
    episode = HarvestEpisode(load_scenario(_scenario(tmp_path, mode=mode)), 0, client)
    single = not episode.controller.dual
    forward = episode.model.frame_pose("base_link", episode.runner.q_d)[:3, 0]
    shift = shift_m * forward + np.array([0.0, 0.0, -0.1])
    u = episode.skills.u
    poses = [Pose.from_matrix(t[:3, :3], t[:3, 3] + shift)
             for t in (u.poses["right"], u.poses["left"])]
    th = episode.cfg.thresholds
    wp = Waypoint("transport", poses[0], None if single else poses[1], False,
                  th.transit_position_m, th.transit_orientation)
    back = dataclasses.replace(wp, right=Pose.from_matrix(poses[0].rotation,
                                                          poses[0].position - shift),
                               left=None if single else
                               Pose.from_matrix(poses[1].rotation, poses[1].position - shift))
    return client, episode, wp, back


@pytest.mark.parametrize("mode", ["single_arm", "dual_arm"])
def test_rollout_is_the_motion_the_controller_commands(tmp_path: Path, mode: str,
                                                       monkeypatch) -> None:
    """The look-ahead of a transit reproduces, bit for bit, the controller's state q_d of the
    segment solved live (the HQP never reads the measured q), predicts that it arrives, and
    leaves the controller's input as it was (the step is a function of its inputs); a transit
    then replays those steps instead of solving them again."""
    import pybullet as p

    client, episode, wp, back = _episode_with_waypoint(tmp_path, mode, 0.10)
    skills = episode.skills
    stall_s = episode.cfg.motion.transit_stall_s
    try:
        ref = np.asarray(episode.runner.q_d, float).copy()
        before = skills.u.copy()
        rollout = skills.roll_out(wp, ref)
        assert rollout.arrives
        after = skills.u
        for side in ("left", "right"):
            np.testing.assert_array_equal(after.poses[side], before.poses[side])
        np.testing.assert_array_equal(after.zeta_prev, before.zeta_prev)
        np.testing.assert_array_equal(after.rest_target, before.rest_target)
        commanded = []
        tick = skills.tick

        def recording_tick():
            commanded.append(np.array(episode.runner.q_d, float))
            return tick()

        monkeypatch.setattr(skills, "tick", recording_tick)
        skills.move(wp, ref, timeout_s=stall_s)  # solved live
        n = min(len(rollout.q_d), len(commanded))
        assert n > 50
        np.testing.assert_array_equal(np.array(rollout.q_d[:n]), np.array(commanded[:n]))
        # back the same way, as the harvest makes a transit: its steps are replayed
        rollouts, live_steps = [], []
        roll_out, step = skills.roll_out, episode.controller.step
        monkeypatch.setattr(skills, "roll_out", lambda *a: rollouts.append(roll_out(*a))
                            or rollouts[-1])
        commanded.clear()
        monkeypatch.setattr(episode.controller, "step", lambda *a, **k: live_steps.append(1)
                            or step(*a, **k))
        skills.move_or_recover(back, ref)
        (replay,) = rollouts
        assert replay.arrives and replay.used > 50 and skills._rollout is None
        # the live calls: the rollout's own steps, and the ticks after it ran out
        assert len(live_steps) == len(replay.results) + len(commanded) - replay.used
    finally:
        p.disconnect(client)


def test_predicted_stall_is_made_in_joint_space(tmp_path: Path, monkeypatch) -> None:
    """A tool target out of the arm's reach: the rollout predicts the stall that the Cartesian
    segment really has (it times out), and the waypoint is then made in joint space from the
    start, to its IK posture, without the Cartesian segment."""
    import pybullet as p

    client, episode, wp, _ = _episode_with_waypoint(tmp_path, "single_arm", 1.5)
    skills = episode.skills
    try:
        q0 = np.asarray(episode.runner.q_d, float).copy()
        ref = q0.copy()
        i = episode.model.q_index("arm_right_4_joint")
        ref[i] += 0.3 if ref[i] + 0.3 < episode.model.q_upper[i] else -0.3
        assert not skills.roll_out(wp, ref).arrives
        with pytest.raises(Abandon, match="not reached"):
            skills.move(wp, ref, timeout_s=episode.cfg.motion.transit_stall_s)
        # back to the start, then the transit as the harvest makes it
        skills.move_joints(q0, "ready", speed_fraction=0.8, trapezoid=True)
        skills.phase_time.clear()

        def no_cartesian(*args, **kwargs):
            raise AssertionError("the Cartesian segment was tried")

        monkeypatch.setattr(skills, "move", no_cartesian)
        skills.move_or_recover(wp, ref)
        assert skills.stalls_predicted == 1
        assert set(skills.phase_time) == {"transport_joint_space"}
        idx = episode.controller.joint_idx
        np.testing.assert_allclose(episode.robot.joint_state()[idx], ref[idx],
                                   atol=episode.cfg.motion.ready_tolerance)
    finally:
        p.disconnect(client)


def test_a_move_led_by_one_tool_leaves_the_other_going_on(tmp_path: Path) -> None:
    """Dual arm, ``move(..., lead=("right",))``: the move ends when the right tool is there
    (before the left one's longer segment ends), the left tool's targets then go on along its
    segment while the skills hold (no jump: the same per-tick steps as the segment), it reaches
    its goal, and the next move starts only after it arrived."""
    import pybullet as p

    from harvest_sim.planner import Pose

    client, episode, wp, _ = _episode_with_waypoint(tmp_path, "dual_arm", 0.05)
    skills = episode.skills
    try:
        u = skills.u
        left_goal = u.poses["left"][:3, 3] + np.array([0.0, 0.0, -0.3])
        wp = dataclasses.replace(wp, name="release",
                                 left=Pose.from_matrix(u.poses["left"][:3, :3], left_goal))
        seg = skills.segment(wp, None)
        assert seg.trajs["left"].duration > seg.trajs["right"].duration + 0.2
        t0 = skills.t
        skills.move(wp, lead=("right",))
        assert skills.t - t0 < seg.trajs["left"].duration
        assert np.linalg.norm(skills.tool_pose("right")[:3, 3] - wp.right.position) \
            < wp.eps_position
        targets = []
        tick = skills.tick

        def recording_tick():
            ctx = tick()
            targets.append(skills.u.poses["left"][:3, 3].copy())
            return ctx

        skills.tick = recording_tick
        skills.hold(seg.duration)
        steps = np.linalg.norm(np.diff(np.array(targets), axis=0), axis=1)
        assert steps.max() <= episode.cfg.limits.v_max_position * skills.dt * 1.0001
        assert steps[0] > 0.0  # still moving after the move returned
        np.testing.assert_allclose(targets[-1], left_goal, atol=1e-9)
        assert skills._background is None
        assert np.linalg.norm(skills.tool_pose("left")[:3, 3] - left_goal) < wp.eps_position
    finally:
        p.disconnect(client)


def _skills_with_limits(tmp_path: Path, **limits):
    """(client, episode, skills, waypoint 0.8 m away) of a single-arm episode whose skills use
    the scenario's trajectory limits updated with ``limits``."""
    client, episode, wp, _ = _episode_with_waypoint(tmp_path, "single_arm", 0.8)
    skills = episode.skills
    skills.cfg = episode.cfg.model_copy(update={"limits": episode.cfg.limits.model_copy(
        update=limits)})
    return client, episode, skills, wp


def test_empty_hand_transits_are_faster_by_their_factor(tmp_path: Path) -> None:
    """``limits.transit_speed_factor`` scales the cruise speeds of the move to the pre-grasp
    only: a long move at cruise speed is that much shorter as a pre-grasp than as a transport
    (the hand carries a bunch there) or a grasp approach."""
    import pybullet as p

    factor = 1.5
    client, episode, skills, wp = _skills_with_limits(tmp_path, transit_speed_factor=factor)
    try:
        transport = skills.segment(wp, None).duration
        approach = skills.segment(dataclasses.replace(wp, name="grasp"), None).duration
        pre_grasp = skills.segment(dataclasses.replace(wp, name="pre_grasp"), None).duration
        lim = episode.cfg.limits
        length = np.linalg.norm(wp.right.position - skills.u.poses["right"][:3, 3])
        cruise = lim.v_max_position / lim.a_max_position  # one ramp's time [s]
        assert approach == pytest.approx(transport)
        assert transport == pytest.approx(length / lim.v_max_position + cruise, rel=1e-3)
        assert pre_grasp == pytest.approx(length / (factor * lim.v_max_position)
                                          + factor * cruise, rel=1e-3)
    finally:
        p.disconnect(client)


def test_the_grasp_approach_keeps_its_speed_cap(tmp_path: Path) -> None:
    """``limits.approach_speed_mps`` caps the tool's speed on the grasp approach only: the
    targets of a grasp segment never move faster than the cap, and a transport of the same
    length keeps the cruise speed."""
    import pybullet as p

    cap = 0.12
    client, episode, skills, wp = _skills_with_limits(tmp_path, approach_speed_mps=cap)
    try:
        lim = skills.cfg.limits
        length = np.linalg.norm(wp.right.position - skills.u.poses["right"][:3, 3])
        approach = skills.segment(dataclasses.replace(wp, name="grasp"), None)
        transport = skills.segment(wp, None)
        assert approach.duration == pytest.approx(length / cap + cap / lim.a_max_position,
                                                  rel=1e-3)
        assert transport.duration == pytest.approx(
            length / lim.v_max_position + lim.v_max_position / lim.a_max_position, rel=1e-3)
        traj = approach.trajs["right"]
        times = np.arange(0.0, approach.duration, skills.dt)
        points = np.array([traj.sample(t)[0] for t in times])
        speeds = np.linalg.norm(np.diff(points, axis=0), axis=1) / skills.dt
        assert speeds.max() <= cap * 1.001
        assert speeds.max() > 0.95 * cap
    finally:
        p.disconnect(client)


def test_refined_plan_starts_from_the_postures_of_the_first_plan(tmp_path: Path,
                                                                 monkeypatch) -> None:
    """After the look-again the cut point moves by millimetres: every waypoint of the new plan
    is solved from its first start (the first plan's posture), in a few iterations, and stays
    on the same branch of the arm's redundancy."""
    import pybullet as p

    client = p.connect(p.DIRECT)
    try:
        episode = HarvestEpisode(load_scenario(_scenario(tmp_path)), 0, client)
        from harvest_sim.harvest.planning import PlanCache

        cut = episode.world.ground_truth()[0].cut_point
        box, planning, q = episode.crate(0), episode.planning, episode.runner.q_d
        cache = PlanCache()
        first = planning.plan(cut, box, None, q, cache)
        assert set(first.solutions) >= {"pre_grasp", "grasp", "transport", "release"}
        solves = []
        solve = planning.solve

        def counting(*args, **kwargs):
            res = solve(*args, **kwargs)
            solves.append(res)
            return res

        monkeypatch.setattr(planning, "solve", counting)
        refined = planning.plan(cut + np.array([0.003, -0.002, 0.002]), box, None, q, cache,
                                first.approach_deg, hints=first.solutions)
        assert solves and all(r.converged and r.attempts == 1 and r.iterations <= 10
                              for r in solves)
        idx = episode.controller.joint_idx
        for a, b in zip(first.postures, refined.postures):
            assert np.max(np.abs(a[idx] - b[idx])) < 0.05
    finally:
        p.disconnect(client)


def test_the_hqp_keeps_revolute_joints_and_the_lift_inside_their_margins(tmp_path: Path) -> None:
    """Commanded in joint space past a limit (the forearm roll above it, the lift below it), the
    simulated robot stops ``joint_limit_margin`` inside a revolute joint's limit and
    ``prismatic_limit_margin_m`` inside the lift's: the cut bunch's weight backdrives the 3 N·m
    forearm roll by up to 0.02 rad, which at the old 0.01 rad crossed the URDF limit."""
    import pybullet as p

    client = p.connect(p.DIRECT)
    try:
        episode = HarvestEpisode(load_scenario(_scenario(tmp_path)), 0, client)
        m, cfg = episode.model, episode.cfg.controller
        assert cfg.joint_limit_margin == pytest.approx(0.03)
        roll, lift = m.q_index("arm_right_5_joint"), m.q_index("torso_lift_joint")
        goal = np.asarray(episode.ready_q, float).copy()
        goal[roll], goal[lift] = m.q_upper[roll] + 0.2, m.q_lower[lift] - 0.05
        with contextlib.suppress(Abandon):   # the goal lies outside the limits
            episode.skills.move_joints(goal, "test", timeout_s=4.0, speed_fraction=1.0)
        episode.skills.hold(0.5)
        q_d, q = np.asarray(episode.runner.q_d), np.asarray(episode.robot.joint_state())
        assert q_d[roll] == pytest.approx(m.q_upper[roll] - cfg.joint_limit_margin, abs=2e-3)
        assert q_d[lift] == pytest.approx(m.q_lower[lift] + cfg.prismatic_limit_margin_m,
                                          abs=2e-3)
        assert q[roll] < m.q_upper[roll] - 0.02 and q[lift] > m.q_lower[lift]
    finally:
        p.disconnect(client)
