"""The pseudoinverse / null-space law of 000 eq. (33)-(34), kept as the reference solver.

    q̇ = (H J_ext)⁺ [ḣ; V_rel] + P Z,      P = I − (H J_ext)⁺ (H J_ext)

The rows H J_ext are the tasks' rows (the selection H of a minimum representation: uᵀ for point on
plane, I₃ for point to point) stacked over the relative rows (the loop closure J_c); the right-hand
side holds the tasks' desired velocities and V_rel = 0 plus the same closure correction as the QP. Z
is the null-space term (the joint-limit criterion). Like the paper, it ignores inequalities.
"""

from __future__ import annotations

import numpy as np


def reference_law(
    M: np.ndarray, x: np.ndarray, Z: np.ndarray | None = None, rcond: float = 1e-10
) -> np.ndarray:
    """(M)⁺ x + (I − M⁺ M) Z for the stacked rows M = H J_ext and right-hand side x (eq. 33-34)."""
    M_pinv = np.linalg.pinv(M, rcond=rcond)
    qdot = M_pinv @ x
    if Z is not None:
        qdot += Z - M_pinv @ (M @ Z)
    return np.asarray(qdot)


def null_space_projector(M: np.ndarray, rcond: float = 1e-10) -> np.ndarray:
    """P = I − M⁺ M (eq. 34)."""
    return np.asarray(np.eye(M.shape[1]) - np.linalg.pinv(M, rcond=rcond) @ M)
