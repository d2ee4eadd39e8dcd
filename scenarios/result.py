"""The record of one scenario run (:class:`RunResult`), kinematic or dynamic, and its figures.

:func:`~qpctrl.scenarios.runner.run` writes it for a kinematic scenario and
:func:`~qpctrl.scenarios.dynamic.run_dynamic` for a dynamic one (the runner hands a dynamic
scenario to it); both import it from here, below both, so that the two run modules do not import
each other.
"""

from __future__ import annotations

import platform
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from .spec import Scenario

VIOLATION_TOL = 1e-9  #: a step "violates" when a position or velocity limit is exceeded by more
#: the arrays a run records, one row per step
PER_STEP = (
    "t", "q", "qdot", "task_error", "closure_position", "closure_rotation", "solve_time",
    "step_time", "iterations", "violation", "limit_margin",
)  # fmt: skip
#: the per-step figures a controller's step result gives itself (its attribute for each)
FROM_STEP = {
    "closure_position": "closure_position_error", "closure_rotation": "closure_rotation_error",
    "solve_time": "solve_time", "step_time": "step_time", "iterations": "iterations",
    "violation": "violation", "limit_margin": "limit_margin",
}  # fmt: skip


#: the figures :func:`limit_rows` makes for a whole run from its rows of q and q̇ at once
LIMIT_FIGURES = ("violation", "limit_margin")
_WITHOUT_LIMITS = {k: v for k, v in FROM_STEP.items() if k not in LIMIT_FIGURES}


def store_step(rec: dict[str, Any], k: int, res: Any, limits: bool = True) -> None:
    """Row ``k`` of ``rec`` (arrays by :data:`PER_STEP` name) from the step result ``res``'s own
    figures (:data:`FROM_STEP`): what a run and a UI recording both store. ``limits=False``: not
    the :data:`LIMIT_FIGURES` (a run makes them after its loop, :func:`limit_rows`: the same
    numbers, without a result's per-step reductions)."""
    for name, attribute in (FROM_STEP if limits else _WITHOUT_LIMITS).items():
        rec[name][k] = getattr(res, attribute)


def limit_rows(robot: Any, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of a simulated run's (q, q̇): the limit violation (the larger of a position and a
    speed excess, ≥ 0) and the position margin min(q − q_min, q_max − q), of ``robot``'s limits."""
    margin = np.minimum(q - robot.lower, robot.upper - q).min(axis=1, initial=np.inf)
    speed = (np.abs(qd) - robot.velocity_limit).max(axis=1, initial=-np.inf)
    return np.maximum(0.0, np.maximum(-margin, speed)), margin


