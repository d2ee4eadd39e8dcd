"""The NAO T14 dual arm as a closed chain: Table 1 (``nao_t14``) and Table 2 (``nao_t14_passive_grasp``) of 000.

Joint names, zero positions and signs are the robot's own (RShoulderPitch ... LWristYaw): at q = 0 both
arms point straight forward and every link frame of the robot has the torso's orientation; positive
motion follows the right-hand rule about the robot's axes (ShoulderPitch about y, ShoulderRoll about z,
ElbowYaw about x, ElbowRoll about z, WristYaw about x). Table 1 fits this geometry with the θ offsets
θ₂ = π/2 (ShoulderRoll) and 0 for the other joints (found by matching the MDH frames to the robot's
joint positions and axes; ``tests/test_nao.py`` checks it against the robot's own chain of offsets).

Row numbers follow the papers: right arm 1-5, left arm 6-10, the grasp frame 11 on link 5 (Table 1), or
the passive grasp joints 11-12 and the grasp frame 13 (Table 2). The wrist and gripper frames are rows
21-24; the loop closes frame ``grasp`` (on the right hand) on ``l_gripper``.
"""

from __future__ import annotations

import csv
import math
from importlib import resources

import numpy as np
import pinocchio as pin

from qpctrl.checks import Choice

from .mdh import FIXED, REVOLUTE, LinkInertia, MDHRow, MDHTable, build_model, mdh_from_transform
from .robot import GRASP_FRAME, JointLocus, Robot, RobotFacts

#: the passive grasp joints' axes of ``nao_t14_passive_grasp``
PASSIVE_AXES = Choice(("contact_line", "wrist"))
#: the NAO T14's arms leave the object 4 DOF: a 6-D object pose needs the passive grasp joints of
#: 000 Table 2, here about the wrist axes (the model and its options)
POSE_VARIANT: tuple[str, dict[str, str]] = ("nao_t14_passive_grasp", {"axis": "wrist"})

# Maker's dimensions (m)
SHOULDER_OFFSET_Z = 0.100  # b1
SHOULDER_OFFSET_Y = 0.098  # r1
ELBOW_OFFSET_Y = 0.015  # d3
UPPER_ARM_LENGTH = 0.105  # r3
LOWER_ARM_LENGTH = 0.05595  # r5, to the wrist centre
HAND_OFFSET_X = 0.05775
HAND_OFFSET_Z = 0.01231

_DEG = math.pi / 180.0
_ARM = ("ShoulderPitch", "ShoulderRoll", "ElbowYaw", "ElbowRoll", "WristYaw")
_LINKS = ("Shoulder", "Bicep", "Elbow", "ForeArm", "Hand")
_VELOCITY = (8.27, 7.19, 8.27, 7.19, 24.6)
_EFFORT = (1.329, 1.7835, 1.547, 1.532, 0.4075)
_THETA_OFFSET = (0.0, math.pi / 2, 0.0, 0.0, 0.0)

#: The benchmark's start and the default grasp posture (issue "The QP controller").
GRASP_POSTURE: dict[str, float] = {
    "RShoulderPitch": 0.3,
    "LShoulderPitch": 0.3,
    "RShoulderRoll": -0.2,
    "LShoulderRoll": 0.2,
    "RElbowYaw": 1.0,
    "LElbowYaw": -1.0,
    "RElbowRoll": 0.8,
    "LElbowRoll": -0.8,
    "RWristYaw": 0.0,
    "LWristYaw": 0.0,
}


