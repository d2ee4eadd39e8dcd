"""Exceptions raised by qpctrl."""

from __future__ import annotations


class QpctrlError(Exception):
    """Base class of qpctrl's own errors."""


class ModelError(QpctrlError, ValueError):
    """A model that cannot be built or used as asked: a URDF that does not parse, a joint that is not
    one-DOF, a loop that is open at the grasp posture, a locked joint outside its limits. The message
    names the field, the value and what was expected."""


class ClosureError(QpctrlError, RuntimeError):
    """The loop cannot be closed: the target is unreachable or the passive Jacobian is singular.

    ``reason`` is ``"unreachable"`` or ``"singular"``; ``residual`` is the closure error norm reached
    and ``q`` the last configuration tried.
    """

    def __init__(self, message: str, reason: str, residual: float, q: object = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.residual = residual
        self.q = q


class SingularSchemeError(QpctrlError, ValueError):
    """An actuation scheme whose passive block G_p is singular at this configuration (eq. 11 of 000)."""


class InfeasibleError(QpctrlError, RuntimeError):
    """Hard tasks or constraints that cannot all hold with the limits at this step.

    ``conflicts`` names them: hard tasks (with the residual they would keep), and the joint bounds
    active at the closest feasible motion.
    """

    def __init__(self, message: str, conflicts: list[str]) -> None:
        super().__init__(message)
        self.conflicts = conflicts


class SolverError(QpctrlError, RuntimeError):
    """A QP backend failed; ``status`` is its own status."""

    def __init__(self, message: str, solver: str, status: str) -> None:
        super().__init__(message)
        self.solver = solver
        self.status = status
