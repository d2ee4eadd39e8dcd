"""The end of a fast step projected back onto the loop closure (see :class:`LoopClosure`).

Newton's method on the geometric constraint (000 eq. 3) at the step's end q⁺ = q + q̇ dt: while the
miss m = e(q⁺) − (1 − gain) e exceeds the closure's tolerance,

    δ = argmin ½‖δ‖²  s.t.  J_c(q⁺) δ = −m,   J_k δ = 0 (hard tasks),
                            lb dt ≤ q̇ dt + δ ≤ ub dt,   l dt ≤ C (q̇ dt + δ) ≤ u dt

and q⁺ += δ: the least joint motion that closes the loop, within the step's own position limits,
velocity bounds and half-spaces. A δ infeasible with the hard tasks' rows, or one that does not
reduce the miss, is replaced by the one without them; no δ that helps ends the projection.
"""

from __future__ import annotations

import math

import numpy as np

from qpctrl.closed_chain import ClosedChain
from qpctrl.constraints import LoopClosure
from qpctrl.qp import QP, Backend, make_backend


class ClosureProjection:
    """The projection QPs for one layout of a controller's QP (``qp``: closure rows first, then the
    hard tasks' rows), solved with the backend ``solver``."""

    def __init__(self, qp: QP, closure: LoopClosure, solver: str) -> None:
        self.closure = closure
        m = closure.dim
        sizes = [qp.n_eq, m] if qp.n_eq > m else [m]  # with the hard tasks' rows, then without
        self.problems: list[tuple[QP, Backend]] = []
        for n_eq in sizes:
            P = QP(qp.n, n_eq, qp.n_in)
            P.H[:] = np.eye(qp.n)
            self.problems.append((P, make_backend(solver, P)))
        self._J_c = np.zeros((m, qp.n))  # at the current end of the step
        self._J_try = np.zeros((m, qp.n))  # at a trial end

    def project(
        self, chain: ClosedChain, qp: QP, q: np.ndarray, qdot: np.ndarray, dt: float
    ) -> tuple[np.ndarray, int]:
        """The q̇ (within ``qp``'s bounds) whose step from ``q`` ends on the closure, and the
        projection solves' iterations."""
        closure, m = self.closure, self.closure.dim
        for P, _ in self.problems:  # this step's hard-task rows and link rows
            P.A[m:] = qp.A[m : P.n_eq]
            P.C[:] = qp.C
        J_c, J_try = self._J_c, self._J_try
        q_next = qdot * dt
        q_next += q
        miss = closure.miss(chain, q_next, J_c).copy()
        worst = float(np.abs(miss).max())
        iterations = 0
        for _ in range(closure.max_corrections):
            if worst <= closure.tolerance:
                break
            step = q_next - q
            accepted = False
            for P, backend in self.problems:
                P.A[:m] = J_c
                np.negative(miss, out=P.b[:m])
                np.subtract(qp.lb * dt, step, out=P.lb)
                np.subtract(qp.ub * dt, step, out=P.ub)
                np.minimum(P.lb, 0.0, out=P.lb)  # δ = 0 inside (rounding of lb dt − q̇ dt)
                np.maximum(P.ub, 0.0, out=P.ub)
                if qp.n_in:
                    done = qp.C @ step
                    np.subtract(qp.l * dt, done, out=P.l)
                    np.subtract(qp.u * dt, done, out=P.u)
                    np.minimum(P.l, 0.0, out=P.l)
                    np.maximum(P.u, 0.0, out=P.u)
                sol = backend.solve(P)
                if not (sol.found and sol.x is not None and math.isfinite(sol.x.dot(sol.x))):
                    continue
                iterations += sol.iterations
                candidate = (step + sol.x) / dt
                np.maximum(candidate, qp.lb, out=candidate)
                np.minimum(candidate, qp.ub, out=candidate)
                q_try = candidate * dt
                q_try += q
                miss_try = closure.miss(chain, q_try, J_try)
                if float(np.abs(miss_try).max()) < worst:  # Newton's step helped: take it
                    qdot, q_next, accepted = candidate, q_try, True
                    miss[:] = miss_try
                    worst = float(np.abs(miss).max())
                    J_c[:] = J_try
                    break
            if not accepted:
                break  # no step within the bounds closes it further: the step stays as it is
        return qdot, iterations
