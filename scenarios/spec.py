"""Scenario files (TOML): the model, the start, the grasp, one task with its targets over time, the
controller's settings, the duration, the checks and the outputs.

A scenario file looks like this (every key but ``name``, ``model`` and ``[task]`` has a default)::

    name = "point_to_point"
    description = "000 Fig. 4-8: the object point moves to a point"
    model = "nao_t14"                 # a shipped model, or a table (below)
    duration = 3.0                    # s

    [initial]                         # joint values by name (rad); the grasp is taken here
    RShoulderPitch = 0.3

    [controller]
    solver = "daqp-direct"            # a name of qpctrl.control.available_solvers() ("reference": eq. 33-34)
    dt = 0.01
    damping = 1e-6
    joint_limits = true
    velocity_limits = true
    null_space = true                 # the joint-limit criterion Z of 000 §5.2
    null_space_criterion = "steep"    # or "classic" (see tasks.JointLimitCriterion)
    null_space_gain = 0.3             # the fraction of the criterion's excess asked for per step
    null_space_step = 0.01            # the largest joint step the criterion asks for (rad)
    null_space_weight = 1e-3
    closure_gain = 1.0
    closure_corrections = 6           # Newton projections onto the closure on fast steps (0: off)
    on_conflict = "raise"             # or "soften"
    singularity_barrier = 0.0         # > 0: keep σ_min of each arm's Jacobian above this
    max_step = 0.25                   # the trust region: |q̇_i| dt ≤ max_step (rad) at every step
    adaptive_damping = true           # the soft tasks' damping grows where steps overshoot

    [task]
    type = "point_to_point"           # point_on_plane | point_to_point | object_pose
    priority = "soft"
    gain = 1.0
    weight = 1.0
    lm_damping = 0.0                  # Levenberg-Marquardt μ = lm_damping · weight · ‖e‖² (soft)
    sr_damping = 0.01                 # singularity-robust μ_s = sr_damping · weight · ‖e‖ (soft)
    length = 0.0                      # object_pose: the characteristic length L (m; 0: the default)

    [[task.waypoints]]                # offsets from the start (m); rotation as a rotation vector (rad)
    offset = [0.0, 0.03, 0.03]
    duration = 1.0
    hold = 1.5
    profile = "min_jerk"              # or "linear", or "step" (the target jumps at the move's start)

    [checks]
    target_tolerance = 1e-4           # final task error (m)
    closure_position = 1e-6           # m, every step
    closure_rotation = 1e-5           # rad, every step
    max_violations = 0                # steps that exceed a position or velocity limit
    reference_violates = false        # true: the pseudoinverse law must exceed a limit here

    [outputs]
    npz = true
    csv = true
    plots = true
    compare_reference = true          # also run "pseudo" and "joint limit motion" for the plots
    joints = []                       # the joints drawn in joints.png (empty: all)

``[model]`` as a table names a shipped model with its builder's options (``name = "nao_t14_passive_grasp"``,
``axis = "wrist"``) or any URDF robot::

    [model]
    urdf = "robots/talos_arms.urdf"   # relative to the scenario file, absolute, or package://...
    loop = ["gripper_left_base_link", "gripper_right_base_link"]   # the frames holding the object
    joints = ["arm_left_1_joint", "arm_left_2_joint"]   # optional: the joints kept; others locked
    passive = []                      # optional: unactuated joints
    [model.locked]                    # optional: values of locked joints (default 0)
    torso_1_joint = 0.0
    [model.object]                    # optional: the object point from the loop frames' midpoint
    offset = [0.0, 0.0, 0.0]          # m, base axes
    width = 0.28                      # optional: m, the loop frames' distance while they hold it

``[initial]`` then gives the grasp configuration by joint name (joints not named: 0): the grasp is
taken there, as ``from_urdf(loop, q_grasp=...)`` takes it, where the loop frames meet (to 1 mm) or,
with ``width``, are that far apart (to 1 mm): hands apart with no width stated are refused with both
distances, as is a width they do not have. Without ``[initial]`` the loop frames must coincide at
the default posture, as ``from_urdf(loop)`` requires: else the scenario is refused with both
distances.

``type = "dynamic"`` makes the run drive torques on the simulated closed chain (000 §4, Fig. 10)
instead of q̇: the task is the same, at acceleration level through a PID; ``controller.dt`` is both
the control period and the simulator's step; ``controller.solver`` is the torque QP's backend, or
``"reference"`` for the computed-torque law of the closed-loop inverse model (the motors clip its
torques). Its ``[dynamics]`` table (every key has a default)::

    [dynamics]
    actuated = [1, 2, 3, 6, 7, 8]     # joint names or 1-based numbers (empty: the model's scheme)
    object_mass = 0.1                 # kg, the plant's object (a 0.10 x 0.05 x 0.05 m box)
    model_object_mass = 0.09          # kg, the controller's model of it (default: the plant's)
    gravity = [0.0, 0.0, -9.81]       # m/s², base axes
    kp = 400.0                        # 1/s², the task's PID
    kd = 40.0                         # 1/s
    ki = 2000.0                       # 1/s³ (0: a PD)
    closure_kp = 400.0                # the torque QP's closure at acceleration level (1/s², 1/s)
    closure_kd = 40.0
    baumgarte = 20.0                  # rad/s, the simulator's closure stabilisation (≤ 1/dt)
    compare = ["pd", "computed_torque"]   # comparison runs: "pd", "computed_torque", "torque_qp"
    barrier_kp = 400.0                # the stack's constraints at acceleration level (1/s², 1/s;
    barrier_kd = 40.0                 # barrier_kd ≥ 2√barrier_kp): ḧ + k_d ḣ + k_p h ≥ 0

``checks.law_saturates = true`` asks the computed-torque comparison to exceed an effort limit.

A dynamic scenario may hold a stack (``[[tasks]]``, ``[[constraints]]``) of the kinds with a form
at acceleration level (``qpctrl.terms.acceleration_table()``; a kind without one is refused, naming
it and those that have one): each task through the PD of ``kp``, ``kd`` (``ki`` is the object
task's alone), each constraint through its barrier (``barrier_kp``, ``barrier_kd``), in the torque
QP with its priority and weight. The computed-torque law takes the object task alone: with a stack,
``controller.solver = "reference"`` and the ``"computed_torque"`` comparison are refused.

A kinematic or dynamic scenario runs on the controller's own model by default. ``[plant]`` puts a
MuJoCo simulation of the same robot and object under the controller instead (issue 32,
:mod:`qpctrl.scenarios.plant`; every key has a default)::

    [plant]
    engine = "mujoco"                 # or "ideal" (the default: today's runs)
    rate = 0.0                        # Hz, the control rate (0: 1 / controller.dt; else dt = 1/rate)
    substeps = 0                      # MuJoCo steps per control period (0: steps of ≤ 0.5 ms)
    object_mass = -1.0                # kg, the plant's object (negative: the controller's)
    actuators = "position"            # a kinematic scenario's servos: "position" or "velocity"
    kp = 0.0                          # N·m/rad for every joint (0: effort / 10 mrad per joint)
    kv = 0.0                          # N·m·s/rad (0: critical against the joint's own inertia)
    command = "measured"              # or "integrated": the servos' set-point (scenarios.plant)
    grasp = "weld"                    # or "contact": pads pressing on the object with friction
    welds = "object"                  # each hand welded to the object, or "loop": hand to hand
    friction = 1.0                    # a contact grasp's μ
    squeeze = 0.002                   # m, each pad set into the object's face at the grasp
    tracking_tolerance = 2e-3         # m, MuJoCo's object at the end against the final target
    closure_position = 1e-3           # m, the hands' largest gap in MuJoCo (replaces checks')
    closure_rotation = 1e-2           # rad

``--set plant.engine=mujoco`` runs any kinematic or dynamic scenario on MuJoCo.

A point-on-plane waypoint gives the plane: ``normal`` and ``height`` (the plane's offset d = uᵀp₀ +
height, p₀ the object point at the start).

Validation is one layer for files, ``--set`` values and the UI: each field is checked with the same
:class:`~qpctrl.checks.Range` or :class:`~qpctrl.checks.Choice` object the library checks its
argument with (the task's ``GAIN``, the closure's ``CLOSURE_GAIN``, the controller's ``PERIOD``,
...), so nothing is checked twice in two ways. A mistake is a :class:`ScenarioError` (a ValueError)
of one line naming the field, the value (shortened) and what was expected, with the closest valid
key for a typo. The file's shape is bounded too: at most 1 MB, nested at most 8 levels, strings of
at most 4096 characters (a name 100), 10000 items a list; a scenario with no step is refused.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from qpctrl import terms
from qpctrl.checks import (
    COUNT,
    MAX_STEPS,
    POSITIVE,
    Choice,
    Range,
    check_magnitude,
    closest,
    shorten,
    shorten_path,
    shorten_text,
)
from qpctrl.compliance.stiffness import COMPLIANCE, check_compliance
from qpctrl.constraints.closure import CLOSURE_GAIN, CORRECTIONS
from qpctrl.control.controller import DAMPING, MAX_STEP, MAX_STEP_RANGE, ON_CONFLICT, PERIOD
from qpctrl.control.solvers import check_solver
from qpctrl.dynamics.closed_loop import GRAVITY, OBJECT_MASS
from qpctrl.dynamics.simulation import BAUMGARTE
from qpctrl.dynamics.torque import BARRIER_KD, BARRIER_KP
from qpctrl.dynamics.torque import GAIN as ACCELERATION_GAIN
from qpctrl.plants import options as plant_options
from qpctrl.priority import PRIORITIES, WEIGHT
from qpctrl.tasks.base import GAIN, LM_DAMPING, SR_DAMPING, SR_DAMPING_RANGE
from qpctrl.tasks.joints import CRITERIA, CRITERION_STEP
from qpctrl.tasks.trajectory import PROFILES
from qpctrl.terms import (
    ANGLE,
    DURATION,
    HOLD,
    LENGTH,
    TermSpec,
    check_bool,
    check_normal,
    check_text,
    check_vector3,
)

TASK_TYPES = ("point_on_plane", "point_to_point", "object_pose")
#: a kinematic scenario drives q̇ (the QP of 000 §5); a dynamic one drives torques on the simulated
#: closed chain (000 §4 and Fig. 10); a compliance one holds the object with 002's joint PD under an
#: external force, with and without virtual objects on the links (002 §4, Fig. 5-7)
SCENARIO_TYPES = ("kinematic", "dynamic", "compliance")
#: the runs a dynamic scenario adds for comparison: the same law without its integral term, the
#: computed-torque law of 000 Fig. 10 (the motors clipping it), the torque QP
DYNAMIC_COMPARISONS = ("pd", "computed_torque", "torque_qp")
#: bounds on a scenario file's shape
MAX_FILE_BYTES = 1_000_000
MAX_DEPTH = 8
MAX_STRING = 4096
MAX_NAME = 100
MAX_ITEMS = 10_000
#: the scenario's own ranges (its targets stay within a kilometre, its times within 11 days)
JOINT_VALUE = Range(-1e3, 1e3, unit="rad, or m for a prismatic joint")
BARRIER = Range(0.0, 10.0, meaning="0 for no barrier, else the σ_min each arm keeps")
#: a URDF robot's object: the loop frames' distance while they hold it ([model.object] width), and
#: how closely the start must put them there (joint values written to 3-4 digits: 1 mm)
WIDTH = Range(0.0, 10.0, unit="m", meaning="the loop frames' distance while they hold the object")
WIDTH_TOL = 1e-3
TASK_LENGTH = Range(
    0.0, 1e3, unit="m", meaning="0 for the default, else the object pose's characteristic length"
)

Check = Callable[[Any, str], Any]


class ScenarioError(ValueError):
    """A bad scenario file or override; the message (one line) names the field."""


def _check(check: Check) -> dict[str, Check]:
    return {"check": check}


_bool = check_bool


def _text(limit: int = MAX_STRING) -> Check:
    return check_text(limit)


_vector = check_vector3
_normal = check_normal


def _solver(value: Any, where: str) -> str:
    return check_solver(_text(MAX_NAME)(value, where), where)


@dataclass(frozen=True)
class Waypoint:
    """One move of the task's target, then a hold. Fields used depend on the task type."""

    duration: float = field(default=1.0, metadata=_check(DURATION.check))
    hold: float = field(default=0.0, metadata=_check(HOLD.check))
    profile: str = field(default="min_jerk", metadata=_check(Choice(PROFILES).check))
    #: m, from the start object point
    offset: tuple[float, ...] = field(default=(0.0, 0.0, 0.0), metadata=_check(_vector(LENGTH)))
    #: rad, rotation vector from the start (object_pose)
    rotation: tuple[float, ...] = field(default=(0.0, 0.0, 0.0), metadata=_check(_vector(ANGLE)))
    #: plane normal (point_on_plane), kept as a unit vector
    normal: tuple[float, ...] = field(default=(0.0, 0.0, 1.0), metadata=_check(_normal))
    #: m, plane offset relative to the start point (point_on_plane)
    height: float = field(default=0.0, metadata=_check(LENGTH.check))


