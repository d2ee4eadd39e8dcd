"""The UI's stack (issue 29): the world's tasks and constraints as the panel lists them, and the
live edits a user makes to them (a term's priority, weight and on/off, a posture task or a link
half-space added), without a browser.

A scenario's stack is its object task (the gizmo's, the Task folder's) and its
``Scenario.tasks`` / ``Scenario.constraints`` (:class:`qpctrl.terms.TermSpec` tuples, built by
:func:`qpctrl.scenarios.runner.build_stack`); the loop closure, the joint limits and the velocity
bounds are always hard and not listed. An edit is applied through the scenario: the edited tuple
goes into a ``dataclasses.replace`` of ``world.scenario`` (and of ``world.base``, so a Reset or a
mode change keeps it) and the controller is rebuilt by :func:`~qpctrl.scenarios.runner.
build_controller` as the Settings path does, q kept (no restart). A term switched off leaves the
scenario; its TermSpec is kept here (:class:`StackState`) so that it can come back, in its place.

Each term's current error is read from what the last step computed (a task's
:meth:`~qpctrl.tasks.Task.error_norm`, in its unit) or from the chain the step left (a half-space's
distance n·p − d of ``constraints/half_space.py``, in mm), at the readouts'
rate: no kinematics pass of its own.

Each task of the stack with a target (its kind's ``target``, :mod:`qpctrl.tasks.target`) gets a
handle: a gizmo in the scene for a ``point`` (arrows, at the target), an ``orientation`` (rings, at
its link), a ``pose`` or a ``plane`` (both) (:func:`target_handles`); a drag sets the term's target
through its ``set_goal(goal_of(placement))`` (:func:`set_goal_from_gizmo`, the dragged value
checked first); a ``joints`` target (a posture) is shown in the Stack folder
(:func:`joint_target`) with a button that sets it to the joints' values now
(:func:`hold_joints`). Only the target interface is used: no term's class is looked at. A target so
set is kept through the stack's edits (a rebuild sets it again on the rebuilt term, :func:`_apply`);
a Reset, a mode change or a load go back to the scenario's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from qpctrl import terms
from qpctrl.checks import WEIGHTS, Choice, shorten, shorten_text
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.terms import TermSpec

from .world import build_plant, built_stack

if TYPE_CHECKING:
    from .session import Session, World

#: a posture task added from the panel: soft, this weight, its target the joints' values now
POSTURE_WEIGHT = 1e-3
#: m: a half-space added from the panel: the horizontal plane this far below its link's point now
HALF_SPACE_DROP = 0.01
#: the priorities of a user-defined task (``file.py:Class``: no registered kind to ask)
USER_PRIORITIES = ("hard", "soft")
#: the target kinds a gizmo in the scene sets (a ``joints`` target is the Stack folder's)
GIZMO_KINDS = ("point", "orientation", "pose", "plane")
#: m: a dragged target's coordinates stay within this, as the object gizmo's (Session's POSITION)
DRAG_REACH = 10.0


@dataclass(frozen=True)
class StackRow:
    """One term of the stack as the panel lists it. ``error``: a task's ‖e‖ in ``unit`` after the
    last step, a half-space's distance n·p − d (mm, ≥ 0 on its side); None before the first step
    or where the term has no such figure."""

    name: str
    kind: str
    role: str  #: "task" or "constraint"
    priority: str
    weight: float
    on: bool
    error: float | None
    unit: str
    object_task: bool = False  #: the scenario's object task (edited in the Task folder)
    priorities: tuple[str, ...] = USER_PRIORITIES  #: the priorities its kind allows


@dataclass(frozen=True)
class PlaneHandle:
    """A half-space as the scene draws it: its plane n·x = d (n unit, base frame), the point on
    its link now, that point's foot on the plane, and whether the term is on."""

    name: str
    on: bool
    normal: np.ndarray
    offset: float
    point: np.ndarray
    foot: np.ndarray


@dataclass(frozen=True)
class TargetHandle:
    """A stack task's target as the scene draws its gizmo: the term's name, its target ``kind``
    (one of :data:`GIZMO_KINDS`), whether it is on, and its target as the gizmo's placement
    (``task.placement(near)``: at the target for a point, at its link for an orientation); None
    while the term is off (it has no task built then)."""

    name: str
    kind: str
    on: bool
    placement: pin.SE3 | None


