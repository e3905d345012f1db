"""Harvest planner: waypoint geometry of seed §3.2.1–3.2.2, reachability with reasons, order."""

from __future__ import annotations

import numpy as np
import pytest

from control.kinematics import RobotModel
from harvest_sim.config.harvest import HarvestConfig
from harvest_sim.planner import (
    TRANSPORT_RAISE_M,
    ArmReach,
    BoxTarget,
    HarvestPlanner,
    Pose,
    absolute_relative,
    grasp_rotation,
)

# Base facing +y (the row), 0.75 m from the row line, like the default world placement.
BASE = np.array([[0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, -0.75], [0.0, 0.0, 1.0, 0.0],
                 [0.0, 0.0, 0.0, 1.0]])
BOX = BoxTarget(np.array([0.0, -1.05, 0.62]), floor_z=0.47)


@pytest.fixture(scope="module")
def reach() -> ArmReach:
    return ArmReach.from_model(RobotModel.load("farming_robot"), "right")


def _planner(reach: ArmReach, **harvest) -> HarvestPlanner:
    return HarvestPlanner(HarvestConfig(**harvest), reach, BASE)


def test_arm_reach_is_measured_on_the_model(reach: ArmReach) -> None:
    # shoulder → elbow → wrist → TCP of the farming robot: 0.313 + 0.314 + 0.206 m
    assert reach.reach_m == pytest.approx(0.833, abs=0.01)
    lo, hi = reach.shoulder_z_range
    assert hi - lo == pytest.approx(0.35, abs=1e-6)  # the torso lift range


def test_single_arm_waypoints_follow_the_seed(reach: ArmReach) -> None:
    planner = _planner(reach, pregrasp_distance_m=0.12)
    cut = np.array([0.1, 0.0, 1.62])
    wps = planner.single_arm_plan(cut, BOX, bunch_length_m=0.2)
    names = [w.name for w in wps]
    assert names[:3] == ["pre_grasp", "grasp", "post_grasp"]
    assert names[-2:] == ["pre_release", "release"]
    pre, grasp = wps[0].right, wps[1].right
    approach = grasp.rotation[:, 2]
    np.testing.assert_allclose(grasp.position, cut, atol=1e-12)  # TCP on the cut point
    np.testing.assert_allclose(pre.position, cut - 0.12 * approach, atol=1e-12)
    np.testing.assert_allclose(pre.quat, grasp.quat)
    assert abs(grasp.rotation[2, 0]) < 1e-12, "fingers close horizontally"
    assert grasp.rotation[2, 1] > 0.0, "blade (TCP +y) above the fingers"
    assert approach[1] > 0.5, "the tool approaches the row (+y) from the robot's side"
    assert wps[1].action == "grasp" and wps[-1].action == "release"
    assert all(w.left is None and not w.coordinated for w in wps), "left arm holds still"
    hang = planner.config.default_bunch_length_m + planner.config.hang_margin_m
    rel, pre_rel = wps[-1].right, wps[-2].right
    assert rel.position[2] - hang == pytest.approx(BOX.rim_z + planner.config.release_height_m)
    expected_pre = BOX.rim_z + planner.config.prerelease_height_m
    assert pre_rel.position[2] - hang == pytest.approx(expected_pre)
    inside = np.abs(planner.to_base(rel.position)[:2] - planner.to_base(BOX.opening_centre)[:2])
    assert np.all(inside <= np.asarray(BOX.inner_half) - 0.05), "drops inside the box walls"
    assert abs(rel.rotation[2, 2]) < 1e-12, "the bunch hangs vertically over the box"


def test_transport_lies_between_the_vine_and_the_box_above_the_rim(reach: ArmReach) -> None:
    wps = _planner(reach).single_arm_plan([0.0, 0.0, 1.62], BOX)
    names = [w.name for w in wps]
    assert names[2:] == ["post_grasp", "transport", "pre_release", "release"]
    post, transport, pre = (wps[names.index(n)].right for n in ("post_grasp", "transport",
                                                                "pre_release"))
    half_way = 0.5 * (post.position[:2] + pre.position[:2])
    np.testing.assert_allclose(transport.position[:2], half_way, atol=1e-12)
    assert transport.position[2] == pytest.approx(pre.position[2] + TRANSPORT_RAISE_M)
    np.testing.assert_allclose(transport.quat, pre.quat)  # only the descent remains after it


