"""A link's orientation: keep a link's frame (a hand, say) turned as a target, or only one of its
axes on a world direction (a hand kept level), hard or soft: :class:`LinkOrientationTask` (its
docstring has the equations).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, TypeAlias, Unpack, cast

import numpy as np
import pinocchio as pin

from qpctrl.checks import check_vector, in_place, shorten, unit_vector
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot
from qpctrl.priority import Priority
from qpctrl.terms import (
    ANGLE,
    REQUIRED,
    BuildContext,
    Built,
    Field,
    TermKind,
    TermSpec,
    check_normal,
    check_text,
    check_vector3,
    frame_of,
    register,
)

from .base import GAIN, LM_DAMPING, SR_DAMPING, SR_DAMPING_RANGE, Task, TaskOptions
from .target import CAUGHT_UP, STILL, Goal, check_placement, shortest_turn, turn_limited

__all__ = [
    "ANTIPODE",
    "LOST_AXIS",
    "ROTATION_TOL",
    "SMALL_ANGLE",
    "LinkOrientationTask",
    "plane_basis",
]

#: sin θ below which the alignment form, its axis near opposite its target (θ near π), takes the
#: rows of the turn B ⁰J_ω instead of its exact Jacobian (see LinkOrientationTask)
ANTIPODE = 1e-3
#: sin θ below which, θ near π, the turn's axis u = s/‖s‖ is lost in rounding: u = b₁ instead
LOST_AXIS = 1e-9
#: how far a target rotation matrix may be from orthonormal (max |RᵀR − I|)
ROTATION_TOL = 1e-6
#: θ below which f and k take their series (f = 1 + θ²/6, k = 1/3 + 2θ²/15; errors below 1e-13)
SMALL_ANGLE = 1e-3

#: a target rotation as given: a pinocchio.SE3 or a 3 × 3 rotation matrix
Rotation: TypeAlias = pin.SE3 | np.ndarray | Sequence[Sequence[float]]
#: 3 numbers as given
Vector: TypeAlias = np.ndarray | Sequence[float]


def _rotation(value: object, field: str) -> np.ndarray:
    """A target rotation: a pinocchio.SE3's rotation or a 3 × 3 rotation matrix (checked)."""
    expected = "a rotation (a pinocchio.SE3 or a 3×3 rotation matrix)"
    if isinstance(value, pin.SE3):
        H = check_vector(value.homogeneous, (4, 4), field)
        R = np.array(H[:3, :3])
    else:
        try:
            R = np.array(value, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"{field}: expected {expected}, got {_quote(value)}") from None
        if R.shape != (3, 3):
            raise ValueError(f"{field}: expected {expected}, got {_quote(value)} (shape {R.shape})")
        if not np.all(np.isfinite(R)):
            raise ValueError(f"{field}: expected finite numbers, got {shorten(R.tolist())}")
    off = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if off > ROTATION_TOL or det <= 0.0:
        raise ValueError(
            f"{field}: expected a rotation matrix (RᵀR = I within {ROTATION_TOL:g}, det R = +1), "
            f"got {shorten(R.tolist())} (max |RᵀR − I| = {off:.3g}, det R = {det:.3g})"
        )
    return R


def plane_basis(direction: np.ndarray) -> np.ndarray:
    """B = [b₁ b₂]ᵀ (2 × 3), an orthonormal basis of the plane orthogonal to the unit ``direction``
    d with (b₁, b₂, d) right-handed: b₁ = unit(h × d), h the world axis cyclically before d's
    largest component (‖h × d‖ ≥ 1/√3), b₂ = d × b₁."""
    k = int(np.argmax(np.abs(direction)))
    h = np.zeros(3)
    h[(k + 2) % 3] = 1.0
    b1 = np.cross(h, direction)
    b1 /= np.linalg.norm(b1)
    return np.array([b1, np.cross(direction, b1)])


