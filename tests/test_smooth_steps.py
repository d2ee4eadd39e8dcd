"""Smooth, bounded steps (issue 12, item 9), through the API with the browser UI's settings.

Three reproducers, built as ``app.py`` builds its controller (``runner.build_robot``,
``runner.build_task``, ``runner.build_controller``; task gain 1, weight 1, LM damping 0.1,
``on_conflict="soften"``, joint limits, velocity bounds and the null-space criterion on) and driven as
its ``App._follow`` drives the target (at most 0.2 m/s towards the gizmo, the step fed forward):

1. a fast drag to start + (0, +3.9, −4.9) cm, where the closed chain's task Jacobian loses rank (the
   workspace's boundary, σ_min of J_tsk N ≈ 3e-4 m/rad; the arms' own σ_min are 0.017 and 0.036):
   with the tasks' singularity-robust damping (μ_s = sr_damping · w ‖e‖, on by default) q̇ settles
   instead of reversing between its bounds every step;
2. the velocity bounds switched off there: the trust region |q̇_i| dt ≤ 0.25 rad bounds every step,
   so the object never moves further in a step than its distance to where the step aims;
3. the 6-DOF passive-grasp mode turned about world z: the pose task weighs the rotation with a
   characteristic length, and a hard pose in conflict yields its rotation first, the position held.

Every figure is checked against an independent computation: pinocchio's Jacobians and placements
(σ_min of each arm, the object's pose, the Hessian of the step's QP), the box written out from the
limits, first-order optimality of the rotation reached.
"""

from __future__ import annotations

import contextlib
import io
import math
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import null_space

from qpctrl.constraints import SingularityBarrier
from qpctrl.control import Controller
from qpctrl.control.controller import MAX_STEP
from qpctrl.errors import InfeasibleError
from qpctrl.kinematics import ClosedChain, ObjectFrame, loop_chains
from qpctrl.models import Robot
from qpctrl.scenarios import runner, spec
from qpctrl.tasks import ObjectPointTask, ObjectPoseTask, Task
from qpctrl.tasks.base import SR_DAMPING

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
DT = 0.01
MAX_SPEED = 0.2  # m/s: App.MAX_SPEED
MAX_TURN = 2.0  # rad/s: App.MAX_TURN
DRAG = np.array([0.0, 0.039, -0.049])  # the fast drag, from the start object point
MOVING = 1e-3  # rad/s: a joint below this is at rest (its sign is rounding)


# -- the app's controller, built through the API ---------------------------------------------------
def _app(
    task_type: str = "point_to_point",
    velocity_limits: bool = True,
    sr_damping: float | None = None,
    length: float | None = None,
) -> tuple[Robot, np.ndarray, Task, Controller]:
    """Robot, start q, task and controller as the app's "point to point" (or 6-DOF passive grasp)
    mode builds them from the point_to_point scenario, with the panel's start values."""
    sc = spec.load("point_to_point")
    if task_type == "object_pose":  # App.load(mode="6-DOF passive grasp")
        sc = replace(
            sc,
            task=replace(sc.task, type="object_pose"),
            model="nao_t14_passive_grasp",
            model_options={"axis": "wrist"},
        )
    sc = replace(
        sc, controller=replace(sc.controller, on_conflict="soften", velocity_limits=velocity_limits)
    )
    robot, q = runner.build_robot(sc)
    obj_task, _, _ = runner.build_task(sc, robot)
    obj_task.configure(weight=1.0, gain=1.0, lm_damping=0.1)  # the panel's start values
    if sr_damping is not None:
        obj_task.configure(sr_damping=sr_damping)
    if length is not None:
        assert isinstance(obj_task, ObjectPoseTask)
        obj_task.configure(length=length)
    return robot, q, obj_task, runner.build_controller(sc, robot, obj_task)


def _follow(task: ObjectPointTask, goal: np.ndarray) -> None:
    """App._follow for a point task: the target moves towards the gizmo by at most MAX_SPEED·dt,
    that step fed forward as the target's velocity."""
    d = goal - task.target
    n = float(np.linalg.norm(d))
    step = d if n <= MAX_SPEED * DT else d * (MAX_SPEED * DT / n)
    task.set_target(task.target + step, step / DT if n > 1e-12 else None)


