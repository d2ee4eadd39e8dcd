"""Simulation of the closed chain under the actuators' torques (000 §4.3's direct model, integrated).

**Integrator**: classical fourth-order Runge-Kutta on the state (q, q̇) of every joint, the torques
held over each step (zero-order hold: τ_a(t_k, q_k, q̇_k) commanded at the step's start, as a
digital controller does). Each of the four stages is the direct model of
:class:`~qpctrl.dynamics.ClosedLoopDynamics`: q̈ = S q̈_a + c with M_a q̈_a = τ_a − Sᵀ(A_tr c + H_tr).

**Closure stabilisation**: Baumgarte's terms in the closure at acceleration level (eq. 13 of 000),

    J_c q̈ + J̇_c q̇ = −2ω (J_c q̇) − ω² e,   e = [p_A − p_B; log₃(R_A R_Bᵀ)],

a critically damped correction of the drift at ``baumgarte`` = ω rad/s (default 20; 0 integrates eq.
13 as it is). On the closed chain (e = 0, J_c q̇ = 0) these terms vanish and the model is exactly
§4.3's; off it, they pull the state back without a projection step, so q and q̇ stay smooth and the
RK4 step stays one-step (no Newton iterations).

A non-finite state or torque, a joint speed above ``max_speed``, a closure error above ``max_drift``,
a :class:`~qpctrl.errors.QpctrlError` from the torque function (a controller's solver failing), a
``stop()`` that returns True or a Ctrl-C stops the run with a status; what was computed until then
is kept.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from qpctrl.checks import MAX_STEPS, Range, check_vector, shorten
from qpctrl.errors import QpctrlError, SingularSchemeError
from qpctrl.kinematics import Partition
from qpctrl.models import Robot

from .closed_loop import ClosedLoopDynamics

DURATION = Range(0.0, low_open=True, unit="s", meaning="how long to simulate")
DT = Range(0.0, 1.0, low_open=True, unit="s", meaning="the integration step")
BAUMGARTE = Range(0.0, unit="rad/s", meaning="Baumgarte's ω: the closure drift decays as e^(−ωt)")
MAX_SPEED = Range(0.0, low_open=True, unit="rad/s", meaning="a joint speed that stops the run")
MAX_DRIFT = Range(0.0, low_open=True, unit="m, rad", meaning="a closure error that stops the run")
#: q0's largest closure error (m and rad) and qd0's largest ‖J_c q̇‖ relative to max(1, ‖q̇‖)
CLOSED_TOL = 1e-6

Torque = Callable[[float, np.ndarray, np.ndarray], object]


@dataclass(frozen=True)
class SimulationRecord:
    """One run of :func:`simulate`, one row per sample t_k = k dt (k = 0 … ``steps``).

    ``t`` (s), ``q`` and ``qd`` (every joint), ``tau`` (the actuators' torques commanded at t_k and
    held over the next step; the last row is the command at the final state), ``kinetic``,
    ``potential`` and ``energy`` (J), the closure drift ``drift_position`` (m, ‖p_A − p_B‖),
    ``drift_rotation`` (rad, ‖log₃(R_A R_Bᵀ)‖) and ``drift_velocity`` (‖J_c q̇‖, m/s and rad/s on
    the loop's rows). ``status`` is ``"completed"``, ``"non-finite"`` (a NaN or inf state or
    torque), ``"diverged"`` (a speed above max_speed or a drift above max_drift: the row that
    showed it is the last), ``"singular"`` (the scheme met an actuation singularity), ``"failed"``
    (the torque function raised a QpctrlError) or ``"interrupted"`` (``stop()`` or a Ctrl-C);
    ``message`` says what happened and when.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    kinetic: np.ndarray
    potential: np.ndarray
    energy: np.ndarray
    drift_position: np.ndarray
    drift_rotation: np.ndarray
    drift_velocity: np.ndarray
    status: str
    message: str
    dt: float
    integrator: str
    stabilisation: str
    __json_extra__ = ("steps",)

    @property
    def steps(self) -> int:
        """The steps integrated (samples − 1)."""
        return max(0, len(self.t) - 1)


def _dynamics(dynamics: object, actuated: object) -> ClosedLoopDynamics:
    if isinstance(dynamics, ClosedLoopDynamics):
        if actuated is not None:
            raise ValueError(
                "actuated: the scheme is the ClosedLoopDynamics' own; give it there, not here"
            )
        return dynamics
    if isinstance(dynamics, Robot):
        scheme = actuated if actuated is not None else dynamics.facts.default_scheme
        if scheme is None:
            raise ValueError(
                f"actuated: {dynamics.name!r} declares no default actuation scheme; give "
                f"actuated=[...] (joint names or 1-based numbers)"
            )
        if not isinstance(scheme, (Partition, Sequence)):
            raise ValueError(
                f"actuated: expected a list of joint names or 1-based joint numbers, got "
                f"{shorten(scheme)}"
            )
        return ClosedLoopDynamics(dynamics, scheme)
    raise ValueError(f"dynamics: expected a ClosedLoopDynamics or a Robot, got {shorten(dynamics)}")


