"""The contact grasp of the MuJoCo plant (issue 32): pads on the hands pressing on the object's
faces, the object held by friction alone.

:func:`add_contact_grasp` is what :func:`qpctrl.plants.mujoco.mujoco_model` calls with
``grasp="contact"`` instead of adding its welds. The design, with its numbers:

* **The grasp axis** is the line from hand A's contact point to hand B's (the robot's contact
  frames, in the object's frame at the grasp); its length is the hands' gap g (0.192 m for
  nao_t14's q_grasp). Gravity is expected across it (the NAO's axis is horizontal).
* **The pads** (``qpctrl_pad_a``, ``qpctrl_pad_b``): a sphere of :data:`PAD_RADIUS` = 10 mm on
  each hand (a fingertip), touching the hand's contact point from behind, facing the object along
  the grasp axis. A sphere touches a face at one point on the axis whatever the hand's small tilt
  (the arms deflect 0.7° under the squeeze: a flat box pad then touches by one edge, 10 mm off the
  axis, and the weight's moment about it loads the friction 1.4× more, measured).
* **The object's faces** (``qpctrl_object_face_a``, ``qpctrl_object_face_b``): two slabs on the
  object body, :data:`FACE_THICKNESS` (5 mm) + ``squeeze`` thick along the axis and as wide as
  ``object_box`` across it (the box's support widths along the two transverse axes; 0.10 × 0.05
  m for the default box on the NAO), their outer surfaces ``squeeze`` beyond the points where the
  pads touch. So the object's contact extent along the grasp axis is g + 2·squeeze, **whatever**
  ``object_box`` says along that axis (the box still gives the object's inertia): each pad
  starts ``squeeze`` deep in its face, the preload that the arms' position servos turn into the
  squeeze force N ≈ k · squeeze, k the hand's servo stiffness along the axis
  (:func:`hand_stiffness`; 4.07 N/mm for the NAO's default gains).
* **Only pad–face pairs collide**: MuJoCo's contacts are switched back on (mujoco_model disables
  them) but every geom of the model gets ``contype = conaffinity = 0``, and the two explicit
  ``<contact><pair>`` elements (``qpctrl_grasp_a``, ``qpctrl_grasp_b``) are the only contacts
  MuJoCo can make.
* **Friction**: ``condim = 4`` (:data:`CONDIM`), the soft-finger contact of grasping (002's
  contact types H_ok, §2.1: it transmits the normal force, two friction forces and a moment
  about the normal): sliding friction μ = ``friction`` in both tangential directions and the
  torsional friction μ · :data:`TORSION` (5 mm: the radius of a fingertip's contact patch, N·m
  per N of normal force), so the object cannot spin about the grasp axis below 2 μ · 5 mm · N.
  The cone is elliptic (MuJoCo's ``cone="elliptic"``, the faithful Coulomb cone ‖f_t‖ ≤ μ f_n);
  ``impratio`` = :data:`IMPRATIO` (10) makes the frictional rows 10× stiffer than the normal
  ones, and MuJoCo's noslip pass (``noslip_iterations`` = :data:`NOSLIP`, 10) removes most of the
  soft model's creep inside the cone: the held NAO object creeps about 10 µm/s, and at 0.5 of the
  torsional limit it turns 0.8 mrad/s instead of 22 (a step costs 26 µs instead of 18).
* **Softness**: ``solref`` = :data:`CONTACT_SOLREF` = (0.004 s, 1): a 4 ms critically damped
  contact (MuJoCo's default is 0.02 s; ≥ 2 timesteps of 1 ms), ``solimp`` =
  :data:`CONTACT_SOLIMP` = (0.99, 0.99, 0.001, 0.5, 2): impedance 0.99 at any penetration.

:func:`contact_report` reads the pads' forces (``mj_contactForce``) and the object's slip at
each pad (``mj_objectVelocity``); :func:`holding_squeeze` is the least squeeze force that holds,
2 μ N ≥ m g, and how 002 (Jazidie et al. 1993) words it; :func:`hand_stiffness` the servo
stiffness that turns ``squeeze`` into N. The measured numbers are in
docs/guide/mujoco-plant.md ("Contact grasps").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from qpctrl.checks import GRAVITY, MASSES, Range, check_vector, shorten
from qpctrl.models import Robot

from .options import FRICTION, SQUEEZE

#: the pads' radius (m): a spherical fingertip
PAD_RADIUS = 0.01
#: the object's face slabs' thickness (m) beyond the squeeze
FACE_THICKNESS = 0.005
#: MuJoCo's contact dimension: normal, two tangential and the torsional friction
CONDIM = 4
#: the torsional friction coefficient per unit sliding friction (m): μ_torsion = μ · TORSION
TORSION = 0.005
#: the pairs' (time constant s, damping ratio)
CONTACT_SOLREF = (0.004, 1.0)
#: the pairs' impedance (d0, d_width, width m, midpoint, power)
CONTACT_SOLIMP = (0.99, 0.99, 0.001, 0.5, 2.0)
#: MuJoCo's ratio of frictional to normal constraint impedance (option ``impratio``)
IMPRATIO = 10.0
#: MuJoCo's noslip post-processing iterations (option ``noslip_iterations``; 0 is MuJoCo's default)
NOSLIP = 10
#: the valid upward accelerations of the object (m/s²) in holding_squeeze
ACCELERATION = Range(-100.0, 100.0, unit="m/s²", meaning="the object's upward acceleration")
#: the geoms and pairs this module adds, per hand
PADS = {"a": "qpctrl_pad_a", "b": "qpctrl_pad_b"}
FACES = {"a": "qpctrl_object_face_a", "b": "qpctrl_object_face_b"}
PAIRS = {"a": "qpctrl_grasp_a", "b": "qpctrl_grasp_b"}
#: the shortest gap between the hands' contact points that a contact grasp accepts (m)
MIN_GAP = 2.0 * PAD_RADIUS


@dataclass(frozen=True)
class ContactGrasp:
    """What :func:`add_contact_grasp` added: geom and pair names per hand ("a", "b"), the grasp
    axis (unit, object frame, from hand A's contact point to hand B's), the hands' gap (m) and the
    object's contact extent along the axis (m, gap + 2·squeeze)."""

    pads: dict[str, str]
    faces: dict[str, str]
    pairs: dict[str, str]
    axis: np.ndarray
    gap: float
    extent: float


