"""Tasks of the QP (tasks/*.py) against quantities computed here, independently of the library.

The object point is recomputed from pinocchio's forward kinematics of the two loop frames and the
fixed offsets of the object frame in each (taken at the grasp), averaged over the two chains; its
Jacobian is checked against central finite differences of that position. Every task's ``fill`` is
checked against the finite-difference Jacobian of its task quantity, the error x_ref − x and
v* = v_ff + gain · e / dt written out here.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pytest

from qpctrl.constraints import LinkHalfSpace
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot, load
from qpctrl.tasks import (
    DampingTask,
    JointLimitCriterion,
    LinkPoint,
    LinkPointTask,
    ObjectFrame,
    ObjectPointTask,
    ObjectPoseTask,
    PointOnPlaneTask,
    PostureTask,
    Task,
)

H = 1e-6  # finite-difference step (rad)
FD_TOL = 1e-6
DT = 0.02

MODELS = [("nao_t14", None), ("nao_t14_passive_grasp", "wrist")]
SEEDS = [0, 1, 2]


# -- independent kinematics ---------------------------------------------------------------------------
def _load(name: str, axis: str | None) -> Robot:
    return load(name) if axis is None else load(name, axis=axis)


def _closed(name: str, axis: str | None, seed: int) -> Robot:
    """The robot holding the object at a random configuration inside the limits."""
    base = _load(name, axis)
    rng = np.random.default_rng(seed)
    return base.grasp(base.random_configuration(rng, margin=0.1))


def _poses(robot: Robot, q: npt.ArrayLike, frames: list[str]) -> list[pin.SE3]:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, np.asarray(q, dtype=float))
    return [data.oMf[robot.model.getFrameId(f)].copy() for f in frames]


class IndependentObject:
    """The object frame (default placement: midpoint of the two grippers at the grasp, torso axes),
    fixed in both loop frames; its point and orientation seen through each chain."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self.frames = list(robot.loop_frames)
        ca, cb = robot.contacts or robot.loop_frames
        pa, pb = _poses(robot, robot.q_grasp, [ca, cb])
        self.placement = pin.SE3(np.eye(3), 0.5 * (pa.translation + pb.translation))
        oMa, oMb = _poses(robot, robot.q_grasp, self.frames)
        self.in_a = oMa.inverse() * self.placement
        self.in_b = oMb.inverse() * self.placement

    def through(self, q: npt.ArrayLike) -> tuple[pin.SE3, pin.SE3]:
        oMa, oMb = _poses(self.robot, q, self.frames)
        return oMa * self.in_a, oMb * self.in_b

    def point(self, q: npt.ArrayLike) -> np.ndarray:
        """Average of the object point seen through chain A and through chain B."""
        a, b = self.through(q)
        return np.asarray(0.5 * (a.translation + b.translation))

    def rotation(self, q: npt.ArrayLike) -> np.ndarray:
        """The orientation seen through chain A."""
        return np.asarray(self.through(q)[0].rotation)

    def fd_jacobian(self, q: npt.ArrayLike) -> np.ndarray:
        """[∂p/∂q; ½(ω_A + ω_B)] by central differences (frame-0 axes)."""
        q = np.asarray(q, dtype=float)
        n = q.size
        J = np.zeros((6, n))
        for i in range(n):
            dq = np.zeros(n)
            dq[i] = H
            ap, bp = self.through(q + dq)
            am, bm = self.through(q - dq)
            J[:3, i] = (
                0.5 * (ap.translation + bp.translation - am.translation - bm.translation)
            ) / (2 * H)
            wa = pin.log3(ap.rotation @ am.rotation.T)
            wb = pin.log3(bp.rotation @ bm.rotation.T)
            J[3:, i] = 0.5 * (wa + wb) / (2 * H)
        return J


def _fd(f: object, q: np.ndarray, rows: int) -> np.ndarray:
    """Central differences of a vector function f(q) (rows entries)."""
    assert callable(f)
    J = np.zeros((rows, q.size))
    for i in range(q.size):
        dq = np.zeros(q.size)
        dq[i] = H
        J[:, i] = (np.asarray(f(q + dq), dtype=float) - np.asarray(f(q - dq), dtype=float)) / (
            2 * H
        )
    return J