def _follow_pose(task: ObjectPoseTask, goal: pin.SE3) -> None:
    """App._follow for a pose task: at most MAX_SPEED·dt and MAX_TURN·dt a step, no feed-forward."""
    cur = task.target
    d = goal.translation - cur.translation
    n = float(np.linalg.norm(d))
    step = d if n <= MAX_SPEED * DT else d * (MAX_SPEED * DT / n)
    w = pin.log3(goal.rotation @ cur.rotation.T)
    a = float(np.linalg.norm(w))
    turn = w if a <= MAX_TURN * DT else w * (MAX_TURN * DT / a)
    task.set_target(pin.SE3(pin.exp3(turn) @ cur.rotation, cur.translation + step))


# -- independent measures (pinocchio and numpy) ----------------------------------------------------
class Pin:
    """The object's pose and Jacobian (its two frames, eq. 30), J_c and each arm's Jacobian, by
    pinocchio at q."""

    def __init__(self, robot: Robot, q: np.ndarray) -> None:
        model, data = robot.model, robot.model.createData()
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        oa, ob = (model.getFrameId(f) for f in ("object_a", "object_b"))
        a, b = (model.getFrameId(f) for f in robot.loop_frames)
        self.p = 0.5 * (data.oMf[oa].translation + data.oMf[ob].translation)
        self.R = data.oMf[oa].rotation.copy()
        self.J = 0.5 * (pin.getFrameJacobian(model, data, oa, LWA)
                        + pin.getFrameJacobian(model, data, ob, LWA))  # fmt: skip
        Ja, Jb = (
            pin.getFrameJacobian(model, data, a, LWA),
            pin.getFrameJacobian(model, data, b, LWA),
        )
        self.J_c = Ja - Jb
        names = robot.joint_names
        right = [i for i, n in enumerate(names) if n.startswith("R") and n != "RGrasp"]
        left = [i for i, n in enumerate(names) if n.startswith("L") and n != "LGrasp"]
        #: σ_min of each arm's Jacobian (its loop frame over its five joints), numpy's SVD
        self.sigma_arms = (
            float(np.linalg.svd(Ja[:, right], compute_uv=False)[-1]),
            float(np.linalg.svd(Jb[:, left], compute_uv=False)[-1]),
        )


def reversals(qdot: np.ndarray) -> np.ndarray:
    """Per joint, how often q̇ changes sign from one step to the next (steps at rest skipped)."""
    out = []
    for column in qdot.T:
        signs = np.sign(column[np.abs(column) > MOVING])
        out.append(int(np.count_nonzero(np.diff(signs))))
    return np.array(out)


def _drag(
    steps: int = 300, sr_damping: float | None = None, adaptive: bool = True
) -> tuple[Robot, np.ndarray, ObjectPointTask, Controller, dict[str, np.ndarray]]:
    """The issue's fast drag; per step q̇, the object (pinocchio), each arm's σ_min."""
    robot, q, task_, ctrl = _app(sr_damping=sr_damping)
    ctrl.adaptive_damping = adaptive
    assert isinstance(task_, ObjectPointTask)
    goal = task_.obj.initial.translation + DRAG
    rec: dict[str, list[np.ndarray]] = {"qdot": [], "p": [], "sigma": []}
    for _ in range(steps):
        _follow(task_, goal)
        res = ctrl.step(q)
        q = res.q
        k = Pin(robot, q)
        rec["qdot"].append(res.qdot)
        rec["p"].append(k.p)
        rec["sigma"].append(np.array(k.sigma_arms))
    return robot, q, task_, ctrl, {name: np.array(v) for name, v in rec.items()}


@pytest.fixture(scope="module")
def drag() -> tuple[Robot, np.ndarray, ObjectPointTask, Controller, dict[str, np.ndarray]]:
    return _drag()


