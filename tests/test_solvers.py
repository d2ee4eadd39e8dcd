"""The QP backends against each other and against the pseudoinverse law computed here with numpy.

With the task and the loop closure hard, no active inequality and the objective ‖q̇ − Z‖², the QP's
solution is the law of 000 eq. (33)-(34), q̇ = (HJ)⁺x + (I − (HJ)⁺HJ)Z: the rows HJ (the task's
rows of J_tsk over J_c) and x = [v*; closure rhs] are stacked here from pinocchio's Jacobians of the
two loop frames, not read from the controller.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import inspect
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pytest
from scipy.optimize import lsq_linear

import qpctrl.scenarios.benchmark as benchmark
from qpctrl.constraints import Constraint, JointPositionLimits, LoopClosure, VelocityLimits
from qpctrl.control import (
    QP,
    Controller,
    DaqpDirect,
    Solution,
    StepResult,
    available_solvers,
    polish,
)
from qpctrl.errors import InfeasibleError, SolverError
from qpctrl.kinematics import ObjectFrame
from qpctrl.models import Robot, load
from qpctrl.tasks import (
    JointLimitCriterion,
    ObjectPointTask,
    ObjectPoseTask,
    PointOnPlaneTask,
    Task,
)

DAMPING = inspect.signature(Controller).parameters["damping"].default  # the default λ
#: the tasks' default singularity-robust damping: μ_s = SR_DAMPING · w ‖e‖ on a soft task
SR_DAMPING = inspect.signature(Task).parameters["sr_damping"].default

SOLVERS = available_solvers(reference=False)
ALL = [*SOLVERS, "reference"]
DT = 0.01
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

pytestmark = [  # qpsolvers' "exited with status ...", osqp's raise_error notice
    pytest.mark.filterwarnings("ignore::UserWarning"),
    pytest.mark.filterwarnings("ignore::PendingDeprecationWarning"),
]


def test_available_solvers() -> None:
    assert SOLVERS[:2] == ["daqp-direct", "proxqp-dense"]
    assert {"daqp", "proxqp", "osqp", "quadprog", "clarabel", "piqp"} <= set(SOLVERS)


# -- independent kinematics -----------------------------------------------------------------------
class Kinematics:
    """Loop frames, J_tsk at the object point (eq. 30) and J_c, from pinocchio directly."""

    def __init__(self, robot: Robot, q: npt.ArrayLike) -> None:
        q = np.asarray(q, dtype=float)
        model = robot.model
        data = model.createData()
        pin.framesForwardKinematics(model, data, robot.q_grasp)
        ca, cb = robot.contacts or robot.loop_frames
        ida, idb = (model.getFrameId(f) for f in robot.loop_frames)
        mid = 0.5 * (
            data.oMf[model.getFrameId(ca)].translation + data.oMf[model.getFrameId(cb)].translation
        )
        placement = pin.SE3(np.eye(3), mid)
        in_a, in_b = data.oMf[ida].actInv(placement), data.oMf[idb].actInv(placement)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        oMa, oMb = data.oMf[ida].copy(), data.oMf[idb].copy()
        JA = pin.getFrameJacobian(model, data, ida, LWA)
        JB = pin.getFrameJacobian(model, data, idb, LWA)
        ra = oMa.rotation @ in_a.translation
        rb = oMb.rotation @ in_b.translation
        self.point = 0.5 * (oMa.translation + ra + oMb.translation + rb)
        self.rotation = (oMa * in_a).rotation
        self.J_tsk = 0.5 * (_shift(JA, ra) + _shift(JB, rb))
        self.J_c = JA - JB
        self.e_c = np.concatenate(
            (oMa.translation - oMb.translation, pin.log3(oMa.rotation @ oMb.rotation.T))
        )


def _shift(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Twist of a frame's origin moved to the point origin + r: v + ω × r."""
    out = J.copy()
    out[:3] -= np.cross(r, J[3:].T).T
    return out


def _jlc_Z(robot: Robot, q: np.ndarray, gain: float, dt: float) -> np.ndarray:
    """Z of the classic criterion φ = Σ((q − q̄)/Δ)², written out: the Newton step for the fraction
    ``gain`` of φ, −gain φ ∇φ/‖∇φ‖², per dt (below the criterion's cap here)."""
    lo, hi = robot.lower, robot.upper
    g = 2.0 * (q - 0.5 * (lo + hi)) / (hi - lo) ** 2
    phi = float(np.sum(((q - 0.5 * (lo + hi)) / (hi - lo)) ** 2))
    step = -gain * phi * g / float(g @ g)
    assert np.abs(step).max() <= 0.1
    return np.asarray(step / dt)


def _classic(robot: Robot, gain: float, weight: float = 1e-3) -> JointLimitCriterion:
    """The classic criterion as eq. (33) uses it (no guard), capped high enough not to bind."""
    return JointLimitCriterion(robot, name="jlc", gain=gain, weight=weight, kind="classic",
                               max_step=0.1, guard=False)  # fmt: skip


def _limits(robot: Robot, scale: float = 1.0, drift: bool = False) -> list[Constraint]:
    """The default constraints; single-step checks compare with the plain closure correction
    J_c q̇ = −e_c/dt, so the drift compensation (which models a jump from rest) is off unless asked,
    and so are the corrections of fast steps (they move the right-hand side: another QP)."""
    closure = LoopClosure(robot, drift_compensation=drift, max_corrections=0)
    return [closure, JointPositionLimits(robot), VelocityLimits(robot, scale=scale)]


# -- exact agreement with the pseudoinverse law ---------------------------------------------------
CASES = [
    ("plane", "nao_t14", None, 0),
    ("plane", "nao_t14", None, 1),
    ("plane", "nao_t14", None, 2),
    ("point", "nao_t14", None, 0),
    ("point", "nao_t14", None, 1),
    ("point", "nao_t14", None, 2),
    ("pose", "nao_t14_passive_grasp", "wrist", 2),
    ("pose", "nao_t14_passive_grasp", "wrist", 4),
    ("pose", "nao_t14_passive_grasp", "wrist", 7),
]


