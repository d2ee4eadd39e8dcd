"""The static equilibrium under a finite load and the linear buckling load
(qpctrl.compliance.stability), on 002 §4's robot and designs (scenario mpcc_planar at 002's force):
against the linear statics at a small load (qpctrl.compliance.static_compliance), the constrained
minimum of the potential energy (scipy's SLSQP on pinocchio's placements: a second formulation),
and the second differences of the Lagrangian at the buckling multiple."""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import null_space
from scipy.optimize import minimize

from qpctrl.compliance import buckling_load, equilibrium_path, static_compliance
from qpctrl.kinematics import ClosedChain
from qpctrl.scenarios import spec
from qpctrl.scenarios.compliance import OBJECT_FRAME, CompliancePlant
from qpctrl.scenarios.runner import build_robot

PAPER = ["compliance.force=[-5.0, -50.0, 0.0]"]


@pytest.fixture(scope="module")
def plant() -> CompliancePlant:
    scenario = spec.load("mpcc_planar", PAPER)
    robot, q0 = build_robot(scenario)
    return CompliancePlant(scenario, robot, q0)


def _potential(plant: CompliancePlant, K: np.ndarray, joints: list[int], load: float) -> Any:
    """E(q) = ½ Δθᵀ K Δθ − load wᵀ X(q), X the object's [p; log₃(R₀ᵀ R)] (planar: exact for a
    constant wrench), and the closure error on the loop's rows: the energy formulation."""
    robot, q0 = plant.robot, plant.q0
    model, data = robot.model, robot.model.createData()
    fid = robot.frame_id(OBJECT_FRAME)
    pin.framesForwardKinematics(model, data, q0)
    M0 = data.oMf[fid].copy()
    w = plant.wrench()
    Kf = np.zeros((robot.nq, robot.nq))
    Kf[np.ix_(joints, joints)] = K
    chain = ClosedChain(robot)

    def X(q: np.ndarray) -> np.ndarray:
        pin.framesForwardKinematics(model, data, q)
        M = data.oMf[fid]
        return np.concatenate(
            (M.translation - M0.translation, pin.log3(M0.rotation.T @ M.rotation))
        )

    def energy(q: np.ndarray) -> float:
        d = q - q0
        return float(0.5 * d @ Kf @ d - load * w @ X(q))

    def closure(q: np.ndarray) -> np.ndarray:
        chain.update(q)
        return np.asarray(chain.closure_error()[list(robot.loop_rows)])

    return energy, closure, X


def _least_curvature(
    plant: CompliancePlant,
    K: np.ndarray,
    joints: list[int],
    lam: np.ndarray,
    N: np.ndarray,
    mu: float,
) -> float:
    """The least eigenvalue of the Lagrangian's second differences along N at q0 (step 1e-4)."""
    energy, closure, _ = _potential(plant, K, joints, mu)
    q0 = plant.q0

    def L(z: np.ndarray) -> float:
        q = q0 + N @ z
        return energy(q) - mu * float(lam @ closure(q))

    h, m = 1e-4, N.shape[1]
    E = h * np.eye(m)
    H = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            H[i, j] = (L(E[i] + E[j]) - L(E[i] - E[j]) - L(E[j] - E[i]) + L(-E[i] - E[j])) / (
                4 * h * h
            )
    return float(np.linalg.eigvalsh(0.5 * (H + H.T))[0])


def test_at_a_small_load_the_equilibrium_is_the_linear_statics(plant: CompliancePlant) -> None:
    """At 1e-3 and 2e-3 of 002's force the equilibrium's object displacement departs from C F
    (the chain's linear statics under the same K) by a second-order term: the departure grows
    four times (3.6 to 4.4) as the load doubles, and the translation is C F to 1 %, for both
    designs (the object's rotation is all second order: C asks none under a force at its
    centre)."""
    robot, q0 = plant.robot, plant.q0
    v = plant.virtual[0]
    w = plant.wrench()
    _, _, X = _potential(plant, np.eye(1), [0], 0.0)
    for d in plant.designs.values():
        C = static_compliance(robot, q0, d.K, [(v.link, v.point), OBJECT_FRAME], joints=d.joints)
        off = []
        for load in (1e-3, 2e-3):
            path = equilibrium_path(robot, q0, d.K, w, OBJECT_FRAME, [load], d.joints)
            assert path.holds and path.tangent[0, 0] > 0.0
            lin = load * C[3:, 3:] @ w[[0, 1, 5]]
            got = X(path.q[-1])[[0, 1, 5]]
            np.testing.assert_allclose(got[:2], lin[:2], rtol=1e-2)
            off.append(float(np.linalg.norm(got - lin)))
        assert 3.6 < off[1] / off[0] < 4.4


