"""Run a scenario: build the robot, the task and the controller, step, record, check, write outputs.

A run records, per step, q and q̇ (after the step), the task error and the closure errors (at the
step's start), the solve time, the iterations, the limit violation and margin, and the status. A
solver error or a Ctrl-C stops the run but keeps what it had, with its status (``"interrupted at
step k"``, ``"failed at step k: ..."``). Runs are deterministic: the same scenario and solver give
bit-identical trajectories (the measured solve times aside).
"""

from __future__ import annotations

import csv
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np

from qpctrl import terms
from qpctrl.checks import shorten, suggestion
from qpctrl.constraints import (
    Constraint,
    JointPositionLimits,
    LoopClosure,
    SingularityBarrier,
    VelocityLimits,
)
from qpctrl.control import Controller
from qpctrl.errors import ModelError, QpctrlError
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot, from_urdf, load
from qpctrl.models.loading import resolve_path
from qpctrl.priority import Priority
from qpctrl.records import to_jsonable
from qpctrl.tasks import (
    JointLimitCriterion,
    ObjectFrame,
    Task,
)
from qpctrl.tasks.trajectory import Trajectory
from qpctrl.tasks.user import UserTask, load_user_task
from qpctrl.terms import BuildContext, TermSpec

from . import plant as plant_run
from . import spec as scenario_spec
from .dynamic import run_dynamic, without_integral
from .outputs import OutputFolder, interrupts_held
from .result import AT_LIMIT, PER_STEP, RunResult, limit_rows, saturation, store_step
from .result import VIOLATION_TOL as VIOLATION_TOL  # re-exported from their old home here
from .result import versions as versions
from .spec import Scenario, ScenarioError, with_solver


def _open_robot(scenario: Scenario) -> Robot:
    """The scenario's model before its grasp: a shipped one, or its URDF robot (open, with the loop
    frames as contacts). Mistakes are ScenarioErrors naming the ``model.`` field."""
    spec = scenario.urdf
    if spec is None:
        try:
            return load(scenario.model, **scenario.model_options)
        except TypeError as exc:
            raise ScenarioError(
                f"model: bad options {scenario.model_options} for {scenario.model!r}: {exc}"
            ) from None
        except (ModelError, ValueError) as exc:
            raise ScenarioError(f"model: {exc}") from None
    try:
        path = resolve_path(spec.path, "urdf", Path(spec.base) if spec.base else None)
        return from_urdf(
            path,
            contacts=spec.loop,
            joints=spec.joints,
            lock=spec.locked,
            object_offset=spec.object_offset,
            passive=spec.passive,
        )
    except (ModelError, KeyError, ValueError) as exc:
        text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        for ours, theirs in (("lock.", "locked."), ("lock:", "locked:"), ("contacts:", "loop:")):
            if text.startswith(ours):
                text = theirs + text[len(ours) :]
        raise ScenarioError(f"model.{text}") from None


def build_robot(scenario: Scenario) -> tuple[Robot, np.ndarray]:
    """The model with the grasp taken at the scenario's initial configuration (checked in limits):
    joints the scenario does not name keep the model's grasp posture (for a URDF robot 0, or the
    middle of the joint's range where 0 is outside it)."""
    robot = _open_robot(scenario)
    names = robot.joint_names
    q = robot.q_grasp.copy() if len(robot.q_grasp) == robot.nq else np.zeros(robot.nq)
    for name, value in scenario.initial.items():
        if name not in names:
            raise ScenarioError(
                f"initial.{name}: unknown joint{suggestion(name, names)} ({robot.nq} joints of "
                f"{scenario.model})"
            )
        q[names.index(name)] = value
    for i, name in enumerate(names):
        if not robot.lower[i] <= q[i] <= robot.upper[i]:
            raise ScenarioError(
                f"initial.{name}: {q[i]:.6g} rad is outside the joint's limits "
                f"[{robot.lower[i]:.6g}, {robot.upper[i]:.6g}]"
            )
    if scenario.urdf is not None:
        _check_grasp(scenario, robot, q)
    for i, name in enumerate(scenario.outputs.joints):  # by name: joints.png draws them so
        if name not in names:
            raise ScenarioError(
                f"outputs.joints[{i}]: unknown joint {shorten(name)} of {scenario.model!r} (a "
                f"joint's name){suggestion(name, names)}"
            )
    if len(set(scenario.outputs.joints)) != len(scenario.outputs.joints):
        raise ScenarioError(
            f"outputs.joints: a joint named twice in {list(scenario.outputs.joints)}"
        )
    held = robot.grasp(q)
    return held, held.q_grasp.copy()