def simulate(
    dynamics: ClosedLoopDynamics | Robot,
    q0: np.ndarray,
    qd0: np.ndarray,
    torque: Torque | np.ndarray | Sequence[float],
    duration: float,
    dt: float = 1e-3,
    *,
    actuated: Sequence[str | int] | Partition | None = None,
    baumgarte: float = 20.0,
    max_speed: float = 1e3,
    max_drift: float = 1e-3,
    stop: Callable[[], bool] | None = None,
) -> SimulationRecord:
    """Integrate the closed chain from (q0, q̇0) for ``duration`` s under ``torque`` (see the module
    docstring: RK4 on (q, q̇), Baumgarte's stabilisation of the closure).

    Args:
        dynamics: a :class:`ClosedLoopDynamics`, or a Robot (with ``actuated=``, or its declared
            default scheme; the object and gravity then ClosedLoopDynamics' defaults).
        q0: a closed configuration (its closure error within 1e-6 m and rad).
        qd0: a closed-loop velocity, J_c q̇0 = 0 (within 1e-6·max(1, ‖q̇0‖)); e.g.
            ``dynamics.velocity(q0, qd_a)``.
        torque: the actuators' torques τ_a (N·m, in the scheme's order): a function
            ``torque(t, q, qd)`` called once a step (zero-order hold), or one constant vector.
        duration: s, rounded to a whole number of steps of ``dt``.
        dt: the step (s).
        baumgarte: ω (rad/s) of the stabilisation, ≤ 1/dt (0: none).
        max_speed: a joint speed (rad/s) that stops the run as diverged.
        max_drift: a closure error (m or rad) that stops the run as diverged.
        stop: called before each sample; True ends the run as "interrupted". Without it a
            KeyboardInterrupt ends the run the same way (with it, a KeyboardInterrupt goes through:
            the caller's second Ctrl-C).
    """
    dyn = _dynamics(dynamics, actuated)
    nq, n = dyn.nq, dyn.n
    span = DURATION.check(duration, "duration")
    h = DT.check(dt, "dt")
    omega = BAUMGARTE.check(baumgarte, "baumgarte")
    if omega * h > 1.0:
        raise ValueError(
            f"baumgarte: expected at most 1/dt = {1.0 / h:g} rad/s (RK4 resolves e^(−ωt) only "
            f"when ω dt ≤ 1), got {omega:g}"
        )
    speed_limit = MAX_SPEED.check(max_speed, "max_speed")
    drift_limit = MAX_DRIFT.check(max_drift, "max_drift")
    steps = max(1, round(span / h))
    if steps > MAX_STEPS:
        raise ValueError(
            f"duration: {span:g} s at dt = {h:g} s is {steps} steps, more than {MAX_STEPS}"
        )
    tree, place = dyn.tree, np.argsort(dyn.tree)  # the state is integrated in the tree's order
    q = check_vector(q0, (nq,), "q0")[tree]
    v = check_vector(qd0, (nq,), "qd0")[tree]
    constant: np.ndarray | None = None
    if not callable(torque):
        constant = check_vector(torque, (n,), "torque")
    _check_closed(dyn, q, v)

    kp, kd = omega * omega, 2.0 * omega
    K = steps + 1
    t_rec, kin, pot = np.zeros(K), np.zeros(K), np.zeros(K)
    q_rec, v_rec, tau_rec = np.zeros((K, nq)), np.zeros((K, nq)), np.zeros((K, n))
    d_pos, d_rot, d_vel = np.zeros(K), np.zeros(K), np.zeros(K)
    a1 = np.zeros(nq)
    qs, vs = np.zeros(nq), np.zeros(nq)
    rk4 = _RK4(dyn, h, kp, kd)
    status, message = "completed", f"{steps} steps of {h:g} s"
    recorded = 0
    stage = dyn._stage
    lin = dyn.rows < 3
    t = 0.0
    try:
        for k in range(K):
            t = k * h
            if stop is not None and stop():
                status, message = "interrupted", f"stopped at t = {t:g} s"
                break
            if constant is None:
                assert callable(torque)
                try:
                    tau = np.asarray(torque(t, q[place], v[place]), dtype=float)
                except QpctrlError as exc:
                    status, message = "failed", f"at t = {t:g} s: {type(exc).__name__}: {exc}"
                    break
                if tau.shape != (n,):
                    raise ValueError(
                        f"torque: the function returned shape {tau.shape} at t = {t:g} s, expected "
                        f"({n},) (the scheme {dyn.label}'s torques)"
                    )
                if not math.isfinite(float(tau.sum())):
                    status = "non-finite"
                    message = f"torque(t = {t:g} s) returned {shorten(tau.tolist())}"
                    break
            else:
                tau = constant
            try:
                stage(q, v, tau, kp, kd, a1)  # also the sample's M, placements and J_c
            except SingularSchemeError as exc:
                status, message = "singular", f"at t = {t:g} s: {exc}"
                break
            e = dyn._closure_error()
            t_rec[k] = t
            q_rec[k], v_rec[k], tau_rec[k] = q, v, tau
            kin[k] = 0.5 * float(v @ (dyn._M @ v))
            pot[k] = dyn._potential()  # (at the stage's state)
            d_pos[k] = float(np.linalg.norm(e[lin]))
            d_rot[k] = float(np.linalg.norm(e[~lin]))
            d_vel[k] = float(np.linalg.norm(dyn._J_c @ v))
            recorded = k + 1
            fastest = float(np.abs(v).max())
            if fastest > speed_limit or max(d_pos[k], d_rot[k]) > drift_limit:
                status = "diverged"
                message = (
                    f"at t = {t:g} s: joint speed {fastest:.3g} rad/s (max_speed {speed_limit:g}), "
                    f"closure drift {d_pos[k]:.3g} m / {d_rot[k]:.3g} rad (max_drift {drift_limit:g})"
                )
                break
            if k == steps:
                break
            try:
                rk4.finish(q, v, tau, a1, qs, vs)  # k1 = (v, a1) was the sample's
            except SingularSchemeError as exc:
                status, message = "singular", f"in the step from t = {t:g} s: {exc}"
                break
            except (ValueError, np.linalg.LinAlgError) as exc:  # a non-finite intermediate state
                if not rk4.finite():
                    status, message = "non-finite", f"in the step from t = {t:g} s: {exc}"
                    break
                raise
            if not (math.isfinite(float(qs.sum())) and math.isfinite(float(vs.sum()))):
                status = "non-finite"
                message = f"the state became non-finite in the step from t = {t:g} s"
                break
            q, qs = qs, q
            v, vs = vs, v
    except KeyboardInterrupt:  # rows are recorded whole: the record ends at the last
        if stop is not None:  # (with stop(): the caller's second Ctrl-C, which goes through)
            raise
        status, message = "interrupted", f"Ctrl-C in the step from t = {t:g} s"
    stabilisation = (
        f"Baumgarte, ω = {omega:g} rad/s (k_p = ω², k_d = 2ω)" if omega > 0.0 else "none"
    )
    r = slice(0, recorded)
    return SimulationRecord(
        t=t_rec[r].copy(),
        q=q_rec[r][:, place],
        qd=v_rec[r][:, place],
        tau=tau_rec[r].copy(),
        kinetic=kin[r].copy(),
        potential=pot[r].copy(),
        energy=kin[r] + pot[r],
        drift_position=d_pos[r].copy(),
        drift_rotation=d_rot[r].copy(),
        drift_velocity=d_vel[r].copy(),
        status=status,
        message=message,
        dt=h,
        integrator="RK4 on (q, q̇), torque held over each step",
        stabilisation=stabilisation,
    )


