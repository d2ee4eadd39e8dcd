"""What to say when the step's QP has no solution: the hard terms and bounds in conflict.

:func:`diagnose` finds the motion closest to the hard tasks within the limits (the hard equality
constraints kept as equalities; if even they cannot hold, everything in the cost); :func:`conflicts`
names what that motion leaves unmet and the bounds it rests on.
"""

from __future__ import annotations

import math

import numpy as np

from qpctrl.constraints import Constraint
from qpctrl.tasks import Task

from .assembly import Assembly
from .qp import QP
from .result import ACTIVE_TOL
from .solvers import QpsolversBackend, diagnosis_solvers


def diagnose(assembly: Assembly) -> tuple[np.ndarray | None, bool]:
    """The motion closest to the hard tasks within the limits, and whether the hard equality
    constraints hold there.

    Solves min Σ_hard tasks ‖J_k q̇ − v*_k‖² (+ a tiny regularisation) subject to the hard equality
    constraints, the bounds and the rows (no soft term, so a feasible hard set gives zero residuals);
    if even those equalities cannot hold within the limits, they join the cost and the flag is False.
    The fallback backends are the registry's diagnosis solvers; their warnings stay silent.
    """
    qp = assembly.qp
    n_con = sum(c.dim for c in assembly.equalities)
    Jh, bh = qp.A[n_con:], qp.b[n_con:]
    backends = [QpsolversBackend(name) for name in diagnosis_solvers()]
    for keep in (True, False):
        n_eq = n_con if keep else 0
        relaxed = QP(qp.n, n_eq, qp.n_in)
        J = Jh if keep else qp.A
        v = bh if keep else qp.b
        # JᵀJ has the hard rows' rank only: scaled to a unit diagonal, + 1e-8 I (daqp refuses the
        # 1e-10 that would do in exact arithmetic)
        G = J.T @ J
        scale = 1.0 / max(1.0, float(np.abs(G.diagonal()).max()))
        relaxed.H[:] = G * scale
        relaxed.H.flat[:: qp.n + 1] += 1e-8
        relaxed.f[:] = -(J.T @ v) * scale
        if n_eq:
            relaxed.A[:], relaxed.b[:] = qp.A[:n_con], qp.b[:n_con]
        relaxed.C[:], relaxed.l[:], relaxed.u[:] = qp.C, qp.l, qp.u
        relaxed.lb[:], relaxed.ub[:] = qp.lb, qp.ub
        for backend in backends:  # the first that solves it (a feasible QP, near singular)
            sol = backend.solve(relaxed)
            if sol.x is not None:
                return sol.x, keep
    return None, False


def closest_closure(assembly: Assembly, task_weight: float = 1e-3) -> np.ndarray | None:
    """The q̇ within the bounds and rows that best keeps the hard equality constraints (the loop
    closure): min ‖A_c q̇ − b_c‖² + ``task_weight`` ‖A_t q̇ − b_t‖² + 1e-8 ‖q̇‖², the hard tasks
    yielding first. None if no backend solves it."""
    qp = assembly.qp
    n_con = sum(c.dim for c in assembly.equalities)
    w = np.ones(qp.n_eq)
    w[n_con:] = task_weight
    J = qp.A * np.sqrt(w)[:, None]
    v = qp.b * np.sqrt(w)
    relaxed = QP(qp.n, 0, qp.n_in)
    G = J.T @ J
    scale = 1.0 / max(1.0, float(np.abs(G.diagonal()).max()))
    relaxed.H[:] = G * scale
    relaxed.H.flat[:: qp.n + 1] += 1e-8
    relaxed.f[:] = -(J.T @ v) * scale
    relaxed.C[:], relaxed.l[:], relaxed.u[:] = qp.C, qp.l, qp.u
    relaxed.lb[:], relaxed.ub[:] = qp.lb, qp.ub
    for name in diagnosis_solvers():
        sol = QpsolversBackend(name).solve(relaxed)
        if sol.x is not None:
            return sol.x
    return None


def conflicts(
    assembly: Assembly, x: np.ndarray, holds: bool, dt: float, joint_names: list[str]
) -> tuple[list[str], list[Task]]:
    """The conflict's parts, in words, and the hard tasks among them: the hard equality constraints
    that cannot hold (when ``holds`` is False), the hard tasks ``x`` misses, the bounds ``x`` rests
    on."""
    out: list[str] = []
    tasks: list[Task] = []
    qp = assembly.qp
    if not holds:
        for c in assembly.equalities:
            out.append(f"{c.name} (cannot hold within the limits: {_error_words(c, dt)})")
    for term, J, v in assembly.hard:
        if not isinstance(term, Task):
            continue
        residual = float(np.max(np.abs(J @ x[: assembly.nq] - v)))
        if residual > 1e-6 * max(1.0, float(np.max(np.abs(v)))):
            out.append(f"task {term.name} (residual {residual:.3g})")
            tasks.append(term)
    if out:
        n = assembly.nq
        out += [
            f"{joint_names[i]} lower bound" for i in np.flatnonzero(x[:n] <= qp.lb[:n] + ACTIVE_TOL)
        ]
        out += [
            f"{joint_names[i]} upper bound" for i in np.flatnonzero(x[:n] >= qp.ub[:n] - ACTIVE_TOL)
        ]
    return out, tasks


def _error_words(c: Constraint, dt: float) -> str:
    """``the error at this step's start is 0.002 m / 0.01 rad, to correct by gain 1 in one step of
    0.01 s`` for a constraint with an error."""
    parts = [
        f"{math.sqrt(float(c.error[sl] @ c.error[sl])):.3g} {unit}"
        for _, sl, unit in c.error_parts()
    ]
    gain = getattr(c, "gain", None)
    how = f", to correct by gain {gain:g} in one step of {dt:g} s" if gain is not None else ""
    return f"the error at this step's start is {' / '.join(parts) or 'unknown'}{how}"