@dataclass(frozen=True)
class PadContact:
    """One pad's contact with the object, summed over its contact points (world axes).

    ``normal`` (N): the force on the object along the pad's normal (into the object, ≥ 0);
    ``tangential`` (N): the norm of the force's part across it; ``torsion`` (N·m): the moment on
    the object about the normal through the contact points' centre (the points' spread and the
    torsional friction of condim 4); ``ratio``: tangential / (μ · normal), ≥ 1 at the friction
    cone's edge (sliding), 0 with no force and ``inf`` for a tangential force with no normal one;
    ``slip`` (m/s): the speed across the normal of the object's material point at the contact
    centre relative to the pad's; ``points``: MuJoCo's contact points of this pad (0: the pad has
    lost the object); ``force`` (N, 3) the summed force on the object and ``centre`` (m, 3) where
    it acts."""

    normal: float
    tangential: float
    torsion: float
    ratio: float
    slip: float
    points: int
    force: np.ndarray
    centre: np.ndarray


def _frame_along(n: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is the unit vector ``n``, its x axis the projection of the
    coordinate axis least aligned with ``n`` (so a box along a coordinate axis stays aligned)."""
    e = np.eye(3)[int(np.argmin(np.abs(n)))]
    x = e - (e @ n) * n
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(n, x), n])


def _quat(R: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mat2Quat(out, np.ascontiguousarray(R, dtype=float).ravel())
    return out


def add_contact_grasp(
    spec: mujoco.MjSpec,
    robot: Robot,
    object_body: mujoco.MjsBody,
    hand_bodies: tuple[mujoco.MjsBody, mujoco.MjsBody],
    places: tuple[pin.SE3, pin.SE3],
    obj_T_hands: tuple[pin.SE3, pin.SE3],
    box: Sequence[float] | np.ndarray,
    friction: float = 1.0,
    squeeze: float = 0.002,
) -> ContactGrasp:
    """Pads on ``hand_bodies`` pressing on two faces of ``object_body`` with the sliding friction
    μ = ``friction``, each pad ``squeeze`` (m) deep into its face at the grasp (module docstring:
    sizes, friction, softness). ``places``: each hand's contact point (frame) on its body;
    ``obj_T_hands``: the same frames in the object's frame at the grasp (their translations' gap
    is the grasp axis); ``box`` (m): the object's box (its transverse widths size the faces).
    Contacts are switched on and only the two pad–face pairs can collide."""
    mu = FRICTION.check(friction, "friction")
    s = SQUEEZE.check(squeeze, "squeeze")
    size = check_vector(box, (3,), "object_box")
    if np.any(size <= 0.0):
        raise ValueError(
            f"object_box: expected three positive edge lengths (m), got {shorten(size.tolist())}"
        )
    p_a = np.asarray(obj_T_hands[0].translation, dtype=float)
    p_b = np.asarray(obj_T_hands[1].translation, dtype=float)
    gap = float(np.linalg.norm(p_b - p_a))
    if not gap > MIN_GAP:
        raise ValueError(
            f"robot: the hands' contact points of {robot.name!r} are {gap:.4g} m apart at the "
            f"grasp; a contact grasp needs them at least {MIN_GAP:g} m apart (two pads facing "
            "each other across the object: give the robot contact frames on each hand)"
        )
    n = (p_b - p_a) / gap
    R = _frame_along(n)
    # the box's half widths across the axis (its support function along the face's x and y)
    half_face = 0.5 * np.abs(R[:, :2].T) @ size
    face_half_thick = 0.5 * (FACE_THICKNESS + s)

    spec.option.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = IMPRATIO
    spec.option.noslip_iterations = NOSLIP
    for geom in spec.geoms:
        geom.contype = 0
        geom.conaffinity = 0

    for k, sign, p, body, place, obj_T_hand in (
        ("a", 1.0, p_a, hand_bodies[0], places[0], obj_T_hands[0]),
        ("b", -1.0, p_b, hand_bodies[1], places[1], obj_T_hands[1]),
    ):
        inward = sign * n  # from this hand towards the object's centre
        # the face: its outer surface `squeeze` beyond where the pad touches, towards the hand
        face_centre = p + (face_half_thick - s) * inward
        object_body.add_geom(
            name=FACES[k],
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[half_face[0], half_face[1], face_half_thick],
            pos=face_centre,
            quat=_quat(R),
            contype=0,
            conaffinity=0,
            mass=0.0,
            rgba=[0.85, 0.55, 0.2, 0.9],
        )
        # the pad: a sphere touching the contact point, its centre behind it (in the hand)
        hand_T_obj = place * obj_T_hand.inverse()  # the object's frame in the hand body's
        pad = hand_T_obj * pin.SE3(R, p - PAD_RADIUS * inward)
        body.add_geom(
            name=PADS[k],
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[PAD_RADIUS, 0.0, 0.0],
            pos=np.array(pad.translation),
            quat=_quat(pad.rotation),
            contype=0,
            conaffinity=0,
            mass=0.0,
            rgba=[0.2, 0.2, 0.25, 1.0],
        )
        spec.add_pair(
            name=PAIRS[k],
            geomname1=PADS[k],
            geomname2=FACES[k],
            condim=CONDIM,
            friction=[mu, mu, mu * TORSION, 0.0, 0.0],
            solref=list(CONTACT_SOLREF),
            solimp=list(CONTACT_SOLIMP),
            margin=0.0,
            gap=0.0,
        )
    return ContactGrasp(
        pads=dict(PADS),
        faces=dict(FACES),
        pairs=dict(PAIRS),
        axis=n,
        gap=gap,
        extent=gap + 2.0 * s,
    )


def _geom_id(model: mujoco.MjModel, name: str) -> int:
    i = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name))
    if i < 0:
        raise ValueError(
            f"model: no geom {name!r}; contact_report reads a plant built with grasp='contact' "
            "(qpctrl.plants.mujoco.mujoco_model)"
        )
    return i


def _cross(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """a × b of two 3-vectors as floats (numpy's cross costs 20 µs a call)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _point_velocity(
    model: mujoco.MjModel, data: mujoco.MjData, geom: int, point: Sequence[float], out: np.ndarray
) -> list[float]:
    """The world velocity (m/s) of the material point at ``point`` moving with ``geom``'s body."""
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_GEOM, geom, out, 0)
    w0, w1, w2, v0, v1, v2 = out.tolist()
    o = data.geom_xpos[geom].tolist()
    c = _cross((w0, w1, w2), (point[0] - o[0], point[1] - o[1], point[2] - o[2]))
    return [v0 + c[0], v1 + c[1], v2 + c[2]]


