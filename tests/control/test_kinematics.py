"""control.RobotModel: the model is the robot.

* every frame Jacobian equals central finite differences of the forward kinematics, moving q
  through ``integrate`` (so the base columns test the base model S(q) too);
* the TIAGo++ DH tables of shared/reference/robots.md A.2 give the same flange pose as the URDF;
* the PAL home pose gives the flange/elbow/wrist positions listed in robots.md A.2;
* marker frames sit where docs/CONTRACTS.md §1 says; left and right arms mirror;
* bad inputs raise errors that name the file/frame and the allowed values.

No pybullet here: the PyBullet comparison lives in tests/harvest_sim/test_model_matches_pybullet.py.
"""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from kinematics_helpers import random_q

from control.exceptions import ControlError, FrameNotFound, UrdfError
from control.kinematics import RobotModel
from control.resources import robot_names
from control.spatial import log_so3
from control.urdf import parse_urdf, parse_urdf_string

DATA = Path(__file__).resolve().parents[1] / "data"
TEST_URDFS = ["test_mobile_dual_arm.urdf", "test_fixed_arm.urdf"]
ROBOTS = robot_names()
TIAGO_ARM_ROBOTS = ("farming_robot", "tiago_farming")  # both carry TIAGo++ arms (robots.md A.1)

_MODELS: dict[str, RobotModel] = {}


def get_model(key: str) -> RobotModel:
    """Models are cached across tests: building one composes the whole tree symbolically."""
    if key not in _MODELS:
        _MODELS[key] = (
            RobotModel.from_urdf(DATA / key) if key.endswith(".urdf") else RobotModel.load(key)
        )
    return _MODELS[key]




def finite_difference_jacobians(model, q, frames, h=1e-6):
    """(6, nζ) and (6, nq) Jacobians of each frame origin by central differences.

    ζ columns: q± = integrate(q, ±h e_k, 1). q columns (head, fingers, ...): q± = q ± h e_i.
    Orientation: ω ≈ log(R(q+) R(q−)ᵀ) / 2h.
    """

    def fd(q_plus, q_minus):
        poses_p = model.frame_poses(frames, q_plus)
        poses_m = model.frame_poses(frames, q_minus)
        cols = []
        for tp, tm in zip(poses_p, poses_m):
            v = (tp[:3, 3] - tm[:3, 3]) / (2 * h)
            w = log_so3(tp[:3, :3] @ tm[:3, :3].T) / (2 * h)
            cols.append(np.concatenate([v, w]))
        return cols

    jz = [np.zeros((6, model.nzeta)) for _ in frames]
    for k in range(model.nzeta):
        e = np.zeros(model.nzeta)
        e[k] = h
        for f, col in enumerate(fd(model.integrate(q, e, 1.0), model.integrate(q, -e, 1.0))):
            jz[f][:, k] = col
    jq = [np.zeros((6, model.nq)) for _ in frames]
    for i in range(model.nq):
        e = np.zeros(model.nq)
        e[i] = h
        for f, col in enumerate(fd(q + e, q - e)):
            jq[f][:, i] = col
    return jz, jq


ALL_MODELS = TEST_URDFS + ROBOTS


# ----------------------------------------------------------------------------- Jacobians


@pytest.mark.parametrize("key", ALL_MODELS)
def test_every_frame_jacobian_matches_finite_differences(key: str) -> None:
    model = get_model(key)
    rng = np.random.default_rng(20240611)
    frames = model.frame_names
    worst = 0.0
    for _ in range(3):
        q = random_q(model, rng)
        jz_fd, jq_fd = finite_difference_jacobians(model, q, frames)
        jz_all = model.frame_jacobians(frames, q)
        for f, frame in enumerate(frames):
            jz = model.frame_jacobian(frame, q) if f % 5 == 0 else jz_all[f]
            jq = model.frame_jacobian_q(frame, q)
            worst = max(worst, np.abs(jz - jz_fd[f]).max(), np.abs(jq - jq_fd[f]).max())
            np.testing.assert_allclose(jz, jz_fd[f], atol=1e-6, err_msg=f"{key} {frame} (zeta)")
            np.testing.assert_allclose(jq, jq_fd[f], atol=1e-6, err_msg=f"{key} {frame} (q)")
            # ζ Jacobian = q̇ Jacobian · S(q)
            np.testing.assert_allclose(jz, jq @ model.zeta_to_qdot(q), atol=1e-14)
    print(f"{key}: max |J - J_fd| = {worst:.2e}")


