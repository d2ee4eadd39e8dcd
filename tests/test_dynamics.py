"""The closed-loop dynamics (000 §4) against independent references.

References, none of them reading qpctrl.dynamics: pinocchio's constrained dynamics
(``constraintDynamics`` with a 6-D ``RigidConstraintModel`` between the two loop frames, in LOCAL
and in LOCAL_WORLD_ALIGNED) on a model to which the test attaches the object itself
(``pin.Inertia.FromBox``); a KKT system built from CRBA, RNEA and ClosedChain's J_c and J̇_c q̇ (also
for planar loops, which pinocchio's 6-D constraint does not model); eq. (24) written out from CRBA,
the nonlinear effects and ClosedChain's G; the minimum-norm torques by scipy's SLSQP and by a KKT
solve of the constrained least-norm problem on the tree's equations of motion; a step-by-step RK4
integration of pinocchio's constrained dynamics. Closed states are random: q perturbed and closed by
ClosedChain's Newton projection, q̇ drawn in scipy's null space of J_c.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import cache
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import null_space
from scipy.optimize import minimize

import qpctrl
from qpctrl.control import compiled
from qpctrl.dynamics import ClosedLoopDynamics, Integrator, SingularSchemeError, simulate
from qpctrl.dynamics.ordering import depth_first, depth_first_order
from qpctrl.errors import ModelError, QpctrlError
from qpctrl.kinematics import ClosedChain, Partition, closed_state_near
from qpctrl.models import Robot, resolve_path

SCHEME = (1, 2, 3, 7)  # [q1 q2 q3 q7], 000 §3.3
BOX = (0.10, 0.05, 0.05)
TALOS_URDF = "package://talos_data/robots/talos_reduced.urdf"
TALOS_LOOP = ("gripper_left_base_link", "gripper_right_base_link")
TALOS_ARMS = [f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 8)]
TALOS_GRASP = {
    "arm_left_1_joint": -0.3, "arm_left_2_joint": 0.5, "arm_left_3_joint": -0.4,
    "arm_left_4_joint": -2.0, "arm_right_1_joint": 0.3, "arm_right_2_joint": -0.5,
    "arm_right_3_joint": 0.4, "arm_right_4_joint": -2.0,
}  # fmt: skip


@cache
def nao_held() -> Robot:
    """nao_t14 holding the object at an asymmetric grasp (the default one is singular for
    [q1 q2 q3 q7], see test_singular_scheme_at_the_symmetric_posture)."""
    nao = qpctrl.load("nao_t14")
    q = nao.q_grasp.copy()
    q[0] += 0.1
    return nao.grasp(q)


@cache
def robot_and_scheme(name: str) -> tuple[Robot, tuple[str | int, ...]]:
    if name == "nao_t14":
        return nao_held(), SCHEME
    if name == "nao_t14_passive_grasp":  # wrist-parallel grasp axes, a generic grasp
        robot = qpctrl.load(name, axis="wrist")
        robot = robot.grasp(robot.random_configuration(np.random.default_rng(1), 0.1))
        return robot, (1, 2, 3, 6, 7, 8)  # the shoulders and elbow yaws; wrists and grasps passive
    if name == "planar_5_5":  # a planar loop: 3 rows (v_x, v_y, ω_z)
        return qpctrl.load(name), ("q1_1", "q1_2", "q1_3", "q1_4", "q1_5", "q2_1", "q2_2")
    if name == "planar_5_5_point":  # point contacts: passive contact joints, mobility 9
        robot = qpctrl.load("planar_5_5", contact="point")
        return robot, tuple(f"q{a}_{j}" for a in (1, 2) for j in range(1, 6) if (a, j) != (2, 5))
    if name == "talos":
        try:
            resolve_path(TALOS_URDF)
        except ModelError:
            pytest.skip("example-robot-data's TALOS is not installed")
        robot = qpctrl.from_urdf(
            TALOS_URDF, loop=TALOS_LOOP, joints=TALOS_ARMS, q_grasp=TALOS_GRASP
        )
        return robot, (*TALOS_ARMS[:7], TALOS_ARMS[7])  # left arm and right 1; right 2-7 passive
    raise KeyError(name)


def reference_model(
    robot: Robot,
    mass: float = 0.1,
    inertia: np.ndarray | None = None,
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
) -> pin.Model:
    """The robot's model with the object attached at object_a (the test's own attachment)."""
    model = pin.Model(robot.model)
    model.gravity = pin.Motion(np.array(gravity, dtype=float), np.zeros(3))
    frame = model.frames[model.getFrameId("object_a")]
    Y = (
        pin.Inertia.FromBox(mass, *BOX)
        if inertia is None
        else pin.Inertia(mass, np.zeros(3), inertia)
    )
    model.appendBodyToJoint(frame.parentJoint, Y, frame.placement)
    return model


def closed_state(
    robot: Robot, actuated: Sequence[int], rng: np.random.Generator, speed: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """A random closed state: q near the grasp, closed by the Newton projection of the passive
    joints; q̇ a random vector of scipy's null space of J_c (norm ``speed``)."""
    q, v = closed_state_near(robot, rng, actuated, attempts=50)
    return q, speed * v / np.linalg.norm(v)


def pinocchio_qdd(
    model: pin.Model, robot: Robot, q: np.ndarray, v: np.ndarray, tau: np.ndarray, frame: object
) -> np.ndarray:
    """q̈ from pinocchio's constrained dynamics: a 6-D rigid constraint between the loop frames."""
    A, B = (model.frames[model.getFrameId(n)] for n in robot.loop_frames)
    contact = pin.RigidConstraintModel(
        pin.ContactType.CONTACT_6D, model, A.parentJoint, A.placement, B.parentJoint, B.placement,
        frame,
    )  # fmt: skip
    models = [contact]
    datas = [contact.createData()]
    data = model.createData()
    pin.initConstraintDynamics(model, data, models)
    settings = pin.ProximalSettings(1e-14, 0.0, 1)  # μ = 0: the exact KKT solution
    return np.array(pin.constraintDynamics(model, data, q, v, tau, models, datas, settings))