def contact_report(model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, PadContact]:
    """Each pad's contact ("a", "b": :class:`PadContact`) in ``data`` (after ``mj_forward`` or
    ``mj_step``): forces from ``mujoco.mj_contactForce`` (each point's force in its contact frame,
    rotated to the world and summed, the force on the object), the slip from
    ``mujoco.mj_objectVelocity`` of the face's and the pad's bodies at the contact centre. A loop
    over the pads' few contact points (none over joints), in floats: about 0.1 ms a call."""
    n = int(data.ncon)
    contacts = data.contact  # MuJoCo builds this view at each access: read its arrays once
    geoms = contacts.geom[:n].tolist()
    frames = contacts.frame[:n].tolist()
    positions = contacts.pos[:n].tolist()
    frictions = contacts.friction[:n, 0].tolist()
    out: dict[str, PadContact] = {}
    f6 = np.zeros(6)
    vel = np.zeros(6)
    for k in ("a", "b"):
        pad, face = _geom_id(model, PADS[k]), _geom_id(model, FACES[k])
        force = [0.0, 0.0, 0.0]
        torque = [0.0, 0.0, 0.0]
        nd = [0.0, 0.0, 0.0]
        points: list[list[float]] = []
        forces: list[tuple[float, float, float]] = []
        mu = 0.0
        for i, (g1, g2) in enumerate(geoms):  # the model's few contacts
            if (g1, g2) == (pad, face):
                sign = 1.0  # the force is geom1's on geom2: on the object
            elif (g1, g2) == (face, pad):
                sign = -1.0
            else:
                continue
            mujoco.mj_contactForce(model, data, i, f6)
            f = f6.tolist()
            r = frames[i]  # rows: normal (geom1 → geom2), t1, t2
            fw = tuple(sign * (r[j] * f[0] + r[3 + j] * f[1] + r[6 + j] * f[2]) for j in range(3))
            for j in range(3):
                force[j] += fw[j]
                torque[j] += sign * (r[j] * f[3] + r[3 + j] * f[4] + r[6 + j] * f[5])
                nd[j] += sign * r[j]
            points.append(positions[i])
            forces.append((fw[0], fw[1], fw[2]))
            mu = max(mu, frictions[i])
        if not points:
            out[k] = PadContact(0.0, 0.0, 0.0, 0.0, 0.0, 0, np.zeros(3), data.geom_xpos[pad].copy())
            continue
        size = math.sqrt(nd[0] ** 2 + nd[1] ** 2 + nd[2] ** 2)
        nd = [x / size for x in nd]
        centre = [sum(p[j] for p in points) / len(points) for j in range(3)]
        for p, fw in zip(points, forces, strict=True):  # the points' spread about the centre
            c = _cross([p[j] - centre[j] for j in range(3)], fw)
            for j in range(3):
                torque[j] += c[j]
        normal = sum(force[j] * nd[j] for j in range(3))
        tangential = math.sqrt(sum((force[j] - normal * nd[j]) ** 2 for j in range(3)))
        torsion = sum(torque[j] * nd[j] for j in range(3))
        if normal > 0.0:
            ratio = tangential / (mu * normal)
        else:
            ratio = math.inf if tangential > 0.0 else 0.0
        v_face = _point_velocity(model, data, face, centre, vel)
        v_pad = _point_velocity(model, data, pad, centre, vel)
        rel = [v_face[j] - v_pad[j] for j in range(3)]
        along = sum(rel[j] * nd[j] for j in range(3))
        slip = math.sqrt(sum((rel[j] - along * nd[j]) ** 2 for j in range(3)))
        out[k] = PadContact(
            normal, tangential, torsion, ratio, slip, len(points), np.array(force), np.array(centre)
        )
    return out


