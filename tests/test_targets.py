"""The target interface of issue 29 (:mod:`qpctrl.tasks.target`): every registered kind's class
declares the target kind its :class:`~qpctrl.terms.TermKind` names; for each kind with a target,
``set_goal`` then ``goal()`` round-trips, ``follow`` moves at most max_speed·dt and max_turn·dt
with the step over dt fed forward (checked by an independent arithmetic: pinocchio's log₃ of the
rotation actually made, the angle between the normals by atan2), ``placement`` and ``goal_of``
agree, bad goals are refused naming the field with nothing changed; the session, the runner, the
peers, the panel, the scene, the sweep and the compiled step test no concrete term's class (read
with ast); the peers' tables cover every object task kind of the registry and refuse another,
naming it and what they translate."""

from __future__ import annotations

import ast
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

import qpctrl.constraints
import qpctrl.tasks  # noqa: F401  (registers the task kinds)
from qpctrl import terms
from qpctrl.models import Robot
from qpctrl.scenarios import peers, runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.spec import ScenarioError
from qpctrl.tasks import Task
from qpctrl.tasks.target import STILL, TARGET_KINDS, Plane

ROOT = Path(__file__).resolve().parents[1]
DT, SPEED, TURN = 0.01, 0.2, 2.0  # the browser UI's: 100 Hz, 0.2 m/s, 2 rad/s
#: a table of each kind with a target (its fields as a scenario gives them; the NAO T14's frames)
SAMPLES: dict[str, dict[str, Any]] = {
    "point_to_point": {"waypoints": [{"offset": [0.0, 0.0, 0.01]}]},
    "point_on_plane": {"waypoints": [{"height": 0.01}]},
    "object_pose": {"waypoints": [{"offset": [0.0, 0.0, 0.01]}]},
    "posture": {"target": {"RElbowRoll": 0.9}},
    "link_point": {"link": "RElbowRoll"},
    "link_orientation": {"link": "LWristYaw"},
    "link_orientation_aligned": {"link": "LWristYaw", "axis": [1.0, 0.0, 0.0]},
}
#: the NAO T14's passive-grasp model holds a 6-D pose (its object_pose needs it)
POSE_MODEL = "object_pose"


@pytest.fixture(scope="module")
def robots() -> dict[str, Robot]:
    nao, _ = runner.build_robot(scenario_spec.load("point_to_point"))
    passive, _ = runner.build_robot(scenario_spec.load("passive_grasp_6dof"))
    return {"nao": nao, "passive": passive}


def _build(robots: dict[str, Robot], sample: str) -> Any:
    """The sample's task, built by its kind's own parser and builder (qpctrl.terms); typed Any:
    the tests read each kind's own attributes (target_velocity, normal_rate, ...)."""
    name = sample.removesuffix("_aligned")
    kind = terms.get(name, "task")
    robot = robots["passive" if name == POSE_MODEL else "nao"]
    sc = scenario_spec.load("passive_grasp_6dof" if name == POSE_MODEL else "point_to_point")
    spec = kind.parse(SAMPLES[sample], "tasks[0]")
    task = kind.build(runner.build_context(sc, robot), spec).term
    assert isinstance(task, Task)
    return task


def _rotation_angle(R: np.ndarray) -> float:
    """rad: the angle of a rotation matrix, from its trace (independent of log₃)."""
    return math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0)))


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """rad: the angle between two vectors (atan2 of the cross and the dot products)."""
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b))


def _far(task: Task) -> Any:
    """A goal far from the task's target: 0.5 m and 1.2 rad away (joints: 0.6 rad each)."""
    g: Any = task.goal()
    turn = pin.exp3(np.array([0.3, -1.0, 0.6]) * 1.2 / np.linalg.norm([0.3, -1.0, 0.6]))
    shift = np.array([0.3, -0.4, 0.0])
    kind = task.target_kind
    if kind == "point":
        return g + shift
    if kind == "pose":
        return pin.SE3(turn @ g.rotation, g.translation + shift)
    if kind == "plane":
        return Plane.of(turn @ g.normal, g.offset + 0.5)
    if kind == "joints":
        return g + 0.6
    if kind == "orientation":
        return turn @ g  # (a rotation turned, or a direction)
    raise AssertionError(f"no far goal for a {kind} target")


