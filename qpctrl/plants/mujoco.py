"""A MuJoCo model of any closed :class:`~qpctrl.models.Robot` holding its object (issue 32).

The plant is built from what the project already has, so that it is an independent check of the
project's own dynamics (000 §4) rather than a copy of them:

* **the arms** — :meth:`Robot.to_urdf` (inertias, joint limits, damping and friction as the URDF
  states them; armature 0, as in the URDF), compiled by MuJoCo's own URDF importer with
  ``fusestatic="false"`` (every frame stays a body, so the loop and object frames keep their names),
  ``inertiafromgeom="false"`` (the massless frame links get no mass from their drawing cylinders) and
  ``discardvisual="true"``. Contacts are disabled (the drawing geometry is not a collision model).
* **the held object** — a free body with ``object_mass`` and the inertia of a solid box of
  ``object_box`` (:func:`qpctrl.dynamics.closed_loop.box_inertia`, the same default 0.10 × 0.05 ×
  0.05 m box as :class:`~qpctrl.dynamics.ClosedLoopDynamics`), its centre at the object frame
  ``object_a``, its axes those of ``object_a``: where ClosedLoopDynamics attaches its inertia.
* **the grasp** — two MuJoCo weld equality constraints between sites. ``welds="loop"``: loop
  frame A's site to loop frame B's (the closure of eq. (1)/(7) of 000, ⁰T_A = ⁰T_B,
  hand to hand) and the object's centre to the site ``object_a`` on hand A (the object carried
  by hand A, as ClosedLoopDynamics carries it). ``welds="object"``: the object's centre to
  ``object_a`` and the object's copy of loop frame A (the constant placement ᴬT_object⁻¹) to loop
  frame B's site, so that the object itself holds the closure (the default: each hand holds the
  object, and :meth:`MujocoPlant.squeeze` reads each hand's force on it). Both are the same rigid chain; the
  soft welds differ (docs/guide/mujoco-plant.md: the light object's inverse inertia makes the
  closure rows of ``"object"`` more compliant).

MuJoCo's equality constraints are soft: at each row the constrained acceleration is
``d · a_ref + (1 − d) · a_free`` (MuJoCo's impedance d from ``solimp``, a_ref = −b ṙ − k r from
``solref``). :data:`SOLIMP` asks for the largest impedance MuJoCo allows (d = 0.9999 at every
violation) and :data:`SOLREF` a stiff 5 ms time constant with critical damping; the measured
agreement with the project's rigid closure is in docs/guide/mujoco-plant.md.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from qpctrl.checks import check_vector, shorten
from qpctrl.dynamics.closed_loop import OBJECT_BOX, OBJECT_MASS, box_inertia
from qpctrl.models import Robot
from qpctrl.models.robot import OBJECT_FRAMES

from . import options

#: the welds' (time constant s, damping ratio): stiff and critically damped (MuJoCo's default is
#: (0.02, 1)); the time constant should stay ≥ 2 timesteps for a stable simulation
SOLREF = (0.005, 1.0)
#: the welds' impedance (d0, d_width, width, midpoint, power): d = 0.9999, MuJoCo's largest, at
#: every violation (MuJoCo's default is (0.9, 0.95, 0.001, 0.5, 2))
SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
#: the simulation timestep (s) written into the model
TIMESTEP = 0.001
#: names of what the plant adds to the URDF's bodies
SITE_PREFIX = "qpctrl_"
OBJECT_BODY = SITE_PREFIX + "object"  # (a URDF may have a link named "object": the passive NAO)
OBJECT_JOINT = SITE_PREFIX + "object_free"
#: where the two welds go (see the module's docstring)
WELDS = options.WELDS.values
#: how the hands hold the object: welds, or pads pressing on its faces with friction
#: (:mod:`qpctrl.plants.contact`)
GRASPS = options.GRASPS.values
#: the actuators the plant gives each actuated joint (see :func:`mujoco_model`)
ACTUATORS = ("none", "position", "velocity", "motor")
#: the default servo: full effort at this position error (rad, or m), so kp_i = effort_i / SERVO_SPAN
SERVO_SPAN = 0.01
#: the armature of a passive joint in MuJoCo (kg·m², or kg): the passive grasp joints of 000
#: Table 2 carry (almost) no inertia of their own, and MuJoCo's soft welds scale their
#: regulariser by each dof's inverse inertia at the model's compile (dof_invweight0), so a
#: massless dof (1e12) leaves the welds no stiffness on the arms' rows: free fall on the passive
#: NAO was 48 % off the rigid limit without it, 4.5 % with 1e-5 (the armature's own effect
#: included; the controller's model has none: docs/guide/mujoco-plant.md)
PASSIVE_ARMATURE = 1e-5
#: the default servo's damping ratio against the joint's own inertia at the grasp (CRBA's M_ii)
SERVO_DAMPING_RATIO = 1.0


#: MuJoCo's warnings in this process (its text), the latest last: MuJoCo would otherwise print
#: them and append them to MUJOCO_LOG.TXT in the working folder. A plant's run reads its own
#: data's warning counters (:meth:`MujocoPlant.failure`); this keeps the words.
WARNINGS: deque[str] = deque(maxlen=20)
mujoco.set_mju_user_warning(WARNINGS.append)
#: the warnings that end a run: MuJoCo resets the state when the acceleration, position or
#: velocity is not finite or huge, which would go on as if nothing happened
FATAL = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
)


def _check_box(value: object, field: str = "object_box") -> np.ndarray:
    box = check_vector(value, (3,), field)
    if np.any(box <= 0.0):
        raise ValueError(
            f"{field}: expected three positive edge lengths (m, along the object frame's x, y, "
            f"z), got {shorten(np.asarray(value).tolist())}"
        )
    return box


def _check_tuple(value: object, n: int, field: str) -> list[float]:
    arr = check_vector(value, (n,), field)
    return [float(x) for x in arr]


def _quat(R: np.ndarray) -> np.ndarray:
    """MuJoCo's quaternion (w, x, y, z) of a rotation matrix."""
    out = np.zeros(4)
    mujoco.mju_mat2Quat(out, np.ascontiguousarray(R, dtype=float).ravel())
    return out


