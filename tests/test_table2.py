"""Rows 11-12 of 000 Table 2 (§5.3, the passive grasp joints) against ``nao_t14_passive_grasp``.

Table 2 prints rows 11 and 12 as (a(j), γ, b, d, α) = (5, 0, 0, d₁₁, 0) and (6, 0, 0, d₁₂, 0): each
passive axis parallel to z_a(j), offset by d along x_a(j) only (the MDH matrix of eq. 2 with γ = b = α
= 0 is Tx(d) Rz(θ) Tz(r)). Our ``axis="wrist"`` rows differ in two entries, and these tests show why:

- γ₁₁ = γ₁₂ = −π/2: in our frames 5 and 10 (Table 1 with the robot's own joint zeros, θ₅ = θ₁₀ = 0)
  the contact point is at (0, −HandOffsetZ, HandOffsetX), off the x-z plane in which every γ = b = α
  = 0 axis lies. The printed γ = 0 misses it; the printed zeros hold exactly only with θ₅ = θ₁₀ = −π/2
  in Table 1 (same robot, same frames everywhere else).
- a(12) = 10, not the printed 6: on link 6 (the left shoulder) the object would not follow the left
  hand.

Every figure is checked against pinocchio's forward kinematics, its Jacobians or finite differences.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pytest

import qpctrl.models as models
from qpctrl.models import LinkInertia, MDHRow, MDHTable, Robot, build_model, mdh_from_transform
from qpctrl.models.nao import HAND_OFFSET_X, HAND_OFFSET_Z

TOL = 1e-12
LEFT_ARM = slice(6, 10)  # LShoulderRoll, LElbowYaw, LElbowRoll, LWristYaw (q7-q10 of 000)
SIDES = (("RWristYaw", "r_gripper", "RGrasp", 11), ("LWristYaw", "l_gripper", "LGrasp", 12))


# -- helpers ---------------------------------------------------------------------------------------
def frames(model: pin.Model, q: np.ndarray) -> tuple[pin.Data, dict[str, np.ndarray]]:
    """Pinocchio's forward kinematics: every frame of ``model`` at ``q``, by name."""
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return data, {str(f.name): data.oMf[i].homogeneous.copy() for i, f in enumerate(model.frames)}


def joint_axis(model: pin.Model, data: pin.Data, name: str) -> tuple[np.ndarray, np.ndarray]:
    """A point of joint ``name``'s axis and its direction (world), from pinocchio's oMi."""
    M = data.oMi[model.getJointId(name)].homogeneous
    return M[:3, 3].copy(), M[:3, 2].copy()


def line_distance(origin: np.ndarray, axis: np.ndarray, point: np.ndarray) -> float:
    """Distance from ``point`` to the line through ``origin`` along ``axis``."""
    return float(np.linalg.norm(np.cross(point - origin, axis / np.linalg.norm(axis))))


def replaced(table: MDHTable, rows: dict[int, MDHRow]) -> MDHTable:
    """``table`` with the rows of the given numbers replaced."""
    return MDHTable(
        name=table.name + "_variant",
        rows=tuple(rows.get(row.j, row) for row in table.rows),
        base=table.base,
        loops=table.loops,
    )


def regrasped(table: MDHTable, q: np.ndarray) -> MDHTable:
    """Frame 13 re-taken by eq. (1)-(2) of 000 at ``q``: on link 11, where frame 12 is."""
    fk = table.forward(q)
    g, b, a, d, t, r = mdh_from_transform(np.linalg.solve(fk["RGrasp"], fk["LGrasp"]))
    row = dataclasses.replace(table.row(13), gamma=g, b=b, alpha=a, d=d, theta=t, r=r)
    return replaced(table, {13: row})


def rz(angle: float) -> np.ndarray:
    """Rz(angle) as a 4×4 matrix (written out, not the library's)."""
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[:2, :2] = ((c, -s), (s, c))
    return T


def assert_close(A: npt.ArrayLike, B: npt.ArrayLike, tol: float = TOL) -> None:
    np.testing.assert_allclose(np.asarray(A), np.asarray(B), rtol=0.0, atol=tol)


@pytest.fixture(scope="module")
def wrist() -> Robot:
    """``nao_t14_passive_grasp(axis="wrist")`` at the default grasp posture."""
    return models.load("nao_t14_passive_grasp", axis="wrist")