def kkt_qdd(
    model: pin.Model, robot: Robot, q: np.ndarray, v: np.ndarray, tau: np.ndarray
) -> np.ndarray:
    """q̈ from [M J_cᵀ; J_c 0] [q̈; −λ] = [τ − h; −J̇_c q̇], M and h from RNEA alone (M's columns
    RNEA(q, 0, e_i) − RNEA(q, 0, 0): right for any joint numbering, see test_mass_matrix_...),
    J_c and J̇_c q̇ from ClosedChain."""
    data = model.createData()
    M = rnea_mass_matrix(model, q)
    h = pin.rnea(model, data, q, v, np.zeros(robot.nq))
    chain = ClosedChain(robot)
    chain.update(q)
    J, b = chain.J_c, chain.acceleration_term(q, v)
    m = J.shape[0]
    K = np.block([[M, J.T], [J, np.zeros((m, m))]])
    return np.linalg.solve(K, np.concatenate((tau - h, -b)))[: robot.nq]


def rnea_mass_matrix(model: pin.Model, q: np.ndarray) -> np.ndarray:
    data = model.createData()
    zero = np.zeros(model.nv)
    g = pin.rnea(model, data, q, zero, zero)
    return np.column_stack([pin.rnea(model, data, q, zero, e) - g for e in np.eye(model.nv)])


def full_torque(robot: Robot, actuated: Sequence[int], tau_a: np.ndarray) -> np.ndarray:
    tau = np.zeros(robot.nq)
    tau[list(actuated)] = tau_a
    return tau


# -- the direct model against pinocchio's constrained dynamics and a KKT system -------------------
def test_accelerations_match_pinocchio_constraint_dynamics() -> None:
    """nao_t14, [q1 q2 q3 q7]: 10 random closed states and torques; q̈ of every joint as
    pinocchio's constraintDynamics gives it, with the constraint in LOCAL and in
    LOCAL_WORLD_ALIGNED (both agree on a closed state), and as the KKT system gives it."""
    robot = nao_held()
    dyn = ClosedLoopDynamics(robot, SCHEME)
    model = reference_model(robot)
    a = list(dyn.actuated)
    rng = np.random.default_rng(0)
    worst = {"LOCAL": 0.0, "LOCAL_WORLD_ALIGNED": 0.0, "KKT": 0.0}
    for _ in range(10):
        q, v = closed_state(robot, a, rng)
        tau_a = rng.normal(0.0, 0.3, dyn.n)
        qdd = dyn.accelerations(q, v, tau_a)
        tau = full_torque(robot, a, tau_a)
        for name, frame in (("LOCAL", pin.LOCAL), ("LOCAL_WORLD_ALIGNED", pin.LOCAL_WORLD_ALIGNED)):
            ref = pinocchio_qdd(model, robot, q, v, tau, frame)
            worst[name] = max(worst[name], float(np.abs(qdd - ref).max()))
        worst["KKT"] = max(
            worst["KKT"], float(np.abs(qdd - kkt_qdd(model, robot, q, v, tau)).max())
        )
        assert np.allclose(dyn.direct(q, v, tau_a), qdd[a], rtol=0.0, atol=1e-12)
    assert max(worst.values()) <= 1e-8, worst  # measured ≤ 5.4e-11 rad/s² (|q̈| up to 600)


@pytest.mark.parametrize(
    "name", ["nao_t14_passive_grasp", "planar_5_5", "planar_5_5_point", "talos"]
)
def test_accelerations_match_references_on_other_robots(name: str) -> None:
    """The passive-grasp NAO (mobility 6), the planar dual arm (a 3-row loop; the KKT reference
    only) rigid and with point contacts, and TALOS's arms (mobility 8, the URDF's inertias)."""
    robot, scheme = robot_and_scheme(name)
    dyn = ClosedLoopDynamics(robot, scheme, object_mass=0.3)
    model = reference_model(robot, mass=0.3)
    a = list(dyn.actuated)
    rng = np.random.default_rng(5)
    for _ in range(4):
        q, v = closed_state(robot, a, rng)
        tau_a = rng.normal(0.0, 0.5, dyn.n)
        qdd = dyn.accelerations(q, v, tau_a)
        tau = full_torque(robot, a, tau_a)
        scale = max(1.0, float(np.abs(qdd).max()))
        assert np.abs(qdd - kkt_qdd(model, robot, q, v, tau)).max() <= 1e-8 * scale
        if len(robot.loop_rows) == 6 and name != "nao_t14_passive_grasp":
            # (pinocchio's constrained dynamics needs a positive-definite A_tr: the passive-grasp
            # model's LGrasp link has no inertia, and its joints are not numbered depth first)
            ref = pinocchio_qdd(model, robot, q, v, tau, pin.LOCAL)
            assert np.abs(qdd - ref).max() <= 1e-8 * scale
        # the robot's own passive joints take no torque: Γ_tr's passive part is zero there
        qdd_a = qdd[a]
        assert np.allclose(dyn.inverse(q, v, qdd_a), tau_a, rtol=0.0, atol=1e-9 * scale)


def test_object_inertia_and_gravity_given() -> None:
    """A 0.4 kg object of a full (rotated) inertia, and a tilted gravity: the same attachment in the
    reference gives the same q̈; without the object the torques differ (it is there)."""
    robot = nao_held()
    rng = np.random.default_rng(3)
    R = pin.exp3(np.array([0.3, -0.5, 0.2]))
    I_c = R @ np.diag([4e-4, 3e-4, 2e-4]) @ R.T
    g = (1.0, -2.0, -9.0)
    dyn = ClosedLoopDynamics(robot, SCHEME, object_mass=0.4, object_inertia=I_c, gravity=g)
    model = reference_model(robot, mass=0.4, inertia=I_c, gravity=g)
    a = list(dyn.actuated)
    q, v = closed_state(robot, a, rng)
    tau_a = rng.normal(0.0, 0.3, 4)
    ref = pinocchio_qdd(model, robot, q, v, full_torque(robot, a, tau_a), pin.LOCAL)
    assert np.abs(dyn.accelerations(q, v, tau_a) - ref).max() <= 1e-8
    bare = ClosedLoopDynamics(robot, SCHEME, object_mass=0.0, gravity=g)
    qdd_a = rng.normal(size=4)
    assert np.abs(bare.inverse(q, v, qdd_a) - dyn.inverse(q, v, qdd_a)).max() > 1e-3


