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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from qpctrl import terms
from qpctrl.checks import WEIGHTS, Choice, shorten
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.terms import TermSpec

if TYPE_CHECKING:
    from .session import Session, World

#: a posture task added from the panel: soft, this weight, its target the joints' values now
POSTURE_WEIGHT = 1e-3
#: m: a half-space added from the panel: the horizontal plane this far below its link's point now
HALF_SPACE_DROP = 0.01
#: the priorities of a user-defined task (``file.py:Class``: no registered kind to ask)
USER_PRIORITIES = ("hard", "soft")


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


# -- the edits ---------------------------------------------------------------------------------------
def _editable(session: Session, what: str) -> None:
    world = session.world
    if world.compliance is not None:
        raise ValueError(
            f"{what}: compliance mode has no task stack (002's joint PD drives the arms)"
        )
    if world.plant is not None:
        raise ValueError(
            f"{what}: the stack is the kinematic QP's and dynamics is on (the torque QP takes the "
            "object task alone); set Dynamics to off to edit it"
        )


def _apply(session: Session, specs: list[tuple[str, TermSpec]], off: set[str], text: str) -> None:
    """The stack ``specs`` (``off`` switched off) into the scenario and a controller rebuilt from
    it, as the Settings path does: built outside the lock (a refusal changes nothing), swapped in
    under it; q, the target and the recording go on."""
    world = session.world
    tasks, constraints = session.stack.tuples(specs, off)
    sc = replace(world.scenario, tasks=tasks, constraints=constraints)
    controller = runner.build_controller(sc, world.robot, world.task)  # (a ScenarioError names it)
    base = replace(world.base, tasks=tasks, constraints=constraints)
    with session.lock:
        if session.world is not world:  # (a load, a reset or a mode change came first)
            raise ValueError(f"stack: {text}: not applied, the world changed meanwhile; edit again")
        world.scenario, world.base, world.controller = sc, base, controller
        session.stack = StackState(base, specs, off)
    session.messages.post("event.stack", "info", f"stack: {text}; the controller rebuilt, the "
                          "run goes on from where it is")  # fmt: skip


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
