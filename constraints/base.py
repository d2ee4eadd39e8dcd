"""The constraint interface: bounds on q̇, or linear inequality rows, each reporting its residual.

Box constraints (joint position limits, velocity bounds) tighten ``lb ≤ q̇ ≤ ub``; row constraints
(link half-spaces) give ``l ≤ C q̇ ≤ u``; the loop closure gives equality rows (or a soft cost).
"""

from __future__ import annotations

import numpy as np

from qpctrl.closed_chain import ClosedChain


class Constraint:
    """Base class. ``kind`` is "box", "rows" or "equality"."""

    kind: str = "box"
    dim: int = 0
    #: a box constraint whose bounds do not depend on q or dt (filled once per layout)
    constant: bool = False

    def __init__(self, name: str) -> None:
        self.name = name

    def bounds(self, chain: ClosedChain, dt: float, lb: np.ndarray, ub: np.ndarray) -> None:
        """Tighten the velocity box in place (box constraints)."""
        raise NotImplementedError

    def bounds_from(
        self,
        chain: ClosedChain,
        dt: float,
        base_lb: np.ndarray,
        base_ub: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> None:
        """``lb, ub = base`` tightened by this constraint (one pass where a subclass can fuse it)."""
        lb[:] = base_lb
        ub[:] = base_ub
        self.bounds(chain, dt, lb, ub)

    def rows(
        self, chain: ClosedChain, dt: float, C: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> None:
        """Write this step's rows ``lower ≤ C q̇ ≤ upper`` (row and equality constraints)."""
        raise NotImplementedError

    def residual(self, chain: ClosedChain, qdot: np.ndarray, dt: float) -> float:
        """How much the constraint is violated by ``qdot`` at this step (0 when satisfied)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"