def _check_grasp(scenario: Scenario, robot: Robot, q: np.ndarray) -> None:
    """A URDF robot's hands hold the object at the start: with ``[model.object] width``, the loop
    frames that far apart (to 1 mm); without it, at ``[initial]`` they meet (to 1 mm: a wider
    object must be stated), and without ``[initial]`` (the default posture, which nobody chose as
    a grasp) the loop frames coincide, as ``from_urdf(loop)`` requires (its check and message).
    ScenarioError naming ``initial`` with both distances."""
    spec = scenario.urdf
    assert spec is not None and robot.contacts is not None
    frames = robot.contacts
    at = "[initial]" if scenario.initial else (
        "the default posture (no [initial]: every kept joint at 0, or mid-range where 0 is "
          "outside its limits)")  # fmt: skip
    if spec.width is None:
        if scenario.initial:  # the grasp is taken where [initial] puts the hands (from_urdf's
            distance, angle = robot.loop_gap(q, frames)  # q_grasp=), if they hold it there
            if distance > scenario_spec.WIDTH_TOL:
                raise ScenarioError(
                    f"initial: the loop frames {frames[0]!r} and {frames[1]!r} are {distance:.4g} m "
                    f"and {angle:.4g} rad apart at [initial], so the hands hold no object there "
                    f"unless it is that wide: say so with [model.object] width = {distance:.4g} "
                    "(m), or move [initial] to where the hands meet"
                )
            return
        try:
            robot.check_held(q, frames, at, "Give [initial]: the joint values where the hands hold "
                             "the object (the grasp is taken there)", where="initial")  # fmt: skip
        except ModelError as exc:
            raise ScenarioError(str(exc)) from None
        return
    distance, angle = robot.loop_gap(q, frames)
    if abs(distance - spec.width) > scenario_spec.WIDTH_TOL:
        raise ScenarioError(
            f"initial: the loop frames {frames[0]!r} and {frames[1]!r} are {distance:.4g} m and "
            f"{angle:.4g} rad apart at {at}, not model.object.width = {spec.width:g} m (to "
            f"{scenario_spec.WIDTH_TOL * 1e3:g} mm), so the object is not held; move [initial] "
            "to where the hands hold it"
        )


def task_term(scenario: Scenario) -> TermSpec:
    """The scenario's primary (object) task as the registry's term spec (qpctrl.terms)."""
    spec = scenario.task
    kind = terms.get(spec.type, "task", "task.type")
    values = {"gain": spec.gain, "lm_damping": spec.lm_damping, "sr_damping": spec.sr_damping}
    if "length" in (f.name for f in kind.fields):
        values["length"] = spec.length
    names = [f.name for f in kind.waypoint_fields]
    waypoints = tuple({n: getattr(w, n) for n in names} for w in spec.waypoints)
    name = kind.label or kind.name
    return TermSpec(kind.name, name, spec.priority, spec.weight, values, waypoints, "task")


def build_context(scenario: Scenario, robot: Robot) -> BuildContext:
    """What the scenario's terms are built from: the robot, the scenario's folder, one object
    frame."""
    base = Path(scenario.source).resolve().parent if scenario.source else None
    return BuildContext(robot, base, lambda: ObjectFrame(robot))


def build_task(
    scenario: Scenario, robot: Robot, context: BuildContext | None = None
) -> tuple[Task, Callable[[float], None], Trajectory]:
    """The scenario's task and a function that sets its target for time t (its kind's builder,
    qpctrl.terms)."""
    spec = task_term(scenario)
    built = terms.get(spec.kind).build(context or build_context(scenario, robot), spec)
    assert built.schedule is not None and built.trajectory is not None  # (an object task's)
    return built.term, built.schedule, built.trajectory


