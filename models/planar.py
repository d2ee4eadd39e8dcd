"""The planar 5+5-DOF dual arm of 002 (§4, Table 1), placed in the x-y plane of 3-D space.

Each arm has five revolute joints about z; links are 0.2 m long, 0.5 kg, with the centre of mass at
0.1 m along the link and 0.0015 kg·m² about z (the paper's one moment of inertia; we use it also about
the link's normal y, and 1e-6 kg·m² about the link's own axis x). The bases are ``base_distance``
apart on the x axis (0.4 m by default; the paper does not state it). Arm 1 is joints 1-5 (``q1_1`` ..),
arm 2 joints 6-10; the tips are frames ``tip_1`` and ``tip_2``; the grasp is taken at 002's initial
posture, arm 1 (90, 30, −30, −30, −30)° and arm 2 (90, −30, 30, 30, 30)° (the OCR lists a sixth angle
for arm 1, which we drop).

The contact between each tip and the object (``contact=``, :data:`CONTACTS`):

- ``"rigid"`` (default): the object is welded to both tips, each contact transmits l_c = 3
  components (both forces and the moment); the loop's 3 planar rows leave mobility 10 − 3 = 7 (the
  object's 3 DOF and 2 internal motions of each arm).
- ``"point"``: 002's simulation (§4), point contacts with friction, l_c1 = l_c2 = 2 (the normal and
  the tangential force, no moment): each contact is a passive revolute joint about z at the contact
  point, on the tip (joints 11 ``contact_1`` and 12 ``contact_2``, :data:`CONTACT_JOINTS`). The loop
  has 12 joints and the same 3 planar rows: mobility 12 − 3 = 9 (the object's 3 DOF and 3 internal
  motions of each arm, whose tip now only has to stay on its contact point).

:func:`contact_matrices` gives the matrices of 002 eq. (1)-(5) (H, S, G_o, J_o, β_o) of either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from qpctrl.checks import Choice, Range

from .mdh import FIXED, REVOLUTE, LinkInertia, MDHRow, MDHTable, build_model, mdh_from_transform
from .robot import GRASP_FRAME, OBJECT_FRAMES, Robot

#: the distance between the two bases: more than 0 (the arms apart), at most twice their reach
BASE_DISTANCE = Range(0.0, 2.0, low_open=True, unit="m")
#: the contact model of ``planar_5_5``: a rigid grasp, or 002's point contacts with friction
CONTACTS = Choice(("rigid", "point"))
#: l_ck of 002 (the forces and moments contact k transmits to the object) for each contact model
FORCE_COMPONENTS: dict[str, int] = {"rigid": 3, "point": 2}
#: the passive joints of the point-contact model, one at each contact point (on tip 1, on tip 2)
CONTACT_JOINTS = ("contact_1", "contact_2")
#: the rows of the 6-D twist [v; ω] (and wrench [f; m]) in the plane: (x, y, rotation about z)
PLANAR_ROWS = (0, 1, 5)

LINK_LENGTH = 0.2
LINK_MASS = 0.5
LINK_COM = 0.1
LINK_INERTIA = 0.0015
INITIAL_POSTURE_DEG = ((90.0, 30.0, -30.0, -30.0, -30.0), (90.0, -30.0, 30.0, 30.0, 30.0))
#: the passive contact joints' limits (rad) and velocity limit (rad/s)
CONTACT_RANGE = math.pi
CONTACT_VELOCITY = 20.0


def planar_table(base_distance: float = 0.4) -> MDHTable:
    """The two open planar arms and their tip frames."""
    base_distance = BASE_DISTANCE.check(base_distance, "base_distance")
    inertia = LinkInertia(
        mass=LINK_MASS,
        com=(LINK_COM, 0.0, 0.0),
        inertia=((1e-6, 0.0, 0.0), (0.0, LINK_INERTIA, 0.0), (0.0, 0.0, LINK_INERTIA)),
    )
    rows: list[MDHRow] = []
    for arm, x0 in ((1, -base_distance / 2), (2, base_distance / 2)):
        first = 1 + 5 * (arm - 1)
        for k in range(5):
            rows.append(
                MDHRow(
                    j=first + k,
                    name=f"q{arm}_{k + 1}",
                    antecedent=0 if k == 0 else first + k - 1,
                    sigma=REVOLUTE,
                    d=x0 if k == 0 else LINK_LENGTH,
                    lower=-math.pi,
                    upper=math.pi,
                    velocity=3.0,
                    effort=20.0,
                    inertia=inertia,
                    link=f"link{arm}_{k + 1}",
                )
            )
        rows.append(
            MDHRow(j=20 + arm, name=f"tip_{arm}", antecedent=first + 4, sigma=FIXED, d=LINK_LENGTH)
        )
    return MDHTable(name="planar_5_5", rows=tuple(rows), base="world")


def planar_5_5(
    q_grasp: np.ndarray | None = None, base_distance: float = 0.4, contact: str = "rigid"
) -> Robot:
    """``planar_5_5``: the two arms holding the object, the grasp taken at ``q_grasp``.

    ``contact="rigid"`` (default): the grasp frame on arm 1's last link coincides with ``tip_2`` at
    ``q_grasp`` (10 joints). ``contact="point"``: :func:`planar_5_5_point`, 002's point contacts
    with friction (12 joints, two of them passive). Any other ``contact`` is a ValueError naming
    the field, the value and the choices (:data:`CONTACTS`).
    """
    if CONTACTS.check(contact, "contact") == "point":
        return planar_5_5_point(q_grasp, base_distance)
    base = planar_table(base_distance)
    if q_grasp is None:
        q = np.radians(np.concatenate(INITIAL_POSTURE_DEG))
    else:
        q = np.asarray(q_grasp, dtype=float)
    frames = base.forward(q)
    g, b, a, d, t, r = mdh_from_transform(np.linalg.solve(frames["q1_5"], frames["tip_2"]))
    grasp = MDHRow(
        j=11, name=GRASP_FRAME, antecedent=5, sigma=FIXED, gamma=g, b=b, alpha=a, d=d, theta=t, r=r
    )
    table = base.with_rows([grasp], loops=[(GRASP_FRAME, "tip_2")])
    return Robot(
        name="planar_5_5",
        model=build_model(table),
        loop=(GRASP_FRAME, "tip_2"),
        contacts=("tip_1", "tip_2"),
        q_grasp=q.copy(),
        table=table,
        loop_rows=PLANAR_ROWS,
        regrasp=lambda qq: planar_5_5(qq, base_distance),
    )


def _contact_frame(origin: np.ndarray, normal: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The transmission frame Σ_tr of 002 §2.1 at a contact: x the normal into the object, y the
    tangent z × x, z the plane's normal (4×4)."""
    T = np.eye(4)
    T[:3, :3] = np.column_stack((normal, np.cross(z, normal), z))
    T[:3, 3] = origin
    return T