@pytest.mark.parametrize("key", ALL_MODELS)
def test_jacobian_of_an_offset_point(key: str) -> None:
    model = get_model(key)
    rng = np.random.default_rng(1)
    frame = model.frame_names[-1]
    point = np.array([0.05, -0.12, 0.3])
    h = 1e-6
    for _ in range(3):
        q = random_q(model, rng)
        jac = model.frame_jacobian(frame, q, point=point)
        p_fn = ca.Function("p", [qs := ca.SX.sym("q", model.nq)],
                           [model.pose_expr(frame, qs, point=point)[0]])
        for k in range(model.nzeta):
            e = np.zeros(model.nzeta)
            e[k] = h
            fd = (p_fn(model.integrate(q, e, 1.0)) - p_fn(model.integrate(q, -e, 1.0))).full()
            np.testing.assert_allclose(jac[:3, k], fd.ravel() / (2 * h), atol=1e-6)
        np.testing.assert_allclose(jac[3:], model.frame_jacobian(frame, q)[3:], atol=1e-15)


@pytest.mark.parametrize("key", TEST_URDFS[:1] + ROBOTS[:1])
def test_symbolic_sx_mx_match_numeric(key: str) -> None:
    model = get_model(key)
    rng = np.random.default_rng(2)
    q = random_q(model, rng)
    zeta = rng.normal(size=model.nzeta)
    frame = model.frame_names[-1]
    point = [0.01, 0.02, 0.03]
    for sym in (ca.SX, ca.MX):
        qs, zs = sym.sym("q", model.nq), sym.sym("zeta", model.nzeta)
        p, rot = model.pose_expr(frame, qs, point=point)
        f = ca.Function(
            "f", [qs, zs],
            [p, rot, model.jacobian_expr(frame, qs, point=point), model.zeta_to_qdot_expr(qs),
             model.integrate_expr(qs, zs, 0.37), model.jacobian_q_expr(frame, qs)],
        )
        p_n, r_n, j_n, s_n, qn_n, jq_n = (x.full() for x in f(q, zeta))
        pose = model.frame_pose(frame, q)
        np.testing.assert_allclose(p_n.ravel(), pose[:3, :3] @ point + pose[:3, 3], atol=1e-14)
        np.testing.assert_allclose(r_n, pose[:3, :3], atol=1e-14)
        np.testing.assert_allclose(j_n, model.frame_jacobian(frame, q, point), atol=1e-14)
        np.testing.assert_allclose(s_n, model.zeta_to_qdot(q), atol=1e-15)
        np.testing.assert_allclose(qn_n.ravel(), model.integrate(q, zeta, 0.37), atol=1e-14)
        np.testing.assert_allclose(jq_n, model.frame_jacobian_q(frame, q), atol=1e-14)


def test_frame_kinematics_returns_poses_and_jacobians_in_one_call() -> None:
    model = get_model(TEST_URDFS[0])
    q = random_q(model, np.random.default_rng(4))
    frames = [model.tcp_frame("left"), model.tcp_frame("right")]
    poses, jacs = model.frame_kinematics(frames, q)
    for frame, pose, jac in zip(frames, poses, jacs):
        np.testing.assert_array_equal(pose, model.frame_pose(frame, q))
        np.testing.assert_allclose(jac, model.frame_jacobian(frame, q), atol=1e-15)
    # the poses alone (no Jacobians computed) are the same numbers bit for bit
    for pose, alone in zip(poses, model.frame_poses(frames, q)):
        np.testing.assert_array_equal(alone, pose)
    # returned arrays are copies: a later call does not overwrite them
    before = jacs[0].copy()
    model.frame_jacobians(frames, random_q(model, np.random.default_rng(5)))
    np.testing.assert_array_equal(jacs[0], before)