def _case(
    kind: str, name: str, axis: str | None, seed: int, ajar: float
) -> tuple[Robot, np.ndarray, Callable[[], Task], np.ndarray, np.ndarray]:
    """Robot, q, a factory of the hard task, and the stacked rows HJ and right-hand side x."""
    base = load(name) if axis is None else load(name, axis=axis)
    rng = np.random.default_rng(seed)
    robot = base.grasp(base.random_configuration(rng, margin=0.2))
    q = robot.q_grasp + rng.normal(0.0, ajar, robot.nq)  # ajar > 0: a closure error to correct
    kin = Kinematics(robot, q)
    p = kin.point
    make: Callable[[], Task]
    if kind == "plane":
        gain = 0.5
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        d = float(u @ p) + 0.004

        def make() -> Task:
            return PointOnPlaneTask(ObjectFrame(robot), u, d, gain=gain, priority="hard")

        rows, v = u[None] @ kin.J_tsk[:3], np.array([gain * (d - u @ p) / DT])
    elif kind == "point":
        gain = 0.5
        target = p + rng.normal(0.0, 0.003, 3)

        def make() -> Task:
            task = ObjectPointTask(ObjectFrame(robot), gain=gain, priority="hard")
            task.set_target(target)
            return task

        rows, v = kin.J_tsk[:3], gain * (target - p) / DT
    else:
        gain = 0.1
        w = rng.normal(size=3)
        R_ref = pin.exp3(0.01 * w / np.linalg.norm(w)) @ kin.rotation
        p_ref = p + rng.normal(0.0, 0.003, 3)

        def make() -> Task:
            task = ObjectPoseTask(ObjectFrame(robot), gain=gain, priority="hard")
            task.set_target(pin.SE3(R_ref, p_ref))
            return task

        rows = kin.J_tsk
        v = gain * np.concatenate((p_ref - p, pin.log3(R_ref @ kin.rotation.T))) / DT
    M = np.vstack((rows, kin.J_c))
    x = np.concatenate((v, -kin.e_c / DT))  # closure gain 1: J_c q̇ = −e_c / dt
    return robot, q, make, M, x


@pytest.mark.parametrize("ajar", [0.0, 1e-4], ids=["closed", "ajar"])
@pytest.mark.parametrize(("kind", "name", "axis", "seed"), CASES)
def test_hard_task_and_closure_equal_pseudoinverse_law(
    kind: str, name: str, axis: str | None, seed: int, ajar: float
) -> None:
    robot, q, make, M, x = _case(kind, name, axis, seed, ajar)
    gain = 0.02
    Z = _jlc_Z(robot, q, gain, DT)
    M_pinv = np.linalg.pinv(M)
    expected = M_pinv @ x + (np.eye(robot.nq) - M_pinv @ M) @ Z
    assert np.linalg.matrix_rank(M) == M.shape[0]
    if kind != "pose":
        assert np.abs(expected - M_pinv @ x).max() > 1e-3  # Z matters: the null space is not empty
    for solver in ALL:
        task = make()  # fresh tasks per controller
        crit = _classic(robot, gain, 1.0)
        # the statement uses the plain correction J_c q̇ = −e_c/dt: no drift compensation
        cons = _limits(robot, drift=False)
        ctrl = Controller(robot, [task, crit], cons, solver=solver, dt=DT, damping=0.0)
        res = ctrl.step(q)
        assert res.active == [], solver
        # the plain law on a large step may leave the loop apart (0.2 mm here): it says so
        ok = ("solved", "opens the loop: ") if solver == "reference" else ("solved",)
        assert res.status == "solved" or res.status.startswith(ok), (solver, res.status)
        err = float(np.abs(res.qdot - expected).max())
        assert err <= 1e-6, f"{solver}: |q̇ − law| = {err:.3g}"
        np.testing.assert_allclose(res.q, q + DT * res.qdot, atol=1e-14)
        # and the law's own claims: the task and the closure rows hold
        assert np.abs(M @ res.qdot - x).max() <= 1e-6 * max(1.0, float(np.abs(x).max()))


@pytest.mark.parametrize("solver", ALL)
def test_hard_task_without_limit_constraints_equals_law(solver: str) -> None:
    robot, q, make, M, x = _case("point", "nao_t14", None, 5, 0.0)
    Z = _jlc_Z(robot, q, 0.05, DT)
    M_pinv = np.linalg.pinv(M)
    expected = M_pinv @ x + (np.eye(robot.nq) - M_pinv @ M) @ Z
    crit = _classic(robot, 0.05, 1.0)
    closure = LoopClosure(robot, drift_compensation=False, max_corrections=0)
    ctrl = Controller(robot, [make(), crit], [closure], solver=solver, damping=0.0)
    res = ctrl.step(q)
    ok = ("solved", "opens the loop: ") if solver == "reference" else ("solved",)
    assert res.status.startswith(ok), res.status
    assert np.abs(res.qdot - expected).max() <= 1e-6


