"""qpctrl.compliance.design_stiffness: 002's weighted least squares (eq. 34-40) on the closed chain's
statics, for any robot. Its realised compliance is what the chain's statics
(qpctrl.compliance.static_compliance, a separate computation) gives under the returned K_j; where
C* is realisable it is C*; where not, it is the weighted least-squares optimum a direct numerical
minimisation finds. On the NAO (rigid grasp, mobility 4) the object's translational compliance is
kept while an elbow's is shaped with the one motion left."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.optimize import least_squares

from qpctrl.compliance import Target, design_stiffness, static_compliance
from qpctrl.models import load
from qpctrl.models.planar import planar_5_5

C_O = np.diag([0.01, 0.001, 0.1])  #: 002 §4's object compliance (m/N, m/N, rad/(N·m))
ELBOW = ("RElbowRoll", (0.0, 0.0, 0.0))


def test_a_realisable_compliance_is_realised_and_is_the_chains() -> None:
    """planar_5_5 with point contacts, the object alone (3 rows, 9 motions): exact; the chain's
    statics under K_j gives C_o (1e-9), and the six motions the object does not see get the free
    stiffness (the object's compliance does not depend on it)."""
    robot = planar_5_5(contact="point")
    q = robot.q_grasp
    d = design_stiffness(robot, q, [Target("object_a", C_O, "plane")], 5.0)
    assert d.exact and d.free_motions == 6 and d.residual < 1e-12
    np.testing.assert_allclose(d.C_real, C_O, rtol=1e-9, atol=1e-14)
    C = static_compliance(robot, q, d.K_j, ["object_a"], joints=d.joints)
    np.testing.assert_allclose(C, C_O, rtol=1e-9, atol=1e-14)
    stiffer = design_stiffness(robot, q, [Target("object_a", C_O, "plane")], 50.0)
    np.testing.assert_allclose(
        static_compliance(robot, q, stiffer.K_j, ["object_a"], joints=d.joints),
        C_O,
        rtol=1e-9,
        atol=1e-14,
    )
    assert not np.allclose(stiffer.K_j, d.K_j)


def test_an_unrealisable_compliance_is_the_weighted_least_squares_optimum() -> None:
    """The NAO (mobility 4) asked for the object's translational compliance and a stiff elbow (6
    rows): not realisable. The design's realised compliance is the chain's statics under its K_j
    (1e-8), and its eq. (34) residual is the least scipy's least_squares finds over the motions'
    compliance X = Lᵀ L, A = J N written here from pinocchio's Jacobians (four starts: none lower,
    1e-6 relative)."""
    import pinocchio as pin
    from scipy.linalg import null_space

    from qpctrl.kinematics import ClosedChain

    robot = load("nao_t14")
    q = robot.q_grasp
    targets = [Target("object_a", 0.005 * np.eye(3), weight=3.0), Target(ELBOW, 0.0005 * np.eye(3))]
    d = design_stiffness(robot, q, targets, 5.0)
    assert not d.exact and d.free_motions == 0
    C = static_compliance(robot, q, d.K_j, ["object_a", ELBOW], joints=d.joints)
    rows = [0, 1, 2, 6, 7, 8]
    np.testing.assert_allclose(C[np.ix_(rows, rows)], d.C_real, rtol=1e-8, atol=1e-12)
    model, data = robot.model, robot.model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J_o = pin.getFrameJacobian(model, data, model.getFrameId("object_a"), pin.LOCAL_WORLD_ALIGNED)[
        :3
    ]
    J_e = pin.getJointJacobian(
        model, data, model.getJointId("RElbowRoll"), pin.LOCAL_WORLD_ALIGNED
    )[:3]
    chain = ClosedChain(robot)
    chain.update(q)
    A = np.vstack((J_o, J_e)) @ null_space(np.array(chain.J_c))
    w = np.diag([3.0] * 3 + [1.0] * 3)
    tri = np.triu_indices(4)

    def residual(x: np.ndarray) -> np.ndarray:
        L = np.zeros((4, 4))
        L[tri] = x
        return np.asarray((w @ (d.C_desired - A @ L.T @ L @ A.T) @ w).ravel())

    assert d.residual == pytest.approx(
        float(np.linalg.norm(w @ (d.C_desired - d.C_real) @ w)), rel=1e-12
    )
    rng = np.random.default_rng(3)
    for start in [np.full(10, 0.05), *(rng.normal(0.0, 0.05, 10) for _ in range(3))]:
        found = least_squares(residual, start, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=20000)
        assert float(np.linalg.norm(found.fun)) >= d.residual * (1 - 1e-6)


def test_on_the_nao_the_object_is_kept_and_the_elbow_shaped() -> None:
    """Mobility 4: the object's translation takes three motions, one is left. Weighting the
    object's rows 1000 times the elbow's keeps the object's compliance (1e-8 m/N against 0.005)
    while the elbow's vertical compliance falls from 1.4e-2 to 7.9e-4 m/N and its displacement under
    1 N down on the object to 0.37 of the object-only design's (measured here, the chain's
    statics). The object's full 6-D compliance takes more motions than the chain has: not
    realisable even alone."""
    robot = load("nao_t14")
    q = robot.q_grasp
    alone = design_stiffness(robot, q, [Target("object_a", 0.005 * np.eye(3))], 5.0)
    both = design_stiffness(robot, q, [Target("object_a", 0.005 * np.eye(3), weight=1000.0),
                                       Target(ELBOW, 0.0005 * np.eye(3))], 5.0)  # fmt: skip
    assert alone.exact and alone.free_motions == 1
    Ca = static_compliance(robot, q, alone.K_j, ["object_a", ELBOW], joints=alone.joints)
    Cb = static_compliance(robot, q, both.K_j, ["object_a", ELBOW], joints=both.joints)
    np.testing.assert_allclose(Ca[:3, :3], 0.005 * np.eye(3), atol=1e-12)
    np.testing.assert_allclose(Cb[:3, :3], 0.005 * np.eye(3), atol=1e-8)
    assert Ca[8, 8] == pytest.approx(1.43e-2, rel=0.01) and Cb[8, 8] == pytest.approx(
        7.9e-4, rel=0.02
    )
    f = np.array([0.0, 0.0, -1.0])
    ratio = np.linalg.norm(Cb[6:9, :3] @ f) / np.linalg.norm(Ca[6:9, :3] @ f)
    assert ratio == pytest.approx(0.37, abs=0.01)
    pose = design_stiffness(
        robot, q, [Target("object_a", np.diag([0.005] * 3 + [0.05] * 3), "pose")], 5.0
    )
    assert not pose.exact and pose.free_motions == 0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"targets": []}, "targets: expected at least one Target"),
        ({"targets": [Target("object_a", np.diag([0.01, 0.0, 0.1]), "plane")]}, r"targets\[0\].compliance: expected a positive definite"),
        ({"targets": [Target("object_a", C_O, "planar")]}, r"targets\[0\].rows: expected one of"),
        ({"targets": [Target("object_a", C_O, (0, 1, 1))]}, r"targets\[0\].rows: expected distinct indices"),
        ({"targets": [Target("object_a", np.eye(2), "plane")]}, r"targets\[0\].compliance: expected"),
        ({"targets": [Target("objet", C_O, "plane")]}, "objet"),
        ({"free_stiffness": 0.0}, "free_stiffness"),
        ({"joints": [0, 1, 2]}, r"joints: \[0, 1, 2\] do not hold every motion"),
    ],
)  # fmt: skip
def test_bad_inputs_name_the_field(kwargs: dict[str, Any], message: str) -> None:
    robot = planar_5_5(contact="point")
    args: dict[str, Any] = {
        "targets": [Target("object_a", C_O, "plane")],
        "free_stiffness": 5.0,
        **kwargs,
    }
    with pytest.raises((ValueError, KeyError), match=message):
        design_stiffness(robot, robot.q_grasp, **args)
