"""Cooperative task space (000 eq. 28-31) and its minimum representations (eq. 32-39).

The object frame is rigidly attached to both hands: its placement in loop frame A (frame 11) and in
loop frame B (frame 10) is fixed at the grasp. Seen through either chain, its twist is

    V_tsk = ½ (⁰J_obj,A + ⁰J_obj,B) q̇ = J_tsk q̇          (eq. 30: J_tsk = ½ [⁰J₁₁ ⁰J₁₀], at the object point)

where ⁰J_obj,X = [I −[r_X]×; 0 I] ⁰J_X shifts frame X's twist to the object point (r_X from X's origin
to the point, frame-0 axes). The relative twist V_rel = [−⁰J₁₁ ⁰J₁₀] q̇ = −J_c q̇ is the loop closure
(``qpctrl.constraints.LoopClosure``). A selection matrix H keeps the rows a task needs: the plane's
normal uᵀ for point on plane (H₁, eq. 36), the three translations for point to point (H₂, eq. 39), all
six for the object's pose on the passive-grasp model (000 §5.3).
"""

from __future__ import annotations

import math
from typing import Any, Unpack, cast

import numpy as np
import pinocchio as pin

from qpctrl.checks import Choice, Range, check_vector, in_place, unit_vector
from qpctrl.kinematics import ClosedChain, ObjectFrame
from qpctrl.priority import Prioritised, Priority
from qpctrl.terms import (
    ANGLE,
    DURATION,
    HOLD,
    BuildContext,
    Built,
    Field,
    TermKind,
    TermSpec,
    check_normal,
    check_vector3,
    register,
)
from qpctrl.terms import LENGTH as OFFSET

from .base import GAIN, LM_DAMPING, SR_DAMPING, SR_DAMPING_RANGE, Task, TaskOptions
from .target import (
    CAUGHT_UP,
    STILL,
    Goal,
    Plane,
    PointTarget,
    check_placement,
    frame_with_z,
    limited,
    shortest_turn,
    turn_limited,
)
from .trajectory import PROFILES, Segment, Trajectory

#: an object pose task's characteristic length L (m)
LENGTH = Range(0.0, low_open=True, unit="m", meaning="the length a turn of 1 rad weighs as")
#: L when the contacts coincide at the grasp (closer than MIN_DEFAULT_LENGTH)
DEFAULT_LENGTH = 0.1
MIN_DEFAULT_LENGTH = 0.01


class ObjectTask(Task):
    """A task on the held object (an :class:`~qpctrl.kinematics.ObjectFrame`); named
    ``default_name`` unless given a name."""

    default_name = "object"

    def __init__(
        self, obj: ObjectFrame, name: str | None = None, **options: Unpack[TaskOptions]
    ) -> None:
        super().__init__(name or self.default_name, **options)
        self.obj = obj

    # -- the compiled step (qpctrl.control.compiled): the object's record, shared by its tasks ------
    def compiled_object(self, ctx: Any) -> str:
        """Register the held object with the compiled step's context (its two frames in the model
        and its orientation in frame A, read in place): "" or why it cannot run compiled."""
        frames = self.obj._frames
        if frames is None:
            return ("its object frame is not the model's (a placement of its own; compiled: the "
                    "model's object frames)")  # fmt: skip
        return str(ctx.object_frame(self.obj, frames, self.obj._Ra.reshape(-1)))