# -- soft tasks: the backends agree -----------------------------------------------------------------
@pytest.fixture(scope="module")
def benchmark_state() -> tuple[Robot, np.ndarray, np.ndarray]:
    """q after 40 benchmark steps (mid-move) and the target of step 41."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    ref = benchmark.reference(benchmark.object_point(robot, q))
    task = ObjectPointTask(ObjectFrame(robot))
    ctrl = Controller(robot, [task], solver="daqp-direct", dt=benchmark.DT)
    for k in range(40):
        task.set_target(ref((k + 1) * benchmark.DT)[0])
        q = ctrl.step(q).q
    return robot, q, ref(41 * benchmark.DT)[0]


def _soft_solution(
    robot: Robot, q: np.ndarray, target: np.ndarray, weight_jlc: float, damping: float
) -> np.ndarray:
    """min ‖J q̇ − v*‖² + w‖q̇ − Z‖² + (λ + μ_s)‖q̇‖² s.t. J_c q̇ = −e_c/dt, in the null space of J_c
    (numpy); μ_s = SR_DAMPING ‖e‖, the task's singularity-robust damping."""
    kin = Kinematics(robot, q)
    J, v = kin.J_tsk[:3], (target - kin.point) / DT
    damping += SR_DAMPING * float(np.linalg.norm(target - kin.point))  # + μ_s (weight 1)
    b = -kin.e_c / DT
    q_p = np.linalg.lstsq(kin.J_c, b, rcond=None)[0]
    _, _, Vt = np.linalg.svd(kin.J_c)
    N = Vt[6:].T
    Z = _jlc_Z(robot, q, 0.05, DT)
    A = np.vstack((J @ N, np.sqrt(weight_jlc) * N, np.sqrt(damping) * N))
    r = np.concatenate((v - J @ q_p, np.sqrt(weight_jlc) * (Z - q_p), -np.sqrt(damping) * q_p))
    y = np.linalg.lstsq(A, r, rcond=None)[0]
    return np.asarray(q_p + N @ y)


@pytest.mark.parametrize(
    "solver",
    [s for s in SOLVERS],
)
def test_benchmark_soft_step_backends_agree(
    benchmark_state: tuple[Robot, np.ndarray, np.ndarray], solver: str
) -> None:
    """The benchmark's own task (soft ObjectPointTask, default damping), one step mid-move."""
    robot, q, target = benchmark_state
    expected = _soft_solution(robot, q, target, 0.0, DAMPING)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(target)
    res = Controller(
        robot, [task], _limits(robot, drift=False), solver=solver, dt=benchmark.DT
    ).step(q)
    assert res.active == []
    J = Kinematics(robot, q).J_tsk[:3]
    assert np.abs(J @ res.qdot - J @ expected).max() <= 1e-6  # the object's velocity: always
    assert np.abs(res.qdot - expected).max() <= 1e-6


@pytest.mark.parametrize("solver", ALL)
def test_benchmark_soft_step_with_criterion_backends_agree(
    benchmark_state: tuple[Robot, np.ndarray, np.ndarray], solver: str
) -> None:
    """The benchmark task with the joint-limit criterion (weight 1e-3) as the secondary cost."""
    robot, q, target = benchmark_state
    expected = _soft_solution(robot, q, target, 1e-3, DAMPING)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(target)
    crit = _classic(robot, 0.05)
    res = Controller(
        robot, [task, crit], _limits(robot, drift=False), solver=solver, dt=benchmark.DT
    ).step(q)
    assert res.active == []
    if solver == "reference":  # eq. 33: Z projected into the null space, not a weighted cost
        kin = Kinematics(robot, q)
        M = np.vstack((kin.J_tsk[:3], kin.J_c))
        x = np.concatenate(((target - kin.point) / benchmark.DT, -kin.e_c / benchmark.DT))
        M_pinv = np.linalg.pinv(M)
        Z = _jlc_Z(robot, q, 0.05, benchmark.DT)
        expected = M_pinv @ x + (np.eye(robot.nq) - M_pinv @ M) @ Z
    assert np.abs(res.qdot - expected).max() <= 1e-6


# -- an active velocity bound ---------------------------------------------------------------------
def _kkt_check(
    robot: Robot, q: np.ndarray, target: np.ndarray, res: StepResult, vmax: np.ndarray
) -> None:
    """The KKT conditions of the step's QP, written out here (so the solution is THE optimum of
    ½q̇ᵀHq̇ + fᵀq̇, H = JᵀJ + (λ + μ_s)I, s.t. J_c q̇ = −e_c/dt, |q̇| ≤ q̇_max): q̇ is feasible and there are
    multipliers λ (free, closure) and ν ≥ 0 (the active bounds only) with
    Hq̇ + f + J_cᵀλ + Σ_upper ν e_i − Σ_lower ν e_i = 0."""
    kin = Kinematics(robot, q)
    n = robot.nq
    J, v = kin.J_tsk[:3], (target - kin.point) / DT
    mu_s = SR_DAMPING * float(np.linalg.norm(target - kin.point))  # the singularity-robust μ_s
    Hm = J.T @ J + (DAMPING + mu_s) * np.eye(n)
    qd = res.qdot
    grad = Hm @ qd - J.T @ v
    assert np.abs(kin.J_c @ qd + kin.e_c / DT).max() <= 1e-9
    assert np.all(np.abs(qd) <= vmax)
    at_upper = np.flatnonzero(qd >= vmax - 1e-7)
    at_lower = np.flatnonzero(qd <= -vmax + 1e-7)
    names = robot.joint_names
    assert set(res.active) == {f"{names[i]} lower" for i in at_lower} | {
        f"{names[i]} upper" for i in at_upper
    }
    E = np.vstack((-np.eye(n)[at_lower], np.eye(n)[at_upper]))
    G = np.vstack((kin.J_c, E)).T
    lo = np.concatenate((np.full(6, -np.inf), np.zeros(len(E))))
    fit = lsq_linear(G, -grad, bounds=(lo, np.full(G.shape[1], np.inf)), tol=1e-14)
    assert np.abs(G @ fit.x + grad).max() <= 1e-7 * max(1.0, float(np.abs(J.T @ v).max()))
    # without the bounds the optimum differs: they matter
    free = lsq_linear(kin.J_c.T, -grad, tol=1e-14)
    assert np.abs(kin.J_c.T @ free.x + grad).max() > 1e-3


@pytest.mark.parametrize(
    "solver",
    [s for s in SOLVERS],
)
def test_active_velocity_bound_backends_agree(solver: str) -> None:
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    target = benchmark.object_point(robot, q) + np.array([0.0, 0.03, 0.03])  # far: ~4 m/s asked
    vmax = 0.05 * robot.velocity_limit

    def step(name: str) -> StepResult:
        task = ObjectPointTask(ObjectFrame(robot))
        task.set_target(target)
        return Controller(robot, [task], _limits(robot, 0.05), solver=name, dt=DT).step(q)

    res = step(solver)
    assert res.status == "solved"
    assert "RShoulderPitch lower" in res.active  # the bound that holds the object back
    assert np.all(np.abs(res.qdot) <= vmax)
    _kkt_check(robot, q, target, res, vmax)
    assert np.abs(res.qdot - step("daqp-direct").qdot).max() <= 1e-6
    assert res.active == step("daqp-direct").active


