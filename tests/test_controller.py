"""The QP controller (qpctrl/controller.py) on the benchmark task and around it.

Everything a step reports is recomputed here from pinocchio's forward kinematics at the step's
configurations: the closure (distance and angle between the two loop frames), the object point (the
midpoint of the grippers), the limits (q within [lower, upper], |q̇| ≤ the velocity limit), the
smallest singular values (numpy's SVD of Jacobians stacked here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pytest

import qpctrl.scenarios.benchmark as benchmark
from qpctrl.constraints import (
    Constraint,
    JointPositionLimits,
    LinkHalfSpace,
    LoopClosure,
    VelocityLimits,
)
from qpctrl.control import Controller, Solution, StepResult, available_solvers
from qpctrl.errors import InfeasibleError, SolverError
from qpctrl.models import Robot, load
from qpctrl.tasks import (
    JointLimitCriterion,
    LinkPoint,
    ObjectFrame,
    ObjectPointTask,
    ObjectPoseTask,
    PostureTask,
)
from qpctrl.tasks.trajectory import Segment, Trajectory, min_jerk

DT = benchmark.DT
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

pytestmark = [
    pytest.mark.filterwarnings("ignore::UserWarning"),
    pytest.mark.filterwarnings("ignore::PendingDeprecationWarning"),
]


# -- independent kinematics -----------------------------------------------------------------------
def _frames(robot: Robot, q: npt.ArrayLike, names: list[str]) -> list[pin.SE3]:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, np.asarray(q, dtype=float))
    return [data.oMf[robot.model.getFrameId(n)].copy() for n in names]


def closure_errors(robot: Robot, q: npt.ArrayLike) -> tuple[float, float]:
    """Distance (m) and angle (rad) between the two loop frames at q."""
    a, b = _frames(robot, q, list(robot.loop_frames))
    return (
        float(np.linalg.norm(a.translation - b.translation)),
        float(np.linalg.norm(pin.log3(a.rotation.T @ b.rotation))),
    )


def gripper_midpoint(robot: Robot, q: npt.ArrayLike) -> np.ndarray:
    a, b = _frames(robot, q, ["r_gripper", "l_gripper"])
    return np.asarray(0.5 * (a.translation + b.translation))


def limit_violation(robot: Robot, q: np.ndarray, qdot: np.ndarray) -> float:
    """How far q is outside [lower, upper] or |q̇| above the velocity limit (0 if inside)."""
    return float(
        max(
            0.0,
            np.max(robot.lower - q),
            np.max(q - robot.upper),
            np.max(np.abs(qdot) - robot.velocity_limit),
        )
    )


def _jacobians(robot: Robot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """⁰J of the two loop frames (LOCAL_WORLD_ALIGNED)."""
    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, q)
    pin.updateFramePlacements(robot.model, data)
    a, b = (robot.model.getFrameId(f) for f in robot.loop_frames)
    return (
        np.asarray(pin.getFrameJacobian(robot.model, data, a, LWA)),
        np.asarray(pin.getFrameJacobian(robot.model, data, b, LWA)),
    )


def object_point(robot: Robot, q: npt.ArrayLike) -> np.ndarray:
    """The object point (the grippers' midpoint at the grasp, fixed in each loop frame from then on)
    averaged over the two chains."""
    a0, b0 = _frames(robot, robot.q_grasp, list(robot.loop_frames))
    mid = gripper_midpoint(robot, robot.q_grasp)
    a, b = _frames(robot, q, list(robot.loop_frames))
    return np.asarray(0.5 * (a.act(a0.actInv(mid)) + b.act(b0.actInv(mid))))


def _object_jacobian(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Translation rows of J_tsk at the object point, by central differences of object_point."""
    h = 1e-6
    cols = [
        (object_point(robot, q + h * e) - object_point(robot, q - h * e)) / (2 * h)
        for e in np.eye(robot.nq)
    ]
    return np.array(cols).T


# -- the benchmark ----------------------------------------------------------------------------------
@dataclass
class Run:
    robot: Robot
    q: np.ndarray  # (steps + 1, nq): q_0 ... q_steps
    qdot: np.ndarray  # (steps, nq)
    closure: np.ndarray  # (steps, 2): the StepResult's (at the step's start)
    object_error: np.ndarray  # (steps + 1,): ‖object(q_j) − reference(j dt)‖, independently
    violation: np.ndarray  # (steps,): StepResult.violation
    status: list[str]
    reference: Trajectory


def run_benchmark(solver: str, steps: int, sr_damping: float | None = None) -> Run:
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    ref = benchmark.reference(benchmark.object_point(robot, q), steps, DT)
    task = ObjectPointTask(ObjectFrame(robot))
    if sr_damping is not None:
        task.configure(sr_damping=sr_damping)
    ctrl = Controller(robot, [task], solver=solver, dt=DT)
    qs, qdots, closure, violation, status = [q], [], [], [], []
    for k in range(steps):
        task.set_target(ref((k + 1) * DT)[0])
        res = ctrl.step(q)
        q = res.q
        qs.append(q)
        qdots.append(res.qdot)
        closure.append((res.closure_position_error, res.closure_rotation_error))
        violation.append(res.violation)
        status.append(res.status)
    errors = [np.linalg.norm(gripper_midpoint(robot, x) - ref(j * DT)[0]) for j, x in enumerate(qs)]
    return Run(
        robot,
        np.array(qs),
        np.array(qdots),
        np.array(closure),
        np.array(errors),
        np.array(violation),
        status,
        ref,
    )


def settle_steps(run: Run) -> list[int]:
    """Per move: the smallest n with every error E_j ≤ tolerance for j ∈ [start + n, next start]."""
    last = len(run.object_error) - 1
    starts = [round(float(t) / DT) for t in run.reference.move_starts()]
    starts = [s for s in starts if s < last]
    out = []
    for i, s in enumerate(starts):
        e = starts[i + 1] if i + 1 < len(starts) else last
        window = run.object_error[s : e + 1]
        outside = np.flatnonzero(window > benchmark.TOLERANCE)
        assert len(outside) == 0 or outside[-1] < len(window) - 1, f"move {i} never settles"
        out.append(0 if len(outside) == 0 else int(outside[-1]) + 1)
    return out


def check_run(run: Run, closure_tol: tuple[float, float]) -> None:
    robot = run.robot
    pos_tol, rot_tol = closure_tol
    assert all(s == "solved" for s in run.status)
    assert np.all(np.isfinite(run.q)) and np.all(np.isfinite(run.qdot))
    # the closure, as reported and recomputed at every configuration reached
    assert run.closure[:, 0].max() <= pos_tol
    assert run.closure[:, 1].max() <= rot_tol
    independent = np.array([closure_errors(robot, q) for q in run.q])
    assert independent[:, 0].max() <= pos_tol
    assert independent[:, 1].max() <= rot_tol
    # the reported closure of step k is the one at q_k
    np.testing.assert_allclose(run.closure[:, 0], independent[:-1, 0], atol=1e-9)
    # tracking
    assert max(settle_steps(run)) <= benchmark.SETTLE_STEPS
    # the object did move: after the first move and hold it is 3 cm from where it started
    hold_end = round((benchmark.MOVE + benchmark.HOLD) / DT)
    if len(run.q) > hold_end:
        moved = gripper_midpoint(robot, run.q[hold_end]) - gripper_midpoint(robot, run.q[0])
        np.testing.assert_allclose(moved, benchmark.AMPLITUDE * benchmark.DIRECTION, atol=1e-4)
    # limits, independently, and as reported
    for k in range(len(run.qdot)):
        assert limit_violation(robot, run.q[k + 1], run.qdot[k]) == 0.0, k
    assert np.all(run.violation == 0.0)


@pytest.fixture(scope="module")
def daqp_run() -> Run:
    return run_benchmark("daqp-direct", benchmark.STEPS)


def test_benchmark_full_run_daqp_direct(daqp_run: Run) -> None:
    assert len(daqp_run.qdot) == benchmark.STEPS
    check_run(daqp_run, (benchmark.CLOSURE_POSITION_TOL, benchmark.CLOSURE_ROTATION_TOL))
    settle = settle_steps(daqp_run)
    assert len(settle) == 10  # 2500 steps = 5 periods of two moves
    # q integrates q̇: q_{k+1} = q_k + q̇_k dt
    np.testing.assert_allclose(np.diff(daqp_run.q, axis=0), daqp_run.qdot * DT, atol=1e-15)


@pytest.mark.parametrize("solver", ["proxqp-dense", "reference"])
def test_benchmark_short_run(solver: str, daqp_run: Run) -> None:
    run = run_benchmark(solver, 300)
    check_run(run, (benchmark.CLOSURE_POSITION_TOL, benchmark.CLOSURE_ROTATION_TOL))
    # same motion as daqp-direct in task space; the self-motion is free to differ
    if solver == "reference":
        # the law has no singularity-robust damping: compare with the QP without it too; with it
        # (the default μ_s = 0.01 ‖e‖ on this soft task, e a whole step of the reference) the QP's
        # object lags the law's by at most 2.7e-6 m
        plain = run_benchmark("daqp-direct", 300, sr_damping=0.0)
        assert np.abs(run.object_error - plain.object_error).max() <= 1e-6
        lag = np.abs(run.object_error - daqp_run.object_error[:301]).max()
        assert 1e-6 < lag <= 3e-6
    else:
        assert np.abs(run.object_error - daqp_run.object_error[:301]).max() <= 1e-6


# -- a joint driven into its limit --------------------------------------------------------------------
def _pull_back(solver: str) -> tuple[Robot, list[StepResult], Trajectory]:
    """The object point pulled 5 cm back (−x) in 1 s, then held 1 s: the arms must fold beyond the
    elbow rolls' range to get there."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    p0 = benchmark.object_point(robot, q)
    traj = Trajectory([Segment(p0, p0 + np.array([-0.05, 0.0, 0.0]), 1.0, 1.0)])
    task = ObjectPointTask(ObjectFrame(robot))
    ctrl = Controller(robot, [task], solver=solver, dt=DT)
    out = []
    for k in range(200):
        task.set_target(traj((k + 1) * DT)[0])
        res = ctrl.step(q)
        out.append(res)
        q = res.q
    return robot, out, traj


def test_limit_scenario_qp_holds_limits_reference_law_does_not() -> None:
    robot, qp_steps, traj = _pull_back("daqp-direct")
    names = robot.joint_names
    margins = []
    for k, res in enumerate(qp_steps):
        assert limit_violation(robot, res.q, res.qdot) <= 1e-12, k
        assert res.violation == 0.0
        margins.append(np.minimum(res.q - robot.lower, robot.upper - res.q))
    margins_arr = np.array(margins)
    # the limits are in play: both elbow rolls end at their range's fully-flexed end
    for joint in ("LElbowRoll", "RElbowRoll"):
        assert margins_arr[:, names.index(joint)].min() <= 1e-9
    assert {"LElbowRoll lower", "RElbowRoll upper"} <= set(qp_steps[-1].active)
    # so the object cannot get there: it stops short of the target
    end = traj(2.0)[0]
    assert np.linalg.norm(gripper_midpoint(robot, qp_steps[-1].q) - end) > 5e-3

    robot, ref_steps, _ = _pull_back("reference")
    worst = max(limit_violation(robot, r.q, r.qdot) for r in ref_steps)
    assert worst > 0.05  # the pseudoinverse law folds the elbows past their limits
    final = ref_steps[-1].q
    assert final[names.index("LElbowRoll")] < robot.lower[names.index("LElbowRoll")] - 0.05
    assert final[names.index("RElbowRoll")] > robot.upper[names.index("RElbowRoll")] + 0.05
    assert ref_steps[-1].violation == pytest.approx(worst, abs=1e-12)
    assert np.linalg.norm(gripper_midpoint(robot, final) - end) <= 1e-5  # and reaches the target


# -- StepResult ---------------------------------------------------------------------------------------
def test_step_result_fields() -> None:
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    p0 = benchmark.object_point(robot, q)
    ref = benchmark.reference(p0)
    task = ObjectPointTask(ObjectFrame(robot))
    crit = JointLimitCriterion(robot, name="jlc")
    ctrl = Controller(robot, [task, crit], solver="daqp-direct", dt=DT)
    for k in range(40):
        task.set_target(ref((k + 1) * DT)[0])
        q = ctrl.step(q).q
    q_start = q.copy()
    target = ref(41 * DT)[0]
    task.set_target(target)
    res = ctrl.step(q)
    assert res.status == "solved"
    assert res.solver == "daqp-direct"
    assert isinstance(res.iterations, int) and res.iterations >= 0
    assert res.solve_time > 0.0
    assert res.softened == ()
    np.testing.assert_allclose(res.q, q_start + DT * res.qdot, atol=1e-15)
    # active: names of bounds; none here
    assert isinstance(res.active, list) and res.active == []
    # task errors at the step's start
    errors = res.task_errors
    assert set(errors) == {"object_point", "jlc"}
    e = target - gripper_midpoint(robot, q_start)
    assert errors["object_point"] == pytest.approx(float(np.linalg.norm(e)), abs=1e-6)
    assert errors["object_point"] == pytest.approx(task.error_norm(), abs=1e-15)
    assert errors["jlc"] == pytest.approx(float(np.linalg.norm(crit.gradient(q_start))), rel=1e-12)
    np.testing.assert_allclose(res.task_error("object_point"), e, atol=1e-6)
    with pytest.raises(KeyError, match="object_point"):
        res.task_error("nope")
    # closure at the step's start
    pos, rot = closure_errors(robot, q_start)
    assert res.closure_position_error == pytest.approx(pos, abs=1e-12)
    assert res.closure_rotation_error == pytest.approx(rot, abs=1e-10)
    # the limit margin of the new q
    d = np.minimum(res.q - robot.lower, robot.upper - res.q)
    assert res.limit_margin == pytest.approx(float(d.min()), abs=1e-15)
    assert res.limit_joint == robot.joint_names[int(d.argmin())]
    assert res.violation == 0.0
    # singular values: the task rows (the secondary criterion excluded) and J_c
    JA, JB = _jacobians(robot, q_start)
    J_c = JA - JB
    J_task = _object_jacobian(robot, q_start)
    assert res.sigma_min_constraint == pytest.approx(
        float(np.linalg.svd(J_c, compute_uv=False)[-1]), rel=1e-9
    )
    assert res.sigma_min_task == pytest.approx(
        float(np.linalg.svd(J_task, compute_uv=False)[-1]), rel=1e-6
    )
    # a result is a snapshot: the next step does not change it
    snapshot = (dict(res.task_errors), res.sigma_min_task, res.qdot.copy(), res.q.copy())
    task.set_target(target + 0.01)
    ctrl.step(res.q)
    assert res.task_errors == snapshot[0]
    assert res.sigma_min_task == snapshot[1]
    np.testing.assert_array_equal(res.qdot, snapshot[2])
    np.testing.assert_array_equal(res.q, snapshot[3])
    assert "daqp-direct" in repr(res)


def test_step_result_fields_reference_solver() -> None:
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(benchmark.object_point(robot, q) + 0.002)
    ctrl = Controller(robot, [task], solver="reference", dt=DT)
    res = ctrl.step(q)
    assert res.solver == "reference"
    # a 3.5 mm jump in one step of the plain law opens the loop; the status says by how much, and
    # that is what the loop frames are apart after the step (pinocchio, here)
    assert res.status.startswith("opens the loop: ")
    gap = float(res.status.split(": ")[1].split(" m")[0])
    after = ctrl.step(res.q)
    assert after.closure_position_error == pytest.approx(gap, rel=1e-2)
    assert res.iterations == 0
    assert res.solve_time > 0.0
    assert res.task_errors["object_point"] == pytest.approx(0.002 * np.sqrt(3), abs=1e-9)


def test_active_reports_the_bounds_at_the_solution() -> None:
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(benchmark.object_point(robot, q) + np.array([0.0, 0.01, 0.01]))
    cons = [LoopClosure(robot), JointPositionLimits(robot), VelocityLimits(robot, scale=0.05)]
    res = Controller(robot, [task], cons, dt=DT).step(q)
    vmax = 0.05 * robot.velocity_limit
    names = robot.joint_names
    expected = [f"{names[i]} lower" for i in np.flatnonzero(res.qdot <= -vmax + 1e-7)]
    expected += [f"{names[i]} upper" for i in np.flatnonzero(res.qdot >= vmax - 1e-7)]
    assert expected and sorted(res.active) == sorted(expected)


# -- a hard task against the limits -------------------------------------------------------------------
def _hard_far() -> tuple[Robot, np.ndarray, ObjectPointTask, list[Constraint]]:
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot), priority="hard")
    task.set_target(benchmark.object_point(robot, q) + np.array([0.0, 0.05, 0.0]))  # 5 m/s asked
    cons: list[Constraint] = [
        LoopClosure(robot),
        JointPositionLimits(robot),
        VelocityLimits(robot, scale=0.05),
    ]
    return robot, q, task, cons


def test_hard_task_beyond_the_velocity_bounds_raises() -> None:
    robot, q, task, cons = _hard_far()
    ctrl = Controller(robot, [task], cons, dt=DT)
    with pytest.raises(InfeasibleError) as info:
        ctrl.step(q)
    conflicts = info.value.conflicts
    assert any(c.startswith("task object_point") for c in conflicts), conflicts
    bounds = [c for c in conflicts if c.endswith(" bound")]
    assert bounds, conflicts
    for c in bounds:
        joint = c.rsplit(" ", 2)[0]
        assert joint in robot.joint_names
    assert "object_point" in str(info.value)


def test_hard_task_conflict_does_not_blame_the_closure() -> None:
    robot, q, task, cons = _hard_far()
    with pytest.raises(InfeasibleError) as info:
        Controller(robot, [task], cons, dt=DT).step(q)
    assert not any(c.startswith("loop_closure") for c in info.value.conflicts)


def test_hard_task_conflict_softened() -> None:
    robot, q, task, cons = _hard_far()
    ctrl = Controller(robot, [task], cons, dt=DT, on_conflict="soften")
    res = ctrl.step(q)
    assert res.softened == ("object_point",)
    assert res.status.startswith("softened")
    assert task.priority == "hard"  # softened for that step only
    vmax = 0.05 * robot.velocity_limit
    assert np.all(np.abs(res.qdot) <= vmax)
    assert limit_violation(robot, res.q, res.qdot) == 0.0
    # the closure still holds after the step (its drift over the step modelled): FK at the new q
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, res.q)
    a, b = (robot.frame_id(f) for f in robot.loop_frames)
    assert np.linalg.norm(data.oMf[a].translation - data.oMf[b].translation) <= 1e-6
    assert np.linalg.norm(pin.log3(data.oMf[a].rotation.T @ data.oMf[b].rotation)) <= 1e-5
    before = np.linalg.norm(task.target - gripper_midpoint(robot, q))
    assert np.linalg.norm(task.target - gripper_midpoint(robot, res.q)) < before


def test_softened_steps_take_their_layouts_again(monkeypatch: pytest.MonkeyPatch) -> None:
    """A target out of reach softens the hard task at every step: the hard layout and the softened
    one are each made once and taken again (with their backends and compiled plans), and the steps
    are those of a controller that lays every QP out anew (1e-12: the kept backends start warm)."""
    from qpctrl.control import controller as controller_module

    def episode(layouts: int) -> tuple[np.ndarray, int, Controller]:
        monkeypatch.setattr(controller_module, "LAYOUTS", layouts)
        robot, q, task, cons = _hard_far()
        ctrl = Controller(robot, [task], cons, dt=DT, on_conflict="soften")
        made = []
        real = controller_module.Assembly

        def counted(*args: object, **kwargs: object) -> object:
            made.append(1)
            return real(*args, **kwargs)  # type: ignore[arg-type]

        monkeypatch.setattr(controller_module, "Assembly", counted)
        qs = []
        for _ in range(25):
            res = ctrl.step(q)
            assert res.softened == ("object_point",)
            q = res.q
            qs.append(q)
        monkeypatch.setattr(controller_module, "Assembly", real)
        return np.array(qs), len(made), ctrl

    kept, made_kept, ctrl = episode(controller_module.LAYOUTS)
    fresh, made_fresh, _ = episode(0)
    assert made_kept == 2  # the hard layout and the softened one, once each
    assert made_fresh == 2 * 25  # both at every step
    assert np.abs(kept - fresh).max() <= 1e-12
    assert len(ctrl._layouts) == 2
    task = ctrl.tasks[0]
    assert task.priority == "hard"  # softened for each step only
    assert ctrl.assembly is not None
    # the task's error is a view into the layout the controller has now
    assert np.shares_memory(task._error, ctrl.assembly.errors)


def test_the_rows_a_task_yields_are_part_of_its_layout(monkeypatch: pytest.MonkeyPatch) -> None:
    """A hard pose in conflict yields its rotation first; its ``yields`` changed to the position
    rows mid-run: the steps are those of a controller that lays every QP out anew (a kept split
    layout of the old rows is not taken)."""
    import pinocchio as pin

    from qpctrl.control import controller as controller_module
    from qpctrl.tasks import ObjectPoseTask

    def episode(layouts: int) -> list[tuple[str, tuple[str, ...], np.ndarray]]:
        monkeypatch.setattr(controller_module, "LAYOUTS", layouts)
        robot = load("nao_t14_passive_grasp", axis="wrist")
        q = robot.q_grasp.copy()
        obj = ObjectFrame(robot)
        pose = ObjectPoseTask(obj, priority="hard", gain=0.2)
        cons = [LoopClosure(robot), JointPositionLimits(robot), VelocityLimits(robot)]
        c = Controller(robot, [pose], cons, on_conflict="soften", implementation="python")
        start = obj.initial
        turn = pin.exp3(np.array([0.0, 0.0, 0.6])) @ start.rotation
        pose.set_target(pin.SE3(turn, start.translation))
        out = []
        for k in range(10):
            if k == 5:
                pose.yields, pose.yields_label = slice(0, 3), "position"
            res = c.step(q)
            out.append((res.status, res.softened, res.qdot))
            q = res.q
        return out

    kept, fresh = episode(controller_module.LAYOUTS), episode(0)
    assert any("rotation" in " ".join(s) for _, s, _ in kept[:5])  # the rotation yielded first
    for (status_k, soft_k, qdot_k), (status_f, soft_f, qdot_f) in zip(kept, fresh, strict=True):
        assert (status_k, soft_k) == (status_f, soft_f)
        assert np.abs(qdot_k - qdot_f).max() <= 1e-6


def test_a_changed_weight_or_box_is_a_new_layout_and_the_old_one_comes_back() -> None:
    """A weight changed and changed back: a new layout, then the first one again, whose steps are
    a new controller's; a constant box changed is never read from a kept layout."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(benchmark.object_point(robot, q) + np.array([0.02, 0.01, 0.0]))
    velocity = VelocityLimits(robot)
    cons = [LoopClosure(robot), JointPositionLimits(robot), velocity]
    ctrl = Controller(robot, [task], cons)
    ctrl.step(q)
    first = ctrl.assembly
    task.configure(weight=5.0)
    ctrl.step(q)
    assert ctrl.assembly is not first
    task.configure(weight=1.0)
    res = ctrl.step(q)
    assert ctrl.assembly is first
    same = ObjectPointTask(ObjectFrame(robot))
    same.set_target(task.target)
    other = Controller(robot, [same], cons)
    assert np.array_equal(other.step(q).qdot, res.qdot)
    velocity.limit = velocity.limit * 0.5  # a constant box changed (then any re-layout)
    velocity._neg = -velocity.limit
    task.configure(weight=1.0)
    res = ctrl.step(q)
    assert ctrl.assembly is not first
    assert np.all(np.abs(res.qdot) <= velocity.limit + 1e-12)


# -- bad inputs ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def nao() -> Robot:
    return load("nao_t14")


def _controller(robot: Robot, **kwargs: object) -> Controller:
    return Controller(robot, [ObjectPointTask(ObjectFrame(robot))], **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "q",
    [
        np.full(10, np.nan),
        np.array([0.3, np.inf, 1.0, 0.8, 0.0, 0.3, 0.2, -1.0, -0.8, 0.0]),
        np.zeros(9),
        np.zeros((10, 1)),
        [0.0] * 11,
    ],
    ids=["nan", "inf", "short", "column", "long-list"],
)
def test_bad_q(nao: Robot, q: npt.ArrayLike) -> None:
    ctrl = _controller(nao)
    with pytest.raises(ValueError, match=r"^q: "):
        ctrl.step(q)  # type: ignore[arg-type]


@pytest.mark.parametrize("dt", [0.0, -0.01, np.nan, np.inf])
def test_bad_dt(nao: Robot, dt: float) -> None:
    with pytest.raises(ValueError, match=r"^dt: "):
        _controller(nao, dt=dt)
    ctrl = _controller(nao)
    with pytest.raises(ValueError, match=r"^dt: "):
        ctrl.step(nao.q_grasp, dt=dt)


def test_unknown_solver_lists_the_available_ones(nao: Robot) -> None:
    with pytest.raises(ValueError, match="solver") as info:
        _controller(nao, solver="gurobi")
    message = str(info.value)
    assert "gurobi" in message
    for name in available_solvers():
        assert name in message
    ctrl = _controller(nao)
    with pytest.raises(ValueError, match="daqp-direct"):
        ctrl.set_solver("cplex")
    assert ctrl.solver_name == "daqp-direct"


def test_other_bad_arguments(nao: Robot) -> None:
    obj = ObjectFrame(nao)
    with pytest.raises(ValueError, match="repeated: \\['object_point'\\]"):
        Controller(nao, [ObjectPointTask(obj), ObjectPointTask(obj)])
    with pytest.raises(ValueError, match="loop_closure"):
        Controller(nao, [ObjectPointTask(obj)], [LoopClosure(nao), LoopClosure(nao)])
    with pytest.raises(ValueError, match=r"^damping: "):
        _controller(nao, damping=-1.0)
    with pytest.raises(ValueError, match=r"^on_conflict: "):
        _controller(nao, on_conflict="ignore")


def test_non_task_is_a_value_error(nao: Robot) -> None:
    with pytest.raises(ValueError, match=r"^tasks: "):
        Controller(nao, ["object_point"])  # type: ignore[list-item]


def test_joint_limit_criterion_with_default_constraints(nao: Robot) -> None:
    Controller(nao, [ObjectPointTask(ObjectFrame(nao)), JointLimitCriterion(nao)])


def test_step_never_returns_nan(nao: Robot, monkeypatch: pytest.MonkeyPatch) -> None:
    ctrl = _controller(nao)
    ctrl.implementation = "python"  # the Python step: its backend is the one patched
    ctrl.set_solver("daqp-direct")
    q = nao.q_grasp.copy()
    res = ctrl.step(q)
    assert np.all(np.isfinite(res.q)) and np.all(np.isfinite(res.qdot))
    assert ctrl.backend is not None

    def nan_solve(*args: object) -> Solution:
        return Solution(np.full(nao.nq, np.nan), True, "solved", 1, 1e-6)

    monkeypatch.setattr(ctrl.backend, "solve", nan_solve)
    with pytest.raises(SolverError, match="not finite") as info:
        ctrl.step(res.q)
    assert info.value.solver == "daqp-direct"


def test_run_is_repeated_step(nao: Robot) -> None:
    def make() -> tuple[Controller, ObjectPointTask]:
        task = ObjectPointTask(ObjectFrame(nao))
        task.set_target(task.target + 0.003)
        return Controller(nao, [task], dt=DT), task

    ctrl, _ = make()
    results = ctrl.run(nao.q_grasp, 5)
    ctrl2, _ = make()
    q = nao.q_grasp
    for res in results:
        again = ctrl2.step(q)
        np.testing.assert_array_equal(res.q, again.q)
        q = again.q


# -- the passive-grasp model --------------------------------------------------------------------------
def test_passive_grasp_object_pose_move() -> None:
    robot = load("nao_t14_passive_grasp", axis="wrist")
    q = robot.q_grasp.copy()
    obj = ObjectFrame(robot)
    task = ObjectPoseTask(obj)
    start = obj.initial.copy()
    w = np.array([0.0, 0.05, 0.0])  # 0.05 rad
    dp = np.array([0.01, 0.0, 0.0])  # 1 cm
    ctrl = Controller(robot, [task], dt=DT)
    passive = [robot.joint_names.index(n) for n in robot.passive]
    assert passive == [10, 11]
    qdot_passive = []
    for k in range(150):  # a 1 s min-jerk move, then a hold
        s = min_jerk((k + 1) * DT)[0]
        task.set_target(pin.SE3(pin.exp3(s * w) @ start.rotation, start.translation + s * dp))
        res = ctrl.step(q)
        q = res.q
        qdot_passive.append(res.qdot[passive])
        assert res.closure_position_error <= 1e-6
        pos, rot = closure_errors(robot, q)
        assert pos <= 1e-6 and rot <= 1e-5
        assert limit_violation(robot, q, res.qdot) == 0.0
    # the grasp joints are unknowns of the QP: they turn during the move
    assert np.abs(np.array(qdot_passive)).max(axis=0).min() > 0.1
    assert np.all(np.abs(q[passive] - robot.q_grasp[passive]) > 0.01)
    # the object's pose, through the right hand (the grasp frame on link 5)
    (a0,) = _frames(robot, robot.q_grasp, [robot.loop_frames[0]])
    (a,) = _frames(robot, q, [robot.loop_frames[0]])
    pose = a * a0.inverse() * start
    np.testing.assert_allclose(pose.translation, start.translation + dp, atol=1e-6)
    assert np.linalg.norm(pin.log3(pose.rotation.T @ pin.exp3(w) @ start.rotation)) <= 1e-6
    # and through the left hand
    (b0,) = _frames(robot, robot.q_grasp, [robot.loop_frames[1]])
    (b,) = _frames(robot, q, [robot.loop_frames[1]])
    np.testing.assert_allclose((b * b0.inverse() * start).translation, pose.translation, atol=1e-6)


# -- a link half-space --------------------------------------------------------------------------------
def test_elbow_half_space() -> None:
    robot = benchmark.robot()
    q0 = benchmark.start_configuration(robot)
    p0 = benchmark.object_point(robot, q0)
    ref = benchmark.reference(p0)

    def elbow(q: np.ndarray) -> np.ndarray:
        (f,) = _frames(robot, q, ["RForeArm"])
        return np.asarray(f.translation)

    # where the first move pushes the elbow, beside the object's own direction
    task = ObjectPointTask(ObjectFrame(robot))
    ctrl = Controller(robot, [task], dt=DT)
    q = q0.copy()
    for k in range(100):
        task.set_target(ref((k + 1) * DT)[0])
        q = ctrl.step(q).q
    push = elbow(q) - elbow(q0)
    push -= (push @ benchmark.DIRECTION) * benchmark.DIRECTION
    assert np.linalg.norm(push) > 5e-3
    n = -push / np.linalg.norm(push)
    d = float(n @ elbow(q0)) - 5e-4  # the elbow may go 0.5 mm that way, not the 8 mm it would
    half_space = LinkHalfSpace(LinkPoint(robot, "RForeArm"), n, d, name="elbow")
    task = ObjectPointTask(ObjectFrame(robot))
    cons = [LoopClosure(robot), JointPositionLimits(robot), VelocityLimits(robot), half_space]
    ctrl = Controller(robot, [task], cons, dt=DT)
    q = q0.copy()
    active = 0
    for k in range(250):
        target = ref((k + 1) * DT)[0]
        task.set_target(target)
        res = ctrl.step(q)
        q = res.q
        assert float(n @ elbow(q)) >= d - 1e-7, k  # linearised over one step: O(dt²) overshoot
        active += "elbow" in res.active
        assert res.closure_position_error <= 1e-6
        # the task still progresses: the object follows its reference
        assert np.linalg.norm(gripper_midpoint(robot, q) - target) <= benchmark.TOLERANCE
    assert active > 100  # the half-space does bind
    assert half_space.distance(ctrl.chain) == pytest.approx(float(n @ elbow(q)) - d, abs=1e-6)


# -- changes mid-run ----------------------------------------------------------------------------------
def test_set_solver_mid_run() -> None:
    robot = benchmark.robot()
    q0 = benchmark.start_configuration(robot)
    ref = benchmark.reference(benchmark.object_point(robot, q0))

    def make() -> tuple[Controller, ObjectPointTask]:
        task = ObjectPointTask(ObjectFrame(robot))
        return Controller(robot, [task, JointLimitCriterion(robot, name="jlc")], dt=DT), task

    (a, ta), (b, tb) = make(), make()
    qa, qb = q0.copy(), q0.copy()
    for k in range(30):
        if k == 20:
            b.set_solver("osqp")
        ta.set_target(ref((k + 1) * DT)[0])
        tb.set_target(ref((k + 1) * DT)[0])
        ra, rb = a.step(qa), b.step(qb)
        assert rb.solver == ("osqp" if k >= 20 else "daqp-direct")
        if k < 20:
            np.testing.assert_array_equal(ra.qdot, rb.qdot)
        else:
            assert b.backend is not None and b.backend.name == "osqp"
            assert np.abs(ra.qdot - rb.qdot).max() <= 1e-6
            assert not np.array_equal(ra.qdot, rb.qdot)  # a different backend did solve it
        qa, qb = ra.q, rb.q
    b.set_solver("reference")
    tb.set_target(ref(31 * DT)[0])
    assert b.step(qb).solver == "reference"


def test_configure_priority_mid_run() -> None:
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    obj = ObjectFrame(robot)
    # (without the singularity-robust damping, which scales with the weight: a weight of 1e6 then
    # makes the task nearly exact)
    task = ObjectPointTask(obj, gain=0.5, sr_damping=0.0)
    task.set_target(obj.initial.translation + np.array([0.0, 0.004, 0.004]))
    posture = PostureTask(robot, target=q + 0.02, gain=0.1, weight=1.0)  # pulls elsewhere
    ctrl = Controller(robot, [task, posture], dt=DT)

    def task_residual(res: StepResult) -> float:
        J = _object_jacobian(robot, q)
        v = 0.5 * (task.target - object_point(robot, q)) / DT
        return float(np.abs(J @ res.qdot - v).max())

    res = ctrl.step(q)
    assert task_residual(res) > 1e-3  # soft: a compromise with the posture
    q = res.q
    task.configure(priority="hard")
    res = ctrl.step(q)
    assert task_residual(res) <= 1e-6  # hard from this very step
    q = res.q
    task.configure(priority="soft")
    res = ctrl.step(q)
    assert task_residual(res) > 1e-3
    q = res.q
    # a weight change too: a much heavier task is nearly exact
    task.configure(weight=1e6)
    res = ctrl.step(q)
    assert task_residual(res) <= 1e-4


def test_an_open_loop_too_far_to_close_in_one_step_is_named() -> None:
    """Starting the passive-grasp model with its grasp joints away from the grasp (taken at 0): the
    loop is open by ~1 rad, more than the velocity bounds can close in one step. The error names the
    closure (not a hard task) and gives its error, as a ClosedChain measures it here."""
    from qpctrl.kinematics import ClosedChain
    from qpctrl.models import load

    robot = load("nao_t14_passive_grasp")
    q = robot.q_grasp.copy()
    q[10:] = (1.2, -0.4)
    chain = ClosedChain(robot)
    chain.update(q)
    e = np.zeros(6)
    chain.closure_error_fast(e)
    task = ObjectPointTask(ObjectFrame(robot))
    ctrl = Controller(robot, [task], dt=0.01)
    with pytest.raises(InfeasibleError) as info:
        ctrl.step(q)
    message = str(info.value)
    assert message.startswith("the loop closure conflicts with the limits at this step")
    assert f"{np.linalg.norm(e[3:]):.3g} rad" in message and "in one step of 0.01 s" in message
    assert any(c.startswith("loop_closure (cannot hold") for c in info.value.conflicts)