def _same(kind: str, a: Any, b: Any, tol: float = 1e-14) -> bool:
    if kind == "pose":
        return bool(np.allclose(a.homogeneous, b.homogeneous, rtol=0.0, atol=tol))
    if kind == "plane":
        return (
            bool(np.allclose(a.normal, b.normal, rtol=0.0, atol=tol))
            and abs(a.offset - b.offset) <= tol
        )
    return bool(np.allclose(a, b, rtol=0.0, atol=tol))


# -- the registry ----------------------------------------------------------------------------------
def test_every_kind_declares_the_target_its_registration_names() -> None:
    for kind in terms.kinds():
        declared = getattr(kind.cls, "target_kind", "")
        assert declared == kind.target, (kind.name, kind.cls.__name__, declared, kind.target)
        assert kind.target in ("", *TARGET_KINDS), kind.name
        if kind.target:  # its class implements the interface (not Task's refusals)
            for method in ("goal", "set_goal", "follow", "caught_up"):
                assert getattr(kind.cls, method) is not getattr(Task, method), (kind.name, method)
    targeted = {k.name for k in terms.kinds("task") if k.target}
    assert targeted <= {s.removesuffix("_aligned") for s in SAMPLES}, "a kind without a sample here"


def test_a_task_without_a_target_refuses_it_by_name(robots: dict[str, Robot]) -> None:
    damping = (
        terms.get("damping")
        .build(
            runner.build_context(scenario_spec.load("point_to_point"), robots["nao"]),
            terms.get("damping").parse({}, "tasks[0]"),
        )
        .term
    )
    for call in (lambda: damping.goal(), lambda: damping.set_goal(np.zeros(3)),
                 lambda: damping.follow(np.zeros(3), DT, SPEED, TURN)):  # fmt: skip
        with pytest.raises(ValueError, match=r"damping: .*a DampingTask has no target"):
            call()


# -- each kind with a target -----------------------------------------------------------------------
@pytest.mark.parametrize("sample", list(SAMPLES))
def test_set_goal_then_goal_round_trips(robots: dict[str, Robot], sample: str) -> None:
    task = _build(robots, sample)
    goal = _far(task)
    task.set_goal(goal)
    got = task.goal()
    assert _same(task.target_kind, got, goal), (got, goal)
    if task.target_kind != "plane":  # (a Plane is frozen)
        if task.target_kind == "pose":
            got.translation = got.translation + 1.0
        else:
            got += 1.0
        assert _same(task.target_kind, task.goal(), goal), "goal() gave the target itself"
    other = _build(robots, sample)
    other.copy_target_from(task)
    assert _same(task.target_kind, other.goal(), goal)


@pytest.mark.parametrize("sample", list(SAMPLES))
def test_follow_is_bounded_and_feeds_its_step_forward(
    robots: dict[str, Robot], sample: str
) -> None:
    task = _build(robots, sample)
    kind, goal = task.target_kind, _far(task)
    before = task.goal()
    task.follow(goal, DT, SPEED, TURN)
    after = task.goal()
    if kind == "point":
        step = after - before
        assert np.linalg.norm(step) == pytest.approx(SPEED * DT, rel=1e-12)
        assert _angle(step, goal - before) < 1e-9  # straight at the goal
        np.testing.assert_allclose(task.target_velocity, step / DT, rtol=0, atol=1e-12)
    elif kind == "pose":
        step = after.translation - before.translation
        turn = after.rotation @ before.rotation.T
        assert np.linalg.norm(step) == pytest.approx(SPEED * DT, rel=1e-12)
        assert _rotation_angle(turn) == pytest.approx(TURN * DT, rel=1e-9)
        omega = pin.log3(turn) / DT  # the rotation made, over dt (world axes)
        np.testing.assert_allclose(task.target_velocity, np.r_[step / DT, omega], atol=1e-10)
    elif kind == "plane":
        assert _angle(before.normal, after.normal) == pytest.approx(TURN * DT, rel=1e-9)
        assert after.offset - before.offset == pytest.approx(SPEED * DT, rel=1e-12)
        rate = np.r_[(after.normal - before.normal) / DT, (after.offset - before.offset) / DT]
        np.testing.assert_allclose(np.r_[task.normal_rate, task.offset_rate], rate, atol=1e-12)
    elif kind == "joints":
        assert np.abs(after - before).max() == pytest.approx(TURN * DT, rel=1e-12)
        np.testing.assert_allclose(after - before, TURN * DT, rtol=1e-12)  # (all 0.6 away)
        with pytest.raises(ValueError, match=r"posture\.target_velocity: .*expected none"):
            task.set_goal(goal, np.zeros(task.dim))
    else:  # orientation: a rotation, or a direction for the alignment
        if before.shape == (3, 3):
            turn = after @ before.T
            assert _rotation_angle(turn) == pytest.approx(TURN * DT, rel=1e-9)
            omega = pin.log3(turn) / DT
        else:
            angle = _angle(before, after)
            assert angle == pytest.approx(TURN * DT, rel=1e-9)
            axis = np.cross(before, after)
            omega = axis / np.linalg.norm(axis) * angle / DT
        np.testing.assert_allclose(task.target_velocity, omega, atol=1e-10)
    # followed to the end: the goal reached, caught up, and then no velocity fed forward
    for _ in range(int(1.3 / min(SPEED, TURN) / DT) + 2):
        if task.caught_up(goal):
            break
        assert not _same(kind, task.goal(), goal, 1e-9)
        task.follow(goal, DT, SPEED, TURN)
    assert task.caught_up(goal) and _same(kind, task.goal(), goal, 1e-9)
    task.follow(goal, DT, SPEED, TURN)
    velocity = {
        "plane": lambda: np.r_[task.normal_rate, task.offset_rate],
        "joints": lambda: np.zeros(1),
    }.get(kind, lambda: task.target_velocity)()
    assert np.abs(velocity).max() <= STILL / DT


