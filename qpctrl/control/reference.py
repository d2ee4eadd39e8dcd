"""The pseudoinverse / null-space law of 000 eq. (33)-(34), kept as the reference solver.

    q̇ = (H J_ext)⁺ [ḣ; V_rel] + P Z,      P = I − (H J_ext)⁺ (H J_ext)

The rows H J_ext are the tasks' rows B (the selection H of a minimum representation: uᵀ for point on
plane, I₃ for point to point) stacked over the relative rows A (the loop closure J_c); the
right-hand side holds the tasks' desired velocities v and V_rel = 0 plus the same closure correction
r as the QP's. Z is the null-space term (the joint-limit criterion). Like the paper, it ignores the
joint limits.

It is computed in the equivalent prioritised form (Greville: for independent rows it is eq. 33 to
rounding, tested):

    q̇_A = A⁺ r,   N = I − A⁺A,   q̇_B = (B N)⁺ (v − B q̇_A),   P = N − (B N)⁺ (B N),
    q̇ = q̇_A + s (q̇_B + P Z)

and guarded (:func:`guarded_law`) so that it never returns a non-finite or unbounded q̇: singular
values below ``rcond`` · σ_max are dropped (the exact pseudoinverse's rank); where the smallest one
kept is below :data:`SIGMA_FLOOR` the inverse is damped, s/(s² + λ²) with λ² = σ_floor² − σ_min²
(damped least squares; λ = 0 on well-conditioned rows); and where q̇ would exceed the velocity
bounds, the task's part is scaled down (s < 1) so that the closure's correction stays whole (if
even that exceeds them, all of q̇ is scaled). The controller reports each of these in the step's
status, and when the step would open the loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: below this smallest kept singular value of a block of rows, its pseudoinverse is damped
SIGMA_FLOOR = 1e-3


@dataclass(frozen=True)
class ReferenceStep:
    """The law's q̇; the smallest singular value kept of the rows (inf without rows) and the
    largest damping λ used (0: exact pseudoinverses); the task part's scale s and the whole q̇'s
    (1: not scaled); the fraction of the null-space term kept."""

    qdot: np.ndarray
    sigma_min: float
    damping: float
    task_scale: float = 1.0
    scale: float = 1.0
    null_scale: float = 1.0  #: the fraction of the null-space term P Z kept (see ``limits``)


def _pinv(M: np.ndarray, rcond: float, floor: float) -> tuple[np.ndarray, float, float]:
    """The (damped) pseudoinverse of M, its smallest kept singular value and the damping λ."""
    if M.shape[0] == 0 or not M.any():
        return np.zeros((M.shape[1], M.shape[0])), float("inf"), 0.0
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    keep = s > rcond * s[0]
    U, s, Vt = U[:, keep], s[keep], Vt[keep]
    smin = float(s[-1])
    lam2 = max(0.0, floor * floor - smin * smin)
    return np.asarray((Vt.T * (s / (s * s + lam2))) @ U.T), smin, float(np.sqrt(lam2))


def guarded_law(
    B: np.ndarray,
    v: np.ndarray,
    A: np.ndarray,
    r: np.ndarray,
    Z: np.ndarray | None = None,
    vmax: np.ndarray | None = None,
    rcond: float = 1e-10,
    sigma_floor: float = SIGMA_FLOOR,
    limits: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None,
) -> ReferenceStep:
    """Eq. (33)-(34) with the task rows ``B``, ``v`` and the closure rows ``A``, ``r``, guarded
    (see the module docstring); ``vmax`` the velocity bounds (None: no scaling). ``limits``:
    (q, q_min, q_max, dt); with them the projected term P Z is shortened (halved up to 4 times,
    then dropped) until it does not make the smallest joint-limit margin at the step's end smaller
    than the step without it does: the null-space term never brings the joint nearest a limit
    nearer than the pseudoinverse alone."""
    n = max(B.shape[1], A.shape[1])
    A_pinv, smin_a, lam_a = _pinv(A, rcond, sigma_floor)
    q_a = A_pinv @ r
    N = np.eye(n) - A_pinv @ A
    BN = B @ N
    BN_pinv, smin_b, lam_b = _pinv(BN, rcond, sigma_floor)
    rest = BN_pinv @ (v - B @ q_a)
    PZ = None if Z is None else (N - BN_pinv @ BN) @ Z

    def finish(null: float) -> tuple[np.ndarray, float, float]:
        full = rest if PZ is None or null == 0.0 else rest + null * PZ
        task_scale, scale = 1.0, 1.0
        if vmax is not None:
            task_scale, scale = _scales(q_a, full, vmax)
        qdot = scale * (q_a + task_scale * full)
        if vmax is not None:  # the scales put q̇ on the bounds up to rounding: exactly within them
            np.clip(qdot, -vmax, vmax, out=qdot)
        return qdot, task_scale, scale

    null = 0.0 if PZ is None else 1.0
    qdot, task_scale, scale = finish(null)
    if PZ is not None and limits is not None:
        q, lower, upper, dt = limits

        def smallest(qd: np.ndarray) -> float:
            end = q + qd * dt
            return float(np.minimum(end - lower, upper - end).min(initial=np.inf))

        without = smallest(finish(0.0)[0])
        while null > 0.0 and smallest(qdot) < without:
            null = null / 2.0 if null > 1.0 / 16.0 else 0.0
            qdot, task_scale, scale = finish(null)
    return ReferenceStep(qdot, min(smin_a, smin_b), max(lam_a, lam_b), task_scale, scale, null)


def _scales(q_a: np.ndarray, rest: np.ndarray, vmax: np.ndarray) -> tuple[float, float]:
    """The largest s ∈ [0, 1] with |q_a + s rest| ≤ vmax; if q_a alone exceeds vmax, s = 0 and the
    scale of the whole (q_a) onto vmax."""
    over_a = float((np.abs(q_a) / vmax).max(initial=0.0))
    if not np.isfinite(over_a) or over_a > 1.0:
        return 0.0, (1.0 / over_a if np.isfinite(over_a) else 0.0)
    if float((np.abs(q_a + rest) / vmax).max(initial=0.0)) <= 1.0:
        return 1.0, 1.0
    # per joint: |q_a,i + s rest_i| ≤ vmax_i holds for s up to (vmax_i − sign(rest_i) q_a,i)/|rest_i|
    moving = rest != 0.0
    reach = (vmax[moving] - np.sign(rest[moving]) * q_a[moving]) / np.abs(rest[moving])
    return max(0.0, min(1.0, float(reach.min(initial=1.0)))), 1.0


def reference_law(
    M: np.ndarray, x: np.ndarray, Z: np.ndarray | None = None, rcond: float = 1e-10
) -> np.ndarray:
    """The exact law, stacked as printed: (M)⁺ x + (I − M⁺ M) Z (eq. 33-34), without guards."""
    M_pinv = np.linalg.pinv(M, rcond=rcond)
    qdot = M_pinv @ x
    if Z is not None:
        qdot += Z - M_pinv @ (M @ Z)
    return np.asarray(qdot)


def null_space_projector(M: np.ndarray, rcond: float = 1e-10) -> np.ndarray:
    """P = I − M⁺ M (eq. 34)."""
    return np.asarray(np.eye(M.shape[1]) - np.linalg.pinv(M, rcond=rcond) @ M)
