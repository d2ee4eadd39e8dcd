"""A robot: a pinocchio model, the loop that closes it, and which joints are passive.

A :class:`Robot` is what the rest of qpctrl consumes. ``robot.model`` is a ``pinocchio.Model``;
``robot.loop`` is the pair of frames (A, B) that must coincide while the object is held (frame 11 and
frame 10 of 000 §2); ``robot.contacts`` are the two frames the grasp is taken from (the grippers), and
``robot.grasp(q)`` re-takes the grasp at a configuration (eq. 1-2 of 000).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from .mdh import MDHTable

GRASP_FRAME = "grasp"
#: frames of the held object's default point (midpoint of the contacts, base orientation, at the
#: grasp), one on each chain: on the body of loop frame A and on the body of loop frame B.
OBJECT_FRAMES = ("object_a", "object_b")


@dataclass(frozen=True)
class Robot:
    """A kinematic tree plus its loop closure.

    Attributes:
        name: model name (``qpctrl.models.load`` key, or the URDF's robot name).
        model: the ``pinocchio.Model``; every joint is one-DOF (nq == nv).
        loop: (A, B), the frames that must coincide when the chain is closed, or None (open chain).
        contacts: (A0, B) the frames the grasp is taken from; A is a fixed frame that the grasp adds on
            A0's body so that it coincides with B at the grasp configuration (eq. 1 of 000).
        passive: names of unactuated joints (the passive grasp joints of 000 Table 2).
        q_grasp: configuration at which the grasp was taken (the loop is closed there).
        table: the MDH table the model was built from, if any.
        loop_rows: which rows of the 6-D relative twist [v; ω] the loop constrains: all six for a
            spatial loop, (0, 1, 5) = (v_x, v_y, ω_z) for a loop in the x-y plane.
    """

    name: str
    model: pin.Model
    loop: tuple[str, str] | None = None
    contacts: tuple[str, str] | None = None
    passive: tuple[str, ...] = ()
    q_grasp: np.ndarray = field(default_factory=lambda: np.zeros(0))
    table: MDHTable | None = None
    loop_rows: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
    regrasp: Callable[[np.ndarray], Robot] | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.model.nq != self.model.nv:
            raise ValueError(
                f"model {self.name!r}: only one-DOF joints are supported (nq={self.model.nq}, nv={self.model.nv})"
            )
        if self.loop is not None:
            for name in self.loop:
                self.frame_id(name)
        for name in self.passive:
            self.joint_index(name)
        if (
            not self.loop_rows
            or any(r not in range(6) for r in self.loop_rows)
            or len(set(self.loop_rows)) != len(self.loop_rows)
        ):
            raise ValueError(
                f"loop_rows: expected distinct row indices in 0..5, got {self.loop_rows!r}"
            )
        closed = (
            self.loop is not None and self.contacts is not None and len(self.q_grasp) == self.nq
        )
        if closed and not self.model.existFrame(OBJECT_FRAMES[0]):
            assert self.loop is not None and self.contacts is not None
            place_object_frames(self.model, self.loop, self.contacts, self.q_grasp)

    @property
    def loop_frames(self) -> tuple[str, str]:
        """``loop``, or ValueError for an open chain."""
        if self.loop is None:
            raise ValueError(
                f"robot {self.name!r} has no loop closure; take a grasp first (robot.grasp(q))"
            )
        return self.loop

    # -- names and indices ---------------------------------------------------------------------
    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @property
    def joint_names(self) -> list[str]:
        """Names of the configuration's joints, in q order."""
        return [str(n) for n in list(self.model.names)[1:]]

    @property
    def lower(self) -> np.ndarray:
        return np.array(self.model.lowerPositionLimit, dtype=float)

    @property
    def upper(self) -> np.ndarray:
        return np.array(self.model.upperPositionLimit, dtype=float)

    @property
    def velocity_limit(self) -> np.ndarray:
        return np.array(self.model.velocityLimit, dtype=float)

    @property
    def effort_limit(self) -> np.ndarray:
        return np.array(self.model.effortLimit, dtype=float)

    def joint_index(self, name: str) -> int:
        """Index of a joint in q (and q̇); KeyError lists the valid names."""
        names = self.joint_names
        if name not in names:
            raise KeyError(
                f"unknown joint {name!r} in model {self.name!r}; valid joints: {', '.join(names)}"
            )
        return names.index(name)

    def frame_id(self, name: str) -> int:
        """pinocchio frame index; KeyError lists the valid frame names."""
        if not self.model.existFrame(name):
            valid = sorted({str(f.name) for f in self.model.frames})
            raise KeyError(
                f"unknown frame {name!r} in model {self.name!r}; valid frames: {', '.join(valid)}"
            )
        return int(self.model.getFrameId(name))

    def configuration(
        self, values: Mapping[str, float] | None = None, **kwargs: float
    ) -> np.ndarray:
        """q from joint values by name (missing joints are 0), e.g. ``robot.configuration(RElbowRoll=0.8)``."""
        q = np.zeros(self.nq)
        for name, value in {**(values or {}), **kwargs}.items():
            v = float(value)
            if not np.isfinite(v):
                raise ValueError(f"configuration: joint {name!r} must be finite, got {value!r}")
            q[self.joint_index(name)] = v
        return q

    def check_configuration(
        self, q: Sequence[float] | np.ndarray, field_name: str = "q"
    ) -> np.ndarray:
        """q as a float array of the right shape and finite, else ValueError naming ``field_name``."""
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.nq,):
            raise ValueError(
                f"{field_name}: expected shape ({self.nq},) for model {self.name!r}, got {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            bad = [self.joint_names[i] for i in np.flatnonzero(~np.isfinite(arr))]
            raise ValueError(f"{field_name}: non-finite values for joints {bad}")
        return arr

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """A uniform random q inside the position limits, shrunk by ``margin`` (rad) on each side."""
        lo, hi = self.lower + margin, self.upper - margin
        return lo + (hi - lo) * rng.random(self.nq)

    # -- grasp ---------------------------------------------------------------------------------
    def grasp(self, q: Sequence[float] | np.ndarray) -> Robot:
        """The same robot holding the object with the grasp taken at ``q`` (eq. 1-2 of 000).

        Table models are rebuilt with the grasp row's MDH parameters; other models get the grasp frame
        ``"grasp"`` added (or moved) on the body of ``contacts[0]``.
        """
        qv = self.check_configuration(q, "q_grasp")
        if self.regrasp is not None:
            return self.regrasp(qv)
        if self.contacts is None:
            raise ValueError(f"model {self.name!r} has no contact frames to grasp with")
        return add_grasp_frame(self, self.contacts[0], self.contacts[1], qv)

    def to_urdf(self, path: str | Path | None = None) -> str:
        """URDF text of this robot with primitive geometry (see :mod:`qpctrl.models.urdf`)."""
        from .urdf import to_urdf

        return to_urdf(self, path)


def add_grasp_frame(robot: Robot, frame_a: str, frame_b: str, q: np.ndarray) -> Robot:
    """Add frame ``grasp`` on the parent joint of ``frame_a`` coinciding with ``frame_b`` at ``q``.

    This is eq. (1) of 000 for a model without an MDH table: ⁵T₁₁ = (⁰T₅)⁻¹ ⁰T₁₀ with 5 the parent joint
    of ``frame_a`` and 10 the frame ``frame_b``. The loop becomes (``grasp``, ``frame_b``).
    """
    model = pin.Model(robot.model)
    data = model.createData()
    id_a, id_b = robot.frame_id(frame_a), robot.frame_id(frame_b)
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    parent = model.frames[id_a].parentJoint
    placement = data.oMi[parent].actInv(data.oMf[id_b])
    if model.existFrame(GRASP_FRAME):
        gid = model.getFrameId(GRASP_FRAME)
        frame = model.frames[gid]
        frame.parentJoint = parent
        frame.parentFrame = id_a
        frame.placement = placement
        model.frames[gid] = frame
    else:
        model.addFrame(pin.Frame(GRASP_FRAME, parent, id_a, placement, pin.FrameType.OP_FRAME))
    place_object_frames(model, (GRASP_FRAME, frame_b), (frame_a, frame_b), q)
    return replace(
        robot,
        model=model,
        loop=(GRASP_FRAME, frame_b),
        contacts=(frame_a, frame_b),
        q_grasp=q.copy(),
    )


def place_object_frames(
    model: pin.Model, loop: tuple[str, str], contacts: tuple[str, str], q: np.ndarray
) -> None:
    """Add (or move) the frames :data:`OBJECT_FRAMES` at the contacts' midpoint at ``q``, with the
    base's orientation: ``object_a`` on the parent joint of ``loop[0]``, ``object_b`` on that of
    ``loop[1]``. Tasks on the object read their Jacobians straight from pinocchio through them."""
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    mid = 0.5 * (
        data.oMf[model.getFrameId(contacts[0])].translation
        + data.oMf[model.getFrameId(contacts[1])].translation
    )
    target = pin.SE3(np.eye(3), mid)
    for name, loop_frame in zip(OBJECT_FRAMES, loop, strict=True):
        holder = model.getFrameId(loop_frame)
        parent = model.frames[holder].parentJoint
        placement = data.oMi[parent].actInv(target)
        if model.existFrame(name):
            fid = model.getFrameId(name)
            frame = model.frames[fid]
            frame.parentJoint, frame.parentFrame, frame.placement = parent, holder, placement
            model.frames[fid] = frame
        else:
            model.addFrame(pin.Frame(name, parent, holder, placement, pin.FrameType.OP_FRAME))
