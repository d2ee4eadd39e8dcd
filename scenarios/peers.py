"""PlaCo, Pink and mink on a scenario, for ``qpctrl compare --solvers …,placo,pink,mink``: the
scenario's robot as each peer reads it (PlaCo and Pink: ``Robot.to_urdf`` with a frame
``qpctrl_object`` at the object point; mink: MuJoCo's model of that URDF,
:func:`qpctrl.plants.mujoco.mujoco_model` without the held object, with a site ``qpctrl_object``),
its task in each peer's own terms, the closure as a hard relative frame task, the joint and velocity
limits the scenario turns on, the same dt, damping and steps; the run measured as ours is (a
:class:`~qpctrl.scenarios.runner.RunResult`, on our model).

Peer names: ``placo`` (its own solver: one row); ``pink``, ``mink`` (daqp, qpsolvers' default
settings: each library's recommended use), ``pink/<backend>``, ``mink/<backend>`` (another
qpsolvers backend) and ``…@ours`` (the backend at the settings our registry gives it,
:data:`qpctrl.control.solvers.REGISTRY`: proxqp at eps_abs 1e-10, osqp at 1e-9, …; daqp has no
settings of ours, so ``pink@ours`` is ``pink``); ``…+raw``: without the clamp below.

The fair harness (issue 33), the same for every library:

- **Post-processing**: by default each peer's q_{k+1} is clamped as qpctrl's controller clamps its
  own (``Controller.step``, qpctrl/control/controller.py): q̇ = (q_{k+1} − q_k)/dt to ±q̇_max
  (velocity limits on), then q_{k+1} to [q_min, q_max] (joint limits on; a q_k outside its range
  never steps further out), and the peer continues from the clamped q. The row says which ran (its
  ``warnings``: "post-processing: …", with the steps it changed and by how much); ``+raw`` (or
  ``run_peer(clamp=False)``) runs none.
- **Settings**: each peer at its own recommended settings and, for Pink and mink, at ours
  (``@ours``); the row's solver names the backend (``pink/daqp``, ``mink/proxqp@ours``).
- **Feed-forward**: ours gets the target and its velocity at the step's start (p(t_k), ṗ(t_k));
  the peers have no velocity feed-forward, so each gets the target of the step's end, p(t_{k+1})
  (:data:`FEED` "next"; "start" gives p(t_k), measured on point_to_point in docs/comparison.md).
- **Formulation**: the closure hard in all (PlaCo: "hard", QR elimination; Pink and mink: an
  equality constraint ``constraints=[RelativeFrameTask]``); the object task as the scenario has it
  (:data:`PRIORITY` "scenario"), for ours and the peers alike: "hard" PlaCo's task configured hard,
  Pink's and mink's an equality beside the closure; "soft" a cost at the scenario's
  ``task.weight`` (weight·‖e‖²: Pink's and mink's cost √weight). ``qpctrl compare --priority
  soft|hard`` (and a sweep's ``priority``) sets it for every solver. A hard task of ours is
  softened at a step where the limits forbid it (a second QP: its cost is that step's); a hard
  peer has no softening, so its run ends at that step, its status saying so. On every shipped
  scenario (hard) the peers run whole, to the final error ours reach (≤ 2e-11 m).
  ``run_peer(priority="soft")`` gives a peer a soft task whatever the scenario's.

The task in each peer's terms:

- ``point_to_point``: a world-frame position task on ``qpctrl_object`` (PlaCo: its position
  task; Pink: three rows e = p − p* of :class:`_PinkPlane`, since Pink's ``FrameTask`` with
  ``orientation_cost = 0`` weighs the body-frame error log(T_bt), whose Jacobian (Jlog6) couples
  the frame's rotation into the position rows: its redundant motion ends 1.1e-4 rad from PlaCo's
  and ours on point_to_point; mink: the same three rows, :class:`_MinkPlane`): all three PlaCo's
  to 1e-9 rad on point_to_point;
- ``object_pose``: a frame task (PlaCo: position weight w, orientation weight w L²; Pink, mink:
  ``position_cost = √w``, ``orientation_cost = √w L``: the same w (‖e_p‖² + L²‖e_r‖²) as ours);
- ``point_on_plane``: PlaCo: a position task masked to the plane's normal (``mask.set_axises("z",
  "custom")``, ``R_custom_world`` with its z the normal), its target a point of the plane; Pink and
  mink: a one-row task (:class:`_PinkPlane`, :class:`_MinkPlane`): e = uᵀp − d, J = uᵀ J_p (J_p
  the object point's world-aligned translation Jacobian), the plane set each step (a moving,
  tilting plane included): 000 eq. (35)-(37).

Damping: the scenario's ``controller.damping`` (PlaCo's regularization task, Pink's and mink's
``damping``). Joint limits: PlaCo's, Pink's ``ConfigurationLimit`` (gain 0.5), mink's
``ConfigurationLimit`` (gain 0.95), each library's default; velocity limits: each one's
``VelocityLimit`` at the model's limits.

Measured like a qpctrl run (:func:`~qpctrl.scenarios.runner.run`): row k holds q_{k+1} (our joint
order), the task error and the closure error at the step's start (q_k against the target of t_k),
the limit violation and margin of q_{k+1} and (q_{k+1} − q_k)/dt, and the peer's step time (its
kinematics, solve and integration, and the clamp; no separate solve time: NaN). A step that raises
ends the run, which keeps its rows with the status.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot
from qpctrl.tasks import Task
from qpctrl.tasks.target import Plane

from .spec import Scenario, ScenarioError

OBJECT = "qpctrl_object"  #: the object point's frame in the exported URDF (mink: its site)
PEERS = ("placo", "pink", "mink")  #: Pink, mink: "<peer>/<backend>" (default daqp), "…@ours"
PINK_DEFAULT = "daqp"  #: Pink's and mink's backend unless named (qpsolvers' own settings)
OURS = "@ours"  #: the backend at the settings of our registry (qpctrl.control.solvers.REGISTRY)
RAW = "+raw"  #: the peer's output as it comes: no clamp (module docstring)
#: the target a peer gets for the step from t_k: "next", p(t_{k+1}) (ours: p(t_k) and ṗ(t_k)); "start", p(t_k)
FEED = "next"
FEEDS = ("next", "start")
#: the peers' object task: "scenario" the scenario's own task.priority (ours runs it: one
#: formulation for all, module docstring); "soft" at the scenario's weight; "hard" an equality
#: (PlaCo: configured hard)
PRIORITY = "scenario"
PRIORITY_CHOICES = ("soft", "hard", "scenario")


@dataclass(frozen=True)
class PeerName:
    """A peer's name taken apart: its library, qpsolvers backend ("" for PlaCo), whether at our
    settings, whether clamped; :attr:`label` names them (the row's solver: ``pink/daqp@ours``)."""

    library: str
    backend: str = ""
    ours: bool = False
    clamp: bool = True

    @property
    def label(self) -> str:
        name = self.library if not self.backend else f"{self.library}/{self.backend}"
        return name + (OURS if self.ours else "") + ("" if self.clamp else RAW)

    def options(self) -> dict[str, Any]:
        """The keyword arguments of the backend's solve: ours (the registry's entry of that name:
        its tolerances) with ``@ours``, none otherwise (qpsolvers' defaults)."""
        if not self.ours:
            return {}
        from qpctrl.control.solvers import REGISTRY

        entry = REGISTRY.get(self.backend)
        return dict(entry.options) if entry is not None and entry.kind == "qpsolvers" else {}


_TITLE = {"placo": "PlaCo", "pink": "Pink", "mink": "mink"}  #: each peer as its authors write it


def is_peer(name: str) -> bool:
    """Whether ``name`` names a peer (its library before any ``/``, ``@`` or ``+``)."""
    head = name.split("/", 1)[0].split("@", 1)[0].split("+", 1)[0]
    return head in PEERS


def parse_peer(name: str, field: str = "--solvers") -> PeerName:
    """``name`` taken apart (:class:`PeerName`); ScenarioError naming ``field`` and the name as
    given unless it is ``placo[+raw]`` or ``pink|mink[/<installed qpsolvers backend>][@ours][+raw]``."""
    rest, clamp = (name[: -len(RAW)], False) if name.endswith(RAW) else (name, True)
    rest, ours = (rest[: -len(OURS)], True) if rest.endswith(OURS) else (rest, False)
    library, _, backend = rest.partition("/")
    expected = ("placo, pink, mink, pink/<backend>, mink/<backend>, each but placo with @ours, "
                "each with +raw")  # fmt: skip
    if library not in PEERS or (library == "placo" and (backend or ours)) or (
            "/" in rest and not backend) or "@" in backend or "+" in backend:  # fmt: skip
        why = (
            " (PlaCo has its own solver: one row, no backend, no @ours)"
            if library == "placo"
            else ""
        )
        raise ScenarioError(f"{field}: {name!r} is not a peer{why}; expected one of {expected}")
    if library != "placo":
        import qpsolvers

        backend = backend or PINK_DEFAULT
        if backend not in qpsolvers.available_solvers:
            raise ScenarioError(
                f"{field}: {name!r}: {_TITLE[library]}'s backend {backend!r} is not an installed qpsolvers "
                f"solver (installed: {', '.join(sorted(qpsolvers.available_solvers))})"
            )
    return PeerName(library, backend, ours, clamp)


def check_peer(name: str, field: str = "--solvers") -> str:
    """``name`` if it is a peer that can run (:func:`parse_peer`)."""
    parse_peer(name, field)
    return name


def _object_placement(robot: Robot) -> tuple[int, pin.SE3]:
    """The object point (:class:`~qpctrl.kinematics.ObjectFrame`'s placement at the grasp) on
    frame A's parent joint: (that joint, the placement in it)."""
    from qpctrl.kinematics import ObjectFrame

    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.q_grasp)
    parent = model.frames[robot.frame_id(robot.loop_frames[0])].parentJoint
    return parent, data.oMi[parent].actInv(ObjectFrame(robot).initial)


