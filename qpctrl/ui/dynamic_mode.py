"""The browser UI's dynamic mode: one control tick of a world with a plant (``Dynamics`` on:
the computed-torque law or the torque QP of :mod:`qpctrl.scenarios.dynamic`, on the simulated
closed chain), each state checked by the plant's :class:`~qpctrl.ui.world.DivergenceGuard`, and
the law carried over a settings change (:func:`carry_integral`). Its state is the session's
(``q``, ``qdot``, ``steps``, ``t``, ``diverged``): :class:`~qpctrl.ui.session.Session` delegates
its step to :func:`step`, as it does to :mod:`qpctrl.ui.ghost`.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from qpctrl.dynamics import SingularSchemeError
from qpctrl.scenarios import dynamic as scenario_dynamic

from . import mujoco_mode
from .world import DynamicStep

if TYPE_CHECKING:
    from .session import Session
    from .world import Plant, World

__all__ = ["carry_integral", "step"]


def step(session: Session, world: World, plant: Plant) -> DynamicStep | None:
    """``plant.substeps`` steps of the law and the simulated chain (lock held), each state
    checked by the plant's :class:`DivergenceGuard`. A law or an integration step that fails,
    or a state the guard refuses, stops the simulation at the last state that passed (finite,
    within the guard's bounds): a lasting message says why, the status says "stopped", and no
    step is taken until a reset or a change that restarts (a new world)."""
    if session.refuse_if_diverged():
        return None
    q, qd = session.q, session.qdot
    solve = 0.0
    iterations, status = 0, ""
    tau = asked = np.zeros(len(plant.names))
    done = 0
    what = why = ""
    start = time.perf_counter()
    # the user's targets may be at the edge of the reach: the torque QP settles there (the
    # scenario's waypoints play as ``qpctrl run`` does; docs/ui.md "Dynamic mode")
    plant.law.settle = world.scenario.dynamics.settle or session.following != "scenario"
    for _ in range(plant.substeps):
        session._follow(plant.dt)
        t = (session.steps + 1) * plant.dt
        try:
            cmd = plant.law(q, qd)
            if world.mujoco is None:
                q_next, qd_next = plant.integrator.step(q, qd, cmd.tau)
            else:  # the law's torques on MuJoCo's motors (issue 32)
                q_next, qd_next = mujoco_mode.torque_period(world.mujoco, cmd.tau)
        except SingularSchemeError as exc:
            what = "an actuation singularity"
            why = (
                f"the actuated joints cannot drive the object in the step to t = {t:.3f} s ({exc})"
            )
        except Exception as exc:  # a solver failure, a non-finite torque or state
            what = "the step failed"
            detail = str(exc).split(", got ")[0]  # (not the non-finite values themselves)
            why = f"the step to t = {t:.3f} s failed ({detail})"
        else:
            what, why = plant.guard.check(q_next, qd_next, t)
        if why:
            break
        q, qd = q_next, qd_next
        tau, asked, status = cmd.tau, cmd.asked, cmd.status
        solve += cmd.solve_time
        iterations += cmd.iterations
        done += 1
        session.steps += 1
        session.t = session.steps * plant.dt
    spent = time.perf_counter() - start
    if why:
        status = f"stopped: {what}"
        session.diverged = f"stopped ({what}: {why})"
        advice = (
            "the computed-torque law knows no limit (the motors clip it): try a smaller "
            "target step, or the torque QP (Dynamics), which keeps the effort, velocity and "
            "joint limits; "
            if plant.law_name.startswith("computed torque")
            else "try a smaller target step, with Joint limits and Velocity bounds ticked; "
        )
        session.messages.hold(
            "condition.diverged",
            "error",
            f"simulation stopped at t = {session.t:.3f} s: {why}. The state shown "
            f"is the last within the bounds; {advice}Reset (R) restarts from "
            "the start configuration",
        )
    world.chain.update(q)
    e = world.chain.closure_error()
    margins = np.minimum(q - world.robot.lower, world.robot.upper - q)
    speed = float((np.abs(qd) - world.robot.velocity_limit).max())
    res = DynamicStep(
        q=q, qdot=qd, status=status, iterations=iterations, solve_time=solve / max(done, 1),
        step_time=spent / max(done, 1), closure_position_error=float(np.linalg.norm(e[:3])),
        closure_rotation_error=float(np.linalg.norm(e[3:])),
        limit_margin=float(margins.min()), violation=max(0.0, -float(margins.min()), speed),
        tau=np.array(tau), asked=np.array(asked), substeps=done,
    )  # fmt: skip
    if not done:  # stopped at the state in force: it stays, with the status said
        session.result = res
        return None
    return res


def carry_integral(
    old: scenario_dynamic.TorqueLaw, new: scenario_dynamic.TorqueLaw
) -> scenario_dynamic.TorqueLaw:
    """``new`` with ``old``'s integral terms (a settings change does not restart the PID of 000
    Fig. 10)."""
    for a, b in zip(old.integral, new.integral, strict=True):
        b[:] = a
    return new
