"""The link orientation task (qpctrl/tasks/link_orientation.py) against independent computations.

The error is recomputed from pinocchio's own forward kinematics, log₃ and exp₃ on a data of the
test's; the Jacobians against central differences of the orientation and of the error along random
joint velocities; what a hard task keeps against the Lie-group bound of a step's remainder; the
soft task's trade and the feed-forward on the NAO T14 (10 joints, a 6-row loop: 4 DOF of motion).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

import qpctrl
from qpctrl.control import Controller
from qpctrl.errors import InfeasibleError
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot
from qpctrl.tasks import LinkOrientationTask, ObjectFrame, ObjectPointTask
from qpctrl.tasks.link_orientation import ANTIPODE, LOST_AXIS, plane_basis
from qpctrl.tasks.trajectory import Segment, Trajectory

DT = 0.01
#: the alignment argument of the parametrised tests (None: the whole orientation)
Align = tuple[tuple[float, float, float], None] | None
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
H = 1e-6  # the central differences' step (rad)

pytestmark = [
    pytest.mark.filterwarnings("ignore::UserWarning"),
    pytest.mark.filterwarnings("ignore::PendingDeprecationWarning"),
]


@pytest.fixture(scope="module")
def nao() -> Robot:
    return qpctrl.load("nao_t14")


@pytest.fixture(scope="module")
def passive() -> Robot:
    """The NAO with a passive joint at each grasp (12 joints): 6 DOF of closed-chain motion."""
    return qpctrl.load("nao_t14_passive_grasp")


# -- independent kinematics ---------------------------------------------------------------------
def rotation(robot: Robot, q: np.ndarray, frame: str) -> np.ndarray:
    """The frame's orientation at q (frame-0 axes), from pinocchio's forward kinematics."""
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return np.array(data.oMf[robot.model.getFrameId(frame)].rotation)


def angular_jacobian(robot: Robot, q: np.ndarray, frame: str) -> np.ndarray:
    """⁰J_ω of the frame at q (the angular rows of its LOCAL_WORLD_ALIGNED Jacobian)."""
    data = robot.model.createData()
    J = pin.computeFrameJacobian(robot.model, data, q, robot.model.getFrameId(frame), LWA)
    return np.array(J[3:])


def gripper_midpoint(robot: Robot, q: np.ndarray) -> np.ndarray:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    a, b = (data.oMf[robot.model.getFrameId(f)].translation for f in ("r_gripper", "l_gripper"))
    return np.asarray(0.5 * (a + b))


def angle(a: np.ndarray, d: np.ndarray) -> float:
    """The angle between two unit vectors (atan2: accurate near 0 and π)."""
    return float(np.arctan2(np.linalg.norm(np.cross(a, d)), a @ d))


def near_grasp(robot: Robot, rng: np.random.Generator, spread: float = 0.2) -> np.ndarray:
    """q_grasp plus uniform offsets in ±spread rad, kept 1 mrad inside the limits."""
    q = robot.q_grasp + rng.uniform(-spread, spread, robot.nq)
    return np.asarray(np.clip(q, robot.lower + 1e-3, robot.upper - 1e-3))


def fill(task: LinkOrientationTask, robot: Robot, q: np.ndarray) -> tuple[np.ndarray, ...]:
    """(e, J, v*) of the task at q, through a chain of the test's own."""
    chain = ClosedChain(robot)
    chain.update(q)
    J, v = np.zeros((task.dim, robot.nq)), np.zeros(task.dim)
    task.fill(chain, DT, J, v)
    return task.error.copy(), J, v


def error_at(task: LinkOrientationTask, robot: Robot, q: np.ndarray) -> np.ndarray:
    return fill(task, robot, q)[0]


