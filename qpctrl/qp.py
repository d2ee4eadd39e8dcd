"""The QP of one control step and the backends that solve it.

    min_x  ½ xᵀ H x + fᵀ x
    s.t.   A x = b                 (loop closure, hard tasks)
           l ≤ C x ≤ u             (link half-spaces)
           lb ≤ x ≤ ub             (joint position limits as velocity bounds, velocity bounds)

x = q̇ of the whole closed chain. Every qpsolvers backend installed here is available by its name
(``proxqp``, ``osqp``, ``daqp``, ``quadprog``, ``clarabel``, ``piqp``) through qpsolvers' uniform call.
Two persistent fast paths skip qpsolvers' conversions: ``daqp-direct`` (one ``daqp.Model`` that reads
the QP's own arrays in place, warm-started with the previous active set) and ``proxqp-dense`` (one
reused proxsuite dense solver, warm-started with the previous solution).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import qpsolvers
from scipy import sparse
from scipy.linalg.lapack import dgesv as _dgesv

#: qpsolvers backends that install as wheels here, and the tight tolerances we run them with.
QPSOLVERS_BACKENDS: dict[str, dict[str, float | int | bool]] = {
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0, "mu_eq": 1e-4, "mu_in": 1e-2},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 200000},
    "daqp": {},
    "quadprog": {},
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "piqp": {"eps_abs": 1e-9, "eps_rel": 1e-10, "preconditioner_scale_cost": True},
}
FAST_BACKENDS = ("daqp-direct", "proxqp-dense")
_SPARSE_BACKENDS = ("osqp", "clarabel")
#: backends given the objective scaled to a unit largest diagonal (the same minimiser): with hard
#: tasks H can be the damping λ I alone, 1e-6, on which piqp stalls at its iteration limit; proxqp
#: on the other hand reports some scaled problems infeasible, so the others keep theirs
_SCALED_COST_BACKENDS = ("piqp",)
_BIG = 1e20  # stands for ±inf where a backend wants finite bounds


def available_solvers() -> list[str]:
    """Backend names usable here: the fast paths, then qpsolvers' installed backends."""
    installed = set(qpsolvers.available_solvers)
    fast = [name for name in FAST_BACKENDS if name.split("-")[0] in installed]
    return fast + [name for name in QPSOLVERS_BACKENDS if name in installed]


