"""A robot: a pinocchio model, the loop that closes it, which joints are passive, and its own facts.

A :class:`Robot` is what the rest of qpctrl consumes. ``robot.model`` is a ``pinocchio.Model``;
``robot.loop`` is the pair of frames (A, B) that must coincide while the object is held (frame 11 and
frame 10 of 000 §2); ``robot.contacts`` are the two frames the grasp is taken from (the grippers), and
``robot.grasp(q)`` re-takes the grasp at a configuration (eq. 1-2 of 000). ``robot.facts`` holds what
is known of this robot only (its singular loci, the actuation scheme its paper uses): the analysis
reads it from there, never from the robot's name.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pinocchio as pin

from qpctrl.checks import suggestion
from qpctrl.errors import ModelError

from .mdh import MDHTable

GRASP_FRAME = "grasp"
#: frames of the held object's point (by default the midpoint of the contacts with the base's
#: orientation, at the grasp), one on each chain: on the body of loop frame A and on that of B.
OBJECT_FRAMES = ("object_a", "object_b")
#: a loop is closed at q_grasp when its frames are within this (m and rad)
CLOSED_TOL = 1e-6

_T = TypeVar("_T")


@dataclass(frozen=True)
class JointLocus:
    """A singular set of one arm, ``joint = value`` whatever the other joints (rad, the robot's own
    convention), declared by the model that knows its geometry; ``condition`` says what degenerates
    and ``source`` where the paper states it. :mod:`qpctrl.analysis` checks each declared locus."""

    joint: str
    value: float
    condition: str
    source: str = ""


@dataclass(frozen=True)
class RobotFacts:
    """What holds for one robot only, declared by its model (empty for a URDF robot).

    Attributes:
        default_scheme: the actuation scheme (1-based joint numbers) the analysis checks by default
            (000 §3.3's [1 2 3 7] for the NAO).
        limb_loci: the arms' singular sets (001 Table 2), see :class:`JointLocus`.
        constraint_loci: groups of joints that are each on one of their limb loci at a constraint
            singularity (001 eq. 35: both ShoulderRolls), with the condition.
        centres: named points where joint axes meet ("A": the right S-joint centre ...), each with the
            joints whose axes meet there (the analysis names them in its verdicts).
        scheme_conditions: for an actuation scheme (1-based joint numbers), the name of its
            singularity conditions in :mod:`qpctrl.analysis.loci` (the NAO's [1 2 3 7]).
    """

    default_scheme: tuple[int, ...] | None = None
    limb_loci: tuple[JointLocus, ...] = ()
    constraint_loci: tuple[tuple[tuple[str, ...], str], ...] = ()
    centres: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    scheme_conditions: Mapping[tuple[int, ...], str] = field(default_factory=dict)


@dataclass(frozen=True)
class Robot:
    """A kinematic tree plus its loop closure.

    Attributes:
        name: model name (``qpctrl.models.load`` key, or the URDF's robot name).
        model: the ``pinocchio.Model``; every joint is one-DOF (nq == nv): revolute, prismatic, or
            continuous carried by its angle with no position limit (:mod:`qpctrl.models.joints`).
        loop: (A, B), the frames that must coincide when the chain is closed, or None (open chain).
        contacts: (A0, B) the frames the grasp is taken from; A is a fixed frame that the grasp adds on
            A0's body so that it coincides with B at the grasp configuration (eq. 1 of 000).
        passive: names of unactuated joints (the passive grasp joints of 000 Table 2).
        q_grasp: configuration at which the grasp was taken (the loop is closed there: checked).
        table: the MDH table the model was built from, if any.
        loop_rows: which rows of the 6-D relative twist [v; ω] the loop constrains: all six for a
            spatial loop, (0, 1, 5) = (v_x, v_y, ω_z) for a loop in the x-y plane.
        object_offset: the held object's frame relative to the contacts' midpoint (base axes) at the
            grasp: identity by default (the object point is the midpoint).
        facts: what holds for this robot only (:class:`RobotFacts`).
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
    object_offset: pin.SE3 = field(default_factory=pin.SE3.Identity, repr=False, compare=False)
    facts: RobotFacts = field(default_factory=RobotFacts, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.model.nq != self.model.nv:
            from .joints import check_supported, continuous_names

            check_supported(self.model, "model", f"model {self.name!r}")
            raise ModelError(
                f"model: model {self.name!r} has continuous joints in pinocchio's (cos, sin) form "
                f"({', '.join(continuous_names(self.model)[:5])}); qpctrl carries them by their "
                "angle: pass qpctrl.models.joints.angles_for_continuous(model), or load it with "
                "from_urdf, which does"
            )
        if self.loop is not None:
            for name in self.loop:
                self.frame_id(name, "loop")
        for name in self.passive:
            self.joint_index(name, "passive")
        if (
            not self.loop_rows
            or any(r not in range(6) for r in self.loop_rows)
            or len(set(self.loop_rows)) != len(self.loop_rows)
        ):
            raise ValueError(
                f"loop_rows: expected distinct row indices in 0..5, got {self.loop_rows!r}"
            )
        if self.loop is not None and len(self.q_grasp) == self.nq:
            self._check_closed()
        closed = (
            self.loop is not None and self.contacts is not None and len(self.q_grasp) == self.nq
        )
        if closed and not self.model.existFrame(OBJECT_FRAMES[0]):
            assert self.loop is not None and self.contacts is not None
            place_object_frames(
                self.model, self.loop, self.contacts, self.q_grasp, self.object_offset
            )

    def _check_closed(self) -> None:
        """The loop frames coincide at ``q_grasp`` (on the loop's rows), else ModelError with both
        distances and the fix."""
        assert self.loop is not None
        a, b = self.loop
        self.check_held(
            self.q_grasp,
            self.loop,
            "its grasp posture q_grasp",
            "Give q_grasp= (the configuration where the hands hold the object; the grasp is "
            f"taken there), or load the robot open (contacts=({a!r}, {b!r}) instead of loop=) "
            "and call robot.grasp(q)",
        )

    def check_held(
        self, q: np.ndarray, frames: tuple[str, str], at: str, fix: str, where: str = ""
    ) -> None:
        """``frames`` coincide at ``q`` (on the loop's rows, within :data:`CLOSED_TOL`), else
        ModelError with both distances, where (``at``) and the fix: the check of a loop that
        ``from_urdf`` and a scenario's grasp at its start both make (``where``: the message's
        field, default the robot)."""
        distance, angle = self.loop_gap(q, frames)
        if distance > CLOSED_TOL or angle > CLOSED_TOL:
            a, b = frames
            raise ModelError(
                f"{where or f'robot {self.name!r}'}: the loop frames {a!r} and {b!r} are "
                f"{distance:.4g} m and {angle:.4g} rad apart at {at}, so the object is not held. "
                + fix
            )

    def loop_gap(self, q: np.ndarray, frames: tuple[str, str] | None = None) -> tuple[float, float]:
        """Distance (m) and angle (rad) between the loop frames (or ``frames``) at ``q``, on the
        loop's rows."""
        a, b = frames or self.loop_frames
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, np.asarray(q, dtype=float))
        oMa, oMb = data.oMf[self.frame_id(a)], data.oMf[self.frame_id(b)]
        d = oMa.translation - oMb.translation
        w = pin.log3(oMa.rotation @ oMb.rotation.T)
        rows = self.loop_rows
        dv = [d[i] for i in rows if i < 3]
        dw = [w[i - 3] for i in rows if i >= 3]
        return math.sqrt(sum(x * x for x in dv)), math.sqrt(sum(x * x for x in dw))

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
        """The number of joints (the configuration's size)."""
        return int(self.model.nq)

    @property
    def joint_names(self) -> list[str]:
        """Names of the configuration's joints, in q order."""
        return [str(n) for n in list(self.model.names)[1:]]

    @property
    def lower(self) -> np.ndarray:
        """The joints' lower position limits (rad, m for a prismatic joint)."""
        return np.array(self.model.lowerPositionLimit, dtype=float)

    @property
    def upper(self) -> np.ndarray:
        """The joints' upper position limits (rad, m for a prismatic joint)."""
        return np.array(self.model.upperPositionLimit, dtype=float)

    @property
    def limited(self) -> np.ndarray:
        """Which joints have position limits (a bool per joint): all but the continuous ones."""
        return np.isfinite(self.lower) & np.isfinite(self.upper)

    @property
    def middle(self) -> np.ndarray:
        """The middle of each joint's range (0 for a continuous joint)."""
        lo, hi, limited = self.lower, self.upper, self.limited
        return np.where(
            limited, 0.5 * (np.where(limited, lo, 0.0) + np.where(limited, hi, 0.0)), 0.0
        )

    @property
    def continuous(self) -> tuple[str, ...]:
        """Names of the continuous joints (carried by their angle, no position limit)."""
        return tuple(
            n for n, bounded in zip(self.joint_names, self.limited, strict=True) if not bounded
        )

    @property
    def velocity_limit(self) -> np.ndarray:
        """The joints' velocity limits (rad/s)."""
        return np.array(self.model.velocityLimit, dtype=float)

    @property
    def effort_limit(self) -> np.ndarray:
        """The joints' effort limits (N·m, N for a prismatic joint)."""
        return np.array(self.model.effortLimit, dtype=float)

    def joint_index(self, key: str | int, field_name: str = "joint") -> int:
        """Index in q (and q̇) of a joint given by name, by 1-based number as in the papers (``7``)
        or as ``"q7"``. KeyError names the closest valid joints; ValueError a number out of range."""
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            k = int(key)
            if not 1 <= k <= self.nq:
                raise ValueError(
                    f"{field_name}: joint number {k} out of range 1..{self.nq} of {self.name!r}"
                )
            return k - 1
        if not isinstance(key, str):
            raise ValueError(
                f"{field_name}: expected a joint name or a 1-based joint number, got {key!r}"
            )
        names = self.joint_names
        if key in names:
            return names.index(key)
        if key.startswith("q") and key[1:].isdigit():
            return self.joint_index(int(key[1:]), field_name)
        raise KeyError(
            f"{field_name}: unknown joint {key!r} in model {self.name!r}{suggestion(key, names)}"
        )

    def joint_indices(
        self, keys: Sequence[str | int], field_name: str = "joints", sort: bool = True
    ) -> tuple[int, ...]:
        """q indices of several joints (see :meth:`joint_index`), sorted unless ``sort`` is False;
        ValueError on a repeat."""
        if isinstance(keys, str):
            raise ValueError(f"{field_name}: expected a list of joints, got the string {keys!r}")
        idx = [self.joint_index(k, field_name) for k in keys]
        if len(set(idx)) != len(idx):
            names = self.joint_names
            twice = sorted({names[i] for i in idx if idx.count(i) > 1})
            raise ValueError(f"{field_name}: joints given twice: {twice} in {list(keys)!r}")
        return tuple(sorted(idx)) if sort else tuple(idx)

    def memo(self, key: Hashable, make: Callable[[], _T]) -> _T:
        """``make()``, computed once for this robot and kept on it under ``key``: a figure of the
        robot as built (its reach, its compiled kinematics' record), which the runs that use the
        robot would otherwise compute anew each (a sweep's runs share a robot per process).
        Nothing in it changes a result: the robot is frozen, and its model is taken as built (a
        model changed in place after is a new robot's: ``dataclasses.replace`` makes one, with no
        memo). Two threads computing a key at once both compute it; the last value is kept."""
        memo: dict[Hashable, Any] | None = self.__dict__.get("_memo")
        if memo is None:
            memo = {}
            object.__setattr__(self, "_memo", memo)  # (frozen: the dataclass's fields only)
        try:
            return memo[key]
        except KeyError:
            value = memo[key] = make()
            return value

    def frame_id(self, name: str, field_name: str = "frame") -> int:
        """pinocchio frame index; KeyError names the closest valid frames."""
        if not self.model.existFrame(name):
            valid = sorted({str(f.name) for f in self.model.frames})
            raise KeyError(
                f"{field_name}: unknown frame {name!r} in model {self.name!r}{suggestion(name, valid)}"
            )
        return int(self.model.getFrameId(name))

    def configuration(
        self,
        values: Mapping[str, float] | None = None,
        base: np.ndarray | None = None,
        field_name: str = "configuration",
        **kwargs: float,
    ) -> np.ndarray:
        """q from joint values by name (the others from ``base``, default 0), e.g.
        ``robot.configuration(RElbowRoll=0.8)`` or ``robot.configuration({"q7": 0.1}, robot.q_grasp)``."""
        q = np.zeros(self.nq) if base is None else self.check_configuration(base).copy()
        for name, value in {**(values or {}), **kwargs}.items():
            i = self.joint_index(name, field_name)
            if isinstance(value, bool) or not isinstance(
                value, (int, float, np.integer, np.floating)
            ):
                raise ValueError(
                    f"{field_name}.{name}: expected a number (rad or m), got {value!r}"
                )
            v = float(value)
            if not np.isfinite(v):
                raise ValueError(f"{field_name}.{name}: expected a finite number, got {value!r}")
            q[i] = v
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

    def check_limits(self, q: np.ndarray, field_name: str = "q") -> None:
        """ValueError naming the first joint of ``q`` outside its position limits."""
        lo, hi = self.lower, self.upper
        outside = np.flatnonzero((q < lo) | (q > hi))
        if outside.size:
            i = int(outside[0])
            raise ValueError(
                f"{field_name}.{self.joint_names[i]}: {q[i]:.6g} is outside the joint's limits "
                f"[{lo[i]:.6g}, {hi[i]:.6g}]"
            )

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """A uniform random q inside the position limits, shrunk by ``margin`` (rad) on each side
        (a continuous joint in [−π, π])."""
        limited = self.limited
        lo = np.where(limited, self.lower + margin, -math.pi)
        hi = np.where(limited, self.upper - margin, math.pi)
        return lo + (hi - lo) * rng.random(self.nq)

    def object_placement(self) -> pin.SE3:
        """The object frame's world placement at ``q_grasp``: the contacts' midpoint (base axes)
        moved by ``object_offset``."""
        a, b = self.contacts or self.loop_frames
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, self.q_grasp)
        mid = 0.5 * (
            data.oMf[self.frame_id(a)].translation + data.oMf[self.frame_id(b)].translation
        )
        return pin.SE3(np.eye(3), mid) * self.object_offset

    # -- grasp ---------------------------------------------------------------------------------
    def grasp(self, q: Sequence[float] | np.ndarray | Mapping[str, float]) -> Robot:
        """The same robot holding the object with the grasp taken at ``q`` (eq. 1-2 of 000): a
        vector, or joint values by name (the others from ``q_grasp``, or 0).

        Table models are rebuilt with the grasp row's MDH parameters; other models get the grasp frame
        ``"grasp"`` added (or moved) on the body of ``contacts[0]``.
        """
        if isinstance(q, Mapping):
            base = self.q_grasp if len(self.q_grasp) == self.nq else None
            qv = self.configuration(q, base, "q_grasp")
        else:
            qv = self.check_configuration(q, "q_grasp")
        if self.regrasp is not None:
            return self.regrasp(qv)
        if self.contacts is None:
            raise ValueError(f"model {self.name!r} has no contact frames to grasp with")
        return add_grasp_frame(self, self.contacts[0], self.contacts[1], qv)

    def to_urdf(self, path: str | Path | None = None, continuous_as: str = "continuous") -> str:
        """URDF text of this robot with primitive geometry (see :mod:`qpctrl.models.urdf`)."""
        from .urdf import to_urdf

        return to_urdf(self, path, continuous_as=continuous_as)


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
    place_object_frames(model, (GRASP_FRAME, frame_b), (frame_a, frame_b), q, robot.object_offset)
    return replace(
        robot,
        model=model,
        loop=(GRASP_FRAME, frame_b),
        contacts=(frame_a, frame_b),
        q_grasp=q.copy(),
    )


def place_object_frames(
    model: pin.Model,
    loop: tuple[str, str],
    contacts: tuple[str, str],
    q: np.ndarray,
    offset: pin.SE3 | None = None,
) -> None:
    """Add (or move) the frames :data:`OBJECT_FRAMES` at the contacts' midpoint at ``q`` (base
    axes), moved by ``offset``: ``object_a`` on the parent joint of ``loop[0]``, ``object_b`` on that
    of ``loop[1]``. Tasks on the object read their Jacobians straight from pinocchio through them."""
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    mid = 0.5 * (
        data.oMf[model.getFrameId(contacts[0])].translation
        + data.oMf[model.getFrameId(contacts[1])].translation
    )
    target = pin.SE3(np.eye(3), mid) if offset is None else pin.SE3(np.eye(3), mid) * offset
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