def export(robot: Robot, folder: Path) -> tuple[Path, Robot]:
    """Our robot with the frame ``qpctrl_object`` (on frame A's parent joint, at the object's
    placement at the grasp) written as URDF in ``folder``; returns the file and that robot."""
    import dataclasses

    model = pin.Model(robot.model)
    parent, placement = _object_placement(robot)
    a = robot.frame_id(robot.loop_frames[0])
    model.addFrame(pin.Frame(OBJECT, parent, a, placement, pin.FrameType.OP_FRAME))
    with_object = dataclasses.replace(robot, model=model)
    path = folder / f"{robot.name}_peer.urdf"
    with_object.to_urdf(path, continuous_as="revolute")  # the peers carry a joint by one number
    return path, with_object


class _Peer:
    """One peer's state: ``set_target`` gives it our task's goal, ``step()`` does its control step,
    ``q()`` reads q (our order), ``set_q`` puts it at q (our order: after a clamp)."""

    expressible: bool = True
    reason: str = ""

    def set_target(self, t: float) -> None:
        raise NotImplementedError

    def step(self) -> None:
        raise NotImplementedError

    def q(self) -> np.ndarray:
        raise NotImplementedError

    def set_q(self, q: np.ndarray) -> None:
        raise NotImplementedError


def _order(ours: list[str], theirs: list[str]) -> np.ndarray:
    missing = sorted(set(ours) - set(theirs))
    if missing:
        raise ScenarioError(f"model: joints {missing} missing from the exported URDF ({theirs})")
    return np.array([theirs.index(n) for n in ours])


