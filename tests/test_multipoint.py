"""002 §2 on `planar_5_5` with point contacts (eq. 13-31): the virtual object's Jacobian J_vi of
eq. (20) against finite differences of the chains it stands for, the concatenated maps, and what
the multi-point stiffness realises (eq. 50 and the chain's statics) for 002 §4's virtual object at
the middle of arm 1's link 3."""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import null_space

from qpctrl.compliance import MultiPointCompliance, VirtualObject
from qpctrl.models.planar import planar_5_5

C_O = np.diag([0.01, 0.001, 0.1])  #: 002 §4's object compliance (m/N, m/N, rad/(N·m))
C_V = np.diag([0.01, 0.0005, 0.005])  #: its virtual object's (reconstructed: see the issue)
MIDDLE = (0.1, 0.0, 0.0)  #: the middle of a 0.2 m link, in its joint's frame
EPS = 1e-6
SHORT_POINT: Any = (0.1, 0.0)  #: a point of two coordinates (refused)


@pytest.fixture(scope="module")
def setup() -> tuple[object, MultiPointCompliance]:
    robot = planar_5_5(contact="point")
    return robot, MultiPointCompliance(robot, C_O, [VirtualObject("q1_3", MIDDLE, C_V)])


def _start(
    setup: tuple, tip: str
) -> tuple[object, np.ndarray, np.ndarray, pin.Model, pin.Data, int]:
    """The robot, its grasp, the virtual object's J_vi there, the model, a data and a tip frame."""
    robot, mp = setup
    q = robot.q_grasp
    model = robot.model
    return robot, q, mp.maps(q).J_v[0], model, model.createData(), model.getFrameId(tip)


def _pose(robot: object, q: np.ndarray, joint: str, local: np.ndarray) -> tuple[np.ndarray, float]:
    model = robot.model  # type: ignore[attr-defined]
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    M = data.oMi[model.getJointId(joint)]
    R = np.asarray(M.rotation)
    return np.asarray(M.act(local))[:2], float(np.arctan2(R[1, 0], R[0, 0]))


def _in_base(robot: object, q: np.ndarray, C: np.ndarray) -> np.ndarray:
    """C given in link 3's axes (002's Σ_vo: x along the link) in the base's: the link's angle
    from its two joints' positions (independent of the joint frame's rotation)."""
    model = robot.model  # type: ignore[attr-defined]
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    d = (
        data.oMi[model.getJointId("q1_4")].translation
        - data.oMi[model.getJointId("q1_3")].translation
    )
    a = np.arctan2(d[1], d[0])
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return R @ C @ R.T


def test_a_virtual_objects_compliance_in_base_axes_is_taken_as_given() -> None:
    robot = planar_5_5(contact="point")
    C = np.array([[0.01, 0.002, 0.0], [0.002, 0.0005, 0.0], [0.0, 0.0, 0.005]])
    link = MultiPointCompliance(robot, C_O, [VirtualObject("q1_3", MIDDLE, C)]).maps()
    base = MultiPointCompliance(robot, C_O, [VirtualObject("q1_3", MIDDLE, C, axes="base")]).maps()
    np.testing.assert_array_equal(base.C_desired[:3, :3], C)
    np.testing.assert_allclose(
        link.C_desired[:3, :3], _in_base(robot, robot.q_grasp, C), atol=1e-15
    )
    # link 3 stands along the base's y at the grasp: the link's x is the base's y
    assert link.C_desired[1, 1] == pytest.approx(C[0, 0]) and link.C_desired[0, 0] == pytest.approx(
        C[1, 1]
    )


def test_virtual_arm_1_is_the_points_jacobian_on_the_proximal_joints(setup: tuple) -> None:
    robot, mp = setup
    q = robot.q_grasp
    J_v = mp.maps(q).J_v[0]
    p0, a0 = _pose(robot, q, "q1_3", np.array(MIDDLE))
    for j in range(10):
        dq = np.zeros(12)
        dq[j] = EPS
        p1, a1 = _pose(robot, q + dq, "q1_3", np.array(MIDDLE))
        fd = np.array([*(p1 - p0) / EPS, (a1 - a0) / EPS])
        expected = fd if j < 3 else np.zeros(3)  # only the joints before the link move it
        np.testing.assert_allclose(J_v[:3, j], expected, atol=1e-6)


