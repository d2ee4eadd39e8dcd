"""The constraint interface: bounds on q̇, or rows, each with a priority, a weight and a residual.

Box constraints (joint position limits, velocity bounds) tighten ``lb ≤ q̇ ≤ ub`` and are always
hard. Row constraints (link half-spaces, the singularity barrier) give ``l ≤ C q̇ ≤ u``: hard, or soft
with a slack variable and the cost ``weight`` · ‖s‖². Equality constraints (the loop closure) give
``C q̇ = b``: hard, or soft as the cost ``weight`` · ‖C q̇ − b‖². See :mod:`qpctrl.priority`.

A constraint may also take part in the step beyond its rows (the loop closure does): the controller
calls :meth:`~Constraint.after_solve` (True: the rows changed, solve again), asks
:meth:`~Constraint.needs_projection` (project the step's end back onto the constraint, Newton on its
position-level :meth:`~Constraint.miss`) and calls :meth:`~Constraint.after_step`, on the
constraints that override them.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from qpctrl.kinematics import ClosedChain
from qpctrl.priority import Prioritised, Priority

#: a velocity box: (lower bounds, upper bounds) on q̇
Box = tuple[np.ndarray, np.ndarray]


class Constraint(Prioritised):
    """Base class. ``kind`` is "box", "rows" or "equality"."""

    kind: ClassVar[str] = "box"
    dim: int = 0
    #: a box constraint whose bounds do not depend on q or dt (filled once per layout)
    constant: ClassVar[bool] = False
    #: the unit of the residual (and of the error, for an equality)
    unit: ClassVar[str] = ""
    #: size of the error vector an equality constraint reports (0: none)
    error_dim: int = 0
    #: how many Newton steps :meth:`miss` may take when the step's end is projected (0: never)
    max_corrections: int = 0
    #: the projection stops when every component of the miss is below this
    tolerance: float = 1e-8

    def __init__(
        self, name: str, priority: Priority = "hard", weight: float | np.ndarray = 1.0
    ) -> None:
        self._set_priority(name, priority, weight)
        self.error = np.zeros(self.error_dim)

    # -- box constraints --------------------------------------------------------------------------
    def bounds(self, chain: ClosedChain, dt: float, lb: np.ndarray, ub: np.ndarray) -> None:
        """Tighten the velocity box in place (box constraints)."""
        raise NotImplementedError

    def bounds_from(self, chain: ClosedChain, dt: float, base: Box, out: Box) -> None:
        """``out = base`` (each an (lb, ub) pair) tightened by this constraint: one pass where a
        subclass can fuse the copy and its bounds."""
        out[0][:] = base[0]
        out[1][:] = base[1]
        self.bounds(chain, dt, out[0], out[1])

    # -- row and equality constraints -------------------------------------------------------------
    def rows(
        self, chain: ClosedChain, dt: float, C: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> None:
        """Write this step's rows ``lower ≤ C q̇ ≤ upper`` (for an equality, ``lower`` is
        ``upper``: the right-hand side)."""
        raise NotImplementedError

    def residual(self, chain: ClosedChain, qdot: np.ndarray, dt: float) -> float:
        """How much ``qdot`` violates this step's constraint, in :attr:`unit` (0 when it holds)."""
        raise NotImplementedError

    def error_parts(self) -> list[tuple[str, slice, str]]:
        """(label, rows, unit) of the parts of :attr:`error` (an equality constraint's own error)."""
        return [("", slice(0, self.error_dim), self.unit)] if self.error_dim else []

    # -- taking part in the step --------------------------------------------------------------------
    def after_solve(self, chain: ClosedChain, qdot: np.ndarray, dt: float) -> bool:
        """Look at the QP's solution; True when this constraint rewrote its rows and the QP must be
        solved again (at most once a step)."""
        return False

    def needs_projection(self, speed2: float, dt: float) -> bool:
        """Whether the step's end must be projected back onto this constraint (``speed2`` = ‖q̇‖²)."""
        return False

    def miss(self, chain: ClosedChain, q_next: np.ndarray, J: np.ndarray) -> np.ndarray:
        """The position-level error the step to ``q_next`` leaves beyond what it aims at, and the
        constraint's Jacobian at ``q_next`` into ``J`` (for the projection)."""
        raise NotImplementedError

    def after_step(
        self, chain: ClosedChain, qdot: np.ndarray, dt: float, q_next: np.ndarray
    ) -> None:
        """The step is done: q̇ applied, ``q_next`` reached."""

    def reset(self) -> None:
        """Forget what was learnt from the steps so far (q does not continue from the last step)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, priority={self.priority!r})"