class _Placo(_Peer):
    def __init__(self, scenario: Scenario, robot: Robot, urdf: Path, task: Task,
                 target: Callable[[float], Any], hard: bool = False) -> None:  # fmt: skip
        import placo

        self.priority = "hard" if hard else "soft"  #: the object task's (the closure: hard)

        c = scenario.controller
        self.names = robot.joint_names
        self.robot = placo.RobotWrapper(str(urdf), placo.Flags.ignore_collisions)
        #: our joints' places in PlaCo's q (its floating base first)
        self.index = np.array([self.robot.get_joint_offset(n) for n in self.names])
        self.robot.state.q[self.index] = robot.q_grasp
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
        return np.asarray(self.robot.state.q[self.index], dtype=float)

    def set_q(self, q: np.ndarray) -> None:
        state_q = self.robot.state.q  # (a copy: written back whole)
        state_q[self.index] = q
        self.robot.state.q = state_q
        self.robot.update_kinematics()


class _Rows:
    """The rows A p = b of a peer's point task (Pink's and mink's :func:`_pink_plane_class`,
    :func:`_mink_plane_class`): one row for a plane, three for a point; A and b set each step."""

    A: np.ndarray = np.array([[0.0, 0.0, 1.0]])
    b: np.ndarray = np.zeros(1)

    def set_plane(self, plane: Plane) -> None:
        """The plane uᵀp = d: A = uᵀ, b = d (000 eq. (35)-(37))."""
        self.A = np.asarray(plane.normal, dtype=float).reshape(1, 3)
        self.b = np.array([float(plane.offset)])

    def set_point(self, point: np.ndarray) -> None:
        """The point p = p*: A = I, b = p*."""
        self.A = np.eye(3)
        self.b = np.asarray(point, dtype=float)