def perpendicular(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    p = np.cross(v, rng.normal(size=3))
    return np.asarray(p / np.linalg.norm(p))


# -- the error ----------------------------------------------------------------------------------
def test_whole_error_is_the_rotation_onto_the_target(nao: Robot) -> None:
    rng = np.random.default_rng(1)
    task = LinkOrientationTask(nao, "RWristYaw", gain=0.5)
    # the default target: the frame's orientation at the grasp
    np.testing.assert_allclose(task.target, rotation(nao, nao.q_grasp, "RWristYaw"), atol=1e-15)
    assert task.dim == 3 and task.unit == "rad" and not task.aligned
    for _ in range(5):
        q = near_grasp(nao, rng)
        R = rotation(nao, q, "RWristYaw")
        R_ref = pin.exp3(rng.uniform(-1.0, 1.0, 3)) @ R
        omega = rng.normal(size=3)
        task.set_target(pin.SE3(R_ref, rng.normal(size=3)), omega)  # (an SE3: its rotation)
        e, J, v = fill(task, nao, q)
        np.testing.assert_allclose(e, pin.log3(R_ref @ R.T), atol=1e-12)
        np.testing.assert_allclose(pin.exp3(e) @ R, R_ref, atol=1e-12)  # e turns R onto R_ref
        np.testing.assert_allclose(J, angular_jacobian(nao, q, "RWristYaw"), atol=1e-12)
        np.testing.assert_allclose(v, omega + 0.5 / DT * e, atol=1e-9)
        assert task.error_norm() == pytest.approx(np.linalg.norm(pin.log3(R.T @ R_ref)), abs=1e-12)
    assert task.error_parts() == [("", slice(0, 3), "rad")]
    assert "RWristYaw_orientation" in repr(task) and "dim=3" in repr(task)


def test_alignment_error_is_the_angle_between_the_axes(nao: Robot) -> None:
    rng = np.random.default_rng(2)
    for _ in range(6):
        q = near_grasp(nao, rng)
        axis = rng.normal(size=3)
        d = rng.normal(size=3)
        task = LinkOrientationTask(nao, "r_gripper", align=(3.0 * axis, d), gain=0.7)
        u, w = axis / np.linalg.norm(axis), d / np.linalg.norm(d)
        assert task.link_axis is not None
        np.testing.assert_allclose(task.link_axis, u, atol=1e-15)
        np.testing.assert_allclose(task.target, w, atol=1e-15)
        B = task.basis
        np.testing.assert_allclose(B @ B.T, np.eye(2), atol=1e-15)
        assert np.linalg.det(np.vstack([B, w])) == pytest.approx(1.0, abs=1e-12)
        a = rotation(nao, q, "r_gripper") @ u
        e, _, v = fill(task, nao, q)
        assert np.linalg.norm(e) == pytest.approx(angle(a, w), abs=1e-12)
        turn = B.T @ e  # the world rotation vector of the error
        np.testing.assert_allclose(pin.exp3(turn) @ a, w, atol=1e-12)  # turns a onto d
        assert abs(turn @ a) < 1e-12 and abs(turn @ w) < 1e-12  # the shortest turn
        np.testing.assert_allclose(v, 0.7 / DT * e, atol=1e-9)
    assert task.dim == 2 and task.aligned
    assert task.error_parts() == [("", slice(0, 2), "rad")]
    assert "align=" in repr(task)
    # for d = ±z the rows are the turns about the world's x and y
    np.testing.assert_allclose(plane_basis(np.array([0.0, 0.0, 1.0])), np.eye(3)[:2], atol=0)
    np.testing.assert_allclose(plane_basis(np.array([0.0, 0.0, -1.0])), [[-1, 0, 0], [0, 1, 0]])


def test_alignment_targets(nao: Robot) -> None:
    """The direction: as given, the axis's at the grasp, or the axis under a target rotation."""
    R0 = rotation(nao, nao.q_grasp, "RWristYaw")
    task = LinkOrientationTask(nao, "RWristYaw", align=((0, 0, 2), None))
    np.testing.assert_allclose(task.target, R0[:, 2], atol=1e-15)
    R = pin.exp3(np.array([0.3, -0.2, 0.1]))
    task.set_target(R)
    np.testing.assert_allclose(task.target, R[:, 2], atol=1e-15)
    task.set_target(pin.SE3(R.T, np.zeros(3)), omega=(0.0, 0.0, 0.5))
    np.testing.assert_allclose(task.target, R.T[:, 2], atol=1e-15)
    np.testing.assert_allclose(task.target_velocity, [0.0, 0.0, 0.5])
    task.set_target([0.0, 0.0, -5.0])  # (a direction: no velocity, the feed-forward is reset)
    np.testing.assert_allclose(task.target, [0.0, 0.0, -1.0])
    np.testing.assert_allclose(task.target_velocity, 0.0)
    np.testing.assert_allclose(task.basis, [[-1, 0, 0], [0, 1, 0]])
    whole = LinkOrientationTask(nao, "RWristYaw", target=R)
    np.testing.assert_allclose(whole.target, R, atol=1e-15)
    aligned = LinkOrientationTask(nao, "RWristYaw", target=R, align=((1, 0, 0), None))
    np.testing.assert_allclose(aligned.target, R[:, 0], atol=1e-15)


def test_without_a_grasp_posture_the_first_step_sets_the_target(nao: Robot) -> None:
    robot = dataclasses.replace(nao, q_grasp=np.zeros(0))
    q = near_grasp(nao, np.random.default_rng(3))
    for align in (None, ((0.0, 1.0, 0.0), None)):
        task = LinkOrientationTask(robot, "RElbowRoll", align=align)
        e, _, v = fill(task, robot, q)
        assert np.abs(e).max() < 1e-15 and np.abs(v).max() < 1e-12
        R = rotation(nao, q, "RElbowRoll")
        np.testing.assert_allclose(task.target, R if align is None else R[:, 1], atol=1e-15)


# -- the Jacobians ------------------------------------------------------------------------------
def test_whole_jacobian_is_the_rate_of_the_orientation(nao: Robot) -> None:
    """J q̇ = ω, by central differences of R along q̇; and −∂e/∂q = J where e = 0 (elsewhere
    ė = −ω + ½ ω × e + O(‖e‖²): J is the rate of R, not of e; see the module)."""
    rng = np.random.default_rng(4)
    for frame in ("RWristYaw", "r_gripper", "LElbowRoll"):
        task = LinkOrientationTask(nao, frame)
        for _ in range(4):
            q = near_grasp(nao, rng)
            qdot = rng.normal(size=nao.nq)
            qdot /= np.linalg.norm(qdot)
            _, J, _ = fill(task, nao, q)
            Rp, Rm = (rotation(nao, q + s * H * qdot, frame) for s in (1.0, -1.0))
            omega = pin.log3(Rp @ Rm.T) / (2 * H)
            np.testing.assert_allclose(J @ qdot, omega, atol=1e-6)
            task.set_target(rotation(nao, q, frame))  # e = 0 here
            de = (error_at(task, nao, q + H * qdot) - error_at(task, nao, q - H * qdot)) / (2 * H)
            np.testing.assert_allclose(de, -J @ qdot, atol=1e-6)


@pytest.mark.parametrize("degrees", [0.0, 1.0, 30.0, 90.0, 150.0, 179.0])
def test_alignment_jacobian_is_the_errors_derivative(nao: Robot, degrees: float) -> None:
    """J = −∂e/∂q of the alignment at any angle from its target (exact, not only near it)."""
    rng = np.random.default_rng(int(degrees) + 5)
    for _ in range(3):
        q = near_grasp(nao, rng)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        a = rotation(nao, q, "RWristYaw") @ axis
        d = pin.exp3(np.radians(degrees) * perpendicular(a, rng)) @ a
        task = LinkOrientationTask(nao, "RWristYaw", align=(axis, d))
        e, J, _ = fill(task, nao, q)
        assert np.linalg.norm(e) == pytest.approx(np.radians(degrees), abs=1e-9)
        qdot = rng.normal(size=nao.nq)
        qdot /= np.linalg.norm(qdot)
        de = (error_at(task, nao, q + H * qdot) - error_at(task, nao, q - H * qdot)) / (2 * H)
        np.testing.assert_allclose(de, -J @ qdot, atol=1e-6)
        # a turn about the link's own axis is free: the joint motion with ω = a has J q̇ = 0
        Jw = angular_jacobian(nao, q, "RWristYaw")
        spin = np.linalg.lstsq(Jw, a, rcond=None)[0]
        np.testing.assert_allclose(Jw @ spin, a, atol=1e-12)
        np.testing.assert_allclose(J @ spin, 0.0, atol=1e-12)
        # its singular values: 1 and θ/sin θ on the turns orthogonal to a (the module's claim)
        theta = np.radians(degrees)
        M = J @ np.linalg.pinv(Jw) @ np.linalg.svd(np.outer(a, a))[2][1:].T  # on a's plane
        stretch = 1.0 if theta == 0.0 else theta / np.sin(theta)
        np.testing.assert_allclose(np.linalg.svd(M, compute_uv=False), [stretch, 1.0], rtol=1e-9)


def test_alignment_opposite_its_target(nao: Robot) -> None:
    """Within sin θ < ANTIPODE of 180°: e = θ B u still, the rows of the turn B ⁰J_ω (bounded);
    at 180° itself (u lost in rounding) the turn about b₁; outside the band the exact rows."""
    rng = np.random.default_rng(6)
    q = near_grasp(nao, rng)
    axis = np.array([0.0, 0.0, 1.0])
    a = rotation(nao, q, "RWristYaw") @ axis
    Jw = angular_jacobian(nao, q, "RWristYaw")
    for sin in (0.0, 1e-12, 1e-6, 0.5 * ANTIPODE):
        d = -a if sin == 0.0 else pin.exp3((np.pi - np.arcsin(sin)) * perpendicular(a, rng)) @ a
        task = LinkOrientationTask(nao, "RWristYaw", align=(axis, d))
        e, J, v = fill(task, nao, q)
        assert np.linalg.norm(e) == pytest.approx(angle(a, task.target), abs=1e-12)
        assert np.linalg.norm(e) == pytest.approx(np.pi - np.arcsin(sin), abs=1e-9)
        np.testing.assert_allclose(J, task.basis @ Jw, atol=1e-12)
        assert np.all(np.isfinite(v))
        if sin < LOST_AXIS:
            assert e[1] == 0.0  # the turn about b₁
        # ω = e/dt held for dt turns a onto d (to the rounding of u where it is lost)
        turned = pin.exp3(task.basis.T @ e) @ a
        np.testing.assert_allclose(turned, task.target, atol=1e-12 if sin >= 1e-6 else 1e-9)
    d = pin.exp3((np.pi - np.arcsin(2.0 * ANTIPODE)) * perpendicular(a, rng)) @ a
    task = LinkOrientationTask(nao, "RWristYaw", align=(axis, d))
    e, J, _ = fill(task, nao, q)
    assert np.abs(J).max() > 100.0 * np.abs(task.basis @ Jw).max()  # θ/sin θ ≈ 1570 on a row
    qdot = rng.normal(size=nao.nq)
    qdot /= np.linalg.norm(qdot)
    de = (error_at(task, nao, q + H * qdot) - error_at(task, nao, q - H * qdot)) / (2 * H)
    np.testing.assert_allclose(de, -J @ qdot, rtol=1e-6, atol=1e-6 * np.abs(J @ qdot).max())


# -- in the controller --------------------------------------------------------------------------
def remainder_bound(dq: np.ndarray) -> float:
    """½ ‖Δq‖₁²: a bound of the second-order remainder of a step Δq of a chain of unit revolute
    axes, R(q + Δq) = exp(J_ω Δq + r) R(q), ‖r‖ ≤ ½ Σ_{i<j} |Δq_i Δq_j| ‖z_i × z_j‖ + O(Δq³)
    (Baker-Campbell-Hausdorff): what a hard task, J Δq = e, leaves after a step."""
    return 0.5 * float(np.abs(dq).sum()) ** 2


def move(
    robot: Robot,
    tasks: tuple[ObjectPointTask, LinkOrientationTask],
    offset: tuple[float, float, float],
    steps: int,
    duration: float = 1.0,
) -> tuple[Controller, list[np.ndarray], list[float]]:
    """The object point led by ``offset`` (m) in ``duration`` s (min-jerk), then held: the
    configurations, and the link's independent error after each step (angle to the target, rad)."""
    point, task = tasks
    ctrl = Controller(robot, [point, task], dt=DT)
    p0 = point.target.copy()
    traj = Trajectory([Segment(p0, p0 + np.array(offset), duration, 1.0)])
    q = robot.q_grasp.copy()
    qs, errors = [q], []
    for k in range(steps):
        p, v = traj(k * DT)[:2]
        point.set_target(p, v)
        R_before = rotation(robot, q, task.frame)
        res = ctrl.step(q)
        assert res.status == "solved" and res.violation == 0.0
        assert np.all(res.q >= robot.lower) and np.all(res.q <= robot.upper)
        assert np.all(np.abs(res.qdot) <= robot.velocity_limit + 1e-12)
        # the task's error as the step reported it: the angle at the step's start
        e_before = (
            angle(R_before @ task.link_axis, task.target)
            if task.aligned
            else np.linalg.norm(pin.log3(task.target @ R_before.T))
        )
        assert res.task_errors[task.name] == pytest.approx(e_before, abs=1e-12)
        q = res.q
        R = rotation(robot, q, task.frame)
        errors.append(
            angle(R @ task.link_axis, task.target)
            if task.aligned
            else float(np.linalg.norm(pin.log3(task.target @ R.T)))
        )
        qs.append(q)
    assert ctrl.python_reason == ""  # its compiled counterpart ran (tests/test_compiled.py)
    return ctrl, qs, errors


def test_hard_orientation_holds_while_the_object_moves(nao: Robot) -> None:
    """The right hand's whole orientation hard, the object point soft, led 3 cm up. The hand
    holds the object rigidly: its orientation is the object's, and the closure (6 rows) and the
    orientation (3) leave the 10 joints 1 DOF: the object goes up 3 cm but 4.5 mm forward. The
    hard rows hold the orientation to the step's second-order remainder: 2.6e-5 rad at the move's
    fastest (5.6 cm/s), 7.2e-7 rad for the same move in 6 s, 1e-16 once the object is still."""
    chain = ClosedChain(nao)
    chain.update(nao.q_grasp)
    rows = np.vstack([chain.J_c, angular_jacobian(nao, nao.q_grasp, "RWristYaw")])
    assert np.linalg.matrix_rank(rows) == 9  # 1 DOF left
    point = ObjectPointTask(ObjectFrame(nao), priority="soft")
    task = LinkOrientationTask(nao, "RWristYaw", priority="hard")
    _, qs, errors = move(nao, (point, task), (0.0, 0.0, 0.03), 200)
    for k, err in enumerate(errors):  # the linearisation's remainder only, never first order
        assert err <= remainder_bound(qs[k + 1] - qs[k]) + 1e-13, k
    assert max(errors) < 5e-5  # (2.6e-5 rad at 5.6 cm/s, the move's fastest)
    assert max(errors[-50:]) < 1e-12  # once the object is still
    # second order in the speed: the same move in 6 s keeps it below 1e-6 rad, 36 times smaller
    point = ObjectPointTask(ObjectFrame(nao), priority="soft")
    slow = move(
        nao, (point, LinkOrientationTask(nao, "RWristYaw", priority="hard")), (0, 0, 0.03), 650, 6.0
    )[2]
    assert max(slow) < 1e-6  # (7.2e-7 rad)
    assert 30.0 < max(errors) / max(slow) < 42.0
    moved = gripper_midpoint(nao, qs[-1]) - gripper_midpoint(nao, qs[0])
    assert moved[2] == pytest.approx(0.03, abs=5e-4)
    assert 3e-3 < np.linalg.norm(moved[:2]) < 6e-3  # what the 1 DOF allows
    # (moving the object hard as well asks 6 rows of the 4 DOF: refused, naming both tasks)
    held = ObjectPointTask(ObjectFrame(nao), priority="hard")
    ctrl = Controller(nao, [held, task], dt=DT)
    held.set_target(held.target + np.array([0.0, 0.0, 1e-3]))
    task.set_target(rotation(nao, nao.q_grasp, "RWristYaw"))
    with pytest.raises(InfeasibleError) as info:
        ctrl.step(nao.q_grasp)
    assert any(task.name in c for c in info.value.conflicts)
    assert any(held.name in c for c in info.value.conflicts)


def test_hard_alignment_keeps_the_axis_while_the_hand_turns_about_it(passive: Robot) -> None:
    """The object point hard, led 3 cm up, and the right hand's z axis hard on its direction at
    the grasp (passive grasp joints: 6 DOF, 5 rows): the axis stays on it while the hand turns
    about it."""
    point = ObjectPointTask(ObjectFrame(passive), priority="hard")
    task = LinkOrientationTask(passive, "RWristYaw", priority="hard", align=((0, 0, 1), None))
    _, qs, errors = move(passive, (point, task), (0.0, 0.0, 0.03), 200)
    for k, err in enumerate(errors):
        assert err <= remainder_bound(qs[k + 1] - qs[k]) + 1e-13, k
    assert max(errors) < 2e-5  # (9.6e-6 rad)
    assert max(errors[-50:]) < 1e-12
    slow_point = ObjectPointTask(ObjectFrame(passive), priority="hard")
    slow_task = LinkOrientationTask(passive, "RWristYaw", priority="hard", align=((0, 0, 1), None))
    slow = move(passive, (slow_point, slow_task), (0.0, 0.0, 0.03), 650, 6.0)[2]
    assert max(slow) < 1e-6  # (2.7e-7 rad: the same move in 6 s)
    moved = gripper_midpoint(passive, qs[-1]) - gripper_midpoint(passive, qs[0])
    np.testing.assert_allclose(moved, [0.0, 0.0, 0.03], atol=1e-5)
    # the hand turned about the kept axis: R_end R_startᵀ = exp(φ a), φ of 0.1 rad
    R0, R1 = rotation(passive, qs[0], "RWristYaw"), rotation(passive, qs[-1], "RWristYaw")
    turn = pin.log3(R1 @ R0.T)
    assert np.linalg.norm(turn) > 0.05
    np.testing.assert_allclose(np.cross(turn, task.target), 0.0, atol=1e-9)


@pytest.mark.parametrize("align", [None, ((0.0, 0.0, 1.0), None)], ids=["whole", "aligned"])
def test_soft_weight_trades_orientation_for_the_object(nao: Robot, align: Align) -> None:
    """Soft against the soft object point (3 + 3 or 2 rows on 4 DOF): the heavier the orientation,
    the smaller its error and the larger the object's, at the end of a 3 cm move."""
    results = []
    for weight in (0.01, 0.1, 1.0):
        point = ObjectPointTask(ObjectFrame(nao), priority="soft")
        task = LinkOrientationTask(nao, "RWristYaw", priority="soft", weight=weight, align=align)
        target = point.target + np.array([0.0, 0.0, 0.03])
        _, qs, errors = move(nao, (point, task), (0.0, 0.0, 0.03), 200)
        results.append((errors[-1], np.linalg.norm(gripper_midpoint(nao, qs[-1]) - target)))
    (o1, p1), (o2, p2), (o3, p3) = results
    assert o1 > 3.0 * o2 > 9.0 * o3 > 0.0  # (0.014, 0.0015, 1.5e-4 rad for the whole)
    assert p1 < p2 < p3 < 5e-3


@pytest.mark.parametrize("align", [None, ((1.0, 0.0, 0.0), None)], ids=["whole", "aligned"])
def test_feed_forward_tracks_a_turning_target(nao: Robot, align: Align) -> None:
    """A target turning at ω = 0.1 rad/s about z, hard: without its velocity the hand lags one
    step (the turn of the target in dt); with it, the step's remainder only."""
    omega = np.array([0.0, 0.0, 0.1])
    worst = []
    for fed in (False, True):
        point = ObjectPointTask(ObjectFrame(nao), priority="soft", weight=1e-3)
        task = LinkOrientationTask(nao, "RWristYaw", priority="hard", align=align)
        ctrl = Controller(nao, [point, task], dt=DT)
        R0 = rotation(nao, nao.q_grasp, "RWristYaw")
        q = nao.q_grasp.copy()
        errors = []
        for k in range(60):
            task.set_target(pin.exp3(omega * k * DT) @ R0, omega if fed else None)
            q = ctrl.step(q).q
            R, R_next = rotation(nao, q, "RWristYaw"), pin.exp3(omega * (k + 1) * DT) @ R0
            if align is None:
                errors.append(float(np.linalg.norm(pin.log3(R_next @ R.T))))
            else:
                errors.append(angle(R @ task.link_axis, R_next @ task.link_axis))
        worst.append(max(errors))
    axis = R0 @ np.array([1.0, 0.0, 0.0])
    lag = np.linalg.norm(omega) * DT if align is None else angle(pin.exp3(omega * DT) @ axis, axis)
    assert worst[0] == pytest.approx(lag, abs=1e-5)  # (1e-3 rad, 6.7e-4 for the x axis)
    assert worst[1] < 1e-5  # (3.8e-6 and 2.6e-6 rad)


# -- bad input ----------------------------------------------------------------------------------
def test_bad_input_is_refused_naming_the_field(nao: Robot) -> None:
    with pytest.raises(KeyError, match=r"hand\.frame: unknown frame 'RWristYow'.*'RWristYaw'"):
        LinkOrientationTask(nao, "RWristYow", name="hand")
    with pytest.raises(
        ValueError,
        match=r"^link_orientation\.frame: expected a frame or joint name of the model, got 7$",
    ):
        LinkOrientationTask(nao, 7)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"\.align\.link_axis: expected a non-zero vector"):
        LinkOrientationTask(nao, "RWristYaw", align=((0, 0, 0), (0, 0, 1)))
    with pytest.raises(ValueError, match=r"\.align\.world_direction: expected a non-zero vector"):
        LinkOrientationTask(nao, "RWristYaw", align=((0, 0, 1), (0.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match=r"\.align\.link_axis: expected finite numbers"):
        LinkOrientationTask(nao, "RWristYaw", align=((0, np.nan, 1), (0, 0, 1)))
    with pytest.raises(ValueError, match=r"\.align\.world_direction: expected finite numbers"):
        LinkOrientationTask(nao, "RWristYaw", align=((0, 0, 1), (0, np.inf, 1)))
    with pytest.raises(ValueError, match=r"\.align\.link_axis: expected shape \(3,\), got \(2,\)"):
        LinkOrientationTask(nao, "RWristYaw", align=((0, 1), (0, 0, 1)))
    with pytest.raises(ValueError, match=r"\.align: expected \(link_axis, world_direction\)"):
        LinkOrientationTask(nao, "RWristYaw", align=((0, 0, 1), (0, 0, 1), (1, 0, 0)))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"\.align: expected \(link_axis, world_direction\)"):
        LinkOrientationTask(nao, "RWristYaw", align="z")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"\.target: give the world direction in align or a "):
        LinkOrientationTask(nao, "RWristYaw", target=np.eye(3), align=((0, 0, 1), (0, 0, 1)))
    task = LinkOrientationTask(nao, "RWristYaw", name="hand")
    with pytest.raises(ValueError, match=r"hand\.target: expected a rotation .*\(shape \(2, 2\)\)"):
        task.set_target(np.eye(2))
    with pytest.raises(ValueError, match=r"hand\.target: expected a rotation matrix \(RᵀR = I"):
        task.set_target(2.0 * np.eye(3))
    with pytest.raises(ValueError, match=r"hand\.target: expected a rotation matrix .*det R = -1"):
        task.set_target(np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(ValueError, match=r"hand\.target: expected finite numbers"):
        task.set_target(np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match=r"hand\.target: expected a rotation .*got 'up'"):
        task.set_target("up")
    with pytest.raises(ValueError, match=r"hand\.target: expected a rotation .*shape \(3,\)"):
        task.set_target(np.array([0.0, 0.0, 1.0]))  # a direction: only for the alignment
    with pytest.raises(ValueError, match=r"hand\.target_velocity: expected shape \(3,\), got \(2,"):
        task.set_target(np.eye(3), omega=(0.0, 1.0))
    with pytest.raises(ValueError, match=r"hand\.target_velocity: expected finite numbers"):
        task.set_target(np.eye(3), omega=(0.0, np.nan, 1.0))
    with pytest.raises(ValueError, match=r"hand\.target_velocity: expected finite numbers"):
        task.target_velocity = (np.inf, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"hand\.weight: expected .* or 3 of them"):
        LinkOrientationTask(nao, "RWristYaw", name="hand", weight=np.ones(2))
    with pytest.raises(ValueError, match=r"hand\.gain: expected a finite number in \[0, 1\]"):
        LinkOrientationTask(nao, "RWristYaw", name="hand", gain=float("nan"))
    level = LinkOrientationTask(nao, "RWristYaw", name="level", align=((0, 0, 1), None))
    with pytest.raises(ValueError, match=r"level\.target: expected a non-zero vector"):
        level.set_target((0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"level\.target: expected a world direction \(3 numbers"):
        level.set_target((0.0, 1.0))
    with pytest.raises(ValueError, match=r"level\.target: expected a rotation matrix"):
        level.set_target(np.ones((3, 3)))
    # nothing refused was kept
    np.testing.assert_allclose(task.target, rotation(nao, nao.q_grasp, "RWristYaw"), atol=1e-15)
    np.testing.assert_allclose(task.target_velocity, 0.0)
    np.testing.assert_allclose(level.target, rotation(nao, nao.q_grasp, "RWristYaw")[:, 2])