# -- 1. near the arms' singularities the step stays smooth -------------------------------------------
def test_the_fast_drag_settles_instead_of_chattering(
    drag: tuple[Robot, np.ndarray, ObjectPointTask, Controller, dict[str, np.ndarray]],
) -> None:
    """Default damping: no q̇ sign reversal in the last 100 steps (≤ 5 asked), q̇ at rest, each
    arm's σ_min (pinocchio) above the thresholds the limits allow here (measured 0.0174 and
    0.0357), the object at the boundary's closest point, 0.92 mm short of the gizmo."""
    robot, q, task, _, rec = drag
    assert reversals(rec["qdot"][-100:]).max() <= 5  # measured 0
    assert np.abs(rec["qdot"][-50:]).max() < MOVING
    sigma = rec["sigma"].min(axis=0)
    assert sigma[0] > 0.017 and sigma[1] > 0.035
    short = float(np.linalg.norm(rec["p"][-1] - (task.obj.initial.translation + DRAG)))
    assert 0.8e-3 < short < 1.0e-3  # out of reach by 0.92 mm
    # where it stopped the closed chain's task Jacobian (J_tsk N, N the null space of J_c) has lost
    # rank along the error: the workspace's boundary, not an arm's singularity
    k = Pin(robot, q)
    U, s, _ = np.linalg.svd(k.J[:3] @ null_space(k.J_c))
    e = task.target - k.p
    assert s[-1] < 1e-3 < s[-2]
    assert abs(U[:, -1] @ e) > 0.99 * np.linalg.norm(e)


def test_without_the_singularity_robust_damping_the_drag_chatters() -> None:
    """The reproducer is real: with sr_damping 0 (the old default) and no adaptive damping q̇
    flips between its bounds at every one of the last 100 steps (LElbowYaw at ±8.27 rad/s, 4.7° a
    step); the adaptive damping alone (sr_damping 0) settles it: no reversal, q̇ at rest."""
    robot, _, _, _, rec = _drag(sr_damping=0.0, adaptive=False)
    flips = reversals(rec["qdot"][-100:])
    assert flips.max() >= 95
    elbow = robot.joint_names.index("LElbowYaw")
    assert np.abs(rec["qdot"][-100:, elbow]).max() == pytest.approx(robot.velocity_limit[elbow])
    _, _, _, ctrl, rec = _drag(sr_damping=0.0)
    assert reversals(rec["qdot"][-100:]).max() == 0
    assert np.abs(rec["qdot"][-50:]).max() < MOVING
    assert ctrl.nu > 1.0  # (it took the adaptive damping)


def test_the_step_hessian_carries_the_damping_terms(
    drag: tuple[Robot, np.ndarray, ObjectPointTask, Controller, dict[str, np.ndarray]],
) -> None:
    """At the boundary the hard task is softened (weight 1000): H = 1000 J_pᵀJ_p + w_c I + (λ +
    μ + μ_s) I, with μ = 0.1 · 1000 ‖e‖² and μ_s = 0.01 · 1000 ‖e‖ (e and J_p by pinocchio), the
    criterion's rows (J = I, weight 1e-3) and λ = 1e-6."""
    robot, q, task, ctrl, _ = drag
    res = ctrl.step(q)
    assert res.softened == ("object_point",)
    k = Pin(robot, q)
    e = task.target - k.p
    w = ctrl.soften_weight
    mu = 0.1 * w * float(e @ e)
    mu_s = SR_DAMPING * w * float(np.linalg.norm(e))
    criterion = ctrl.task("joint_limit_criterion")
    H = w * k.J[:3].T @ k.J[:3] + (float(criterion.weight) + ctrl.damping + mu + mu_s) * np.eye(10)
    np.testing.assert_allclose(res._view("H"), H, rtol=0, atol=1e-9 * np.abs(H).max())
    # at a 0.92 mm error μ_s/w = 9.2e-6 (m/rad)², 100 times the LM term's 8.5e-8: alone that one
    # is far below the fold's need, gain · κ ‖e‖ / 2 (the drag chatters with it, see above)
    assert mu_s / w > 9e-6 and mu_s > 100 * mu