def _urdf_for_mujoco(robot: Robot) -> str:
    """The robot's URDF export with MuJoCo's compiler options in a ``<mujoco>`` element."""
    root = ET.fromstring(robot.to_urdf(continuous_as="revolute"))
    ext = ET.Element("mujoco")
    ET.SubElement(
        ext,
        "compiler",
        fusestatic="false",
        inertiafromgeom="false",
        discardvisual="true",
        balanceinertia="false",
        strippath="false",
    )
    root.insert(0, ext)
    return ET.tostring(root, encoding="unicode")


def _loop_placements(robot: Robot) -> tuple[int, pin.SE3, int, pin.SE3, pin.SE3]:
    """(parent joint of A, its placement, parent joint of B, its placement, ᴬT_object)."""
    model = robot.model
    name_a, name_b = robot.loop_frames  # ValueError for an open robot
    fa = model.frames[model.getFrameId(name_a)]
    fb = model.frames[model.getFrameId(name_b)]
    if not model.existFrame(OBJECT_FRAMES[0]):
        raise ValueError(
            f"robot: {robot.name!r} has no object frame {OBJECT_FRAMES[0]!r} to place the held "
            f"object at"
        )
    fo = model.frames[model.getFrameId(OBJECT_FRAMES[0])]
    if fo.parentJoint != fa.parentJoint:
        raise ValueError(
            f"robot: the object frame {OBJECT_FRAMES[0]!r} of {robot.name!r} is not on the body of "
            f"loop frame A {name_a!r} (joints {fo.parentJoint} and {fa.parentJoint})"
        )
    return (
        fa.parentJoint,
        fa.placement,
        fb.parentJoint,
        fb.placement,
        fa.placement.actInv(fo.placement),
    )