def test_cut_joints_are_dependent_joints() -> None:
    """Labelling q10 cut (eq. 8's third block) changes nothing physical: the same q̈ and τ_a."""
    robot = nao_held()
    plain = ClosedLoopDynamics(robot, SCHEME)
    cut = ClosedLoopDynamics(robot, Partition.from_names(robot, list(SCHEME), cut=[10]))
    rng = np.random.default_rng(8)
    q, v = closed_state(robot, list(plain.actuated), rng)
    tau_a = rng.normal(0.0, 0.3, 4)
    assert np.allclose(plain.accelerations(q, v, tau_a), cut.accelerations(q, v, tau_a), atol=1e-9)
    qdd_a = rng.normal(size=4)
    assert np.allclose(plain.inverse(q, v, qdd_a), cut.inverse(q, v, qdd_a), atol=1e-11)


def test_mass_matrix_of_a_model_not_numbered_depth_first() -> None:
    """nao_t14_passive_grasp numbers RGrasp 11 under RWristYaw 5: pinocchio's CRBA then misses the
    object's inertia on that link (its matrix is not RNEA's), so the dynamics renumbers a copy of the
    tree depth first; that copy has the same kinematics and RNEA, and CRBA agrees with RNEA there."""
    robot, _ = robot_and_scheme("nao_t14_passive_grasp")
    assert depth_first_order(robot.model) != list(range(1, robot.model.njoints))
    model = reference_model(robot, mass=0.3)
    q = robot.q_grasp + 0.1
    crba = pin.crba(model, model.createData(), q)
    assert np.abs(crba - rnea_mass_matrix(model, q)).max() > 1e-3  # pinocchio's assumption
    tree_model, tree = depth_first(model)
    assert sorted(tree) == list(range(robot.nq)) and list(tree) != list(range(robot.nq))
    qt = q[tree]
    M_tree = pin.crba(tree_model, tree_model.createData(), qt)
    assert np.allclose(M_tree, rnea_mass_matrix(tree_model, qt), atol=1e-14)
    assert np.allclose(M_tree, rnea_mass_matrix(model, q)[np.ix_(tree, tree)], atol=1e-14)
    d0, d1 = model.createData(), tree_model.createData()
    pin.framesForwardKinematics(model, d0, q)
    pin.framesForwardKinematics(tree_model, d1, qt)
    for frame in model.frames:
        M0, M1 = d0.oMf[model.getFrameId(frame.name)], d1.oMf[tree_model.getFrameId(frame.name)]
        assert np.allclose(M0.homogeneous, M1.homogeneous, atol=1e-14), frame.name
    dyn = ClosedLoopDynamics(robot, robot_and_scheme("nao_t14_passive_grasp")[1], object_mass=0.3)
    assert list(dyn.tree) == list(tree)


# -- the inverse model: eq. (21) = eq. (24), direct ∘ inverse = identity --------------------------
def test_eq21_equals_eq24() -> None:
    """τ_a by RNEA and eq. (21) equals eq. (24) written out: [I Gᵀ] A_tr q̈ + [I Gᵀ] H_tr, with A_tr
    from CRBA, H_tr the nonlinear effects, G and q̈_p from ClosedChain (eq. 11, 13)."""
    robot = nao_held()
    dyn = ClosedLoopDynamics(robot, SCHEME)
    model = reference_model(robot)
    data = model.createData()
    part = Partition.from_names(robot, list(SCHEME))
    chain = ClosedChain(robot, part)
    a, p = list(part.actuated), list(part.passive)
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(10):
        q, v = closed_state(robot, a, rng)
        qdd_a = rng.normal(0.0, 2.0, 4)
        chain.update(q)
        G = chain.G()
        qdd_p, _ = chain.dependent_accelerations(qdd_a, chain.acceleration_term(q, v))
        qdd = np.zeros(robot.nq)
        qdd[a], qdd[p] = qdd_a, qdd_p
        A_tr = pin.crba(model, data, q)
        A_tr = np.triu(A_tr) + np.triu(A_tr, 1).T
        H_tr = pin.nonLinearEffects(model, data, q, v)
        I_Gt = np.hstack((np.eye(4), G.T))  # [I Gᵀ] on [q_a; q_p]
        order = a + p
        eq24 = I_Gt @ A_tr[np.ix_(order, order)] @ qdd[order] + I_Gt @ H_tr[order]
        worst = max(worst, float(np.abs(dyn.inverse(q, v, qdd_a) - eq24).max()))
    assert worst <= 1e-9, worst  # measured 3.6e-14 N·m


def test_direct_after_inverse_is_the_identity() -> None:
    robot = nao_held()
    dyn = ClosedLoopDynamics(robot, SCHEME)
    rng = np.random.default_rng(2)
    worst = 0.0
    for _ in range(10):
        q, v = closed_state(robot, list(dyn.actuated), rng)
        qdd_a = rng.normal(0.0, 5.0, 4)
        worst = max(worst, float(np.abs(dyn.direct(q, v, dyn.inverse(q, v, qdd_a)) - qdd_a).max()))
        tau_a = rng.normal(0.0, 0.3, 4)
        assert np.abs(dyn.inverse(q, v, dyn.direct(q, v, tau_a)) - tau_a).max() <= 1e-12
        terms = dyn.terms(q, v)  # the reduced model, M_a q̈_a + h_a = τ_a
        assert np.allclose(terms.M_a @ qdd_a + terms.h_a, dyn.inverse(q, v, qdd_a), atol=1e-12)
        assert np.allclose(terms.M_a, terms.M_a.T, atol=0.0)
        qd = dyn.velocity(q, v[list(dyn.actuated)])  # eq. (10): the whole q̇ from q̇_a
        assert np.allclose(qd, v, atol=1e-12)
    assert worst <= 1e-10, worst  # measured 6.6e-12 rad/s² (q̈_a ~ 5 rad/s²)


