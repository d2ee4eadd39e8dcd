"""One priority mechanism for tasks and constraints, as PlaCo has: hard or soft, and a weight.

A **hard** term is a constraint of the QP: an equality (a task, the loop closure) or an inequality (a
link half-space); a **soft** one is the cost ``weight`` · ‖J q̇ − v*‖² (a soft inequality gets a slack
variable s with l ≤ C q̇ + s ≤ u and the cost ``weight`` · ‖s‖², as PlaCo does). ``weight`` is a
number or one per row. Joint position limits and velocity bounds are always hard (a limit is never
traded for a task): their ``priorities`` is ``("hard",)``.

``configure(priority=..., weight=...)`` changes either; any change bumps :attr:`Prioritised.revision`
so that every controller lays its QP out again before its next step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, Literal, TypeVar

import numpy as np

from qpctrl.checks import WEIGHTS, shorten

Priority = Literal["hard", "soft"]
#: a term's weight (each row's, when given per row): [1e-6, 1e6] (qpctrl.checks.WEIGHTS says why)
WEIGHT = WEIGHTS
PRIORITIES: tuple[Priority, ...] = ("hard", "soft")

T = TypeVar("T", bound="Prioritised")


class Prioritised:
    """Base of :class:`~qpctrl.tasks.Task` and :class:`~qpctrl.constraints.Constraint`: a named
    term of ``dim`` rows with a priority and a weight."""

    #: bumped whenever a term's priority, weight (or a task's LM damping) changes
    revision: ClassVar[int] = 0
    #: bumped by any change of a parameter a compiled step holds (a task's gain, the closure's
    #: settings), so that it refreshes them (see qpctrl.control.compiled)
    parameters: ClassVar[int] = 0
    #: the priorities this kind of term accepts
    priorities: ClassVar[tuple[Priority, ...]] = PRIORITIES
    dim: int = 0
    name: str = ""
    priority: Priority = "hard"
    #: True for a constraint of the QP, False for a weighted cost (kept equal to priority == "hard")
    hard: bool = True
    weight: float | np.ndarray = 1.0

    def _set_priority(self, name: str, priority: str, weight: float | np.ndarray) -> None:
        self.name = name
        self.priority = self._check_priority(priority)
        self.hard = self.priority == "hard"
        self.weight = check_weight(weight, self.dim, f"{name}.weight")

    def _check_priority(self, priority: str) -> Priority:
        if priority not in self.priorities:
            always = (
                f" ({type(self).__name__} is always {self.priorities[0]})"
                if len(self.priorities) == 1
                else ""
            )
            expected = " or ".join(repr(p) for p in self.priorities)
            raise ValueError(f"{self.name}.priority: expected {expected}, got {priority!r}{always}")
        return "hard" if priority == "hard" else "soft"

    def configure(
        self: T, priority: Priority | None = None, weight: float | np.ndarray | None = None
    ) -> T:
        """Change the priority or the weight (PlaCo's ``configure``); returns the term."""
        if priority is not None:
            self.priority = self._check_priority(priority)
            self.hard = self.priority == "hard"
            Prioritised.revision += 1
        if weight is not None:
            self.weight = check_weight(weight, self.dim, f"{self.name}.weight")
            Prioritised.revision += 1
        return self

    def row_weights(self) -> np.ndarray:
        """The weight of each of the ``dim`` rows."""
        return np.broadcast_to(np.asarray(self.weight, dtype=float), (self.dim,)).copy()


def check_weight(weight: float | np.ndarray, dim: int, field: str) -> float | np.ndarray:
    """A weight in :data:`WEIGHT`'s range: one number, or ``dim`` of them."""
    if isinstance(weight, (bool, np.bool_)):
        return WEIGHT.check(weight, field)
    try:
        w = np.asarray(weight, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return WEIGHT.check(weight, field)
    if w.ndim == 0:
        return WEIGHT.check(float(w), field)
    if w.shape != (dim,) or not all(WEIGHT.contains(float(x)) for x in w):
        raise ValueError(
            f"{field}: expected {WEIGHT.describe()} or {dim} of them, got {shorten(weight)}"
        )
    return w.copy()


def setting(name: str, check: Callable[[Any, str], Any] | None = None) -> property:
    """An attribute of a term whose change bumps :attr:`Prioritised.parameters` (a compiled step
    holds its value: it reads it again at its next step); ``check(value, field)`` returns the
    value to keep or raises naming the field."""
    key = "_" + name

    def get(self: object) -> Any:
        return getattr(self, key)

    def set_(self: object, value: Any) -> None:
        if check is not None:
            value = check(value, f"{getattr(self, 'name', type(self).__name__)}.{name}")
        setattr(self, key, value)
        Prioritised.parameters += 1

    return property(get, set_)