# -- 2. without velocity bounds a step is still bounded ----------------------------------------------
def _continue_without_velocity_bounds(
    robot: Robot, q: np.ndarray, task: ObjectPointTask, ctrl: Controller, **options: float
) -> tuple[float, float, float]:
    """The Velocity bounds box unchecked at q: the app builds a new controller (its task kept); the
    gizmo then goes elsewhere and back. Returns the largest step by which the object (pinocchio)
    moved further than its distance to where the step aimed (the target plus its feed-forward), the
    largest |q̇_i| dt and the largest closure error."""
    sc = spec.load("point_to_point")
    sc = replace(sc, controller=replace(sc.controller, on_conflict="soften", velocity_limits=False))
    free = runner.build_controller(sc, robot, task)
    if options:
        free = Controller(robot, free.tasks, free.constraints, dt=DT, on_conflict="soften",
                          **options)  # type: ignore[arg-type]  # fmt: skip
    assert not any(c.name == "velocity_limits" for c in free.constraints)
    start = task.obj.initial.translation
    overshoot = joint_step = closure = 0.0
    p = Pin(robot, q).p
    for offset in (DRAG, [0.02, -0.03, 0.04], [0.0, 0.0, 0.0], [-0.1, 0.05, 0.0]):
        goal = start + np.array(offset)
        for _ in range(150):
            _follow(task, goal)
            aim = task.target + task.target_velocity * DT
            res = free.step(q)
            k = Pin(robot, res.q)
            overshoot = max(overshoot, float(np.linalg.norm(k.p - p) - np.linalg.norm(aim - p)))
            joint_step = max(joint_step, float(np.abs(res.q - q).max()))
            closure = max(closure, _gap(robot, res.q))
            q, p = res.q, k.p
    return overshoot, joint_step, closure


def _gap(robot: Robot, q: np.ndarray) -> float:
    """The distance between the two loop frames (pinocchio)."""
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q)
    a, b = (model.getFrameId(f) for f in robot.loop_frames)
    return float(np.linalg.norm(data.oMf[a].translation - data.oMf[b].translation))


def test_without_velocity_bounds_the_object_never_jumps(
    drag: tuple[Robot, np.ndarray, ObjectPointTask, Controller, dict[str, np.ndarray]],
) -> None:
    """From the boundary reached by the drag, velocity bounds off (the app's checkbox), then 600
    steps of dragging to three more goals and back: no joint moves more than the trust region's
    0.25 rad in a step (measured 0.22 rad), and the object never moves further in a step than its
    distance to the step's aim by more than 0.2 mm (measured 0.068 mm: the second-order term of
    the long steps); the loop stays closed to 1e-6 m (measured 7.8e-8 m)."""
    robot, q, task, ctrl, _ = drag
    overshoot, joint_step, closure = _continue_without_velocity_bounds(robot, q.copy(), task, ctrl)
    assert joint_step <= MAX_STEP + 1e-12
    assert overshoot <= 2e-4
    assert closure <= 1e-6


def test_without_the_trust_region_the_arms_flip() -> None:
    """The old behaviour (no trust region, no singularity-robust damping), from the chattering
    state: the first free steps flip the arms' configuration and the object jumps by centimetres."""
    robot, q, task, ctrl, _ = _drag(sr_damping=0.0)
    overshoot, joint_step, _ = _continue_without_velocity_bounds(robot, q, task, ctrl,
                                                                 max_step=1e3)  # fmt: skip
    assert joint_step > 1.0 and overshoot > 0.02