def test_model_survives_pickling() -> None:
    model = get_model(TEST_URDFS[0])
    q = random_q(model, np.random.default_rng(6))
    frame = model.tcp_frame("right")
    model.frame_jacobian(frame, q)  # populate the caches first
    clone = pickle.loads(pickle.dumps(model))
    assert clone.q_names == model.q_names and clone.zeta_names == model.zeta_names
    np.testing.assert_array_equal(clone.frame_jacobian(frame, q), model.frame_jacobian(frame, q))


# ---------------------------------------------------------------------- q, ζ and integrate


def test_q_and_zeta_order_follow_the_contract() -> None:
    model = get_model(TEST_URDFS[0])
    # torso_yaw_joint comes first in the file; lift must still come first. arm_right_2 is
    # listed before arm_right_1 in the file; arms are ordered by number.
    assert model.q_names[:5] == ["base_x", "base_y", "base_yaw", "torso_lift_joint",
                                 "torso_yaw_joint"]
    assert model.groups["arm_right"] == [f"arm_right_{i}_joint" for i in range(1, 7)]
    assert model.groups["head"] == ["head_1_joint", "head_2_joint"]
    assert model.groups["other"] == ["conveyor_joint"]
    assert model.q_names[-1] == "conveyor_joint"
    assert model.zeta_names[:2] == ["base_v", "base_omega"]
    assert model.zeta_names[2:] == (
        model.groups["torso"] + model.groups["arm_left"] + model.groups["arm_right"]
    )
    assert model.nzeta == 2 + 2 + 6 + 6
    assert model.base_type == "unicycle"
    assert model.q_index("head_2_joint") == 18
    assert model.zeta_index("arm_left_1_joint") == 4
    # defaults without robot.yaml: base limits, camera frame, zero home
    np.testing.assert_allclose(model.zeta_max[:2], [0.5, 0.6])
    assert model.camera_frame == "xtion_optical_frame"
    np.testing.assert_array_equal(model.home_q(), np.zeros(model.nq))
    assert np.isinf(model.q_lower[:3]).all() and np.isinf(model.q_upper[:3]).all()
    i = model.q_index("arm_left_3_joint")  # continuous
    assert np.isinf(model.q_lower[i]) and model.qdot_max[i] == 2.3
    fixed = get_model(TEST_URDFS[1])
    assert fixed.base_type == "fixed"
    assert fixed.zeta_names == ["arm_left_1_joint", "arm_left_2_joint", "arm_left_3_joint"]
    assert fixed.groups["other"] == ["wrist_roll"]


@pytest.mark.parametrize("key", ALL_MODELS)
def test_real_robot_groups(key: str) -> None:
    model = get_model(key)
    assert model.q_names[: len(model.groups["base"])] == model.groups["base"]
    assert model.nq == len(set(model.q_names))
    if key in ROBOTS:
        assert model.groups["base"] == ["base_x", "base_y", "base_yaw"]
        assert len(model.groups["arm_left"]) == len(model.groups["arm_right"]) == 7
        assert model.zeta_names[0] in ("base_v", "base_vx")
        assert model.camera_frame == "xtion_optical_frame"
        home = model.home_q()
        assert np.all(home >= model.q_lower) and np.all(home <= model.q_upper)
        for name, (link, a, b, radius) in model.self_collision_primitives.items():
            assert link in model.frame_names, name
            assert a.shape == b.shape == (3,) and radius > 0