def test_dual_arm_keeps_left_below_right_then_parks(reach: ArmReach) -> None:
    planner = _planner(reach, mode="dual_arm")
    wps = planner.plan([0.05, 0.0, 1.62], BOX, bunch_length_m=0.18)
    # a bunch seen shorter than the default length is planned with the default length
    length = max(0.18, planner.config.default_bunch_length_m)
    gap = length + planner.config.hang_margin_m + planner.config.dual_arm.support_extra_m
    coordinated = [w for w in wps if w.coordinated]
    assert [w.name for w in coordinated][:2] == ["pre_grasp", "grasp"]
    rels = []
    for w in coordinated:
        d = w.right.position - w.left.position
        assert d[2] == pytest.approx(gap), w.name
        rels.append(absolute_relative(w.left, w.right, 0.5)[1])
    for r in rels[1:]:  # the relative pose is held for the whole coordinated motion
        np.testing.assert_allclose(r.position, rels[0].position, atol=1e-12)
        np.testing.assert_allclose(np.abs(r.quat), np.abs(rels[0].quat), atol=1e-9)
    last = wps[-1]
    assert last.name == "release" and not last.coordinated and last.action == "release"
    moved = last.left.position - wps[-2].left.position
    np.testing.assert_allclose(moved, BASE[:3, :3] @ np.array([0.0, 0.35, 0.0]), atol=1e-12)


def test_absolute_relative_extremes() -> None:
    left = Pose.from_matrix(grasp_rotation([1.0, 0.0, 0.0]), [0.0, 0.2, 1.0])
    right = Pose.from_matrix(grasp_rotation([0.0, 1.0, 0.0]), [0.0, -0.2, 1.2])
    a1, rel = absolute_relative(left, right, 1.0)
    np.testing.assert_allclose(a1.position, left.position)
    np.testing.assert_allclose(a1.rotation, left.rotation, atol=1e-12)
    a0, _ = absolute_relative(left, right, 0.0)
    np.testing.assert_allclose(a0.rotation, right.rotation, atol=1e-12)
    np.testing.assert_allclose(rel.position, right.position - left.position)
    np.testing.assert_allclose(left.rotation @ rel.rotation, right.rotation, atol=1e-12)


@pytest.mark.parametrize(
    ("point", "reason"),
    [
        ([0.0, -1.6, 1.3], "behind the robot"),
        ([0.0, 0.0, 2.4], "above the torso range"),
        ([0.0, 0.0, 0.1], "below the torso range"),
        ([1.2, 0.3, 1.3], "outside the arm's workspace sphere"),
        ([np.nan, 0.0, 1.0], "no finite peduncle estimate"),
    ],
)
def test_unreachable_targets_give_a_reason(reach: ArmReach, point, reason) -> None:
    res = _planner(reach).check(point)
    assert not res.reachable
    assert reason in res.reason


def test_order_is_reachable_nearest_first(reach: ArmReach) -> None:
    planner = _planner(reach)
    peduncles = {"b0": [0.3, 0.0, 1.62], "b1": [-0.1, 0.0, 1.62], "far": [2.0, 0.0, 1.6],
                 "b2": [0.1, 0.0, 1.62]}
    order = planner.order(peduncles, start_world=[-0.2, -0.3, 1.2])
    assert [b for b, _ in order] == ["b1", "b2", "b0", "far"]
    assert [r.reachable for _, r in order] == [True, True, True, False]


def test_release_spots_spread_the_bunches_over_the_box(reach: ArmReach) -> None:
    """Successive bunches drop on different spots, each with a widest bunch's half-width of
    room to the inner walls, so they do not pile up above the rim on one spot."""
    from dataclasses import replace

    from harvest_sim.planner import BUNCH_HALF_WIDTH_M, RELEASE_SPOTS

    planner = _planner(reach)
    points = [planner.to_base(planner.release_point(replace(BOX, spot=k)))[:2]
              for k in range(len(RELEASE_SPOTS))]
    centre = planner.to_base(BOX.opening_centre)[:2]
    for p in points:
        assert np.all(np.abs(p - centre) <= np.asarray(BOX.inner_half) - BUNCH_HALF_WIDTH_M + 1e-9)
    gaps = [np.linalg.norm(a - b) for i, a in enumerate(points) for b in points[i + 1:]]
    assert min(gaps) > 0.025
    wp_release = planner.single_arm_plan([0.0, 0.0, 1.62], replace(BOX, spot=1))[-1]
    np.testing.assert_allclose(wp_release.right.position[:2],
                               planner.release_point(replace(BOX, spot=1))[:2])
    assert planner.release_point(replace(BOX, spot=len(RELEASE_SPOTS))) == pytest.approx(
        planner.release_point(BOX))
