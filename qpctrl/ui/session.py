"""The browser UI's state and logic, without a browser (the App puts it behind viser; the tests
drive it directly).

A :class:`Session` holds a :class:`World`: one scenario with a task mode applied (its robot, start
configuration, task and QP controller, and the ghost: the same task run by the pseudoinverse law,
000 eq. 33), and what moves it: the target a user drags or types (followed at a bounded speed,
:data:`MAX_SPEED`, :data:`MAX_TURN`) or the scenario's own waypoints played as ``qpctrl run`` plays
them. Every change is transactional: the input is validated first (a refused one changes
nothing), the new world or controllers are built outside the lock and swapped in, so the control
loop is never held longer than one step. It also keeps the recording (the columns of ``qpctrl
run``'s trajectory files), the timings over the last half second, and the figures the panel shows,
with their units (:meth:`Session.readouts`, :meth:`Session.joint_rows`).

A ``type = "compliance"`` scenario opens in compliance mode instead of a task mode (002, Jazidie et
al. 1993, multi-point compliance control; :mod:`qpctrl.ui.compliance`): each step integrates the
closed chain under the design's joint PD and the force the user applies
(:meth:`Session.set_force`, :meth:`Session.set_force_from_gizmo`, :meth:`Session.release`,
:meth:`Session.set_design`; :meth:`Session.compliance_readouts`).
"""

from __future__ import annotations

import itertools
import math
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from qpctrl.checks import Choice, Range, shorten
from qpctrl.control import Controller, StepResult, available_solvers, check_solver
from qpctrl.dynamics import ClosedLoopDynamics, Integrator, SingularSchemeError
from qpctrl.kinematics import ClosedChain, ObjectFrame
from qpctrl.linalg import rank
from qpctrl.models import POSE_VARIANTS, Robot
from qpctrl.priority import WEIGHT as TASK_WEIGHT
from qpctrl.scenarios import dynamic as scenario_dynamic
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.outputs import OutputFolder, safe_name
from qpctrl.tasks import ObjectPointTask, ObjectPoseTask, PointOnPlaneTask, Task
from qpctrl.tasks.base import GAIN as GAIN_RANGE
from qpctrl.tasks.base import LM_DAMPING
from qpctrl.terms import TermSpec

from . import compliance as cm
from . import stack as stack_ui
from .compliance import ComplianceReadouts, ComplianceSim, ComplianceStep
from .messages import MessageBoard

MAX_SPEED = 0.2  #: m/s: how fast the task's target follows a dragged or typed target
MAX_TURN = 2.0  #: rad/s: how fast the pose target turns towards it
NEAR_LIMIT = math.radians(5.0)  #: a joint this close to a limit is highlighted (rad)
AT_LIMIT = 1e-3  #: rad: a joint this close is "at its limit"
WINDOW = 0.5  #: s of wall time the timings and the control rate are averaged over
CHATTER_STEPS = 100  #: q̇ sign reversals are counted over this many steps
CHATTER_REVERSALS = 5  #: more reversals than this (of a joint moving > 10 % of its bound): chatter
STALL_STEPS = 50  #: the object "gets no closer" when its distance to the target settles over these
MAX_RECORD_SECONDS = 600.0  #: s: a recording stops after this much simulated time (by default)
#: the recording limit a user may set (s of its own time; ~0.34 kB a step kept for 10 joints)
RECORD_LIMIT = Range(1.0, 1800.0, unit="s", meaning="a recording's length, from its own start")
GHOST_DIVERGED = 0.01  #: m: the ghost is stopped when its loop opens this far
GHOST_LABEL = "the pseudoinverse law of 000 eq. 33"  #: what the ghost is (its readout's start)
#: the real-time factor: simulated time per wall time (the Speed slider's range)
SPEED = Range(0.1, 2.0, unit="×", meaning="simulated time per wall time (the real-time factor)")
#: the panel's slider ranges (the library's own ranges are checked too)
WEIGHT_SLIDER = Range(0.01, 10.0, meaning="the task's weight (the panel's slider range)")
GAIN_SLIDER = Range(0.01, 1.0, meaning="the fraction of the task error corrected per step")
LM_SLIDER = Range(0.0, 1.0, unit="1/task unit²", meaning="the task's Levenberg-Marquardt damping")
POSITION = Range(-10.0, 10.0, unit="m")
#: the panel's dynamics: off (the kinematic QP steps q̇), or the closed chain simulated under the
#: torques of the torque QP or of the computed-torque law (000 Fig. 10's PID, the motors clipping)
DYNAMICS = Choice(("off", "torque QP", "computed torque"))
SIMULATION_DT = 1e-3  #: s: the simulator's step in dynamic mode for a kinematic scenario
ANGLE_DEG = Range(-360.0, 360.0, unit="°")
#: dynamic mode's divergence guard (compliance mode's, :func:`.compliance.integrate`, on the same
#: ideas): a joint faster than SPEED_MARGIN × its velocity bound stops the simulation. The bounds
#: are the motors' speeds; the torque QP keeps them (its runs stay at ≤ 1×), the computed-torque law
#: knows none: qpctrl run's own computed-torque run of dynamic_pid_step peaks at 1.61× (one arm joint,
#: 13.3 rad/s at t = 0.2 s) and still settles, so 2× lets a run that recovers go on and stops one
#: that keeps speeding up (the 16 mm step's reaches 3.7× within 0.2 s of leaving its bounds)
SPEED_MARGIN = 2.0
#: rad: a joint beyond a position limit by more stops it (the arms would pass through the body:
#: a robot's limits are its mechanical stops; the slack only absorbs a bound met to rounding)
LIMIT_SLACK = math.radians(1.0)
MAX_DRIFT = cm.MAX_DRIFT  #: m or rad: the loop open by more stops it (as compliance mode, simulate)
#: the button that takes the default scenario's robot into dynamics: its label in the panel
PASSIVE_GRASP_DYNAMICS = "Dynamics on the passive-grasp model"


