"""The browser UI on the MuJoCo plant (issue 32: ``[plant] engine = "mujoco"``, or the panel's
Plant list): the session steps a MuJoCo simulation of the same robot and object instead of its
own model, as ``qpctrl run`` does (:mod:`qpctrl.scenarios.plant`), and draws what MuJoCo has.

* **Kinematic mode** (Dynamics off): each panel step is one control period,
  :func:`qpctrl.scenarios.plant.kinematic_period`: the QP steps from the q the plant measures and
  the position servos (``[plant] actuators``) run ``substeps`` MuJoCo steps towards the step's
  set-point (:func:`step`).
* **Dynamic mode** (the torque QP, or 000 Fig. 10's computed torque): each law step's torques
  drive the plant's motors for ``substeps`` MuJoCo steps (:func:`torque_period`, called by
  :func:`qpctrl.ui.dynamic_mode.step` in place of its own RK4 integrator), the divergence guard
  checking each state as on the ideal plant.

The state shown is the plant's: the robot at MuJoCo's q (:meth:`MujocoPlant.read`), the object at
MuJoCo's object body (:func:`drawn_object`, :meth:`MujocoPlant.object_pose`), and the internal force
squeezing the object (:meth:`MujocoPlant.squeeze`: 002's internal-force view of the welds' forces)
as an arrow at the object's centre, :data:`ARROW_M_PER_N` long per newton (:func:`arrow`), with its
value in the readouts (:func:`rows`). A contact grasp's pads report their normal forces
(:func:`qpctrl.plants.contact.contact_report`, read when that module is there).

Its state is the world's :class:`MujocoWorld` (``World.mujoco``; None on the ideal plant): a new
world (a reset, a load, a change of plant, of dynamics or of mode) builds a new plant and resets it
at the start configuration, so that a reset restarts the plant.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from qpctrl.control import StepResult
from qpctrl.plants import options as plant_options
from qpctrl.scenarios import plant as plant_run
from qpctrl.scenarios import spec as scenario_spec

if TYPE_CHECKING:
    from qpctrl.models import Robot

    from .session import Session
    from .world import Plant, World

__all__ = [
    "ARROW_M_PER_N",
    "PLANTS",
    "MujocoWorld",
    "arrow",
    "build",
    "drawn_object",
    "rows",
    "squeeze_text",
    "step",
    "torque_period",
]

#: the panel's Plant list: the controller's own model ("ideal") or MuJoCo (``[plant] engine``)
PLANTS = plant_options.ENGINES
#: m per N: the internal-force arrow's length (the legend beside it says so)
ARROW_M_PER_N = 0.02
#: the module with a contact grasp's report (read when it is there)
CONTACT = "qpctrl.plants.contact"
#: MuJoCo's warnings of a state it reset (mjtWarning's names), with what each found
BAD_STATE = (("mjWARN_BADQPOS", "position"), ("mjWARN_BADQVEL", "velocity"),
             ("mjWARN_BADQACC", "acceleration"))  # fmt: skip


@dataclass
class MujocoWorld:
    """A world's MuJoCo plant: the :class:`~qpctrl.plants.mujoco.MujocoPlant`, the MuJoCo steps per
    control period (``substeps``) and the period (``dt``, s); kinematic mode's position servos'
    set-point ``q_set`` and how it advances (``integrated``: ``[plant] command``); ``motors``:
    dynamic mode (the law's torques on motors)."""

    plant: Any
    substeps: int
    dt: float
    q_set: np.ndarray
    integrated: bool
    motors: bool
    scenario: scenario_spec.Scenario  #: the scenario the plant was built from

    @property
    def timestep(self) -> float:
        """s: MuJoCo's step."""
        return self.dt / self.substeps


def build(
    sc: scenario_spec.Scenario, robot: Robot, q0: np.ndarray, dynamic: Plant | None
) -> MujocoWorld:
    """The scenario's MuJoCo plant (:func:`qpctrl.scenarios.plant.build_plant`), reset at ``q0``
    at rest: position or velocity servos for the kinematic QP (``dynamic`` None), at the
    controller's period; motors on the law's actuated joints for ``dynamic``'s law, at its
    simulation step (the scenario's ``[plant] substeps`` kept for a dynamic scenario, else the
    default: MuJoCo steps of at most 0.5 ms). ScenarioError naming the field otherwise."""
    mass = plant_run.object_mass_of(sc)  # (a dynamic scenario run kinematically keeps its object)
    if dynamic is None:
        built = replace(sc, type="kinematic", plant=replace(sc.plant, object_mass=mass))
        plant = plant_run.build_plant(built, robot)
    else:
        given = sc.plant.substeps if sc.type == "dynamic" and sc.controller.dt == dynamic.dt else 0
        built = replace(sc, type="dynamic", controller=replace(sc.controller, dt=dynamic.dt),
                        plant=replace(sc.plant, substeps=given, object_mass=mass))  # fmt: skip
        plant = plant_run.build_plant(built, robot, np.asarray(dynamic.law.actuated))
    plant.reset(q0, np.zeros(robot.nq))
    return MujocoWorld(
        plant=plant, substeps=plant_run.substeps_of(built), dt=built.controller.dt,
        q_set=np.array(q0, dtype=float), integrated=sc.plant.command == "integrated",
        motors=dynamic is not None, scenario=built,
    )  # fmt: skip


def _stop(session: Session, why: str) -> None:
    """The plant's simulation stopped (lock held): no step until a reset, a lasting message."""
    session.diverged = f"stopped ({why})"
    session.messages.hold(
        "condition.diverged",
        "error",
        f"MuJoCo stopped at t = {session.t:.3f} s: {why}. The state shown is the last finite "
        "one; Reset (R) restarts the plant from the start configuration",
    )


def step(session: Session, world: World, mj: MujocoWorld) -> StepResult | None:
    """Kinematic mode's panel step on the plant (lock held): the target moved, one control period
    (:func:`qpctrl.scenarios.plant.kinematic_period`), the session's time counted as the runner
    counts it. The step's ``q`` and ``qdot`` are the plant's after the period (what the robot did:
    drawn and recorded). A refused step (a conflict, a solver failure) keeps the state and says
    why; a state that is not finite stops the plant (None, until a reset)."""
    if session.refuse_if_diverged():
        return None
    dt = world.controller.dt
    session._follow(dt)
    try:
        res = plant_run.kinematic_period(mj.plant, world.controller, mj.q_set, mj.substeps,
                                         mj.integrated)  # fmt: skip
    except Exception as exc:  # a conflict or a solver failure: the plant holds its set-point
        session.messages.post("event.step", "error", f"step refused: {exc}")
        return None
    why = unstable(mj)
    if why:
        _stop(session, why)
        return None
    q, qd = mj.plant.read()
    res.q, res.qdot = q.copy(), qd.copy()
    session.steps += 1
    session.t = session.steps * dt  # (as the runner counts: k·dt, not a running sum)
    return res


def unstable(mj: MujocoWorld) -> str:
    """Why the plant's state cannot be shown ("" when it can): not finite, or reset by MuJoCo
    itself since the plant's reset (MuJoCo resets its data to the model's qpos0 when it finds a
    position, a velocity or an acceleration not finite or beyond 1e10, and counts a warning: the
    robot would jump to the URDF's zero posture, silently)."""
    import mujoco

    d = mj.plant.data
    for name, what in BAD_STATE:
        count = d.warning[int(getattr(mujoco.mjtWarning, name))].number
        if count:
            return f"MuJoCo found its {what} not finite or too large ({name}) and reset its state"
    q, qd = mj.plant.read()
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
        return "the MuJoCo plant's state is not finite"
    return ""


def torque_period(mj: MujocoWorld, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dynamic mode's simulation step on the plant: the actuated joints' torques ``tau`` (N·m,
    MuJoCo clamping each to its effort limit) over ``substeps`` MuJoCo steps; the plant's (q, q̇)
    after it (copies)."""
    mj.plant.torque(tau, mj.substeps)
    why = unstable(mj)
    if why:
        raise FloatingPointError(why)
    q, qd = mj.plant.read()
    return q.copy(), qd.copy()


def drawn_object(world: World) -> tuple[np.ndarray, np.ndarray]:
    """Where the scene draws the object (position m, rotation matrix; world axes): MuJoCo's
    object body on the MuJoCo plant, else the object frame at the state's q."""
    if world.mujoco is not None:
        position, rotation = world.mujoco.plant.object_pose()
        return position, rotation
    return np.array(world.obj.position), np.array(world.obj.rotation)


def _contact(plant: Any) -> dict[str, Any] | None:
    """A contact grasp's pads (:func:`qpctrl.plants.contact.contact_report`), or None where that
    module is not there."""
    if importlib.util.find_spec(CONTACT) is None:
        return None
    report = getattr(importlib.import_module(CONTACT), "contact_report", None)
    return None if report is None else dict(report(plant.model, plant.data))


def internal_force(mj: MujocoWorld) -> tuple[float, np.ndarray] | None:
    """The internal force squeezing the object (N along the grasp axis, the force N in world
    axes): the welds' (:meth:`MujocoPlant.squeeze`); a contact grasp's, 002's internal force of
    its pads' forces on the object, (f_a − f_b)/2, and its component along the axis from pad a
    to pad b's, positive pressing; None where it cannot be read."""
    plant = mj.plant
    if plant.grasp != "contact":
        value, vector = plant.squeeze()
        return float(value), np.asarray(vector, dtype=float)
    pads = _contact(plant)
    if pads is None:
        return None
    f = 0.5 * (np.asarray(pads["a"].force) - np.asarray(pads["b"].force))
    u = np.asarray(pads["b"].centre) - np.asarray(pads["a"].centre)
    n = float(np.linalg.norm(u))
    return (float(f @ u) / n if n > 1e-12 else 0.0), f


def arrow(world: World) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The internal-force arrow the scene draws: (from the object's centre, MuJoCo's; to the centre
    + :data:`ARROW_M_PER_N` × the internal force; the squeeze N), or None (the ideal plant, or a
    force that cannot be read)."""
    mj = world.mujoco
    if mj is None:
        return None
    force = internal_force(mj)
    if force is None:
        return None
    centre, _ = mj.plant.object_pose()
    return centre, centre + ARROW_M_PER_N * force[1], force[0]


def squeeze_text(value: float) -> str:
    """The squeeze as the readouts show it (N, 3 significant figures)."""
    return f"{value:.3g} N"


def _mm(value: float) -> str:
    return f"{value * 1e3:.3g} mm" if math.isfinite(value) else "–"


def rows(session: Session) -> tuple[tuple[str, str], ...]:
    """The readouts' plant rows (lock held), the same rows on either plant: the engine, the rate
    and MuJoCo's steps, the object's distance from its target and the hands' gap as MuJoCo has
    them, and the squeeze."""
    world = session.world
    mj = world.mujoco
    if mj is None:
        what = "ideal: the controller's own model" + (
            " (RK4 on 000 §4's dynamics)" if world.plant is not None else " (q integrated)"
        )
        return (("plant", what), ("plant rate, substeps", "–"), ("object to target (plant)", "–"),
                ("hands' gap (plant)", "–"), ("squeeze (plant)", "–"))  # fmt: skip
    plant = mj.plant
    drive = "motors (the law's torques)" if mj.motors else f"{plant.kind} servos"
    grasp = f"weld ({plant.welds})" if plant.grasp != "contact" else "contact (pads, friction)"
    engine = f"MuJoCo: {drive}, {grasp}, object {plant_run.object_mass_of(mj.scenario):g} kg"
    rate = f"{1.0 / mj.dt:.4g} Hz, {mj.substeps} steps of {mj.timestep * 1e3:.3g} ms"
    position, _ = plant.object_pose()
    goal = session.task_goal if session.following == "target" else None
    task = world.task
    distance = task.distance_to(task.goal() if goal is None else goal, position)
    gap, angle = plant.hands_gap()
    hands = f"{gap * 1e6:.3g} µm · {math.degrees(angle):.2g}°"
    force = internal_force(mj)
    if force is None:
        squeeze = f"contact: see {CONTACT}.contact_report"
    else:
        squeeze = (f"{squeeze_text(force[0])} (internal force {float(np.linalg.norm(force[1])):.3g}"
                   f" N; arrow {ARROW_M_PER_N * 1e2:g} cm per N)")  # fmt: skip
    return (("plant", engine), ("plant rate, substeps", rate),
            ("object to target (plant)", _mm(float(distance))), ("hands' gap (plant)", hands),
            ("squeeze (plant)", squeeze))  # fmt: skip


def check_plant(value: object) -> str:
    """The Plant list's value: "ideal" or "mujoco" (:data:`PLANTS`), else ValueError naming the
    field, the value as given and what was expected."""
    return str(PLANTS.check(value, "plant"))