class _RK4:
    """Classical RK4 on (q, q̇) under a held τ, the stages :meth:`ClosedLoopDynamics._stage` with
    Baumgarte's terms, in the tree's order; work arrays allocated once."""

    def __init__(self, dyn: ClosedLoopDynamics, h: float, kp: float, kd: float) -> None:
        self.stage, self.h, self.kp, self.kd = dyn._stage, h, kp, kd
        nq = dyn.nq
        self.a2, self.a3, self.a4 = (np.zeros(nq) for _ in range(3))
        self.v2, self.v3, self.v4 = (np.zeros(nq) for _ in range(3))
        self.qs = np.zeros(nq)

    def finish(
        self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, a1: np.ndarray,
        q_out: np.ndarray, v_out: np.ndarray,
    ) -> None:  # fmt: skip
        """The step from (q, v) given k1 = (v, a1): the new state into (q_out, v_out)."""
        stage, h, kp, kd = self.stage, self.h, self.kp, self.kd
        a2, a3, a4, v2, v3, v4, qs = self.a2, self.a3, self.a4, self.v2, self.v3, self.v4, self.qs
        np.multiply(v, 0.5 * h, out=qs)
        qs += q
        np.multiply(a1, 0.5 * h, out=v2)
        v2 += v
        stage(qs, v2, tau, kp, kd, a2)
        np.multiply(v2, 0.5 * h, out=qs)
        qs += q
        np.multiply(a2, 0.5 * h, out=v3)
        v3 += v
        stage(qs, v3, tau, kp, kd, a3)
        np.multiply(v3, h, out=qs)
        qs += q
        np.multiply(a3, h, out=v4)
        v4 += v
        stage(qs, v4, tau, kp, kd, a4)
        # q += h/6 (v + 2 v2 + 2 v3 + v4), q̇ += h/6 (a1 + 2 a2 + 2 a3 + a4)
        v2 += v3
        v2 *= 2.0
        v2 += v
        v2 += v4
        a2 += a3
        a2 *= 2.0
        a2 += a1
        a2 += a4
        q_out[:] = q
        q_out += (h / 6.0) * v2
        v_out[:] = v
        v_out += (h / 6.0) * a2

    def finite(self) -> bool:
        """Whether the last stages' states were finite."""
        return bool(np.all(np.isfinite(self.qs)) and np.all(np.isfinite(self.v4)))