@dataclass(frozen=True)
class JointTarget:
    """A ``joints`` target (a posture) as the Stack folder shows it: the joints it holds, in the
    task's order, their target values and their values at the start (rad)."""

    name: str
    joints: tuple[str, ...]
    values: np.ndarray
    start: np.ndarray


@dataclass
class StackState:
    """The stack a session edits: every term of ``base``'s stack in its order (``role``: "tasks"
    or "constraints", the scenario's tuple it goes in), the names of those switched off."""

    base: scenario_spec.Scenario  #: the scenario these belong to (a new one: a new state)
    terms: list[tuple[str, TermSpec]] = field(default_factory=list)
    off: set[str] = field(default_factory=set)

    @classmethod
    def of(cls, base: scenario_spec.Scenario) -> StackState:
        return cls(
            base,
            [("tasks", s) for s in base.tasks] + [("constraints", s) for s in base.constraints],
        )

    def tuples(
        self, specs: list[tuple[str, TermSpec]], off: set[str]
    ) -> tuple[tuple[TermSpec, ...], tuple[TermSpec, ...]]:
        """The scenario's (tasks, constraints) for ``specs`` with ``off`` left out."""
        on = [(r, s) for r, s in specs if s.name not in off]
        return (
            tuple(s for r, s in on if r == "tasks"),
            tuple(s for r, s in on if r == "constraints"),
        )

    #: the targets set from a handle (a drag, the posture's button), by term name, in the world
    #: :attr:`goals_world`: a rebuild of that world's controller sets them on the rebuilt terms
    goals: dict[str, Any] = field(default_factory=dict)
    goals_world: Any = None

    def find(self, name: Any) -> int:
        """The index of the term named ``name``; ValueError naming the terms otherwise."""
        for i, (_, s) in enumerate(self.terms):
            if s.name == name:
                return i
        known = ", ".join(repr(s.name) for _, s in self.terms) or "none beside the object task"
        raise ValueError(f"Stack term: no term named {shorten(name)}; the stack's terms: {known}")


def priorities_of(spec: TermSpec) -> tuple[str, ...]:
    """The priorities ``spec``'s kind allows (a user-defined task: hard or soft)."""
    return USER_PRIORITIES if ":" in spec.kind else terms.get(spec.kind).priorities


def plane_of(spec: TermSpec) -> tuple[str, np.ndarray, np.ndarray, float] | None:
    """A plane term's (link, point in the link's frame, unit normal, offset d), or None: any kind
    whose fields are a half-space's (``link``, ``point``, ``normal``, ``offset``)."""
    v = spec.values
    if not {"link", "point", "normal", "offset"} <= set(v):
        return None
    return (
        str(v["link"]),
        np.array(v["point"], float),
        np.array(v["normal"], float),
        float(v["offset"]),
    )


def _link_point(world: World, link: str, point: np.ndarray) -> np.ndarray:
    """The position (base frame, m) of ``point`` on ``link`` at the chain the last step left."""
    oMf = world.chain.data.oMf[world.robot.frame_id(link)]
    return np.asarray(oMf.translation + oMf.rotation @ point, dtype=float)


# -- what the panel and the scene read ------------------------------------------------------------
def rows(session: Session) -> list[StackRow]:
    """The stack, the object task first (see :class:`StackRow`); under the session's lock."""
    with session.lock:
        world, state = session.world, session.stack
        stepped = session.result is not None
        task = world.task
        sc = world.scenario
        out = [StackRow(task.name, sc.task.type, "task", sc.task.priority, float(sc.task.weight),
                        True, task.error_norm() if stepped else None, task.unit, object_task=True,
                        priorities=terms.get(sc.task.type).priorities)]  # fmt: skip
        built = {t.name: t for t in world.controller.tasks}
        for role, spec in state.terms:
            on = spec.name not in state.off
            error: float | None = None
            unit = ""
            plane = plane_of(spec)
            if plane is not None:  # n·p − d, from the chain the step left (also while off)
                link, point, normal, offset = plane
                p = _link_point(world, link, point)
                error, unit = (float(normal @ p) - offset) * 1e3, "mm"
            elif role == "tasks":
                term = built.get(spec.name)
                if term is not None:
                    unit = str(getattr(term, "unit", ""))
                elif ":" not in spec.kind:  # (off: its kind's unit)
                    unit = str(getattr(terms.get(spec.kind).cls, "unit", ""))
                if on and stepped and term is not None:
                    error = term.error_norm()
            out.append(StackRow(spec.name, spec.kind, role[:-1], spec.priority, spec.weight, on,
                                error, unit, priorities=priorities_of(spec)))  # fmt: skip
        return out