@dataclass(frozen=True)
class TaskSpec:
    type: str = field(default="point_to_point", metadata=_check(Choice(TASK_TYPES).check))
    priority: str = field(default="soft", metadata=_check(Choice(PRIORITIES).check))
    gain: float = field(default=1.0, metadata=_check(GAIN.check))
    weight: float = field(default=1.0, metadata=_check(WEIGHT.check))
    lm_damping: float = field(default=0.0, metadata=_check(LM_DAMPING.check))
    sr_damping: float = field(default=SR_DAMPING, metadata=_check(SR_DAMPING_RANGE.check))
    #: object_pose: the characteristic length L (m); 0 for the task's default
    length: float = field(default=0.0, metadata=_check(TASK_LENGTH.check))
    waypoints: tuple[Waypoint, ...] = ()


@dataclass(frozen=True)
class ControllerSpec:
    solver: str = field(default="daqp-direct", metadata=_check(_solver))
    dt: float = field(default=0.01, metadata=_check(PERIOD.check))
    damping: float = field(default=1e-6, metadata=_check(DAMPING.check))
    joint_limits: bool = field(default=True, metadata=_check(_bool))
    velocity_limits: bool = field(default=True, metadata=_check(_bool))
    null_space: bool = field(default=True, metadata=_check(_bool))
    null_space_criterion: str = field(default="steep", metadata=_check(CRITERIA.check))
    null_space_gain: float = field(default=0.3, metadata=_check(GAIN.check))
    null_space_step: float = field(default=0.01, metadata=_check(CRITERION_STEP.check))
    null_space_weight: float = field(default=1e-3, metadata=_check(WEIGHT.check))
    closure_gain: float = field(default=1.0, metadata=_check(CLOSURE_GAIN.check))
    closure_corrections: int = field(default=6, metadata=_check(CORRECTIONS.check))
    on_conflict: str = field(default="raise", metadata=_check(ON_CONFLICT.check))
    #: σ_min threshold of each arm's Jacobian; 0 = no barrier
    singularity_barrier: float = field(default=0.0, metadata=_check(BARRIER.check))
    #: the trust region δ: |q̇_i| dt ≤ δ at every step (rad, or m for a prismatic joint)
    max_step: float = field(default=MAX_STEP, metadata=_check(MAX_STEP_RANGE.check))
    #: the soft tasks' adaptive damping ν (Controller's adaptive_damping)
    adaptive_damping: bool = field(default=True, metadata=_check(_bool))