def random_grasps(n: int, seed: int) -> list[np.ndarray]:
    nao = models.load("nao_t14")
    rng = np.random.default_rng(seed)
    return [nao.lower + (nao.upper - nao.lower) * rng.random(nao.nq) for _ in range(n)]


def table_of(robot: Robot) -> MDHTable:
    assert robot.table is not None
    return robot.table


# -- γ₁₁, γ₁₂: our rows and where the contact point is ----------------------------------------------
def test_wrist_rows_and_the_contact_point_in_frames_5_and_10() -> None:
    """Our rows 11-12 are (γ, b, α, d, r) = (−π/2, 0, 0, HandOffsetZ, HandOffsetX) at every grasp,
    because the contact point is at (0, −HandOffsetZ, HandOffsetX) in frame 5 (10): its y₅ is
    −12.31 mm, so the common normal of z₅ and the passive axis is −y₅ (mdh_from_transform: γ = −π/2)."""
    for q in random_grasps(5, seed=21):
        robot = models.load("nao_t14_passive_grasp", q_grasp=q, axis="wrist")
        data, fk = frames(robot.model, robot.q_grasp)
        for wrist_joint, contact, grasp_joint, j in SIDES:
            p = np.linalg.solve(fk[wrist_joint], fk[contact])[:3, 3]  # contact point in frame 5/10
            assert_close(p, (0.0, -HAND_OFFSET_Z, HAND_OFFSET_X))
            assert p[1] == pytest.approx(-0.01231, abs=TOL)  # y5 (y10): −12.31 mm
            row = table_of(robot).row(j)
            assert (row.antecedent, row.gamma, row.b, row.alpha) == (
                {11: 5, 12: 10}[j],
                pytest.approx(-math.pi / 2, abs=TOL),
                0.0,
                0.0,
            )
            assert row.d == pytest.approx(HAND_OFFSET_Z, abs=TOL)
            assert row.r == pytest.approx(HAND_OFFSET_X, abs=TOL)
            # the passive axis: parallel to the forearm axis z5 (z10), through the contact point
            origin, axis = joint_axis(robot.model, data, grasp_joint)
            assert_close(axis, fk[wrist_joint][:3, 2])
            assert line_distance(origin, axis, fk[contact][:3, 3]) < TOL


def test_any_printed_row_lies_in_the_x5_z5_plane(wrist: Robot) -> None:
    """With Table 2's γ = b = α = 0 the axis is z₅ shifted by d along x₅, whatever d, θ, r: it meets
    the plane y₅ = 0 and misses the contact point by hypot(d − x₅, y₅) ≥ |y₅| = 12.31 mm."""
    table = table_of(wrist)
    rng = np.random.default_rng(5)
    q = wrist.q_grasp
    for _ in range(5):
        d, theta, r = rng.uniform(-0.05, 0.05), rng.uniform(-math.pi, math.pi), rng.uniform(0, 0.1)
        row = dataclasses.replace(table.row(11), gamma=0.0, b=0.0, alpha=0.0, d=d, theta=theta, r=r)
        model = build_model(replaced(table, {11: row}))
        data, fk = frames(model, q)
        origin, axis = joint_axis(model, data, "RGrasp")
        o5 = np.linalg.solve(fk["RWristYaw"], np.r_[origin, 1.0])[:3]
        assert_close(o5, (d, 0.0, r))  # the axis point: on x5 at d, then r along z5
        assert_close(axis, fk["RWristYaw"][:3, 2])
        miss = line_distance(origin, axis, fk["r_gripper"][:3, 3])
        assert miss == pytest.approx(math.hypot(d, HAND_OFFSET_Z), abs=TOL)
        assert miss >= HAND_OFFSET_Z - TOL