class ObjectPointTask(PointTarget, ObjectTask):
    """Point to point (eq. 38-39, H₂ = [I₃ 0]): the object point follows a position target.

    e = p_ref − p (m, frame-0 axes); J = the translation rows of J_tsk.

    Timing: ``set_target(p, v)`` gives the reference at the step's start, p = p_ref(t_k), and its
    velocity v = ṗ_ref(t_k) (fed forward). The step asks J q̇ = v + gain (p − x)/dt, so with gain 1
    the object lands at p + v dt ≈ p_ref(t_k + dt) at the step's end: on a smooth reference the
    tracking error is ½ p̈_ref dt² (≈ 1e-5 m on the scenarios). Without v the object lags one step.
    """

    dim = 3
    unit = "m"
    default_name = "object_point"

    def __init__(
        self, obj: ObjectFrame, name: str | None = None, **options: Unpack[TaskOptions]
    ) -> None:
        super().__init__(obj, name, **options)
        self.target = obj.initial.translation.copy()
        self.target_velocity = np.zeros(3)

    # read in place by a compiled step: assigning them copies into them
    target = in_place("target", 3)
    """The object point's target position (m, frame-0 axes; assigning copies in place)."""
    target_velocity = in_place("target_velocity", 3)
    """The target's feed-forward velocity (m/s, frame-0 axes; assigning copies in place)."""

    def set_target(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Target position (m) and feed-forward velocity (m/s, default 0), frame-0 axes."""
        self.target = position  # (checked and copied in place: see ``in_place``)
        if velocity is None:
            self.target_velocity[:] = 0.0
        else:
            self.target_velocity = velocity

    # (its target interface: a point, qpctrl.tasks.target.PointTarget's)

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write the rows of H₂ (eq. 38-39 of 000): J = J_tsk's position rows, v* = v_ff + gain · (p_target − p)/dt."""
        obj = self.obj
        obj.update(chain)
        np.subtract(self.target, obj.position, out=self._error)
        J[:] = obj.J3
        np.multiply(self._error, self.gain / dt, out=v)
        v += self.target_velocity

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step (qpctrl.control.compiled): the target and its
        velocity, read in place; or why it has none."""
        reason = self.compiled_object(ctx)
        return reason or ctx.step.ObjectPointTask(
            target=self.target, target_velocity=self.target_velocity
        )


class PointOnPlaneTask(ObjectTask):
    """Point on plane (eq. 35-37, H₁ = [uᵀ 0]): the object point converges to the plane uᵀx = d.

    One row: e = d − uᵀp (m), J = uᵀ J_tsk[:3]. The plane may move and tilt along the trajectory
    (``set_plane`` with rates); the feed-forward is ḋ − u̇ᵀp.
    """

    dim = 1
    unit = "m"
    default_name = "point_on_plane"

    def __init__(
        self,
        obj: ObjectFrame,
        normal: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 1.0),
        offset: float | None = None,
        name: str | None = None,
        **options: Unpack[TaskOptions],
    ) -> None:
        super().__init__(obj, name, **options)
        #: [u; u̇; d; ḋ] in one buffer (the compiled step reads it in place)
        self.plane = np.zeros(8)
        self.normal = self.plane[:3]
        self.normal_rate = self.plane[3:6]
        u = self._unit(normal)
        self.set_plane(u, float(u @ obj.initial.translation) if offset is None else offset)

    def _unit(self, normal: np.ndarray | tuple[float, float, float]) -> np.ndarray:
        return unit_vector(normal, f"{self.name}.normal")

    @property
    def offset(self) -> float:
        """d of the plane uᵀx = d (m)."""
        return float(self.plane[6])

    @offset.setter
    def offset(self, value: float) -> None:
        self.plane[6] = value

    @property
    def offset_rate(self) -> float:
        """ḋ (m/s)."""
        return float(self.plane[7])

    @offset_rate.setter
    def offset_rate(self, value: float) -> None:
        self.plane[7] = value

    def set_plane(
        self,
        normal: np.ndarray,
        offset: float,
        normal_rate: np.ndarray | None = None,
        offset_rate: float = 0.0,
    ) -> None:
        """The plane {x : uᵀx = d} with u = normal/‖normal‖ and d = ``offset`` (m), and their rates."""
        self.normal[:] = self._unit(normal)
        d = float(offset)
        if not np.isfinite(d):
            raise ValueError(f"{self.name}.offset: expected a finite number, got {offset!r}")
        self.offset = d
        self.normal_rate[:] = (
            0.0
            if normal_rate is None
            else check_vector(normal_rate, (3,), f"{self.name}.normal_rate")
        )
        rate = float(offset_rate)
        if not np.isfinite(rate):
            raise ValueError(
                f"{self.name}.offset_rate: expected a finite number, got {offset_rate!r}"
            )
        self.offset_rate = rate

    def set_plane_through(self, normal: np.ndarray, point: np.ndarray) -> None:
        """The plane with this normal through this point."""
        u = self._unit(normal)
        self.set_plane(u, float(u @ check_vector(point, (3,), f"{self.name}.point")))

    # -- its target interface (qpctrl.tasks.target): a plane -------------------------------------
    target_kind = "plane"

    def goal(self) -> Plane:
        """The plane in force (a copy)."""
        return Plane(self.normal.copy(), self.offset)

    def set_goal(self, goal: Goal, velocity: np.ndarray | None = None) -> None:
        """:meth:`set_plane`: a :class:`~qpctrl.tasks.target.Plane` and its rate [u̇; ḋ] (4)."""
        plane = self._plane(goal)
        if velocity is None:
            self.set_plane(plane.normal, plane.offset)
            return
        rate = check_vector(velocity, (4,), f"{self.name}.plane_rate")
        self.set_plane(plane.normal, plane.offset, rate[:3], float(rate[3]))

    def follow(self, goal: Goal, dt: float, max_speed: float, max_turn: float) -> None:
        """The normal turned towards the goal's by at most ``max_turn`` · dt (rad) and the offset
        moved by at most ``max_speed`` · dt (m), their rates over dt fed forward."""
        plane = self._plane(goal)
        u = self.normal
        turn = shortest_turn(u, plane.normal)
        angle = float(np.linalg.norm(turn))
        shift = plane.offset - self.offset
        if angle <= STILL and abs(shift) <= STILL:  # there (the rates zeroed, the plane kept)
            if self.normal_rate.any() or self.offset_rate != 0.0:
                self.set_goal(plane)
            return
        normal = (
            plane.normal
            if angle <= max_turn * dt
            else pin.exp3(turn_limited(turn, max_turn * dt)) @ u
        )
        step = min(max(shift, -max_speed * dt), max_speed * dt)
        rate = np.concatenate(((normal - u) / dt, [step / dt]))
        self.set_goal(Plane.of(normal, self.offset + step), rate)

    def caught_up(self, goal: Goal) -> bool:
        """The normal within :data:`~qpctrl.tasks.target.CAUGHT_UP` rad of the goal's and the
        offset within as many m."""
        plane = self._plane(goal)
        turn = float(np.linalg.norm(shortest_turn(self.normal, plane.normal)))
        return turn < CAUGHT_UP and abs(plane.offset - self.offset) < CAUGHT_UP

    def distance_to(self, goal: Goal, point: np.ndarray) -> float:
        """m: the point's distance to the goal's plane."""
        return self._plane(goal).distance(point)

    def goal_of(self, placement: pin.SE3) -> Plane:
        """The plane through the placement's position with its z axis as the normal."""
        p = check_placement(placement, f"{self.name}.goal")
        return Plane.through(p.rotation[:, 2], p.translation, f"{self.name}.goal")

    def placement(self, near: np.ndarray) -> pin.SE3:
        """At the plane's point nearest ``near``, its z axis the normal."""
        return pin.SE3(frame_with_z(self.normal), self.goal().project(near))

    def _plane(self, goal: Goal) -> Plane:
        if not isinstance(goal, Plane):
            raise ValueError(
                f"{self.name}.goal: expected a plane (qpctrl.tasks.target.Plane), got "
                f"{type(goal).__name__}"
            )
        return goal

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write the row of H₁ (eq. 35-37 of 000): uᵀ J_tsk q̇ = v*, the plane's motion (u̇, ḋ) fed forward."""
        self.obj.update(chain)
        u = self.normal
        self._error[0] = self.offset - float(u @ self.obj.position)
        J[0] = u @ self.obj.J[:3]
        v[0] = (
            self.offset_rate
            - float(self.normal_rate @ self.obj.position)
            + self.gain / dt * self._error[0]
        )

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step (qpctrl.control.compiled): the plane [u; u̇; d; ḋ],
        read in place; or why it has none."""
        return self.compiled_object(ctx) or ctx.step.PointOnPlaneTask(plane=self.plane)


class ObjectPoseTask(ObjectTask):
    """The object's full pose (6 rows of J_tsk, eq. 30), for the passive-grasp model of 000 §5.3.

    e = [p_ref − p; R log₃(Rᵀ R_ref)] (m and rad, frame-0 axes), J = J_tsk.

    **Units.** Position and rotation are weighed in one unit through a characteristic length L
    (``length``, m): the rotation rows count L² times the position rows, so that the cost is
    w (‖J_p q̇ − v*_p‖² + L² ‖J_r q̇ − v*_r‖²) in (m/s)², a turn θ weighing as a displacement L θ,
    and :meth:`error_norm` is √(‖e_p‖² + L² ‖e_r‖²) (m). By default L is half the distance between
    the two contacts at the grasp (:attr:`~qpctrl.kinematics.ObjectFrame.half_width`: how far a
    hand moves when the object turns; 0.096 m on the NAO, 0.14 m for TALOS's 28 cm box), or
    :data:`DEFAULT_LENGTH` when the contacts coincide.

    **Priority of the position.** A hard pose task that conflicts with the limits (``on_conflict=
    "soften"``) first yields its rotation rows only (:attr:`~qpctrl.tasks.Task.yields`): the
    position stays an equality and the rotation goes as far as the limits (or the workspace's
    boundary) allow; the step's status then reads ``"softened: object_pose (rotation)"`` and the
    task's error keeps the rotation still to go. Only if even the position cannot hold is the whole
    task softened.
    """

    dim = 6
    default_name = "object_pose"
    yields: slice | None = slice(3, 6)
    yields_label = "rotation"

    def __init__(
        self,
        obj: ObjectFrame,
        name: str | None = None,
        length: float | None = None,
        **options: Unpack[TaskOptions],
    ) -> None:
        self.length = DEFAULT_LENGTH
        super().__init__(obj, name, **options)
        if length is None:
            length = obj.half_width if obj.half_width >= MIN_DEFAULT_LENGTH else DEFAULT_LENGTH
        self.length = LENGTH.check(length, f"{self.name}.length")
        #: [p_ref; R_ref column by column] of the target (the compiled step reads it in place)
        self.target_buffer = np.zeros(12)
        self.target = obj.initial.copy()
        self.target_velocity = np.zeros(6)

    @property
    def target(self) -> pin.SE3:
        """The target pose (a copy: set it with :meth:`set_target` or by assigning an SE3)."""
        return self._target.copy()

    @target.setter
    def target(self, placement: pin.SE3) -> None:
        self.put_target(placement.rotation, placement.translation)

    def put_target(self, rotation: np.ndarray, translation: np.ndarray) -> None:
        """The target pose from its rotation (3×3) and translation (3), taken as they are: no
        check (the trajectory's schedule's; :meth:`set_target` checks)."""
        self._target = pin.SE3(rotation, translation)
        self.target_buffer[:3] = translation
        self.target_buffer[3:] = rotation.reshape(-1, order="F")  # as pinocchio holds it

    def configure(
        self,
        priority: Priority | None = None,
        weight: float | np.ndarray | None = None,
        gain: float | None = None,
        lm_damping: float | None = None,
        sr_damping: float | None = None,
        length: float | None = None,
    ) -> ObjectPoseTask:
        """:meth:`Task.configure`, and the characteristic length L (m)."""
        super().configure(priority, weight, gain, lm_damping, sr_damping)
        if length is not None:
            self.length = LENGTH.check(length, f"{self.name}.length")
            Prioritised.revision += 1
        return self

    def row_weights(self) -> np.ndarray:
        """The weight of each row: ``weight``, the rotation rows' times L²."""
        w = super().row_weights()
        w[3:] *= self.length * self.length
        return w

    def error_norm(self) -> float:
        """√(‖e_p‖² + L² ‖e_r‖²) (m): the position error and the rotation's, as a length."""
        e = self._error
        return math.sqrt(float(e[:3] @ e[:3]) + self.length**2 * float(e[3:] @ e[3:]))

    def error_parts(self) -> list[tuple[str, slice, str]]:
        """The pose error's parts: position (m) and rotation (rad)."""
        return [("position", slice(0, 3), "m"), ("rotation", slice(3, 6), "rad")]

    def set_target(self, placement: pin.SE3, velocity: np.ndarray | None = None) -> None:
        """Target pose and feed-forward twist [v; ω] (frame-0 axes, at the object point)."""
        if not isinstance(placement, pin.SE3):
            raise ValueError(
                f"{self.name}.target: expected a pinocchio.SE3, got {type(placement).__name__}"
            )
        check_vector(placement.homogeneous, (4, 4), f"{self.name}.target")
        self.target = placement.copy()
        self.target_velocity[:] = (
            0.0
            if velocity is None
            else check_vector(velocity, (6,), f"{self.name}.target_velocity")
        )

    # -- its target interface (qpctrl.tasks.target): a pose --------------------------------------
    target_kind = "pose"

    def goal(self) -> pin.SE3:
        """A copy of the target pose."""
        return self.target

    def set_goal(self, goal: Goal, velocity: np.ndarray | None = None) -> None:
        """:meth:`set_target`: a pinocchio.SE3 and its twist [v; ω] (6)."""
        self.set_target(goal, velocity)

    def follow(self, goal: Goal, dt: float, max_speed: float, max_turn: float) -> None:
        """At most ``max_speed`` · dt towards the goal's position (m) and ``max_turn`` · dt
        towards its rotation (rad, about a world axis), that step's twist over dt fed forward."""
        g = check_placement(goal, f"{self.name}.goal")
        cur = self._target
        d = g.translation - cur.translation
        w = pin.log3(g.rotation @ cur.rotation.T)
        step, turn = limited(d, max_speed * dt), turn_limited(w, max_turn * dt)
        still = float(np.linalg.norm(d)) <= STILL and float(np.linalg.norm(w)) <= STILL
        self.set_target(pin.SE3(pin.exp3(turn) @ cur.rotation, cur.translation + step),
                        None if still else np.concatenate((step, turn)) / dt)  # fmt: skip

    def caught_up(self, goal: Goal) -> bool:
        """The target within :data:`~qpctrl.tasks.target.CAUGHT_UP` m and rad of ``goal``."""
        g = check_placement(goal, f"{self.name}.goal")
        cur = self._target
        turn = float(np.linalg.norm(pin.log3(g.rotation @ cur.rotation.T)))
        gap = float(np.linalg.norm(cur.translation - g.translation))
        return gap < CAUGHT_UP and turn < CAUGHT_UP

    def distance_to(self, goal: Goal, point: np.ndarray) -> float:
        """m: the point's distance to the goal's position."""
        g = check_placement(goal, f"{self.name}.goal")
        return float(np.linalg.norm(g.translation - point))

    def goal_of(self, placement: pin.SE3) -> pin.SE3:
        """The placement itself (a copy)."""
        return check_placement(placement, f"{self.name}.goal").copy()

    def placement(self, near: np.ndarray) -> pin.SE3:
        """The target pose."""
        return self.target

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write the 6-D rows: the position error and the rotation's (log₃, frame-0 axes), the rotation rows weighed through ``length``."""
        self.obj.update(chain)
        R = self.obj.rotation
        target = self._target
        self._error[:3] = target.translation - self.obj.position
        self._error[3:] = R @ pin.log3(R.T @ target.rotation)
        J[:] = self.obj.J
        np.multiply(self._error, self.gain / dt, out=v)
        v += self.target_velocity

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step (qpctrl.control.compiled): the target [p; R by
        columns] and its twist, read in place; or why it has none."""
        reason = self.compiled_object(ctx)
        return reason or ctx.step.ObjectPoseTask(
            target=self.target_buffer, target_velocity=self.target_velocity
        )


# -- the scenario kinds (qpctrl.terms): the object point, the point on a plane, the object's pose --
#: the object point's offsets (m) and the pose's rotation vectors (rad) from the start
_WAYPOINT = (
    Field("duration", DURATION.check, 1.0, "the move's duration (s)"),
    Field("hold", HOLD.check, 0.0, "the hold after the move (s)"),
    Field("profile", Choice(PROFILES).check, "min_jerk", "min_jerk, linear or step"),
)
_OPTIONS = (
    Field("gain", GAIN.check, 1.0, "the fraction of the error corrected per step"),
    Field("lm_damping", LM_DAMPING.check, 0.0, "Levenberg-Marquardt μ = lm_damping · w · ‖e‖²"),
    Field("sr_damping", SR_DAMPING_RANGE.check, SR_DAMPING, "singularity-robust μ = k · w · ‖e‖"),
)
#: an object pose task's ``length`` in a scenario: 0 for the task's default
TASK_LENGTH = Range(
    0.0, 1e3, unit="m", meaning="0 for the default, else the object pose's characteristic length"
)


def _options(spec: TermSpec) -> TaskOptions:
    v = spec.values
    return {
        "gain": v["gain"],
        "weight": spec.weight,
        "priority": cast(Priority, spec.priority),
        "lm_damping": v["lm_damping"],
        "sr_damping": v["sr_damping"],
    }


def _segments(spec: TermSpec, points: list[np.ndarray]) -> Trajectory:
    """The waypoints' moves between ``points`` (the start first), each a segment and its hold."""
    w = spec.waypoints
    return Trajectory(
        [
            Segment(points[i], points[i + 1], w[i]["duration"], w[i]["hold"], w[i]["profile"])
            for i in range(len(w))
        ]
    )


def _build_point(ctx: BuildContext, spec: TermSpec) -> Built:
    """The object point through the waypoints' offsets from its start (eq. 38-39)."""
    obj = ctx.object_frame()
    p0 = obj.initial.translation.copy()
    task = ObjectPointTask(obj, name=spec.name, **_options(spec))
    traj = _segments(spec, [p0] + [p0 + np.array(w["offset"]) for w in spec.waypoints])
    # the reference sampled straight into the arrays the task (and a compiled step) reads: what
    # set_target copies there, without its checks (a trajectory of checked waypoints is finite)
    target, velocity = task.target, task.target_velocity  # (the arrays themselves)

    def schedule(t: float) -> None:
        traj.sample(t, target, velocity)

    return Built(task, schedule, traj)


def _build_plane(ctx: BuildContext, spec: TermSpec) -> Built:
    """The object point on a plane whose normal and height (from the start point, along the
    normal) the waypoints move (eq. 35-36)."""
    obj = ctx.object_frame()
    p0 = obj.initial.translation.copy()
    first = np.array(spec.waypoints[0]["normal"])
    planes = [np.concatenate((first, [0.0]))]
    planes += [np.concatenate((np.array(w["normal"]), [w["height"]])) for w in spec.waypoints]
    traj = _segments(spec, planes)
    plane = PointOnPlaneTask(obj, normal=first, name=spec.name, **_options(spec))
    x, xd = np.zeros(4), np.zeros(4)
    px, py, pz = (float(c) for c in p0)
    buffer = plane.plane  # [u; u̇; d; ḋ], what set_plane writes (and a compiled step reads)

    def schedule(t: float) -> None:
        # set_plane's values, without its checks (a trajectory of checked normals, none zero)
        traj.sample(t, x, xd)
        a, b, c, height = x.tolist()
        ad, bd, cd, height_rate = xd.tolist()
        norm = math.sqrt(a * a + b * b + c * c)
        a, b, c = a / norm, b / norm, c / norm
        along = a * ad + b * bd + c * cd
        # u̇ = (I − u uᵀ) ṅ / ‖n‖ for u = n/‖n‖
        ad, bd, cd = (ad - a * along) / norm, (bd - b * along) / norm, (cd - c * along) / norm
        # d = uᵀp₀ + height: its rate follows the tilt of u and the height's own rate
        buffer[:] = (a, b, c, ad, bd, cd, a * px + b * py + c * pz + height,
                     ad * px + bd * py + cd * pz + height_rate)  # fmt: skip

    return Built(plane, schedule, traj)


def rotvec_rate(r: np.ndarray, rdot: np.ndarray) -> np.ndarray:
    """ω (frame-0 axes, before the start rotation) of R(t) = exp(r(t)): ω = J_l(r) ṙ."""
    return np.asarray(pin.Jexp3(r).T @ rdot) if np.linalg.norm(r) > 0 else rdot.copy()


def _build_pose(ctx: BuildContext, spec: TermSpec) -> Built:
    """The object's pose through the waypoints' offsets and rotation vectors from its start."""
    obj = ctx.object_frame()
    p0 = obj.initial.translation.copy()
    R0 = obj.initial.rotation.copy()
    poses = [np.zeros(6)] + [np.concatenate((w["offset"], w["rotation"])) for w in spec.waypoints]
    traj = _segments(spec, poses)
    length = spec.values["length"] or None
    pose = ObjectPoseTask(obj, name=spec.name, length=length, **_options(spec))
    x, xd = np.zeros(6), np.zeros(6)
    twist = pose.target_velocity  # (written in place: what set_target copies there)

    def schedule(t: float) -> None:
        # set_target's values, without its checks (a trajectory of checked waypoints is finite)
        traj.sample(t, x, xd)
        r = x[3:]
        R = pin.exp3(r) @ R0
        twist[:3] = xd[:3]
        twist[3:] = pin.Jexp3(r).T @ xd[3:]  # (rotvec_rate's ω; J(0) = I)
        pose.put_target(R, p0 + x[:3])

    return Built(pose, schedule, traj)


_OFFSET = Field("offset", check_vector3(OFFSET), (0.0, 0.0, 0.0), "m, from the start object point")
POINT_TO_POINT = register(
    TermKind(
        "point_to_point", "task", ObjectPointTask,
        "the object point through offsets from its start (000 eq. 38-39)",
        _OPTIONS, _build_point, waypoint_fields=(*_WAYPOINT, _OFFSET), target="point",
        object_task=True, label="object_point",
    )
)  # fmt: skip
POINT_ON_PLANE = register(
    TermKind(
        "point_on_plane", "task", PointOnPlaneTask,
        "the object point on a plane the waypoints tilt and raise (000 eq. 35-36)",
        _OPTIONS, _build_plane,
        waypoint_fields=(
            *_WAYPOINT,
            Field("normal", check_normal, (0.0, 0.0, 1.0), "the plane's normal (base frame)"),
            Field("height", OFFSET.check, 0.0, "m, the plane's offset along it from the start point"),
        ),
        target="plane", object_task=True,
    )
)  # fmt: skip
OBJECT_POSE = register(
    TermKind(
        "object_pose", "task", ObjectPoseTask,
        "the object's pose: offsets and rotation vectors from its start (000 §5.3)",
        (*_OPTIONS, Field("length", TASK_LENGTH.check, 0.0, "m, the characteristic length L (0: default)")),
        _build_pose,
        waypoint_fields=(
            *_WAYPOINT, _OFFSET,
            Field("rotation", check_vector3(ANGLE), (0.0, 0.0, 0.0), "rad, a rotation vector from the start"),
        ),
        target="pose", object_task=True,
    )
)  # fmt: skip