def _loop_jacobian(robot: Robot, q: np.ndarray) -> np.ndarray:
    """J_c = ⁰J_A − ⁰J_B (LOCAL_WORLD_ALIGNED) straight from pinocchio."""
    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, q)
    pin.updateFramePlacements(robot.model, data)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    a, b = (robot.model.getFrameId(f) for f in robot.loop_frames)
    return np.asarray(
        pin.getFrameJacobian(robot.model, data, a, lwa)
        - pin.getFrameJacobian(robot.model, data, b, lwa)
    )


def _fill(task: Task, chain: ClosedChain, n: int, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    J = np.full((task.dim, n), np.nan)
    v = np.full(task.dim, np.nan)
    task.fill(chain, dt, J, v)
    return J, v


def _chain(robot: Robot, q: np.ndarray) -> ClosedChain:
    chain = ClosedChain(robot)
    chain.update(q)
    return chain


# -- ObjectFrame -------------------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "axis"), MODELS)
@pytest.mark.parametrize("seed", SEEDS)
def test_object_frame_jacobian_matches_finite_differences(
    name: str, axis: str | None, seed: int
) -> None:
    robot = _closed(name, axis, seed)
    q = robot.q_grasp
    ref = IndependentObject(robot)
    obj = ObjectFrame(robot)
    obj.update(_chain(robot, q))
    # the default placement: midpoint of the grippers, torso axes
    np.testing.assert_allclose(obj.initial.translation, ref.placement.translation, atol=1e-12)
    np.testing.assert_allclose(obj.initial.rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(obj.position, ref.point(q), atol=1e-12)
    np.testing.assert_allclose(obj.rotation, ref.rotation(q), atol=1e-12)
    J_fd = ref.fd_jacobian(q)
    assert np.abs(obj.J[:3] - J_fd[:3]).max() <= FD_TOL
    assert np.abs(obj.J[3:] - J_fd[3:]).max() <= FD_TOL


@pytest.mark.parametrize(("name", "axis"), MODELS)
@pytest.mark.parametrize("seed", SEEDS)
def test_object_frame_off_closure_and_along_loop_motions(
    name: str, axis: str | None, seed: int
) -> None:
    """Off the closure the point is still the average of the two chains' points; along motions that
    keep the loop closed (null space of J_c) the object moves the same through either chain, and
    J_tsk gives the velocity of the point and the orientation through chain A alone."""
    robot = _closed(name, axis, seed)
    rng = np.random.default_rng(100 + seed)
    ref = IndependentObject(robot)
    q_open = robot.q_grasp + rng.normal(0.0, 0.02, robot.nq)
    obj = ObjectFrame(robot)
    chain = _chain(robot, q_open)
    obj.update(chain)
    np.testing.assert_allclose(obj.position, ref.point(q_open), atol=1e-12)
    assert np.abs(obj.J - ref.fd_jacobian(q_open)).max() <= FD_TOL

    q = robot.q_grasp
    chain.update(q)
    obj.update(chain)
    np.testing.assert_allclose(obj.position, ref.point(q), atol=1e-12)
    _, _, Vt = np.linalg.svd(_loop_jacobian(robot, q))
    null = Vt[len(robot.loop_rows) :].T  # loop-preserving directions (mobility columns)
    assert null.shape[1] >= 4
    for k in range(null.shape[1]):
        n = null[:, k]
        pa_p, _ = ref.through(q + H * n)
        pa_m, _ = ref.through(q - H * n)
        v_a = (pa_p.translation - pa_m.translation) / (2 * H)
        w_a = pin.log3(pa_p.rotation @ pa_m.rotation.T) / (2 * H)
        assert np.abs(obj.J[:3] @ n - v_a).max() <= FD_TOL
        assert np.abs(obj.J[3:] @ n - w_a).max() <= FD_TOL


def test_object_frame_shared_between_two_chains() -> None:
    robot = _closed("nao_t14", None, 0)
    ref = IndependentObject(robot)
    q1 = robot.q_grasp
    q2 = robot.q_grasp + 0.05
    obj = ObjectFrame(robot)
    point = LinkPoint(robot, "RForeArm")
    first, second = _chain(robot, q1), _chain(robot, q2)
    obj.update(first)
    point.update(first)
    obj.update(second)  # a different chain, at another q, that happens to have the same stamp
    point.update(second)
    (elbow,) = _poses(robot, q2, ["RForeArm"])
    assert np.abs(point.position - elbow.translation).max() <= 1e-12
    assert np.abs(obj.position - ref.point(q2)).max() <= 1e-12


# -- the object tasks ---------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", SEEDS)
def test_object_point_task_fill(seed: int) -> None:
    robot = _closed("nao_t14", None, seed)
    rng = np.random.default_rng(seed)
    ref = IndependentObject(robot)
    q = robot.q_grasp
    task = ObjectPointTask(ObjectFrame(robot), gain=0.3)
    np.testing.assert_allclose(task.target, ref.placement.translation, atol=1e-12)
    target = ref.point(q) + rng.normal(0.0, 0.01, 3)
    velocity = rng.normal(0.0, 0.05, 3)
    task.set_target(target, velocity)
    J, v = _fill(task, _chain(robot, q), robot.nq)
    assert np.abs(J - _fd(ref.point, q, 3)).max() <= FD_TOL
    e = target - ref.point(q)
    np.testing.assert_allclose(task.error, e, atol=1e-12)
    np.testing.assert_allclose(v, velocity + 0.3 * e / DT, atol=1e-10)
    assert task.error_norm() == pytest.approx(float(np.linalg.norm(e)), abs=1e-12)
    # no velocity given: no feed-forward
    task.set_target(target)
    _, v = _fill(task, _chain(robot, q), robot.nq)
    np.testing.assert_allclose(v, 0.3 * e / DT, atol=1e-10)


@pytest.mark.parametrize("seed", SEEDS)
def test_point_on_plane_task_fill(seed: int) -> None:
    robot = _closed("nao_t14", None, seed)
    rng = np.random.default_rng(10 + seed)
    ref = IndependentObject(robot)
    q = robot.q_grasp
    raw = rng.normal(size=3)
    u = raw / np.linalg.norm(raw)
    p = ref.point(q)
    d = float(u @ p) + 0.004
    task = PointOnPlaneTask(ObjectFrame(robot), normal=3.0 * raw, offset=d, gain=0.4)
    np.testing.assert_allclose(task.normal, u, atol=1e-15)
    J, v = _fill(task, _chain(robot, q), robot.nq)
    assert np.abs(J - _fd(lambda x: [u @ ref.point(x)], q, 1)).max() <= FD_TOL
    e = d - float(u @ p)
    assert task.error[0] == pytest.approx(e, abs=1e-12)
    assert v[0] == pytest.approx(0.4 * e / DT, abs=1e-10)
    # a moving, tilting plane: u̇ ⟂ u (a rotation of the normal) and ḋ; feed-forward ḋ − u̇ᵀp
    u_rate = np.cross(rng.normal(size=3), u)
    d_rate = 0.02
    task.set_plane(u, d, normal_rate=u_rate, offset_rate=d_rate)
    _, v = _fill(task, _chain(robot, q), robot.nq)
    assert v[0] == pytest.approx(d_rate - float(u_rate @ p) + 0.4 * e / DT, abs=1e-10)
    # h(t) = d(t) − u(t)ᵀp at fixed p: its rate is the feed-forward
    h_rate = ((d + H * d_rate - (u + H * u_rate) @ p) - (d - H * d_rate - (u - H * u_rate) @ p)) / (
        2 * H
    )
    assert d_rate - float(u_rate @ p) == pytest.approx(h_rate, abs=1e-8)
    # default offset: the plane through the object's initial point
    default = PointOnPlaneTask(ObjectFrame(robot), normal=u)
    assert default.offset == pytest.approx(float(u @ ref.placement.translation), abs=1e-12)
    through = PointOnPlaneTask(ObjectFrame(robot), normal=u)
    point = p + 0.01 * rng.normal(size=3)
    through.set_plane_through(2.0 * u, point)
    assert through.offset == pytest.approx(float(u @ point), abs=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_object_pose_task_fill(seed: int) -> None:
    robot = _closed("nao_t14_passive_grasp", "wrist", seed)
    rng = np.random.default_rng(20 + seed)
    ref = IndependentObject(robot)
    q = robot.q_grasp + rng.normal(0.0, 0.01, robot.nq)  # slightly open: the two chains differ
    task = ObjectPoseTask(ObjectFrame(robot), gain=0.25)
    p, R = ref.point(q), ref.rotation(q)
    target = pin.SE3(pin.exp3(rng.normal(0.0, 0.05, 3)) @ R, p + rng.normal(0.0, 0.01, 3))
    twist = rng.normal(0.0, 0.1, 6)
    task.set_target(target, twist)
    J, v = _fill(task, _chain(robot, q), robot.nq)
    assert np.abs(J - ref.fd_jacobian(q)).max() <= FD_TOL
    e = np.concatenate((target.translation - p, pin.log3(target.rotation @ R.T)))
    np.testing.assert_allclose(task.error, e, atol=1e-10)
    np.testing.assert_allclose(v, twist + 0.25 * e / DT, atol=1e-8)


@pytest.mark.parametrize(
    ("frame", "offset"), [("RForeArm", (0.02, -0.01, 0.005)), ("LElbowRoll", (0.0, 0.0, 0.0))]
)
def test_link_point_task_fill(frame: str, offset: tuple[float, float, float]) -> None:
    robot = load("nao_t14")
    rng = np.random.default_rng(3)
    q = robot.random_configuration(rng, margin=0.1)

    def point(x: np.ndarray) -> np.ndarray:
        (pose,) = _poses(robot, x, [frame])
        return np.asarray(pose.act(np.array(offset)))

    task = LinkPointTask(LinkPoint(robot, frame, offset), gain=0.5)
    assert task.name == f"{frame}_point"
    J, v = _fill(task, _chain(robot, q), robot.nq)
    assert np.abs(J - _fd(point, q, 3)).max() <= FD_TOL
    # without a target the point holds where it is when first used
    np.testing.assert_allclose(task.target, point(q), atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    target = point(q) + rng.normal(0.0, 0.01, 3)
    velocity = rng.normal(0.0, 0.1, 3)
    task.set_target(target, velocity)
    J, v = _fill(task, _chain(robot, q), robot.nq)
    e = target - point(q)
    np.testing.assert_allclose(task.error, e, atol=1e-12)
    np.testing.assert_allclose(v, velocity + 0.5 * e / DT, atol=1e-10)


def test_posture_task_fill() -> None:
    robot = load("nao_t14")
    rng = np.random.default_rng(4)
    q = robot.random_configuration(rng, margin=0.1)
    joints = ["RElbowRoll", "LShoulderPitch", "RWristYaw"]
    idx = [robot.joint_names.index(j) for j in joints]
    task = PostureTask(robot, joints=joints, gain=0.2)
    assert task.dim == 3
    np.testing.assert_allclose(task.target, robot.q_grasp[idx], atol=0.0)
    target = q[idx] + rng.normal(0.0, 0.1, 3)
    task.set_target(target)
    J, v = _fill(task, _chain(robot, q), robot.nq)
    assert np.abs(J - _fd(lambda x: x[idx], q, 3)).max() <= FD_TOL
    e = target - q[idx]
    np.testing.assert_allclose(task.error, e, atol=1e-15)
    np.testing.assert_allclose(v, 0.2 * e / DT, atol=1e-12)
    full = PostureTask(robot, target=np.zeros(robot.nq), gain=1.0)
    J, v = _fill(full, _chain(robot, q), robot.nq)
    np.testing.assert_allclose(J, np.eye(robot.nq), atol=0.0)
    np.testing.assert_allclose(v, -q / DT, atol=1e-12)


def test_damping_task_fill() -> None:
    robot = load("nao_t14")
    J, v = _fill(DampingTask(robot, weight=1e-4), _chain(robot, robot.q_grasp), robot.nq)
    np.testing.assert_allclose(J, np.eye(robot.nq), atol=0.0)
    np.testing.assert_allclose(v, 0.0, atol=0.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_joint_limit_criterion_classic(seed: int) -> None:
    robot = load("nao_t14_passive_grasp")
    rng = np.random.default_rng(30 + seed)
    q = robot.random_configuration(rng, margin=0.05)
    lo, hi = robot.lower, robot.upper
    mid, span = 0.5 * (lo + hi), hi - lo
    gain = 0.05
    crit = JointLimitCriterion(robot, gain=gain, name="jlc", kind="classic", max_step=0.1)
    assert crit.secondary
    # φ(q) = Σ ((q − q̄) / Δ)²  (Liégeois), written out here
    phi = float(np.sum(((q - mid) / span) ** 2))
    assert crit.value(q) == pytest.approx(phi, rel=1e-12)
    grad = crit.gradient(q)
    assert np.abs(grad - _fd(lambda x: [crit.value(x)], q, 1)[0]).max() <= FD_TOL
    J, v = _fill(crit, _chain(robot, q), robot.nq)
    step = -gain * phi * grad / float(grad @ grad)  # the Newton step for the fraction gain of φ
    if np.abs(step).max() > 0.1:
        step *= 0.1 / np.abs(step).max()
    np.testing.assert_allclose(crit.Z, step / DT, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(v, step / DT, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(crit.error, -grad, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(J, np.eye(robot.nq), atol=0.0)
    for s in (1e-4, 1e-2, 1.0):  # moving along Z decreases φ
        assert crit.value(q + s * DT * crit.Z) < crit.value(q)
    # restricted to some joints: the others get no gradient
    part = JointLimitCriterion(robot, joints=["RElbowRoll", "LGrasp"], name="jlc2", kind="classic")
    g = part.gradient(q)
    keep = [robot.joint_names.index("RElbowRoll"), robot.joint_names.index("LGrasp")]
    others = np.setdiff1d(np.arange(robot.nq), keep)
    np.testing.assert_allclose(g[others], 0.0, atol=0.0)
    np.testing.assert_allclose(g[keep], 2.0 * (q - mid)[keep] / span[keep] ** 2, rtol=1e-12)


def _zghal_written_out(q: np.ndarray, lo: np.ndarray, hi: np.ndarray, zone: float) -> float:
    """The steep criterion written out from its definition, joint by joint (a loop on purpose)."""
    total = 0.0
    for qi, a, b in zip(q, lo, hi, strict=True):
        span = b - a

        def z(x: float, a: float = a, b: float = b, span: float = span) -> float:
            return span * span / (4.0 * (b - x) * (x - a))

        def dz(x: float, a: float = a, b: float = b, span: float = span) -> float:
            return span * span * (2.0 * x - a - b) / (4.0 * (b - x) ** 2 * (x - a) ** 2)

        edge = b - zone * span if qi > 0.5 * (a + b) else a + zone * span
        if abs(qi - 0.5 * (a + b)) > abs(edge - 0.5 * (a + b)):
            total += z(qi) - z(edge) - dz(edge) * (qi - edge)
    return total


@pytest.mark.parametrize("seed", SEEDS)
def test_joint_limit_criterion_steep(seed: int) -> None:
    """The default criterion (Zghal's, acting within 20 % of the range of each limit): its value
    written out, its gradient against finite differences, zero and flat at the zone's edge, the
    Newton step capped, and the step moves the joint nearest a limit away from it."""
    robot = load("nao_t14")
    rng = np.random.default_rng(40 + seed)
    lo, hi = robot.lower, robot.upper
    span = hi - lo
    crit = JointLimitCriterion(robot, name="jl")
    assert crit.kind == "steep" and crit.gain == 0.3 and crit.zone == 0.2
    q = robot.random_configuration(rng, margin=0.05)
    j = int(rng.integers(robot.nq))
    q[j] = hi[j] - 0.05 * span[j]  # one joint deep in its upper zone
    assert crit.value(q) == pytest.approx(_zghal_written_out(q, lo, hi, 0.2), rel=1e-12)
    grad = crit.gradient(q)
    fd = _fd(lambda x: [crit.value(x)], q, 1)[0]
    assert np.abs(grad - fd).max() <= 1e-5 * max(1.0, float(np.abs(grad).max()))
    assert grad[j] > 0.0  # φ grows towards the upper limit
    _fill(crit, _chain(robot, q), robot.nq)
    step = -crit.gain * crit.value(q) * grad / float(grad @ grad)
    if np.abs(step).max() > crit.max_step:
        step *= crit.max_step / np.abs(step).max()
    np.testing.assert_allclose(crit.Z * DT, step, rtol=1e-12, atol=1e-15)
    assert crit.Z[j] < 0.0 and np.abs(crit.Z * DT).max() <= crit.max_step * (1 + 1e-12)
    # at the middle, and at the zone's edge: no value, no slope (C¹)
    middle = 0.5 * (lo + hi)
    assert crit.value(middle) == 0.0 and not crit.gradient(middle).any()
    edge = middle.copy()
    edge[j] = hi[j] - 0.2 * span[j]
    for h in (1e-4, 1e-6):
        inside = edge.copy()
        inside[j] += h
        assert 0.0 < crit.value(inside) < 1e3 * h * h  # second order: the slope is 0 at the edge
    _fill(crit, _chain(robot, middle), robot.nq)
    assert not crit.Z.any()  # nothing near a limit: no self-motion
    at = q.copy()
    at[j] = hi[j]
    assert crit.value(at) == math.inf and crit.gradient(at)[j] > 0.0
    with pytest.raises(ValueError, match=r"jl\.kind: expected 'steep' or 'classic', got 'stepe'"):
        JointLimitCriterion(robot, name="jl", kind="stepe")
    with pytest.raises(ValueError, match=r"jl\.zone"):
        JointLimitCriterion(robot, name="jl", zone=0.7)


# -- bad inputs ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def nao() -> Robot:
    return load("nao_t14")


@pytest.mark.parametrize(
    "bad",
    [
        [np.nan, 0.0, 0.0],
        [0.0, np.inf, 0.0],
        [0.0, 0.0],
        [[0.0, 0.0, 0.0]],
        ["a", "b", "c"],
    ],
)
def test_object_point_bad_target(nao: Robot, bad: object) -> None:
    task = ObjectPointTask(ObjectFrame(nao))
    before = task.target.copy()
    with pytest.raises(ValueError, match=r"object_point\.target"):
        task.set_target(bad)  # type: ignore[arg-type]
    np.testing.assert_array_equal(task.target, before)
    with pytest.raises(ValueError, match=r"object_point\.target_velocity"):
        task.set_target(before, np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"object_point\.target_velocity"):
        task.set_target(before, np.zeros(4))


def test_object_pose_bad_target() -> None:
    robot = load("nao_t14_passive_grasp", axis="wrist")
    task = ObjectPoseTask(ObjectFrame(robot))
    with pytest.raises(ValueError, match=r"object_pose\.target"):
        task.set_target(np.eye(4))
    bad = pin.SE3(np.eye(3), np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"object_pose\.target"):
        task.set_target(bad)
    with pytest.raises(ValueError, match=r"object_pose\.target_velocity"):
        task.set_target(pin.SE3.Identity(), np.zeros(3))
    with pytest.raises(ValueError, match=r"object_pose\.target_velocity"):
        task.set_target(pin.SE3.Identity(), np.full(6, np.inf))


def test_link_point_and_posture_bad_target(nao: Robot) -> None:
    task = LinkPointTask(LinkPoint(nao, "RForeArm"), name="elbow")
    with pytest.raises(ValueError, match=r"elbow\.target"):
        task.set_target(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"elbow\.target"):
        LinkPointTask(LinkPoint(nao, "RForeArm"), target=np.zeros(2), name="elbow")
    with pytest.raises(ValueError, match=r"RForeArm\.offset"):
        LinkPoint(nao, "RForeArm", (0.0, np.inf, 0.0))
    posture = PostureTask(nao)
    with pytest.raises(ValueError, match=r"posture\.target"):
        posture.set_target(np.zeros(nao.nq + 1))
    with pytest.raises(ValueError, match=r"posture\.target"):
        PostureTask(nao, target=np.full(nao.nq, np.nan))


@pytest.mark.parametrize("gain", [-0.1, 1.5, np.nan, np.inf])
def test_gain_outside_unit_interval(nao: Robot, gain: float) -> None:
    obj = ObjectFrame(nao)
    with pytest.raises(ValueError, match=r"object_point\.gain"):
        ObjectPointTask(obj, gain=gain)
    with pytest.raises(ValueError, match=r"point_on_plane\.gain"):
        PointOnPlaneTask(obj, gain=gain)
    with pytest.raises(ValueError, match=r"joint_limit_criterion\.gain"):
        JointLimitCriterion(nao, gain=gain)
    task = ObjectPointTask(obj, gain=0.5)
    with pytest.raises(ValueError, match=r"object_point\.gain"):
        task.configure(gain=gain)
    assert task.gain == 0.5


@pytest.mark.parametrize("weight", [-1.0, np.nan, np.array([1.0, -1.0, 1.0]), np.ones(2)])
def test_bad_weight(nao: Robot, weight: float | np.ndarray) -> None:
    obj = ObjectFrame(nao)
    with pytest.raises(ValueError, match=r"object_point\.weight"):
        ObjectPointTask(obj, weight=weight)
    task = ObjectPointTask(obj)
    with pytest.raises(ValueError, match=r"object_point\.weight"):
        task.configure(weight=weight)
    assert task.weight == 1.0
    with pytest.raises(ValueError, match=r"posture\.weight"):
        PostureTask(nao, weight=-1e-3)


def test_bad_priority(nao: Robot) -> None:
    obj = ObjectFrame(nao)
    with pytest.raises(ValueError, match=r"object_point\.priority"):
        ObjectPointTask(obj, priority="medium")  # type: ignore[arg-type]
    task = ObjectPointTask(obj, priority="hard")
    with pytest.raises(ValueError, match=r"object_point\.priority"):
        task.configure(priority="medium")  # type: ignore[arg-type]
    assert task.priority == "hard"
    with pytest.raises(ValueError, match=r"elbow\.priority"):
        LinkPointTask(LinkPoint(nao, "RForeArm"), name="elbow", priority="medium")  # type: ignore[arg-type]


def test_unknown_frame_or_joint_lists_valid_names(nao: Robot) -> None:
    with pytest.raises(KeyError, match="closest: 'RForeArm'") as info:
        LinkPoint(nao, "RForearm")
    assert "RForearm" in str(info.value) and "l_gripper" not in str(info.value)
    with pytest.raises(KeyError, match=r"closest: .*'RElbowRoll'") as info:
        PostureTask(nao, joints=["RElbow"])
    assert "posture.joints: unknown joint 'RElbow'" in str(info.value)
    with pytest.raises(KeyError, match="RElbowRoll"):
        JointLimitCriterion(nao, joints=["RElbowRoll", "Knee"])


def test_zero_plane_normal(nao: Robot) -> None:
    obj = ObjectFrame(nao)
    with pytest.raises(ValueError, match=r"point_on_plane\.normal"):
        PointOnPlaneTask(obj, normal=(0.0, 0.0, 0.0))
    task = PointOnPlaneTask(obj)
    with pytest.raises(ValueError, match=r"point_on_plane\.normal"):
        task.set_plane(np.zeros(3), 0.1)
    # a normal is a direction whatever its length: tiny and huge ones are scaled, never overflow
    task.set_plane_through(np.array([0.0, 1e-12, 0.0]), np.zeros(3))
    np.testing.assert_allclose(task.normal, [0.0, 1.0, 0.0], atol=0.0)
    task.set_plane(np.array([1e300, 1e300, 0.0]), 0.1)
    np.testing.assert_allclose(task.normal, [2**-0.5, 2**-0.5, 0.0], rtol=1e-15)
    with pytest.raises(ValueError, match=r"point_on_plane\.normal"):
        task.set_plane(np.array([np.nan, 0.0, 1.0]), 0.1)
    with pytest.raises(ValueError, match=r"point_on_plane\.offset"):
        task.set_plane(np.array([0.0, 0.0, 1.0]), np.nan)
    with pytest.raises(ValueError, match=r"point_on_plane\.normal_rate"):
        task.set_plane(np.array([0.0, 0.0, 1.0]), 0.1, normal_rate=np.array([np.inf, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"point_on_plane\.offset_rate"):
        task.set_plane(np.array([0.0, 0.0, 1.0]), 0.1, offset_rate=np.nan)
    with pytest.raises(ValueError, match=r"RForeArm_half_space\.normal"):
        LinkHalfSpace(LinkPoint(nao, "RForeArm"), np.zeros(3), 0.0)
