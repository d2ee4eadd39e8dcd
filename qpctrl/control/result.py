"""What one control step did: :class:`StepResult`, read from a copy of the step's QP and the
:class:`StepRecord` of its layout (names, limits, where each term's rows and errors are)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from qpctrl.linalg import sigma_min

from .qp import QP

#: a bound or row counts as active when the solution is within this of it (rad/s)
ACTIVE_TOL = 1e-7


@dataclass(frozen=True)
class StepRecord:
    """Where a step's numbers are in its QP's arena, made once per layout and shared by the results.

    ``qp`` reads any array from a saved arena (:meth:`QP.view`); ``nq`` is the number of joints (the
    QP's first ``nq`` variables; slack variables of soft inequality rows follow). ``task_rows``: the
    rows of the non-secondary tasks in ``rows`` (hard) and ``Js`` (soft); ``closure_rows``: the array
    (``"rows"`` or ``"Js"``) and rows holding J_c; ``errors``: each task's error in ``errors``;
    ``closure``: the closure error's six entries in ``errors``, ``closure_at`` the first of them in
    the arena (the step's closure figures read without a view); ``row_slices``: each row constraint's
    rows in C; ``chain_columns``: the joints of each arm (for the limb singularity measures).
    """

    qp: QP
    nq: int
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity_limit: np.ndarray
    task_rows: tuple[np.ndarray, np.ndarray]
    closure_rows: tuple[str, slice]
    errors: dict[str, slice]
    closure: slice
    closure_at: int
    row_slices: dict[str, slice]
    chain_columns: dict[str, np.ndarray]


class StepResult:
    """What one control step did.

    ``q`` is the configuration after the step, ``qdot`` the joint velocities applied over dt (on a
    fast step, the QP's solution plus the projection onto the closure, see
    :class:`~qpctrl.constraints.LoopClosure`; the snapshot keeps the QP as solved). Closure and task
    errors are those at the configuration the step started from (this step's kinematics pass).
    ``limit_margin`` is the smallest distance (rad) of the new q to a position limit (negative if
    outside) and ``limit_joint`` that joint. ``violation`` is the largest amount by which the new q or
    q̇ exceeds a position or velocity limit (0 for the QP, by construction; the reference law may
    exceed them). ``solve_time`` is the QP backend's own time (s), ``step_time`` the whole step's
    (kinematics, assembly, solve, projection, integration). The singular values and the active set
    are computed when first read.
    """

    __slots__ = (
        "_arena",
        "_record",
        "dt",
        "implementation",
        "iterations",
        "q",
        "qdot",
        "softened",
        "solve_time",
        "solver",
        "start",
        "status",
        "step_time",
    )

    q: np.ndarray
    qdot: np.ndarray
    #: the configuration the step started from (the array given to ``step``, not a copy)
    start: np.ndarray
    #: the step's period (s)
    dt: float
    status: str
    solver: str
    #: "compiled" or "python": which implementation of the step ran
    implementation: str
    iterations: int
    solve_time: float
    step_time: float
    softened: tuple[str, ...]
    _record: StepRecord
    _arena: np.ndarray

    def _view(self, name: str) -> np.ndarray:
        return self._record.qp.view(name, self._arena)

    @property
    def limit_margin(self) -> float:
        """Smallest distance (rad) of ``q`` to a position limit (negative when outside)."""
        r = self._record
        return float(np.minimum(self.q - r.lower, r.upper - self.q).min())

    @property
    def limit_joint(self) -> str:
        """The joint closest to (or furthest past) a position limit."""
        r = self._record
        return r.joint_names[int(np.minimum(self.q - r.lower, r.upper - self.q).argmin())]

    @property
    def violation(self) -> float:
        """The largest amount by which ``q`` or ``qdot`` exceeds a position or velocity limit
        (0 when all hold: always for the QP; the reference law may exceed them)."""
        speed = float((np.abs(self.qdot) - self._record.velocity_limit).max())
        return max(0.0, -self.limit_margin, speed)

    @property
    def singularity_measures(self) -> dict[str, float]:
        """Distance-like singularity measures (001 §5) at the step's start: σ_min of each arm's
        Jacobian (its own columns of J_c; limb singularities), σ_min of J_c (the loop's rank), σ_min of
        the task rows. Computed when read."""
        where, rows = self._record.closure_rows
        J_c = self._view(where)[rows, : self._record.nq]
        out = {
            f"limb_{name}": sigma_min(J_c[:, cols])
            for name, cols in self._record.chain_columns.items()
            if len(cols)
        }
        out["constraint"] = sigma_min(J_c)
        out["task"] = self.sigma_min_task
        return out

    @property
    def closure_error(self) -> np.ndarray:
        """The closure error [p_A − p_B; log₃(R_A R_Bᵀ)] (m, rad; frame-0 axes) at the step's start."""
        return np.array(self._view("errors")[self._record.closure])

    @property
    def closure_position_error(self) -> float:
        """Distance (m) between the two loop frames' origins at the step's start."""
        at = self._record.closure_at
        e = self._arena[at : at + 3]
        return math.sqrt(float(e.dot(e)))

    @property
    def closure_rotation_error(self) -> float:
        """Angle (rad) between the two loop frames at the step's start."""
        at = self._record.closure_at + 3
        e = self._arena[at : at + 3]
        return math.sqrt(float(e.dot(e)))

    @property
    def task_errors(self) -> dict[str, float]:
        """‖e_k‖ of each task (its own units: m, rad, or 1/rad for the joint-limit criterion)."""
        errors = self._view("errors")
        return {name: float(np.linalg.norm(errors[sl])) for name, sl in self._record.errors.items()}

    def task_error(self, name: str) -> np.ndarray:
        """The error vector e = x_ref − x of one task."""
        slices = self._record.errors
        if name not in slices:
            raise KeyError(f"unknown task {name!r}; tasks: {', '.join(slices)}")
        return np.array(self._view("errors")[slices[name]])

    @property
    def active(self) -> list[str]:
        """Bounds active at the solution: "<joint> lower/upper" (within 1e-7 rad/s), and row
        constraints at one of their bounds (by name)."""
        r = self._record
        qp, n = r.qp, r.nq
        lb, ub = self._view("lower")[:n], self._view("upper")[:n]
        names = r.joint_names
        out = [f"{names[i]} lower" for i in np.flatnonzero(self.qdot <= lb + ACTIVE_TOL)]
        out += [f"{names[i]} upper" for i in np.flatnonzero(self.qdot >= ub - ACTIVE_TOL)]
        rows = self._view("rows")[: qp.n_in, :n]
        lo = self._view("lower")[qp.n : qp.n + qp.n_in]
        hi = self._view("upper")[qp.n : qp.n + qp.n_in]
        value = rows @ self.qdot
        for name, sl in r.row_slices.items():
            if np.any(value[sl] <= lo[sl] + ACTIVE_TOL) or np.any(value[sl] >= hi[sl] - ACTIVE_TOL):
                out.append(name)
        return out

    @property
    def sigma_min_task(self) -> float:
        """Smallest singular value of the stacked (non-secondary) task Jacobian rows."""
        hard, soft = self._record.task_rows
        n = self._record.nq
        return sigma_min(np.vstack((self._view("rows")[hard, :n], self._view("Js")[soft, :n])))

    @property
    def sigma_min_constraint(self) -> float:
        """Smallest singular value of the loop-closure Jacobian J_c."""
        where, rows = self._record.closure_rows
        return sigma_min(self._view(where)[rows, : self._record.nq])

    def __repr__(self) -> str:
        return (
            f"StepResult(status={self.status!r}, solver={self.solver!r}, iterations={self.iterations}, "
            f"step_time={self.step_time * 1e6:.1f} µs, solve_time={self.solve_time * 1e6:.1f} µs, "
            f"closure={self.closure_position_error:.2e} m/{self.closure_rotation_error:.2e} rad, "
            f"limit_margin={self.limit_margin:.4f} ({self.limit_joint}))"
        )