def test_unicycle_integration_is_exact_for_constant_velocity() -> None:
    model = get_model(TEST_URDFS[0])
    rng = np.random.default_rng(8)
    q0 = random_q(model, rng)
    zeta = rng.normal(size=model.nzeta)
    one = model.integrate(q0, zeta, 2.0)
    many = q0.copy()
    for _ in range(1000):
        many = model.integrate(many, zeta, 0.002)
    np.testing.assert_allclose(one, many, atol=1e-11)
    # the circle: radius v/ω about the centre left of the robot
    v, w = zeta[0], zeta[1]
    psi = q0[2]
    centre = q0[:2] + v / w * np.array([-np.sin(psi), np.cos(psi)])
    np.testing.assert_allclose(np.linalg.norm(one[:2] - centre), abs(v / w), rtol=1e-12)
    # straight line when ω = 0; head/finger/other entries unchanged
    zeta[1] = 0.0
    line = model.integrate(q0, zeta, 2.0)
    np.testing.assert_allclose(line[:2] - q0[:2], 2.0 * v * np.array([np.cos(psi), np.sin(psi)]),
                               atol=1e-14)
    not_in_zeta = model.groups["head"] + model.groups["fingers"] + model.groups["other"]
    idx = [model.q_index(n) for n in not_in_zeta]
    np.testing.assert_array_equal(line[idx], q0[idx])


def _copy_with_yaml(tmp_path: Path, yaml_text: str) -> Path:
    urdf = tmp_path / "robot_under_test.urdf"
    shutil.copy(DATA / TEST_URDFS[0], urdf)
    (tmp_path / "robot.yaml").write_text(yaml_text)
    return urdf


def test_robot_yaml_omnidirectional_base(tmp_path: Path) -> None:
    urdf = _copy_with_yaml(tmp_path, """
base: omnidirectional
base_velocity_limits: {linear: 0.3, angular: 0.4}
camera_frame: xtion_link
home: {torso_lift_joint: 0.15, arm_left_1_joint: -1.1}
self_collision_primitives:
  torso: {link: torso_lift_link, a: [0, 0, -0.3], b: [0, 0, 0.1], radius: 0.12}
""")
    model = RobotModel.from_urdf(urdf)
    assert model.base_type == "omnidirectional"
    assert model.zeta_names[:3] == ["base_vx", "base_vy", "base_omega"]
    np.testing.assert_allclose(model.zeta_max[:3], [0.3, 0.3, 0.4])
    assert model.camera_frame == "xtion_link"
    home = model.home_q()
    assert home[model.q_index("torso_lift_joint")] == 0.15
    assert home[model.q_index("arm_left_1_joint")] == -1.1
    link, a, b, radius = model.self_collision_primitives["torso"]
    assert link == "torso_lift_link" and radius == 0.12
    np.testing.assert_array_equal(b, [0, 0, 0.1])
    rng = np.random.default_rng(9)
    frames = [model.tcp_frame("left"), "xtion_optical_frame"]
    q = random_q(model, rng)
    jz_fd, _ = finite_difference_jacobians(model, q, frames)
    for jac, fd in zip(model.frame_jacobians(frames, q), jz_fd):
        np.testing.assert_allclose(jac, fd, atol=1e-6)
    # omni base: a pure sideways command moves the base along its own y axis
    zeta = np.zeros(model.nzeta)
    zeta[1] = 0.2
    q1 = model.integrate(q, zeta, 1.0)
    np.testing.assert_allclose(q1[:2] - q[:2], 0.2 * np.array([-np.sin(q[2]), np.cos(q[2])]),
                               atol=1e-15)


# --------------------------------------------------------------------- TIAGo++ arm facts


def _dh(a, alpha, d, theta):
    """Standard (distal) DH: Rz(θ) Tz(d) Tx(a) Rx(α)."""
    c, s, ca_, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [[c, -s * ca_, s * sa, a * c], [s, c * ca_, -c * sa, a * s], [0, sa, ca_, d], [0, 0, 0, 1]]
    )