@dataclass
class RunResult:
    """One run's trajectory (one row per completed step) and status."""

    scenario: Scenario
    solver: str
    label: str
    joint_names: list[str]
    lower: np.ndarray
    upper: np.ndarray
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    task_error: np.ndarray
    closure_position: np.ndarray
    closure_rotation: np.ndarray
    solve_time: np.ndarray
    iterations: np.ndarray
    violation: np.ndarray
    limit_margin: np.ndarray
    step_status: list[str]
    step_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    status: str = "ok"
    warnings: list[str] = field(default_factory=list)
    checks: dict[str, dict[str, Any]] = field(default_factory=dict)
    q0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    closest: dict[str, Any] = field(default_factory=dict)
    #: the stack's other terms ([[tasks]] beside the object task, [[constraints]]): per name, its
    #: kind, priority and weight, a task's final error, a half-space's least distance over the run
    stack: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: a dynamic run's actuators, the torques applied over each step (N·m, the motors' limits
    #: clipping what the computed-torque law asks), what the law asked, the effort limits, and
    #: the plant's and law's description
    torque_names: list[str] = field(default_factory=list)
    tau: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    tau_asked: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    effort: np.ndarray = field(default_factory=lambda: np.zeros(0))
    dynamics: dict[str, Any] = field(default_factory=dict)
    #: a dynamic run's joint velocity limits (rad/s, the model's), for its velocity excursions
    velocity_limit: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: a run on the MuJoCo plant ([plant] engine = "mujoco", scenarios.plant): what ran and what
    #: the plant says (metrics.json's "plant"), its per-row series (the object's error, the
    #: hands' gap, the squeeze, the actuators' torques: trajectory.npz's ``plant_<name>``) and
    #: the model it ran (MJCF: plant.xml); empty on the ideal plant
    plant: dict[str, Any] = field(default_factory=dict)
    plant_series: dict[str, np.ndarray] = field(default_factory=dict)
    plant_xml: str = ""

    @property
    def steps(self) -> int:
        return len(self.t)

    @property
    def dynamic(self) -> bool:
        return bool(self.torque_names)

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-step arrays by name (what trajectory.npz holds besides the names and limits;
        a dynamic run's ``tau`` and ``tau_asked`` too)."""
        names = PER_STEP + (("tau", "tau_asked") if self.dynamic else ())
        return {name: getattr(self, name) for name in names}

    @property
    def violations(self) -> int:
        """Steps at which a position or velocity limit is exceeded (by more than 1e-9), or not
        known to be kept (a NaN)."""
        return int(np.sum(~(self.violation <= VIOLATION_TOL)))

    @property
    def passed(self) -> bool:
        return self.status == "ok" and all(c["ok"] for c in self.checks.values())

    def failed_checks(self) -> list[str]:
        """The names of the checks that failed."""
        return [name for name, c in self.checks.items() if not c["ok"]]

    def non_finite(self) -> list[str]:
        """The recorded arrays holding a NaN or an infinity (with the first step of each)."""
        out = []
        plant = {f"plant_{k}": v for k, v in self.plant_series.items()}
        for name, values in {**self.arrays(), **plant, "q0": self.q0}.items():
            if np.issubdtype(np.asarray(values).dtype, np.floating):
                bad = ~np.isfinite(values)
                if bad.any():
                    rows = np.nonzero(bad.reshape(len(bad), -1).any(axis=1))[0] if bad.ndim else [0]
                    out.append(f"{name} (step {int(rows[0]) + 1})" if name != "q0" else name)
        return out

    def joint_margins(self) -> dict[str, float]:
        """Each joint's smallest limit margin over the run, min(q − q_min, q_max − q) (rad;
        negative: beyond a limit), the start included; a continuous joint (no position limit) has
        no entry."""
        q = np.vstack((self.q0[None, :], self.q)) if len(self.q0) else self.q
        if not len(q):
            return {}
        m = np.minimum(q - self.lower, self.upper - q).min(axis=0)
        limited = np.isfinite(self.lower) & np.isfinite(self.upper)
        return {n: float(v) for n, v, b in zip(self.joint_names, m, limited, strict=True) if b}

    def torque_ratios(self) -> dict[str, float]:
        """Each actuator's largest |τ| / τ_max the law asked over the run (a dynamic run)."""
        if not len(self.tau_asked):
            return {}
        r = (np.abs(self.tau_asked) / self.effort).max(axis=0)
        return {n: float(v) for n, v in zip(self.torque_names, r, strict=True)}

    def velocity_excursions(self) -> dict[str, Any] | None:
        """A dynamic run's joint speeds beyond the velocity limits: ``steps`` (at which some joint's
        |q̇| exceeds its limit by more than 1e-9 rad/s, or is not finite), ``max_excess_rad_s`` (the
        largest |q̇| − q̇_max, 0 when none exceeds) and, per joint that exceeds, its ``steps`` and
        ``max_excess_rad_s``. The torque QP (and the PD through it) keeps the limits; the
        computed-torque law (000 Fig. 10) does not know them. None without the limits (a run that
        did not record them)."""
        if self.velocity_limit.shape != (self.qdot.shape[-1],) or not self.steps:
            return None
        excess = np.abs(self.qdot) - self.velocity_limit
        over = ~(excess <= VIOLATION_TOL)  # a NaN counts as over
        worst = np.max(np.where(np.isnan(excess), np.inf, excess), axis=0)
        return {
            "steps": int(np.sum(over.any(axis=1))),
            "max_excess_rad_s": float(max(0.0, worst.max())),
            "joints": {
                self.joint_names[j]: {
                    "steps": int(np.sum(over[:, j])),
                    "max_excess_rad_s": float(worst[j]),
                }
                for j in np.flatnonzero(over.any(axis=0))
            },
        }

    def dynamic_metrics(self) -> dict[str, Any]:
        """A dynamic run's figures: the largest |τ|/τ_max asked, the steps with an actuator at its
        limit, the steps with an applied torque beyond it, the joint speeds beyond their limits
        (:meth:`velocity_excursions`), the final pose (task) error, the largest closure drift; and
        the plant and law."""
        ratio, at, beyond = saturation(self)
        return {
            "max_torque_ratio": ratio,
            "torque_ratios": self.torque_ratios(),
            "steps_saturated": at,
            "effort_violations": beyond,
            "velocity_excursions": self.velocity_excursions(),
            "final_pose_error": float(self.task_error[-1]) if self.steps else None,
            "max_closure_drift": {
                "position_m": float(self.closure_position.max(initial=0.0)),
                "rotation_rad": float(self.closure_rotation.max(initial=0.0)),
            },
            "dynamics": self.dynamics,
        }

    def metrics(self) -> dict[str, Any]:
        """The run's figures (JSON-ready). ``step_time_us`` is the whole control step (kinematics,
        assembly, solve, projection, integration: what a control loop pays; a dynamic run's: the
        law's step, not the simulator's), ``solve_time_us`` the QP backend's own solve within it;
        ``figures`` scenarios.stats.run_figures (tracking, settling, success, smoothness)."""
        from .stats import run_figures  # (stats imports RunResult for its annotations only)

        return {
            "scenario": self.scenario.name,
            "label": self.label,
            "solver": self.solver,
            "status": self.status,
            "passed": self.passed,
            "steps": self.steps,
            "steps_planned": self.scenario.steps,
            "final_task_error": float(self.task_error[-1]) if self.steps else None,
            "max_closure_position_error": float(self.closure_position.max(initial=0.0)),
            "max_closure_rotation_error": float(self.closure_rotation.max(initial=0.0)),
            "min_joint_limit_margin": float(self.limit_margin.min(initial=np.inf))
            if self.steps
            else None,
            "joint_margins": self.joint_margins(),
            "limit_violations": self.violations,
            "max_violation": float(self.violation.max(initial=0.0)),
            "step_time_us": _timing(self.step_time),
            "solve_time_us": _timing(self.solve_time),
            "checks": self.checks,
            "warnings": self.warnings,
            "closest": self.closest,
            **({"stack": self.stack} if self.stack else {}),
            **(self.dynamic_metrics() if self.dynamic else {}),
            **({"plant": self.plant} if self.plant else {}),
            "figures": run_figures(self),
            "versions": versions(),
        }


def _timing(seconds: np.ndarray) -> dict[str, float | None]:
    """Median, p90 and max in µs (None without steps, or without a finite time)."""
    us = np.asarray(seconds, dtype=float) * 1e6
    us = us[np.isfinite(us)]  # (a peer's run has no solve time of its own: NaN)
    if not us.size:
        return {"median": None, "p90": None, "max": None}
    return {
        "median": float(np.median(us)),
        "p90": float(np.percentile(us, 90)),
        "max": float(us.max()),
    }


def versions() -> dict[str, str]:
    import qpsolvers

    from qpctrl.version import __version__

    return {
        "qpctrl": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pinocchio": str(pin.__version__),
        "qpsolvers": str(qpsolvers.__version__),
    }


#: a torque at its limit, relative (as TorqueQP decides "effort limit")
AT_LIMIT = 1e-9


def saturation(result: RunResult) -> tuple[float, int, int]:
    """(the largest |τ| / τ_max the law asked, the steps with an actuator at its limit, the steps
    with an applied torque beyond one)."""
    if not len(result.tau):
        return 0.0, 0, 0
    ratio = float((np.abs(result.tau_asked) / result.effort).max())
    applied = np.abs(result.tau) / result.effort
    at = int(np.sum(np.any(applied >= 1.0 - AT_LIMIT, axis=1)))
    beyond = int(np.sum(np.any(applied > 1.0 + AT_LIMIT, axis=1)))
    return ratio, at, beyond
