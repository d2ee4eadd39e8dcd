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

from qpctrl.checks import Choice, Range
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

from . import compliance as cm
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
MAX_RECORD_SECONDS = 600.0  #: the recording stops after this much simulated time
GHOST_DIVERGED = 0.01  #: m: the ghost is stopped when its loop opens this far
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


def build_plant(
    sc: scenario_spec.Scenario, robot: Robot, q0: np.ndarray, task: Task, law: str, period: float
) -> Plant:
    """The dynamic mode ``law`` for the scenario: its ``[dynamics]`` table (a kinematic scenario:
    the defaults, the robot's default actuation scheme); ValueError when the scheme is singular at
    the start or the robot has none."""
    try:
        plant, model = scenario_dynamic.build_dynamics(sc, robot)
        plant.terms(q0, np.zeros(robot.nq))  # an actuation singularity at the start: refused
    except SingularSchemeError as exc:
        raise ValueError(
            f"dynamics: the actuation scheme is singular at the start ({exc})"
        ) from None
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


def _task_parts(sc: scenario_spec.Scenario, robot: Robot, q0: np.ndarray) -> dict[str, Any]:
    """A World's task side at q0: the task and its controller, the ghost's (the reference law),
    both chains and object frames updated there, the task's duration."""
    task, play, traj = runner.build_task(sc, robot)
    ghost_task, ghost_play, _ = runner.build_task(sc, robot)
    ghost_sc = replace(sc, controller=replace(sc.controller, solver="reference"))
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
    """The steps recorded, in the columns of ``qpctrl run``'s trajectory files."""

    def __init__(self) -> None:
        self.rows: dict[str, list[Any]] = {name: [] for name in runner.PER_STEP}
        self.rows["q"], self.rows["qdot"] = [], []
        self.rows["tau"], self.rows["tau_asked"] = [], []  # dynamic mode
        self.status: list[str] = []

    def __len__(self) -> int:
        return len(self.rows["t"])

    def add(self, t: float, res: StepResult | DynamicStep, task_error: float) -> None:
        r = self.rows
        if isinstance(res, DynamicStep):
            r["tau"].append(res.tau.copy())
            r["tau_asked"].append(res.asked.copy())
        r["t"].append(t)
        r["q"].append(res.q.copy())
        r["qdot"].append(res.qdot.copy())
        r["task_error"].append(task_error)
        r["closure_position"].append(res.closure_position_error)
        r["closure_rotation"].append(res.closure_rotation_error)
        r["solve_time"].append(res.solve_time)
        r["step_time"].append(res.step_time)
        r["iterations"].append(res.iterations)
        r["violation"].append(res.violation)
        r["limit_margin"].append(res.limit_margin)
        self.status.append(res.status)

    def result(self, world: World) -> runner.RunResult:
        n = world.robot.nq
        arrays: dict[str, Any] = {}
        plant = world.plant
        torques: dict[str, Any] = {}
        if plant is not None and len(self.rows["tau"]) == len(self):
            na = len(plant.names)
            torques = {
                "torque_names": list(plant.names),
                "tau": np.array(self.rows["tau"]).reshape(-1, na),
                "tau_asked": np.array(self.rows["tau_asked"]).reshape(-1, na),
                "effort": plant.effort.copy(),
                "dynamics": {"law": plant.law_name, "dt_s": plant.dt},
            }
        for name, values in self.rows.items():
            if name in ("tau", "tau_asked"):
                continue
            if name in ("q", "qdot"):
                arrays[name] = np.array(values).reshape(-1, n)
            elif name == "iterations":
                arrays[name] = np.array(values, dtype=np.int64)
            else:
                arrays[name] = np.array(values, dtype=float)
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
        self.recording = False
        self.record = Recording()
        self.generation = 0  #: counts worlds: the scene rebuilds what a new world changes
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
            self._times = np.full((1024, 3), np.nan)  # wall time, step time, solve time
            self._qdots = np.zeros((CHATTER_STEPS, world.robot.nq))
            self._errors = np.zeros(CHATTER_STEPS)  # m: the object's distance to the target
            self._k = 0
            #: compliance mode: why the simulation stopped ("" while it runs), and per tick the
            #: wall time and the simulated time (the real-time factor)
            self.diverged = ""
            self._ticks: deque[tuple[float, float]] = deque(maxlen=1024)
            self._speed: float | None = None  #: simulated s per wall s, the last measured
            self._step_s: float | None = None  #: s per integration step, the last measured
            self._measured: tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = (
                None
            )
            self.generation = getattr(self, "generation", 0) + 1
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
        self._install(world)
        self.record = Recording()
        if world.compliance is not None:
            self.recording = False  # (compliance mode records nothing)
        what = "playing its waypoints"
        if world.compliance is not None:
            what = f"{world.compliance.label}, pull the object with the force gizmo"
        self.messages.post("event.loaded", "info", f"loaded {base.name} ({world.mode}): {what}")

    def set_mode(self, mode: str) -> None:
        """The same scenario in another task mode, with the settings in force."""
        world = build_world(self.world.base, mode, self.world.settings, self.period)
        self._install(world)
        self.following = "start"
        self.messages.post("event.mode", "info", f"mode: {world.mode}")

    def configure(self, **changes: Any) -> Settings:
        """Change settings (``solver=``, ``joint_limits=``, ``weight=``...): validated first; the
        task's own settings are applied at once, the controller's by new controllers built outside
        the lock and swapped in."""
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
            self._install(fresh)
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
        ghost_sc = replace(sc, controller=replace(sc.controller, solver="reference"))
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
        self._install(fresh)
        self.generation = generation  # same robot: the scene keeps its geometry
        self.messages.post("event.reset", "info", text)

    # -- targets ---------------------------------------------------------------------------------------
    def set_goal(self, position: Any, rotation: Any | None = None, source: str = "target") -> None:
        """The user's target: a position (m) and in 6-D mode a rotation matrix; followed at a
        bounded speed. Refused (nothing changes) unless finite and of the right shape."""
        self._no_target(source)
        p = np.asarray(position, dtype=float) if _is_numeric(position) else None
        if p is None or p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"{source}: expected 3 finite numbers (m), got {position!r}")
        if np.abs(p).max() > POSITION.high:
            raise ValueError(
                f"{source}: expected coordinates within ±{POSITION.high:g} m, got {p.tolist()}"
            )
        R = None
        if rotation is not None:
            R = np.asarray(rotation, dtype=float) if _is_numeric(rotation) else None
            if R is None or R.shape != (3, 3) or not np.all(np.isfinite(R)):
                raise ValueError(f"{source}: expected a finite rotation, got {rotation!r}")
            if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
                raise ValueError(f"{source}: expected a rotation matrix (orthonormal, det 1)")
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
        p = np.asarray(point, dtype=float) if _is_numeric(point) else None
        if n is None or n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
            raise ValueError(
                f"{source}.normal: expected 3 finite numbers, not all 0, got {normal!r}"
            )
        if p is None or p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"{source}.point: expected 3 finite numbers (m), got {point!r}")
        world = self.world
        if not world.plane:
            raise ValueError(f"{source}: the task is not point on plane (mode {world.mode!r})")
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
            return self.step() if self.playing else None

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
                self.record.add(self.t, res, float(world.task.error_norm()))
                if self.t >= MAX_RECORD_SECONDS:
                    self.recording = False
                    self.messages.post(
                        "event.record", "warning", f"recording stopped at {MAX_RECORD_SECONDS:g} s"
                    )
            return res

    def _step_dynamics(self, world: World, plant: Plant) -> DynamicStep | None:
        """``plant.substeps`` steps of the law and the simulated chain (lock held); a law or an
        integration that fails keeps the state of the last whole step, says why, and stops there."""
        q, qd = self.q, self.qdot
        solve = 0.0
        iterations, status = 0, ""
        tau = asked = np.zeros(len(plant.names))
        done = 0
        start = time.perf_counter()
        for _ in range(plant.substeps):
            self._follow(plant.dt)
            try:
                cmd = plant.law(q, qd)
                q, qd = plant.integrator.step(q, qd, cmd.tau)
            except Exception as exc:  # a solver failure, a singular scheme, a non-finite state
                self.messages.post("event.step", "error", f"step refused: {exc}")
                if not done:
                    return None
                break
            tau, asked, status = cmd.tau, cmd.asked, cmd.status
            solve += cmd.solve_time
            iterations += cmd.iterations
            done += 1
            self.steps += 1
            self.t = self.steps * plant.dt
        spent = time.perf_counter() - start
        world.chain.update(q)
        e = world.chain.closure_error()
        margins = np.minimum(q - world.robot.lower, world.robot.upper - q)
        speed = float((np.abs(qd) - world.robot.velocity_limit).max())
        return DynamicStep(
            q=q, qdot=qd, status=status, iterations=iterations, solve_time=solve / done,
            step_time=spent / done, closure_position_error=float(np.linalg.norm(e[:3])),
            closure_rotation_error=float(np.linalg.norm(e[3:])),
            limit_margin=float(margins.min()), violation=max(0.0, -float(margins.min()), speed),
            tau=np.array(tau), asked=np.array(asked), substeps=done,
        )  # fmt: skip

    def _step_ghost(self) -> None:
        world = self.world
        try:
            q = world.ghost.step(self.q_ghost).q
        except Exception as exc:
            self.ghost_stopped = f"ghost stopped: {exc}"
            return
        world.ghost_chain.update(q)
        gap = float(np.linalg.norm(world.ghost_chain.closure_error()[:3]))
        if not np.all(np.isfinite(q)) or gap > GHOST_DIVERGED:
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

    def set_ghost(self, on: bool) -> None:
        """The ghost on (from the current state) or off; turning on a running ghost changes
        nothing (a repeated checkbox event must not restart it), a stopped one restarts."""
        with self.lock:
            if on and self.world.compliance is not None:
                raise ValueError(
                    "ghost: the pseudoinverse law follows a task; compliance mode has none"
                )
            if on and self.world.plant is not None:
                raise ValueError(
                    "ghost: the pseudoinverse law is kinematic; turn dynamics off to compare with it"
                )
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
        if on and self.world.compliance is not None:
            raise ValueError(
                "recording: not in compliance mode (`qpctrl run "
                f"{self.world.base.name}` writes both designs' samples)"
            )
        with self.lock:
            if on and not self.recording:
                self.record = Recording()
            self.recording = bool(on)

    def export(self, kind: str) -> tuple[str, bytes]:
        """The recording as ``qpctrl run`` writes it: ``kind`` "csv" or "npz"; (file name, bytes)."""
        if kind not in ("csv", "npz"):
            raise ValueError(f"kind: expected 'csv' or 'npz', got {kind!r}")
        with self.lock:
            if not len(self.record):
                raise ValueError("recording: nothing recorded yet (tick Record, then play)")
            result = self.record.result(self.world)
        with tempfile.TemporaryDirectory(prefix="qpctrl-ui-") as tmp:
            with OutputFolder(
                Path(tmp) / "out", "qpctrl app recording", field="recording"
            ) as folder:
                runner.save(result, folder)
                folder.commit(runner.metrics_of(result))
            name = f"{safe_name(self.world.base.name)}_recording.{kind}"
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
            recent = times[times[:, 0] > time.perf_counter() - WINDOW]
            margins = np.minimum(self.q - world.robot.lower, world.robot.upper - self.q)
            j = int(np.argmin(margins))
            sigma = res.singularity_measures if res is not None else {}
            ghost = ""
            if self.ghost_on:
                ghost = self.ghost_stopped or self._ghost_line()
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
                why = world.controller.python_reason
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
        world = self.world
        target = self.target()
        gq = self.q_ghost
        beyond = np.maximum(world.robot.lower - gq, gq - world.robot.upper)
        worst = int(np.argmax(beyond))
        gap = float(np.linalg.norm(world.ghost_chain.closure_error()[:3]))
        err = float(np.linalg.norm(target.translation - world.ghost_obj.position)) * 1e3
        text = f"ghost (pseudoinverse law): target error {err:.3g} mm, closure {gap * 1e6:.3g} µm, "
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


def _is_numeric(value: Any) -> bool:
    try:
        return np.asarray(value).dtype.kind in "iuf"
    except (TypeError, ValueError):
        return False


def _frame_with_z(u: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is u (normalised)."""
    z = np.asarray(u, dtype=float) / np.linalg.norm(u)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def solvers() -> list[str]:
    """The solvers the panel offers (the QP backends installed; the reference law is the ghost)."""
    return [s for s in available_solvers() if s != "reference"]
