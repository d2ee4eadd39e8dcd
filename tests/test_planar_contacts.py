"""``planar_5_5`` with point contacts with friction (002 §4, l_c1 = l_c2 = 2) and its rigid grasp.

The point-contact model's passive joints (one at each contact point, about z, on the tips): the
mobility 12 − 3 = 9 (rigid 10 − 3 = 7) by the rank of J_c at random closed configurations, built here
from pinocchio's frame Jacobians, against Chebychev-Grübler-Kutzbach's count and screw theory; the
closure at the grasp; the object turning about the contact point; the contact matrices of 002 eq.
(1)-(5) against an independent construction of the contact frames, and eq. (1) on closed motions; a
bad ``contact``; a scenario with the point-contact model run through the kinematic QP.
"""

from __future__ import annotations

import math
import re
import tomllib
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg

from qpctrl.analysis import mobility_methods as mob
from qpctrl.kinematics import ClosedChain
from qpctrl.models import OPTIONS, Robot, contact_matrices, contact_matrix, load, planar
from qpctrl.scenarios import runner, spec
from qpctrl.scenarios.spec import ScenarioError

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: contact model -> (joints l, mobility n, force components per contact l_c)
EXPECTED = {"point": (12, 9, 2), "rigid": (10, 7, 3)}
#: the planar rows of a 6-D twist [v; ω]: (v_x, v_y, ω_z)
PLANAR = [0, 1, 5]
E_Z = np.array([0.0, 0.0, 1.0])


def robot_of(contact: str) -> Robot:
    return load("planar_5_5", contact=contact)


def placements(robot: Robot, q: np.ndarray) -> dict[str, pin.SE3]:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return {str(f.name): data.oMf[i].copy() for i, f in enumerate(robot.model.frames)}


def closure_jacobian(robot: Robot, q: np.ndarray) -> np.ndarray:
    """⁰J_A − ⁰J_B (6 × nq) of the loop frames at a closed ``q``, from pinocchio (eq. 7 of 000)."""
    model = robot.model
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    a, b = (robot.frame_id(n) for n in robot.loop_frames)
    return np.asarray(
        pin.getFrameJacobian(model, data, a, LWA) - pin.getFrameJacobian(model, data, b, LWA)
    )


def random_closed(robot: Robot, rng: np.random.Generator) -> Robot:
    """The robot with its grasp re-taken at a random configuration inside the limits."""
    return robot.grasp(robot.random_configuration(rng, margin=0.05))


def moved_along_the_loop(robot: Robot, rng: np.random.Generator, size: float = 0.2) -> np.ndarray:
    """A closed configuration of ``robot`` (its grasp kept) away from ``q_grasp``: a random step
    along the closed motions (the null space of J_c), then arm 2's joints (and contact 2's) solved
    for the closure (eq. 3 of 000)."""
    N = scipy.linalg.null_space(closure_jacobian(robot, robot.q_grasp))
    step = N @ rng.normal(size=N.shape[1])
    q = robot.q_grasp + size * step / np.abs(step).max()
    arm_1 = [i for i, n in enumerate(robot.joint_names) if n.startswith("q1_") or n == "contact_1"]
    return ClosedChain(robot).close(q, fixed=arm_1)


def object_rotation(robot: Robot, q: np.ndarray) -> np.ndarray:
    """The object's rotation since the grasp: ``object_a`` has the base's axes at ``q_grasp``."""
    return np.asarray(placements(robot, q)["object_a"].rotation)