def mujoco_model(
    robot: Robot,
    object_mass: float = 0.1,
    object_box: Sequence[float] = OBJECT_BOX,
    solref: Sequence[float] = SOLREF,
    solimp: Sequence[float] = SOLIMP,
    timestep: float = TIMESTEP,
    welds: str = "object",
    grasp: str = "weld",
    friction: float = 1.0,
    squeeze: float = 0.002,
    actuators: str = "none",
    kp: object = None,
    kv: object = None,
    actuated: Sequence[int] | None = None,
    gravity: Sequence[float] | None = None,
    passive_armature: float = PASSIVE_ARMATURE,
) -> mujoco.MjSpec:
    """The MuJoCo model (an ``MjSpec``) of ``robot`` holding a box of ``object_mass`` kg and edge
    lengths ``object_box`` (m) with two welds, ``welds`` = "loop" or "object" (see the module's
    docstring); ``gravity`` (m/s², base axes; default the robot's, ``robot.model.gravity``). The object body starts at its pose at ``robot.q_grasp``.

    Sites ``qpctrl_<frame>`` mark the loop frames and ``object_a`` on the arms; the object carries
    ``qpctrl_object`` (its centre) and ``qpctrl_object_loop_a`` (where loop frame A sits on it).

    ``grasp = "contact"`` adds no weld: pads on the hands press on the object's faces with the
    sliding friction ``friction`` (μ), set ``squeeze`` (m) into them at the grasp
    (:func:`qpctrl.plants.contact.add_contact_grasp`).

    ``actuators`` gives each joint of ``actuated`` (robot joint indices; default: every joint
    not passive) a servo, MuJoCo's actuators named after the joint:

    * ``"position"``: a position actuator ``pos_<joint>`` (gain ``kp``, N·m/rad) and a velocity
      actuator ``vel_<joint>`` (gain ``kv``, N·m·s/rad): τ = kp (q_ref − q) + kv (q̇_ref − q̇), the
      PD with velocity feed-forward of a joint servo;
    * ``"velocity"``: the velocity actuator alone, τ = kv (q̇_ref − q̇);
    * ``"motor"``: a motor ``motor_<joint>``, τ = ctrl (torque control), its ctrl clamped to the
      joint's effort limit.

    Each passive joint (``robot.passive``) gets the armature ``passive_armature``
    (:data:`PASSIVE_ARMATURE`).

    The servos' total torque at each joint is clamped to the joint's effort limit (MuJoCo's joint
    ``actuatorfrcrange``). ``kp`` and ``kv``: a number for every actuated joint, one per actuated
    joint, or None for the defaults: kp_i = effort_i / :data:`SERVO_SPAN` (the full effort at a 10
    mrad error) and kv_i = 2 ζ √(kp_i M_ii) with ζ = :data:`SERVO_DAMPING_RATIO` and M_ii the
    joint's own inertia at the grasp (pinocchio's CRBA: critical damping of the joint alone).
    :func:`servo_gains` gives the gains used."""
    if not isinstance(robot, Robot):
        raise ValueError(f"robot: expected a qpctrl Robot (qpctrl.load(...)), got {shorten(robot)}")
    mass = OBJECT_MASS.check(object_mass, "object_mass")
    box = _check_box(object_box)
    ref = _check_tuple(solref, 2, "solref")
    imp = _check_tuple(solimp, 5, "solimp")
    if not (ref[0] > 0.0 and ref[1] > 0.0):
        raise ValueError(
            f"solref: expected (time constant s > 0, damping ratio > 0), got {shorten(list(solref))}"
        )
    if not (0.0 < imp[0] < 1.0 and 0.0 < imp[1] < 1.0):
        raise ValueError(
            f"solimp: expected impedances d0 and d_width in (0, 1) (MuJoCo clamps them to "
            f"[0.0001, 0.9999]), got {shorten(list(solimp))}"
        )
    if welds not in WELDS:
        raise ValueError(
            f"welds: expected 'loop' (hand A to hand B at the loop frames, the object on hand A) or "
            f"'object' (each hand to the object), got {shorten(welds)}"
        )
    if not (isinstance(timestep, (int, float)) and 0.0 < float(timestep) <= 0.1):
        raise ValueError(f"timestep: expected a number of seconds in (0, 0.1], got {timestep!r}")
    options.GRASPS.check(grasp, "grasp")
    if grasp == "contact":
        options.FRICTION.check(friction, "friction")
        options.SQUEEZE.check(squeeze, "squeeze")
    if actuators not in ACTUATORS:
        raise ValueError(f"actuators: expected one of {list(ACTUATORS)}, got {shorten(actuators)}")
    joints = _actuated(robot, actuated)
    gains = servo_gains(robot, kp, kv, joints) if actuators in ("position", "velocity") else None
    joint_a, place_a, joint_b, place_b, a_T_obj = _loop_placements(robot)

    spec = mujoco.MjSpec.from_string(_urdf_for_mujoco(robot))
    spec.modelname = robot.name
    spec.option.timestep = float(timestep)
    spec.option.gravity = (
        np.array(robot.model.gravity.linear, dtype=float)
        if gravity is None
        else check_vector(gravity, (3,), "gravity")
    )
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST  # the servos' damping implicit
    spec.option.jacobian = mujoco.mjtJacobian.mjJAC_DENSE  # (weld_wrenches reads efc_J's rows)
    armature = options.ARMATURE.check(passive_armature, "passive_armature")
    for name in robot.passive:
        spec.joint(name).armature = float(armature)
    compiled = spec.compile()  # which body carries each joint

    def body_of(joint: int) -> mujoco.MjsBody:
        if joint == 0:
            return spec.worldbody
        mj = compiled.joint(robot.model.names[joint]).id
        return spec.body(compiled.body(int(compiled.jnt_bodyid[mj])).name)

    def site(body: mujoco.MjsBody, name: str, placement: pin.SE3) -> None:
        body.add_site(
            name=SITE_PREFIX + name,
            pos=np.array(placement.translation),
            quat=_quat(placement.rotation),
            size=[0.005, 0.005, 0.005],
        )

    name_a, name_b = robot.loop_frames
    site(body_of(joint_a), name_a, place_a)
    site(body_of(joint_b), name_b, place_b)
    if name_a != OBJECT_FRAMES[0]:
        site(body_of(joint_a), OBJECT_FRAMES[0], place_a * a_T_obj)

    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q_grasp)
    o_T_obj = data.oMi[joint_a] * place_a * a_T_obj
    body = spec.worldbody.add_body(
        name=OBJECT_BODY,
        pos=np.array(o_T_obj.translation),
        quat=_quat(o_T_obj.rotation),
        mass=mass,
        inertia=np.diag(box_inertia(mass, box.tolist())),
        ipos=[0.0, 0.0, 0.0],
        iquat=[1.0, 0.0, 0.0, 0.0],
        explicitinertial=True,
    )
    body.add_freejoint(name=OBJECT_JOINT)
    body.add_geom(  # (contype 1: discardvisual would drop a geom that collides with nothing;
        type=mujoco.mjtGeom.mjGEOM_BOX,  # contacts are off with welds, and a contact grasp
        size=box / 2.0,  # sets every geom's bits itself)
        contype=1,
        conaffinity=0,
        mass=0.0,
        rgba=[0.85, 0.55, 0.2, 0.6],
    )
    site(body, "object", pin.SE3.Identity())
    site(body, "object_loop_a", a_T_obj.inverse())
    if grasp == "contact":
        from .contact import add_contact_grasp

        # the hands: the robot's contact frames (where each hand holds the object; the loop
        # frames of a held robot coincide at the grasp, so they say nothing of its width)
        model = robot.model
        hands = [model.frames[model.getFrameId(n)] for n in robot.contacts or robot.loop_frames]
        add_contact_grasp(
            spec, robot, body, (body_of(hands[0].parentJoint), body_of(hands[1].parentJoint)),
            (hands[0].placement, hands[1].placement),
            tuple(o_T_obj.actInv(data.oMi[h.parentJoint] * h.placement) for h in hands),
            box, friction, squeeze,
        )  # fmt: skip
    else:
        closure = (name_a, name_b) if welds == "loop" else ("object_loop_a", name_b)
        for n1, n2 in (("object", OBJECT_FRAMES[0]), closure):
            spec.add_equality(
                name=f"grasp_{n2}",
                type=mujoco.mjtEq.mjEQ_WELD,
                objtype=mujoco.mjtObj.mjOBJ_SITE,
                name1=SITE_PREFIX + n1,
                name2=SITE_PREFIX + n2,
                solref=ref,
                solimp=imp,
            )
    _add_actuators(spec, robot, actuators, joints, gains)
    return spec


