"""The browser UI's compliance mode: 002 (Jazidie et al. 1993, multi-point compliance control) §4
played live, the user pulling the object.

A ``type = "compliance"`` scenario (``mpcc_planar``) opens in this mode. A :class:`ComplianceSim`
holds the scenario's :class:`~qpctrl.scenarios.compliance.CompliancePlant` (the robot's closed-loop
dynamics and the two joint-PD designs of 002 eq. 51, τ = K (θ(0) − θ) − B θ̇: "mpcc", K from 002's
K_j for the object's and the virtual objects' desired compliances, eq. 32-49; "object_only", from
the object's alone), the same RK4 step as ``qpctrl run`` (:class:`~qpctrl.dynamics.Integrator`,
Baumgarte at 20 rad/s, the scenario's ``controller.dt``) and the force on the object's centre
(``object_a``, base axes), which the PD reads at every step: a new force acts from the next step on,
the simulation goes on. Changing the design restarts from the start posture θ(0) with the force
kept (each design's response from rest, as 002 Fig. 6 and 7 compare them).

The force comes from a gizmo at the object's rest position (its offset in the plane times the
gizmo's gain, one of :data:`GAINS`, 0.2 N/cm by default: the scenario's 1 N at 5 cm; 5 N/cm reaches
002's 50 N at 10 cm; its turn about the plane's normal times :data:`MOMENT_GAIN`; in a scenario of
``space = "translation"``, its offset in space, no moment), from the panel's
number fields, or is released (zero). Each panel tick integrates :attr:`ComplianceSim.substeps`
steps of dt (as many as fit in :data:`BUDGET` of the loop's period at the cost of a step measured
at load, at most the period: real time) (the PD's torques computed at the step's start and held over it, as
:func:`~qpctrl.dynamics.simulate` does). A step that fails (a non-finite state, an actuation
singularity) or whose state shows a divergence (a joint faster than :data:`MAX_SPEED`, the closure
open by more than :data:`MAX_DRIFT`, a joint turned more than :data:`BUCKLED` from θ(0): the chain
buckled, as the multi-point design does at 002's 50 N) stops the simulation: the last finite state
is kept and shown, with the reason, until a reset or a design change.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from qpctrl.checks import Choice, Range
from qpctrl.dynamics import Integrator, JointPD, SingularSchemeError
from qpctrl.models import Robot
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.compliance import OBJECT_FRAME, RUNS, TITLES, CompliancePlant, Recorder

#: the task mode's label in compliance mode (the only mode a compliance scenario offers)
MODE = "compliance (002)"
#: the designs' labels in the panel, by run (scenarios.compliance.RUNS)
DESIGNS = {"mpcc": "multi-point compliance (virtual object on)", "object_only": "object only"}
DESIGN = Choice(tuple(DESIGNS.values()))
FIGURES = {"mpcc": "as 002 Fig. 6", "object_only": "as 002 Fig. 7"}  #: the paper's runs they are
#: N/m: the force gizmo's gains (N per m of offset from the object's rest), by label
GAINS = {"0.2 N/cm": 20.0, "1 N/cm": 100.0, "5 N/cm": 500.0}
GAIN = Choice(tuple(GAINS))
MOMENT_GAIN = 0.01 * 180.0 / math.pi  #: N·m/rad: its turn about the normal, 0.01 N·m per degree
#: the force's components the panel accepts (002's 50 N included)
FORCE = Range(-50.0, 50.0, unit="N", meaning="a force component on the object")
MOMENT = Range(
    -1.5, 1.5, unit="N·m", meaning="the moment about the plane's normal (the gizmo: ±150°)"
)
#: the share of the loop's period a tick's integration steps may take, at their cost measured at
#: load (at most real time: a tick simulates no more than its period)
BUDGET = 0.6
BAUMGARTE = 20.0  #: rad/s, as ``qpctrl run`` simulates (qpctrl.dynamics.simulate's default)
MAX_SPEED = 1e3  #: rad/s: a joint faster than this: diverged (simulate's max_speed)
MAX_DRIFT = 1e-3  #: m or rad: the loop open by more: diverged (simulate's max_drift)
BUCKLED = math.radians(45.0)  #: a joint turned more from θ(0): the chain buckled (K is θ(0)'s)
ARROW_SCALE = Range(1.0, 1000.0, unit="×", meaning="the drawn displacement arrows' magnification")
#: per scenario space (ComplianceSpec.space): the force's components, their units, and the
#: displacements' components with the units they are shown in (and the factor from SI)
FORCES = {"plane": (("f_x", "N"), ("f_y", "N"), ("m_z", "N·m")),
          "translation": (("f_x", "N"), ("f_y", "N"), ("f_z", "N"))}  # fmt: skip
SHOWN = {"plane": (("dx", "mm", 1e3), ("dy", "mm", 1e3), ("dφ", "mrad", 1e3)),
         "translation": (("dx", "mm", 1e3), ("dy", "mm", 1e3), ("dz", "mm", 1e3))}  # fmt: skip


@dataclass
class ComplianceSim:
    """A compliance world's simulation: the plant and its designs, the PD of each, the integrator,
    the design in force, and what the gizmo and the readouts need (the object's rest pose, the
    virtual objects' and the obstacles' names)."""

    plant: CompliancePlant
    recorder: Recorder
    integrator: Integrator
    pds: dict[str, JointPD]
    dt: float  #: s, the integration step (the scenario's controller.dt)
    substeps: int  #: integration steps per loop tick
    rest: np.ndarray  #: m: the object's centre (object_a) at θ(0), base axes
    plane_z: float  #: m: the plane the robot moves in (the rest's z)
    frame: int  #: object_a's frame id
    virtual_names: list[str]
    obstacle_names: list[str]
    scenario_force: np.ndarray  #: the scenario's force (clamped to the panel's range)
    space: str = "plane"  #: "plane" (f_x, f_y, m_z; dx, dy, dφ) or "translation" (x, y, z)
    gain: str = "0.2 N/cm"  #: the force gizmo's gain (a label of GAINS)
    design: str = "mpcc"  #: one of scenarios.compliance.RUNS
    force_source: str = "the scenario's"

    @property
    def pd(self) -> JointPD:
        return self.pds[self.design]

    @property
    def force(self) -> np.ndarray:
        """(f_x N, f_y N, m_z N·m), base axes, at the object's centre (the PD reads it)."""
        return np.array(self.plant.force, dtype=float)

    @property
    def gain_n_per_m(self) -> float:
        """N/m: the force per metre of the gizmo's offset."""
        return GAINS[self.gain]

    @property
    def label(self) -> str:
        return DESIGNS[self.design]

    @property
    def components(self) -> tuple[str, ...]:
        """The force's components ("f_x", "f_y", "m_z" in the plane)."""
        return tuple(n for n, _ in FORCES[self.space])

    @property
    def ranges(self) -> tuple[Range, Range, Range]:
        return (FORCE, FORCE, MOMENT) if self.space == "plane" else (FORCE, FORCE, FORCE)

    @property
    def title(self) -> str:
        """Which of 002 §4's runs it is (Fig. 6: multi-point; Fig. 7: the object's only)."""
        return FIGURES.get(self.design, TITLES[self.design])


