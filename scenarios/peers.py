"""PlaCo and Pink on a scenario, for ``qpctrl compare --solvers …,placo,pink``: the scenario's robot
exported to URDF (``Robot.to_urdf``, with a frame ``qpctrl_object`` at the object point), its task in
each peer's own terms, the closure as a hard relative frame task, the joint and velocity limits the
scenario turns on, the same dt, damping and steps; the run measured as ours is (a
:class:`~qpctrl.scenarios.runner.RunResult`, on our model).

The task in each peer's terms:

- ``point_to_point``: a position task on ``qpctrl_object`` (PlaCo: soft, weight 1; Pink:
  ``FrameTask`` with ``orientation_cost = 0``), its target the trajectory's point at the step's
  start;
- ``object_pose``: a frame task (PlaCo: position weight 1, orientation weight L²; Pink:
  ``position_cost = 1``, ``orientation_cost = L``: the same ‖e_p‖² + L²‖e_r‖² as ours);
- ``point_on_plane``: PlaCo: a position task masked to the plane's normal (``mask.set_axises("z",
  "custom")``, ``R_custom_world`` with its z the normal), its target a point of the plane, both set
  each step (a moving, tilting plane included). Pink's costs weigh the frame's own axes only: it
  cannot express a plane whose normal is not one of the object frame's axes, and its row says so.

The closure: PlaCo ``add_relative_frame_task(A, B, T_A_B at the start)`` hard (QR elimination);
Pink ``constraints=[RelativeFrameTask(A, B)]`` (an equality in its QP). Damping: the scenario's
``controller.damping`` (PlaCo's regularization task, Pink's ``damping``). Neither feeds the
target's velocity forward as ours does.

Measured like a qpctrl run (:func:`~qpctrl.scenarios.runner.run`): row k holds q_{k+1} (our joint
order), the task error and the closure error at the step's start (q_k against the target of t_k),
the limit violation and margin of q_{k+1} and (q_{k+1} − q_k)/dt, and the peer's step time (its
kinematics, solve and integration; no separate solve time: NaN). A step that raises ends the run,
which keeps its rows with the status.
"""

from __future__ import annotations

import math
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot
from qpctrl.tasks import Task
from qpctrl.tasks.target import Plane

from .spec import Scenario, ScenarioError

OBJECT = "qpctrl_object"  #: the object point's frame in the exported URDF
PEERS = ("placo", "pink")  #: with a qpsolvers backend: "pink/<backend>" (default daqp)
PINK_DEFAULT = "daqp"


def is_peer(name: str) -> bool:
    return name == "placo" or name == "pink" or name.startswith("pink/")


def check_peer(name: str, field: str = "--solvers") -> str:
    """``name`` if it is a peer PlaCo or Pink can run (Pink with an installed qpsolvers backend)."""
    if name.startswith("pink/"):
        import qpsolvers

        backend = name.split("/", 1)[1]
        if backend not in qpsolvers.available_solvers:
            raise ScenarioError(
                f"{field}: {name!r}: Pink's backend {backend!r} is not an installed qpsolvers "
                f"solver (installed: {', '.join(sorted(qpsolvers.available_solvers))})"
            )
    elif name not in PEERS:
        raise ScenarioError(f"{field}: {name!r} is not a peer (peers: placo, pink, pink/<backend>)")
    return name


def export(robot: Robot, folder: Path) -> tuple[Path, Robot]:
    """Our robot with the frame ``qpctrl_object`` (on frame A's parent joint, at the object's
    placement at the grasp) written as URDF in ``folder``; returns the file and that robot."""
    import dataclasses

    from qpctrl.kinematics import ObjectFrame

    model = pin.Model(robot.model)
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.q_grasp)
    a = robot.frame_id(robot.loop_frames[0])
    parent = model.frames[a].parentJoint
    placement = data.oMi[parent].actInv(ObjectFrame(robot).initial)
    model.addFrame(pin.Frame(OBJECT, parent, a, placement, pin.FrameType.OP_FRAME))
    with_object = dataclasses.replace(robot, model=model)
    path = folder / f"{robot.name}_peer.urdf"
    with_object.to_urdf(path, continuous_as="revolute")  # the peers carry a joint by one number
    return path, with_object


