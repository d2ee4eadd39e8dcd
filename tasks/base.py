"""The task interface: a Jacobian, a desired velocity, a gain, and a priority and weight.

A task of dimension m contributes rows J (m × n) and a desired velocity v* (m) to the QP in the joint
velocities q̇ of the whole closed chain:

    v* = v_ff + (gain / dt) · e,   e = x_ref − x   (the task error, in the task's coordinates)

``gain`` ∈ [0, 1] is the fraction of the error corrected in one step (as in Pink); ``v_ff`` is the
reference's feed-forward velocity. Priorities are those of every term of the QP
(:mod:`qpctrl.priority`): a ``"hard"`` task is the equality J q̇ = v*, a ``"soft"`` one the cost
``weight`` · ‖J q̇ − v*‖²; ``weight`` may be a number or one per row.

``lm_damping`` (≥ 0) adds the Levenberg-Marquardt term μ‖q̇‖², μ = lm_damping · eᵀ W e, to the cost of a
soft task (as Pink's tasks do): negligible near the target, it grows with the error, so a target out
of reach gives a damped, steady least-squares motion instead of q̇ jumping between its bounds.

``sr_damping`` k (≥ 0, in the task's unit per rad², default :data:`SR_DAMPING` = 0.01) adds the
singularity-robust term μ_s = k √(w_max eᵀWe) (= k w ‖e‖ for one weight w) to μ: Levenberg-Marquardt
damping linear in the error (Fan & Yuan 2005; Sugihara 2011 keeps a constant bias for the same
reason), on by default. Why linear: where the closed chain's task Jacobian J N (N spanning the
closure's null space) loses rank, at a fold of the task map such as the workspace's boundary, a
target beyond the fold leaves an error e along the lost direction; along it x(s) ≈ x_f − ½κs²
(κ the fold's curvature, task unit per rad²) and the damped step s ← s + g e σ/(σ² + μ/w), σ = −κs,
maps s to s (1 − g κ e w/μ) near the fold: it converges iff μ/w > g κ ‖e‖ / 2, and else flips sign
every step between the bounds (the NAO's 5-DOF arms dragged to their reach: q̇ at ±8.3 rad/s for
ever). A term in ‖e‖² (``lm_damping``) meets that only for errors above κ/(2 lm_damping), centimetres;
one in ‖e‖ meets it at every error once k > g κ / 2. On the NAO, 80 fast drags to the edge of its
reach (random goals 6 cm away, the browser UI's settings) needed k between 1e-3 and 3e-3 m/rad² to
settle (κ ≤ 6e-3 m/rad²); 0.01 leaves a factor 3 and settles all 80 (without it 20 of 40 chatter
with ``lm_damping`` 0, 2 of 40 with 0.1). Its price is a lag of k ‖e‖/σ² of each step on a soft task
(σ its singular value along the motion): nothing for a target fed forward (e ≈ ½ p̈ dt²), 0.4 % on
the benchmark, which aims at p_ref(t + dt) without a velocity so that e is a whole step (its object
error 1.2e-6 → 3.3e-6 m); at rest (e → 0) it vanishes and the target is reached exactly. Relative to
the weight, it acts the same on a task softened at weight 1000 as at weight 1. A hard task is an
equality and gets none: the controller's trust region bounds its step (``max_step``). The arms' own
σ_min need no barrier for this (within the joint limits they stayed ≥ 0.010 in those drags, 0.017
and 0.036 at the issue's goal, the same with or without the damping); the
:class:`~qpctrl.constraints.SingularityBarrier` keeps a larger floor when asked
(``controller.singularity_barrier``), at the price of reach.

The bound k > g κ / 2 depends on the fold's curvature κ, which varies along the reach: on targets
far out of reach (a plane 0.39 m below the NAO's hands, points 0.3-0.6 m away) 0.01 was not enough
and the arms flipped between their bounds. The controller therefore scales μ by an adaptive factor
ν ≥ 1 that grows where a step overshot or reversed the last one and fades back to 1
(:meth:`qpctrl.control.Controller._adapt`, ``adaptive_damping``, on by default).
"""

