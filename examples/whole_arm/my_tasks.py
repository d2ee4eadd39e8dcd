"""my_tasks.py: keep a hand level (one of its axes vertical), a task of the user's own."""

from collections.abc import Sequence

import numpy as np

from qpctrl.tasks import TaskView


class KeepLevel:
    """Keep ``axis`` (in ``frame``'s axes) vertical: two rows, its horizontal components (→ 0)."""

    unit = ""  # the components of a unit vector

    def __init__(self, frame: str = "r_gripper", axis: Sequence[float] = (0, 0, 1)) -> None:
        a = np.asarray(axis, dtype=float)
        if a.shape != (3,) or not np.isfinite(a).all() or not a.any():
            raise ValueError(f"axis: expected 3 finite numbers, not all zero, got {axis!r}")
        self.frame = frame
        self.axis = a / np.linalg.norm(a)

    def error(self, view: TaskView) -> np.ndarray:
        """e = x_ref − x, with x = (a_x, a_y) of the axis a in the base frame and x_ref = 0."""
        a = view.placement(self.frame).rotation @ self.axis
        return -a[:2]

    def jacobian(self, view: TaskView) -> np.ndarray:
        """∂x/∂q: ȧ = ω × a = −[a]× ω, with ω = J_ω q̇ (rows 3-5, LOCAL_WORLD_ALIGNED)."""
        a = view.placement(self.frame).rotation @ self.axis
        skew = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        return (-skew @ view.jacobian(self.frame)[3:])[:2]