def nao_facts(passive_grasp: bool = False) -> RobotFacts:
    """What the papers state of the NAO's closed chain, derived from its dimensions.

    Limb singularities (001 Table 2), in the robot's own joint convention. J_r at the S-joint centre E
    (eq. 34) is [s₁ s₂ s₃ s₄ s₅; s₁×r₁ s₂×r₂ 0 0 0], block triangular: it loses rank iff [s₃ s₄ s₅]
    does or [s₁×r₁ s₂×r₂] does (s₁ ⊥ s₂, and E is never on s₂):

    - s₃ ∥ s₅ (Table 2, row 3): ElbowRoll = 0 or −π (the forearm along the upper arm; θ₄ has no
      offset);
    - E on the shoulder axis s₁ (row 6; it also covers s₁×r₁ ∥ s₂×r₂): E − U = R_y(pitch) R_z(roll)
      (r₃, ∓d₃, 0) (− for the right arm) is along y iff r₃ cos(roll) ± d₃ sin(roll) = 0, so
      RShoulderRoll = atan(−r₃/d₃) (mod π) and LShoulderRoll = atan(r₃/d₃) (mod π): 001's eq. (35),
      which holds in the robot's convention; in Table 1's θ₂ = roll + π/2 it reads atan(d₃/r₃).

    On the passive-grasp model (``passive_grasp=True``) each chain gains its grasp joint, so only the
    joint centres are declared. The constraint singularity (001 eq. 35) needs both ShoulderRolls on those loci at once. The
    default actuation scheme is 000 §3.3's [q1 q2 q3 q7]; its singularity conditions are the
    ``"nao_1237"`` set of :mod:`qpctrl.analysis.loci`, written in terms of the joint centres U_r, A
    (right shoulder and elbow), U_l, B (left).
    """
    r3, d3 = UPPER_ARM_LENGTH, ELBOW_OFFSET_Y
    elbow = "s3 ∥ s5: the forearm along the upper arm"
    shoulder = "the S-joint centre on the shoulder axis s1"
    loci: list[JointLocus] = []
    for side, sign in (("R", -1.0), ("L", 1.0)):
        roll = math.atan(sign * r3 / d3)
        for joint, value, condition, source in (
            ("ElbowRoll", 0.0, elbow, "001 Table 2, row 3"),
            ("ElbowRoll", -math.pi, elbow, "001 Table 2, row 3"),
            ("ShoulderRoll", roll, shoulder, "001 Table 2, row 6; eq. 35"),
            ("ShoulderRoll", _wrap(roll + math.pi), shoulder, "001 Table 2, row 6; eq. 35"),
        ):
            loci.append(JointLocus(side + joint, value, condition, source))
    centres = {
        "U_r": ("RShoulderPitch", "RShoulderRoll"),
        "A": ("RElbowYaw", "RElbowRoll", "RWristYaw"),
        "U_l": ("LShoulderPitch", "LShoulderRoll"),
        "B": ("LElbowYaw", "LElbowRoll", "LWristYaw"),
    }
    if passive_grasp:  # the grasp joints join the arms' chains: the loci above do not carry over
        return RobotFacts(centres=centres)
    return RobotFacts(
        default_scheme=(1, 2, 3, 7),
        limb_loci=tuple(loci),
        constraint_loci=(
            (
                ("RShoulderRoll", "LShoulderRoll"),
                "both S-joint centres on the shoulder axis s1 = s6 (001 eq. 35)",
            ),
        ),
        centres=centres,
        scheme_conditions={(1, 2, 3, 7): "nao_1237"},
    )


