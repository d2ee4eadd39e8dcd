"""One priority mechanism for tasks and constraints, PlaCo's ``dump_status``, one solver registry.

The soft terms are checked against the optimum of the same objective written out here and solved
in closed form from the KKT system (numpy): a soft loop closure is the cost w‖J_c q̇ − r‖², a soft
half-space the hinge w·max(0, l − c q̇)² (on its active branch a quadratic), with Jacobians from
pinocchio directly.
"""

from __future__ import annotations

import io
import itertools
import warnings

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.constraints import JointPositionLimits, LinkHalfSpace, LoopClosure, VelocityLimits
from qpctrl.control import (
    REGISTRY,
    Controller,
    available_solvers,
    check_solver,
    compiled,
    solver_entry,
)
from qpctrl.errors import InfeasibleError
from qpctrl.kinematics import LinkPoint, ObjectFrame
from qpctrl.models import Robot, load
from qpctrl.priority import Prioritised
from qpctrl.scenarios.cli import main
from qpctrl.tasks import JointLimitCriterion, ObjectPointTask, PostureTask

DT = 0.01
LAMBDA = 1e-6
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
QP_SOLVERS = available_solvers(reference=False)


@pytest.fixture(scope="module")
def nao() -> Robot:
    return load("nao_t14")


def _jacobians(robot: Robot, q: np.ndarray) -> dict[str, np.ndarray]:
    """J_c, the closure error, the object point's J and position, the forearm point's: pinocchio."""
    model, data = robot.model, robot.model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    a, b = (model.getFrameId(f) for f in robot.loop_frames)
    oa, ob = (model.getFrameId(f) for f in ("object_a", "object_b"))
    fa = model.getFrameId("RForeArm")
    return {
        "J_c": pin.getFrameJacobian(model, data, a, LWA)
        - pin.getFrameJacobian(model, data, b, LWA),
        "e_c": np.concatenate(
            (
                data.oMf[a].translation - data.oMf[b].translation,
                pin.log3(data.oMf[a].rotation @ data.oMf[b].rotation.T),
            )
        ),
        "J_obj": 0.5
        * (
            pin.getFrameJacobian(model, data, oa, LWA)[:3]
            + pin.getFrameJacobian(model, data, ob, LWA)[:3]
        ),
        "p_obj": 0.5 * (data.oMf[oa].translation + data.oMf[ob].translation),
        "J_arm": pin.getFrameJacobian(model, data, fa, LWA)[:3],
        "p_arm": data.oMf[fa].translation.copy(),
    }


