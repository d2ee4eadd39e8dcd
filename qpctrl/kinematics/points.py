"""Points the tasks and constraints read: the held object's frame (000 eq. 30) and points on links.

The object frame is rigidly attached to both hands: its placement in loop frame A (frame 11) and in
loop frame B (frame 10) is fixed at the grasp. Seen through either chain, its twist is

    V_tsk = ½ (⁰J_obj,A + ⁰J_obj,B) q̇ = J_tsk q̇          (eq. 30: J_tsk = ½ [⁰J₁₁ ⁰J₁₀], at the object point)

where ⁰J_obj,X = [I −[r_X]×; 0 I] ⁰J_X shifts frame X's twist to the object point (r_X from X's origin
to the point, frame-0 axes). A :class:`LinkPoint` is a point fixed on any link with its Jacobian
(002's virtual objects sit on such points). Both are computed once per configuration of a
:class:`~qpctrl.kinematics.ClosedChain`, whichever task or constraint asks first.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from qpctrl.checks import check_vector, in_place
from qpctrl.models import Robot
from qpctrl.models.robot import OBJECT_FRAMES

from .chain import LWA, ClosedChain


class ObjectFrame:
    """The held object's frame, seen through both chains (computed once per configuration).

    ``placement`` is the object frame's world pose at ``robot.q_grasp`` (default:
    ``robot.object_placement()``, the midpoint of the two contact frames with the base's
    orientation, moved by the robot's ``object_offset``).
    """

    def __init__(self, robot: Robot, placement: pin.SE3 | None = None) -> None:
        a, b = robot.loop_frames
        self.frame_a, self.frame_b = robot.frame_id(a), robot.frame_id(b)
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, robot.q_grasp)
        if placement is None:
            placement = robot.object_placement()
        self.initial = placement.copy()
        contacts = robot.contacts or robot.loop_frames
        #: half the distance between the two contacts (the hands) at the grasp (m): a turn θ of the
        #: object moves each hand by about ``half_width`` · θ
        self.half_width = 0.5 * float(
            np.linalg.norm(
                data.oMf[robot.frame_id(contacts[0])].translation
                - data.oMf[robot.frame_id(contacts[1])].translation
            )
        )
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


class LinkPoint:
    """A point fixed on a link: ``offset`` (m) in the frame ``frame``'s axes from its origin."""

    def __init__(
        self,
        robot: Robot,
        frame: str,
        offset: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        self.offset = check_vector(offset, (3,), f"{frame}.offset").copy()
        self.position = np.zeros(3)
        self.J = np.zeros((3, robot.nq))
        self._stamp = -1
        self._chain: ClosedChain | None = None

    offset = in_place("offset", 3)  # read in place by a compiled step
    """The point's offset in its frame (m; assigning copies into the array a compiled step reads)."""

    def update(self, chain: ClosedChain) -> None:
        """Recompute ``position`` and its Jacobian ``J`` (frame-0 axes) from ``chain`` (once per chain update)."""
        if self._stamp == chain.stamp and self._chain is chain:
            return
        self._stamp = chain.stamp
        self._chain = chain
        oMf: pin.SE3 = chain.data.oMf[self.frame_id]
        r = oMf.rotation @ self.offset
        self.position[:] = oMf.translation + r
        Jf = chain.frame_jacobian(self.frame_id)
        # v_p = v_f + ω × r = v_f − [r]× ω
        self.J[:] = Jf[:3]
        self.J[0] -= r[1] * Jf[5] - r[2] * Jf[4]
        self.J[1] -= r[2] * Jf[3] - r[0] * Jf[5]
        self.J[2] -= r[0] * Jf[4] - r[1] * Jf[3]
