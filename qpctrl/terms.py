"""The registry of term kinds: every task and constraint a scenario can name, in one place (issue 29).

A *kind* is what a ``[[tasks]]`` or ``[[constraints]]`` table of a scenario names with ``type``:
``"posture"``, ``"link_half_space"``, ... Each kind is declared once, in the module of the term it
builds (``tasks/joints.py`` declares ``posture`` and ``damping``, ``constraints/half_space.py``
declares ``link_half_space``), by a :class:`TermKind`: its scenario fields with their checks and
defaults, its waypoints' fields if its target moves, how its target is set (:attr:`TermKind.target`)
and its builder. The scenario layer parses tables with :meth:`TermKind.parse` and builds terms
with :meth:`TermKind.build`; the command line's and the user guide's table of kinds is
:func:`kinds`. Adding a built-in kind is its module: it registers itself on import
(``qpctrl.tasks`` and ``qpctrl.constraints`` import every module they hold).

The keys every table has, whatever its kind: ``type``, ``name`` (unique in the scenario; default:
the kind's name, numbered from the second of a kind), ``priority`` (``"hard"`` or ``"soft"``, among
the kind's :attr:`TermKind.priorities`) and ``weight`` (a soft term's cost weight; a number in
[1e-6, 1e6]).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from qpctrl.checks import (
    WEIGHTS,
    Choice,
    Range,
    check_vector,
    shorten,
    shorten_text,
    suggestion,
    unit_vector,
)

__all__ = [
    "ANGLE",
    "COMMON_KEYS",
    "DURATION",
    "HOLD",
    "LENGTH",
    "PD_FORM",
    "REQUIRED",
    "BuildContext",
    "Built",
    "Field",
    "TermKind",
    "TermSpec",
    "acceleration_table",
    "check_bool",
    "check_joint_table",
    "check_name_list",
    "check_normal",
    "check_text",
    "check_vector3",
    "frame_of",
    "get",
    "kind_of",
    "kinds",
    "kinds_table",
    "register",
]

Role = Literal["task", "constraint"]
#: a field's check: (the value as read, where it was read: "tasks[1].target") → the checked value;
#: raises ValueError naming ``where``
Check = Callable[[Any, str], Any]
#: the keys every term's table has, beside its kind's own fields
COMMON_KEYS = ("type", "name", "priority", "weight")
#: a task's form at acceleration level unless its kind says otherwise (TermKind.acceleration): its
#: rows J and error e through the task-space PID of 000 Fig. 10 (qpctrl.dynamics.torque)
PD_FORM = "J q̈ = a* − J̇q̇, a* = K_p e + K_d (ė* − J q̇) + K_i ∫e dt (000 Fig. 10's PID)"
#: a term's name: what the step's status, the metrics and the UI call it
NAME_LIMIT = 100
#: a scenario's own ranges: its targets stay within a kilometre, its times within 11 days
DURATION = Range(0.0, 1e6, low_open=True, unit="s")
HOLD = Range(0.0, 1e6, unit="s")
LENGTH = Range(-1e3, 1e3, unit="m")
ANGLE = Range(-1e3, 1e3, unit="rad")


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: a field without a default: the table must give it
REQUIRED: Any = _Required()


@dataclass(frozen=True)
class Field:
    """One key of a kind's table: its check, its default (:data:`REQUIRED` if none) and what it
    means (with its unit), for the user guide's table and the error messages."""

    name: str
    check: Check
    default: Any = REQUIRED
    doc: str = ""

    @property
    def required(self) -> bool:
        return self.default is REQUIRED


@dataclass
class BuildContext:
    """What a builder may read: the robot (a :class:`qpctrl.models.Robot` holding the object at
    its start configuration), the scenario's folder (a user's files are found from it) and one
    object frame shared by every term on the held object (:meth:`object_frame`)."""

    robot: Any
    base: Path | None = None
    make_object_frame: Callable[[], Any] | None = None
    _object: Any = None

    def object_frame(self) -> Any:
        """The held object's :class:`~qpctrl.kinematics.ObjectFrame`, made once per context."""
        if self._object is None:
            if self.make_object_frame is None:
                raise ValueError("this build context has no object frame")
            self._object = self.make_object_frame()
        return self._object


