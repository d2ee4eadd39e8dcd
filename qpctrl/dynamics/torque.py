"""A torque-level QP for the closed chain (beyond 000, in the way TSID does it).

Unknowns x = [q̈; τ; λ] (all joints' accelerations, all joints' torques, the loop's constraint
forces). Per step, at (q, q̇):

    min  Σ_soft w_k ‖J_k q̈ − a*_k‖²_W + Σ_soft rows w_j s_j² + w_d ‖q̈ + K q̇‖²_(no task)
         + ε (‖q̈‖² + ‖τ‖² + ‖λ‖²)
    s.t. M q̈ + h = τ + J_cᵀ λ                                  (the equations of motion of the cut tree)
         J_c q̈ = −J̇_c q̇ − K_p e_c − K_d J_c q̇                    (the closure at acceleration level)
         τ_i = 0 on the joints that are not actuated, |τ_i| ≤ τ_max,i on those that are
         J_k q̈ = a*_k                                            (the hard tasks)
         C_j q̈ (+ s_j) ≥ −k_p h_j − k_d C_j q̇ − Ċ_j q̇             (the constraints' barriers)
         q̈ within the joint velocity bounds and the position limits one step ahead

(‖·‖²_W: weighted by the rows' weights; ‖·‖²_(no task): the joints' damping acts on the motions
no task controls only, a lower priority than every task.)

**The stack** is laid out by the kinematic QP's own rule (:mod:`qpctrl.priority`, the
:class:`~qpctrl.control.assembly.Assembly`'s): each task and constraint is hard or soft with its
weight, one number or one per row as the term holds it (:meth:`Prioritised.row_weights
<qpctrl.priority.Prioritised.row_weights>`), and a change of either (``configure``) lays the QP
out again at the next step. The kinematic QP also scales an object pose's rotation rows by L²
(:meth:`ObjectPoseTask.row_weights <qpctrl.tasks.ObjectPoseTask.row_weights>`, its unit); the
torque QP keeps the weight as given, as it did before the stack: measured on the shipped dynamic
scenarios, L² there changes the transients where an effort limit binds (by up to 0.89 rad in
``torque_limits``, 0.015 rad in ``dynamic_pid_step``) and leaves ``torque_limits`` two steps past
a joint's velocity bound (by 4.3e-4 rad/s), where the weight as given keeps every bound. A pose
task that wants L² at acceleration level gives its weight per row.

A *hard task* is the equality J q̈ = a* (eliminated with the equations of motion: its rows hold to
rounding; hard tasks that ask more than the chain gives, or than the effort limits give, raise an
InfeasibleError naming them, or with ``on_conflict="soften"`` join the cost for the step, each with
its weight, the status saying "softened: ..."), a *soft* one the cost w ‖J q̈ − a*‖²; a
constraint's row is its *barrier* at acceleration level, hard or, soft, with a slack s_j and the
cost w_j s_j² (PlaCo's, as the kinematic QP's). The joint limits, the velocity bounds and the
effort limits are always hard.

A task at acceleration level (every task kind has this form but the joint-limit criterion, whose
error is a gradient: :attr:`qpctrl.terms.TermKind.acceleration`): its own rows J and error e
(:meth:`~qpctrl.tasks.Task.fill`) through the task-space PID of 000 Fig. 10,

    a*_k = K_p e_k + K_d (ė*_k − J_k q̇) + K_i ∫ e_k dt − J̇_k q̇

with ė*_k its target's velocity where it has one, J̇_k q̇ by a forward difference of J_k along q̇
(:data:`FD_STEP`) and the gains :class:`TaskGains` (the kinematic ``gain``, a fraction of the error
per step, has no part here). A damping task (e = 0) is the cost w ‖q̈ + K_d q̇‖².

A constraint at acceleration level is a second-order (exponential) control barrier on the function
h(q) ≥ 0 it keeps, with C = ∂h/∂q (its ``barrier(chain, C, h)``: a link half-space's
h = n·p − d − margin, C = nᵀ J_p):

    C q̈ + Ċ q̇ ≥ −k_p h − k_d C q̇,       i.e.  ḧ + k_d ḣ + k_p h ≥ 0

(``barrier_kp``, ``barrier_kd``; Ċ q̇ by the same forward difference). With k_d ≥ 2√k_p the
polynomial s² + k_d s + k_p has real roots −α₁, −α₂ < 0: ḣ + α₁ h ≥ 0 is kept, hence h ≥ 0, from
any start where it holds (from rest: wherever h ≥ 0), up to the step's sampling (the torque held
over dt).

With no bound active the solution is the computed-torque law (the closed-loop inverse model of
eq. 21-24 applied to the tasks' q̈); where that law would exceed an effort limit the QP keeps |τ|
within it and the task error left is reported. An option for targets at the edge of the reach
(``settle_damping``, ``anti_windup``; off by default, the papers' runs unchanged): a damping
w_s ‖q̈ + K q̇‖² on every joint, and the PID's integral taken back by what the QP could not give
while a motor is at its effort limit (anti-windup by back-calculation). The equalities are
eliminated (x = x₀ + Z y over their null space, a QR; then the hard tasks' over Z's, a second QR)
and the QP is solved in y alone: as many unknowns as the actuators' freedom left, well scaled.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import InitVar, dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.linalg import solve_triangular

from qpctrl import terms
from qpctrl.checks import Choice, Range, check_vector
from qpctrl.constraints import Constraint, LoopClosure
from qpctrl.control.qp import QP
from qpctrl.control.solvers import (
    Backend,
    Solution,
    available_solvers,
    check_solver,
    make_backend,
)
from qpctrl.errors import InfeasibleError, SolverError
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot
from qpctrl.priority import Prioritised
from qpctrl.tasks import Task

from .closed_loop import ClosedLoopDynamics
from .ordering import depth_first

GAIN = Range(0.0, 1e6, unit="1/s²")
REGULARISATION = Range(0.0, 1.0)
FD_STEP = 1e-7  #: s: the forward difference of the tasks' Jacobians along q̇
FALLBACKS = ("daqp-direct", "proxqp", "clarabel")  #: tried in turn when a step's backend fails
RANK_RTOL = 1e-10  #: E's rank: its singular values above this times the largest
ANTI_WINDUP = Range(0.0, 1e3, unit="1/s")
ON_CONFLICT = Choice(("raise", "soften"))
#: the settling option's damping weight (on ‖q̈ + K q̇‖², every joint; the tasks' rows weigh 1)
#: and its back-calculation gain (1/s): measured on the UI's 16 mm steps of dynamic_pid_step
#: (docs/ui.md "Dynamic mode"); 1e-5 left the upward step reversing at 2 rad/s on an effort limit
SETTLE_DAMPING = 1e-4
SETTLE_ANTI_WINDUP = 10.0
#: the barriers' default gains (1/s², 1/s): a double root at −20 1/s, the tasks' PD of the shipped
#: scenarios (ḣ ≥ −20 h at the edge: a point 1 cm from its plane approaches it at 0.2 m/s at most)
BARRIER_KP = 400.0
BARRIER_KD = 40.0
#: a hard task's equalities that the closed chain cannot all meet: their least-squares residual
#: above this times max(1, ‖a*‖) (1/s² units of each task) is a conflict
HARD_TOL = 1e-9


@dataclass
class TaskGains:
    """A task's gains at acceleration level: K_p (1/s²), K_d (1/s), K_i (1/s³).

    Only the gains: a task's priority and weight are its own (:mod:`qpctrl.priority`, set with
    ``task.configure(priority=..., weight=...)``), as in the kinematic QP. ``weight`` was the
    torque QP's own weight of a task; it is refused, saying so, rather than silently ignored."""

    kp: float = 100.0
    kd: float = 20.0
    ki: float = 0.0
    weight: InitVar[float | None] = None

    def __post_init__(self, weight: float | None) -> None:
        if weight is not None:
            raise ValueError(
                f"TaskGains.weight: got {weight!r}, but the torque QP takes a task's weight from "
                "the task itself (as the kinematic QP does); set it there: "
                'task.configure(weight=...) (and its priority: priority="hard" or "soft")'
            )