def holding_squeeze(
    mass: float, friction: float, gravity: float = 9.81, acceleration: float = 0.0
) -> float:
    """The least normal force N (N) per pad that holds an object of ``mass`` kg by friction μ =
    ``friction`` against ``gravity`` (m/s²) while it accelerates upwards by ``acceleration``
    (m/s²): 2 μ N ≥ m (g + a), so N = m (g + a) / (2 μ).

    The assumptions: two pads whose grasp axis is perpendicular to gravity (horizontal), each
    pressing with the same normal force N, and the weight shared equally by the two friction
    forces, each inside Coulomb's cone ‖f_t‖ ≤ μ N (a torque about the grasp axis, an object's
    centre off the axis, would ask more of the torsional friction, not of N).

    In 002's internal-force view (Jazidie et al. 1993, §2.1) the hands' forces at the contact
    points, F_otr, reach the object as F_o = G_oᵀ F_otr (eq. 2, G_o = H Sᵀ of eq. 4): the squeeze,
    N and −N along the grasp axis, is in the null space of G_oᵀ (an internal force: it moves
    nothing, F_o = 0) and only the friction forces carry the weight. 002 takes the contacts as
    fixed ("no slip", §2.1; point contact with friction in its example, l_c = 2): that holds only
    while the tangential part of F_otr stays inside the cone, which is what N buys."""
    m = MASSES.check(mass, "mass")
    mu = FRICTION.check(friction, "friction")
    g = GRAVITY.check(gravity, "gravity")
    a = ACCELERATION.check(acceleration, "acceleration")
    if g + a < 0.0:
        raise ValueError(
            f"acceleration: expected an upward acceleration ≥ −gravity ({-g:g} m/s²; below it "
            f"the object must be pulled down, not held), got {shorten(acceleration)}"
        )
    return m * (g + a) / (2.0 * mu)