@dataclass(frozen=True)
class ChecksSpec:
    target_tolerance: float = field(default=1e-4, metadata=_check(POSITIVE.check))
    closure_position: float = field(default=1e-6, metadata=_check(POSITIVE.check))
    closure_rotation: float = field(default=1e-5, metadata=_check(POSITIVE.check))
    max_violations: int = field(default=0, metadata=_check(COUNT.check))
    reference_violates: bool = field(default=False, metadata=_check(_bool))
    #: dynamic: the computed-torque comparison must ask more than an effort limit here
    law_saturates: bool = field(default=False, metadata=_check(_bool))


def _scheme(value: Any, where: str) -> tuple[str | int, ...]:
    """An actuation scheme: joint names or 1-based joint numbers (checked against the robot when
    the run builds it)."""
    if not isinstance(value, list) or not value:
        raise ValueError(
            f"{where}: expected a list of joint names or 1-based joint numbers, got {shorten(value)}"
        )
    out: list[str | int] = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, str)):
            raise ValueError(
                f"{where}[{i}]: expected a joint name or a 1-based joint number, got {shorten(v)}"
            )
        out.append(_text(MAX_NAME * 3)(v, f"{where}[{i}]") if isinstance(v, str) else v)
    return tuple(out)


def _gravity(value: Any, where: str) -> tuple[float, ...]:
    """3 numbers (m/s², base axes) of a magnitude in the library's GRAVITY range."""
    x, y, z = check_magnitude(_vector(Range())(value, where), GRAVITY, where)
    return (float(x), float(y), float(z))


def _comparisons(value: Any, where: str) -> tuple[str, ...]:
    names = _names(where, value)
    for i, name in enumerate(names):
        Choice(DYNAMIC_COMPARISONS).check(name, f"{where}[{i}]")
    if len(set(names)) != len(names):
        raise ValueError(f"{where}: a run named twice in {shorten(list(names))}")
    return names


@dataclass(frozen=True)
class DynamicsSpec:
    """``[dynamics]`` of a ``type = "dynamic"`` scenario: the plant (the closed chain under
    gravity with the held object, simulated by :func:`qpctrl.dynamics.simulate` at the
    controller's ``dt``) and the task-space PID at acceleration level (000 Fig. 10). The law is
    the torque QP (:class:`~qpctrl.dynamics.torque.TorqueQP`, its backend ``controller.solver``)
    or, with ``solver = "reference"``, the computed-torque law through the closed-loop inverse
    model (:class:`~qpctrl.dynamics.torque.ComputedTorque`), its torques clipped to the motors'
    effort limits."""

    #: the actuated joints (names or 1-based numbers); empty: the model's default scheme
    actuated: tuple[str | int, ...] = field(default=(), metadata=_check(_scheme))
    object_mass: float = field(default=0.1, metadata=_check(OBJECT_MASS.check))  #: kg, the plant's
    #: kg, the object the controller's model holds (a model error: the integral term's work);
    #: negative: the plant's
    model_object_mass: float = field(default=-1.0, metadata=_check(OBJECT_MASS.check))
    gravity: tuple[float, ...] = field(default=(0.0, 0.0, -9.81), metadata=_check(_gravity))
    kp: float = field(default=400.0, metadata=_check(ACCELERATION_GAIN.check))  #: 1/s²
    kd: float = field(default=40.0, metadata=_check(ACCELERATION_GAIN.check))  #: 1/s
    ki: float = field(default=0.0, metadata=_check(ACCELERATION_GAIN.check))  #: 1/s³
    closure_kp: float = field(default=400.0, metadata=_check(ACCELERATION_GAIN.check))  #: 1/s²
    closure_kd: float = field(default=40.0, metadata=_check(ACCELERATION_GAIN.check))  #: 1/s
    #: rad/s, the simulator's Baumgarte stabilisation of the closure (≤ 1/dt)
    baumgarte: float = field(default=20.0, metadata=_check(BAUMGARTE.check))
    #: the torque QP settles at targets at the edge of the reach (a damping on every joint and
    #: the integral's anti-windup at the effort limits: TorqueQP's settle_damping, anti_windup)
    settle: bool = field(default=False, metadata=_check(_bool))
    #: the comparison runs (outputs.compare_reference): "pd", "computed_torque", "torque_qp"
    compare: tuple[str, ...] = field(default=("pd",), metadata=_check(_comparisons))
    #: the stack's constraints at acceleration level: the barrier ḧ + k_d ḣ + k_p h ≥ 0 (1/s²,
    #: 1/s; k_d ≥ 2√k_p: qpctrl.dynamics.torque)
    barrier_kp: float = field(default=BARRIER_KP, metadata=_check(ACCELERATION_GAIN.check))
    barrier_kd: float = field(default=BARRIER_KD, metadata=_check(ACCELERATION_GAIN.check))

    @property
    def controller_mass(self) -> float:
        return self.object_mass if self.model_object_mass < 0.0 else self.model_object_mass


def _compliance(value: Any, where: str) -> tuple[float, ...]:
    """A 3×3 compliance (m/N, m/N, rad/(N·m) in the plane; m/N in translation): 3 numbers (its
    diagonal) or 3 rows of 3; symmetric positive definite with its eigenvalues in the library's
    range (qpctrl.compliance.stiffness.check_compliance: a zero compliance is an infinite
    stiffness, which no design realises)."""
    if isinstance(value, list) and len(value) == 3 and all(isinstance(r, list) for r in value):
        rows = [_vector(Range())(r, f"{where}[{i}]") for i, r in enumerate(value)]
        flat = tuple(x for r in rows for x in r)
    else:  # a diagonal: its entries are the eigenvalues, each checked where it stands
        d = _vector(COMPLIANCE)(value, where)
        flat = (d[0], 0.0, 0.0, 0.0, d[1], 0.0, 0.0, 0.0, d[2])
    check_compliance([flat[0:3], flat[3:6], flat[6:9]], 3, where, definite=True)
    return flat


def _point2(value: Any, where: str) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise ValueError(f"{where}: expected a list of 2 numbers (x, y in m), got {shorten(value)}")
    return LENGTH.check(value[0], f"{where}[0]"), LENGTH.check(value[1], f"{where}[1]")