def test_virtual_arm_2_on_arm_1_is_the_reverse_chain(setup: tuple) -> None:
    """Arm 1's distal joints with its tip held: the whole open arm moved so that its tip comes
    back to where it was, the point's displacement measured (finite differences)."""
    _, q, J_v, model, data, tip = _start(setup, "tip_1")
    point = np.array(MIDDLE)
    jid = model.getJointId("q1_3")

    def placements(qq: np.ndarray) -> tuple[pin.SE3, pin.SE3]:
        pin.framesForwardKinematics(model, data, qq)
        return data.oMf[tip].copy(), data.oMi[jid].copy()

    T0, L0 = placements(q)
    for j in (3, 4):
        dq = np.zeros(12)
        dq[j] = EPS
        T1, L1 = placements(q + dq)
        back = T0 * T1.inverse() * L1  # the link once the tip is put back
        p = np.asarray(back.act(point))[:2] - np.asarray(L0.act(point))[:2]
        R = np.asarray(back.rotation @ L0.rotation.T)
        fd = np.array([*p / EPS, np.arctan2(R[1, 0], R[0, 0]) / EPS])
        np.testing.assert_allclose(J_v[3:, j], fd, atol=1e-5)
    np.testing.assert_array_equal(J_v[3:, :3], 0.0)


def test_virtual_arm_2_through_the_object_is_the_other_tips_translation(setup: tuple) -> None:
    """Point contacts pass translations only: the block of arm 2 in J_vi's second row block is arm
    2's tip translation (finite differences), with no rotation (eq. 20's H_o1ᵀH_o1 … H_o2ᵀH_o2)."""
    _, q, J_v, model, data, tip = _start(setup, "tip_2")
    pin.framesForwardKinematics(model, data, q)
    p0 = np.asarray(data.oMf[tip].translation)[:2].copy()
    for j in range(5, 10):
        dq = np.zeros(12)
        dq[j] = EPS
        pin.framesForwardKinematics(model, data, q + dq)
        fd = (np.asarray(data.oMf[tip].translation)[:2] - p0) / EPS
        np.testing.assert_allclose(J_v[3:5, j], fd, atol=1e-6)
        assert J_v[5, j] == pytest.approx(0.0, abs=1e-12)


def _planar_pose(model: pin.Model, data: pin.Data, name: str) -> np.ndarray:
    """(x, y, angle) of frame ``name`` (after framesForwardKinematics)."""
    M = data.oMf[model.getFrameId(name)]
    return np.array(
        [M.translation[0], M.translation[1], np.arctan2(M.rotation[1, 0], M.rotation[0, 0])]
    )


