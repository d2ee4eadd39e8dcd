"""A joint-space PD law with an external wrench, for :func:`~qpctrl.dynamics.simulate`: 002's
τ = K_j Δθ − B_j θ̇ (eq. 51) on any set of driven joints.

:func:`simulate` takes the torques τ_a of a :class:`~qpctrl.dynamics.ClosedLoopDynamics`' scheme,
as many as the chain's mobility. Torques on other joints (more motors than the mobility: the ten arm
joints of ``planar_5_5`` with point contacts, whose mobility is 9) and an external wrench w on a frame
enter as their equivalent on the scheme, by virtual work (eq. 21 of 000):

    τ_a = Sᵀ Γ,   Γ = [the joints' torques] + J_fᵀ w,

S = ∂q̇/∂q̇_a (:meth:`ClosedLoopDynamics.terms`) and J_f the frame's Jacobian (base axes, [v; ω]):
the same accelerations as the torques and the wrench applied where they act.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin

from qpctrl.checks import Range, check_vector

from .closed_loop import ClosedLoopDynamics


def critical_damping(
    dynamics: ClosedLoopDynamics,
    q: np.ndarray,
    K: np.ndarray,
    joints: Sequence[int],
    zeta: float = 1.0,
) -> np.ndarray:
    """A damping B on ``joints`` that damps every mode of the stiffness ``K`` (on the same joints)
    at the ratio ``zeta`` at q (002 leaves eq. 51's B_j to the designer).

    In the scheme's coordinates (q̇ = S q̇_a, :meth:`ClosedLoopDynamics.terms` at rest) the chain's
    inertia is M_a and the stiffness K_a = S_jᵀ K S_j (S_j: S's rows of ``joints``). With
    A = M_a^-½ K_a M_a^-½ = U diag(ω²) Uᵀ, B_a = M_a^½ U diag(2 ζ ω) Uᵀ M_a^½ (so that, for ζ = 1,
    B_a M_a⁻¹ B_a = 4 K_a: each mode critically damped), and B = S_j⁺ᵀ B_a S_j⁺ (S_jᵀ B S_j = B_a).
    Unlike B ∝ K, the damping rate of a stiff mode is ω, not ∝ ω²: a fixed-step integrator stays
    stable at dt ≲ 1/ω_max."""
    ratio = Range(0.0, low_open=True, meaning="a damping ratio").check(zeta, "zeta")
    idx = [int(j) for j in joints]
    Kv = check_vector(K, (len(idx), len(idx)), "K")
    terms = dynamics.terms(q, np.zeros(dynamics.robot.nq))
    S_j = terms.S[idx]
    if np.linalg.matrix_rank(S_j) < S_j.shape[1]:
        raise ValueError(
            f"joints: {idx} do not see every motion of the scheme {dynamics.label} "
            "(S's rows of them lose rank): no damping on them can reach every mode"
        )
    w, V = np.linalg.eigh(terms.M_a)
    root, inv_root = (V * np.sqrt(w)) @ V.T, (V / np.sqrt(w)) @ V.T
    K_a = S_j.T @ (0.5 * (Kv + Kv.T)) @ S_j
    a, U = np.linalg.eigh(inv_root @ K_a @ inv_root)
    B_a = root @ (U * (2.0 * ratio * np.sqrt(np.clip(a, 0.0, None)))) @ U.T @ root
    P = np.linalg.pinv(S_j)
    B = P.T @ B_a @ P
    return np.asarray(0.5 * (B + B.T))


Wrench = Callable[[float], np.ndarray]  #: t -> [f; m] (N, N·m, base axes)


class JointPD:
    """τ = K (θ* − θ) − B θ̇ on ``joints`` (indices into q), and ``wrench`` (a constant [f; m] or a
    function of t) on ``frame``, as the scheme's equivalent torques (module docstring). Call it as
    :func:`simulate`'s ``torque(t, q, qd)``; ``last`` holds the joints' torques of the last call."""

    def __init__(
        self,
        dynamics: ClosedLoopDynamics,
        K: np.ndarray,
        B: np.ndarray,
        target: np.ndarray,
        joints: Sequence[int],
        frame: str | None = None,
        wrench: np.ndarray | Sequence[float] | Wrench | None = None,
    ) -> None:
        if not isinstance(dynamics, ClosedLoopDynamics):
            raise ValueError(
                f"dynamics: expected a ClosedLoopDynamics, got {type(dynamics).__name__}"
            )
        robot = dynamics.robot
        self.dynamics = dynamics
        self.joints = [int(j) for j in joints]
        if not self.joints or min(self.joints) < 0 or max(self.joints) >= robot.nq:
            raise ValueError(f"joints: expected indices in 0..{robot.nq - 1}, got {list(joints)}")
        n = len(self.joints)
        self.K = check_vector(K, (n, n), "K")
        self.B = check_vector(B, (n, n), "B")
        self.target = check_vector(target, (n,), "target")
        self._frame = None if frame is None else robot.frame_id(frame, "frame")
        if wrench is not None and frame is None:
            raise ValueError("wrench: give the frame it acts on (frame=...)")
        self._wrench: Wrench | None
        if wrench is None or callable(wrench):
            self._wrench = wrench
        else:
            constant = check_vector(wrench, (6,), "wrench")
            self._wrench = lambda t: constant
        self._data = robot.model.createData()
        self._gamma = np.zeros(robot.nq)
        self.last = np.zeros(n)

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        gamma = self._gamma
        gamma[:] = 0.0
        theta, rate = q[self.joints], qd[self.joints]
        self.last = self.K @ (self.target - theta) - self.B @ rate
        gamma[self.joints] = self.last
        if self._wrench is not None and self._frame is not None:
            model, data = self.dynamics.robot.model, self._data
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            J = pin.getFrameJacobian(
                model, data, self._frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )
            w = check_vector(self._wrench(t), (6,), "wrench(t)")
            gamma += J.T @ w
        S = self.dynamics.terms(q, qd).S
        return np.asarray(S.T @ gamma)