@dataclass
class TorqueStep:
    """One torque-QP step: q̈, τ (all joints), λ, the status, and what was left of the tasks."""

    qdd: np.ndarray
    tau: np.ndarray
    lam: np.ndarray
    status: str
    saturated: list[str] = field(default_factory=list)  #: joints at their effort limit
    task_residual: float = 0.0  #: ‖J q̈ − a*‖ over the tasks (1/s² units of each task)
    solve_time: float = 0.0  #: s, the backend's own solve
    iterations: int = 0  #: the backend's (0 where it does not report them)


class TorqueQP:
    """See the module docstring. ``tasks`` and ``constraints`` are the kinematic QP's own terms
    (:mod:`qpctrl.tasks`, :mod:`qpctrl.constraints`), each hard or soft with its weight;
    ``gains`` one :class:`TaskGains` per task (default K_p 100, K_d 20); ``barrier_kp`` and
    ``barrier_kd`` the constraints' barrier. ``model`` is the pinocchio model of the dynamics
    (default the robot's; in the robot's joint order, or numbered depth first with ``tree`` as
    :class:`qpctrl.dynamics.ClosedLoopDynamics` builds it with the held object attached: see
    :meth:`from_dynamics`); ``actuated`` the joints driven (indices into q); ``effort`` their
    limits (default the model's).

    A term without an acceleration-level form is refused, naming it and the kinds that have one
    (the joint-limit criterion, the singularity barrier), as are the loop closure, the joint
    limits and the velocity bounds, which the torque QP holds itself."""

    def __init__(
        self,
        robot: Robot,
        tasks: Sequence[Task],
        actuated: Sequence[int],
        model: pin.Model | None = None,
        gains: Sequence[TaskGains] | None = None,
        tree: np.ndarray | None = None,
        dt: float = 1e-3,
        closure_kp: float = 400.0,
        closure_kd: float = 40.0,
        effort: np.ndarray | None = None,
        joint_limits: bool = True,
        velocity_limits: bool = True,
        solver: str = "daqp-direct",
        regularisation: float = 1e-12,
        damping_weight: float = 1e-5,
        damping_gain: float = 10.0,
        settle_damping: float = 0.0,
        anti_windup: float = 0.0,
        constraints: Sequence[Constraint] = (),
        barrier_kp: float = BARRIER_KP,
        barrier_kd: float = BARRIER_KD,
        on_conflict: str = "raise",
    ) -> None:
        self.robot = robot
        # pinocchio's CRBA needs the joints numbered depth first (:mod:`.ordering`): the dynamics
        # runs on such a copy, ``tree`` mapping its coordinates to the robot's (q_tree = q[tree])
        if tree is None:
            self.model, self.tree = depth_first(robot.model if model is None else model)
        else:
            self.model, self.tree = model if model is not None else robot.model, np.asarray(tree)
        self.data = self.model.createData()
        self.tasks = list(tasks)
        self.constraints = list(constraints)
        _check_terms(self.tasks, self.constraints)
        n = robot.nq
        idx = np.asarray(list(actuated), dtype=int)
        if idx.ndim != 1 or len(idx) == 0 or idx.min() < 0 or idx.max() >= n:
            raise ValueError(
                f"actuated: expected joint indices in 0..{n - 1}, got {list(actuated)}"
            )
        self.actuated = np.unique(idx)
        self.gains = list(gains) if gains is not None else [TaskGains() for _ in self.tasks]
        if len(self.gains) != len(self.tasks):
            raise ValueError(
                f"gains: expected one TaskGains per task ({len(self.tasks)}), got {len(self.gains)}"
            )
        for k, g in enumerate(self.gains):
            for name in ("kp", "kd", "ki"):
                GAIN.check(getattr(g, name), f"gains[{k}].{name}")
        self.dt = Range(0.0, 1.0, low_open=True, unit="s").check(dt, "dt")
        self.closure_kp = GAIN.check(closure_kp, "closure_kp")
        self.closure_kd = GAIN.check(closure_kd, "closure_kd")
        self.barrier_kp = GAIN.check(barrier_kp, "barrier_kp")
        self.barrier_kd = GAIN.check(barrier_kd, "barrier_kd")
        if self.barrier_kd * self.barrier_kd < 4.0 * self.barrier_kp:
            raise ValueError(
                f"barrier_kd: {barrier_kd!r} 1/s with barrier_kp {barrier_kp!r} 1/s² leaves the "
                "barrier underdamped (ḧ + k_d ḣ + k_p h ≥ 0 then lets h oscillate through 0: a "
                f"point at rest can cross its plane); expected barrier_kd ≥ 2√barrier_kp = "
                f"{2.0 * math.sqrt(self.barrier_kp):.6g} 1/s"
            )
        limit = np.asarray(robot.effort_limit if effort is None else effort, dtype=float)
        self.effort = check_vector(limit, (n,), "effort")
        if np.any(self.effort[self.actuated] <= 0.0):
            bad = [robot.joint_names[i] for i in self.actuated if self.effort[i] <= 0.0]
            raise ValueError(f"effort: the actuated joints {bad} have no effort limit (> 0 N·m)")
        self.joint_limits = bool(joint_limits)
        self.velocity_limits = bool(velocity_limits)
        #: "raise" (an InfeasibleError) or "soften" (the hard tasks in the cost for the step)
        #: where hard tasks conflict, with each other or with the limits
        self.on_conflict = ON_CONFLICT.check(on_conflict, "on_conflict")
        self.solver = check_solver(solver, "solver")
        if self.solver == "reference":
            raise ValueError(
                "solver: 'reference' is the kinematic pseudoinverse law; the torque QP takes a QP "
                f"backend ({', '.join(available_solvers(reference=False))}); the computed-torque "
                "law is ComputedTorque"
            )
        # the first that solves a step: the one asked for, then the fallbacks (an active-set, an
        # ADMM-like and an interior-point backend rarely all fail on one step)
        self._names = [self.solver] + [
            s for s in FALLBACKS if s != self.solver and s in available_solvers()
        ]
        self._backends: dict[tuple[int, int, int], list[Backend]] = {}
        self.regularisation = REGULARISATION.check(regularisation, "regularisation")
        self.damping_weight = REGULARISATION.check(damping_weight, "damping_weight")
        self.damping_gain = GAIN.check(damping_gain, "damping_gain")
        #: the settling damping's weight on every joint (0: off; see :data:`SETTLE_DAMPING`)
        self.settle_damping = REGULARISATION.check(settle_damping, "settle_damping")
        #: 1/s: the integral's back-calculation gain at an effort limit (0: off)
        self.anti_windup = ANTI_WINDUP.check(anti_windup, "anti_windup")
        self.chain = ClosedChain(robot)
        self._probe = ClosedChain(robot)
        self._joint_names = robot.joint_names
        self._eye = np.eye(n)
        self._M = np.zeros((n, n))
        self._tree_block = np.ix_(self.tree, self.tree)
        self._lower = np.tril_indices(n, -1)
        self._rest = np.arange(n, 2 * n + len(robot.loop_rows))
        m = len(robot.loop_rows)
        self.m = m
        # x = [q̈; τ; λ] and its equalities E x = e (the equations of motion, the closure, τ = 0 on
        # the passive joints), eliminated each step: x = x₀ + Z y over E's null space (an SVD),
        # the QP in y alone (the actuators' freedom: as many unknowns as the mobility for an
        # exactly actuated scheme), its rows the bounded entries of x. Both the metres-and-radians
        # closure rows and the 1e-3 kg·m² mass matrix leave the reduced QP: it is well scaled.
        N = 2 * n + m
        passive = np.setdiff1d(np.arange(n), self.actuated)
        self._driven = np.zeros(n, dtype=bool)
        self._driven[self.actuated] = True
        self._H, self._f = np.zeros((N, N)), np.zeros(N)
        self._E = np.zeros((n + m + len(passive), N))
        self._e = np.zeros(n + m + len(passive))
        self._E[:n, n : 2 * n] = -np.eye(n)
        self._E[n + m + np.arange(len(passive)), n + passive] = 1.0
        #: the entries of x with bounds: every q̈, the actuated τ
        self._bounded = np.concatenate((np.arange(n), n + self.actuated))
        self._qps: dict[tuple[int, int, int], QP] = {}
        self.equality_residual = 0.0  #: ‖E x − e‖ of the last step (a singular scheme: > 0)
        self.integral = [np.zeros(t.dim) for t in self.tasks]
        self._J = [np.zeros((t.dim, n)) for t in self.tasks]
        self._v = [np.zeros(t.dim) for t in self.tasks]
        # each constraint's barrier: C = ∂h/∂q and h at q, and at q + ε q̇ (for Ċ q̇), and its
        # row's lower bound −k_p h − k_d C q̇ − Ċ q̇
        self._C = [np.zeros((c.dim, n)) for c in self.constraints]
        self._h = [np.zeros(c.dim) for c in self.constraints]
        self._C_probe = [np.zeros((c.dim, n)) for c in self.constraints]
        self._h_probe = [np.zeros(c.dim) for c in self.constraints]
        self._low = [np.zeros(c.dim) for c in self.constraints]
        #: the layout's Prioritised.revision (-1: none yet; see :meth:`_layout`)
        self._revision = -1
        self._hard: list[int] = []
        self._soft: list[tuple[int, float | np.ndarray]] = []
        self._slack_w = np.zeros(0)
        self._slack_H = np.zeros((0, 0))
        self._slack = np.zeros((0, 0))
        self._barrier_rows = 0
        self._slack_of: list[int] = []

    @classmethod
    def from_dynamics(
        cls, dynamics: ClosedLoopDynamics, tasks: Sequence[Task], **options: Any
    ) -> TorqueQP:
        """The QP on a :class:`~qpctrl.dynamics.ClosedLoopDynamics`' model (the held object's
        inertia attached) and its actuation scheme."""
        return cls(dynamics.robot, tasks, list(dynamics.actuated), model=dynamics.model,
                   tree=dynamics.tree, **options)  # fmt: skip

    def reset(self) -> None:
        """Forget the integral terms."""
        for s in self.integral:
            s[:] = 0.0

    def task_rows(self, q: np.ndarray, qd: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """(J_k, a*_k) per task at (q, q̇) (the kinematics updated at q here; the integral terms
        advance by one step: call it once per control step)."""
        robot = self.robot
        return self._task_rows(robot.check_configuration(q), robot.check_configuration(qd, "qd"))

    def _task_rows(self, q: np.ndarray, qd: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """:meth:`task_rows` for checked arrays."""
        self.chain.update_unchecked(q)
        speed = float(np.linalg.norm(qd))
        drift: list[np.ndarray] = []
        if speed > 0.0:  # J̇ q̇ ≈ (J(q + ε q̇) − J(q)) q̇ / ε, the tasks filled at q + ε q̇ first
            eps = FD_STEP
            self._probe.update_unchecked(q + eps * qd)
            for t, J, v in zip(self.tasks, self._J, self._v, strict=True):
                t.fill(self._probe, self.dt, J, v)
                drift.append(J @ qd)
        rows = []
        for k, (t, g, J, v) in enumerate(
            zip(self.tasks, self.gains, self._J, self._v, strict=True)
        ):
            t.fill(self.chain, self.dt, J, v)
            e = np.array(t.error)
            Jqd = J @ qd
            jdot_qd = (drift[k] - Jqd) / FD_STEP if drift else np.zeros(t.dim)
            ref = np.asarray(getattr(t, "target_velocity", np.zeros(t.dim)), dtype=float)
            ref = ref if ref.shape == (t.dim,) else np.zeros(t.dim)
            self.integral[k] += e * self.dt
            a = g.kp * e + g.kd * (ref - Jqd) + g.ki * self.integral[k] - jdot_qd
            rows.append((J.copy(), a))
        return rows

    def _reduced_qp(self, k: int) -> tuple[QP, list[Backend]]:
        """The reduced QP with k unknowns y (k: the null-space dimension of E and of the hard
        tasks' rows, fixed but at a singular scheme) and the soft barriers' slacks after them; its
        rows the bounded entries of x, then the barriers. Allocated once per shape, with its
        backends."""
        shape = (k, len(self._slack_w), self._barrier_rows)
        qp = self._qps.get(shape)
        if qp is None:
            qp = self._qps[shape] = QP(k + shape[1], 0, len(self._bounded) + shape[2])
            qp.lb[:], qp.ub[:] = -np.inf, np.inf  # y is free: the bounds are x's, rows of C
            backends = [make_backend(name, qp) for name in self._names]
            self._backends[shape] = [b for b in backends if b is not None]
        return qp, self._backends[shape]

    def _layout(self) -> None:
        """The stack's layout by its terms' priorities and weights (:mod:`qpctrl.priority`), made
        again whenever one changed (``Prioritised.revision``): the hard tasks (equalities), the
        soft ones with their rows' weights (one number where every row weighs alike), and each
        barrier row's slack (-1: a hard row)."""
        if self._revision == Prioritised.revision:
            return
        self._revision = Prioritised.revision
        self._hard = [k for k, t in enumerate(self.tasks) if t.hard]
        self._soft = []
        for k, t in enumerate(self.tasks):
            if not t.hard:  # its weight as given (see the module docstring)
                self._soft.append((k, _uniform(Prioritised.row_weights(t))))
        slack_of: list[int] = []
        weights: list[np.ndarray] = []
        for c in self.constraints:
            if c.hard:
                slack_of += [-1] * c.dim
            else:
                start = sum(len(w) for w in weights)
                slack_of += range(start, start + c.dim)
                weights.append(c.row_weights())
        self._slack_of = slack_of
        self._barrier_rows = len(slack_of)
        self._slack_w = np.concatenate(weights) if weights else np.zeros(0)
        self._slack_H = np.diag(self._slack_w)  # their costs w s² (the QP's ½ sᵀ H s: its half)
        #: the barrier rows' slack columns (rows × slacks): one 1 per soft row
        self._slack = np.zeros((len(slack_of), len(self._slack_w)))
        for r, j in enumerate(slack_of):
            if j >= 0:
                self._slack[r, j] = 1.0

    def _barriers(self, qd: np.ndarray, moving: bool) -> None:
        """Each constraint's barrier row at (q, q̇): C, h at q (the chain) and the row's lower
        bound −k_p h − k_d C q̇ − Ċ q̇, Ċ q̇ by the forward difference along q̇ (the probe,
        updated at q + ε q̇ by :meth:`_task_rows` when ``moving``)."""
        kp, kd = self.barrier_kp, self.barrier_kd
        for c, C, h, Cp, hp, low in zip(self.constraints, self._C, self._h, self._C_probe,
                                        self._h_probe, self._low, strict=True):  # fmt: skip
            c.barrier(self.chain, C, h)  # (a method: checked by _check_terms)
            Cqd = C @ qd
            np.multiply(h, -kp, out=low)
            low -= kd * Cqd
            if moving:
                c.barrier(self._probe, Cp, hp)
                low -= (Cp @ qd - Cqd) / FD_STEP

    def _hold_hard(
        self,
        Z: np.ndarray,
        x0: np.ndarray,
        rows: list[tuple[np.ndarray, np.ndarray]],
        hard: list[int],
    ) -> tuple[np.ndarray, np.ndarray]:
        """x = x₀ + Z y restricted to the hard tasks' equalities J_k q̈ = a*_k: y = y₀ + N w with
        A y₀ = b (A = J Z_q, b = a* − J x₀_q, least norm) and N a basis of A's null space (a QR of
        Aᵀ; an SVD where A loses rank, whose residual above :data:`HARD_TOL` is a conflict:
        InfeasibleError naming the hard tasks). Returns (Z N, x₀ + Z y₀)."""
        n = self.robot.nq
        J = np.vstack([rows[k][0] for k in hard])
        b = np.concatenate([rows[k][1] for k in hard]) - J @ x0[:n]
        A = J @ Z[:n]
        m, k = A.shape
        if m <= k:
            Q, R = np.linalg.qr(A.T, mode="complete")
            d = np.abs(np.diagonal(R))
            if d.min() > RANK_RTOL * d.max():
                y0 = Q[:, :m] @ solve_triangular(R[:m], b, trans="T", check_finite=False)
                return Z @ Q[:, m:], x0 + Z @ y0
        U, sv, Vt = np.linalg.svd(A)
        r = int(np.sum(sv > RANK_RTOL * sv[0])) if sv.size and sv[0] > 0.0 else 0
        y0 = Vt[:r].T @ ((U[:, :r].T @ b) / sv[:r])
        miss = float(np.linalg.norm(A @ y0 - b))
        if miss > HARD_TOL * max(1.0, float(np.linalg.norm(b))):
            names = [self.tasks[i].name for i in hard]
            raise InfeasibleError(
                f"torque QP: the hard tasks {names} cannot all hold: their {m} rows reach rank "
                f"{r} over the closed chain's {k} degrees of freedom at acceleration level at "
                f"this step, and the rest of what they ask is missed by {miss:.3g}; make one soft "
                '(priority = "soft")',
                names,
            )
        return Z @ Vt[r:].T, x0 + Z @ y0

    def _eliminate(self) -> tuple[np.ndarray, np.ndarray]:
        """A basis Z of E's null space and the least-squares x₀ of E x = e: a QR of Eᵀ (E has full
        row rank but at a singular scheme, where an SVD decides the rank and ‖E x₀ − e‖ is kept in
        ``equality_residual``)."""
        E, e = self._E, self._e
        rows = E.shape[0]
        Q, R = np.linalg.qr(E.T, mode="complete")
        d = np.abs(np.diagonal(R))
        if d.min() > RANK_RTOL * d.max():
            x0 = Q[:, :rows] @ solve_triangular(R[:rows], e, trans="T", check_finite=False)
            self.equality_residual = 0.0
            return Q[:, rows:], x0
        U, sv, Vt = np.linalg.svd(E)
        r = int(np.sum(sv > RANK_RTOL * sv[0]))
        x0 = Vt[:r].T @ ((U[:, :r].T @ e) / sv[:r])
        self.equality_residual = float(np.linalg.norm(E @ x0 - e))
        return Vt[r:].T, x0

    def _solve(self, qp: QP, backends: list[Backend]) -> Solution:
        if qp.n == 0:  # hard tasks take every freedom: x = x₀, within its bounds or not
            inside = bool(np.all(qp.l <= 1e-9 * (1.0 + np.abs(qp.l)))
                          and np.all(qp.u >= -1e-9 * (1.0 + np.abs(qp.u))))  # fmt: skip
            status = "solved" if inside else "infeasible (no freedom left within the bounds)"
            return Solution(np.zeros(0) if inside else None, inside, status, 0, 0.0)
        sol = backends[0].solve(qp)
        for backend in backends[1:]:
            if self._usable(sol):
                break
            sol = backend.solve(qp)
        return sol

    @staticmethod
    def _usable(sol: Solution) -> bool:
        return bool(sol.found and sol.x is not None and math.isfinite(float(sol.x @ sol.x)))

    def step(self, q: np.ndarray, qd: np.ndarray) -> TorqueStep:
        """The torques for the state (q, q̇); see the module docstring."""
        robot, model, data, n, m = self.robot, self.model, self.data, self.robot.nq, self.m
        q = robot.check_configuration(q)
        qd = robot.check_configuration(qd, "qd")
        chain = self.chain
        self._layout()
        rows = self._task_rows(q, qd)
        if self.constraints:
            self._barriers(qd, bool(np.any(qd)))
        tree = self.tree
        M_tree = pin.crba(model, data, q[tree])  # (its upper triangle)
        M_tree[self._lower] = M_tree.T[self._lower]
        M = self._M
        M[self._tree_block] = M_tree
        h = np.zeros(n)
        h[tree] = pin.rnea(model, data, q[tree], qd[tree], np.zeros(n))
        J_c = chain.J_c
        bias = chain.acceleration_term(q, qd)
        e6 = np.zeros(6)
        chain.closure_error_fast(e6)  # world axes, as J_c's rows
        e_c = e6[chain.rows]
        N = 2 * n + m
        H, f, E, e = self._H, self._f, self._E, self._e
        H[:] = 0.0
        f[:] = 0.0
        for k, w in self._soft:  # the soft tasks' costs w ‖J q̈ − a*‖² (per row where given)
            _add_cost(H, f, n, rows[k], w)
        H[:n, :n] += self.regularisation * self._eye
        H[self._rest, self._rest] += self.regularisation  # (τ and λ: their diagonal)
        # the equalities E x = e: the equations of motion, the closure, τ = 0 on passive joints
        E[:n, :n] = M
        E[:n, 2 * n :] = -J_c.T
        e[:n] = -h
        E[n : n + m, :n] = J_c
        e[n : n + m] = -bias - self.closure_kp * e_c - self.closure_kd * (J_c @ qd)
        Z0, x00 = self._eliminate()
        lb = np.full(N, -np.inf)
        ub = np.full(N, np.inf)
        dt = self.dt
        if self.velocity_limits:
            vmax = robot.velocity_limit
            lb[:n] = np.maximum(lb[:n], (-vmax - qd) / dt)
            ub[:n] = np.minimum(ub[:n], (vmax - qd) / dt)
        if self.joint_limits:
            lo = 2.0 * (robot.lower - q - qd * dt) / (dt * dt)
            hi = 2.0 * (robot.upper - q - qd * dt) / (dt * dt)
            lb[:n] = np.maximum(lb[:n], lo)
            ub[:n] = np.minimum(ub[:n], hi)
            crossed = lb[:n] > ub[:n]  # no acceleration keeps both: the position limit first
            lb[:n][crossed] = np.minimum(lo, hi)[crossed]
            ub[:n][crossed] = lb[:n][crossed]
        driven = self._driven
        lb[n : 2 * n][driven] = -self.effort[driven]
        ub[n : 2 * n][driven] = self.effort[driven]
        softened: list[str] = []
        try:
            sol, Z, x0, y, relaxed = self._attempt(Z0, x00, H, f, lb, ub, qd, rows, self._hard)
        except InfeasibleError:
            if self.on_conflict != "soften" or not self._hard:
                raise
            # the hard tasks conflict (with each other, or with the limits): in the cost for
            # the step, each with its weight (the kinematic controller's on_conflict="soften")
            softened = [self.tasks[k].name for k in self._hard]
            Hs, fs = H.copy(), f.copy()
            for k in self._hard:
                _add_cost(Hs, fs, n, rows[k], _uniform(Prioritised.row_weights(self.tasks[k])))
            sol, Z, x0, y, relaxed = self._attempt(Z0, x00, Hs, fs, lb, ub, qd, rows, [])
            relaxed = f"softened: {', '.join(softened)}; " + relaxed
        assert sol.x is not None
        x = x0 + Z @ sol.x[y]
        qdd, tau, lam = x[:n].copy(), x[n : 2 * n].copy(), x[2 * n :].copy()
        tau[~driven] = 0.0
        np.clip(tau, -self.effort, self.effort, out=tau)
        names = self._joint_names
        at = [names[i] for i in self.actuated if abs(tau[i]) >= self.effort[i] * (1.0 - 1e-9)]
        if self.anti_windup > 0.0 and at:
            # back-calculation: while a motor is at its effort limit, the task acceleration the
            # QP could not give (a* − J q̈) is taken back from the integral at the rate K_b, so
            # that it stops growing against the limit (a target the efforts cannot hold) instead
            # of winding up; off the limits the integral is the PID's own
            for k, ((J, a), g) in enumerate(zip(rows, self.gains, strict=True)):
                if g.ki > 0.0:
                    self.integral[k] -= (self.dt * self.anti_windup / g.ki) * (a - J @ qdd)
        residual = float(np.sqrt(sum(float(np.sum((J @ qdd - a) ** 2)) for J, a in rows)))
        status = relaxed + ("solved" if not at else f"effort limit: {', '.join(at)}")
        return TorqueStep(qdd, tau, lam, status, at, residual, sol.solve_time, sol.iterations)

    def _attempt(
        self,
        Z: np.ndarray,
        x0: np.ndarray,
        H: np.ndarray,
        f: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        qd: np.ndarray,
        rows: list[tuple[np.ndarray, np.ndarray]],
        hard: list[int],
    ) -> tuple[Solution, np.ndarray, np.ndarray, slice, str]:
        """The reduced QP over x = x₀ + Z y (the equalities eliminated), the ``hard`` tasks'
        rows eliminated too, solved; where it has no solution, again with the joint bounds
        dropped (the efforts kept). Returns (the solution, Z, x₀ after the hard tasks, y's slice
        of the solution, the status's prefix); InfeasibleError where hard terms cannot hold."""
        n = self.robot.nq
        if hard:
            Z, x0 = self._hold_hard(Z, x0, rows, hard)
        bounded = self._bounded
        k = Z.shape[1]
        qp, backends = self._reduced_qp(k)
        y = slice(0, k)  # the reduced QP's unknowns y, then the soft barriers' slacks
        qp.H[y, y] = Z.T @ H @ Z
        qp.f[y] = Z.T @ (H @ x0 + f)
        if self.damping_weight > 0.0:
            # the joints' damping w ‖Z_q P y + x₀_q + K q̇‖² on the motions no task controls, P the
            # projector onto the null space of the tasks' rows in y (J Z_q): they come to rest
            # instead of drifting, and the damping cannot pull a task (a lower priority: none is
            # biased, even a fully constrained 6-D pose, where P = 0); at rest it asks nothing
            Zq = Z[:n]
            J_all = np.vstack([J for J, _ in rows]) if rows else np.zeros((0, n))
            P = _null_projector(J_all @ Zq)
            if P is not None:
                B = Zq @ P
                w = self.damping_weight
                qp.H[y, y] += w * (B.T @ B)
                qp.f[y] += w * (B.T @ (x0[:n] + self.damping_gain * qd))
        if self.settle_damping > 0.0:
            # the settling damping w_s ‖q̈ + K q̇‖² on every joint (not only the tasks' null
            # space): the Levenberg-Marquardt damping of the acceleration step, which keeps the
            # directions the actuators barely drive (near an actuation singularity, ‖S‖ large)
            # from being asked huge accelerations that saturate the motors and reverse
            Zq = Z[:n]
            w = self.settle_damping
            qp.H[y, y] += w * (Zq.T @ Zq)
            qp.f[y] += w * (Zq.T @ (x0[:n] + self.damping_gain * qd))
        nb = len(bounded)
        if self._barrier_rows:
            self._barrier_qp(qp, Z, x0, nb)
        qp.C[:nb, y] = Z[bounded]  # (the slacks' columns of these rows stay 0)
        qp.l[:nb] = lb[bounded] - x0[bounded]
        qp.u[:nb] = ub[bounded] - x0[bounded]
        sol = self._solve(qp, backends)
        relaxed = ""
        if not self._usable(sol):
            # the joint bounds one step ahead can ask more than the efforts give: keep the
            # efforts, let the accelerations go (the equations of motion and the closure hold)
            first = sol.status
            qp.l[:n], qp.u[:n] = -np.inf, np.inf
            sol = self._solve(qp, backends)
            if not self._usable(sol):
                self._infeasible(first, sol.status, hard)
            relaxed = f"joint bounds dropped for the step ({first}); "
        return sol, Z, x0, y, relaxed

    def _barrier_qp(self, qp: QP, Z: np.ndarray, x0: np.ndarray, nb: int) -> None:
        """The barriers' rows of the reduced QP after its ``nb`` bound rows: C Z_q y (+ s) ≥
        low − C x₀_q, and the soft rows' slack costs w s² (H's slack block)."""
        n, k = self.robot.nq, Z.shape[1]
        ns = len(self._slack_w)
        if ns:
            qp.H[:k, k:] = 0.0
            qp.H[k:, :k] = 0.0
            qp.H[k:, k:] = self._slack_H
            qp.f[k:] = 0.0
        Zq, xq = Z[:n], x0[:n]
        r = nb
        for C, low in zip(self._C, self._low, strict=True):
            m = len(low)
            qp.C[r : r + m, :k] = C @ Zq
            qp.l[r : r + m] = low - C @ xq
            r += m
        qp.C[nb:, k:] = self._slack
        qp.u[nb:] = np.inf

    def _infeasible(self, first: str, status: str, tasks: list[int]) -> None:
        """No solution even without the joint bounds: an InfeasibleError naming the hard terms
        (the ``tasks`` held hard, the hard constraints) when there are any (the effort limits
        cannot give what they ask), else a SolverError."""
        hard = [self.tasks[k].name for k in tasks] + [c.name for c in self.constraints if c.hard]
        if hard:
            raise InfeasibleError(
                f"torque QP: the hard terms {hard} cannot all hold within the effort limits at "
                f'this step ({first}; {status}); make one soft (priority = "soft")',
                hard,
            )
        raise SolverError(
            f"torque QP: no solution even without the joint bounds ({first}; {status})",
            self.solver,
            status,
        )


def _uniform(w: np.ndarray) -> float | np.ndarray:
    """A rows' weights as one number where they are all alike (the cost's product then is the one
    a single weight gives, bit for bit), else the rows'."""
    return float(w[0]) if w.size and np.all(w == w[0]) else w


def _add_cost(
    H: np.ndarray, f: np.ndarray, n: int, row: tuple[np.ndarray, np.ndarray], w: float | np.ndarray
) -> None:
    """H += w Jᵀ J and f −= w Jᵀ a* on the q̈ block: the cost w ‖J q̈ − a*‖² (per row where given)."""
    J, a = row
    if isinstance(w, float):
        H[:n, :n] += w * J.T @ J
        f[:n] -= w * J.T @ a
    else:
        Jw = J.T * w
        H[:n, :n] += Jw @ J
        f[:n] -= Jw @ a


def _check_terms(tasks: Sequence[Task], constraints: Sequence[Constraint]) -> None:
    """Every term has an acceleration-level form (its kind's :attr:`~qpctrl.terms.TermKind.
    acceleration`; a constraint's ``barrier``), or ValueError naming it and the kinds that have
    one."""
    for i, t in enumerate(tasks):
        if not isinstance(t, Task):
            raise ValueError(f"tasks[{i}]: expected a qpctrl.tasks.Task, got {type(t).__name__}")
        kind = terms.kind_of(t)
        if kind is not None and not kind.acceleration_form:
            raise ValueError(
                f"tasks[{i}] ({t.name}): a {kind.name} task has no form at acceleration level; "
                f"the torque QP takes {_supported('task')} tasks (and any task whose error e = "
                "x_ref − x has ė = ẋ_ref − J q̇)"
            )
    for i, c in enumerate(constraints):
        if not isinstance(c, Constraint):
            raise ValueError(
                f"constraints[{i}]: expected a qpctrl.constraints.Constraint, got "
                f"{type(c).__name__}"
            )
        if c.kind == "rows" and callable(getattr(c, "barrier", None)):
            continue
        kind = terms.kind_of(c)
        what = f"a {kind.name} constraint" if kind is not None else f"a {type(c).__name__}"
        if isinstance(c, LoopClosure):
            why = "the torque QP closes the loop itself (closure_kp, closure_kd)"
        elif c.kind == "box":
            why = ("the joint limits and velocity bounds are the torque QP's own, always hard "
                   "(joint_limits, velocity_limits)")  # fmt: skip
        else:
            why = f"the torque QP takes {_supported('constraint')} constraints"
        raise ValueError(
            f"constraints[{i}] ({c.name}): {what} has no form at acceleration level; {why}"
        )


def _supported(role: terms.Role) -> str:
    """The registered kinds of ``role`` with an acceleration-level form, quoted, for messages."""
    return ", ".join(repr(k.name) for k in terms.kinds(role) if k.acceleration_form) or "no"


def _null_projector(A: np.ndarray) -> np.ndarray | None:
    """I − A⁺A, the projector onto A's null space (None where it is 0: A of full column rank), by
    a QR of Aᵀ where A has full row rank, else by A⁺."""
    rows, cols = A.shape
    if rows >= cols:
        sv = np.linalg.svd(A, compute_uv=False)
        if sv.size and sv[-1] > 1e-10 * sv[0]:
            return None
        return np.eye(cols) - np.linalg.pinv(A, rcond=1e-10) @ A
    Q, R = np.linalg.qr(A.T)
    d = np.abs(np.diagonal(R))
    if d.size and d.min() > 1e-10 * d.max():
        return np.eye(cols) - Q @ Q.T
    return np.eye(cols) - np.linalg.pinv(A, rcond=1e-10) @ A


@dataclass
class TorqueCommand:
    """One computed-torque step: the law's τ_a (in the scheme's order, as computed: it may exceed
    the limits), q̈_a, and the actuators the law drives beyond their effort limit."""

    tau_a: np.ndarray
    qdd_a: np.ndarray
    beyond: list[str]
    ratio: float  #: the largest |τ_i| / τ_max,i


class ComputedTorque:
    """000 Fig. 10's task-space PID through the closed-loop inverse model (eq. 13, 21-24): the same
    task classes and gains as :class:`TorqueQP`, the task acceleration a* made by the actuated
    joints' q̈_a = (J S)⁺ (a* − J c) (q̈ = S q̈_a + c, :meth:`ClosedLoopDynamics.terms`), then
    τ_a = M_a q̈_a + h_a. No limit enters the law: where it asks more than an actuator gives, the
    command says so (a motor then saturates; :class:`TorqueQP` keeps the limits instead). It takes
    one task, whatever its priority (a stack, with its priorities and weights, is the torque QP's)."""

    def __init__(
        self,
        dynamics: ClosedLoopDynamics,
        tasks: Sequence[Task],
        gains: Sequence[TaskGains] | None = None,
        dt: float = 1e-3,
    ) -> None:
        self.dynamics = dynamics
        robot = dynamics.robot
        if len(tasks) != 1:
            raise ValueError(
                f"tasks: 000 Fig. 10's computed-torque law takes one task, got {len(tasks)} (a "
                "stack of tasks and constraints, with their priorities and weights, is TorqueQP's)"
            )
        # the task rows and their a* as the torque QP makes them (one code path for both laws)
        self._rows = TorqueQP(robot, tasks, list(dynamics.actuated), model=dynamics.model,
                              tree=dynamics.tree, gains=gains, dt=dt)  # fmt: skip
        self.tasks = self._rows.tasks
        self.integral = self._rows.integral  #: the PID's integral terms, one per task
        self.effort = robot.effort_limit[dynamics.actuated]
        self._names = [robot.joint_names[i] for i in dynamics.actuated]

    def step(self, q: np.ndarray, qd: np.ndarray) -> TorqueCommand:
        robot = self.dynamics.robot
        q = robot.check_configuration(q)
        qd = robot.check_configuration(qd, "qd")
        terms = self.dynamics.terms(q, qd)
        rows = self._rows.task_rows(q, qd)
        J = np.vstack([Jk for Jk, _ in rows])
        a = np.concatenate([ak for _, ak in rows])
        JS = J @ terms.S
        qdd_a = np.linalg.lstsq(JS, a - J @ terms.c, rcond=None)[0]
        tau_a = terms.M_a @ qdd_a + terms.h_a
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = np.where(self.effort > 0, np.abs(tau_a) / self.effort, np.inf)
        beyond = [n for n, r in zip(self._names, ratios, strict=True) if r > 1.0]
        return TorqueCommand(tau_a, qdd_a, beyond, float(ratios.max(initial=0.0)))