@dataclass
class Built:
    """A built term: the :class:`~qpctrl.tasks.Task` or :class:`~qpctrl.constraints.Constraint`,
    and for a term whose target moves, ``schedule(t)`` (sets the target at time t, feed-forward
    included) and the reference ``trajectory`` (a :class:`~qpctrl.tasks.Trajectory`)."""

    term: Any
    schedule: Callable[[float], None] | None = None
    trajectory: Any = None


@dataclass(frozen=True)
class TermSpec:
    """A term as a scenario gives it, checked: its kind, name, priority, weight, its kind's
    fields (defaults filled in) and its waypoints' fields; ``where`` is the table it came from
    (``"tasks[1]"``), for messages."""

    kind: str
    name: str
    priority: str
    weight: float
    values: Mapping[str, Any] = field(default_factory=dict)
    waypoints: tuple[Mapping[str, Any], ...] = ()
    where: str = ""


Builder = Callable[[BuildContext, TermSpec], Built]


@dataclass(frozen=True)
class TermKind:
    """A kind of task or constraint a scenario can name (see the module docstring).

    ``target`` says how the term's target is set, for the UI's handles and for sweeps: ``"point"``
    (a position, m), ``"plane"`` (a unit normal and an offset), ``"pose"`` (an SE3), ``"joints"``
    (joint values), ``"orientation"`` (a rotation) or ``""`` (none: a constraint's fixed data):
    the ``target_kind`` its class declares with its target interface (:mod:`qpctrl.tasks.target`).
    ``object_task``: a task on the held object, the scenario's *primary* task (its waypoints, its
    ``target_reached`` check, the UI's gizmo); a scenario holds exactly one.
    """

    name: str
    role: Role
    cls: type
    summary: str
    fields: tuple[Field, ...]
    build: Builder
    priority: str = "soft"
    weight: float = 1.0
    priorities: tuple[str, ...] = ("hard", "soft")
    waypoint_fields: tuple[Field, ...] = ()
    target: str = ""
    object_task: bool = False
    #: the built term's default name (the kind's name when empty)
    label: str = ""
    #: its form at acceleration level, for the torque QP of a dynamic scenario
    #: (:mod:`qpctrl.dynamics.torque`), in words: None for a task is :data:`PD_FORM` (its own J
    #: and error through the task-space PD), for a constraint none; "" none (refused there)
    acceleration: str | None = None

    @property
    def acceleration_form(self) -> str:
        """Its form at acceleration level ("": it has none; a dynamic scenario refuses it)."""
        if self.acceleration is None:
            return PD_FORM if self.role == "task" else ""
        return self.acceleration

    @property
    def keys(self) -> tuple[str, ...]:
        """Every key its table may hold."""
        extra = ("waypoints",) if self.waypoint_fields else ()
        return (*COMMON_KEYS, *(f.name for f in self.fields), *extra)

    def parse(self, table: Mapping[str, Any], where: str, name: str | None = None) -> TermSpec:
        """The table checked: every key known (else the closest are named), every field checked
        by its own check, the defaults filled in; ValueError names ``where`` and the key."""
        for key in table:
            if key not in self.keys:
                raise ValueError(
                    f"{where}: unknown key {shorten_text(str(key))!r} for a {self.name} "
                    f"{self.role}{suggestion(str(key), self.keys)}"
                )
        priority = Choice(self.priorities).check(
            table.get("priority", self.priority), f"{where}.priority"
        )
        weight = WEIGHTS.check(table.get("weight", self.weight), f"{where}.weight")
        term_name = _name(table.get("name", name or self.label or self.name), f"{where}.name")
        values = _fields(self.fields, table, where)
        waypoints: tuple[Mapping[str, Any], ...] = ()
        if self.waypoint_fields:
            raw = table.get("waypoints", [])
            if not isinstance(raw, list) or not raw:
                raise ValueError(
                    f"{where}.waypoints: expected at least one [[{_table_path(where)}.waypoints]] "
                    f"table, got {shorten(raw)}"
                )
            checked = []
            for i, wp in enumerate(raw):
                at = f"{where}.waypoints[{i}]"
                if not isinstance(wp, dict):
                    raise ValueError(f"{at}: expected a table, got {shorten(wp)}")
                valid = [f.name for f in self.waypoint_fields]
                for key in wp:
                    if key not in valid:
                        raise ValueError(
                            f"{at}: unknown key {shorten_text(str(key))!r}{suggestion(str(key), valid)}"
                        )
                checked.append(_fields(self.waypoint_fields, wp, at))
            waypoints = tuple(checked)
        return TermSpec(self.name, term_name, priority, weight, values, waypoints, where)


