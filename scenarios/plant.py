"""Run a scenario on the MuJoCo plant (``[plant] engine = "mujoco"``, issue 32).

The controller is the scenario's own; the plant is a MuJoCo simulation of the same robot and object
(:class:`qpctrl.plants.mujoco.MujocoPlant`), which the controller sees only as a real one would: it
reads q and q̇ from the plant at each control period and sends commands.

* **A kinematic scenario** drives joint servos (``[plant] actuators``): position servos, the PD with
  velocity feed-forward τ = kp (q_ref − q) + kv (q̇_ref − q̇), or velocity servos τ = kv (q̇_ref − q̇),
  each joint's torque clamped to its effort limit (the gains in :func:`~qpctrl.plants.mujoco.
  servo_gains`, and in metrics.json). Each period the controller steps from the measured q; the
  position servos' set-point then is the measured q plus the step it asked (``command =
  "measured"``, the default: a servo's sag under gravity stays as a tracking error) or the last
  set-point advanced by that step (``"integrated"``: the set-point integrates the controller's
  steps, an integral action of gain ``task.gain`` / dt that takes the sag up, stable while the
  servos settle within a period: at 100-200 Hz on the NAO, not at 300 Hz and above, where the
  closure's corrections of the soft welds' gap also wind up: docs/guide/mujoco-plant.md), and
  moves to it linearly over the period.
* **A dynamic scenario**'s law (the torque QP, or 000 Fig. 10's computed torque) drives motors on
  its actuated joints, each clamped to its effort limit; the other joints (000 Table 2's passive
  grasp joints among them) are free hinges. The law's model holds ``dynamics.model_object_mass``;
  the plant ``[plant] object_mass`` (default: ``dynamics.object_mass``).

Each period is ``substeps`` MuJoCo steps (default: steps of at most 0.5 ms). A run's row k is, as
on the ideal plant, the state after period k and, at its start, the task error (the controller's,
at the measured q) and the closure (MuJoCo's: its loop frames' sites). The plant's own figures go
into ``RunResult.plant_series`` (per row) and ``RunResult.plant`` (the summary in metrics.json):
the object's distance from its target (MuJoCo's body against the task's goal), the hands' gap,
the welds' violation, the internal force squeezing the object, and the servos' or motors' torques
asked and applied. The model ran is kept (:func:`plant_model_text`) and written as ``plant.xml``
in the run's folder.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from qpctrl.control import Controller, StepResult
from qpctrl.errors import QpctrlError
from qpctrl.models import Robot
from qpctrl.plants import options as plant_options
from qpctrl.tasks import Task

from .result import PER_STEP, RunResult, limit_rows, store_step
from .spec import Scenario

#: the object mass of a kinematic scenario's plant when [plant] object_mass is not given (kg)
KINEMATIC_OBJECT_MASS = 0.1
#: the plant's per-row series (RunResult.plant_series; trajectory.npz's ``plant_<name>``)
SERIES = (
    "object_error", "object_angle", "hands_gap", "hands_angle", "weld_gap", "weld_angle",
    "squeeze", "internal_force", "internal_moment", "normal_a", "normal_b", "friction_ratio",
    "slip",
)  # fmt: skip
#: (and, per row, "object_position": MuJoCo's object centre, m, world axes; "torque_asked" and
#: "torque_applied": the actuated joints' servo or motor torques, N·m)
#: the series of a welded grasp only, and of a contact grasp only
WELD_SERIES = ("weld_gap", "weld_angle")
CONTACT_SERIES = ("normal_a", "normal_b", "friction_ratio", "slip")


def substeps_of(scenario: Scenario) -> int:
    """MuJoCo steps per control period: ``[plant] substeps``, or the fewest that keep MuJoCo's
    step at most :data:`~qpctrl.plants.options.MAX_TIMESTEP`."""
    given = scenario.plant.substeps
    dt = scenario.controller.dt
    return int(given) if given else max(1, math.ceil(dt / plant_options.MAX_TIMESTEP - 1e-9))


def object_mass_of(scenario: Scenario) -> float:
    """The plant's object mass (kg): ``[plant] object_mass``, else the dynamic scenario's
    ``dynamics.object_mass``, else :data:`KINEMATIC_OBJECT_MASS`."""
    given = scenario.plant.object_mass
    if given >= 0.0:
        return float(given)
    return scenario.dynamics.object_mass if scenario.type == "dynamic" else KINEMATIC_OBJECT_MASS


def build_plant(scenario: Scenario, robot: Robot, actuated: np.ndarray | None = None) -> Any:
    """The scenario's :class:`~qpctrl.plants.mujoco.MujocoPlant` (servos for a kinematic scenario,
    motors on ``actuated`` for a dynamic one), with the dynamic scenario's gravity."""
    from qpctrl.plants.mujoco import MujocoPlant  # (MuJoCo is imported only for a MuJoCo run)

    p = scenario.plant
    dynamic = scenario.type == "dynamic"
    options: dict[str, Any] = {
        "object_mass": object_mass_of(scenario),
        "timestep": scenario.controller.dt / substeps_of(scenario),
        "welds": p.welds,
        "grasp": p.grasp,
        "friction": p.friction,
        "squeeze": p.squeeze,
        "actuators": "motor" if dynamic else p.actuators,
    }
    if dynamic:
        options["actuated"] = [int(i) for i in np.asarray(actuated)]
        options["gravity"] = scenario.dynamics.gravity
    else:
        options["kp"] = p.kp or None
        options["kv"] = p.kv or None
    try:
        return MujocoPlant(robot, **options)
    except ValueError as exc:
        from .spec import ScenarioError

        raise ScenarioError(f"plant.{exc}") from None