@pytest.mark.parametrize("sample", [s for s in SAMPLES if s != "posture"])
def test_placement_and_goal_of_agree(robots: dict[str, Robot], sample: str) -> None:
    task = _build(robots, sample)
    task.set_goal(_far(task))
    near = np.array([0.1, 0.05, 0.2])
    placed = task.placement(near)
    assert _same(task.target_kind, task.goal_of(placed), task.goal(), 1e-12)
    kind = task.target_kind
    if kind == "plane":  # at the plane's point nearest `near`, z the normal
        plane = task.goal()
        np.testing.assert_allclose(placed.rotation[:, 2], plane.normal, atol=1e-15)
        off = near - placed.translation
        assert np.linalg.norm(np.cross(off, plane.normal)) < 1e-15  # along the normal
        # the distance: |nᵀ(x − x₀)| for x₀ any point of the plane (its projection of the origin)
        x0 = plane.normal * plane.offset
        assert task.distance_to(plane, near) == pytest.approx(
            abs(float(plane.normal @ (near - x0))), abs=1e-15
        )
    elif kind in ("point", "pose"):
        target = placed.translation
        assert task.distance_to(task.goal(), near) == pytest.approx(
            math.dist(target, near), rel=1e-14
        )
    else:  # orientation: at `near`; its alignment turns the link axis onto the direction
        np.testing.assert_array_equal(placed.translation, near)
        with pytest.raises(ValueError, match="a LinkOrientationTask has an orientation target"):
            task.distance_to(task.goal(), near)


def test_a_posture_has_no_placement(robots: dict[str, Robot]) -> None:
    task = _build(robots, "posture")
    for call in (lambda: task.placement(np.zeros(3)), lambda: task.goal_of(pin.SE3.Identity()),
                 lambda: task.distance_to(task.goal(), np.zeros(3))):  # fmt: skip
        with pytest.raises(ValueError, match=r"posture: .*a PostureTask has a joints target"):
            call()


@pytest.mark.parametrize(
    ("sample", "goal", "words"),
    [
        ("point_to_point", [0.1, math.nan, 0.0], r"object_point\.target: expected finite"),
        ("point_to_point", np.eye(3), r"object_point\.target: expected shape \(3,\)"),
        ("point_on_plane", np.array([0.0, 0.0, 1.0]), r"point_on_plane\.goal: expected a plane"),
        ("object_pose", np.zeros(3), r"object_pose\.target: expected a pinocchio\.SE3"),
        ("posture", np.zeros(2), r"posture\.target: expected shape"),
        ("link_orientation", np.diag([1.0, 1.0, -1.0]), r"\.target: expected a rotation matrix"),
    ],
)
def test_a_bad_goal_is_refused_by_name_and_changes_nothing(
    robots: dict[str, Robot], sample: str, goal: Any, words: str
) -> None:
    task = _build(robots, sample)
    before = task.goal()
    with pytest.raises(ValueError, match=words):
        task.set_goal(goal)
    assert _same(task.target_kind, task.goal(), before, 0.0)