def _pink_plane_class() -> type:
    """:class:`_PinkPlane`, defined on first use (pink is imported only when a run needs it)."""
    global _PinkPlane
    if _PinkPlane is None:
        from pink.tasks import Task as PinkTask

        class PinkPlane(_Rows, PinkTask):
            """Rows A p = b on a frame's origin p as a Pink task: error e = A p − b, Jacobian A J_p
            with J_p the frame's world-aligned translation Jacobian (pinocchio's
            LOCAL_WORLD_ALIGNED rows 0-2), so that Pink's J Δq = −α e moves the point onto them.
            :meth:`set_plane`: the plane uᵀp = d, one row (000 eq. (35)-(37)), set each step for a
            moving or tilting plane; :meth:`set_point`: the point p = p*, three rows (our
            point_to_point task: a world-frame position error, where Pink's FrameTask weighs the
            body-frame error log(T_bt) and couples the frame's rotation into its position rows)."""

            def __init__(self, frame: str, cost: float, gain: float = 1.0) -> None:
                super().__init__(cost=cost, gain=gain)
                self.frame = frame

            def compute_error(self, configuration: Any) -> np.ndarray:
                fid = configuration.model.getFrameId(self.frame)
                return self.A @ configuration.data.oMf[fid].translation - self.b

            def compute_jacobian(self, configuration: Any) -> np.ndarray:
                fid = configuration.model.getFrameId(self.frame)
                J = pin.getFrameJacobian(configuration.model, configuration.data, fid,
                                         pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)  # fmt: skip
                return self.A @ J[:3]

            def __repr__(self) -> str:
                return f"PinkPlane(frame={self.frame!r}, A={self.A.tolist()}, b={self.b.tolist()})"

        _PinkPlane = PinkPlane
    return _PinkPlane


_PinkPlane: Any = None


class _IkPeer(_Peer):
    """What Pink and mink share: a configuration stepped by their ``solve_ik`` (``self.lib``:
    the module) on qpsolvers' backend ``self.backend``, the object task's target set each step
    (:meth:`pose` turns a pose goal into the library's own type), our joints at ``self.index``
    of the library's q."""

    lib: Any
    configuration: Any
    task: Any
    target: Callable[[float], Any]
    dt: float
    index: np.ndarray
    _q: np.ndarray
    _tasks: list[Any]
    _constraints: list[Any]
    closure: Any
    backend: str
    damping: float
    limits: list[Any]
    options: dict[str, Any]
    plane: bool
    pose_task: bool

    def _start(self, nq: int, robot: Robot) -> np.ndarray:
        """The library's q (``nq``) at the grasp, ours at :attr:`index`."""
        q = np.zeros(nq)
        q[self.index] = robot.q_grasp
        self._q = q
        return q

    def _kind(self, scenario: Scenario, task: Task) -> float:
        """The object task's kind (:attr:`plane`, :attr:`pose_task`) and its cost √weight (the
        libraries' cost weighs e, ours ‖e‖²)."""
        self.plane = scenario.task.type == "point_on_plane"
        self.pose_task = task.target_kind == "pose"
        return math.sqrt(scenario.task.weight)

    def _finish(self, scenario: Scenario, target: Callable[[float], Any], name: PeerName,
                hard: bool) -> None:  # fmt: skip
        """The step's settings: dt, damping, the target, the backend and its options; ``hard``
        the object task an equality beside the closure (no cost task), else a cost."""
        c = scenario.controller
        self.dt, self.damping, self.target = c.dt, c.damping, target
        self.backend, self.options = name.backend, name.options()
        self._tasks = [] if hard else [self.task]
        self._constraints = [self.closure, self.task] if hard else [self.closure]

    def pose(self, goal: pin.SE3) -> Any:
        return goal

    def set_target(self, t: float) -> None:
        goal = self.target(t)
        if self.plane:
            self.task.set_plane(goal)
        elif self.pose_task:
            self.task.set_target(self.pose(goal))
        else:
            self.task.set_point(goal)

    def step(self) -> None:
        v = self.lib.solve_ik(self.configuration, self._tasks, self.dt, solver=self.backend,
                              damping=self.damping, limits=self.limits,
                              constraints=self._constraints, **self.options)  # fmt: skip
        self.configuration.integrate_inplace(v, self.dt)

    def q(self) -> np.ndarray:
        return np.asarray(self.configuration.q[self.index], dtype=float)

    def set_q(self, q: np.ndarray) -> None:
        self._q[:] = self.configuration.q
        self._q[self.index] = q
        self.configuration.update(self._q)


