"""The seed's validation cases (``harvest-sim validate``) and the hard cases of the controller.

Every check is measured on the simulated robot (PyBullet). The ``--short`` runs are the CI
version of the full runs reported in the validation report; they take ~5–15 s each.
"""

from __future__ import annotations

import json
import typing
from pathlib import Path

import cv2
import numpy as np
import pytest

from harvest_sim.cli import main
from harvest_sim.config.validation import PoseOffsets, ValidationConfig
from harvest_sim.scenario import load_scenario
from harvest_sim.snapshots import GAP_PX, StripCamera
from harvest_sim.validation import VALIDATION_CASES, pair_label, simulate_case

CASES = sorted(VALIDATION_CASES)


def _variant(name: str, **validation_fields):
    scenario = load_scenario(name)
    validation = scenario.validation.model_copy(update=validation_fields)
    return scenario.model_copy(update={"validation": validation})


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES)
def test_validate_short_passes(name, tmp_path, capsys):
    status = main(["validate", name, "--short", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert status == 0, out
    run_dir = tmp_path / name
    report = json.loads((run_dir / "report.json").read_text())
    assert report["schema"] == "harvest-sim/report/1" and report["kind"] == "validate"
    assert report["outcome"] == "passed" and report["short"] is True
    names = {c["name"] for c in report["checks"]}
    assert {"joint_position_limits", "joint_velocity_limits", "solver_failures",
            "self_contacts"} <= names
    assert all(c["passed"] for c in report["checks"])
    assert all(set(c) >= {"name", "passed", "value", "limit"} for c in report["checks"])
    with np.load(run_dir / "timeseries.npz") as npz:
        for key in ("t", "q", "q_names", "zeta", "zeta_names", "q_d", "solver_status",
                    "solve_time", "phase", "joint_margin", "velocity_ratio"):
            assert key in npz.files
        assert np.all(np.isfinite(npz["q"]))
    pngs = sorted(p.name for p in (run_dir / "plots").glob("*.png"))
    assert "joint_positions_left.png" in pngs and len(pngs) >= 7
    assert f"{name} " in out and "1/1 cases passed" in out
    # the snapshot strip (seed Figs. 17, 19, 21, 23): one frame per reported instant
    instants = report["snapshots"]
    assert 4 <= len(instants) <= 6 and "plots/snapshots.png" in report["plots"]
    times = [s["t"] for s in instants]
    with np.load(run_dir / "timeseries.npz") as npz:
        t_end = float(npz["t"][-1])
    assert times[0] == 0.0 and times == sorted(times) and times[-1] == pytest.approx(t_end)
    strip = cv2.imread(str(run_dir / "plots" / "snapshots.png"))
    width = StripCamera().frame_width
    assert strip.shape[1] == len(instants) * width + (len(instants) + 1) * GAP_PX
    if name == "safety_tasks_hqp":
        labels = " ".join(s["label"] for s in instants)
        assert "closest to the base wall" in labels and "closest self-collision pair" in labels
    if name in ("uncoordinated_motion", "coordinated_motion"):
        # the moving-target phase ran inside the short run, with its checks and plot
        for kind in ("tracking_position", "tracking_orientation", "final_position"):
            assert any(n.endswith(f"_{kind}_error") for n in names), kind
        assert any(p.endswith("_tracking_errors.png") for p in pngs)
        with np.load(run_dir / "timeseries.npz") as npz:
            assert {"step", "trajectory", "settle"} <= set(npz["phase"].tolist())


def test_unknown_case_is_bad_input(tmp_path, capsys):
    assert main(["validate", "nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "nope: no such validation case; allowed: " in err and "swivel_angle" in err


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("  case: swivel_angle\n  ramp: 3.0\n", r"validation\.swivel_angle\.ramp: unknown field"),
        ("  case: coordinated_motion\n  alpha: 2.0\n",
         r"validation\.coordinated_motion\.alpha: Input should be less than or equal to 1 \(got 2"),
        ("  case: orbit\n", r"validation: .*'orbit'.*expected tags: 'movo_tray_clik'"),
        ("  case: uncoordinated_motion\n  short_duration_s: 3.0\n  trajectory: {start_s: 3.0}\n",
         r"short_duration_s 3 s ends before the trajectory and its final window \(6 s\); "
         r"allowed: short_duration_s >= trajectory.start_s"),
        ("  case: coordinated_motion\n  ramp_s: 2.0\n  trajectory: {start_s: 2.0}\n",
         r"trajectory.start_s 2 s leaves no 0.5 s window after the step's ramp"),
    ],
)
def test_bad_scenario_file_gives_one_line_exit_2(tmp_path, capsys, text, expected):
    path = tmp_path / "bad_case.yaml"
    path.write_text("schema: harvest-sim/scenario/1\nname: bad_case\nrobot: farming_robot\n"
                    "validation:\n" + text)
    assert main(["validate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    assert str(path) in err
    assert pytest.importorskip("re").search(expected, err), err


def test_bad_rate_ratio_in_a_scenario_file(tmp_path, capsys):
    path = tmp_path / "bad_rate.yaml"
    path.write_text("schema: harvest-sim/scenario/1\nname: bad_rate\nrobot: farming_robot\n"
                    "control: {rate_hz: 100, physics_substeps: 4, physics_rate_hz: 350}\n"
                    "validation: {case: swivel_angle}\n")
    assert main(["validate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "bad_rate.yaml: control:" in err and "allowed: 400" in err


def test_unknown_start_joint_names_the_allowed_joints(tmp_path, capsys):
    path = tmp_path / "bad_joint.yaml"
    path.write_text("schema: harvest-sim/scenario/1\nname: bad_joint\nrobot: farming_robot\n"
                    "validation: {case: swivel_angle, start_joints: {elbow: 1.0}}\n")
    assert main(["validate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "validation.start_joints.elbow: unknown joint; allowed: torso_lift_joint" in err
    report = json.loads((tmp_path / "out" / "bad_joint" / "report.json").read_text())
    assert report["outcome"] == "error"


# ------------------------------------------------------------------------------------------------
# Hard cases: the hierarchy keeps the robot safe when the lower tasks cannot be met
# ------------------------------------------------------------------------------------------------
def _checks(case, arrays):
    return {c.name: c for c in case.checks(arrays)}


def test_target_out_of_reach_keeps_limits_and_stays_finite():
    # 1.5 m straight up: beyond the torso lift and the arms; the base cannot help vertically
    scenario = _variant("uncoordinated_motion",
                        left=PoseOffsets(delta_p_m=(0.0, 0.0, 1.5)),
                        right=PoseOffsets(delta_p_m=(0.0, 0.0, 1.5)))
    case, arrays = simulate_case(scenario, duration_s=2.0)
    checks = _checks(case, arrays)
    for name in ("joint_position_limits", "joint_velocity_limits", "solver_failures",
                 "state_finite"):
        assert checks[name].passed, checks[name]
    error = arrays["ee_error"]
    assert np.all(np.isfinite(error)) and np.all(np.isfinite(arrays["zeta"]))
    assert not checks["left_position_error"].passed  # unreachable, and reported as such
    assert 0.3 < np.linalg.norm(error[-1, :3]) < 1.5  # it got as close as the limits allow


def test_wall_conflicting_with_a_pose_target():
    from harvest_sim.validation import UncoordinatedCase

    # a pose case with the seed's base wall added: the target (0.4 m down) lies behind the wall
    class WalledPose(UncoordinatedCase):
        def controller(self):
            from control.hqp import Level
            from control.tasks import Point, Uncoordinated, VirtualWall
            from harvest_sim.sim.runner import SafetySpec, WallSpec

            pts = {f"{s}_tcp": Point(self.model.tcp_frame(s)) for s in ("left", "right")}
            wall = VirtualWall("wall", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], list(pts.values()),
                               frame="base_link", d_min=0.6)
            self.safety = SafetySpec(walls=(WallSpec("wall", "base_link", (0, 0, 0), (0, 0, 1),
                                                     pts, 0.6),))
            return self.hqp([self.limit_level(), Level([wall]),
                             Level([Uncoordinated("uncoordinated")], damping=self.damping())])

    scenario = _variant("uncoordinated_motion",
                        left=PoseOffsets(delta_p_m=(0.0, 0.0, -0.4)),
                        right=PoseOffsets(delta_p_m=(0.0, 0.0, -0.4)))
    case, arrays = simulate_case(scenario, duration_s=2.0, case_cls=WalledPose)
    wall = arrays["wall_distance"]
    assert np.min(wall) > 0.6 - 2e-3  # measured on the simulated TCPs
    assert np.all(np.isfinite(arrays["ee_error"]))
    final = np.linalg.norm(arrays["ee_error"][-1, :3])
    assert 0.1 < final < 0.4  # stopped at the wall, short of the target


def test_start_outside_a_joint_limit_is_pushed_back_inside():
    scenario = _variant("swivel_angle", start_joints={"arm_left_4_joint": 2.40})  # limit 2.3562
    case, arrays = simulate_case(scenario, duration_s=2.0)
    i = case.model.q_index("arm_left_4_joint")
    q, q_d = arrays["q"][:, i], arrays["q_d"][:, i]
    assert np.all(np.isfinite(arrays["q"])) and np.all(np.isfinite(arrays["zeta"]))
    assert q_d[-1] <= case.model.q_upper[i] - 0.01 + 1e-6  # back inside the soft limit
    assert q[-1] <= case.model.q_upper[i]
    assert np.all(q_d <= q_d[0] + 1e-12)  # never further out than the start
    inside = int(np.argmax(q_d <= case.model.q_upper[i]))
    assert inside > 0 and np.all(np.diff(q_d[: inside + 1]) < 0)  # straight back in
    assert _checks(case, arrays)["solver_failures"].passed


def test_stretched_arm_singularity_gives_bounded_zeta():
    stretched = {f"arm_{s}_{k}_joint": 0.0 for s in ("left", "right") for k in range(1, 8)}
    # both arms straight out sideways (TIAGo q = 0), then asked to reach 0.3 m further out
    scenario = _variant("uncoordinated_motion", start_joints=stretched,
                        left=PoseOffsets(delta_p_m=(0.0, 0.3, 0.0)),
                        right=PoseOffsets(delta_p_m=(0.0, -0.3, 0.0)))
    case, arrays = simulate_case(scenario, duration_s=1.5)
    zeta = arrays["zeta"]
    assert np.all(np.isfinite(zeta))
    assert np.all(np.abs(zeta) <= case.model.zeta_max[None, :] + 1e-9)
    checks = _checks(case, arrays)
    assert checks["joint_velocity_limits"].passed and checks["solver_failures"].passed


def test_pair_labels_and_panels_follow_the_seed_numbering():
    """robots.md §A.5: seed joint j is arm_{j-2} (joint 6 = elbow arm_4, joint 8 = wrist arm_6);
    the panels are Fig. 16's a)-n), an arm-arm pair in the panels of both its points."""
    from control.kinematics import RobotModel
    from control.tasks import Midpoint, Point, seed_self_collision_pairs
    from harvest_sim.sim.runner import PairSpec
    from harvest_sim.validation import seed_pair_groups

    a = Point("arm_left_4_link")
    b = Midpoint(Point("arm_right_1_link"), Point("arm_right_2_link"))
    assert pair_label(a, b) == "left joint 6 | right mid 3–4"
    assert pair_label(Point("arm_right_tcp_link"), Point("arm_left_6_link")) == (
        "right EE | left joint 8")
    pairs = seed_self_collision_pairs(RobotModel.load("farming_robot"))
    groups = seed_pair_groups([PairSpec(pair_label(p, q), p, q, 0.1) for p, q in pairs])
    assert [k.split(")")[0] for k in groups] == list("abcdefghilmn")
    assert list(groups)[1] == "b) EE vs other arm's joint 6, joint 8, EE"
    # a) 2 EEs x head/torso; b) L EE-R {6, 8, EE} and R EE-L {6, 8} (EE-EE once); c) 3 mids x 2
    assert [len(v) for v in groups.values()][:3] == [4, 5, 6]


def test_each_case_kind_has_one_module_a_registry_line_and_a_scenario():
    kinds = set()
    for model in typing.get_args(typing.get_args(ValidationConfig)[0]):
        kinds.add(model.model_fields["case"].default)
    assert kinds == set(VALIDATION_CASES)
    scenarios = Path(__file__).resolve().parents[2] / "scenarios"
    for kind, cls in VALIDATION_CASES.items():
        assert cls.__module__ == f"harvest_sim.validation.{kind}"  # one case per file
        assert load_scenario(str(scenarios / f"{kind}.yaml")).validation.case == kind


def test_public_names_of_the_former_module_still_import():
    import harvest_sim.validation as validation

    for name in ("Check", "CaseResult", "ValidationCase", "SafetyTasksCase", "UncoordinatedCase",
                 "CoordinatedCase", "SwivelCase", "MovoTrayCase", "VALIDATION_CASES",
                 "check_at_least", "check_at_most", "safety_checks", "convergence_check",
                 "quintic", "ramp", "rotation_error", "wrap_angle", "final_window", "pair_label",
                 "seed_pair_groups", "load_case_scenario", "simulate_case", "run_case",
                 "run_validation", "format_table", "ROUNDING", "SIDES", "GRAVITY"):
        assert hasattr(validation, name), name


def test_tracking_needs_the_feed_forward_twist():
    """Without the path's twist the pose task lags the moving target by about v / K (0.07 m/s
    peak, K = 5 1/s: ~14 mm), far beyond the 2 mm bound; with it the error stays well inside."""
    from harvest_sim.validation import UncoordinatedCase

    class NoFeedForward(UncoordinatedCase):
        def targets(self, t):
            return {side: (pose, np.zeros(6)) for side, (pose, _) in super().targets(t).items()}

    scenario = load_scenario("uncoordinated_motion")
    end = scenario.validation.trajectory.end_s
    case, arrays = simulate_case(scenario, duration_s=end, case_cls=NoFeedForward)
    checks = _checks(case, arrays)
    lag = checks["left_tracking_position_error"]
    assert not lag.passed and 8e-3 < lag.value < 3e-2, lag
    assert checks["left_position_error"].passed  # the step alone still converges


def test_plotted_quaternions_keep_one_sign_along_time_and_beside_the_desired_ones():
    from harvest_sim.validation.pose import continuous_quaternions

    angle = np.linspace(2.6, 3.6, 11)            # a turn about z through 180°: w crosses zero
    stored = np.c_[np.zeros((11, 2)), np.sin(angle / 2), np.cos(angle / 2)]
    stored[stored[:, 3] < 0] *= -1.0             # how they are stored (w >= 0)
    smooth = continuous_quaternions(stored)
    assert np.all(np.einsum("ij,ij->i", smooth[1:], smooth[:-1]) > 0.9)
    assert np.allclose(np.abs(smooth), np.abs(stored))   # same rotations
    aligned = continuous_quaternions(-smooth + 1e-3, smooth)
    assert np.all(np.einsum("ij,ij->i", aligned, smooth) > 0)


def test_a_failed_check_exits_1_and_says_so(tmp_path, capsys):
    # 0.3 s is far too short for the pose errors to converge below 1 mm
    path = tmp_path / "too_short.yaml"
    path.write_text("schema: harvest-sim/scenario/1\nname: too_short\nrobot: farming_robot\n"
                    "validation: {case: uncoordinated_motion, duration_s: 0.3, "
                    "short_duration_s: 0.3}\n")
    assert main(["validate", str(path), "--short", "--out", str(tmp_path / "out")]) == 1
    out = capsys.readouterr().out
    assert "left_position_error" in out and "FAIL" in out and "0/1 cases passed" in out
    report = json.loads((tmp_path / "out" / "too_short" / "report.json").read_text())
    assert report["outcome"] == "failed"
    failed = {c["name"] for c in report["checks"] if not c["passed"]}
    assert "left_position_error" in failed and "joint_position_limits" not in failed
