"""URDF export of any :class:`~qpctrl.models.robot.Robot`, with primitive geometry.

:func:`to_urdf` walks ``robot.model`` (a ``pinocchio.Model``) and writes one URDF whose forward
kinematics is the model's, to round-off (placements are printed with ``repr(float)``, so they parse
back to the same doubles). The mapping is:

* **root link** — named after the first ``OP_FRAME`` (or ``BODY`` frame, for a model that was itself
  loaded from a URDF) on the universe whose placement is the identity, e.g. ``torso``; ``base_link``
  if there is none. It stands for pinocchio's universe (joint 0).
* **pinocchio joint → URDF joint** of the same name: ``revolute`` for RX/RY/RZ and
  RevoluteUnaligned (``continuous`` when it has no position limit: a continuous joint carried by
  its angle, see :mod:`qpctrl.models.joints`), ``prismatic`` for PX/PY/PZ and PrismaticUnaligned, with ``<axis>`` the joint
  axis, ``<origin>`` the joint placement ``model.jointPlacements[j]`` (xyz, and rpy from
  ``pinocchio.rpy.matrixToRpy``), ``<limit>`` from ``lowerPositionLimit``/``upperPositionLimit``/
  ``velocityLimit``/``effortLimit`` and ``<dynamics>`` from ``damping``/``friction`` when non-zero.
  Its parent link is the link of the parent joint; its child link is named after the joint's body
  (its ``BODY`` frame with identity placement), or ``<joint>_link`` if it has none. Any other joint
  type (free-flyer, spherical, planar, pinocchio's unbounded revolute in its (cos, sin) form, ...) raises a ``ValueError`` naming the joint.
* **inertia** — the child link's ``<inertial>`` is ``model.inertias[j]`` (mass, centre of mass,
  inertia about the centre of mass, all in the joint frame, which is the link frame). A massless
  body gets a tiny mass (1e-9 kg) and inertia (1e-12 kg·m²) so that loaders accept it; the URDF
  says so in a comment.
* **frame → fixed joint** — every other frame except ``universe`` and the ``JOINT`` frames
  (``OP_FRAME``, ``SENSOR``, extra ``BODY`` frames) becomes a link named like the frame, attached by a
  ``fixed`` joint ``<frame>_joint`` to the link of its parent joint, with origin ``frame.placement``
  (pinocchio stores it relative to the parent joint even when the frame's parent is another frame,
  so chains of frames come out right). These links are massless and have no ``<inertial>``. A
  ``FIXED_JOINT`` frame (what pinocchio makes of a URDF fixed joint) keeps its name as the fixed
  joint's name, and the ``BODY`` frame below it names the child link, so a re-export of a loaded URDF
  keeps its names.
* **geometry** — per link, a ``<visual>`` and a ``<collision>`` cylinder of radius ``radius`` from
  the link origin to the origin of each child joint and each attached frame (placed at the midpoint,
  its z axis along the segment; zero-length segments are skipped), and a visual sphere at the joint
  origin. No segment is drawn to the loop's cut frame ``robot.loop[0]`` (the ``grasp`` frame sits
  on one arm at the other arm's contact, and a bar to it would cross the held object).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:
    from .robot import Robot

TINY_MASS = 1e-9
"""Mass (kg) written for a massless body."""
TINY_INERTIA = 1e-12
"""Principal moments (kg·m²) written for a body without rotational inertia."""

_AXES: dict[str, tuple[str, tuple[float, float, float]]] = {
    "JointModelRX": ("revolute", (1.0, 0.0, 0.0)),
    "JointModelRY": ("revolute", (0.0, 1.0, 0.0)),
    "JointModelRZ": ("revolute", (0.0, 0.0, 1.0)),
    "JointModelPX": ("prismatic", (1.0, 0.0, 0.0)),
    "JointModelPY": ("prismatic", (0.0, 1.0, 0.0)),
    "JointModelPZ": ("prismatic", (0.0, 0.0, 1.0)),
}
_UNALIGNED = {
    "JointModelRevoluteUnaligned": "revolute",
    "JointModelPrismaticUnaligned": "prismatic",
}
_LINK_RGBA = "0.62 0.64 0.68 1.0"
_JOINT_RGBA = "0.95 0.55 0.15 1.0"


@dataclass(frozen=True)
class _FixedLink:
    """A fixed URDF joint and its child link, made from one or two pinocchio frames."""

    joint: str
    link: str
    parent_joint: int
    placement: Any  # pin.SE3
    source: str  # the frame it comes from, for comments and the geometry


#: the limits (rad) a continuous joint is written with as ``continuous_as="revolute"``: a range no
#: run reaches (a 3.6 rad/s joint turns for 28 s to get there)
WIDE_LIMIT = 100.0


def to_urdf(
    robot: Robot,
    path: str | Path | None = None,
    *,
    radius: float = 0.012,
    continuous_as: str = "continuous",
) -> str:
    """URDF text of ``robot.model`` with primitive geometry; also written to ``path`` if given.

    Args:
        robot: any robot whose joints are one-DOF revolute or prismatic joints (see the module
            docstring for the mapping of joints, frames, inertias and geometry).
        path: file to write the URDF to (UTF-8); its directory must exist.
        radius: radius (m) of the cylinders drawn along the links; spheres at the joints are 1.5
            times larger. The default suits the NAO's arms.
        continuous_as: how a continuous joint (a revolute joint with no position limit,
            :mod:`qpctrl.models.joints`) is written: ``"continuous"`` (a URDF continuous joint,
            which pinocchio loads as its unbounded revolute joint and ``from_urdf`` carries by its
            angle again), or ``"revolute"`` with limits ±:data:`WIDE_LIMIT` rad, for a peer that
            carries every joint by one coordinate (PlaCo's ``set_joint``, Pink's indices).

    Returns:
        The URDF document as a string.

    Raises:
        ValueError: a joint that URDF cannot express as a revolute or prismatic joint (the message
            names it), a non-finite limit, a non-positive radius, or two links or joints that would
            get the same name.
    """
    if not (math.isfinite(radius) and radius > 0.0):
        raise ValueError(f"radius: expected a finite number > 0, got {radius!r}")
    if continuous_as not in ("continuous", "revolute"):
        raise ValueError(
            f"continuous_as: expected 'continuous' or 'revolute', got {continuous_as!r}"
        )
    model = robot.model
    joint_names = [str(n) for n in model.names]
    kinds = {j: _joint_kind(model, j) for j in range(1, model.njoints)}

    consumed: set[int] = set()
    root_name = "base_link"
    for fid, frame in enumerate(model.frames):
        if (
            fid > 0
            and frame.parentJoint == 0
            and frame.type in (pin.FrameType.OP_FRAME, pin.FrameType.BODY)
            and _is_identity(frame.placement)
        ):
            root_name = str(frame.name)
            consumed.add(fid)
            break
    link_of: dict[int, str] = {0: root_name}
    for j in range(1, model.njoints):
        link_of[j] = f"{joint_names[j]}_link"
        for fid, frame in enumerate(model.frames):
            if (
                fid not in consumed
                and frame.type == pin.FrameType.BODY
                and frame.parentJoint == j
                and _is_identity(frame.placement)
            ):
                link_of[j] = str(frame.name)
                consumed.add(fid)
                break

    fixed = _fixed_links(model, consumed)
    _check_unique("link", [*link_of.values(), *(f.link for f in fixed)])
    _check_unique("joint", [*joint_names[1:], *(f.joint for f in fixed)])

    cut_frame = robot.loop[0] if robot.loop is not None else None
    children: dict[int, list[np.ndarray]] = {j: [] for j in range(model.njoints)}
    for j in range(1, model.njoints):
        children[int(model.parents[j])].append(np.array(model.jointPlacements[j].translation))
    for f in fixed:
        if f.source != cut_frame:
            children[f.parent_joint].append(np.array(f.placement.translation))

    root = ET.Element("robot", name=robot.name or str(model.name) or "robot")
    root.append(
        ET.Comment(
            " generated by qpctrl.models.urdf.to_urdf from the pinocchio model: one revolute or"
            " prismatic joint per pinocchio joint, one fixed joint per frame; geometry is primitive "
        )
    )
    for material, rgba in (("qpctrl_link", _LINK_RGBA), ("qpctrl_joint", _JOINT_RGBA)):
        ET.SubElement(ET.SubElement(root, "material", name=material), "color", rgba=rgba)

    for j in range(model.njoints):
        link = ET.SubElement(root, "link", name=link_of[j])
        if j > 0 or model.inertias[0].mass > 0.0:
            _add_inertial(link, model.inertias[j])
        if j > 0:
            _add_sphere(link, 1.5 * radius)
        for p in children[j]:
            _add_segment(link, p, radius)
    for f in fixed:
        link = ET.SubElement(root, "link", name=f.link)
        link.append(ET.Comment(f" frame {f.source!r}: massless, no inertial "))

    for j in range(1, model.njoints):
        kind, axis = kinds[j]
        joint = ET.SubElement(root, "joint", name=joint_names[j], type=kind)
        _add_origin(joint, model.jointPlacements[j])
        ET.SubElement(joint, "parent", link=link_of[int(model.parents[j])])
        ET.SubElement(joint, "child", link=link_of[j])
        ET.SubElement(joint, "axis", xyz=_vec(axis))
        iq, iv = model.joints[j].idx_q, model.joints[j].idx_v
        limits = {
            "lower": float(model.lowerPositionLimit[iq]),
            "upper": float(model.upperPositionLimit[iq]),
            "effort": float(model.effortLimit[iv]),
            "velocity": float(model.velocityLimit[iv]),
        }
        if kind == "revolute" and limits["lower"] == -math.inf and limits["upper"] == math.inf:
            if continuous_as == "continuous":  # a URDF continuous joint has no position limit
                joint.set("type", "continuous")
                del limits["lower"], limits["upper"]
            else:
                limits["lower"], limits["upper"] = -WIDE_LIMIT, WIDE_LIMIT
        for key, value in limits.items():
            if not math.isfinite(value):
                raise ValueError(
                    f"joint {joint_names[j]!r}: {key} limit is {value!r}; URDF needs finite limits"
                )
        ET.SubElement(joint, "limit", {k: _num(v) for k, v in limits.items()})
        damping, friction = float(model.damping[iv]), float(model.friction[iv])
        if damping != 0.0 or friction != 0.0:
            ET.SubElement(joint, "dynamics", damping=_num(damping), friction=_num(friction))
    for f in fixed:
        joint = ET.SubElement(root, "joint", name=f.joint, type="fixed")
        _add_origin(joint, f.placement)
        ET.SubElement(joint, "parent", link=link_of[f.parent_joint])
        ET.SubElement(joint, "child", link=f.link)

    ET.indent(root, space="  ")
    text = '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
    if path is not None:
        Path(path).write_text(text, encoding="utf-8")
    return text


def _joint_kind(model: Any, j: int) -> tuple[str, tuple[float, float, float]]:
    """URDF joint type and axis of pinocchio joint ``j``, or ValueError naming it."""
    joint = model.joints[j]
    short = str(joint.shortname())
    if short in _AXES:
        return _AXES[short]
    if short in _UNALIGNED:
        axis = np.asarray(joint.extract().axis, dtype=float)
        if abs(float(np.linalg.norm(axis)) - 1.0) > 1e-12:
            raise ValueError(
                f"joint {str(model.names[j])!r} (index {j}) is a {short} with a non-unit axis "
                f"{axis.tolist()}; URDF axes are unit vectors"
            )
        return _UNALIGNED[short], (float(axis[0]), float(axis[1]), float(axis[2]))
    supported = ", ".join([*(s.removeprefix("JointModel") for s in _AXES), *_UNALIGNED])
    raise ValueError(
        f"joint {str(model.names[j])!r} (index {j}) is a {short} (nq={joint.nq}, nv={joint.nv}); "
        f"URDF export supports only one-DOF joints: {supported}"
    )


def _fixed_links(model: Any, consumed: set[int]) -> list[_FixedLink]:
    """The fixed URDF joints and links of the frames that are neither joints nor joint bodies."""
    out: list[_FixedLink] = []
    taken = set(consumed)
    for fid, frame in enumerate(model.frames):
        if fid == 0 or fid in taken or frame.type == pin.FrameType.JOINT:
            continue
        taken.add(fid)
        name = str(frame.name)
        if frame.type == pin.FrameType.FIXED_JOINT:
            body = next(
                (
                    bid
                    for bid, b in enumerate(model.frames)
                    if bid not in taken
                    and b.type == pin.FrameType.BODY
                    and b.parentFrame == fid
                    and b.parentJoint == frame.parentJoint
                    and _same(b.placement, frame.placement)
                ),
                None,
            )
            if body is not None:
                taken.add(body)
                link = str(model.frames[body].name)
            else:
                link = f"{name}_link"
            out.append(_FixedLink(name, link, int(frame.parentJoint), frame.placement, link))
        else:
            out.append(
                _FixedLink(f"{name}_joint", name, int(frame.parentJoint), frame.placement, name)
            )
    return out


def _check_unique(kind: str, names: list[str]) -> None:
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ValueError(f"URDF export: two {kind}s would be named {name!r}; rename a frame")
        seen.add(name)


def _is_identity(placement: Any) -> bool:
    return bool(np.array_equal(np.asarray(placement.homogeneous), np.eye(4)))


def _same(a: Any, b: Any) -> bool:
    return bool(np.array_equal(np.asarray(a.homogeneous), np.asarray(b.homogeneous)))


def _num(x: float) -> str:
    """Shortest text that parses back to the same double (``-0.0`` printed as ``0.0``)."""
    return repr(float(x) + 0.0)


def _vec(v: Any) -> str:
    return " ".join(_num(float(x)) for x in v)


def _add_origin(parent: ET.Element, placement: Any) -> None:
    rpy = pin.rpy.matrixToRpy(np.asarray(placement.rotation))
    ET.SubElement(parent, "origin", xyz=_vec(placement.translation), rpy=_vec(rpy))


def _add_inertial(link: ET.Element, inertia: Any) -> None:
    mass = float(inertia.mass)
    tensor = np.array(inertia.inertia, dtype=float)
    inertial = ET.SubElement(link, "inertial")
    if mass <= 0.0:
        inertial.append(
            ET.Comment(f" massless body: tiny mass {TINY_MASS!r} so loaders accept it ")
        )
        mass = TINY_MASS
    if not np.any(tensor):
        inertial.append(
            ET.Comment(
                f" no rotational inertia: tiny diagonal {TINY_INERTIA!r} so loaders accept it "
            )
        )
        tensor = TINY_INERTIA * np.eye(3)
    ET.SubElement(inertial, "origin", xyz=_vec(inertia.lever), rpy="0.0 0.0 0.0")
    ET.SubElement(inertial, "mass", value=_num(mass))
    ET.SubElement(
        inertial,
        "inertia",
        ixx=_num(tensor[0, 0]),
        ixy=_num(tensor[0, 1]),
        ixz=_num(tensor[0, 2]),
        iyy=_num(tensor[1, 1]),
        iyz=_num(tensor[1, 2]),
        izz=_num(tensor[2, 2]),
    )


def _add_sphere(link: ET.Element, radius: float) -> None:
    visual = ET.SubElement(link, "visual", name=_geometry_name(link, "visual"))
    ET.SubElement(visual, "origin", xyz="0.0 0.0 0.0", rpy="0.0 0.0 0.0")
    ET.SubElement(ET.SubElement(visual, "geometry"), "sphere", radius=_num(radius))
    ET.SubElement(visual, "material", name="qpctrl_joint")


def _geometry_name(link: ET.Element, tag: str) -> str:
    """A unique name for the next ``tag`` element of ``link`` (viewers key their meshes by it)."""
    return f"{link.get('name')}_{tag}_{len(link.findall(tag))}"


def _add_segment(link: ET.Element, end: np.ndarray, radius: float) -> None:
    """A visual and a collision cylinder from the link origin to ``end`` (skipped if too short)."""
    length = float(np.linalg.norm(end))
    if length < 1e-9:
        return
    z = end / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    rotation = np.column_stack((x, np.cross(z, x), z))
    rpy = pin.rpy.matrixToRpy(rotation)
    for tag in ("visual", "collision"):
        element = ET.SubElement(link, tag, name=_geometry_name(link, tag))
        ET.SubElement(element, "origin", xyz=_vec(end / 2.0), rpy=_vec(rpy))
        ET.SubElement(
            ET.SubElement(element, "geometry"), "cylinder", radius=_num(radius), length=_num(length)
        )
        if tag == "visual":
            ET.SubElement(element, "material", name="qpctrl_link")