def build_compliance(
    scenario: scenario_spec.Scenario, robot: Robot, q0: np.ndarray, period: float
) -> ComplianceSim:
    """The compliance mode for ``scenario`` (ScenarioError or ValueError, naming the field, when
    its plant cannot be built or its dt is too long for a design's stiffest mode); ``period``: the
    loop's (s): a tick integrates the steps that fit in :data:`BUDGET` of it (at least one, at most
    ``period / dt``)."""
    plant = CompliancePlant(scenario, robot, q0)
    dt = scenario.controller.dt
    plant.preflight(dt)
    space = str(getattr(scenario.compliance, "space", "plane"))
    force = clamp_force(plant.force, space)
    plant.force = force
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, plant.q0)
    frame = robot.frame_id(OBJECT_FRAME)
    rest = np.array(data.oMf[frame].translation, dtype=float)
    pds = {label: plant.pd(label) for label in RUNS}
    integrator = Integrator(plant.dynamics, dt, baumgarte=BAUMGARTE)
    cost = step_cost(pds["mpcc"], integrator, plant.q0)
    substeps = max(1, min(round(period / dt), math.floor(BUDGET * period / cost)))
    return ComplianceSim(
        plant=plant,
        recorder=Recorder(plant),
        integrator=integrator,
        pds=pds,
        dt=dt,
        substeps=substeps,
        rest=rest,
        plane_z=float(rest[2]),
        frame=frame,
        virtual_names=[v.name or v.link for v in scenario.compliance.virtual_objects],
        obstacle_names=[
            o.name or f"obstacle {k + 1}" for k, o in enumerate(scenario.compliance.obstacles)
        ],
        scenario_force=force.copy(),
        space=space,
    )


