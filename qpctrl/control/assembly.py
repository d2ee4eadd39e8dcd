"""The QP of one control step assembled from its tasks and constraints, by one priority rule.

    min  Σ_soft w_k ‖J_k q̇ − v*_k‖² + Σ_soft rows w_j s_j² + (λ + μ) ‖q̇‖²
    s.t. J_k q̇ = v*_k                         hard equalities: constraints first, then tasks
         l_j ≤ C_j q̇ (+ s_j) ≤ u_j            inequality rows (s_j: the slack of a soft row)
         lb ≤ q̇ ≤ ub                          boxes (joint position limits, velocity bounds, and
                                              the trust region |q̇_i| dt ≤ δ_i, always)

Every task and every equality or row constraint is hard or soft by the same rule
(:mod:`qpctrl.priority`): a hard one is a constraint of the QP, a soft one a weighted cost. Boxes are
always hard. Soft rows are stacked in ``Js``, weighted by √w (the damping λ as √λ I rows); μ is the
soft tasks' damping from this step's errors, μ = Σ lm_damping · eᵀWe + sr_damping · √(w_max eᵀWe)
(Levenberg-Marquardt and singularity-robust, :mod:`qpctrl.tasks.base`), scaled by the
controller's adaptive factor ν ≥ 1 (:meth:`~qpctrl.control.Controller._adapt`, from
:meth:`Assembly.progress`) and added to H's diagonal.
A hard task that has yielded rows to a conflict (:attr:`~qpctrl.tasks.Task.yields`, a pose's
rotation) is split: those rows in the cost, the others equalities. An :class:`Assembly` is made once
per structure (priorities, weights, solver) and refilled in place every step: no allocation in
:meth:`Assembly.fill` and :meth:`Assembly.cost` (but for a split task's rows, only while split).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from qpctrl.constraints import Constraint, LoopClosure
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot
from qpctrl.tasks import Task

from .qp import QP
from .result import StepRecord

#: the largest factor ν of the soft tasks' adaptive damping (see Controller._adapt)
NU_MAX = 1e6
#: how long (s) the adaptive damping keeps, as its floor, the ν a bad step took it to
NU_MEMORY = 0.2
#: a step whose progress rate |r| dt is below this fraction of ‖e‖²_W is not judged (at rest)
PROGRESS_FLOOR = 1e-6
#: a q̇ reversal counts where both steps are longer than this fraction of the trust region
REVERSAL_FLOOR = 1e-6
#: a reversal counts where the joints that change sign carry more than this share of |q̇ₖ| |q̇ₖ₋₁|
#: (an oscillation of a tenth of the speed: a joint crossing zero smoothly carries far less)
REVERSAL_SHARE = 0.01
#: nor one whose errors are below this RMS (task unit: m or rad), rounding noise of the kinematics
ERROR_FLOOR = 1e-12

Term = Task | Constraint
#: a task's fill: (chain, dt, J, v*) → None
Fill = Callable[[ClosedChain, float, np.ndarray, np.ndarray], None]
#: one block of a task's rows in the QP: (J, v*, which of the task's rows)
Part = tuple[np.ndarray, np.ndarray, slice | np.ndarray]


class Assembly:
    """The QP of ``tasks`` and ``constraints`` for one structure, and how to fill it.

    Attributes: ``qp`` (its arrays), ``record`` (the :class:`StepRecord` results read), the lists of
    hard and soft rows (``hard``, ``soft``: (term, J, v)), ``equalities`` (the hard equality
    constraints, whose rows come first in A), ``closure`` (the first :class:`LoopClosure`, if any).
    """

    def __init__(
        self,
        robot: Robot,
        tasks: Sequence[Task],
        constraints: Sequence[Constraint],
        damping: float,
        chain: ClosedChain,
        chain_columns: dict[str, np.ndarray],
        previous: Assembly | None = None,
        max_step: np.ndarray | None = None,
        adaptive: bool = True,
    ) -> None:
        nq = robot.nq
        self.nq = nq
        eq_hard = [c for c in constraints if c.kind == "equality" and c.hard]
        eq_soft = [c for c in constraints if c.kind == "equality" and not c.hard]
        t_hard = [t for t in tasks if t.hard and not t.secondary]
        t_soft = [t for t in tasks if not t.hard or t.secondary]
        # a hard task that has yielded rows (a conflict softened them first, see Task.yields):
        # those rows in the cost, the others kept as equalities
        split = {id(t): _split(t) for t in t_hard if t.yielded}
        t_soft += [t for t in t_hard if id(t) in split]
        in_hard = [c for c in constraints if c.kind == "rows" and c.hard]
        in_soft = [c for c in constraints if c.kind == "rows" and not c.hard]
        self.boxes = [c for c in constraints if c.kind == "box"]
        self.equalities = eq_hard
        self.closure = next((c for c in constraints if isinstance(c, LoopClosure)), None)
        n_slack = sum(c.dim for c in in_soft)
        self.slack = n_slack  #: slack variables (of soft rows) after the joints' q̇
        n = nq + n_slack
        hard_dim = {id(t): len(split[id(t)][0]) if id(t) in split else t.dim for t in t_hard}
        soft_dim = {id(t): len(split[id(t)][1]) if id(t) in split else t.dim for t in t_soft}
        n_eq = sum(c.dim for c in eq_hard) + sum(hard_dim.values())
        n_in = sum(c.dim for c in in_hard) + n_slack
        n_damp = nq if damping > 0.0 else 0
        n_soft = sum(soft_dim.values()) + sum(c.dim for c in eq_soft) + n_slack + n_damp
        # every task's error and every constraint's own error in one buffer (a step copies it once);
        # the closure error always has six entries there (computed from the chain without a closure)
        error_terms: list[tuple[str, Term, int]] = [(t.name, t, t.dim) for t in tasks]
        error_terms += [(c.name, c, c.error_dim) for c in constraints if c.error_dim]
        n_errors = sum(size for _, _, size in error_terms) + (6 if self.closure is None else 0)
        extra = {"Js": (n_soft, n), "vs": (n_soft,), "errors": (n_errors,)}
        qp = QP(n, n_eq, n_in, extra=extra)
        self.qp = qp
        self.Js = qp.view("Js")
        self.vs = qp.view("vs")
        errors = qp.view("errors")
        self.errors = errors
        task_slices: dict[str, slice] = {}
        start = 0
        closure_slice = slice(n_errors - 6, n_errors)
        #: where each term's error lives in ``errors`` (its ``_error`` or ``error`` is a view there)
        self._error_slices: list[tuple[Term, slice]] = []
        for name, term, size in error_terms:
            sl = slice(start, start + size)
            self._error_slices.append((term, sl))
            if isinstance(term, Task):
                task_slices[name] = sl
            elif term is self.closure:
                closure_slice = sl
            start += size
        self.closure_error = errors[closure_slice]
        self.adopt(previous)
        self.sw = np.ones(n_soft)  # √weights
        self.hard: list[tuple[Term, np.ndarray, np.ndarray]] = []
        self.soft: list[tuple[Term, np.ndarray, np.ndarray]] = []
        r = 0
        hard_rows: list[int] = []
        closure_rows: tuple[str, slice] = ("rows", slice(0, 0))
        for c in eq_hard:
            J, b = qp.A[r : r + c.dim, :nq], qp.b[r : r + c.dim]
            self.hard.append((c, J, b))
            if c is self.closure:
                closure_rows = ("rows", slice(n_in + r, n_in + r + c.dim))
            r += c.dim
        task_fills: dict[int, tuple[Task, list[Part]]] = {}
        for t in t_hard:
            m = hard_dim[id(t)]
            J, b = qp.A[r : r + m, :nq], qp.b[r : r + m]
            self.hard.append((t, J, b))
            task_fills.setdefault(id(t), (t, []))[1].append((J, b, _rows(split, t, 0)))
            hard_rows += range(n_in + r, n_in + r + m)
            r += m
        s = 0
        soft_rows: list[int] = []
        block_start: dict[int, int] = {}
        for t in t_soft:
            m = soft_dim[id(t)]
            block_start[id(t)] = s
            J, v = self.Js[s : s + m, :nq], self.vs[s : s + m]
            self.soft.append((t, J, v))
            task_fills.setdefault(id(t), (t, []))[1].append((J, v, _rows(split, t, 1)))
            self.sw[s : s + m] = np.sqrt(t.row_weights()[_rows(split, t, 1)])
            if not t.secondary:
                soft_rows += range(s, s + m)
            s += m
        for c in eq_soft:
            self.soft.append((c, self.Js[s : s + c.dim, :nq], self.vs[s : s + c.dim]))
            self.sw[s : s + c.dim] = np.sqrt(c.row_weights())
            if c is self.closure:
                closure_rows = ("Js", slice(s, s + c.dim))
            s += c.dim
        k = nq  # the slack variables' columns
        for c in in_soft:
            for j in range(c.dim):
                self.Js[s + j, k + j] = 1.0
            self.sw[s : s + c.dim] = np.sqrt(c.row_weights())
            s += c.dim
            k += c.dim
        if n_damp:
            self.Js[s:, :nq] = np.eye(nq)
            self.sw[s:] = np.sqrt(damping)
        # the fills in one order, without argument packing (a per-step loop): tasks (J, v),
        # equality constraints (C, b, b), row constraints (C, l, u)
        self._task_fills: list[tuple[Fill, np.ndarray, np.ndarray]] = []
        for t, parts in task_fills.values():
            if id(t) in split:
                whole = _SplitFill(t, parts, nq)
                self._task_fills.append((whole, whole.J, whole.v))
            else:
                self._task_fills.append((t.fill, parts[0][0], parts[0][1]))
        self._equality_fills = [
            (c.rows, J, v) for c, J, v in self.hard + self.soft if isinstance(c, Constraint)
        ]
        self.rows: list[tuple[Constraint, np.ndarray, np.ndarray, np.ndarray]] = []
        row_slices: dict[str, slice] = {}
        i = 0
        k = nq
        for c in in_hard + in_soft:
            C = qp.C[i : i + c.dim, :nq]
            self.rows.append((c, C, qp.l[i : i + c.dim], qp.u[i : i + c.dim]))
            row_slices[c.name] = slice(i, i + c.dim)
            if not c.hard:
                for j in range(c.dim):
                    qp.C[i + j, k + j] = 1.0
                k += c.dim
            i += c.dim
        self._row_fills = [(c.rows, C, lo, hi) for c, C, lo, hi in self.rows]
        # the soft tasks' (a split task's soft rows') damping μ, as weights on e∘e (e: the task's
        # error, a view): Levenberg-Marquardt's lm_damping · eᵀWe and the singularity-robust
        # sr_damping · √(w_max eᵀWe) (see qpctrl.tasks.base), for one weight on every row the
        # number sr_damping · w (μ_s = that · ‖e‖, one dot product)
        self.damping_terms: list[tuple[np.ndarray, np.ndarray | None, np.ndarray | float]] = []
        for t in t_soft:
            W = np.zeros(t.dim)
            W[_rows(split, t, 1)] = t.row_weights()[_rows(split, t, 1)]
            w_max = float(W.max(initial=0.0))
            lm = t.lm_damping * W if t.lm_damping > 0.0 else None
            sr: np.ndarray | float = 0.0
            if t.sr_damping > 0.0 and w_max > 0.0:
                sr = t.sr_damping * w_max if W.min() == w_max else t.sr_damping**2 * w_max * W
            if not t.secondary and (lm is not None or np.any(sr)):
                self.damping_terms.append((t._error, lm, sr))
        # the damped tasks' rows, for the step's progress rate (see :meth:`progress`): their rows of
        # Js, their errors' entries and weights (none without the adaptive damping)
        progress_rows: list[int] = []
        progress_errors: list[int] = []
        progress_w: list[float] = []
        key: list[tuple[int, tuple[int, ...]]] = []
        for t in t_soft if adaptive else []:
            if t.secondary or not (t.lm_damping > 0.0 or t.sr_damping > 0.0):
                continue
            rows = np.arange(t.dim)[_rows(split, t, 1)]
            start = block_start[id(t)]
            progress_rows += range(start, start + len(rows))
            progress_errors += (task_slices[t.name].start + rows).tolist()
            progress_w += t.row_weights()[rows].tolist()
            key.append((id(t), tuple(rows.tolist())))
        self.progress_rows = np.array(progress_rows, dtype=int)
        self._progress_errors = np.array(progress_errors, dtype=int)
        self._progress_w = np.array(progress_w)
        self._progress_e = np.zeros(len(progress_rows))  # (buffers of progress())
        self._progress_J = np.zeros((len(progress_rows), nq))
        #: ‖e‖²_W of errors at ERROR_FLOOR on every damped row: below it a step is not judged
        self.progress_energy_floor = ERROR_FLOOR**2 * float(sum(progress_w))
        #: which tasks' rows :meth:`progress` reads (a rate is compared only within one such set)
        self.progress_key = tuple(key)
        #: the controller's tag of ``progress_key`` (its adaptive damping compares within one tag)
        self.progress_tag = -1.0
        # the common case, one soft task of one weight without LM: μ_s = c ‖e‖ in one dot product
        one = self.damping_terms[0] if len(self.damping_terms) == 1 else None
        self._sr_only = (
            (one[0], one[2]) if one and one[1] is None and type(one[2]) is float else None
        )
        self._H_diagonal = qp.H.reshape(-1)[:: n + 1][:nq]  # a view: H's diagonal (the joints')
        self._neg_sw = -self.sw
        # √w repeated along each row: a same-shape product (broadcasting a column costs 3× here)
        self._sw_rows = np.repeat(self.sw[:, None], n, axis=1)
        self._Jw = np.zeros_like(self.Js)
        self._vw = np.zeros_like(self.vs)
        # the boxes: constant ones once, the others every step (fused where they can be)
        self.lb, self.ub = qp.lb[:nq], qp.ub[:nq]
        qp.lb[nq:] = -np.inf
        qp.ub[nq:] = np.inf
        self.const_lb = np.full(nq, -np.inf)  # the constant boxes (velocity bounds)
        self.const_ub = np.full(nq, np.inf)
        for c in self.boxes:
            if c.constant:
                c.bounds(chain, 1.0, self.const_lb, self.const_ub)
        #: the trust region |q̇_i| dt ≤ δ_i (None: none), folded into the base box for each dt
        self.max_step = max_step
        self.base_lb = self.const_lb.copy()
        self.base_ub = self.const_ub.copy()
        #: the dt the base box was made for (an array of one: a compiled step reads it in place)
        self.box_dt = np.full(1, -1.0)
        self.dynamic_boxes = [c for c in self.boxes if not c.constant]
        self._base_box = (self.base_lb, self.base_ub)
        self._box = (self.lb, self.ub)
        self.record = StepRecord(
            qp=qp,
            nq=nq,
            joint_names=tuple(robot.joint_names),
            lower=robot.lower,
            upper=robot.upper,
            velocity_limit=robot.velocity_limit,
            task_rows=(np.array(hard_rows, dtype=int), np.array(soft_rows, dtype=int)),
            closure_rows=closure_rows,
            errors=task_slices,
            closure=closure_slice,
            closure_at=qp.offset("errors") + int(closure_slice.start or 0),
            row_slices=row_slices,
            chain_columns=chain_columns,
        )

    def adopt(self, previous: Assembly | None) -> None:
        """Make this layout the terms' (again, for a cached one): each term's error becomes a view
        into its ``errors``, holding the value it had (``previous``'s closure error too when there is
        no closure term)."""
        errors = self.errors
        for term, sl in self._error_slices:
            if isinstance(term, Task):
                errors[sl] = term._error
                term._error = errors[sl]
            else:
                errors[sl] = term.error
                term.error = errors[sl]
        if self.closure is None and previous is not None:
            self.closure_error[:] = previous.closure_error

    def fill(self, chain: ClosedChain, dt: float, inside: bool) -> None:
        """Every term's rows and the velocity box, from the updated chain (``inside``: the last q
        was inside its limits, so the bounds cannot cross)."""
        for fill, J, v in self._task_fills:
            fill(chain, dt, J, v)
        for rows, C, b in self._equality_fills:
            rows(chain, dt, C, b, b)
        for rows, C, lo, hi in self._row_fills:
            rows(chain, dt, C, lo, hi)
        if dt != self.box_dt[0]:
            self.base_box(dt)
        boxes = self.dynamic_boxes
        lb, ub = self.lb, self.ub
        if boxes:
            boxes[0].bounds_from(chain, dt, self._base_box, self._box)
            for c in boxes[1:]:
                c.bounds(chain, dt, lb, ub)
        else:
            lb[:] = self.base_lb
            ub[:] = self.base_ub
        if not inside and (crossed := lb > ub).any():
            # q outside its range faster than the velocity bound can bring it back
            value = np.where(lb < 0.0, lb, ub)
            lb[crossed] = value[crossed]
            ub[crossed] = value[crossed]

    def base_box(self, dt: float) -> None:
        """The trust region ±δ/dt folded into the constant boxes, once per dt."""
        self.box_dt[0] = dt
        if self.max_step is not None:
            np.maximum(self.const_lb, -self.max_step / dt, out=self.base_lb)
            np.minimum(self.const_ub, self.max_step / dt, out=self.base_ub)

    def progress(self, qdot: np.ndarray) -> tuple[float, float]:
        """How fast ``qdot`` takes the damped soft tasks towards their references as they stand,
        from this step's fill: r = Σ eᵀW J q̇ (task unit²/s: −d/dt of ½ Σ eᵀWe for fixed
        references), and E = Σ eᵀWe (the controller's adaptive damping reads both)."""
        rows = self.progress_rows
        if not len(rows):
            return 0.0, 0.0
        e, J = self._progress_e, self._progress_J
        np.take(self.errors, self._progress_errors, out=e)
        np.take(self.Js[:, : self.nq], rows, axis=0, out=J)
        We = self._progress_w * e
        return float(We @ (J @ qdot)), float(We @ e)

    def cost(self, nu: float = 1.0) -> None:
        """H = Σ w Jᵀ J + (λ + ν μ) I and f = −Σ w Jᵀ v* from the soft rows (λ I as √λ I rows; μ the
        tasks' Levenberg-Marquardt damping, ν its adaptive factor: see the controller)."""
        qp = self.qp
        np.multiply(self.Js, self._sw_rows, out=self._Jw)
        np.multiply(self.vs, self._neg_sw, out=self._vw)
        JwT = self._Jw.T
        JwT.dot(self._Jw, out=qp.H)  # ndarray methods skip numpy's dispatch layer: faster here
        JwT.dot(self._vw, out=qp.f)
        if self._sr_only is not None:  # + μ_s I
            e, c = self._sr_only
            self._H_diagonal += nu * (c * math.sqrt(e.dot(e)))
        elif self.damping_terms:  # + μ I (errors from this step's fill)
            mu = 0.0
            for e, lm_weight, sr_weight in self.damping_terms:
                if lm_weight is not None:  # lm_damping · eᵀWe
                    mu += float((e * e).dot(lm_weight))
                if type(sr_weight) is float:  # sr_damping · w ‖e‖
                    mu += sr_weight * math.sqrt(e.dot(e))
                else:  # sr_damping · √(w_max eᵀWe)
                    mu += math.sqrt(float((e * e).dot(sr_weight)))
            self._H_diagonal += nu * mu


def judged(assembly: Assembly, rate: float, energy: float, dt: float) -> bool:
    """Whether a step of progress rate ``rate`` at errors ``energy`` (:meth:`Assembly.progress`)
    moved the damped tasks enough to be judged by the adaptive damping: errors above rounding
    (:data:`ERROR_FLOOR`) and |r| dt above :data:`PROGRESS_FLOOR` of them."""
    return energy > assembly.progress_energy_floor and abs(rate) * dt > PROGRESS_FLOOR * energy


def _split(task: Task) -> tuple[np.ndarray, np.ndarray]:
    """The rows a hard task keeps as equalities and the rows it has yielded to the cost."""
    rows = np.arange(task.dim)
    soft = rows[task.yields] if task.yields is not None else rows[:0]
    return np.setdiff1d(rows, soft), soft


def _rows(
    split: dict[int, tuple[np.ndarray, np.ndarray]], task: Task, part: int
) -> slice | np.ndarray:
    """A task's rows in its hard (``part`` 0) or soft (1) block: all of them unless it is split."""
    return split[id(task)][part] if id(task) in split else slice(0, task.dim)


class _SplitFill:
    """The fill of a task split between the equalities and the cost: its rows into a buffer of its
    own, then each part to its block (only while a conflict has it split)."""

    def __init__(self, task: Task, parts: list[Part], nq: int) -> None:
        self.task = task
        self.parts = parts
        self.J = np.zeros((task.dim, nq))
        self.v = np.zeros(task.dim)

    def __call__(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        self.task.fill(chain, dt, J, v)
        for J_part, v_part, rows in self.parts:
            J_part[:] = J[rows]
            v_part[:] = v[rows]