PI = np.pi
# shared/reference/robots.md A.2: torso_lift_link → DH frame 0, rows (a, α, d, θ0), frame 7 → tool
TIAGO_DH = {
    "right": (
        np.array([[0, 1, 0, 0.02556], [-1, 0, 0, -0.19], [0, 0, 1, -0.171], [0, 0, 0, 1.0]]),
        [(0.125, -PI / 2, -0.031, 0), (0, PI / 2, -0.021, -PI / 2), (0.020, PI / 2, -0.3115, 0),
         (0.020, -PI / 2, 0, PI), (0, PI / 2, 0.312, PI / 2), (0, PI / 2, 0, PI),
         (0, 0, 0.046, 0)],
        np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0.0]]),
    ),
    "left": (
        np.array([[0, 1, 0, 0.02556], [1, 0, 0, 0.19], [0, 0, -1, -0.171], [0, 0, 0, 1.0]]),
        [(0.125, PI / 2, 0.031, 0), (0, PI / 2, 0.018, PI / 2), (0.020, -PI / 2, 0.3115, PI),
         (0.020, PI / 2, 0, PI), (0, PI / 2, -0.312, -PI / 2), (0, PI / 2, 0, PI),
         (0, 0, -0.046, 0)],
        np.array([[0, -1, 0], [0, 0, 1], [-1, 0, 0.0]]),
    ),
}
# PAL home (robots.md A.2, tiago_motions_general.yaml): both arms, torso lift 0.15 m
PAL_HOME_ARM = [-1.1, 1.4679, 2.714, 1.7095, -1.5708, 1.37, 0.0]
PAL_HOME_LIFT = 0.15
# robots.md A.2 gives these in TIAGo's base_link; torso_lift_link sits at (−0.062, 0, 0.790 + lift)
# there. We compare in the torso frame so that our farming base's height does not enter.
_TORSO_IN_TIAGO_BASE = np.array([-0.062, 0.0, 0.790 + PAL_HOME_LIFT])
PAL_HOME_FLANGE = {"left": np.array([0.1547, 0.2282, 0.4657]) - _TORSO_IN_TIAGO_BASE,
                   "right": np.array([0.1533, -0.2255, 0.4657]) - _TORSO_IN_TIAGO_BASE}
PAL_HOME_ELBOW_Z = 0.4251 - _TORSO_IN_TIAGO_BASE[2]
PAL_HOME_WRIST_Z = 0.4203 - _TORSO_IN_TIAGO_BASE[2]


def dh_flange(side: str, q_arm) -> np.ndarray:
    t0, rows, r7 = TIAGO_DH[side]
    out = t0.copy()
    for (a, alpha, d, theta0), qi in zip(rows, q_arm):
        out = out @ _dh(a, alpha, d, qi + theta0)
    tool = np.eye(4)
    tool[:3, :3] = r7
    return out @ tool


def test_dh_tables_reproduce_the_pal_home_numbers() -> None:
    """Checks the test's own DH implementation against robots.md before using it on URDFs."""
    for side in ("left", "right"):
        np.testing.assert_allclose(dh_flange(side, PAL_HOME_ARM)[:3, 3], PAL_HOME_FLANGE[side],
                                   atol=1e-4)


def torso_frame(model: RobotModel) -> str:
    """The link the arms are mounted on: child of the last torso joint (contract §1)."""
    return model.urdf.joint(model.groups["torso"][-1]).child


def relative(model, frame, ref, q):
    return np.linalg.solve(model.frame_pose(ref, q), model.frame_pose(frame, q))


def _require(robot: str) -> RobotModel:
    if robot not in ROBOTS:
        pytest.skip(f"assets/robots/{robot} not present yet")
    return get_model(robot)


@pytest.mark.parametrize("robot", TIAGO_ARM_ROBOTS)
@pytest.mark.parametrize("side", ["left", "right"])
def test_urdf_arm_equals_tiago_dh_chain(robot: str, side: str) -> None:
    model = _require(robot)
    rng = np.random.default_rng(31)
    ref = torso_frame(model)
    arm = [model.q_index(n) for n in model.groups[f"arm_{side}"]]
    worst = 0.0
    for _ in range(100):
        q = random_q(model, rng)
        err = np.abs(relative(model, model.flange_frame(side), ref, q) - dh_flange(side, q[arm]))
        worst = max(worst, err.max())
    print(f"{robot} {side}: max |T_urdf - T_dh| = {worst:.1e}")
    assert worst < 1e-9


