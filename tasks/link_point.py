"""Whole-arm points (002's virtual objects): a point on any link with a position target."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from qpctrl.closed_chain import ClosedChain
from qpctrl.models import Robot

from .base import Priority, Task, check_vector


class LinkPoint:
    """A point fixed on a link: ``offset`` (m) in the frame ``frame``'s axes from its origin."""

    def __init__(
        self,
        robot: Robot,
        frame: str,
        offset: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        self.offset = check_vector(offset, (3,), f"{frame}.offset").copy()
        self.position = np.zeros(3)
        self.J = np.zeros((3, robot.nq))
        self._stamp = -1
        self._chain: ClosedChain | None = None

    def update(self, chain: ClosedChain) -> None:
        if self._stamp == chain.stamp and self._chain is chain:
            return
        self._stamp = chain.stamp
        self._chain = chain
        oMf: pin.SE3 = chain.data.oMf[self.frame_id]
        r = oMf.rotation @ self.offset
        self.position[:] = oMf.translation + r
        Jf = chain.frame_jacobian(self.frame_id)
        # v_p = v_f + ω × r = v_f − [r]× ω
        self.J[:] = Jf[:3]
        self.J[0] -= r[1] * Jf[5] - r[2] * Jf[4]
        self.J[1] -= r[2] * Jf[3] - r[0] * Jf[5]
        self.J[2] -= r[0] * Jf[4] - r[1] * Jf[3]


class LinkPointTask(Task):
    """A point on a link (an elbow, say) follows a position target: e = p_ref − p, J = ⁰J_p."""

    dim = 3

    def __init__(
        self,
        point: LinkPoint,
        target: np.ndarray | None = None,
        name: str | None = None,
        gain: float = 1.0,
        weight: float | np.ndarray = 1.0,
        priority: Priority = "soft",
        lm_damping: float = 0.0,
    ) -> None:
        super().__init__(name or f"{point.frame}_point", gain, weight, priority, lm_damping)
        self.point = point
        self.target = (
            np.zeros(3)
            if target is None
            else check_vector(target, (3,), f"{self.name}.target").copy()
        )
        self._has_target = target is not None
        self.target_velocity = np.zeros(3)

    def set_target(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        self.target[:] = check_vector(position, (3,), f"{self.name}.target")
        self.target_velocity[:] = (
            0.0
            if velocity is None
            else check_vector(velocity, (3,), f"{self.name}.target_velocity")
        )
        self._has_target = True

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        self.point.update(chain)
        if not self._has_target:  # hold where the point is when first used
            self.target[:] = self.point.position
            self._has_target = True
        np.subtract(self.target, self.point.position, out=self._error)
        J[:] = self.point.J
        np.multiply(self._error, self.gain / dt, out=v)
        v += self.target_velocity