def test_the_trust_region_is_the_box_written_out() -> None:
    """Velocity bounds off: the step's box is max(q_min − q, −δ)/dt ≤ q̇ ≤ min(q_max − q, δ)/dt
    (joint limits at gain 1), from the model's limits here; with the bounds on at dt 0.01 s the trust
    region is wider than each of the NAO's velocity limits (WristYaw's 24.6 rad/s: 0.246 rad a step)
    and the box is the velocity bounds'."""
    robot, q, task, free = _app(velocity_limits=False)
    assert isinstance(task, ObjectPointTask)
    task.set_target(task.obj.initial.translation + np.array([0.0, 0.01, 0.0]))
    for dt, delta in ((0.01, MAX_STEP), (0.05, MAX_STEP), (0.01, 0.02)):
        ctrl = Controller(robot, free.tasks, free.constraints, dt=dt, max_step=delta,
                          on_conflict="soften")  # fmt: skip
        res = ctrl.step(q)
        lb = np.maximum(robot.lower - q, -delta) / dt
        ub = np.minimum(robot.upper - q, delta) / dt
        np.testing.assert_allclose(res._view("lower")[:10], lb, rtol=1e-14, atol=1e-12)
        np.testing.assert_allclose(res._view("upper")[:10], ub, rtol=1e-14, atol=1e-12)
        assert np.all(np.abs(res.qdot) * dt <= delta * (1 + 1e-12))
    assert np.all(robot.velocity_limit * DT < MAX_STEP)
    _, q, _, bounded = _app()
    res = bounded.step(q)
    np.testing.assert_allclose(res._view("upper")[:10], robot.velocity_limit, rtol=1e-15)


def test_the_trust_region_bounds_the_reference_law_and_names_itself() -> None:
    """The pseudoinverse law (velocity bounds off) is scaled onto |q̇| ≤ min(q̇_max, δ/dt); the QP's
    active bounds read "trust region" in dump_status; a hard task that needs more raises."""
    robot, q, task, _ = _app(velocity_limits=False)
    assert isinstance(task, ObjectPointTask)
    task.set_target(task.obj.initial.translation + np.array([0.0, 0.05, 0.0]))
    law = Controller(robot, [task], solver="reference", dt=0.05, max_step=0.01)
    res = law.step(q)
    assert np.abs(res.qdot).max() <= 0.01 / 0.05 * (1 + 1e-12)
    assert "scaled" in res.status
    ctrl = Controller(robot, [task], dt=0.05, max_step=0.01, on_conflict="soften")
    res = ctrl.step(q)
    assert res.softened == ("object_point",)
    assert "(trust region, " in ctrl.dump_status(file=io.StringIO())
    point = ObjectPointTask(ObjectFrame(robot), priority="hard")
    point.set_target(task.obj.initial.translation + np.array([0.0, 0.05, 0.0]))
    hard = Controller(robot, [point], dt=0.05, max_step=0.01)
    with pytest.raises(InfeasibleError, match="object_point"):
        hard.step(q)


@pytest.mark.parametrize(
    ("value", "words"),
    [
        (0.0, "got 0.0"),
        (-0.1, "got -0.1"),
        (math.nan, "got nan"),
        ("0.1", "got '0.1'"),
        ([0.1, 0.1], r"or 10 of them \(one per joint of nao_t14\), got \[0.1, 0.1\]"),
    ],
)
def test_a_bad_trust_region_names_the_field(value: object, words: str) -> None:
    robot, _, task, _ = _app()
    with pytest.raises(ValueError, match=rf"max_step: expected a finite number > 0 .*{words}"):
        Controller(robot, [task], max_step=value)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"controller\.max_step: expected a finite number > 0"):
        spec.load("point_to_point", ["controller.max_step=0"])


@pytest.mark.parametrize("value", [-1.0, math.nan, math.inf])
def test_a_bad_singularity_robust_damping_names_the_field(value: float) -> None:
    robot, _, task, _ = _app()
    with pytest.raises(ValueError, match=r"object_point\.sr_damping: expected a finite number in"):
        task.configure(sr_damping=value)
    with pytest.raises(ValueError, match=r"object_point\.sr_damping: .* got"):
        ObjectPointTask(ObjectFrame(robot), sr_damping=value)
    assert task.sr_damping == SR_DAMPING