class _Measures:
    """The plant's figures per row (see the module docstring), taken at each period's start."""

    def __init__(self, plant: Any, task: Task, rows: int) -> None:
        self.plant, self.task = plant, task
        self.series = {name: np.zeros(rows) for name in SERIES}
        n = len(plant.actuated)
        self.asked, self.applied = np.zeros((rows, n)), np.zeros((rows, n))
        self.position = np.zeros((rows, 3))  # MuJoCo's object centre (world, m)
        self.welded = plant.grasp == "weld"

    def take(self, k: int) -> tuple[float, float]:
        """Row k's figures at the period's start; returns the hands' gap (m, rad)."""
        s, plant, task = self.series, self.plant, self.task
        position, rotation = plant.object_pose()
        self.position[k] = position
        goal = task.goal()
        distance = getattr(task, "distance_to", None)
        s["object_error"][k] = distance(goal, position) if callable(distance) else np.nan
        if isinstance(goal, pin.SE3):
            s["object_angle"][k] = float(np.linalg.norm(pin.log3(goal.rotation.T @ rotation)))
        gap = plant.hands_gap()
        s["hands_gap"][k], s["hands_angle"][k] = gap
        if self.welded:
            welds = plant.weld_gaps()
            s["weld_gap"][k], s["weld_angle"][k] = welds.max(axis=0)
            squeeze, internal, moment = plant.internal()
            s["squeeze"][k], s["internal_force"][k] = squeeze, float(np.linalg.norm(internal))
            if moment is not None:
                s["internal_moment"][k] = float(np.linalg.norm(moment))
        else:  # the pads' contacts (qpctrl.plants.contact): the squeeze is their normal force
            from qpctrl.plants.contact import contact_report

            pads = contact_report(plant.model, plant.data)
            a, b = pads["a"], pads["b"]
            s["normal_a"][k], s["normal_b"][k] = a.normal, b.normal
            s["squeeze"][k] = s["internal_force"][k] = 0.5 * (a.normal + b.normal)
            s["friction_ratio"][k] = max(a.ratio, b.ratio)
            s["slip"][k] = max(a.slip, b.slip)
        return gap

    def torques(self, k: int) -> None:
        """Row k's servo or motor torques (asked, applied) over the period just stepped (its
        last MuJoCo step's)."""
        self.asked[k], self.applied[k] = self.plant.servo_torques()

    def rows(self, done: int) -> dict[str, np.ndarray]:
        left_out = CONTACT_SERIES if self.welded else (*WELD_SERIES, "internal_moment")
        if self.plant.welds != "object":  # (the moment is read from welds on the object)
            left_out = (*left_out, "internal_moment")
        out = {name: v[:done].copy() for name, v in self.series.items() if name not in left_out}
        out["object_position"] = self.position[:done].copy()
        out["torque_asked"] = self.asked[:done].copy()
        out["torque_applied"] = self.applied[:done].copy()
        return out