class _Pink(_IkPeer):
    def __init__(self, scenario: Scenario, robot: Robot, model: pin.Model, task: Task,
                 target: Callable[[float], Any], name: PeerName, hard: bool = False) -> None:  # fmt: skip
        c = scenario.controller
        kind = scenario.task.type
        orientation_cost = _translation(_PINK, kind, "Pink")(task)
        import pink
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask, RelativeFrameTask

        self.pink = self.lib = pink
        self.index = _order(robot.joint_names, [str(n) for n in model.names][1:])
        self.configuration = pink.Configuration(
            model, model.createData(), self._start(model.nq, robot)
        )
        w = self._kind(scenario, task)
        self.task: Any
        if not self.pose_task:  # a plane or a point: rows on the point (_PinkPlane)
            self.task = _pink_plane_class()(OBJECT, cost=w, gain=scenario.task.gain)
        else:
            self.task = FrameTask(OBJECT, position_cost=w, orientation_cost=w * orientation_cost)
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
        self._finish(scenario, target, name, hard)


def _mink_model(robot: Robot, placement: pin.SE3) -> Any:
    """The MuJoCo model mink steps: :func:`qpctrl.plants.mujoco.mujoco_model` of ``robot`` (its
    URDF through MuJoCo's compiler, sites at the loop frames) without the held object and its welds
    (mink needs the arms alone: the closure is its task), and a site ``qpctrl_object`` at
    ``placement`` on loop frame A's parent body (the object point of :func:`export`)."""
    from qpctrl.plants.mujoco import OBJECT_BODY, SITE_PREFIX, mujoco_model

    spec = mujoco_model(robot, actuators="none")
    for equality in list(spec.equalities):
        spec.delete(equality)
    spec.delete(spec.body(OBJECT_BODY))
    body = spec.site(SITE_PREFIX + robot.loop_frames[0]).parent
    w, x, y, z = pin.Quaternion(placement.rotation).coeffs()[[3, 0, 1, 2]]
    body.add_site(name=OBJECT, pos=np.array(placement.translation), quat=[w, x, y, z])
    return spec.compile()


def _mink_plane_class() -> type:
    """:class:`_MinkPlane`, defined on first use (mink is imported only when a run needs it)."""
    global _MinkPlane
    if _MinkPlane is None:
        import mujoco
        from mink import Task as MinkTask

        class MinkPlane(_Rows, MinkTask):
            """Rows A p = b on a site's origin p as a mink task: error e = A p − b, Jacobian A J_p
            with J_p MuJoCo's world-aligned translation Jacobian of the site (``mj_jacSite``).
            :meth:`set_plane`: the plane uᵀp = d, one row (000 eq. (35)-(37)); :meth:`set_point`:
            the point p = p*, three rows (a world-frame position task, as ours and PlaCo's)."""

            def __init__(self, site: str, cost: float, gain: float = 1.0) -> None:
                super().__init__(cost=np.array([cost]), gain=gain)  # (broadcast over the rows)
                self.site = site
                self._jacp: np.ndarray | None = None

            def compute_error(self, configuration: Any) -> np.ndarray:
                sid = configuration.model.site(self.site).id
                return self.A @ configuration.data.site_xpos[sid] - self.b

            def compute_jacobian(self, configuration: Any) -> np.ndarray:
                model, data = configuration.model, configuration.data
                if self._jacp is None:
                    self._jacp = np.zeros((3, model.nv))
                mujoco.mj_jacSite(model, data, self._jacp, None, model.site(self.site).id)
                return self.A @ self._jacp

        _MinkPlane = MinkPlane
    return _MinkPlane


_MinkPlane: Any = None


class _Mink(_IkPeer):
    def __init__(self, scenario: Scenario, robot: Robot, model: Any, task: Task,
                 target: Callable[[float], Any], name: PeerName, hard: bool = False) -> None:  # fmt: skip
        import mink

        c = scenario.controller
        kind = scenario.task.type
        orientation_cost = _translation(_MINK, kind, "mink")(task)
        self.mink = self.lib = mink
        theirs = [model.joint(i).name for i in range(model.njnt)]
        self.index = np.array(model.jnt_qposadr)[_order(robot.joint_names, theirs)]
        self.configuration = mink.Configuration(model, self._start(model.nq, robot))
        w = self._kind(scenario, task)
        self.task: Any
        if not self.pose_task:  # a plane or a point: rows on the point (_MinkPlane)
            self.task = _mink_plane_class()(OBJECT, cost=w, gain=scenario.task.gain)
        else:
            self.task = mink.FrameTask(OBJECT, "site", position_cost=w,
                                       orientation_cost=w * orientation_cost, gain=scenario.task.gain)  # fmt: skip
            self.task.set_target_from_configuration(self.configuration)
        a, b = (SITE + f for f in robot.loop_frames)
        self.closure = mink.RelativeFrameTask(a, "site", b, "site", position_cost=1.0,
                                              orientation_cost=1.0)  # fmt: skip
        self.closure.set_target_from_configuration(self.configuration)
        self.limits: list[Any] = []
        if c.joint_limits:
            self.limits.append(mink.ConfigurationLimit(model))
        if c.velocity_limits:
            speeds = dict(zip(robot.joint_names, map(float, robot.velocity_limit), strict=True))
            self.limits.append(mink.VelocityLimit(model, speeds))
        self._finish(scenario, target, name, hard)

    def pose(self, goal: pin.SE3) -> Any:
        return self.mink.SE3.from_rotation_and_translation(
            self.mink.SO3.from_matrix(goal.rotation), np.asarray(goal.translation)
        )


