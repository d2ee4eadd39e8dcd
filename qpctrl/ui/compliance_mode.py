"""The browser UI's compliance mode (002, Jazidie et al. 1993, multi-point compliance control): a
``type = "compliance"`` scenario's closed chain integrated under the design's joint PD and the
force the user applies (typed, by the force gizmo, released), the design switched, and what the
panel shows of it (:func:`readouts`). The simulation itself is :mod:`qpctrl.ui.compliance`'s
(:class:`~qpctrl.ui.compliance.ComplianceSim`); its state here is the session's (``q``, ``qdot``,
``steps``, ``t``, ``diverged``, the timing and tick buffers): these functions act on it, and
:class:`~qpctrl.ui.session.Session` delegates to them under its public names (``set_force``,
``set_design``, ``compliance_readouts``, ...), as it does to :mod:`qpctrl.ui.ghost`.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from qpctrl.checks import Choice

from . import compliance as cm
from .compliance import ComplianceReadouts, ComplianceSim, ComplianceStep
from .readouts import CHATTER_STEPS, WINDOW

if TYPE_CHECKING:
    from .session import Session
    from .world import World

__all__ = [
    "force_text",
    "measure",
    "readouts",
    "release",
    "scenario_force",
    "set_design",
    "set_force",
    "set_force_component",
    "set_force_from_gizmo",
    "set_gizmo_gain",
    "sim_of",
    "step",
]


def sim_of(session: Session, source: str) -> ComplianceSim:
    """The session's compliance simulation; ValueError naming ``source`` outside compliance mode."""
    sim = session.world.compliance
    if sim is None:
        raise ValueError(
            f'{source}: only in compliance mode (load a type = "compliance" scenario, '
            f"e.g. mpcc_planar); {session.world.base.name} is in {session.world.mode!r}"
        )
    return sim


def set_force(
    session: Session, force: Any, source: str = "force", origin: str = "typed"
) -> np.ndarray:
    """The force on the object's centre, (f_x N, f_y N, m_z N·m) in base axes (in translation
    (f_x, f_y, f_z) N), from the next integration step on (the simulation goes on); ValueError
    naming the component (``source``.f_y: within ±50 N, m_z within ±1.5 N·m), nothing
    changed. ``origin`` is shown beside it ("typed", "the gizmo", ...)."""
    sim = sim_of(session, source)
    f = cm.check_force(force, source, sim.space)
    with session.lock:
        sim.plant.force = f.copy()
        sim.force_source = "released" if not f.any() else origin
    return f


def set_force_component(session: Session, name: str, value: Any) -> np.ndarray:
    """One component of the force (``name`` "f_x", "f_y", "m_z" in the plane, or "f_z" in
    translation), the others kept."""
    sim = sim_of(session, f"force.{name}")
    Choice(sim.components).check(name, "force component")
    with session.lock:
        f = sim.force
        try:
            f[sim.components.index(name)] = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"force.{name}: expected a number, got {value!r}") from None
        return set_force(session, f, "force")


def set_force_from_gizmo(session: Session, position: Any, rotation: Any) -> np.ndarray:
    """The force of a force gizmo at ``position`` (m) turned by ``rotation`` (a rotation
    matrix): (f_x, f_y) = the gain × its offset from the object's rest in the plane, m_z =
    MOMENT_GAIN × its turn about the normal, clamped to the ranges (and said so)."""
    sim = sim_of(session, "force gizmo")
    f, clamped = cm.force_of_gizmo(sim, position, rotation)
    with session.lock:
        sim.plant.force = f.copy()
        sim.force_source = "the gizmo"
    if clamped:
        bounds = f"±{cm.FORCE.high:g} N" + (
            f" / ±{cm.MOMENT.high:g} N·m" if sim.space == "plane" else ""
        )
        session.messages.post(
            "event.clamped", "info", f"force gizmo: {', '.join(clamped)} clamped to {bounds}"
        )
    return f


def set_gizmo_gain(session: Session, gain: str) -> None:
    """The force gizmo's gain (a label of :data:`compliance.GAINS`); the force is kept (the
    gizmo moves to it)."""
    sim = sim_of(session, "gizmo gain")
    label = cm.GAIN.check(gain, "gizmo gain")
    with session.lock:
        sim.gain = label


def release(session: Session) -> None:
    """The force to zero (the object springs back to its rest under the design's PD)."""
    set_force(session, np.zeros(3), "release", "released")


def scenario_force(session: Session) -> None:
    """The scenario's own force again."""
    sim = sim_of(session, "scenario force")
    set_force(session, sim.scenario_force, "scenario force", "the scenario's")


def set_design(session: Session, design: str) -> None:
    """The design driving the arms: a label of :data:`compliance.DESIGNS` or its run ("mpcc",
    "object_only"). A change restarts from the start posture θ(0) with the force kept (each
    design's response from rest, as 002 Fig. 6-7 compare them); the same design changes
    nothing."""
    sim = sim_of(session, "design")
    key = cm.design_key(design)
    if key == sim.design:
        return
    world = session.world
    generation = session.generation
    with session.lock:
        sim.design = key
        session._install(world)  # the same world, from θ(0), its force kept
        session.generation = generation  # (the same robot and nodes)
    session.messages.post(
        "event.design",
        "info",
        f"design: {sim.label}; restarted from the start posture, force {force_text(sim)} kept",
    )