def summary(scenario: Scenario, plant: Any, series: dict[str, np.ndarray]) -> dict[str, Any]:
    """``RunResult.plant``: what ran (engine, rate, steps, object, grasp, actuators with their
    gains) and what the plant says over the run (the largest and final object error, the
    largest hands' gap and weld violation, the squeeze, the actuators' saturation)."""
    import mujoco

    p = scenario.plant
    dt = scenario.controller.dt
    substeps = substeps_of(scenario)
    robot = plant.robot
    names = [robot.joint_names[i] for i in plant.actuated]
    out: dict[str, Any] = {
        "engine": "mujoco",
        "mujoco": mujoco.__version__,
        "rate_hz": 1.0 / dt,
        "substeps": substeps,
        "timestep_s": dt / substeps,
        "object_mass_kg": object_mass_of(scenario),
        "grasp": p.grasp,
        "actuators": plant.kind,
        "actuated": names,
        "effort_limit": {n: float(e) for n, e in zip(names, plant.effort, strict=True)},
    }
    if p.grasp == "weld":
        out["welds"] = p.welds
        from qpctrl.plants.mujoco import SOLIMP, SOLREF

        out["weld_solref"], out["weld_solimp"] = list(SOLREF), list(SOLIMP)
    else:
        out["friction"], out["squeeze_m"] = p.friction, p.squeeze
    if plant.gains is not None:
        out["gains"] = {
            "kp_Nm_rad": dict(zip(names, plant.gains[0].tolist(), strict=True)),
            "kv_Nms_rad": dict(zip(names, plant.gains[1].tolist(), strict=True)),
        }
        out["command"] = p.command if plant.kind == "position" else "velocity"

    def stat(name: str, scale: float = 1.0) -> dict[str, float] | None:
        v = series.get(name)
        if v is None or not len(v):
            return None
        return {"max": float(np.max(v)) * scale, "final": float(v[-1]) * scale,
                "mean": float(np.mean(v)) * scale}  # fmt: skip

    out["object_error_m"] = stat("object_error")
    if np.any(series.get("object_angle", np.zeros(0))):
        out["object_angle_rad"] = stat("object_angle")
    out["hands_gap_m"] = stat("hands_gap")
    out["hands_angle_rad"] = stat("hands_angle")
    if "weld_gap" in series:
        out["weld_gap_m"] = stat("weld_gap")
        out["weld_angle_rad"] = stat("weld_angle")
    if "slip" in series:
        out["normal_force_N"] = {"a": stat("normal_a"), "b": stat("normal_b")}
        out["friction_ratio"] = stat("friction_ratio")  # ≥ 1: at the friction cone's edge
        out["slip_m_s"] = stat("slip")
        from qpctrl.plants.contact import holding_squeeze

        g = float(np.linalg.norm(plant.model.opt.gravity))
        out["holding_squeeze_N"] = holding_squeeze(object_mass_of(scenario), p.friction, g)
    if "squeeze" in series:
        sq = series["squeeze"]
        out["squeeze_N"] = (
            {"min": float(sq.min()), "max": float(sq.max()), "final": float(sq[-1]),
             "mean": float(sq.mean())} if len(sq) else None
        )  # fmt: skip
        out["internal_force_N"] = stat("internal_force")
        if "internal_moment" in series:
            out["internal_moment_Nm"] = stat("internal_moment")
    asked, applied = series["torque_asked"], series["torque_applied"]
    if len(asked):
        ratio = np.abs(asked) / np.where(plant.effort > 0.0, plant.effort, np.inf)
        out["max_torque_ratio"] = float(ratio.max())
        out["steps_saturated"] = int(np.sum(np.any(ratio >= 1.0 - 1e-9, axis=1)))
        out["max_applied_ratio"] = float(
            (np.abs(applied) / np.where(plant.effort > 0.0, plant.effort, np.inf)).max()
        )
    return out


