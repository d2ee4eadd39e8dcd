"""The joints qpctrl supports, and continuous joints carried by their angle.

qpctrl's configurations, velocities and Jacobian columns are one number per joint (nq == nv): every
joint is a revolute or a prismatic joint (pinocchio's RX/RY/RZ, RevoluteUnaligned, PX/PY/PZ,
PrismaticUnaligned). A **continuous joint** (URDF ``type="continuous"``, pinocchio's unbounded
revolute RUBX/RUBY/RUBZ/RevoluteUnboundedUnaligned, whose configuration is (cos θ, sin θ), nq = 2)
is carried by its angle θ instead: :func:`angles_for_continuous` rebuilds the model with each one as
a revolute joint about the same axis, at the same placement, with the same body, inertia, velocity
and effort limits, damping, friction and armature, and no position limit (``lowerPositionLimit`` −inf,
``upperPositionLimit`` +inf). The kinematics and the dynamics are the same at every angle (a rotation
about one axis is a function of θ; the (cos θ, sin θ) chart only identifies θ with θ + 2π, which a
controller has no use for: it tracks θ as it winds). :func:`to_pinocchio` and :func:`from_pinocchio`
map a configuration between the two models.

Any other joint with more than one coordinate (free-flyer, spherical, planar, translation, helical
with a pitch, a composite ...) is refused by :func:`check_supported`, which names the joint, its
type and the field to use (lock it, or leave it out of ``joints=``).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from qpctrl.errors import ModelError

#: pinocchio's one-DOF joints, as qpctrl carries them
ONE_DOF = (
    "JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned",
    "JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned",
)  # fmt: skip
#: pinocchio's unbounded revolute joints (URDF continuous): (cos θ, sin θ), nq = 2, nv = 1
CONTINUOUS = (
    "JointModelRUBX", "JointModelRUBY", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned",
)  # fmt: skip
SUPPORTED = "revolute, prismatic and continuous joints"


def _as_revolute(joint: pin.JointModel) -> pin.JointModel:
    """The revolute joint about the axis of unbounded revolute ``joint``."""
    short = str(joint.shortname())
    if short == "JointModelRUBX":
        return pin.JointModelRX()
    if short == "JointModelRUBY":
        return pin.JointModelRY()
    if short == "JointModelRUBZ":
        return pin.JointModelRZ()
    # (pinocchio's Python bindings do not expose its axis: the motion subspace's angular part is)
    data = joint.createData()
    joint.calc(data, np.array([1.0, 0.0]))
    return pin.JointModelRevoluteUnaligned(np.array(data.S, dtype=float).reshape(6)[3:])


def continuous_names(model: pin.Model) -> list[str]:
    """Names of ``model``'s continuous joints, as pinocchio's unbounded revolute joints."""
    return [
        str(model.names[j])
        for j in range(1, model.njoints)
        if str(model.joints[j].shortname()) in CONTINUOUS
    ]


def unsupported(model: pin.Model) -> list[str]:
    """``name (type, nq coordinates)`` of each joint neither one-DOF nor continuous."""
    return [
        f"{model.names[j]!s} ({str(model.joints[j].shortname()).removeprefix('JointModel')}, "
        f"{model.joints[j].nq} coordinates)"
        for j in range(1, model.njoints)
        if str(model.joints[j].shortname()) not in ONE_DOF + CONTINUOUS
    ]


def check_supported(model: pin.Model, field: str, where: str) -> None:
    """ModelError naming every joint of ``model`` qpctrl cannot carry (see the module docstring),
    its type and the fix; ``field`` is the argument the user gave (``joints``, ``urdf``)."""
    odd = unsupported(model)
    if odd:
        shown = ", ".join(odd[:5]) + (f", ... ({len(odd)} in all)" if len(odd) > 5 else "")
        raise ModelError(
            f"{field}: {where} has joints qpctrl does not support: {shown}; it supports "
            f"{SUPPORTED} (one coordinate each). Lock them (lock=, or leave them out of joints=)"
        )


def angles_for_continuous(model: pin.Model) -> pin.Model:
    """``model`` with each continuous joint carried by its angle (the module docstring): a new
    model, or ``model`` itself when it has none. Joint, body and frame indices are unchanged."""
    if not continuous_names(model):
        return model
    out = pin.Model()
    out.name = model.name
    out.gravity = model.gravity
    for j in range(1, model.njoints):
        joint = model.joints[j]
        unbounded = str(joint.shortname()) in CONTINUOUS
        iq, iv, nv = joint.idx_q, joint.idx_v, joint.nv
        new = _as_revolute(joint) if unbounded else joint
        if unbounded:
            lo, hi = np.array([-math.inf]), np.array([math.inf])
        else:
            lo = np.array(model.lowerPositionLimit[iq : iq + joint.nq])
            hi = np.array(model.upperPositionLimit[iq : iq + joint.nq])
        jid = out.addJoint(
            int(model.parents[j]), new, model.jointPlacements[j], str(model.names[j]),
            np.array(model.effortLimit[iv : iv + nv]), np.array(model.velocityLimit[iv : iv + nv]),
            lo, hi, np.array(model.friction[iv : iv + nv]), np.array(model.damping[iv : iv + nv]),
        )  # fmt: skip
        out.inertias[jid] = model.inertias[j]
    for f in range(1, model.nframes):
        out.addFrame(model.frames[f], False)  # its inertia is in the joint's already
    for name in ("armature", "rotorInertia", "rotorGearRatio"):
        setattr(out, name, np.array(getattr(model, name)))
    return out


def to_pinocchio(model: pin.Model, q: np.ndarray) -> np.ndarray:
    """The configuration of ``model`` (continuous joints as (cos θ, sin θ)) of qpctrl's ``q`` of
    :func:`angles_for_continuous` (``model``) (θ for each)."""
    q = np.asarray(q, dtype=float)
    out = np.empty(model.nq)
    for j in range(1, model.njoints):
        joint = model.joints[j]
        iq, iv = joint.idx_q, joint.idx_v
        if str(joint.shortname()) in CONTINUOUS:
            out[iq], out[iq + 1] = math.cos(q[iv]), math.sin(q[iv])
        else:
            out[iq : iq + joint.nq] = q[iv : iv + joint.nv]
    return out


def from_pinocchio(model: pin.Model, q_pin: np.ndarray) -> np.ndarray:
    """qpctrl's ``q`` (θ in (−π, π] for each continuous joint) of a configuration of ``model``."""
    q_pin = np.asarray(q_pin, dtype=float)
    out = np.empty(model.nv)
    for j in range(1, model.njoints):
        joint = model.joints[j]
        iq, iv = joint.idx_q, joint.idx_v
        if str(joint.shortname()) in CONTINUOUS:
            out[iv] = math.atan2(q_pin[iq + 1], q_pin[iq])
        else:
            out[iv : iv + joint.nv] = q_pin[iq : iq + joint.nq]
    return out
