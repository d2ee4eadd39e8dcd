"""Multi-point compliance of a planar dual-arm robot holding an object (002 §2, eq. 1-31): the
transmission maps β and G of the object and of virtual objects on the links, on top of which
:func:`~qpctrl.compliance.joint_stiffness` (eq. 32-50) gives the joint stiffness.

**The object** (eq. 1-5): β_o = H J_o, G_o = H Sᵀ from :func:`qpctrl.models.planar.contact_matrices`
(point contacts with friction, l_c = 2, or a rigid grasp, l_c = 3).

**A virtual object** on a link of arm a at a point p (eq. 13-20): the virtual dual-arm robot of 002
Fig. 3 holds it with two virtual arms. Virtual arm 1 is arm a's joints from its base to that link:
its end-effector is p, J_a^1 its planar Jacobian (x, y, rotation) on those joints. Virtual arm 2
reaches the same link from the other side: arm a's distal joints (beyond the link), the object and
the other arm b. Its end-effector's displacement is J_a^2 dθ_distal plus the displacement arm b
imposes on arm a's end-effector through the object,

    H_oaᵀ H_oa S_oaᵀ (S_obᵀ)⁻¹ H_obᵀ H_ob J_ob dθ_b                              (eq. 20)

(each contact passing only the displacements it transmits). We read J_a^2 as the Jacobian of that
reverse chain: with arm a's end-effector held, turning distal joint j by dθ_j turns the link by −dθ_j
about joint j's axis, so J_a^2's column is minus the column joint j would have if the point were
beyond it; and the displacement at the contact is carried to p unchanged (it is a translation: a
point contact passes no rotation; with a rigid grasp its rotation is carried with the lever arm from
the contact to p, which eq. 20 as printed leaves out). S_vi = [I I], H_vi = I, so G_vi = [I; I] and
β_vi = J_vi (eq. 13-19). All planar vectors in the base's axes.

**Concatenated** (eq. 23-27): β = [β_v1; …; β_o], G = block-diag[G_v1, …, G_o], the desired C* =
block-diag[C_v1, …, C_o] (no cross compliance asked for; a virtual object's C_vi turned from its
link's axes to the base's) and W block-diagonal from the weights.

**The weights** (eq. 34's W): 002 gives none for §4, only the rule that W "can assign order of
priority to each object according to the given task" (§3). Its task is the object's compliance
and the virtual objects' the subtask ("the subtask is to avoid any collision", §4), so scenario
``mpcc_planar`` weighs the object's rows 1000 times a virtual object's: that priority's limit (the
design, and the compliance it gives the chain, no longer change with the ratio: 2e-6 of the
largest entry from 1000 : 1 to 1e5 : 1), not a value chosen to pass a check.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.linalg import block_diag

from qpctrl.checks import check_vector
from qpctrl.models import Robot
from qpctrl.models.planar import ContactMatrices, contact_matrices

from .statics import static_compliance
from .stiffness import ROW_WEIGHT, StiffnessSolution, check_compliance, joint_stiffness

L = 3  #: the object space's dimension in the plane (x, y, rotation)
AXES = ("link", "base")  #: the axes a virtual object's compliance is given in


@dataclass(frozen=True)
class VirtualObject:
    """002's virtual object: a point ``point`` (m) fixed in the frame of joint ``link`` (its body
    carries it), whose compliance ``compliance`` (3×3: m/N, m/N, rad/(N·m)) is asked for, with the
    weight ``weight`` of its rows in eq. (34). ``axes``: the compliance's axes, "link" (002's
    virtual object frame Σ_vo: the link's joint frame, x along a link of ``planar_5_5``, y across
    it) or "base"."""

    link: str
    point: tuple[float, float, float]
    compliance: np.ndarray
    weight: float = 1.0
    name: str = ""
    axes: str = "link"


@dataclass(frozen=True)
class Maps:
    """The maps at one configuration: β (rows: each virtual object's 2·3, then the object's
    l_c1 + l_c2), G, the desired C* and W, and the blocks they are made of."""

    beta: np.ndarray
    G: np.ndarray
    C_desired: np.ndarray
    W: np.ndarray
    contacts: ContactMatrices
    J_v: list[np.ndarray] = field(default_factory=list)  #: each virtual object's J_vi (eq. 20)


class MultiPointCompliance:
    """See the module docstring. ``robot``: a planar two-arm robot holding an object
    (``planar_5_5``, rigid or with point contacts); ``object_compliance``: C_o (3×3);
    ``virtual_objects``: :class:`VirtualObject` on links of either arm; ``object_weight``: the
    weight of the object's rows in eq. (34)."""

    def __init__(
        self,
        robot: Robot,
        object_compliance: np.ndarray,
        virtual_objects: Sequence[VirtualObject] = (),
        object_weight: float = 1.0,
        contact: str | None = None,
    ) -> None:
        self.robot = robot
        cm = contact_matrices(robot, robot.q_grasp, contact)  # ValueError: not a planar loop
        self.contact = cm.contact
        self.arm_joints = list(cm.arm_joints)
        self.C_o = check_compliance(object_compliance, L, "object_compliance")
        self.object_weight = _weight(object_weight, "object_weight")
        model = robot.model
        tips = [
            model.frames[robot.frame_id(n, "contacts")].parentJoint for n in robot.contacts or ()
        ]
        self._arms = [
            [int(model.joints[j].idx_q) for j in model.supports[tip] if j > 0] for tip in tips
        ]
        self.virtual_objects = list(virtual_objects)
        self._placed: list[tuple[int, int, np.ndarray]] = []  # (arm, joint id, point)
        for k, v in enumerate(self.virtual_objects):
            where = f"virtual_objects[{k}]"
            if not isinstance(v, VirtualObject):
                raise ValueError(f"{where}: expected a VirtualObject, got {type(v).__name__}")
            if v.link not in robot.joint_names:
                raise ValueError(f"{where}.link: unknown joint {v.link!r} of {robot.name!r}")
            index = robot.joint_names.index(v.link)
            arm = next((a for a, js in enumerate(self._arms) if index in js), None)
            if arm is None:
                raise ValueError(
                    f"{where}.link: {v.link!r} is on neither arm (arm joints: "
                    f"{[robot.joint_names[i] for i in self.arm_joints]})"
                )
            check_compliance(v.compliance, L, f"{where}.compliance")
            if v.axes not in AXES:
                raise ValueError(f"{where}.axes: expected one of {AXES}, got {v.axes!r}")
            _weight(v.weight, f"{where}.weight")
            point = check_vector(v.point, (3,), f"{where}.point")
            self._placed.append((arm, int(model.getJointId(v.link)), point))

    # -- the maps ----------------------------------------------------------------------------------
    def maps(self, q: np.ndarray | None = None) -> Maps:
        """β, G, C*, W at q (default the grasp): the module docstring."""
        robot = self.robot
        qv = robot.q_grasp if q is None else robot.check_configuration(q)
        cm = contact_matrices(robot, qv, self.contact)
        model = robot.model
        data = model.createData()
        pin.computeJointJacobians(model, data, qv)
        pin.updateFramePlacements(model, data)
        cols = {j: c for c, j in enumerate(self.arm_joints)}
        blocks, Gs, Cs, ws = [], [], [], []
        J_vs = []
        for v, (arm, jid, local) in zip(self.virtual_objects, self._placed, strict=True):
            J_v = self._virtual_jacobian(cm, data, arm, jid, local, cols)
            J_vs.append(J_v)
            blocks.append(J_v)
            Gs.append(np.vstack((np.eye(L), np.eye(L))))  # G_vi = H_vi S_viᵀ = [I; I] (eq. 18)
            Cs.append(self._in_base(v, data.oMi[jid].rotation))
            ws.append(np.full(2 * L, float(v.weight)))
        blocks.append(cm.beta_o)
        Gs.append(cm.G_o)
        Cs.append(self.C_o)
        ws.append(np.full(cm.beta_o.shape[0], self.object_weight))
        G = block_diag(*Gs)
        return Maps(
            beta=np.vstack(blocks),
            G=G,
            C_desired=block_diag(*Cs),
            W=np.diag(np.concatenate(ws)),
            contacts=cm,
            J_v=J_vs,
        )

    @staticmethod
    def _in_base(v: VirtualObject, rotation: np.ndarray) -> np.ndarray:
        """The virtual object's compliance in base axes: R C Rᵀ with R the link's planar rotation
        (axes = "link"), or as given."""
        C = np.asarray(v.compliance, dtype=float)
        if v.axes == "base":
            return C
        R = np.eye(L)
        R[:2, :2] = np.asarray(rotation)[:2, :2]
        return R @ C @ R.T

    def _virtual_jacobian(
        self,
        cm: ContactMatrices,
        data: pin.Data,
        arm: int,
        jid: int,
        local: np.ndarray,
        cols: dict[int, int],
    ) -> np.ndarray:
        """J_vi (2·3 × m1 + m2) of a virtual object on arm ``arm``'s joint ``jid`` (eq. 20)."""
        model = self.robot.model
        p = data.oMi[jid].act(local)
        index = int(model.joints[jid].idx_q)
        joints = self._arms[arm]
        prox = [j for j in joints if j <= index]
        dist = [j for j in joints if j > index]
        J = np.zeros((2 * L, len(self.arm_joints)))
        for j in prox:  # virtual arm 1: the point on the link, from the base
            J[:L, cols[j]] = _planar_column(data, model, j, p)
        for j in dist:  # virtual arm 2's part of arm a: the reverse chain (its tip held)
            J[L:, cols[j]] = -_planar_column(data, model, j, p)
        # virtual arm 2 through the object: the other arm's tip displacement, passed by its
        # contact to the object, by the object to arm a's contact, and by that contact (eq. 20)
        other = 1 - arm
        lc = cm.l_c[0]
        H_a = cm.H[arm * lc : (arm + 1) * lc, 3 * arm : 3 * arm + 3]
        H_b = cm.H[other * lc : (other + 1) * lc, 3 * other : 3 * other + 3]
        S_a = cm.S[:, 3 * arm : 3 * arm + 3]
        S_b = cm.S[:, 3 * other : 3 * other + 3]
        J_ob = cm.J_o[3 * other : 3 * other + 3][:, [cols[j] for j in self._arms[other]]]
        at_contact = H_a.T @ H_a @ S_a.T @ np.linalg.solve(S_b.T, H_b.T @ H_b @ J_ob)
        if self.contact == "rigid":  # the contact's rotation moves p by ω × (p − contact)
            r = p - cm.points[arm]
            at_contact[0] -= r[1] * at_contact[2]
            at_contact[1] += r[0] * at_contact[2]
        J[L:, [cols[j] for j in self._arms[other]]] = at_contact
        return J

    # -- the stiffness and what it realises ---------------------------------------------------------
    def solve(self, q: np.ndarray | None = None) -> StiffnessSolution:
        m = self.maps(q)
        return joint_stiffness(m.beta, m.G, m.C_desired, m.W)

    def joint_stiffness(self, q: np.ndarray | None = None) -> np.ndarray:
        """K_j (N·m/rad, m1 + m2 arm joints in ``arm_joints`` order) at q: eq. (32)-(49)."""
        return self.solve(q).K_j

    def realised(self, K_j: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
        """002's realised compliance of the virtual objects and the object, eq. (50) with
        C_j = K_j⁺."""
        m = self.maps(q)
        n = len(self.arm_joints)
        K = check_vector(K_j, (n, n), "K_j")
        C_j = np.linalg.pinv(0.5 * (K + K.T), rcond=1e-10, hermitian=True)
        G_pinv = np.linalg.pinv(m.G)
        C = G_pinv @ m.beta @ C_j @ m.beta.T @ G_pinv.T
        return np.asarray(0.5 * (C + C.T))

    def physical(self, K_j: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
        """The compliance the closed chain shows at the virtual objects and the object under K_j
        (:func:`~qpctrl.compliance.static_compliance`: a force's displacement)."""
        robot = self.robot
        qv = robot.q_grasp if q is None else robot.check_configuration(q)
        points: list[str | tuple[str, Sequence[float]]] = [
            (v.link, tuple(float(x) for x in v.point)) for v in self.virtual_objects
        ]
        points.append("object_a")
        return static_compliance(robot, qv, K_j, points, joints=self.arm_joints)


def _planar_column(data: pin.Data, model: pin.Model, j: int, p: np.ndarray) -> np.ndarray:
    """(dx, dy, dφ) of point p per unit turn of the revolute joint at q index j (about base z)."""
    jid = next(k for k in range(1, model.njoints) if model.joints[k].idx_q == j)
    c = data.oMi[jid].translation
    r = p - c
    return np.array([-r[1], r[0], 1.0])


def _weight(value: object, field: str) -> float:
    return ROW_WEIGHT.check(value, field)