def _closed_motions(robot: object, q: np.ndarray, held: tuple[str, ...] = ()) -> np.ndarray:
    """An orthonormal basis (columns, 12 joints) of the joint motions that keep the loop closed at
    q: the null space of J_c, the planar rows of the two loop frames' Jacobians (pinocchio's)
    subtracted; with ``held`` frames, those that also leave these frames' angle unchanged."""
    model = robot.model  # type: ignore[attr-defined]
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)

    def J(name: str) -> np.ndarray:
        f = model.getFrameId(name)
        return pin.getFrameJacobian(model, data, f, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[
            [0, 1, 5]
        ]

    a, b = robot.loop  # type: ignore[attr-defined]
    rows = [J(a) - J(b), *(J(n)[2:] for n in held)]
    return null_space(np.vstack(rows))


def _measured(robot: object, q: np.ndarray) -> dict[str, np.ndarray]:
    """(x, y, angle) at q of the object frame, the two tips (the contact points) and the virtual
    object (the middle of arm 1's link 3, the link's angle), from pinocchio's placements."""
    model = robot.model  # type: ignore[attr-defined]
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    pose = {n: _planar_pose(model, data, n) for n in ("object_a", "tip_1", "tip_2")}
    point, angle = _pose(robot, q, "q1_3", np.array(MIDDLE))
    return {**pose, "vo": np.array([*point, angle])}


def test_the_concatenated_maps(setup: tuple) -> None:
    """eq. (15), (23)-(27): dX_tr = G dX = β dθ on closed motions. At two closed postures (the
    grasp, and the grasp re-taken 0.05 rad away), each small joint motion in the null space of J_c
    (from pinocchio's Jacobians) is applied both ways (central differences, 1e-6 rad); the
    virtual object's displacement dX_vo (the point's x, y and its link's angle), the object's dX_o
    (frame ``object_a``) and the contact points' are measured, and G dX is compared with β dθ:

    - virtual arm 1's rows (J_v1 dθ = dX_vo) and the object's rows (β_o dθ = G_o dX_o = H dX_c,
      eq. 1-5) hold on every closed motion (9 of them), to 1e-7 per unit motion;
    - virtual arm 2's rows (eq. 20 as printed, J_v2 dθ) equal dX_vo only on the closed motions in
      which arm 1's tip and the object do not turn (7 of the 9): a point contact passes no
      rotation, and eq. 20 carries arm 2's tip translation to arm 1's unchanged. On any closed
      motion J_v2 dθ = dX_vo − (dφ_tip1 ẑ × (p − c_1) + dφ_o ẑ × (c_1 − c_2); dφ_tip1), checked too.

    And the blocks: β = [J_v1; J_v2; β_o], G = block-diag([I; I], G_o) (eq. 18, 26-27), C* and W
    block-diagonal. Finding: with a virtual object on arm 1 and point contacts, β (10 × 10) has
    rank 7 at every posture (by its structure; checked at two): the other arm's columns reach the
    virtual rows only through the object's contact-2 rows, and arm 1's five columns carry the three
    rows of each virtual arm and the contact-1 rows. So 002 §4's case (m1 + m2 = 10 = 2l + l_c1 +
    l_c2) is never exactly determined: its solution is eq. (34)'s least squares."""
    robot, mp = setup
    rng = np.random.default_rng(2)
    moved = planar_5_5(robot.q_grasp[:10] + rng.normal(0, 0.05, 10), contact="point")
    postures = [(robot, mp), (moved, MultiPointCompliance(moved, C_O, mp.virtual_objects))]
    z = np.array([0.0, 0.0, 1.0])
    for held, multi in postures:
        q = held.q_grasp
        m = multi.maps(q)
        arms = list(m.contacts.arm_joints)
        assert m.beta.shape == (10, 10) and m.G.shape == (10, 6)
        np.testing.assert_array_equal(m.beta[:6], m.J_v[0])
        np.testing.assert_array_equal(m.beta[6:], m.contacts.beta_o)
        np.testing.assert_array_equal(m.G[:6, :3], np.vstack((np.eye(3), np.eye(3))))
        np.testing.assert_array_equal(m.G[6:, 3:], m.contacts.G_o)
        np.testing.assert_allclose(m.C_desired[:3, :3], _in_base(held, q, C_V), atol=1e-18)
        np.testing.assert_array_equal(m.C_desired[3:, 3:], C_O)
        assert np.linalg.matrix_rank(m.beta) == 7 and np.linalg.matrix_rank(m.G) == 6
        at = _measured(held, q)
        for basis, every in ((_closed_motions(held, q), True),
                             (_closed_motions(held, q, ("tip_1", "object_a")), False)):  # fmt: skip
            assert basis.shape[1] == (9 if every else 7)
            for n in basis.T:
                plus, minus = _measured(held, q + EPS * n), _measured(held, q - EPS * n)
                d = {k: (plus[k] - minus[k]) / (2 * EPS) for k in plus}  # per unit motion
                dX = np.concatenate((d["vo"], d["object_a"]))
                G_dX, beta_dth = m.G @ dX, m.beta @ n[arms]
                np.testing.assert_allclose(beta_dth[:3], G_dX[:3], atol=1e-7)  # virtual arm 1
                np.testing.assert_allclose(beta_dth[6:], G_dX[6:], atol=1e-7)  # the object
                dX_c = np.concatenate((d["tip_1"] * [1, 1, 0], d["tip_2"] * [1, 1, 0]))
                np.testing.assert_allclose(m.contacts.H @ dX_c, G_dX[6:], atol=1e-7)
                if not every:  # arm 1's tip and the object not turning: eq. (15) holds
                    np.testing.assert_allclose(beta_dth[3:6], G_dX[3:6], atol=1e-7)
                c1, c2, p = at["tip_1"], at["tip_2"], at["vo"]
                lever = d["tip_1"][2] * np.cross(z, [*(p[:2] - c1[:2]), 0.0])[:2]
                lever += d["object_a"][2] * np.cross(z, [*(c1[:2] - c2[:2]), 0.0])[:2]
                expected = d["vo"] - np.array([*lever, d["tip_1"][2]])
                np.testing.assert_allclose(beta_dth[3:6], expected, atol=1e-7)
    assert not mp.solve().exact


def test_what_the_multi_point_stiffness_realises(setup: tuple) -> None:
    """The K_j of eq. (32)-(49) for C* = block-diag(C_v, C_o): eq. (50)'s C_real and the chain's
    statics (a force's displacement) agree to 10 % on the diagonal (eq. 50 is exact only where the
    solution is); both are positive semi-definite; and the virtual object's rotation compliance is
    the one asked for (5.0e-3 rad/(N·m)) while the rank-7 maps leave the others off C*."""
    _, mp = setup
    sol = mp.solve()
    physical = mp.physical(sol.K_j)
    realised = mp.realised(sol.K_j)
    np.testing.assert_allclose(realised, sol.C_real, rtol=1e-6, atol=1e-10)
    assert float(np.linalg.eigvalsh(physical).min()) >= -1e-12
    np.testing.assert_allclose(np.diag(physical), np.diag(realised), rtol=0.1)
    assert physical[2, 2] == pytest.approx(C_V[2, 2], rel=0.01)
    assert abs(physical[3, 3] - C_O[0, 0]) > 0.1 * C_O[0, 0]  # not realisable here


def test_with_the_object_alone_the_compliance_is_realised_exactly() -> None:
    robot = planar_5_5(contact="point")
    mp = MultiPointCompliance(robot, C_O)
    sol = mp.solve()
    assert sol.exact
    np.testing.assert_allclose(mp.physical(sol.K_j), C_O, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(mp.realised(sol.K_j), C_O, atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"virtual_objects": [VirtualObject("q1_9", MIDDLE, C_V)]}, r"virtual_objects\[0\]\.link: unknown joint 'q1_9'"),
        ({"virtual_objects": [VirtualObject("contact_1", MIDDLE, C_V)]}, r"virtual_objects\[0\]\.link: 'contact_1' is on neither arm"),
        ({"virtual_objects": [VirtualObject("q1_3", MIDDLE, -C_V)]}, r"virtual_objects\[0\]\.compliance: expected a positive semi-definite"),
        ({"virtual_objects": [VirtualObject("q1_3", MIDDLE, C_V, weight=0.0)]}, r"virtual_objects\[0\]\.weight"),
        ({"virtual_objects": [VirtualObject("q1_3", MIDDLE, C_V, axes="world")]}, r"virtual_objects\[0\]\.axes: expected one of \('link', 'base'\), got 'world'"),
        ({"virtual_objects": [VirtualObject("q1_3", SHORT_POINT, C_V)]}, r"virtual_objects\[0\]\.point: expected shape \(3,\)"),
        ({"object_compliance": np.eye(2)}, r"object_compliance: expected shape \(3, 3\)"),
    ],
)  # fmt: skip
def test_bad_inputs_name_the_field(kwargs: dict, message: str) -> None:
    args: dict = {"object_compliance": C_O, **kwargs}
    with pytest.raises(ValueError, match=message):
        MultiPointCompliance(planar_5_5(contact="point"), **args)