def planes(session: Session) -> list[PlaneHandle]:
    """Every half-space of the stack (on or off) where the last step left the chain; call with the
    session's lock held (the scene's draw does)."""
    world, out = session.world, []
    for _, spec in session.stack.terms:
        plane = plane_of(spec)
        if plane is None:
            continue
        link, point, normal, offset = plane
        p = _link_point(world, link, point)
        foot = p - (float(normal @ p) - offset) * normal
        out.append(PlaneHandle(spec.name, spec.name not in session.stack.off, normal, offset,
                               p, foot))  # fmt: skip
    return out


def links(session: Session) -> list[str]:
    """The frames a half-space may be put on from the panel: the model's joints."""
    return list(session.world.robot.joint_names)


def carry_goals(
    session: Session, world: World, controller: Any, scenario: scenario_spec.Scenario
) -> None:
    """A rebuilt ``controller`` (a stack edit, a setting; not stepped yet) keeps the targets: each
    stack task with a target filled once at the chain the last step left (its ``fill``, as its
    first step would: a target the task takes where it is, a link point's without one, is then
    taken now, so that its handle is drawn there before the next step), then the targets set from
    the handles in ``world`` (:attr:`StackState.goals`) set again on the terms of their names.
    ``scenario``: the one ``controller`` was built from. Lock held."""
    state = session.stack
    goals = state.goals if state.goals_world is world else {}
    tasks, _ = built_stack(controller, scenario)
    n = world.robot.nq
    for task in tasks:
        if not task.target_kind:
            continue
        task.fill(world.chain, controller.dt, np.zeros((task.dim, n)), np.zeros(task.dim))
        goal = goals.get(task.name)
        if goal is not None:
            task.set_goal(goal)


def _built(world: World, name: str) -> Any:
    """The controller's task named ``name`` (a stack term on), or None."""
    for task in world.controller.tasks:
        if task.name == name and task is not world.task:
            return task
    return None


def _target_kind(spec: TermSpec, task: Any) -> str:
    """A term's target kind: its built task's (the target interface), else its kind's ("" for a
    user-defined task: the interface it has is the Pink-like pair, no target)."""
    if task is not None:
        return str(task.target_kind)
    return "" if ":" in spec.kind else terms.get(spec.kind).target


def _near(world: World, spec: TermSpec) -> np.ndarray:
    """Where a target's gizmo is drawn when its kind places it near something (an orientation:
    at its link): the point of the term's ``link`` (its ``point`` on it if it has one) at the chain
    the last step left; the held object's centre for a term on no link."""
    v = spec.values
    if "link" in v:
        point = np.asarray(v.get("point", (0.0, 0.0, 0.0)), dtype=float)
        return _link_point(world, str(v["link"]), point)
    return np.array(world.obj.position, dtype=float)


def target_handles(session: Session) -> list[TargetHandle]:
    """Every task of the stack whose target a gizmo sets (:data:`GIZMO_KINDS`), on or off, with
    its target's placement where the last step left the chain (a term off: None); call with the
    session's lock held (the scene's draw does). A term with no target, or a ``joints`` one, has
    none."""
    world, state = session.world, session.stack
    out: list[TargetHandle] = []
    for role, spec in state.terms:
        if role != "tasks":
            continue
        on = spec.name not in state.off
        task = _built(world, spec.name) if on else None
        kind = _target_kind(spec, task)
        if kind not in GIZMO_KINDS:
            continue
        placement = task.placement(_near(world, spec)) if task is not None else None
        out.append(TargetHandle(spec.name, kind, placement is not None, placement))
    return out


