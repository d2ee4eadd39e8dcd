"""The browser UI's ghost: the same task run by the pseudoinverse law of 000 eq. (33)-(34) from the
same start (the world's ``ghost`` controller on its ``ghost_task``), drawn beside the QP's arms
for comparison in the kinematic modes. Its state is the session's (``ghost_on``, ``q_ghost``,
``ghost_stopped``, ``ghost_stopped_t``); these functions step it, switch it and say where it is
(:class:`~qpctrl.ui.session.Session` delegates to them, with its lock held).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .session import Session
    from .world import World

GHOST_DIVERGED = 0.01  #: m: the ghost is stopped when its loop opens this far
GHOST_LABEL = "the pseudoinverse law of 000 eq. 33"  #: what the ghost is (its readout's start)


def unavailable(world: World) -> str:
    """Why the ghost cannot run in ``world``'s mode ("" where it can: the kinematic QP)."""
    if world.compliance is not None:
        return "compliance mode has no task for the pseudoinverse law to follow"
    if world.plant is not None:
        return (
            "the pseudoinverse law is kinematic: it does not run under dynamics "
            "(set Dynamics to off to compare with it)"
        )
    return ""


def switch(session: Session, on: bool) -> bool:
    """The ghost on (from the session's state) or off; turning on a running ghost changes nothing
    (a repeated checkbox event must not restart it: False), a stopped one restarts. ValueError
    where it cannot run (:func:`unavailable`). Lock held; True when it changed."""
    why = unavailable(session.world)
    if on and why:
        raise ValueError(f"ghost: {why}")
    if on and session.ghost_on and not session.ghost_stopped:
        return False
    session.ghost_on = bool(on)
    session.q_ghost = session.q.copy()
    session.ghost_stopped = ""
    world = session.world
    world.ghost_task.copy_target_from(world.task)
    return True


def step(session: Session) -> None:
    """One step of the pseudoinverse law from the ghost's configuration (lock held); a failed
    step, a configuration not finite or its loop open by more than :data:`GHOST_DIVERGED` stops
    it there (``ghost_stopped`` says why, ``ghost_stopped_t`` when)."""
    world = session.world
    try:
        q = world.ghost.step(session.q_ghost).q
    except Exception as exc:
        session.ghost_stopped = f"ghost stopped: {exc}"
        session.ghost_stopped_t = session.t
        return
    world.ghost_chain.update(q)
    gap = float(np.linalg.norm(world.ghost_chain.closure_error()[:3]))
    if not np.all(np.isfinite(q)) or gap > GHOST_DIVERGED:
        session.ghost_stopped_t = session.t
        session.ghost_stopped = (
            f"ghost stopped: the pseudoinverse law diverged (its loop open by {gap * 1e3:.3g} mm)"
            if np.isfinite(gap)
            else "ghost stopped: the pseudoinverse law diverged (q not finite)"
        )
        return
    session.q_ghost = q


def readout(session: Session) -> str:
    """The ghost's readout ("" when off; lock held): :func:`line`, or where and why it stopped
    (frozen there)."""
    if session.ghost_on and session.ghost_stopped:  # frozen where it stopped: said so
        why = session.ghost_stopped.removeprefix("ghost stopped: ")
        return (
            f"{GHOST_LABEL}: stopped at {session.ghost_stopped_t:.2f} s, frozen where it "
            f"stopped: {why}"
        )
    return line(session) if session.ghost_on else ""


def line(session: Session) -> str:
    """The running ghost's line (:data:`GHOST_LABEL` first): its object's error to the target,
    its loop's closure and its worst joint beyond a limit (the law ignores them)."""
    world = session.world
    target = session.target()
    gq = session.q_ghost
    beyond = np.maximum(world.robot.lower - gq, gq - world.robot.upper)
    worst = int(np.argmax(beyond))
    gap = float(np.linalg.norm(world.ghost_chain.closure_error()[:3]))
    err = float(np.linalg.norm(target.translation - world.ghost_obj.position)) * 1e3
    text = f"{GHOST_LABEL}: target error {err:.3g} mm, closure {gap * 1e6:.3g} µm, "
    if beyond[worst] > 0.0:
        return (
            text
            + f"{world.robot.joint_names[worst]} {math.degrees(beyond[worst]):.3g}° beyond its limit"
        )
    return text + "within the joint limits"
