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
:meth:`Session.set_design`; :meth:`Session.compliance_readouts`; their logic is
:mod:`qpctrl.ui.compliance_mode`'s).

The session holds the state and the lock; its parts live beside it: the worlds and their modes
(:mod:`qpctrl.ui.world`: :func:`build_world`, :class:`Settings`, :class:`Plant`; their names are
kept here), the compliance mode (:mod:`qpctrl.ui.compliance_mode`) and the dynamic mode's step
(:mod:`qpctrl.ui.dynamic_mode`), the panel's records and their constants
(:mod:`qpctrl.ui.readouts`: :class:`Readouts`, :class:`JointRow`, :data:`WINDOW`, ...), the
recordings and their export (:mod:`qpctrl.ui.recording`), the ghost (:mod:`qpctrl.ui.ghost`) and
the stack (:mod:`qpctrl.ui.stack`). The parts take the session and act on its state, with its
lock held; none imports it (at run time). It reads the object task's
target only through the target interface (:mod:`qpctrl.tasks.target`: ``goal_of``, ``follow``,
``placement``, ``distance_to``, ``caught_up``), whatever its kind.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from qpctrl.checks import Range, shorten
from qpctrl.control import StepResult, available_solvers
from qpctrl.dynamics import SingularSchemeError
from qpctrl.scenarios import dynamic as scenario_dynamic
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.tasks.target import Goal, Plane, frame_with_z
from qpctrl.terms import TermSpec

from . import compliance_mode, dynamic_mode, mujoco_mode
from . import ghost as ghost_ui
from . import readouts as readouts_ui
from . import stack as stack_ui
from .compliance import ComplianceReadouts, ComplianceSim, ComplianceStep
from .ghost import GHOST_DIVERGED, GHOST_LABEL
from .messages import MessageBoard
from .readouts import (
    AT_LIMIT,
    CHATTER_REVERSALS,
    CHATTER_STEPS,
    NEAR_LIMIT,
    STALL_STEPS,
    WINDOW,
    JointRow,
    Readouts,
)
from .recording import MAX_RECORD_SECONDS, RECORD_LIMIT, Recorder, Recording
from .recording import export as export_recording
from .world import (
    DYNAMICS,
    GAIN_SLIDER,
    LIMIT_SLACK,
    LM_SLIDER,
    MAX_DRIFT,
    PASSIVE_GRASP_DYNAMICS,
    SIMULATION_DT,
    SPEED_MARGIN,
    WEIGHT_SLIDER,
    DivergenceGuard,
    DynamicStep,
    Mode,
    Plant,
    Settings,
    World,
    build_plant,
    build_world,
    compliance_world,
    ghost_scenario,
    modes_for,
    pose_dof,
    well_conditioned_scheme,
)

#: its own names and those of its parts it holds (qpctrl.ui.world, readouts, ...), as they were here
__all__ = [
    "ANGLE_DEG",
    "AT_LIMIT",
    "CHATTER_REVERSALS",
    "CHATTER_STEPS",
    "DYNAMICS",
    "GAIN_SLIDER",
    "GHOST_DIVERGED",
    "GHOST_LABEL",
    "LIMIT_SLACK",
    "LM_SLIDER",
    "MAX_DRIFT",
    "MAX_RECORD_SECONDS",
    "MAX_SPEED",
    "MAX_TURN",
    "NEAR_LIMIT",
    "PASSIVE_GRASP_DYNAMICS",
    "POSITION",
    "RECORD_LIMIT",
    "SIMULATION_DT",
    "SPEED",
    "SPEED_MARGIN",
    "STALL_STEPS",
    "WEIGHT_SLIDER",
    "WINDOW",
    "DivergenceGuard",
    "DynamicStep",
    "JointRow",
    "Mode",
    "Plant",
    "Readouts",
    "Recording",
    "Session",
    "Settings",
    "World",
    "build_plant",
    "build_world",
    "compliance_world",
    "ghost_scenario",
    "modes_for",
    "pose_dof",
    "solvers",
    "well_conditioned_scheme",
]