def _target_task(session: Session, name: Any, what: str) -> tuple[Any, TermSpec]:
    """The built task of the stack term ``name`` and its spec (lock held); ValueError naming
    ``what`` when there is no such term, it is off, or it has no target."""
    state = session.stack
    spec = state.terms[state.find(name)][1]
    if spec.name in state.off:
        raise ValueError(f"{what}: {spec.name!r} is off (tick Term on to bring it back first)")
    task = _built(session.world, spec.name)
    if task is None or not task.target_kind:
        raise ValueError(f"{what}: {spec.name!r} has no target to set")
    return task, spec


def _remember(session: Session, name: str, task: Any) -> None:
    """A target set from a handle, kept for the rebuilds of this world's controller (lock held)."""
    state = session.stack
    if state.goals_world is not session.world:
        state.goals, state.goals_world = {}, session.world
    state.goals[name] = task.goal()


def _dragged_position(value: Any, field: str) -> np.ndarray:
    """A gizmo's position (m, a browser's: untrusted): 3 finite numbers within ±:data:`DRAG_REACH`;
    ValueError naming ``field``, the value and what was expected otherwise."""
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        p = np.full(1, np.nan)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        got = "(" + ", ".join(f"{x:g}" for x in p) + ")" if p.shape == (3,) else shorten(value)
        raise ValueError(
            f"{field}: expected 3 finite numbers (m), got {got}; the target is unchanged"
        )
    if float(np.abs(p).max()) > DRAG_REACH:
        shown = ", ".join(f"{x:g}" for x in p)
        raise ValueError(
            f"{field}: expected coordinates within ±{DRAG_REACH:g} m, got ({shown}); the target "
            "is unchanged"
        )
    return p


def set_goal_from_gizmo(session: Session, name: Any, position: Any, rotation: Any) -> Any:
    """The stack term ``name``'s gizmo moved to ``position`` (m) turned by ``rotation`` (3 × 3,
    from the gizmo's quaternion: :func:`qpctrl.ui.scene.rotation_of`): the position checked
    (:func:`_dragged_position`), the goal read from that placement by the term's own ``goal_of``
    and set by its ``set_goal`` (each checks its value: a ValueError names the term's field),
    under the session's lock; nothing changes on a refusal. Returns the goal set."""
    label = f"{shorten_text(str(name))} gizmo"
    p = _dragged_position(position, f"{label}: position")
    R = np.asarray(rotation, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"{label}: expected a rotation (3 by 3 finite numbers)")
    with session.lock:
        task, spec = _target_task(session, name, label)
        goal = task.goal_of(pin.SE3(R, p))
        task.set_goal(goal)
        _remember(session, spec.name, task)
    return goal


def joint_target(session: Session, name: Any) -> JointTarget | None:
    """The ``joints`` target of the stack term ``name`` (a posture on), or None (another kind,
    off, not a term): its joints (the term's ``joints`` field, all the model's by default), their
    target values and their start values."""
    with session.lock:
        state, world = session.stack, session.world
        spec = next((s for _, s in state.terms if s.name == name), None)
        if spec is None or spec.name in state.off:
            return None
        task = _built(world, spec.name)
        if task is None or task.target_kind != "joints":
            return None
        values = np.array(task.goal(), dtype=float)
        index = _joint_index(world, spec, len(values))
        if index is None:
            return None
        names = world.robot.joint_names
        return JointTarget(spec.name, tuple(names[i] for i in index), values, world.q0[index])


def _joint_index(world: World, spec: TermSpec, size: int) -> np.ndarray | None:
    """The q indices of a joints target's values: its term's ``joints`` field (in its order; all
    the model's joints when it has none), None when that does not give ``size`` joints."""
    joints = spec.values.get("joints")
    robot = world.robot
    try:
        index = np.array(
            robot.joint_indices(joints, f"{spec.name}.joints", sort=False)
            if joints is not None
            else range(robot.nq),
            dtype=int,
        )
    except ValueError:
        return None
    return index if len(index) == size else None