@dataclass(frozen=True)
class Mode:
    """A task mode of the panel: the scenario task type, and the shipped model it needs (None: the
    scenario's own robot) with that model's options."""

    label: str
    task_type: str
    model: str | None = None
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Settings:
    """The panel's settings in force."""

    solver: str
    joint_limits: bool
    velocity_limits: bool
    null_space: bool
    weight: float
    gain: float
    lm_damping: float
    dynamics: str = "off"  #: one of :data:`DYNAMICS`

    @classmethod
    def of(cls, scenario: scenario_spec.Scenario) -> Settings:
        c, t = scenario.controller, scenario.task
        dynamics = "off"
        if scenario.type == "dynamic":
            dynamics = "computed torque" if c.solver == "reference" else "torque QP"
        solver = "daqp-direct" if c.solver == "reference" else c.solver
        return cls(
            dynamics=dynamics,
            solver=solver,
            joint_limits=c.joint_limits,
            velocity_limits=c.velocity_limits,
            null_space=c.null_space,
            weight=min(max(t.weight, WEIGHT_SLIDER.low), WEIGHT_SLIDER.high),
            gain=min(max(t.gain, GAIN_SLIDER.low), GAIN_SLIDER.high),
            lm_damping=min(max(t.lm_damping, LM_SLIDER.low), LM_SLIDER.high),
        )

    def checked(self) -> Settings:
        """These settings, or ValueError naming the first bad one."""
        check_solver(self.solver, "solver")
        for name in ("joint_limits", "velocity_limits", "null_space"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: expected true or false, got {getattr(self, name)!r}")
        WEIGHT_SLIDER.check(self.weight, "weight")
        TASK_WEIGHT.check(self.weight, "weight")
        GAIN_SLIDER.check(self.gain, "gain")
        GAIN_RANGE.check(self.gain, "gain")
        LM_SLIDER.check(self.lm_damping, "lm_damping")
        LM_DAMPING.check(self.lm_damping, "lm_damping")
        DYNAMICS.check(self.dynamics, "dynamics")
        return self


def pose_dof(robot: Robot, q: np.ndarray) -> int:
    """The object's degrees of freedom at q: the rank of its 6-D Jacobian on the closure's null
    space (J_tsk N, N = I − J_c⁺ J_c): 6 for a full 6-D pose, fewer where the arms leave the
    object less (000 §5.3)."""
    chain = ClosedChain(robot)
    chain.update(q)
    obj = ObjectFrame(robot)
    obj.update(chain)
    J_c = np.array(chain.J_c)  # (a property: the loop's rows, eq. 7)
    N = np.eye(robot.nq) - np.linalg.pinv(J_c) @ J_c
    return rank(obj.J @ N)


def modes_for(base: scenario_spec.Scenario, robot: Robot, q0: np.ndarray) -> dict[str, Mode]:
    """The modes the scenario's robot supports: the point tasks always; a 6-D pose where its
    arms leave the object 6 DOF, or through the model's passive-grasp variant
    (:data:`qpctrl.models.POSE_VARIANTS`)."""
    modes = {
        "point to point": Mode("point to point", "point_to_point"),
        "point on plane": Mode("point on plane", "point_on_plane"),
    }
    if pose_dof(robot, q0) >= 6:
        modes["6-D pose"] = Mode("6-D pose", "object_pose")
    elif base.urdf is None and base.model in POSE_VARIANTS:
        model, options = POSE_VARIANTS[base.model]
        label = "6-D pose (passive grasp joints)"
        modes[label] = Mode(label, "object_pose", model, dict(options))
    return modes


def _default_waypoint() -> scenario_spec.Waypoint:
    """A waypoint that holds the start (the target then comes from the user)."""
    return scenario_spec.Waypoint(duration=1.0, hold=0.0)


@dataclass(frozen=True)
class DynamicStep:
    """What one panel step did in dynamic mode (the fields of a kinematic
    :class:`~qpctrl.control.StepResult` the panel reads, and the torques): ``substeps`` law steps
    and integration steps of ``dt``; ``tau`` the last torques applied (N·m, the actuators'),
    ``asked`` what the law asked for them."""

    q: np.ndarray
    qdot: np.ndarray
    status: str
    iterations: int
    solve_time: float  #: s, the backends' own solves, per substep
    step_time: float  #: s, a law's step and an integration step, per substep
    closure_position_error: float
    closure_rotation_error: float
    limit_margin: float
    violation: float
    tau: np.ndarray
    asked: np.ndarray
    substeps: int
    softened: tuple[str, ...] = ()
    singularity_measures: dict[str, float] = field(default_factory=dict)


@dataclass
class Plant:
    """A world's dynamic mode: the simulated closed chain (its object's mass, gravity), the law
    that drives it on the controller's model, and the integrator (RK4, Baumgarte: as ``qpctrl
    run`` simulates a dynamic scenario)."""

    law_name: str
    dynamics: ClosedLoopDynamics
    law: scenario_dynamic.TorqueLaw
    integrator: Integrator
    dt: float
    substeps: int  #: simulation steps per panel step (real time at the loop's rate)
    names: list[str]  #: the actuators
    effort: np.ndarray  #: their limits (N·m)
    guard: DivergenceGuard  #: checks every simulated state


class DivergenceGuard:
    """Dynamic mode's divergence guard (the idea of compliance mode's, :func:`.compliance.integrate`):
    :meth:`check` refuses a simulated state that is not finite, has a joint faster than
    :data:`SPEED_MARGIN` × its velocity bound, a joint beyond a position limit by more than
    :data:`LIMIT_SLACK`, or the loop open by more than :data:`MAX_DRIFT` (m or rad). Its work arrays
    are allocated once (it runs at every simulation step)."""

    def __init__(self, robot: Robot) -> None:
        self.names = robot.joint_names
        v = robot.velocity_limit
        #: rad/s: the speed that stops it, per joint (a joint without a bound: compliance's 1e3)
        self.speed = np.where(v > 0.0, SPEED_MARGIN * v, cm.MAX_SPEED)
        self.bound = np.where(v > 0.0, v, np.inf)
        self.lower, self.upper = robot.lower, robot.upper
        self.chain = ClosedChain(robot)
        self._e = np.zeros(6)
        self._a = np.zeros(robot.nq)
        self._finite = np.zeros(robot.nq, dtype=bool)

    def check(self, q: np.ndarray, qd: np.ndarray, t: float) -> tuple[str, str]:
        """("", "") if the state at time ``t`` (s) passes, else (what: a few words for the status,
        why: the numbers with their units)."""
        a, ok = self._a, self._finite
        for x in (q, qd):
            np.isfinite(x, out=ok)
            if not ok.all():
                j = int(np.argmin(ok))
                which = "position" if x is q else "velocity"
                return "not finite", f"{self.names[j]}'s {which} is not finite at t = {t:.3f} s"
        np.abs(qd, out=a)
        np.subtract(a, self.speed, out=a)
        j = int(np.argmax(a))
        if a[j] > 0.0:
            return "a joint too fast", (
                f"{self.names[j]} at {abs(qd[j]):.3g} rad/s at t = {t:.3f} s, more than "
                f"{SPEED_MARGIN:g} × its velocity bound ({self.bound[j]:.3g} rad/s)"
            )
        for side, sign, limit in (("lower", -1.0, self.lower), ("upper", 1.0, self.upper)):
            np.subtract(q, limit, out=a)
            a *= sign  # > 0: beyond the limit
            j = int(np.argmax(a))
            if a[j] > LIMIT_SLACK:
                return "a joint beyond its limit", (
                    f"{self.names[j]} at {math.degrees(q[j]):.1f}° at t = {t:.3f} s, "
                    f"{math.degrees(a[j]):.3g}° beyond its {side} limit "
                    f"({math.degrees(limit[j]):.1f}°)"
                )
        self.chain.update_unchecked(q)
        self.chain.closure_error_fast(self._e)
        gap, turn = float(np.linalg.norm(self._e[:3])), float(np.linalg.norm(self._e[3:]))
        if max(gap, turn) > MAX_DRIFT:
            return "the loop opened", (
                f"the loop opened by {gap * 1e3:.3g} mm / {math.degrees(turn):.3g}° at "
                f"t = {t:.3f} s (more than {MAX_DRIFT * 1e3:g} mm or {MAX_DRIFT:g} rad)"
            )
        return "", ""


def _scheme_words(robot: Robot, sc: scenario_spec.Scenario) -> str:
    """The actuated joints of the scenario's scheme, named (or the model's default, said so)."""
    names: list[str | int] = list(sc.dynamics.actuated) or list(robot.facts.default_scheme or ())
    shown = [robot.joint_names[int(n) - 1] if isinstance(n, int) else str(n) for n in names]
    own = "" if sc.dynamics.actuated else f" ({robot.name}'s default actuation scheme)"
    return ", ".join(shown) + own


_SCHEMES: dict[tuple[Any, ...], tuple[str, ...]] = {}  #: well_conditioned_scheme's, computed once


def well_conditioned_scheme(
    robot: Robot, q0: np.ndarray, sc: scenario_spec.Scenario
) -> tuple[str, ...]:
    """The actuation scheme that drives the closed chain best from q0: of the sets of as many
    motored joints (effort limit > 0) as the chain's mobility whose motions fix the others there
    (no actuation singularity), the one whose motors hold the object against gravity with the most
    margin (the largest |τ| / τ_max at rest, to 1 %), then the best conditioned (the smallest ‖S‖₂:
    the least passive motion per actuated one). Its joint names; ValueError where none drives it."""
    d = sc.dynamics
    key = (robot.name, tuple(robot.joint_names), q0.tobytes(), d.object_mass, d.gravity)
    if key in _SCHEMES:
        return _SCHEMES[key]
    motored = [i for i in range(robot.nq) if robot.effort_limit[i] > 0.0]
    mobility = robot.nq - len(robot.loop_rows)
    best: tuple[float, float, tuple[int, ...]] | None = None
    for scheme in itertools.combinations(motored, mobility):
        try:
            dyn = ClosedLoopDynamics(robot, [i + 1 for i in scheme], object_mass=d.object_mass,
                                     gravity=d.gravity)  # fmt: skip
            terms = dyn.terms(q0, np.zeros(robot.nq))
        except (SingularSchemeError, ValueError):
            continue
        load = round(float(np.abs(terms.h_a / robot.effort_limit[list(scheme)]).max()), 2)
        score = (load, float(np.linalg.norm(terms.S, 2)), scheme)
        if best is None or score[:2] < best[:2]:
            best = score
    if best is None:
        raise ValueError(
            f"dynamics: no set of {mobility} of {robot.name}'s motored joints drives the object at "
            "this posture (each leaves some joint free: an actuation singularity)"
        )
    _SCHEMES[key] = tuple(robot.joint_names[i] for i in best[2])
    return _SCHEMES[key]


def build_plant(
    sc: scenario_spec.Scenario, robot: Robot, q0: np.ndarray, task: Task, law: str, period: float
) -> Plant:
    """The dynamic mode ``law`` for the scenario: its ``[dynamics]`` table (a kinematic scenario:
    the defaults, the robot's default actuation scheme); ValueError when the scheme is singular at
    the start or the robot has none, said in words, with the way that works where there is one
    (the :data:`PASSIVE_GRASP_DYNAMICS` button: :meth:`Session.passive_grasp_dynamics`)."""
    way = (
        f'; the passive-grasp model can (000 §6): click "{PASSIVE_GRASP_DYNAMICS}" (Controller)'
        if sc.model in POSE_VARIANTS and sc.urdf is None
        else "; give the scenario's dynamics.actuated another scheme, or start elsewhere"
    )
    try:
        plant, model = scenario_dynamic.build_dynamics(sc, robot)
        plant.terms(q0, np.zeros(robot.nq))  # an actuation singularity at the start: refused
    except SingularSchemeError:
        raise ValueError(
            f"dynamics: the actuated joints {_scheme_words(robot, sc)} cannot drive the object "
            "at this posture (with them held, the other joints can still move: an actuation "
            f"singularity){way}"
        ) from None
    except scenario_spec.ScenarioError as exc:
        if sc.dynamics.actuated or robot.facts.default_scheme:
            raise
        raise ValueError(
            f"dynamics: {robot.name} has no actuation scheme (which joints have motors) to "
            f"simulate{way}"
        ) from exc
    d = sc.dynamics
    dt = sc.controller.dt if sc.type == "dynamic" else SIMULATION_DT
    solver = "reference" if law == "computed torque" else sc.controller.solver
    driver = scenario_dynamic.TorqueLaw(sc, model, task, solver, dt)
    return Plant(
        law_name=driver.name,
        dynamics=plant,
        law=driver,
        integrator=Integrator(plant, dt, baumgarte=d.baumgarte),
        dt=dt,
        substeps=max(1, round(period / dt)),
        names=[robot.joint_names[i] for i in plant.actuated],
        effort=driver.effort.copy(),
        guard=DivergenceGuard(robot),
    )


@dataclass
class World:
    """One scenario with a mode applied: what the control loop steps."""

    base: scenario_spec.Scenario  #: the scenario as loaded
    scenario: scenario_spec.Scenario  #: with the mode and the settings applied
    mode: str
    modes: dict[str, Mode]
    settings: Settings
    robot: Robot
    q0: np.ndarray
    task: Task
    play: Callable[[float], None]  #: sets the task's target for time t (the scenario's waypoints)
    controller: Controller
    ghost_task: Task
    ghost_play: Callable[[float], None]
    ghost: Controller
    duration: float  #: the waypoints' total time (s)
    chain: ClosedChain  #: for the display and readouts: the configuration after the last step
    obj: ObjectFrame
    ghost_chain: ClosedChain
    ghost_obj: ObjectFrame
    plant: Plant | None = None  #: the dynamic mode (None: kinematic)
    #: compliance mode (a ``type = "compliance"`` scenario; the task and the controllers are then a
    #: placeholder that holds the start, never stepped)
    compliance: ComplianceSim | None = None

    @property
    def dt(self) -> float:
        """s: the time one step of the loop's state advances (a simulation step in dynamic
        and in compliance mode)."""
        if self.compliance is not None:
            return self.compliance.dt
        return self.plant.dt if self.plant is not None else self.controller.dt

    @property
    def pose(self) -> bool:
        return isinstance(self.task, ObjectPoseTask)

    @property
    def plane(self) -> bool:
        return isinstance(self.task, PointOnPlaneTask)


def build_world(
    base: scenario_spec.Scenario,
    mode: str | None,
    settings: Settings | None,
    period: float = 0.01,
) -> World:
    """A world for ``base`` in ``mode`` (None: the scenario's own task) with ``settings`` (None:
    the scenario's); ``period``: the loop's (s; a dynamic mode simulates that much per step). A
    compliance scenario opens in compliance mode (:func:`compliance_world`). ScenarioError or
    ValueError on anything wrong, before anything changes."""
    if base.type == "compliance":
        return compliance_world(base, mode, settings, period)
    robot0, q00 = runner.build_robot(base)
    modes = modes_for(base, robot0, q00)
    own = next(
        (m for m in modes.values() if m.task_type == base.task.type and m.model is None), None
    )
    if mode is None:
        chosen = own or next(iter(modes.values()))
        if base.task.type == "object_pose" and own is None:
            raise ValueError(f"{base.name}: an object_pose task on a robot without a 6-D pose mode")
    elif mode not in modes:
        raise ValueError(f"mode: expected one of {', '.join(map(repr, modes))}, got {mode!r}")
    else:
        chosen = modes[mode]
    settings = (settings or Settings.of(base)).checked()
    sc = base
    if chosen.task_type != base.task.type or chosen.model is not None:
        spec = replace(base.task, type=chosen.task_type, waypoints=(_default_waypoint(),))
        sc = replace(sc, task=spec)
        if chosen.model is not None:
            sc = replace(sc, model=chosen.model, model_options=dict(chosen.options), urdf=None)
    sc = replace(
        sc,
        task=replace(
            sc.task, weight=settings.weight, gain=settings.gain, lm_damping=settings.lm_damping
        ),
        controller=replace(
            sc.controller,
            solver=settings.solver,
            joint_limits=settings.joint_limits,
            velocity_limits=settings.velocity_limits,
            null_space=settings.null_space,
            on_conflict="soften",
        ),
    )
    # the same robot unless the mode needs another model (built from the same start)
    robot, q0 = (robot0, q00) if chosen.model is None else runner.build_robot(sc)
    parts = _task_parts(sc, robot, q0)
    plant = None
    if settings.dynamics != "off":
        if chosen.model is not None and not sc.dynamics.actuated and not robot.facts.default_scheme:
            # a mode's own model (000 §6's passive grasp) declares no scheme: the one that drives
            # the object best from this start (well_conditioned_scheme)
            scheme = well_conditioned_scheme(robot, q0, sc)
            sc = replace(sc, dynamics=replace(sc.dynamics, actuated=scheme))
        plant = build_plant(sc, robot, q0, parts["task"], settings.dynamics, period)
    return World(plant=plant, base=base, scenario=sc, mode=chosen.label, modes=modes,
                 settings=settings, robot=robot, q0=q0.copy(), **parts)  # fmt: skip


def compliance_world(
    base: scenario_spec.Scenario, mode: str | None, settings: Settings | None, period: float
) -> World:
    """A compliance scenario's world (002's simulation, :mod:`qpctrl.ui.compliance`): its
    robot at its start posture, the plant and both designs (multi-point first), and, for the
    parts of a World a task mode uses, a point-to-point task at the start posture (built, never
    stepped: the mode's panel refuses task settings)."""
    if mode is not None and mode != cm.MODE:
        raise ValueError(f"mode: expected {cm.MODE!r} (a compliance scenario), got {mode!r}")
    robot, q0 = runner.build_robot(base)
    sim = cm.build_compliance(base, robot, q0, period)
    settings = (settings or Settings.of(base)).checked()
    spec = replace(base.task, type="point_to_point", waypoints=(_default_waypoint(),))
    sc = replace(base, task=spec)
    return World(
        base=base, scenario=sc, mode=cm.MODE, modes={cm.MODE: Mode(cm.MODE, "compliance")},
        settings=settings, robot=robot, q0=sim.plant.q0.copy(), compliance=sim,
        **_task_parts(sc, robot, sim.plant.q0),
    )  # fmt: skip


def ghost_scenario(sc: scenario_spec.Scenario) -> scenario_spec.Scenario:
    """The ghost's scenario: the reference law (000 eq. 33-34) on the object task alone, as
    ``qpctrl run``'s "pseudo" comparison (the law has no place for a stack's terms)."""
    return replace(sc, controller=replace(sc.controller, solver="reference"), tasks=(),
                   constraints=())  # fmt: skip


def _task_parts(sc: scenario_spec.Scenario, robot: Robot, q0: np.ndarray) -> dict[str, Any]:
    """A World's task side at q0: the task and its controller, the ghost's (the reference law),
    both chains and object frames updated there, the task's duration."""
    task, play, traj = runner.build_task(sc, robot)
    ghost_task, ghost_play, _ = runner.build_task(sc, robot)
    ghost_sc = ghost_scenario(sc)
    chain, ghost_chain = ClosedChain(robot), ClosedChain(robot)
    chain.update(q0)
    ghost_chain.update(q0)
    obj, ghost_obj = ObjectFrame(robot), ObjectFrame(robot)
    obj.update(chain)
    ghost_obj.update(ghost_chain)
    return {"task": task, "play": play, "controller": runner.build_controller(sc, robot, task),
            "ghost_task": ghost_task, "ghost_play": ghost_play,
            "ghost": runner.build_controller(ghost_sc, robot, ghost_task),
            "duration": float(traj.duration), "chain": chain, "obj": obj,
            "ghost_chain": ghost_chain, "ghost_obj": ghost_obj}  # fmt: skip


@dataclass(frozen=True)
class Readouts:
    """What the panel shows, with units (None: not available yet)."""

    status: str
    target_error_mm: float | None  #: the object (or the plane's point) against the user's target
    target_error_deg: float | None  #: 6-D mode: the orientation's error
    target_m: tuple[float, float, float]  #: where the target is now (m, world axes)
    closure_um: float | None
    closure_rad: float | None
    step_us: float | None  #: whole control step, averaged over the last WINDOW s
    solve_us: float | None  #: the solver's own solve within it
    rate_hz: float | None  #: steps per second reached over the last WINDOW s
    margin_deg: float | None  #: the smallest joint-limit margin
    margin_joint: str
    sigma: dict[str, float]  #: σ_min of each arm (limb_...), of J_c and of the task rows
    playing: bool
    following: str  #: "scenario", "target" or "start"
    time_s: float  #: simulated time since the load or reset
    recording: int  #: steps recorded
    ghost: str  #: the ghost's line ("" when off)
    messages: list[str]
    #: dynamic mode: the law, and per actuator (name, τ applied, τ asked, τ_max) in N·m
    law: str = ""
    torques: tuple[tuple[str, float, float, float], ...] = ()
    #: which implementation ran the last step: "compiled" or "python" (and why: a term without a
    #: compiled counterpart, another solver)
    implementation: str = ""
    finished: bool = False  #: the scenario's waypoints are over (its target holds the last one)
    speed: float = 1.0  #: the real-time factor in force (simulated time per wall time)
    #: why the ghost cannot run in this mode ("" where it can: the kinematic QP's modes)
    ghost_unavailable: str = ""


@dataclass(frozen=True)
class JointRow:
    name: str
    q: float
    qdot: float
    lower: float
    upper: float
    margin: float  #: rad, to the nearer limit (negative: beyond it)
    near: bool  #: within NEAR_LIMIT of a limit
    tau: float | None = None  #: N·m, dynamic mode, an actuator: the torque applied
    effort: float | None = None  #: N·m, its limit


class Recording:
    """One recording: the steps of one run from its own start (``t`` counted from it, 0 at the
    tick of Record or at the restart that began it), in the columns of ``qpctrl run``'s trajectory
    files, and the target in force at each step (for the replay; not exported: the files keep
    ``qpctrl run``'s columns). ``world``: the world it records (its robot, scenario, settings);
    ``number`` counts the session's recordings (1, 2, ...); ``start_steps``: the session's step
    count at its start. The rows are kept in arrays that double when full (no allocation per step
    but the status's text)."""

    SCALARS = ("t", "task_error", "closure_position", "closure_rotation", "solve_time",
               "step_time", "iterations", "violation", "limit_margin")  # fmt: skip

    def __init__(
        self,
        world: World | None = None,
        number: int = 0,
        start_steps: int = 0,
        limit: float = MAX_RECORD_SECONDS,
    ) -> None:
        self.world = world
        self.number = number
        self.start_steps = start_steps
        self.limit = limit  #: s from its start: it stops there
        self.ended = ""  #: why it ended ("" while it records, or before its first step)
        self.status: list[str] = []
        self._n = 0
        self._buffers: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return self._n

    @property
    def name(self) -> str:
        """How the panel names it: "recording 2 (point_to_point)"."""
        scenario = f" ({self.world.base.name})" if self.world is not None else ""
        return f"recording {self.number}{scenario}"

    @property
    def duration(self) -> float:
        """s: the time of its last row (0 when empty)."""
        return float(self._buffers["t"][self._n - 1]) if self._n else 0.0

    def _grow(self, nq: int, na: int) -> None:
        size = max(256, 2 * len(self._buffers.get("t", ())))
        shapes: dict[str, tuple[int, ...]] = {name: () for name in self.SCALARS}
        shapes.update(q=(nq,), qdot=(nq,), tau=(na,), tau_asked=(na,), target=(3,),
                      target_rotation=(3, 3))  # fmt: skip
        grown = {}
        for name, shape in shapes.items():
            dtype = np.int64 if name == "iterations" else float
            grown[name] = np.empty((size, *shape), dtype=dtype)
            if name in self._buffers:
                grown[name][: self._n] = self._buffers[name][: self._n]
        self._buffers = grown

    def add(
        self, t: float, res: StepResult | DynamicStep, task_error: float, target: pin.SE3
    ) -> None:
        """One row: the step ``res`` ending at ``t`` (s from the recording's start), the task's
        error and the target in force."""
        na = len(res.tau) if isinstance(res, DynamicStep) else 0
        if self._n == len(self._buffers.get("t", ())):
            self._grow(len(res.q), na)
        b, k = self._buffers, self._n
        b["t"][k] = t
        b["q"][k] = res.q
        b["qdot"][k] = res.qdot
        if isinstance(res, DynamicStep) and na == b["tau"].shape[1]:
            b["tau"][k] = res.tau
            b["tau_asked"][k] = res.asked
        b["task_error"][k] = task_error
        b["closure_position"][k] = res.closure_position_error
        b["closure_rotation"][k] = res.closure_rotation_error
        b["solve_time"][k] = res.solve_time
        b["step_time"][k] = res.step_time
        b["iterations"][k] = res.iterations
        b["violation"][k] = res.violation
        b["limit_margin"][k] = res.limit_margin
        b["target"][k] = target.translation
        b["target_rotation"][k] = target.rotation
        self.status.append(res.status)
        self._n += 1

    def column(self, name: str) -> np.ndarray:
        """A copy of one column's rows (``t``, ``q``, ``target``, ...; :data:`runner.PER_STEP`)."""
        if not self._n:
            return np.zeros((0, 0)) if name in ("q", "qdot", "tau", "tau_asked") else np.zeros(0)
        return self._buffers[name][: self._n].copy()

    def result(self, world: World | None = None) -> runner.RunResult:
        """The recording as a :class:`runner.RunResult` (of its own world; ``world`` for a
        recording made without one)."""
        world = self.world if self.world is not None else world
        if world is None:
            raise ValueError("recording: it records no world")
        plant = world.plant
        torques: dict[str, Any] = {}
        if plant is not None and self._n and self._buffers["tau"].shape[1] == len(plant.names):
            torques = {
                "torque_names": list(plant.names),
                "tau": self.column("tau"),
                "tau_asked": self.column("tau_asked"),
                "effort": plant.effort.copy(),
                "dynamics": {"law": plant.law_name, "dt_s": plant.dt},
            }
        arrays: dict[str, Any] = {name: self.column(name) for name in runner.PER_STEP}
        return runner.RunResult(
            scenario=world.scenario,
            solver=world.settings.solver,
            label="ui recording",
            joint_names=world.robot.joint_names,
            lower=world.robot.lower,
            upper=world.robot.upper,
            step_status=list(self.status),
            q0=world.q0,
            **arrays,
            **torques,
        )


class Session:
    """See the module docstring. ``rate``: the control loop's rate (Hz), for the readouts."""

    MAX_SPEED = MAX_SPEED
    MAX_TURN = MAX_TURN

    def __init__(self, scenario: str | Path | scenario_spec.Scenario, rate: float = 100.0) -> None:
        self.lock = threading.RLock()
        self.messages = MessageBoard()
        self.rate = Range(0.0, 1e4, low_open=True, unit="Hz").check(rate, "rate")
        self.period = 1.0 / self.rate
        base = (
            scenario
            if isinstance(scenario, scenario_spec.Scenario)
            else scenario_spec.load(scenario)
        )
        self.playing = True
        self.ghost_on = False
        self.speed = 1.0  #: the real-time factor (SPEED): control steps per loop tick
        self._owed = 0.0  #: the steps owed to the real-time factor (step_if_playing)
        self.recording = False  #: the Record box: the steps go into ``record``
        self.record = Recording()  #: the recording in progress, or the last one begun
        self.last_finished: Recording | None = None  #: the last recording that ended with rows
        self.record_limit = MAX_RECORD_SECONDS  #: s from a recording's start (RECORD_LIMIT)
        self.generation = 0  #: counts worlds: the scene rebuilds what a new world changes
        #: the stack the Stack folder edits (qpctrl.ui.stack): made for each scenario loaded
        self.stack = stack_ui.StackState.of(base)
        #: held while a controller is rebuilt from ``world.scenario`` (a setting, a stack edit):
        #: one at a time, so that neither loses the other's change (the loop does not take it)
        self.rebuilds = threading.Lock()
        self._install(build_world(base, None, None, self.period))

    # -- the world: load, mode, settings, reset -------------------------------------------------------
    def _install(self, world: World, keep_ghost: bool = False) -> None:
        """Swap in a new world (under the lock: a few assignments)."""
        with self.lock:
            self.world = world
            self.q = world.q0.copy()
            self.q_ghost = world.q0.copy()
            self.qdot = np.zeros(world.robot.nq)
            self.result: StepResult | DynamicStep | ComplianceStep | None = None
            self.goal: pin.SE3 | None = None  #: the user's target (gizmo or typed)
            self.following = "scenario"  #: "scenario": the waypoints play; "target": the user's
            self.t = 0.0
            self.steps = 0
            self.ghost_stopped = ""
            self.ghost_stopped_t = 0.0  #: the simulated time the ghost stopped at
            if self.ghost_on and self.ghost_unavailable(world):  # (dynamics, compliance)
                self.ghost_on = False
                self.messages.post(
                    "event.ghost", "info", f"ghost off: {self.ghost_unavailable(world)}"
                )
            self._times = np.full((1024, 3), np.nan)  # wall time, step time, solve time
            self._qdots = np.zeros((CHATTER_STEPS, world.robot.nq))
            self._errors = np.zeros(CHATTER_STEPS)  # m: the object's distance to the target
            self._k = 0
            #: compliance and dynamic modes: why the simulation stopped ("" while it runs), per tick the
            #: wall time and the simulated time (the real-time factor)
            self.diverged = ""
            self._ticks: deque[tuple[float, float]] = deque(maxlen=1024)
            self._speed: float | None = None  #: simulated s per wall s, the last measured
            self._step_s: float | None = None  #: s per integration step, the last measured
            self._measured: tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = (
                None
            )
            self.generation = getattr(self, "generation", 0) + 1
            if self.stack.base is not world.base:
                self.stack = stack_ui.StackState.of(world.base)  # (a Reset keeps the edits)
            self.messages.clear_prefix("condition.")
            self._refresh_display()

    def load(self, scenario: str | Path | scenario_spec.Scenario) -> None:
        """Load a scenario (its own task, settings and waypoints, played from t = 0)."""
        base = (
            scenario
            if isinstance(scenario, scenario_spec.Scenario)
            else scenario_spec.load(scenario)
        )
        world = build_world(base, None, None, self.period)  # (outside the lock: refused first)
        with self.lock:  # (no step between the new world and the new recording)
            self._install(world)
            self._restart_recording("load")  # (compliance mode records nothing)
        what = "playing its waypoints"
        if world.compliance is not None:
            what = f"{world.compliance.label}, pull the object with the force gizmo"
        self.messages.post("event.loaded", "info", f"loaded {base.name} ({world.mode}): {what}")

    def set_mode(self, mode: str) -> None:
        """The same scenario in another task mode, with the settings in force."""
        world = build_world(self.world.base, mode, self.world.settings, self.period)
        with self.lock:
            self._install(world)
            self._restart_recording("mode change")
        self.following = "start"
        self.messages.post("event.mode", "info", f"mode: {world.mode}")

    def configure(self, **changes: Any) -> Settings:
        """Change settings (``solver=``, ``joint_limits=``, ``weight=``...): validated first; the
        task's own settings are applied at once, the controller's by new controllers built outside
        the lock and swapped in (one rebuild at a time: :attr:`rebuilds`)."""
        with self.rebuilds:
            return self._configure(**changes)

    def _configure(self, **changes: Any) -> Settings:
        world = self.world
        if world.compliance is not None:
            raise ValueError(
                f"settings: {', '.join(changes) or 'none'}: compliance mode has no task or "
                "controller settings (002's joint PD drives the arms; choose the design and the force)"
            )
        try:
            new = replace(world.settings, **changes).checked()
        except TypeError as exc:
            raise ValueError(f"settings: {exc}") from None
        task_keys = {"weight", "gain", "lm_damping"}
        if "dynamics" in changes and new.dynamics != world.settings.dynamics:
            fresh = build_world(world.base, world.mode, new, self.period)  # refused: no change
            fresh.modes = world.modes
            generation = self.generation
            with self.lock:
                self._install(fresh)
                self._restart_recording("dynamics change")
            self.generation = generation  # same robot: the scene keeps its geometry
            self.messages.post("event.dynamics", "info", f"dynamics: {new.dynamics}" + (
                f" ({fresh.plant.law_name}, simulated at {fresh.plant.dt * 1e3:g} ms); restarted "
                "from the start configuration" if fresh.plant is not None else
                " (the kinematic QP); restarted from the start configuration"))  # fmt: skip
            return new
        if set(changes) <= task_keys:
            with self.lock:
                for task in (world.task, world.ghost_task):
                    task.configure(weight=new.weight, gain=new.gain, lm_damping=new.lm_damping)
                world.settings = new
            return new
        sc = replace(
            world.scenario,
            task=replace(
                world.scenario.task, weight=new.weight, gain=new.gain, lm_damping=new.lm_damping
            ),
            controller=replace(
                world.scenario.controller,
                solver=new.solver,
                joint_limits=new.joint_limits,
                velocity_limits=new.velocity_limits,
                null_space=new.null_space,
            ),
        )
        for task in (world.task, world.ghost_task):
            task.configure(weight=new.weight, gain=new.gain, lm_damping=new.lm_damping)
        controller = runner.build_controller(sc, world.robot, world.task)
        ghost_sc = ghost_scenario(sc)
        ghost = runner.build_controller(ghost_sc, world.robot, world.ghost_task)
        plant = world.plant
        if plant is not None:  # the torque QP's bounds and backend follow the settings
            plant = build_plant(sc, world.robot, world.q0, world.task, new.dynamics, self.period)
        with self.lock:
            world.scenario, world.settings = sc, new
            world.controller, world.ghost = controller, ghost
            if plant is not None and world.plant is not None:
                plant.law = _carry_integral(world.plant.law, plant.law)
                world.plant = plant
        return new

    def passive_grasp_offer(self) -> str:
        """The task mode the :data:`PASSIVE_GRASP_DYNAMICS` button switches to, or "" where it does
        not apply: it applies when dynamics is off and the mode in force cannot have it (its
        robot's actuation scheme is singular at the start, or it has none) while the scenario offers
        the passive-grasp model's 6-D pose mode (000 §6; :func:`modes_for`). Decided once per
        world."""
        world = self.world
        cached: tuple[World, str] | None = getattr(self, "_offer", None)
        if cached is not None and cached[0] is world:
            return cached[1]
        label = ""
        passive = [m.label for m in world.modes.values() if m.model is not None]
        if world.plant is None and world.compliance is None and passive:
            try:
                plant, _ = scenario_dynamic.build_dynamics(world.scenario, world.robot)
                plant.terms(world.q0, np.zeros(world.robot.nq))
            except (SingularSchemeError, scenario_spec.ScenarioError):
                label = passive[0] if world.mode not in passive else ""
        self._offer: tuple[World, str] = (world, label)
        return label

    def passive_grasp_dynamics(self, law: str = "torque QP") -> None:
        """The way into dynamics from a posture the robot's scheme cannot drive (the button): the
        passive-grasp model's 6-D pose mode (:meth:`passive_grasp_offer`), actuated by the scheme
        that drives it best from this start (:func:`well_conditioned_scheme`), with the dynamics
        ``law`` on, from the start configuration. Refused (nothing changed) where it does not
        apply."""
        label = self.passive_grasp_offer()
        if not label:
            raise ValueError(
                f"{PASSIVE_GRASP_DYNAMICS}: only where dynamics is off and the robot's own "
                f"actuation scheme cannot drive the object ({self.world.base.name} in mode "
                f"{self.world.mode!r}: choose the dynamics in the Dynamics list)"
            )
        world = self.world
        new = replace(world.settings, dynamics=DYNAMICS.check(law, "dynamics")).checked()
        fresh = build_world(world.base, label, new, self.period)  # (outside the lock)
        assert fresh.plant is not None
        with self.lock:
            self._install(fresh)
            self._restart_recording("dynamics change")
        self.following = "start"
        self.messages.post("event.dynamics", "info",
                           f"dynamics: {law} on the passive-grasp model (mode {label}; actuated: "
                           f"{', '.join(fresh.plant.names)}, the scheme that holds the object "
                           "with the most margin from this start); started from the start "
                           "configuration")  # fmt: skip

    def reset(self) -> None:
        """Back to the start configuration and the start target (the scenario plays again); the
        settings in force are kept; the robot's geometry is not rebuilt."""
        world = self.world
        fresh = build_world(world.base, world.mode, world.settings, self.period)
        fresh.modes = world.modes
        text = "reset to the start configuration"
        if fresh.compliance is not None and world.compliance is not None:
            fresh.compliance.design = world.compliance.design  # (the design and the gain kept)
            fresh.compliance.gain = world.compliance.gain
            text += f" and the scenario's force {_force_text(fresh.compliance)}"
        generation = self.generation
        with self.lock:
            self._install(fresh)
            self._restart_recording("reset")
        self.generation = generation  # same robot: the scene keeps its geometry
        self.messages.post("event.reset", "info", text)

    # -- the stack (qpctrl.ui.stack) ----------------------------------------------------------------------
    def stack_rows(self) -> list[stack_ui.StackRow]:
        """The stack as the panel lists it: the object task, then each term, on or off, with
        its current error (:func:`.stack.rows`)."""
        return stack_ui.rows(self)

    def stack_planes(self) -> list[stack_ui.PlaneHandle]:
        """The stack's half-spaces as the scene draws them (lock held: :func:`.stack.planes`)."""
        return stack_ui.planes(self)

    def stack_links(self) -> list[str]:
        """The links a half-space may be added on (the model's joints)."""
        return stack_ui.links(self)

    def set_stack_term(
        self, name: Any, priority: Any = None, weight: Any = None, on: Any = None
    ) -> TermSpec:
        """A stack term's priority, weight or on/off, live (:func:`.stack.set_term`); ValueError
        naming the field otherwise, nothing changed."""
        return stack_ui.set_term(self, name, priority, weight, on)

    def add_posture(self) -> TermSpec:
        """A soft posture task on the joints' values now (:func:`.stack.add_posture`)."""
        return stack_ui.add_posture(self)

    def add_half_space(self, link: Any) -> TermSpec:
        """A hard half-space 1 cm below ``link`` now (:func:`.stack.add_half_space`)."""
        return stack_ui.add_half_space(self, link)

    # -- targets ---------------------------------------------------------------------------------------
    def set_goal(self, position: Any, rotation: Any | None = None, source: str = "target") -> None:
        """The user's target: a position (m) and in 6-D mode a rotation matrix; followed at a
        bounded speed. Refused (nothing changes) unless finite and of the right shape."""
        self._no_target(source)
        p = _position(position, f"{source}: ", "the target is unchanged")
        R = None
        if rotation is not None:
            R = np.asarray(rotation, dtype=float) if _is_numeric(rotation) else None
            if R is None or R.shape != (3, 3) or not np.all(np.isfinite(R)):
                raise ValueError(
                    f"{source}: expected a rotation (3 by 3 finite numbers), got "
                    f"{_words(rotation)}; the target is unchanged"
                )
            if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
                raise ValueError(
                    f"{source}: expected a rotation matrix (orthonormal, determinant 1), got "
                    f"{_words(R)}; the target is unchanged"
                )
        with self.lock:
            rot = (
                R
                if R is not None
                else (self.goal.rotation if self.goal is not None else self._target_rotation())
            )
            self.goal = pin.SE3(rot, p)
            self.following = "target"
            self.messages.clear("condition.out_of_reach")

    def set_plane(self, normal: Any, point: Any, source: str = "plane") -> None:
        """Point on plane: the plane through ``point`` with ``normal`` (both checked finite, the
        normal non-zero)."""
        self._no_target(source)
        n = np.asarray(normal, dtype=float) if _is_numeric(normal) else None
        if n is None or n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise ValueError(
                f"{source}: the normal: expected 3 finite numbers, not all 0 (any length), got "
                f"{_words(normal)}; the plane is unchanged"
            )
        p = _position(point, f"{source}: the point: ", "the plane is unchanged")
        world = self.world
        if not world.plane:
            raise ValueError(f"{source}: the task is not point on plane (the mode is {world.mode})")
        with self.lock:
            for task in (world.task, world.ghost_task):
                assert isinstance(task, PointOnPlaneTask)
                task.set_plane_through(n / np.linalg.norm(n), p)
            self.goal = pin.SE3(_frame_with_z(n), p)
            self.following = "target"

    def _no_target(self, source: str) -> None:
        if self.world.compliance is not None:
            raise ValueError(
                f"{source}: compliance mode has no task target; pull the object with the force "
                "gizmo or type the force (Compliance)"
            )

    # -- compliance mode (002) ----------------------------------------------------------------------
    def _sim(self, source: str) -> ComplianceSim:
        sim = self.world.compliance
        if sim is None:
            raise ValueError(
                f'{source}: only in compliance mode (load a type = "compliance" scenario, '
                f"e.g. mpcc_planar); {self.world.base.name} is in {self.world.mode!r}"
            )
        return sim

    def set_force(self, force: Any, source: str = "force", origin: str = "typed") -> np.ndarray:
        """The force on the object's centre, (f_x N, f_y N, m_z N·m) in base axes (in translation
        (f_x, f_y, f_z) N), from the next integration step on (the simulation goes on); ValueError
        naming the component (``source``.f_y: within ±50 N, m_z within ±1.5 N·m), nothing
        changed. ``origin`` is shown beside it ("typed", "the gizmo", ...)."""
        sim = self._sim(source)
        f = cm.check_force(force, source, sim.space)
        with self.lock:
            sim.plant.force = f.copy()
            sim.force_source = "released" if not f.any() else origin
        return f

    def set_force_component(self, name: str, value: Any) -> np.ndarray:
        """One component of the force (``name`` "f_x", "f_y", "m_z" in the plane, or "f_z" in
        translation), the others kept."""
        sim = self._sim(f"force.{name}")
        Choice(sim.components).check(name, "force component")
        with self.lock:
            f = sim.force
            try:
                f[sim.components.index(name)] = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"force.{name}: expected a number, got {value!r}") from None
            return self.set_force(f, "force")

    def set_force_from_gizmo(self, position: Any, rotation: Any) -> np.ndarray:
        """The force of a force gizmo at ``position`` (m) turned by ``rotation`` (a rotation
        matrix): (f_x, f_y) = the gain × its offset from the object's rest in the plane, m_z =
        MOMENT_GAIN × its turn about the normal, clamped to the ranges (and said so)."""
        sim = self._sim("force gizmo")
        f, clamped = cm.force_of_gizmo(sim, position, rotation)
        with self.lock:
            sim.plant.force = f.copy()
            sim.force_source = "the gizmo"
        if clamped:
            bounds = f"±{cm.FORCE.high:g} N" + (
                f" / ±{cm.MOMENT.high:g} N·m" if sim.space == "plane" else ""
            )
            self.messages.post("event.clamped", "info",
                               f"force gizmo: {', '.join(clamped)} clamped to {bounds}")  # fmt: skip
        return f

    def set_gizmo_gain(self, gain: str) -> None:
        """The force gizmo's gain (a label of :data:`compliance.GAINS`); the force is kept (the
        gizmo moves to it)."""
        sim = self._sim("gizmo gain")
        label = cm.GAIN.check(gain, "gizmo gain")
        with self.lock:
            sim.gain = label

    def release(self) -> None:
        """The force to zero (the object springs back to its rest under the design's PD)."""
        self.set_force(np.zeros(3), "release", "released")

    def scenario_force(self) -> None:
        """The scenario's own force again."""
        sim = self._sim("scenario force")
        self.set_force(sim.scenario_force, "scenario force", "the scenario's")

    def set_design(self, design: str) -> None:
        """The design driving the arms: a label of :data:`compliance.DESIGNS` or its run ("mpcc",
        "object_only"). A change restarts from the start posture θ(0) with the force kept (each
        design's response from rest, as 002 Fig. 6-7 compare them); the same design changes
        nothing."""
        sim = self._sim("design")
        key = cm.design_key(design)
        if key == sim.design:
            return
        world = self.world
        generation = self.generation
        with self.lock:
            sim.design = key
            self._install(world)  # the same world, from θ(0), its force kept
            self.generation = generation  # (the same robot and nodes)
        self.messages.post("event.design", "info", f"design: {sim.label}; restarted from the start "
                           f"posture, force {_force_text(sim)} kept")  # fmt: skip

    def _step_compliance(self, world: World, sim: ComplianceSim) -> ComplianceStep | None:
        """``sim.substeps`` integration steps under the design's PD (lock held); a divergence or a
        failed step stops the simulation there (the last finite state kept) until a reset."""
        if self.diverged:
            self.messages.post(
                "event.step",
                "error",
                f"not stepped: the simulation {self.diverged}; Reset (R) restarts it",
            )
            return None
        start = time.perf_counter()
        q, qd, done, why = cm.integrate(sim, self.q, self.qdot, self.steps, sim.substeps,
                                        world.robot.joint_names)  # fmt: skip
        spent = time.perf_counter() - start
        self.steps += done
        self.t = self.steps * sim.dt
        world.chain.update(q)
        e = world.chain.closure_error()
        gap, turn = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
        if not why and max(gap, turn) > cm.MAX_DRIFT:
            why = (f"the loop opened by {gap * 1e3:.3g} mm / {turn:.3g} rad at t = {self.t:.4f} s "
                   f"(more than {cm.MAX_DRIFT:g})")  # fmt: skip
        if why:
            self.diverged = f"diverged: {why}"
            self.messages.hold("condition.diverged", "error",
                               f"simulation stopped, {self.diverged}. Reset (R) restarts from the start posture")  # fmt: skip
        now = time.perf_counter()
        self._ticks.append((now, self.t))
        if not done:
            world.chain.update(self.q)
            return None
        res = ComplianceStep(
            q=q, qdot=qd, status="diverged" if why else "running", substeps=done,
            step_time=spent / done, closure_position_error=gap, closure_rotation_error=turn,
            tau=np.array(sim.pd.last), stopped=why,
        )  # fmt: skip
        self.messages.clear("event.step")
        self.q, self.qdot, self.result = q, qd, res
        self._times[self._k % len(self._times)] = (now, res.step_time, 0.0)
        self._qdots[self._k % CHATTER_STEPS] = qd
        self._k += 1
        self._refresh_display()
        return res

    def compliance_measure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """At the state in force: the object's displacement (dx, dy m, dφ rad), each virtual
        object's in its frame at θ(0) (n × 3), each clearance (n × m, m; < 0 inside), from
        :class:`~qpctrl.scenarios.compliance.Recorder` (computed once per state)."""
        sim = self._sim("compliance_measure")
        with self.lock:
            cached = self._measured
            if cached is None or not np.array_equal(cached[0], self.q):
                cached = (self.q.copy(), sim.recorder.at(self.q))
                self._measured = cached
            return cached[1]

    def compliance_readouts(self) -> ComplianceReadouts:
        """What the panel shows in compliance mode (and the conditions that hold: paused, a
        divergence, a link inside a wall)."""
        sim = self._sim("compliance_readouts")
        with self.lock:
            obj, virt, clear = self.compliance_measure()
            world = self.world
            closure = world.chain.closure_error()
            now = time.perf_counter()
            times = self._times[~np.isnan(self._times[:, 0])]
            recent = times[times[:, 0] > now - WINDOW]
            ticks = [(w, t) for w, t in self._ticks if w > now - WINDOW]
            # (paused: the speed and the step time of the last WINDOW s played)
            if len(ticks) > 2 and ticks[-1][0] > ticks[0][0]:
                self._speed = (ticks[-1][1] - ticks[0][1]) / (ticks[-1][0] - ticks[0][0])
            if len(recent):
                self._step_s = float(recent[:, 1].mean())
            f = sim.force
            names, walls = sim.virtual_names, sim.obstacle_names
            clearance = tuple(
                (names[i], walls[j], float(clear[i, j]) * 1e3)
                for i in range(len(names)) for j in range(len(walls))
            )  # fmt: skip
            m = self.messages
            if not self.playing:
                m.hold("condition.paused", "info", "paused: space or Play to go on, S to step")
            else:
                m.clear("condition.paused")
            inside = [c for c in clearance if c[2] < 0.0]
            if inside:
                m.hold("condition.collision", "warning", "; ".join(
                    f"collision: {n}'s centreline {-c:.3g} mm inside the {w}" for n, w, c in inside))  # fmt: skip
            else:
                m.clear("condition.collision")
            status = self.diverged or (
                "not stepped yet" if self.result is None and not self.steps
                else "running" if self.playing else "paused"
            )  # fmt: skip
            return ComplianceReadouts(
                status=status,
                design=sim.label,
                title=sim.title,
                force=(float(f[0]), float(f[1]), float(f[2])),
                force_source=sim.force_source,
                gain=sim.gain,
                object=(float(obj[0]) * 1e3, float(obj[1]) * 1e3, float(obj[2]) * 1e3),
                virtual=tuple(
                    (names[i], float(v[0]) * 1e3, float(v[1]) * 1e3, float(v[2]) * 1e3)
                    for i, v in enumerate(virt)
                ),
                q=tuple(float(x) for x in self.q),
                space=sim.space,
                clearance=clearance,
                time_s=self.t,
                real_time=self._speed,
                step_us=self._step_s * 1e6 if self._step_s is not None else None,
                substeps=sim.substeps,
                dt=sim.dt,
                closure_um=float(np.linalg.norm(closure[:3])) * 1e6,
                playing=self.playing,
                diverged=self.diverged,
                messages=self.messages.texts(),
            )

    def _target_rotation(self) -> np.ndarray:
        """The target's orientation: the pose task's, else the world axes (a point target)."""
        task = self.world.task
        if isinstance(task, ObjectPoseTask):
            return np.array(task.target.rotation)
        return np.eye(3)

    def target(self) -> pin.SE3:
        """Where the target is now (the user's, or the scenario's reference when it plays)."""
        with self.lock:
            if self.goal is not None and self.following == "target":
                return self.goal.copy()
            task = self.world.task
            if isinstance(task, ObjectPoseTask):
                return task.target.copy()
            if isinstance(task, ObjectPointTask):
                return pin.SE3(self._target_rotation(), np.array(task.target))
            assert isinstance(task, PointOnPlaneTask)
            p = np.array(self.world.obj.position)
            p += (task.offset - float(task.normal @ p)) * task.normal
            return pin.SE3(_frame_with_z(task.normal), p)

    def _follow(self, dt: float) -> None:
        """Move the tasks' targets towards the user's target by at most MAX_SPEED·dt (and
        MAX_TURN·dt), with that motion fed forward; or play the scenario's waypoints."""
        world = self.world
        if self.following == "scenario":
            world.play(min(self.t, world.duration))
            if self.ghost_on:
                world.ghost_play(min(self.t, world.duration))
            return
        goal = self.goal
        if goal is None or self.following != "target":
            return
        for task in (world.task, world.ghost_task):
            if isinstance(task, ObjectPointTask):
                d = goal.translation - task.target
                n = float(np.linalg.norm(d))
                step = d if n <= self.MAX_SPEED * dt else d * (self.MAX_SPEED * dt / n)
                task.set_target(task.target + step, step / dt if n > 1e-12 else None)
            elif isinstance(task, ObjectPoseTask):
                cur = task.target
                d = goal.translation - cur.translation
                n = float(np.linalg.norm(d))
                step = d if n <= self.MAX_SPEED * dt else d * (self.MAX_SPEED * dt / n)
                w = pin.log3(goal.rotation @ cur.rotation.T)
                a = float(np.linalg.norm(w))
                turn = w if a <= self.MAX_TURN * dt else w * (self.MAX_TURN * dt / a)
                task.set_target(pin.SE3(pin.exp3(turn) @ cur.rotation, cur.translation + step))

    # -- the step --------------------------------------------------------------------------------------
    def step_if_playing(self) -> StepResult | DynamicStep | ComplianceStep | None:
        """:meth:`step` if playing, checked under the lock (the loop's call: a pause taken under
        the lock is never followed by a step)."""
        with self.lock:
            if not self.playing:
                return None
            # the real-time factor: speed steps a tick on average (0.5: one every other tick)
            self._owed = min(self._owed + self.speed, SPEED.high + 1.0)
            res = None
            while self._owed >= 1.0 - 1e-9:
                self._owed -= 1.0
                res = self.step()
            return res

    def set_speed(self, value: Any) -> float:
        """The real-time factor (:data:`SPEED`: simulated time per wall time, 0.1 to 2): the loop
        runs that many control steps a tick on average (each a dynamic or compliance mode's whole
        tick of simulation steps). ValueError naming the field otherwise; nothing changes."""
        v = SPEED.check(value, "Speed (× real time)")
        with self.lock:
            self.speed = float(v)
            self._owed = 0.0
        return self.speed

    @property
    def scenario_finished(self) -> bool:
        """The scenario's waypoints are over (played to their end; the target holds the last)."""
        return (
            self.following == "scenario"
            and self.world.compliance is None
            and self.t >= self.world.duration
        )

    def step(self) -> StepResult | DynamicStep | ComplianceStep | None:
        """One control step of the QP (and of the ghost when on); a refused step keeps q and says
        why in the messages. Returns the step's result (None if refused). In compliance mode,
        :attr:`ComplianceSim.substeps` integration steps of the closed chain under the design's PD
        and the force in force."""
        with self.lock:
            world = self.world
            if world.compliance is not None:
                return self._step_compliance(world, world.compliance)
            res: StepResult | DynamicStep | None
            if world.plant is not None:
                res = self._step_dynamics(world, world.plant)
                if res is None:
                    return None
            else:
                dt = world.controller.dt
                self._follow(dt)
                try:
                    res = world.controller.step(self.q)
                except Exception as exc:  # a conflict or a solver failure: keep q, report, go on
                    self.messages.post("event.step", "error", f"step refused: {exc}")
                    return None
                self.steps += 1
                self.t = self.steps * dt  # (as the runner counts: k·dt, not a running sum)
            self.messages.clear("event.step")
            self.q = res.q
            self.qdot = res.qdot
            self.result = res
            k = self._k % len(self._times)
            self._times[k] = (time.perf_counter(), res.step_time, res.solve_time)
            self._qdots[self._k % CHATTER_STEPS] = res.qdot
            self._k += 1
            if self.ghost_on and not self.ghost_stopped and world.plant is None:
                self._step_ghost()
            self._refresh_display()
            self._errors[(self._k - 1) % CHATTER_STEPS] = self._distance()
            if self.recording:
                self._record_step(world, res)
            return res

    def _record_step(self, world: World, res: StepResult | DynamicStep) -> None:
        """The step into the recording, t counted from its start (lock held); at the limit the
        recording stops (the box unticked) and a held message says so, with the steps kept."""
        rec = self.record
        t = (self.steps - rec.start_steps) * world.dt  # (as the runner counts: k·dt)
        rec.add(t, res, float(world.task.error_norm()), self.target())
        if t >= rec.limit * (1.0 - 1e-12):
            self.recording = False
            self._end_recording("its limit")
            self.messages.hold(
                "record.limit",
                "warning",
                f"recording {rec.number} stopped at its limit, {rec.limit:g} s from its "
                f"start: {len(rec)} steps recorded (Download and Replay give them; tick Record "
                "to record again)",
            )

    def _step_dynamics(self, world: World, plant: Plant) -> DynamicStep | None:
        """``plant.substeps`` steps of the law and the simulated chain (lock held), each state
        checked by the plant's :class:`DivergenceGuard`. A law or an integration step that fails,
        or a state the guard refuses, stops the simulation at the last state that passed (finite,
        within the guard's bounds): a lasting message says why, the status says "stopped", and no
        step is taken until a reset or a change that restarts (a new world)."""
        if self.diverged:
            self.messages.post("event.step", "error",
                               f"not stepped: the simulation {self.diverged}; Reset (R) restarts it")  # fmt: skip
            return None
        q, qd = self.q, self.qdot
        solve = 0.0
        iterations, status = 0, ""
        tau = asked = np.zeros(len(plant.names))
        done = 0
        what = why = ""
        start = time.perf_counter()
        # the user's targets may be at the edge of the reach: the torque QP settles there (the
        # scenario's waypoints play as ``qpctrl run`` does; docs/ui.md "Dynamic mode")
        plant.law.settle = world.scenario.dynamics.settle or self.following != "scenario"
        for _ in range(plant.substeps):
            self._follow(plant.dt)
            t = (self.steps + 1) * plant.dt
            try:
                cmd = plant.law(q, qd)
                q_next, qd_next = plant.integrator.step(q, qd, cmd.tau)
            except SingularSchemeError as exc:
                what = "an actuation singularity"
                why = f"the actuated joints cannot drive the object in the step to t = {t:.3f} s ({exc})"
            except Exception as exc:  # a solver failure, a non-finite torque or state
                what = "the step failed"
                detail = str(exc).split(", got ")[0]  # (not the non-finite values themselves)
                why = f"the step to t = {t:.3f} s failed ({detail})"
            else:
                what, why = plant.guard.check(q_next, qd_next, t)
            if why:
                break
            q, qd = q_next, qd_next
            tau, asked, status = cmd.tau, cmd.asked, cmd.status
            solve += cmd.solve_time
            iterations += cmd.iterations
            done += 1
            self.steps += 1
            self.t = self.steps * plant.dt
        spent = time.perf_counter() - start
        if why:
            status = f"stopped: {what}"
            self.diverged = f"stopped ({what}: {why})"
            advice = (
                "the computed-torque law knows no limit (the motors clip it): try a smaller "
                "target step, or the torque QP (Dynamics), which keeps the effort, velocity and "
                "joint limits; "
                if plant.law_name.startswith("computed torque")
                else "try a smaller target step, with Joint limits and Velocity bounds ticked; "
            )
            self.messages.hold("condition.diverged", "error",
                               f"simulation stopped at t = {self.t:.3f} s: {why}. The state shown "
                               f"is the last within the bounds; {advice}Reset (R) restarts from "
                               "the start configuration")  # fmt: skip
        world.chain.update(q)
        e = world.chain.closure_error()
        margins = np.minimum(q - world.robot.lower, world.robot.upper - q)
        speed = float((np.abs(qd) - world.robot.velocity_limit).max())
        res = DynamicStep(
            q=q, qdot=qd, status=status, iterations=iterations, solve_time=solve / max(done, 1),
            step_time=spent / max(done, 1), closure_position_error=float(np.linalg.norm(e[:3])),
            closure_rotation_error=float(np.linalg.norm(e[3:])),
            limit_margin=float(margins.min()), violation=max(0.0, -float(margins.min()), speed),
            tau=np.array(tau), asked=np.array(asked), substeps=done,
        )  # fmt: skip
        if not done:  # stopped at the state in force: it stays, with the status said
            self.result = res
            return None
        return res

    def _step_ghost(self) -> None:
        world = self.world
        try:
            q = world.ghost.step(self.q_ghost).q
        except Exception as exc:
            self.ghost_stopped = f"ghost stopped: {exc}"
            self.ghost_stopped_t = self.t
            return
        world.ghost_chain.update(q)
        gap = float(np.linalg.norm(world.ghost_chain.closure_error()[:3]))
        if not np.all(np.isfinite(q)) or gap > GHOST_DIVERGED:
            self.ghost_stopped_t = self.t
            self.ghost_stopped = (
                f"ghost stopped: the pseudoinverse law diverged (its loop open by {gap * 1e3:.3g} mm)"
                if np.isfinite(gap)
                else "ghost stopped: the pseudoinverse law diverged (q not finite)"
            )
            return
        self.q_ghost = q

    def _refresh_display(self) -> None:
        world = self.world
        world.chain.update(self.q)
        world.obj.update(world.chain)
        if self.ghost_on:
            world.ghost_chain.update(self.q_ghost)
            world.ghost_obj.update(world.ghost_chain)

    @staticmethod
    def ghost_unavailable(world: World) -> str:
        """Why the ghost cannot run in ``world``'s mode ("" where it can: the kinematic QP)."""
        if world.compliance is not None:
            return "compliance mode has no task for the pseudoinverse law to follow"
        if world.plant is not None:
            return (
                "the pseudoinverse law is kinematic: it does not run under dynamics "
                "(set Dynamics to off to compare with it)"
            )
        return ""

    def set_ghost(self, on: bool) -> None:
        """The ghost on (from the current state) or off; turning on a running ghost changes
        nothing (a repeated checkbox event must not restart it), a stopped one restarts. Refused
        (ValueError) where it cannot run (:meth:`ghost_unavailable`)."""
        with self.lock:
            why = self.ghost_unavailable(self.world)
            if on and why:
                raise ValueError(f"ghost: {why}")
            if on and self.ghost_on and not self.ghost_stopped:
                return
            self.ghost_on = bool(on)
            self.q_ghost = self.q.copy()
            self.ghost_stopped = ""
            world = self.world
            for task, ghost_task in ((world.task, world.ghost_task),):
                _copy_target(task, ghost_task)
            self._refresh_display()

    def set_recording(self, on: bool) -> None:
        """The Record box: ticked, a new recording begins (t from 0 at this step; a repeated
        tick changes nothing); unticked, the one in progress ends (its rows kept for the
        downloads and the replay)."""
        if on and self.world.compliance is not None:
            raise ValueError(
                "recording: not in compliance mode (`qpctrl run "
                f"{self.world.base.name}` writes both designs' samples)"
            )
        with self.lock:
            if on and not self.recording:
                self.messages.clear("record.limit")
                self._begin_recording()
            elif not on and self.recording:
                self._end_recording("unticked")
            self.recording = bool(on)

    def set_recording_limit(self, seconds: Any) -> float:
        """The recording limit (s, counted from each recording's start, :data:`RECORD_LIMIT`);
        ValueError naming the field and the range, nothing changed. The recording in progress
        takes it when it is not yet that long (else it keeps its own: a value typed on the way to
        another never stops it)."""
        limit = RECORD_LIMIT.check(seconds, "Record limit (s)")
        with self.lock:
            self.record_limit = limit
            rec = self.record
            if self.recording and limit != rec.limit:
                if limit > rec.duration:
                    rec.limit = limit
                else:  # (never stopped by a value typed on the way to a longer one)
                    self.messages.post("event.record.limit", "info",
                                       f"Record limit {limit:g} s: from the next recording on "
                                       f"(recording {rec.number} is {rec.duration:.2f} s long "
                                       f"already; it keeps {rec.limit:g} s)")  # fmt: skip
        return limit

    def last_recording(self) -> Recording | None:
        """What the downloads and the replay give: the last recording that ended (unticked, at
        its limit, or at a reset, a load, a mode or dynamics change), else the one in progress
        so far; None before any row was recorded."""
        with self.lock:
            if self.last_finished is not None:
                return self.last_finished
            return self.record if len(self.record) else None

    def _begin_recording(self) -> None:
        """A new recording from the session's state now (lock held)."""
        self.record = Recording(self.world, self.record.number + 1, self.steps, self.record_limit)

    def _end_recording(self, why: str) -> None:
        """The recording in progress ends (lock held); kept as the last finished one if it has
        rows."""
        rec = self.record
        rec.ended = why
        if len(rec):
            self.last_finished = rec

    def _restart_recording(self, why: str) -> None:
        """After a new world (a reset, a load, a mode or dynamics change; lock held): the
        recording in progress ends there and, the box still ticked, a new one begins (each
        recording one run, t from its own start). Compliance mode records nothing: the box is
        unticked."""
        if not self.recording:
            return
        old = self.record
        self._end_recording(f"the {why}")
        what = (
            f"recording {old.number} ended at the {why} ({len(old)} steps, {old.duration:.2f} s; "
            "Download and Replay give it)"
            if len(old)
            else f"recording {old.number} ended at the {why} (no steps)"
        )
        if self.world.compliance is not None:
            self.recording = False
            self.messages.post("event.record", "info", f"{what}; compliance mode records nothing")
            return
        self._begin_recording()
        self.messages.post(
            "event.record", "info", f"{what}; recording {self.record.number} began, t from 0"
        )

    def export(self, kind: str) -> tuple[str, bytes]:
        """The last recording (:meth:`last_recording`) as ``qpctrl run`` writes it: ``kind``
        "csv" or "npz"; (file name, bytes)."""
        if kind not in ("csv", "npz"):
            raise ValueError(f"kind: expected 'csv' or 'npz', got {shorten(kind)}")
        with self.lock:
            rec = self.last_recording()
            if rec is None:
                raise ValueError("recording: nothing recorded yet (tick Record, then play)")
            result = rec.result(self.world)
        # (both files, whatever the scenario's [outputs] say)
        result.scenario = replace(
            result.scenario, outputs=replace(result.scenario.outputs, npz=True, csv=True)
        )
        with tempfile.TemporaryDirectory(prefix="qpctrl-ui-") as tmp:
            with OutputFolder(
                Path(tmp) / "out", "qpctrl app recording", field="recording"
            ) as folder:
                runner.save(result, folder)
                folder.commit(runner.metrics_of(result))
            base = rec.world.base.name if rec.world is not None else self.world.base.name
            name = f"{safe_name(base)}_recording{rec.number}.{kind}"
            return name, (Path(tmp) / "out" / f"trajectory.{kind}").read_bytes()

    # -- what the panel shows ----------------------------------------------------------------------------
    def readouts(self) -> Readouts:
        with self.lock:
            world, res = self.world, self.result
            target = self.target()
            err_mm, err_deg = self._distance() * 1e3, None
            if world.pose:
                err_deg = math.degrees(
                    float(np.linalg.norm(pin.log3(target.rotation @ world.obj.rotation.T)))
                )
            closure = world.chain.closure_error()
            times = self._times[~np.isnan(self._times[:, 0])]
            # (paused: the last WINDOW s played, not a window draining as the clock runs on)
            end = time.perf_counter() if self.playing or not len(times) else times[:, 0].max()
            recent = times[times[:, 0] > end - WINDOW]
            margins = np.minimum(self.q - world.robot.lower, world.robot.upper - self.q)
            j = int(np.argmin(margins))
            sigma = res.singularity_measures if res is not None else {}
            ghost = ""
            if self.ghost_on and self.ghost_stopped:  # frozen where it stopped: said so
                why = self.ghost_stopped.removeprefix("ghost stopped: ")
                ghost = (
                    f"{GHOST_LABEL}: stopped at {self.ghost_stopped_t:.2f} s, frozen where it "
                    f"stopped: {why}"
                )
            elif self.ghost_on:
                ghost = self._ghost_line()
            self._conditions(margins, err_mm)
            plant = world.plant
            torques: tuple[tuple[str, float, float, float], ...] = ()
            if plant is not None:
                tau, asked = (res.tau, res.asked) if isinstance(res, DynamicStep) else (
                    np.zeros(len(plant.names)), np.zeros(len(plant.names)))  # fmt: skip
                torques = tuple(
                    (n, float(a), float(b), float(c))
                    for n, a, b, c in zip(plant.names, tau, asked, plant.effort, strict=True)
                )
            ran = ""
            if res is not None and hasattr(res, "implementation"):  # a QP step (not a law's)
                # (python with no reason of the layout's: the compiled step handed this step back,
                # a conflict between the task and the bounds, diagnosed and softened in Python)
                why = world.controller.python_reason or (
                    "the compiled step handed it back: a conflict with the bounds, softened"
                    if res.softened
                    else "the compiled step handed it back: its diagnosis runs in Python"
                )
                ran = res.implementation + (f" ({why})" if res.implementation == "python" else "")
            return Readouts(
                law=plant.law_name if plant is not None else "",
                torques=torques,
                implementation=ran,
                status=res.status if res is not None else "not stepped yet",
                target_error_mm=err_mm,
                target_error_deg=err_deg,
                target_m=(
                    float(target.translation[0]),
                    float(target.translation[1]),
                    float(target.translation[2]),
                ),
                closure_um=float(np.linalg.norm(closure[:3])) * 1e6,
                closure_rad=float(np.linalg.norm(closure[3:])),
                step_us=float(recent[:, 1].mean()) * 1e6 if len(recent) else None,
                solve_us=float(recent[:, 2].mean()) * 1e6 if len(recent) else None,
                rate_hz=(len(recent) - 1) / float(recent[-1, 0] - recent[0, 0])
                if len(recent) > 2 and recent[-1, 0] > recent[0, 0]
                else None,
                margin_deg=math.degrees(float(margins[j])),
                margin_joint=world.robot.joint_names[j],
                sigma=dict(sigma),
                playing=self.playing,
                following=self.following,
                time_s=self.t,
                recording=len(self.record) if self.recording or len(self.record) else 0,
                ghost=ghost,
                messages=self.messages.texts(),
                finished=self.scenario_finished,
                speed=self.speed,
                ghost_unavailable=self.ghost_unavailable(world),
            )

    def _distance(self) -> float:
        """m: the object (its point) from the target now: the user's, or the task's own."""
        world = self.world
        task = world.task
        if isinstance(task, PointOnPlaneTask):
            if self.goal is not None and self.following == "target":
                n = self.goal.rotation[:, 2]
                return abs(float(n @ (world.obj.position - self.goal.translation)))
            return abs(task.offset - float(task.normal @ world.obj.position))
        return float(np.linalg.norm(self.target().translation - world.obj.position))

    def _ghost_line(self) -> str:
        """The ghost's readout (:data:`GHOST_LABEL` first): its object's error to the target,
        its loop's closure and its worst joint beyond a limit (the law ignores them)."""
        world = self.world
        target = self.target()
        gq = self.q_ghost
        beyond = np.maximum(world.robot.lower - gq, gq - world.robot.upper)
        worst = int(np.argmax(beyond))
        gap = float(np.linalg.norm(world.ghost_chain.closure_error()[:3]))
        err = float(np.linalg.norm(target.translation - world.ghost_obj.position)) * 1e3
        text = f"{GHOST_LABEL}: target error {err:.3g} mm, closure {gap * 1e6:.3g} µm, "
        if beyond[worst] > 0.0:
            return (
                text
                + f"{world.robot.joint_names[worst]} {math.degrees(beyond[worst]):.3g}° beyond its limit"
            )
        return text + "within the joint limits"

    def _conditions(self, margins: np.ndarray, err_mm: float | None) -> None:
        """The messages that hold now (called with the lock held)."""
        m, world, res = self.messages, self.world, self.result
        if not self.playing:
            m.hold("condition.paused", "info", "paused: space or Play to go on, S to step")
        else:
            m.clear("condition.paused")
        at = np.flatnonzero(margins < AT_LIMIT)
        if len(at):
            names = world.robot.joint_names
            parts = []
            for i in at[:4]:
                side = (
                    "lower"
                    if self.q[i] - world.robot.lower[i] < world.robot.upper[i] - self.q[i]
                    else "upper"
                )
                bound = world.robot.lower[i] if side == "lower" else world.robot.upper[i]
                parts.append(f"{names[i]} at its {side} limit ({math.degrees(bound):.1f}°)")
            m.hold("condition.limit", "warning", "; ".join(parts))
        else:
            m.clear("condition.limit")
        if res is not None and res.softened:
            m.hold("condition.softened", "warning",
                   f"softened this step: {', '.join(res.softened)} (hard, but in conflict with the limits)")  # fmt: skip
        else:
            m.clear("condition.softened")
        joint, reversals = self.chatter()
        if joint is not None:
            m.hold("condition.chatter", "warning",
                   f"chatter: {joint}'s q̇ reversed {reversals} times in the last {CHATTER_STEPS} steps")  # fmt: skip
        else:
            m.clear("condition.chatter")
        reached = self._target_reached_by_task()
        if err_mm is not None and err_mm > 1.0 and reached and self._settled():
            m.hold("condition.out_of_reach", "warning",
                   f"target out of reach: the object stays {err_mm:.3g} mm from it, the closest it gets")  # fmt: skip
        else:
            m.clear("condition.out_of_reach")
        if self.ghost_on and self.ghost_stopped:
            m.hold("condition.ghost", "warning", self.ghost_stopped)
        else:
            m.clear("condition.ghost")
        if self.scenario_finished:
            m.hold("condition.finished", "info",
                   f"scenario finished at {world.duration:.2f} s: its target holds the last "
                   "waypoint; drag or type a target, or Reset (R) to play it again")  # fmt: skip
        else:
            m.clear("condition.finished")

    def _target_reached_by_task(self) -> bool:
        """The speed-limited internal target has caught up with the user's (or the waypoints are
        done): the object's remaining error is the arm's, not the follower's."""
        task = self.world.task
        if self.following == "scenario":
            return self.t >= self.world.duration
        if self.goal is None:
            return True
        if isinstance(task, ObjectPointTask):
            return float(np.linalg.norm(task.target - self.goal.translation)) < 1e-9
        if isinstance(task, ObjectPoseTask):
            return float(np.linalg.norm(task.target.translation - self.goal.translation)) < 1e-9
        return True

    def _settled(self) -> bool:
        """The object gets no closer: its distance to the target changed by less than 0.1 mm
        over the last STALL_STEPS steps (whether the arms stand still or chatter)."""
        if self._k < STALL_STEPS:
            return False
        recent = self._errors[np.arange(self._k - STALL_STEPS, self._k) % CHATTER_STEPS]
        return bool(recent.max() - recent.min() < 1e-4)

    def chatter(self) -> tuple[str | None, int]:
        """The joint whose q̇ reversed its sign most over the last CHATTER_STEPS steps (only
        reversals while moving > 10 % of its velocity bound count), if more than
        CHATTER_REVERSALS times."""
        n = min(self._k, CHATTER_STEPS)
        if n < 3:
            return None, 0
        order = np.arange(self._k - n, self._k) % CHATTER_STEPS
        v = self._qdots[order]
        fast = np.abs(v) > 0.1 * self.world.robot.velocity_limit
        flips = (np.sign(v[1:]) * np.sign(v[:-1]) < 0) & fast[1:] & fast[:-1]
        counts = flips.sum(axis=0)
        j = int(np.argmax(counts))
        if counts[j] > CHATTER_REVERSALS:
            return self.world.robot.joint_names[j], int(counts[j])
        return None, 0

    def joint_rows(self) -> list[JointRow]:
        with self.lock:
            r, q, qdot = self.world.robot, self.q.copy(), self.qdot.copy()
            plant, res, sim = self.world.plant, self.result, self.world.compliance
        margins = np.minimum(q - r.lower, r.upper - q)
        tau: dict[int, tuple[float, float | None]] = {}
        if sim is not None:  # 002's PD on the arm joints (no effort limits: the paper has none)
            applied = res.tau if isinstance(res, ComplianceStep) else np.zeros(len(sim.pd.joints))
            tau = {int(j): (float(applied[k]), None) for k, j in enumerate(sim.pd.joints)}
        elif plant is not None:
            applied = res.tau if isinstance(res, DynamicStep) else np.zeros(len(plant.names))
            tau = {int(i): (float(applied[k]), float(plant.effort[k]))
                   for k, i in enumerate(plant.dynamics.actuated)}  # fmt: skip
        return [
            JointRow(
                name,
                float(q[i]),
                float(qdot[i]),
                float(r.lower[i]),
                float(r.upper[i]),
                float(margins[i]),
                bool(margins[i] < NEAR_LIMIT),
                *(tau.get(i, (None, None))),
            )
            for i, name in enumerate(r.joint_names)
        ]


