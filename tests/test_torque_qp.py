"""The torque-level QP (:mod:`qpctrl.dynamics.torque`) against independent computations: the
closed chain's forward dynamics written out here as a KKT system (CRBA, RNEA, J_c, J̇_c q̇), the
computed-torque law solved from the equations of motion, effort limits held, a PD that converges
under gravity with the closure kept, bad inputs named."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import null_space

from qpctrl.dynamics.torque import TaskGains, TorqueQP
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot, load
from qpctrl.tasks import ObjectFrame, ObjectPointTask

SCHEME = [0, 2, 5, 7]  # [q1 q3 q6 q8] (0-based): well conditioned near the grasp, where 000's
# [q1 q2 q3 q7] is an actuation singularity (the mirror-symmetric posture; cond [Sᵀ J_cᵀ] ~ 1e16)
DT = 1e-3
#: effort limits no step here reaches (the NAO's own are 0.41-1.78 N·m: with 4 actuators a
#: perturbed grasp posture alone can ask that much), for the comparisons with the law
STRONG = np.full(10, 100.0)


@pytest.fixture(scope="module")
def nao() -> Robot:
    return load("nao_t14")


def _closed_state(robot: Robot, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A closed configuration near the grasp and a velocity in the null space of J_c."""
    chain = ClosedChain(robot)
    q = robot.q_grasp + rng.normal(0.0, 0.03, robot.nq)
    for _ in range(30):  # Newton on the closure (least norm)
        chain.update(q)
        e = np.zeros(6)
        chain.closure_error_fast(e)
        if np.abs(e).max() < 1e-13:
            break
        q = q - np.linalg.pinv(chain.J_c) @ e
    chain.update(q)
    _, _, Vt = np.linalg.svd(chain.J_c)
    qd = Vt[6:].T @ rng.normal(0.0, 0.1, robot.nq - 6)
    return q, qd


def _kkt_forward(robot: Robot, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, kp: float,
                 kd: float) -> np.ndarray:  # fmt: skip
    """q̈ of the closed chain under τ: [M −J_cᵀ; J_c 0][q̈; λ] = [τ − h; −J̇_c q̇ − K_p e − K_d J_c q̇]."""
    model, data = robot.model, robot.model.createData()
    chain = ClosedChain(robot)
    chain.update(q)
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.rnea(model, data, q, qd, np.zeros(robot.nq))
    J = chain.J_c
    e = np.zeros(6)
    chain.closure_error_fast(e)
    K = np.block([[M, -J.T], [J, np.zeros((6, 6))]])
    rhs = np.concatenate((tau - h, -chain.acceleration_term(q, qd) - kp * e - kd * J @ qd))
    return np.asarray(np.linalg.solve(K, rhs)[: robot.nq])