class Integrator:
    """:func:`simulate`'s step, one at a time, for a loop that steps the plant itself (the browser
    UI): ``step(q, qd, tau_a)`` returns the state ``dt`` later (RK4, Baumgarte at ``baumgarte``
    rad/s), in the robot's joint order. A non-finite state raises ValueError; an actuation
    singularity SingularSchemeError."""

    def __init__(self, dynamics: ClosedLoopDynamics, dt: float = 1e-3, baumgarte: float = 20.0):
        if not isinstance(dynamics, ClosedLoopDynamics):
            raise ValueError(f"dynamics: expected a ClosedLoopDynamics, got {shorten(dynamics)}")
        self.dynamics = dynamics
        self.dt = DT.check(dt, "dt")
        omega = BAUMGARTE.check(baumgarte, "baumgarte")
        if omega * self.dt > 1.0:
            raise ValueError(
                f"baumgarte: expected at most 1/dt = {1.0 / self.dt:g} rad/s, got {omega:g}"
            )
        self._rk4 = _RK4(dynamics, self.dt, omega * omega, 2.0 * omega)
        self._tree, self._place = dynamics.tree, np.argsort(dynamics.tree)
        nq = dynamics.nq
        self._a1, self._q, self._v = np.zeros(nq), np.zeros(nq), np.zeros(nq)

    def step(
        self, q: np.ndarray, qd: np.ndarray, tau_a: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        dyn, rk4 = self.dynamics, self._rk4
        tau = check_vector(tau_a, (dyn.n,), "tau_a")
        qt = check_vector(q, (dyn.nq,), "q")[self._tree]
        vt = check_vector(qd, (dyn.nq,), "qd")[self._tree]
        rk4.stage(qt, vt, tau, rk4.kp, rk4.kd, self._a1)
        rk4.finish(qt, vt, tau, self._a1, self._q, self._v)
        if not (np.all(np.isfinite(self._q)) and np.all(np.isfinite(self._v))):
            raise ValueError(f"the state became non-finite in a step of {self.dt:g} s")
        return self._q[self._place].copy(), self._v[self._place].copy()


def _check_closed(dyn: ClosedLoopDynamics, q: np.ndarray, v: np.ndarray) -> None:
    """q0 closes the loop and qd0 is a closed-loop velocity (both in the tree's order), else
    ValueError naming them."""
    dyn._kinematics(q, v)
    e = dyn._closure_error()
    lin = dyn.rows < 3
    dist, angle = float(np.linalg.norm(e[lin])), float(np.linalg.norm(e[~lin]))
    if dist > CLOSED_TOL or angle > CLOSED_TOL:
        raise ValueError(
            f"q0: expected a closed configuration (the loop frames within {CLOSED_TOL:g} m and "
            f"rad), got one {dist:.3g} m and {angle:.3g} rad apart; close it first "
            f"(ClosedChain.close)"
        )
    drift = float(np.linalg.norm(dyn._J_c @ v))
    if drift > CLOSED_TOL * max(1.0, float(np.linalg.norm(v))):
        raise ValueError(
            f"qd0: expected a closed-loop velocity (J_c q̇ = 0), got ‖J_c q̇‖ = {drift:.3g}; "
            f"take qd0 = dynamics.velocity(q0, qd_a)"
        )
