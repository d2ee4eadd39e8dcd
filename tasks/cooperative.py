"""Cooperative task space (000 eq. 28-31) and its minimum representations (eq. 32-39).

The object frame is rigidly attached to both hands: its placement in loop frame A (frame 11) and in
loop frame B (frame 10) is fixed at the grasp. Seen through either chain, its twist is

    V_tsk = ½ (⁰J_obj,A + ⁰J_obj,B) q̇ = J_tsk q̇          (eq. 30: J_tsk = ½ [⁰J₁₁ ⁰J₁₀], at the object point)

where ⁰J_obj,X = [I −[r_X]×; 0 I] ⁰J_X shifts frame X's twist to the object point (r_X from X's origin
to the point, frame-0 axes). The relative twist V_rel = [−⁰J₁₁ ⁰J₁₀] q̇ = −J_c q̇ is the loop closure
(``qpctrl.constraints.LoopClosure``). A selection matrix H keeps the rows a task needs: the plane's
normal uᵀ for point on plane (H₁, eq. 36), the three translations for point to point (H₂, eq. 39), all
six for the object's pose on the passive-grasp model (000 §5.3).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from qpctrl.closed_chain import LWA, ClosedChain
from qpctrl.models import Robot
from qpctrl.models.robot import OBJECT_FRAMES

from .base import Priority, Task, check_vector


class ObjectFrame:
    """The held object's frame, seen through both chains (computed once per configuration).

    ``placement`` is the object frame's world pose at ``robot.q_grasp`` (default: at the midpoint of
    the two contact frames, with the base's orientation).
    """

    def __init__(self, robot: Robot, placement: pin.SE3 | None = None) -> None:
        a, b = robot.loop_frames
        self.frame_a, self.frame_b = robot.frame_id(a), robot.frame_id(b)
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, robot.q_grasp)
        if placement is None:
            ca, cb = robot.contacts or robot.loop_frames
            mid = 0.5 * (
                data.oMf[robot.frame_id(ca)].translation + data.oMf[robot.frame_id(cb)].translation
            )
            placement = pin.SE3(np.eye(3), mid)
        self.initial = placement.copy()
        offset_a = data.oMf[self.frame_a].actInv(placement)
        offset_b = data.oMf[self.frame_b].actInv(placement)
        self._ta, self._tb = offset_a.translation.copy(), offset_b.translation.copy()
        self._Ra = offset_a.rotation.copy()
        self._stamp = -1
        self._chain: ClosedChain | None = None
        self._rotation_stamp = -1
        self.position = placement.translation.copy()
        self._rotation = placement.rotation.copy()
        self.J = np.zeros((6, robot.nq))  #: J_tsk at the object point (eq. 30)
        self.J3 = self.J[:3]  #: its translation rows (a view)
        # J_tsk = B [⁰J_A; ⁰J_B] with B = ½ [I −[r_A]× I −[r_B]×; 0 I 0 I]
        self._B = np.zeros((6, 12))
        self._B[:3, :3] = self._B[:3, 6:9] = 0.5 * np.eye(3)
        self._B[3:, 3:6] = self._B[3:, 9:] = 0.5 * np.eye(3)
        # the default point has frames of its own in the model (one per chain): pinocchio then gives
        # the shifted Jacobians ⁰J_obj,A and ⁰J_obj,B directly
        self._frames: tuple[int, int] | None = None
        self._frame_chain: ClosedChain | None = None
        self._p_a = self._p_b = self.position
        model = robot.model
        if all(model.existFrame(f) for f in OBJECT_FRAMES):
            ids = tuple(model.getFrameId(f) for f in OBJECT_FRAMES)
            if all(data.oMf[i].isApprox(placement, 1e-12) for i in ids):
                self._frames = (ids[0], ids[1])

    def update(self, chain: ClosedChain) -> None:
        """Object position and J_tsk at the chain's configuration; a no-op when already done for it."""
        if self._stamp == chain.stamp and self._chain is chain:
            return
        self._stamp = chain.stamp
        self._chain = chain
        if self._frames is not None:
            fa, fb = self._frames
            if self._frame_chain is not chain:
                # views of the chain's frame placements (pinocchio writes them in place)
                oMf = chain.data.oMf
                self._p_a, self._p_b = oMf[fa].translation, oMf[fb].translation
                self._frame_chain = chain
            model, data = chain.model, chain.data
            np.add(
                pin.getFrameJacobian(model, data, fa, LWA),
                pin.getFrameJacobian(model, data, fb, LWA),
                out=self.J,
            )
            self.J *= 0.5
            np.add(self._p_a, self._p_b, out=self.position)
            self.position *= 0.5
            return
        ra = chain.R_A @ self._ta  # from A's origin to the point, frame-0 axes
        rb = chain.R_B @ self._tb
        pos = self.position
        np.add(chain.p_A, chain.p_B, out=pos)
        pos += ra
        pos += rb
        pos *= 0.5
        x, y, z = ra.tolist()
        self._B[:3, 3:6] = (
            (0.0, 0.5 * z, -0.5 * y),
            (-0.5 * z, 0.0, 0.5 * x),
            (0.5 * y, -0.5 * x, 0.0),
        )
        x, y, z = rb.tolist()
        self._B[:3, 9:] = (
            (0.0, 0.5 * z, -0.5 * y),
            (-0.5 * z, 0.0, 0.5 * x),
            (0.5 * y, -0.5 * x, 0.0),
        )
        np.matmul(self._B, chain.J_AB, out=self.J)

    @property
    def rotation(self) -> np.ndarray:
        """The object's orientation (through chain A), computed when asked."""
        if self._rotation_stamp != self._stamp and self._chain is not None:
            self._rotation_stamp = self._stamp
            np.matmul(self._chain.R_A, self._Ra, out=self._rotation)
        return self._rotation


