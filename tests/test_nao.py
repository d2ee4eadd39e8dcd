"""The shipped robots against their own geometry, written independently of the library.

The NAO chain below is the maker's (``nao-conventions`` note): offsets in the frame of the link before
each joint, axes RotY / RotZ / RotX / RotZ / RotX, + left arm, − right arm. The model must reproduce it
exactly, which proves that the names, zero positions and signs of ``nao_t14`` are the robot's own.
"""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pytest

import qpctrl.models as models
from qpctrl.models import FIXED, REVOLUTE, MDHRow, Robot
from qpctrl.models.nao import GRASP_POSTURE, link_frame_offset

TOL = 1e-12
DEG = math.pi / 180.0

JOINTS = [
    "RShoulderPitch",
    "RShoulderRoll",
    "RElbowYaw",
    "RElbowRoll",
    "RWristYaw",
    "LShoulderPitch",
    "LShoulderRoll",
    "LElbowYaw",
    "LElbowRoll",
    "LWristYaw",
]
LINKS = [
    "RShoulder",
    "RBicep",
    "RElbow",
    "RForeArm",
    "RHand",
    "LShoulder",
    "LBicep",
    "LElbow",
    "LForeArm",
    "LHand",
]

# The maker's right-arm link inertias (robot link frames, origin at the moving joint).
INERTIA_CSV = """\
link,moved_by,mass_kg,com_x,com_y,com_z,ixx,iyy,izz,ixy,ixz,iyz
RShoulder,RShoulderPitch,0.09304,-0.00165,0.02663,0.00014,1.83025e-05,1.39005e-05,2.01862e-05,-2.06011e-06,1.88776e-09,3.66592e-07
RBicep,RShoulderRoll,0.15777,0.02455,-0.00563,0.0033,0.000103401,0.00027077,0.000254529,5.48849e-05,-1.32643e-05,9.16707e-06
RElbow,RElbowYaw,0.06483,-0.02744,0,-0.00014,5.59588e-06,2.66179e-05,2.76294e-05,4.21e-09,2.92241e-07,-1.84e-09
RForeArm,RElbowRoll,0.07761,0.02556,-0.00281,0.00076,2.47331e-05,3.84719e-05,3.59319e-05,-3.2418e-06,9.06451e-07,-1.38804e-07
RHand,RWristYaw,0.18533,0.03434,0.00088,0.00308,6.86477e-05,0.000135756,0.000133228,1.13165e-05,-2.87254e-06,3.68003e-06
"""