@pytest.mark.parametrize("solver", SOLVERS)
def test_active_velocity_bound_near_target_backends_agree(solver: str) -> None:
    """As above with a closer target (1 cm each way), where every backend solves."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    target = benchmark.object_point(robot, q) + np.array([0.0, 0.01, 0.01])
    vmax = 0.05 * robot.velocity_limit
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(target)
    res = Controller(robot, [task], _limits(robot, 0.05), solver=solver, dt=DT).step(q)
    assert res.active
    _kkt_check(robot, q, target, res, vmax)


# -- failures ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("solver", SOLVERS)
def test_contradictory_hard_tasks_are_named(solver: str) -> None:
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    p0 = benchmark.object_point(robot, q)
    obj = ObjectFrame(robot)
    up = ObjectPointTask(obj, name="up", priority="hard")
    up.set_target(p0 + np.array([0.0, 0.0, 0.005]))
    down = ObjectPointTask(obj, name="down", priority="hard")
    down.set_target(p0 - np.array([0.0, 0.0, 0.005]))
    ctrl = Controller(robot, [up, down], solver=solver, dt=DT)
    with pytest.raises(InfeasibleError) as info:
        ctrl.step(q)
    conflicts = info.value.conflicts
    assert any(c.startswith("task up") for c in conflicts), conflicts
    assert any(c.startswith("task down") for c in conflicts), conflicts
    assert not any(c.startswith("loop_closure") for c in conflicts), conflicts
    # the residual each would keep: the relaxed motion splits the 1 cm, 0.5 cm/dt = 0.5 m/s each
    residuals = [float(c.split("residual ")[1].rstrip(")")) for c in conflicts if "residual" in c]
    np.testing.assert_allclose(residuals, [0.5, 0.5], rtol=1e-3)
    assert "up" in str(info.value) and "down" in str(info.value)


def test_backend_failure_status_reaches_solver_error() -> None:
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(benchmark.object_point(robot, q) + 0.001)
    ctrl = Controller(robot, [task], solver="osqp", dt=DT)
    ctrl.step(q)  # lays the QP out
    assert ctrl.backend is not None
    ctrl.backend.options["max_iter"] = 1  # type: ignore[attr-defined]
    with pytest.raises(SolverError) as info:
        ctrl.step(q)
    assert info.value.solver == "osqp"
    assert info.value.status == "osqp: maximum iterations reached"
    assert "maximum iterations reached" in str(info.value)


def _failing(status: str) -> Callable[..., Solution]:
    def solve(*args: object) -> Solution:
        return Solution(None, False, status, 7, 1e-6)

    return solve


def test_failing_backend_on_feasible_qp_raises_solver_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A backend that fails on a QP whose hard rows all hold: SolverError with its status."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(benchmark.object_point(robot, q) + 0.001)
    # the Python step: its backend is the one made to fail
    ctrl = Controller(robot, [task], solver="daqp-direct", dt=DT, implementation="python")
    ctrl.step(q)
    assert ctrl.backend is not None
    monkeypatch.setattr(ctrl.backend, "solve", _failing("cycling"))
    with pytest.raises(SolverError) as info:
        ctrl.step(q)
    assert info.value.solver == "daqp-direct"
    assert info.value.status == "cycling"


def test_failing_backend_under_a_strong_pull_raises_solver_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(benchmark.object_point(robot, q) + np.array([0.0, 0.03, 0.03]))
    ctrl = Controller(robot, [task], _limits(robot, 0.05), solver="daqp-direct", dt=DT,
                      implementation="python")  # fmt: skip
    ctrl.step(q)
    assert ctrl.backend is not None
    assert np.abs(ctrl.qp.b).max() <= 1e-12  # q̇ = 0 satisfies the closure and the bounds
    monkeypatch.setattr(ctrl.backend, "solve", _failing("cycling"))
    with pytest.raises(SolverError) as info:
        ctrl.step(q)
    assert info.value.status == "cycling"


# -- the persistent daqp model reads the QP in place ----------------------------------------------
def _fresh_daqp(qp: QP) -> tuple[np.ndarray, int]:
    """daqp's one-shot solve (a new workspace) on copies of the QP's arrays."""
    import daqp

    sense = np.zeros(qp.n + qp.n_in + qp.n_eq, dtype=np.intc)
    sense[qp.n + qp.n_in :] = 5
    x, _, flag, _ = daqp.solve(
        qp.H.copy(), qp.f.copy(), qp.rows.copy(), qp.upper.copy(), qp.lower.copy(), sense
    )
    return np.asarray(x), int(flag)


def test_daqp_direct_sees_every_in_place_change() -> None:
    """One DaqpDirect on one QP whose H, f, rows and bounds are rewritten in place between solves
    (random strictly convex problems, some with active bounds, one infeasible): each solution is the
    one-shot solve's, and the failure is reported and followed by a correct solve."""
    rng = np.random.default_rng(3)
    qp = QP(6, 2, 1)
    backend = DaqpDirect(qp)
    for trial in range(40):
        M = rng.standard_normal((6, 6))
        qp.H[:] = M @ M.T + 0.1 * np.eye(6)
        qp.f[:] = rng.standard_normal(6)
        qp.rows[:] = rng.standard_normal((3, 6))
        qp.lb[:], qp.ub[:] = -rng.uniform(0.05, 1.0, 6), rng.uniform(0.05, 1.0, 6)
        qp.l[:], qp.u[:] = -1.0, 1.0
        qp.b[:] = 0.1 * rng.standard_normal(2)
        if trial == 17:  # an infeasible box: lb > ub on one joint
            qp.lb[2], qp.ub[2] = 0.5, -0.5
        sol = backend.solve(qp)
        x_ref, flag = _fresh_daqp(qp)
        if trial == 17:
            assert flag < 0 and not sol.found and sol.x is None and sol.status == "infeasible"
            continue
        assert flag == 1 and sol.found and sol.status == "solved"
        assert sol.x is not None
        np.testing.assert_allclose(sol.x, x_ref, atol=1e-9)
        assert np.all(sol.x >= qp.lb - 1e-9) and np.all(sol.x <= qp.ub + 1e-9)
        np.testing.assert_allclose(qp.A @ sol.x, qp.b, atol=1e-9)


