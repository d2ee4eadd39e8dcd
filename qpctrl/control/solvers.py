"""The backends that solve the step's QP, and the one registry of solver names.

Every name a user can give (``Controller(solver=...)``, ``--solver``, the UI's list, the conflict
diagnosis' fallbacks) is an entry of :data:`REGISTRY`: the two persistent fast paths, every qpsolvers
backend that installs as a wheel here, and ``"reference"``, the pseudoinverse law of 000 eq. (33)-(34)
(no backend: the controller computes it). Adding a backend touches this file only: a qpsolvers
backend is one entry with its options; a fast path is a :class:`Backend` subclass and its entry.

- ``daqp-direct``: one ``daqp.Model`` that reads the QP's own arrays in place, warm-started with the
  previous active set;
- ``proxqp-dense``: one reused proxsuite dense solver, warm-started with the previous solution;
- ``proxqp``, ``osqp``, ``daqp``, ``quadprog``, ``clarabel``, ``piqp``: through
  ``qpsolvers.solve_problem`` (general, not the fastest), at tight tolerances.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from qpctrl.checks import suggestion

from .qp import QP, aligned, aligned_copy, polish

if TYPE_CHECKING:
    import qpsolvers

REFERENCE = "reference"
_BIG = 1e20  # stands for ±inf where a backend wants finite bounds


@dataclass(frozen=True)
class SolverEntry:
    """One solver name.

    ``kind``: ``"fast"`` (a persistent :class:`Backend` of its own), ``"qpsolvers"`` (through
    qpsolvers' uniform call) or ``"reference"``. ``requires``: the qpsolvers backend that must be
    installed. ``options``: the backend's settings (tight tolerances). ``sparse``: it takes CSC
    matrices. ``scaled_cost``: it gets an objective whose largest diagonal is below 1 scaled up to 1
    (the same minimiser; piqp stalls on H = λI = 1e-6 I, while proxqp reports some scaled problems
    infeasible).
    ``polish``: its answer is polished on its active set (:func:`~qpctrl.control.qp.polish`) from
    aligned inputs, so that it is the same from run to run (proxsuite's vectorised kernels round
    with the addresses of their inputs). ``diagnosis``: used, in registry order, by the conflict
    diagnosis (a feasible but nearly singular QP). ``rescue``: settings of a second, cold attempt
    when the first fails, on the cost divided by its largest entry (:func:`cost_scale`): a softened
    task's weight makes f reach 1e3, where an absolute tolerance of 1e-10 asks for 13 digits of the
    dual residual; proxqp then stops at its iteration limit or calls a feasible QP infeasible, and
    osqp at its iteration limit (the robustness sweep's failures; the rescued answer is polished or
    the backend's own polish, so only the failing steps change). ``box_rescue``: then
    :class:`ProxqpRescue` (proxsuite with its own box constraints, the bounds qpsolvers turns into
    rows, at eps_abs 1e-9 then 1e-7, polished).
    """

    name: str
    kind: str
    requires: str = ""
    options: dict[str, Any] = field(default_factory=dict)
    sparse: bool = False
    scaled_cost: bool = False
    polish: bool = False
    diagnosis: bool = False
    rescue: dict[str, Any] | None = None
    box_rescue: bool = False
    description: str = ""
    factory: Callable[[QP], Backend] | None = field(default=None, repr=False)

    @property
    def installed(self) -> bool:
        if not self.requires:
            return True
        import qpsolvers  # 0.5 s with the backends and scipy.sparse: not at `import qpctrl`

        return self.requires in qpsolvers.available_solvers


@dataclass
class Solution:
    """What a backend returns: ``x`` (None unless ``found``), a readable ``status``, iterations (0
    where the backend does not report them), and the solve time in seconds as measured around the
    backend call."""

    x: np.ndarray | None
    found: bool
    status: str
    iterations: int
    solve_time: float


class Backend:
    name: str = ""

    def solve(self, qp: QP) -> Solution:
        raise NotImplementedError


class QpsolversBackend(Backend):
    """Any qpsolvers backend of the registry, through ``qpsolvers.solve_problem``."""

    def __init__(self, name: str) -> None:
        entry = solver_entry(name)
        if entry.kind != "qpsolvers":
            raise ValueError(f"solver: {name!r} is not a qpsolvers backend")
        if not entry.installed:
            raise ValueError(
                f"solver: {name!r} is not installed; available: {', '.join(available_solvers())}"
            )
        self.name = name
        self.entry = entry
        self.options: dict[str, Any] = dict(entry.options)
        if name == "proxqp":  # its equality-constrained initial guess ends some feasible steps as
            import proxsuite  # "primal infeasible"; a cold start solves them

            self.options["initial_guess"] = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        self._x: np.ndarray | None = None
        self._box_rescue: ProxqpRescue | None = None

    def solve(self, qp: QP) -> Solution:
        qp.sync()
        # equilibrate the rows (J_c mixes metres and radians): same solution, better conditioned
        # problem; piqp stalls on the unscaled closure rows
        A, b = _equilibrate(qp.A, qp.b)
        C, u = _equilibrate(qp.C, qp.u)
        _, lo = _equilibrate(qp.C, qp.l)
        rows_u = np.isfinite(u)
        rows_l = np.isfinite(lo)
        G = np.vstack((C[rows_u], -C[rows_l])) if qp.n_in else None
        h = np.concatenate((u[rows_u], -lo[rows_l])) if qp.n_in else None
        if G is not None and G.shape[0] == 0:
            G = h = None
        entry = self.entry
        scaled = entry.scaled_cost and qp.n
        scale = float(np.abs(qp.H.diagonal()).max()) if scaled else 0.0
        # up to a unit largest diagonal (H = λI alone: 1e-6), never down (a heavy soft row's
        # weight would then shrink the rest of the cost below the backend's tolerance)
        scale = 1.0 / scale if 0.0 < scale < 1.0 else 1.0
        sol = self._attempt(qp, scale, A, b, G, h, self._x, self.options)
        if not sol.found and entry.rescue is not None:  # cold, on the normalised cost
            again = self._attempt(
                qp, cost_scale(qp), A, b, G, h, None, {**self.options, **entry.rescue}
            )
            again.iterations += max(sol.iterations, 0)
            again.solve_time += sol.solve_time
            if again.found:
                sol = again
        if not sol.found and entry.box_rescue:
            if self._box_rescue is None:
                self._box_rescue = ProxqpRescue(qp)
            start = time.perf_counter()
            x, iterations = self._box_rescue.solve(qp)
            if x is not None:
                sol = Solution(x, True, "solved", max(sol.iterations, 0) + iterations,
                               sol.solve_time + time.perf_counter() - start)  # fmt: skip
        self._x = sol.x.copy() if sol.x is not None else None
        return sol

    def _attempt(
        self,
        qp: QP,
        scale: float,
        A: np.ndarray,
        b: np.ndarray,
        G: np.ndarray | None,
        h: np.ndarray | None,
        initvals: np.ndarray | None,
        options: dict[str, Any],
    ) -> Solution:
        """One call of the backend on the equilibrated rows and the cost times ``scale``."""
        import qpsolvers  # loaded by `installed` already (see there)
        from scipy import sparse

        entry = self.entry
        P = qp.H * scale
        A_eq = A if qp.n_eq else None
        if entry.sparse:  # they take CSC matrices; convert here, not with a warning
            P = sparse.csc_matrix(P)
            G = sparse.csc_matrix(G) if G is not None else None
            A_eq = sparse.csc_matrix(A_eq) if A_eq is not None else None
        f = qp.f * scale
        if entry.polish:  # fixed alignment: the same rounding from run to run
            P, f = aligned_copy(np.asarray(P)), aligned_copy(f)
            G = aligned_copy(G) if G is not None else None
            h = aligned_copy(h) if h is not None else None
            A_eq = aligned_copy(A_eq) if A_eq is not None else None
        problem = qpsolvers.Problem(
            P=P,
            q=f,
            G=G,
            h=h,
            A=A_eq,
            b=b if qp.n_eq else None,
            # infinite bounds as they are (slack variables): every backend takes ±inf, and piqp
            # stalls at its iteration limit on ±1e20 stand-ins
            lb=qp.lb if np.isfinite(qp.lb).any() else None,
            ub=qp.ub if np.isfinite(qp.ub).any() else None,
        )
        start = time.perf_counter()
        try:
            with warnings.catch_warnings():  # its words reach the user through the status
                warnings.simplefilter("ignore")
                sol = qpsolvers.solve_problem(
                    problem, solver=self.name, initvals=initvals, **options
                )
        except Exception as exc:  # a backend's own error: keep its words
            return Solution(
                None,
                False,
                f"{self.name} raised {type(exc).__name__}: {exc}",
                -1,
                time.perf_counter() - start,
            )
        elapsed = time.perf_counter() - start
        found = bool(sol.found) and sol.x is not None and bool(np.all(np.isfinite(sol.x)))
        x = np.asarray(sol.x, dtype=float) if found else None
        if x is not None and entry.polish:
            x = polish(qp, x)  # deterministic from run to run
        return Solution(
            x, found, _qpsolvers_status(self.name, sol), _qpsolvers_iterations(sol), elapsed
        )


def cost_scale(qp: QP) -> float:
    """1 / the cost's largest entry (of H and f) when it is above 1, else 1: the same minimiser,
    a cost of unit size for an absolute tolerance."""
    size = max(float(np.abs(qp.H).max(initial=0.0)), float(np.abs(qp.f).max(initial=0.0)))
    return 1.0 / size if size > 1.0 else 1.0


def _equilibrate(M: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of M and rhs divided by the rows' Euclidean norms (zero rows left alone)."""
    if M.shape[0] == 0:
        return M, rhs
    norms = np.linalg.norm(M, axis=1)
    scale = np.where(norms > 0.0, 1.0 / np.where(norms > 0.0, norms, 1.0), 1.0)
    return M * scale[:, None], rhs * scale


def _qpsolvers_status(name: str, sol: qpsolvers.Solution) -> str:
    info = sol.extras.get("info") if isinstance(sol.extras, dict) else None
    status = getattr(info, "status", None) if info is not None else None
    if status is None and isinstance(sol.extras, dict):
        status = sol.extras.get("status", sol.extras.get("exitflag"))
    if sol.found:
        return "solved"
    return f"{name}: {status}" if status is not None else f"{name}: no solution"


def _qpsolvers_iterations(sol: qpsolvers.Solution) -> int:
    extras = sol.extras if isinstance(sol.extras, dict) else {}
    info = extras.get("info")
    for source in (info, extras):
        if source is None:
            continue
        for key in ("iter", "iterations", "iter_count"):
            value = source.get(key) if isinstance(source, dict) else getattr(source, key, None)
            if isinstance(value, np.ndarray) and value.size:  # quadprog: [iterations, inactive]
                value = value.flat[0]
            if isinstance(value, (int, np.integer)):
                return int(value)
    return 0  # the backend does not say (clarabel)


_DAQP_STATUS = {
    1: "solved",
    2: "solved (soft constraints violated)",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "non-convex",
    -6: "overdetermined initial working set",
}


class DaqpDirect(Backend):
    """daqp's dual active-set solver on the QP's own arrays, through one persistent ``daqp.Model``
    (simple bounds first, then the rows of C, then the equalities with ``sense`` 5).

    ``Model.setup`` keeps typed memoryviews of the arrays it is given, and for C-contiguous float64
    arrays those are the arrays themselves: the solver's problem points at the QP's H, f, rows and
    bounds, which the controller rewrites in place. Each step then calls ``update(H=...)``, which
    refreshes the whole factorisation (R⁻¹, then M = A R⁻¹, v and d, all read through those
    pointers), and ``solve``, warm-started with the last active set: no conversion, no copy, no
    allocation but the returned x. A failed solve sets the model up afresh at the next call.
    """

    name = "daqp-direct"

    def __init__(self, qp: QP) -> None:
        import daqp

        for name in ("H", "f", "rows", "upper", "lower"):
            array = getattr(qp, name)
            if not (array.flags.c_contiguous and array.dtype == np.float64):
                raise ValueError(
                    f"daqp-direct: QP.{name} must be C-contiguous float64 (shared in place)"
                )
        self._model = daqp.Model()
        self._ready = False
        self.sense = np.zeros(qp.n + qp.n_in + qp.n_eq, dtype=np.intc)
        self.sense[qp.n + qp.n_in :] = 5
        self._solution = Solution(None, False, "", 0, 0.0)  # reused: read before the next solve

    def solve(self, qp: QP) -> Solution:
        qp.sync()
        clock = time.perf_counter
        start = clock()
        model = self._model
        if self._ready:
            flag = model.update(H=qp.H)  # every array is read in place: refresh all of the LDP
        else:
            self.sense[: qp.n + qp.n_in] = 0  # a cold start: no constraint assumed active
            flag, _ = model.setup(qp.H, qp.f, qp.rows, qp.upper, qp.lower, self.sense)
        sol = self._solution
        if flag < 0:  # found before iterating: crossed bounds, H not positive definite
            sol.found, sol.x, sol.iterations = False, None, 0
            sol.status = _DAQP_STATUS.get(int(flag), f"daqp exit flag {flag}")
            self._ready = False
            sol.solve_time = clock() - start
            return sol
        x, _, flag, info = model.solve()
        elapsed = clock() - start
        sol.found = found = flag == 1 or flag == 2
        self._ready = found
        sol.x = x if found else None
        sol.status = (
            "solved" if flag == 1 else _DAQP_STATUS.get(int(flag), f"daqp exit flag {flag}")
        )
        sol.iterations = info["iterations"]
        sol.solve_time = elapsed
        return sol


class ProxqpRescue:
    """The rescue of a failed proxqp solve: proxsuite's dense solver with its own box constraints
    (qpsolvers passes the bounds as rows), cold, on the cost divided by its largest entry
    (:func:`cost_scale`) and the equilibrated equalities, with proxqp's proximal parameters
    (μ_eq 1e-4, μ_in 1e-2), at eps_abs 1e-9 and, failing that, 1e-7; the answer polished on its
    active set (:func:`~qpctrl.control.qp.polish`). On the robustness sweep's failures proxqp
    (through qpsolvers) and proxqp-dense stopped at a false primal infeasibility or the iteration
    limit; these settings found the minimiser on each (tests/test_solvers.py), in at most 7 outer
    and 9 iterations in all.

    Most calls are on QPs that are infeasible indeed (a softened step's hard attempt, the target out
    of reach): the rescue has to fail there, and with its infeasibility tolerance of 1e-12 it ran to
    proxsuite's default 10 000 outer iterations (0.1 s a call, 28 s of a 150-step run of the
    sweep's passive grasp; an iteration costs some 10 µs on these 12-variable QPs). It stops at
    ``MAX_ITER`` outer iterations a tolerance, each of at most ``MAX_ITER_IN`` inner ones: 3× and
    5× what its successes took (3 ms a failing call); the sweep's rows are the same
    (docs/reliability.md).
    """

    TOLERANCES = (1e-9, 1e-7)
    MAX_ITER = 20
    MAX_ITER_IN = 50

    def __init__(self, qp: QP) -> None:
        import proxsuite

        self._proxqp = proxsuite.proxqp
        self.solver = proxsuite.proxqp.dense.QP(qp.n, qp.n_eq, qp.n_in, True)
        settings = self.solver.settings
        settings.eps_rel = 0.0
        settings.eps_primal_inf = settings.eps_dual_inf = 1e-12
        settings.verbose = False
        settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        settings.max_iter, settings.max_iter_in = self.MAX_ITER, self.MAX_ITER_IN

    def solve(self, qp: QP) -> tuple[np.ndarray | None, int]:
        """The polished minimiser (None if not found) and the iterations spent."""
        qp.sync()
        scale = cost_scale(qp)
        H, f = aligned_copy(qp.H * scale), aligned_copy(qp.f * scale)
        A, b = (aligned_copy(m) for m in _equilibrate(qp.A, qp.b)) if qp.n_eq else (None, None)
        C, u = _equilibrate(qp.C, qp.u)
        _, lo = _equilibrate(qp.C, qp.l)
        C_in = aligned_copy(C) if qp.n_in else None
        lower = aligned_copy(np.maximum(lo, -_BIG)) if qp.n_in else None
        upper = aligned_copy(np.minimum(u, _BIG)) if qp.n_in else None
        lb, ub = aligned_copy(np.maximum(qp.lb, -_BIG)), aligned_copy(np.minimum(qp.ub, _BIG))
        iterations = 0
        for eps in self.TOLERANCES:
            self.solver.settings.eps_abs = eps
            self.solver.init(H, f, A, b, C_in, lower, upper, lb, ub, mu_eq=1e-4, mu_in=1e-2)
            self.solver.solve()
            iterations += int(self.solver.results.info.iter)
            x = np.array(self.solver.results.x)
            if (self.solver.results.info.status == self._proxqp.QPSolverOutput.PROXQP_SOLVED
                    and np.all(np.isfinite(x))):  # fmt: skip
                return polish(qp, x), iterations
        return None, iterations


class ProxqpDense(Backend):
    """One proxsuite dense solver reused across steps (``update`` then ``solve``), warm-started with
    the previous solution; box constraints handled natively.

    Its infeasibility tolerance of 1e-12 (the default 1e-4 flags feasible steps) makes a QP that is
    infeasible indeed (a softened step's hard attempt) take 500 to 10 000 outer iterations before
    proxsuite says so (15 ms or more on the sweep's 12-variable 6-D poses); its solves that succeed
    took at most 15 outer and 24 iterations in all on the robustness sweep's runs. It stops at
    ``MAX_ITER`` outer iterations, each of at most ``MAX_ITER_IN`` inner ones (3× and 2× that): the
    same answers, a failing attempt 2 ms.
    """

    name = "proxqp-dense"
    MAX_ITER = 50
    MAX_ITER_IN = 50

    def __init__(self, qp: QP, eps_abs: float = 1e-10) -> None:
        import proxsuite

        self._proxqp = proxsuite.proxqp
        self.solver = proxsuite.proxqp.dense.QP(qp.n, qp.n_eq, qp.n_in, True)
        self.solver.settings.eps_abs = eps_abs
        self.solver.settings.eps_rel = 0.0
        self.solver.settings.eps_primal_inf = 1e-12  # the default 1e-4 flags feasible steps
        self.solver.settings.eps_dual_inf = 1e-12
        self.solver.settings.verbose = False
        self.solver.settings.max_iter, self.solver.settings.max_iter_in = (
            self.MAX_ITER,
            self.MAX_ITER_IN,
        )
        self._warm = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._cold = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        self.solver.settings.initial_guess = self._cold
        self._initialised = False
        self._lb = aligned((qp.n,))  # aligned inputs: the same rounding from run to run
        self._ub = aligned((qp.n,))
        self._l = aligned((qp.n_in,))
        self._u = aligned((qp.n_in,))
        self._rescue = ProxqpRescue(qp) if REGISTRY[self.name].box_rescue else None

    def solve(self, qp: QP) -> Solution:
        qp.sync()
        np.maximum(qp.lb, -_BIG, out=self._lb)
        np.minimum(qp.ub, _BIG, out=self._ub)
        np.maximum(qp.l, -_BIG, out=self._l)
        np.minimum(qp.u, _BIG, out=self._u)
        C = qp.C if qp.n_in else None
        lower = self._l if qp.n_in else None
        upper = self._u if qp.n_in else None
        A = qp.A if qp.n_eq else None
        b = qp.b if qp.n_eq else None
        start = time.perf_counter()
        if self._initialised:
            self.solver.update(qp.H, qp.f, A, b, C, lower, upper, self._lb, self._ub)
        else:
            self.solver.init(qp.H, qp.f, A, b, C, lower, upper, self._lb, self._ub)
            self._initialised = True
        solved = self._proxqp.QPSolverOutput.PROXQP_SOLVED
        self.solver.solve()
        info = self.solver.results.info
        status_out, iterations = info.status, int(info.iter)
        if status_out != solved and self.solver.settings.initial_guess == self._warm:
            # a warm start from a distant previous solution can end in a false infeasibility: retry cold
            self.solver.settings.initial_guess = self._cold
            self.solver.solve()
            status_out = self.solver.results.info.status
            iterations += int(self.solver.results.info.iter)
        x_rescued = None
        if status_out != solved and self._rescue is not None:  # the registry's rescue
            x_rescued, more = self._rescue.solve(qp)
            iterations += more
            if x_rescued is not None:
                status_out = solved
        found = status_out == solved
        self.solver.settings.initial_guess = self._warm if found else self._cold
        elapsed = time.perf_counter() - start
        status = "solved" if found else str(status_out).rsplit(".", 1)[-1].lower()
        if x_rescued is not None:  # (polished)
            return Solution(x_rescued, True, status, iterations, elapsed)
        x = self.solver.results.x
        if found and not np.all(np.isfinite(x)):
            found, status = False, "non-finite solution"
        x_out = polish(qp, np.array(x)) if found else None  # deterministic from run to run
        return Solution(x_out, found, status, iterations, elapsed)


def _entries() -> dict[str, SolverEntry]:
    tight_proxqp = {"eps_abs": 1e-10, "eps_rel": 0.0, "mu_eq": 1e-4, "mu_in": 1e-2}
    entries = [
        SolverEntry("daqp-direct", "fast", "daqp", factory=DaqpDirect,
                    description="daqp's dual active set on the QP's own arrays, warm-started"),
        SolverEntry("proxqp-dense", "fast", "proxqp", factory=ProxqpDense, polish=True,
                    box_rescue=True,
                    description="one reused proxsuite dense solver, warm-started, polished"),
        SolverEntry("proxqp", "qpsolvers", "proxqp", tight_proxqp, polish=True,
                    rescue={"eps_abs": 1e-9}, box_rescue=True,
                    description="proxsuite through qpsolvers, cold-started, polished"),
        SolverEntry("osqp", "qpsolvers", "osqp",
                    {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 200000},
                    sparse=True, rescue={}, description="ADMM at 1e-9 (1e-10 ends some steps inaccurate)"),
        SolverEntry("daqp", "qpsolvers", "daqp", diagnosis=True,
                    description="daqp through qpsolvers"),
        SolverEntry("quadprog", "qpsolvers", "quadprog", diagnosis=True,
                    description="Goldfarb-Idnani through qpsolvers"),
        SolverEntry("clarabel", "qpsolvers", "clarabel",
                    {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
                    sparse=True, diagnosis=True, description="interior point at 1e-10"),
        SolverEntry("piqp", "qpsolvers", "piqp",
                    {"eps_abs": 1e-9, "eps_rel": 1e-10, "preconditioner_scale_cost": True},
                    scaled_cost=True, description="proximal interior point at 1e-9"),
        SolverEntry(REFERENCE, "reference",
                    description="the pseudoinverse/null-space law of 000 eq. (33)-(34): no "
                    "inequalities"),
    ]  # fmt: skip
    return {e.name: e for e in entries}


#: every solver name, in the order they are offered
REGISTRY: dict[str, SolverEntry] = _entries()


def solver_entry(name: str) -> SolverEntry:
    """The registry entry of a solver name; ValueError with the closest names otherwise."""
    entry = REGISTRY.get(name) if isinstance(name, str) else None
    if entry is None:
        raise ValueError(
            f"solver: unknown solver {name!r}{suggestion(str(name), REGISTRY)}; available here: "
            f"{', '.join(available_solvers())}"
        )
    return entry


def available_solvers(reference: bool = True) -> list[str]:
    """Solver names usable here, in registry order (the fast paths first; ``"reference"`` last
    unless ``reference`` is False)."""
    return [
        e.name for e in REGISTRY.values() if e.installed and (reference or e.kind != "reference")
    ]


def check_solver(name: str, field_name: str = "solver") -> str:
    """``name`` if it is a solver usable here, else ValueError naming ``field_name``."""
    entry = REGISTRY.get(name) if isinstance(name, str) else None
    if entry is None or not entry.installed:
        what = "unknown" if entry is None else "not installed"
        raise ValueError(
            f"{field_name}: {what} solver {name!r}{suggestion(str(name), REGISTRY) if entry is None else ''}; "
            f"available here: {', '.join(available_solvers())}"
        )
    return name


def diagnosis_solvers() -> list[str]:
    """The qpsolvers backends the conflict diagnosis tries, in order (installed ones only)."""
    found = [e.name for e in REGISTRY.values() if e.diagnosis and e.installed]
    return found or available_solvers(reference=False)[-1:]


def make_backend(name: str, qp: QP) -> Backend | None:
    """A backend by name for problems shaped like ``qp`` (None for ``"reference"``)."""
    entry = REGISTRY[check_solver(name)]
    if entry.kind == "reference":
        return None
    if entry.factory is not None:
        return entry.factory(qp)
    return QpsolversBackend(name)