def _actuated(robot: Robot, actuated: Sequence[int] | np.ndarray | None) -> np.ndarray:
    """The actuated joints' indices (robot order): ``actuated`` checked, or every joint not
    passive."""
    if actuated is None:
        passive = {robot.joint_index(n, "passive") for n in robot.passive}
        return np.array([i for i in range(robot.nq) if i not in passive], dtype=np.intp)
    out = np.asarray(list(actuated))
    if out.ndim != 1 or out.dtype.kind not in "iu" or np.any((out < 0) | (out >= robot.nq)):
        raise ValueError(
            f"actuated: expected joint indices in [0, {robot.nq}) of {robot.name!r}, got "
            f"{shorten(list(actuated))}"
        )
    if len(set(out.tolist())) != len(out):
        raise ValueError(f"actuated: a joint named twice in {out.tolist()}")
    return out.astype(np.intp)


def servo_gains(
    robot: Robot,
    kp: object = None,
    kv: object = None,
    actuated: Sequence[int] | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The position servos' gains (kp N·m/rad, kv N·m·s/rad) of the ``actuated`` joints (see
    :func:`mujoco_model`): the numbers given (one for all, or one per joint), or the defaults
    kp_i = effort_i / SERVO_SPAN and kv_i = 2 ζ √(kp_i M_ii) (M_ii from pinocchio's CRBA at
    ``robot.q_grasp``)."""
    joints = _actuated(robot, actuated)
    n = len(joints)

    def given(value: object, name: str) -> np.ndarray | None:
        if value is None:
            return None
        arr = np.asarray(value, dtype=float) if not isinstance(value, str) else np.array([])
        if arr.ndim == 0:
            arr = np.full(n, float(arr))
        if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
            raise ValueError(
                f"{name}: expected a gain ≥ 0 for every actuated joint (one number, or {n}), got "
                f"{shorten(value)}"
            )
        return arr

    effort = robot.effort_limit[joints]
    p = given(kp, "kp")
    if p is None:
        if np.any(effort <= 0.0):
            bad = [robot.joint_names[i] for i in joints[effort <= 0.0]]
            raise ValueError(
                f"kp: {bad} have no effort limit in {robot.name!r}'s model, so the default gain "
                f"(effort / {SERVO_SPAN:g} rad) has none: give kp"
            )
        p = effort / SERVO_SPAN
    v = given(kv, "kv")
    if v is None:
        M = pin.crba(robot.model, robot.model.createData(), robot.q_grasp)
        v = 2.0 * SERVO_DAMPING_RATIO * np.sqrt(p * np.diag(M)[joints])
    return p, v


def _add_actuators(
    spec: mujoco.MjSpec,
    robot: Robot,
    kind: str,
    joints: np.ndarray,
    gains: tuple[np.ndarray, np.ndarray] | None,
) -> None:
    """The servos or motors of :func:`mujoco_model` (its docstring)."""
    if kind == "none":
        return
    for k, i in enumerate(joints.tolist()):
        name = robot.joint_names[i]
        effort = float(robot.effort_limit[i])
        joint = spec.joint(name)
        if effort > 0.0:
            joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
            joint.actfrcrange = [-effort, effort]
        if kind == "motor":
            act = spec.add_actuator(name=f"motor_{name}", target=name,
                                    trntype=mujoco.mjtTrn.mjTRN_JOINT)  # fmt: skip
            act.set_to_motor()
            if effort > 0.0:
                act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
                act.ctrlrange = [-effort, effort]
            continue
        assert gains is not None
        if kind == "position":
            act = spec.add_actuator(name=f"pos_{name}", target=name,
                                    trntype=mujoco.mjtTrn.mjTRN_JOINT)  # fmt: skip
            act.set_to_position(kp=float(gains[0][k]), kv=0.0)
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act = spec.add_actuator(name=f"vel_{name}", target=name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)  # fmt: skip
        act.set_to_velocity(kv=float(gains[1][k]))
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE


def _full(values: object) -> str:
    return " ".join(repr(float(x)) for x in np.ravel(np.asarray(values, dtype=float)))


def mjcf_text(spec: mujoco.MjSpec) -> str:
    """``spec`` as MJCF, with the numbers the dynamics depend on at full precision.

    MuJoCo's XML writer (``MjSpec.to_xml``, ``mj_saveLastXML``) prints 6 significant digits: enough
    to move the loop's sites ~4e-7 m apart, which the stiff welds turn into q̈ differences of 1e-4
    (relative). So every body's placement and inertia, every site's placement and every joint's
    axis and range are written again from the compiled model with ``repr(float)`` (17 digits)."""
    model = spec.compile()
    root = ET.fromstring(spec.to_xml())
    for element in root.iter("body"):
        i = model.body(element.get("name")).id
        element.set("pos", _full(model.body_pos[i]))
        element.set("quat", _full(model.body_quat[i]))
        inertial = element.find("inertial")
        if inertial is not None:
            inertial.set("pos", _full(model.body_ipos[i]))
            inertial.set("quat", _full(model.body_iquat[i]))
            inertial.set("mass", _full(model.body_mass[i]))
            inertial.set("diaginertia", _full(model.body_inertia[i]))
            inertial.attrib.pop("fullinertia", None)
    for element in root.iter("site"):
        i = model.site(element.get("name")).id
        element.set("pos", _full(model.site_pos[i]))
        element.set("quat", _full(model.site_quat[i]))
    for element in root.iter("joint"):
        i = model.joint(element.get("name")).id
        if element.get("range") is not None:
            element.set("range", _full(model.jnt_range[i]))
        if element.get("axis") is not None:
            element.set("axis", _full(model.jnt_axis[i]))
    return ET.tostring(root, encoding="unicode")


def write_mjcf(spec: mujoco.MjSpec, path: str | Path) -> Path:
    """Write ``spec`` as MJCF (``plant.xml``; :func:`mjcf_text`) to ``path`` and check that
    ``mujoco.MjModel.from_xml_path`` opens it; the path written."""
    out = Path(path)
    out.write_text(mjcf_text(spec))
    mujoco.MjModel.from_xml_path(str(out))  # raises if MuJoCo cannot open what was written
    return out


def _grasp_axis(robot: Robot) -> np.ndarray:
    """The unit axis from the first hand to the second in the object frame ``object_a`` at
    ``robot.q_grasp`` (the contact frames, else the loop frames; x where they coincide)."""
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.q_grasp)
    a, b = robot.contacts or robot.loop_frames
    obj = data.oMf[model.getFrameId(OBJECT_FRAMES[0])]
    u = obj.rotation.T @ (data.oMf[model.getFrameId(b)].translation
                          - data.oMf[model.getFrameId(a)].translation)  # fmt: skip
    n = float(np.linalg.norm(u))
    return u / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])


class MujocoPlant:
    """A compiled :func:`mujoco_model` with the robot's joints located in it, driven and measured.

    ``qpos_index`` and ``dof_index`` are MuJoCo's qpos and dof address of each robot joint, in the
    robot's order (so ``data.qpos[plant.qpos_index] = q``); ``object_qpos`` (7) and ``object_dof``
    (6) those of the object's free joint. ``actuated`` are the robot joints with an actuator (see
    :func:`mujoco_model`'s ``actuators``), ``gains`` the servos' (kp, kv) or None.

    Driving it: :meth:`reset` at a closed (q, q̇); then per control period one of
    :meth:`servo` (position or velocity servos) or :meth:`torque` (motors), each stepping
    MuJoCo ``substeps`` times; :meth:`read` gives (q, q̇) as the plant has them. Measuring it:
    :meth:`object_pose`, :meth:`hands_gap`, :meth:`weld_gaps`, :meth:`grasp_wrenches`,
    :meth:`squeeze` and :meth:`servo_torques`."""

    def __init__(self, robot: Robot, **options: object) -> None:
        self.robot = robot
        self.options = dict(options)
        self.spec = mujoco_model(robot, **options)  # type: ignore[arg-type]
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        ids = np.array([m.joint(n).id for n in robot.joint_names], dtype=np.intp)
        self.qpos_index = np.asarray(m.jnt_qposadr[ids], dtype=np.intp)
        self.dof_index = np.asarray(m.jnt_dofadr[ids], dtype=np.intp)
        free = m.joint(OBJECT_JOINT).id
        self.object_qpos = int(m.jnt_qposadr[free]) + np.arange(7)
        self.object_dof = int(m.jnt_dofadr[free]) + np.arange(6)
        self.object_body = int(m.body(OBJECT_BODY).id)
        joint_a, place_a, _, _, a_T_obj = _loop_placements(robot)
        self._joint_a = joint_a
        self._j_T_obj = place_a * a_T_obj  # the object on hand A's joint
        self._pin = robot.model.createData()
        self.kind = str(options.get("actuators", "none"))
        self.grasp = str(options.get("grasp", "weld"))
        self.welds = str(options.get("welds", "object"))
        self.actuated = _actuated(robot, options.get("actuated"))  # type: ignore[arg-type]
        self.gains = (
            servo_gains(robot, options.get("kp"), options.get("kv"), self.actuated)
            if self.kind in ("position", "velocity")
            else None
        )
        names = [robot.joint_names[i] for i in self.actuated]

        def actuator_ids(prefix: str) -> np.ndarray:
            return np.array([m.actuator(prefix + n).id for n in names], dtype=np.intp)

        none = np.zeros(0, dtype=np.intp)
        self._pos = actuator_ids("pos_") if self.kind == "position" else none
        self._vel = actuator_ids("vel_") if self.kind in ("position", "velocity") else none
        self._motor = actuator_ids("motor_") if self.kind == "motor" else none
        self._actuated_dofs = self.dof_index[self.actuated]
        self.effort = np.array(robot.effort_limit[self.actuated], dtype=float)
        name_a, name_b = robot.loop_frames
        self._site_a = int(m.site(SITE_PREFIX + name_a).id)
        self._site_b = int(m.site(SITE_PREFIX + name_b).id)
        self._welds = [
            (int(m.site(SITE_PREFIX + n1).id), int(m.site(SITE_PREFIX + n2).id))
            for n1, n2 in self._weld_sites(name_a, name_b)
        ]
        self._eq_ids = np.array([m.equality(f"grasp_{n2}").id for _, n2 in
                                 self._weld_sites(name_a, name_b)], dtype=np.intp)  # fmt: skip
        #: the grasp axis in the object's frame: from the first hand (contact frame, else loop
        #: frame A) to the second at the grasp; the object's x axis where they coincide
        self.grasp_axis = _grasp_axis(robot)
        self._q = np.zeros(robot.nq)
        self._qd = np.zeros(robot.nq)
        self._from = np.zeros(len(self.actuated))
        self._ref = np.zeros(len(self.actuated))

    def _weld_sites(self, name_a: str, name_b: str) -> list[tuple[str, str]]:
        """The welds' (site 1, site 2) without the prefix: the object's weld first, then the
        closure's; none for a contact grasp."""
        if self.grasp == "contact":
            return []
        closure = (name_a, name_b) if self.welds == "loop" else ("object_loop_a", name_b)
        return [("object", OBJECT_FRAMES[0]), closure]

    def set_state(self, q: object, qd: object) -> None:
        """MuJoCo's state from the robot's closed (q, q̇): the arms', and the object's pose and
        twist as hand A carries it (pinocchio's kinematics; the free joint's linear velocity in
        the world, its angular velocity in the body's axes, as MuJoCo stores them)."""
        nq = self.robot.nq
        qv, vv = check_vector(q, (nq,), "q"), check_vector(qd, (nq,), "qd")
        model, data = self.robot.model, self._pin
        pin.forwardKinematics(model, data, qv, vv)
        o_T_obj = data.oMi[self._joint_a] * self._j_T_obj
        twist = self._j_T_obj.actInv(data.v[self._joint_a])  # in the object's axes
        d = self.data
        d.qpos[self.qpos_index] = qv
        d.qvel[self.dof_index] = vv
        d.qpos[self.object_qpos[:3]] = o_T_obj.translation
        d.qpos[self.object_qpos[3:]] = _quat(o_T_obj.rotation)
        d.qvel[self.object_dof[:3]] = o_T_obj.rotation @ twist.linear
        d.qvel[self.object_dof[3:]] = twist.angular
        d.qfrc_applied[:] = 0.0

    def reset(self, q: object, qd: object) -> None:
        """Start at the closed (q, q̇) (:meth:`set_state`), time 0, the servos holding q (their
        references q and q̇, a motor's torque 0), and ``mj_forward`` (so that every measure
        holds at once)."""
        mujoco.mj_resetData(self.model, self.data)
        self.set_state(q, qd)
        self.data.ctrl[:] = 0.0
        if len(self._pos):
            self.data.ctrl[self._pos] = self.data.qpos[self.qpos_index[self.actuated]]
        if len(self._vel):
            self.data.ctrl[self._vel] = self.data.qvel[self._actuated_dofs]
        mujoco.mj_forward(self.model, self.data)

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, q̇) of the robot's joints as the plant has them (robot order; buffers of the plant,
        overwritten by the next read: copy to keep)."""
        np.take(self.data.qpos, self.qpos_index, out=self._q)
        np.take(self.data.qvel, self.dof_index, out=self._qd)
        return self._q, self._qd

    def servo(self, q_ref: np.ndarray, qd_ref: np.ndarray, substeps: int) -> None:
        """One control period of the servos, ``substeps`` MuJoCo steps: the position servos'
        reference moves linearly from where it was to ``q_ref`` (robot order, every joint; the
        actuated ones' are used) over the period and the velocity servos' is ``qd_ref``, as a
        joint drive interpolates its set-points."""
        if self.kind not in ("position", "velocity"):
            raise ValueError(f"actuators: servo() needs position or velocity servos, the plant has "
                             f"{self.kind!r}")  # fmt: skip
        d = self.data
        np.take(qd_ref, self.actuated, out=self._ref)
        d.ctrl[self._vel] = self._ref
        if self.kind == "velocity":
            for _ in range(substeps):
                mujoco.mj_step(self.model, d)
            mujoco.mj_forward(self.model, d)  # (the measures of the state read(): see torque)
            return
        np.copyto(self._from, d.ctrl[self._pos])
        np.take(q_ref, self.actuated, out=self._ref)
        for k in range(1, substeps + 1):
            d.ctrl[self._pos] = self._from + (k / substeps) * (self._ref - self._from)
            mujoco.mj_step(self.model, d)
        mujoco.mj_forward(self.model, d)

    def torque(self, tau: np.ndarray, substeps: int) -> None:
        """One control period of the motors: the actuated joints' torques ``tau`` (N·m, in the
        order of :attr:`actuated`; MuJoCo clamps each to its effort limit) held over
        ``substeps`` MuJoCo steps."""
        if self.kind != "motor":
            raise ValueError(f"actuators: torque() needs motors, the plant has {self.kind!r}")
        self.data.ctrl[self._motor] = tau
        for _ in range(substeps):
            mujoco.mj_step(self.model, self.data)
        # mj_step leaves the positions' derived quantities (xpos, the sites, efc_*) at the state
        # it integrated from: one forward pass makes every measure that of the state read() gives
        mujoco.mj_forward(self.model, self.data)

    def failure(self) -> str | None:
        """Why the simulation is not to be trusted since :meth:`reset`, or None: MuJoCo found a
        non-finite or huge acceleration, position or velocity (and reset its state)."""
        for kind in FATAL:
            stat = self.data.warning[int(kind)]
            if stat.number > 0:
                text = WARNINGS[-1] if WARNINGS else kind.name
                return f"MuJoCo's simulation is unstable ({text.strip()})"
        return None

    def servo_torques(self) -> tuple[np.ndarray, np.ndarray]:
        """(asked, applied) N·m at the actuated joints: the servos' or motors' torque before the
        effort limit's clamp and the joint torque MuJoCo applied (after it), at the last step."""
        d = self.data
        m = self.model
        asked = np.zeros(len(self.actuated))
        rows = np.concatenate((self._pos, self._vel, self._motor))
        if len(rows):
            # each actuator drives one joint with gear 1: its force goes to that joint's dof
            dofs = m.jnt_dofadr[m.actuator_trnid[rows, 0]]
            where = {int(v): k for k, v in enumerate(self._actuated_dofs)}
            np.add.at(asked, [where[int(v)] for v in dofs], d.actuator_force[rows])
        return asked, np.array(d.qfrc_actuator[self._actuated_dofs])

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The object body's world position (its centre, the object frame ``object_a``'s origin at
        the grasp) and rotation matrix, as MuJoCo has them."""
        d = self.data
        return np.array(d.xpos[self.object_body]), np.array(d.xmat[self.object_body]).reshape(3, 3)

    def _site_gap(self, s1: int, s2: int) -> tuple[float, float]:
        d = self.data
        dp = float(np.linalg.norm(d.site_xpos[s1] - d.site_xpos[s2]))
        R = d.site_xmat[s1].reshape(3, 3).T @ d.site_xmat[s2].reshape(3, 3)
        angle = float(np.arccos(np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)))
        return dp, angle

    def hands_gap(self) -> tuple[float, float]:
        """(m, rad): how far loop frame B's site is from loop frame A's, in position and angle:
        the closure of 000 eq. (1) as MuJoCo's hands have it (0 for a closed chain)."""
        return self._site_gap(self._site_a, self._site_b)

    def weld_gaps(self) -> np.ndarray:
        """(n welds × 2): each weld's violation (m, rad) between its two sites; none for a contact
        grasp."""
        return np.array([self._site_gap(a, b) for a, b in self._welds]).reshape(-1, 2)

    def grasp_wrenches(self) -> np.ndarray:
        """(n welds × 6): per weld, the wrench it applies to its first site's body: the force (N,
        world axes) from its translation rows of ``efc_force`` (MuJoCo's weld: rows J = J₁ − J₂ of
        the two sites' points, so body 1 receives +f); for a weld on the object, the torque (N·m,
        world axes, about the object's centre) from the object's free-joint rows of
        Jᵀ f (else 0)."""
        d, m = self.data, self.model
        out = np.zeros((len(self._welds), 6))
        if not len(self._welds):
            return out
        eq = d.efc_type == int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        J = d.efc_J.reshape(d.nefc, m.nv) if d.nefc else np.zeros((0, m.nv))
        R = d.xmat[self.object_body].reshape(3, 3)
        for k, eq_id in enumerate(self._eq_ids.tolist()):
            rows = np.flatnonzero(eq & (d.efc_id == eq_id))
            f = d.efc_force[rows]
            out[k, :3] = f[:3]
            if m.site_bodyid[self._welds[k][0]] == self.object_body:
                g = J[rows][:, self.object_dof].T @ f  # [force world; torque body] on the object
                out[k, :3] = g[:3]
                out[k, 3:] = R @ g[3:]
        return out

    def squeeze(self) -> tuple[float, np.ndarray]:
        """The internal force squeezing the object (002's internal-force view: the hands' forces
        less the part that carries the object): (N along the grasp axis, positive when the
        hands press on the object; the internal force, N, world axes).

        Welds on the object (``welds = "object"``): f_A, f_B the forces the hands apply to it,
        f_int = (f_A − f_B)/2 (the two hands' common load ½ (f_A + f_B) taken out), and u the unit
        axis from loop frame A to B in the object's frame at the grasp; squeeze = f_int · u.
        ``welds = "loop"``: the object hangs from hand A, which the weld between the hands joins
        to hand B: f, that weld's force on hand A, is what hand B applies (through A) to the
        object, and the object's weld the hands' total F, so f_B = f, f_A = F − f and
        f_int = F/2 − f.
        A contact grasp: :func:`qpctrl.plants.contact.contact_report`."""
        return self.internal()[:2]

    def internal(self) -> tuple[float, np.ndarray, np.ndarray | None]:
        """:meth:`squeeze` and :meth:`internal_moment` from one read of the welds' wrenches:
        (squeeze N, internal force N, internal moment N·m or None)."""
        if self.grasp == "contact" or not self._welds:
            raise ValueError("grasp: a contact grasp's squeeze is contact_report's normal force")
        w = self.grasp_wrenches()
        u = self.data.xmat[self.object_body].reshape(3, 3) @ self.grasp_axis
        on_object = self.welds == "object"
        f_int = 0.5 * (w[0, :3] - w[1, :3]) if on_object else 0.5 * w[0, :3] - w[1, :3]
        moment = np.asarray(0.5 * (w[0, 3:] - w[1, 3:])) if on_object else None
        return float(f_int @ u), f_int, moment

    def internal_moment(self) -> np.ndarray | None:
        """The internal moment on the object (N·m, world axes, about its centre) with welds on
        the object (``welds = "object"``): (τ_A − τ_B)/2 of the two welds' torques on it, as
        :meth:`squeeze` takes the forces; None for the other grasps (the hand-to-hand weld's
        torque rows are not read)."""
        if self.grasp == "contact" or self.welds != "object":
            return None
        return self.internal()[2]

    def accelerations(self, q: object, qd: object, tau: object) -> np.ndarray:
        """q̈ of the robot's joints (robot order) from MuJoCo's ``mj_forward`` at (q, q̇) with the
        joint torques ``tau`` (nq, every joint, 0 on passive ones) applied as ``qfrc_applied``."""
        self.set_state(q, qd)
        self.data.qfrc_applied[self.dof_index] = check_vector(tau, (self.robot.nq,), "tau")
        mujoco.mj_forward(self.model, self.data)
        return np.array(self.data.qacc[self.dof_index])
