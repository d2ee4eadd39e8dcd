"""Joint-space tasks: the joint-limit criterion Z of 000 §5.2, posture, damping."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from qpctrl.checks import check_vector
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot

from .base import Priority, Task


class JointLimitCriterion(Task):
    """Keep the joints away from their limits (000 §5.2, Fig. 4-8).

    φ(q) = Σ_i ((q_i − q̄_i) / (q_max,i − q_min,i))², q̄ the middle of the range, and
    Z = −α ∇φ = −2α (q − q̄) / Δ², with α = ``gain`` / dt (so ``gain`` is, as for every task, a
    dimensionless step fraction). The reference law (eq. 33) projects Z into the null space of HJ_ext;
    in the QP it is the secondary cost ``weight`` · ‖q̇ − Z‖² (rows J = I, v* = Z).
    """

    secondary = True
    priorities = ("soft",)
    unit = "1/rad"

    def __init__(
        self,
        robot: Robot,
        name: str = "joint_limit_criterion",
        gain: float = 0.05,
        weight: float | np.ndarray = 1e-3,
        joints: Sequence[str] | None = None,
    ) -> None:
        self.dim = robot.nq
        super().__init__(name, gain, weight, "soft")
        lo, hi = robot.lower, robot.upper
        self.middle = 0.5 * (lo + hi)
        span = hi - lo
        bounded = np.isfinite(span) & (span > 0.0)
        self.scale = np.zeros(robot.nq)
        self.scale[bounded] = 2.0 / np.square(span[bounded])
        if joints is not None:
            mask = np.zeros(robot.nq, dtype=bool)
            mask[list(robot.joint_indices(joints, f"{name}.joints"))] = True
            self.scale[~mask] = 0.0
        self.Z = np.zeros(robot.nq)

    def value(self, q: np.ndarray) -> float:
        """φ(q)."""
        return float(0.5 * np.sum(self.scale * np.square(q - self.middle)))

    def gradient(self, q: np.ndarray) -> np.ndarray:
        """∇φ(q) = 2 (q − q̄) / Δ²."""
        return np.asarray(self.scale * (q - self.middle))

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        np.subtract(chain.q, self.middle, out=self._error)
        self._error *= -self.scale  # e = −∇φ
        np.multiply(self._error, self.gain / dt, out=self.Z)
        v[:] = self.Z
        J[:] = 0.0
        np.fill_diagonal(J, 1.0)


class PostureTask(Task):
    """q̇ = gain (q_ref − q) / dt on all (or some) joints."""

    unit = "rad"

    def __init__(
        self,
        robot: Robot,
        target: np.ndarray | None = None,
        name: str = "posture",
        gain: float = 0.1,
        weight: float | np.ndarray = 1e-3,
        priority: Priority = "soft",
        joints: Sequence[str] | None = None,
        lm_damping: float = 0.0,
    ) -> None:
        self.index = np.array(
            robot.joint_indices(joints, f"{name}.joints", sort=False)
            if joints is not None
            else range(robot.nq),
            dtype=int,
        )
        self.dim = len(self.index)
        super().__init__(name, gain, weight, priority, lm_damping)
        self.nq = robot.nq
        self.target = (
            robot.q_grasp[self.index].copy()
            if target is None
            else check_vector(target, (self.dim,), f"{name}.target").copy()
        )

    def set_target(self, target: np.ndarray) -> None:
        self.target[:] = check_vector(target, (self.dim,), f"{self.name}.target")

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        np.subtract(self.target, chain.q[self.index], out=self._error)
        J[:] = 0.0
        J[np.arange(self.dim), self.index] = 1.0
        np.multiply(self._error, self.gain / dt, out=v)


class DampingTask(Task):
    """Regularisation ``weight`` · ‖q̇‖² (rows J = I, v* = 0)."""

    priorities = ("soft",)
    unit = "rad"

    def __init__(self, robot: Robot, name: str = "damping", weight: float = 1e-6) -> None:
        self.dim = robot.nq
        super().__init__(name, 0.0, weight, "soft")

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        J[:] = 0.0
        np.fill_diagonal(J, 1.0)
        v[:] = 0.0