def build_stack(
    scenario: Scenario, robot: Robot, context: BuildContext | None = None
) -> tuple[list[Task], list[Constraint]]:
    """The stack's other tasks and its constraints (``[[tasks]]`` beside the object task,
    ``[[constraints]]``), each built by its kind (qpctrl.terms) or loaded from the user's file;
    a mistake in a field is a ScenarioError naming it (``tasks[1].target.RElbowRol: unknown
    joint ...``)."""
    ctx = context or build_context(scenario, robot)
    tasks: list[Task] = []
    constraints: list[Constraint] = []
    for spec in (*scenario.tasks, *scenario.constraints):
        try:
            term = (
                _user_task(ctx, spec)
                if ":" in spec.kind
                else terms.get(spec.kind).build(ctx, spec).term
            )
        except (ValueError, KeyError) as exc:
            text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
            raise ScenarioError(
                text if text.startswith(spec.where) else f"{spec.where}: {text}"
            ) from None
        if isinstance(term, Task):
            tasks.append(term)
        else:
            constraints.append(term)
    return tasks, constraints


def _user_task(ctx: BuildContext, spec: TermSpec) -> Task:
    """A user-defined task (``type = "file.py:Class"``, qpctrl.tasks.user): its class loaded from
    the file (relative to the scenario's folder) or module, made with the table's other fields, and
    wrapped with the table's priority, weight and task options."""
    options = {k: spec.values[k] for k in scenario_spec.USER_TASK_KEYS if k in spec.values}
    fields = {k: v for k, v in spec.values.items() if k not in options}
    user = load_user_task(spec.kind, ctx.base, fields, ctx.robot, f"{spec.where}.type")
    return UserTask(user, ctx.robot, name=spec.name, priority=cast(Priority, spec.priority),
                    weight=spec.weight, **options)  # fmt: skip


def build_controller(
    scenario: Scenario, robot: Robot, task: Task, null_space: bool | None = None
) -> Controller:
    c = scenario.controller
    constraints: list[Constraint] = [
        LoopClosure(robot, gain=c.closure_gain, max_corrections=c.closure_corrections)
    ]
    if c.joint_limits:
        constraints.append(JointPositionLimits(robot))
    if c.velocity_limits:
        constraints.append(VelocityLimits(robot))
    if c.singularity_barrier > 0.0:
        constraints.append(SingularityBarrier(robot, threshold=c.singularity_barrier))
    extra_tasks, extra_constraints = build_stack(scenario, robot)
    constraints += extra_constraints
    tasks: list[Task] = [task, *extra_tasks]
    if c.null_space if null_space is None else null_space:
        tasks.append(JointLimitCriterion(robot, gain=c.null_space_gain, weight=c.null_space_weight,
                                         kind=c.null_space_criterion, max_step=c.null_space_step))  # fmt: skip
    try:
        return Controller(
            robot,
            tasks,
            constraints,
            solver=c.solver,
            dt=c.dt,
            damping=c.damping,
            on_conflict="soften" if c.on_conflict == "soften" else "raise",
            max_step=c.max_step,
            adaptive_damping=c.adaptive_damping,
        )
    except ValueError as exc:
        raise ScenarioError(f"controller: {exc}") from None