def _kkt(H: np.ndarray, g: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """argmin ½ xᵀHx − gᵀx subject to A x = b, from the KKT system."""
    n, m = H.shape[0], A.shape[0]
    K = np.block([[H, A.T], [A, np.zeros((m, m))]])
    return np.asarray(np.linalg.solve(K, np.concatenate((g, b)))[:n])


def _closure(robot: Robot, **kw: object) -> LoopClosure:
    return LoopClosure(robot, drift_compensation=False, max_corrections=0, **kw)  # type: ignore[arg-type]


# -- the loop closure as a soft term ----------------------------------------------------------------
#: backends that solve the QP exactly (active sets, or polished on theirs); the interior-point and
#: ADMM ones stop at their tolerances, which on this ill-conditioned cost (the closed chain's free
#: direction damped by λ = 1e-6 only: cond H ≈ 2e8) leaves q̇ 1e-4 off along that direction
EXACT = {"daqp-direct", "proxqp-dense", "proxqp", "daqp", "quadprog"}


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_a_soft_closure_is_its_weighted_cost(nao: Robot, solver: str) -> None:
    rng = np.random.default_rng(4)
    q = nao.q_grasp + rng.normal(0.0, 2e-3, nao.nq)  # the loop 2 mrad ajar: an error to correct
    k = _jacobians(nao, q)
    target = k["p_obj"] + np.array([0.0, 0.002, 0.001])
    w = 50.0
    task = ObjectPointTask(ObjectFrame(nao))
    task.set_target(target)
    closure = _closure(nao, priority="soft", weight=w)
    ctrl = Controller(nao, [task], [closure, JointPositionLimits(nao), VelocityLimits(nao)],
                      solver=solver, dt=DT, damping=LAMBDA)  # fmt: skip
    res = ctrl.step(q)
    assert res.active == [] and ctrl.qp.n_eq == 0  # no equality left: the closure is in the cost
    v, r = (target - k["p_obj"]) / DT, -k["e_c"] / DT
    mu_s = task.sr_damping * float(np.linalg.norm(target - k["p_obj"]))  # singularity-robust μ_s
    H = k["J_obj"].T @ k["J_obj"] + w * k["J_c"].T @ k["J_c"] + (LAMBDA + mu_s) * np.eye(nao.nq)
    g = k["J_obj"].T @ v + w * k["J_c"].T @ r
    expected = np.linalg.solve(H, g)

    def cost(x: np.ndarray) -> float:
        return float(0.5 * x @ H @ x - g @ x)

    assert cost(res.qdot) - cost(expected) <= 1e-10 * abs(cost(expected))  # the same optimum
    assert np.abs(k["J_obj"] @ (res.qdot - expected)).max() <= 1e-7  # the object's velocity
    assert np.abs(k["J_c"] @ (res.qdot - expected)).max() <= 1e-9  # the relative one
    if solver in EXACT:
        assert np.abs(res.qdot - expected).max() <= 1e-7
    closure.configure(priority="hard")
    hard = ctrl.step(q)
    assert ctrl.qp.n_eq == 6 and np.abs(k["J_c"] @ hard.qdot - r).max() <= 1e-8
    H = k["J_obj"].T @ k["J_obj"] + (LAMBDA + mu_s) * np.eye(nao.nq)
    expected = _kkt(H, k["J_obj"].T @ v, k["J_c"], r)
    assert np.abs(k["J_obj"] @ (hard.qdot - expected)).max() <= 1e-7
    if solver in EXACT:
        assert np.abs(hard.qdot - expected).max() <= 1e-7


def test_heavier_closure_weights_approach_the_hard_closure(nao: Robot) -> None:
    rng = np.random.default_rng(4)
    q = nao.q_grasp + rng.normal(0.0, 2e-3, nao.nq)
    k = _jacobians(nao, q)
    r = -k["e_c"] / DT
    task = ObjectPointTask(ObjectFrame(nao))
    task.set_target(k["p_obj"] + np.array([0.0, 0.002, 0.001]))
    closure = _closure(nao, priority="soft")
    ctrl = Controller(nao, [task], [closure, JointPositionLimits(nao), VelocityLimits(nao)])
    residuals = []
    for weight in (1.0, 1e2, 1e4, 1e6):
        closure.configure(weight=weight)
        residuals.append(float(np.abs(k["J_c"] @ ctrl.step(q).qdot - r).max()))
    assert all(b < a / 10 for a, b in itertools.pairwise(residuals)), residuals


# -- a soft inequality: a slack variable -------------------------------------------------------------
@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_a_soft_half_space_is_its_hinge_cost(nao: Robot, solver: str) -> None:
    """The forearm point starts 2 mm inside the forbidden side; a hard half-space pushes it out in one
    step, a soft one (weight w) trades it against holding the object still: the hinge's active
    branch, w (l − c q̇)², solved here with the hard closure by the KKT system."""
    q = nao.q_grasp
    k = _jacobians(nao, q)
    n = np.array([0.0, 0.0, 1.0])
    d = float(n @ k["p_arm"]) + 0.002
    c, lower = n @ k["J_arm"], 0.002 / DT
    r = -k["e_c"] / DT
    tol = 1e-6 if solver in EXACT else 1e-4  # relative; iterative backends stop at their tolerance
    for w, priority in ((30.0, "soft"), (3e3, "soft"), (0.0, "hard")):
        task = ObjectPointTask(ObjectFrame(nao))
        task.set_target(k["p_obj"])  # hold still
        wall = LinkHalfSpace(LinkPoint(nao, "RForeArm"), n, d, priority=priority,  # type: ignore[arg-type]
                             weight=max(w, 1.0))  # fmt: skip
        cons = [_closure(nao), JointPositionLimits(nao), VelocityLimits(nao), wall]
        ctrl = Controller(nao, [task], cons, solver=solver, dt=DT, damping=LAMBDA)
        res = ctrl.step(q)
        assert [a for a in res.active if not a.endswith("_half_space")] == []
        H = k["J_obj"].T @ k["J_obj"] + LAMBDA * np.eye(nao.nq)
        g = np.zeros(nao.nq)
        if priority == "soft":
            assert ctrl.qp.n == nao.nq + 1 and res.qdot.shape == (nao.nq,)  # one slack variable
            expected = _kkt(H + w * np.outer(c, c), g + w * c * lower, k["J_c"], r)
            assert c @ expected < lower  # the hinge's active branch: the point stays in a little
            assert abs(c @ res.qdot - c @ expected) <= tol * lower
            assert np.abs(res.qdot - expected).max() <= 10 * tol * max(1.0, np.abs(expected).max())
        else:
            assert ctrl.qp.n == nao.nq
            assert c @ res.qdot >= lower - 1e-7  # out of the forbidden side in one step
            expected = _kkt(H, g, np.vstack((k["J_c"], c)), np.concatenate((r, [lower])))
            assert np.abs(res.qdot - expected).max() <= 10 * tol * max(1.0, np.abs(expected).max())
        if priority == "soft" and w == 30.0:
            light = float(c @ res.qdot)
        elif priority == "soft":
            assert light < float(c @ res.qdot) <= lower * (1 + tol)  # heavier: pushes harder


def test_limits_are_always_hard(nao: Robot) -> None:
    for box in (JointPositionLimits(nao), VelocityLimits(nao)):
        with pytest.raises(ValueError, match=r"priority: expected 'hard'.*is always hard"):
            box.configure(priority="soft")
        assert box.hard
    with pytest.raises(ValueError, match=r"joint_limit_criterion\.priority: expected 'soft'"):
        JointLimitCriterion(nao).configure(priority="hard")
    with pytest.raises(ValueError, match=r"loop_closure\.priority: expected 'hard' or 'soft'"):
        LoopClosure(nao, priority="firm")  # type: ignore[arg-type]
    with pytest.raises(
        ValueError, match=r"loop_closure\.weight: expected a finite number in \[1e-06, 1e\+06\]"
    ):
        LoopClosure(nao, weight=np.array([1.0, 2.0]))


def test_a_priority_change_lays_the_qp_out_again(nao: Robot) -> None:
    task = ObjectPointTask(ObjectFrame(nao), priority="hard")
    ctrl = Controller(nao, [task])
    ctrl.step(nao.q_grasp)
    assert ctrl.qp.n_eq == 9
    before = Prioritised.revision
    task.configure(priority="soft")
    assert Prioritised.revision == before + 1
    ctrl.step(nao.q_grasp)
    assert ctrl.qp.n_eq == 6
    ctrl.closure.configure(priority="soft")  # type: ignore[union-attr]
    ctrl.step(nao.q_grasp)
    assert ctrl.qp.n_eq == 0


# -- dump_status -----------------------------------------------------------------------------------
def test_dump_status_names_terms_units_and_active_bounds(nao: Robot) -> None:
    obj = ObjectFrame(nao)
    point = ObjectPointTask(obj, priority="soft", weight=2.0)
    point.set_target(obj.initial.translation + np.array([0.0, 0.003, 0.0]))
    # LElbowRoll pulled towards 0.5 rad, past its upper limit (−2°): the closed chain follows until
    # LShoulderRoll stops on its lower limit
    posture = PostureTask(nao, np.array([0.5]), gain=0.2, weight=10.0, joints=["LElbowRoll"],
                          lm_damping=0.1)  # fmt: skip
    ctrl = Controller(nao, [point, posture, JointLimitCriterion(nao)])
    q = nao.q_grasp
    for _ in range(200):
        res = ctrl.step(q)
        q = res.q
    out = io.StringIO()
    text = ctrl.dump_status(out)
    assert out.getvalue() == text + "\n"
    lines = text.splitlines()
    assert (
        lines[0]
        == "qpctrl controller on 'nao_t14' (10 joints), solver daqp-direct, dt 0.01 s, damping 1e-06, "
        "trust region 0.25 rad a step"
    )
    ran = f"{res.implementation} step" + (
        f" ({ctrl.python_reason})" if res.implementation == "python" else ""
    )
    assert lines[1].startswith(
        f"last step: {res.status}, {res.iterations} iterations, {ran}; step "
    )
    assert "solver's own solve" in lines[1] and f"({res.limit_joint})" in lines[1]
    rows = {line.split()[0]: line for line in lines[3:] if not line.startswith("active")}
    e = res.task_error("object_point")
    assert f"{np.linalg.norm(e):.3g} m" in rows["object_point"] and " soft " in rows["object_point"]
    assert " 2 " in rows["object_point"]
    assert (
        "1/rad" in rows["joint_limit_criterion"]
        and "task (secondary)" in rows["joint_limit_criterion"]
    )
    closure = rows["loop_closure"]
    assert f"position {res.closure_position_error:.3g} m" in closure
    assert f"rotation {res.closure_rotation_error:.3g} rad" in closure and "m/s, rad/s" in closure
    assert " hard " in rows["joint_limits"] and "0 rad" in rows["joint_limits"]  # its residual
    active = next(line for line in lines if line.startswith("active bounds:"))
    assert "LShoulderRoll lower (position limit" in active and "rad/s" in active
    adaptive = next(line for line in lines if line.startswith("adaptive damping:"))
    assert f"μ ×{ctrl.nu:.3g}" in adaptive and ctrl.nu >= 1.0
    assert "LShoulderRoll lower" in res.active and res.limit_joint == "LShoulderRoll"
    assert res.limit_margin < 1e-9


# -- the solver registry ---------------------------------------------------------------------------
def test_one_registry_of_solver_names(capsys: pytest.CaptureFixture[str]) -> None:
    names = available_solvers()
    assert names[-1] == "reference" and names[:2] == ["daqp-direct", "proxqp-dense"]
    assert names == [n for n, e in REGISTRY.items() if e.installed]
    from qpctrl.ui.session import solvers as ui_solvers

    assert ui_solvers() == names[:-1]  # the UI's list: the QP backends (the reference is its ghost)
    assert main(["list"]) == 0
    listed = next(
        line for line in capsys.readouterr().out.splitlines() if line.startswith("solvers:")
    )
    assert listed == "solvers: " + ", ".join(names)  # the CLI's list
    robot = load("nao_t14")
    for name in names:  # every name steps
        res = Controller(robot, [ObjectPointTask(ObjectFrame(robot))], solver=name).step(
            robot.q_grasp
        )
        # daqp-direct: the compiled step (the extension built), every other one: the Python step
        expected = "compiled" if name == "daqp-direct" and compiled.available() else "python"
        assert res.solver == name and res.implementation == expected
    with pytest.raises(
        ValueError, match=r"solver: unknown solver 'daqp-dirct'; closest: 'daqp-direct'"
    ):
        Controller(robot, [], solver="daqp-dirct")
    with pytest.raises(ValueError, match=r"--solvers: unknown solver 'x'"):
        check_solver("x", "--solvers")
    assert solver_entry("reference").kind == "reference" and solver_entry("osqp").sparse


def test_the_diagnosis_fallbacks_print_nothing(
    nao: Robot, capsys: pytest.CaptureFixture[str]
) -> None:
    q = nao.q_grasp
    task = ObjectPointTask(ObjectFrame(nao), priority="hard")
    task.set_target(ObjectFrame(nao).initial.translation + np.array([0.0, 0.05, 0.0]))
    cons = [LoopClosure(nao), JointPositionLimits(nao), VelocityLimits(nao, scale=0.05)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning from a fallback backend fails the test
        with pytest.raises(InfeasibleError, match="task object_point"):
            Controller(nao, [task], cons, solver="daqp-direct").step(q)
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""
