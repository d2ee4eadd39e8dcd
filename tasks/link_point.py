"""Whole-arm points: a point on any link (an elbow, say) with a position target."""

from __future__ import annotations

from typing import Unpack

import numpy as np

from qpctrl.checks import in_place
from qpctrl.kinematics import ClosedChain, LinkPoint

from .base import Task, TaskOptions


class LinkPointTask(Task):
    """A point on a link (an elbow, say) follows a position target: e = p_ref − p, J = ⁰J_p."""

    dim = 3
    unit = "m"

    def __init__(
        self,
        point: LinkPoint,
        target: np.ndarray | None = None,
        name: str | None = None,
        **options: Unpack[TaskOptions],
    ) -> None:
        super().__init__(name or f"{point.frame}_point", **options)
        self.point = point
        self.target = np.zeros(3) if target is None else target  # (checked, copied)
        self._has_target = target is not None
        self.target_velocity = np.zeros(3)

    # read in place by a compiled step: assigning them copies into them
    target = in_place("target", 3)
    """The point's target position (m, frame-0 axes; assigning copies in place)."""
    target_velocity = in_place("target_velocity", 3)
    """The target's feed-forward velocity (m/s, frame-0 axes; assigning copies in place)."""

    def set_target(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Target position (m) and feed-forward velocity (m/s, default 0), frame-0 axes."""
        self.target = position  # (checked and copied in place)
        if velocity is None:
            self.target_velocity[:] = 0.0
        else:
            self.target_velocity = velocity
        self._has_target = True

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write the rows: the point's Jacobian and v* = v_ff + gain · (p_target − p)/dt (the point held where it is when no target was set)."""
        self.point.update(chain)
        if not self._has_target:  # hold where the point is when first used
            self.target[:] = self.point.position
            self._has_target = True
        np.subtract(self.target, self.point.position, out=self._error)
        J[:] = self.point.J
        np.multiply(self._error, self.gain / dt, out=v)
        v += self.target_velocity
