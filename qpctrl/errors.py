"""Exceptions raised by qpctrl."""

from __future__ import annotations


class QpctrlError(Exception):
    """Base class of qpctrl's own errors."""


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