def run(
    scenario: Scenario,
    solver: str | None = None,
    label: str | None = None,
    null_space: bool | None = None,
    progress: Callable[[int, int], None] | None = None,
    stop: threading.Event | None = None,
    built: tuple[Robot, np.ndarray] | None = None,
    closest: bool = True,
) -> RunResult:
    """Run a scenario (optionally with another solver, or with the null-space term on/off).
    ``built``: the scenario's ``build_robot`` already made (a sweep's per-process cache);
    ``closest=False``: no closest approach to the final target (:func:`closest_approach`: a second
    kinematics pass over the run's rows, for its warning and ``result.closest``, which a sweep's
    row has not).

    ``stop``: when set (the command line's first Ctrl-C), the run ends after the current step with
    the status "interrupted at step k"; a KeyboardInterrupt (a second Ctrl-C) then goes through.
    Without it a KeyboardInterrupt ends the run the same way (the steps done are kept)."""
    if solver is not None:
        scenario = with_solver(scenario, solver)
    robot, q = build_robot(scenario) if built is None else (built[0], built[1].copy())
    task, set_target, traj = build_task(scenario, robot)
    if scenario.type == "dynamic":
        solver = scenario.controller.solver
        extra_tasks, extra_constraints = build_stack(scenario, robot)
        result = run_dynamic(scenario, robot, q, task, set_target, solver, label or solver,
                             progress, stop, (extra_tasks, extra_constraints))  # fmt: skip
        closest_approach(result, ClosedChain(robot), task, traj)
        stack_report(result, robot, [task, *extra_tasks, *extra_constraints])
        return result
    controller = build_controller(scenario, robot, task, null_space)
    if scenario.plant.mujoco:
        result = plant_run.run_kinematic(scenario, robot, q, controller, task, set_target,
                                         progress, stop)  # fmt: skip
        if label:
            result.label = label
        closest_approach(result, controller.chain, task, traj)
        stack_report(result, robot, [*controller.tasks, *controller.constraints])
        return result
    n, steps, dt = robot.nq, scenario.steps, scenario.controller.dt
    rec = {name: np.zeros(steps) for name in PER_STEP}
    rec["q"], rec["qdot"] = np.zeros((steps, n)), np.zeros((steps, n))
    rec["iterations"] = np.zeros(steps, dtype=np.int64)
    status_list: list[str] = []
    status = "ok"
    done = 0
    q0 = q.copy()
    try:
        for k in range(steps):
            if stop is not None and stop.is_set():
                status = f"interrupted at step {done}"
                break
            set_target(k * dt)  # the reference at the step's start, with its velocity fed forward
            res = controller.step(q)
            q = res.q
            rec["t"][k] = (k + 1) * dt
            rec["q"][k] = q
            rec["qdot"][k] = res.qdot
            rec["task_error"][k] = task.error_norm()
            store_step(rec, k, res, limits=False)  # (the limit figures after the loop)
            status_list.append(res.status)
            done = k + 1
            if progress is not None:
                progress(done, steps)
    except KeyboardInterrupt:
        if stop is not None:
            raise  # the second Ctrl-C: stop at once
        status = f"interrupted at step {done}"
    except QpctrlError as exc:
        status = f"failed at step {done}: {type(exc).__name__}: {exc}"
    per_step: dict[str, Any] = {name: rec[name][:done] for name in PER_STEP}
    per_step["violation"], per_step["limit_margin"] = limit_rows(robot, per_step["q"],
                                                                 per_step["qdot"])  # fmt: skip
    result = RunResult(
        scenario=scenario,
        solver=scenario.controller.solver,
        label=label or scenario.controller.solver,
        joint_names=robot.joint_names,
        lower=robot.lower,
        upper=robot.upper,
        step_status=status_list,
        status=status,
        q0=q0,
        **per_step,
    )
    if closest:
        closest_approach(result, controller.chain, task, traj)
    stack_report(result, robot, [*controller.tasks, *controller.constraints])
    return result


#: how far a hard half-space's point may be found past its plane (m): its row is the plane
#: linearised over one step (n·J q̇ ≥ gain (d − n·p)/dt), whose second-order rest, and the closure's
#: projection after the step, leave the point up to tens of nanometres past it (41 nm in
#: examples/whole_arm/stack.toml); ``margin`` keeps it clear by more
HALF_SPACE_TOL = 1e-6
#: a contact grasp's pad at this fraction of its friction cone is sliding (check grasp_held)
SLIPPING = 0.999


def stack_report(result: RunResult, robot: Robot, terms_run: list[Task | Constraint]) -> None:
    """``result.stack``: per term of the scenario's stack, its kind, priority and weight; a task's
    final error (in its unit); a constraint that measures a distance (a half-space: n·p − d) its
    least value over the start and every recorded configuration, recomputed here on a chain of
    its own, and where it was."""
    specs = {s.name: s for s in (*result.scenario.tasks, *result.scenario.constraints)}
    if not specs:
        return
    chain = ClosedChain(robot)
    qs = np.vstack((result.q0[None, :], result.q)) if result.steps else result.q0[None, :]
    for term in terms_run:  # (the controller's or the torque QP's tasks and constraints)
        spec = specs.get(term.name)
        if spec is None:
            continue
        entry: dict[str, Any] = {
            "kind": spec.kind,
            "priority": term.priority,
            "weight": spec.weight,
        }
        if isinstance(term, Task):
            entry["final_error"] = term.error_norm()
            entry["unit"] = term.unit
        distance = getattr(term, "distance", None)
        if callable(distance):
            values = np.empty(len(qs))
            for k, q in enumerate(qs):
                chain.update(q)
                values[k] = distance(chain)
            k = int(np.argmin(values))
            entry["least_distance_m"] = float(values[k])
            entry["least_at_s"] = float(k * result.scenario.controller.dt)
        result.stack[term.name] = entry