def hold_joints(session: Session, name: Any) -> np.ndarray:
    """The Stack folder's "Posture: hold the joints now": the ``joints`` target of the stack term
    ``name`` set to its joints' values now (its ``set_goal``), kept through the stack's edits;
    ValueError naming the term when it is off or has no joints target. Returns the values set."""
    what = "Posture: hold the joints now"
    with session.lock:
        task, spec = _target_task(session, name, what)
        if task.target_kind != "joints":
            article = "an" if task.target_kind[:1] in "aeiou" else "a"
            raise ValueError(
                f"{what}: {spec.name!r} has {article} {task.target_kind} target, not joint values "
                "(its gizmo in the scene sets it)"
            )
        index = _joint_index(session.world, spec, len(task.goal()))
        if index is None:
            raise ValueError(f"{what}: {spec.name!r}: its joints could not be read from its table")
        values = np.array(session.q[index])
        task.set_goal(values)
        _remember(session, spec.name, task)
    session.messages.post("event.stack", "info", f"{spec.name}: its target set to the joints' "
                          f"values now ({len(values)} joints)")  # fmt: skip
    return values


# -- the edits ---------------------------------------------------------------------------------------
def _editable(session: Session, what: str) -> None:
    world = session.world
    if world.compliance is not None:
        raise ValueError(
            f"{what}: compliance mode has no task stack (002's joint PD drives the arms)"
        )


def _apply(session: Session, specs: list[tuple[str, TermSpec]], off: set[str], text: str) -> None:
    """The stack ``specs`` (``off`` switched off) into the scenario and a controller rebuilt from
    it, as the Settings path does: built outside the lock (a refusal changes nothing), swapped in
    under it; q, the target and the recording go on, and so do the targets set from the handles
    (each set again on its rebuilt term). In dynamics the torque QP is rebuilt with the rebuilt
    controller's terms (:func:`~qpctrl.ui.world.built_stack`: the same objects, so that the handles'
    targets reach it too), each task's PID integral kept (by its name); a term without a form at
    acceleration level is refused there, said."""
    world = session.world
    tasks, constraints = session.stack.tuples(specs, off)
    sc = replace(world.scenario, tasks=tasks, constraints=constraints)
    controller = runner.build_controller(sc, world.robot, world.task)  # (a ScenarioError names it)
    base = replace(world.base, tasks=tasks, constraints=constraints)
    plant = world.plant
    if plant is not None:  # (a term the torque QP cannot take: a ValueError names it)
        plant = build_plant(sc, world.robot, world.q0, world.task, world.settings.dynamics,
                            session.period, built_stack(controller, sc))  # fmt: skip
    with session.lock:
        if session.world is not world:  # (a load, a reset or a mode change came first)
            raise ValueError(f"stack: {text}: not applied, the world changed meanwhile; edit again")
        old = session.stack
        carry_goals(session, world, controller, sc)
        if plant is not None and world.plant is not None:
            _carry_integral(world.plant.law, plant.law)
            world.plant = plant
        world.scenario, world.base, world.controller = sc, base, controller
        kept = old.goals_world is world
        session.stack = StackState(base, specs, off, dict(old.goals) if kept else {},
                                   world if kept else None)  # fmt: skip
    session.messages.post("event.stack", "info", f"stack: {text}; the controller rebuilt, the "
                          "run goes on from where it is")  # fmt: skip


def _carry_integral(old: Any, new: Any) -> None:
    """``new``'s PID integral terms (000 Fig. 10's, one per task) from ``old``'s, task by task of
    the same name and size (a task added starts from 0)."""
    before = {t.name: i for t, i in zip(old.tasks, old.integral, strict=True)}
    for t, i in zip(new.tasks, new.integral, strict=True):
        kept = before.get(t.name)
        if kept is not None and kept.shape == i.shape:
            i[:] = kept


def set_term(
    session: Session,
    name: Any,
    priority: Any | None = None,
    weight: Any | None = None,
    on: Any | None = None,
) -> TermSpec:
    """A stack term's priority (among its kind's), weight (:data:`~qpctrl.checks.WEIGHTS`) or
    on/off, checked first (ValueError naming the field, the value and what was expected; nothing
    changes), then applied (:func:`_apply`). Returns the term's spec."""
    with session.rebuilds:  # (one rebuild at a time: a setting's or another edit's)
        return _set_term(session, name, priority, weight, on)