# -- mobility -------------------------------------------------------------------------------------
@pytest.mark.parametrize("contact", ["point", "rigid"])
def test_mobility_by_the_rank_of_J_c_grubler_and_screws(contact: str) -> None:
    robot = robot_of(contact)
    l, n, _ = EXPECTED[contact]  # noqa: E741  (the papers' symbol)
    assert robot.nq == l and tuple(robot.loop_rows) == (0, 1, 5)
    # the rank of J_c at random closed configurations, J_c built here from the frame Jacobians
    rng = np.random.default_rng(13)
    for _ in range(8):
        held = random_closed(robot, rng)
        assert max(held.loop_gap(held.q_grasp)) < 1e-12
        J = closure_jacobian(held, held.q_grasp)
        assert np.abs(J[[2, 3, 4]]).max() < 1e-12  # out of the plane: no constraint at all
        assert np.linalg.matrix_rank(J[PLANAR], tol=1e-9) == 3  # 3 independent rows in the plane
        assert l - np.linalg.matrix_rank(J, tol=1e-9) == n
        assert scipy.linalg.null_space(J).shape[1] == n
    # Chebychev-Grübler-Kutzbach: one planar loop (3 equations) and l one-DOF joints
    cgk = mob.mobility_cgk(robot)
    assert (cgk.l, cgk.constraints, cgk.mobility) == (l, (3,), l - 3) == (l, (3,), n)
    # the library's rank method, Gogu's and screw theory (3 object DOF, the rest internal)
    rank = mob.mobility_rank(robot, samples=6, seed=3)
    assert rank.ranks == (3,) * 6 and rank.mobility == n
    assert mob.mobility_gogu(robot, samples=3).mobility == n
    screw = mob.mobility_screw(robot, samples=3)
    assert (screw.dim_T, screw.dim_W, screw.dim_W_c) == ((3, 3), (3, 3), 3)
    assert (screw.object_dof, screw.internal, screw.mobility) == (3, n - 3, n)
    both = mob.mobility(robot, samples=3)
    assert both.agree and both.mobility == n


def test_each_point_contact_adds_one_internal_motion_per_arm() -> None:
    """With the object held still the rigid grasp leaves each arm 5 − 3 = 2 self-motions, the point
    contact 5 − 2 = 3 (its tip only keeps to the contact point; its contact joint follows)."""
    for contact, per_arm in (("rigid", 2), ("point", 3)):
        robot = robot_of(contact)
        data = robot.model.createData()
        pin.computeJointJacobians(robot.model, data, robot.q_grasp)
        pin.updateFramePlacements(robot.model, data)
        J_obj = pin.getFrameJacobian(robot.model, data, robot.frame_id("object_a"), LWA)[PLANAR]
        N = scipy.linalg.null_space(closure_jacobian(robot, robot.q_grasp))
        still = N @ scipy.linalg.null_space(J_obj @ N)  # closed motions leaving the object still
        assert still.shape[1] == 2 * per_arm == EXPECTED[contact][1] - 3


# -- the model -------------------------------------------------------------------------------------
@pytest.mark.parametrize("contact", ["point", "rigid"])
def test_the_closure_holds_at_the_grasp(contact: str) -> None:
    robot = robot_of(contact)
    rng = np.random.default_rng(5)
    for held in (robot, random_closed(robot, rng), random_closed(robot, rng)):
        oMf = placements(held, held.q_grasp)
        a, b = held.loop_frames
        gap = oMf[b].actInv(oMf[a])
        assert np.abs(gap.translation).max() < 1e-12
        assert np.abs(gap.rotation - np.eye(3)).max() < 1e-12
        # the forward kinematics is the product of the MDH matrices (an independent computation)
        assert held.table is not None
        frames = held.table.forward(held.q_grasp)
        for name in ("tip_1", "tip_2", a, b):
            assert np.abs(frames[name] - oMf[name].homogeneous).max() < 1e-12
        if contact == "point":
            # the tips are at the object's contact points: contact 1's joint (the object's point,
            # on the object carried by arm 1) and, through the object, the grasp frame at contact 2
            assert np.abs(oMf["tip_1"].translation - oMf["contact_1"].translation).max() < 1e-12
            assert np.abs(oMf["tip_2"].translation - oMf["grasp"].translation).max() < 1e-12
            assert np.abs(oMf["tip_2"].translation - oMf["contact_2"].translation).max() < 1e-12
            assert held.passive == planar.CONTACT_JOINTS
            assert held.joint_names[-2:] == list(planar.CONTACT_JOINTS)
        else:
            assert np.abs(oMf["tip_2"].translation - oMf["grasp"].translation).max() < 1e-12
            assert held.passive == ()


