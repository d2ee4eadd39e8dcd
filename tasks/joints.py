"""Joint-space tasks: the joint-limit criterion Z of 000 §5.2, posture, damping."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from qpctrl.checks import Choice, Range, check_vector, in_place, shorten
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot
from qpctrl.priority import setting
from qpctrl.terms import (
    BuildContext,
    Built,
    Field,
    TermKind,
    TermSpec,
    check_joint_table,
    check_name_list,
    register,
)

from .base import GAIN, LM_DAMPING, Priority, Task
from .target import CAUGHT_UP, Goal

#: the steep criterion's zone: the fraction of a joint's range, next to each limit, where it acts
ZONE = Range(0.0, 0.5, low_open=True)
#: the joint-limit criteria (see :class:`JointLimitCriterion`)
CRITERIA = Choice(("steep", "classic"))
#: the largest joint step the criterion asks for in one control step (rad)
CRITERION_STEP = Range(0.0, 0.1, low_open=True, unit="rad")


class JointLimitCriterion(Task):
    """Keep the joints away from their limits: the optimisation term Z of 000 eq. (33) (§5.2,
    Fig. 4-8), Z = −α ∇φ(q). 000 does not give φ; two are offered (Δ = q_max − q_min, q̄ the
    middle of the range):

    - ``kind="steep"`` (default), built on the criterion of Zghal, Dubey & Euler (ICRA 1990),
      z_i(q) = Δ_i² / (4 (q_max,i − q_i)(q_i − q_min,i)), 1 at the middle and unbounded at a
      limit, z_i' = Δ_i² (2q_i − q_max,i − q_min,i) / (4 (q_max,i − q_i)² (q_i − q_min,i)²), made
      to act only within ``zone`` · Δ_i of a limit: with e_i the zone's edge on the joint's side,
      φ(q) = Σ_{i in its zone} z_i(q) − z_i(e_i) − z_i'(e_i)(q_i − e_i) (zero, with a zero
      slope, at the edge: C¹ and convex). Its gradient is dominated by the joint nearest a limit,
      so that after the projection P of eq. (34) the step still moves that joint away from its
      limit (P's diagonal is ≥ 0), and it asks for no motion while every joint is clear of its
      limits. The classic criterion weighs every joint's distance from its middle alike: on the NAO
      the projected sum drives the joint nearest its limit further in (in ``point_to_point_limits``,
      gain 0.5 and max_step 0.02: LElbowRoll 0.0780 rad beyond its limit with it unguarded,
      0.0523 rad with the plain pseudoinverse; the steep one keeps it 0.0413 rad inside).
    - ``kind="classic"`` (Liégeois 1977): φ(q) = Σ_i ((q_i − q̄_i)/Δ_i)², ∇φ = 2 (q − q̄)/Δ².

    The gain: the step asked for is a Newton step for the fraction ``gain`` of φ (whose least value
    is 0): Z dt = −gain φ ∇φ / ‖∇φ‖²,
    so that its size does not depend on the criterion's scale, capped at ``max_step`` rad on any
    joint (the steep gradient is unbounded at a limit). The reference law projects Z into the null
    space of H J_ext; where the projected term would move a joint within ``guard`` rad of a limit
    towards that limit it is dropped for the step (:attr:`toward`: −1 near the lower limit, +1 near
    the upper, 0 elsewhere), so it never makes a small margin smaller than the pseudoinverse's
    step does. In the QP it is the secondary cost ``weight`` · ‖q̇ − Z‖² (rows J = I, v* = Z).
    """

    secondary = True
    priorities = ("soft",)
    unit = "1/rad"

    def __init__(
        self,
        robot: Robot,
        name: str = "joint_limit_criterion",
        gain: float = 0.3,
        weight: float | np.ndarray = 1e-3,
        joints: Sequence[str] | None = None,
        kind: str = "steep",
        max_step: float = 0.01,
        zone: float = 0.2,
        guard: bool = True,
    ) -> None:
        self.dim = robot.nq
        super().__init__(name, gain, weight, "soft")
        self.kind = CRITERIA.check(kind, f"{name}.kind")
        self.max_step = CRITERION_STEP.check(max_step, f"{name}.max_step")
        self.zone = ZONE.check(zone, f"{name}.zone")
        if not isinstance(guard, bool):
            raise ValueError(f"{name}.guard: expected True or False, got {guard!r}")
        self.guard = guard
        lo, hi = robot.lower, robot.upper
        span = hi - lo
        self.bounded = np.isfinite(span) & (span > 0.0)
        if joints is not None:
            mask = np.zeros(robot.nq, dtype=bool)
            mask[list(robot.joint_indices(joints, f"{name}.joints"))] = True
            self.bounded &= mask
        self.lower = np.where(self.bounded, lo, -1.0)
        self.upper = np.where(self.bounded, hi, 1.0)
        self.middle = 0.5 * (self.lower + self.upper) * self.bounded
        self.span = np.where(self.bounded, span, 1.0)
        self.scale = np.where(self.bounded, 2.0 / np.square(self.span), 0.0)  # classic: 2/Δ²
        self.Z = np.zeros(robot.nq)
        self._g = np.zeros(robot.nq)

    # the settings a compiled step holds: a change tells it to read them again
    kind = setting("kind", CRITERIA.check)
    """``"steep"`` (default: Zghal, Dubey & Euler's criterion, acting within ``zone`` of each limit) or ``"classic"`` (Liégeois' Σ((q − q̄)/Δ)²)."""
    zone = setting("zone", ZONE.check)
    """The fraction of each joint's range, at each limit, where the steep criterion acts (0.2: within 20 %)."""
    max_step = setting("max_step", CRITERION_STEP.check)
    """The most the criterion's step asks of any joint in one step (rad)."""

    def _zghal(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Zghal's terms Δ²/(4(q_max − q)(q − q_min)) and their derivatives, per joint."""
        above, below = self.upper - q, q - self.lower
        value = np.square(self.span) / (4.0 * above * below)
        slope = np.square(self.span) * (2.0 * q - self.upper - self.lower)
        slope /= 4.0 * np.square(above) * np.square(below)
        return value, slope

    def value(self, q: np.ndarray) -> float:
        """φ(q) (inf at or beyond a limit for the steep criterion)."""
        q = np.asarray(q, dtype=float)
        if self.kind == "classic":
            return float(0.5 * np.sum(self.scale * np.square(q - self.middle)))
        if np.any(self.bounded & ((q >= self.upper) | (q <= self.lower))):
            return math.inf
        value, _ = self._zghal(q)
        edge = np.where(q > self.middle, self.upper - self.zone * self.span,
                        self.lower + self.zone * self.span)  # fmt: skip
        at, slope = self._zghal(edge)
        inside = self.bounded & (np.abs(q - self.middle) > np.abs(edge - self.middle))
        return float(np.sum(np.where(inside, value - at - slope * (q - edge), 0.0)))

    def gradient(self, q: np.ndarray) -> np.ndarray:
        """∇φ(q) (see the class docstring); at or beyond a limit the steep one is taken at
        1e-6 rad inside it, pointing back inside."""
        q = np.asarray(q, dtype=float)
        if self.kind == "classic":
            return np.asarray(self.scale * (q - self.middle))
        qc = np.clip(q, self.lower + 1e-6, self.upper - 1e-6)
        _, slope = self._zghal(qc)
        edge = np.where(qc > self.middle, self.upper - self.zone * self.span,
                        self.lower + self.zone * self.span)  # fmt: skip
        _, at = self._zghal(edge)
        inside = self.bounded & (np.abs(qc - self.middle) > np.abs(edge - self.middle))
        return np.asarray(np.where(inside, slope - at, 0.0))

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write the criterion's rows: J = I and v* the Newton step (at most :attr:`max_step`) along −∇φ (Z of 000 §5.2)."""
        q = chain.q
        g = self._g
        g[:] = self.gradient(q)
        np.negative(g, out=self._error)  # e = −∇φ
        norm2 = float(g @ g)
        excess = max(0.0, self.value(q)) if norm2 > 0.0 else 0.0
        if not math.isfinite(excess):
            excess = 1.0 / self.gain  # beyond a limit: the capped step
        step = self.gain * excess / norm2 if norm2 > 0.0 else 0.0
        np.multiply(self._error, step, out=self.Z)  # the joint step Z dt
        biggest = float(np.abs(self.Z).max(initial=0.0))
        if biggest > self.max_step:
            self.Z *= self.max_step / biggest
        self.Z /= dt
        v[:] = self.Z
        J[:] = 0.0
        np.fill_diagonal(J, 1.0)

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step (qpctrl.control.compiled): the arrays per joint (read
        in place, Z written there) and the settings ``kind``, ``zone`` and ``max_step``."""
        return ctx.step.JointLimitCriterion(
            lower=self.lower, upper=self.upper, middle=self.middle, span=self.span,
            scale=self.scale, bounded=self.bounded.astype(float), Z=self.Z,
            steep=self.kind == "steep", zone=float(self.zone), max_step=float(self.max_step),
        )  # fmt: skip


class PostureTask(Task):
    """q̇ = gain (q_ref − q) / dt on all (or some) joints."""

    unit = "rad"

    def __init__(
        self,
        robot: Robot,
        target: np.ndarray | None = None,
        name: str = "posture",
        gain: float = 0.1,
        weight: float | np.ndarray = 1e-3,
        priority: Priority = "soft",
        joints: Sequence[str] | None = None,
        lm_damping: float = 0.0,
    ) -> None:
        self.index = np.array(
            robot.joint_indices(joints, f"{name}.joints", sort=False)
            if joints is not None
            else range(robot.nq),
            dtype=int,
        )
        self.dim = len(self.index)
        super().__init__(name, gain, weight, priority, lm_damping)
        self.nq = robot.nq
        # (checked and copied by the in-place property)
        self.target = robot.q_grasp[self.index] if target is None else target

    target = in_place("target", "dim")  # read in place by a compiled step
    """The joints' target configuration (rad; assigning copies into the array a compiled step reads)."""

    def set_target(self, target: np.ndarray) -> None:
        """Set the joints' target configuration (rad), checked and copied in place."""
        self.target = target  # (checked and copied in place)

    # -- its target interface (qpctrl.tasks.target): joint values --------------------------------
    target_kind = "joints"

    def goal(self) -> np.ndarray:
        """A copy of the target values of the task's joints (rad)."""
        return np.array(self.target)

    def set_goal(self, goal: Goal, velocity: np.ndarray | None = None) -> None:
        """:meth:`set_target`; a posture task has no feed-forward (``velocity`` must be None)."""
        if velocity is not None:
            raise ValueError(
                f"{self.name}.target_velocity: a posture task feeds no velocity forward (its rows "
                f"are q̇ = gain (q_ref − q)/dt); expected none, got {shorten(np.asarray(velocity).tolist())}"
            )
        self.set_target(check_vector(goal, (self.dim,), f"{self.name}.target"))

    def follow(self, goal: Goal, dt: float, max_speed: float, max_turn: float) -> None:
        """Each joint's target at most ``max_turn`` · dt (rad) nearer ``goal`` (the step scaled as
        a whole: the largest joint's at that bound), without a feed-forward (the task has none)."""
        d = check_vector(goal, (self.dim,), f"{self.name}.goal") - self.target
        biggest = float(np.abs(d).max(initial=0.0))
        limit = max_turn * dt
        self.set_target(self.target + (d if biggest <= limit else d * (limit / biggest)))

    def caught_up(self, goal: Goal) -> bool:
        """Every joint's target within :data:`~qpctrl.tasks.target.CAUGHT_UP` rad of ``goal``."""
        d = check_vector(goal, (self.dim,), f"{self.name}.goal") - self.target
        return float(np.abs(d).max(initial=0.0)) < CAUGHT_UP

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write the rows: J selects the task's joints, v* = gain · (q_target − q) / dt."""
        np.subtract(self.target, chain.q[self.index], out=self._error)
        J[:] = 0.0
        J[np.arange(self.dim), self.index] = 1.0
        np.multiply(self._error, self.gain / dt, out=v)

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step (qpctrl.control.compiled): the target (read in place)
        and the joints' indices."""
        return ctx.step.PostureTask(target=self.target, index=[int(i) for i in self.index])


class DampingTask(Task):
    """Regularisation ``weight`` · ‖q̇‖² (rows J = I, v* = 0)."""

    priorities = ("soft",)
    unit = "rad"

    def __init__(self, robot: Robot, name: str = "damping", weight: float = 1e-6) -> None:
        self.dim = robot.nq
        super().__init__(name, 0.0, weight, "soft")

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write the rows: J = I, v* = 0 (the cost ``weight`` · ‖q̇‖²)."""
        J[:] = 0.0
        np.fill_diagonal(J, 1.0)
        v[:] = 0.0

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step (qpctrl.control.compiled): nothing of its own."""
        return ctx.step.DampingTask()


# -- the scenario kinds (qpctrl.terms) ---------------------------------------------------------------
#: a joint value in a scenario (rad, or m for a prismatic joint)
JOINT_VALUE = Range(-1e3, 1e3, unit="rad, or m for a prismatic joint")


def _joints(ctx: BuildContext, spec: TermSpec) -> list[str] | None:
    names = spec.values.get("joints")
    if names is None:
        return None
    robot: Robot = ctx.robot
    robot.joint_indices(list(names), f"{spec.where}.joints", sort=False)  # (named in errors)
    return list(names)


def _build_posture(ctx: BuildContext, spec: TermSpec) -> Built:
    """Joints toward target values: the table's, the start's for the joints it does not name."""
    robot: Robot = ctx.robot
    target = robot.q_grasp.copy()
    for key, value in spec.values["target"].items():
        target[robot.joint_index(key, f"{spec.where}.target")] = value
    task = PostureTask(robot, name=spec.name, gain=spec.values["gain"], weight=spec.weight,
                       priority="hard" if spec.priority == "hard" else "soft",
                       joints=_joints(ctx, spec), lm_damping=spec.values["lm_damping"])  # fmt: skip
    task.set_target(target[task.index])
    return Built(task)


def _build_damping(ctx: BuildContext, spec: TermSpec) -> Built:
    return Built(DampingTask(ctx.robot, name=spec.name, weight=spec.weight))


def _build_criterion(ctx: BuildContext, spec: TermSpec) -> Built:
    v = spec.values
    return Built(JointLimitCriterion(ctx.robot, name=spec.name, gain=v["gain"], weight=spec.weight,
                                     joints=_joints(ctx, spec), kind=v["kind"],
                                     max_step=v["max_step"], zone=v["zone"]))  # fmt: skip


_JOINTS = Field("joints", check_name_list, None, "the joints it acts on (default: all)")
POSTURE = register(
    TermKind(
        "posture", "task", PostureTask, "joints toward target values (others: their start values)",
        (Field("target", check_joint_table(JOINT_VALUE), {}, "joint name → value (rad)"),
         _JOINTS, Field("gain", GAIN.check, 0.1, "the fraction of the error corrected per step"),
         Field("lm_damping", LM_DAMPING.check, 0.0, "Levenberg-Marquardt damping")),
        _build_posture, weight=1e-3, target="joints",
    )
)  # fmt: skip
DAMPING = register(
    TermKind(
        "damping",
        "task",
        DampingTask,
        "the cost weight · ‖q̇‖² (a regularisation)",
        (),
        _build_damping,
        weight=1e-6,
        priorities=("soft",),
        acceleration="the cost weight · ‖q̈ + K_d q̇‖² (the PD's form: its error is 0)",
    )
)
JOINT_LIMIT_CRITERION = register(
    TermKind(
        "joint_limit_criterion", "task", JointLimitCriterion,
        "joints kept away from their limits: Z of 000 eq. (33), §5.2",
        (_JOINTS, Field("gain", GAIN.check, 0.3, "the fraction of the criterion's excess per step"),
         Field("kind", CRITERIA.check, "steep", "steep or classic"),
         Field("max_step", CRITERION_STEP.check, 0.01, "the largest joint step asked (rad)"),
         Field("zone", ZONE.check, 0.2, "the fraction of a range, next to each limit, where it acts")),
        _build_criterion, weight=1e-3, priorities=("soft",),
        acceleration="",  # e = −∇φ is no x_ref − x (ė ≠ −J q̇); the torque QP holds the limits
    )
)  # fmt: skip