# -- redundant actuation: minimum-norm torques (eq. 25-27) ----------------------------------------
def test_redundant_torques_are_the_minimum_norm_ones() -> None:
    """Six actuators [q1 q2 q3 q7 q4 q8] for the 4-DOF chain: the torques give the commanded motion
    (pinocchio's constrained dynamics), and are those of least norm among all that do, found by a
    KKT solve of min ‖τ‖² s.t. A_tr q̈ + H_tr = Eτ + J_cᵀλ and by scipy's SLSQP."""
    robot = nao_held()
    dyn = ClosedLoopDynamics(robot, SCHEME)
    model = reference_model(robot)
    data = model.createData()
    actuators = [1, 2, 3, 7, 4, 8]
    idx = [k - 1 for k in actuators]
    rng = np.random.default_rng(4)
    for _ in range(5):
        q, v = closed_state(robot, list(dyn.actuated), rng)
        qdd_a = rng.normal(0.0, 2.0, 4)
        tau_ra = dyn.inverse_redundant(q, v, qdd_a, actuators)
        # the motion: q̈ from the torques on the six joints
        tau = np.zeros(robot.nq)
        tau[idx] = tau_ra
        qdd = pinocchio_qdd(model, robot, q, v, tau, pin.LOCAL)
        assert np.abs(qdd[list(dyn.actuated)] - qdd_a).max() <= 1e-9
        # the least-norm problem, on the tree's equations: unknowns (τ_ra, λ)
        A_tr = pin.crba(model, data, q)
        A_tr = np.triu(A_tr) + np.triu(A_tr, 1).T
        b = A_tr @ qdd + pin.nonLinearEffects(model, data, q, v)
        chain = ClosedChain(robot)
        chain.update(q)
        E = np.zeros((robot.nq, len(idx)))
        E[idx, np.arange(len(idx))] = 1.0
        C = np.hstack((E, chain.J_c.T))  # C [τ; λ] = b
        W = np.diag([1.0] * len(idx) + [0.0] * 6)  # only τ is weighed
        n_x = C.shape[1]
        K = np.block([[2.0 * W, C.T], [C, np.zeros((robot.nq, robot.nq))]])
        x = np.linalg.lstsq(K, np.concatenate((np.zeros(n_x), b)), rcond=None)[0][:n_x]
        assert np.abs(x[: len(idx)] - tau_ra).max() <= 1e-9
        found = minimize(
            lambda y: float(y[: len(idx)] @ y[: len(idx)]),
            np.zeros(n_x),
            jac=lambda y: np.concatenate((2.0 * y[: len(idx)], np.zeros(6))),
            constraints=[
                {"type": "eq", "fun": lambda y, C=C, b=b: C @ y - b, "jac": lambda y, C=C: C}
            ],
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 200},
        )
        assert found.success
        assert np.abs(found.x[: len(idx)] - tau_ra).max() <= 1e-6 * max(1.0, np.abs(tau_ra).max())
        # any other torques giving the same motion are larger: the min-norm one plus a null move
        free = null_space(null_space(chain.J_c).T @ E)  # torques that move no closed motion
        assert free.shape[1] == len(idx) - 4
        other = tau_ra + 0.1 * free[:, 0]
        assert np.linalg.norm(other) > np.linalg.norm(tau_ra)


def test_redundant_with_another_scheme_is_its_inverse_model() -> None:
    """With exactly N actuators of another admissible scheme, [q1 q2 q3 q8], the distribution is
    that scheme's own inverse model for the same motion."""
    robot = nao_held()
    dyn = ClosedLoopDynamics(robot, SCHEME)
    other = ClosedLoopDynamics(robot, (1, 2, 3, 8))
    rng = np.random.default_rng(6)
    q, v = closed_state(robot, list(dyn.actuated), rng)
    qdd_a = rng.normal(size=4)
    qdd = dyn.accelerations(q, v, dyn.inverse(q, v, qdd_a))
    mine = dyn.inverse_redundant(q, v, qdd_a, ["RShoulderPitch", "RShoulderRoll", "RElbowYaw", 8])
    assert np.allclose(mine, other.inverse(q, v, qdd[list(other.actuated)]), atol=1e-9)


# -- actuation singularities ---------------------------------------------------------------------
def test_singular_scheme_at_the_symmetric_posture() -> None:
    """nao_t14's default grasp is mirror-symmetric: G_p of [q1 q2 q3 q7] is singular there (001
    §5.2.2), so the inverse and direct models raise SingularSchemeError; off it they do not."""
    nao = qpctrl.load("nao_t14")
    dyn = ClosedLoopDynamics(nao, SCHEME)
    zero = np.zeros(nao.nq)
    for call in (
        lambda: dyn.inverse(nao.q_grasp, zero, np.zeros(4)),
        lambda: dyn.direct(nao.q_grasp, zero, np.zeros(4)),
        lambda: dyn.accelerations(nao.q_grasp, zero, np.zeros(4)),
    ):
        with pytest.raises(SingularSchemeError, match=r"G_p is singular.*\[q1 q2 q3 q7\]") as info:
            call()
        assert isinstance(info.value, QpctrlError)
    held = nao_held()
    assert np.all(
        np.isfinite(ClosedLoopDynamics(held, SCHEME).inverse(held.q_grasp, zero, np.zeros(4)))
    )
    # a scheme inadmissible everywhere (both arms' shoulders: 000 §3.3's line through two centres)
    with pytest.raises(SingularSchemeError):
        ClosedLoopDynamics(held, (1, 2, 6, 7)).direct(held.q_grasp, zero, np.zeros(4))
    # the passive grasp about the contact line: both grasp joints coaxial, the object's spin about
    # that line is passive and undriven by any scheme
    contact_line = qpctrl.load("nao_t14_passive_grasp")
    spun = ClosedLoopDynamics(contact_line, (1, 2, 3, 6, 7, 8))
    with pytest.raises(SingularSchemeError):
        spun.inverse(contact_line.q_grasp, np.zeros(12), np.zeros(6))


