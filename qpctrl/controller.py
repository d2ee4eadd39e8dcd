"""The QP controller: one kinematics pass, one QP in q̇ of the whole closed chain, one integration.

    min  Σ_soft w_k ‖J_k q̇ − v*_k‖² + λ ‖q̇‖²                 (tasks, secondary objective Z, damping)
    s.t. J_c q̇ = −(k_c / dt) e_c                              (loop closure, V_rel = 0 + correction)
         J_k q̇ = v*_k                                         (hard tasks)
         k (q_min − q)/dt ≤ q̇ ≤ k (q_max − q)/dt,  |q̇| ≤ q̇_max  (joint limits, velocity bounds)
         l ≤ C q̇ ≤ u                                          (link half-spaces)

then q ← q + q̇ dt. Solver ``"reference"`` is the pseudoinverse law of 000 eq. (33)-(34) instead.
See :class:`Controller`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Literal

import numpy as np

from qpctrl.checks import check_nonnegative, check_positive
from qpctrl.closed_chain import ClosedChain
from qpctrl.constraints import Constraint, JointPositionLimits, LoopClosure, VelocityLimits
from qpctrl.errors import InfeasibleError, SolverError
from qpctrl.models import Robot
from qpctrl.projection import ClosureProjection
from qpctrl.qp import QP, Backend, QpsolversBackend, Solution, available_solvers, make_backend
from qpctrl.reference import reference_law
from qpctrl.tasks import Task

OnConflict = Literal["raise", "soften"]
_ACTIVE_TOL = 1e-7


class StepResult:
    """What one control step did.

    ``q`` is the configuration after the step, ``qdot`` the joint velocities applied over dt (on a
    fast step, the QP's solution plus the projection onto the closure, see
    :class:`~qpctrl.constraints.LoopClosure`; the snapshot keeps the QP as solved). Closure
    and task errors are those at the configuration the step started from (this step's kinematics
    pass). ``limit_margin`` is the smallest distance (rad) of the new q to a position limit (negative
    if outside) and ``limit_joint`` that joint. ``violation`` is the largest amount by which the new q
    or q̇ exceeds a position or velocity limit (0 for the QP, by construction; the reference law may
    exceed them). The singular values and the active set are computed when first read.
    """

    __slots__ = (
        "_arena",
        "_controller",
        "_layout",
        "_qp",
        "iterations",
        "q",
        "qdot",
        "softened",
        "solve_time",
        "solver",
        "status",
        "step_time",
    )

    q: np.ndarray
    qdot: np.ndarray
    status: str
    solver: str
    iterations: int
    solve_time: float
    step_time: float
    softened: tuple[str, ...]
    _controller: Controller
    _qp: QP
    _arena: np.ndarray
    _layout: tuple[
        tuple[np.ndarray, np.ndarray], tuple[str, slice], dict[str, slice], dict[str, slice]
    ]

    def _view(self, name: str) -> np.ndarray:
        return self._qp.view(name, self._arena)

    @property
    def limit_margin(self) -> float:
        """Smallest distance (rad) of ``q`` to a position limit (negative when outside)."""
        c = self._controller
        return float(np.minimum(self.q - c._lower, c._upper - self.q).min())

    @property
    def limit_joint(self) -> str:
        """The joint closest to (or furthest past) a position limit."""
        c = self._controller
        return c._names[int(np.minimum(self.q - c._lower, c._upper - self.q).argmin())]

    @property
    def violation(self) -> float:
        """The largest amount by which ``q`` or ``qdot`` exceeds a position or velocity limit
        (0 when all hold: always for the QP; the reference law may exceed them)."""
        c = self._controller
        speed = float((np.abs(self.qdot) - c._vmax).max())
        return max(0.0, -self.limit_margin, speed)

    @property
    def singularity_measures(self) -> dict[str, float]:
        """Distance-like singularity measures (001 §5) at the step's start: σ_min of each arm's
        Jacobian (its own columns of J_c; limb singularities), σ_min of J_c (the loop's rank), σ_min of
        the task rows. Computed when read."""
        c = self._controller
        where, rows = self._layout[1]
        J_c = self._view(where)[rows]
        out = {
            f"limb_{name}": _sigma_min(J_c[:, cols])
            for name, cols in c._chain_columns.items()
            if len(cols)
        }
        out["constraint"] = _sigma_min(J_c)
        out["task"] = self.sigma_min_task
        return out

    @property
    def closure_error(self) -> np.ndarray:
        """The closure error [p_A − p_B; log₃(R_A R_Bᵀ)] (m, rad; frame-0 axes) at the step's start."""
        return np.array(self._view("closure"))

    @property
    def closure_position_error(self) -> float:
        """Distance (m) between the two loop frames' origins at the step's start."""
        e = self._view("closure")
        return math.sqrt(float(e[:3] @ e[:3]))

    @property
    def closure_rotation_error(self) -> float:
        """Angle (rad) between the two loop frames at the step's start."""
        e = self._view("closure")
        return math.sqrt(float(e[3:] @ e[3:]))

    @property
    def task_errors(self) -> dict[str, float]:
        """‖e_k‖ of each task (its own units: m, rad, or 1 for joint-space tasks)."""
        errors = self._view("errors")
        return {name: float(np.linalg.norm(errors[sl])) for name, sl in self._layout[2].items()}

    def task_error(self, name: str) -> np.ndarray:
        """The error vector e = x_ref − x of one task."""
        slices = self._layout[2]
        if name not in slices:
            raise KeyError(f"unknown task {name!r}; tasks: {', '.join(slices)}")
        return np.array(self._view("errors")[slices[name]])

    @property
    def active(self) -> list[str]:
        """Bounds active at the solution: "<joint> lower/upper" (within 1e-7 rad/s), and row
        constraints at one of their bounds (by name)."""
        n = self._qp.n
        lb, ub = self._view("lower")[:n], self._view("upper")[:n]
        names = self._controller.robot.joint_names
        out = [f"{names[i]} lower" for i in np.flatnonzero(self.qdot <= lb + _ACTIVE_TOL)]
        out += [f"{names[i]} upper" for i in np.flatnonzero(self.qdot >= ub - _ACTIVE_TOL)]
        rows = self._view("rows")[: self._qp.n_in]
        lo = self._view("lower")[n : n + self._qp.n_in]
        hi = self._view("upper")[n : n + self._qp.n_in]
        value = rows @ self.qdot
        for name, sl in self._layout[3].items():
            if np.any(value[sl] <= lo[sl] + _ACTIVE_TOL) or np.any(
                value[sl] >= hi[sl] - _ACTIVE_TOL
            ):
                out.append(name)
        return out

    @property
    def sigma_min_task(self) -> float:
        """Smallest singular value of the stacked (non-secondary) task Jacobian rows."""
        hard, soft = self._layout[0]
        return _sigma_min(np.vstack((self._view("rows")[hard], self._view("Js")[soft])))

    @property
    def sigma_min_constraint(self) -> float:
        """Smallest singular value of the loop-closure Jacobian J_c."""
        where, rows = self._layout[1]
        return _sigma_min(self._view(where)[rows])

    def __repr__(self) -> str:
        return (
            f"StepResult(status={self.status!r}, solver={self.solver!r}, iterations={self.iterations}, "
            f"solve_time={self.solve_time * 1e6:.1f} µs, closure={self.closure_position_error:.2e} m/"
            f"{self.closure_rotation_error:.2e} rad, limit_margin={self.limit_margin:.4f} ({self.limit_joint}))"
        )


def _sigma_min(M: np.ndarray) -> float:
    if M.size == 0:
        return float("nan")
    return float(np.linalg.svd(M, compute_uv=False)[-1])


class Controller:
    """The QP whole-arm controller of a closed chain.

    Args:
        robot: a robot holding the object (``robot.loop`` set).
        tasks: the tasks (see :mod:`qpctrl.tasks`); names must be unique.
        constraints: defaults to loop closure, joint position limits and velocity bounds.
        solver: a name from :func:`qpctrl.qp.available_solvers` or ``"reference"`` (eq. 33-34).
        dt: control period (s).
        damping: λ of the regularisation λ‖q̇‖² (keeps H positive definite).
        on_conflict: ``"raise"`` (default) raises :class:`~qpctrl.errors.InfeasibleError` naming the
            hard tasks and limits in conflict; ``"soften"`` turns the conflicting hard tasks soft (with
            weight ``soften_weight``) for that step and reports them in ``result.softened``.
    """

    def __init__(
        self,
        robot: Robot,
        tasks: Sequence[Task],
        constraints: Sequence[Constraint] | None = None,
        solver: str = "daqp-direct",
        dt: float = 0.01,
        damping: float = 1e-6,
        on_conflict: OnConflict = "raise",
        soften_weight: float = 1e3,
    ) -> None:
        self.robot = robot
        self.chain = ClosedChain(robot)
        self.tasks = list(tasks)
        self.constraints = (
            list(constraints)
            if constraints is not None
            else [LoopClosure(robot), JointPositionLimits(robot), VelocityLimits(robot)]
        )
        for task in self.tasks:
            if not isinstance(task, Task):
                raise ValueError(
                    f"tasks: expected Task objects, got {type(task).__name__} {task!r}"
                )
        for c in self.constraints:
            if not isinstance(c, Constraint):
                raise ValueError(
                    f"constraints: expected Constraint objects, got {type(c).__name__} {c!r}"
                )
        names = [t.name for t in self.tasks] + [c.name for c in self.constraints]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"tasks/constraints: names must be unique, repeated: {dup}")
        self.dt = check_positive(dt, "dt")
        self.damping = check_nonnegative(damping, "damping")
        if on_conflict not in ("raise", "soften"):
            raise ValueError(f"on_conflict: expected 'raise' or 'soften', got {on_conflict!r}")
        self.on_conflict: OnConflict = on_conflict
        self.soften_weight = check_positive(soften_weight, "soften_weight")
        self.closure = next((c for c in self.constraints if isinstance(c, LoopClosure)), None)
        self.position_limits = next(
            (c for c in self.constraints if isinstance(c, JointPositionLimits)), None
        )
        self.velocity_limits = next(
            (c for c in self.constraints if isinstance(c, VelocityLimits)), None
        )
        self._boxes = [c for c in self.constraints if c.kind == "box"]
        self._row_constraints = [c for c in self.constraints if c.kind == "rows"]
        n = robot.nq
        self._q = np.zeros(n)
        self._lower = robot.lower
        self._upper = robot.upper
        self._vmax = robot.velocity_limit
        # one error buffer for all tasks, so a step copies it once
        sizes = [t.dim for t in self.tasks]
        self._errors = np.zeros(sum(sizes))
        self._error_slices: dict[str, slice] = {}
        start = 0
        for task, size in zip(self.tasks, sizes, strict=True):
            self._error_slices[task.name] = slice(start, start + size)
            task._error = self._errors[start : start + size]
            start += size
        self._layout_key: int | None = None
        self._solver_revision = 0
        self._names = robot.joint_names
        from qpctrl.screws import loop_chains

        chains = loop_chains(robot)
        self._chain_columns = {
            "a": np.array(chains.a, dtype=int),
            "b": np.array(chains.b, dtype=int),
        }
        self._last_q: np.ndarray | None = None
        self._inside = False  # the last q produced was inside its limits: the bounds cannot cross
        self.solver_name = ""
        self.set_solver(solver)

    # -- structure --------------------------------------------------------------------------------
    def set_solver(self, solver: str) -> None:
        """Switch backend (a name of :func:`qpctrl.qp.available_solvers`, or ``"reference"``)."""
        if solver != "reference" and solver not in available_solvers():
            raise ValueError(
                f"solver: unknown or unavailable {solver!r}; available: {', '.join([*available_solvers(), 'reference'])}"
            )
        self.solver_name = solver
        self._solver_revision += 1
        self._layout_key = None

    def task(self, name: str) -> Task:
        for task in self.tasks:
            if task.name == name:
                return task
        raise KeyError(f"unknown task {name!r}; tasks: {', '.join(t.name for t in self.tasks)}")

    def _structure(self) -> int:
        """Changes when any task's priority or weight, or the solver, changes."""
        return Task.revision * 1000003 + self._solver_revision

    def _layout(self) -> None:
        """Rows of each task and constraint in the QP (redone when a priority, a weight or the solver
        changes). Soft rows (and √λ I for the damping) are stacked in Js, weighted by √w."""
        n = self.robot.nq
        closure = self.closure
        hard = [t for t in self.tasks if t.hard and not t.secondary]
        soft = [t for t in self.tasks if not t.hard or t.secondary]
        closure_hard = closure is not None and closure.hard
        n_eq = sum(t.dim for t in hard) + (
            closure.dim if closure is not None and closure_hard else 0
        )
        n_damp = n if self.damping > 0.0 else 0
        n_soft = (
            sum(t.dim for t in soft)
            + (closure.dim if closure is not None and not closure_hard else 0)
            + n_damp
        )
        n_in = sum(c.dim for c in self._row_constraints)
        extra = {"Js": (n_soft, n), "vs": (n_soft,), "errors": self._errors.shape, "closure": (6,)}
        qp = QP(n, n_eq, n_in, extra=extra)
        self.qp = qp
        self._Js = qp.view("Js")
        self._vs = qp.view("vs")
        errors = qp.view("errors")
        errors[:] = self._errors
        self._errors = errors
        for task in self.tasks:
            task._error = errors[self._error_slices[task.name]]
        self._closure_error = qp.view("closure")
        if closure is not None:
            self._closure_error[:] = closure.error
            closure.error = self._closure_error
        self._sw = np.ones(n_soft)  # √weights
        self._hard_fill: list[tuple[Task, np.ndarray, np.ndarray]] = []
        self._soft_fill: list[tuple[Task, np.ndarray, np.ndarray]] = []
        r = 0
        self._J_c_rows: tuple[str, slice] = ("rows", slice(0, 0))
        if closure is not None and closure_hard:
            rhs = qp.b[: closure.dim]
            self._closure_rows = (qp.A[: closure.dim], rhs, rhs)
            self._J_c_rows = ("rows", slice(n_in, n_in + closure.dim))
            r = closure.dim
        hard_rows: list[int] = []
        for t in hard:
            self._hard_fill.append((t, qp.A[r : r + t.dim], qp.b[r : r + t.dim]))
            hard_rows += range(n_in + r, n_in + r + t.dim)
            r += t.dim
        s = 0
        soft_rows: list[int] = []
        for t in soft:
            self._soft_fill.append((t, self._Js[s : s + t.dim], self._vs[s : s + t.dim]))
            self._sw[s : s + t.dim] = np.sqrt(t.weight)
            if not t.secondary:
                soft_rows += range(s, s + t.dim)
            s += t.dim
        if closure is not None and not closure_hard:
            rhs = self._vs[s : s + closure.dim]
            self._closure_rows = (self._Js[s : s + closure.dim], rhs, rhs)
            self._J_c_rows = ("Js", slice(s, s + closure.dim))
            self._sw[s : s + closure.dim] = np.sqrt(closure.weight)
            s += closure.dim
        if n_damp:
            self._Js[s:] = np.eye(n)
            self._sw[s:] = np.sqrt(self.damping)
        # Levenberg-Marquardt terms μ = lm_damping · eᵀ W e of the soft tasks that ask for one
        self._lm_terms = [
            (t, t.lm_damping * np.broadcast_to(np.asarray(t.weight, dtype=float), (t.dim,)).copy())
            for t in soft
            if not t.secondary and t.lm_damping > 0.0
        ]
        self._H_diagonal = qp.H.reshape(-1)[:: n + 1]  # a view: H's diagonal
        self._task_rows = (np.array(hard_rows, dtype=int), np.array(soft_rows, dtype=int))
        self._neg_sw = -self._sw
        # √w repeated along each row: a same-shape product (broadcasting a column costs 3× here)
        self._sw_rows = np.repeat(self._sw[:, None], n, axis=1)
        self._rows_fill = []
        row_slices: dict[str, slice] = {}
        i = 0
        for c in self._row_constraints:
            self._rows_fill.append(
                (c, qp.C[i : i + c.dim], qp.l[i : i + c.dim], qp.u[i : i + c.dim])
            )
            row_slices[c.name] = slice(i, i + c.dim)
            i += c.dim
        self._layout_info = (self._task_rows, self._J_c_rows, dict(self._error_slices), row_slices)
        self._base_lb = np.full(n, -np.inf)
        self._base_ub = np.full(n, np.inf)
        for c in self._boxes:
            if c.constant:
                c.bounds(self.chain, self.dt, self._base_lb, self._base_ub)
        self._dynamic_boxes = [c for c in self._boxes if not c.constant]
        self._Jw = np.zeros_like(self._Js)
        self._vw = np.zeros_like(self._vs)
        self.backend: Backend | None = (
            None if self.solver_name == "reference" else make_backend(self.solver_name, qp)
        )
        self._limited = self.position_limits is not None and self.backend is not None
        self._projection: ClosureProjection | None = None  # built at the first fast step
        self._layout_key = self._structure()

    # -- the control step -------------------------------------------------------------------------
    def step(self, q: np.ndarray, dt: float | None = None) -> StepResult:
        """One control step from ``q``; returns a :class:`StepResult` whose ``q`` is the next configuration."""
        t0 = time.perf_counter()
        if q is not self._last_q:  # a q this controller produced is known to be valid
            self._inside = False
            q = np.asarray(q, dtype=float)
            if q.shape != self._q.shape or not np.isfinite(q).all():
                self.robot.check_configuration(q)  # raises with the field named
        if dt is None:
            dt = self.dt
        elif not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt: expected a finite number > 0 (s), got {dt!r}")
        if self._layout_key != Task.revision * 1000003 + self._solver_revision:  # _structure()
            self._layout()
        self.chain.update_unchecked(q)
        self._fill(dt)
        if self.closure is None:
            self.chain.closure_error_fast(self._closure_error)
        softened: tuple[str, ...] = ()
        refined = False  # the drift model replaced the measured drift (q̇ jumped)
        qp = self.qp
        if self.backend is None:
            qdot, sol = self._reference(dt)
        else:
            self._cost()
            sol = self.backend.solve(qp)
            if not sol.found:  # name the conflict, or soften (on_conflict)
                sol, softened = self._handle_failure(sol, dt)
            closure = self.closure
            assert sol.x is not None
            if closure is not None and closure.hard and closure.needs_refinement(sol.x):
                # q̇ jumped (a bound became active, a target changed): model this step's drift
                refined = True
                iterations = sol.iterations
                closure.refine(self.chain, sol.x.copy(), dt)
                sol, softened = self._solve(dt, softened)
                sol.iterations += iterations
            qp = self.qp  # softening re-lays the QP out
            assert sol.x is not None
            qdot = np.maximum(sol.x, qp.lb)  # solver tolerance only: the bounds hold exactly
            np.minimum(qdot, qp.ub, out=qdot)
        speed2 = qdot.dot(qdot)  # ‖q̇‖²: NaN or inf for a NaN or inf q̇ (np.errstate costs 2 µs)
        if not math.isfinite(speed2):  # a NaN or inf q̇ never leaves the controller
            raise SolverError(
                f"solver {self.solver_name} returned a q̇ that is not finite (NaN, inf or beyond "
                f"1e150 rad/s): {qdot}",
                self.solver_name,
                sol.status,
            )
        if self.backend is not None and self.closure is not None:
            closure = self.closure
            if (
                closure.hard
                and closure.max_corrections
                and (
                    refined
                    or speed2 * (dt * dt) > closure.check_step2
                    or speed2 * closure.change2 * (dt * dt) ** 2 > closure.check_change**2
                )
            ):  # a fast step, a change of drift, or a jump of q̇: check the closure left, close it
                if self._projection is None:
                    self._projection = ClosureProjection(self.qp, closure, self.solver_name)
                qdot, projected = self._projection.project(self.chain, self.qp, q, qdot, dt)
                sol.iterations += projected
        q_next = qdot * dt
        q_next += q
        limited = self._limited
        if limited and self._inside:
            # q was inside and q̇ within k (limits − q)/dt: only rounding can cross a limit
            np.minimum(q_next, self._upper, out=q_next)
            np.maximum(q_next, self._lower, out=q_next)
            inside = True
        else:
            margins = np.minimum(q_next - self._lower, self._upper - q_next)
            if limited and margins.min() < 0.0:
                # q started outside: never step further outside, move back as the bounds allow
                np.clip(q_next, np.minimum(self._lower, q), np.maximum(self._upper, q), out=q_next)
                margins = np.minimum(q_next - self._lower, self._upper - q_next)
            inside = bool(margins.min() >= 0.0)
        if self.closure is not None:
            self.closure.after_step(self.chain, qdot, dt, q_next)
        self._last_q = q_next
        self._inside = inside
        res = StepResult()
        res._controller = self
        res._qp = qp
        res._layout = self._layout_info
        res.q = q_next
        res.qdot = qdot
        res.status = sol.status if not softened else f"softened: {', '.join(softened)}"
        res.softened = softened
        res.solver = self.solver_name
        res.iterations = sol.iterations
        res.solve_time = sol.solve_time
        res._arena = qp.arena.copy()
        res.step_time = time.perf_counter() - t0
        return res

    def run(self, q: np.ndarray, steps: int) -> list[StepResult]:
        """``steps`` steps from q with fixed targets (a convenience for tests and scripts)."""
        out = []
        for _ in range(steps):
            res = self.step(q)
            out.append(res)
            q = res.q
        return out

    # -- the reference law and failures -----------------------------------------------------------
    def _reference(self, dt: float) -> tuple[np.ndarray, Solution]:
        """000 eq. (33)-(34): tasks' rows over the closure rows, Z the secondary tasks' v*."""
        start = time.perf_counter()
        rows, rhs = [], []
        Z = np.zeros(self.qp.n)
        for task, J, v in self._hard_fill + self._soft_fill:
            if task.secondary:
                Z += v
            else:
                rows.append(J)
                rhs.append(v)
        if self.closure is not None:
            J, lo, _ = self._closure_rows
            rows.append(J)
            rhs.append(lo)
        M = np.vstack(rows) if rows else np.zeros((0, self.qp.n))
        x = np.concatenate(rhs) if rhs else np.zeros(0)
        qdot = reference_law(M, x, Z)
        closure = self.closure
        if closure is not None and closure.needs_refinement(qdot):  # the same closure correction
            closure.refine(self.chain, qdot, dt)  # as the QP's (it rewrites the rows' rhs)
            x = np.concatenate(rhs)
            qdot = reference_law(M, x, Z)
        return qdot, Solution(qdot, True, "solved", 0, time.perf_counter() - start)

    def _diagnose(self) -> tuple[np.ndarray | None, bool]:
        """The motion closest to the hard tasks within the limits, and whether the closure holds.

        Solves min Σ_hard ‖J_k q̇ − v*_k‖² (+ a tiny regularisation) subject to the closure equality,
        the bounds and the rows (no soft term, so a feasible hard set gives zero residuals); if even the
        closure cannot hold within the limits, the closure joins the cost and the flag is False.
        """
        qp = self.qp
        closure_rows = self.closure.dim if self.closure is not None and self.closure.hard else 0
        Jh = qp.A[closure_rows:]
        bh = qp.b[closure_rows:]
        installed = available_solvers()
        backends = [b for b in ("daqp", "quadprog", "clarabel") if b in installed] or installed[-1:]
        for keep_closure in (True, False):
            n_eq = closure_rows if keep_closure else 0
            relaxed = QP(qp.n, n_eq, qp.n_in)
            J = Jh if keep_closure else qp.A
            v = bh if keep_closure else qp.b
            # JᵀJ has the hard rows' rank only: scaled to a unit diagonal, + 1e-8 I (daqp refuses
            # the 1e-10 that would do in exact arithmetic)
            G = J.T @ J
            scale = 1.0 / max(1.0, float(np.abs(G.diagonal()).max()))
            relaxed.H[:] = G * scale
            relaxed.H.flat[:: qp.n + 1] += 1e-8
            relaxed.f[:] = -(J.T @ v) * scale
            if n_eq:
                relaxed.A[:], relaxed.b[:] = qp.A[:closure_rows], qp.b[:closure_rows]
            relaxed.C[:], relaxed.l[:], relaxed.u[:] = qp.C, qp.l, qp.u
            relaxed.lb[:], relaxed.ub[:] = qp.lb, qp.ub
            for backend in backends:  # the first that solves it (a feasible QP, near singular)
                sol = QpsolversBackend(backend).solve(relaxed)
                if sol.x is not None:
                    return sol.x, keep_closure
        return None, False

    def _solve(self, dt: float, softened: tuple[str, ...]) -> tuple[Solution, tuple[str, ...]]:
        """Solve the current QP; on failure, name the conflict or soften (``on_conflict``)."""
        assert self.backend is not None
        sol = self.backend.solve(self.qp)
        if sol.found:
            return sol, softened
        return self._handle_failure(sol, dt)

    def _handle_failure(self, sol: Solution, dt: float) -> tuple[Solution, tuple[str, ...]]:
        """A failed solve: name the hard tasks and bounds in conflict, or report the backend's failure."""
        x, closure_holds = self._diagnose()
        qp = self.qp
        if x is None:
            raise SolverError(
                f"solver {self.solver_name} failed ({sol.status}) and so did the diagnosis",
                self.solver_name,
                sol.status,
            )
        conflicts: list[str] = []
        hard_tasks: list[Task] = []
        if not closure_holds and self.closure is not None:
            e = self.closure.error
            conflicts.append(
                f"{self.closure.name} (cannot hold within the limits: the closure error at this "
                f"step's start is {math.sqrt(float(e[:3] @ e[:3])):.3g} m / "
                f"{math.sqrt(float(e[3:] @ e[3:])):.3g} rad, to correct by gain "
                f"{self.closure.gain:g} in one step of {dt:g} s)"
            )
        for task, J, v in self._hard_fill:
            residual = float(np.max(np.abs(J @ x - v)))
            if residual > 1e-6 * max(1.0, float(np.max(np.abs(v)))):
                conflicts.append(f"task {task.name} (residual {residual:.3g})")
                hard_tasks.append(task)
        if not conflicts:
            raise SolverError(
                f"solver {self.solver_name} failed on a feasible QP: {sol.status}",
                self.solver_name,
                sol.status,
            )
        names = self._names
        conflicts += [f"{names[i]} lower bound" for i in np.flatnonzero(x <= qp.lb + _ACTIVE_TOL)]
        conflicts += [f"{names[i]} upper bound" for i in np.flatnonzero(x >= qp.ub - _ACTIVE_TOL)]
        if self.on_conflict == "raise" or not hard_tasks or not closure_holds:
            what = "hard tasks conflict" if hard_tasks else "the loop closure conflicts"
            raise InfeasibleError(
                f"{what} with the limits at this step ({sol.status}): {', '.join(conflicts)}",
                conflicts,
            )
        saved = [(t, t.priority, t.weight) for t in hard_tasks]
        try:
            for t in hard_tasks:
                t.configure(priority="soft", weight=self.soften_weight)
            self._layout()
            res = self._resolve_soft(dt)
        finally:
            for t, priority, weight in saved:
                t.configure(priority=priority, weight=weight)
        return res, tuple(t.name for t in hard_tasks)

    def _resolve_soft(self, dt: float) -> Solution:
        """Refill and solve with the current layout (after softening)."""
        self._fill(dt)
        self._cost()
        assert self.backend is not None
        sol = self.backend.solve(self.qp)
        if not sol.found:
            raise SolverError(
                f"solver {self.solver_name} failed after softening: {sol.status}",
                self.solver_name,
                sol.status,
            )
        return sol

    def _fill(self, dt: float) -> None:
        """Every task's and constraint's rows and the velocity box, from the updated chain."""
        chain, qp = self.chain, self.qp
        for task, J, v in self._hard_fill:
            task.fill(chain, dt, J, v)
        for task, J, v in self._soft_fill:
            task.fill(chain, dt, J, v)
        if self.closure is not None:
            J, lo, hi = self._closure_rows
            self.closure.rows(chain, dt, J, lo, hi)
        for c, C, lo, hi in self._rows_fill:
            c.rows(chain, dt, C, lo, hi)
        boxes = self._dynamic_boxes
        if boxes:
            boxes[0].bounds_from(chain, dt, self._base_lb, self._base_ub, qp.lb, qp.ub)
            for c in boxes[1:]:
                c.bounds(chain, dt, qp.lb, qp.ub)
        else:
            qp.lb[:] = self._base_lb
            qp.ub[:] = self._base_ub
        if (
            not self._inside and (crossed := qp.lb > qp.ub).any()
        ):  # q outside its range faster than the velocity bound can bring it back
            value = np.where(qp.lb < 0.0, qp.lb, qp.ub)
            qp.lb[crossed] = value[crossed]
            qp.ub[crossed] = value[crossed]

    def _cost(self) -> None:
        """H = Σ w Jᵀ J + (λ + μ) I and f = −Σ w Jᵀ v* from the soft rows (λ I as √λ I rows; μ the
        tasks' Levenberg-Marquardt damping)."""
        qp = self.qp
        np.multiply(self._Js, self._sw_rows, out=self._Jw)
        np.multiply(self._vs, self._neg_sw, out=self._vw)
        JwT = self._Jw.T
        JwT.dot(self._Jw, out=qp.H)  # ndarray methods skip numpy's dispatch layer: faster here
        JwT.dot(self._vw, out=qp.f)
        if self._lm_terms:  # + μ I, μ = Σ lm_damping · eᵀ W e (errors from this step's fill)
            mu = 0.0
            for task, lm_weight in self._lm_terms:
                e = task._error
                mu += float((e * e).dot(lm_weight))
            self._H_diagonal += mu
