"""What the browser UI's panel shows, with units: the records :class:`Readouts` (the status line, the
errors, the timings, the torques) and :class:`JointRow` (one joint's row of the joint table), and
the constants they are measured with (the timing window, the chatter and stall counts, the
joint-limit highlights), and the functions that compute them from a session's state with its lock
held (:func:`readouts`, :func:`joint_rows`, :func:`chatter`, and the conditions the messages hold:
:func:`conditions`). The session (:class:`~qpctrl.ui.session.Session`) and its modes
(:mod:`qpctrl.ui.compliance_mode`, :mod:`qpctrl.ui.dynamic_mode`) share them: they live here, below
all of them, so that none imports the session (it delegates to these).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from . import ghost as ghost_ui
from . import mujoco_mode
from .compliance import ComplianceStep
from .world import DynamicStep

if TYPE_CHECKING:
    from .session import Session

__all__ = [
    "AT_LIMIT",
    "CHATTER_REVERSALS",
    "CHATTER_STEPS",
    "NEAR_LIMIT",
    "STALL_STEPS",
    "WINDOW",
    "JointRow",
    "Readouts",
    "chatter",
    "conditions",
    "joint_rows",
    "readouts",
    "settled",
    "target_reached",
]

NEAR_LIMIT = math.radians(5.0)  #: a joint this close to a limit is highlighted (rad)
AT_LIMIT = 1e-3  #: rad: a joint this close is "at its limit"
WINDOW = 0.5  #: s of wall time the timings and the control rate are averaged over
CHATTER_STEPS = 100  #: q̇ sign reversals are counted over this many steps
CHATTER_REVERSALS = 5  #: more reversals than this (of a joint moving > 10 % of its bound): chatter
STALL_STEPS = 50  #: the object "gets no closer" when its distance to the target settles over these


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
    #: the plant's rows (label, text): the engine, its rate, MuJoCo's object and hands, the
    #: squeeze (:func:`.mujoco_mode.rows`)
    plant: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class JointRow:
    """One joint's row of the panel's joint table (rad, rad/s; N·m for the torques)."""

    name: str
    q: float
    qdot: float
    lower: float
    upper: float
    margin: float  #: rad, to the nearer limit (negative: beyond it)
    near: bool  #: within NEAR_LIMIT of a limit
    tau: float | None = None  #: N·m, dynamic mode, an actuator: the torque applied
    effort: float | None = None  #: N·m, its limit


def readouts(session: Session) -> Readouts:
    """What the panel shows now, with units (and the conditions that hold: :func:`conditions`)."""
    with session.lock:
        world, res = session.world, session.result
        target = session.target()
        err_mm, err_deg = session._distance() * 1e3, None
        if world.pose:
            err_deg = math.degrees(
                float(np.linalg.norm(pin.log3(target.rotation @ world.obj.rotation.T)))
            )
        closure = world.chain.closure_error()
        times = session._times[~np.isnan(session._times[:, 0])]
        # (paused: the last WINDOW s played, not a window draining as the clock runs on)
        end = time.perf_counter() if session.playing or not len(times) else times[:, 0].max()
        recent = times[times[:, 0] > end - WINDOW]
        margins = np.minimum(session.q - world.robot.lower, world.robot.upper - session.q)
        j = int(np.argmin(margins))
        sigma = res.singularity_measures if res is not None else {}
        ghost = ghost_ui.readout(session)
        conditions(session, margins, err_mm)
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
            playing=session.playing,
            following=session.following,
            time_s=session.t,
            recording=len(session.record) if session.recording or len(session.record) else 0,
            ghost=ghost,
            messages=session.messages.texts(),
            finished=session.scenario_finished,
            speed=session.speed,
            ghost_unavailable=session.ghost_unavailable(world),
            plant=mujoco_mode.rows(session),
        )


def conditions(session: Session, margins: np.ndarray, err_mm: float | None) -> None:
    """The messages that hold now (called with the lock held): paused, a joint at its limit, a
    hard term softened, chatter, a target out of reach, the ghost stopped, the scenario over."""
    m, world, res = session.messages, session.world, session.result
    if not session.playing:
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
                if session.q[i] - world.robot.lower[i] < world.robot.upper[i] - session.q[i]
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
    joint, reversals = chatter(session)
    if joint is not None:
        m.hold("condition.chatter", "warning",
               f"chatter: {joint}'s q̇ reversed {reversals} times in the last {CHATTER_STEPS} steps")  # fmt: skip
    else:
        m.clear("condition.chatter")
    reached = target_reached(session)
    if err_mm is not None and err_mm > 1.0 and reached and settled(session):
        m.hold("condition.out_of_reach", "warning",
               f"target out of reach: the object stays {err_mm:.3g} mm from it, the closest it gets")  # fmt: skip
    else:
        m.clear("condition.out_of_reach")
    if session.ghost_on and session.ghost_stopped:
        m.hold("condition.ghost", "warning", session.ghost_stopped)
    else:
        m.clear("condition.ghost")
    if session.scenario_finished:
        m.hold("condition.finished", "info",
               f"scenario finished at {world.duration:.2f} s: its target holds the last "
               "waypoint; drag or type a target, or Reset (R) to play it again")  # fmt: skip
    else:
        m.clear("condition.finished")


def target_reached(session: Session) -> bool:
    """The speed-limited internal target has caught up with the user's (or the waypoints are
    done): the object's remaining error is the arm's, not the follower's."""
    task = session.world.task
    if session.following == "scenario":
        return session.t >= session.world.duration
    if session.task_goal is None:
        return True
    return task.caught_up(session.task_goal)


def settled(session: Session) -> bool:
    """The object gets no closer: its distance to the target changed by less than 0.1 mm
    over the last STALL_STEPS steps (whether the arms stand still or chatter)."""
    if session._k < STALL_STEPS:
        return False
    recent = session._errors[np.arange(session._k - STALL_STEPS, session._k) % CHATTER_STEPS]
    return bool(recent.max() - recent.min() < 1e-4)


def chatter(session: Session) -> tuple[str | None, int]:
    """The joint whose q̇ reversed its sign most over the last CHATTER_STEPS steps (only
    reversals while moving > 10 % of its velocity bound count), if more than
    CHATTER_REVERSALS times."""
    n = min(session._k, CHATTER_STEPS)
    if n < 3:
        return None, 0
    order = np.arange(session._k - n, session._k) % CHATTER_STEPS
    v = session._qdots[order]
    fast = np.abs(v) > 0.1 * session.world.robot.velocity_limit
    flips = (np.sign(v[1:]) * np.sign(v[:-1]) < 0) & fast[1:] & fast[:-1]
    counts = flips.sum(axis=0)
    j = int(np.argmax(counts))
    if counts[j] > CHATTER_REVERSALS:
        return session.world.robot.joint_names[j], int(counts[j])
    return None, 0


def joint_rows(session: Session) -> list[JointRow]:
    """Each joint's row of the panel's table: its value, rate, limits and margin, and in the
    dynamic and compliance modes the torque applied (N·m; with its effort limit under dynamics)."""
    with session.lock:
        r, q, qdot = session.world.robot, session.q.copy(), session.qdot.copy()
        plant, res, sim = session.world.plant, session.result, session.world.compliance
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