def step_cost(pd: JointPD, integrator: Integrator, q0: np.ndarray, repeats: int = 5) -> float:
    """s: the least time of ``repeats`` steps (the PD and one RK4 step) from (q0, 0), on this
    machine now (the state is not kept)."""
    qd = np.zeros(len(q0))
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        integrator.step(q0, qd, pd(0.0, q0, qd))
        best = min(best, time.perf_counter() - start)
    return max(best, 1e-6)


def clamp_force(force: np.ndarray, space: str = "plane") -> np.ndarray:
    """``force`` within the panel's ranges (:data:`FORCE`, and :data:`MOMENT` for m_z)."""
    f = np.clip(np.array(force, dtype=float), FORCE.low, FORCE.high)
    if space == "plane":
        f[2] = min(max(f[2], MOMENT.low), MOMENT.high)
    return f


def check_force(value: object, source: str, space: str = "plane") -> np.ndarray:
    """``value`` as a force ((f_x N, f_y N, m_z N·m) in the plane, (f_x, f_y, f_z) N in
    translation), or ValueError naming the component."""
    names = FORCES[space]
    what = ", ".join(f"{n} {u}" for n, u in names)
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        v = None
    if v is None or v.shape != (3,):
        raise ValueError(f"{source}: expected 3 numbers ({what}), got {value!r}")
    ranges = (FORCE, FORCE, MOMENT) if space == "plane" else (FORCE, FORCE, FORCE)
    for (name, _), x, rng in zip(names, v, ranges, strict=True):
        rng.check(float(x), f"{source}.{name}")
    return v


def gizmo_pose(sim: ComplianceSim) -> tuple[np.ndarray, float]:
    """Where the force gizmo is for the force in force: the rest + the force / the gain (in the
    plane: (f_x, f_y)), turned by m_z/MOMENT_GAIN (rad) about the normal (in the plane)."""
    f = sim.force
    if sim.space != "plane":
        return sim.rest + f / sim.gain_n_per_m, 0.0
    position = sim.rest + np.array([f[0], f[1], 0.0]) / sim.gain_n_per_m
    return position, float(f[2] / MOMENT_GAIN)


def force_of_gizmo(
    sim: ComplianceSim, position: object, rotation: np.ndarray
) -> tuple[np.ndarray, list[str]]:
    """The force for a gizmo at ``position`` (m) turned by ``rotation`` (a rotation matrix): its
    offset from the rest in the plane times the gain, its yaw times MOMENT_GAIN (in translation:
    its offset in space times the gain), clamped to the ranges (the components clamped are
    named); ValueError if not finite."""
    p = np.asarray(position, dtype=float)
    R = np.asarray(rotation, dtype=float)
    if (
        p.shape != (3,)
        or not np.all(np.isfinite(p))
        or R.shape != (3, 3)
        or not np.all(np.isfinite(R))
    ):
        raise ValueError(
            f"force gizmo: expected a finite position (m) and rotation, got {position!r}"
        )
    offset = p - sim.rest
    if sim.space == "plane":
        yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
        k = sim.gain_n_per_m
        raw = np.array([k * offset[0], k * offset[1], MOMENT_GAIN * yaw])
    else:
        raw = sim.gain_n_per_m * offset
    force = clamp_force(raw, sim.space)
    clamped = [n for n, a, b in zip(sim.components, raw, force, strict=True) if a != b]
    return force, clamped


@dataclass(frozen=True)
class ComplianceStep:
    """What one loop tick did in compliance mode (the fields the session reads of a step):
    ``substeps`` integration steps of dt, the PD's joint torques of the last (N·m, the arm joints)
    and why it stopped early ("" when it did not)."""

    q: np.ndarray
    qdot: np.ndarray
    status: str
    substeps: int
    step_time: float  #: s per integration step (the PD and one RK4 step)
    closure_position_error: float
    closure_rotation_error: float
    tau: np.ndarray
    stopped: str = ""
    solve_time: float = 0.0
    iterations: int = 0
    softened: tuple[str, ...] = ()
    singularity_measures: dict[str, float] = field(default_factory=dict)