def test_daqp_direct_matches_one_shot_solves_along_the_benchmark() -> None:
    """Along 300 steps of the benchmark task (moves, holds, warm-started active sets), each step's
    q̇ is the one-shot daqp solution of that step's QP (rebuilt from the result's saved arrays)."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    ctrl = Controller(robot, [task], solver="daqp-direct", dt=DT)
    traj = benchmark.reference(benchmark.object_point(robot, q), 300)
    p, v = np.empty(3), np.empty(3)
    for k in range(300):
        traj.sample((k + 1) * DT, p, v)
        task.set_target(p)
        res = ctrl.step(q)
        qp = QP(ctrl.qp.n, ctrl.qp.n_eq, ctrl.qp.n_in)
        for name in ("H", "f", "rows", "upper", "lower"):
            getattr(qp, name)[:] = res._record.qp.view(name, res._arena)
        x_ref, flag = _fresh_daqp(qp)
        assert flag == 1
        np.testing.assert_allclose(res.qdot, np.clip(x_ref, qp.lb, qp.ub), atol=1e-9)
        q = res.q


# -- Levenberg-Marquardt damping and the closure's corrections of fast steps ------------------------
def test_lm_damping_adds_mu_identity_to_the_hessian() -> None:
    """H = w J_tskᵀ J_tsk (translation rows) + (λ + μ + μ_s) I with μ = lm_damping · w ‖e‖² and
    μ_s = sr_damping · w ‖e‖, from pinocchio's Jacobians here; f = −w J_tskᵀ (gain/dt) e (no LM term)."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    weight, lm, gain = 3.0, 0.7, 0.5
    task = ObjectPointTask(ObjectFrame(robot), gain=gain, weight=weight, lm_damping=lm)
    target = benchmark.object_point(robot, q) + np.array([0.05, -0.02, 0.01])
    task.set_target(target)
    ctrl = Controller(robot, [task], solver="daqp-direct", dt=DT)
    res = ctrl.step(q)
    kin = Kinematics(robot, q)
    J, e = kin.J_tsk[:3], target - kin.point
    mu = lm * weight * float(e @ e)
    mu_s = SR_DAMPING * weight * float(np.linalg.norm(e))  # the singularity-robust term
    H = weight * J.T @ J + (DAMPING + mu + mu_s) * np.eye(robot.nq)
    np.testing.assert_allclose(res._view("H"), H, rtol=0, atol=1e-10)
    np.testing.assert_allclose(res._view("f"), -weight * J.T @ (gain / DT * e), atol=1e-10)
    plain = Controller(robot, [task.configure(lm_damping=0.0)], solver="daqp-direct", dt=DT)
    np.testing.assert_allclose(
        plain.step(q)._view("H"), H - mu * np.eye(robot.nq), rtol=0, atol=1e-10
    )


@pytest.mark.parametrize("value", [-1.0, np.nan, np.inf])
def test_bad_lm_damping_names_the_field(value: float) -> None:
    robot = benchmark.robot()
    with pytest.raises(ValueError, match=r"object_point\.lm_damping: expected a finite number in"):
        ObjectPointTask(ObjectFrame(robot), lm_damping=value)
    task = ObjectPointTask(ObjectFrame(robot))
    with pytest.raises(ValueError, match=r"object_point\.lm_damping"):
        task.configure(lm_damping=value)
    assert task.lm_damping == 0.0


