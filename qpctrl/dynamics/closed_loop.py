"""Closed-loop dynamics of the two arms holding one object (000 §4).

The loop is cut where the hands meet (frames A = 11 and B = 10 of 000 §2), which leaves a tree whose
joints are all of q: q_tr = [q_a; q_p] (000 §4.1; with cut joints q_c of the partition, those are
dependent joints like q_p). Its inverse dynamic model is pinocchio's RNEA,

    Γ_tr = A_tr(q) q̈ + H_tr(q, q̇)                                         (eq. 22 of 000)

on a copy of the robot's model with the held object's inertia attached to the hand that carries the
object frame, its joints numbered depth first (:mod:`.ordering`: pinocchio's CRBA needs it). The
closure, differentiated twice (eq. 13 of 000), gives the dependent accelerations

    J_c q̈ + J̇_c q̇ = 0   ⇒   q̈_p = G q̈_a − G_p⁻¹ (J̇_c q̇)                  (eq. 10, 11, 13)

(J_c = ⁰J₁₁ − ⁰J₁₀ in LOCAL_WORLD_ALIGNED, eq. 7; J̇_c q̇ the two frames' classical accelerations at
q̈ = 0). With S = ∂q̇/∂q̇_a (rows I on q_a, G on q_p, G_cut on q_c; eq. 10, 12, 18), the torques of
the actuators are the virtual work of the tree's torques (eq. 21, 23):

    τ_a = Sᵀ Γ_tr = [I  Gᵀ] Γ_tr = Γ_a + Gᵀ Γ_p                           (eq. 21, 23 of 000)

and substituting q̈ = S q̈_a + c (c: the J̇_c q̇ part of eq. 13) gives eq. (24) and the direct model
(§4.3):

    M_a q̈_a = τ_a − Sᵀ (A_tr c + H_tr),   M_a = Sᵀ A_tr S = [I Gᵀ] A_tr [I; G].

Each call makes one kinematics pass (placements, velocities and the bias accelerations at q̈ = 0,
then the joint Jacobians from those placements), one LAPACK solve of the passive block for G, c and
G_p⁻¹ at once (G_p⁻¹ bounds σ_min(G_p) from below, so the singularity check needs no SVD away from a
singularity), and one dynamics pass (RNEA; CRBA and one RNEA for the direct model); every work array
is allocated once, at construction.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from qpctrl.checks import GRAVITY as GRAVITY_RANGE
from qpctrl.checks import MASSES, check_magnitude, check_vector, shorten
from qpctrl.control import compiled
from qpctrl.errors import SingularSchemeError
from qpctrl.kinematics import Partition
from qpctrl.linalg import rank
from qpctrl.models import Robot
from qpctrl.models.robot import OBJECT_FRAMES

from .ordering import depth_first

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: the default held object: a solid box of this size (m, along the object frame's x, y, z)
OBJECT_BOX = (0.10, 0.05, 0.05)
#: the held object's mass, [0, 1e4] kg (qpctrl.checks.MASSES says why)
OBJECT_MASS = MASSES
#: the gravity vector's magnitude, [0, 100] m/s² (qpctrl.checks.GRAVITY)
GRAVITY = GRAVITY_RANGE
#: G_p is singular when σ_min(G_p) ≤ SINGULAR_RTOL · max(1, σ_max(G_p)) (as ClosedChain.G decides)
SINGULAR_RTOL = 1e-10
#: the slack of the symmetry and triangle-inequality checks of an inertia matrix (relative)
INERTIA_RTOL = 1e-9


def box_inertia(mass: float, size: Sequence[float] = OBJECT_BOX) -> np.ndarray:
    """The 3×3 inertia (kg·m²) of a solid box of ``mass`` and edge lengths ``size`` about its
    centre, in its own axes: m/12 · diag(b² + c², a² + c², a² + b²)."""
    a, b, c = (float(x) ** 2 for x in size)
    return np.diag([b + c, a + c, a + b]) * (float(mass) / 12.0)


def check_inertia(value: object, field: str = "object_inertia") -> np.ndarray:
    """A 3×3 inertia matrix: finite, symmetric, positive semi-definite, principal moments meeting the
    triangle inequality (a rigid body's); else ValueError naming ``field``."""
    I_c = check_vector(value, (3, 3), field)
    scale = max(1e-300, float(np.abs(I_c).max()))
    expected = (
        "a symmetric positive semi-definite 3×3 matrix (kg·m², about the object's centre, in the "
        "object frame's axes) whose principal moments meet the triangle inequality"
    )
    if np.abs(I_c - I_c.T).max() > INERTIA_RTOL * scale:
        raise ValueError(f"{field}: expected {expected}; not symmetric: {shorten(I_c.tolist())}")
    moments = np.linalg.eigvalsh(0.5 * (I_c + I_c.T))
    if moments[0] < -INERTIA_RTOL * scale:
        raise ValueError(
            f"{field}: expected {expected}; a principal moment is negative: "
            f"{shorten(moments.tolist())}"
        )
    if moments[2] > moments[0] + moments[1] + INERTIA_RTOL * scale:
        raise ValueError(
            f"{field}: expected {expected}; principal moments {shorten(moments.tolist())} break "
            f"I₃ ≤ I₁ + I₂ (no rigid body has them)"
        )
    return np.array(0.5 * (I_c + I_c.T))


def resolve_scheme(robot: Robot, actuated: object, field: str = "actuated") -> Partition:
    """The partition of ``actuated`` (a :class:`Partition`, or joint names / 1-based numbers as
    :meth:`Partition.from_names` takes them) with every other joint passive; checked against the
    robot's mobility (nq − the loop's equations) and its own passive joints."""
    if isinstance(actuated, Partition):
        part = actuated.checked(robot)
    else:
        if isinstance(actuated, (str, bytes)) or not isinstance(actuated, Sequence):
            raise ValueError(
                f"{field}: expected a list of joint names or 1-based joint numbers, got "
                f"{shorten(actuated)}"
            )
        idx = robot.joint_indices(list(actuated), field, sort=False)
        n = robot.nq - len(robot.loop_rows)
        if len(idx) != n:
            raise ValueError(
                f"{field}: expected {n} joints (the mobility of {robot.name!r}: {robot.nq} joints − "
                f"{len(robot.loop_rows)} loop equations), got {len(idx)}: {list(actuated)!r}"
                + ("; for more actuators use inverse_redundant" if len(idx) > n else "")
            )
        part = Partition.from_names(robot, [i + 1 for i in idx])
    names = robot.joint_names
    unactuated = [names[i] for i in part.actuated if names[i] in robot.passive]
    if unactuated:
        raise ValueError(
            f"{field}: {unactuated} are passive joints of {robot.name!r} (no motor): they cannot "
            f"be actuated"
        )
    return part


@dataclass(frozen=True)
class ReducedTerms:
    """The reduced model at one state: M_a q̈_a + h_a = τ_a (000 §4.3), with q̈ = S q̈_a + c.

    ``M_a`` = Sᵀ A_tr S (n × n), ``h_a`` = Sᵀ (A_tr c + H_tr) (n), ``S`` = ∂q̇/∂q̇_a (nq × n, eq.
    10, 18), ``c`` the dependent joints' acceleration at q̈_a = 0 (nq, eq. 13)."""

    M_a: np.ndarray
    h_a: np.ndarray
    S: np.ndarray
    c: np.ndarray


class ClosedLoopDynamics:
    """The closed-loop dynamic model of ``robot`` for the actuation scheme ``actuated`` (000 §4).

    Args:
        robot: a closed :class:`~qpctrl.models.Robot` (its ``loop``).
        actuated: the actuated joints q_a, by name or 1-based number (``[1, 2, 3, 7]`` or
            ``["RShoulderPitch", ...]``), as many as the mobility; or a :class:`Partition`. Every other
            joint is passive (q_p); the robot's own passive joints (grasp joints) cannot be actuated.
        object_mass: the held object's mass (kg, ≥ 0), attached to the hand that carries the object
            frame ``object_a`` (on loop frame A's body), its centre at the object point.
        object_inertia: its 3×3 inertia about its centre in the object frame's axes (kg·m²); default
            a solid box of ``OBJECT_BOX`` = 0.10 × 0.05 × 0.05 m of ``object_mass``.
        gravity: the gravity vector in the base frame (m/s²).
        implementation: "auto" (the compiled kernels where the extension is built and the model's
            joints are revolute or prismatic, else this class's Python), "compiled" (ValueError
            saying why where it cannot) or "python" (the reference the compiled kernels are tested
            against: tests/test_dynamics.py, its compiled section).

    ``actuated`` and ``dependent`` are the q indices of q_a (in the scheme's order) and of q_p (then
    q_c); torques and q̈_a are in the scheme's order, full vectors (q, q̇, q̈) in the robot's. ``model``
    is the robot's pinocchio model with the object attached and this gravity, its joints numbered
    depth first (:mod:`~qpctrl.dynamics.ordering`; ``tree``: the robot's q index of each of its
    coordinates, the identity for most robots).
    """

    def __init__(
        self,
        robot: Robot,
        actuated: Sequence[str | int] | Partition,
        object_mass: float = 0.1,
        object_inertia: object = None,
        gravity: Sequence[float] | np.ndarray = (0.0, 0.0, -9.81),
        implementation: str = "auto",
    ) -> None:
        implementation = compiled.IMPLEMENTATION.check(implementation, "implementation")
        if not isinstance(robot, Robot):
            raise ValueError(
                f"robot: expected a qpctrl Robot (qpctrl.load(...)), got {shorten(robot)}"
            )
        loop = robot.loop_frames  # ValueError for an open robot
        self.robot = robot
        self.partition = resolve_scheme(robot, actuated)
        mass = OBJECT_MASS.check(object_mass, "object_mass")
        I_c = box_inertia(mass) if object_inertia is None else check_inertia(object_inertia)
        g = check_magnitude(gravity, GRAVITY, "gravity")
        self.object_mass = mass
        self.object_inertia = I_c
        self.gravity = g.copy()

        model, tree = depth_first(robot.model)
        model.gravity = pin.Motion(np.asarray(g, dtype=float), np.zeros(3))
        if mass > 0.0 or np.any(I_c != 0.0):
            if not model.existFrame(OBJECT_FRAMES[0]):
                raise ValueError(
                    f"robot: {robot.name!r} has no object frame {OBJECT_FRAMES[0]!r} to attach the "
                    f"object to (a robot holding an object gets it from its contacts); give "
                    f"object_mass=0"
                )
            frame = model.frames[model.getFrameId(OBJECT_FRAMES[0])]
            model.appendBodyToJoint(
                frame.parentJoint, pin.Inertia(mass, np.zeros(3), I_c), frame.placement
            )
        self.model = model
        self.data = model.createData()
        self.frame_a = int(model.getFrameId(loop[0]))
        self.frame_b = int(model.getFrameId(loop[1]))
        self.tree = tree  #: q_tree = q[tree]
        self._place = np.argsort(tree)  # q = q_tree[_place]
        self._permuted = bool(np.any(tree != np.arange(robot.nq)))

        part = self.partition
        nq, m = robot.nq, len(robot.loop_rows)
        self.nq, self.m = nq, m
        self.n = len(part.actuated)  #: the mobility N: how many actuated joints
        self.actuated = np.array(part.actuated, dtype=np.intp)
        self.dependent = np.array(part.passive + part.cut, dtype=np.intp)
        self._a = self._place[self.actuated]  # their coordinates in the tree
        self._d = self._place[self.dependent]
        self.rows = np.array(robot.loop_rows, dtype=np.intp)
        self._all_rows = m == 6
        n = self.n
        # work arrays (written in place by every call), all in the tree's order
        self._zero = np.zeros(nq)
        self._J_c6 = np.zeros((6, nq))  # J_A − J_B, all six rows
        self._b6 = np.zeros(6)  # J̇_c q̇, all six rows
        # W = [J_c | J̇_c q̇ | I]: the passive block J_d and the right side [I | J_a | J̇_c q̇] of its
        # solve are each one gather of W's columns
        self._W = np.zeros((m, nq + 1 + m))
        self._W[:, nq + 1 :] = np.eye(m)
        self._J_c = self._W[:, :nq]  # J_c (eq. 7, 14) on the loop's rows
        self._bias = self._W[:, nq]  # J̇_c q̇ (eq. 13; + Baumgarte's terms in the simulator)
        self._rhs_columns = np.concatenate((np.arange(nq + 1, nq + 1 + m), self._a, [nq]))
        self._J_d = np.zeros((m, m), order="F")  # [G_p (0); (G_pc G_c)]: J_c's dependent columns
        self._rhs = np.zeros((m, m + n + 1), order="F")  # [I | J_a | J̇_c q̇]
        self._Gc = np.zeros((m, n + 1))  # [G | c_d]
        # [S | c]: S = ∂q̇/∂q̇_a (I on q_a, G on q_p; eq. 10, 18), c = q̈ at q̈_a = 0 (eq. 13), so
        # q̈ = [S | c] [q̈_a; 1]
        self._Sc = np.zeros((nq, n + 1))
        self._Sc[self._a, np.arange(n)] = 1.0
        self._S = self._Sc[:, :n]
        self._c = self._Sc[:, n]
        self._qdd_a1 = np.ones(n + 1)  # [q̈_a; 1]
        self._qdd = np.zeros(nq)
        self._MS = np.zeros((nq, n))
        self._M_a = np.zeros((n, n))
        self._h_a = np.zeros(n)
        self._tau_a = np.zeros(n)
        self._Jv = np.zeros(m)
        self._e6 = np.zeros(6)
        self._R_rel = np.zeros((3, 3))
        self._redundant: dict[tuple[object, ...], tuple[np.ndarray, bool]] = {}
        self._M: np.ndarray = np.zeros((nq, nq))  # A_tr at the last direct call (CRBA)
        self._out_n, self._out_nq = np.zeros(n), np.zeros(nq)  # the compiled kernels' results
        # the compiled kernels (qpctrl._step.ClosedLoop), writing into these same arrays
        self._core: Any = None
        reason = "implementation='python'"
        if implementation != "python":
            arrays = {"Sc": self._Sc, "M_a": self._M_a, "h_a": self._h_a, "M": self._M,
                      "J_c": self._J_c, "error": self._e6}  # fmt: skip
            self._core, reason = compiled.closed_loop(
                model,
                (self.frame_a, self.frame_b),
                self.rows.tolist(),
                self._a.tolist(),
                self._d.tolist(),
                SINGULAR_RTOL,
                arrays,
            )
        if implementation == "compiled" and self._core is None:
            raise ValueError(f"implementation: 'compiled' is not available here: {reason}")
        #: "compiled" or "python": which implementation the calls run
        self.implementation = "python" if self._core is None else "compiled"

    # -- names ---------------------------------------------------------------------------------
    @property
    def label(self) -> str:
        """The scheme as the papers write it: "[q1 q2 q3 q7]"."""
        return "[" + " ".join(f"q{i + 1}" for i in self.partition.actuated) + "]"

    def _scheme_text(self) -> str:
        names = self.robot.joint_names
        return f"{self.label} ({', '.join(names[i] for i in self.partition.actuated)})"

    # -- one kinematics pass and the passive block (the tree's order) -----------------------------
    def _kinematics(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Placements, velocities and the bias accelerations (q̈ = 0) of the tree; J_c and J̇_c q̇
        (the compiled kernels': J_c and the closure error, :meth:`_closure_error`'s)."""
        core = self._core
        if core is not None:
            core.kinematics(q, qd)
            return
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q, qd, self._zero)
        pin.computeJointJacobians(model, data)  # from the placements just computed
        full = self._all_rows
        np.subtract(
            pin.getFrameJacobian(model, data, self.frame_a, LWA),
            pin.getFrameJacobian(model, data, self.frame_b, LWA),
            out=self._J_c if full else self._J_c6,
        )
        np.subtract(
            pin.getFrameClassicalAcceleration(model, data, self.frame_a, LWA).vector,
            pin.getFrameClassicalAcceleration(model, data, self.frame_b, LWA).vector,
            out=self._bias if full else self._b6,
        )
        if not full:  # a planar loop: its rows only
            self._J_c[:] = self._J_c6[self.rows]
            self._bias[:] = self._b6[self.rows]

    def _solve_dependent(self) -> None:
        """G = −J_d⁻¹ J_a and c_d = −J_d⁻¹ (J̇_c q̇) (eq. 11 and 13; J_d = G_p without cut joints)
        in one LAPACK call, written into S and c; SingularSchemeError where J_d is singular."""
        m = self.m
        J_d, rhs = self._J_d, self._rhs
        np.take(self._W, self._d, axis=1, out=J_d, mode="clip")
        flat = J_d.ravel("K")  # a view (J_d is Fortran-ordered for LAPACK)
        norm_J_d = math.sqrt(flat.dot(flat))
        np.take(self._W, self._rhs_columns, axis=1, out=rhs, mode="clip")
        _, _, X, info = lapack.dgesv(J_d, rhs, overwrite_a=1, overwrite_b=1)
        inv = X[:, :m].ravel("K")
        # σ_min(J_d) ≥ 1/‖J_d⁻¹‖_F and σ_max(J_d) ≤ ‖J_d‖_F: a cheap proof of invertibility; only
        # when it fails is the SVD asked (and then it decides, as ClosedChain.G does)
        inv_norm = math.sqrt(inv.dot(inv)) if info == 0 else math.inf
        if not (inv_norm * SINGULAR_RTOL * max(1.0, norm_J_d) < 1.0):
            self._check_singular(info)
        np.negative(X[:, m:], out=self._Gc)
        self._Sc[self._d] = self._Gc

    def _check_singular(self, info: int) -> None:
        J_d = self._J_c[:, self._d]
        if not np.all(np.isfinite(J_d)):
            raise ValueError("q: the closure Jacobian is not finite here")
        sv = np.linalg.svd(J_d, compute_uv=False)
        if info != 0 or sv[-1] <= SINGULAR_RTOL * max(1.0, sv[0]):
            block = "G_p" if not self.partition.cut else "[G_p 0; G_pc G_c]"
            raise SingularSchemeError(
                f"{block} is singular here (σ_min = {sv[-1]:.3g}, rank {rank(J_d, SINGULAR_RTOL)} "
                f"of {self.m}): the actuation scheme {self._scheme_text()} cannot drive the closed "
                f"chain at this configuration (an actuation singularity, eq. 11 of 000)"
            )

    def _prepare(self, q: np.ndarray, qd: np.ndarray) -> None:
        """The kinematics pass and the passive block, by this class's Python (the reference: where
        the compiled kernels find the passive block singular, this names the singularity)."""
        with self._reference():
            self._kinematics(q, qd)
        self._solve_dependent()

    @contextlib.contextmanager
    def _reference(self) -> Iterator[None]:
        """This class's Python for the block, the compiled kernels set aside."""
        core, self._core = self._core, None
        try:
            yield
        finally:
            self._core = core

    def _state(self, q: object, qd: object) -> tuple[np.ndarray, np.ndarray]:
        """(q, q̇) checked, in the tree's order."""
        qv, vv = check_vector(q, (self.nq,), "q"), check_vector(qd, (self.nq,), "qd")
        if self._permuted:
            return qv[self.tree], vv[self.tree]
        return qv, vv

    def _robot_order(self, x: np.ndarray) -> np.ndarray:
        """A full vector (or the rows of a matrix) from the tree's order to the robot's."""
        return np.asarray(x[self._place]) if self._permuted else x

    # -- eq. (10): velocities ------------------------------------------------------------------
    def velocity(self, q: np.ndarray, qd_a: np.ndarray) -> np.ndarray:
        """The closed-loop q̇ of every joint from the actuated joints' q̇_a: S q̇_a (eq. 10, 12)."""
        qv, _ = self._state(q, self._zero)
        va = check_vector(qd_a, (self.n,), "qd_a")
        core = self._core
        if core is None or core.prepare(qv, self._zero) != 0:
            self._prepare(qv, self._zero)
        return self._robot_order(self._S @ va)

    # -- §4.1: the inverse dynamic model -------------------------------------------------------
    def inverse(self, q: np.ndarray, qd: np.ndarray, qdd_a: np.ndarray) -> np.ndarray:
        """τ_a, the actuators' torques that give the closed chain the accelerations ``qdd_a`` at
        (q, q̇) (000 §4.1).

        The passive accelerations come from the closure at acceleration level, eq. (13) of 000:
        q̈_p = G q̈_a − G_p⁻¹ J̇_c q̇; the tree's torques Γ_tr = [Γ_a; Γ_p] from RNEA (eq. 22) with
        q̈ = [q̈_a; q̈_p] and the object's inertia on its hand; and the actuated torques from eq. (21,
        23): τ_a = [I Gᵀ] Γ_tr = Γ_a + Gᵀ Γ_p. (q, q̇) must be a closed state (J_c q̇ = 0). Raises
        :class:`SingularSchemeError` where G_p is singular (an actuation singularity).
        """
        qv, vv = self._state(q, qd)
        aa = check_vector(qdd_a, (self.n,), "qdd_a")
        core = self._core
        if core is not None and core.inverse(qv, vv, aa, self._out_n) == 0:
            return self._out_n.copy()
        self._prepare(qv, vv)
        qdd = self._qdd
        self._qdd_a1[: self.n] = aa
        np.dot(self._Sc, self._qdd_a1, out=qdd)  # q̈ = S q̈_a + c, eq. (10, 13)
        gamma = pin.rnea(self.model, self.data, qv, vv, qdd)  # Γ_tr, eq. (22)
        return np.asarray(self._S.T @ gamma)  # eq. (21, 23)

    def inverse_redundant(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        qdd_a: np.ndarray,
        actuators: Sequence[str | int],
    ) -> np.ndarray:
        """Torques of more actuators than the mobility, ``actuators`` (names or 1-based numbers;
        typically the scheme's q_a and redundant ones q_r: q_ra = [q_a; q_r], eq. 26), that give the
        closed chain the accelerations ``qdd_a`` of the scheme's joints: the minimum-norm
        distribution (000 §4.2), in the order of ``actuators``.

        Any torques τ_ra on q_ra move the chain as τ = (∂q_ra/∂q_a)ᵀ τ_ra = [I (∂q_r/∂q_a)ᵀ] τ_ra
        on q_a would (virtual work, eq. 25 read with its derivative the right way up: ∂q_ra/∂q_a,
        (n_a + n_r) × n_a, maps q̇_a to q̇_ra). Of all the τ_ra that give eq. (21)'s τ, the one of
        least norm is

            τ_ra = [I (∂q_r/∂q_a)ᵀ]⁺ τ.

        This is what is implemented. Eq. (27) as printed, [I_N (∂q_r/∂q_a)]⁺ τ, is dimensionally
        wrong: ∂q_r/∂q_a is n_r × N and cannot stand beside I_N (N × N) unless n_r = N; what it means
        is the transpose, the virtual-work map above. ∂q_ra/∂q_a are the rows of S (eq. 10, 18) on the
        actuators, so ``actuators`` need not contain q_a (with exactly N of them this is the inverse
        model of that other scheme); SingularSchemeError when they cannot drive every closed
        motion here (those rows lose rank).
        """
        idx, contains_scheme = self._actuators(actuators)
        tau = self.inverse(q, qd, qdd_a)
        S_ra = self._S[self._place[idx]]  # ∂q̇_ra/∂q̇_a
        if contains_scheme:  # S_raᵀ S_ra ⪰ I: Cholesky is safe
            K = S_ra.T @ S_ra
            _, y, info = lapack.dposv(K, tau)
            if info == 0:
                return np.asarray(S_ra @ y)
        U, s, Vt = np.linalg.svd(S_ra, full_matrices=False)
        if s[-1] <= SINGULAR_RTOL * max(1.0, s[0]):
            names = self.robot.joint_names
            raise SingularSchemeError(
                f"actuators: {[names[i] for i in idx]} cannot drive every closed motion of "
                f"{self.robot.name!r} here (∂q_ra/∂q_a has rank {rank(S_ra, SINGULAR_RTOL)} of "
                f"{self.n})"
            )
        return np.asarray(U @ ((Vt @ tau) / s))

    def _actuators(self, actuators: Sequence[str | int]) -> tuple[np.ndarray, bool]:
        key = tuple(actuators) if isinstance(actuators, (list, tuple)) else None
        if key is not None and key in self._redundant:
            return self._redundant[key]
        if isinstance(actuators, (str, bytes)) or not isinstance(actuators, Sequence):
            raise ValueError(
                f"actuators: expected a list of joint names or 1-based joint numbers, got "
                f"{shorten(actuators)}"
            )
        idx = self.robot.joint_indices(list(actuators), "actuators", sort=False)
        names = self.robot.joint_names
        if len(idx) < self.n:
            raise ValueError(
                f"actuators: expected at least {self.n} joints (the mobility of "
                f"{self.robot.name!r}), got {len(idx)}: {list(actuators)!r}"
            )
        passive = [names[i] for i in idx if names[i] in self.robot.passive]
        if passive:
            raise ValueError(
                f"actuators: {passive} are passive joints of {self.robot.name!r} (no motor)"
            )
        found = (np.array(idx, dtype=np.intp), set(self.partition.actuated) <= set(idx))
        if key is not None:
            self._redundant[key] = found
        return found

    # -- §4.3: the direct dynamic model --------------------------------------------------------
    def _reduced(self, q: np.ndarray, qd: np.ndarray, tau_a: np.ndarray) -> np.ndarray:
        """q̈_a of §4.3 at the state of the last :meth:`_prepare` (S and c there)."""
        M = pin.crba(self.model, self.data, q)  # A_tr (symmetric; the tree is depth first)
        self._M[:] = M  # (in place: the compiled kernels write the same array)
        np.dot(M, self._S, out=self._MS)
        np.dot(self._S.T, self._MS, out=self._M_a)  # M_a = Sᵀ A_tr S
        h = pin.rnea(self.model, self.data, q, qd, self._c)  # A_tr c + H_tr
        np.dot(self._S.T, h, out=self._h_a)
        np.subtract(tau_a, self._h_a, out=self._tau_a)
        _, x, info = lapack.dposv(self._M_a, self._tau_a)
        if info != 0:
            raise ValueError(
                f"robot: the reduced mass matrix M_a of {self.robot.name!r} is not positive "
                f"definite here (links without inertia, or a non-finite state)"
            )
        return np.asarray(x)

    def direct(self, q: np.ndarray, qd: np.ndarray, tau_a: np.ndarray) -> np.ndarray:
        """q̈_a from the actuators' torques τ_a at (q, q̇) (000 §4.3): eq. (13) gives q̈ = S q̈_a + c
        (q̈_p = G q̈_a − G_p⁻¹ J̇_c q̇); put into eq. (24),

            M_a q̈_a = τ_a − Sᵀ (A_tr c + H_tr),   M_a = [I Gᵀ] A_tr [I; G],

        solved by Cholesky (M_a is positive definite). A_tr from CRBA, A_tr c + H_tr from one RNEA
        with q̈ = c. Raises :class:`SingularSchemeError` where G_p is singular."""
        qv, vv = self._state(q, qd)
        ta = check_vector(tau_a, (self.n,), "tau_a")
        core = self._core
        if core is not None and core.direct(qv, vv, ta, self._out_n) == 0:
            return self._out_n.copy()
        self._prepare(qv, vv)
        return self._reduced(qv, vv, ta)

    def accelerations(self, q: np.ndarray, qd: np.ndarray, tau_a: np.ndarray) -> np.ndarray:
        """q̈ of every joint from τ_a: :meth:`direct`'s q̈_a, then q̈ = S q̈_a + c (eq. 10, 13)."""
        core = self._core
        if core is not None:
            qv, vv = self._state(q, qd)
            ta = check_vector(tau_a, (self.n,), "tau_a")
            if core.accelerations(qv, vv, ta, self._out_nq) == 0:
                return np.array(self._robot_order(self._out_nq))
        self._qdd_a1[: self.n] = self.direct(q, qd, tau_a)
        return self._robot_order(self._Sc @ self._qdd_a1)

    def terms(self, q: np.ndarray, qd: np.ndarray) -> ReducedTerms:
        """The reduced model at (q, q̇), M_a q̈_a + h_a = τ_a (§4.3), as copies: what a torque-level
        controller needs (τ_a is affine in q̈_a)."""
        qv, vv = self._state(q, qd)
        core = self._core
        zero = np.zeros(self.n)
        if core is None or core.direct(qv, vv, zero, self._out_n) != 0:
            self._prepare(qv, vv)
            self._reduced(qv, vv, zero)
        return ReducedTerms(
            M_a=self._M_a.copy(),
            h_a=self._h_a.copy(),
            S=np.array(self._robot_order(self._S)),
            c=np.array(self._robot_order(self._c)),
        )

    def energy(self, q: np.ndarray, qd: np.ndarray) -> tuple[float, float]:
        """(kinetic, potential) energy (J) of the robot and its object at (q, q̇): ½ q̇ᵀ A_tr q̇ and
        −Σ m_i gᵀ c_i (pinocchio's, with this gravity)."""
        qv, vv = self._state(q, qd)
        return (
            float(pin.computeKineticEnergy(self.model, self.data, qv, vv)),
            float(pin.computePotentialEnergy(self.model, self.data, qv)),
        )

    # -- for the simulator (the tree's order, trusted arrays) ------------------------------------
    def _stage(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        tau_a: np.ndarray,
        kp: float,
        kd: float,
        out: np.ndarray,
    ) -> None:
        """q̈ of every joint (into ``out``) with Baumgarte's terms in the closure at acceleration
        level, J_c q̈ + J̇_c q̇ = −k_d J_c q̇ − k_p e (e: :meth:`_closure_error`); exactly eq. (13)
        on a closed state."""
        core = self._core
        if core is not None:
            if core.stage(q, qd, tau_a, kp, kd, out) == 0:
                return
            with self._reference():  # (the Python stage: it names what failed)
                self._stage(q, qd, tau_a, kp, kd, out)
            return
        self._kinematics(q, qd)
        if kp != 0.0 or kd != 0.0:
            e = self._closure_error()
            np.dot(self._J_c, qd, out=self._Jv)
            self._Jv *= kd
            self._bias += self._Jv
            np.multiply(e, kp, out=self._Jv)
            self._bias += self._Jv
        self._solve_dependent()
        self._qdd_a1[: self.n] = self._reduced(q, qd, tau_a)
        np.dot(self._Sc, self._qdd_a1, out=out)

    def _potential(self) -> float:
        """The potential energy (J) at the last state a call computed (pinocchio's, on this
        model or the compiled kernels' copy of it)."""
        core = self._core
        if core is not None:
            return float(core.potential())
        return float(pin.computePotentialEnergy(self.model, self.data))

    def _closure_error(self) -> np.ndarray:
        """e = [p_A − p_B; log₃(R_A R_Bᵀ)] in frame-0 axes on the loop's rows, at the last
        kinematics pass (ė = J_c q̇ to first order: ClosedChain.closure_error_fast's error; the
        compiled kernels write it at every pass)."""
        e = self._e6
        if self._core is not None:
            return e if self._all_rows else e[self.rows]
        oMa, oMb = self.data.oMf[self.frame_a], self.data.oMf[self.frame_b]
        np.subtract(oMa.translation, oMb.translation, out=e[:3])
        np.dot(oMa.rotation, oMb.rotation.T, out=self._R_rel)
        e[3:] = pin.log3(self._R_rel)
        return e if self._all_rows else e[self.rows]