@pytest.mark.parametrize("robot", TIAGO_ARM_ROBOTS)
def test_pal_home_pose_positions(robot: str) -> None:
    model = _require(robot)
    q = np.zeros(model.nq)
    q[model.q_index("torso_lift_joint")] = PAL_HOME_LIFT
    for side in ("left", "right"):
        for name, value in zip(model.groups[f"arm_{side}"], PAL_HOME_ARM):
            q[model.q_index(name)] = value
    ref = torso_frame(model)
    for side in ("left", "right"):
        flange = relative(model, model.flange_frame(side), ref, q)[:3, 3]
        np.testing.assert_allclose(flange, PAL_HOME_FLANGE[side], atol=1e-3)
        elbow = relative(model, f"arm_{side}_4_link", ref, q)[:3, 3]
        wrist = relative(model, f"arm_{side}_6_link", ref, q)[:3, 3]
        assert abs(elbow[2] - PAL_HOME_ELBOW_Z) < 1e-3
        assert abs(wrist[2] - PAL_HOME_WRIST_Z) < 1e-3


@pytest.mark.parametrize("robot", TIAGO_ARM_ROBOTS)
def test_left_right_mirror_up_to_the_3mm_asymmetry(robot: str) -> None:
    """Same joint vector on both arms → positions mirrored in y of the torso frame, except for
    the unmirrored 1.5 mm arm_3 offset (robots.md A.2): at most 3 mm apart."""
    model = _require(robot)
    rng = np.random.default_rng(41)
    ref = torso_frame(model)
    mirror = np.diag([1.0, -1.0, 1.0])
    left = [model.q_index(n) for n in model.groups["arm_left"]]
    right = [model.q_index(n) for n in model.groups["arm_right"]]
    worst = 0.0
    for _ in range(50):
        q = random_q(model, rng)
        q[right] = q[left]
        for kind in ("flange", "wrist", "elbow"):
            p_l = relative(model, getattr(model, f"{kind}_frame")("left"), ref, q)[:3, 3]
            p_r = relative(model, getattr(model, f"{kind}_frame")("right"), ref, q)[:3, 3]
            worst = max(worst, np.linalg.norm(p_l - mirror @ p_r))
    assert worst <= 0.003 + 1e-9
    assert worst > 0.001  # the asymmetry is really there (not silently "fixed")


@pytest.mark.parametrize("robot", ROBOTS)
def test_marker_frames_are_where_the_contract_says(robot: str) -> None:
    """B = arm_1 origin, E = arm_4 origin, W = arm_6 origin, S on the axes of joints 2 and 3."""
    model = get_model(robot)
    rng = np.random.default_rng(51)
    for _ in range(5):
        q = random_q(model, rng)
        for side in ("left", "right"):
            def pos(frame, q=q):
                return model.frame_pose(frame, q)[:3, 3]

            joints = model.groups[f"arm_{side}"]
            origin = {k: pos(model.urdf.joint(joints[k - 1]).child) for k in (1, 4, 6)}
            np.testing.assert_allclose(pos(model.mount_frame(side)), origin[1], atol=1e-12)
            np.testing.assert_allclose(pos(model.elbow_frame(side)), origin[4], atol=1e-12)
            np.testing.assert_allclose(pos(model.wrist_frame(side)), origin[6], atol=1e-12)
            s = pos(model.shoulder_frame(side))
            for k in (2, 3):
                link = model.urdf.joint(joints[k - 1]).child
                axis = model.frame_jacobian_q(link, q)[3:, model.q_index(joints[k - 1])]
                off = s - pos(link)
                assert np.linalg.norm(off - (off @ axis) * axis) < 1e-9, f"{side} S vs axis {k}"


# ------------------------------------------------------------------------------- errors


def test_missing_file() -> None:
    with pytest.raises(UrdfError, match=r"nowhere\.urdf: URDF file not found"):
        RobotModel.from_urdf(DATA / "nowhere.urdf")