def _far_step(
    max_corrections: int, solver: str = "daqp-direct"
) -> tuple[StepResult, Robot, np.ndarray]:
    """Six steps from rest towards a target 0.2 m away (weight 1000): q̇ hits its velocity bounds."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot), weight=1e3)
    task.set_target(benchmark.object_point(robot, q) + np.array([0.2, 0.0, 0.0]))
    closure = LoopClosure(robot, max_corrections=max_corrections)
    constraints = [closure, JointPositionLimits(robot), VelocityLimits(robot)]
    ctrl = Controller(robot, [task], constraints, solver=solver, dt=DT)
    for _ in range(6):  # speed up: the fast steps come a few steps in
        res = ctrl.step(q)
        q = res.q
    return res, robot, q


def test_fast_steps_are_corrected_until_the_closure_holds() -> None:
    """At 0.1 rad and more a step, the first solve leaves a closure error of ~1e-4 m at the next
    configuration (by pinocchio here); the corrections bring it under the tolerance (1e-8) with
    every bound kept."""
    fast, robot, q_fast = _far_step(3)
    _, _, q_slow = _far_step(0)
    assert np.linalg.norm(fast.qdot) * DT > 0.05
    e_fast, e_slow = Kinematics(robot, q_fast).e_c, Kinematics(robot, q_slow).e_c
    assert np.abs(e_slow).max() > 1e-5
    assert np.abs(e_fast).max() <= 1e-8
    assert fast.violation == 0.0 and fast.limit_margin >= 0.0
    vmax = robot.velocity_limit
    assert np.all(np.abs(fast.qdot) <= vmax + 1e-12)


@pytest.mark.parametrize("solver", SOLVERS)
def test_every_backend_projects_fast_steps(solver: str) -> None:
    """The projection's QPs go to the controller's own backend: each closes the loop to 1e-8."""
    res, robot, q = _far_step(3, solver)
    assert np.linalg.norm(res.qdot) * DT > 0.05
    assert np.abs(Kinematics(robot, q).e_c).max() <= 1e-8
    assert res.violation == 0.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"max_corrections": -1},
            r"loop_closure\.max_corrections: expected an integer in \[0, 100\]",
        ),
        (
            {"max_corrections": 1.5},
            r"loop_closure\.max_corrections: expected an integer in \[0, 100\]",
        ),
        (
            {"max_corrections": True},
            r"loop_closure\.max_corrections: expected an integer in \[0, 100\]",
        ),
        ({"check_step": 0.0}, r"loop_closure\.check_step: expected a finite number > 0"),
        ({"tolerance": np.nan}, r"loop_closure\.tolerance: expected a finite number > 0"),
    ],
)
def test_bad_closure_correction_settings(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        LoopClosure(benchmark.robot(), **kwargs)  # type: ignore[arg-type]


def test_polish_recovers_the_exact_solution_on_its_active_set() -> None:
    """Random strictly convex QPs with bounds, rows of C and equalities, several constraints active:
    from daqp's solution moved by 1e-9 (a solver's rounding), polish returns the solution to 1e-12
    (the KKT system on the active set, solved exactly), identically on a second call."""
    import daqp

    rng = np.random.default_rng(11)
    active_seen = 0
    for _ in range(30):
        qp = QP(7, 2, 3)
        M = rng.standard_normal((7, 7))
        qp.H[:] = M @ M.T + 0.5 * np.eye(7)
        qp.f[:] = 3.0 * rng.standard_normal(7)
        qp.rows[:] = rng.standard_normal((5, 7))
        qp.lb[:], qp.ub[:] = -rng.uniform(0.1, 0.5, 7), rng.uniform(0.1, 0.5, 7)
        qp.l[:], qp.u[:] = -0.3, 0.3
        qp.l[1] = -np.inf  # a one-sided row
        qp.b[:] = 0.05 * rng.standard_normal(2)
        qp.sync()
        sense = np.zeros(7 + 3 + 2, dtype=np.intc)
        sense[10:] = 5
        x, _, flag, _ = daqp.solve(qp.H, qp.f, qp.rows, qp.upper, qp.lower, sense)
        assert flag == 1
        x = np.asarray(x)
        cx = qp.C @ x
        active_seen += int(((x <= qp.lb + 1e-9) | (x >= qp.ub - 1e-9)).sum())
        active_seen += int(((cx <= qp.l + 1e-9) | (cx >= qp.u - 1e-9)).sum())
        noisy = x + 1e-9 * rng.standard_normal(7)
        out = polish(qp, noisy)
        np.testing.assert_allclose(out, x, rtol=0, atol=1e-12)
        assert np.array_equal(out, polish(qp, noisy))
    assert active_seen >= 30  # the cases exercise active bounds and rows


def test_polish_keeps_x_when_its_active_set_is_not_the_solution() -> None:
    """x far from any bound but not optimal: the free KKT solution lies 1e-3 away, so x is kept."""
    qp = QP(3, 0, 0)
    qp.H[:] = np.eye(3)
    qp.f[:] = -1.0
    qp.lb[:], qp.ub[:] = -10.0, 10.0
    x = np.array([0.5, 0.5, 0.5])
    assert polish(qp, x) is x
    np.testing.assert_allclose(polish(qp, np.full(3, 1.0 + 1e-6)), np.ones(3), atol=1e-15)


def _load_bench(name: str) -> ModuleType:
    path = Path(__file__).resolve().parents[1] / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"qpctrl_bench_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_null_space_elimination_gives_the_same_qdot() -> None:
    """PlaCo's formulation (the closure eliminated through a null-space basis of J_c, the bounds as
    rows of the reduced QP; bench/bench_nullspace.py) against qpctrl's QP with the closure as
    equalities: the same q̇ along the benchmark and on a step with active velocity bounds."""
    bench = _load_bench("bench_nullspace")
    qps = bench.sampled_qps(120, every=10)
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(benchmark.object_point(robot, q) + np.array([0.0, 0.03, 0.03]))
    ctrl = Controller(robot, [task], _limits(robot, 0.05), solver="daqp-direct", dt=DT)
    res = ctrl.step(q)
    assert res.active  # bounds hold the step back
    qps.append(ctrl.qp)
    for qp in qps:
        full, reduced = bench.with_equalities(qp), bench.eliminated(qp)
        assert np.abs(full - reduced).max() <= 1e-9
    np.testing.assert_allclose(bench.with_equalities(ctrl.qp), res.qdot, atol=1e-9)


def test_projection_of_a_fast_step_keeps_the_hard_task_rows() -> None:
    """A hard task asking 1 cm each way in one step (0.16 rad of joint motion): the step's end is
    projected onto the closure (its error at the new q ≤ 1e-8 by pinocchio here) while the task's
    rows still hold, J_tsk q̇ = gain e / dt (the projection moved along J δ = 0); without the
    projection the loop opens by more than 1e-5."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    results = {}
    for corrections in (3, 0):
        task = ObjectPointTask(ObjectFrame(robot), priority="hard")
        task.set_target(benchmark.object_point(robot, q) + np.array([0.0, 0.01, 0.01]))
        closure = LoopClosure(robot, max_corrections=corrections)
        constraints = [closure, JointPositionLimits(robot), VelocityLimits(robot)]
        results[corrections] = Controller(robot, [task], constraints, dt=DT).step(q)
    res = results[3]
    assert np.linalg.norm(res.qdot) * DT > 0.1
    kin = Kinematics(robot, q)
    v = (benchmark.object_point(robot, q) + np.array([0.0, 0.01, 0.01]) - kin.point) / DT
    np.testing.assert_allclose(kin.J_tsk[:3] @ res.qdot, v, atol=1e-8)
    assert np.abs(Kinematics(robot, res.q).e_c).max() <= 1e-8
    assert np.abs(Kinematics(robot, results[0].q).e_c).max() > 1e-5
    assert res.violation == 0.0