def main_label(scenario: Scenario, solver: str) -> str:
    """The main run's label: "qp", or the reference law's name."""
    if solver != "reference":
        return "qp"
    return "computed torque" if scenario.type == "dynamic" else "reference"


def comparisons(scenario: Scenario, solver: str) -> list[tuple[str, str, Scenario, bool | None]]:
    """The comparison runs ``qpctrl run`` adds (label, solver, scenario, null_space): a kinematic
    scenario's "pseudo" and "joint limit motion" (the reference law without and with 000 §5.2's
    criterion); a dynamic one's ``[dynamics] compare``: "pd" (K_i = 0), "computed torque" (the
    law of 000 Fig. 10), "torque qp"."""
    out: list[tuple[str, str, Scenario, bool | None]] = []
    if scenario.type == "dynamic":
        if not (scenario.outputs.compare_reference or scenario.checks.law_saturates):
            return out
        for name in scenario.dynamics.compare:
            if name == "pd" and scenario.dynamics.ki > 0.0:
                out.append(("pd", solver, without_integral(scenario), None))
            elif name == "computed_torque" and solver != "reference":
                out.append(("computed torque", "reference", scenario, None))
            elif name == "torque_qp" and solver == "reference":
                out.append(("torque qp", "daqp-direct", scenario, None))
        return out
    if scenario.tasks or scenario.constraints:  # eq. (33) has no place for a stack's terms
        return out
    if scenario.outputs.compare_reference and solver != "reference":
        return [("pseudo", "reference", scenario, False),
                ("joint limit motion", "reference", scenario, True)]  # fmt: skip
    if scenario.checks.reference_violates:
        return [("pseudo", "reference", scenario, False)]
    return out


def closest_approach(result: RunResult, chain: ClosedChain, task: Task, traj: Trajectory) -> None:
    """Warn when the final target is not reached, with the closest the run came to it (the task's
    error against its final target, at every step's configuration)."""
    if not result.steps:
        return
    final_task_error = float(task.error_norm())
    obj = getattr(task, "obj", None)
    if obj is None:
        return
    distances = np.empty(result.steps)
    points = np.empty((result.steps, 3))
    goal = task.goal()  # (its target interface: a point, a pose or a plane)
    for k, q in enumerate(result.q):
        chain.update(q)
        obj.update(chain)
        points[k] = obj.position
        distances[k] = task.distance_to(goal, obj.position)
    best = int(np.argmin(distances))
    result.closest = {
        "distance_to_final_target": float(distances[best]),
        "t": float(result.t[best]),
        "object_point": [float(v) for v in points[best]],
    }
    tol = result.scenario.checks.target_tolerance
    if final_task_error > tol and result.t[-1] >= traj.duration - 1e-9:
        result.warnings.append(
            f"target not reached: final task error {final_task_error:.3g} > {tol:g}; closest to the "
            f"final target: {distances[best]:.3g} m at t = {result.t[best]:.2f} s, object point "
            f"{np.round(points[best], 5).tolist()}"
        )