def integrate(
    sim: ComplianceSim, q: np.ndarray, qd: np.ndarray, k: int, n: int, names: list[str]
) -> tuple[np.ndarray, np.ndarray, int, str]:
    """``n`` steps from (q, q̇) at step ``k`` (t = k dt): per step τ_a = pd(t, q, q̇), then one RK4
    step, as :func:`~qpctrl.dynamics.simulate` does. Returns the state, the steps done and why it
    stopped early ("" if not): on a failed step the state before it; on a divergence the state that
    showed it (finite)."""
    pd, step, dt, q0 = sim.pd, sim.integrator.step, sim.dt, sim.plant.q0
    for i in range(n):
        t = (k + i) * dt
        try:
            q_next, qd_next = step(q, qd, pd(t, q, qd))
        except SingularSchemeError as exc:
            return q, qd, i, f"an actuation singularity in the step from t = {t:.4f} s ({exc})"
        except (ValueError, np.linalg.LinAlgError) as exc:  # a non-finite torque or state
            detail = str(exc).split(", got ")[0]  # (not the non-finite values themselves)
            return (
                q,
                qd,
                i,
                f"the step from t = {t:.4f} s failed ({detail}: a non-finite torque or state)",
            )
        speed = np.abs(qd_next)
        turn = np.abs(q_next - q0)
        if speed.max() > MAX_SPEED:
            j = int(np.argmax(speed))
            return (
                q_next,
                qd_next,
                i + 1,
                (
                    f"{names[j]} at {speed[j]:.3g} rad/s at t = {t + dt:.4f} s (above {MAX_SPEED:g} rad/s)"
                ),
            )
        if turn.max() > BUCKLED:
            j = int(np.argmax(turn))
            return (
                q_next,
                qd_next,
                i + 1,
                (
                    f"the chain buckled: {names[j]} turned {math.degrees(turn[j]):.1f}° from the start "
                    f"posture at t = {t + dt:.4f} s (more than {math.degrees(BUCKLED):g}°: the "
                    "stiffness designed at θ(0) no longer holds)"
                ),
            )
        q, qd = q_next, qd_next
    return q, qd, n, ""


@dataclass(frozen=True)
class ComplianceReadouts:
    """What the panel shows in compliance mode, with units (None: not available yet)."""

    status: str  #: "running", "paused", "not stepped yet", or "diverged: why"
    design: str  #: the design's label (DESIGNS)
    title: str  #: which of 002's figures it is
    force: tuple[float, float, float]  #: f_x N, f_y N, m_z N·m (base axes, at the object's centre)
    force_source: str
    gain: str  #: the force gizmo's (GAINS)
    #: the object's displacement, as shown: dx mm, dy mm, dφ mrad (in translation dx, dy, dz mm)
    object: tuple[float, float, float]
    #: each virtual object's displacement in its frame Σ_vo at θ(0), as shown: (name, dx_vo mm
    #: along the link, dy_vo mm across it, dφ_vo mrad; in translation its dx, dy, dz mm)
    virtual: tuple[tuple[str, float, float, float], ...]
    #: each (virtual object's link, obstacle) pair's clearance (name, obstacle, mm; < 0: inside)
    clearance: tuple[tuple[str, str, float], ...]
    time_s: float
    #: simulated seconds per wall-clock second over the last WINDOW s played (None: not yet)
    real_time: float | None
    step_us: float | None  #: one PD evaluation and RK4 step, averaged likewise (µs)
    substeps: int
    dt: float
    closure_um: float
    playing: bool
    diverged: str
    messages: list[str]
    q: tuple[float, ...] = ()  #: the state shown (rad)
    space: str = "plane"

    @property
    def forces(self) -> tuple[tuple[str, str], ...]:
        """The force's components and units."""
        return FORCES[self.space]

    @property
    def shown(self) -> tuple[tuple[str, str, float], ...]:
        """The displacements' components, the units shown and the factor from SI."""
        return SHOWN[self.space]

    @property
    def collisions(self) -> list[tuple[str, str, float]]:
        return [c for c in self.clearance if c[2] < 0.0]


def design_key(design: object) -> str:
    """The run ("mpcc" or "object_only") of a design's label (:data:`DESIGNS`) or run; ValueError
    naming the labels otherwise."""
    if isinstance(design, str):
        if design in DESIGNS:
            return design
        for key, label in DESIGNS.items():
            if design == label:
                return key
    DESIGN.check(design, "design")  # raises: not a label
    raise AssertionError("unreachable")