def test_the_contact_joints_turn_the_object_about_the_contact_point() -> None:
    """Finite differences of the open tree at the grasp: joint k turns the object relative to tip k
    about z through the contact point, which stays where it is; the arms do not move."""
    robot = robot_of("point")
    q0 = robot.q_grasp
    h = 1e-6
    # joint 11's body is the object on arm 1's side (grasp, object_a), joint 12's on arm 2's side
    for joint, tip, on_object in (
        ("contact_1", "tip_1", ("grasp", "object_a")),
        ("contact_2", "tip_2", ("object_b",)),
    ):
        i = robot.joint_index(joint)
        dq = np.zeros(robot.nq)
        dq[i] = h
        plus, minus, zero = (
            placements(robot, q0 + dq),
            placements(robot, q0 - dq),
            placements(robot, q0),
        )
        c = zero[joint].translation
        assert np.abs(plus[joint].translation - c).max() < 1e-15  # the contact point is fixed
        for name in ("tip_1", "tip_2"):  # the arms do not move
            assert np.abs(plus[name].homogeneous - zero[name].homogeneous).max() < 1e-15
        for name in on_object:
            p = zero[name].translation
            velocity = (plus[name].translation - minus[name].translation) / (2 * h)
            np.testing.assert_allclose(velocity, np.cross(E_Z, p - c), atol=1e-9)
            # the object turns relative to the tip by the joint's angle, about z
            turn = pin.log3(plus[tip].rotation.T @ plus[name].rotation) - pin.log3(
                minus[tip].rotation.T @ minus[name].rotation
            )
            np.testing.assert_allclose(turn / (2 * h), E_Z, atol=1e-8)


def test_grasp_configurations_and_the_option_kept() -> None:
    robot = robot_of("point")
    np.testing.assert_array_equal(
        robot.q_grasp[:10], np.radians(np.concatenate(planar.INITIAL_POSTURE_DEG))
    )
    assert np.all(robot.q_grasp[10:] == 0.0)
    q = robot.q_grasp + np.linspace(-0.2, 0.2, 12)
    held = robot.grasp(q)  # regrasp keeps the point contacts and the 12 values given
    assert held.nq == 12 and held.passive == planar.CONTACT_JOINTS
    np.testing.assert_array_equal(held.q_grasp, q)
    assert max(held.loop_gap(q)) < 1e-12
    ten = planar.planar_5_5(q[:10], contact="point")  # 10 values: the contact joints at 0
    np.testing.assert_array_equal(ten.q_grasp, np.concatenate((q[:10], np.zeros(2))))
    with pytest.raises(ValueError, match=r"q_grasp: expected 10 values .* or 12 .*, got 11"):
        planar.planar_5_5(q[:11], contact="point")
    rigid = robot_of("rigid").grasp(q[:10])
    assert rigid.nq == 10 and rigid.passive == ()
    # the default is today's rigid model
    assert load("planar_5_5").table == rigid.grasp(load("planar_5_5").q_grasp).table
    assert load("planar_5_5", base_distance=0.5, contact="point").grasp(q).nq == 12
    # the URDF of the point-contact model has the two passive joints
    urdf = pin.buildModelFromXML(robot.to_urdf())
    assert urdf.nq == 12 and urdf.existJointName("contact_1") and urdf.existJointName("contact_2")


@pytest.mark.parametrize("bad", ["pont", "soft_finger", "", 2, None])
def test_a_bad_contact_names_the_field_the_value_and_the_choices(bad: Any) -> None:
    expected = rf"contact: expected 'rigid' or 'point', got {re_quote(bad)}"
    with pytest.raises(ValueError, match=expected):
        load("planar_5_5", contact=bad)
    if bad is not None:  # contact_matrix's None is the robot's own contact model
        with pytest.raises(ValueError, match=expected):
            contact_matrix(robot_of("rigid"), contact=bad)
    assert OPTIONS["planar_5_5"]["contact"] is planar.CONTACTS
    if isinstance(bad, str):  # a scenario's [model] table: checked with the same Choice
        data = scenario_data()
        data["model"]["contact"] = bad
        with pytest.raises(ScenarioError, match="model." + expected):
            spec.parse(data)


