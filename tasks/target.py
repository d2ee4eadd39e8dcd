"""The target interface (issue 29): one way to set any task's target, whatever its kind.

Every task with a target declares its :attr:`~qpctrl.tasks.Task.target_kind`, the same word as its
scenario kind's :attr:`qpctrl.terms.TermKind.target`, and its target in that kind's form, a
:data:`Goal`:

============== ======================================================= ==========================
kind           the goal                                                its velocity (fed forward)
============== ======================================================= ==========================
``point``      a position (3, m, base frame)                           (3,) m/s
``pose``       a placement (a ``pinocchio.SE3``)                       the twist [v; ω] (6,)
``plane``      a :class:`Plane` {x : nᵀx = offset}                     [ṅ; ȯffset] (4,)
``joints``     the joints' values (the task's joints, rad)             none (the task has none)
``orientation`` a rotation (3 × 3), or a direction (3) for an alignment ω (3,) rad/s
============== ======================================================= ==========================

The methods, on :class:`~qpctrl.tasks.Task` (a task without a target refuses them, said in words):
``goal()`` (a copy of the target in force), ``set_goal(goal, velocity)``, ``follow(goal, dt,
max_speed, max_turn)`` (the speed-limited move towards a goal that the browser UI makes each step,
its step over dt fed forward), ``copy_target_from(other)``, ``caught_up(goal)`` (the target in
force is the goal), ``distance_to(goal, point)`` (m: a point's distance to the goal's position),
``goal_of(placement)`` (a gizmo's placement as this kind's goal) and ``placement(near)`` (the
target as a gizmo's placement). The session of the browser UI, the runner and the peers use these
only: none of them looks at a task's class.

This module holds what the kinds share: the :class:`Plane`, and the steps bounded by a speed
(:func:`limited`) or a turn rate (:func:`turn_limited`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, TypeAlias

import numpy as np
import pinocchio as pin

from qpctrl.checks import check_vector, shorten, unit_vector

__all__ = [
    "CAUGHT_UP",
    "STILL",
    "TARGET_KINDS",
    "Goal",
    "Plane",
    "PointTarget",
    "TargetKind",
    "frame_with_z",
    "limited",
    "shortest_turn",
    "turn_limited",
]

TargetKind: TypeAlias = Literal["point", "pose", "plane", "joints", "orientation"]
#: the kinds of target a task may declare (``""``: none)
TARGET_KINDS: tuple[str, ...] = ("point", "pose", "plane", "joints", "orientation")
#: a step smaller than this (m or rad) is none: ``follow`` feeds no velocity forward for it
STILL = 1e-12
#: ``caught_up``: the target within this of the goal (m, rad)
CAUGHT_UP = 1e-9


@dataclass(frozen=True, eq=False)
class Plane:
    """The plane {x : nᵀx = offset}: ``normal`` n a unit 3-vector (base frame), ``offset`` in m.
    Refused (ValueError naming the field) unless n is 3 finite numbers of unit length (within
    1e-9) and the offset finite; :meth:`through` and :meth:`of` scale a normal of any length."""

    normal: np.ndarray
    offset: float

    def __post_init__(self) -> None:
        n = np.array(check_vector(self.normal, (3,), "plane.normal"), dtype=float)
        length = float(np.linalg.norm(n))
        if abs(length - 1.0) > 1e-9:
            raise ValueError(
                f"plane.normal: expected a unit vector (length 1), got {shorten(n.tolist())} "
                f"(length {length:.6g}); Plane.of scales one"
            )
        d = self.offset
        if isinstance(d, bool) or not isinstance(d, int | float | np.floating):
            raise ValueError(f"plane.offset: expected a number (m), got {shorten(d)}")
        if not math.isfinite(float(d)):
            raise ValueError(f"plane.offset: expected a finite number (m), got {d!r}")
        n.flags.writeable = False
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "offset", float(d))

    @classmethod
    def of(cls, normal: Any, offset: float, field: str = "plane") -> Plane:
        """The plane nᵀx = offset with n = ``normal`` scaled to unit length (the offset as given)."""
        return cls(unit_vector(normal, f"{field}.normal"), offset)

    @classmethod
    def through(cls, normal: Any, point: Any, field: str = "plane") -> Plane:
        """The plane with this normal (scaled to unit length) through this point (m)."""
        u = unit_vector(normal, f"{field}.normal")
        return cls(u, float(u @ check_vector(point, (3,), f"{field}.point")))

    def distance(self, point: np.ndarray) -> float:
        """m: how far ``point`` is from the plane, |offset − nᵀp|."""
        return abs(self.offset - float(self.normal @ point))

    def project(self, point: np.ndarray) -> np.ndarray:
        """The plane's point nearest ``point`` (a new array)."""
        p = np.array(point, dtype=float)
        p += (self.offset - float(self.normal @ p)) * self.normal
        return p

    def __repr__(self) -> str:
        return f"Plane(normal={self.normal.tolist()}, offset={self.offset!r})"