def _periods(
    plant: Any,
    steps: int,
    period: Callable[[int], None],
    progress: Callable[[int, int], None] | None,
    stop: threading.Event | None,
) -> tuple[str, int]:
    """Run ``period(k)`` for k = 0 … steps − 1 (each one control period on the plant, storing row
    k); returns (the status, the rows done). A stop, a Ctrl-C, a controller's error or a state
    MuJoCo cannot trust end it with its status, the rows done kept (as a run on the ideal plant)."""
    status, done = "ok", 0
    try:
        for k in range(steps):
            if stop is not None and stop.is_set():
                return f"interrupted at step {done}", done
            period(k)
            done = k + 1
            q, qd = plant.read()
            why = plant.failure()
            if why is not None or not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
                return (
                    f"failed at step {done}: {why or 'the MuJoCo plant state is not finite'}",
                    done,
                )
            if progress is not None:
                progress(done, steps)
    except KeyboardInterrupt:
        if stop is not None:
            raise
        status = f"interrupted at step {done}"
    except QpctrlError as exc:
        status = f"failed at step {done}: {type(exc).__name__}: {exc}"
    return status, done


def run_kinematic(
    scenario: Scenario,
    robot: Robot,
    q0: np.ndarray,
    controller: Controller,
    task: Task,
    set_target: Callable[[float], None],
    progress: Callable[[int, int], None] | None = None,
    stop: threading.Event | None = None,
) -> RunResult:
    """A kinematic scenario's controller on the MuJoCo plant's servos (the module docstring)."""
    plant = build_plant(scenario, robot)
    n, steps, dt = robot.nq, scenario.steps, scenario.controller.dt
    substeps = substeps_of(scenario)
    integrated = scenario.plant.command == "integrated"
    rec: dict[str, Any] = {name: np.zeros(steps) for name in PER_STEP}
    rec["q"], rec["qdot"] = np.zeros((steps, n)), np.zeros((steps, n))
    rec["iterations"] = np.zeros(steps, dtype=np.int64)
    measures = _Measures(plant, task, steps)
    statuses: list[str] = []
    plant.reset(q0, np.zeros(n))
    q_set = q0.copy()  # the position servos' set-point

    def period(k: int) -> None:
        set_target(k * dt)
        gap = measures.take(k)  # (the period's start: the target set, the plant not stepped)
        res = kinematic_period(plant, controller, q_set, substeps, integrated)
        rec["t"][k] = (k + 1) * dt
        rec["q"][k], rec["qdot"][k] = plant.read()
        rec["task_error"][k] = task.error_norm()
        store_step(rec, k, res)
        rec["closure_position"][k], rec["closure_rotation"][k] = gap
        measures.torques(k)
        statuses.append(res.status)

    status, done = _periods(plant, steps, period, progress, stop)
    per_step: dict[str, Any] = {name: rec[name][:done] for name in PER_STEP}
    per_step["violation"], per_step["limit_margin"] = limit_rows(
        robot, per_step["q"], per_step["qdot"]
    )
    series = measures.rows(done)
    return RunResult(
        scenario=scenario,
        solver=scenario.controller.solver,
        label=scenario.controller.solver,
        joint_names=robot.joint_names,
        lower=robot.lower,
        upper=robot.upper,
        step_status=statuses[:done],
        status=status,
        q0=q0,
        plant=summary(scenario, plant, series),
        plant_series=series,
        plant_xml=plant_model_text(plant),
        **per_step,
    )


