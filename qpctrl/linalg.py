"""Numerical rank and smallest singular value, with the one tolerance convention of qpctrl.

A singular value counts when it exceeds ``rtol`` · max(1, σ_max) (``rtol`` = :data:`RTOL` = 1e-9 by
default): with unit axes and lengths in metres that is a nanometre or a nanoradian.
"""

from __future__ import annotations

import numpy as np

RTOL = 1e-9


def threshold(sv: np.ndarray, rtol: float = RTOL) -> float:
    """The cut-off below which singular values ``sv`` (largest first) count as zero."""
    return rtol * max(1.0, float(sv[0])) if sv.size else 0.0


def rank(M: np.ndarray, rtol: float = RTOL) -> int:
    """Numerical rank of a matrix: singular values above ``rtol`` × max(1, σ_max)."""
    M = np.asarray(M, dtype=float)
    if M.size == 0:
        return 0
    sv = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(sv > threshold(sv, rtol)))


def sigma_min(M: np.ndarray) -> float:
    """Smallest singular value (NaN for an empty matrix)."""
    if M.size == 0:
        return float("nan")
    return float(np.linalg.svd(M, compute_uv=False)[-1])


def orth(M: np.ndarray, rtol: float = RTOL) -> np.ndarray:
    """Orthonormal basis of the column space of ``M``."""
    if M.shape[1] == 0:
        return np.zeros((M.shape[0], 0))
    U, sv, _ = np.linalg.svd(M, full_matrices=False)
    return np.asarray(U[:, : int(np.sum(sv > threshold(sv, rtol)))])