class _Peer:
    """One peer's state: ``step()`` does its control step, ``q()`` reads q (our order)."""

    expressible: bool = True
    reason: str = ""

    def set_target(self, t: float) -> None:
        raise NotImplementedError

    def step(self) -> None:
        raise NotImplementedError

    def q(self) -> np.ndarray:
        raise NotImplementedError


def _order(ours: list[str], theirs: list[str]) -> np.ndarray:
    missing = sorted(set(ours) - set(theirs))
    if missing:
        raise ScenarioError(f"model: joints {missing} missing from the exported URDF ({theirs})")
    return np.array([theirs.index(n) for n in ours])


class _Placo(_Peer):
    def __init__(self, scenario: Scenario, robot: Robot, urdf: Path, task: Task,
                 target: Callable[[float], Any]) -> None:  # fmt: skip
        import placo

        c = scenario.controller
        self.names = robot.joint_names
        self.robot = placo.RobotWrapper(str(urdf), placo.Flags.ignore_collisions)
        for name, value in zip(self.names, robot.q_grasp, strict=True):
            self.robot.set_joint(name, float(value))
        self.robot.update_kinematics()
        s = placo.KinematicsSolver(self.robot)
        s.mask_fbase(True)
        s.dt = c.dt
        s.enable_joint_limits(c.joint_limits)
        s.enable_velocity_limits(c.velocity_limits)
        a, b = robot.loop_frames
        s.add_relative_frame_task(a, b, self.robot.get_T_a_b(a, b)).configure(
            "closure", "hard", 1.0, 1.0
        )
        s.add_regularization_task(c.damping)
        self.solver, self.target = s, target
        start = self.robot.get_T_world_frame(OBJECT)
        make = _translation(_PLACO, scenario.task.type, "PlaCo")
        self._set = make(self, start, task, scenario.task.weight)

    def set_target(self, t: float) -> None:
        self._set(self.target(t))

    def step(self) -> None:
        self.solver.solve(True)
        self.robot.update_kinematics()

    def q(self) -> np.ndarray:
        return np.array([self.robot.get_joint(n) for n in self.names])


class _Pink(_Peer):
    def __init__(self, scenario: Scenario, robot: Robot, urdf: Path, task: Task,
                 target: Callable[[float], Any], backend: str) -> None:  # fmt: skip
        c = scenario.controller
        kind = scenario.task.type
        if kind in _PINK_CANNOT:
            self.expressible = False
            self.reason = _PINK_CANNOT[kind]
            return
        orientation_cost = _translation(_PINK, kind, "Pink")(task)
        import pink
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask, RelativeFrameTask

        self.pink = pink
        model = pin.buildModelFromUrdf(str(urdf))
        self.index = _order(robot.joint_names, [str(n) for n in model.names][1:])
        q = np.zeros(model.nq)
        q[self.index] = robot.q_grasp
        self.configuration = pink.Configuration(model, model.createData(), q)
        self.task = FrameTask(OBJECT, position_cost=1.0, orientation_cost=orientation_cost)
        self.task.gain = scenario.task.gain
        self.task.set_target_from_configuration(self.configuration)
        a, b = robot.loop_frames
        self.closure = RelativeFrameTask(a, b, position_cost=1.0, orientation_cost=1.0)
        self.closure.set_target_from_configuration(self.configuration)
        self.limits: list[Any] = []
        if c.joint_limits:
            self.limits.append(ConfigurationLimit(model))
        if c.velocity_limits:
            self.limits.append(VelocityLimit(model))
        self.dt, self.damping, self.backend, self.target = c.dt, c.damping, backend, target
        self.pose = task.target_kind == "pose"
        self._goal = self.configuration.get_transform_frame_to_world(OBJECT).copy()

    def set_target(self, t: float) -> None:
        goal = self.target(t)
        if self.pose:
            self.task.set_target(goal)
        else:
            self._goal.translation = goal
            self.task.set_target(self._goal)

    def step(self) -> None:
        v = self.pink.solve_ik(self.configuration, [self.task], self.dt, solver=self.backend,
                               damping=self.damping, limits=self.limits, constraints=[self.closure])  # fmt: skip
        self.configuration.integrate_inplace(v, self.dt)

    def q(self) -> np.ndarray:
        return np.asarray(self.configuration.q[self.index], dtype=float)