def _rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[:2, :2] = ((c, -s), (s, c))
    return T


def planar_5_5_point(q_grasp: np.ndarray | None = None, base_distance: float = 0.4) -> Robot:
    """``planar_5_5`` with point contacts with friction (002 §4, l_c1 = l_c2 = 2): ``contact="point"``.

    Joint 11 (``contact_1``, after ``tip_1``) and joint 12 (``contact_2``, after ``tip_2``) are
    passive revolute joints about z through the contact points, the tips' origins. Their frames are
    002's transmission frames Σ_tr (§2.1), on the object: x along the normal into the object (the
    line from this contact to the other one), y the tangent, z the plane's normal. Joint 11's body
    (``object``) carries frame 13 (``grasp``), which coincides with joint 12's frame at the grasp
    (the loop); their MDH parameters come from eq. (1)-(2) of 000. Mobility 12 − 3 = 9.

    ``q_grasp`` may have 10 entries (the arms; the contact joints are then 0) or 12: the grasp is
    taken at all 12 values, so that ``robot.q_grasp`` is the configuration given and each contact
    joint's frame is its Σ_tr there (a random closed configuration is any q of 12 values). The two
    contact points must be apart (else the normal is undefined: ValueError).
    """
    base = planar_table(base_distance)
    n_arms = len(base.joint_rows)
    if q_grasp is None:
        q = np.concatenate((np.radians(np.concatenate(INITIAL_POSTURE_DEG)), np.zeros(2)))
    else:
        given = np.asarray(q_grasp, dtype=float).reshape(-1)
        if given.shape not in ((n_arms,), (n_arms + 2,)):
            raise ValueError(
                f"q_grasp: expected {n_arms} values (the arms) or {n_arms + 2} (and the contact "
                f"joints {', '.join(CONTACT_JOINTS)}), got {given.shape[0]}"
            )
        q = np.concatenate((given, np.zeros(2))) if given.shape == (n_arms,) else given.copy()
    frames = base.forward(q[:n_arms])
    tips = (frames["tip_1"], frames["tip_2"])
    p1, p2 = tips[0][:3, 3], tips[1][:3, 3]
    gap = float(np.linalg.norm(p2 - p1))
    if gap < 1e-6:
        raise ValueError(
            f"q_grasp: the two contact points coincide ({gap:.3g} m apart); the contact normal is "
            "undefined"
        )
    normal = (p2 - p1) / gap
    F = (
        _contact_frame(p1, normal, tips[0][:3, 2]),
        _contact_frame(p2, -normal, tips[1][:3, 2]),
    )
    rows = []
    for k, (name, tip, link) in enumerate(
        zip(CONTACT_JOINTS, (21, 22), ("object", None), strict=True)
    ):
        # at q_k = q_grasp[k] joint k's frame is Σ_tr,k: tipT_k(0) · Rz(q_k) = tip⁻¹ F_k
        T = np.linalg.solve(tips[k], F[k]) @ _rz(-float(q[n_arms + k]))
        g, b, a, d, t, r = mdh_from_transform(T)
        rows.append(
            MDHRow(
                j=11 + k,
                name=name,
                antecedent=tip,
                sigma=REVOLUTE,
                gamma=g,
                b=b,
                alpha=a,
                d=d,
                theta=t,
                r=r,
                lower=-CONTACT_RANGE,
                upper=CONTACT_RANGE,
                velocity=CONTACT_VELOCITY,
                effort=0.0,
                link=link,
            )
        )
    g, b, a, d, t, r = mdh_from_transform(np.linalg.solve(F[0], F[1]))
    grasp = MDHRow(
        j=13, name=GRASP_FRAME, antecedent=11, sigma=FIXED, gamma=g, b=b, alpha=a, d=d, theta=t, r=r
    )
    loop = (GRASP_FRAME, CONTACT_JOINTS[1])
    table = base.with_rows([*rows, grasp], loops=[loop])
    return Robot(
        name="planar_5_5",
        model=build_model(table),
        loop=loop,
        contacts=("tip_1", "tip_2"),
        passive=CONTACT_JOINTS,
        q_grasp=q,
        table=table,
        loop_rows=PLANAR_ROWS,
        regrasp=lambda qq: planar_5_5_point(qq, base_distance),
    )


