"""The QP controller: one kinematics pass, one QP in q̇ of the whole closed chain, one integration.

    min  Σ_soft w_k ‖J_k q̇ − v*_k‖² + (λ + μ) ‖q̇‖²           (tasks, secondary objective Z, damping)
    s.t. J_c q̇ = −(k_c / dt) e_c                              (loop closure, V_rel = 0 + correction)
         J_k q̇ = v*_k                                         (hard tasks)
         k (q_min − q)/dt ≤ q̇ ≤ k (q_max − q)/dt,  |q̇| ≤ q̇_max  (joint limits, velocity bounds)
         |q̇_i| dt ≤ δ_i                                       (the trust region, always there)
         l ≤ C q̇ ≤ u                                          (link half-spaces)

then q ← q + q̇ dt. μ is the soft tasks' damping, singularity-robust and Levenberg-Marquardt
(:mod:`qpctrl.tasks.base`). Every task and constraint is hard or soft by one rule
(:mod:`qpctrl.control.assembly`); solver ``"reference"`` is the pseudoinverse law of 000 eq. (33)-(34)
instead of the QP. See :class:`Controller`.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Sequence
from typing import Any, Literal, TextIO

import numpy as np

from qpctrl.checks import DAMPINGS, POSITIVE, Choice, Range, shorten
from qpctrl.constraints import Constraint, JointPositionLimits, LoopClosure, VelocityLimits
from qpctrl.errors import InfeasibleError, SolverError
from qpctrl.kinematics import ClosedChain, loop_chains
from qpctrl.models import Robot
from qpctrl.priority import Prioritised
from qpctrl.tasks import Task

from . import compiled
from .assembly import NU_MAX, NU_MEMORY, REVERSAL_FLOOR, REVERSAL_SHARE, Assembly, judged
from .conflicts import closest_closure, conflicts, diagnose
from .projection import Projection
from .reference import SIGMA_FLOOR, ReferenceStep, guarded_law
from .result import ACTIVE_TOL, StepResult
from .solvers import _DAQP_STATUS, Backend, Solution, check_solver, make_backend

#: the layouts a controller keeps (its current one, the softened ones of its conflicts)
LAYOUTS = 4

OnConflict = Literal["raise", "soften"]
#: what a step does when its hard terms conflict with the limits
ON_CONFLICT = Choice(("raise", "soften"))
#: the control period
PERIOD = Range(0.0, low_open=True, unit="s")
#: the reference law's step "opens the loop" when it leaves the loop frames this far apart (m),
#: and more than twice as far as at its start
REFERENCE_OPENS = 1e-5
#: the damping λ of λ‖q̇‖²
DAMPING = DAMPINGS  # [0, 1e6]: a weight on the step (qpctrl.checks.DAMPINGS)
#: the trust region δ of every step, |q̇_i| dt ≤ δ_i
MAX_STEP_RANGE = Range(
    0.0, low_open=True, unit="rad, or m for a prismatic joint",
    meaning="the most a joint moves in one step (the trust region)",
)  # fmt: skip
#: its default
MAX_STEP = 0.25


class Controller:
    """The QP whole-arm controller of a closed chain.

    Args:
        robot: a robot holding the object (``robot.loop`` set).
        tasks: the tasks (see :mod:`qpctrl.tasks`); names must be unique.
        constraints: defaults to loop closure, joint position limits and velocity bounds.
        solver: a name of :func:`qpctrl.control.available_solvers` (``"reference"``: eq. 33-34).
        dt: control period (s).
        damping: λ of the regularisation λ‖q̇‖² (keeps H positive definite).
        on_conflict: ``"raise"`` (default) raises :class:`~qpctrl.errors.InfeasibleError` naming the
            hard tasks and limits in conflict; ``"soften"`` turns the conflicting hard tasks soft (with
            weight ``soften_weight``) for that step and reports them in ``result.softened``; a task
            with rows it yields first (:attr:`~qpctrl.tasks.Task.yields`: a pose's rotation) has
            only those softened if that is enough, and is reported as ``"object_pose (rotation)"``.
        max_step: the trust region δ (rad, or m for a prismatic joint; one number or one per
            joint): every step keeps |q̇_i| dt ≤ δ_i, with or without velocity bounds and for every
            solver (the reference law is scaled onto it). The default :data:`MAX_STEP` = 0.25 rad
            lies above each of the NAO's velocity bounds × 0.01 s (the fastest, WristYaw at
            24.6 rad/s, moves 0.246 rad a step), so with them on at dt ≤ 0.01 s it changes nothing;
            without them it keeps the first-order model of the step valid: a hard task whose
            linearised solution would flip the arms (the 5-DOF NAO arms near their reach, the
            object 9-33 cm off in one step) conflicts with it instead and is softened or refused.
            It costs nothing per step (folded into the constant bounds once per dt).
        implementation: ``"auto"`` (default) runs the compiled step (:mod:`qpctrl.control.compiled`)
            when every task and constraint has a compiled counterpart and the solver is
            ``"daqp-direct"``, the Python step otherwise; ``"compiled"`` requires it (ValueError
            naming what has no counterpart); ``"python"`` runs the Python step, the reference. Each
            result's ``implementation`` says which ran (a step a conflict re-lays out runs in Python).
        adaptive_damping: ``True`` (default): the soft tasks' damping μ is scaled by a factor
            ν ≥ 1 that grows when a step went past the least error along its direction or
            reversed the last one, and shrinks back to 1 when steps stay well inside their linear
            model (:meth:`_adapt`): on a target out of reach the arms come to rest at the closest
            point instead of chattering between their bounds. ``False``: μ as the tasks give it.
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
        max_step: float | np.ndarray = MAX_STEP,
        implementation: str = "auto",
        adaptive_damping: bool = True,
    ) -> None:
        #: the step state (the last q, whether it was inside, the layout's key, dt, the last
        #: result, ...): typed, read and written in place by a compiled step (compiled.step_state)
        self._state = compiled.step_state()
        self.robot = robot
        self._chain = ClosedChain(robot)
        self._chain_q = None  # the q the chain has yet to be updated to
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
        self.dt = PERIOD.check(dt, "dt")
        self.damping = DAMPING.check(damping, "damping")
        self.on_conflict: OnConflict = (
            "soften" if ON_CONFLICT.check(on_conflict, "on_conflict") == "soften" else "raise"
        )
        self.soften_weight = POSITIVE.check(soften_weight, "soften_weight")
        self.max_step = _max_step(max_step, robot)
        self._adaptive_damping = _flag(adaptive_damping, "adaptive_damping")
        self.closure = next((c for c in self.constraints if isinstance(c, LoopClosure)), None)
        self.position_limits = next(
            (c for c in self.constraints if isinstance(c, JointPositionLimits)), None
        )
        # the constraints that take part in the step beyond their rows (the closure: drift model,
        # projection of fast steps, drift record), so the step calls no empty hook
        self._solved_hooks = [c for c in self.constraints if _overrides(c, "after_solve")]
        self._projected = [c for c in self.constraints if _overrides(c, "needs_projection")]
        self._step_hooks = [c for c in self.constraints if _overrides(c, "after_step")]
        n = robot.nq
        self._q = np.zeros(n)
        self._J_probe = np.zeros((len(robot.loop_rows), n)) if robot.loop is not None else None
        self._lower = robot.lower
        self._upper = robot.upper
        self._names = robot.joint_names
        chains = loop_chains(robot)
        self._chain_columns = {
            "a": np.array(chains.a, dtype=int),
            "b": np.array(chains.b, dtype=int),
        }
        self._layout_key = None
        self._solver_revision = 0
        self._last_q = None
        self._inside = False  # the last q produced was inside its limits: the bounds cannot cross
        self.assembly: Assembly | None = None
        self.last = None
        self.solver_name = ""
        self.implementation = compiled.IMPLEMENTATION.check(implementation, "implementation")
        self._plan: compiled.Plan | None = None
        #: the layouts made, by structure (the most recently used last): see _layout
        self._layouts: dict[tuple[Any, ...], tuple[Any, ...]] = {}
        #: why the last layout runs in Python ("" when it runs compiled)
        self.python_reason = ""
        # the soft tasks' adaptive damping (see _adapt), read and written in place by a compiled
        # step too: [ν, the last step's progress rate r, its ‖e‖²_W, the tag of the tasks it was
        # measured on (-1: none), 1 once ν was judged this step], and the last step's q̇
        self._progress = np.array([1.0, 0.0, 0.0, -1.0, 0.0, 1.0])
        self._progress_qdot = np.zeros(robot.nq)
        self._ones = np.ones(robot.nq)
        self._progress_tags: dict[tuple[tuple[int, tuple[int, ...]], ...], float] = {}
        #: ‖q̇ dt‖² below which a reversal is not counted: steps of REVERSAL_FLOOR of the trust region
        self._reversal_floor = (REVERSAL_FLOOR * float(self.max_step.max())) ** 2
        self.set_solver(solver)

    # -- structure --------------------------------------------------------------------------------
    def set_solver(self, solver: str) -> None:
        """Switch backend (a name of :func:`qpctrl.control.available_solvers`)."""
        name = check_solver(solver)
        previous, self.solver_name = self.solver_name, name
        if self.implementation == "compiled":
            reason = compiled.unsupported(self)
            if reason:
                self.solver_name = previous
                raise ValueError(f"implementation: 'compiled' cannot run this controller: {reason}")
        self._solver_revision += 1
        self._layout_key = None

    @property
    def adaptive_damping(self) -> bool:
        """Whether the soft tasks' damping adapts (see the class's arguments)."""
        return self._adaptive_damping

    @adaptive_damping.setter
    def adaptive_damping(self, value: bool) -> None:
        self._adaptive_damping = _flag(value, "adaptive_damping")
        self._progress[:] = (1.0, 0.0, 0.0, -1.0, 0.0, 1.0)
        self._layout_key = None  # a new layout (with or without the damped rows)

    def task(self, name: str) -> Task:
        """The task named ``name`` (KeyError listing the tasks' names when there is none)."""
        for task in self.tasks:
            if task.name == name:
                return task
        raise KeyError(f"unknown task {name!r}; tasks: {', '.join(t.name for t in self.tasks)}")

    def _layout(self) -> None:
        """The QP's layout for the current priorities, weights and solver (see
        :class:`~qpctrl.control.assembly.Assembly`): a layout made before for the same structure
        (:meth:`_structure`) is taken again, with its backend and compiled plan (a softened step
        goes from the hard layout to the soft one and back; ``LAYOUTS`` are kept)."""
        key = self._structure()
        self._plan = None  # (until this layout's is made: the Python step meanwhile)
        cached = self._layouts.pop(key, None)
        projections: dict[int, Projection]
        if cached is not None:
            a, backend, projections, plan, reason = cached
            if a is not self.assembly:
                a.adopt(self.assembly)
                if plan is not None:
                    plan.adopt()
        else:
            a = Assembly(
                self.robot,
                self.tasks,
                self.constraints,
                self.damping,
                self.chain,
                self._chain_columns,
                self.assembly,
                self.max_step,
                self.adaptive_damping,
            )
            backend = make_backend(self.solver_name, a.qp)
            projections = {}  # built at the first fast step
        a.progress_tag = self._progress_tags.setdefault(
            a.progress_key, float(len(self._progress_tags))
        )
        self.assembly = a
        self.qp = a.qp
        self.backend: Backend | None = backend
        self._limited = self.position_limits is not None and self.backend is not None
        self._projections: dict[int, Projection] = projections
        self._layout_key = Prioritised.revision * 1000003 + self._solver_revision
        if cached is None:  # (the plan reads the layout the controller has)
            plan = None
            if self.implementation == "python":
                reason = "implementation='python'"
            else:
                try:
                    plan, reason = compiled.plan(self, a)
                except (
                    TypeError,
                    ValueError,
                    AttributeError,
                ) as exc:  # a term's data it cannot read
                    if self.implementation == "compiled":
                        raise ValueError(f"implementation: 'compiled' cannot run this controller: "
                                         f"{type(exc).__name__}: {exc}") from exc  # fmt: skip
                    reason = (
                        f"the compiled step could not read its terms ({type(exc).__name__}: {exc})"
                    )
        self._plan = plan
        self.python_reason = reason
        self._layouts[key] = (a, backend, projections, plan, reason)
        while len(self._layouts) > LAYOUTS:
            del self._layouts[next(iter(self._layouts))]  # the least recently used

    def _structure(self) -> tuple[Any, ...]:
        """What a layout depends on besides the robot: each term (in order) with its priority,
        weight, rows yielded, damping and length, the controller's damping, trust region, solver
        and implementation, and the constant boxes' bounds (read from the terms)."""
        terms: list[tuple[Any, ...]] = []
        for t in self.tasks:
            yields = None if t.yields is None else tuple(np.arange(t.dim)[t.yields].tolist())
            terms.append((id(t), t.dim, t.priority, _weight_key(t.weight), t.yielded, yields,
                          t.secondary, t.lm_damping, t.sr_damping, getattr(t, "length", None)))  # fmt: skip
        for c in self.constraints:
            terms.append((id(c), c.kind, c.dim, c.priority, _weight_key(c.weight)))
        boxes = []
        chain = self.chain
        for c in self.constraints:
            if c.kind == "box" and c.constant:
                lower, upper = np.full(self.robot.nq, -np.inf), np.full(self.robot.nq, np.inf)
                c.bounds(chain, 1.0, lower, upper)
                boxes.append(lower.tobytes() + upper.tobytes())
        step = None if self.max_step is None else np.asarray(self.max_step).tobytes()
        return (tuple(terms), tuple(boxes), self.damping, step, self.solver_name,
                self.implementation, self.adaptive_damping)  # fmt: skip

    # -- the control step -------------------------------------------------------------------------
    def step(self, q: np.ndarray, dt: float | None = None) -> StepResult:
        """One control step from ``q``; returns a :class:`StepResult` whose ``q`` is the next configuration."""
        plan = self._plan
        if plan is not None:  # the usual step of a control loop, its checks too, in one call
            res = plan.fast(q, dt, Prioritised.revision, Prioritised.parameters)
            if res is not None:
                if type(res) is not int:
                    return res
                period = self.dt if dt is None else float(dt)
                return self._handed_back(plan, res, q, period, plan.core.last_t0)
        t0 = time.perf_counter()
        state = self._state
        if q is not state.last_q or q is None:  # a q this controller produced is known to be valid
            state.inside = False
            q = np.asarray(q, dtype=float)
            if q.shape != self._q.shape or not np.isfinite(q).all():
                self.robot.check_configuration(q)  # raises with the field named
        if dt is None:
            dt = state.period
        elif not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0.0):
            PERIOD.check(dt, "dt")  # raises, naming the field
        if state.layout_key != Prioritised.revision * 1000003 + state.solver_revision:
            self._layout()
        plan = self._plan
        if plan is not None:
            return self._compiled_step(plan, q, dt, t0)
        assembly = self.assembly
        assert assembly is not None
        chain = self._chain
        chain.update_unchecked(q)
        state.chain_q = None
        assembly.fill(chain, dt, state.inside)
        if assembly.closure is None:
            chain.closure_error_fast(assembly.closure_error)
        backend = self.backend
        if backend is None:
            qdot, sol = self._reference(dt)
            return self._finish(q, dt, t0, sol, qdot)
        self._progress[4] = 0.0
        self._adapt(assembly, dt)
        assembly.cost(self._progress[0])
        return self._finish(q, dt, t0, backend.solve(assembly.qp))

    @property
    def nu(self) -> float:
        """The soft tasks' adaptive damping factor ν ≥ 1 (see :meth:`_adapt`)."""
        return float(self._progress[0])

    def _adapt(self, assembly: Assembly, dt: float) -> None:
        """The soft tasks' adaptive damping ν: μ becomes ν μ (:meth:`Assembly.cost`).

        Why: the soft tasks' step is a damped Gauss-Newton step on their squared error. On a
        target out of reach the error stays large, and where the task Jacobian changes sign
        across a fold of the reach (the plane's lowest point, the point's closest one) the step
        jumps across the fold and back: q̇ at its bounds for ever (the chatter of issue 26). The
        singularity-robust damping μ_s = k w ‖e‖ stops it only where k exceeds half the fold's
        curvature (:mod:`qpctrl.tasks.base`), which varies along the reach; ν supplies the rest
        where a step is seen to have overshot, and goes back to 1 where steps stay well inside
        their linear model (a trust region's rule, Levenberg-Marquardt's ν, measured on the next
        step's own kinematics pass: no extra pass).

        Two tests, each once a step: (1) here, after the fill, the last step's q̇ against the new
        errors: its progress rate r = Σ eᵀW J q̇ (:meth:`Assembly.progress`) was r₀ > 0 where it
        started and is r₁ now; ρ = r₁/r₀ is 1 − αλ for a step of length α along a valley of
        curvature λ. ρ < 0 (the step went past the least error along its direction): ν ←
        ν (1 − ρ)/0.75, at most ×10; ρ > 1/2 (well inside): ν ← ν (1 − ρ)/0.75, at least ÷4,
        down to the floor; kept in between. (2) After the solve (:meth:`_progress_step`), the
        joints whose q̇ changed sign since the last step: their share s of |q̇ₖ| |q̇ₖ₋₁| raises ν
        by 1 + 2√s (an oscillation the progress rate cannot see: in the tasks' null space, or
        driven by hard rows, where r₀ ≤ 0). Each rise lifts the floor to ν; the floor fades back
        to 1 over :data:`~qpctrl.control.assembly.NU_MEMORY` seconds, so that ν does not fall
        straight back to where the last oscillation began. Steps too short to judge (errors at
        rounding, |r| dt below :data:`~qpctrl.control.assembly.PROGRESS_FLOOR` of ‖e‖²_W, q̇ dt
        below :data:`~qpctrl.control.assembly.REVERSAL_FLOOR` of the trust region) change nothing.
        Near a reachable target ‖e‖ → 0 and so does μ: ν changes nothing there."""
        state = self._progress
        if state[4] != 0.0 or state[3] != assembly.progress_tag or not len(assembly.progress_rows):
            return
        state[4] = 1.0
        r0 = state[1]
        if not (r0 > 0.0 and judged(assembly, r0, state[2], dt)):
            return  # the last step hardly moved the tasks, or made them worse: not a step to judge
        r1 = assembly.progress(self._progress_qdot)[0]
        rho = r1 / r0
        nu = state[0]
        if rho < 0.0:
            state[0] = min(NU_MAX, nu * min((1.0 - rho) / 0.75, 10.0))
            state[5] = max(state[5], state[0])
        elif rho > 0.5:
            state[0] = max(state[5], nu * max((1.0 - rho) / 0.75, 0.25))

    def _finish(
        self,
        q: np.ndarray,
        dt: float,
        t0: float,
        sol: Solution,
        qdot: np.ndarray | None = None,
        softened: tuple[str, ...] = (),
        hooks: bool = True,
        implementation: str = "python",
    ) -> StepResult:
        """The step after its first solve: the failure's handling, the closure's drift model (when
        ``hooks``), the clip of q̇ to its bounds, the projection of a fast step, the integration and
        the result. With ``qdot`` given (the reference law's, or a clipped solution whose hooks
        ran) it starts at the projection."""
        assembly = self.assembly
        assert assembly is not None
        chain = self._chain
        backend = self.backend
        if qdot is None:
            if not sol.found:  # name the conflict, or soften (on_conflict)
                sol, softened = self._handle_failure(sol, dt)
            x = sol.x
            assert x is not None
            if assembly.slack:
                x = x[: assembly.nq]
            again = False
            if hooks:
                for c in self._solved_hooks:  # the closure's drift model when q̇ jumped
                    again |= c.after_solve(chain, x, dt)
            if again:
                iterations = sol.iterations
                sol, softened = self._solve(dt, softened)
                sol.iterations += iterations
                assembly = self.assembly  # softening re-lays the QP out
                assert assembly is not None and sol.x is not None
                x = sol.x[: assembly.nq] if assembly.slack else sol.x
            elif softened:
                assembly = self.assembly
                assert assembly is not None
            qdot = np.maximum(x, assembly.lb)  # solver tolerance only: the bounds hold exactly
            np.minimum(qdot, assembly.ub, out=qdot)
        speed2 = qdot.dot(qdot)  # ‖q̇‖²: NaN or inf for a NaN or inf q̇ (np.errstate costs 2 µs)
        if not math.isfinite(speed2):  # a NaN or inf q̇ never leaves the controller
            raise SolverError(
                f"solver {self.solver_name} returned a q̇ that is not finite (NaN, inf or beyond "
                f"1e150 rad/s): {qdot}",
                self.solver_name,
                sol.status,
            )
        if backend is not None:
            for c in self._projected:
                if c.needs_projection(speed2, dt):  # check the constraint the step leaves, close it
                    projection = self._projections.get(id(c))
                    if projection is None:
                        projection = Projection(assembly, c, self.solver_name)
                        self._projections[id(c)] = projection
                    qdot, projected = projection.project(chain, assembly.qp, q, qdot, dt)
                    sol.iterations += projected
        q_next = qdot * dt
        q_next += q
        state = self._state
        if self._limited and state.inside:
            # q was inside and q̇ within k (limits − q)/dt: only rounding can cross a limit
            np.minimum(q_next, self._upper, out=q_next)
            np.maximum(q_next, self._lower, out=q_next)
            inside = True
        else:
            margins = np.minimum(q_next - self._lower, self._upper - q_next)
            if self._limited and margins.min() < 0.0:
                # q started outside: never step further outside, move back as the bounds allow
                np.clip(q_next, np.minimum(self._lower, q), np.maximum(self._upper, q), out=q_next)
                margins = np.minimum(q_next - self._lower, self._upper - q_next)
            inside = bool(margins.min() >= 0.0)
        for c in self._step_hooks:
            c.after_step(chain, qdot, dt, q_next)
        state.last_q = q_next
        state.inside = inside
        if len(assembly.progress_rows) and backend is not None:
            self._progress_step(assembly, qdot, dt)
        else:
            self._progress[3] = -1.0
        status = sol.status
        if softened:
            extra = f" ({sol.status})" if sol.status != "solved" else ""
            status = f"softened: {', '.join(softened)}{extra}"
        return self._result(assembly, q, q_next, qdot, dt, status, softened, sol.iterations,
                            sol.solve_time, implementation, t0)  # fmt: skip

    def _progress_step(self, assembly: Assembly, qdot: np.ndarray, dt: float) -> None:
        """After a step of a layout with damped soft tasks: the reversal test of :meth:`_adapt`
        (the joints whose q̇ changed sign raise ν by 1 + 2√s), the floor's fading, and this q̇,
        its progress rate and ‖e‖²_W kept for the next step to judge."""
        state = self._progress
        last = self._progress_qdot
        rate, energy = assembly.progress(qdot)
        if state[3] == assembly.progress_tag and energy > assembly.progress_energy_floor:
            n_new, n_old = float(qdot @ qdot), float(last @ last)
            if min(n_new, n_old) * (dt * dt) > self._reversal_floor:
                # the joints that reverse, their share s of |q̇ₖ| |q̇ₖ₋₁|
                reversing = -float(np.minimum(qdot * last, 0.0) @ self._ones)
                share = reversing / math.sqrt(n_new * n_old)
                if share > REVERSAL_SHARE:
                    state[0] = min(NU_MAX, state[0] * (1.0 + 2.0 * math.sqrt(share)))
                    state[5] = max(state[5], state[0])
        # the floor ν learnt from the last bad steps fades over NU_MEMORY seconds
        state[5] = max(1.0, state[5] * max(0.0, 1.0 - dt / NU_MEMORY))
        state[1] = rate
        state[2] = energy
        last[:] = qdot
        state[3] = assembly.progress_tag

    def _result(
        self,
        assembly: Assembly,
        q: np.ndarray,
        q_next: np.ndarray,
        qdot: np.ndarray,
        dt: float,
        status: str,
        softened: tuple[str, ...],
        iterations: int,
        solve_time: float,
        implementation: str,
        t0: float,
    ) -> StepResult:
        """The step's result (with its snapshot of the QP), kept as ``last``."""
        res = StepResult()
        res._record = assembly.record
        res.q = q_next
        res.qdot = qdot
        res.start = q
        res.dt = dt
        res.status = status
        res.softened = softened
        res.solver = self.solver_name
        res.iterations = iterations
        res.solve_time = solve_time
        res.implementation = implementation
        res._arena = assembly.qp.arena.copy()
        res.step_time = time.perf_counter() - t0
        self._state.last = res
        return res

    def _compiled_step(
        self, plan: compiled.Plan, q: np.ndarray, dt: float, t0: float
    ) -> StepResult:
        """The step by the compiled core (:mod:`qpctrl.control.compiled`); where it hands the step
        back (a failed solve, the closure's drift model, a fast step's projection) the Python step
        goes on from there on the same arrays."""
        if plan.parameters != Prioritised.parameters:  # a gain or a closure setting changed
            plan.refresh()
        assembly = self.assembly
        assert assembly is not None
        if dt != assembly.box_dt[0]:
            assembly.base_box(dt)
        res = plan.core.run(q, dt, self._state.inside, t0)
        if type(res) is not int:  # done: the result, and the bookkeeping of _finish
            return res
        return self._handed_back(plan, res, q, dt, t0)

    def _handed_back(
        self, plan: compiled.Plan, code: int, q: np.ndarray, dt: float, t0: float
    ) -> StepResult:
        """The Python step from where the compiled one stopped (``code``: see
        :meth:`_compiled_step`), on the same arrays."""
        core = plan.core
        closure = plan.closure
        qdot, q_next, continuing = core.last_qdot, core.last_q_next, core.last_continuing
        # handed back: the Python step goes on from where the compiled one stopped
        chain = self._chain
        chain.update_unchecked(q)
        self._chain_q = None
        closure._continuing = continuing
        closure._refined = False
        closure.change2 = core.change2
        if code == 2:  # q̇ jumped: the drift model for this q̇, and the second solve (compiled)
            closure.refine(chain, core.x[: self.robot.nq].copy(), dt)
            closure._refined = True
            code = core.resolve(q, dt, qdot, q_next)  # its iterations include the first solve's
            sol = self._compiled_solution(core)
            if code == 1:  # the conflict's diagnosis and softening: Python's
                return self._finish(q, dt, t0, sol, hooks=False)
            # 0 (no projection: max_corrections = 0), 3 or 4: on from the clipped q̇
            return self._finish(q, dt, t0, sol, qdot, implementation="compiled")
        sol = self._compiled_solution(core)
        if code == 1:  # the conflict's diagnosis and softening: Python's
            return self._finish(q, dt, t0, sol)
        return self._finish(q, dt, t0, sol, qdot, implementation="compiled")  # codes 3 and 4

    @staticmethod
    def _compiled_solution(core: object) -> Solution:
        flag = core.exitflag  # type: ignore[attr-defined]
        found = flag in (1, 2)
        status = "solved" if flag == 1 else _DAQP_STATUS.get(flag, f"daqp exit flag {flag}")
        x = core.x.copy() if found else None  # type: ignore[attr-defined]
        return Solution(x, found, status, core.iterations, core.solve_time)  # type: ignore[attr-defined]

    # -- the step state (self._state: see compiled.step_state) ----------------------------------
    @property
    def dt(self) -> float:
        """The control period (s): a step's dt when it is given none."""
        return float(self._state.period)

    @dt.setter
    def dt(self, value: float) -> None:
        self._state.period = float(PERIOD.check(value, "dt"))

    @property
    def last(self) -> StepResult | None:
        """The last step's result (None before the first)."""
        return self._state.last

    @last.setter
    def last(self, value: StepResult | None) -> None:
        self._state.last = value

    @property
    def _last_q(self) -> np.ndarray | None:
        # the q the last step produced (None: none, or the caller's)
        return self._state.last_q

    @_last_q.setter
    def _last_q(self, value: np.ndarray | None) -> None:
        self._state.last_q = value

    @property
    def _inside(self) -> bool:
        # the last q produced was inside its position limits: the bounds cannot cross
        return bool(self._state.inside)

    @_inside.setter
    def _inside(self, value: bool) -> None:
        self._state.inside = bool(value)

    @property
    def _chain_q(self) -> np.ndarray | None:
        # the q the Python chain has yet to be updated to (None: up to date)
        return self._state.chain_q

    @_chain_q.setter
    def _chain_q(self, value: np.ndarray | None) -> None:
        self._state.chain_q = value

    @property
    def _layout_key(self) -> int | None:
        # the key of the layout the controller has (None: a new one is due)
        key = int(self._state.layout_key)
        return None if key < 0 else key

    @_layout_key.setter
    def _layout_key(self, value: int | None) -> None:
        self._state.layout_key = -1 if value is None else int(value)

    @property
    def _solver_revision(self) -> int:
        # bumped by each change of solver (part of the layout's key)
        return int(self._state.solver_revision)

    @_solver_revision.setter
    def _solver_revision(self, value: int) -> None:
        self._state.solver_revision = int(value)

    @property
    def chain(self) -> ClosedChain:
        """The closed chain's kinematics, at the configuration the last step started from."""
        if self._chain_q is not None:  # the compiled step ran: bring the Python chain up to date
            self._chain.update_unchecked(self._chain_q)
            self._chain_q = None
        return self._chain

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
        """000 eq. (33)-(34): the tasks' rows and the equality constraints' rows (the loop closure),
        Z the secondary tasks' v*; the joint limits ignored, as in the paper; guarded (damped where
        ill-conditioned, the task part scaled onto the velocity bounds: see
        :mod:`qpctrl.control.reference`), each guard and an opening loop named in the status."""
        start = time.perf_counter()
        assembly = self.assembly
        assert assembly is not None
        n = assembly.nq
        rows, rhs, con_rows, con_rhs = [], [], [], []
        Z = np.zeros(n)
        guard = False
        for term, J, v in assembly.hard + assembly.soft:
            if isinstance(term, Constraint):
                con_rows.append(J)
                con_rhs.append(v)
            elif term.secondary:
                Z += v
                guard |= bool(getattr(term, "guard", False))  # (the joint-limit criterion's)
            else:
                rows.append(J)
                rhs.append(v)

        # the velocity bounds, within the trust region (|q̇| dt ≤ δ holds for every solver)
        vmax = np.minimum(self.robot.velocity_limit, self.max_step / dt)

        def law() -> ReferenceStep:
            return guarded_law(
                np.vstack(rows) if rows else np.zeros((0, n)),
                np.concatenate(rhs) if rhs else np.zeros(0),
                np.vstack(con_rows) if con_rows else np.zeros((0, n)),
                np.concatenate(con_rhs) if con_rhs else np.zeros(0),
                Z,
                vmax,
                limits=(self.chain.q, self._lower, self._upper, dt) if guard and Z.any() else None,
            )

        step = law()
        again = False
        for c in self._solved_hooks:  # the same closure correction as the QP's (it rewrites the
            again |= c.after_solve(self.chain, step.qdot, dt)  # rows' right-hand side)
        if again:
            step = law()
        qdot, notes = step.qdot, []
        if step.damping > 0.0:
            notes.append(f"damped: σ_min {step.sigma_min:.2e} < {SIGMA_FLOOR:g}")
        if step.scale < 1.0:
            notes.append(f"scaled ×{step.scale:.3g} onto the velocity bounds (closure included)")
        elif step.task_scale < 1.0:
            notes.append(f"task scaled ×{step.task_scale:.3g} onto the velocity bounds")
        if self.closure is not None and self._J_probe is not None and np.isfinite(qdot).all():
            now = float(np.linalg.norm(assembly.closure_error[:3]))
            after = np.zeros(6)
            self.chain.closure_at(self.chain.q + qdot * dt, after, self._J_probe)
            gap = float(np.linalg.norm(after[:3]))
            if gap > max(REFERENCE_OPENS, 2.0 * now):
                notes.append(f"opens the loop: {gap:.2e} m at the step's end")
        q_next = self.chain.q + qdot * dt
        margins = np.minimum(q_next - self._lower, self._upper - q_next)
        worst = int(np.argmin(margins))
        if margins[worst] < 0.0:  # the paper's law ignores the limits: say so, never "solved"
            notes.append(
                f"beyond the joint limits: {self._names[worst]} by {-margins[worst]:.3g} rad"
            )
        status = "; ".join(notes) or "solved"
        return qdot, Solution(qdot, True, status, 0, time.perf_counter() - start)

    def _solve(self, dt: float, softened: tuple[str, ...]) -> tuple[Solution, tuple[str, ...]]:
        """Solve the current QP; on failure, name the conflict or soften (``on_conflict``)."""
        assert self.backend is not None and self.assembly is not None
        sol = self.backend.solve(self.assembly.qp)
        if sol.found:
            return sol, softened
        return self._handle_failure(sol, dt)

    def _handle_failure(self, sol: Solution, dt: float) -> tuple[Solution, tuple[str, ...]]:
        """A failed solve: name the hard tasks and bounds in conflict, or report the backend's failure."""
        assembly = self.assembly
        assert assembly is not None
        x, holds = diagnose(assembly)
        if x is None:
            raise SolverError(
                f"solver {self.solver_name} failed ({sol.status}) and so did the diagnosis",
                self.solver_name,
                sol.status,
            )
        found, hard_tasks = conflicts(assembly, x, holds, dt, self._names)
        if not found:
            raise SolverError(
                f"solver {self.solver_name} failed on a feasible QP: {sol.status}",
                self.solver_name,
                sol.status,
            )
        if self.on_conflict == "soften" and not holds:
            return self._closest_closure(sol, found, dt)
        if self.on_conflict == "raise" or not hard_tasks or not holds:
            what = "hard tasks conflict" if hard_tasks else "the loop closure conflicts"
            raise InfeasibleError(
                f"{what} with the limits at this step ({sol.status}): {', '.join(found)}", found
            )
        saved = [(t, t.priority, t.weight) for t in hard_tasks]
        try:
            if any(t.yields is not None for t in hard_tasks):
                # first only the rows the tasks yield (a pose's rotation), the others kept hard
                for t in hard_tasks:
                    t.yielded = t.yields is not None
                    t.configure(priority=None if t.yielded else "soft", weight=self.soften_weight)
                self._layout()
                res = self._resolve_soft(dt, final=False)
                if res.found:
                    names = [f"{t.name} ({t.yields_label})" if t.yielded else t.name
                             for t in hard_tasks]  # fmt: skip
                    return res, tuple(names)
                for t in hard_tasks:
                    t.yielded = False
            for t in hard_tasks:
                t.configure(priority="soft", weight=self.soften_weight)
            self._layout()
            res = self._resolve_soft(dt)
        finally:
            for t, priority, weight in saved:
                t.yielded = False
                t.configure(priority=priority, weight=weight)
        return res, tuple(t.name for t in hard_tasks)

    def _closest_closure(
        self, sol: Solution, found: list[str], dt: float
    ) -> tuple[Solution, tuple[str, ...]]:
        """``on_conflict="soften"`` and the closure itself conflicts with the bounds: the bounded
        q̇ that keeps it best (:func:`~qpctrl.control.conflicts.closest_closure`); the status gives
        the closure error the step leaves (m / rad, at its end) and the rows' residual."""
        assembly = self.assembly
        assert assembly is not None
        x = closest_closure(assembly)
        if x is None:
            raise InfeasibleError(
                f"the loop closure conflicts with the limits at this step ({sol.status}) and no "
                f"bounded least-squares closure was found: {', '.join(found)}",
                found,
            )
        n_con = sum(c.dim for c in assembly.equalities)
        qp = assembly.qp
        residual = float(np.abs(qp.A[:n_con] @ x[: assembly.nq] - qp.b[:n_con]).max(initial=0.0))
        names = tuple(c.name for c in assembly.equalities) + tuple(
            t.name for t, *_ in assembly.hard if isinstance(t, Task)
        )
        left = ""
        if self.closure is not None and self._J_probe is not None:
            after = np.zeros(6)
            self.chain.closure_at(self.chain.q + x[: assembly.nq] * dt, after, self._J_probe)
            left = (f"leaves {np.linalg.norm(after[:3]):.3g} m / {np.linalg.norm(after[3:]):.3g} "
                    "rad at the step's end, ")  # fmt: skip
        units = ", ".join(c.unit for c in assembly.equalities)
        status = f"closest closure within the bounds: {left}residual {residual:.3g} ({units})"
        return Solution(x, True, status, sol.iterations, sol.solve_time), names

    def _resolve_soft(self, dt: float, final: bool = True) -> Solution:
        """Refill and solve with the current layout (after softening); a failure raises when
        ``final``, else it is returned."""
        assembly = self.assembly
        assert assembly is not None and self.backend is not None
        assembly.fill(self.chain, dt, self._inside)
        self._adapt(assembly, dt)
        assembly.cost(self._progress[0])
        sol = self.backend.solve(assembly.qp)
        if not sol.found and final:
            raise SolverError(
                f"solver {self.solver_name} failed after softening: {sol.status}",
                self.solver_name,
                sol.status,
            )
        return sol

    # -- what the solver did ----------------------------------------------------------------------
    def dump_status(self, file: TextIO | None = None) -> str:
        """What the last step did, as PlaCo's ``dump_status``: the solver and its status, each task
        and constraint with its priority, weight, error (in the error's unit) and residual, the
        bounds active by joint name. Printed to ``file`` (default: standard output, ``None``
        prints); returns the text."""
        text = format_status(self)
        if file is None:
            print(text)
        else:
            file.write(text + "\n")
        return text


