"""Keep an arm away from its limb singularities (001 §5.1): a linearised barrier on σ_min.

With J_X the Jacobian of loop frame X over its chain's joints (6 × 5 for a NAO arm) and
σ = σ_min(J_X) with singular vectors u, v, the barrier asks

    σ(q + q̇ dt) ≈ σ + dt ∇σ·q̇ ≥ σ₀,   i.e.   ∇σ · q̇ ≥ gain (σ₀ − σ) / dt,

where ∂σ/∂q_i = uᵀ (∂J_X/∂q_i) v (the derivative of a simple singular value), ∂J_X/∂q_i by forward
differences of the joint Jacobians (one extra pinocchio pass per joint of the chain, on a data of its
own: this constraint is not in the fast path). Both arms' barriers together also keep the closed chain
off its constraint singularities, which on the NAO need both arms singular at once (001 eq. 35).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from qpctrl.checks import check_positive
from qpctrl.kinematics import LWA, ClosedChain, loop_chains
from qpctrl.models import Robot
from qpctrl.priority import Priority

from .base import Constraint


class SingularityBarrier(Constraint):
    """σ_min of each chosen arm's Jacobian stays above ``threshold`` (one row per arm)."""

    kind = "rows"
    unit = "1/s"

    def __init__(
        self,
        robot: Robot,
        threshold: float = 0.02,
        chains: str = "both",
        gain: float = 0.1,
        step: float = 1e-7,
        name: str = "singularity_barrier",
        priority: Priority = "hard",
        weight: float = 1e3,
    ) -> None:
        if chains not in ("a", "b", "both"):
            raise ValueError(f"{name}.chains: expected 'a', 'b' or 'both', got {chains!r}")
        self.threshold = check_positive(threshold, f"{name}.threshold")
        self.gain = check_positive(gain, f"{name}.gain", upper=1.0)
        self.step = check_positive(step, f"{name}.step")
        split = loop_chains(robot)
        loop = robot.loop_frames
        picks = {"a": [(loop[0], split.a)], "b": [(loop[1], split.b)]}
        picks["both"] = picks["a"] + picks["b"]
        self._chains = [(robot.frame_id(f), np.array(cols, dtype=int)) for f, cols in picks[chains]]
        self.dim = len(self._chains)
        super().__init__(name, priority, weight)
        self.model = robot.model
        self._data = robot.model.createData()
        self.sigma = np.zeros(self.dim)  #: σ_min of each arm at the last step
        self._gradient = np.zeros((self.dim, robot.nq))

    def _jacobians(self, q: np.ndarray) -> list[np.ndarray]:
        pin.computeJointJacobians(self.model, self._data, q)
        pin.updateFramePlacements(self.model, self._data)
        return [
            pin.getFrameJacobian(self.model, self._data, f, LWA)[:, cols]
            for f, cols in self._chains
        ]

    def measures(self, q: np.ndarray) -> np.ndarray:
        """σ_min of each chosen arm's Jacobian at q."""
        return np.array([np.linalg.svd(J, compute_uv=False)[-1] for J in self._jacobians(q)])

    def rows(
        self, chain: ClosedChain, dt: float, C: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> None:
        q = chain.q
        base = self._jacobians(q)
        C[:] = 0.0
        for k, (J, (_, cols)) in enumerate(zip(base, self._chains, strict=True)):
            U, s, Vt = np.linalg.svd(J, full_matrices=False)
            u, v = U[:, -1], Vt[-1]
            self.sigma[k] = s[-1]
            for col in cols:
                dq = q.copy()
                dq[col] += self.step
                dJ = (self._jacobians(dq)[k] - J) / self.step
                C[k, col] = u @ dJ @ v
                self._gradient[k, col] = C[k, col]
            lower[k] = self.gain * (self.threshold - s[-1]) / dt
            upper[k] = np.inf

    def residual(self, chain: ClosedChain, qdot: np.ndarray, dt: float) -> float:
        need = self.gain * (self.threshold - self.sigma) / dt - self._gradient @ qdot
        return float(max(0.0, float(np.max(need))))
