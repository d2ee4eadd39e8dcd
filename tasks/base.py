"""The task interface: a Jacobian, a desired velocity, a gain, and a priority and weight.

A task of dimension m contributes rows J (m × n) and a desired velocity v* (m) to the QP in the joint
velocities q̇ of the whole closed chain:

    v* = v_ff + (gain / dt) · e,   e = x_ref − x   (the task error, in the task's coordinates)

``gain`` ∈ [0, 1] is the fraction of the error corrected in one step (as in Pink); ``v_ff`` is the
reference's feed-forward velocity. Priorities are those of every term of the QP
(:mod:`qpctrl.priority`): a ``"hard"`` task is the equality J q̇ = v*, a ``"soft"`` one the cost
``weight`` · ‖J q̇ − v*‖²; ``weight`` may be a number or one per row.

``lm_damping`` (≥ 0) adds the Levenberg-Marquardt term μ‖q̇‖², μ = lm_damping · eᵀ W e, to the cost of a
soft task (as Pink's tasks do): negligible near the target, it grows with the error, so a target out
of reach gives a damped, steady least-squares motion instead of q̇ jumping between its bounds.
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np

from qpctrl.checks import Range
from qpctrl.kinematics import ClosedChain
from qpctrl.priority import Prioritised, Priority

__all__ = ["GAIN", "LM_DAMPING", "Priority", "Task", "TaskOptions"]

#: a task's gain: the fraction of its error corrected in one step
GAIN = Range(0.0, 1.0, meaning="the fraction of the error corrected per step")
#: a task's Levenberg-Marquardt damping
LM_DAMPING = Range(0.0, unit="1/task unit²")


class TaskOptions(TypedDict, total=False):
    """The keyword options every task takes (see :class:`Task`)."""

    gain: float
    weight: float | np.ndarray
    priority: Priority
    lm_damping: float


class Task(Prioritised):
    """Base class. Subclasses set ``dim`` and ``unit`` and implement :meth:`fill`."""

    dim: int = 0
    #: the reference law (eq. 33) uses a task with ``secondary = True`` as its null-space term Z.
    secondary: bool = False
    #: the unit of the error's rows (for a mixed error, see :meth:`error_parts`)
    unit: str = ""

    def __init__(
        self,
        name: str,
        gain: float = 1.0,
        weight: float | np.ndarray = 1.0,
        priority: Priority = "soft",
        lm_damping: float = 0.0,
    ) -> None:
        self._set_priority(name, priority, weight)
        self.gain = GAIN.check(gain, f"{name}.gain")
        self.lm_damping = LM_DAMPING.check(lm_damping, f"{name}.lm_damping")
        self._error = np.zeros(self.dim)

    def configure(
        self,
        priority: Priority | None = None,
        weight: float | np.ndarray | None = None,
        gain: float | None = None,
        lm_damping: float | None = None,
    ) -> Task:
        """Change the priority, weight, gain or LM damping (PlaCo's ``configure``); returns the task."""
        super().configure(priority, weight)
        if gain is not None:
            self.gain = GAIN.check(gain, f"{self.name}.gain")
        if lm_damping is not None:
            self.lm_damping = LM_DAMPING.check(lm_damping, f"{self.name}.lm_damping")
            Prioritised.revision += 1
        return self

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write this step's rows: J (dim × n) and v* (dim), from ``chain`` (already updated)."""
        raise NotImplementedError

    @property
    def error(self) -> np.ndarray:
        """The error e = x_ref − x found by the last :meth:`fill`."""
        return self._error

    def error_norm(self) -> float:
        return float(np.sqrt(self._error @ self._error))

    def error_parts(self) -> list[tuple[str, slice, str]]:
        """(label, rows, unit) of the error's parts: one part in ``unit`` unless a task mixes units."""
        return [("", slice(0, self.dim), self.unit)]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, priority={self.priority!r}, gain={self.gain}, dim={self.dim})"