# -- 3. 6-D tasks: consistent units, the position first ---------------------------------------------
def _turn(
    yaw_degrees: float, steps: int = 250
) -> tuple[Robot, ObjectPoseTask, Controller, list[tuple[float, float, str]], np.ndarray, pin.SE3]:
    """The 6-DOF passive grasp mode, the target turned about world z by ``yaw_degrees`` (position
    target unchanged). Per step: the object's distance to its position target and its angle to the
    start orientation (pinocchio), the status."""
    robot, q, pose, ctrl = _app("object_pose")
    assert isinstance(pose, ObjectPoseTask)
    start = pose.obj.initial
    goal = pin.SE3(pin.exp3(np.array([0.0, 0.0, math.radians(yaw_degrees)])) @ start.rotation,
                   start.translation)  # fmt: skip
    rec = []
    for _ in range(steps):
        _follow_pose(pose, goal)
        res = ctrl.step(q)
        q = res.q
        k = Pin(robot, q)
        turned = float(np.linalg.norm(pin.log3(k.R @ start.rotation.T)))
        rec.append((float(np.linalg.norm(k.p - start.translation)), turned, res.status))
    return robot, pose, ctrl, rec, q, goal


def test_the_pose_task_weighs_rotation_with_a_length() -> None:
    """L defaults to half the contacts' distance at the grasp (pinocchio: 0.096 m on the NAO's
    start); the rows weigh [w, w, w, wL², wL², wL²]; the error norm is √(‖e_p‖² + L²‖e_r‖²) m; a
    bad length names the field."""
    robot, _, pose, _ = _app("object_pose")
    assert isinstance(pose, ObjectPoseTask)
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, robot.q_grasp)
    a, b = (data.oMf[model.getFrameId(f)].translation for f in ("r_gripper", "l_gripper"))
    assert pose.length == pytest.approx(0.5 * np.linalg.norm(a - b), rel=1e-12)
    assert 0.09 < pose.length < 0.1
    L2 = pose.length**2
    np.testing.assert_allclose(pose.row_weights(), [1, 1, 1, L2, L2, L2], rtol=1e-15)
    pose.configure(weight=4.0)
    np.testing.assert_allclose(pose.row_weights(), 4.0 * np.array([1, 1, 1, L2, L2, L2]))
    pose._error[:] = [0.003, 0.0, -0.004, 0.0, 0.2, 0.0]
    assert pose.error_norm() == pytest.approx(math.sqrt(0.005**2 + L2 * 0.2**2), rel=1e-14)
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match=r"object_pose\.length: expected a finite number > 0"):
            pose.configure(length=bad)
    assert ObjectPoseTask(pose.obj, length=0.2).length == 0.2
    assert spec.load("passive_grasp_6dof", ["task.length=0.05"]).task.length == 0.05


def test_a_reachable_turn_is_reached_with_the_position_held() -> None:
    """3° about z: reached (to 1e-6 rad), the object within 0.25 mm of its position target at every
    step (the second-order term of the turning steps of up to 0.2 rad; measured 0.15 mm) and at
    1e-9 m at rest."""
    robot, _, _, rec, q, goal = _turn(3.0)
    k = Pin(robot, q)
    assert float(np.linalg.norm(pin.log3(goal.rotation @ k.R.T))) < 1e-6
    assert max(d for d, _, _ in rec) < 2.5e-4
    assert rec[-1][0] < 1e-9 and rec[-1][2] == "solved"