def _table_path(where: str) -> str:
    """``tasks[1]`` → ``tasks`` (the TOML array of tables a waypoint goes under)."""
    return where.split("[", 1)[0]


def _name(value: Any, where: str) -> str:
    if (
        not isinstance(value, str)
        or not value
        or len(value) > NAME_LIMIT
        or not value.isprintable()
    ):
        raise ValueError(
            f"{where}: expected a printable name of 1 to {NAME_LIMIT} characters, got {shorten(value)}"
        )
    return value


def _fields(declared: Iterable[Field], table: Mapping[str, Any], where: str) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for f in declared:
        if f.name in table:
            values[f.name] = f.check(table[f.name], f"{where}.{f.name}")
        elif f.required:
            raise ValueError(f"{where}: missing required key {f.name!r} ({f.doc})")
        else:
            values[f.name] = f.default
    return values


# -- checks the kinds' fields share --------------------------------------------------------------
def check_vector3(rng: Range) -> Check:
    """A list of 3 numbers, each within ``rng``, as a tuple."""

    def check(value: Any, where: str) -> tuple[float, ...]:
        if not isinstance(value, list) or len(value) != 3:
            raise ValueError(f"{where}: expected a list of 3 numbers, got {shorten(value)}")
        return tuple(rng.check(v, f"{where}[{i}]") for i, v in enumerate(value))

    return check


def check_normal(value: Any, where: str) -> tuple[float, ...]:
    """A plane's normal: 3 finite numbers, not all 0; kept as the unit vector."""
    if not isinstance(value, list) or len(value) != 3:
        raise ValueError(f"{where}: expected a list of 3 numbers, got {shorten(value)}")
    for i, v in enumerate(value):
        Range().check(v, f"{where}[{i}]")
    return tuple(float(x) for x in unit_vector(check_vector(value, (3,), where), where))