def test_malformed_xml_names_file_and_line(tmp_path: Path) -> None:
    bad = tmp_path / "broken.urdf"
    bad.write_text('<?xml version="1.0"?>\n<robot name="r">\n  <link name="a">\n</robot>\n')
    with pytest.raises(UrdfError, match=r"broken\.urdf: malformed XML at line 4"):
        parse_urdf(bad)


def test_unsupported_joint_type_lists_allowed(tmp_path: Path) -> None:
    text = (DATA / TEST_URDFS[1]).read_text().replace(
        '<joint name="wrist_roll" type="continuous">', '<joint name="wrist_roll" type="floating">'
    )
    bad = tmp_path / "floating.urdf"
    bad.write_text(text)
    with pytest.raises(
        UrdfError,
        match=r"floating\.urdf: joint 'wrist_roll': unsupported joint type 'floating'; "
        r"allowed: fixed, revolute, continuous, prismatic",
    ):
        RobotModel.from_urdf(bad)


_TWO_LINKS = '<robot name="r"><link name="a"/><link name="b"/>{}</robot>'


@pytest.mark.parametrize(
    ("joint", "message"),
    [
        ('<joint type="fixed"><parent link="a"/><child link="b"/></joint>',
         r"t\.urdf: <joint>: <joint> is missing the required attribute 'name'"),
        ('<joint name="j"><parent link="a"/><child link="b"/></joint>',
         r"joint 'j': <joint name='j'> is missing the required attribute 'type'"),
        ('<joint name="j" type="revolute"><parent link="a"/><child link="b"/></joint>',
         r"joint 'j': a revolute joint needs a <limit> element"),
        ('<joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
         '<limit lower="0" upper="1" velocity="1"/></joint>',
         r"joint 'j' <limit>: <limit> is missing the required attribute 'effort'"),
        ('<joint name="j" type="fixed"><parent link="a"/></joint>',
         r"joint 'j': missing <child link=\.\.\.> element"),
        ('<joint name="j" type="fixed"><parent link="a"/><child link="ghost"/></joint>',
         r"joint 'j': child link 'ghost' is not a <link> of the robot"),
        ('<joint name="j" type="fixed"><origin xyz="1 2"/><parent link="a"/><child link="b"/>'
         '</joint>', r"joint 'j' <origin>: xyz='1 2' must be 3 finite numbers"),
        ('<joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 0"/>'
         '<limit effort="1" velocity="1"/></joint>', r"<axis xyz> must be a non-zero vector"),
        ('', r"the tree must have one root link, found 2: \['a', 'b'\]"),
        ('<joint name="j" type="fixed"><parent link="a"/><child link="b"/></joint>'
         '<joint name="k" type="fixed"><parent link="b"/><child link="a"/></joint>',
         r"every link is a child of some joint \(the joints form a cycle\)"),
    ],
)
def test_bad_urdf_elements(joint: str, message: str) -> None:
    with pytest.raises(UrdfError, match=message):
        parse_urdf_string(_TWO_LINKS.format(joint), source="t.urdf")


def test_cycle_detached_from_root() -> None:
    text = (
        '<robot name="r"><link name="a"/><link name="b"/><link name="c"/>'
        '<joint name="j" type="fixed"><parent link="b"/><child link="c"/></joint>'
        '<joint name="k" type="fixed"><parent link="c"/><child link="b"/></joint></robot>'
    )
    with pytest.raises(UrdfError, match=r"links not connected to the root 'a' \(a cycle\)"):
        parse_urdf_string(text, source="t.urdf")