@pytest.mark.parametrize("yaw", [11.0, 39.0])
def test_an_unreachable_turn_is_reported_with_the_position_held(yaw: float) -> None:
    """11° and 39° about z (the issue: the object went 4.7 and 8.6 cm away): the position is held
    (≤ 0.25 mm on the way, measured 0.17 mm; 1e-9 m at rest), the rotation goes as far as the closed chain allows with
    the object's point fixed (4.4-5.2° about z), the status says the rotation was softened and the
    task's error keeps the angle still to go (pinocchio's). The pose reached is a stationary point
    of the rotation error on the constraint set {closure, position held}: the error is orthogonal to
    every rotation the chain can still make there (no joint at a limit)."""
    robot, pose, ctrl, rec, q, goal = _turn(yaw)
    assert max(d for d, _, _ in rec) < 2.5e-4 and rec[-1][0] < 1e-9
    assert all(s == "softened: object_pose (rotation)" for _, _, s in rec[20:])
    k = Pin(robot, q)
    left = pin.log3(goal.rotation @ k.R.T)
    assert float(np.linalg.norm(left)) > math.radians(yaw - 6.0)  # far from reached
    assert math.radians(4.0) < rec[-1][1] < math.radians(yaw)
    # the reported error, after one more step at rest: pinocchio's, to 1e-9
    ctrl.step(q)
    np.testing.assert_allclose(pose.error[3:], left, atol=1e-9)
    np.testing.assert_allclose(pose.error[:3], goal.translation - k.p, atol=1e-9)
    # first-order optimality: (J_r N)ᵀ e_r ≈ 0 with N the null space of [J_c; J_p]
    N = null_space(np.vstack((k.J_c, k.J[:3])))
    assert np.all(np.minimum(q - robot.lower, robot.upper - q) > 0.05)
    gradient = (k.J[3:] @ N).T @ left
    assert np.linalg.norm(gradient) <= 1e-3 * np.linalg.norm(k.J[3:] @ N) * np.linalg.norm(left)


def test_without_the_position_first_the_turn_drags_the_object_away() -> None:
    """The old behaviour (the whole pose softened at once, 1 rad weighing as 1 m, no
    singularity-robust damping): at 11° the object ends 4.7 cm from its position target."""
    robot, q, pose, ctrl = _app("object_pose", sr_damping=0.0, length=1.0)
    assert isinstance(pose, ObjectPoseTask)
    pose.yields = None  # soften the whole task at once
    start = pose.obj.initial
    goal = pin.SE3(pin.exp3(np.array([0.0, 0.0, math.radians(11.0)])) @ start.rotation,
                   start.translation)  # fmt: skip
    for _ in range(300):
        _follow_pose(pose, goal)
        q = ctrl.step(q).q
    drift = float(np.linalg.norm(Pin(robot, q).p - start.translation))
    assert 0.045 < drift < 0.05


def test_a_pose_whose_position_cannot_hold_is_softened_whole() -> None:
    """The position target 20 cm away too: the rotation-only softening is infeasible, so the whole
    task is softened (status "softened: object_pose")."""
    _, q, pose, ctrl = _app("object_pose")
    assert isinstance(pose, ObjectPoseTask)
    start = pose.obj.initial
    pose.set_target(pin.SE3(start.rotation, start.translation + np.array([0.2, 0.0, 0.0])))
    res = ctrl.step(q)
    assert res.softened == ("object_pose",)
    assert pose.hard and not pose.yielded  # restored after the step


def test_the_rotation_only_softening_keeps_the_position_rows_hard() -> None:
    """At the first softened step of the 11° turn: the QP's equality rows hold J_c and the pose's
    position rows J_p (pinocchio's), the rotation rows are in the cost with weight 1000 L²:
    H = 1000 L² J_rᵀJ_r + w_c I + (λ + μ + μ_s) I, μ and μ_s from the rotation error alone."""
    robot, q, pose, ctrl = _app("object_pose")
    assert isinstance(pose, ObjectPoseTask)
    start = pose.obj.initial
    goal = pin.SE3(pin.exp3(np.array([0.0, 0.0, math.radians(11.0)])) @ start.rotation,
                   start.translation)  # fmt: skip
    for _ in range(200):
        _follow_pose(pose, goal)
        res = ctrl.step(q)
        if res.softened:
            break
        q = res.q
    assert res.softened == ("object_pose (rotation)",)
    k = Pin(robot, q)
    A = res._view("rows")[-9:, :12]  # the equalities come last in daqp's rows: J_c, then J_p
    np.testing.assert_allclose(A[:6], k.J_c, atol=1e-12)
    np.testing.assert_allclose(A[6:], k.J[:3], atol=1e-12)
    e_r = pin.log3(pose.target.rotation @ k.R.T)
    w = ctrl.soften_weight * pose.length**2
    mu = 0.1 * w * float(e_r @ e_r) + SR_DAMPING * w * float(np.linalg.norm(e_r))
    crit = float(ctrl.task("joint_limit_criterion").weight)
    H = w * k.J[3:].T @ k.J[3:] + (crit + ctrl.damping + mu) * np.eye(12)
    np.testing.assert_allclose(res._view("H"), H, rtol=0, atol=1e-9 * np.abs(H).max())