# -- simulation ------------------------------------------------------------------------------------
def test_free_motion_keeps_its_energy() -> None:
    """No gravity, no torque, 1 s at dt = 1 ms: the kinetic energy stays constant to 1e-6
    (relative; measured 4.3e-13) and the closure drift stays bounded (measured 2.0e-13 m,
    1.1e-12 rad, ‖J_c q̇‖ 4.3e-11)."""
    robot = nao_held()
    dyn = ClosedLoopDynamics(robot, SCHEME, gravity=(0.0, 0.0, 0.0))
    q0, v0 = closed_state(robot, list(dyn.actuated), np.random.default_rng(7), speed=1.0)
    rec = simulate(dyn, q0, v0, np.zeros(4), duration=1.0, dt=1e-3)
    assert rec.status == "completed", rec.message
    assert rec.steps == 1000 and len(rec.t) == 1001 and rec.t[-1] == pytest.approx(1.0)
    assert np.allclose(rec.potential, 0.0)
    drift = np.abs(rec.energy - rec.energy[0]).max() / rec.energy[0]
    assert drift <= 1e-6, drift
    assert rec.drift_position.max() <= 1e-9 and rec.drift_rotation.max() <= 1e-8
    assert rec.drift_velocity.max() <= 1e-6
    assert rec.kinetic[0] == pytest.approx(dyn.energy(q0, v0)[0], rel=1e-12)
    assert "RK4" in rec.integrator and "Baumgarte" in rec.stabilisation
    assert np.ptp(rec.q, axis=0).max() > 0.1  # it did move