# -- the robot's own chain -------------------------------------------------------------------------
def trans(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    T = np.eye(4)
    i, k = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    T[i, i], T[i, k], T[k, i], T[k, k] = c, -s, s, c
    return T


def robot_chain(q: np.ndarray) -> dict[str, np.ndarray]:
    """Torso → link frames (keyed by the joint that moves them), wrists and grippers."""
    out: dict[str, np.ndarray] = {}
    for side, sign, qs in (("R", -1.0, q[:5]), ("L", 1.0, q[5:10])):
        shoulder = trans(0.0, sign * 0.098, 0.100) @ rot("y", qs[0])
        bicep = shoulder @ rot("z", qs[1])
        elbow = bicep @ trans(0.105, sign * 0.015, 0.0) @ rot("x", qs[2])
        forearm = elbow @ rot("z", qs[3])
        hand = forearm @ trans(0.05595, 0.0, 0.0) @ rot("x", qs[4])
        for name, T in zip(("ShoulderPitch", "ShoulderRoll", "ElbowYaw", "ElbowRoll", "WristYaw"),
                           (shoulder, bicep, elbow, forearm, hand), strict=True):  # fmt: skip
            out[side + name] = T
        out[side.lower() + "_wrist"] = hand
        out[side.lower() + "_gripper"] = hand @ trans(0.05775, 0.0, -0.01231)
    return out


# -- independent MDH product -----------------------------------------------------------------------
def mdh(gamma: float, b: float, alpha: float, d: float, theta: float, r: float) -> np.ndarray:
    return (
        rot("z", gamma)
        @ trans(0, 0, b)
        @ rot("x", alpha)
        @ trans(d, 0, 0)
        @ rot("z", theta)
        @ trans(0, 0, r)
    )


def mdh_chain(rows: tuple[MDHRow, ...], qmap: dict[str, float]) -> dict[str, np.ndarray]:
    by_j = {row.j: row for row in rows}
    memo: dict[int, np.ndarray] = {0: np.eye(4)}

    def pose(j: int) -> np.ndarray:
        if j not in memo:
            row = by_j[j]
            qj = qmap.get(row.name, 0.0)
            theta = row.theta + (qj if row.sigma == 0 else 0.0)
            r = row.r + (qj if row.sigma == 1 else 0.0)
            memo[j] = pose(row.antecedent) @ mdh(row.gamma, row.b, row.alpha, row.d, theta, r)
        return memo[j]

    return {row.name: pose(row.j) for row in rows}


# -- helpers ---------------------------------------------------------------------------------------
def fk(robot: Robot, q: np.ndarray) -> tuple[pin.Data, dict[str, np.ndarray]]:
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    frames = {str(f.name): data.oMf[i].homogeneous.copy() for i, f in enumerate(model.frames)}
    return data, frames


def assert_pose(A: npt.ArrayLike, B: npt.ArrayLike, tol: float = TOL) -> None:
    np.testing.assert_allclose(np.asarray(A), np.asarray(B), rtol=0.0, atol=tol)


def random_q(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    return robot.lower + (robot.upper - robot.lower) * rng.random(robot.nq)


@pytest.fixture(scope="module")
def nao() -> Robot:
    return models.load("nao_t14")


# -- kinematics: the robot's own chain --------------------------------------------------------------
def test_model_is_the_robots_own_chain(nao: Robot) -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = random_q(nao, rng)
        expected = robot_chain(q)
        _, frames = fk(nao, q)
        for name in ("r_wrist", "l_wrist", "r_gripper", "l_gripper"):
            assert_pose(frames[name], expected[name])  # full pose
        for name in JOINTS:  # joint origins: the MDH frames sit on the robot's joints
            assert_pose(frames[name][:3, 3], expected[name][:3, 3])


def test_robot_link_frames_are_the_mdh_frames_rotated(nao: Robot) -> None:
    """Robot link frame j = MDH frame j · ʲR_robot with ʲR_robot = (⁰R_j(0))ᵀ, for every q."""
    model = nao.model
    data0, _ = fk(nao, np.zeros(10))
    R0 = {name: data0.oMi[model.getJointId(name)].rotation.copy() for name in JOINTS}
    offsets = link_frame_offset()
    for k, name in enumerate(JOINTS):
        assert_pose(offsets[k % 5].rotation, R0[name].T)
        assert_pose(offsets[k % 5].translation, np.zeros(3))
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = random_q(nao, rng)
        expected = robot_chain(q)
        data, _ = fk(nao, q)
        for name in JOINTS:
            link = data.oMi[model.getJointId(name)].homogeneous @ np.block(
                [[R0[name].T, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]
            )
            assert_pose(link, expected[name])


def test_zero_position_arms_straight_forward(nao: Robot) -> None:
    _, frames = fk(nao, np.zeros(10))
    for side, y in (("r", -0.113), ("l", 0.113)):
        assert_pose(frames[f"{side}_wrist"][:3, 3], [0.16095, y, 0.100])
        assert_pose(frames[f"{side}_gripper"][:3, 3], [0.2187, y, 0.08769])
        assert_pose(frames[f"{side}_wrist"][:3, :3], np.eye(3))
        assert_pose(frames[f"{side}_gripper"][:3, :3], np.eye(3))
    data, _ = fk(nao, np.zeros(10))
    offsets = link_frame_offset()
    for k, name in enumerate(JOINTS):  # every robot link frame has the torso's orientation
        assert_pose((data.oMi[nao.model.getJointId(name)] * offsets[k % 5]).rotation, np.eye(3))
    for side, y in (("R", -0.098), ("L", 0.098)):
        assert_pose(frames[f"{side}ShoulderPitch"][:3, 3], [0.0, y, 0.100])
        assert_pose(frames[f"{side}ElbowYaw"][:3, 3], [0.105, y + math.copysign(0.015, y), 0.100])
        assert_pose(frames[f"{side}WristYaw"][:3, 3], [0.16095, y + math.copysign(0.015, y), 0.100])


def test_positive_motion_follows_the_robots_axes(nao: Robot) -> None:
    """Small positive steps: ShoulderPitch lowers the arm, LShoulderRoll swings it left."""
    _, f0 = fk(nao, np.zeros(10))
    _, f1 = fk(nao, nao.configuration(RShoulderPitch=0.1, LShoulderRoll=0.1))
    assert f1["r_gripper"][2, 3] < f0["r_gripper"][2, 3]
    assert f1["l_gripper"][1, 3] > f0["l_gripper"][1, 3]
    for name in JOINTS:  # the joint axis (z of the MDH frame) is the robot's axis at zero
        axis = {"ShoulderPitch": [0, 1, 0], "ShoulderRoll": [0, 0, 1], "ElbowYaw": [1, 0, 0],
                "ElbowRoll": [0, 0, 1], "WristYaw": [1, 0, 0]}[name[1:]]  # fmt: skip
        assert_pose(f0[name][:3, 2], axis)


# -- names and limits ------------------------------------------------------------------------------
def test_joint_names_limits_velocities_efforts(nao: Robot) -> None:
    assert nao.joint_names == JOINTS
    lower = [-119.5, -76.0, -119.5, 2.0, -104.5, -119.5, -18.0, -119.5, -88.5, -104.5]
    upper = [119.5, 18.0, 119.5, 88.5, 104.5, 119.5, 76.0, 119.5, -2.0, 104.5]
    np.testing.assert_allclose(nao.lower, np.array(lower) * DEG, rtol=0.0, atol=TOL)
    np.testing.assert_allclose(nao.upper, np.array(upper) * DEG, rtol=0.0, atol=TOL)
    np.testing.assert_allclose(
        nao.velocity_limit, [8.27, 7.19, 8.27, 7.19, 24.6] * 2, rtol=0.0, atol=TOL
    )
    np.testing.assert_allclose(
        nao.effort_limit, [1.329, 1.7835, 1.547, 1.532, 0.4075] * 2, rtol=0.0, atol=TOL
    )
    assert [str(f) for f in nao.model.names[1:]] == JOINTS
    for name, link in zip(JOINTS, LINKS, strict=True):  # the link each joint moves
        frame = nao.model.frames[nao.frame_id(link)]
        assert frame.type == pin.FrameType.BODY
        assert frame.parentJoint == nao.model.getJointId(name)


def test_table_1_structure(nao: Robot) -> None:
    table = nao.table
    assert table is not None
    hp = math.pi / 2
    alphas = [-hp, hp, hp, -hp, hp]
    for side, first, sign in (("R", 1, -1.0), ("L", 6, 1.0)):
        d = [0.0, 0.0, sign * 0.015, 0.0, 0.0]
        r = [sign * 0.098, 0.0, 0.105, 0.0, 0.05595]
        b = [0.100, 0.0, 0.0, 0.0, 0.0]
        ant = [0, first, first + 1, first + 2, first + 3]
        theta = [0.0, hp, 0.0, 0.0, 0.0]
        for k in range(5):
            row = table.row(first + k)
            assert row.name == JOINTS[first - 1 + k], side
            assert row.sigma == REVOLUTE
            assert row.antecedent == ant[k]
            assert row.gamma == 0.0
            assert row.b == pytest.approx(b[k], abs=1e-15)
            assert row.alpha == pytest.approx(alphas[k], abs=1e-15)
            assert row.d == pytest.approx(d[k], abs=1e-15)
            assert row.theta == pytest.approx(theta[k], abs=1e-15)
            assert row.r == pytest.approx(r[k], abs=1e-15)
    assert [row.antecedent for row in table.joint_rows] == [0, 1, 2, 3, 4, 0, 6, 7, 8, 9]


# -- inertias --------------------------------------------------------------------------------------
def csv_rows() -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(INERTIA_CSV)))


def test_inertias_are_the_makers_in_the_robot_link_frames(nao: Robot) -> None:
    model = nao.model
    data0, _ = fk(nao, np.zeros(10))
    rows = csv_rows()
    for k, name in enumerate(JOINTS):
        ref = rows[k % 5]
        assert ref["moved_by"][1:] == name[1:]
        jid = model.getJointId(name)
        R0 = data0.oMi[
            jid
        ].rotation  # ʲR_robot = R0ᵀ, so robot-frame quantities are R0 · (MDH-frame)
        Y = model.inertias[jid]
        com = R0 @ Y.lever
        tensor = R0 @ Y.inertia @ R0.T
        com_ref = np.array([float(ref[c]) for c in ("com_x", "com_y", "com_z")])
        ixx, iyy, izz, ixy, ixz, iyz = (
            float(ref[c]) for c in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")
        )
        if name[0] == "L":  # mirrored: com_y, ixy, iyz change sign
            com_ref[1] = -com_ref[1]
            ixy, iyz = -ixy, -iyz
        tensor_ref = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        assert Y.mass == float(ref["mass_kg"])
        np.testing.assert_allclose(com, com_ref, rtol=0.0, atol=TOL)
        np.testing.assert_allclose(tensor, tensor_ref, rtol=0.0, atol=TOL)
    arm_mass = sum(float(r["mass_kg"]) for r in rows)
    right = sum(model.inertias[model.getJointId(n)].mass for n in JOINTS[:5])
    left = sum(model.inertias[model.getJointId(n)].mass for n in JOINTS[5:])
    assert right == pytest.approx(arm_mass, abs=1e-15)
    assert left == pytest.approx(arm_mass, abs=1e-15)
    assert sum(Y.mass for Y in model.inertias) == pytest.approx(2 * arm_mass, abs=1e-15)


# -- the grasp frame (eq. 1-2 of 000) --------------------------------------------------------------
def test_default_grasp_posture(nao: Robot) -> None:
    np.testing.assert_array_equal(nao.q_grasp, [GRASP_POSTURE[n] for n in JOINTS])
    _, frames = fk(nao, nao.q_grasp)
    assert_pose(frames["grasp"], frames["l_gripper"])
    assert nao.loop == ("grasp", "l_gripper")
    assert nao.contacts == ("r_gripper", "l_gripper")
    assert nao.passive == ()


def test_grasp_frame_eq_1(nao: Robot) -> None:
    rng = np.random.default_rng(2)
    for _ in range(10):
        q = random_q(nao, rng)
        robot = models.load("nao_t14", q_grasp=q)
        np.testing.assert_array_equal(robot.q_grasp, q)
        _, frames = fk(robot, q)
        own = robot_chain(q)
        assert_pose(frames["grasp"], frames["l_gripper"])
        assert_pose(frames["grasp"], own["l_gripper"])
        fid = robot.frame_id("grasp")
        assert robot.model.frames[fid].parentJoint == robot.model.getJointId("RWristYaw")
        assert robot.table is not None
        row = robot.table.row(11)
        assert (row.name, row.antecedent, row.sigma) == ("grasp", 5, FIXED)
        assert robot.table.loops == (("grasp", "l_gripper"),)
        qmap = dict(zip(JOINTS, q, strict=True))
        T05 = mdh_chain(robot.table.rows, qmap)["RWristYaw"]
        T_5_11 = np.linalg.solve(T05, own["l_gripper"])
        assert_pose(mdh(row.gamma, row.b, row.alpha, row.d, row.theta, row.r), T_5_11)
        # the frame rides on link 5: ⁵T₁₁ is the same at any other configuration
        q2 = random_q(nao, rng)
        data2, frames2 = fk(robot, q2)
        T05_2 = data2.oMi[robot.model.getJointId("RWristYaw")].homogeneous
        assert_pose(np.linalg.solve(T05_2, frames2["grasp"]), T_5_11)


def test_regrasp(nao: Robot) -> None:
    q = random_q(nao, np.random.default_rng(3))
    robot = nao.grasp(q)
    np.testing.assert_array_equal(robot.q_grasp, q)
    _, frames = fk(robot, q)
    assert_pose(frames["grasp"], frames["l_gripper"])


# -- the passive grasp (Table 2) -------------------------------------------------------------------
def line_contains(origin: np.ndarray, axis: np.ndarray, point: np.ndarray) -> float:
    """Distance from ``point`` to the line through ``origin`` along ``axis``."""
    return float(np.linalg.norm(np.cross(point - origin, axis / np.linalg.norm(axis))))


@pytest.mark.parametrize("axis", ["contact_line", "wrist"])
def test_passive_grasp(axis: str) -> None:
    rng = np.random.default_rng(4)
    nao = models.load("nao_t14")
    for _ in range(10):
        q = random_q(nao, rng)
        robot = models.load("nao_t14_passive_grasp", q_grasp=q, axis=axis)
        assert robot.nq == 12
        assert robot.joint_names == [*JOINTS, "RGrasp", "LGrasp"]
        assert robot.passive == ("RGrasp", "LGrasp")
        np.testing.assert_array_equal(robot.q_grasp, np.r_[q, 0.0, 0.0])
        model = robot.model
        data, frames = fk(robot, robot.q_grasp)
        own = robot_chain(q)
        for name in ("r_wrist", "l_wrist", "r_gripper", "l_gripper"):  # arms unchanged
            assert_pose(frames[name], own[name])
        assert robot.loop == ("grasp", "LGrasp")
        assert_pose(frames["grasp"], frames["LGrasp"])
        assert model.frames[robot.frame_id("grasp")].parentJoint == model.getJointId("RGrasp")
        p_r, p_l = own["r_gripper"][:3, 3], own["l_gripper"][:3, 3]
        MR = data.oMi[model.getJointId("RGrasp")].homogeneous
        ML = data.oMi[model.getJointId("LGrasp")].homogeneous
        # each grasp joint's axis passes through its own contact point
        assert line_contains(MR[:3, 3], MR[:3, 2], p_r) < TOL
        assert line_contains(ML[:3, 3], ML[:3, 2], p_l) < TOL
        if axis == "contact_line":
            for M in (MR, ML):
                assert line_contains(M[:3, 3], M[:3, 2], p_r) < TOL
                assert line_contains(M[:3, 3], M[:3, 2], p_l) < TOL
                assert_pose(M[:3, 2], (p_l - p_r) / np.linalg.norm(p_l - p_r))  # right to left
        else:
            assert_pose(MR[:3, 2], frames["RWristYaw"][:3, 2])
            assert_pose(ML[:3, 2], frames["LWristYaw"][:3, 2])
        # the arms' rows are Table 1's, and the passive joints are rows 11, 12 on links 5, 10
        table = robot.table
        assert table is not None
        assert [
            (table.row(j).name, table.row(j).antecedent, table.row(j).sigma) for j in (11, 12, 13)
        ] == [
            ("RGrasp", 5, REVOLUTE),
            ("LGrasp", 10, REVOLUTE),
            ("grasp", 11, FIXED),
        ]
        # moving the passive joints keeps the right contact point on RGrasp's axis
        qp = robot.q_grasp.copy()
        qp[10:] = rng.uniform(-math.pi, math.pi, 2)
        data_p, frames_p = fk(robot, qp)
        MRp = data_p.oMi[model.getJointId("RGrasp")].homogeneous
        assert line_contains(MRp[:3, 3], MRp[:3, 2], frames_p["r_gripper"][:3, 3]) < TOL


def test_passive_grasp_ignores_passive_entries() -> None:
    q = np.array([GRASP_POSTURE[n] for n in JOINTS])
    a = models.load("nao_t14_passive_grasp", q_grasp=np.r_[q, 0.4, -0.3])
    b = models.load("nao_t14_passive_grasp", q_grasp=q)
    np.testing.assert_array_equal(a.q_grasp, b.q_grasp)
    with pytest.raises(ValueError, match="axis: expected 'contact_line' or 'wrist', got 'x'"):
        models.load("nao_t14_passive_grasp", axis="x")


# -- planar_5_5 ------------------------------------------------------------------------------------
def test_planar_5_5() -> None:
    robot = models.load("planar_5_5")
    model = robot.model
    assert robot.nq == 10
    assert robot.loop_rows == (0, 1, 5)
    arms = [[f"q{a}_{k}" for k in range(1, 6)] for a in (1, 2)]
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, 10)
        data, frames = fk(robot, q)
        for a, names in enumerate(arms, start=1):
            points = [data.oMi[model.getJointId(n)].translation for n in names] + [
                frames[f"tip_{a}"][:3, 3]
            ]
            for n in names:
                M = data.oMi[model.getJointId(n)]
                assert_pose(M.rotation[:, 2], [0.0, 0.0, 1.0])
            for p in points:
                assert abs(p[2]) < TOL
            for k, n in enumerate(names):
                assert np.linalg.norm(points[k + 1] - points[k]) == pytest.approx(0.2, abs=TOL)
                Y = model.inertias[model.getJointId(n)]
                assert Y.mass == 0.5
                # the centre of mass is halfway along the link (0.1 m from the joint)
                assert_pose(
                    data.oMi[model.getJointId(n)].act(Y.lever), 0.5 * (points[k] + points[k + 1])
                )
                assert Y.inertia[2, 2] == pytest.approx(0.0015, abs=1e-18)
        p1 = data.oMi[model.getJointId("q1_1")].translation
        p2 = data.oMi[model.getJointId("q2_1")].translation
        assert_pose(p1, [-0.2, 0.0, 0.0])
        assert_pose(p2, [0.2, 0.0, 0.0])
    data, frames = fk(robot, robot.q_grasp)
    np.testing.assert_allclose(
        robot.q_grasp, np.radians([90, 30, -30, -30, -30, 90, -30, 30, 30, 30]), rtol=0.0, atol=TOL
    )
    assert_pose(frames["grasp"], frames["tip_2"])
    q = rng.uniform(-1.0, 1.0, 10)
    regrasped = models.load("planar_5_5", q_grasp=q)
    _, frames = fk(regrasped, q)
    assert_pose(frames["grasp"], frames["tip_2"])
    assert regrasped.model.frames[regrasped.frame_id("grasp")].parentJoint == model.getJointId(
        "q1_5"
    )


