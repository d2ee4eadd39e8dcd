"""Whether a joint stiffness holds a closed chain under a finite load: the nonlinear static
equilibrium along the load and the linear buckling load (beyond 002, which designs for small
displacements: dX = C F, eq. 6-10, to first order).

A constant wrench w ([f; m], base axes) on a frame's origin and the joint stiffness K (the PD's
τ = K (θ* − θ) on the driven joints, 002 eq. 51 at rest; zero on passive joints) hold the chain at
the q where, with the closure's multipliers λ (the loop's internal wrench),

    r(q, λ) = K (q − q*) − J_f(q)ᵀ w − J_e(q)ᵀ λ = 0,   e(q) = 0              (statics)

(J_f: the frame's Jacobian [v; ω] in base axes, e: the closure error on the loop's rows, J_e its
exact derivative). The equilibrium is stable where the tangent stiffness on the closure's motions,
Nᵀ ∂r/∂q N (N: an orthonormal basis of J_e's null space), is positive definite: K's share, Nᵀ K N,
less the load's curvature (the force's and the internal wrench's second-order work, the
"geometric stiffness"), which grows with the load. :func:`equilibrium_path` follows the equilibrium
from q* by Newton's method on (q, λ) as the load grows; :func:`buckling_load` is the classical
linear estimate: at q* with the internal wrench of the unit load, the least μ > 0 with
Nᵀ K N + μ G singular (G: the geometric stiffness of the unit load on the motions). ∂r/∂q is taken
by central differences of the analytic r (an analysis, not a control step).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import null_space

from qpctrl.checks import check_vector
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: the central differences' step on q (rad or m) for ∂r/∂q
STEP = 1e-7
#: Newton's tolerance on the residual (N·m and m)
TOL = 1e-10
#: a continuation step moves a joint by at most this (rad or m)
MAX_MOVE = 0.02
#: the continuation halves a step at most this many times before the load counts as not reached
MAX_HALVINGS = 12


@dataclass(frozen=True)
class Equilibrium:
    """The equilibrium along the load ``loads`` (the wrench's multiples, increasing) up to the
    first that is not reached or not stable: q (k × nq), the multipliers λ (k × loop rows), the
    tangent stiffness's eigenvalues on the motions (k × motions, ascending), whether Newton
    converged at each, and ``stable`` (converged and the least eigenvalue positive). At a load
    not reached (the last row, ``converged`` False) q, λ and the eigenvalues are those of the last
    load reached on the way to it."""

    loads: np.ndarray
    q: np.ndarray
    multipliers: np.ndarray
    tangent: np.ndarray
    converged: np.ndarray
    stable: np.ndarray

    @property
    def holds(self) -> bool:
        """Every load reached, stably (the path was not cut short)."""
        return bool(self.stable.size) and bool(self.stable.all())


@dataclass(frozen=True)
class Buckling:
    """:func:`buckling_load`'s result: ``factor`` μ (the wrench's multiple at which the linear
    estimate loses stability; ``inf`` if no multiple does), the buckling ``mode`` (dq, nq, largest
    entry 1), the eigenvalues of K's share Nᵀ K N and of the unit load's geometric stiffness G on
    the motions (ascending), and the unit load's multipliers λ at q*."""

    factor: float
    mode: np.ndarray
    stiffness: np.ndarray
    geometric: np.ndarray
    multipliers: np.ndarray