def _force_text(sim: ComplianceSim) -> str:
    f = sim.force
    return (
        "("
        + ", ".join(f"{n} {v:g} {u}" for (n, u), v in zip(cm.FORCES[sim.space], f, strict=True))
        + ")"
    )


def _carry_integral(
    old: scenario_dynamic.TorqueLaw, new: scenario_dynamic.TorqueLaw
) -> scenario_dynamic.TorqueLaw:
    """``new`` with ``old``'s integral terms (a settings change does not restart the PID)."""
    for a, b in zip(old.integral, new.integral, strict=True):
        b[:] = a
    return new


def _copy_target(src: Task, dst: Task) -> None:
    if isinstance(src, ObjectPointTask) and isinstance(dst, ObjectPointTask):
        dst.set_target(np.array(src.target))
    elif isinstance(src, ObjectPoseTask) and isinstance(dst, ObjectPoseTask):
        dst.set_target(src.target.copy())
    elif isinstance(src, PointOnPlaneTask) and isinstance(dst, PointOnPlaneTask):
        dst.set_plane(np.array(src.normal), float(src.offset))


def _position(value: Any, prefix: str, unchanged: str) -> np.ndarray:
    """A typed or dragged position (m): 3 finite numbers within ±POSITION.high, else ValueError
    ``prefix`` + what was expected and got, in words, + ``unchanged``."""
    p = np.asarray(value, dtype=float) if _is_numeric(value) else None
    if p is None or p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{prefix}expected 3 finite numbers (m), got {_words(value)}; {unchanged}")
    if np.abs(p).max() > POSITION.high:
        raise ValueError(
            f"{prefix}expected coordinates within ±{POSITION.high:g} m, got {_words(p)}; "
            f"{unchanged}"
        )
    return p