def _computed_torque(robot: Robot, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """τ_a (on SCHEME) and λ from M q̈ + h = Sᵀ τ_a + J_cᵀ λ, solved for the given q̈."""
    model, data = robot.model, robot.model.createData()
    chain = ClosedChain(robot)
    chain.update(q)
    rhs = pin.rnea(model, data, q, qd, qdd)  # M q̈ + h
    S_T = np.zeros((robot.nq, len(SCHEME)))
    S_T[SCHEME, np.arange(len(SCHEME))] = 1.0
    sol = np.linalg.solve(np.hstack((S_T, chain.J_c.T)), rhs)
    tau = np.zeros(robot.nq)
    tau[SCHEME] = sol[: len(SCHEME)]
    return tau


def _controller(robot: Robot, offset: np.ndarray, kp: float = 100.0, **kw: object) -> TorqueQP:
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(task.obj.initial.translation + offset)
    return TorqueQP(robot, [task], SCHEME, gains=[TaskGains(kp=kp, kd=2 * np.sqrt(kp))], dt=DT,
                    **kw)  # type: ignore[arg-type]  # fmt: skip


@pytest.mark.parametrize("seed", range(6))
def test_the_qps_accelerations_are_the_closed_chains_under_its_torques(
    nao: Robot, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    q, qd = _closed_state(nao, rng)
    ctrl = _controller(nao, rng.normal(0.0, 0.005, 3), effort=STRONG)
    step = ctrl.step(q, qd)
    assert step.status == "solved"
    qdd = _kkt_forward(nao, q, qd, step.tau, ctrl.closure_kp, ctrl.closure_kd)
    np.testing.assert_allclose(step.qdd, qdd, atol=1e-6 * max(1.0, float(np.abs(qdd).max())))
    not_driven = np.setdiff1d(np.arange(nao.nq), SCHEME)
    assert not step.tau[not_driven].any()


@pytest.mark.parametrize("seed", range(6))
def test_with_no_bound_active_it_is_the_computed_torque_law(nao: Robot, seed: int) -> None:
    rng = np.random.default_rng(10 + seed)
    q, qd = _closed_state(nao, rng)
    step = _controller(nao, rng.normal(0.0, 0.005, 3), effort=STRONG).step(q, qd)
    assert step.status == "solved" and not step.saturated
    law = _computed_torque(nao, q, qd, step.qdd)
    np.testing.assert_allclose(step.tau, law, atol=1e-6)


def test_effort_limits_hold_where_the_law_exceeds_them(nao: Robot) -> None:
    """A stiff task towards a far target: the law asks more than the NAO's shoulders give; the QP
    keeps |τ| within the limits, names the joints and reports the task error left."""
    q, qd = nao.q_grasp.copy(), np.zeros(nao.nq)
    free = _controller(nao, np.array([0.0, 0.05, 0.05]), kp=1e4, joint_limits=False,
                       velocity_limits=False, effort=np.full(nao.nq, 1e6))  # fmt: skip
    law = free.step(q, qd)
    limit = nao.effort_limit
    assert np.any(np.abs(law.tau) > limit), "the test needs a law beyond the limits"
    bounded = _controller(nao, np.array([0.0, 0.05, 0.05]), kp=1e4, joint_limits=False,
                          velocity_limits=False)  # fmt: skip
    step = bounded.step(q, qd)
    assert np.all(np.abs(step.tau) <= limit * (1 + 1e-9))
    assert step.saturated and step.status.startswith("effort limit: ")
    assert step.task_residual > law.task_residual + 1e-3
    # and the accelerations are still the chain's under the torques applied
    qdd = _kkt_forward(nao, q, qd, step.tau, bounded.closure_kp, bounded.closure_kd)
    np.testing.assert_allclose(step.qdd, qdd, atol=1e-6 * max(1.0, float(np.abs(qdd).max())))


def test_a_pd_reaches_the_target_under_gravity_with_the_loop_closed(nao: Robot) -> None:
    """2 s at 1 kHz, integrated here (semi-implicit Euler on the KKT forward dynamics)."""
    q, qd = nao.q_grasp.copy(), np.zeros(nao.nq)
    ctrl = _controller(nao, np.array([0.0, 0.0, 0.01]))
    task = ctrl.tasks[0]
    chain = ClosedChain(nao)
    worst = 0.0
    for _ in range(2000):
        step = ctrl.step(q, qd)
        assert np.all(np.abs(step.tau) <= nao.effort_limit)
        qdd = _kkt_forward(nao, q, qd, step.tau, ctrl.closure_kp, ctrl.closure_kd)
        qd = qd + DT * qdd
        q = q + DT * qd
        chain.update(q)
        worst = max(worst, float(np.linalg.norm(chain.p_A - chain.p_B)))
    assert float(np.linalg.norm(task.error)) < 1e-6
    assert worst < 1e-5


def test_bad_inputs_name_the_field(nao: Robot) -> None:
    task = ObjectPointTask(ObjectFrame(nao))
    with pytest.raises(ValueError, match=r"actuated: expected joint indices in 0\.\.9"):
        TorqueQP(nao, [task], [0, 12])
    with pytest.raises(ValueError, match=r"gains: expected one TaskGains per task \(1\), got 2"):
        TorqueQP(nao, [task], SCHEME, gains=[TaskGains(), TaskGains()])
    with pytest.raises(ValueError, match=r"gains\[0\]\.kp"):
        TorqueQP(nao, [task], SCHEME, gains=[TaskGains(kp=float("nan"))])
    with pytest.raises(ValueError, match=r"effort: the actuated joints \['RShoulderPitch'\]"):
        TorqueQP(nao, [task], SCHEME, effort=np.r_[0.0, np.ones(9)])
    with pytest.raises(ValueError, match=r"dt"):
        TorqueQP(nao, [task], SCHEME, dt=0.0)
    ctrl = TorqueQP(nao, [task], SCHEME)
    with pytest.raises(ValueError, match=r"qd"):
        ctrl.step(nao.q_grasp, np.full(nao.nq, np.nan))


@pytest.mark.parametrize("seed", range(4))
def test_its_torques_are_the_closed_loop_inverse_models(seed: int) -> None:
    """On the passive-grasp NAO with the object's inertia (ClosedLoopDynamics' model): with no bound
    active the QP's τ_a is eq. (21)-(24)'s τ for the QP's own q̈_a."""
    from qpctrl.dynamics import ClosedLoopDynamics
    from qpctrl.scenarios import runner
    from qpctrl.scenarios import spec as scenario_spec

    robot, q0 = runner.build_robot(scenario_spec.load(
        "passive_grasp_6dof", ["initial.RWristYaw=0.3", "initial.LWristYaw=0.2"]))  # fmt: skip
    dyn = ClosedLoopDynamics(robot, [1, 2, 3, 6, 7, 8])
    rng = np.random.default_rng(seed)
    qd = dyn.velocity(q0, rng.normal(0.0, 0.02, 6))
    from qpctrl.tasks import ObjectPoseTask

    pose = ObjectPoseTask(ObjectFrame(robot))
    goal = pose.obj.initial.copy()
    goal.translation = goal.translation + rng.normal(0.0, 0.001, 3)
    pose.set_target(goal)
    ctrl = TorqueQP.from_dynamics(dyn, [pose], effort=np.where(robot.effort_limit > 0, 100.0, 0.0))
    step = ctrl.step(q0, qd)
    assert step.status == "solved"
    law = dyn.inverse(q0, qd, step.qdd[dyn.actuated])
    np.testing.assert_allclose(step.tau[dyn.actuated], law, atol=1e-6)


def test_the_elimination_over_the_equalities_null_space(nao: Robot) -> None:
    """x = x₀ + Z y spans exactly {x: E x = e} (the equations of motion, the closure, τ = 0 on the
    passive joints): Z orthonormal and E Z = 0 against scipy's null space; and where E loses rank
    (a repeated row, as a singular loop would give) the SVD branch's x₀ is the least-squares
    solution and its residual is reported."""
    rng = np.random.default_rng(4)
    q, qd = _closed_state(nao, rng)
    ctrl = _controller(nao, np.array([0.0, 0.01, 0.0]))
    ctrl.step(q, qd)
    E, e = ctrl._E.copy(), ctrl._e.copy()
    Z, x0 = ctrl._eliminate()
    assert Z.shape == (E.shape[1], E.shape[1] - np.linalg.matrix_rank(E)) == (26, 4)
    np.testing.assert_allclose(Z.T @ Z, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(E @ Z, 0.0, atol=1e-12)
    np.testing.assert_allclose(E @ x0, e, atol=1e-10)
    ref = null_space(E)
    np.testing.assert_allclose(Z @ Z.T, ref @ ref.T, atol=1e-10)  # the same subspace
    assert ctrl.equality_residual == 0.0
    ctrl._E[-1], ctrl._e[-1] = ctrl._E[0], ctrl._e[0] + 1.0  # rank lost, inconsistent
    Z, x0 = ctrl._eliminate()
    lsq = np.linalg.lstsq(ctrl._E, ctrl._e, rcond=None)[0]
    np.testing.assert_allclose(x0, lsq, atol=1e-8)
    assert Z.shape[1] == 5 and ctrl.equality_residual == pytest.approx(
        float(np.linalg.norm(ctrl._E @ lsq - ctrl._e)), rel=1e-8
    )
    np.testing.assert_allclose(ctrl._E @ Z, 0.0, atol=1e-10)


def test_point_on_plane_and_posture_tasks_at_acceleration_level(nao: Robot) -> None:
    """The kinematic controller's other task classes in the torque QP: the object point onto a
    plane 1 cm below (one row) and a posture task towards the start on the motions left, simulated
    2 s at 1 kHz under gravity on the chain's own dynamics. The loop stays closed, every effort
    limit holds, the chain comes to rest on the plane; the posture, a soft task weighted against
    the plane, moves the point off it by an amount proportional to its weight (1e-3: 2.7e-5 m,
    1e-5: 100 times less), as a weighted QP does."""
    from qpctrl.dynamics import ClosedLoopDynamics, simulate
    from qpctrl.tasks import PointOnPlaneTask, PostureTask

    dyn = ClosedLoopDynamics(nao, [i + 1 for i in SCHEME])
    q0 = nao.q_grasp.copy()
    off: dict[float, float] = {}
    for weight in (1e-3, 1e-5):
        plane = PointOnPlaneTask(ObjectFrame(nao))
        height = float(plane.obj.initial.translation[2]) - 0.01
        plane.set_plane(np.array([0.0, 0.0, 1.0]), height)
        posture = PostureTask(nao, target=q0, weight=weight)  # (soft: PostureTask's default)
        gains = [TaskGains(kp=400.0, kd=40.0), TaskGains(kp=25.0, kd=10.0)]
        ctrl = TorqueQP.from_dynamics(dyn, [plane, posture], gains=gains, dt=DT)

        def torque(t: float, q: np.ndarray, qd: np.ndarray, ctrl: TorqueQP = ctrl) -> np.ndarray:
            return np.asarray(ctrl.step(q, qd).tau[dyn.actuated])

        rec = simulate(dyn, q0, np.zeros(nao.nq), torque, 2.0, DT)
        assert rec.status == "completed", rec.message
        assert float(rec.drift_position.max()) < 1e-6
        assert np.all(np.abs(rec.tau) <= nao.effort_limit[dyn.actuated] * (1 + 1e-9))
        assert float(np.abs(rec.qd[-1]).max()) < 1e-3  # at rest
        chain = ClosedChain(nao)
        chain.update(rec.q[-1])
        plane.obj.update(chain)
        off[weight] = abs(float(plane.obj.position[2]) - height)
    assert off[1e-5] < 1e-6 and 30.0 < off[1e-3] / off[1e-5] < 300.0, off


def test_the_settling_option_is_checked_and_a_scenario_key(nao: Robot) -> None:
    """The settling option (off by default: the papers' runs unchanged) refuses bad values naming
    the field; ``dynamics.settle`` turns it on in a scenario's law, and the law can turn it off."""
    from qpctrl.dynamics.torque import SETTLE_ANTI_WINDUP, SETTLE_DAMPING
    from qpctrl.scenarios import dynamic, runner
    from qpctrl.scenarios import spec as scenario_spec

    task = ObjectPointTask(ObjectFrame(nao))
    with pytest.raises(ValueError, match=r"settle_damping"):
        TorqueQP(nao, [task], SCHEME, settle_damping=float("nan"))
    with pytest.raises(ValueError, match=r"anti_windup"):
        TorqueQP(nao, [task], SCHEME, anti_windup=-1.0)
    ctrl = TorqueQP(nao, [task], SCHEME)
    assert ctrl.settle_damping == 0.0 and ctrl.anti_windup == 0.0
    with pytest.raises(ValueError, match=r"dynamics\.settle"):
        scenario_spec.load("dynamic_pid_step", ["dynamics.settle=2"])
    for on in (False, True):
        sc = scenario_spec.load("dynamic_pid_step", [f"dynamics.settle={str(on).lower()}"])
        assert sc.dynamics.settle is on
        robot, _ = runner.build_robot(sc)
        task_, _, _ = runner.build_task(sc, robot)
        _, model = dynamic.build_dynamics(sc, robot)
        law = dynamic.TorqueLaw(sc, model, task_, "daqp-direct", sc.controller.dt)
        assert law.settle is on
        assert isinstance(law.law, TorqueQP)
        assert law.law.settle_damping == (SETTLE_DAMPING if on else 0.0)
        assert law.law.anti_windup == (SETTLE_ANTI_WINDUP if on else 0.0)
        law.settle = not on
        assert law.settle is not on and law.law.settle_damping == (0.0 if on else SETTLE_DAMPING)
        assert not dynamic.TorqueLaw(sc, model, task_, "reference", sc.controller.dt).settle