def test_unknown_frame_lists_close_matches() -> None:
    model = get_model(TEST_URDFS[0])
    with pytest.raises(FrameNotFound, match=r"unknown frame 'arm_left_tcp'.*close matches: "
                                            r"arm_left_tcp_link.*valid names: world, "):
        model.frame_pose("arm_left_tcp", np.zeros(model.nq))
    with pytest.raises(FrameNotFound, match="unknown frame 'gripper'"):
        model.jacobian_expr("gripper", ca.SX.sym("q", model.nq))
    with pytest.raises(FrameNotFound, match="arm_left_elbo_link"):
        model.frame_jacobians(["arm_left_tcp_link", "arm_left_elbo_link"], np.zeros(model.nq))
    with pytest.raises(ControlError, match="side must be one of left, right, got 'middle'"):
        model.tcp_frame("middle")
    with pytest.raises(FrameNotFound, match="arm_right_tcp_link"):
        get_model(TEST_URDFS[1]).tcp_frame("right")


def test_bad_numeric_inputs() -> None:
    model = get_model(TEST_URDFS[0])
    with pytest.raises(ControlError, match=r"q must have 24 entries \(base_x, base_y"):
        model.frame_pose("world", np.zeros(3))
    with pytest.raises(ControlError, match=r"zeta must have 16 entries \(base_v, base_omega"):
        model.integrate(np.zeros(model.nq), np.zeros(3), 0.01)
    with pytest.raises(ControlError, match="point must be 3 coordinates"):
        model.frame_jacobian("world", np.zeros(model.nq), point=[1, 2])
    with pytest.raises(ControlError, match="'head_3_joint' is not a q entry.*head_1_joint"):
        model.q_index("head_3_joint")
    with pytest.raises(ControlError, match="'head_1_joint' is not a zeta entry"):
        model.zeta_index("head_1_joint")


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("base: tracked\n", r"base='tracked'; allowed: unicycle, omnidirectional"),
        ("home: {arm_left_9_joint: 0.1}\n",
         r"robot\.yaml home names unknown joint 'arm_left_9_joint'; close matches: arm_left_"),
        ("home: {torso_lift_joint: 0.5}\n", r"home torso_lift_joint=0.5 is outside its limits"),
        ("camera_frame: kinect\n", r"camera_frame 'kinect' is not a link"),
        ("base_velocity_limits: {linear: 0.5}\n", r"base_velocity_limits must be \{linear"),
        ("self_collision_primitives:\n  t: {link: nope, a: [0,0,0], b: [0,0,1], radius: 0.1}\n",
         r"self_collision_primitives\.t: link 'nope' is not a link"),
        ("base: [unclosed\n", r"robot\.yaml: invalid YAML"),
    ],
)
def test_bad_robot_yaml(tmp_path: Path, yaml_text: str, message: str) -> None:
    urdf = _copy_with_yaml(tmp_path, yaml_text)
    with pytest.raises(ControlError, match=message):
        RobotModel.from_urdf(urdf)


def test_load_unknown_robot_lists_known() -> None:
    with pytest.raises(ControlError, match="unknown robot 'r2d2'; known robots:"):
        RobotModel.load("r2d2")


@pytest.mark.parametrize("key", ROBOTS)
def test_zeta_to_qdot_kept_between_calls_follows_the_base_yaw(key: str) -> None:
    """The last S(q) is reused while the base yaw stays (the arms' joints do not enter it); a
    turned base gets its own S; a caller's change to the returned matrix does not leak."""
    model = get_model(key)
    qs = ca.SX.sym("q", model.nq)
    exact = ca.Function("s", [qs], [model.zeta_to_qdot_expr(qs)])
    rng = np.random.default_rng(4)
    q = random_q(model, rng)
    s_0 = model.zeta_to_qdot(q)
    s_0[:] = 99.0
    q_arms = q.copy()
    idx = [model.q_index(n) for n in model.zeta_names if not n.startswith("base_")]
    q_arms[idx] += 0.3
    np.testing.assert_allclose(model.zeta_to_qdot(q_arms), exact(q_arms).full(), atol=1e-15)
    if model.base_type != "fixed":
        turned = q.copy()
        turned[model.q_index("base_yaw")] += 0.7
        np.testing.assert_allclose(model.zeta_to_qdot(turned), exact(turned).full(), atol=1e-15)
        assert not np.allclose(model.zeta_to_qdot(turned), model.zeta_to_qdot(q))