def _is_numeric(value: Any) -> bool:
    """``value`` is numbers (an int, a float, or an array or nested sequence of them; no bools)."""
    try:
        return np.asarray(value).dtype.kind in "iuf"
    except (TypeError, ValueError):
        return False


def _words(value: Any) -> str:
    """A value for a message, as a person writes it: numbers as "(0.1, nan, 0.2)" (rows of a
    matrix in brackets), a text quoted, anything else by its kind; never a Python repr."""
    if isinstance(value, str):
        return f"“{value[:40]}”" + ("…" if len(value) > 40 else "")
    if _is_numeric(value):
        a = np.asarray(value, dtype=float)
        if a.ndim == 0:
            return f"{float(a):g}"
        if a.ndim == 1 and a.size <= 12:
            return "(" + ", ".join(f"{x:g}" for x in a) + ")"
        if a.ndim == 2 and a.size <= 16:
            return "[" + "; ".join(", ".join(f"{x:g}" for x in row) for row in a) + "]"
        return f"{a.size} numbers of shape {' by '.join(map(str, a.shape))}"
    if value is None:
        return "nothing"
    if isinstance(value, list | tuple):
        return f"{len(value)} items, not all numbers"
    return f"a {type(value).__name__}"


def _frame_with_z(u: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is u (normalised; u finite and not zero, as the callers check:
    ValueError otherwise, never a NaN frame)."""
    norm = float(np.linalg.norm(u))
    if not math.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"a plane normal: expected a direction, got {_words(u)}")
    z = np.asarray(u, dtype=float) / norm
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def solvers() -> list[str]:
    """The solvers the panel offers (the QP backends installed; the reference law is the ghost)."""
    return [s for s in available_solvers() if s != "reference"]
