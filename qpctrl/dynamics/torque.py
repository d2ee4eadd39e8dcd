"""A torque-level QP for the closed chain (beyond 000, in the way TSID does it).

Unknowns x = [q̈; τ; λ] (all joints' accelerations, all joints' torques, the loop's constraint
forces). Per step, at (q, q̇):

    min  Σ_k w_k ‖J_k q̈ − a*_k‖² + w_d ‖q̈ + K q̇‖²_(no task) + ε (‖q̈‖² + ‖τ‖² + ‖λ‖²)
    s.t. M q̈ + h = τ + J_cᵀ λ                                  (the equations of motion of the cut tree)
         J_c q̈ = −J̇_c q̇ − K_p e_c − K_d J_c q̇                    (the closure at acceleration level)
         τ_i = 0 on the joints that are not actuated, |τ_i| ≤ τ_max,i on those that are
         q̈ within the joint velocity bounds and the position limits one step ahead

(‖·‖²_(no task): the joints' damping acts on the motions no task controls only, a lower priority
than every task.) An option for targets at the edge of the reach (``settle_damping``,
``anti_windup``; off by default, the papers' runs unchanged): a damping w_s ‖q̈ + K q̇‖² on every
joint, and the PID's integral taken back by what the QP could not give while a motor is at its
effort limit (anti-windup by back-calculation). The equalities are eliminated (x = x₀ + Z y over their null space, a QR) and
the QP is solved in y alone: as many unknowns as the actuators' freedom, well scaled.

The tasks are the kinematic controller's classes (:mod:`qpctrl.tasks`), used at acceleration
level: a*_k = K_p e_k + K_d (ė*_k − J_k q̇) − J̇_k q̇ (+ K_i ∫ e_k dt, the task-space PID of 000
Fig. 10), with e_k the task's own error and ė*_k its target's velocity where it has one; J̇_k q̇ by a
forward difference of J_k along q̇. With no bound active the solution is the computed-torque law
(the closed-loop inverse model of eq. 21-24 applied to the task's q̈); where that law would exceed
an effort limit the QP keeps |τ| within it and the task error left is reported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.linalg import solve_triangular

from qpctrl.checks import Range, check_vector
from qpctrl.control.qp import QP
from qpctrl.control.solvers import (
    Backend,
    Solution,
    available_solvers,
    check_solver,
    make_backend,
)
from qpctrl.errors import SolverError
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot
from qpctrl.tasks import Task

from .closed_loop import ClosedLoopDynamics
from .ordering import depth_first

GAIN = Range(0.0, 1e6, unit="1/s²")
REGULARISATION = Range(0.0, 1.0)
FD_STEP = 1e-7  #: s: the forward difference of the tasks' Jacobians along q̇
FALLBACKS = ("daqp-direct", "proxqp", "clarabel")  #: tried in turn when a step's backend fails
RANK_RTOL = 1e-10  #: E's rank: its singular values above this times the largest
ANTI_WINDUP = Range(0.0, 1e3, unit="1/s")
#: the settling option's damping weight (on ‖q̈ + K q̇‖², every joint; the tasks' rows weigh 1)
#: and its back-calculation gain (1/s): measured on the UI's 16 mm steps of dynamic_pid_step
#: (docs/ui.md "Dynamic mode"); 1e-5 left the upward step reversing at 2 rad/s on an effort limit
SETTLE_DAMPING = 1e-4
SETTLE_ANTI_WINDUP = 10.0


@dataclass
class TaskGains:
    """A task's gains at acceleration level: K_p (1/s²), K_d (1/s), K_i (1/s³) and its weight."""

    kp: float = 100.0
    kd: float = 20.0
    ki: float = 0.0
    weight: float = 1.0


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
    """See the module docstring. ``model`` is the pinocchio model of the dynamics (default the
    robot's; in the robot's joint order, or numbered depth first with ``tree`` as
    :class:`qpctrl.dynamics.ClosedLoopDynamics` builds it with the held object attached: see
    :meth:`from_dynamics`); ``actuated`` the joints driven (indices into q); ``effort`` their
    limits (default the model's)."""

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
        limit = np.asarray(robot.effort_limit if effort is None else effort, dtype=float)
        self.effort = check_vector(limit, (n,), "effort")
        if np.any(self.effort[self.actuated] <= 0.0):
            bad = [robot.joint_names[i] for i in self.actuated if self.effort[i] <= 0.0]
            raise ValueError(f"effort: the actuated joints {bad} have no effort limit (> 0 N·m)")
        self.joint_limits = bool(joint_limits)
        self.velocity_limits = bool(velocity_limits)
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
        self._backends: dict[int, list[Backend]] = {}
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
        self._qps: dict[int, QP] = {}
        self.equality_residual = 0.0  #: ‖E x − e‖ of the last step (a singular scheme: > 0)
        self.integral = [np.zeros(t.dim) for t in self.tasks]
        self._J = [np.zeros((t.dim, n)) for t in self.tasks]
        self._v = [np.zeros(t.dim) for t in self.tasks]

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

    def _reduced_qp(self, k: int) -> QP:
        """The reduced QP with k unknowns (k: E's null-space dimension, fixed but at a singular
        scheme), allocated once per k."""
        qp = self._qps.get(k)
        if qp is None:
            qp = self._qps[k] = QP(k, 0, len(self._bounded))
            qp.lb[:], qp.ub[:] = -np.inf, np.inf  # y is free: the bounds are x's, rows of C
            backends = [make_backend(name, qp) for name in self._names]
            self._backends[k] = [b for b in backends if b is not None]
        return qp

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

    def _solve(self, qp: QP) -> Solution:
        backends = self._backends[qp.n]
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
        rows = self._task_rows(q, qd)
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
        for (J, a), g in zip(rows, self.gains, strict=True):
            H[:n, :n] += g.weight * J.T @ J
            f[:n] -= g.weight * J.T @ a
        H[:n, :n] += self.regularisation * self._eye
        H[self._rest, self._rest] += self.regularisation  # (τ and λ: their diagonal)
        # the equalities E x = e: the equations of motion, the closure, τ = 0 on passive joints
        E[:n, :n] = M
        E[:n, 2 * n :] = -J_c.T
        e[:n] = -h
        E[n : n + m, :n] = J_c
        e[n : n + m] = -bias - self.closure_kp * e_c - self.closure_kd * (J_c @ qd)
        Z, x0 = self._eliminate()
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
        bounded = self._bounded
        qp = self._reduced_qp(Z.shape[1])
        qp.H[:] = Z.T @ H @ Z
        qp.f[:] = Z.T @ (H @ x0 + f)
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
                qp.H += w * (B.T @ B)
                qp.f += w * (B.T @ (x0[:n] + self.damping_gain * qd))
        if self.settle_damping > 0.0:
            # the settling damping w_s ‖q̈ + K q̇‖² on every joint (not only the tasks' null
            # space): the Levenberg-Marquardt damping of the acceleration step, which keeps the
            # directions the actuators barely drive (near an actuation singularity, ‖S‖ large)
            # from being asked huge accelerations that saturate the motors and reverse
            Zq = Z[:n]
            w = self.settle_damping
            qp.H += w * (Zq.T @ Zq)
            qp.f += w * (Zq.T @ (x0[:n] + self.damping_gain * qd))
        qp.C[:] = Z[bounded]
        qp.l[:] = lb[bounded] - x0[bounded]
        qp.u[:] = ub[bounded] - x0[bounded]
        sol = self._solve(qp)
        relaxed = ""
        if not self._usable(sol):
            # the joint bounds one step ahead can ask more than the efforts give: keep the
            # efforts, let the accelerations go (the equations of motion and the closure hold)
            first = sol.status
            qp.l[:n], qp.u[:n] = -np.inf, np.inf
            sol = self._solve(qp)
            if not self._usable(sol):
                raise SolverError(
                    f"torque QP: no solution even without the joint bounds ({first}; {sol.status})",
                    self.solver,
                    sol.status,
                )
            relaxed = f"joint bounds dropped for the step ({first}); "
        assert sol.x is not None
        x = x0 + Z @ sol.x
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
    command says so (a motor then saturates; :class:`TorqueQP` keeps the limits instead)."""

    def __init__(
        self,
        dynamics: ClosedLoopDynamics,
        tasks: Sequence[Task],
        gains: Sequence[TaskGains] | None = None,
        dt: float = 1e-3,
    ) -> None:
        self.dynamics = dynamics
        robot = dynamics.robot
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
