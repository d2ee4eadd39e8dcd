"""Joint position limits and joint velocity bounds as a box on q̇."""

from __future__ import annotations

from typing import Any

import numpy as np

from qpctrl.checks import check_positive
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot
from qpctrl.priority import Prioritised

from .base import Box, Constraint


class JointPositionLimits(Constraint):
    """q_min + margin ≤ q + q̇ dt ≤ q_max − margin, as  gain (q_min + m − q)/dt ≤ q̇ ≤ gain (q_max − m − q)/dt.

    A continuous joint has no position limit (q_min = −inf, q_max = +inf): its bounds stay infinite
    and only its velocity bound acts.

    With ``gain`` ≤ 1 the integrated q never leaves [q_min + m, q_max − m] once inside; a q outside
    the range is steered back (the bound towards the range is kept ≥ the other one).
    """

    kind = "box"
    priorities = ("hard",)
    unit = "rad"

    def __init__(
        self, robot: Robot, gain: float = 1.0, margin: float = 0.0, name: str = "joint_limits"
    ) -> None:
        self.dim = robot.nq
        super().__init__(name)
        self.gain = check_positive(gain, f"{name}.gain", upper=1.0)
        m = float(margin)
        span = np.where(
            robot.limited, robot.upper - np.where(robot.limited, robot.lower, 0), np.inf
        )
        if not np.isfinite(m) or m < 0.0 or np.any(2 * m >= span):
            raise ValueError(
                f"{name}.margin: expected a number ≥ 0 below half the smallest joint range ({span.min() / 2:.4g}), got {margin!r}"
            )
        self.lower = robot.lower + m
        self.upper = robot.upper - m
        self.joint_names = robot.joint_names
        self._t = np.zeros(robot.nq)
        self._dt = -1.0
        self._k_lower = np.zeros(robot.nq)
        self._k_upper = np.zeros(robot.nq)
        self._k_span = np.zeros(robot.nq)
        self._limited = np.isfinite(self.lower) & np.isfinite(self.upper)
        self._free = ~self._limited  # continuous joints
        self._any_free = bool(self._free.any())

    @property
    def gain(self) -> float:
        """How much of the way to a limit one step may go (0 < gain ≤ 1)."""
        return self._gain

    @gain.setter
    def gain(self, value: float) -> None:
        self._gain = check_positive(value, f"{self.name}.gain", upper=1.0)
        self._dt = -1.0  # the scaled limits are made again at the next step
        Prioritised.parameters += 1  # and a compiled step reads the gain again

    def bounds(self, chain: ClosedChain, dt: float, lb: np.ndarray, ub: np.ndarray) -> None:
        """Tighten the box [lb, ub] on q̇ to k (q_min − q)/dt ≤ q̇ ≤ k (q_max − q)/dt."""
        self.bounds_from(chain, dt, (lb, ub), (lb, ub))

    def bounds_from(self, chain: ClosedChain, dt: float, base: Box, out: Box) -> None:
        """Write into ``out`` the box ``base`` tightened by the position limits (k (q_min − q)/dt, k (q_max − q)/dt), the scaled limits made once per dt."""
        if dt != self._dt:
            self._dt = dt
            np.multiply(self.lower, self.gain / dt, out=self._k_lower, where=self._limited)
            np.multiply(self.upper, self.gain / dt, out=self._k_upper, where=self._limited)
            np.subtract(self._k_upper, self._k_lower, out=self._k_span)
        t, free = self._t, self._free
        np.multiply(chain.q, -self.gain / dt, out=t)
        t += self._k_lower  # k (q_min − q)
        if self._any_free:  # a continuous joint: no bound of its own (its k's are 0)
            np.copyto(t, -np.inf, where=free)
        np.maximum(base[0], t, out=out[0])
        if self._any_free:
            np.copyto(t, 0.0, where=free)
        t += self._k_span  # k (q_max − q)
        if self._any_free:
            np.copyto(t, np.inf, where=free)
        np.minimum(base[1], t, out=out[1])

    def residual(self, chain: ClosedChain, qdot: np.ndarray, dt: float) -> float:
        """How far q + q̇ dt lies outside the position limits (rad; 0 within them)."""
        q_next = chain.q + qdot * dt
        return float(max(0.0, np.max(q_next - self.upper), np.max(self.lower - q_next)))

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step (qpctrl.control.compiled): the limits (with their
        margin) and the gain; the step makes the box."""
        return ctx.step.PositionLimits(lower=self.lower, upper=self.upper, gain=float(self.gain))


class VelocityLimits(Constraint):
    """|q̇| ≤ scale · q̇_max (the model's velocity limits)."""

    kind = "box"
    constant = True
    priorities = ("hard",)
    unit = "rad/s"

    def __init__(self, robot: Robot, scale: float = 1.0, name: str = "velocity_limits") -> None:
        self.dim = robot.nq
        super().__init__(name)
        self.scale = check_positive(scale, f"{name}.scale", upper=1.0)
        self.limit = self.scale * robot.velocity_limit
        if not np.all(np.isfinite(self.limit)) or np.any(self.limit <= 0.0):
            raise ValueError(
                f"{name}: the model's velocity limits must be finite and > 0, got {robot.velocity_limit}"
            )
        self._neg = -self.limit

    def bounds(self, chain: ClosedChain, dt: float, lb: np.ndarray, ub: np.ndarray) -> None:
        """Tighten the box [lb, ub] on q̇ to |q̇| ≤ scale · q̇_max."""
        np.maximum(lb, self._neg, out=lb)
        np.minimum(ub, self.limit, out=ub)

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step: a constant box, folded into the layout's base box."""
        return ctx.step.ConstantBox()

    def residual(self, chain: ClosedChain, qdot: np.ndarray, dt: float) -> float:
        """How far |q̇| exceeds the velocity bounds (rad/s; 0 within them)."""
        return float(max(0.0, np.max(np.abs(qdot) - self.limit)))
