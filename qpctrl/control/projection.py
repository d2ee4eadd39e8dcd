"""The end of a fast step projected back onto a hard equality constraint (the loop closure, see
:class:`~qpctrl.constraints.LoopClosure`).

Newton's method on the geometric constraint (000 eq. 3) at the step's end q⁺ = q + q̇ dt: while the
miss m (the constraint's :meth:`~qpctrl.constraints.Constraint.miss`: e(q⁺) − (1 − gain) e for the
closure) exceeds the constraint's tolerance,

    δ = argmin ½‖δ‖²  s.t.  J(q⁺) δ = −m,   J_k δ = 0 (the other hard rows),
                            lb dt ≤ q̇ dt + δ ≤ ub dt,   l dt ≤ C (q̇ dt + δ) ≤ u dt (hard rows)

and q⁺ += δ: the least joint motion that closes the loop, within the step's own position limits,
velocity bounds and hard half-spaces. A δ infeasible with the other hard rows, or one that does not
reduce the miss, is replaced by the one without them; no δ that helps ends the projection.
"""

from __future__ import annotations

import math

import numpy as np

from qpctrl.constraints import Constraint
from qpctrl.kinematics import ClosedChain

from .assembly import Assembly
from .qp import QP
from .solvers import Backend, make_backend


class Projection:
    """The projection QPs for one layout of a controller's QP onto one of its hard equality
    constraints (the first rows of A), solved with the backend ``solver``."""

    def __init__(self, assembly: Assembly, constraint: Constraint, solver: str) -> None:
        qp = assembly.qp
        if not assembly.equalities or assembly.equalities[0] is not constraint:
            raise ValueError(
                f"projection: {constraint.name!r} must be the first hard equality of the QP"
            )
        self.constraint = constraint
        self.nq = n = assembly.nq
        m = constraint.dim
        self.n_in = sum(c.dim for c, *_ in assembly.rows if c.hard)  # hard rows first in C
        sizes = [qp.n_eq, m] if qp.n_eq > m else [m]  # with the other hard rows, then without
        self.problems: list[tuple[QP, Backend]] = []
        for n_eq in sizes:
            P = QP(n, n_eq, self.n_in)
            P.H[:] = np.eye(n)
            backend = make_backend(solver, P)
            assert backend is not None
            self.problems.append((P, backend))
        self._J = np.zeros((m, n))  # at the current end of the step
        self._J_try = np.zeros((m, n))  # at a trial end

    def project(
        self, chain: ClosedChain, qp: QP, q: np.ndarray, qdot: np.ndarray, dt: float
    ) -> tuple[np.ndarray, int]:
        """The q̇ (within ``qp``'s bounds) whose step from ``q`` ends on the constraint, and the
        projection solves' iterations."""
        c, m, n, n_in = self.constraint, self.constraint.dim, self.nq, self.n_in
        lb, ub = qp.lb[:n], qp.ub[:n]
        C, lo, hi = qp.C[:n_in, :n], qp.l[:n_in], qp.u[:n_in]
        for P, _ in self.problems:  # this step's other hard rows and hard link rows
            P.A[m:] = qp.A[m : P.n_eq, :n]
            P.C[:] = C
        J, J_try = self._J, self._J_try
        q_next = qdot * dt
        q_next += q
        miss = c.miss(chain, q_next, J).copy()
        worst = float(np.abs(miss).max())
        iterations = 0
        for _ in range(c.max_corrections):
            if worst <= c.tolerance:
                break
            step = q_next - q
            accepted = False
            for P, backend in self.problems:
                P.A[:m] = J
                np.negative(miss, out=P.b[:m])
                np.subtract(lb * dt, step, out=P.lb)
                np.subtract(ub * dt, step, out=P.ub)
                np.minimum(P.lb, 0.0, out=P.lb)  # δ = 0 inside (rounding of lb dt − q̇ dt)
                np.maximum(P.ub, 0.0, out=P.ub)
                if n_in:
                    done = C @ step
                    np.subtract(lo * dt, done, out=P.l)
                    np.subtract(hi * dt, done, out=P.u)
                    np.minimum(P.l, 0.0, out=P.l)
                    np.maximum(P.u, 0.0, out=P.u)
                sol = backend.solve(P)
                if not (sol.found and sol.x is not None and math.isfinite(sol.x.dot(sol.x))):
                    continue
                iterations += sol.iterations
                candidate = (step + sol.x) / dt
                np.maximum(candidate, lb, out=candidate)
                np.minimum(candidate, ub, out=candidate)
                q_try = candidate * dt
                q_try += q
                miss_try = c.miss(chain, q_try, J_try)
                if float(np.abs(miss_try).max()) < worst:  # Newton's step helped: take it
                    qdot, q_next, accepted = candidate, q_try, True
                    miss[:] = miss_try
                    worst = float(np.abs(miss).max())
                    J[:] = J_try
                    break
            if not accepted:
                break  # no step within the bounds closes it further: the step stays as it is
        return qdot, iterations