def contact_model(robot: Robot) -> str:
    """``"point"`` when ``robot`` has the passive contact joints :data:`CONTACT_JOINTS`, else
    ``"rigid"``."""
    names = set(robot.joint_names)
    return "point" if all(j in names and j in robot.passive for j in CONTACT_JOINTS) else "rigid"


@dataclass(frozen=True)
class ContactMatrices:
    """The contact matrices of 002 eq. (1)-(5) at one configuration, in the plane (l = 3).

    Planar vectors are ordered (x, y, rotation about z), the rows :data:`PLANAR_ROWS` of the 6-D twist
    [v; ω] and wrench [f; m], in the base's axes: contact k's displacement dX_ck = (dx, dy, dφ) and
    force F_ck = (f_x, f_y, m_z) are at its contact point, the object's dX_o and F_o at the object
    point (the robot's object frame ``object_a``). The transmission space is along 002's
    transmission frames Σ_tr,k (§2.1): on the object at contact k, x the normal into the object
    (towards the other contact), y the tangent (z × x), z the plane's normal.

    Attributes:
        contact: ``"rigid"`` or ``"point"``.
        l_c: (l_c1, l_c2), the force components each contact transmits (3 rigid, 2 point).
        points: 2×3, the contact points (the tips' origins, base frame).
        frames: 2×3×3, the axes of Σ_tr,1 and Σ_tr,2 (columns: normal, tangent, z).
        object_point: the object point (base frame), where F_o and dX_o are taken.
        H: (l_c1 + l_c2)×6, block-diag[H_o1, H_o2] (002's contact constraint matrix, used in eq. 4-5):
            F_otr = H F_e = H F_c and dX_otr = H dX_e = H dX_c. H_ok's rows are Σ_tr,k's normal and
            tangent force directions, [n; 0] and [t; 0] (and, rigid, the moment (0, 0, 1)): in Σ_tr,k's
            own axes H_ok is the selection [I_2 0] (point) or I_3 (rigid). Rank l_c1 + l_c2.
        S: 3×6, [S_o1 S_o2]: F_o = S F_c (the contact wrenches moved to the object point) and
            dX_c = Sᵀ dX_o. Rank 3 (l).
        G_o: (l_c1 + l_c2)×3, H Sᵀ (eq. 4): dX_otr = G_o dX_o (eq. 1), F_o = G_oᵀ F_otr (eq. 2).
        J_o: 6×(m_1 + m_2), block-diag[J_o1, J_o2]: dX_e = J_o dθ, J_ok the planar Jacobian of tip k
            over arm k's joints (``arm_joints``).
        beta_o: (l_c1 + l_c2)×(m_1 + m_2), H J_o (eq. 5): dX_otr = β_o dθ (eq. 1), τ = β_oᵀ F_otr
            (eq. 3).
        arm_joints: the q indices of dθ (arm 1's joints, then arm 2's): the columns of J_o and β_o.
    """

    contact: str
    l_c: tuple[int, int]
    points: np.ndarray
    frames: np.ndarray
    object_point: np.ndarray
    H: np.ndarray
    S: np.ndarray
    G_o: np.ndarray
    J_o: np.ndarray
    beta_o: np.ndarray
    arm_joints: tuple[int, ...]