# -- Robot API -------------------------------------------------------------------------------------
def test_configuration_by_name(nao: Robot) -> None:
    q = nao.configuration(RElbowRoll=0.8)
    expected = np.zeros(10)
    expected[3] = 0.8
    np.testing.assert_array_equal(q, expected)
    q = nao.configuration({"LWristYaw": -0.5}, RShoulderPitch=0.1)
    assert q[9] == -0.5
    assert q[0] == 0.1
    assert nao.joint_index("LElbowRoll") == 8
    with pytest.raises(ValueError, match=r"configuration.RElbowRoll: expected a finite number"):
        nao.configuration(RElbowRoll=math.nan)


def test_unknown_names(nao: Robot) -> None:
    # nothing close: the first five valid names, never the whole list
    first = ", ".join(repr(j) for j in JOINTS[:5])
    with pytest.raises(KeyError) as info:
        nao.joint_index("nope")
    assert info.value.args[0] == (
        f"joint: unknown joint 'nope' in model 'nao_t14'; valid: {first}, ... (10 in all)"
    )
    # a typo: the closest names only (at most five)
    with pytest.raises(KeyError) as info:
        nao.configuration(RElbowRol=1.0)
    message = info.value.args[0]
    assert message.startswith(
        "configuration: unknown joint 'RElbowRol' in model 'nao_t14'; closest: 'RElbowRoll'"
    )
    assert "LWristYaw" not in message and message.count("'") <= 2 * 6
    with pytest.raises(KeyError) as info:
        nao.frame_id("l_griper")
    message = info.value.args[0]
    assert "closest: 'l_gripper'" in message and "r_wrist" not in message
    with pytest.raises(
        KeyError,
        match=r"model: unknown model 'nope'; shipped models: nao_t14, nao_t14_passive_grasp, "
        r"planar_5_5; catalogue robots: baxter, icub, pr2, romeo, talos, two_pandas \(any other robot: "
        r"from_urdf\)",
    ):
        models.load("nope")
    assert models.available() == ["nao_t14", "nao_t14_passive_grasp", "planar_5_5"]


def test_check_configuration(nao: Robot) -> None:
    q = nao.check_configuration([0.0] * 10)
    assert q.dtype == float
    assert q.shape == (10,)
    with pytest.raises(
        ValueError, match=r"q: expected shape \(10,\) for model 'nao_t14', got \(9,\)"
    ):
        nao.check_configuration(np.zeros(9))
    with pytest.raises(
        ValueError, match=r"q_grasp: expected shape \(10,\) for model 'nao_t14', got \(2, 5\)"
    ):
        nao.check_configuration(np.zeros((2, 5)), "q_grasp")
    bad = np.zeros(10)
    bad[2] = math.nan
    bad[7] = math.inf
    with pytest.raises(
        ValueError, match=r"q: non-finite values for joints \['RElbowYaw', 'LElbowYaw'\]"
    ):
        nao.check_configuration(bad)
    with pytest.raises(ValueError, match=r"q_grasp: expected shape"):
        nao.grasp(np.zeros(3))