def _wrap(a: float) -> float:
    """Angle in [−π, π)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def _limits(side: str) -> list[tuple[float, float]]:
    """Position limits (rad) of one arm, in joint order."""
    if side == "R":
        roll, elbow = (-76.0, 18.0), (2.0, 88.5)
    else:
        roll, elbow = (-18.0, 76.0), (-88.5, -2.0)
    deg = [(-119.5, 119.5), roll, (-119.5, 119.5), elbow, (-104.5, 104.5)]
    return [(lo * _DEG, hi * _DEG) for lo, hi in deg]


def _robot_link_rotations() -> list[np.ndarray]:
    """ʲR_robot: orientation of the robot's link frame in MDH frame j, for j = 1..5 (either arm).

    At q = 0 the robot's link frames have the torso's orientation, so R_j = (⁰R_j(0))ᵀ; the MDH chain
    below is Table 1's rotation part only (translations do not matter here).
    """
    alphas = (-math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2)
    R = np.eye(3)
    out = []
    for alpha, theta in zip(alphas, _THETA_OFFSET, strict=True):
        ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
        Rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
        Rz = np.array([[ct, -st, 0.0], [st, ct, 0.0], [0.0, 0.0, 1.0]])
        R = R @ Rx @ Rz
        out.append(R.T.copy())
    return out


def _inertias(side: str) -> list[LinkInertia]:
    """The maker's link inertias (robot link frames), turned into the MDH link frames.

    The CSV gives the right arm; the left arm mirrors it (com y, I_xy and I_yz change sign).
    """
    text = resources.files("qpctrl.models").joinpath("nao_arm_inertia.csv").read_text()
    rows = [
        r
        for r in csv.reader(line for line in text.splitlines() if line and not line.startswith("#"))
    ]
    rotations = _robot_link_rotations()
    out = []
    for row, R_mdh_robot in zip(rows, rotations, strict=True):
        mass = float(row[2])
        com = np.array([float(v) for v in row[3:6]])
        ixx, iyy, izz, ixy, ixz, iyz = (float(v) for v in row[6:12])
        tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        if side == "L":
            mirror = np.diag([1.0, -1.0, 1.0])
            com = mirror @ com
            tensor = mirror @ tensor @ mirror
        # ʲR_robot maps the robot link frame's coordinates to the MDH frame's (same origin).
        R = R_mdh_robot
        com_m = R @ com
        tensor_m = R @ tensor @ R.T
        out.append(
            LinkInertia(
                mass=mass,
                com=(float(com_m[0]), float(com_m[1]), float(com_m[2])),
                inertia=tuple(
                    tuple(float(v) for v in line) for line in 0.5 * (tensor_m + tensor_m.T)
                ),
            )
        )
    return out


def _arm_rows(side: str) -> list[MDHRow]:
    """Rows 1-5 (right, side "R") or 6-10 (left, side "L") of Table 1."""
    first, sign = (1, -1.0) if side == "R" else (6, 1.0)
    geometry = [  # (antecedent, alpha, d, r) of Table 1
        (0, -math.pi / 2, 0.0, sign * SHOULDER_OFFSET_Y),
        (first, math.pi / 2, 0.0, 0.0),
        (first + 1, math.pi / 2, sign * ELBOW_OFFSET_Y, UPPER_ARM_LENGTH),
        (first + 2, -math.pi / 2, 0.0, 0.0),
        (first + 3, math.pi / 2, 0.0, LOWER_ARM_LENGTH),
    ]
    rows = []
    for k, ((ant, alpha, d, r), (lo, hi), inertia) in enumerate(
        zip(geometry, _limits(side), _inertias(side), strict=True)
    ):
        rows.append(
            MDHRow(
                j=first + k,
                name=side + _ARM[k],
                antecedent=ant,
                sigma=REVOLUTE,
                b=SHOULDER_OFFSET_Z if k == 0 else 0.0,
                alpha=alpha,
                d=d,
                theta=_THETA_OFFSET[k],
                r=r,
                lower=lo,
                upper=hi,
                velocity=_VELOCITY[k],
                effort=_EFFORT[k],
                inertia=inertia,
                link=side + _LINKS[k],
            )
        )
    return rows


def _hand_rows(side: str) -> list[MDHRow]:
    """The wrist-centre frame (robot's axes: x along the forearm at zero) and the gripper frame."""
    wrist_joint, j = (5, 21) if side == "R" else (10, 23)
    prefix = side.lower()
    R = _robot_link_rotations()[4]
    wrist = np.eye(4)
    wrist[:3, :3] = R
    gripper = np.eye(4)
    gripper[:3, 3] = (HAND_OFFSET_X, 0.0, -HAND_OFFSET_Z)
    rows = []
    for jj, name, ant, T in (
        (j, f"{prefix}_wrist", wrist_joint, wrist),
        (j + 1, f"{prefix}_gripper", j, gripper),
    ):
        g, b, a, d, t, r = mdh_from_transform(T)
        rows.append(
            MDHRow(
                j=jj,
                name=name,
                antecedent=ant,
                sigma=FIXED,
                gamma=g,
                b=b,
                alpha=a,
                d=d,
                theta=t,
                r=r,
            )
        )
    return rows


def nao_table() -> MDHTable:
    """Table 1 of 000 without the grasp frame: the two open arms, wrists and grippers."""
    rows = _arm_rows("R") + _arm_rows("L") + _hand_rows("R") + _hand_rows("L")
    return MDHTable(name="nao_t14", rows=tuple(rows), base="torso")


def _configuration(table: MDHTable, q: np.ndarray | None) -> np.ndarray:
    if q is not None:
        return np.asarray(q, dtype=float)
    names = [row.name for row in table.joint_rows]
    return np.array([GRASP_POSTURE.get(n, 0.0) for n in names])


def _fixed_row(j: int, name: str, antecedent: int, T: np.ndarray) -> MDHRow:
    g, b, a, d, t, r = mdh_from_transform(T)
    return MDHRow(
        j=j, name=name, antecedent=antecedent, sigma=FIXED, gamma=g, b=b, alpha=a, d=d, theta=t, r=r
    )


def nao_t14(q_grasp: np.ndarray | None = None) -> Robot:
    """``nao_t14``: Table 1, the grasp frame 11 on link 5 coinciding with ``l_gripper`` at ``q_grasp``.

    ⁵T₁₁ = (⁰T₅)⁻¹ ⁰T_l_gripper (eq. 1 of 000) and frame 11's six MDH parameters solve eq. (2). The
    default grasp posture is :data:`GRASP_POSTURE`.
    """
    base = nao_table()
    q = _configuration(base, q_grasp)
    frames = base.forward(q)
    T_5_11 = np.linalg.solve(frames["RWristYaw"], frames["l_gripper"])
    table = base.with_rows(
        [_fixed_row(11, GRASP_FRAME, 5, T_5_11)], loops=[(GRASP_FRAME, "l_gripper")]
    )
    return Robot(
        name="nao_t14",
        model=build_model(table),
        loop=(GRASP_FRAME, "l_gripper"),
        contacts=("r_gripper", "l_gripper"),
        q_grasp=q.copy(),
        table=table,
        regrasp=nao_t14,
        facts=nao_facts(),
    )


def _axis_frame(origin: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """A frame at ``origin`` whose z is ``axis`` (x completes it with the torso's axes)."""
    z = axis / np.linalg.norm(axis)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack((x, np.cross(z, x), z))
    T[:3, 3] = origin
    return T


def nao_t14_passive_grasp(q_grasp: np.ndarray | None = None, axis: str = "contact_line") -> Robot:
    """``nao_t14_passive_grasp``: Table 2 of 000, the grasp modelled as two passive revolute joints.

    Joint 11 (``RGrasp``, on link 5) and joint 12 (``LGrasp``, on link 10) are passive revolute joints
    through the contact points ``r_gripper`` and ``l_gripper``; frame 13 (``grasp``, on link 11)
    coincides with frame 12 at the grasp; mobility 6 (12 − rank J_c). Their axes:

    - ``axis="contact_line"`` (default): both about the line through the two contact points, directed
      right to left. The object's spin about that line is then a self-motion of the loop that no arm
      joint reaches (a pinched object turns freely about the pinch line): any actuation scheme that
      leaves both grasp joints passive has a singular G_p, and a kinematic controller must drive the
      spin through the grasp joints themselves.
    - ``axis="wrist"``: each parallel to its own forearm (wrist-yaw) axis, as Table 2's rows 11-12 with
      b = α = 0 relative to frames 5 and 10; the two axes are distinct and schemes such as
      [q1 q2 q3 q6 q7 q8] are admissible. Rows 11-12 are (γ, b, α, d, r) = (−π/2, 0, 0,
      HandOffsetZ, HandOffsetX), not Table 2's γ = 0: with Table 1's θ₅ = θ₁₀ = 0 (the robot's joint
      frames: x₅ along the torso's y at q = 0) the contact point is at (0, −HandOffsetZ, HandOffsetX)
      in frame 5 (10), off the x₅-z₅ plane that holds every γ = b = α = 0 axis, and the common normal
      is −y₅. The printed γ = 0 rows (same d, θ, r) pass 17.41 mm (√2·HandOffsetZ; 12.31 mm at best,
      with d = 0) from the contact points; they describe the same robot exactly only with θ₅ = θ₁₀
      = −π/2 in Table 1 (``tests/test_table2.py``).

    Row 12 hangs on link 10 (the left wrist), not on the printed a(12) = 6: on the left shoulder link
    the object would not follow the left forearm (q7-q10 would leave it still). The MDH parameters
    come from eq. (1)-(2).
    ``q_grasp`` may have 10 entries (the arms) or 12 (the passive joints are then ignored: the grasp
    is taken with them at 0).
    """
    base = nao_table()
    q_arms = _configuration(base, None if q_grasp is None else np.asarray(q_grasp, float)[:10])
    frames = base.forward(q_arms)
    p_r, p_l = frames["r_gripper"][:3, 3], frames["l_gripper"][:3, 3]
    if np.linalg.norm(p_l - p_r) < 1e-6:
        raise ValueError("q_grasp: the two contact points coincide; the grasp axis is undefined")
    if PASSIVE_AXES.check(axis, "axis") == "contact_line":
        F_r, F_l = _axis_frame(p_r, p_l - p_r), _axis_frame(p_l, p_l - p_r)
    else:
        F_r = _axis_frame(p_r, frames["RWristYaw"][:3, 2])
        F_l = _axis_frame(p_l, frames["LWristYaw"][:3, 2])
    passive = [
        MDHRow(j=11, name="RGrasp", antecedent=5, sigma=REVOLUTE, lower=-math.pi, upper=math.pi,
               velocity=20.0, effort=0.0, link="RGraspLink", inertia=None),
        MDHRow(j=12, name="LGrasp", antecedent=10, sigma=REVOLUTE, lower=-math.pi, upper=math.pi,
               velocity=20.0, effort=0.0, link="object", inertia=None),
    ]  # fmt: skip
    for k, (row, ant, F) in enumerate(
        zip(passive, ("RWristYaw", "LWristYaw"), (F_r, F_l), strict=True)
    ):
        g, b, a, d, t, r = mdh_from_transform(np.linalg.solve(frames[ant], F))
        passive[k] = MDHRow(
            **{**row.__dict__, "gamma": g, "b": b, "alpha": a, "d": d, "theta": t, "r": r}
        )
    table = base.with_rows(
        [*passive, _fixed_row(13, GRASP_FRAME, 11, np.linalg.solve(F_r, F_l))],
        loops=[(GRASP_FRAME, "LGrasp")],
    )
    q = np.concatenate((q_arms, np.zeros(2)))
    return Robot(
        name="nao_t14_passive_grasp",
        model=build_model(table),
        loop=(GRASP_FRAME, "LGrasp"),
        contacts=("r_gripper", "l_gripper"),
        passive=("RGrasp", "LGrasp"),
        q_grasp=q,
        table=table,
        regrasp=lambda qq: nao_t14_passive_grasp(qq, axis),
        facts=nao_facts(passive_grasp=True),
    )


def link_frame_offset() -> list[pin.SE3]:
    """Placement of the robot's link frame j in MDH frame j (pure rotation), j = 1..5 of either arm."""
    return [pin.SE3(R, np.zeros(3)) for R in _robot_link_rotations()]
