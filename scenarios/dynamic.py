"""Run a dynamic scenario (``type = "dynamic"``): the task-space PID of 000 Fig. 10 on the simulated
closed chain.

The plant is :class:`~qpctrl.dynamics.ClosedLoopDynamics` with the scenario's object (``[dynamics]
object_mass``, gravity), integrated by :func:`~qpctrl.dynamics.simulate` (RK4, Baumgarte) at the
controller's ``dt``; the controller's own model holds ``model_object_mass``. Each step the task's
target is set for the sample's time and the law gives the actuators' torques, held over the step:
the torque QP (:class:`~qpctrl.dynamics.torque.TorqueQP`, effort, joint and velocity limits as
constraints) or, with ``solver = "reference"``, the computed-torque law through the closed-loop
inverse model (:class:`~qpctrl.dynamics.torque.ComputedTorque`), which knows no limit: the motors
clip what it asks, and the run records both what it asked and what was applied.

The scenario's stack (``[[tasks]]`` beside the object task, ``[[constraints]]``) joins the torque
QP with each term's priority and weight, at acceleration level (:mod:`qpctrl.dynamics.torque`):
every task through the PD of ``[dynamics] kp``, ``kd`` (the integral ``ki`` is the object task's
alone: a soft task that cannot reach its target would wind it up), every constraint through its
second-order barrier (``barrier_kp``, ``barrier_kd``); hard tasks that conflict raise, or with
``controller.on_conflict = "soften"`` join the cost for the step. The computed-torque law takes the
object task alone: a scenario with a stack refuses it.

A run's row k is the sample t_k = k dt (k = 1 … steps): q and q̇ there, the task error there (against
the target of t_k), the closure drift, and the torque applied over the step that ended there (with
what the law asked for it and the solve that gave it). A failed or interrupted simulation keeps its
rows with the status, as a kinematic run does.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from qpctrl.constraints import Constraint
from qpctrl.dynamics import ClosedLoopDynamics, SingularSchemeError, simulate
from qpctrl.dynamics.torque import (
    SETTLE_ANTI_WINDUP,
    SETTLE_DAMPING,
    ComputedTorque,
    TaskGains,
    TorqueQP,
)
from qpctrl.models import Robot
from qpctrl.tasks import Task

from .result import AT_LIMIT as AT_LIMIT  # re-exported from their old home here
from .result import RunResult, limit_rows
from .result import saturation as saturation
from .spec import Scenario, ScenarioError


def law_name(solver: str) -> str:
    return "computed torque (000 Fig. 10)" if solver == "reference" else f"torque QP ({solver})"


#: a scenario's stack as built (runner.build_stack): its other tasks and its constraints
Stack = tuple[Sequence[Task], Sequence[Constraint]]


@dataclass(frozen=True)
class Command:
    """One step of a :class:`TorqueLaw`: the torques applied (N·m, the actuators'), what the law
    asked for them, its status, and the torque QP's solve (0 for the computed-torque law)."""

    tau: np.ndarray
    asked: np.ndarray
    status: str
    solve_time: float = 0.0
    iterations: int = 0


class TorqueLaw:
    """A dynamic scenario's law on the controller's model: the torque QP (backend ``solver``) or,
    for ``solver = "reference"``, the computed-torque law with the motors clipping what it asks;
    the task-space PID with the scenario's gains. ``qpctrl run`` and the browser UI step it.
    :attr:`settle` (the scenario's ``dynamics.settle`` at first) turns the torque QP's settling
    option on or off between steps. ``stack``: the scenario's other tasks and its constraints as
    built (:func:`~qpctrl.scenarios.runner.build_stack`), which the torque QP takes with the
    object task (see the module docstring); a scenario with a stack needs it (a ValueError
    says so: never a stack silently left out)."""

    def __init__(
        self,
        scenario: Scenario,
        model: ClosedLoopDynamics,
        task: Task,
        solver: str,
        dt: float,
        stack: Stack | None = None,
    ) -> None:
        c, d = scenario.controller, scenario.dynamics
        if stack is None and (scenario.tasks or scenario.constraints):
            raise ValueError(
                "stack: the scenario has a stack ([[tasks]], [[constraints]]) and none was given; "
                "pass its terms as built: stack=runner.build_stack(scenario, robot)"
            )
        tasks, constraints = (list(stack[0]), list(stack[1])) if stack is not None else ([], [])
        gains = [TaskGains(kp=d.kp, kd=d.kd, ki=d.ki)] + [
            TaskGains(kp=d.kp, kd=d.kd) for _ in tasks
        ]
        self.name = law_name(solver)
        self.solver = solver
        self.robot = model.robot
        self.actuated = model.actuated
        self.effort = model.robot.effort_limit[model.actuated]
        self.law: TorqueQP | ComputedTorque
        if solver == "reference":
            if tasks or constraints:
                raise ValueError(
                    "solver: 'reference' is 000 Fig. 10's computed-torque law, which takes the "
                    "object task alone, and this scenario has a stack; give a QP backend"
                )
            self.law = ComputedTorque(model, [task], gains=gains, dt=dt)
        else:
            self.law = TorqueQP.from_dynamics(
                model, [task, *tasks], gains=gains, dt=dt, closure_kp=d.closure_kp,
                closure_kd=d.closure_kd, joint_limits=c.joint_limits,
                velocity_limits=c.velocity_limits, solver=solver, constraints=constraints,
                barrier_kp=d.barrier_kp, barrier_kd=d.barrier_kd, on_conflict=c.on_conflict,
            )  # fmt: skip
        self.settle = d.settle

    @property
    def tasks(self) -> list[Task]:
        """The law's tasks: the object task first, then the stack's."""
        return self.law.tasks

    @property
    def constraints(self) -> list[Constraint]:
        """The law's constraints (the stack's; none for the computed-torque law)."""
        return self.law.constraints if isinstance(self.law, TorqueQP) else []

    @property
    def settle(self) -> bool:
        """Whether the torque QP settles at targets at the edge of the reach: its damping on
        every joint (:data:`~qpctrl.dynamics.torque.SETTLE_DAMPING`) and its integral's
        anti-windup at the effort limits (:data:`~qpctrl.dynamics.torque.SETTLE_ANTI_WINDUP`,
        1/s). Always False for the computed-torque law (which has no QP to damp)."""
        return isinstance(self.law, TorqueQP) and self.law.settle_damping > 0.0

    @settle.setter
    def settle(self, on: bool) -> None:
        if isinstance(self.law, TorqueQP):
            self.law.settle_damping = SETTLE_DAMPING if on else 0.0
            self.law.anti_windup = SETTLE_ANTI_WINDUP if on else 0.0

    @property
    def integral(self) -> list[np.ndarray]:
        """The PID's integral terms, one per task."""
        return self.law.integral

    def __call__(self, q: np.ndarray, qd: np.ndarray) -> Command:
        if isinstance(self.law, TorqueQP):
            out = self.law.step(q, qd)
            tau = out.tau[self.actuated]
            return Command(tau, tau, out.status, out.solve_time, out.iterations)
        cmd = self.law.step(q, qd)
        applied = np.clip(cmd.tau_a, -self.effort, self.effort)  # the motors saturate
        status = "solved" if not cmd.beyond else f"clipped: {', '.join(cmd.beyond)}"
        return Command(applied, cmd.tau_a, status)


def without_integral(scenario: Scenario) -> Scenario:
    """The scenario with a PD (K_i = 0): the comparison run "pd"."""
    return replace(scenario, dynamics=replace(scenario.dynamics, ki=0.0))


def build_dynamics(
    scenario: Scenario, robot: Robot
) -> tuple[ClosedLoopDynamics, ClosedLoopDynamics]:
    """The plant and the controller's model of it (the same object if their objects agree)."""
    d = scenario.dynamics
    scheme = list(d.actuated) or robot.facts.default_scheme
    if not scheme:
        raise ScenarioError(
            f"dynamics.actuated: {scenario.model!r} declares no default actuation scheme; give "
            f"actuated = [...] (joint names or 1-based numbers)"
        )
    try:
        plant = ClosedLoopDynamics(
            robot, list(scheme), object_mass=d.object_mass, gravity=d.gravity
        )
        model = plant
        if d.controller_mass != d.object_mass:
            model = ClosedLoopDynamics(robot, list(scheme), object_mass=d.controller_mass,
                                       gravity=d.gravity)  # fmt: skip
    except (KeyError, ValueError) as exc:
        text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        raise ScenarioError(f"dynamics.{text}" if text.startswith("actuated") else
                            f"dynamics: {text}") from None  # fmt: skip
    limits = robot.effort_limit[plant.actuated]
    if np.any(limits <= 0.0):
        bad = [robot.joint_names[i] for i, v in zip(plant.actuated, limits, strict=True) if v <= 0]
        raise ScenarioError(
            f"dynamics.actuated: {bad} have no effort limit in {scenario.model!r}'s model (a "
            f"dynamic run needs each actuator's limit, N·m)"
        )
    return plant, model


def preflight(scenario: Scenario, robot: Robot, q0: np.ndarray) -> None:
    """Refuse, before anything runs or is written, a dynamic scenario whose scheme the model
    cannot take or whose scheme is singular at the start (a ScenarioError naming
    ``dynamics.actuated``)."""
    plant, _ = build_dynamics(scenario, robot)
    try:
        plant.terms(q0, np.zeros(robot.nq))
    except SingularSchemeError as exc:
        raise ScenarioError(
            f"dynamics.actuated: singular at the initial configuration ({exc}); choose another "
            f"scheme or start elsewhere"
        ) from None


def run_dynamic(
    scenario: Scenario,
    robot: Robot,
    q0: np.ndarray,
    task: Task,
    set_target: Callable[[float], None],
    solver: str,
    label: str,
    progress: Callable[[int, int], None] | None = None,
    stop: threading.Event | None = None,
    stack: Stack | None = None,
) -> RunResult:
    """One dynamic run (see the module docstring) of the scenario's ``robot`` from its closed start
    ``q0``, with its ``task``, the function that sets the task's target for a time and its
    ``stack`` (what :func:`~.runner.build_robot`, :func:`~.runner.build_task` and
    :func:`~.runner.build_stack` give: :func:`~.runner.run` builds them, calls this and adds the
    closest approach and the stack's report); returns a :class:`~.result.RunResult` with its
    torque fields filled."""
    plant, model = build_dynamics(scenario, robot)
    c, d = scenario.controller, scenario.dynamics
    dt, steps = c.dt, scenario.steps
    try:
        law = TorqueLaw(scenario, model, task, solver, dt, stack)
    except ValueError as exc:
        raise ScenarioError(f"controller: {exc}") from None
    actuated, effort = plant.actuated, law.effort
    if scenario.plant.mujoco:
        return _on_mujoco(scenario, robot, q0, task, set_target, law, label, progress, stop)
    K = steps + 1
    errors, solve, step_time = np.zeros(K), np.zeros(K), np.zeros(K)
    iterations = np.zeros(K, dtype=np.int64)
    asked = np.zeros((K, len(actuated)))
    statuses = [""] * K

    def torque(t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        k = round(t / dt)
        set_target(t)
        start = time.perf_counter()
        cmd = law(q, qd)
        asked[k], statuses[k] = cmd.asked, cmd.status
        solve[k], iterations[k] = cmd.solve_time, cmd.iterations
        step_time[k] = time.perf_counter() - start
        errors[k] = task.error_norm()
        if progress is not None and k:
            progress(k, steps)
        return cmd.tau

    rec = simulate(plant, q0, np.zeros(robot.nq), torque, steps * dt, dt,
                   baumgarte=d.baumgarte, stop=stop.is_set if stop is not None else None)  # fmt: skip
    rows = max(0, len(rec.t) - 1)
    status = _status(rec.status, rec.message, rows)
    q, qd = rec.q[1:], rec.qd[1:]
    violation, margin = limit_rows(robot, q, qd)
    result = RunResult(
        scenario=scenario,
        solver=solver,
        label=label,
        joint_names=robot.joint_names,
        lower=robot.lower,
        upper=robot.upper,
        t=rec.t[1:].copy(),
        q=q.copy(),
        qdot=qd.copy(),
        task_error=errors[1 : rows + 1].copy(),
        closure_position=rec.drift_position[1:].copy(),
        closure_rotation=rec.drift_rotation[1:].copy(),
        solve_time=solve[:rows].copy(),
        iterations=iterations[:rows].copy(),
        violation=violation,
        limit_margin=margin,
        step_status=statuses[:rows],
        step_time=step_time[:rows].copy(),
        status=status,
        q0=q0,
        torque_names=[robot.joint_names[i] for i in actuated],
        tau=rec.tau[:rows].copy(),
        tau_asked=asked[:rows].copy(),
        effort=effort.copy(),
        velocity_limit=robot.velocity_limit,
        dynamics={
            **_dynamics_record(scenario, law),
            "integrator": rec.integrator,
            "stabilisation": rec.stabilisation,
            "simulation": {"status": rec.status, "message": rec.message},
        },
    )
    return result


def _dynamics_record(scenario: Scenario, law: TorqueLaw) -> dict[str, Any]:
    """The result's ``dynamics``: the law, its actuators, the objects, gravity and gains."""
    d = scenario.dynamics
    return {
        "law": law.name,
        "actuated": [law.robot.joint_names[i] for i in law.actuated],
        "object_mass_kg": d.object_mass,
        "model_object_mass_kg": d.controller_mass,
        "gravity_m_s2": list(d.gravity),
        "gains": {"kp": d.kp, "kd": d.kd, "ki": d.ki},
        **({"barrier": {"kp": d.barrier_kp, "kd": d.barrier_kd}} if scenario.constraints else {}),
    }


def _on_mujoco(
    scenario: Scenario,
    robot: Robot,
    q0: np.ndarray,
    task: Task,
    set_target: Callable[[float], None],
    law: TorqueLaw,
    label: str,
    progress: Callable[[int, int], None] | None,
    stop: threading.Event | None,
) -> RunResult:
    """The dynamic run on the MuJoCo plant's motors (:func:`.plant.run_dynamic`)."""
    from . import plant as plant_run

    rows = plant_run.run_dynamic(scenario, robot, q0, task, set_target, law, progress, stop)
    dynamics = _dynamics_record(scenario, law)
    dynamics["object_mass_kg"] = rows["plant"]["object_mass_kg"]
    dynamics["simulation"] = {"engine": "mujoco", "status": rows["status"]}
    return RunResult(
        scenario=scenario, solver=law.solver, label=label, joint_names=robot.joint_names,
        lower=robot.lower, upper=robot.upper, q0=q0,
        torque_names=[robot.joint_names[i] for i in law.actuated], effort=law.effort.copy(),
        velocity_limit=robot.velocity_limit, dynamics=dynamics, **rows,
    )  # fmt: skip


def _status(status: str, message: str, rows: int) -> str:
    """A run's status from the simulation's (as a kinematic run words it)."""
    if status == "completed":
        return "ok"
    if status == "interrupted":
        return f"interrupted at step {rows}"
    return f"failed at step {rows}: {status}: {message}"
