"""Keep an arm away from its limb singularities (001 §5.1): a linearised barrier on σ_min.

With J_X the Jacobian of loop frame X over its chain's joints (6 × 5 for a NAO arm) and
σ = σ_min(J_X) with singular vectors u, v, the barrier asks

    σ(q + q̇ dt) ≈ σ + dt ∇σ·q̇ ≥ σ₀,   i.e.   ∇σ · q̇ ≥ gain (σ₀ − σ) / dt,

where ∂σ/∂q_i = uᵀ (∂J_X/∂q_i) v (the derivative of a simple singular value). ∂J_X/∂q_i is exact
and needs no extra kinematics: with the columns J_j = [a_j; z_j] of the serial chain (ancestors first,
LOCAL_WORLD_ALIGNED at the frame's origin p: a_j = z_j × (p − p_j) for a revolute joint, [d_j; 0] for
a prismatic one), a joint i turns every later column, ∂J_j/∂q_i = [z_i × a_j; z_i × z_j] for j ≥ i,
and moves p for the earlier ones, ∂J_j/∂q_i = [z_j × a_i; 0] for j < i, so

    ∂σ/∂q_i = z_i · Σ_{j≥i} v_j (a_j × u_l + z_j × u_a) + a_i · Σ_{j<i} v_j (u_l × z_j)

(u = [u_l; u_a]): two cumulative sums over the chain, from the step's own Jacobians (no Python loop
over joints; one SVD per arm). Both arms' barriers together also keep the closed chain off its
constraint singularities, which on the NAO need both arms singular at once (001 eq. 35).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin

from qpctrl.checks import Choice, Range, check_positive
from qpctrl.kinematics import LWA, ClosedChain, loop_chains
from qpctrl.models import Robot
from qpctrl.priority import Priority, setting
from qpctrl.terms import BuildContext, Built, Field, TermKind, TermSpec, register

from .base import Constraint


class SingularityBarrier(Constraint):
    """σ_min of each chosen arm's Jacobian stays above ``threshold`` (one row per arm).

    ``step`` (the finite-difference step of earlier versions) is still checked and kept, unused:
    the gradient is analytic (:func:`sigma_gradient`, tested against central differences to 1e-10).
    """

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
        #: which of the chain's loop-frame Jacobians (J_A, J_B) each row reads, and its columns
        sides = {"a": [("a", split.a)], "b": [("b", split.b)]}
        sides["both"] = sides["a"] + sides["b"]
        self._sides = [(side, np.array(cols, dtype=int)) for side, cols in sides[chains]]
        self.dim = len(self._chains)
        super().__init__(name, priority, weight)
        self.model = robot.model
        self._data = robot.model.createData()
        self.sigma = np.zeros(self.dim)  #: σ_min of each arm at the last step
        self._gradient = np.zeros((self.dim, robot.nq))

    # the settings a compiled step holds: a change tells it to read them again
    threshold = setting("threshold")
    """The floor σ_min of each arm's Jacobian is kept above."""
    gain = setting("gain")
    """The fraction of the gap to the threshold recovered per step."""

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
        """Write one row per arm: ∇σ_min · q̇ ≥ gain · (threshold − σ_min)/dt (001 §5.1, linearised)."""
        C[:] = 0.0
        for k, (side, cols) in enumerate(self._sides):
            J = (chain.J_A if side == "a" else chain.J_B)[:, cols]
            U, s, Vt = np.linalg.svd(J, full_matrices=False)
            C[k, cols] = sigma_gradient(J, U[:, -1], Vt[-1])
            self.sigma[k] = s[-1]
            lower[k] = self.gain * (self.threshold - s[-1]) / dt
            upper[k] = np.inf
        self._gradient[:] = C

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step (qpctrl.control.compiled): per row the loop frame's
        Jacobian it reads (0: J_A, 1: J_B) and the arm's columns, its record (``sigma``, the
        gradient, written in place) and the settings threshold and gain; none for an arm of fewer
        than 2 joints."""
        if min(len(cols) for _, cols in self._sides) < 2:
            return "an arm of fewer than 2 joints (numpy's products differ)"
        return ctx.step.BarrierRows(
            sides=[0 if side == "a" else 1 for side, _ in self._sides],
            columns=[[int(i) for i in cols] for _, cols in self._sides],
            sigma=self.sigma, gradient=self._gradient, threshold=float(self.threshold),
            gain=float(self.gain),
        )  # fmt: skip

    def residual(self, chain: ClosedChain, qdot: np.ndarray, dt: float) -> float:
        """How far q̇ falls short of the barrier's rows (0 when they hold)."""
        need = self.gain * (self.threshold - self.sigma) / dt - self._gradient @ qdot
        return float(max(0.0, float(np.max(need))))


def sigma_gradient(J: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """∂σ/∂q over a serial chain's columns (ancestors first) of the simple singular value σ = uᵀJv
    of its LOCAL_WORLD_ALIGNED Jacobian J (6 × m): the module's formula, two cumulative sums (the
    cross products x × w as x [w]×, one matrix product)."""
    K = np.zeros((6, 3))  # [[u_l]×; [u_a]×]
    K[:3] = _skew(u[:3])
    K[3:] = _skew(u[3:])
    vj = v[:, None]
    later = vj * (J.T @ K)  # v_j (a_j × u_l + z_j × u_a)
    z = J[3:].T
    earlier = vj * (z @ K[:3])  # v_j (z_j × u_l) = −v_j (u_l × z_j)
    S = np.cumsum(later[::-1], axis=0)[::-1]  # Σ_{j ≥ i}
    T = np.cumsum(earlier, axis=0) - earlier  # Σ_{j < i}, with the sign above
    return np.asarray((z * S).sum(axis=1) - (J[:3].T * T).sum(axis=1))


def _skew(w: np.ndarray) -> np.ndarray:
    """[w]×, so that x [w]× = x × w for a row x."""
    x, y, z = w.tolist()
    return np.array(((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0)))


# -- the scenario kind (qpctrl.terms) ------------------------------------------------------------
THRESHOLD = Range(0.0, 10.0, low_open=True, meaning="the σ_min each arm keeps")
BARRIER_GAIN = Range(0.0, 1.0, low_open=True, meaning="the fraction of the shortfall per step")


def _build(ctx: BuildContext, spec: TermSpec) -> Built:
    v = spec.values
    return Built(SingularityBarrier(ctx.robot, threshold=v["threshold"], chains=v["chains"],
                                    gain=v["gain"], name=spec.name,
                                    priority="soft" if spec.priority == "soft" else "hard",
                                    weight=spec.weight))  # fmt: skip


SINGULARITY_BARRIER = register(
    TermKind(
        "singularity_barrier", "constraint", SingularityBarrier,
        "σ_min of each arm's Jacobian kept above a threshold (001 §5.1)",
        (Field("threshold", THRESHOLD.check, 0.02, "the σ_min each arm keeps"),
         Field("chains", Choice(("a", "b", "both")).check, "both", "the arms: a, b or both"),
         Field("gain", BARRIER_GAIN.check, 0.1, "the fraction of the shortfall closed per step")),
        _build, priority="hard", weight=1e3,
    )
)  # fmt: skip