#: a target in its kind's form (see the module's table)
Goal: TypeAlias = np.ndarray | pin.SE3 | Plane


def limited(d: np.ndarray, limit: float) -> np.ndarray:
    """The step ``d`` shortened to the length ``limit`` if it is longer (its direction kept)."""
    n = float(np.linalg.norm(d))
    return d if n <= limit else d * (limit / n)


def turn_limited(w: np.ndarray, limit: float) -> np.ndarray:
    """A rotation vector ``w`` (rad) shortened to the angle ``limit`` if it turns further."""
    a = float(np.linalg.norm(w))
    return w if a <= limit else w * (limit / a)


def shortest_turn(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The rotation vector (rad) of the shortest turn that takes the unit vector ``a`` onto the
    unit vector ``d``: θ u with u = unit(a × d), θ the angle between them; opposite vectors turn
    by π about an axis orthogonal to ``a``."""
    s = np.cross(a, d)
    sin = float(np.linalg.norm(s))
    theta = math.atan2(sin, float(a @ d))
    if sin > 1e-12:
        return np.asarray(s * (theta / sin))
    if theta < 1.0:  # the same direction
        return np.zeros(3)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, helper)
    return np.asarray(u * (math.pi / float(np.linalg.norm(u))))


def frame_with_z(u: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is u (normalised; u finite and not zero: ValueError otherwise,
    never a NaN frame)."""
    norm = float(np.linalg.norm(u))
    if not math.isfinite(norm) or norm < 1e-12:
        raise ValueError(
            f"a plane normal: expected a direction, got {shorten(np.asarray(u).tolist())}"
        )
    z = np.asarray(u, dtype=float) / norm
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def follow_point(task: Any, goal: Any, dt: float, max_speed: float) -> None:
    """A point target's ``follow`` (an object point's, a link point's): ``task.target`` moved
    towards ``goal`` by at most ``max_speed`` · dt (m), that step over dt fed forward through
    ``task.set_target(position, velocity)`` (none for a step of at most :data:`STILL`)."""
    d = check_vector(goal, (3,), f"{task.name}.goal") - task.target
    step = limited(d, max_speed * dt)
    task.set_target(task.target + step, step / dt if float(np.linalg.norm(d)) > STILL else None)


def point_gap(task: Any, goal: Any) -> float:
    """m: a point target's distance to ``goal``."""
    return float(np.linalg.norm(task.target - check_vector(goal, (3,), f"{task.name}.goal")))


def check_placement(value: Any, field: str) -> pin.SE3:
    """``value`` if it is a pinocchio.SE3 of finite numbers, else ValueError naming ``field``."""
    if not isinstance(value, pin.SE3):
        raise ValueError(f"{field}: expected a pinocchio.SE3, got {type(value).__name__}")
    check_vector(value.homogeneous, (4, 4), field)
    return value


class PointTarget:
    """The target interface of a task whose target is a point (m, frame-0 axes; kept in its
    ``target`` array and set by its own ``set_target(position, velocity)``): ObjectPointTask's
    and LinkPointTask's. Listed before the task's base so that these override Task's defaults."""

    target_kind = "point"
    name: str
    target: np.ndarray

    def set_target(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        raise NotImplementedError  # (the task's own)

    def goal(self) -> np.ndarray:
        """A copy of the target position (m, frame-0 axes)."""
        return np.array(self.target)

    def set_goal(self, goal: Goal, velocity: np.ndarray | None = None) -> None:
        """:meth:`set_target`: a position (m) and its velocity (m/s)."""
        self.set_target(check_vector(goal, (3,), f"{self.name}.target"), velocity)

    def follow(self, goal: Goal, dt: float, max_speed: float, max_turn: float) -> None:
        """At most ``max_speed`` · dt towards ``goal`` (m), that step over dt fed forward."""
        follow_point(self, goal, dt, max_speed)

    def caught_up(self, goal: Goal) -> bool:
        """The target within :data:`CAUGHT_UP` m of ``goal``."""
        return point_gap(self, goal) < CAUGHT_UP

    def distance_to(self, goal: Goal, point: np.ndarray) -> float:
        """m: ‖goal − point‖."""
        return float(np.linalg.norm(check_vector(goal, (3,), f"{self.name}.goal") - point))

    def goal_of(self, placement: pin.SE3) -> np.ndarray:
        """The placement's position."""
        return np.array(check_placement(placement, f"{self.name}.goal").translation)

    def placement(self, near: np.ndarray) -> pin.SE3:
        """The target position, in the world axes."""
        return pin.SE3(np.eye(3), np.array(self.target))