def test_the_equilibrium_at_the_papers_force_is_the_constrained_energy_minimum(
    plant: CompliancePlant,
) -> None:
    """The object-only design holds 002's force (the path reaches it, stable); its equilibrium is
    the minimum of the potential energy on the closure found by SLSQP from the path's answer
    perturbed by 0.01 rad (a second formulation: energies and placements, no Jacobian of ours) to
    1e-6 m, and it moves the object more than twice the design's linear displacement along x."""
    robot, q0 = plant.robot, plant.q0
    d = plant.designs["object_only"]
    path = equilibrium_path(robot, q0, d.K, plant.wrench(), OBJECT_FRAME,
                            np.linspace(0.05, 1.0, 20), d.joints)  # fmt: skip
    assert path.holds and path.loads[-1] == 1.0
    energy, closure, X = _potential(plant, d.K, d.joints, 1.0)
    rng = np.random.default_rng(3)
    start = path.q[-1] + 0.01 * rng.standard_normal(robot.nq)
    res = minimize(energy, start, method="SLSQP", constraints={"type": "eq", "fun": closure},
                   options={"ftol": 1e-14, "maxiter": 500})  # fmt: skip
    assert res.success, res.message
    np.testing.assert_allclose(X(res.x)[:2], X(path.q[-1])[:2], atol=1e-6)
    assert X(path.q[-1])[0] < 2.0 * (0.01 * -5.0)  # C_x f_x = -5 cm: it moves past -10 cm


def test_the_buckling_multiple_is_where_the_lagrangians_curvature_vanishes(
    plant: CompliancePlant,
) -> None:
    """At q0 the Lagrangian ½ Δθᵀ K Δθ − μ wᵀ X(q) − μ λᵀ e(q) (λ: the unit load's multipliers,
    from its own KKT solve here), by second differences of the scalar along the closure's motions,
    has a positive definite curvature at 0.97 μ and an indefinite one at 1.03 μ, for the buckling
    multiple μ of each design: 0.27 for the multi-point one (below 002's force: it buckles),
    1.41 for the object-only one."""
    robot, q0 = plant.robot, plant.q0
    chain = ClosedChain(robot)
    chain.update(q0)
    rows = list(robot.loop_rows)
    J_e = chain.closure_jacobian()[rows]
    N = null_space(J_e)
    model, data = robot.model, robot.model.createData()
    pin.computeJointJacobians(model, data, q0)
    pin.updateFramePlacements(model, data)
    J_f = pin.getFrameJacobian(model, data, robot.frame_id(OBJECT_FRAME), pin.LOCAL_WORLD_ALIGNED)
    w = plant.wrench()
    factors = {}
    for label, d in plant.designs.items():
        b = buckling_load(robot, q0, d.K, w, OBJECT_FRAME, d.joints)
        factors[label] = b.factor
        Kf = np.zeros((robot.nq, robot.nq))
        Kf[np.ix_(d.joints, d.joints)] = d.K
        A = np.block([[Kf, -J_e.T], [J_e, np.zeros((len(rows), len(rows)))]])
        lam = np.linalg.solve(A, np.concatenate((J_f.T @ w, np.zeros(len(rows)))))[robot.nq :]
        low, high = (_least_curvature(plant, d.K, d.joints, lam, N, f * b.factor)
                     for f in (0.97, 1.03))  # fmt: skip
        assert low > 0.0 > high, label
    assert factors["mpcc"] == pytest.approx(0.27, abs=0.01)
    assert factors["object_only"] == pytest.approx(1.41, abs=0.02)


def test_past_its_buckling_the_multi_point_design_has_no_equilibrium_on_its_path(
    plant: CompliancePlant,
) -> None:
    """The multi-point design's static path stops short of 002's force (it loses its equilibrium
    below the linear estimate 0.27: the displacement before the buckling softens it further) and
    its tangent stiffness's least eigenvalue falls along the path; the object-only one holds."""
    robot, q0 = plant.robot, plant.q0
    d = plant.designs["mpcc"]
    path = equilibrium_path(robot, q0, d.K, plant.wrench(), OBJECT_FRAME,
                            np.linspace(0.01, 1.0, 100), d.joints)  # fmt: skip
    assert not path.holds
    reached = path.loads[path.stable]
    assert 0.1 < reached[-1] < d.critical_load < 1.0
    least = path.tangent[path.stable, 0]
    assert np.all(np.diff(least) < 0.0) and least[0] > 2.0 * least[-1]


def test_bad_inputs_name_the_field(plant: CompliancePlant) -> None:
    robot, q0 = plant.robot, plant.q0
    d = plant.designs["mpcc"]
    w = plant.wrench()
    with pytest.raises(ValueError, match="loads: expected increasing positive numbers"):
        equilibrium_path(robot, q0, d.K, w, OBJECT_FRAME, [0.5, 0.2], d.joints)
    with pytest.raises(ValueError, match="wrench"):
        buckling_load(robot, q0, d.K, w[:3], OBJECT_FRAME, d.joints)
    with pytest.raises(ValueError, match="K_j: the chain has a motion no joint resists"):
        buckling_load(robot, q0, np.zeros_like(d.K), w, OBJECT_FRAME, d.joints)