SITE = "qpctrl_"  #: the prefix of mink's loop-frame sites (qpctrl.plants.mujoco.SITE_PREFIX)


# -- our object task in each peer's terms, by its kind (qpctrl.terms) -----------------------------
def _placo_point(
    peer: _Placo, start: np.ndarray, task: Task, weight: float
) -> Callable[[Any], None]:
    """point_to_point: a position task on the object frame, its target the point."""
    position = peer.solver.add_position_task(OBJECT, start[:3, 3].copy())
    position.configure("task", peer.priority, weight)

    def set_target(goal: np.ndarray) -> None:
        position.target_world = goal

    return set_target


def _placo_pose(
    peer: _Placo, start: np.ndarray, task: Task, weight: float
) -> Callable[[Any], None]:
    """object_pose: a frame task, the orientation weighed L² times the position (as ours)."""
    frame = peer.solver.add_frame_task(OBJECT, start.copy())
    L = _length(task)
    frame.configure("task", peer.priority, weight, weight * L * L)

    def set_target(goal: pin.SE3) -> None:
        frame.T_world_frame = goal.homogeneous

    return set_target


def _placo_plane(
    peer: _Placo, start: np.ndarray, task: Task, weight: float
) -> Callable[[Any], None]:
    """point_on_plane: a position task masked to the plane's normal (its custom axes' z), its
    target the plane's point nearest the object's, both set each step."""
    plane = peer.solver.add_position_task(OBJECT, start[:3, 3].copy())
    plane.configure("task", peer.priority, weight)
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
#: Pink's and mink's task for our object task, by its kind: the orientation cost of its FrameTask
#: relative to the position cost (0 for a point, L for a pose: the same ‖e_p‖² + L²‖e_r‖² as
#: ours); a plane is the one-row plane task (_PinkPlane, _MinkPlane), no FrameTask (None)
_PINK: dict[str, Callable[[Task], float | None]] = {
    "point_to_point": lambda task: 0.0,
    "object_pose": _length,
    "point_on_plane": lambda task: None,
}
_MINK = _PINK
#: the kinds Pink cannot express, and why (the run gives no row and says so): none since the plane
#: task (issue 33)
_PINK_CANNOT: dict[str, str] = {}