def contact_matrices(
    robot: Robot, q: np.ndarray | None = None, contact: str | None = None
) -> ContactMatrices:
    """H, S, G_o = H Sᵀ, J_o and β_o = H J_o of 002 eq. (1)-(5) at ``q`` (default ``q_grasp``).

    ``contact`` is the contact model (:data:`CONTACTS`); by default the robot's own
    (:func:`contact_model`: ``"point"`` on ``planar_5_5(contact="point")``), but a rigid model's H
    for point contacts may be asked for too. ``robot`` must be a planar loop (``loop_rows`` =
    :data:`PLANAR_ROWS`) with its two contact frames (``robot.contacts``). See
    :class:`ContactMatrices` for the conventions.
    """
    if tuple(robot.loop_rows) != PLANAR_ROWS or robot.contacts is None:
        raise ValueError(
            f"robot: expected a planar loop (loop_rows {PLANAR_ROWS}) with two contact frames, got "
            f"{robot.name!r} (loop_rows {tuple(robot.loop_rows)}, contacts {robot.contacts})"
        )
    kind = contact_model(robot) if contact is None else CONTACTS.check(contact, "contact")
    qv = robot.q_grasp if q is None else robot.check_configuration(q)
    model = robot.model
    data = model.createData()
    pin.computeJointJacobians(model, data, qv)
    pin.updateFramePlacements(model, data)
    ids = [robot.frame_id(name, "contacts") for name in robot.contacts]
    points = np.array([data.oMf[i].translation for i in ids])
    gap = float(np.linalg.norm(points[1] - points[0]))
    if gap < 1e-9:
        raise ValueError(
            f"q: the two contact points coincide ({gap:.3g} m apart); the contact normal is undefined"
        )
    normals = ((points[1] - points[0]) / gap, (points[0] - points[1]) / gap)
    if model.existFrame(OBJECT_FRAMES[0]):
        origin = np.array(data.oMf[model.getFrameId(OBJECT_FRAMES[0])].translation)
    else:
        origin = 0.5 * (points[0] + points[1])
    l_c = FORCE_COMPONENTS[kind]
    arms: list[list[int]] = []
    for fid in ids:
        joint = model.frames[fid].parentJoint
        arms.append(sorted(int(model.joints[j].idx_q) for j in model.supports[joint] if j > 0))
    m = [len(a) for a in arms]
    frames = np.zeros((2, 3, 3))
    H = np.zeros((2 * l_c, 6))
    S = np.zeros((3, 6))
    J_o = np.zeros((6, sum(m)))
    for k, (fid, n) in enumerate(zip(ids, normals, strict=True)):
        z = np.asarray(data.oMf[fid].rotation)[:, 2]
        frames[k] = np.column_stack((n, np.cross(z, n), z))
        # Σ_tr,k's planar axes as columns (normal, tangent, rotation): H_ok = [I_lc 0] Rᵀ
        R = np.array([[n[0], frames[k][0, 1], 0.0], [n[1], frames[k][1, 1], 0.0], [0.0, 0.0, 1.0]])
        H[k * l_c : (k + 1) * l_c, 3 * k : 3 * k + 3] = R.T[:l_c]
        r = points[k] - origin  # the contact force's moment about the object point: r × f
        S[:, 3 * k : 3 * k + 3] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (-r[1], r[0], 1.0))
        J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        col = sum(m[:k])
        J_o[3 * k : 3 * k + 3, col : col + m[k]] = J[list(PLANAR_ROWS)][:, arms[k]]
    return ContactMatrices(
        contact=kind,
        l_c=(l_c, l_c),
        points=points,
        frames=frames,
        object_point=origin,
        H=H,
        S=S,
        G_o=H @ S.T,
        J_o=J_o,
        beta_o=H @ J_o,
        arm_joints=tuple(arms[0] + arms[1]),
    )


def contact_matrix(
    robot: Robot, q: np.ndarray | None = None, contact: str | None = None
) -> np.ndarray:
    """002's contact constraint matrix H = block-diag[H_o1, H_o2] (eq. 4-5) at ``q``: 4×6 for point
    contacts with friction (each H_ok selects the normal and tangential force of its contact frame),
    6×6 for the rigid grasp (both forces and the moment). See :func:`contact_matrices`."""
    return contact_matrices(robot, q, contact).H
