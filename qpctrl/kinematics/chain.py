"""Constraint kinematics of a closed chain (000 §3, 001 §3).

Twist convention (used everywhere in qpctrl): a twist is V = [v; ω] (linear first, as 000 eq. 4-5 and
pinocchio's ``Motion``), with v the velocity of the frame's origin and both v and ω expressed in the
axes of frame 0 (the base, ``torso`` for the NAO). This is pinocchio's ``LOCAL_WORLD_ALIGNED``
reference frame. ``⁰J_f`` maps q̇ of the whole tree to the twist of frame f.

With the loop frames A (frame 11, on link 5) and B (frame 10, on link 10), the constraint Jacobian is

    J_c = ⁰J_11 − ⁰J_10 = [⁰J_11  −⁰J_10]                       (eq. 7, 14 of 000)

(⁰J_11 has non-zero columns on the right arm only, ⁰J_10 on the left), restricted to the loop's rows
(all six for a spatial loop). A :class:`ClosedChain` computes one kinematics pass per configuration
(``update``) and everything else is read from it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from qpctrl.errors import ClosureError, SingularSchemeError
from qpctrl.linalg import rank
from qpctrl.models import Robot

from .partition import Partition

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
LOCAL = pin.ReferenceFrame.LOCAL


@dataclass
class Blocks:
    """The blocks of eq. (8) of 000 at one configuration.

    [G_a  G_p  0  ] [q̇_a]
    [G_ac G_pc G_c] [q̇_p] = 0,   G = −G_p⁻¹ G_a (eq. 11),  q̇_c = G_cut q̇_a with
                    [q̇_c]        G_cut = −G_c⁻¹ (G_ac + G_pc G) (eq. 12).

    The rows are those of J_c premultiplied by an orthogonal Q = [Q₂ Q₁]ᵀ in which the cut joints'
    columns vanish from the first block (Q₁ spans J_c's cut columns): this is the "rearranging of the
    rows" of 000 in a basis where it is exact for any cut joint.
    """

    G_a: np.ndarray
    G_p: np.ndarray
    G_ac: np.ndarray
    G_pc: np.ndarray
    G_c: np.ndarray
    Q: np.ndarray


class ClosedChain:
    """Closed-chain kinematics of ``robot`` (its ``loop``) for a joint ``partition``.

    Call :meth:`update` with q once per configuration (one pinocchio pass: forward kinematics, joint
    Jacobians, frame placements); read the Jacobians and blocks afterwards.
    """

    def __init__(self, robot: Robot, partition: Partition | None = None) -> None:
        loop = robot.loop_frames
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.frame_a = robot.frame_id(loop[0])
        self.frame_b = robot.frame_id(loop[1])
        self.rows = np.array(robot.loop_rows, dtype=int)
        self.partition = partition.checked(robot) if partition is not None else None
        self.q: np.ndarray = np.full(robot.nq, np.nan)
        self.J_A = np.zeros((6, robot.nq))  #: ⁰J_11 (LOCAL_WORLD_ALIGNED), at the last update
        self.J_B = np.zeros((6, robot.nq))  #: ⁰J_10
        self._J_AB = np.zeros((12, robot.nq))
        self._J_AB_stamp = -1
        self._J_c = np.zeros((len(self.rows), robot.nq))
        self._J_c_stamp = -1
        self._frame_jacobians: dict[int, np.ndarray] = {}
        self._acc_data: pin.Data | None = None  # for the acceleration term, kept apart from data
        self._check: ClosedChain | None = None  # the second chain of closure_at
        self._zero_acc = np.zeros(robot.nq)
        self.stamp = 0  #: counts updates, so dependents can cache per configuration
        # the loop frames' rotations and positions: numpy views of ``data.oMf`` (pinocchio writes the
        # placements in place, so the views always show the last update; reading them costs nothing)
        oMa, oMb = self.data.oMf[self.frame_a], self.data.oMf[self.frame_b]
        self.R_A: np.ndarray = oMa.rotation
        self.p_A: np.ndarray = oMa.translation
        self.R_B: np.ndarray = oMb.rotation
        self.p_B: np.ndarray = oMb.translation
        for view in (self.R_A, self.p_A, self.R_B, self.p_B):
            view.flags.writeable = False  # pinocchio's own memory: read, never write
        self._R_Bt = self.R_B.T
        self._R_rel = np.zeros((3, 3))
        self._all_rows = len(self.rows) == 6

    # -- the one kinematics pass ---------------------------------------------------------------------
    def update(self, q: np.ndarray) -> None:
        """Kinematics at ``q``: forward kinematics, joint Jacobians and frame placements, once."""
        self.update_unchecked(self.robot.check_configuration(q))

    def update_unchecked(self, q: np.ndarray) -> None:
        """:meth:`update` for a q already known to be a finite float array of shape (nq,)."""
        pin.computeJointJacobians(self.model, self.data, q)  # includes the forward kinematics
        pin.updateFramePlacements(self.model, self.data)
        self.q = q  # the caller does not modify q afterwards (the controller never does)
        self.stamp += 1
        if self._frame_jacobians:
            self._frame_jacobians.clear()
        self.J_A = pin.getFrameJacobian(self.model, self.data, self.frame_a, LWA)
        self.J_B = pin.getFrameJacobian(self.model, self.data, self.frame_b, LWA)

    @property
    def J_AB(self) -> np.ndarray:
        """[⁰J_11; ⁰J_10] stacked (12 × n), for tasks that mix both in one product."""
        if self._J_AB_stamp != self.stamp:
            self._J_AB[:6] = self.J_A
            self._J_AB[6:] = self.J_B
            self._J_AB_stamp = self.stamp
        return self._J_AB

    @property
    def J_c(self) -> np.ndarray:
        """J_c = ⁰J₁₁ − ⁰J₁₀ on the loop's rows (eq. 7, 14), for the last update."""
        if self._J_c_stamp != self.stamp:
            self.write_J_c(self._J_c)
            self._J_c_stamp = self.stamp
        return self._J_c

    def write_J_c(self, out: np.ndarray) -> None:
        """Write J_c into ``out`` (the controller writes it straight into its QP rows)."""
        if self._all_rows:
            np.subtract(self.J_A, self.J_B, out=out)
        else:
            np.subtract(self.J_A[self.rows], self.J_B[self.rows], out=out)

    def frame_jacobian(self, frame_id: int) -> np.ndarray:
        """⁰J of any frame (LOCAL_WORLD_ALIGNED) from the last update's joint Jacobians, cached."""
        if frame_id == self.frame_a:
            return self.J_A
        if frame_id == self.frame_b:
            return self.J_B
        J = self._frame_jacobians.get(frame_id)
        if J is None:
            J = pin.getFrameJacobian(self.model, self.data, frame_id, LWA)
            self._frame_jacobians[frame_id] = J
        return J

    # -- position level ------------------------------------------------------------------------------
    @property
    def relative_placement(self) -> pin.SE3:
        """¹⁰M₁₁ = (⁰M₁₀)⁻¹ ⁰M₁₁: frame A in frame B (identity when the loop is closed)."""
        return self.data.oMf[self.frame_b].actInv(self.data.oMf[self.frame_a])

    def closure_error(self) -> np.ndarray:
        """The 6-D closure error e = log₆(¹⁰M₁₁) = [v; ω] (translation in m, rotation in rad), in the
        axes of frame A (≈ frame B). Zero iff eq. (3) of 000 holds."""
        return np.asarray(pin.log6(self.relative_placement).vector)

    def closure_error_fast(self, out: np.ndarray) -> None:
        """The closure error as e_w = [p_A − p_B; log₃(R_A R_Bᵀ)] in frame-0 axes, into ``out``.

        Its derivative is J_c q̇ up to second order in the error: what the controller's closure
        equality corrects. Its norms
        are the distance between the two frames' origins and the angle between them.
        """
        np.subtract(self.p_A, self.p_B, out=out[:3])
        self.R_A.dot(self._R_Bt, out=self._R_rel)
        out[3:] = pin.log3(self._R_rel)  # = R_B log₃(R_Bᵀ R_A)

    def closure_at(self, q: np.ndarray, error: np.ndarray, J_c: np.ndarray) -> None:
        """:meth:`closure_error_fast` and J_c (:meth:`write_J_c`) at another configuration ``q`` (a
        finite float array of shape (nq,)), through a second chain with data of its own: the last
        :meth:`update` is left as it was."""
        if self._check is None:
            self._check = ClosedChain(self.robot)
        check = self._check
        check.update_unchecked(q)
        check.closure_error_fast(error)
        check.write_J_c(J_c)

    def closure_jacobian(self) -> np.ndarray:
        """∂e/∂q of :meth:`closure_error`, exact: Jlog₆(M) (ᴬJ_A − Ad(M⁻¹) ᴮJ_B), M = ¹⁰M₁₁, with the
        LOCAL Jacobians of A and B (from the same kinematics pass)."""
        M = self.relative_placement
        JA = pin.getFrameJacobian(self.model, self.data, self.frame_a, LOCAL)
        JB = pin.getFrameJacobian(self.model, self.data, self.frame_b, LOCAL)
        return np.asarray(pin.Jlog6(M) @ (JA - M.inverse().action @ JB))

    # -- eq. (8)-(19) --------------------------------------------------------------------------------
    def _partition(self, partition: Partition | None) -> Partition:
        part = partition if partition is not None else self.partition
        if part is None:
            raise ValueError("partition: none given here or to ClosedChain(robot, partition)")
        return part if partition is None else part.checked(self.robot)

    def blocks(self, partition: Partition | None = None) -> Blocks:
        """G_a, G_p, G_ac, G_pc, G_c of eq. (8) at the last :meth:`update`."""
        part = self._partition(partition)
        a, p, c = list(part.actuated), list(part.passive), list(part.cut)
        m = len(self.rows)
        if c:
            Q, _ = np.linalg.qr(self.J_c[:, c], mode="complete")
            Q = np.roll(
                Q, -len(c), axis=1
            )  # [Q₂ Q₁]: complement first, then the cut columns' range
        else:
            Q = np.eye(m)
        rotated = Q.T @ self.J_c
        top, bottom = slice(0, m - len(c)), slice(m - len(c), m)
        return Blocks(
            G_a=rotated[top][:, a],
            G_p=rotated[top][:, p],
            G_ac=rotated[bottom][:, a],
            G_pc=rotated[bottom][:, p],
            G_c=rotated[bottom][:, c],
            Q=Q,
        )

    def G(self, partition: Partition | None = None, blocks: Blocks | None = None) -> np.ndarray:
        """G = −G_p⁻¹ G_a (eq. 11): q̇_p = G q̇_a (eq. 10). Raises :class:`SingularSchemeError` when G_p
        is singular here."""
        b = blocks if blocks is not None else self.blocks(partition)
        _check_invertible(b.G_p, "G_p")
        return np.asarray(-np.linalg.solve(b.G_p, b.G_a))

    def G_cut(self, partition: Partition | None = None, blocks: Blocks | None = None) -> np.ndarray:
        """−G_c⁻¹ (G_ac + G_pc G) (eq. 12): q̇_c = G_cut q̇_a (empty when there is no cut joint)."""
        b = blocks if blocks is not None else self.blocks(partition)
        G = self.G(blocks=b)
        if b.G_c.size == 0:
            return np.zeros((0, b.G_a.shape[1]))
        _check_invertible(b.G_c, "G_c")
        return np.asarray(-np.linalg.solve(b.G_c, b.G_ac + b.G_pc @ G))

    def velocity_map(self, partition: Partition | None = None) -> np.ndarray:
        """S (nq × n_a) with q̇ = S q̇_a for every closed-loop motion: rows of q_a are I, of q_p G and
        of q_c G_cut (eq. 10, 12, 18)."""
        part = self._partition(partition)
        b = self.blocks(part)
        G = self.G(blocks=b)
        S = np.zeros((self.robot.nq, len(part.actuated)))
        S[list(part.actuated)] = np.eye(len(part.actuated))
        S[list(part.passive)] = G
        if part.cut:
            S[list(part.cut)] = self.G_cut(blocks=b)
        return S

    def J_a(self, partition: Partition | None = None, through: str = "A") -> np.ndarray:
        """The closed-loop Jacobian J_a: object twist = J_a q̇_a (eq. 17-19), through the chain of
        frame A (``through="A"``, the right arm, eq. 19) or of frame B (``"B"``); both agree."""
        S = self.velocity_map(partition)
        J = self.J_A if through == "A" else self.J_B
        if through not in ("A", "B"):
            raise ValueError(f"through: expected 'A' or 'B', got {through!r}")
        return np.asarray(J @ S)

    # -- acceleration level (eq. 13) -----------------------------------------------------------------
    def acceleration_term(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """J̇_c q̇ of eq. (13): the relative classical acceleration of A and B at q̈ = 0.

        This is a separate pinocchio pass (q, q̇, q̈ = 0); it leaves the Jacobians of :meth:`update`
        untouched only if called with the same q.
        """
        q = self.robot.check_configuration(q)
        v = self.robot.check_configuration(qdot, "qdot")
        return self.acceleration_term_unchecked(q, v)

    def acceleration_term_unchecked(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """:meth:`acceleration_term` for arrays known to be valid (its own pinocchio data)."""
        if self._acc_data is None:
            self._acc_data = self.model.createData()
        data = self._acc_data
        pin.forwardKinematics(self.model, data, q, v, self._zero_acc)
        pin.updateFramePlacements(self.model, data)
        acc_a = pin.getFrameClassicalAcceleration(self.model, data, self.frame_a, LWA).vector
        acc_b = pin.getFrameClassicalAcceleration(self.model, data, self.frame_b, LWA).vector
        return np.asarray((acc_a - acc_b)[self.rows])

    def dependent_accelerations(
        self, qdd_a: np.ndarray, bias: np.ndarray, partition: Partition | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(q̈_p, q̈_c) from q̈_a by eq. (13): [G_a G_p 0; G_ac G_pc G_c] q̈ + J̇_c q̇ = 0, with
        ``bias`` = J̇_c q̇ from :meth:`acceleration_term`."""
        part = self._partition(partition)
        b = self.blocks(part)
        rb = b.Q.T @ np.asarray(bias, dtype=float)
        m_top = b.G_p.shape[0]
        _check_invertible(b.G_p, "G_p")
        qdd_p = -np.linalg.solve(b.G_p, b.G_a @ qdd_a + rb[:m_top])
        if not part.cut:
            return qdd_p, np.zeros(0)
        _check_invertible(b.G_c, "G_c")
        qdd_c = -np.linalg.solve(b.G_c, b.G_ac @ qdd_a + b.G_pc @ qdd_p + rb[m_top:])
        return qdd_p, qdd_c

    # -- Newton projection (eq. 3) -------------------------------------------------------------------
    def close(
        self,
        q: np.ndarray,
        fixed: Sequence[int] | None = None,
        tol: float = 1e-12,
        max_iterations: int = 100,
        singular_tol: float = 1e-9,
    ) -> np.ndarray:
        """Solve eq. (3) of 000: the joints not in ``fixed`` (default: the partition's passive and cut
        joints are free, its actuated ones fixed) are moved so the loop closes, ‖e‖ ≤ ``tol``.

        Levenberg-Marquardt on the exact closure Jacobian (Gauss-Newton steps, hence quadratic
        convergence, once the damping has vanished near the solution). Raises
        :class:`~qpctrl.errors.ClosureError` when it does not converge: reason ``"singular"`` when the
        free joints' Jacobian is rank deficient where it started and where it stopped (the free joints
        cannot correct every error direction: a singular scheme or configuration), ``"unreachable"``
        otherwise (the fixed joints put the grasp out of reach: the error has a non-zero minimum).
        Leaves the chain updated at the returned (or last tried) configuration.
        """
        qk = self.robot.check_configuration(q).copy()
        if fixed is None:
            fixed = self._partition(None).actuated
        free = np.array([i for i in range(self.robot.nq) if i not in set(fixed)], dtype=int)
        rows = self.rows

        def free_jacobian() -> tuple[np.ndarray, float]:
            Jf = self.closure_jacobian()[rows][:, free]
            sv = np.linalg.svd(Jf, compute_uv=False)
            smallest = 0.0 if len(free) < len(rows) else float(sv[-1])
            return Jf, smallest / max(1.0, float(sv[0]))

        self.update(qk)
        e = self.closure_error()[rows]
        err = float(np.linalg.norm(e))
        Jf, sigma_start = free_jacobian()
        sigma = sigma_start
        mu = 1e-6
        for _ in range(max_iterations):
            if err <= tol or mu > 1e8:
                break
            A = np.vstack((Jf, np.sqrt(mu) * np.eye(len(free))))
            step = np.linalg.lstsq(A, np.concatenate((-e, np.zeros(len(free)))), rcond=None)[0]
            trial = qk.copy()
            trial[free] += step
            self.update(trial)
            e_trial = self.closure_error()[rows]
            err_trial = float(np.linalg.norm(e_trial))
            if err_trial < err:
                qk, e, err = trial, e_trial, err_trial
                Jf, sigma = free_jacobian()
                mu = max(mu / 10.0, 1e-15)
            else:
                mu *= 10.0
        self.update(qk)
        if err <= tol:
            return qk
        if sigma_start < singular_tol and sigma < singular_tol:
            raise ClosureError(
                f"cannot close the loop: the free joints' closure Jacobian is singular "
                f"(σ_min/σ_max = {sigma:.3g}), the error stops at ‖e‖ = {err:.3g}",
                reason="singular", residual=err, q=qk.copy(),
            )  # fmt: skip
        raise ClosureError(
            f"cannot close the loop: the closure error stalls at ‖e‖ = {err:.3g} (> tol {tol:g}); "
            "the fixed joints put the grasp out of reach",
            reason="unreachable", residual=err, q=qk.copy(),
        )  # fmt: skip


def _check_invertible(M: np.ndarray, name: str, rtol: float = 1e-10) -> None:
    if M.shape[0] != M.shape[1]:
        raise SingularSchemeError(f"{name} is {M.shape[0]}×{M.shape[1]}, not square")
    if M.size == 0:
        return
    sv = np.linalg.svd(M, compute_uv=False)
    if sv[-1] <= rtol * max(1.0, sv[0]):
        raise SingularSchemeError(
            f"{name} is singular here (σ_min = {sv[-1]:.3g}, rank {rank(M, rtol)} of "
            f"{M.shape[0]}): this actuation scheme cannot drive the closed chain at this configuration"
        )