def _translation(table: dict[str, Any], kind: str, peer: str, field: str = "task.type") -> Any:
    """The table's translation of an object task of ``kind``; ScenarioError naming ``field``, the
    kind and the kinds the peer translates otherwise."""
    if kind not in table:
        raise ScenarioError(
            f"{field}: {peer} has no translation of a {kind!r} task (it translates "
            f"{', '.join(table)})"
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
    name = parse_peer(peer, field)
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
    if name.library == "placo":
        _translation(_PLACO, scenario.task.type, "PlaCo", field)
    else:
        table = _PINK if name.library == "pink" else _MINK
        _translation(table, scenario.task.type, _TITLE[name.library], field)


class Clamp:
    """qpctrl's post-processing of a step (``Controller.step``, qpctrl/control/controller.py),
    for a peer's q_{k+1}: q̇ = (q_{k+1} − q_k)/dt clipped to ±q̇_max (``velocity_limits``), then
    q_{k+1} = q_k + q̇ dt clipped to [q_min, q_max] (``joint_limits``; a q_k outside its range: to
    [min(q_min, q_k), max(q_max, q_k)], never further out). Counts the steps it changed and the
    largest change (rad); ``enabled = False``: returns q_{k+1} as it is."""

    def __init__(self, robot: Robot, dt: float, joint_limits: bool, velocity_limits: bool,
                 enabled: bool = True) -> None:  # fmt: skip
        n = robot.nq
        self.enabled, self.dt = enabled, dt
        self.joint_limits = joint_limits
        self.vmax = robot.velocity_limit.astype(float) if velocity_limits else np.full(n, np.inf)
        self.lower, self.upper = robot.lower.astype(float), robot.upper.astype(float)
        self._qd, self._out = np.zeros(n), np.zeros(n)
        self._lo, self._hi = np.zeros(n), np.zeros(n)
        self.changed, self.largest = 0, 0.0

    def __call__(self, q: np.ndarray, q_next: np.ndarray) -> np.ndarray:
        """The clamped q_{k+1} (a buffer of this object's: copy it to keep it)."""
        if not self.enabled:
            return q_next
        qd, out = self._qd, self._out
        np.subtract(q_next, q, out=qd)
        qd /= self.dt
        np.clip(qd, -self.vmax, self.vmax, out=qd)
        np.multiply(qd, self.dt, out=out)
        out += q
        if self.joint_limits:
            np.minimum(self.lower, q, out=self._lo)
            np.maximum(self.upper, q, out=self._hi)
            np.clip(out, self._lo, self._hi, out=out)
        np.subtract(out, q_next, out=qd)
        np.abs(qd, out=qd)
        change = float(qd.max())
        if change > 0.0:
            self.changed += 1
            self.largest = max(self.largest, change)
        return out

    def describe(self, steps: int) -> str:
        """What ran, for the row (its warnings)."""
        if not self.enabled:
            return "post-processing: none (+raw: the peer's q as it comes, no clamp)"
        bounds = " and ".join(
            b for b, on in (("q̇ to ±q̇_max", bool(np.isfinite(self.vmax).all())),
                            ("q to [q_min, q_max]", self.joint_limits)) if on)  # fmt: skip
        if not bounds:
            return (
                "post-processing: the clamp of qpctrl's controller (no limits on: nothing to clamp)"
            )
        return (f"post-processing: the clamp of qpctrl's controller, {bounds}: {self.changed} of "
                f"{steps} steps changed, by at most {self.largest:.2e} rad")  # fmt: skip


class _Models:
    """The peers' models of a robot, made once per process for each Robot object (a sweep's
    cached robot, scenarios.sweep ``cached_robot``, serves all its runs): the URDF PlaCo reads (in
    a folder of this process), Pink's pinocchio model of it, mink's compiled MuJoCo model. Each run
    makes its own state on them (PlaCo's RobotWrapper, Pink's data, mink's MjData), so a run on a
    kept model is the run on a new one, to the bit. A robot no longer held (its weak reference
    dead) is dropped with its models and its URDF's folder."""

    def __init__(self) -> None:
        #: (id(robot), kind) → (the robot's weak reference, the model, its folder or None)
        self._kept: dict[tuple[int, str], tuple[weakref.ref[Robot], Any, Path | None]] = {}
        self._folder: tempfile.TemporaryDirectory[str] | None = None
        self._made = 0  #: URDF folders made (each robot's its own)
        self._lock = threading.RLock()

    def get(self, robot: Robot, library: str) -> Any:
        """``library``'s model of ``robot``: "placo" the URDF file, "pink" its pinocchio model,
        "mink" the MjModel."""
        kind = "urdf" if library == "placo" else library
        key = (id(robot), kind)
        with self._lock:
            found = self._kept.get(key)
            if found is not None and found[0]() is robot:
                return found[1]
            for k in [k for k, (ref, _, _) in self._kept.items() if ref() is None]:
                folder = self._kept.pop(k)[2]
                if folder is not None:
                    shutil.rmtree(folder, ignore_errors=True)
            folder = None
            if kind == "mink":
                made: Any = _mink_model(robot, _object_placement(robot)[1])
            elif kind == "pink":
                made = pin.buildModelFromUrdf(str(self.get(robot, "placo")))
            else:
                if self._folder is None:
                    self._folder = tempfile.TemporaryDirectory(prefix="qpctrl-peers-")
                self._made += 1
                folder = Path(self._folder.name) / str(self._made)
                folder.mkdir()
                made = export(robot, folder)[0]
            self._kept[key] = (weakref.ref(robot), made, folder)
            return made


#: the per-process store of :class:`_Models` (every peer run's models)
MODELS = _Models()


def run_peer(scenario: Scenario, peer: str, stop: threading.Event | None = None,
             clamp: bool = True, feed: str = FEED, priority: str = PRIORITY,
             built: tuple[Robot, np.ndarray] | None = None) -> Any:  # fmt: skip
    """The scenario run by ``peer`` ("placo", "pink", "mink", "pink/<backend>", "…@ours",
    "…+raw"): a RunResult measured on our model (module docstring), its solver the peer's label
    (``pink/daqp``), its warnings the post-processing that ran (:class:`Clamp`; ``clamp=False`` as
    ``+raw``); ``feed`` the target it gets (:data:`FEEDS`), ``priority`` its object task's
    (:data:`PRIORITY_CHOICES`). ``built``: the scenario's ``build_robot`` already made (a sweep's
    per-process cache); the peer's models of the robot are kept while it is (:data:`MODELS`)."""
    from .runner import RunResult, build_robot, build_task

    check_scenario(scenario, peer)
    if feed not in FEEDS:
        raise ScenarioError(f"feed: expected one of {', '.join(FEEDS)}, got {feed!r}")
    if priority not in PRIORITY_CHOICES:
        raise ScenarioError(
            f"priority: expected one of {', '.join(PRIORITY_CHOICES)}, got {priority!r}"
        )
    hard = (scenario.task.priority if priority == "scenario" else priority) == "hard"
    name = parse_peer(peer)
    if not clamp:
        name = PeerName(name.library, name.backend, name.ours, False)
    robot, q0 = build_robot(scenario) if built is None else (built[0], built[1].copy())
    task, set_target, _ = build_task(scenario, robot)
    chain = ClosedChain(robot)
    c = scenario.controller
    steps, dt = scenario.steps, c.dt
    lead = dt if feed == "next" else 0.0

    def target(t: float) -> Any:  # the goal of our task at t, for the peer's own task
        set_target(t)
        return task.goal()

    status = "ok"
    runner: _Peer | None = None
    if scenario.plant.mujoco:  # (a peer steps its own model: it has no place for a plant)
        status = ("not expressible: the peers step their own model; the MuJoCo plant "
                  "([plant] engine) drives qpctrl's controllers")  # fmt: skip
        steps = 0
    else:  # (the models kept for this robot: a sweep's cached robot serves all its runs)
        model = MODELS.get(robot, name.library)
        if name.library == "mink":
            runner = _Mink(scenario, robot, model, task, target, name, hard)
        elif name.library == "placo":
            runner = _Placo(scenario, robot, model, task, target, hard)
        else:
            runner = _Pink(scenario, robot, model, task, target, name, hard)
    post = Clamp(robot, dt, c.joint_limits, c.velocity_limits, name.clamp)
    n = robot.nq
    rec = {k: np.zeros(steps) for k in ("t", "task_error", "closure_position", "closure_rotation",
                                          "solve_time", "step_time", "violation", "limit_margin")}  # fmt: skip
    qs, qds = np.zeros((steps, n)), np.zeros((steps, n))
    done, q = 0, q0.copy()
    J, v, e = np.zeros((task.dim, n)), np.zeros(task.dim), np.zeros(6)
    clock = time.perf_counter
    for k in range(steps):
        assert runner is not None
        if stop is not None and stop.is_set():
            status = f"interrupted at step {done}"
            break
        try:
            set_target(k * dt)  # measured at the step's start, against the target of t_k
            chain.update(q)
            task.fill(chain, dt, J, v)
            error = task.error_norm()
            chain.closure_error_fast(e)
            runner.set_target(k * dt + lead)
            t0 = clock()
            runner.step()
            q_peer = runner.q()
            q_next = post(q, q_peer)
            if q_next is not q_peer and not np.array_equal(q_next, q_peer):
                runner.set_q(q_next)
            t1 = clock()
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
        rec["task_error"][k] = error
        rec["closure_position"][k] = math.sqrt(float(e[:3] @ e[:3]))
        rec["closure_rotation"][k] = math.sqrt(float(e[3:] @ e[3:]))
        rec["solve_time"][k] = math.nan
        rec["step_time"][k] = t1 - t0
        rec["violation"][k] = max(0.0, -margin, speed)
        rec["limit_margin"][k] = margin
        qs[k], qds[k] = q_next, qd
        q = qs[k]
        done = k + 1
    warnings = [post.describe(done)] if runner is not None else []
    return RunResult(
        scenario=scenario, solver=name.label, label=name.label, joint_names=robot.joint_names,
        lower=robot.lower, upper=robot.upper, q=qs[:done], qdot=qds[:done],
        iterations=np.zeros(done, dtype=np.int64), step_status=["ok"] * done, status=status,
        q0=q0, t=rec["t"][:done], task_error=rec["task_error"][:done],
        closure_position=rec["closure_position"][:done], closure_rotation=rec["closure_rotation"][:done],
        solve_time=rec["solve_time"][:done], step_time=rec["step_time"][:done],
        violation=rec["violation"][:done], limit_margin=rec["limit_margin"][:done],
        warnings=warnings,
    )  # fmt: skip
