"""qpctrl.dynamics.pd.JointPD: 002's joint PD τ = K Δθ − B θ̇ on more motors than the mobility and
an external wrench, as the scheme's equivalent torques τ_a = Sᵀ Γ. Checked against a closed-chain
KKT system written here with every joint's torque and the wrench applied where they act, and by
the simulation settling at the chain's nonlinear static equilibrium (found by scipy)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import minimize

from qpctrl.compliance import MultiPointCompliance
from qpctrl.dynamics import ClosedLoopDynamics, simulate
from qpctrl.dynamics.pd import JointPD
from qpctrl.kinematics import ClosedChain, Partition
from qpctrl.models import Robot
from qpctrl.models.planar import PLANAR_ROWS, planar_5_5

SCHEME = list(range(1, 10))  #: nine of the ten arm joints: the mobility of point contacts
ARM = list(range(10))
MASS, INERTIA = 5.0, np.diag([0.25, 0.25, 0.5])  #: 002 §4's object (5 kg, 0.5 kg·m² about z)


def _setup() -> tuple[Robot, ClosedLoopDynamics, np.ndarray, np.ndarray]:
    robot = planar_5_5(contact="point")
    dyn = ClosedLoopDynamics(
        robot, SCHEME, object_mass=MASS, object_inertia=INERTIA, gravity=(0, 0, 0)
    )
    K = MultiPointCompliance(robot, np.diag([0.01, 0.001, 0.1])).joint_stiffness() + 5.0 * np.eye(
        10
    )
    return robot, dyn, K, robot.q_grasp.copy()


def test_the_equivalent_torques_give_the_accelerations_of_the_torques_and_the_wrench() -> None:
    robot, dyn, K, q0 = _setup()
    rng = np.random.default_rng(5)
    chain = ClosedChain(robot)
    chain.update(q0)
    J_c = np.array(chain.J_c)
    qd = np.linalg.svd(J_c)[2][3:].T @ rng.normal(0.0, 0.3, 9)  # a closed-loop velocity
    w = np.array([-5.0, -50.0, 0.0, 0.0, 0.0, 1.5])
    pd = JointPD(dyn, K, 0.3 * np.eye(10), q0[ARM] + rng.normal(0.0, 0.02, 10), ARM, "object_a", w)
    qdd = dyn.accelerations(q0, qd, pd(0.0, q0, qd))
    # the reference: M q̈ + h = Γ + J_cᵀ λ, J_c q̈ = −J̇_c q̇, the object's inertia on its own body
    model = pin.Model(robot.model)
    model.gravity = pin.Motion.Zero()
    frame = model.frames[model.getFrameId("object_a")]
    model.appendBodyToJoint(
        frame.parentJoint, pin.Inertia(MASS, np.zeros(3), INERTIA), frame.placement
    )
    data = model.createData()
    zero = np.zeros(12)
    h = pin.rnea(model, data, q0, qd, zero)
    M = np.stack([pin.rnea(model, data, q0, zero, e) for e in np.eye(12)], axis=1)
    M -= pin.rnea(model, data, q0, zero, zero)[:, None]
    pin.computeJointJacobians(model, data, q0)
    pin.updateFramePlacements(model, data)
    J_f = pin.getFrameJacobian(
        model, data, model.getFrameId("object_a"), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    )
    gamma = np.zeros(12)
    gamma[ARM] = pd.last
    gamma += J_f.T @ w
    kkt = np.block([[M, -J_c.T], [J_c, np.zeros((3, 3))]])
    rhs = np.concatenate((gamma - h, -chain.acceleration_term(q0, qd)))
    np.testing.assert_allclose(qdd, np.linalg.solve(kkt, rhs)[:12], rtol=1e-8, atol=1e-8)


def _planar(model: pin.Model, data: pin.Data, fid: int, q: np.ndarray) -> np.ndarray:
    pin.framesForwardKinematics(model, data, q)
    M = data.oMf[fid]
    R = np.asarray(M.rotation)
    return np.array([M.translation[0], M.translation[1], np.arctan2(R[1, 0], R[0, 0])])


def test_the_static_equilibrium_is_a_rest_state_the_simulation_goes_to() -> None:
    """A constant force at the object (002 §4's (−5, −50) N, and 0.5 N·m): where min ½ Δθᵀ K Δθ −
    wᵀ x with the loop closed has its minimum (scipy's SLSQP on the nonlinear kinematics), the
    chain under JointPD has no acceleration (below 1e-4 of the force's at the start: SLSQP's
    own tolerance); and the simulation from the start
    (RK4 at 1 ms, B = 0.2 K + 0.5 I) goes there: the object within 1 % of its static displacement
    after 6 s."""
    robot, dyn, K, q0 = _setup()
    f = np.array([-5.0, -50.0, 0.5])
    pd = JointPD(dyn, K, 0.2 * K + 0.5 * np.eye(10), q0[ARM], ARM, "object_a",
                 np.array([f[0], f[1], 0.0, 0.0, 0.0, f[2]]))  # fmt: skip
    model, data = robot.model, robot.model.createData()
    fid = robot.frame_id("object_a")
    chain, rows = ClosedChain(robot), list(PLANAR_ROWS)
    start = _planar(model, data, fid, q0)

    def energy(q: np.ndarray) -> float:
        d = q[ARM] - q0[ARM]
        return float(0.5 * d @ K @ d - f @ (_planar(model, data, fid, q) - start))

    def closure(q: np.ndarray) -> np.ndarray:
        chain.update(q)
        return np.asarray(chain.closure_error()[rows])

    res = minimize(energy, q0, method="SLSQP", constraints=[{"type": "eq", "fun": closure}],
                   options={"ftol": 1e-15, "maxiter": 1000})  # fmt: skip
    assert res.success, res.message
    # (closed by the Newton projection from SLSQP's constraint tolerance)
    q_eq = ClosedChain(robot, Partition.from_names(robot, SCHEME)).close(res.x)
    rest = np.zeros(12)
    qdd = dyn.accelerations(q_eq, rest, pd(0.0, q_eq, rest))
    push = dyn.accelerations(q0, rest, pd(0.0, q0, rest))  # the force's at the start
    assert float(np.abs(qdd).max()) < 1e-4 * float(np.abs(push).max())
    static = _planar(model, data, fid, q_eq) - start
    assert float(np.linalg.norm(static[:2])) > 0.01  # a real displacement
    rec = simulate(dyn, q0, np.zeros(12), pd, 6.0, 1e-3)
    assert rec.status == "completed", rec.message
    moved = _planar(model, data, fid, rec.q[-1]) - start
    np.testing.assert_allclose(moved, static, rtol=0.01, atol=1e-3 * float(np.abs(static).max()))


def test_bad_arguments_name_the_field() -> None:
    _, dyn, K, q0 = _setup()
    with pytest.raises(ValueError, match=r"K: expected shape \(10, 10\)"):
        JointPD(dyn, np.eye(3), np.eye(10), q0[ARM], ARM)
    with pytest.raises(ValueError, match="wrench: give the frame"):
        JointPD(dyn, K, np.eye(10), q0[ARM], ARM, wrench=np.zeros(6))
    with pytest.raises(ValueError, match=r"joints: expected indices in 0..11"):
        JointPD(dyn, K, np.eye(10), q0[ARM], [0, 12])
    with pytest.raises(KeyError, match="frame: unknown frame 'objet'"):
        JointPD(dyn, K, np.eye(10), q0[ARM], ARM, "objet", np.zeros(6))


@pytest.mark.parametrize("zeta", [1.0, 0.5])
def test_critical_damping_damps_every_mode_at_its_ratio(zeta: float) -> None:
    """The linearised chain at rest, M_a ẍ + B_a ẋ + K_a x = 0 with K_a = S_jᵀ K S_j and
    B_a = S_jᵀ B S_j (the matrices rebuilt here from ``terms``): its state matrix's eigenvalues
    have the damping ratio −Re λ / |λ| = ζ for every mode (ζ = 1: real double roots, B_a M_a⁻¹ B_a =
    4 K_a)."""
    from qpctrl.dynamics import critical_damping

    _, dyn, K, q0 = _setup()
    B = critical_damping(dyn, q0, K, ARM, zeta)
    T = dyn.terms(q0, np.zeros(12))
    S_j = T.S[ARM]
    K_a, B_a = S_j.T @ K @ S_j, S_j.T @ B @ S_j
    assert float(np.linalg.eigvalsh(B).min()) > -1e-9 * float(np.abs(B).max())
    if zeta == 1.0:
        np.testing.assert_allclose(
            B_a @ np.linalg.solve(T.M_a, B_a),
            4.0 * K_a,
            rtol=1e-8,
            atol=1e-8 * float(np.abs(K_a).max()),
        )
    n = K_a.shape[0]
    A = np.block(
        [
            [np.zeros((n, n)), np.eye(n)],
            [-np.linalg.solve(T.M_a, K_a), -np.linalg.solve(T.M_a, B_a)],
        ]
    )
    lam = np.linalg.eigvals(A)
    if zeta == 0.5:
        np.testing.assert_allclose(-lam.real / np.abs(lam), 0.5, rtol=1e-6)
    else:  # a double root splits by ~√ε·ω numerically: still (nearly) real
        assert float(np.max(np.abs(lam.imag) / np.abs(lam))) < 1e-4


def test_critical_damping_refuses_joints_that_miss_a_motion() -> None:
    from qpctrl.dynamics import critical_damping

    _, dyn, K, q0 = _setup()
    with pytest.raises(ValueError, match=r"joints: \[0, 1, 2\] do not see every motion"):
        critical_damping(dyn, q0, K[:3, :3], [0, 1, 2])
    with pytest.raises(ValueError, match="zeta"):
        critical_damping(dyn, q0, K, ARM, 0.0)