def test_printed_gamma_zero_misses_the_contact_points(wrist: Robot) -> None:
    """Table 2's rows with γ = 0 (our d = 12.31 mm, θ, r): each passive axis passes √2·12.31 =
    17.41 mm from its contact point, so turning a passive joint by δ slides the object's contact point
    2·17.41·sin(δ/2) mm off the hand (ours: 0); keeping our frame 13 the loop is open by 0.29 m."""
    table = table_of(wrist)
    q = wrist.q_grasp
    printed = replaced(table, {j: dataclasses.replace(table.row(j), gamma=0.0) for j in (11, 12)})
    miss = math.sqrt(2.0) * HAND_OFFSET_Z
    assert miss == pytest.approx(0.017409, abs=1e-6)

    # keeping our frame 13 (taken with γ = −π/2): frames 11 and 12 turn a quarter about z5 and z10
    naive = build_model(printed)
    _, ours = frames(wrist.model, q)
    _, fk = frames(naive, q)
    quarter = {
        frame: ours[wrist_joint] @ rz(math.pi / 2) @ np.linalg.solve(ours[wrist_joint], ours[frame])
        for frame, wrist_joint in (("grasp", "RWristYaw"), ("LGrasp", "LWristYaw"))
    }
    assert_close(fk["grasp"], quarter["grasp"])
    assert_close(fk["LGrasp"], quarter["LGrasp"])
    gap = float(np.linalg.norm(fk["grasp"][:3, 3] - fk["LGrasp"][:3, 3]))
    assert gap == pytest.approx(0.2917, abs=1e-4)

    # the grasp re-taken with the printed rows (eq. 1): closed at the grasp, wrong off it
    for variant, expected in ((regrasped(printed, q), miss), (table, 0.0)):
        model = build_model(variant)
        data, fk = frames(model, q)
        assert np.linalg.norm(fk["grasp"] - fk["LGrasp"]) < TOL
        for _, contact, grasp_joint, j in SIDES:
            origin, axis = joint_axis(model, data, grasp_joint)
            p = fk[contact][:3, 3]
            assert line_distance(origin, axis, p) == pytest.approx(expected, abs=TOL)
            # the object's point at the contact, carried by the passive joint's body
            body = {11: "RGraspLink", 12: "object"}[j]
            on_object = np.linalg.solve(fk[body], np.r_[p, 1.0])
            for delta in (0.1, 0.5, 1.0):
                qd = q.copy()
                qd[j - 1] += delta
                _, fd = frames(model, qd)
                assert_close(fd[contact][:3, 3], p)  # the hand does not move
                slide = float(np.linalg.norm((fd[body] @ on_object)[:3] - p))
                assert slide == pytest.approx(2.0 * expected * math.sin(delta / 2), abs=TOL)


def _theta_offset_table(table: MDHTable) -> MDHTable:
    """Table 1-2 with θ₅ = θ₁₀ = −π/2 (frames 5, 10 turned by −π/2 about the forearm axis), rows 11-12
    with Table 2's γ = 0, and what hangs on frames 5, 10 (wrist frames, hand inertias) re-expressed."""
    R = rz(math.pi / 2)  # coordinates in frame 5 -> in the turned frame 5'
    new: dict[int, MDHRow] = {}
    for joint_row, wrist_row, grasp_row in ((5, 21, 11), (10, 23, 12)):
        row = table.row(joint_row)
        inertia = row.inertia
        assert inertia is not None
        com = R[:3, :3] @ np.asarray(inertia.com)
        tensor = R[:3, :3] @ np.asarray(inertia.inertia) @ R[:3, :3].T
        new[joint_row] = dataclasses.replace(
            row,
            theta=row.theta - math.pi / 2,
            inertia=LinkInertia(
                inertia.mass,
                tuple(float(v) for v in com),
                tuple(tuple(float(v) for v in line) for line in tensor),
            ),
        )
        g, b, a, d, t, r = mdh_from_transform(R @ table.row(wrist_row).transform())
        new[wrist_row] = dataclasses.replace(
            table.row(wrist_row), gamma=g, b=b, alpha=a, d=d, theta=t, r=r
        )
        g, b, a, d, t, r = mdh_from_transform(R @ table.row(grasp_row).transform())
        assert (g, b, a) == (pytest.approx(0.0, abs=TOL), 0.0, 0.0)  # eq. (2) in frame 5': Table 2
        new[grasp_row] = dataclasses.replace(table.row(grasp_row), gamma=0.0, d=d, theta=t, r=r)
    return replaced(table, new)