def test_fast_moves_keep_the_loop_closed() -> None:
    """bench/bench_closure.py's 3 cm move in 0.07 s (0.8 m/s peak, 0.14 rad steps, an abrupt stop):
    by pinocchio at every step, the default closure handling keeps the grippers within 1e-7 m of
    each other, the drift compensation alone within 1e-4 m only, the plain correction 2e-4 m."""
    bench = _load_bench("bench_closure")
    default, step = bench.run(0.07, DT, bench.VARIANTS["drift + projection"])
    drift, _ = bench.run(0.07, DT, bench.VARIANTS["drift"])
    plain, _ = bench.run(0.07, DT, bench.VARIANTS["plain"])
    assert step > 0.1
    assert default <= 1e-7
    assert 1e-5 < drift < plain


# -- the rescue of proxqp's and osqp's failures on the robustness sweep's QPs ---------------------
FAILING_QPS = Path(__file__).with_name("data") / "robustness_failing_qps.npz"
#: the failures of the 25-seed slice (the others: the whole sweep's)
SLICE = {"passive_grasp_6dof.osqp.10", "passive_grasp_6dof.osqp.16", "point_on_plane.proxqp-dense.17",
         "point_on_plane.proxqp.7", "point_to_point.proxqp-dense.12", "point_to_point.proxqp.10"}  # fmt: skip


def _failing_qps() -> list[tuple[str, str, dict[str, np.ndarray]]]:
    """The QPs (box bounds and equalities, after softening, f up to 1.4e3) of the robustness sweep's
    failing runs, captured at their failing steps (``scenarios/sweeps/robustness.toml``: the six
    of its 25-seed slice, and five more of the whole sweep's point to point)."""
    data = np.load(FAILING_QPS)
    tags = sorted({key.split("|")[0] for key in data.files})
    return [
        (tag, tag.split(".")[1], {f: data[f"{tag}|{f}"] for f in ("H", "f", "A", "b", "lb", "ub")})
        for tag in tags
    ]


def _qp_of(arrays: dict[str, np.ndarray]) -> QP:
    n, n_eq = arrays["H"].shape[0], arrays["A"].shape[0]
    qp = QP(n, n_eq, 0)
    qp.H[:] = arrays["H"]
    qp.f[:] = arrays["f"]
    qp.A[:] = arrays["A"]
    qp.b[:] = arrays["b"]
    qp.lb[:] = arrays["lb"]
    qp.ub[:] = arrays["ub"]
    qp.sync()
    return qp