def pinocchio_rk4(
    model: pin.Model,
    robot: Robot,
    q0: np.ndarray,
    v0: np.ndarray,
    steps: int,
    dt: float,
    omega: float,
) -> np.ndarray:
    """The same RK4 on pinocchio's constrained dynamics (its own Baumgarte corrector at ω)."""
    A, B = (model.frames[model.getFrameId(n)] for n in robot.loop_frames)
    contact = pin.RigidConstraintModel(
        pin.ContactType.CONTACT_6D, model, A.parentJoint, A.placement, B.parentJoint, B.placement,
        pin.LOCAL,
    )  # fmt: skip
    contact.corrector.Kp[:] = omega**2
    contact.corrector.Kd[:] = 2.0 * omega
    models, datas = [contact], [contact.createData()]
    data = model.createData()
    pin.initConstraintDynamics(model, data, models)
    settings = pin.ProximalSettings(1e-14, 0.0, 1)
    zero = np.zeros(robot.nq)

    def f(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.array(pin.constraintDynamics(model, data, q, v, zero, models, datas, settings))

    q, v = q0.copy(), v0.copy()
    out = [q.copy()]
    for _ in range(steps):
        a1 = f(q, v)
        v2 = v + 0.5 * dt * a1
        a2 = f(q + 0.5 * dt * v, v2)
        v3 = v + 0.5 * dt * a2
        a3 = f(q + 0.5 * dt * v2, v3)
        v4 = v + dt * a3
        a4 = f(q + dt * v3, v4)
        q = q + dt / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
        v = v + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        out.append(q.copy())
    return np.array(out)


def test_falling_under_gravity_matches_pinocchio_step_by_step() -> None:
    """Gravity, zero torque, 1 s at dt = 1 ms: the light arms fall and flail (30 rad/s after
    0.5 s, 86 rad/s after 1 s), and q follows the same RK4 on pinocchio's constrained dynamics with
    the same Baumgarte gains within 1e-7 rad over the first 0.5 s (measured 2.2e-8) and 5e-6 rad
    over the whole second (measured 1.5e-6: the two stabilisations differ off the closure, by as
    much as RK4's own error at these speeds, which halving dt cuts to 6e-8); the total energy holds
    to 1e-5 (measured 1.1e-6) and the closure to 1e-6 (measured 9.2e-8 m, 6.0e-7 rad)."""
    robot = nao_held()
    dyn = ClosedLoopDynamics(robot, SCHEME)
    q0, v0 = closed_state(robot, list(dyn.actuated), np.random.default_rng(0))
    rec = simulate(dyn, q0, v0, lambda t, q, qd: np.zeros(4), duration=1.0, dt=1e-3)
    assert rec.status == "completed", rec.message
    ref = pinocchio_rk4(reference_model(robot), robot, q0, v0, 1000, 1e-3, 20.0)
    assert np.abs(rec.q[:501] - ref[:501]).max() <= 1e-7
    assert np.abs(rec.q - ref).max() <= 5e-6
    assert np.abs(rec.qd).max() > 10.0  # a fast fall, not a rest
    assert np.abs(rec.energy - rec.energy[0]).max() / abs(rec.energy[0]) <= 1e-5
    assert max(rec.drift_position.max(), rec.drift_rotation.max()) <= 1e-6


def test_simulation_stops_with_a_status_and_keeps_what_it_computed() -> None:
    robot = nao_held()
    dyn = ClosedLoopDynamics(robot, SCHEME)
    q0 = robot.q_grasp
    v0 = np.zeros(robot.nq)

    def nan_after(t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return np.full(4, np.nan) if t >= 0.0045 else np.zeros(4)

    rec = simulate(dyn, q0, v0, nan_after, duration=0.1)
    assert rec.status == "non-finite" and "torque" in rec.message
    assert len(rec.t) == 5 and np.all(np.isfinite(rec.q))  # t = 0 ... 4 ms kept
    rec = simulate(dyn, q0, v0, np.full(4, 50.0), duration=1.0, max_speed=100.0)
    assert rec.status == "diverged" and "joint speed" in rec.message
    assert rec.t[-1] < 1.0 and np.abs(rec.qd[-1]).max() > 100.0
    assert np.abs(rec.qd[:-1]).max() <= 100.0
    nao = qpctrl.load("nao_t14")  # the symmetric grasp: an actuation singularity at once
    rec = simulate(nao, nao.q_grasp, v0, np.zeros(4), duration=0.01, actuated=SCHEME)
    assert rec.status == "singular" and "G_p" in rec.message and len(rec.t) == 0


def test_simulation_ends_on_a_controller_failure_a_stop_or_a_ctrl_c() -> None:
    """A QpctrlError from the torque function ("failed"), ``stop()`` ("interrupted") and a
    KeyboardInterrupt without ``stop`` ("interrupted") end the run with the rows done; with
    ``stop`` given, a KeyboardInterrupt goes through (the caller's second Ctrl-C)."""
    robot = nao_held()
    dyn = ClosedLoopDynamics(robot, SCHEME)
    q0, v0 = robot.q_grasp, np.zeros(robot.nq)
    full = simulate(dyn, q0, v0, np.full(4, 0.1), duration=0.02)

    def raising(
        error: BaseException, at: float
    ) -> Callable[[float, np.ndarray, np.ndarray], object]:
        def torque(t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
            if t >= at - 1e-12:
                raise error
            return np.full(4, 0.1)

        return torque

    rec = simulate(dyn, q0, v0, raising(QpctrlError("the solver gave up"), 0.007), duration=0.02)
    assert rec.status == "failed" and rec.message == (
        "at t = 0.007 s: QpctrlError: the solver gave up"
    )
    assert len(rec.t) == 7 and np.array_equal(rec.q, full.q[:7])
    rec = simulate(dyn, q0, v0, raising(KeyboardInterrupt(), 0.005), duration=0.02)
    assert rec.status == "interrupted" and len(rec.t) == 5 and np.array_equal(rec.qd, full.qd[:5])
    calls = [0]

    def stop() -> bool:
        calls[0] += 1
        return calls[0] > 9

    rec = simulate(dyn, q0, v0, np.full(4, 0.1), duration=0.02, stop=stop)
    assert rec.status == "interrupted" and rec.message == "stopped at t = 0.009 s"
    assert len(rec.t) == 9 and np.array_equal(rec.q, full.q[:9])
    with pytest.raises(KeyboardInterrupt):
        simulate(dyn, q0, v0, raising(KeyboardInterrupt(), 0.005), duration=0.02,
                 stop=lambda: False)  # fmt: skip


# -- bad inputs name the field ---------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"actuated": [1, 2, 3]}, r"actuated: expected 4 joints"),
        ({"actuated": [1, 2, 3, 7, 8]}, r"actuated: expected 4 joints.*inverse_redundant"),
        ({"actuated": "q1"}, r"actuated: expected a list"),
        ({"actuated": [1, 2, 3, 3]}, r"actuated: joints given twice"),
        ({"actuated": [1, 2, 3, 11]}, r"actuated: joint number 11 out of range"),
        ({"object_mass": -0.1}, r"object_mass: expected a finite number in \[0, 10000\] \(kg\)"),
        ({"object_mass": float("nan")}, r"object_mass"),
        ({"object_inertia": np.eye(2)}, r"object_inertia: expected shape \(3, 3\)"),
        (
            {"object_inertia": [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]},
            r"object_inertia:.*not symmetric",
        ),
        ({"object_inertia": -np.eye(3)}, r"object_inertia:.*negative"),
        ({"object_inertia": np.diag([1.0, 1.0, 3.0])}, r"object_inertia:.*triangle"),
        ({"gravity": (0, -9.81)}, r"gravity: expected shape \(3,\)"),
        ({"gravity": (0, 0, float("inf"))}, r"gravity: expected finite"),
    ],
)
def test_bad_arguments_name_the_field(kwargs: dict[str, object], message: str) -> None:
    args: dict[str, object] = {"actuated": SCHEME, **kwargs}
    with pytest.raises(ValueError, match=message):
        ClosedLoopDynamics(nao_held(), **args)  # type: ignore[arg-type]


def test_bad_calls_name_the_field() -> None:
    robot = nao_held()
    with pytest.raises(KeyError, match=r"actuated: unknown joint 'RElbowYw'.*'RElbowYaw'"):
        ClosedLoopDynamics(robot, ["RShoulderPitch", "RShoulderRoll", "RElbowYw", 7])
    with pytest.raises(ValueError, match=r"robot: expected a qpctrl Robot"):
        ClosedLoopDynamics("nao_t14", SCHEME)  # type: ignore[arg-type]
    grasp, _ = robot_and_scheme("nao_t14_passive_grasp")
    with pytest.raises(ValueError, match=r"actuated: \['RGrasp'\] are passive joints"):
        ClosedLoopDynamics(grasp, (1, 2, 3, 6, 7, 11))
    dyn = ClosedLoopDynamics(robot, SCHEME)
    q, v, z = robot.q_grasp, np.zeros(10), np.zeros(4)
    with pytest.raises(ValueError, match=r"^q: expected shape \(10,\)"):
        dyn.inverse(q[:9], v, z)
    with pytest.raises(ValueError, match=r"^qd: expected finite"):
        dyn.inverse(q, np.full(10, np.nan), z)
    with pytest.raises(ValueError, match=r"^qdd_a: expected shape \(4,\)"):
        dyn.inverse(q, v, np.zeros(5))
    with pytest.raises(ValueError, match=r"^tau_a: expected shape \(4,\)"):
        dyn.direct(q, v, np.zeros(3))
    with pytest.raises(ValueError, match=r"actuators: expected at least 4 joints"):
        dyn.inverse_redundant(q, v, z, [1, 2, 3])
    with pytest.raises(ValueError, match=r"actuators: expected a list"):
        dyn.inverse_redundant(q, v, z, "q1")
    with pytest.raises(ValueError, match=r"actuators: joints given twice"):
        dyn.inverse_redundant(q, v, z, [1, 2, 3, 7, 7])
    with pytest.raises(ValueError, match=r"actuators: .*'RGrasp'.* passive"):
        gdyn = ClosedLoopDynamics(grasp, robot_and_scheme("nao_t14_passive_grasp")[1])
        gdyn.inverse_redundant(grasp.q_grasp, np.zeros(12), np.zeros(6), [1, 2, 3, 6, 7, 8, 11])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"duration": 0.0}, r"duration: expected a finite number > 0 \(s\)"),
        ({"duration": 1e5, "dt": 1e-3}, r"duration: .* more than 1000000"),
        ({"dt": 2.0}, r"dt: expected a finite number in \(0, 1\]"),
        ({"baumgarte": -1.0}, r"baumgarte: expected a finite number ≥ 0"),
        ({"baumgarte": 2000.0}, r"baumgarte: expected at most 1/dt = 1000"),
        ({"max_speed": 0.0}, r"max_speed: expected a finite number > 0"),
        ({"max_drift": float("nan")}, r"max_drift"),
        ({"torque": np.zeros(3)}, r"torque: expected shape \(4,\)"),
        ({"torque": lambda t, q, qd: np.zeros(3)}, r"torque: the function returned shape \(3,\)"),
        ({"q0": "open"}, r"q0: expected a closed configuration"),
        ({"qd0": np.ones(10)}, r"qd0: expected a closed-loop velocity"),
        ({"actuated": SCHEME}, r"actuated: the scheme is the ClosedLoopDynamics' own"),
        ({"dynamics": "nao"}, r"dynamics: expected a ClosedLoopDynamics or a Robot"),
    ],
)
def test_bad_simulation_inputs_name_the_field(kwargs: dict[str, object], message: str) -> None:
    robot = nao_held()
    q_open = robot.q_grasp.copy()
    q_open[0] += 0.05  # the actuated joint moved alone: the loop opens
    args: dict[str, object] = {
        "dynamics": ClosedLoopDynamics(robot, SCHEME),
        "q0": robot.q_grasp,
        "qd0": np.zeros(10),
        "torque": np.zeros(4),
        "duration": 0.01,
        **kwargs,
    }
    if isinstance(args["q0"], str):  # "open"
        args["q0"] = q_open
    with pytest.raises(ValueError, match=message):
        simulate(**args)  # type: ignore[arg-type]