class _Statics:
    """r(q, λ) and e(q) of the module docstring for one robot, K, wrench and frame."""

    def __init__(
        self,
        robot: Robot,
        q0: np.ndarray,
        K_j: object,
        wrench: object,
        frame: str,
        joints: Sequence[int] | None,
    ) -> None:
        self.robot = robot
        self.q0 = robot.check_configuration(q0)
        driven = ([i for i, n in enumerate(robot.joint_names) if n not in robot.passive]
                  if joints is None else [int(i) for i in joints])  # fmt: skip
        K_small = check_vector(K_j, (len(driven), len(driven)), "K_j")
        self.K = np.zeros((robot.nq, robot.nq))
        self.K[np.ix_(driven, driven)] = 0.5 * (K_small + K_small.T)
        self.w = check_vector(wrench, (6,), "wrench")
        self.frame = robot.frame_id(frame, "frame")
        self.chain = ClosedChain(robot)
        self.rows = list(robot.loop_rows)

    def parts(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(e(q), J_e(q), J_f(q))."""
        c = self.chain
        c.update_unchecked(q)
        J_f = np.asarray(pin.getFrameJacobian(c.model, c.data, self.frame, LWA))
        return c.closure_error()[self.rows], c.closure_jacobian()[self.rows], J_f

    def force(self, q: np.ndarray, lam: np.ndarray, load: float) -> np.ndarray:
        """r(q, λ) at the wrench's multiple ``load``."""
        _, J_e, J_f = self.parts(q)
        return np.asarray(self.K @ (q - self.q0) - load * (J_f.T @ self.w) - J_e.T @ lam)

    def curvature(self, q: np.ndarray, lam: np.ndarray, load: float) -> np.ndarray:
        """∂r/∂q at (q, λ) by central differences (symmetric part)."""
        n = self.robot.nq
        H = np.empty((n, n))
        for i in range(n):  # (an analysis: nq + nq evaluations, not a control step)
            dq = np.zeros(n)
            dq[i] = STEP
            H[:, i] = (self.force(q + dq, lam, load) - self.force(q - dq, lam, load)) / (2 * STEP)
        return 0.5 * (H + H.T)

    def tangent(self, q: np.ndarray, lam: np.ndarray, load: float) -> np.ndarray:
        """The tangent stiffness's eigenvalues on the closure's motions at (q, λ)."""
        N = null_space(self.parts(q)[1])
        return np.asarray(np.linalg.eigvalsh(N.T @ self.curvature(q, lam, load) @ N))


def equilibrium_path(
    robot: Robot,
    q0: np.ndarray,
    K_j: np.ndarray,
    wrench: np.ndarray,
    frame: str,
    loads: Sequence[float] | np.ndarray,
    joints: Sequence[int] | None = None,
    max_iter: int = 40,
) -> Equilibrium:
    """The static equilibrium under the wrench's multiples ``loads`` (increasing, > 0) from q0 (the
    PD's set point, closed), each by Newton's method from the last in steps that move no joint by
    more than :data:`MAX_MOVE` (so that the path follows one branch: a longer step can land on
    another equilibrium, past a buckling); the path stops after the first load not reached (no
    step of :data:`MAX_HALVINGS` halvings converges in ``max_iter`` iterations) or not stable."""
    st = _Statics(robot, q0, K_j, wrench, frame, joints)
    s = np.asarray(loads, dtype=float)
    if (
        s.ndim != 1
        or not s.size
        or not np.all(np.isfinite(s))
        or s[0] <= 0.0
        or np.any(np.diff(s) <= 0.0)
    ):
        raise ValueError(f"loads: expected increasing positive numbers, got {np.asarray(loads).tolist()!r}")  # fmt: skip
    r = len(st.rows)
    q, lam, done = st.q0.copy(), np.zeros(r), 0.0
    qs, lams, tangents, conv, stable = [], [], [], [], []
    for load in s:
        ok = True
        while ok and done < load:
            step = load - done
            for _ in range(MAX_HALVINGS):
                got = _newton(st, q, lam, done + step, max_iter)
                if got is not None and float(np.abs(got[0] - q).max()) <= MAX_MOVE:
                    q, lam, done = got[0], got[1], done + step
                    break
                step /= 2.0
            else:
                ok = False
        eig = st.tangent(q, lam, load if ok else done)
        qs.append(q.copy())
        lams.append(lam.copy())
        tangents.append(eig)
        conv.append(ok)
        stable.append(ok and float(eig[0]) > 0.0)
        if not stable[-1]:
            break
    k = len(qs)
    return Equilibrium(s[:k], np.array(qs), np.array(lams), np.array(tangents, dtype=float),
                       np.array(conv), np.array(stable))  # fmt: skip


def _newton(
    st: _Statics, q: np.ndarray, lam: np.ndarray, load: float, max_iter: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """(q, λ) of the equilibrium at ``load`` by Newton's method from (q, λ), or None."""
    n, r = st.robot.nq, len(st.rows)
    for _ in range(max_iter):
        e, J_e, _ = st.parts(q)
        res = np.concatenate((st.force(q, lam, load), e))
        if float(np.abs(res).max()) < TOL:
            return q, lam
        A = np.block([[st.curvature(q, lam, load), -J_e.T], [J_e, np.zeros((r, r))]])
        step = np.linalg.lstsq(A, -res, rcond=None)[0]
        q, lam = q + step[:n], lam + step[n:]
        if not np.all(np.isfinite(q)) or float(np.abs(step[:n]).max()) > 1.0:
            return None
    return None


def buckling_load(
    robot: Robot,
    q0: np.ndarray,
    K_j: np.ndarray,
    wrench: np.ndarray,
    frame: str,
    joints: Sequence[int] | None = None,
) -> Buckling:
    """The linear buckling estimate of the wrench's multiple that K_j cannot hold at q0 (module
    docstring). ValueError if K_j leaves a motion of the chain without stiffness (Nᵀ K N singular:
    the chain gives way under any load)."""
    st = _Statics(robot, q0, K_j, wrench, frame, joints)
    _, J_e, J_f = st.parts(st.q0)
    n, r = robot.nq, len(st.rows)
    N = null_space(J_e)
    Km = N.T @ st.K @ N
    km, V = np.linalg.eigh(0.5 * (Km + Km.T))
    if float(km[0]) <= 1e-12 * max(float(km[-1]), 1e-300):
        raise ValueError(
            f"K_j: the chain has a motion no joint resists (stiffness {float(km[0]):.3g} on the "
            "closure's motions): it gives way under any load"
        )
    # the unit load's multipliers: the linear statics' KKT system at q0
    A = np.block([[st.K, -J_e.T], [J_e, np.zeros((r, r))]])
    lam = np.linalg.lstsq(A, np.concatenate((J_f.T @ st.w, np.zeros(r))), rcond=None)[0][n:]
    G = N.T @ (st.curvature(st.q0, lam, 1.0) - st.K) @ N
    root = (V / np.sqrt(km)) @ V.T  # (Nᵀ K N)^(-1/2)
    nu, U = np.linalg.eigh(-root @ G @ root)  # Km + μ G singular ⇔ ν = 1/μ
    if float(nu[-1]) <= 0.0:
        factor, mode = float("inf"), np.zeros(n)
    else:
        factor = 1.0 / float(nu[-1])
        mode = N @ (root @ U[:, -1])
        mode = mode / float(mode[np.argmax(np.abs(mode))])
    return Buckling(factor, mode, km, np.asarray(np.linalg.eigvalsh(0.5 * (G + G.T))), lam)