@pytest.mark.parametrize(
    ("tag", "solver", "arrays"), _failing_qps(), ids=lambda v: v if isinstance(v, str) else ""
)
def test_rescue_solves_the_sweeps_failing_qps(
    tag: str, solver: str, arrays: dict[str, np.ndarray], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The backend solves these feasible, well-conditioned QPs on which its registry settings alone
    failed in the sweep (the rescue: cold, the cost divided by its largest entry; for proxqp then
    its own box constraints at 1e-9 and 1e-7, polished) and returns the minimiser that quadprog and
    a KKT solve on quadprog's active bounds give."""
    import qpsolvers

    from qpctrl.control.solvers import REGISTRY, ProxqpDense, QpsolversBackend, make_backend

    entry = REGISTRY[solver]
    assert entry.rescue is not None or entry.box_rescue
    problem = qpsolvers.Problem(P=arrays["H"], q=arrays["f"], A=arrays["A"], b=arrays["b"],
                                lb=arrays["lb"], ub=arrays["ub"])  # fmt: skip
    reference = qpsolvers.solve_problem(problem, "quadprog")
    assert reference.found and reference.x is not None
    x_ref = reference.x
    # an independent check of optimality: KKT on the active bounds at quadprog's answer
    active = np.isclose(x_ref, arrays["lb"], atol=1e-12) | np.isclose(
        x_ref, arrays["ub"], atol=1e-12
    )
    free = ~active
    H, f, A, b = arrays["H"], arrays["f"], arrays["A"], arrays["b"]
    x_kkt = x_ref.copy()
    Hf = H[np.ix_(free, free)]
    rhs_f = -f[free] - H[np.ix_(free, active)] @ x_ref[active]
    rhs_b = b - A[:, active] @ x_ref[active]
    K = np.block([[Hf, A[:, free].T], [A[:, free], np.zeros((A.shape[0], A.shape[0]))]])
    x_kkt[free] = np.linalg.solve(K, np.concatenate((rhs_f, rhs_b)))[: int(free.sum())]
    assert np.abs(x_kkt - x_ref).max() <= 1e-10

    qp = _qp_of(arrays)
    plain = make_backend(solver, qp)  # without the rescue: the sweep's failure
    if isinstance(plain, QpsolversBackend):
        plain.entry = dataclasses.replace(plain.entry, rescue=None, box_rescue=False)
    else:
        assert isinstance(plain, ProxqpDense)
        plain._rescue = None
    assert not plain.solve(qp).found
    backend = make_backend(solver, qp)
    assert backend is not None
    sol = backend.solve(qp)
    assert sol.found, sol.status
    assert sol.x is not None
    # where joints at their limits leave fewer free velocities than closure rows, the polish cannot
    # apply and the answer is the backend's at its rescue tolerance (the slice's two point to point
    # QPs at 1e-9 on the cost of unit size: 5e-9; the whole sweep's, solved only at 1e-7: 1e-6, as
    # daqp's own primal tolerance); the controller then clips q̇ to the bounds
    tol = 5e-9 if tag in SLICE else 1e-6
    assert np.abs(sol.x - x_ref).max() <= tol
    assert np.abs(A @ sol.x - b).max() <= tol
    assert np.all(sol.x >= arrays["lb"] - tol) and np.all(sol.x <= arrays["ub"] + tol)


# -- proxsuite's iteration caps: infeasible QPs fail fast, the answers stay --------------------------
def _box_qp(total: float) -> QP:
    """x ∈ [-0.1, 0.1]^10 with Σx = total among six equality rows, the other five random, all
    through one point inside the box (feasible)."""
    rng = np.random.default_rng(3)
    n = 10
    qp = QP(n, 6, 0)
    qp.H[:] = np.eye(n) + 0.1 * np.ones((n, n))
    qp.f[:] = rng.normal(size=n)
    qp.A[0] = 1.0
    qp.A[1:] = rng.normal(size=(5, n))
    inside = rng.uniform(-0.05, 0.05, size=n)
    inside += (total - inside.sum()) / n
    assert np.abs(inside).max() < 0.1
    qp.b[:] = qp.A @ inside
    qp.lb[:] = -0.1
    qp.ub[:] = 0.1
    qp.sync()
    return qp


INFEASIBLE_QP = Path(__file__).with_name("data") / "robustness_infeasible_qp.npz"


def test_proxsuite_caps_end_infeasible_attempts() -> None:
    """A softened step's hard attempt in the sweep's passive grasp (the target out of reach: twelve
    equalities in twelve velocities, their one solution outside the bounds; HiGHS finds no feasible
    point and the bounds leave an l1 residual of 0.118): proxqp-dense and the rescue stop at their
    outer-iteration caps and say not found, where uncapped proxsuite spends more than 500 outer
    iterations to say it (at the 1e-12 infeasibility tolerance); on a QP made feasible they find
    quadprog's minimiser."""
    import proxsuite
    import qpsolvers
    from scipy.optimize import linprog

    from qpctrl.control.solvers import ProxqpDense, ProxqpRescue

    data = np.load(INFEASIBLE_QP)
    n, m = data["f"].size, data["b"].size
    qp = QP(n, m, 0)
    for name in ("H", "f", "A", "b", "lb", "ub"):
        getattr(qp, name)[:] = data[name]
    qp.sync()
    bounds = list(zip(qp.lb, qp.ub, strict=True))
    phase_one = linprog(np.zeros(n), A_eq=qp.A, b_eq=qp.b, bounds=bounds, method="highs")
    assert phase_one.status == 2  # infeasible
    residual = linprog(np.r_[np.zeros(n), np.ones(2 * m)], A_eq=np.hstack([qp.A, np.eye(m), -np.eye(m)]),
                       b_eq=qp.b, bounds=bounds + [(0.0, None)] * (2 * m), method="highs")  # fmt: skip
    assert residual.status == 0 and residual.fun > 0.1

    dense = ProxqpDense(qp)
    sol = dense.solve(qp)
    assert not sol.found and sol.x is None
    assert dense.solver.results.info.iter_ext <= ProxqpDense.MAX_ITER
    rescue = ProxqpRescue(qp)
    x, _ = rescue.solve(qp)
    assert x is None
    assert rescue.solver.results.info.iter_ext <= ProxqpRescue.MAX_ITER
    # the caps are what stopped them: uncapped, proxsuite goes on well past them
    uncapped = proxsuite.proxqp.dense.QP(n, m, 0, True)
    uncapped.settings.eps_abs, uncapped.settings.eps_rel = 1e-10, 0.0
    uncapped.settings.eps_primal_inf = uncapped.settings.eps_dual_inf = 1e-12
    uncapped.settings.verbose = False
    uncapped.init(qp.H, qp.f, qp.A, qp.b, None, None, None, qp.lb, qp.ub)
    uncapped.solve()
    assert uncapped.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
    assert uncapped.results.info.iter_ext > 500

    feasible = _box_qp(0.3)
    ref = qpsolvers.solve_qp(feasible.H, feasible.f, A=feasible.A, b=feasible.b, lb=feasible.lb,
                             ub=feasible.ub, solver="quadprog")  # fmt: skip
    assert ref is not None
    dense_sol = ProxqpDense(feasible).solve(feasible)
    assert dense_sol.found and dense_sol.x is not None
    assert np.abs(dense_sol.x - ref).max() <= 1e-9
    x_rescued, _ = ProxqpRescue(feasible).solve(feasible)
    assert x_rescued is not None
    assert np.abs(x_rescued - ref).max() <= 1e-9


#: rows of the robustness sweep's table of 2026-12-17 (docs/data/robustness_2026-12-17.csv.gz: the
#: hard formulation, the harness before issue 33's), made before the caps
SWEEP_ROWS = {
    "passive_grasp_6dof|proxqp|unreachable|3|{}": (0.5216984661675267, 8.656337822135584e-08),
    "point_on_plane|proxqp-dense|unreachable|1|{}": (0.1298628121031108, None),
}


@pytest.mark.parametrize("row_id", sorted(SWEEP_ROWS))
def test_capped_proxsuite_reproduces_the_sweeps_rows(row_id: str) -> None:
    """A run of the robustness sweep made before the iteration caps (its row in the committed
    table) gives the same figures with them: the capped attempts are ones that failed anyway.
    (The table predates the adaptive damping too, which ends such runs closer to the target: the
    rerun turns it off, as the table's controller had none.)"""
    import csv
    import gzip

    from qpctrl.scenarios import sweep

    table = Path(__file__).parents[1] / "docs" / "data" / "robustness_2026-12-17.csv.gz"
    with gzip.open(table, "rt", newline="") as stream:
        stored = next(r for r in csv.DictReader(stream) if r["id"] == row_id)
    error, closure = SWEEP_ROWS[row_id]
    assert float(stored["final_task_error"]) == error
    scenario, solver, kind, seed, _ = row_id.split("|")
    off = (("controller.adaptive_damping", False),)
    row = sweep.run_case(sweep.Case(scenario, solver, kind, int(seed), parameters=off))
    assert row["status"] == stored["status"] == "ok"
    assert row["steps"] == int(stored["steps"])
    for key in ("final_task_error", "max_closure_position_m", "max_closure_rotation_rad",
                "min_limit_margin_rad", "max_violation"):  # fmt: skip
        assert abs(row[key] - float(stored[key])) <= 1e-9 * max(1.0, abs(float(stored[key]))), key
    if closure is not None:
        assert abs(row["max_closure_position_m"] - closure) <= 1e-12
