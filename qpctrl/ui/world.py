"""The browser UI's worlds (:class:`World`): a scenario with a task mode applied, built outside
the session's lock (:func:`build_world`; a compliance scenario's, :func:`compliance_world`): its
robot and start, the object task, its QP controller and the ghost's (the pseudoinverse law of 000
eq. 33), the task modes its robot supports (:func:`modes_for`), the panel's settings in force
(:class:`Settings`) and, in dynamic mode, the simulated closed chain and its torque law
(:class:`Plant`, :func:`build_plant`, checked each step by a :class:`DivergenceGuard`).
:class:`~qpctrl.ui.session.Session` swaps them in.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from qpctrl.checks import Choice, Range
from qpctrl.control import Controller, check_solver
from qpctrl.dynamics import ClosedLoopDynamics, Integrator, SingularSchemeError
from qpctrl.kinematics import ClosedChain, ObjectFrame
from qpctrl.linalg import rank
from qpctrl.models import POSE_VARIANTS, Robot
from qpctrl.priority import WEIGHT as TASK_WEIGHT
from qpctrl.scenarios import dynamic as scenario_dynamic
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.tasks import Task
from qpctrl.tasks.base import GAIN as GAIN_RANGE
from qpctrl.tasks.base import LM_DAMPING

from . import compliance as cm
from . import mujoco_mode
from .compliance import ComplianceSim

#: the panel's slider ranges (the library's own ranges are checked too)
WEIGHT_SLIDER = Range(0.01, 10.0, meaning="the task's weight (the panel's slider range)")
GAIN_SLIDER = Range(0.01, 1.0, meaning="the fraction of the task error corrected per step")
LM_SLIDER = Range(0.0, 1.0, unit="1/task unit²", meaning="the task's Levenberg-Marquardt damping")
#: the panel's dynamics: off (the kinematic QP steps q̇), or the closed chain simulated under the
#: torques of the torque QP or of the computed-torque law (000 Fig. 10's PID, the motors clipping)
DYNAMICS = Choice(("off", "torque QP", "computed torque"))
SIMULATION_DT = 1e-3  #: s: the simulator's step in dynamic mode for a kinematic scenario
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
    #: what the controller drives: "ideal" (its own model) or "mujoco" (issue 32; ``[plant] engine``)
    plant: str = "ideal"

    @classmethod
    def of(cls, scenario: scenario_spec.Scenario) -> Settings:
        c, t = scenario.controller, scenario.task
        dynamics = "off"
        if scenario.type == "dynamic":
            dynamics = "computed torque" if c.solver == "reference" else "torque QP"
        solver = "daqp-direct" if c.solver == "reference" else c.solver
        return cls(
            dynamics=dynamics,
            plant=scenario.plant.engine,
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
        mujoco_mode.check_plant(self.plant)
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


def built_stack(controller: Controller, sc: scenario_spec.Scenario) -> scenario_dynamic.Stack:
    """The stack's terms as ``controller`` holds them (its tasks and constraints the scenario's
    ``tasks`` and ``constraints`` name, in their order: the object task, the loop closure, the
    limits and the controller's own criterion left out), for :func:`build_plant`'s ``stack``."""
    tasks = {t.name: t for t in controller.tasks}
    constraints = {c.name: c for c in controller.constraints}
    return (
        [tasks[s.name] for s in sc.tasks if s.name in tasks],
        [constraints[s.name] for s in sc.constraints if s.name in constraints],
    )


def build_plant(
    sc: scenario_spec.Scenario,
    robot: Robot,
    q0: np.ndarray,
    task: Task,
    law: str,
    period: float,
    stack: scenario_dynamic.Stack | None = None,
) -> Plant:
    """The dynamic mode ``law`` for the scenario: its ``[dynamics]`` table (a kinematic scenario:
    the defaults, the robot's default actuation scheme); ``stack``: the stack's terms the law takes
    (the kinematic controller's, :func:`built_stack`: the Stack folder's edits and the handles'
    targets reach the torque QP; None: built afresh); ValueError when the scheme is singular at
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
    terms = runner.build_stack(sc, robot) if stack is None else stack
    driver = scenario_dynamic.TorqueLaw(sc, model, task, solver, dt, terms)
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
    #: the MuJoCo plant the session steps instead of its own model (None: the ideal plant)
    mujoco: mujoco_mode.MujocoWorld | None = None

    @property
    def dt(self) -> float:
        """s: the time one step of the loop's state advances (a simulation step in dynamic
        and in compliance mode)."""
        if self.compliance is not None:
            return self.compliance.dt
        return self.plant.dt if self.plant is not None else self.controller.dt

    @property
    def pose(self) -> bool:
        """The object task's target is a pose (6-D mode: the gizmo turns)."""
        return self.task.target_kind == "pose"

    @property
    def plane(self) -> bool:
        """The object task's target is a plane (point on plane: the plane's gizmo)."""
        return self.task.target_kind == "plane"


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
        plant = build_plant(sc, robot, q0, parts["task"], settings.dynamics, period,
                            built_stack(parts["controller"], sc))  # fmt: skip
    mujoco = None
    if settings.plant == "mujoco":  # (issue 32: the panel's Plant, or [plant] engine)
        sc = replace(sc, plant=replace(sc.plant, engine="mujoco"))
        mujoco = mujoco_mode.build(sc, robot, q0, plant)
    elif sc.plant.mujoco:
        sc = replace(sc, plant=replace(sc.plant, engine="ideal"))
    return World(plant=plant, mujoco=mujoco, base=base, scenario=sc, mode=chosen.label, modes=modes,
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