def _max_step(value: float | np.ndarray, robot: Robot) -> np.ndarray:
    """The trust region δ (one number, or one per joint) as one per joint, checked."""
    if np.ndim(value) == 0:
        return np.full(robot.nq, MAX_STEP_RANGE.check(value, "max_step"))
    try:
        step = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        step = np.zeros(0)
    if step.shape != (robot.nq,) or not all(map(MAX_STEP_RANGE.contains, step)):
        raise ValueError(
            f"max_step: expected {MAX_STEP_RANGE.describe()}, or {robot.nq} of them (one per "
            f"joint of {robot.name}), got {shorten(value)}"
        )
    return step.copy()


def _flag(value: object, field: str) -> bool:
    """A true-or-false setting, checked (ValueError naming ``field``)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{field}: expected true or false, got {shorten(value)}")
    return bool(value)


def _weight_key(weight: float | np.ndarray) -> Any:
    return weight.tobytes() if isinstance(weight, np.ndarray) else float(weight)


def _overrides(c: Constraint, hook: str) -> bool:
    return getattr(type(c), hook) is not getattr(Constraint, hook)


def _weight(term: Task | Constraint) -> str:
    w = np.asarray(term.weight, dtype=float)
    return f"{float(w):g}" if w.ndim == 0 else "[" + " ".join(f"{x:g}" for x in w) + "]"


def _error(term: Task | Constraint) -> str:
    e = term.error if isinstance(term, Constraint) else term._error
    parts = []
    for label, sl, unit in term.error_parts():
        value = math.sqrt(float(e[sl] @ e[sl]))
        parts.append(f"{label + ' ' if label else ''}{value:.3g}{' ' + unit if unit else ''}")
    return ", ".join(parts) or "-"


def format_status(controller: Controller) -> str:
    """The text of :meth:`Controller.dump_status`."""
    c, res, robot = controller, controller.last, controller.robot
    out = io.StringIO()
    w = out.write
    lo, hi = float(c.max_step.min()), float(c.max_step.max())
    trust = f"{hi:g}" if lo == hi else f"{lo:g}-{hi:g}"
    w(f"qpctrl controller on {robot.name!r} ({robot.nq} joints), solver {c.solver_name}, "
      f"dt {c.dt:g} s, damping {c.damping:g}, trust region {trust} rad a step\n")  # fmt: skip
    if res is None:
        w("no step yet\n")
    else:
        where = "" if res.implementation == "compiled" else f" ({c.python_reason})"
        w(f"last step: {res.status}, {res.iterations} iterations, {res.implementation} step"
          f"{where}; step {res.step_time * 1e6:.1f} µs "
          f"(solver's own solve {res.solve_time * 1e6:.1f} µs); closure "
          f"{res.closure_position_error:.2e} m / {res.closure_rotation_error:.2e} rad; smallest "
          f"limit margin {res.limit_margin:.4f} rad ({res.limit_joint})\n")  # fmt: skip
    rows = [("term", "kind", "priority", "weight", "error", "residual")]
    chain = c.chain
    qdot = res.qdot if res is not None else None
    if res is not None and not np.array_equal(chain.q, res.start):  # the chain was moved since
        chain = ClosedChain(c.robot)
        chain.update(res.start)
    for t in c.tasks:
        kind = "task (secondary)" if t.secondary else "task"
        rows.append((t.name, kind, t.priority, _weight(t), _error(t), "-"))
    for k in c.constraints:
        residual = "-"
        if qdot is not None:
            try:
                residual = f"{k.residual(chain, qdot, c.dt):.3g} {k.unit}".rstrip()
            except NotImplementedError:
                residual = "-"
        weight = "-" if k.hard else _weight(k)
        rows.append((k.name, k.kind, k.priority, weight, _error(k), residual))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        w("  " + "  ".join(v.ljust(widths[i]) for i, v in enumerate(r)).rstrip() + "\n")
    if res is not None:
        active = _active_bounds(c, res)
        w("active bounds: " + (", ".join(active) if active else "none") + "\n")
        if c.adaptive_damping:
            w(f"adaptive damping: the soft tasks' μ ×{c.nu:.3g} (its floor ×{c._progress[5]:.3g}, "
              f"fading over {NU_MEMORY:g} s)\n")  # fmt: skip
        if res.softened:
            w(f"softened for this step: {', '.join(res.softened)}\n")
    return out.getvalue().rstrip("\n")


def _active_bounds(c: Controller, res: StepResult) -> list[str]:
    """ "<joint> <lower|upper> (<position limit|velocity bound>)" for each active bound."""
    if c.backend is None:
        return []
    n = c.robot.nq
    lb, ub = res._view("lower")[:n], res._view("upper")[:n]
    vmax = c.robot.velocity_limit
    trust = c.max_step / res.dt  # the trust region's bound at this step
    out = []
    for i, name in enumerate(c.robot.joint_names):
        for side, bound in (("lower", lb[i]), ("upper", ub[i])):
            at = (
                res.qdot[i] <= bound + ACTIVE_TOL
                if side == "lower"
                else res.qdot[i] >= bound - ACTIVE_TOL
            )
            if at:
                if abs(abs(bound) - vmax[i]) <= 1e-12:
                    why = "velocity bound"
                elif abs(abs(bound) - trust[i]) <= 1e-9 * trust[i]:
                    why = "trust region"
                else:
                    why = "position limit"
                out.append(f"{name} {side} ({why}, {bound:+.4g} rad/s)")
    for name in res.active:
        if not name.endswith((" lower", " upper")):
            out.append(f"{name} (row constraint)")
    return out
