"""002 on a robot, the object's part (eq. 1-12 with eq. 28-50): the joint stiffness 002 computes
for a desired object compliance C_o, on `planar_5_5` with point contacts (β_o = H J_o, G_o = H Sᵀ
from `contact_matrices`) and with a rigid grasp, is what the closed chain physically shows: its
statics (`qpctrl.compliance.statics.static_compliance`) give C_o to 1e-6 relative, and that
statics is itself checked by a nonlinear equilibrium found by scipy (the energy minimised with the
loop closed, small forces both ways)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import minimize

from qpctrl.compliance import joint_stiffness
from qpctrl.compliance.statics import static_compliance
from qpctrl.kinematics import ClosedChain
from qpctrl.models.planar import PLANAR_ROWS, contact_matrices, planar_5_5

C_O = np.diag([0.01, 0.001, 0.1])  #: 002 §4's desired object compliance (m/N, m/N, rad/(N·m))


@pytest.mark.parametrize("contact", ["point", "rigid"])
def test_the_object_compliance_002_computes_is_the_chains(contact: str) -> None:
    robot = planar_5_5(contact=contact)
    q = robot.q_grasp
    cm = contact_matrices(robot, q)
    sol = joint_stiffness(cm.beta_o, cm.G_o, C_O)
    assert sol.exact  # β_o = H J_o has full row rank l_c1 + l_c2 (4 point, 6 rigid) ≤ 10 joints
    np.testing.assert_allclose(sol.C_real, C_O, atol=1e-12)
    C = static_compliance(robot, q, sol.K_j, ["object_a"], joints=list(cm.arm_joints))
    np.testing.assert_allclose(C, C_O, rtol=1e-6, atol=1e-6 * float(np.abs(C_O).max()))


def _planar_pose(robot: object, data: pin.Data, fid: int) -> np.ndarray:
    M = data.oMf[fid]
    R = np.asarray(M.rotation)
    return np.array([M.translation[0], M.translation[1], np.arctan2(R[1, 0], R[0, 0])])


def test_the_statics_is_the_nonlinear_equilibrium_under_small_forces() -> None:
    """An independent static simulation: the chain's equilibrium under a force f at the object,
    min ½ Δθᵀ K_j Δθ − fᵀ x(q) with the loop closed (scipy's SLSQP on the full configuration),
    for ±f = 1e-4 N (and N·m): (x(f) − x(−f)) / 2 = C f to 1e-6 relative, for a K_j of full rank
    (the second-order terms cancel; the third grow as f²: 1.4e-5 at 1e-3 N)."""
    robot = planar_5_5(contact="point")
    q0 = robot.q_grasp.copy()
    rng = np.random.default_rng(3)
    A = rng.normal(size=(10, 10))
    K_j = A @ A.T + 5.0 * np.eye(10)  # N·m/rad, full rank
    arm = list(range(10))
    C = static_compliance(robot, q0, K_j, ["object_a"], joints=arm)
    model = robot.model
    data = model.createData()
    fid = robot.frame_id("object_a")
    chain = ClosedChain(robot)
    rows = list(PLANAR_ROWS)

    def pose(q: np.ndarray) -> np.ndarray:
        pin.framesForwardKinematics(model, data, q)
        return _planar_pose(robot, data, fid)

    def equilibrium(f: np.ndarray) -> np.ndarray:
        def energy(q: np.ndarray) -> float:  # (J, scaled by 1e6: SLSQP's tolerance is absolute)
            d = q[arm] - q0[arm]
            return 1e6 * float(0.5 * d @ K_j @ d - f @ (pose(q) - pose(q0)))

        def closure(q: np.ndarray) -> np.ndarray:
            chain.update(q)
            return np.asarray(chain.closure_error()[rows])

        res = minimize(energy, q0.copy(), method="SLSQP",
                       constraints=[{"type": "eq", "fun": closure}],
                       options={"ftol": 1e-15, "maxiter": 1000})  # fmt: skip
        assert res.success, res.message
        return pose(res.x)

    for f in (np.array([1e-4, 0.0, 0.0]), np.array([0.0, -1e-4, 2e-5])):
        measured = (equilibrium(f) - equilibrium(-f)) / 2.0
        np.testing.assert_allclose(
            measured, C @ f, rtol=1e-6, atol=1e-6 * float(np.abs(C @ f).max())
        )


def test_an_unheld_point_is_refused() -> None:
    robot = planar_5_5(contact="point")
    with pytest.raises(ValueError, match="K_j: the chain can move the points with no joint"):
        static_compliance(robot, robot.q_grasp, np.zeros((10, 10)), ["object_a"],
                          joints=list(range(10)))  # fmt: skip
    with pytest.raises(ValueError, match=r"K_j: expected shape \(10, 10\)"):
        static_compliance(robot, robot.q_grasp, np.eye(3), ["object_a"], joints=list(range(10)))


def test_stiffening_the_free_motions_keeps_the_objects_compliance() -> None:
    """002's K_j for the object alone has rank 3: six of the chain's nine motions are free. With
    ``stiffness`` k on them the chain's reduced stiffness Nᵀ K N is full rank, its new eigenvalues
    are k, the object's compliance is unchanged (1e-9 relative) and a point on a link, of infinite
    compliance before, now has a finite one."""
    from scipy.linalg import null_space

    from qpctrl.compliance import stiffen_free_motions

    robot = planar_5_5(contact="point")
    q = robot.q_grasp
    cm = contact_matrices(robot, q)
    arm = list(cm.arm_joints)
    K = joint_stiffness(cm.beta_o, cm.G_o, C_O).K_j
    K2 = stiffen_free_motions(robot, q, K, 5.0, joints=arm)
    chain = ClosedChain(robot)
    chain.update(q)
    N = null_space(np.array(chain.J_c))
    before = np.linalg.eigvalsh(N[arm].T @ K @ N[arm])
    after = np.linalg.eigvalsh(N[arm].T @ K2 @ N[arm])
    free = before < 1e-8 * before.max()
    assert int(np.sum(free)) == 6  # nine motions, three held
    np.testing.assert_allclose(
        after, np.sort(np.concatenate((before[~free], np.full(6, 5.0)))), rtol=1e-9
    )
    np.testing.assert_allclose(
        static_compliance(robot, q, K2, ["object_a"], joints=arm), C_O, rtol=1e-9, atol=1e-12
    )
    with pytest.raises(ValueError, match="compliance is infinite"):
        static_compliance(robot, q, K, [("q1_3", (0.1, 0.0, 0.0))], joints=arm)
    link = static_compliance(robot, q, K2, [("q1_3", (0.1, 0.0, 0.0))], joints=arm)
    assert np.isfinite(link).all() and float(np.linalg.eigvalsh(link).min()) > 0.0
    with pytest.raises(ValueError, match="stiffness"):
        stiffen_free_motions(robot, q, K, 0.0, joints=arm)