def test_the_barrier_still_keeps_the_arms_off_their_singularity() -> None:
    """The singularity barrier (controller.singularity_barrier, off by default) with the damping:
    the drag keeps each arm's σ_min ≥ 0.02 (pinocchio) and settles as well."""
    sc = spec.load("point_to_point", ["controller.singularity_barrier=0.02"])
    sc = replace(sc, controller=replace(sc.controller, on_conflict="soften"))
    robot, q = runner.build_robot(sc)
    task, _, _ = runner.build_task(sc, robot)
    task.configure(weight=1.0, gain=1.0, lm_damping=0.1)
    ctrl = runner.build_controller(sc, robot, task)
    assert any(isinstance(c, SingularityBarrier) for c in ctrl.constraints)
    assert isinstance(task, ObjectPointTask)
    goal = task.obj.initial.translation + DRAG
    qdots, sigmas = [], []
    for _ in range(250):
        _follow(task, goal)
        res = ctrl.step(q)
        q = res.q
        qdots.append(res.qdot)
        sigmas.append(Pin(robot, q).sigma_arms)
    assert min(min(s) for s in sigmas) >= 0.02 - 1e-4  # linearised over one step
    assert reversals(np.array(qdots[-100:])).max() <= 5


def _robots() -> list[Robot]:
    out = [runner.build_robot(spec.load("point_to_point"))[0]]
    out.append(runner.build_robot(spec.load("passive_grasp_6dof"))[0])
    with contextlib.suppress(spec.ScenarioError):  # unless example-robot-data is not installed
        out.append(runner.build_robot(spec.load("talos_lift"))[0])
    return out


@pytest.mark.parametrize("robot", _robots(), ids=lambda r: r.name)
def test_the_barrier_gradient_is_exact(robot: Robot) -> None:
    """The barrier's rows (∂σ_min/∂q of each arm, two cumulative sums over the chain) against
    central differences of σ_min computed here with pinocchio and numpy, to 1e-9 (measured 6e-11
    to 8e-11), on the NAO, the passive-grasp NAO and TALOS's 7-DOF arms."""
    rng = np.random.default_rng(3)
    q = robot.q_grasp + rng.normal(0.0, 0.1, robot.nq)
    barrier = SingularityBarrier(robot)
    chain = ClosedChain(robot)
    chain.update(q)
    C, lower, upper = np.zeros((2, robot.nq)), np.zeros(2), np.zeros(2)
    barrier.rows(chain, DT, C, lower, upper)
    split = loop_chains(robot)
    frames = [robot.model.getFrameId(f) for f in robot.loop_frames]

    def sigmas(x: np.ndarray) -> np.ndarray:
        data = robot.model.createData()
        pin.computeJointJacobians(robot.model, data, x)
        pin.updateFramePlacements(robot.model, data)
        return np.array([
            np.linalg.svd(pin.getFrameJacobian(robot.model, data, f, LWA)[:, list(cols)],
                          compute_uv=False)[-1]
            for f, cols in zip(frames, (split.a, split.b), strict=True)
        ])  # fmt: skip

    h = 1e-6
    fd = np.column_stack(
        [(sigmas(q + h * e) - sigmas(q - h * e)) / (2 * h) for e in np.eye(robot.nq)]
    )
    assert np.abs(C - fd).max() <= 1e-9
    np.testing.assert_allclose(barrier.sigma, sigmas(q), rtol=1e-12)
    np.testing.assert_allclose(lower, 0.1 * (barrier.threshold - barrier.sigma) / DT, rtol=1e-12)