def test_a_robot_without_a_scheme_is_refused() -> None:
    planar, _ = robot_and_scheme("planar_5_5")
    with pytest.raises(ValueError, match=r"actuated: 'planar_5_5' declares no default"):
        simulate(planar, planar.q_grasp, np.zeros(10), np.zeros(7), duration=0.01)


def test_the_integrator_steps_as_simulate_does() -> None:
    """Integrator.step, called in turn, gives simulate()'s states bit for bit (the UI's plant and
    ``qpctrl run``'s are one scheme); bad inputs name the field."""
    robot = nao_held()
    dyn = ClosedLoopDynamics(robot, SCHEME)
    q0, v0 = robot.q_grasp, np.zeros(robot.nq)
    tau = np.array([0.3, -0.2, 0.1, 0.05])
    rec = simulate(dyn, q0, v0, tau, duration=0.05)
    step = Integrator(dyn, 1e-3)
    q, qd = q0.copy(), v0.copy()
    for k in range(1, 51):
        q, qd = step.step(q, qd, tau)
        assert np.array_equal(q, rec.q[k]) and np.array_equal(qd, rec.qd[k]), k
    with pytest.raises(ValueError, match=r"tau_a: expected shape \(4,\)"):
        step.step(q, qd, np.zeros(3))
    with pytest.raises(ValueError, match="baumgarte: expected at most 1/dt = 1000"):
        Integrator(dyn, 1e-3, baumgarte=2000.0)
    with pytest.raises(ValueError, match="dynamics: expected a ClosedLoopDynamics"):
        Integrator(robot)  # type: ignore[arg-type]


# -- the compiled kernels (qpctrl._step.ClosedLoop) --------------------------------------------------
# Against the Python reference (implementation="python") and pinocchio's constrained dynamics: the
# two implementations run pinocchio's own algorithms on the same model (the compiled one on a copy
# rebuilt from its record) and solve the passive block and the reduced mass matrix by different
# linear algebra (Eigen's LU and Cholesky, LAPACK's dgesv and dposv): every figure agrees to 1e-10
# relative, on random closed states of five robots (spatial and planar loops, passive grasp and
# contact joints, TALOS's 7-DOF arms), off the closure too (the simulator's stage with Baumgarte's
# terms), and the simulations they drive agree sample by sample.
needs_compiled = pytest.mark.skipif(not compiled.available(), reason="qpctrl._step is not built")


COMPILED_ROBOTS = ["nao_t14", "nao_t14_passive_grasp", "planar_5_5", "planar_5_5_point", "talos"]
COMPILED_RTOL = 1e-10


def pair(name: str) -> tuple[Any, ClosedLoopDynamics, ClosedLoopDynamics]:
    robot, scheme = robot_and_scheme(name)
    fast = ClosedLoopDynamics(robot, scheme, implementation="compiled")
    slow = ClosedLoopDynamics(robot, scheme, implementation="python")
    assert (fast.implementation, slow.implementation) == ("compiled", "python")
    return robot, fast, slow


def close(a: Any, b: Any, what: str) -> None:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, what
    scale = max(1.0, float(np.abs(b).max(initial=0.0)))
    assert float(np.abs(a - b).max(initial=0.0)) <= COMPILED_RTOL * scale, (
        what,
        np.abs(a - b).max(),
    )


@needs_compiled
@pytest.mark.parametrize("name", COMPILED_ROBOTS)
def test_every_call_agrees_with_the_python_reference(name: str) -> None:
    robot, fast, slow = pair(name)
    rng = np.random.default_rng(7)
    for _ in range(8):
        q, v = closed_state(robot, list(fast.actuated), rng, speed=2.0)
        qdd_a, tau_a = rng.normal(size=fast.n), rng.normal(0.0, 0.5, fast.n)
        close(fast.inverse(q, v, qdd_a), slow.inverse(q, v, qdd_a), "inverse")
        close(fast.direct(q, v, tau_a), slow.direct(q, v, tau_a), "direct")
        close(fast.accelerations(q, v, tau_a), slow.accelerations(q, v, tau_a), "accelerations")
        close(fast.velocity(q, qdd_a), slow.velocity(q, qdd_a), "velocity")
        a, b = fast.terms(q, v), slow.terms(q, v)
        for field in ("M_a", "h_a", "S", "c"):
            close(getattr(a, field), getattr(b, field), f"terms.{field}")
        # the rest of the class reads the arrays the kernels wrote: the redundant torques
        actuators = [*fast.partition.actuated, fast.partition.passive[0]]
        names = [
            robot.joint_names[i] for i in actuators if robot.joint_names[i] not in robot.passive
        ]
        if len(names) > fast.n:
            close(fast.inverse_redundant(q, v, qdd_a, names),
                  slow.inverse_redundant(q, v, qdd_a, names), "inverse_redundant")  # fmt: skip