# -- our object task in each peer's terms, by its kind (qpctrl.terms) -----------------------------
def _placo_point(
    peer: _Placo, start: np.ndarray, task: Task, weight: float
) -> Callable[[Any], None]:
    """point_to_point: a position task on the object frame, its target the point."""
    position = peer.solver.add_position_task(OBJECT, start[:3, 3].copy())
    position.configure("task", "soft", weight)

    def set_target(goal: np.ndarray) -> None:
        position.target_world = goal

    return set_target


def _placo_pose(
    peer: _Placo, start: np.ndarray, task: Task, weight: float
) -> Callable[[Any], None]:
    """object_pose: a frame task, the orientation weighed L² times the position (as ours)."""
    frame = peer.solver.add_frame_task(OBJECT, start.copy())
    L = _length(task)
    frame.configure("task", "soft", weight, weight * L * L)

    def set_target(goal: pin.SE3) -> None:
        frame.T_world_frame = goal.homogeneous

    return set_target


def _placo_plane(
    peer: _Placo, start: np.ndarray, task: Task, weight: float
) -> Callable[[Any], None]:
    """point_on_plane: a position task masked to the plane's normal (its custom axes' z), its
    target the plane's point nearest the object's, both set each step."""
    plane = peer.solver.add_position_task(OBJECT, start[:3, 3].copy())
    plane.configure("task", "soft", weight)
    plane.mask.set_axises("z", "custom")

    def set_target(goal: Plane) -> None:
        u, d = goal.normal, goal.offset
        plane.mask.R_custom_world = _basis(u)  # rows: two tangents, then the normal
        p = peer.robot.get_T_world_frame(OBJECT)[:3, 3]
        plane.target_world = p + (d - float(u @ p)) * u

    return set_target


def _length(task: Task) -> float:
    """An object pose task's characteristic length L (m)."""
    pose: Any = task
    return float(pose.length)


#: PlaCo's task for our object task, by its kind: (peer, the object's start, our task, weight) →
#: the function that sets its target from our task's goal (qpctrl.tasks.target)
_PLACO: dict[str, Callable[[_Placo, np.ndarray, Task, float], Callable[[Any], None]]] = {
    "point_to_point": _placo_point,
    "object_pose": _placo_pose,
    "point_on_plane": _placo_plane,
}
#: Pink's FrameTask for our object task, by its kind: its orientation cost (position cost 1: the
#: same ‖e_p‖² + L²‖e_r‖² as ours); its target set from our task's goal (a point or a pose)
_PINK: dict[str, Callable[[Task], float]] = {
    "point_to_point": lambda task: 0.0,
    "object_pose": _length,
}
#: the kinds Pink cannot express, and why (the run gives no row and says so)
_PINK_CANNOT = {
    "point_on_plane": "Pink cannot express point_on_plane: its FrameTask weighs the frame's own "
    "axes, not a plane's normal (a moving, tilting plane even less)",
}


def _translation(table: dict[str, Any], kind: str, peer: str, field: str = "task.type") -> Any:
    """The table's translation of an object task of ``kind``; ScenarioError naming ``field``, the
    kind and the kinds the peer translates otherwise."""
    if kind not in table:
        cannot = f"; {', '.join(_PINK_CANNOT)} it cannot express" if peer == "Pink" else ""
        raise ScenarioError(
            f"{field}: {peer} has no translation of a {kind!r} task (it translates "
            f"{', '.join(table)}{cannot})"
        )
    return table[kind]