def run_dynamic(
    scenario: Scenario,
    robot: Robot,
    q0: np.ndarray,
    task: Task,
    set_target: Callable[[float], None],
    law: Any,
    progress: Callable[[int, int], None] | None = None,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """A dynamic scenario's ``law`` (a :class:`~.dynamic.TorqueLaw`) on the MuJoCo plant's
    motors: the rows :func:`~.dynamic.run_dynamic` puts into its result (t, q, q̇, the task error,
    the closure, the torques applied and asked, the solves, the status) and the plant's
    ``plant``, ``plant_series`` and ``plant_xml``."""
    plant = build_plant(scenario, robot, law.actuated)
    n, steps, dt = robot.nq, scenario.steps, scenario.controller.dt
    substeps = substeps_of(scenario)
    m = len(law.actuated)
    t, q_rows, qd_rows = np.zeros(steps), np.zeros((steps, n)), np.zeros((steps, n))
    err, cp, cr = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    solve, step_time = np.zeros(steps), np.zeros(steps)
    iterations = np.zeros(steps, dtype=np.int64)
    tau, asked = np.zeros((steps, m)), np.zeros((steps, m))
    measures = _Measures(plant, task, steps)
    statuses: list[str] = []
    plant.reset(q0, np.zeros(n))

    def period(k: int) -> None:
        q_meas, qd_meas = plant.read()
        set_target(k * dt)
        start = time.perf_counter()
        cmd = law(q_meas.copy(), qd_meas.copy())
        step_time[k] = time.perf_counter() - start
        cp[k], cr[k] = measures.take(k)
        plant.torque(cmd.tau, substeps)
        t[k] = (k + 1) * dt
        q_rows[k], qd_rows[k] = plant.read()
        err[k] = task.error_norm()
        tau[k], asked[k] = np.clip(cmd.tau, -law.effort, law.effort), cmd.asked
        solve[k], iterations[k] = cmd.solve_time, cmd.iterations
        measures.torques(k)
        statuses.append(cmd.status)

    status, done = _periods(plant, steps, period, progress, stop)
    violation, margin = limit_rows(robot, q_rows[:done], qd_rows[:done])
    series = measures.rows(done)
    return {
        "t": t[:done], "q": q_rows[:done], "qdot": qd_rows[:done], "task_error": err[:done],
        "closure_position": cp[:done], "closure_rotation": cr[:done],
        "solve_time": solve[:done], "iterations": iterations[:done],
        "step_time": step_time[:done], "violation": violation, "limit_margin": margin,
        "step_status": statuses[:done], "status": status, "tau": tau[:done],
        "tau_asked": asked[:done], "plant": summary(scenario, plant, series),
        "plant_series": series, "plant_xml": plant_model_text(plant),
    }  # fmt: skip


def plant_model_text(plant: Any) -> str:
    """The MJCF of the model a run ran (``plant.xml``: :func:`qpctrl.plants.mujoco.mjcf_text`)."""
    from qpctrl.plants.mujoco import mjcf_text

    return str(mjcf_text(plant.spec))


def kinematic_period(
    plant: Any, controller: Controller, q_set: np.ndarray, substeps: int, integrated: bool
) -> StepResult:
    """One control period of a kinematic controller on the MuJoCo plant's servos, as
    :func:`run_kinematic` steps each of its rows (the browser UI's step, issue 32): the controller
    steps from the q the plant measures; the position servos' set-point ``q_set`` (updated in
    place) advances by the step the controller asked (``integrated``: ``command =
    "integrated"``) or becomes the controller's q (``"measured"``); the plant runs ``substeps``
    MuJoCo steps towards it (:meth:`~qpctrl.plants.mujoco.MujocoPlant.servo`). Returns the
    controller's step (its ``q`` is the controller's: the plant's is :meth:`read`'s)."""
    q_meas = plant.read()[0].copy()  # (the plant's buffer: the controller keeps what it is given)
    res = controller.step(q_meas)
    if integrated:
        q_set += res.q - q_meas
    else:
        q_set[:] = res.q
    plant.servo(q_set, res.qdot, substeps)
    return res
