"""Any robot from a URDF (or a ``pinocchio.Model``): :func:`from_urdf`.

The joints that matter are kept (``joints=``, or all but ``lock=``) and the others locked at given
values by pinocchio's ``buildReducedModel``; the grasp is taken at ``q_grasp`` (a vector, or joint
values by name), where a frame ``grasp`` is added on loop frame A's body, coinciding with B (eq. 1 of
000); the held object's frame is placed at the loop frames' midpoint unless told otherwise. Every
mistake is a :class:`~qpctrl.errors.ModelError` (or KeyError for a name) naming the argument, the
value and what was expected: a file that is missing or does not parse (the parser's message and
line), a frame or joint that is not in the model (the closest names), a locked value outside its
joint's limits, a loop that is open at the grasp posture.

URDF paths may be ``package://PACKAGE/path``: PACKAGE is looked for in the folders of
``ROS_PACKAGE_PATH``, in ``share/`` of each ``AMENT_PREFIX_PATH`` entry, and in the robots folder of
the ``example-robot-data`` wheel when it is installed (``package://talos_data/robots/talos_reduced.urdf``,
and its meshes' ``package://example-robot-data/robots/...``).
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from qpctrl.checks import suggestion
from qpctrl.errors import ModelError

from .joints import angles_for_continuous, check_supported
from .robot import Robot, add_grasp_frame

PACKAGE_PREFIX = "package://"


def package_roots() -> list[Path]:
    """Folders searched for ``package://`` paths, in order (see the module docstring)."""
    roots = [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    roots += [
        Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p
    ]
    try:
        from importlib.metadata import PackageNotFoundError, distribution

        try:
            share = Path(str(distribution("example-robot-data").locate_file("cmeel.prefix/share")))
            # its robots' packages (talos_data, ...), and itself: its meshes are named
            # package://example-robot-data/robots/...
            roots += [share / "example-robot-data" / "robots", share]
        except PackageNotFoundError:
            pass
    except ImportError:  # pragma: no cover
        pass
    return [r for r in roots if r.is_dir()]


def resolve_path(path: str | Path, field: str = "urdf", relative_to: Path | None = None) -> Path:
    """A URDF path as a file that exists: ``package://`` resolved, a relative path taken from
    ``relative_to`` (a folder) when given. ModelError names ``field`` otherwise."""
    text = str(path)
    if text.startswith(PACKAGE_PREFIX):
        package, _, rest = text[len(PACKAGE_PREFIX) :].partition("/")
        roots = package_roots()
        for root in roots:
            if (root / package).is_dir():
                found = root / package / rest
                if not found.is_file():
                    raise ModelError(f"{field}: {text!r}: no file {str(found)!r}")
                return found
        searched = ", ".join(str(r) for r in roots) or "none"
        raise ModelError(
            f"{field}: {text!r}: package {package!r} not found (searched: {searched}; set "
            "ROS_PACKAGE_PATH, or install example-robot-data for its robots)"
        )
    p = Path(text).expanduser()
    if not p.is_absolute() and relative_to is not None:
        p = relative_to / p
    if not p.is_file():
        where = f" (relative to {str(relative_to)!r})" if relative_to is not None else ""
        raise ModelError(f"{field}: no URDF file at {str(p)!r}{where}")
    return p


def parse_urdf(path: str | Path, field: str = "urdf") -> pin.Model:
    """The pinocchio model of a URDF file; ModelError with the parser's message (and the line of an
    XML error) when it does not parse."""
    p = resolve_path(path, field)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ModelError(
            f"{field}: {str(p)!r} is not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:  # its message ends with the line and column
        raise ModelError(f"{field}: {str(p)!r} is not valid XML: {exc}") from None
    if root.tag != "robot":
        raise ModelError(
            f"{field}: {str(p)!r} is not a URDF: its root element is <{root.tag}>, expected <robot>"
        )
    try:
        return pin.buildModelFromXML(text)
    except Exception as exc:  # pinocchio's (urdfdom's) own words
        raise ModelError(
            f"{field}: pinocchio cannot build a model from {str(p)!r}: {exc}"
        ) from None


def from_urdf(
    source: str | Path | pin.Model,
    loop: Sequence[str] | None = None,
    *,
    contacts: Sequence[str] | None = None,
    joints: Sequence[str] | None = None,
    lock: Mapping[str, float] | None = None,
    q_grasp: Sequence[float] | np.ndarray | Mapping[str, float] | None = None,
    object: pin.SE3 | None = None,
    object_offset: pin.SE3 | Sequence[float] | None = None,
    passive: Sequence[str] = (),
    name: str | None = None,
) -> Robot:
    """A :class:`Robot` from a URDF file (or a ``pinocchio.Model``).

    Args:
        source: a URDF path (``package://`` allowed) or a pinocchio model. Its kept joints must be
            revolute, prismatic or continuous; a continuous joint is carried by its angle, with no
            position limit (:mod:`qpctrl.models.joints`).
        loop: the two frames (A, B) the hands hold the object with. With ``q_grasp`` the grasp is
            taken there (a frame ``grasp`` on A's body at B; the loop becomes (``grasp``, B));
            without it A and B themselves must coincide at the default posture (all joints 0),
            else ModelError gives both distances and the fix.
        contacts: instead of ``loop``: an open robot whose ``grasp(q)`` takes the grasp between them.
        joints: the joints kept movable; every other joint is locked (at its ``lock`` value, or 0,
            or the middle of its range where 0 is outside it).
        lock: joint values (rad or m) of locked joints; without ``joints`` these are the only locked
            ones. Each value must be inside its joint's limits.
        q_grasp: the grasp configuration of the kept joints: a vector, or values by joint name (the
            joints not named at 0, or at the middle of their range where 0 is outside it).
        object: the held object's frame in the world at ``q_grasp`` (default: the loop frames'
            midpoint with the base's axes).
        object_offset: instead of ``object``: its placement relative to that midpoint frame (an SE3,
            or a translation in base axes, m).
        passive: unactuated joints.
        name: the robot's name (default: the URDF's).
    """
    if isinstance(source, pin.Model):
        model = pin.Model(source)
        where = "model"
    else:
        model = parse_urdf(source)
        where = str(source)
    model = angles_for_continuous(model)  # a continuous joint by its angle (models.joints)
    full = model
    model = _reduced(model, joints, lock)
    robot_name = name or str(model.name) or Path(where).stem
    field = "joints" if joints is not None else "lock" if lock else "urdf"
    check_supported(model, field, robot_name)
    pair = _pair(loop, "loop") if loop is not None else None
    contact_pair = _pair(contacts, "contacts") if contacts is not None else None
    if pair is not None and contact_pair is not None:
        raise ModelError(
            "contacts: give loop= (a closed robot) or contacts= (an open one), not both"
        )
    offset = _offset(object_offset)
    probe = Robot(name=robot_name, model=model, passive=tuple(passive))  # names, one-DOF check
    for frame in pair or contact_pair or ():
        _moved(full, model, frame, probe.frame_id(frame, "loop" if pair else "contacts"),
               "loop" if pair else "contacts")  # fmt: skip
    q = default_posture(model)
    if q_grasp is not None:
        if isinstance(q_grasp, Mapping):
            q = probe.configuration(q_grasp, q, "q_grasp")
        else:
            q = probe.check_configuration(q_grasp, "q_grasp")
        probe.check_limits(q, "q_grasp")
    if object is not None:
        if object_offset is not None:
            raise ModelError("object: give object= (world placement) or object_offset=, not both")
        if not isinstance(object, pin.SE3):
            raise ModelError(f"object: expected a pinocchio.SE3, got {type(object).__name__}")
        mid = _midpoint(model, pair or contact_pair, q, probe)
        offset = mid.actInv(object)
    if pair is None:
        return Robot(
            name=robot_name, model=model, contacts=contact_pair, passive=tuple(passive),
            q_grasp=q, object_offset=offset,
        )  # fmt: skip
    if q_grasp is None:  # the loop frames themselves must coincide: Robot checks it
        return Robot(
            name=robot_name, model=model, loop=pair, contacts=pair, passive=tuple(passive),
            q_grasp=q, object_offset=offset,
        )  # fmt: skip
    open_robot = Robot(
        name=robot_name, model=model, contacts=pair, passive=tuple(passive), q_grasp=q,
        object_offset=offset,
    )  # fmt: skip
    return add_grasp_frame(open_robot, pair[0], pair[1], q)


def default_posture(model: pin.Model) -> np.ndarray:
    """The posture of a joint nobody gave a value: 0, or the middle of its range where 0 is
    outside it (Panda's joint 4, iCub's elbow); a joint without finite limits at 0."""
    lo = np.asarray(model.lowerPositionLimit, dtype=float)
    hi = np.asarray(model.upperPositionLimit, dtype=float)
    q = np.zeros(model.nq)
    finite = np.isfinite(lo) & np.isfinite(hi) & (hi >= lo)
    outside = finite & ((lo > 0.0) | (hi < 0.0))
    q[outside] = 0.5 * (lo[outside] + hi[outside])
    return q


def _moved(full: pin.Model, model: pin.Model, frame: str, fid: int, field: str) -> None:
    """ModelError unless a kept joint moves loop frame ``frame`` (frame ``fid`` of the reduced
    ``model``; ``full`` before the joints were locked): a frame fixed to the base holds the object
    still, and the chain has no object motion at all."""
    if int(model.frames[fid].parentJoint) != 0:
        return
    parent = int(full.frames[full.getFrameId(frame)].parentJoint)
    path = [str(full.names[j]) for j in full.supports[parent] if j > 0]
    named = ", ".join(path[:4]) + (f", ... ({len(path)} in all)" if len(path) > 4 else "")
    how = (f"fixed to the base by its locked joints ({named})" if path
           else "fixed to the base (no joint between them)")  # fmt: skip
    raise ModelError(
        f"{field}: frame {frame!r} is on a body no kept joint moves, {how}: it would hold the "
        "object still (object DOF 0); keep a joint of its chain movable (joints=, lock=), or hold "
        "the object with another frame"
    )


def _pair(frames: Sequence[str], field: str) -> tuple[str, str]:
    if isinstance(frames, str) or len(frames) != 2 or not all(isinstance(f, str) for f in frames):
        raise ModelError(f"{field}: expected two frame names, got {frames!r}")
    if frames[0] == frames[1]:
        raise ModelError(f"{field}: expected two different frames, got {frames[0]!r} twice")
    return (frames[0], frames[1])


def _offset(offset: pin.SE3 | Sequence[float] | None) -> pin.SE3:
    if offset is None:
        return pin.SE3.Identity()
    if isinstance(offset, pin.SE3):
        return offset.copy()
    v = np.asarray(offset, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ModelError(f"object_offset: expected an SE3 or 3 finite numbers (m), got {offset!r}")
    return pin.SE3(np.eye(3), v)


def _midpoint(
    model: pin.Model, frames: tuple[str, str] | None, q: np.ndarray, robot: Robot
) -> pin.SE3:
    if frames is None:
        raise ModelError("object: needs loop= or contacts= (the object sits between them)")
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    a, b = (robot.frame_id(f) for f in frames)
    return pin.SE3(np.eye(3), 0.5 * (data.oMf[a].translation + data.oMf[b].translation))


def _reduced(
    model: pin.Model, joints: Sequence[str] | None, lock: Mapping[str, float] | None
) -> pin.Model:
    """The model with only ``joints`` movable (or all but ``lock``'s), the others locked."""
    if joints is None and not lock:
        return model
    names = [str(n) for n in model.names][1:]
    lock = dict(lock or {})
    for key, label in ((joints or [], "joints"), (list(lock), "lock")):
        if isinstance(key, str):
            raise ModelError(f"{label}: expected a list of joint names, got {key!r}")
        for j in key:
            if j not in names:
                raise ModelError(
                    f"{label}: unknown joint {j!r} in the URDF{suggestion(str(j), names)} "
                    f"({len(names)} joints)"
                )
    kept = list(joints) if joints is not None else [n for n in names if n not in lock]
    if len(set(kept)) != len(kept):
        raise ModelError(
            f"joints: joints given twice: {sorted({k for k in kept if kept.count(k) > 1})}"
        )
    both = sorted(set(kept) & set(lock))
    if both:
        raise ModelError(f"lock: joints both kept (joints=) and locked: {both}")
    if not kept:
        raise ModelError("joints: expected at least one movable joint")
    q_ref = pin.neutral(model)
    lock_ids = []
    for j in names:
        if j in kept:
            continue
        jid = model.getJointId(j)
        value = lock.get(j, 0.0)
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float, np.integer, np.floating))
            or not math.isfinite(value)
        ):
            raise ModelError(f"lock.{j}: expected a finite number (rad or m), got {value!r}")
        joint = model.joints[jid]
        iq = joint.idx_q
        if joint.nq == 1:
            lo, hi = float(model.lowerPositionLimit[iq]), float(model.upperPositionLimit[iq])
            if j not in lock and not lo <= value <= hi:  # (not given: the default posture's)
                value = float(default_posture(model)[iq])
            if not lo <= value <= hi:
                raise ModelError(
                    f"lock.{j}: {value:.6g} is outside the joint's limits [{lo:.6g}, {hi:.6g}]"
                )
            q_ref[iq] = value
        elif j in lock:
            raise ModelError(
                f"lock.{j}: a {joint.shortname()} joint ({joint.nq} coordinates) is locked at its "
                "neutral value; leave it out of lock="
            )
        lock_ids.append(jid)
    return pin.buildReducedModel(model, lock_ids, q_ref)