def check(result: RunResult, reference: RunResult | None = None) -> dict[str, dict[str, Any]]:
    """The scenario's checks on a run (and on the pseudoinverse run, for ``reference_violates``)."""
    c = result.scenario.checks
    checks: dict[str, dict[str, Any]] = {}
    final = float(result.task_error[-1]) if result.steps else None
    checks["completed"] = {
        "ok": result.status == "ok" and result.steps == result.scenario.steps,
        "value": result.status,
    }
    bad = result.non_finite()  # every other check on a NaN would read it as passed or failed
    checks["finite"] = {"ok": not bad, "value": bad or "every recorded value finite"}
    checks["target_reached"] = {
        "ok": final is not None and final <= c.target_tolerance,
        "value": final,
        "limit": c.target_tolerance,
    }
    cp = float(result.closure_position.max(initial=0.0))
    cr = float(result.closure_rotation.max(initial=0.0))
    p = result.scenario.plant
    on_mujoco = bool(result.plant)  # MuJoCo's hands close to the plant's own tolerances
    checks["closure_position"] = {
        "ok": cp <= (p.closure_position if on_mujoco else c.closure_position),
        "value": cp,
        "limit": p.closure_position if on_mujoco else c.closure_position,
    }
    checks["closure_rotation"] = {
        "ok": cr <= (p.closure_rotation if on_mujoco else c.closure_rotation),
        "value": cr,
        "limit": p.closure_rotation if on_mujoco else c.closure_rotation,
    }
    if on_mujoco:
        # MuJoCo's object at the run's end against the final target (the largest error over the
        # run is in metrics.json's plant.object_error_m: a step target makes it the step)
        track = result.plant_series.get("object_error", np.zeros(0))
        last = float(track[-1]) if len(track) else None
        checks["object_tracking"] = {
            "ok": last is not None and bool(np.isfinite(last)) and last <= p.tracking_tolerance,
            "value": last,
            "limit": p.tracking_tolerance,
        }
        cone = result.plant_series.get("friction_ratio")
        if cone is not None:  # a contact grasp: every step inside the pads' friction cones
            worst_ratio = float(np.max(cone)) if len(cone) else None
            checks["grasp_held"] = {  # (MuJoCo's elliptic cone keeps the ratio ≤ 1: at 1, the
                "ok": worst_ratio is not None and bool(worst_ratio < SLIPPING),  # pad slides)
                "value": worst_ratio,
                "limit": SLIPPING,
            }
    if result.solver != "reference" or result.plant:
        checks["limit_violations"] = {
            "ok": result.violations <= c.max_violations,
            "value": result.violations,
            "limit": c.max_violations,
        }
    held = {n: e["least_distance_m"] for n, e in result.stack.items()
            if e["priority"] == "hard" and "least_distance_m" in e}  # fmt: skip
    if held:
        least = min(held.values())
        checks["half_spaces_held"] = {"ok": least >= -HALF_SPACE_TOL, "value": least,
                                      "limit": -HALF_SPACE_TOL}  # fmt: skip
    if c.reference_violates:
        ok = reference is not None and reference.violations > 0
        checks["reference_violates"] = {
            "ok": ok,
            "value": None if reference is None else reference.violations,
        }
    if result.dynamic:
        ratio = saturation(result)[0]
        checks["effort_limits"] = {"ok": ratio <= 1.0 + AT_LIMIT, "value": ratio, "limit": 1.0}
    if c.law_saturates:
        asked = None if reference is None else saturation(reference)[0]
        checks["law_saturates"] = {"ok": asked is not None and asked > 1.0, "value": asked}
    result.checks = checks
    return checks


def save(result: RunResult, folder: OutputFolder, stem: str = "trajectory") -> list[str]:
    """Stage the trajectory as .npz and .csv in ``folder`` (they take their names when the folder
    commits); returns the files' names."""
    names = []
    if result.scenario.outputs.npz:
        name = f"{stem}.npz"
        contents: dict[str, Any] = {
            **result.arrays(),
            "status": np.array(result.step_status, dtype=str),
            "joint_names": np.array(result.joint_names, dtype=str),
            "lower": result.lower,
            "upper": result.upper,
            "q0": result.q0,
        }
        if result.dynamic:
            contents["torque_names"] = np.array(result.torque_names, dtype=str)
            contents["effort"] = result.effort
        contents.update({f"plant_{k}": v for k, v in result.plant_series.items()})
        with folder.stage(name).open("wb") as fh, interrupts_held():  # (a zip cut by a
            np.savez(fh, **contents)  # second Ctrl-C fails its own cleanup: held for the write)
        names.append(name)
    if result.plant_xml and stem == "trajectory":  # the MuJoCo model the run ran (the same for
        folder.stage("plant.xml").write_text(result.plant_xml)  # its comparison runs), for
        names.append("plant.xml")  # MuJoCo's own viewer
    if result.scenario.outputs.csv:
        name = f"{stem}.csv"
        with folder.stage(name).open("w", newline="") as fh:
            writer = csv.writer(fh)
            actuators = result.torque_names
            writer.writerow(
                ["t"] + [f"q:{n}" for n in result.joint_names] + [f"qdot:{n}" for n in result.joint_names]
                + [f"tau:{n}" for n in actuators] + [f"tau_asked:{n}" for n in actuators]
                + ["task_error", "closure_position", "closure_rotation", "step_time_us", "solve_time_us", "iterations", "violation", "limit_margin", "status"]
                + _plant_columns(result)
            )  # fmt: skip
            plant = _plant_table(result)
            for k in range(result.steps):
                writer.writerow(
                    [repr(float(result.t[k]))] + [repr(float(v)) for v in result.q[k]] + [repr(float(v)) for v in result.qdot[k]]
                    + ([repr(float(v)) for v in result.tau[k]] + [repr(float(v)) for v in result.tau_asked[k]] if actuators else [])
                    + [repr(float(result.task_error[k])), repr(float(result.closure_position[k])), repr(float(result.closure_rotation[k])),
                       repr(float(result.step_time[k] * 1e6)), repr(float(result.solve_time[k] * 1e6)), int(result.iterations[k]), repr(float(result.violation[k])),
                       repr(float(result.limit_margin[k])), result.step_status[k]]
                    + [repr(float(v)) for v in plant[k]]
                )  # fmt: skip
        names.append(name)
    return names