@needs_compiled
@pytest.mark.parametrize("name", COMPILED_ROBOTS)
def test_the_simulators_stage_agrees_off_the_closure(name: str) -> None:
    """The RK4 stage with Baumgarte's terms, at states off the closure (q and q̇ perturbed): q̈,
    and what the simulator reads after it (the closure error, J_c, A_tr, the potential energy)."""
    robot, fast, slow = pair(name)
    rng = np.random.default_rng(3)
    out_fast, out_slow = np.zeros(robot.nq), np.zeros(robot.nq)
    for kp, kd in ((0.0, 0.0), (400.0, 40.0)):
        for _ in range(4):
            q, v = closed_state(robot, list(fast.actuated), rng)
            q = q + rng.normal(0.0, 1e-3, robot.nq)  # (the tree's order is the robot's here,
            v = v + rng.normal(0.0, 1e-2, robot.nq)  # or permuted alike for both)
            tau = rng.normal(0.0, 0.3, fast.n)
            qt, vt = q[fast.tree], v[fast.tree]
            fast._stage(qt, vt, tau, kp, kd, out_fast)
            slow._stage(qt, vt, tau, kp, kd, out_slow)
            close(out_fast, out_slow, "stage")
            close(fast._closure_error(), slow._closure_error(), "closure error")
            assert float(np.abs(fast._closure_error()).max()) > 1e-6  # (off the closure)
            close(fast._J_c, slow._J_c, "J_c")
            close(fast._M, slow._M, "A_tr")
            close(fast._potential(), slow._potential(), "potential energy")


@needs_compiled
def test_compiled_accelerations_match_pinocchio_constraint_dynamics() -> None:
    """The compiled q̈ against pinocchio's constraintDynamics (a 6-D rigid constraint between the
    loop frames, on a model the test attaches the object to itself), as the Python reference is
    in test_dynamics."""
    robot, fast, _ = pair("nao_t14")
    model = reference_model(robot)
    rng = np.random.default_rng(11)
    for _ in range(10):
        q, v = closed_state(robot, list(fast.actuated), rng)
        tau_a = rng.normal(0.0, 0.3, fast.n)
        tau = np.zeros(robot.nq)
        tau[list(fast.actuated)] = tau_a
        ref = pinocchio_qdd(model, robot, q, v, tau, pin.LOCAL)
        assert np.allclose(fast.accelerations(q, v, tau_a), ref, rtol=0.0, atol=1e-8)


@needs_compiled
def test_a_singular_scheme_is_named_as_the_python_reference_names_it() -> None:
    """At nao_t14's mirror-symmetric grasp, [q1 q2 q3 q7] is an actuation singularity: the compiled
    kernels find the passive block singular and the Python reference names it, with the same
    message as a Python-only model gives."""
    nao = qpctrl.load("nao_t14")
    zero = np.zeros(nao.nq)
    messages = []
    for implementation in ("compiled", "python"):
        dyn = ClosedLoopDynamics(nao, SCHEME, implementation=implementation)
        with pytest.raises(SingularSchemeError, match=r"G_p is singular") as info:
            dyn.direct(nao.q_grasp, zero, np.zeros(4))
        messages.append(str(info.value))
    assert messages[0] == messages[1]


@needs_compiled
def test_simulations_agree_sample_by_sample() -> None:
    """simulate() on the compiled kernels and on the Python reference: the same run to 1e-9 (RK4
    over 0.2 s at 1 ms, gravity on, the closure stabilised)."""
    robot, fast, slow = pair("nao_t14")
    q, v = closed_state(robot, list(fast.actuated), np.random.default_rng(5))
    tau = np.full(fast.n, 0.05)
    a = simulate(fast, q, v, tau, duration=0.2, dt=1e-3)
    b = simulate(slow, q, v, tau, duration=0.2, dt=1e-3)
    assert a.status == b.status == "completed" and len(a.t) == len(b.t) == 201
    for field in ("q", "qd", "kinetic", "potential", "drift_position", "drift_velocity"):
        assert np.allclose(getattr(a, field), getattr(b, field), rtol=0.0, atol=1e-9), field
    assert float(np.abs(a.q[-1] - a.q[0]).max()) > 1e-3  # (it moved)


@needs_compiled
def test_implementation_is_checked_and_compiled_can_be_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``implementation`` is one of auto, compiled, python (else ValueError naming it); without the
    extension "compiled" is refused saying why and "auto" runs the Python reference."""
    robot, scheme = robot_and_scheme("nao_t14")
    with pytest.raises(ValueError, match="implementation"):
        ClosedLoopDynamics(robot, scheme, implementation="fast")
    monkeypatch.setattr(compiled, "_step", None)
    with pytest.raises(ValueError, match=r"implementation: 'compiled' is not available here: the "
                                         r"extension qpctrl._step is not built"):  # fmt: skip
        ClosedLoopDynamics(robot, scheme, implementation="compiled")
    assert ClosedLoopDynamics(robot, scheme).implementation == "python"


@needs_compiled
def test_a_bad_call_names_its_field_on_the_compiled_kernels() -> None:
    _, fast, _ = pair("nao_t14")
    q = fast.robot.q_grasp
    with pytest.raises(ValueError, match="qdd_a"):
        fast.inverse(q, np.zeros(fast.nq), np.zeros(fast.n + 1))
    with pytest.raises(ValueError, match="qd"):
        fast.direct(q, np.full(fast.nq, np.nan), np.zeros(fast.n))