def test_a_typo_suggests_the_closest_choice() -> None:
    with pytest.raises(ValueError, match=r"got 'pont'; did you mean 'point'\?"):
        planar.planar_5_5(contact="pont")


def re_quote(value: Any) -> str:
    return re.escape(repr(value))


# -- the contact matrices of 002 eq. (1)-(5) ------------------------------------------------------
def independent_frames(robot: Robot, q: np.ndarray, contact: str) -> list[np.ndarray]:
    """The contact frames' planar axes (normal, tangent) at ``q``, without :mod:`planar`'s code:
    point contacts, the contact joints' own frames (on the object); both models, the grasp's normal
    along the contact line turned with the object since the grasp."""
    if contact == "point":
        oMf = placements(robot, q)
        return [np.asarray(oMf[j].rotation)[:, :2] for j in planar.CONTACT_JOINTS]
    grasp = placements(robot, robot.q_grasp)
    p1, p2 = grasp["tip_1"].translation, grasp["tip_2"].translation
    n1 = (p2 - p1) / np.linalg.norm(p2 - p1)
    R = object_rotation(robot, q)
    out = []
    for n in (n1, -n1):
        normal = R @ n
        out.append(np.column_stack((normal, np.cross(E_Z, normal))))
    return out


@pytest.mark.parametrize("contact", ["point", "rigid"])
def test_H_shape_rank_and_rows_are_the_contact_frames_force_directions(contact: str) -> None:
    robot = robot_of(contact)
    _, _, l_c = EXPECTED[contact]
    rng = np.random.default_rng(21)
    for q in (robot.q_grasp, moved_along_the_loop(robot, rng), moved_along_the_loop(robot, rng)):
        assert max(robot.loop_gap(q)) < 1e-10
        H = contact_matrix(robot, q)
        assert H.shape == (2 * l_c, 6) and np.linalg.matrix_rank(H) == 2 * l_c
        axes = independent_frames(robot, q, contact)
        if contact == "point":  # the line construction agrees with the model's frames
            np.testing.assert_allclose(axes, independent_frames(robot, q, "rigid"), atol=1e-12)
        for k in range(2):
            block = H[k * l_c : (k + 1) * l_c]
            assert np.all(block[:, [j for j in range(6) if j // 3 != k]] == 0.0)  # block-diagonal
            H_k = block[:, 3 * k : 3 * k + 3]
            for row, direction in zip(H_k[:2], axes[k].T, strict=True):  # normal, then tangent
                np.testing.assert_allclose(row[:2], direction[:2], atol=1e-12)
                assert row[2] == 0.0  # a force, no moment
            if contact == "rigid":
                np.testing.assert_array_equal(H_k[2], [0.0, 0.0, 1.0])  # the moment about z
            np.testing.assert_allclose(H_k @ H_k.T, np.eye(l_c), atol=1e-12)
    # a rigid model's H for point contacts, and the point model's H for the rigid grasp
    assert contact_matrix(robot_of("rigid"), contact="point").shape == (4, 6)
    assert contact_matrix(robot_of("point"), contact="rigid").shape == (6, 6)
    np.testing.assert_array_equal(
        contact_matrix(robot_of("rigid"), contact="point"), contact_matrix(robot_of("point"))
    )


@pytest.mark.parametrize("contact", ["point", "rigid"])
def test_eq_1_to_5_on_closed_motions(contact: str) -> None:
    """G_o = H Sᵀ and β_o = H J_o (eq. 4-5) have the ranks 002 assumes (rank G_o = l = 3, rank β_o =
    l_c1 + l_c2), and dX_otr = G_o dX_o = β_o dθ (eq. 1) on every closed motion; F_o = G_oᵀ F_otr
    and τ = β_oᵀ F_otr (eq. 2-3) do the same virtual work."""
    robot = robot_of(contact)
    _, n, l_c = EXPECTED[contact]
    rng = np.random.default_rng(34)
    q = moved_along_the_loop(robot, rng)
    c = contact_matrices(robot, q)
    assert c.contact == contact and c.l_c == (l_c, l_c)
    assert c.S.shape == (3, 6) and c.G_o.shape == (2 * l_c, 3) and c.J_o.shape == (6, 10)
    assert c.beta_o.shape == (2 * l_c, 10)
    np.testing.assert_allclose(c.G_o, c.H @ c.S.T, atol=0)
    np.testing.assert_allclose(c.beta_o, c.H @ c.J_o, atol=0)
    assert np.linalg.matrix_rank(c.S) == 3 and np.linalg.matrix_rank(c.G_o) == 3
    assert np.linalg.matrix_rank(c.beta_o) == 2 * l_c
    assert c.arm_joints == tuple(range(10))
    oMf = placements(robot, q)
    np.testing.assert_allclose(c.points[0], oMf["tip_1"].translation, atol=0)
    np.testing.assert_allclose(c.object_point, oMf["object_a"].translation, atol=0)
    # closed motions: the null space of J_c; the object's twist from its frame's Jacobian
    N = scipy.linalg.null_space(closure_jacobian(robot, q))
    assert N.shape[1] == n
    model = robot.model
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J_obj = pin.getFrameJacobian(model, data, robot.frame_id("object_a"), LWA)[PLANAR]
    dX_o, dtheta = J_obj @ N, N[list(c.arm_joints)]
    np.testing.assert_allclose(c.G_o @ dX_o, c.beta_o @ dtheta, atol=1e-12)
    if contact == "point":  # the tips turn relative to the object: H filters their rotation out
        dX_e, dX_c = c.J_o @ dtheta, c.S.T @ dX_o
        assert np.abs((dX_e - dX_c)[[2, 5]]).max() > 1e-3
        np.testing.assert_allclose((dX_e - dX_c)[[0, 1, 3, 4]], 0.0, atol=1e-12)
    F_otr = rng.normal(size=2 * l_c)
    for k in range(n):
        work = F_otr @ (c.G_o @ dX_o[:, k])
        assert math.isclose((c.G_o.T @ F_otr) @ dX_o[:, k], work, abs_tol=1e-12)
        assert math.isclose((c.beta_o.T @ F_otr) @ dtheta[:, k], work, abs_tol=1e-12)


def test_contact_matrices_need_a_planar_loop() -> None:
    with pytest.raises(ValueError, match=r"robot: expected a planar loop"):
        contact_matrices(load("nao_t14"))


# -- a scenario ------------------------------------------------------------------------------------
SCENARIO = """
name = "planar_point_contacts"
description = "planar_5_5 with 002's point contacts: the object point moves 1 cm"
duration = 0.4

[model]
name = "planar_5_5"
contact = "point"

[initial]
contact_1 = 0.05

[task]
type = "point_to_point"
priority = "soft"

[[task.waypoints]]
offset = [0.01, -0.01, 0.0]
duration = 0.3
hold = 0.1

[outputs]
plots = false
compare_reference = false
"""


def scenario_data() -> dict[str, Any]:
    return tomllib.loads(SCENARIO)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_a_point_contact_scenario_runs_with_the_closure_kept() -> None:
    scenario = spec.parse(scenario_data())
    assert scenario.model == "planar_5_5" and scenario.model_options == {"contact": "point"}
    robot, q0 = runner.build_robot(scenario)
    assert robot.nq == 12 and robot.passive == planar.CONTACT_JOINTS and q0[10] == 0.05
    result = runner.run(scenario)
    assert result.status == "ok" and result.steps == 40 and result.q.shape == (40, 12)
    assert result.joint_names[-2:] == list(planar.CONTACT_JOINTS)
    assert result.closure_position.max() < 1e-6 and result.closure_rotation.max() < 1e-6
    for q in result.q:  # the closure, recomputed on the recorded trajectory
        assert max(robot.loop_gap(q)) < 1e-6
    moved = result.q[-1] - result.q[0]
    assert np.abs(moved[:10]).max() > 1e-3  # the arms moved the object
    runner.check(result)
    assert all(c["ok"] for c in result.checks.values()), result.checks