class QP:
    """Preallocated arrays of the step's QP, filled in place by the controller.

    The rows [C; A] share one matrix and the bounds [lb; l; b] / [ub; u; b] two vectors, laid out as
    daqp takes them (simple bounds first, then the rows, the equalities last), so the fast path passes
    them without copying. Call :meth:`sync` after writing ``b``. Every array, and the ``extra`` ones a
    caller asks for, lives in one buffer ``arena``: a step's QP is saved by one copy of it, and
    :meth:`view` reads any array back from such a copy.
    """

    def __init__(
        self, n: int, n_eq: int, n_in: int, extra: dict[str, tuple[int, ...]] | None = None
    ) -> None:
        self.n, self.n_eq, self.n_in = n, n_eq, n_in
        m = n + n_in + n_eq
        shapes: dict[str, tuple[int, ...]] = {
            "H": (n, n),
            "f": (n,),
            "rows": (n_in + n_eq, n),
            "upper": (m,),
            "lower": (m,),
            **(extra or {}),
        }
        self._offsets: dict[str, tuple[int, tuple[int, ...]]] = {}
        size = 0
        for name, shape in shapes.items():
            self._offsets[name] = (size, shape)
            size += -(-int(np.prod(shape, dtype=int)) // 8) * 8  # each array on a 64-byte boundary
        self.arena = aligned((size,))
        self.H = self.view("H")
        self.f = self.view("f")
        self.rows = self.view("rows")
        self.C = self.rows[:n_in]
        self.A = self.rows[n_in:]
        self.upper = self.view("upper")
        self.lower = self.view("lower")
        self.ub, self.u, self.b = self.upper[:n], self.upper[n : n + n_in], self.upper[n + n_in :]
        self.lb, self.l, self._b = self.lower[:n], self.lower[n : n + n_in], self.lower[n + n_in :]
        self._kkt: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def view(self, name: str, arena: np.ndarray | None = None) -> np.ndarray:
        """The array ``name`` in ``arena`` (default: the live one; or a saved copy of it)."""
        start, shape = self._offsets[name]
        buf = self.arena if arena is None else arena
        return buf[start : start + int(np.prod(shape, dtype=int))].reshape(shape)

    def kkt_workspace(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A square matrix, a vector and an identity of size n + n_eq + n_in (for :func:`polish`),
        allocated once."""
        if self._kkt is None:
            size = self.n + self.n_eq + self.n_in
            self._kkt = (np.zeros((size, size)), np.zeros(size), np.eye(size))
        return self._kkt

    def sync(self) -> None:
        """Copy the equality right-hand side ``b`` to the lower bounds' copy of it."""
        self._b[:] = self.b


@dataclass
class Solution:
    """What a backend returns: ``x`` (None unless ``found``), a readable ``status``, iterations, and
    the solve time in seconds as measured around the backend call."""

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
    """Any qpsolvers backend by name, through ``qpsolvers.solve_problem`` (general, not the fastest)."""

    def __init__(self, name: str) -> None:
        if name not in qpsolvers.available_solvers:
            raise ValueError(
                f"solver: {name!r} is not installed; available: {', '.join(available_solvers())}"
            )
        self.name = name
        self.options: dict[str, Any] = dict(QPSOLVERS_BACKENDS.get(name, {}))
        if name == "proxqp":  # its equality-constrained initial guess ends some feasible steps as
            import proxsuite  # "primal infeasible"; a cold start solves them

            self.options["initial_guess"] = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        self._x: np.ndarray | None = None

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
        scaled = self.name in _SCALED_COST_BACKENDS and qp.n
        scale = float(np.abs(qp.H.diagonal()).max()) if scaled else 0.0
        scale = 1.0 / scale if scale > 0.0 and np.isfinite(scale) else 1.0
        P = qp.H * scale
        A_eq = A if qp.n_eq else None
        if (
            self.name in _SPARSE_BACKENDS
        ):  # they take CSC matrices; convert here, not with a warning
            P = sparse.csc_matrix(P)
            G = sparse.csc_matrix(G) if G is not None else None
            A_eq = sparse.csc_matrix(A_eq) if A_eq is not None else None
        f = qp.f * scale
        if self.name == "proxqp":  # fixed alignment: the same rounding from run to run
            P, f = _aligned_copy(np.asarray(P)), _aligned_copy(f)
            G = _aligned_copy(G) if G is not None else None
            h = _aligned_copy(h) if h is not None else None
            A_eq = _aligned_copy(A_eq) if A_eq is not None else None
        problem = qpsolvers.Problem(
            P=P,
            q=f,
            G=G,
            h=h,
            A=A_eq,
            b=b if qp.n_eq else None,
            lb=np.maximum(qp.lb, -_BIG) if np.isfinite(qp.lb).any() else None,
            ub=np.minimum(qp.ub, _BIG) if np.isfinite(qp.ub).any() else None,
        )
        start = time.perf_counter()
        try:
            sol = qpsolvers.solve_problem(
                problem, solver=self.name, initvals=self._x, **self.options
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
        if x is not None and self.name == "proxqp":
            x = polish(qp, x)  # deterministic from run to run
        self._x = x.copy() if x is not None else None
        return Solution(
            x, found, _qpsolvers_status(self.name, sol), _qpsolvers_iterations(sol), elapsed
        )


def aligned(shape: tuple[int, ...], alignment: int = 64) -> np.ndarray:
    """A zeroed float array whose data starts on an ``alignment``-byte boundary. Vectorised solvers
    (proxsuite) round differently with the address of their inputs: fixed alignment makes their
    results the same from run to run."""
    n = int(np.prod(shape, dtype=int))
    buf = np.zeros(n + alignment // 8)
    offset = (-buf.ctypes.data % alignment) // 8
    return buf[offset : offset + n].reshape(shape)


def _aligned_copy(M: np.ndarray) -> np.ndarray:
    out = aligned(M.shape)
    out[...] = M
    return out


def polish(qp: QP, x: np.ndarray, tol: float = 1e-7) -> np.ndarray:
    """Re-solve the QP's KKT system on the active set found in ``x``, with numpy.

    Bounds with x within ``tol`` of them are held there, rows of C within ``tol`` of a bound hold with
    equality, like A x = b. One square system of fixed size n + n_eq + n_in gives x and the
    multipliers: a free variable's row is stationarity, (H x + f + Aᵀλ + Cᵀμ)_i = 0; a fixed one's
    is x_i = bound; an active row of C is C_j x = bound and an inactive one μ_j = 0. The result is
    deterministic for the same inputs (the proxsuite backends round differently from run to run)
    and as accurate as LAPACK; x is returned unchanged if the system is singular or its solution
    leaves a bound, or lands elsewhere than x (another active set).
    """
    n, n_eq, n_in = qp.n, qp.n_eq, qp.n_in
    K, g, eye = qp.kkt_workspace()
    e, c = n + n_eq, n + n_eq + n_in
    at_lb = x <= qp.lb + tol
    at_ub = x >= qp.ub - tol
    fixed = at_lb | at_ub
    K[n:, n:] = 0.0
    K[:n, :n] = qp.H
    K[:n, n:e] = qp.A.T
    K[n:e, :n] = qp.A
    K[:n, e:] = qp.C.T
    K[e:, :n] = qp.C
    np.negative(qp.f, out=g[:n])
    g[n:e] = qp.b
    hold = np.zeros(c, dtype=bool)
    hold[:n] = fixed
    np.copyto(g[:n], np.where(at_lb, qp.lb, qp.ub), where=fixed)
    if n_in:
        cx = qp.C @ x
        low = np.isfinite(qp.l) & (cx <= qp.l + tol)
        high = np.isfinite(qp.u) & (cx >= qp.u - tol)
        g[e:] = np.where(low, qp.l, np.where(high, qp.u, 0.0))
        hold[e:] = ~(low | high)  # inactive rows: their multiplier is zero
    np.copyto(K, eye, where=hold[:, None])
    _, _, sol, info = _dgesv(K, g, overwrite_a=True)  # LAPACK's LU solve, without numpy's checks
    if info != 0:  # singular
        return x
    out = sol[:n]
    if not math.isfinite(out.dot(out)) or (out < qp.lb - tol).any() or (out > qp.ub + tol).any():
        return x
    if n_in:
        cout = qp.C @ out
        if (cout < qp.l - tol).any() or (cout > qp.u + tol).any():
            return x
    if np.abs(out - x).max() > 1e-3 * max(1.0, float(np.abs(x).max())):
        return x  # a different active set: keep the solver's answer
    return out.copy()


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
            if isinstance(value, (int, np.integer)):
                return int(value)
    return -1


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

        for field in ("H", "f", "rows", "upper", "lower"):
            array = getattr(qp, field)
            if not (array.flags.c_contiguous and array.dtype == np.float64):
                raise ValueError(
                    f"daqp-direct: QP.{field} must be C-contiguous float64 (shared in place)"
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


class ProxqpDense(Backend):
    """One proxsuite dense solver reused across steps (``update`` then ``solve``), warm-started with
    the previous solution; box constraints handled natively."""

    name = "proxqp-dense"

    def __init__(self, qp: QP, eps_abs: float = 1e-10) -> None:
        import proxsuite

        self._proxqp = proxsuite.proxqp
        self.solver = proxsuite.proxqp.dense.QP(qp.n, qp.n_eq, qp.n_in, True)
        self.solver.settings.eps_abs = eps_abs
        self.solver.settings.eps_rel = 0.0
        self.solver.settings.eps_primal_inf = 1e-12  # the default 1e-4 flags feasible steps
        self.solver.settings.eps_dual_inf = 1e-12
        self.solver.settings.verbose = False
        self._warm = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._cold = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        self.solver.settings.initial_guess = self._cold
        self._initialised = False
        self._lb = aligned((qp.n,))  # aligned inputs: the same rounding from run to run
        self._ub = aligned((qp.n,))
        self._l = aligned((qp.n_in,))
        self._u = aligned((qp.n_in,))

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
        self.solver.solve()
        info = self.solver.results.info
        found = info.status == self._proxqp.QPSolverOutput.PROXQP_SOLVED
        if not found and self.solver.settings.initial_guess == self._warm:
            # a warm start from a distant previous solution can end in a false infeasibility: retry cold
            self.solver.settings.initial_guess = self._cold
            self.solver.solve()
            info = self.solver.results.info
            found = info.status == self._proxqp.QPSolverOutput.PROXQP_SOLVED
        self.solver.settings.initial_guess = self._warm if found else self._cold
        elapsed = time.perf_counter() - start
        status = "solved" if found else str(info.status).rsplit(".", 1)[-1].lower()
        x = self.solver.results.x
        if found and not np.all(np.isfinite(x)):
            found, status = False, "non-finite solution"
        x_out = polish(qp, np.array(x)) if found else None  # deterministic from run to run
        return Solution(x_out, found, status, int(info.iter), elapsed)


def make_backend(name: str, qp: QP) -> Backend:
    """A backend by name for problems shaped like ``qp``."""
    if name == "daqp-direct":
        return DaqpDirect(qp)
    if name == "proxqp-dense":
        return ProxqpDense(qp)
    if name in QPSOLVERS_BACKENDS:
        return QpsolversBackend(name)
    raise ValueError(
        f"solver: unknown solver {name!r}; available: {', '.join(available_solvers())}, reference"
    )