def check_bool(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{where}: expected true or false, got {shorten(value)}")
    return value


def check_text(limit: int = NAME_LIMIT) -> Check:
    """A string of at most ``limit`` characters without NUL."""

    def check(value: Any, where: str) -> str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {shorten(value)}")
        if len(value) > limit or "\x00" in value:
            raise ValueError(
                f"{where}: expected a string of at most {limit} characters without NUL, got "
                f"{shorten(value)}"
            )
        return value

    return check


def check_joint_table(rng: Range) -> Check:
    """A table of joint names (or 1-based numbers as "q7") to values within ``rng``; the names are
    checked against the model when the term is built."""

    def check(value: Any, where: str) -> dict[str, float]:
        if not isinstance(value, dict):
            raise ValueError(f"{where}: expected a table of joint values, got {shorten(value)}")
        return {str(k): rng.check(v, f"{where}.{k}") for k, v in value.items()}

    return check


def check_name_list(value: Any, where: str) -> tuple[str, ...]:
    """A list of names (joints, frames), each a string."""
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{where}: expected a list of names, got {shorten(value)}")
    return tuple(value)


def frame_of(robot: Any, name: str, where: str) -> str:
    """``name`` if the model has a frame (or a joint's frame) of that name; ValueError naming
    ``where`` and the closest names otherwise."""
    try:
        robot.frame_id(name, where)
    except KeyError as exc:
        raise ValueError(exc.args[0]) from None
    return name


_REGISTRY: dict[str, TermKind] = {}


def register(kind: TermKind) -> TermKind:
    """Add a kind (its module does, on import); a second kind of the same name is refused."""
    known = _REGISTRY.get(kind.name)
    if known is not None and known is not kind:
        raise ValueError(f"term kind {kind.name!r}: already registered by {known.cls.__module__}")
    _REGISTRY[kind.name] = kind
    return kind


def get(name: str, role: Role | None = None, where: str = "type") -> TermKind:
    """The kind ``name`` (of ``role`` if given); ValueError names the closest kinds."""
    kind = _REGISTRY.get(name)
    if kind is None or (role is not None and kind.role != role):
        valid = [k.name for k in kinds(role)]
        what = f"{role} kind" if role else "term kind"
        user = (
            ' (or a user-defined task as "file.py:Class" or "module:Class")'
            if role != "constraint"
            else ""
        )
        raise ValueError(
            f"{where}: unknown {what} {shorten_text(name)!r}{suggestion(name, valid)}{user}"
        )
    return kind


def kinds(role: Role | None = None) -> list[TermKind]:
    """The registered kinds (of ``role``), by name."""
    return sorted(
        (k for k in _REGISTRY.values() if role is None or k.role == role), key=lambda k: k.name
    )


def _default(f: Field) -> str:
    d = f.default
    if d is REQUIRED:
        return "required"
    if d is None:
        return "none"
    if isinstance(d, tuple):
        return "[" + ", ".join(f"{x:g}" for x in d) + "]"
    if isinstance(d, dict):
        return "{}"
    if isinstance(d, bool):
        return str(d).lower()
    if isinstance(d, float):
        return f"{d:g}"
    return f'"{d}"' if isinstance(d, str) else str(d)


def kinds_table(role: Role | None = None) -> str:
    """The registered kinds as a Markdown table (the user guide's, made by its build from this):
    each kind's name, role, what it does, its priorities and defaults, its fields (default:
    meaning) and its waypoints' fields."""
    rows = ["| `type` | | what it does | priority, weight | its keys (default): meaning |",
            "|---|---|---|---|---|"]  # fmt: skip
    for k in kinds(role):
        keys = "<br>".join(f"`{f.name}` ({_default(f)}): {f.doc}" for f in k.fields) or "none"
        if k.waypoint_fields:
            keys += "<br>waypoints: " + ", ".join(f"`{f.name}`" for f in k.waypoint_fields)
        priorities = "/".join(k.priorities)
        rows.append(f"| `{k.name}` | {k.role} | {k.summary} | {priorities}; default {k.priority}, "
                    f"{k.weight:g} | {keys} |")  # fmt: skip
    return "\n".join(rows)


def kind_of(term: object) -> TermKind | None:
    """The registered kind whose class ``term`` is (None: a term of no kind, made in code)."""
    return next((k for k in _REGISTRY.values() if type(term) is k.cls), None)


def acceleration_table() -> str:
    """Each registered kind's form at acceleration level (:attr:`TermKind.acceleration_form`, the
    torque QP's) as a Markdown table: the dynamics guide's, made by its build from this."""
    rows = ["| `type` | | at acceleration level (the torque QP) |", "|---|---|---|"]
    for k in kinds():
        form = k.acceleration_form or "none: refused in a dynamic scenario"
        rows.append(f"| `{k.name}` | {k.role} | {form} |")
    return "\n".join(rows)