@dataclass(frozen=True)
class VirtualObjectSpec:
    """One ``[[compliance.virtual_objects]]``: 002's virtual object on a link (eq. 13-22)."""

    link: str = field(
        default="", metadata=_check(_text(MAX_NAME))
    )  #: the joint whose body holds it
    #: m, in that joint's frame (planar_5_5: x along the link)
    point: tuple[float, ...] = field(default=(0.0, 0.0, 0.0), metadata=_check(_vector(LENGTH)))
    compliance: tuple[float, ...] = field(  # (the 3 × 3 matrix's 9 entries, row by row)
        default=(0.01, 0.0, 0.0, 0.0, 0.0005, 0.0, 0.0, 0.0, 0.005), metadata=_check(_compliance)
    )
    weight: float = field(default=1.0, metadata=_check(WEIGHT.check))
    axes: str = field(default="link", metadata=_check(Choice(("link", "base")).check))
    name: str = field(default="", metadata=_check(_text(MAX_NAME)))


@dataclass(frozen=True)
class ObstacleSpec:
    """One ``[[compliance.obstacles]]``: a rectangle of the plane (base axes, m) the virtual
    objects' links must stay clear of."""

    min: tuple[float, float] = field(default=(0.0, 0.0), metadata=_check(_point2))
    max: tuple[float, float] = field(default=(0.0, 0.0), metadata=_check(_point2))
    name: str = field(default="", metadata=_check(_text(MAX_NAME)))


def _tables(cls: type, limit: int = 16) -> Check:
    def check(value: Any, where: str) -> tuple[Any, ...]:
        if not isinstance(value, list) or len(value) > limit:
            raise ValueError(
                f"{where}: expected a list of at most {limit} tables, got {shorten(value)}"
            )
        return tuple(_section(f"{where}[{i}]", v, cls) for i, v in enumerate(value))

    return check


FORCE = Range(-1e4, 1e4, unit="N or N·m")
COMPLIANCE_DESIGNS = ("transmission", "statics")
COMPLIANCE_SPACES = ("plane", "translation")


@dataclass(frozen=True)
class ComplianceSpec:
    """``[compliance]`` of a ``type = "compliance"`` scenario (002 §4): the design and its space,
    the object's desired compliance and its rows' weight in eq. (34), the virtual objects, the
    external force on the object's centre, the plant's object (``object_inertia`` about the
    plane's normal; in translation the object is the 0.10 × 0.05 × 0.05 m box of its mass), the
    stiffness added on the motions the design leaves free, eq. (51)'s damping (mode-wise at
    ``damping_ratio``) and the obstacles (rectangles of the plane)."""

    #: "transmission": 002's own maps (eq. 1-27, MultiPointCompliance: the plane only); "statics":
    #: 002's eq. (34)-(40) on the chain's statics (qpctrl.compliance.design_stiffness: any robot)
    design: str = field(default="transmission", metadata=_check(Choice(COMPLIANCE_DESIGNS).check))
    #: the three components every compliance, force and displacement has: "plane" (x, y, rotation
    #: about z) or "translation" (x, y, z)
    space: str = field(default="plane", metadata=_check(Choice(COMPLIANCE_SPACES).check))
    object_compliance: tuple[float, ...] = field(
        default=(0.01, 0.0, 0.0, 0.0, 0.001, 0.0, 0.0, 0.0, 0.1), metadata=_check(_compliance)
    )
    object_weight: float = field(default=1.0, metadata=_check(WEIGHT.check))
    virtual_objects: tuple[VirtualObjectSpec, ...] = field(
        default=(), metadata=_check(_tables(VirtualObjectSpec))
    )
    #: (f_x N, f_y N, m_z N·m) on the object's centre, base axes, from t = 0
    force: tuple[float, ...] = field(default=(0.0, 0.0, 0.0), metadata=_check(_vector(FORCE)))
    object_mass: float = field(default=5.0, metadata=_check(OBJECT_MASS.check))  #: kg
    #: kg·m² about the plane's normal
    object_inertia: float = field(
        default=0.5, metadata=_check(Range(0.0, 1e6, low_open=True, unit="kg·m²").check)
    )
    #: N·m/rad on the chain's motions K_j does not resist (qpctrl.compliance.stiffen_free_motions)
    free_stiffness: float = field(
        default=5.0, metadata=_check(Range(0.0, 1e9, low_open=True, unit="N·m/rad").check)
    )
    damping_ratio: float = field(
        default=1.0, metadata=_check(Range(0.0, 100.0, low_open=True).check)
    )
    obstacles: tuple[ObstacleSpec, ...] = field(default=(), metadata=_check(_tables(ObstacleSpec)))


@dataclass(frozen=True)
class OutputsSpec:
    npz: bool = field(default=True, metadata=_check(_bool))
    csv: bool = field(default=True, metadata=_check(_bool))
    plots: bool = field(default=True, metadata=_check(_bool))
    compare_reference: bool = field(default=True, metadata=_check(_bool))
    #: the joints drawn in joints.png (names; empty: all)
    joints: tuple[str, ...] = field(default=(), metadata=_check(lambda v, w: _names(w, v)))


@dataclass(frozen=True)
class PlantSpec:
    """``[plant]``: what the controller drives (issue 32). ``engine = "ideal"`` (the default) is
    the controller's own model; ``"mujoco"`` a MuJoCo simulation of the same robot and object
    (:mod:`qpctrl.plants.mujoco`), stepped ``substeps`` times per control period at ``rate`` Hz,
    the controller reading q and q̇ from it. See :mod:`qpctrl.scenarios.plant`."""

    engine: str = field(default="ideal", metadata=_check(plant_options.ENGINES.check))
    #: Hz; 0: 1 / controller.dt (a rate replaces controller.dt with 1 / rate)
    rate: float = field(default=0.0, metadata=_check(plant_options.RATE.check))
    substeps: int = field(default=0, metadata=_check(plant_options.SUBSTEPS.check))
    #: kg; negative: the controller's (dynamics.object_mass, or 0.1 kg for a kinematic scenario)
    object_mass: float = field(default=-1.0, metadata=_check(plant_options.PLANT_MASS.check))
    #: a kinematic scenario's servos: "position" (PD with velocity feed-forward) or "velocity"
    actuators: str = field(default="position", metadata=_check(plant_options.SERVOS.check))
    #: N·m/rad and N·m·s/rad for every actuated joint; 0: per joint, qpctrl.plants.servo_gains
    kp: float = field(default=0.0, metadata=_check(plant_options.SERVO_GAIN.check))
    kv: float = field(default=0.0, metadata=_check(plant_options.SERVO_GAIN.check))
    command: str = field(default="measured", metadata=_check(plant_options.COMMANDS.check))
    grasp: str = field(default="weld", metadata=_check(plant_options.GRASPS.check))
    welds: str = field(default="object", metadata=_check(plant_options.WELDS.check))
    friction: float = field(default=1.0, metadata=_check(plant_options.FRICTION.check))
    squeeze: float = field(default=0.002, metadata=_check(plant_options.SQUEEZE.check))
    #: the MuJoCo run's checks: the object's distance from its target at the run's end (m; the
    #: largest over the run is reported) and the hands' largest gap over the run (m, rad)
    tracking_tolerance: float = field(default=2e-3, metadata=_check(plant_options.TRACKING.check))
    closure_position: float = field(default=1e-3, metadata=_check(plant_options.CLOSURE.check))
    closure_rotation: float = field(default=1e-2,
                                    metadata=_check(plant_options.CLOSURE_ANGLE.check))  # fmt: skip

    @property
    def mujoco(self) -> bool:
        return self.engine == "mujoco"