def _set_term(session: Session, name: Any, priority: Any, weight: Any, on: Any) -> TermSpec:
    state = session.stack
    if session.world.task.name == name:
        raise ValueError(
            f"Stack term: {shorten(name)} is the object task: its weight is the Task folder's Task "
            "weight, and it stays on (a stack holds exactly one task on the object)"
        )
    i = state.find(name)
    role, spec = state.terms[i]
    _editable(session, f"Stack term {spec.name!r}")
    changes: list[str] = []
    new = spec
    if priority is not None:
        p = Choice(priorities_of(spec)).check(priority, f"{spec.name}.priority")
        if p != spec.priority:
            changes.append(f"priority {spec.priority} → {p}")
            new = replace(new, priority=p)
    if weight is not None:
        w = WEIGHTS.check(weight, f"{spec.name}.weight")
        if w != spec.weight:
            changes.append(f"weight {spec.weight:g} → {w:g}")
            new = replace(new, weight=w)
    off = set(state.off)
    if on is not None:
        if not isinstance(on, bool):
            raise ValueError(f"{spec.name}.on: expected true or false, got {shorten(on)}")
        if on == (spec.name in off):
            changes.append("on" if on else "off (its settings kept: tick it to bring it back)")
            (off.discard if on else off.add)(spec.name)
    if not changes:
        return spec
    specs = list(state.terms)
    specs[i] = (role, new)
    _apply(session, specs, off, f"{spec.name}: {', '.join(changes)}")
    return new


def _fresh_name(session: Session, base: str) -> str:
    """``base``, else ``base_2``, ``base_3``, ...: the first name no term of the stack (on or off)
    nor of the controller has."""
    world = session.world
    taken = {s.name for _, s in session.stack.terms} | {world.task.name}
    taken |= {t.name for t in world.controller.tasks} | {
        c.name for c in world.controller.constraints
    }
    if base not in taken:
        return base
    k = 2
    while f"{base}_{k}" in taken:
        k += 1
    return f"{base}_{k}"


def _add(session: Session, role: str, kind_name: str, table: dict[str, Any]) -> TermSpec:
    with session.rebuilds:  # (one rebuild at a time)
        return _add_locked(session, role, kind_name, table)


def _add_locked(session: Session, role: str, kind_name: str, table: dict[str, Any]) -> TermSpec:
    state = session.stack
    kind = terms.get(kind_name)
    name = _fresh_name(session, kind.label or kind.name)
    index = sum(r == role for r, _ in state.terms) + (1 if role == "tasks" else 0)
    spec = kind.parse({"type": kind.name, "name": name, **table}, f"{role}[{index}]")
    specs = [*state.terms, (role, spec)]
    _apply(session, specs, set(state.off), f"{name} added")
    return spec


def add_posture(session: Session) -> TermSpec:
    """A posture task added: soft, weight :data:`POSTURE_WEIGHT`, its target every joint's value
    now; a fresh name (``posture``, ``posture_2``, ...)."""
    _editable(session, "Add a posture")
    with session.lock:
        q = session.q.copy()
    names = session.world.robot.joint_names
    target = {n: float(v) for n, v in zip(names, q, strict=True)}
    return _add(session, "tasks", "posture", {"priority": "soft", "weight": POSTURE_WEIGHT,
                                              "target": target})  # fmt: skip


def add_half_space(session: Session, link: Any) -> TermSpec:
    """A link half-space added (hard): ``link`` one of :func:`links`, the horizontal plane
    :data:`HALF_SPACE_DROP` below its origin now (n = z, the point kept above it); a fresh name
    (``link_half_space``, ``link_half_space_2``, ...)."""
    link = Choice(tuple(links(session))).check(link, "Half-space link")
    _editable(session, "Add a half-space")
    with session.lock:
        p = _link_point(session.world, link, np.zeros(3))
    height = float(p[2])
    if not math.isfinite(height):  # (a chain updated at a finite q: not reached)
        raise ValueError(f"Half-space link: {link!r} has no finite height now")
    return _add(session, "constraints", "link_half_space", {
        "link": link, "normal": [0.0, 0.0, 1.0], "offset": height - HALF_SPACE_DROP,
        "priority": "hard"})  # fmt: skip