def hand_stiffness(robot: Robot, kp: Sequence[float] | np.ndarray, q: object = None) -> np.ndarray:
    """Each hand's stiffness (N/m, hand A's then hand B's) along the grasp axis at ``q`` (default
    ``robot.q_grasp``) that joint servos of stiffness ``kp`` (N·m/rad, one per joint of the robot,
    0 on a free joint) give it: k = 1 / (uᵀ J_v K⁻¹ J_vᵀ u), J_v the contact frame's linear
    Jacobian (world axes), K = diag(kp) and u the unit axis from hand A's contact frame to B's.

    This is 002's eq. (12), C_otr = β_o C_j β_oᵀ with C_j = K⁻¹ and β_o = H J_o (eq. 5), H picking
    the one force a sphere's contact pushes with, the normal: the compliance that turns a pad set
    ``squeeze`` into the object into the squeeze force N ≈ k · squeeze (the object free between
    the hands, each arm deflects by its squeeze; the contact's own penetration and gravity's
    load on the servos aside: the NAO's measured N is 1.1-1.4 % below k · squeeze, TALOS's 23 %
    above it, 30.7 N against 25.0 N, its heavy arms sagging). A hand that a free joint moves
    along u has k = 0."""
    if robot.contacts is None:
        raise ValueError(
            f"robot: {robot.name!r} has no contact frames (the hands' points; load it with "
            "contacts= or take a grasp with robot.grasp(q))"
        )
    nq = robot.nq
    gains = check_vector(kp, (nq,), "kp")
    if np.any(gains < 0.0):
        raise ValueError(f"kp: expected gains ≥ 0 (N·m/rad), got {shorten(gains.tolist())}")
    qv = robot.q_grasp if q is None else check_vector(q, (nq,), "q")
    model = robot.model
    data = model.createData()
    pin.computeJointJacobians(model, data, qv)
    pin.updateFramePlacements(model, data)
    ids = [robot.frame_id(n, "contacts") for n in robot.contacts]
    p_a, p_b = (data.oMf[i].translation for i in ids)
    u = (p_b - p_a) / np.linalg.norm(p_b - p_a)
    out = np.zeros(2)
    for k, i in enumerate(ids):
        row = u @ pin.getFrameJacobian(model, data, i, pin.LOCAL_WORLD_ALIGNED)[:3]
        moving = np.abs(row) > 1e-12
        if np.any(moving & (gains == 0.0)):
            continue  # a free joint moves the hand along u: no stiffness
        compliance = float(np.sum(row[moving] ** 2 / gains[moving]))
        out[k] = math.inf if compliance == 0.0 else 1.0 / compliance
    return out
