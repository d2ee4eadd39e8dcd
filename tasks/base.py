"""The task interface: a Jacobian, a desired velocity, a gain, a weight and a priority.

A task of dimension m contributes rows J (m × n) and a desired velocity v* (m) to the QP in the joint
velocities q̇ of the whole closed chain:

    v* = v_ff + (gain / dt) · e,   e = x_ref − x   (the task error, in the task's coordinates)

``gain`` ∈ [0, 1] is the fraction of the error corrected in one step (as in Pink); ``v_ff`` is the
reference's feed-forward velocity. A ``"hard"`` task becomes the equality J q̇ = v*; a ``"soft"`` one
the cost ``weight`` · ‖J q̇ − v*‖² (PlaCo's priorities). ``weight`` may be a scalar or one per row.

``lm_damping`` (≥ 0) adds the Levenberg-Marquardt term μ‖q̇‖², μ = lm_damping · eᵀ W e, to the cost of a
soft task (as Pink's tasks do): negligible near the target, it grows with the error, so a target out
of reach gives a damped, steady least-squares motion instead of q̇ jumping between its bounds.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from qpctrl.checks import check_nonnegative
from qpctrl.closed_chain import ClosedChain

Priority = Literal["hard", "soft"]


class Task:
    """Base class. Subclasses set ``dim`` and implement :meth:`fill`."""

    dim: int = 0
    #: the reference law (eq. 33) uses a task with ``secondary = True`` as its null-space term Z.
    secondary: bool = False
    #: bumped whenever any task's priority or weight changes, so controllers re-lay their QP.
    revision: int = 0

    def __init__(
        self,
        name: str,
        gain: float = 1.0,
        weight: float | np.ndarray = 1.0,
        priority: Priority = "soft",
        lm_damping: float = 0.0,
    ) -> None:
        self.name = name
        self.gain = _check_gain(gain, f"{name}.gain")
        self.priority: Priority = _check_priority(priority, name)
        self.weight = _check_weight(weight, self.dim, f"{name}.weight")
        self.lm_damping = check_nonnegative(lm_damping, f"{name}.lm_damping", " (1/task unit²)")
        self._error = np.zeros(self.dim)

    @property
    def hard(self) -> bool:
        return self.priority == "hard"

    def configure(
        self,
        priority: Priority | None = None,
        weight: float | np.ndarray | None = None,
        gain: float | None = None,
        lm_damping: float | None = None,
    ) -> Task:
        """Change the priority, weight, gain or LM damping (PlaCo's ``configure``); returns the task."""
        if priority is not None:
            self.priority = _check_priority(priority, self.name)
            Task.revision += 1
        if weight is not None:
            self.weight = _check_weight(weight, self.dim, f"{self.name}.weight")
            Task.revision += 1
        if gain is not None:
            self.gain = _check_gain(gain, f"{self.name}.gain")
        if lm_damping is not None:
            self.lm_damping = check_nonnegative(
                lm_damping, f"{self.name}.lm_damping", " (1/task unit²)"
            )
            Task.revision += 1
        return self

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write this step's rows: J (dim × n) and v* (dim), from ``chain`` (already updated)."""
        raise NotImplementedError

    @property
    def error(self) -> np.ndarray:
        """The error e = x_ref − x found by the last :meth:`fill`."""
        return self._error

    def error_norm(self) -> float:
        return float(np.sqrt(self._error @ self._error))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, priority={self.priority!r}, gain={self.gain}, dim={self.dim})"


def _check_gain(gain: float, field: str) -> float:
    g = float(gain)
    if not (np.isfinite(g) and 0.0 <= g <= 1.0):
        raise ValueError(
            f"{field}: expected a number in [0, 1] (fraction of the error corrected per step), got {gain!r}"
        )
    return g


def _check_priority(priority: str, name: str) -> Priority:
    if priority not in ("hard", "soft"):
        raise ValueError(f"{name}.priority: expected 'hard' or 'soft', got {priority!r}")
    return "hard" if priority == "hard" else "soft"


def _check_weight(weight: float | np.ndarray, dim: int, field: str) -> float | np.ndarray:
    w = np.asarray(weight, dtype=float)
    if w.ndim == 0:
        if not (np.isfinite(w) and w >= 0.0):
            raise ValueError(f"{field}: expected a finite number ≥ 0, got {weight!r}")
        return float(w)
    if w.shape != (dim,) or not np.all(np.isfinite(w)) or np.any(w < 0.0):
        raise ValueError(f"{field}: expected a finite number ≥ 0 or {dim} of them, got {weight!r}")
    return w.copy()


def check_vector(value: object, shape: tuple[int, ...], field: str) -> np.ndarray:
    """``value`` as a finite float array of ``shape``, else ValueError naming ``field``."""
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.shape == shape
        and math.isfinite(value.ravel().dot(value.ravel()))
    ):
        return value  # the common case, checked cheaply
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{field}: expected numbers of shape {shape}, got {value!r} ({exc})"
        ) from None
    if arr.shape != shape:
        raise ValueError(f"{field}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{field}: expected finite numbers, got {arr}")
    return arr
