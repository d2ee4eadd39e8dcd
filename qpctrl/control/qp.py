"""The QP of one control step, preallocated in one buffer, and its exact polish on an active set.

    min_x  ½ xᵀ H x + fᵀ x
    s.t.   A x = b                 (loop closure, hard tasks)
           l ≤ C x ≤ u             (link half-spaces, the singularity barrier)
           lb ≤ x ≤ ub             (joint position limits as velocity bounds, velocity bounds)

x = q̇ of the whole closed chain, followed by the slack variables of soft inequality rows.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: LAPACK's dgesv (scipy.linalg.lapack), bound by the first polish: scipy.linalg takes 0.3 s to
#: import, which `import qpctrl` does not pay
_dgesv: Any = None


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
        #: each array's place in the arena: its first entry, one past its last, its shape
        self._offsets: dict[str, tuple[int, int, tuple[int, ...]]] = {}
        size = 0
        for name, shape in shapes.items():
            count = int(np.prod(shape, dtype=int))
            self._offsets[name] = (size, size + count, shape)
            size += -(-count // 8) * 8  # each array on a 64-byte boundary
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
        start, stop, shape = self._offsets[name]
        return (self.arena if arena is None else arena)[start:stop].reshape(shape)

    def offset(self, name: str) -> int:
        """Where the array ``name`` starts in the arena (an index into it)."""
        return self._offsets[name][0]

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


def aligned(shape: tuple[int, ...], alignment: int = 64) -> np.ndarray:
    """A zeroed float array whose data starts on an ``alignment``-byte boundary. Vectorised solvers
    (proxsuite) round differently with the address of their inputs: fixed alignment makes their
    results the same from run to run."""
    n = int(np.prod(shape, dtype=int))
    buf = np.zeros(n + alignment // 8)
    offset = (-buf.ctypes.data % alignment) // 8
    return buf[offset : offset + n].reshape(shape)


def aligned_copy(M: np.ndarray) -> np.ndarray:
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
    global _dgesv
    if _dgesv is None:
        from scipy.linalg.lapack import dgesv as _dgesv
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