class ObjectPointTask(Task):
    """Point to point (eq. 38-39, H₂ = [I₃ 0]): the object point follows a position target.

    e = p_ref − p (m, frame-0 axes); J = the translation rows of J_tsk.
    """

    dim = 3

    def __init__(
        self,
        obj: ObjectFrame,
        name: str = "object_point",
        gain: float = 1.0,
        weight: float | np.ndarray = 1.0,
        priority: Priority = "soft",
        lm_damping: float = 0.0,
    ) -> None:
        super().__init__(name, gain, weight, priority, lm_damping)
        self.obj = obj
        self.target = obj.initial.translation.copy()
        self.target_velocity = np.zeros(3)
        self._moving = False  # a non-zero feed-forward velocity

    def set_target(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Target position (m) and feed-forward velocity (m/s, default 0), frame-0 axes."""
        self.target[:] = check_vector(position, (3,), f"{self.name}.target")
        if velocity is None:
            self.target_velocity[:] = 0.0
            self._moving = False
        else:
            self.target_velocity[:] = check_vector(velocity, (3,), f"{self.name}.target_velocity")
            self._moving = True

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        obj = self.obj
        obj.update(chain)
        np.subtract(self.target, obj.position, out=self._error)
        J[:] = obj.J3
        np.multiply(self._error, self.gain / dt, out=v)
        if self._moving:
            v += self.target_velocity


class PointOnPlaneTask(Task):
    """Point on plane (eq. 35-37, H₁ = [uᵀ 0]): the object point converges to the plane uᵀx = d.

    One row: e = d − uᵀp (m), J = uᵀ J_tsk[:3]. The plane may move and tilt along the trajectory
    (``set_plane`` with rates); the feed-forward is ḋ − u̇ᵀp.
    """

    dim = 1

    def __init__(
        self,
        obj: ObjectFrame,
        normal: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 1.0),
        offset: float | None = None,
        name: str = "point_on_plane",
        gain: float = 1.0,
        weight: float | np.ndarray = 1.0,
        priority: Priority = "soft",
        lm_damping: float = 0.0,
    ) -> None:
        super().__init__(name, gain, weight, priority, lm_damping)
        self.obj = obj
        self.normal = np.zeros(3)
        self.normal_rate = np.zeros(3)
        self.offset = 0.0
        self.offset_rate = 0.0
        u = self._unit(normal)
        self.set_plane(u, float(u @ obj.initial.translation) if offset is None else offset)

    def _unit(self, normal: np.ndarray | tuple[float, float, float]) -> np.ndarray:
        u = check_vector(normal, (3,), f"{self.name}.normal")
        norm = float(np.linalg.norm(u))
        if norm < 1e-9:
            raise ValueError(f"{self.name}.normal: expected a non-zero vector, got {u}")
        return u / norm

    def set_plane(
        self,
        normal: np.ndarray,
        offset: float,
        normal_rate: np.ndarray | None = None,
        offset_rate: float = 0.0,
    ) -> None:
        """The plane {x : uᵀx = d} with u = normal/‖normal‖ and d = ``offset`` (m), and their rates."""
        self.normal[:] = self._unit(normal)
        d = float(offset)
        if not np.isfinite(d):
            raise ValueError(f"{self.name}.offset: expected a finite number, got {offset!r}")
        self.offset = d
        self.normal_rate[:] = (
            0.0
            if normal_rate is None
            else check_vector(normal_rate, (3,), f"{self.name}.normal_rate")
        )
        rate = float(offset_rate)
        if not np.isfinite(rate):
            raise ValueError(
                f"{self.name}.offset_rate: expected a finite number, got {offset_rate!r}"
            )
        self.offset_rate = rate

    def set_plane_through(self, normal: np.ndarray, point: np.ndarray) -> None:
        """The plane with this normal through this point."""
        u = self._unit(normal)
        self.set_plane(u, float(u @ check_vector(point, (3,), f"{self.name}.point")))

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        self.obj.update(chain)
        u = self.normal
        self._error[0] = self.offset - float(u @ self.obj.position)
        J[0] = u @ self.obj.J[:3]
        v[0] = (
            self.offset_rate
            - float(self.normal_rate @ self.obj.position)
            + self.gain / dt * self._error[0]
        )


class ObjectPoseTask(Task):
    """The object's full pose (6 rows of J_tsk), for the passive-grasp model of 000 §5.3.

    e = [p_ref − p; R log₃(Rᵀ R_ref)] (frame-0 axes), J = J_tsk.
    """

    dim = 6

    def __init__(
        self,
        obj: ObjectFrame,
        name: str = "object_pose",
        gain: float = 1.0,
        weight: float | np.ndarray = 1.0,
        priority: Priority = "soft",
        lm_damping: float = 0.0,
    ) -> None:
        super().__init__(name, gain, weight, priority, lm_damping)
        self.obj = obj
        self.target = obj.initial.copy()
        self.target_velocity = np.zeros(6)

    def set_target(self, placement: pin.SE3, velocity: np.ndarray | None = None) -> None:
        """Target pose and feed-forward twist [v; ω] (frame-0 axes, at the object point)."""
        if not isinstance(placement, pin.SE3):
            raise ValueError(
                f"{self.name}.target: expected a pinocchio.SE3, got {type(placement).__name__}"
            )
        check_vector(placement.homogeneous, (4, 4), f"{self.name}.target")
        self.target = placement.copy()
        self.target_velocity[:] = (
            0.0
            if velocity is None
            else check_vector(velocity, (6,), f"{self.name}.target_velocity")
        )

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        self.obj.update(chain)
        R = self.obj.rotation
        self._error[:3] = self.target.translation - self.obj.position
        self._error[3:] = R @ pin.log3(R.T @ self.target.rotation)
        J[:] = self.obj.J
        np.multiply(self._error, self.gain / dt, out=v)
        v += self.target_velocity