def _plant_columns(result: RunResult) -> list[str]:
    """The CSV's columns of a MuJoCo run's plant series (``plant:<name>``, a torque's per
    actuated joint)."""
    out: list[str] = []
    joints = result.plant.get("actuated", [])
    for name, values in result.plant_series.items():
        if name == "object_position":
            out += [f"plant:{name}:{axis}" for axis in "xyz"]
        elif np.ndim(values) == 2:
            out += [f"plant:{name}:{j}" for j in joints]
        else:
            out.append(f"plant:{name}")
    return out


def _plant_table(result: RunResult) -> np.ndarray:
    """The plant series as one table, a row per step (no columns on the ideal plant)."""
    if not result.plant_series:
        return np.zeros((result.steps, 0))
    return np.column_stack(
        [np.reshape(v, (result.steps, -1)) for v in result.plant_series.values()]
    )


def metrics_of(result: RunResult, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The run's metrics (and ``extra``) as JSON values: what metrics.json holds (never a NaN:
    :func:`finite_metrics`)."""
    data = result.metrics()
    if extra:
        data.update(extra)
    return dict(to_jsonable(finite_metrics(data)))


def finite_metrics(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` (metrics.json's, with ``checks`` and ``passed``) with every NaN or infinite number
    made null and, if there was one, the check ``finite`` failed naming where (and ``passed``
    false): metrics.json never holds a NaN, and no check passes on one."""
    found: list[str] = []

    def clean(value: Any, where: str) -> Any:
        if isinstance(value, dict):
            return {k: clean(v, f"{where}.{k}" if where else str(k)) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v, f"{where}[{i}]") for i, v in enumerate(value)]
        if isinstance(value, np.ndarray):
            return clean(value.tolist(), where)
        if isinstance(value, (float, np.floating)) and not np.isfinite(value):
            found.append(where)
            return None
        return value

    out = clean(data, "")
    if found:
        checks = dict(out.get("checks") or {})
        before = checks.get("finite", {}).get("value")
        named = [*(before if isinstance(before, list) else []), *found[:20]]
        checks["finite"] = {"ok": False, "value": named}
        out["checks"], out["passed"] = checks, False
    return dict(out)


def run_scenario(
    scenario: Scenario | str | Path,
    solver: str | None = None,
    sets: list[str] | None = None,
    out: str | Path | None = None,
    null_space: bool | None = None,
) -> RunResult:
    """Run a scenario (a :class:`~qpctrl.scenarios.spec.Scenario`, a shipped scenario's name or a
    TOML file), with ``sets`` overrides (``"controller.dt=0.005"``) and another ``solver`` if
    given; its checks are evaluated, and with ``out`` its trajectory and metrics.json written there.
    Returns the :class:`RunResult` (``.passed``, ``.metrics()``, ``.q`` …)."""
    if not isinstance(scenario, Scenario):
        scenario = scenario_spec.load(scenario, list(sets or []))
    elif sets:
        raise ValueError("sets: give overrides with a scenario's name or file, not a Scenario")
    result = run(scenario, solver=solver, null_space=null_space)
    check(result)
    if out is not None:
        with OutputFolder(out, f"run_scenario {scenario.name}", field="out") as folder:
            save(result, folder)
            folder.commit(metrics_of(result))
    return result