def _basis(u: np.ndarray) -> np.ndarray:
    """A rotation whose last row is the unit vector u (R_custom_world: world to the plane's axes)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(u, helper)
    t1 /= np.linalg.norm(t1)
    return np.vstack((t1, np.cross(u, t1), u))


def check_scenario(scenario: Scenario, peer: str, field: str = "--solvers") -> None:
    """ScenarioError naming ``field`` unless ``peer`` can run ``scenario``: a known peer, a
    kinematic scenario, its object task alone (the harness gives a peer no stack)."""
    check_peer(peer, field)
    if scenario.type != "kinematic":
        raise ScenarioError(
            f"{field}: {peer!r} runs kinematic scenarios; {scenario.name!r} is {scenario.type}"
        )
    if scenario.tasks or scenario.constraints:
        names = ", ".join(f"{t.where} {t.kind}" for t in (*scenario.tasks, *scenario.constraints))
        raise ScenarioError(
            f"{field}: {peer!r} runs a scenario's object task alone; {scenario.name!r} also has "
            f"{names} (compare a stack among qpctrl's solvers)"
        )
    if peer == "placo":
        _translation(_PLACO, scenario.task.type, "PlaCo", field)
    elif scenario.task.type not in _PINK_CANNOT:
        _translation(_PINK, scenario.task.type, "Pink", field)


def run_peer(scenario: Scenario, peer: str, stop: threading.Event | None = None) -> Any:
    """The scenario run by ``peer`` ("placo", "pink", "pink/<backend>"): a RunResult measured on
    our model (module docstring); a task the peer cannot express gives no row and says why."""
    from .runner import RunResult, build_robot, build_task

    check_scenario(scenario, peer)
    robot, q0 = build_robot(scenario)
    task, set_target, _ = build_task(scenario, robot)
    chain = ClosedChain(robot)
    steps, dt = scenario.steps, scenario.controller.dt

    def target(t: float) -> Any:  # the goal of our task at t, for the peer's own task
        set_target(t)
        return task.goal()

    with tempfile.TemporaryDirectory(prefix="qpctrl-peer-") as folder:
        urdf, _ = export(robot, Path(folder))
        if peer == "placo":
            runner: _Peer = _Placo(scenario, robot, urdf, task, target)
        else:
            runner = _Pink(
                scenario,
                robot,
                urdf,
                task,
                target,
                peer.split("/", 1)[1] if "/" in peer else PINK_DEFAULT,
            )
    n = robot.nq
    rec = {k: np.zeros(steps) for k in ("t", "task_error", "closure_position", "closure_rotation",
                                          "solve_time", "step_time", "violation", "limit_margin")}  # fmt: skip
    qs, qds = np.zeros((steps, n)), np.zeros((steps, n))
    status, done, q = "ok", 0, q0.copy()
    J, v, e = np.zeros((task.dim, n)), np.zeros(task.dim), np.zeros(6)
    if not runner.expressible:
        status = f"not expressible: {runner.reason}"
        steps = 0
    elif scenario.plant.mujoco:  # (a peer steps its own model: it has no place for a plant)
        status = ("not expressible: the peers step their own model; the MuJoCo plant "
                  "([plant] engine) drives qpctrl's controllers")  # fmt: skip
        steps = 0
    clock = time.perf_counter
    for k in range(steps):
        if stop is not None and stop.is_set():
            status = f"interrupted at step {done}"
            break
        try:
            runner.set_target(k * dt)
            chain.update(q)
            task.fill(chain, dt, J, v)
            chain.closure_error_fast(e)
            t0 = clock()
            runner.step()
            t1 = clock()
            q_next = runner.q()
        except Exception as exc:  # a peer's failure: keep the rows done, with the status
            status = f"failed at step {done}: {type(exc).__name__}: {exc}".replace("\n", " ")
            break
        if not np.all(np.isfinite(q_next)):
            status = f"failed at step {done}: the peer returned a non-finite configuration"
            break
        qd = (q_next - q) / dt
        margin = float(np.minimum(q_next - robot.lower, robot.upper - q_next).min())
        speed = float((np.abs(qd) - robot.velocity_limit).max())
        rec["t"][k] = (k + 1) * dt
        rec["task_error"][k] = task.error_norm()
        rec["closure_position"][k] = math.sqrt(float(e[:3] @ e[:3]))
        rec["closure_rotation"][k] = math.sqrt(float(e[3:] @ e[3:]))
        rec["solve_time"][k] = math.nan
        rec["step_time"][k] = t1 - t0
        rec["violation"][k] = max(0.0, -margin, speed)
        rec["limit_margin"][k] = margin
        qs[k], qds[k], q = q_next, qd, q_next
        done = k + 1
    return RunResult(
        scenario=scenario, solver=peer, label=peer, joint_names=robot.joint_names,
        lower=robot.lower, upper=robot.upper, q=qs[:done], qdot=qds[:done],
        iterations=np.zeros(done, dtype=np.int64), step_status=["ok"] * done, status=status,
        q0=q0, t=rec["t"][:done], task_error=rec["task_error"][:done],
        closure_position=rec["closure_position"][:done], closure_rotation=rec["closure_rotation"][:done],
        solve_time=rec["solve_time"][:done], step_time=rec["step_time"][:done],
        violation=rec["violation"][:done], limit_margin=rec["limit_margin"][:done],
    )  # fmt: skip