def test_plane_words() -> None:
    with pytest.raises(ValueError, match=r"plane\.normal: expected a unit vector .*length 2"):
        Plane(np.array([0.0, 0.0, 2.0]), 0.1)
    with pytest.raises(ValueError, match=r"plane\.offset: expected a finite number"):
        Plane(np.array([0.0, 0.0, 1.0]), math.inf)
    with pytest.raises(ValueError, match=r"tilt\.normal: expected a non-zero vector"):
        Plane.through([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], "tilt")
    p = Plane.through([0.0, 0.0, 2.0], [1.0, 2.0, 3.0])
    assert p.offset == 3.0 and p.distance(np.array([5.0, 5.0, 1.0])) == 2.0
    np.testing.assert_array_equal(p.project(np.array([5.0, 5.0, 1.0])), [5.0, 5.0, 3.0])


def test_copy_target_from_another_kind_is_refused(robots: dict[str, Robot]) -> None:
    point, plane = _build(robots, "point_to_point"), _build(robots, "point_on_plane")
    with pytest.raises(
        ValueError, match=r"expected a task with a point target, got one with plane"
    ):
        point.copy_target_from(plane)


# -- no isinstance on a concrete term outside its module --------------------------------------------
def _concrete_isinstance(path: Path, names: set[str]) -> list[str]:
    """``file:line`` of each isinstance whose class argument names a registered term class."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "isinstance":
            if len(node.args) < 2:
                continue
            for sub in ast.walk(node.args[1]):
                name = sub.id if isinstance(sub, ast.Name) else getattr(sub, "attr", None)
                if name in names:
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno}: isinstance on {name}")
    return found


SOURCES = [
    *sorted((ROOT / "qpctrl" / "ui").glob("*.py")),
    ROOT / "scenarios" / "peers.py",
    ROOT / "scenarios" / "runner.py",
    ROOT / "scenarios" / "sweep.py",
    ROOT / "qpctrl" / "control" / "compiled.py",
]


@pytest.mark.parametrize("path", [pytest.param(p, id=str(p.relative_to(ROOT))) for p in SOURCES])
def test_no_isinstance_on_a_registered_term_class(path: Path) -> None:
    names = {k.cls.__name__ for k in terms.kinds()}
    assert "ObjectPointTask" in names and "LinkHalfSpace" in names  # (the registry is loaded)
    found = _concrete_isinstance(path, names)
    assert not found, "\n".join(found)


def test_the_isinstance_reader_finds_one() -> None:
    """The reader itself, on a file that has one (a test that cannot fail is none)."""
    here = Path(__file__)
    found = _concrete_isinstance(here, {"Call"})
    assert found and found[0].startswith("tests/test_targets.py:")


# -- the peers' tables -------------------------------------------------------------------------------
def test_the_peers_translate_every_object_task_kind() -> None:
    for kind in terms.kinds("task"):
        if kind.object_task:
            assert kind.name in peers._PLACO, kind.name
            assert kind.name in peers._PINK or kind.name in peers._PINK_CANNOT, kind.name


@pytest.mark.parametrize(
    ("peer", "words"),
    [
        ("placo", r"--solvers: PlaCo has no translation of a 'link_point' task \(it translates "
                  r"point_to_point, object_pose, point_on_plane\)"),
        ("pink", r"--solvers: Pink has no translation of a 'link_point' task \(it translates "
                 r"point_to_point, object_pose, point_on_plane\)"),
        ("mink", r"--solvers: mink has no translation of a 'link_point' task \(it translates "
                 r"point_to_point, object_pose, point_on_plane\)"),
    ],
)  # fmt: skip
def test_a_peer_refuses_a_kind_it_does_not_translate(peer: str, words: str) -> None:
    sc = scenario_spec.load("point_to_point")
    other = replace(sc, task=replace(sc.task, type="link_point"))
    with pytest.raises(ScenarioError, match=words):
        peers.check_scenario(other, peer)
    peers.check_scenario(sc, peer)  # (its own kind passes)


#: two moves of each object kind, the second turning another way (a tilt of the plane's normal,
#: a rotation about another axis: the rates' projections are then not the identity)
MOVES = {
    "point_to_point": {"waypoints": [
        {"offset": [0.01, -0.02, 0.015], "duration": 1.0, "hold": 0.5},
        {"offset": [-0.01, 0.01, 0.0], "duration": 0.5}]},
    "point_on_plane": {"waypoints": [
        {"normal": [0.0, 0.0, 1.0], "height": 0.02, "duration": 1.0, "hold": 0.5},
        {"normal": [0.3, -0.2, 1.0], "height": -0.01, "duration": 0.5}]},
    "object_pose": {"waypoints": [
        {"offset": [0.01, 0.0, -0.01], "rotation": [0.1, -0.2, 0.15], "duration": 1.0, "hold": 0.5},
        {"offset": [0.0, 0.01, 0.0], "rotation": [-0.2, 0.1, 0.3], "duration": 0.5}]},
}  # fmt: skip


@pytest.mark.parametrize("kind", sorted(MOVES))
def test_a_schedule_sets_what_the_checked_setters_set(robots: dict[str, Robot], kind: str) -> None:
    """An object task's schedule writes its reference straight into the arrays the task reads
    (no checks: its waypoints were checked); what it writes is what the task's checked setters
    give, fed the reference of each time computed here from the trajectory's samples by the
    formulas of set_target and set_plane (the plane's normal normalised by unit_vector, its rates
    by the projection (I − u uᵀ) ṅ/‖n‖; the pose's twist by Jexp3), before, along and after the
    move."""
    from qpctrl.tasks.cooperative import rotvec_rate

    robot = robots["passive" if kind == POSE_MODEL else "nao"]
    sc = scenario_spec.load("passive_grasp_6dof" if kind == POSE_MODEL else "point_to_point")
    ctx = runner.build_context(sc, robot)
    spec = terms.get(kind, "task").parse(MOVES[kind], "task")
    built = terms.get(kind, "task").build(ctx, spec)
    task: Any = built.term
    assert built.schedule is not None and built.trajectory is not None
    checked: Any = terms.get(kind, "task").build(ctx, spec).term  # set by its checked setters
    p0 = ctx.object_frame().initial.translation.copy()
    R0 = ctx.object_frame().initial.rotation.copy()
    n = len(built.trajectory.segments[0].start)
    x, xd = np.zeros(n), np.zeros(n)
    tilted = False
    for t in (0.0, 0.13, 0.5, 0.87, 1.0, 1.2, 1.5, 1.62, 1.8, 1.95, 3.0):
        built.schedule(t)
        built.trajectory.sample(t, x, xd)
        if kind == "point_to_point":
            checked.set_target(x.copy(), xd.copy())
            assert np.array_equal(task.target, checked.target), t
            assert np.array_equal(task.target_velocity, checked.target_velocity), t
        elif kind == "point_on_plane":
            norm = float(np.linalg.norm(x[:3]))
            u = x[:3] / norm
            udot = (xd[:3] - u * float(u @ xd[:3])) / norm
            checked.set_plane(u, float(u @ p0) + x[3], normal_rate=udot,
                              offset_rate=float(udot @ p0) + xd[3])  # fmt: skip
            assert np.allclose(task.plane, checked.plane, rtol=0.0, atol=1e-15), t
            assert abs(float(np.linalg.norm(task.normal)) - 1.0) <= 1e-15
            tilted |= float(np.linalg.norm(udot)) > 0.1
        else:
            twist = np.concatenate((xd[:3], rotvec_rate(x[3:], xd[3:])))
            checked.set_target(pin.SE3(pin.exp3(x[3:]) @ R0, p0 + x[:3]), twist)
            assert np.allclose(task.target.homogeneous, checked.target.homogeneous, rtol=0.0,
                               atol=1e-15), t  # fmt: skip
            assert np.array_equal(task.target_buffer, checked.target_buffer), t
            assert np.allclose(task.target_velocity, checked.target_velocity, rtol=0.0,
                               atol=1e-15), t  # fmt: skip
            tilted |= float(np.linalg.norm(twist[3:] - xd[3:])) > 1e-3  # (J(r) ṙ is not ṙ)
    assert tilted or kind == "point_to_point", "no move whose rates' projection matters"