@dataclass(frozen=True)
class UrdfSpec:
    """A URDF robot of a scenario: the file (``package://`` or a path, relative ones from the
    scenario file's folder ``base``), the loop frames, the joints kept (None: all but ``locked``),
    the locked joints' values, the object's offset from the loop frames' midpoint, passive joints."""

    path: str
    loop: tuple[str, str]
    joints: tuple[str, ...] | None = None
    locked: dict[str, float] = field(default_factory=dict)
    object_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    passive: tuple[str, ...] = ()
    base: str = ""
    #: m, how far apart the loop frames are while they hold the object (None: not checked)
    width: float | None = None


@dataclass(frozen=True)
class Scenario:
    name: str
    model: str  #: a shipped model's name, or a URDF robot's label (its file's stem)
    task: TaskSpec
    description: str = ""
    model_options: dict[str, Any] = field(default_factory=dict)
    urdf: UrdfSpec | None = None
    duration: float = 3.0
    initial: dict[str, float] = field(default_factory=dict)
    controller: ControllerSpec = ControllerSpec()
    checks: ChecksSpec = ChecksSpec()
    outputs: OutputsSpec = OutputsSpec()
    source: str = ""  #: where it was read from
    type: str = "kinematic"  #: or "dynamic", "compliance" (see :data:`SCENARIO_TYPES`)
    dynamics: DynamicsSpec = DynamicsSpec()
    compliance: ComplianceSpec = ComplianceSpec()
    #: the stack's other tasks (``[[tasks]]`` beside the object task), in the file's order
    tasks: tuple[TermSpec, ...] = ()
    #: the stack's constraints (``[[constraints]]``), beside the loop closure and the limits
    constraints: tuple[TermSpec, ...] = ()
    #: what the controller drives (``[plant]``): its own model, or MuJoCo
    plant: PlantSpec = PlantSpec()

    @property
    def steps(self) -> int:
        return steps_of(self.duration, self.controller.dt)


def steps_of(duration: float, dt: float) -> int:
    """The number of steps of dt that cover ``duration`` (a last partial step counts; more than
    :data:`MAX_STEPS` comes out as ``MAX_STEPS + 1``)."""
    ratio = duration / dt
    return math.ceil(ratio - 1e-9) if ratio <= MAX_STEPS else MAX_STEPS + 1


_TOP_KEYS = ("name", "description", "type", "model", "duration", "initial", "controller", "dynamics",
             "compliance", "task", "tasks", "constraints", "checks", "outputs", "plant")  # fmt: skip
#: the most terms a stack holds (tasks beside the object task; constraints beside the limits)
MAX_TERMS = 32
#: a user-defined task's keys the controller reads (the others go to its class's constructor)
USER_TASK_KEYS = ("gain", "lm_damping", "sr_damping")
_URDF_KEYS = ("urdf", "loop", "joints", "locked", "object", "passive")


#: the folders of shipped scenarios beside the top level's: ``mujoco/`` holds the scenarios on
#: the MuJoCo plant (issue 32), named "mujoco/<name>"
SHIPPED_FOLDERS = ("mujoco",)


def shipped(folder: str = "") -> list[str]:
    """Names of the scenario files shipped in ``qpctrl.scenarios`` (``folder``: those of that
    folder of :data:`SHIPPED_FOLDERS`, named ``"<folder>/<name>"``)."""
    root = resources.files("qpctrl.scenarios")
    if folder:
        if folder not in SHIPPED_FOLDERS:
            raise ScenarioError(
                f"folder: expected one of {list(SHIPPED_FOLDERS)}, got {shorten(folder)}"
            )
        root = root.joinpath(folder)
    prefix = f"{folder}/" if folder else ""
    return sorted(prefix + p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def find(name_or_path: str | Path) -> Path:
    """A scenario file by path, or by the name of a shipped one."""
    text = str(name_or_path)
    if "\x00" in text or len(text) > MAX_STRING:
        raise ScenarioError(f"scenario: expected a scenario's name or file, got {shorten(text)}")
    path = Path(name_or_path)
    try:
        exists = path.exists()
    except OSError:  # a name too long for the file system, say
        exists = False
    if path.suffix == ".toml" or exists:
        if not path.is_file():
            raise ScenarioError(f"scenario: no file {shorten_path(path)}")
        return path
    root = resources.files("qpctrl.scenarios")
    candidate = root.joinpath(f"{name_or_path}.toml")
    if not candidate.is_file():
        every = [*shipped(), *(n for f in SHIPPED_FOLDERS for n in shipped(f))]
        raise ScenarioError(
            f"scenario: unknown scenario {shorten(text)}{_did_you_mean(text, every)} (shipped: "
            f"{', '.join(every)}; or give a .toml file)"
        )
    return Path(str(candidate))


def _toml(text: str, where: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(
            f"{where}: not valid TOML here: nested too deeply (at most {MAX_DEPTH} levels)"
        ) from None


def read_toml(path: Path, what: str = "a scenario") -> dict[str, Any]:
    """A TOML file's data (at most MAX_FILE_BYTES, UTF-8; ScenarioError naming the file). ``what``
    names the file's kind in the size's message (scenarios, sweep files)."""
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise ScenarioError(
            f"{path}: the file has {size} bytes; expected {what} of at most {MAX_FILE_BYTES}"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})"
        ) from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot be read: {exc.strerror}") from None
    return _toml(text, str(path))


def load(name_or_path: str | Path, sets: list[str] | None = None) -> Scenario:
    """Read, override (``--set key=value``, dotted keys) and validate a scenario."""
    path = find(name_or_path)
    data = read_toml(path)
    for item in sets or []:
        apply_set(data, item)
    check_shape(data)
    return parse(data, source=str(path))