MAX_SPEED = 0.2  #: m/s: how fast the task's target follows a dragged or typed target
MAX_TURN = 2.0  #: rad/s: how fast the pose target turns towards it
#: the real-time factor: simulated time per wall time (the Speed slider's range)
SPEED = Range(0.1, 2.0, unit="×", meaning="simulated time per wall time (the real-time factor)")
POSITION = Range(-10.0, 10.0, unit="m")
ANGLE_DEG = Range(-360.0, 360.0, unit="°")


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
        #: the recordings (qpctrl.ui.recording): :attr:`recording`, :attr:`record`,
        #: :attr:`last_finished` and :attr:`record_limit` are its
        self.recorder = Recorder(self.messages)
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
            #: the user's target as the object task's kind reads it (its ``goal_of``; the plane
            #: typed): what the tasks follow
            self.task_goal: Goal | None = None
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

    def _rebuild(self, world: World, settings: Settings, why: str) -> World:
        """The same base and mode rebuilt with ``settings`` (build_world refuses before anything
        changes), installed, the recording restarted for ``why``; the scene keeps its geometry."""
        fresh = build_world(world.base, world.mode, settings, self.period)
        fresh.modes = world.modes
        generation = self.generation
        with self.lock:
            self._install(fresh)
            self._restart_recording(why)
        self.generation = generation  # same robot: the scene keeps its geometry
        return fresh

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
        if "plant" in changes and new.plant != world.settings.plant:  # (issue 32)
            self._rebuild(world, new, "plant change")
            what = "MuJoCo" if new.plant == "mujoco" else "ideal (the controller's own model)"
            self.messages.post("event.plant", "info", f"plant: {what}; restarted from the start "
                               "configuration")  # fmt: skip
            return new
        if "dynamics" in changes and new.dynamics != world.settings.dynamics:
            fresh = self._rebuild(world, new, "dynamics change")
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
            plant = build_plant(sc, world.robot, world.q0, world.task, new.dynamics, self.period,
                                stack_ui.built_stack(controller, sc))  # fmt: skip
        with self.lock:
            stack_ui.carry_goals(self, world, controller, sc)  # (the targets kept)
            world.scenario, world.settings = sc, new
            world.controller, world.ghost = controller, ghost
            if plant is not None and world.plant is not None:
                plant.law = dynamic_mode.carry_integral(world.plant.law, plant.law)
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
            text += f" and the scenario's force {compliance_mode.force_text(fresh.compliance)}"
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
            goal = pin.SE3(rot, p)
            self.task_goal = self.world.task.goal_of(goal)
            self.goal = goal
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
        plane = Plane.through(n / np.linalg.norm(n), p, source)
        with self.lock:
            for task in (world.task, world.ghost_task):
                task.set_goal(plane)
            self.goal = pin.SE3(_frame_with_z(n), p)
            self.task_goal = plane
            self.following = "target"

    def _no_target(self, source: str) -> None:
        if self.world.compliance is not None:
            raise ValueError(
                f"{source}: compliance mode has no task target; pull the object with the force "
                "gizmo or type the force (Compliance)"
            )

    # -- compliance mode (002) ----------------------------------------------------------------------
    def _sim(self, source: str) -> ComplianceSim:
        """The compliance simulation; ValueError outside compliance mode (:func:`.compliance_mode.sim_of`)."""
        return compliance_mode.sim_of(self, source)

    def set_force(self, force: Any, source: str = "force", origin: str = "typed") -> np.ndarray:
        """The force on the object's centre, (f_x N, f_y N, m_z N·m) in base axes (in translation
        (f_x, f_y, f_z) N), from the next integration step on (the simulation goes on); ValueError
        naming the component (``source``.f_y: within ±50 N, m_z within ±1.5 N·m), nothing
        changed. ``origin`` is shown beside it ("typed", "the gizmo", ...);
        :func:`.compliance_mode.set_force`."""
        return compliance_mode.set_force(self, force, source, origin)

    def set_force_component(self, name: str, value: Any) -> np.ndarray:
        """One component of the force (``name`` "f_x", "f_y", "m_z" in the plane, or "f_z" in
        translation), the others kept (:func:`.compliance_mode.set_force_component`)."""
        return compliance_mode.set_force_component(self, name, value)

    def set_force_from_gizmo(self, position: Any, rotation: Any) -> np.ndarray:
        """The force of a force gizmo at ``position`` (m) turned by ``rotation`` (a rotation
        matrix), clamped to the ranges and said so (:func:`.compliance_mode.set_force_from_gizmo`)."""
        return compliance_mode.set_force_from_gizmo(self, position, rotation)

    def set_gizmo_gain(self, gain: str) -> None:
        """The force gizmo's gain (a label of :data:`compliance.GAINS`); the force is kept."""
        compliance_mode.set_gizmo_gain(self, gain)

    def release(self) -> None:
        """The force to zero (the object springs back to its rest under the design's PD)."""
        compliance_mode.release(self)

    def scenario_force(self) -> None:
        """The scenario's own force again."""
        compliance_mode.scenario_force(self)

    def set_design(self, design: str) -> None:
        """The design driving the arms: a label of :data:`compliance.DESIGNS` or its run ("mpcc",
        "object_only"); a change restarts from θ(0) with the force kept, the same design changes
        nothing (:func:`.compliance_mode.set_design`)."""
        compliance_mode.set_design(self, design)

    def _step_compliance(self, world: World, sim: ComplianceSim) -> ComplianceStep | None:
        """``sim.substeps`` integration steps under the design's PD (lock held;
        :func:`.compliance_mode.step`)."""
        return compliance_mode.step(self, world, sim)

    def compliance_measure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """At the state in force: the object's displacement (dx, dy m, dφ rad), each virtual
        object's in its frame at θ(0) (n × 3), each clearance (n × m, m; < 0 inside), computed
        once per state (:func:`.compliance_mode.measure`)."""
        return compliance_mode.measure(self)

    def compliance_readouts(self) -> ComplianceReadouts:
        """What the panel shows in compliance mode, and the conditions that hold
        (:func:`.compliance_mode.readouts`)."""
        return compliance_mode.readouts(self)

    def _target_rotation(self) -> np.ndarray:
        """The target's orientation: the pose task's, the world axes for a point target, the
        plane's axes (its z the normal) for a plane (its ``placement``)."""
        world = self.world
        return np.array(world.task.placement(world.obj.position).rotation)

    def target(self) -> pin.SE3:
        """Where the target is now (the user's, or the scenario's reference when it plays)."""
        with self.lock:
            if self.goal is not None and self.following == "target":
                return self.goal.copy()
            return self.world.task.placement(self.world.obj.position)

    def _follow(self, dt: float) -> None:
        """Move the tasks' targets towards the user's target by at most MAX_SPEED·dt (and
        MAX_TURN·dt), with that motion fed forward; or play the scenario's waypoints."""
        world = self.world
        if self.following == "scenario":
            world.play(min(self.t, world.duration))
            if self.ghost_on:
                world.ghost_play(min(self.t, world.duration))
            return
        goal = self.task_goal
        if goal is None or self.following != "target":
            return
        for task in (world.task, world.ghost_task):
            task.follow(goal, dt, self.MAX_SPEED, self.MAX_TURN)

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

    def refuse_if_diverged(self) -> bool:
        """True, with the message why, when the compliance or dynamic mode's simulation has
        stopped (``diverged``): no step is taken until a reset (lock held)."""
        if not self.diverged:
            return False
        self.messages.post(
            "event.step",
            "error",
            f"not stepped: the simulation {self.diverged}; Reset (R) restarts it",
        )
        return True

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
            elif world.mujoco is not None:  # the QP on MuJoCo's servos (issue 32)
                res = mujoco_mode.step(self, world, world.mujoco)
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
        """The step into the recording, t counted from its start (lock held;
        :meth:`.Recorder.add`: at the limit the recording stops and says so)."""
        self.recorder.add(world, self.steps, res, float(world.task.error_norm()), self.target())

    def _step_dynamics(self, world: World, plant: Plant) -> DynamicStep | None:
        """``plant.substeps`` steps of the law and the simulated chain (lock held;
        :func:`.dynamic_mode.step`)."""
        return dynamic_mode.step(self, world, plant)

    def _step_ghost(self) -> None:
        """One step of the ghost (lock held; :func:`.ghost.step`)."""
        ghost_ui.step(self)

    def _refresh_display(self) -> None:
        world = self.world
        world.chain.update(self.q)
        world.obj.update(world.chain)
        if self.ghost_on:
            world.ghost_chain.update(self.q_ghost)
            world.ghost_obj.update(world.ghost_chain)

    @staticmethod
    def ghost_unavailable(world: World) -> str:
        """Why the ghost cannot run in ``world``'s mode ("" where it can: the kinematic QP;
        :func:`.ghost.unavailable`)."""
        return ghost_ui.unavailable(world)

    def set_ghost(self, on: bool) -> None:
        """The ghost on (from the current state) or off; turning on a running ghost changes
        nothing (a repeated checkbox event must not restart it), a stopped one restarts. Refused
        (ValueError) where it cannot run (:meth:`ghost_unavailable`; :func:`.ghost.switch`)."""
        with self.lock:
            if ghost_ui.switch(self, on):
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
            self.recorder.set(on, self.world, self.steps)

    def set_recording_limit(self, seconds: Any) -> float:
        """The recording limit (s, counted from each recording's start, :data:`RECORD_LIMIT`);
        ValueError naming the field and the range, nothing changed. The recording in progress
        takes it when it is not yet that long (else it keeps its own: a value typed on the way to
        another never stops it)."""
        limit = RECORD_LIMIT.check(seconds, "Record limit (s)")
        with self.lock:
            self.recorder.set_limit(limit)
        return limit

    def last_recording(self) -> Recording | None:
        """What the downloads and the replay give: the last recording that ended (unticked, at
        its limit, or at a reset, a load, a mode or dynamics change), else the one in progress
        so far; None before any row was recorded."""
        with self.lock:
            return self.recorder.last()

    def _restart_recording(self, why: str) -> None:
        """After a new world (a reset, a load, a mode or dynamics change; lock held): the
        recording in progress ends there and, the box still ticked, a new one begins
        (:meth:`.Recorder.restart`; compliance mode records nothing: the box is unticked)."""
        self.recorder.restart(why, self.world, self.steps)

    @property
    def recording(self) -> bool:
        """The Record box: the steps go into :attr:`record`."""
        return self.recorder.on

    @property
    def record(self) -> Recording:
        """The recording in progress, or the last one begun."""
        return self.recorder.record

    @property
    def last_finished(self) -> Recording | None:
        """The last recording that ended with rows."""
        return self.recorder.last_finished

    @property
    def record_limit(self) -> float:
        """s from a recording's start: the next one's length (:data:`RECORD_LIMIT`)."""
        return self.recorder.limit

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
            base = rec.world.base.name if rec.world is not None else self.world.base.name
        return export_recording(result, base, rec.number, kind)

    # -- what the panel shows ----------------------------------------------------------------------------
    def readouts(self) -> Readouts:
        """What the panel shows now, with units (:func:`.readouts.readouts`)."""
        return readouts_ui.readouts(self)

    def _distance(self) -> float:
        """m: the object (its point) from the target now: the user's, or the task's own."""
        world = self.world
        goal = self.task_goal if self.following == "target" else None
        return world.task.distance_to(world.task.goal() if goal is None else goal,
                                      world.obj.position)  # fmt: skip

    def _ghost_line(self) -> str:
        """The running ghost's readout (:func:`.ghost.line`)."""
        return ghost_ui.line(self)

    def chatter(self) -> tuple[str | None, int]:
        """The joint whose q̇ reversed its sign most over the last CHATTER_STEPS steps (only
        reversals while moving > 10 % of its velocity bound count), if more than
        CHATTER_REVERSALS times (:func:`.readouts.chatter`)."""
        return readouts_ui.chatter(self)

    def joint_rows(self) -> list[JointRow]:
        """Each joint's row of the panel's table (:func:`.readouts.joint_rows`)."""
        return readouts_ui.joint_rows(self)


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
    try:
        return frame_with_z(u)
    except ValueError:
        raise ValueError(f"a plane normal: expected a direction, got {_words(u)}") from None


def solvers() -> list[str]:
    """The solvers the panel offers (the QP backends installed; the reference law is the ghost)."""
    return [s for s in available_solvers() if s != "reference"]