class LinkOrientationTask(Task):
    """A link's frame keeps an orientation (3 rows), or one of its axes a world direction (2 rows,
    ``align``), hard or soft; in rad, frame-0 axes.

    ``frame``: a frame or joint name of the model. ``target``: a pinocchio.SE3 (its rotation) or a
    3 × 3 rotation matrix; default: the frame's orientation at ``robot.q_grasp`` (or, for a robot
    without one, where the frame is at the first step). ``align=(link_axis, world_direction)``: keep
    only the link axis (3 numbers in the frame's axes) on the world direction (3 numbers, or None
    for the direction the axis has under ``target``, or at ``q_grasp``); each is scaled to unit
    length. ``name`` defaults to ``"<frame>_orientation"``; the options are :class:`Task`'s.

    The papers of this project have no such task: it is the orientation task of task-based QP
    controllers such as PlaCo (its ``OrientationTask``: error log₃(R_ref Rᵀ), rows the angular part
    of the frame's world Jacobian; its ``AxisAlignTask`` keeps one axis of a frame on a world
    direction). Two forms, both in rad and in frame-0 axes (the base's), with ω the frame's angular
    velocity (frame-0 axes) and ⁰J_ω the angular rows of its LOCAL_WORLD_ALIGNED Jacobian
    (ω = ⁰J_ω q̇):

    **Whole orientation** (3 rows). With R the frame's orientation and R_ref the target's,

        e = R log₃(Rᵀ R_ref) = log₃(R_ref Rᵀ),   J = ⁰J_ω,   v* = ω_ff + (gain / dt) e

    as :class:`~qpctrl.tasks.ObjectPoseTask`'s rotation rows. e is the rotation vector that takes R
    onto R_ref (R_ref = exp([e]×) R), ‖e‖ the angle between them; J is the rate of R, not −∂e/∂q
    (ė = −ω + ½ ω × e + O(‖e‖² ‖ω‖)): a constant ω = e/dt held for dt turns R along the geodesic
    onto R_ref exactly, so at gain 1 a step lands on the target up to the arm's own nonlinearity.

    **Alignment** (2 rows, ``align=(link_axis, world_direction)``): a link axis â (unit, in the
    frame's axes; a = R â in frame 0) is kept on a world direction d (unit), the rotation about â
    left free. With c = aᵀd, s = a × d, θ = atan2(‖s‖, c) ∈ [0, π] (the angle between a and d) and
    u = s/‖s‖ (the axis of the shortest turn that takes a onto d),

        e = θ B u = B f s,   f = θ / sin θ
        J = −∂e/∂q = B [f (c I − a dᵀ) + k s sᵀ] ⁰J_ω,   k = (1 − c f) / sin²θ
        v* = B ω_ff + (gain / dt) e

    (k → 1/3 + 2θ²/15 at θ = 0) where B = [b₁ b₂]ᵀ (2 × 3) is an orthonormal basis of the plane
    orthogonal to d (:attr:`basis`): b₁ = unit(h × d) with h the world axis cyclically before d's
    largest component, b₂ = d × b₁ (for d = z: b₁ = x, b₂ = y). u ⊥ d, so ‖e‖ = θ exactly: the
    error's norm is the angle between the axis and its target. J is the exact derivative (from
    ȧ = ω × a: ṡ = (a dᵀ − c I) ω, ċ = sᵀ ω, df/dc = (c f − 1)/sin²θ); its 3 × 3 factor annihilates
    a, so a turn about the link's own axis is free. **Conditioning**: the factor maps the plane
    orthogonal to a onto the plane orthogonal to d with singular values 1 (turns that change θ) and
    θ/sin θ (turns that change u): 1 at the target, where J = B ⁰J_ω (orthonormal rows of the turn,
    as well conditioned as the whole form's rows), 1.005 at 10°, 1.11 at 45°, 1.57 at 90°, 3.3 at
    135°, 17 at 170°. **At 180°** (a = −d) every axis orthogonal to d gives a shortest turn: u is
    undefined and θ/sin θ unbounded. Within sin θ < :data:`ANTIPODE` of it (θ > π − 0.001 rad) the
    task keeps e and takes the rows B ⁰J_ω (the turn's rate, as the whole form's: ω = e/dt turns a
    about u onto d), and a step towards d leaves that band; at 180° itself (sin θ <
    :data:`LOST_AXIS`, u lost in rounding) u = b₁. The 3-row e = a × d was not used: its rows have
    rank 2 (e ⊥ a, d), dependent equalities for a hard task; and ‖a × d‖ = sin θ is stationary at
    90°, where its Jacobian loses a rank and the error leaves its range.

    The feed-forward ω_ff (rad/s, frame-0 axes) is the target's angular velocity (``set_target``);
    it is exact on the target and first order in e elsewhere (the rotation about d does not move d,
    and B ω_ff drops it). Per-row weights of the alignment form weigh b₁ and b₂.

    **Hard**: the task is the equality J q̇ = v* of a linear step: after a step its error is that
    step's second-order remainder, below ½ ‖Δq‖₁² (rad, Δq the step; tests/test_link_orientation.py
    checks it), corrected at the next step: on the NAO's hand 2.6e-5 rad while the object moves at
    up to 5.6 cm/s, 7.2e-7 rad at 0.94 cm/s (second order in the speed), 1e-16 once it is still.
    Each row takes a DOF of the closed chain: the NAO T14's arms leave it 4 (10 joints, a 6-row
    loop), and a hand holds the object rigidly, so the hand's whole orientation hard leaves the
    object 1 (the object point then soft), and with the object point hard as well the step is
    infeasible; its passive-grasp model (6 DOF) holds the point and an alignment (5 rows) hard.
    """

    unit = "rad"

    def __init__(
        self,
        robot: Robot,
        frame: str,
        target: Rotation | None = None,
        align: tuple[Vector, Vector | None] | None = None,
        name: str | None = None,
        **options: Unpack[TaskOptions],
    ) -> None:
        if name is not None:
            label = name
        else:
            label = f"{frame}_orientation" if isinstance(frame, str) else "link_orientation"
        if not isinstance(frame, str):
            raise ValueError(
                f"{label}.frame: expected a frame or joint name of the model, got {_quote(frame)}"
            )
        axis: np.ndarray | None = None
        direction: np.ndarray | None = None
        if align is not None:
            pair = _pair(align, f"{label}.align")
            axis = unit_vector(pair[0], f"{label}.align.link_axis")
            if pair[1] is not None:
                if target is not None:
                    raise ValueError(
                        f"{label}.target: give the world direction in align or a target whose "
                        f"rotation sets it, not both (got target {_quote(target)} and align "
                        f"world_direction {_quote(pair[1])})"
                    )
                direction = unit_vector(pair[1], f"{label}.align.world_direction")
        self.dim = 3 if axis is None else 2
        self.frame = frame
        self.frame_id = robot.frame_id(frame, f"{label}.frame")
        super().__init__(label, **options)
        #: the link axis â kept on the target direction (unit, frame axes), None for the whole form
        self.link_axis = axis
        self._R_ref = np.eye(3)
        self._direction = np.zeros(3)
        self._basis = np.eye(3) if axis is None else np.zeros((2, 3))
        self.target_velocity = np.zeros(3)
        self._ff = np.zeros(self.dim)  # v_ff in the rows' axes
        self._has_target = True
        if target is not None:
            self.set_target(target)
        elif direction is not None:
            self.set_target(direction)
        elif len(robot.q_grasp) == robot.nq:
            data = robot.model.createData()
            pin.framesForwardKinematics(robot.model, data, robot.q_grasp)
            self.set_target(data.oMf[self.frame_id].rotation.copy())
        else:  # no grasp posture: hold the orientation of the first step
            self._has_target = False

    target_velocity = in_place("target_velocity", 3)
    """The target's feed-forward angular velocity ω_ff (rad/s, frame-0 axes; assigning copies in
    place)."""

    @property
    def aligned(self) -> bool:
        """True for the alignment form (2 rows), False for the whole orientation (3 rows)."""
        return self.link_axis is not None

    @property
    def target(self) -> np.ndarray:
        """A copy of the target: R_ref (3 × 3) for the whole orientation, the world direction d
        (unit, 3) for the alignment."""
        return (self._direction if self.aligned else self._R_ref).copy()

    @property
    def basis(self) -> np.ndarray:
        """A copy of the error rows' world axes (dim × 3): I₃, or B = [b₁ b₂]ᵀ for the alignment."""
        return self._basis.copy()

    def set_target(self, target: Rotation | Vector, omega: Vector | None = None) -> None:
        """The target orientation and its angular velocity ω_ff (rad/s, frame-0 axes, default 0).

        ``target``: a pinocchio.SE3 or a 3 × 3 rotation matrix R_ref; for the alignment form
        also a world direction d (3 numbers, scaled to unit length), a rotation setting
        d = R_ref â."""
        field = f"{self.name}.target"
        velocity = (
            np.zeros(3)
            if omega is None
            else check_vector(omega, (3,), f"{self.name}.target_velocity")
        )  # (everything checked before anything is kept)
        if self.link_axis is None:
            self._R_ref[:] = _rotation(target, field)
        elif isinstance(target, pin.SE3) or _shape(target) == (3, 3):
            self._set_direction(_rotation(target, field) @ self.link_axis)
        elif _shape(target) == (3,):
            self._set_direction(unit_vector(target, field))
        else:
            raise ValueError(
                f"{field}: expected a world direction (3 numbers) or a rotation (a pinocchio.SE3 "
                f"or a 3×3 rotation matrix), got {_quote(target)}"
            )
        self.target_velocity = velocity
        self._has_target = True

    def _set_direction(self, d: np.ndarray) -> None:
        self._direction[:] = d
        self._basis[:] = plane_basis(d)

    # -- its target interface (qpctrl.tasks.target): an orientation ------------------------------
    target_kind = "orientation"

    def goal(self) -> np.ndarray:
        """:attr:`target`: R_ref (3 × 3), or the world direction d (3) for the alignment."""
        return self.target

    def set_goal(self, goal: Goal, velocity: np.ndarray | None = None) -> None:
        """:meth:`set_target`: a rotation (or, aligned, a direction) and ω_ff (3, rad/s)."""
        self.set_target(goal, velocity)

    def follow(self, goal: Goal, dt: float, max_speed: float, max_turn: float) -> None:
        """At most ``max_turn`` · dt (rad, about a world axis) towards the goal's rotation (the
        alignment: its direction), that turn over dt fed forward as ω_ff."""
        if self.link_axis is None:
            R = self._R_ref
            w = pin.log3(_rotation(goal, f"{self.name}.goal") @ R.T)
            turn = turn_limited(w, max_turn * dt)
            self.set_target(
                pin.exp3(turn) @ R, None if float(np.linalg.norm(w)) <= STILL else turn / dt
            )
        else:
            d = self._direction
            w = shortest_turn(d, self._goal_direction(goal))
            turn = turn_limited(w, max_turn * dt)
            self.set_target(
                pin.exp3(turn) @ d, None if float(np.linalg.norm(w)) <= STILL else turn / dt
            )

    def caught_up(self, goal: Goal) -> bool:
        """The target within :data:`~qpctrl.tasks.target.CAUGHT_UP` rad of ``goal``."""
        if self.link_axis is None:
            R = _rotation(goal, f"{self.name}.goal")
            angle = float(np.linalg.norm(pin.log3(R @ self._R_ref.T)))
        else:
            w = shortest_turn(self._direction, self._goal_direction(goal))
            angle = float(np.linalg.norm(w))
        return angle < CAUGHT_UP

    def goal_of(self, placement: pin.SE3) -> np.ndarray:
        """The placement's rotation (the alignment: the direction it turns the link axis to)."""
        R = _rotation(check_placement(placement, f"{self.name}.goal"), f"{self.name}.goal")
        return R if self.link_axis is None else R @ self.link_axis

    def placement(self, near: np.ndarray) -> pin.SE3:
        """At ``near``: R_ref (the alignment: the shortest turn of the link axis onto d)."""
        if self.link_axis is None:
            return pin.SE3(self._R_ref.copy(), np.array(near, dtype=float))
        R = pin.exp3(shortest_turn(self.link_axis, self._direction))
        return pin.SE3(R, np.array(near, dtype=float))

    def _goal_direction(self, goal: Goal) -> np.ndarray:
        """The alignment's goal as a direction: given, or a rotation's image of the link axis."""
        assert self.link_axis is not None
        field = f"{self.name}.goal"
        if isinstance(goal, pin.SE3) or _shape(goal) == (3, 3):
            return _rotation(goal, field) @ self.link_axis
        return unit_vector(goal, field)

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write the rows: the whole orientation's e = R log₃(Rᵀ R_ref), J = ⁰J_ω, or the
        alignment's e = θ B u with its exact Jacobian (the module's equations), and v* =
        v_ff + gain · e / dt; from the chain's kinematics pass (its cached frame Jacobian)."""
        R = chain.data.oMf[self.frame_id].rotation
        Jw = chain.frame_jacobian(self.frame_id)[3:]
        if not self._has_target:  # hold where the frame is when first used
            self.set_target(R.copy())
        e = self._error
        if self.link_axis is None:
            e[:] = R @ pin.log3(R.T @ self._R_ref)
            J[:] = Jw
            self._ff[:] = self.target_velocity
        else:
            B = self._basis
            a = R @ self.link_axis
            d = self._direction
            s = np.cross(a, d)
            c = float(a @ d)
            sin = float(np.linalg.norm(s))
            theta = math.atan2(sin, c)
            if c < 0.0 and sin < ANTIPODE:  # near opposite the target: the turn's rows
                if sin > LOST_AXIS:
                    np.matmul(B, (theta / sin) * s, out=e)
                else:  # (u lost in rounding: the turn about b₁)
                    e[0], e[1] = theta, 0.0
                np.matmul(B, Jw, out=J)
            else:
                if theta < SMALL_ANGLE:
                    f = 1.0 + theta * theta / 6.0
                    k = 1.0 / 3.0 + 2.0 * theta * theta / 15.0
                else:
                    f = theta / sin
                    k = (1.0 - c * f) / (sin * sin)
                np.matmul(B, f * s, out=e)
                M = f * (c * np.eye(3) - np.outer(a, d)) + k * np.outer(s, s)
                np.matmul(B @ M, Jw, out=J)
            np.matmul(B, self.target_velocity, out=self._ff)
        np.multiply(e, self.gain / dt, out=v)
        v += self._ff

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step (qpctrl.control.compiled; its kernel
        ``Step::fill_orientation`` in csrc/step.cpp is :meth:`fill`'s operations in its order): its
        frame, R_ref or the link axis, direction and basis, and ω_ff, all read in place; none while
        its target waits for the first step (a robot without ``q_grasp``)."""
        if not self._has_target:
            return "its target is taken at the first step (a robot without q_grasp)"
        return ctx.step.LinkOrientationTask(
            frame=ctx.frame(self.frame_id), aligned=self.link_axis is not None,
            R_ref=self._R_ref, link_axis=self.link_axis if self.link_axis is not None else
            np.zeros(3), direction=self._direction, basis=self._basis,
            target_velocity=self.target_velocity,
        )  # fmt: skip

    def __repr__(self) -> str:
        form = (
            "" if self.link_axis is None
            else f", align=({self.link_axis.tolist()}, {self._direction.tolist()})"
        )  # fmt: skip
        return (
            f"LinkOrientationTask(name={self.name!r}, frame={self.frame!r}{form}, "
            f"priority={self.priority!r}, gain={self.gain}, dim={self.dim})"
        )


def _quote(value: object) -> str:
    """A value for a message, an array as its list (one line)."""
    return shorten(value.tolist() if isinstance(value, np.ndarray) else value)


def _shape(value: Any) -> tuple[int, ...] | None:
    """numpy's shape of ``value``, None when it has none (a ragged list, an object)."""
    try:
        return tuple(np.shape(value))
    except (TypeError, ValueError):
        return None


def _pair(value: object, field: str) -> tuple[object, object]:
    """``align`` as (link_axis, world_direction)."""
    expected = "(link_axis, world_direction): two 3-vectors, the second may be None"
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence | np.ndarray):
        raise ValueError(f"{field}: expected {expected}, got {_quote(value)}")
    if len(value) != 2:
        raise ValueError(f"{field}: expected {expected}, got {len(value)} items: {_quote(value)}")
    return value[0], value[1]