def check_shape(data: Any) -> None:
    """The parsed file's shape within bounds: nesting depth, string and list lengths, keys."""
    stack: list[tuple[Any, str, int]] = [(data, "scenario", 1)]
    while stack:
        node, where, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise ScenarioError(
                f"{where}: nested {depth} levels deep; expected at most {MAX_DEPTH}"
            )
        if isinstance(node, dict):
            if len(node) > MAX_ITEMS:
                raise ScenarioError(f"{where}: {len(node)} keys; expected at most {MAX_ITEMS}")
            for key, value in node.items():
                if len(key) > MAX_NAME or not key.isprintable():
                    raise ScenarioError(
                        f"{where}: a key of {len(key)} characters ({shorten(key)}); expected a "
                        f"printable name of at most {MAX_NAME} characters"
                    )
                stack.append((value, key if where == "scenario" else f"{where}.{key}", depth + 1))
        elif isinstance(node, list):
            if len(node) > MAX_ITEMS:
                raise ScenarioError(f"{where}: {len(node)} items; expected at most {MAX_ITEMS}")
            stack += [(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(node)]
        elif isinstance(node, str) and len(node) > MAX_STRING:
            raise ScenarioError(
                f"{where}: a string of {len(node)} characters; expected at most {MAX_STRING}"
            )


def apply_set(data: dict[str, Any], item: str) -> None:
    """Apply one ``key=value`` override; the value is read as TOML (a string if that fails)."""
    if not isinstance(item, str) or "=" not in item:
        raise ScenarioError(f"--set: expected key=value, got {shorten(item)}")
    key, raw = item.split("=", 1)
    key = key.strip()
    if not key or len(key) > MAX_STRING:
        raise ScenarioError(f"--set: expected a key (e.g. controller.dt), got {shorten(key)}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    except RecursionError:
        raise ScenarioError(f"--set {shorten_text(key)}: the value is nested too deeply") from None
    # a table of an array as the messages name it (tasks[1].weight) or dotted (tasks.1.weight)
    parts = re.sub(r"\[(\d+)\]", r".\1", key).split(".")
    node: Any = data
    for i, part in enumerate(parts[:-1]):
        if isinstance(node, list):
            node = _index(node, part, ".".join(parts[: i + 1]))
        else:
            node = node.setdefault(part, {})
        if not isinstance(node, (dict, list)):  # (an item of a list too: [0.0, 0.0].0.x)
            raise ScenarioError(
                f"--set {shorten_text(key)}: {shorten_text('.'.join(parts[: i + 1]))!r} is not a table"
            )
    if isinstance(node, list):
        node[_index_key(node, parts[-1], key)] = value
    else:
        node[parts[-1]] = value


def _index_key(node: list[Any], part: str, where: str) -> int:
    if not part.isdigit() or int(part) >= len(node):
        raise ScenarioError(
            f"--set {shorten_text(where)}: expected an index below {len(node)}, got {shorten(part)}"
        )
    return int(part)


def _index(node: list[Any], part: str, where: str) -> Any:
    return node[_index_key(node, part, where)]


def _did_you_mean(name: str, valid: tuple[str, ...] | list[str]) -> str:
    near = closest(name, valid, 1)
    return f"; did you mean {near[0]!r}?" if near else ""


def _unknown(where: str, key: str, valid: tuple[str, ...] | list[str]) -> ScenarioError:
    return ScenarioError(
        f"{where}: unknown key {shorten(key)}{_did_you_mean(key, valid)} (valid: {', '.join(valid)})"
    )


def _value(check: Check, value: Any, where: str) -> Any:
    """``check(value, where)``, its ValueError as a ScenarioError."""
    try:
        return check(value, where)
    except ScenarioError:
        raise
    except (ValueError, KeyError) as exc:
        text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        raise ScenarioError(text) from None


def _section(where: str, data: Any, cls: type) -> Any:
    """A dataclass of the section's keys, each checked by its field's ``check``."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: expected a table, got {shorten(data)}")
    checked = {f.name: f.metadata["check"] for f in fields(cls) if "check" in f.metadata}
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key not in checked:
            raise _unknown(where, key, [f.name for f in fields(cls)])
        values[key] = _value(checked[key], value, f"{where}.{key}")
    return cls(**values)


def parse(data: dict[str, Any], source: str = "") -> Scenario:
    """Validate a scenario read from TOML (see the module docstring for the keys)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"scenario: expected a table, got {shorten(data)}")
    for key in data:
        if key not in _TOP_KEYS:
            raise _unknown("scenario", key, _TOP_KEYS)
    kind = _value(Choice(SCENARIO_TYPES).check, data.get("type", "kinematic"), "type")
    if "compliance" in data and kind != "compliance":
        raise ScenarioError(
            'compliance: a compliance scenario\'s table; give type = "compliance" with it'
        )
    for key in (
        ("name", "model") if kind == "compliance" or "tasks" in data else ("name", "model", "task")
    ):
        if key not in data:
            raise ScenarioError(f"scenario: missing required key {key!r}")
    for key in ("task", "tasks", "constraints") if kind == "compliance" else ():
        if key in data:
            raise ScenarioError(
                f"{key}: a compliance scenario holds the object still with 002's joint PD (no "
                f'task or constraint); remove it, or give type = "kinematic" or "dynamic"'
            )
    name = _value(_text(MAX_NAME), data["name"], "name")
    if not name.strip() or not name.isprintable():
        raise ScenarioError(
            f"name: expected a printable name of at most {MAX_NAME} characters, got {shorten(name)}"
        )
    description = _value(_text(), data.get("description", ""), "description")
    model, options, urdf = _model(data["model"], source)
    duration = _value(DURATION.check, data.get("duration", 3.0), "duration")
    initial_raw = data.get("initial", {})
    if not isinstance(initial_raw, dict):
        raise ScenarioError(
            f"initial: expected a table of joint values, got {shorten(initial_raw)}"
        )
    initial = {str(k): _value(JOINT_VALUE.check, v, f"initial.{k}") for k, v in initial_raw.items()}
    controller = _section("controller", data.get("controller", {}), ControllerSpec)
    plant = _section("plant", data.get("plant", {}), PlantSpec)
    if plant.rate > 0.0:  # the control rate sets the control period
        controller = replace(controller, dt=1.0 / plant.rate)
    if plant.mujoco and kind == "compliance":
        raise ScenarioError(
            "plant.engine: a compliance scenario runs 002's joint PD on its own model; the MuJoCo "
            'plant takes a kinematic or a dynamic scenario (type = "kinematic" or "dynamic")'
        )
    steps = steps_of(duration, controller.dt)
    if steps < 1:
        raise ScenarioError(
            f"duration: {duration:g} s with controller.dt {controller.dt:g} s gives no step; "
            f"expected a duration of at least one step (≥ dt)"
        )
    if steps > MAX_STEPS:
        raise ScenarioError(
            f"controller.dt: {controller.dt:g} s gives more than {MAX_STEPS:.0e} steps over "
            f"{duration:g} s (duration); expected at most {MAX_STEPS:.0e} steps"
        )
    checks = _section("checks", data.get("checks", {}), ChecksSpec)
    outputs = _section("outputs", data.get("outputs", {}), OutputsSpec)
    if "task" in data and "tasks" in data:
        raise ScenarioError(
            "tasks: give the task as [task] or the stack as [[tasks]], not both (a [task] is a "
            "stack of one)"
        )
    if "tasks" in data:
        task, extra_tasks = _stack(data["tasks"])
    else:
        task, extra_tasks = (_task(data["task"]) if "task" in data else TaskSpec()), ()
    extra_constraints = _constraints(data.get("constraints", []))
    _unique_names(task, extra_tasks + extra_constraints)
    if (extra_tasks or extra_constraints) and checks.reference_violates:
        raise ScenarioError(
            "checks.reference_violates: the reference law (000 eq. 33) takes the object task "
            "alone, and this scenario has a stack; remove the check or the stack"
        )
    compliance = _section("compliance", data.get("compliance", {}), ComplianceSpec)
    if "dynamics" in data and kind != "dynamic":
        raise ScenarioError('dynamics: a dynamic scenario\'s table; give type = "dynamic" with it')
    dynamics = _section("dynamics", data.get("dynamics", {}), DynamicsSpec)
    if kind == "dynamic":
        _check_dynamic(controller, dynamics, checks)
        _check_dynamic_stack(controller, dynamics, extra_tasks + extra_constraints)
    elif checks.law_saturates:
        raise ScenarioError('checks.law_saturates: a dynamic scenario\'s check (type = "dynamic")')
    return Scenario(
        name=name,
        description=description,
        model=model,
        model_options=options,
        urdf=urdf,
        duration=duration,
        initial=initial,
        controller=controller,
        task=task,
        tasks=extra_tasks,
        constraints=extra_constraints,
        checks=checks,
        outputs=outputs,
        source=source,
        type=kind,
        dynamics=dynamics,
        compliance=compliance,
        plant=plant,
    )


def _check_dynamic(controller: ControllerSpec, dynamics: DynamicsSpec, checks: ChecksSpec) -> None:
    """What a dynamic scenario needs of its other sections."""
    if dynamics.baumgarte * controller.dt > 1.0:
        raise ScenarioError(
            f"dynamics.baumgarte: {dynamics.baumgarte:g} rad/s with controller.dt "
            f"{controller.dt:g} s; expected at most 1/dt = {1.0 / controller.dt:g} rad/s"
        )
    if checks.reference_violates:
        raise ScenarioError(
            "checks.reference_violates: a kinematic scenario's check; a dynamic one has "
            "checks.law_saturates (the computed-torque law asks more than an effort limit)"
        )
    if dynamics.barrier_kd**2 < 4.0 * dynamics.barrier_kp:
        raise ScenarioError(
            f"dynamics.barrier_kd: {dynamics.barrier_kd:g} 1/s with barrier_kp "
            f"{dynamics.barrier_kp:g} 1/s² leaves the barrier underdamped (a point at rest could "
            f"cross its plane); expected at least 2√barrier_kp = "
            f"{2.0 * math.sqrt(dynamics.barrier_kp):.6g} 1/s"
        )
    if checks.law_saturates and "computed_torque" not in dynamics.compare:
        raise ScenarioError(
            "checks.law_saturates: needs the computed-torque comparison run; add "
            '"computed_torque" to dynamics.compare'
        )


def _check_dynamic_stack(
    controller: ControllerSpec, dynamics: DynamicsSpec, stack: tuple[TermSpec, ...]
) -> None:
    """A dynamic scenario's stack: every kind with a form at acceleration level for the torque QP
    (its registry entry's :attr:`~qpctrl.terms.TermKind.acceleration_form`; a user-defined task
    has the tasks' PD form), and no law that takes the object task alone beside it (the
    computed-torque law of 000 Fig. 10: ``solver = "reference"``, the comparison run
    ``"computed_torque"``)."""
    for term in stack:
        if ":" in term.kind:
            continue
        kind = terms.get(term.kind)
        if not kind.acceleration_form:
            supported = ", ".join(
                repr(k.name) for k in terms.kinds(kind.role) if k.acceleration_form
            )
            raise ScenarioError(
                f"{term.where}.type: a {term.kind!r} {kind.role} has no form at acceleration "
                f"level, so a dynamic scenario's torque QP cannot take it; its {kind.role}s can "
                f"be {supported}" + (" or a user-defined task" if kind.role == "task" else "")
            )
    if not stack:
        return
    if controller.solver == "reference":
        raise ScenarioError(
            "controller.solver: 'reference' is 000 Fig. 10's computed-torque law, which takes the "
            "object task alone, and this scenario has a stack; give a QP backend (the torque QP)"
        )
    if "computed_torque" in dynamics.compare:
        raise ScenarioError(
            "dynamics.compare: the 'computed_torque' run (000 Fig. 10's law) takes the object "
            "task alone, and this scenario has a stack; remove it (and checks.law_saturates)"
        )


def _model(model: Any, source: str) -> tuple[str, dict[str, Any], UrdfSpec | None]:
    """A shipped model's name and options (checked with its builder's ``OPTIONS``), or a URDF's."""
    from qpctrl.models import CATALOGUE, OPTIONS, available

    if isinstance(model, str) and model in CATALOGUE:  # a catalogue robot: no options
        return model, {}, None

    if isinstance(model, dict) and "urdf" in model:
        urdf = _urdf(model, source)
        return Path(urdf.path.removeprefix("package://")).stem or "urdf", {}, urdf
    options: dict[str, Any] = {}
    if isinstance(model, dict):
        if "name" not in model:
            raise ScenarioError(
                "model.name: missing (a shipped model, e.g. 'nao_t14'; or give urdf = \"path\")"
            )
        name = _value(_text(MAX_NAME), model["name"], "model.name")
        if name in CATALOGUE:
            extra = sorted(k for k in model if k != "name")
            if extra:
                raise ScenarioError(
                    f"model.{extra[0]}: the catalogue robot {name!r} takes no option (its loop, "
                    "joints and grasp are the catalogue's: qpctrl robots lists them)"
                )
            return name, {}, None
        if name not in available():
            raise ScenarioError(
                f"model.name: unknown model {shorten(name)}{_did_you_mean(name, available())} "
                f"(shipped: {', '.join(available())})"
            )
        valid = OPTIONS.get(name, {})
        every = sorted({k for opts in OPTIONS.values() for k in opts})
        for key, value in model.items():
            if key == "name":
                continue
            if key in _URDF_KEYS:
                raise ScenarioError(f'model.{key}: a URDF robot\'s key; give urdf = "path" with it')
            if key in every and key not in valid and name in OPTIONS:
                takes = ", ".join(valid) if valid else "no option"
                others = "; ".join(f"{m}: {', '.join(o)}" for m, o in OPTIONS.items() if o)
                raise ScenarioError(
                    f"model.{key}: {name!r} takes {takes} (options of the shipped models: {others})"
                )
            if key not in valid:
                raise _unknown("model", key, ["name", *every])
            options[key] = _value(valid[key].check, value, f"model.{key}")
    else:
        name = _value(_text(MAX_NAME), model, "model")
    if name not in available():
        raise ScenarioError(
            f"model: unknown model {shorten(name)}"
            f"{_did_you_mean(name, [*available(), *sorted(CATALOGUE)])} (shipped: "
            f"{', '.join(available())}; catalogue: {', '.join(sorted(CATALOGUE))}; any other "
            'robot: [model] urdf = "path")'
        )
    return name, options, None


def _names(where: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ScenarioError(f"{where}: expected a list of names, got {shorten(value)}")
    for i, v in enumerate(value):
        _value(_text(MAX_NAME * 3), v, f"{where}[{i}]")
    return tuple(value)


def _urdf(data: dict[str, Any], source: str) -> UrdfSpec:
    """The ``[model]`` table of a URDF robot."""
    for key in data:
        if key not in _URDF_KEYS:
            if key in ("axis", "base_distance", "contact", "name"):
                raise ScenarioError(
                    f"model.{key}: a shipped model's option; with urdf give {', '.join(_URDF_KEYS)}"
                )
            raise _unknown("model", key, _URDF_KEYS)
    path = _value(_text(), data["urdf"], "model.urdf")
    if not path.strip():
        raise ScenarioError("model.urdf: expected a URDF file's path, got an empty string")
    if "loop" not in data:
        raise ScenarioError(
            "model.loop: missing (the two frames that hold the object, e.g. the grippers: "
            'loop = ["frame_a", "frame_b"])'
        )
    loop = _names("model.loop", data["loop"])
    if len(loop) != 2 or loop[0] == loop[1]:
        raise ScenarioError(
            f"model.loop: expected two different frame names, got {shorten(list(loop))}"
        )
    joints = _names("model.joints", data["joints"]) if "joints" in data else None
    locked_raw = data.get("locked", {})
    if not isinstance(locked_raw, dict):
        raise ScenarioError(
            f"model.locked: expected a table of joint values, got {shorten(locked_raw)}"
        )
    locked = {
        str(k): _value(JOINT_VALUE.check, v, f"model.locked.{k}") for k, v in locked_raw.items()
    }
    offset = (0.0, 0.0, 0.0)
    obj = data.get("object", {})
    if not isinstance(obj, dict):
        raise ScenarioError(
            f"model.object: expected a table (offset = [x, y, z]), got {shorten(obj)}"
        )
    for key in obj:
        if key not in ("offset", "width"):
            raise _unknown("model.object", key, ("offset", "width"))
    if "offset" in obj:
        x, y, z = _value(_vector(LENGTH), obj["offset"], "model.object.offset")
        offset = (x, y, z)
    width = _value(WIDTH.check, obj["width"], "model.object.width") if "width" in obj else None
    passive = _names("model.passive", data["passive"]) if "passive" in data else ()
    base = str(Path(source).resolve().parent) if source else ""
    return UrdfSpec(path, (loop[0], loop[1]), joints, locked, offset, passive, base, width)


def _task(data: Any, where: str = "task") -> TaskSpec:
    """The object task (``[task]``, or the stack's ``[[tasks]]`` table of an object kind)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: expected a table, got {shorten(data)}")
    raw = data.get("waypoints", [])
    task = _section(where, {k: v for k, v in data.items() if k != "waypoints"}, TaskSpec)
    if not isinstance(raw, list) or not raw:
        array = where.split("[", 1)[0]
        raise ScenarioError(f"{where}.waypoints: expected at least one [[{array}.waypoints]] table")
    waypoints = tuple(_section(f"{where}.waypoints[{i}]", wp, Waypoint) for i, wp in enumerate(raw))
    return replace(task, waypoints=waypoints)


def _term_tables(where: str, value: Any) -> list[dict[str, Any]]:
    """An array of tables ([[tasks]], [[constraints]]), each with a string ``type``."""
    if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
        raise ScenarioError(
            f"{where}: expected an array of tables ([[{where}]]), got {shorten(value)}"
        )
    if len(value) > MAX_TERMS:
        raise ScenarioError(f"{where}: expected at most {MAX_TERMS} tables, got {len(value)}")
    for i, table in enumerate(value):
        if "type" not in table:
            raise ScenarioError(f"{where}[{i}]: missing required key 'type'")
        _value(_text(MAX_STRING), table["type"], f"{where}[{i}].type")
    return value


def _stack(value: Any) -> tuple[TaskSpec, tuple[TermSpec, ...]]:
    """``[[tasks]]``: exactly one task on the held object (point_to_point, point_on_plane or
    object_pose: the scenario's primary task, its waypoints and its target check) and any number
    of others, each of a registered kind (qpctrl.terms) or user-defined ("file.py:Class")."""
    primary: TaskSpec | None = None
    others: list[TermSpec] = []
    counts: dict[str, int] = {}
    for i, table in enumerate(_term_tables("tasks", value)):
        where, kind_name = f"tasks[{i}]", table["type"]
        if ":" in kind_name:
            others.append(_user_task(table, where, counts))
            continue
        kind = _value(lambda v, w: terms.get(v, "task", w), kind_name, f"{where}.type")
        if kind.object_task:
            if primary is not None:
                raise ScenarioError(
                    f"{where}.type: a second task on the held object ({kind_name!r}); a stack "
                    "holds one (its waypoints move the object; the other tasks keep postures, "
                    "links and orientations)"
                )
            primary = _task(table, where)
            continue
        others.append(_term(kind, table, where, counts))
    if primary is None:
        raise ScenarioError(
            "tasks: expected one task on the held object among them (type = "
            f"{' or '.join(repr(k.name) for k in terms.kinds('task') if k.object_task)})"
        )
    return primary, tuple(others)


def _constraints(value: Any) -> tuple[TermSpec, ...]:
    """``[[constraints]]``: each of a registered constraint kind (qpctrl.terms)."""
    out: list[TermSpec] = []
    counts: dict[str, int] = {}
    for i, table in enumerate(_term_tables("constraints", value)):
        where = f"constraints[{i}]"
        kind = _value(lambda v, w: terms.get(v, "constraint", w), table["type"], f"{where}.type")
        out.append(_term(kind, table, where, counts))
    return tuple(out)


def _default_name(base: str, counts: dict[str, int]) -> str:
    """``base``, then ``base_2``, ``base_3``, ... for the second of a kind and after."""
    counts[base] = counts.get(base, 0) + 1
    return base if counts[base] == 1 else f"{base}_{counts[base]}"


def _term(
    kind: terms.TermKind, table: dict[str, Any], where: str, counts: dict[str, int]
) -> TermSpec:
    name = None if "name" in table else _default_name(kind.label or kind.name, counts)
    try:
        return kind.parse(table, where, name)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None


def _user_task(table: dict[str, Any], where: str, counts: dict[str, int]) -> TermSpec:
    """A user-defined task (``type = "file.py:Class"`` or ``"module:Class"``): its priority, weight
    and task options checked here; its other keys go to its class's constructor by name (checked
    there, when the scenario is built)."""
    kind_name = table["type"]
    module, _, cls = kind_name.rpartition(":")
    if not module or not cls.isidentifier():
        raise ScenarioError(
            f'{where}.type: expected a registered task kind or "file.py:Class" / '
            f'"module:Class", got {shorten(kind_name)}'
        )
    priority = _value(Choice(PRIORITIES).check, table.get("priority", "soft"), f"{where}.priority")
    weight = _value(WEIGHT.check, table.get("weight", 1.0), f"{where}.weight")
    name = table.get("name")
    name = (
        _value(_text(MAX_NAME), name, f"{where}.name")
        if name is not None
        else _default_name(cls, counts)
    )
    checks = {
        "gain": GAIN.check,
        "lm_damping": LM_DAMPING.check,
        "sr_damping": SR_DAMPING_RANGE.check,
    }
    values = {k: (_value(checks[k], v, f"{where}.{k}") if k in checks else v)
              for k, v in table.items() if k not in ("type", "name", "priority", "weight")}  # fmt: skip
    return TermSpec(kind_name, name, priority, weight, values, (), where)


def _unique_names(task: TaskSpec, stack: tuple[TermSpec, ...]) -> None:
    """Every term's name once (they name the step's status, the metrics' and the UI's rows)."""
    seen = {terms.get(task.type).label or task.type: "the object task"}
    for term in stack:
        if term.name in seen:
            raise ScenarioError(
                f"{term.where}.name: {term.name!r} is also {seen[term.name]}'s name; give each "
                "term its own name"
            )
        seen[term.name] = term.where


def with_solver(scenario: Scenario, solver: str) -> Scenario:
    """The scenario with another solver."""
    return replace(scenario, controller=replace(scenario.controller, solver=solver))