def test_printed_zeros_hold_with_theta5_offset(wrist: Robot) -> None:
    """The printed γ₁₁ = γ₁₂ = 0 (d = 12.31 mm) describe our robot exactly if Table 1's θ₅, θ₁₀ take
    an offset −π/2: every frame but the wrist-yaw joints' own (turned by −π/2) and the joint-space
    inertia are ours to 1e-12 at random q. We keep θ₅ = θ₁₀ = 0 (the robot's joint frames) instead."""
    table = table_of(wrist)
    variant = _theta_offset_table(table)
    for j in (11, 12):
        row = variant.row(j)
        assert (row.gamma, row.b, row.alpha) == (0.0, 0.0, 0.0)
        assert row.d == pytest.approx(HAND_OFFSET_Z, abs=TOL)
        assert row.r == pytest.approx(HAND_OFFSET_X, abs=TOL)
        assert row.theta == pytest.approx(table.row(j).theta, abs=TOL)
    model, reference = build_model(variant), build_model(table)  # the shipped robot's model
    rng = np.random.default_rng(13)
    for _ in range(10):
        q = reference.lowerPositionLimit + rng.random(12) * (
            reference.upperPositionLimit - reference.lowerPositionLimit
        )
        _, ours = frames(reference, q)
        _, fk = frames(model, q)
        assert set(fk) == set(ours)
        for name, T in ours.items():
            turned = name in ("RWristYaw", "RHand", "LWristYaw", "LHand")
            assert_close(fk[name], T @ rz(-math.pi / 2) if turned else T)
        assert_close(
            pin.crba(model, model.createData(), q),
            pin.crba(reference, reference.createData(), q),
        )


# -- a(12) -----------------------------------------------------------------------------------------
def test_printed_antecedent_6_leaves_the_left_hand(wrist: Robot) -> None:
    """Table 2's a(12) = 6 (frame 12 on the left shoulder link, placed where ours is at the grasp): the
    loop closes at the grasp, but LGrasp no longer moves with q7-q10 (its Jacobian columns are 0, ours
    are l_gripper's), so the left hand leaves the object, and over the closure's null space the
    object keeps 2 DOF instead of 6 (mobility 12 − 6 = 6 either way: q7-q10 become self-motions)."""
    table = table_of(wrist)
    q = wrist.q_grasp
    _, ours = frames(wrist.model, q)
    g, b, a, d, t, r = mdh_from_transform(np.linalg.solve(ours["LShoulderPitch"], ours["LGrasp"]))
    row = dataclasses.replace(table.row(12), antecedent=6, gamma=g, b=b, alpha=a, d=d, theta=t, r=r)
    on_shoulder = build_model(replaced(table, {12: row}))
    assert [str(n) for n in on_shoulder.names] == [str(n) for n in wrist.model.names]
    for model, follows in ((wrist.model, True), (on_shoulder, False)):
        data, fk = frames(model, q)
        assert_close(fk["LGrasp"], ours["LGrasp"])
        assert np.linalg.norm(fk["grasp"] - fk["LGrasp"]) < TOL  # closed at the grasp
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)

        def jac(name: str, model: pin.Model = model, data: pin.Data = data) -> np.ndarray:
            return pin.getFrameJacobian(
                model, data, model.getFrameId(name), pin.LOCAL_WORLD_ALIGNED
            )

        J_obj, J_hand = jac("LGrasp"), jac("l_gripper")
        assert np.linalg.norm(J_hand[:, LEFT_ARM], axis=0).min() > 0.5
        assert_close(J_obj[:, LEFT_ARM], J_hand[:, LEFT_ARM] if follows else 0.0)
        # finite differences of pinocchio's forward kinematics agree
        eps = 1e-7
        for k in range(LEFT_ARM.start, LEFT_ARM.stop):
            qk = q.copy()
            qk[k] += eps
            _, fd = frames(model, qk)
            step = (fd["LGrasp"][:3, 3] - ours["LGrasp"][:3, 3]) / eps
            assert_close(step, J_obj[:3, k], tol=1e-6)
            hand_step = (fd["l_gripper"][:3, 3] - ours["l_gripper"][:3, 3]) / eps
            assert_close(hand_step, J_hand[:3, k], tol=1e-6)
            gap = float(np.linalg.norm(fd["LGrasp"][:3, 3] - fd["l_gripper"][:3, 3]))
            if follows:
                assert gap < TOL
            else:  # the hand moves away from the object's contact point
                assert gap == pytest.approx(eps * np.linalg.norm(J_hand[:3, k]), rel=1e-5)
        # the closure J_c = J_grasp − J_LGrasp and the object's motions over its null space
        J_c = jac("grasp") - J_obj
        s = np.linalg.svd(J_c, compute_uv=False)
        rank = int(np.sum(s > 1e-9 * s[0]))
        null = np.linalg.svd(J_c)[2][rank:].T
        object_dof = np.linalg.matrix_rank(jac("grasp") @ null, tol=1e-9)
        assert (rank, null.shape[1], object_dof) == (6, 6, 6 if follows else 2)