from __future__ import annotations

from dataclasses import replace
from typing import ClassVar, TypedDict

import numpy as np
import pinocchio as pin

from qpctrl.checks import DAMPINGS, Range
from qpctrl.kinematics import ClosedChain
from qpctrl.priority import Prioritised, Priority

from .target import Goal

__all__ = [
    "GAIN",
    "LM_DAMPING",
    "SR_DAMPING",
    "SR_DAMPING_RANGE",
    "Priority",
    "Task",
    "TaskOptions",
]

#: a task's gain: the fraction of its error corrected in one step
GAIN = Range(0.0, 1.0, meaning="the fraction of the error corrected per step")
#: a task's Levenberg-Marquardt damping (the dampings' range, qpctrl.checks.DAMPINGS)
LM_DAMPING = replace(DAMPINGS, unit="1/task unit²")
#: a task's singularity-robust damping k (μ_s = k w ‖e‖)
SR_DAMPING_RANGE = replace(DAMPINGS, unit="task unit per rad²")
#: its default: 3× the largest k the NAO's reach needed (see the module's docstring)
SR_DAMPING = 1e-2


class TaskOptions(TypedDict, total=False):
    """The keyword options every task takes (see :class:`Task`)."""

    gain: float
    weight: float | np.ndarray
    priority: Priority
    lm_damping: float
    sr_damping: float