# -- the scenario kind (qpctrl.terms) ------------------------------------------------------------
def _build(ctx: BuildContext, spec: TermSpec) -> Built:
    """The whole orientation (its target the start's turned by ``rotation``) or, with ``axis``,
    that axis kept on ``direction`` (default: where it points at the start)."""
    v = spec.values
    frame = frame_of(ctx.robot, v["link"], f"{spec.where}.link")
    if v["axis"] is None and v["direction"] is not None:
        raise ValueError(
            f"{spec.where}.direction: a direction needs the link's axis (axis = [x, y, z])"
        )
    robot = ctx.robot
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q_grasp)
    start = data.oMf[robot.frame_id(frame)].rotation.copy()
    target = pin.exp3(np.array(v["rotation"])) @ start
    align = None if v["axis"] is None else (v["axis"], v["direction"])
    task = LinkOrientationTask(
        robot,
        frame,
        target=target if v["direction"] is None else None,
        align=align,
        name=spec.name,
        gain=v["gain"],
        weight=spec.weight,
        priority=cast(Priority, spec.priority),
        lm_damping=v["lm_damping"],
        sr_damping=v["sr_damping"],
    )
    return Built(task)


LINK_ORIENTATION = register(
    TermKind(
        "link_orientation",
        "task",
        LinkOrientationTask,
        "a link's orientation (or one of its axes on a direction: a hand kept level)",
        (
            Field("link", check_text(), REQUIRED, "a frame or joint name of the model"),
            Field(
                "rotation",
                check_vector3(ANGLE),
                (0.0, 0.0, 0.0),
                "rad, a rotation vector from the start (base frame)",
            ),
            Field(
                "axis",
                check_normal,
                None,
                "the link's axis to align (its frame's axes; default: the whole orientation)",
            ),
            Field(
                "direction",
                check_normal,
                None,
                "with axis: the base-frame direction to keep it on (default: where it starts)",
            ),
            Field("gain", GAIN.check, 1.0, "the fraction of the error corrected per step"),
            Field("lm_damping", LM_DAMPING.check, 0.0, "Levenberg-Marquardt damping"),
            Field("sr_damping", SR_DAMPING_RANGE.check, SR_DAMPING, "singularity-robust damping"),
        ),
        _build,
        target="orientation",
        label="link_orientation",
    )
)
