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
* **the grasp** — two MuJoCo weld equality constraints between sites. ``welds="loop"`` (the
  default): loop frame A's site to loop frame B's (the closure of eq. (1)/(7) of 000, ⁰T_A = ⁰T_B,
  hand to hand) and the object's centre to the site ``object_a`` on hand A (the object carried
  by hand A, as ClosedLoopDynamics carries it). ``welds="object"``: the object's centre to
  ``object_a`` and the object's copy of loop frame A (the constant placement ᴬT_object⁻¹) to loop
  frame B's site, so that the object itself holds the closure. Both are the same rigid chain; the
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
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from qpctrl.checks import check_vector, shorten
from qpctrl.dynamics.closed_loop import OBJECT_BOX, OBJECT_MASS, box_inertia
from qpctrl.models import Robot
from qpctrl.models.robot import OBJECT_FRAMES

#: the welds' (time constant s, damping ratio): stiff and critically damped (MuJoCo's default is
#: (0.02, 1)); the time constant should stay ≥ 2 timesteps for a stable simulation
SOLREF = (0.005, 1.0)
#: the welds' impedance (d0, d_width, width, midpoint, power): d = 0.9999, MuJoCo's largest, at
#: every violation (MuJoCo's default is (0.9, 0.95, 0.001, 0.5, 2))
SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
#: the simulation timestep (s) written into the model
TIMESTEP = 0.001
#: names of what the plant adds to the URDF's bodies
OBJECT_BODY = "object"
OBJECT_JOINT = "object_free"
SITE_PREFIX = "qpctrl_"
#: where the two welds go (see the module's docstring)
WELDS = ("loop", "object")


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
    welds: str = "loop",
) -> mujoco.MjSpec:
    """The MuJoCo model (an ``MjSpec``) of ``robot`` holding a box of ``object_mass`` kg and edge
    lengths ``object_box`` (m) with two welds, ``welds`` = "loop" or "object" (see the module's
    docstring); gravity the robot's
    (``robot.model.gravity``). The object body starts at its pose at ``robot.q_grasp``.

    Sites ``qpctrl_<frame>`` mark the loop frames and ``object_a`` on the arms; the object carries
    ``qpctrl_object`` (its centre) and ``qpctrl_object_loop_a`` (where loop frame A sits on it)."""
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
    joint_a, place_a, joint_b, place_b, a_T_obj = _loop_placements(robot)

    spec = mujoco.MjSpec.from_string(_urdf_for_mujoco(robot))
    spec.modelname = robot.name
    spec.option.timestep = float(timestep)
    spec.option.gravity = np.array(robot.model.gravity.linear, dtype=float)
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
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
    body.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=box / 2.0,
        contype=0,
        conaffinity=0,
        mass=0.0,
        rgba=[0.85, 0.55, 0.2, 0.6],
    )
    site(body, "object", pin.SE3.Identity())
    site(body, "object_loop_a", a_T_obj.inverse())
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
    return spec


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


class MujocoPlant:
    """A compiled :func:`mujoco_model` with the robot's joints located in it.

    ``qpos_index`` and ``dof_index`` are MuJoCo's qpos and dof address of each robot joint, in the
    robot's order (so ``data.qpos[plant.qpos_index] = q``); ``object_qpos`` (7) and ``object_dof``
    (6) those of the object's free joint."""

    def __init__(self, robot: Robot, **options: object) -> None:
        self.robot = robot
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
        joint_a, place_a, _, _, a_T_obj = _loop_placements(robot)
        self._joint_a = joint_a
        self._j_T_obj = place_a * a_T_obj  # the object on hand A's joint
        self._pin = robot.model.createData()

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

    def accelerations(self, q: object, qd: object, tau: object) -> np.ndarray:
        """q̈ of the robot's joints (robot order) from MuJoCo's ``mj_forward`` at (q, q̇) with the
        joint torques ``tau`` (nq, every joint, 0 on passive ones) applied as ``qfrc_applied``."""
        self.set_state(q, qd)
        self.data.qfrc_applied[self.dof_index] = check_vector(tau, (self.robot.nq,), "tau")
        mujoco.mj_forward(self.model, self.data)
        return np.array(self.data.qacc[self.dof_index])