class Task(Prioritised):
    """Base class. Subclasses set ``dim`` and ``unit`` and implement :meth:`fill`."""

    dim: int = 0
    #: the reference law (eq. 33) uses a task with ``secondary = True`` as its null-space term Z.
    secondary: bool = False
    #: the unit of the error's rows (for a mixed error, see :meth:`error_parts`)
    unit: str = ""
    #: the rows a hard task gives up first when it conflicts with the limits (``on_conflict=
    #: "soften"``): the controller moves them to the cost and keeps the others as equalities, before
    #: it softens the whole task (None: all at once). :class:`~qpctrl.tasks.ObjectPoseTask`'s
    #: rotation rows: the position is held and the rotation goes as far as the limits let it.
    yields: slice | None = None
    #: the part named in the step's status when only :attr:`yields` was softened
    yields_label: str = ""
    #: set by the controller while a conflict has this task's :attr:`yields` rows in the cost
    yielded: bool = False

    def __init__(
        self,
        name: str,
        gain: float = 1.0,
        weight: float | np.ndarray = 1.0,
        priority: Priority = "soft",
        lm_damping: float = 0.0,
        sr_damping: float = SR_DAMPING,
    ) -> None:
        self._set_priority(name, priority, weight)
        self.gain = GAIN.check(gain, f"{name}.gain")
        self.lm_damping = LM_DAMPING.check(lm_damping, f"{name}.lm_damping")
        self.sr_damping = SR_DAMPING_RANGE.check(sr_damping, f"{name}.sr_damping")
        self._error = np.zeros(self.dim)

    @property
    def gain(self) -> float:
        """The fraction of the error corrected in one step."""
        return self._gain

    @gain.setter
    def gain(self, value: float) -> None:
        self._gain = GAIN.check(value, f"{self.name}.gain")
        Prioritised.parameters += 1

    def configure(
        self,
        priority: Priority | None = None,
        weight: float | np.ndarray | None = None,
        gain: float | None = None,
        lm_damping: float | None = None,
        sr_damping: float | None = None,
    ) -> Task:
        """Change the priority, weight, gain, LM or singularity-robust damping (PlaCo's
        ``configure``); returns the task."""
        super().configure(priority, weight)
        if gain is not None:
            self.gain = GAIN.check(gain, f"{self.name}.gain")
        if lm_damping is not None:
            self.lm_damping = LM_DAMPING.check(lm_damping, f"{self.name}.lm_damping")
            Prioritised.revision += 1
        if sr_damping is not None:
            self.sr_damping = SR_DAMPING_RANGE.check(sr_damping, f"{self.name}.sr_damping")
            Prioritised.revision += 1
        return self

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write this step's rows: J (dim × n) and v* (dim), from ``chain`` (already updated)."""
        raise NotImplementedError

    @property
    def error(self) -> np.ndarray:
        """The error e = x_ref − x found by the last :meth:`fill`."""
        return self._error

    def error_norm(self) -> float:
        """‖e‖ of the last :meth:`fill` (in the task's ``unit``)."""
        return float(np.sqrt(self._error @ self._error))

    def error_parts(self) -> list[tuple[str, slice, str]]:
        """(label, rows, unit) of the error's parts: one part in ``unit`` unless a task mixes units."""
        return [("", slice(0, self.dim), self.unit)]

    # -- the target interface (qpctrl.tasks.target): a task with a target overrides these --------
    #: the kind of its target ("point", "pose", "plane", "joints", "orientation"; "" for none), as
    #: its scenario kind's ``TermKind.target`` (:mod:`qpctrl.tasks.target` has the forms)
    target_kind: ClassVar[str] = ""

    def _no_target(self, what: str) -> ValueError:
        article = "an" if self.target_kind[:1] in ("a", "e", "i", "o", "u") else "a"
        kind = f"{article} {self.target_kind} target" if self.target_kind else "no target"
        return ValueError(f"{self.name}: {what}: a {type(self).__name__} has {kind}")

    def goal(self) -> Goal:
        """A copy of the target in force, in its kind's form (:mod:`qpctrl.tasks.target`)."""
        raise self._no_target("goal")

    def set_goal(self, goal: Goal, velocity: np.ndarray | None = None) -> None:
        """Set the target (checked: ValueError naming the field, nothing changed) and its
        velocity, fed forward (default 0), both in its kind's form."""
        raise self._no_target("set_goal")

    def follow(self, goal: Goal, dt: float, max_speed: float, max_turn: float) -> None:
        """Move the target towards ``goal`` by at most ``max_speed`` · dt (m) and ``max_turn`` ·
        dt (rad), that step over dt fed forward as its velocity (none for a step below
        :data:`~qpctrl.tasks.target.STILL`)."""
        raise self._no_target("follow")

    def caught_up(self, goal: Goal) -> bool:
        """The target in force is ``goal`` (within :data:`~qpctrl.tasks.target.CAUGHT_UP`)."""
        raise self._no_target("caught_up")

    def distance_to(self, goal: Goal, point: np.ndarray) -> float:
        """m: how far ``point`` (base frame) is from the goal's position (a plane: from the
        plane)."""
        raise self._no_target("distance_to")

    def goal_of(self, placement: pin.SE3) -> Goal:
        """The goal a gizmo's ``placement`` gives (its position, its rotation, the plane through
        it with its z axis as the normal, as the kind reads it)."""
        raise self._no_target("goal_of")

    def placement(self, near: np.ndarray) -> pin.SE3:
        """The target as a gizmo's placement (a plane's at its point nearest ``near``, an
        orientation's at ``near``; the world axes for a point)."""
        raise self._no_target("placement")

    def copy_target_from(self, other: Task) -> None:
        """``other``'s target (of the same kind), without its velocity."""
        if not self.target_kind or other.target_kind != self.target_kind:
            raise ValueError(
                f"{self.name}: copy_target_from {other.name}: expected a task with a "
                f"{self.target_kind or 'no'} target, got one with "
                f"{other.target_kind or 'no'} target ({type(other).__name__})"
            )
        self.set_goal(other.goal())

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, priority={self.priority!r}, gain={self.gain}, dim={self.dim})"