def step(session: Session, world: World, sim: ComplianceSim) -> ComplianceStep | None:
    """``sim.substeps`` integration steps under the design's PD (lock held); a divergence or a
    failed step stops the simulation there (the last finite state kept) until a reset."""
    if session.refuse_if_diverged():
        return None
    start = time.perf_counter()
    q, qd, done, why = cm.integrate(
        sim, session.q, session.qdot, session.steps, sim.substeps, world.robot.joint_names
    )
    spent = time.perf_counter() - start
    session.steps += done
    session.t = session.steps * sim.dt
    world.chain.update(q)
    e = world.chain.closure_error()
    gap, turn = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
    if not why and max(gap, turn) > cm.MAX_DRIFT:
        why = (
            f"the loop opened by {gap * 1e3:.3g} mm / {turn:.3g} rad at t = {session.t:.4f} s "
            f"(more than {cm.MAX_DRIFT:g})"
        )
    if why:
        session.diverged = f"diverged: {why}"
        session.messages.hold(
            "condition.diverged",
            "error",
            f"simulation stopped, {session.diverged}. Reset (R) restarts from the start posture",
        )
    now = time.perf_counter()
    session._ticks.append((now, session.t))
    if not done:
        world.chain.update(session.q)
        return None
    res = ComplianceStep(
        q=q, qdot=qd, status="diverged" if why else "running", substeps=done,
        step_time=spent / done, closure_position_error=gap, closure_rotation_error=turn,
        tau=np.array(sim.pd.last), stopped=why,
    )  # fmt: skip
    session.messages.clear("event.step")
    session.q, session.qdot, session.result = q, qd, res
    session._times[session._k % len(session._times)] = (now, res.step_time, 0.0)
    session._qdots[session._k % CHATTER_STEPS] = qd
    session._k += 1
    session._refresh_display()
    return res


def measure(session: Session) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """At the state in force: the object's displacement (dx, dy m, dφ rad), each virtual
    object's in its frame at θ(0) (n × 3), each clearance (n × m, m; < 0 inside), from
    :class:`~qpctrl.scenarios.compliance.Recorder` (computed once per state)."""
    sim = sim_of(session, "compliance_measure")
    with session.lock:
        cached = session._measured
        if cached is None or not np.array_equal(cached[0], session.q):
            cached = (session.q.copy(), sim.recorder.at(session.q))
            session._measured = cached
        return cached[1]


def readouts(session: Session) -> ComplianceReadouts:
    """What the panel shows in compliance mode (and the conditions that hold: paused, a
    divergence, a link inside a wall)."""
    sim = sim_of(session, "compliance_readouts")
    with session.lock:
        obj, virt, clear = measure(session)
        world = session.world
        closure = world.chain.closure_error()
        now = time.perf_counter()
        times = session._times[~np.isnan(session._times[:, 0])]
        recent = times[times[:, 0] > now - WINDOW]
        ticks = [(w, t) for w, t in session._ticks if w > now - WINDOW]
        # (paused: the speed and the step time of the last WINDOW s played)
        if len(ticks) > 2 and ticks[-1][0] > ticks[0][0]:
            session._speed = (ticks[-1][1] - ticks[0][1]) / (ticks[-1][0] - ticks[0][0])
        if len(recent):
            session._step_s = float(recent[:, 1].mean())
        f = sim.force
        names, walls = sim.virtual_names, sim.obstacle_names
        clearance = tuple(
            (names[i], walls[j], float(clear[i, j]) * 1e3)
            for i in range(len(names)) for j in range(len(walls))
        )  # fmt: skip
        m = session.messages
        if not session.playing:
            m.hold("condition.paused", "info", "paused: space or Play to go on, S to step")
        else:
            m.clear("condition.paused")
        inside = [c for c in clearance if c[2] < 0.0]
        if inside:
            m.hold("condition.collision", "warning", "; ".join(
                f"collision: {n}'s centreline {-c:.3g} mm inside the {w}" for n, w, c in inside))  # fmt: skip
        else:
            m.clear("condition.collision")
        status = session.diverged or (
            "not stepped yet" if session.result is None and not session.steps
            else "running" if session.playing else "paused"
        )  # fmt: skip
        return ComplianceReadouts(
            status=status,
            design=sim.label,
            title=sim.title,
            force=(float(f[0]), float(f[1]), float(f[2])),
            force_source=sim.force_source,
            gain=sim.gain,
            object=(float(obj[0]) * 1e3, float(obj[1]) * 1e3, float(obj[2]) * 1e3),
            virtual=tuple(
                (names[i], float(v[0]) * 1e3, float(v[1]) * 1e3, float(v[2]) * 1e3)
                for i, v in enumerate(virt)
            ),
            q=tuple(float(x) for x in session.q),
            space=sim.space,
            clearance=clearance,
            time_s=session.t,
            real_time=session._speed,
            step_us=session._step_s * 1e6 if session._step_s is not None else None,
            substeps=sim.substeps,
            dt=sim.dt,
            closure_um=float(np.linalg.norm(closure[:3])) * 1e6,
            playing=session.playing,
            diverged=session.diverged,
            messages=session.messages.texts(),
        )


def force_text(sim: ComplianceSim) -> str:
    """The force in force as the messages say it: "(f_x 1 N, f_y 0 N, m_z 0 N·m)"."""
    f = sim.force
    return (
        "("
        + ", ".join(f"{n} {v:g} {u}" for (n, u), v in zip(cm.FORCES[sim.space], f, strict=True))
        + ")"
    )
