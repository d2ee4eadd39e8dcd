"""The loop closure V_rel = 0 (000 eq. 7, 28-33) with correction of the position-level error."""

from __future__ import annotations

from typing import Any

import numpy as np

from qpctrl.checks import Range, check_positive
from qpctrl.kinematics import ClosedChain
from qpctrl.kinematics.loops import reach
from qpctrl.models import Robot
from qpctrl.priority import Prioritised, Priority, setting

from .base import Constraint

#: the loop closure's gain: the fraction of the closure error corrected per step (> 0: a loop
#: that is not corrected drifts open)
CLOSURE_GAIN = Range(
    0.0, 1.0, low_open=True, meaning="the fraction of the closure error corrected per step"
)
#: the projection's Newton steps at most (0: no projection)
CORRECTIONS = Range(0, 100, integer=True)
#: rad, rad²: the most ``check_step`` and ``check_change`` (the NAO's; a larger robot gets smaller
#: ones, below)
CHECK_STEP = 0.01
CHECK_CHANGE = 2.5e-6
#: m: ``check_step`` × the robot's reach (:func:`~qpctrl.kinematics.loops.reach`): a step that moves
#: the hand by more than about this is projected. m·rad²: ``check_change`` × the reach. The NAO's
#: values (0.01 rad, 2.5e-6 rad² at 0.221 m) kept as lengths, so that a larger robot's closure
#: error stays as small in metres: within 1e-7 m on 5 cm moves in 1 s of TALOS, Baxter, Romeo, iCub
#: and two Pandas (docs/reliability.md), where the NAO's rad values left 1.0-2.1e-7 m
STEP_PER_REACH = 2.22e-3
CHANGE_PER_REACH = 5.6e-7


class _Memory:
    """The closure's memory of the last step (the q it produced) in Python."""

    __slots__ = ("q_next",)

    def __init__(self) -> None:
        self.q_next: np.ndarray | None = None


class LoopClosure(Constraint):
    """J_c q̇ = −(gain / dt) e_c − d/dt: V_rel = 0 plus the correction of the closure error (eq. 3).

    J_c = ⁰J₁₁ − ⁰J₁₀ (the relative twist, ``V_rel = −J_c q̇``), e_c = [p_A − p_B; R_B log₃(R_Bᵀ R_A)]
    the closure error in frame-0 axes. Integrating q̇ over dt adds a second-order drift d ≈ ½ dt² J̇_c q̇
    each step (about 1e-6 m on the benchmark). With ``drift_compensation`` the drift seen over the last
    step (the error found minus the error the last step's J_c q̇ predicted) is fed forward, so the
    error left after a step is the change of the drift from one step to the next, O(dt³):
    e_{k+1} = (1 − gain) e_k + d_k − d_{k−1}. The compensation resets when q does not continue from
    the last step's result.

    Fast steps (‖q̇‖ dt > ``check_step`` rad) leave a third-order error that no drift model catches
    (1.6e-4 m at 0.19 rad a step on the NAO); a step whose drift differs from the last one's, as
    ‖q̇ dt‖ ‖Δq̇ dt‖ > ``check_change`` (rad², Δq̇ the change of q̇ from the last step) estimates it,
    leaves an error the compensation mispredicts (2e-6 m seen at dt = 0.02 s; ``check_change``
    defaults to :data:`CHANGE_PER_REACH` over the robot's reach, at most the NAO's 2.5e-6, so that
    a larger robot's error stays as small in metres); and so may a step
    after a jump of q̇ (the drift model of :meth:`refine` starts from the first solve's q̇). On such
    steps the controller projects the
    step's end back onto the closure, as the geometric constraint (000 eq. 3) is solved by Newton's
    method: with m = e(q_next) − (1 − gain) e (what the step misses of the error it aims at, m and
    rad) and while |m| > ``tolerance``, q_next += δ with δ = argmin ‖δ‖² subject to
    J_c(q_next) δ = −m, the hard tasks' rows J δ = 0 and the step's own bounds and rows (q_next + δ
    keeps the position limits, the velocity bounds and the half-spaces); a δ that is infeasible
    with the hard tasks' rows, or does not reduce |m|, is replaced by the one without them. At most
    ``max_corrections`` steps (0 turns it off); QP backends only (``"reference"`` is the paper's
    law, as published).

    Hard (an equality) by default; ``priority="soft"`` makes it the cost ``weight`` ·
    ‖J_c q̇ − rhs‖², like any term (:mod:`qpctrl.priority`). ``error`` is the closure error
    [p_A − p_B; log₃(R_A R_Bᵀ)] (m, rad; frame-0 axes) found by the last step.
    """

    kind = "equality"
    unit = "m/s, rad/s"
    error_dim = 6

    def __init__(
        self,
        robot: Robot,
        gain: float = 1.0,
        priority: Priority = "hard",
        weight: float | np.ndarray = 1e4,
        drift_compensation: bool = True,
        name: str = "loop_closure",
        check_step: float | None = None,
        check_change: float | None = None,
        tolerance: float = 1e-8,
        max_corrections: int = 6,
    ) -> None:
        robot.loop_frames  # noqa: B018  (raises for an open chain)
        self.dim = len(robot.loop_rows)
        super().__init__(name, priority, weight)
        self.gain = CLOSURE_GAIN.check(gain, f"{name}.gain")
        self.drift_compensation = bool(drift_compensation)
        self._rows = np.array(robot.loop_rows, dtype=int)
        self._all_rows = self.dim == 6
        self._predicted = np.zeros(self.dim)  # (error the last step's motion should leave) / dt
        self._C = np.zeros((self.dim, robot.nq))
        self._scaled = np.zeros(self.dim)
        self._last_qdot = np.zeros(robot.nq)  # at rest before the first step
        self._continuing = False
        self.jump = 0.05  #: rad/s: a q̇ change beyond this triggers :meth:`refine`
        size = reach(robot) if check_step is None or check_change is None else 0.0
        if check_step is None:  # derived from the robot's size (STEP_PER_REACH)
            check_step = min(CHECK_STEP, STEP_PER_REACH / size)
        self.check_step = check_positive(check_step, f"{name}.check_step")
        self.tolerance = check_positive(tolerance, f"{name}.tolerance")
        self.max_corrections = int(CORRECTIONS.check(max_corrections, f"{name}.max_corrections"))
        if check_change is None:  # derived from the robot's size (CHANGE_PER_REACH)
            check_change = min(CHECK_CHANGE, CHANGE_PER_REACH / size)
        self.check_change = check_positive(check_change, f"{name}.check_change")
        self.change2 = 0.0  #: ‖q̇ − q̇_last‖² (rad²/s²) found by the last :meth:`needs_refinement`
        self._next_error = np.zeros(6)
        #: what the last step left: the q it produced, as ``memory.q_next`` (a compiled step's
        #: typed ``_step.ClosureMemory`` once one runs it, see :meth:`use_memory`)
        self.memory: Any = _Memory()
        self._rhs: np.ndarray | None = None
        self._refined = False  # this step's rows were rewritten by the drift model

    def error_parts(self) -> list[tuple[str, slice, str]]:
        """The closure error's parts: position (m) and rotation (rad)."""
        return [("position", slice(0, 3), "m"), ("rotation", slice(3, 6), "rad")]

    # the settings a compiled step holds: a change tells it to read them again
    gain = setting("gain")
    """k_c: the fraction of the position-level closure error corrected per step."""
    drift_compensation = setting("drift_compensation")
    """Whether the last step's second-order drift is fed forward into this step's rows."""
    jump = setting("jump")
    """The change of q̇ (per step, rad) beyond which a step counts as a jump and the drift is modelled anew."""
    check_change = setting("check_change")
    """The threshold on ‖q̇ dt‖‖Δq̇ dt‖ (rad²) beyond which the step's real closure error is computed and projected."""
    max_corrections = setting("max_corrections")
    """The most Newton projections of a step's end onto the closure."""

    def rows(
        self, chain: ClosedChain, dt: float, C: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> None:
        """Write the equality rows J_c q̇ = −(k_c/dt) e_c − drift (eq. 6-7 of 000, with the drift fed forward)."""
        chain.closure_error_fast(self.error)
        e = self.error if self._all_rows else self.error[self._rows]
        chain.write_J_c(C)
        self._C = C
        self._continuing = (
            self.drift_compensation
            and self._q_next is not None
            and (self._q_next is chain.q or bool((self._q_next == chain.q).all()))
        )
        if self._continuing:
            # rhs = −(gain/dt) e − (e − e_predicted)/dt, with _predicted holding e_predicted/dt
            np.multiply(e, -(self.gain + 1.0) / dt, out=lower)
            lower += self._predicted
        else:
            np.multiply(e, -self.gain / dt, out=lower)
        if upper is not lower:
            upper[:] = lower
        self._rhs = lower
        self._refined = False

    def after_solve(self, chain: ClosedChain, qdot: np.ndarray, dt: float) -> bool:
        """When q̇ jumped (:meth:`needs_refinement`), model this step's drift (:meth:`refine`) and
        ask for a second solve (a hard closure only: a soft one is a cost)."""
        if not self.hard or not self.needs_refinement(qdot):
            return False
        self.refine(chain, qdot.copy(), dt)
        self._refined = True
        return True

    def needs_projection(self, speed2: float, dt: float) -> bool:
        """A fast step (‖q̇‖ dt > ``check_step``), a change of drift (‖q̇ dt‖ ‖Δq̇ dt‖ >
        ``check_change``) or a step whose drift was modelled: check the closure it leaves."""
        dt2 = dt * dt
        return bool(
            self.hard
            and self.max_corrections
            and (
                self._refined
                or speed2 * dt2 > self.check_step2
                or speed2 * self.change2 * dt2 * dt2 > self.check_change**2
            )
        )

    def needs_refinement(self, qdot: np.ndarray) -> bool:
        """True when q̇ jumped from the last step's by more than ``jump`` (rad/s, any joint): the drift
        measured over the last step then mispredicts this one's, and :meth:`refine` models it."""
        if not self.drift_compensation:
            self.change2 = 0.0
            return False
        d = qdot - self._last_qdot
        self.change2 = change2 = float(d.dot(d))
        return change2 > self.jump * self.jump

    def refine(self, chain: ClosedChain, qdot: np.ndarray, dt: float) -> None:
        """Replace the measured drift by the modelled one for this q̇: ½ dt² J̇_c q̇ (eq. 13's term,
        one extra pinocchio pass), so the right-hand side is −(gain/dt) e − ½ dt J̇_c q̇."""
        assert self._rhs is not None
        e = self.error if self._all_rows else self.error[self._rows]
        bias = chain.acceleration_term_unchecked(chain.q, qdot)
        np.multiply(e, -self.gain / dt, out=self._rhs)
        self._rhs -= (0.5 * dt) * bias

    def after_step(
        self, chain: ClosedChain, qdot: np.ndarray, dt: float, q_next: np.ndarray
    ) -> None:
        """Record the error this step's motion predicts for the next one (drift compensation):
        e_predicted / dt = e / dt + J_c q̇."""
        if not self.drift_compensation:
            return
        e = self.error if self._all_rows else self.error[self._rows]
        self._C.dot(qdot, out=self._predicted)
        np.multiply(e, 1.0 / dt, out=self._scaled)
        self._predicted += self._scaled
        self._q_next = q_next
        self._last_qdot[:] = qdot  # a buffer of its own (the compiled step reads it in place)

    @property
    def check_step(self) -> float:
        """rad: the controller checks the closure a step leaves when ‖q̇‖ dt exceeds this."""
        return self._check_step

    @check_step.setter
    def check_step(self, value: float) -> None:
        self._check_step = check_positive(value, f"{self.name}.check_step")
        Prioritised.parameters += 1
        self.check_step2 = self._check_step**2  #: its square, compared with ‖q̇‖² dt²

    def miss(self, chain: ClosedChain, q_next: np.ndarray, J_c: np.ndarray) -> np.ndarray:
        """e(q_next) − (1 − gain) e on the loop's rows: what the step to ``q_next`` misses of the
        error it aims at; J_c at ``q_next`` is written into ``J_c`` (one kinematics pass)."""
        e_next = self._next_error
        chain.closure_at(q_next, e_next, J_c)
        e_next -= (1.0 - self.gain) * self.error
        return e_next if self._all_rows else e_next[self._rows]

    def reset(self) -> None:
        """Forget the drift estimate (e.g. after a jump in q)."""
        self._q_next = None
        self._last_qdot[:] = 0.0
        self._refined = False

    # -- the compiled step (qpctrl.control.compiled) ------------------------------------------------
    @property
    def _q_next(self) -> np.ndarray | None:
        """The q the last step produced (None: none), kept in :attr:`memory`."""
        return self.memory.q_next

    @_q_next.setter
    def _q_next(self, value: np.ndarray | None) -> None:
        self.memory.q_next = value

    def use_memory(self, memory: Any) -> Any:
        """Keep the last step's q in ``memory`` (an object with a ``q_next`` field holding this
        one's: a compiled step's, read and written in place); returns it."""
        memory.q_next = self.memory.q_next
        self.memory = memory
        return memory

    def use_rows(self, C: np.ndarray, rhs: np.ndarray) -> None:
        """The block of the QP a compiled step fills for it (its C and right-hand side): the views
        :meth:`rows` would set, which :meth:`after_step` and :meth:`refine` read."""
        self._C = C
        self._rhs = rhs

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step: the loop's rows, its error, the drift it predicts and
        the last q̇ (read and written in place), and its settings (the C and b of its block are
        the layout's)."""
        return ctx.step.ClosureRecord(
            hard=bool(self.hard), rows=[int(r) for r in self._rows], error=self.error,
            predicted=self._predicted, last_qdot=self._last_qdot,
            drift_compensation=bool(self.drift_compensation), gain=float(self.gain),
            jump=float(self.jump), check_step2=float(self.check_step2),
            check_change=float(self.check_change), max_corrections=int(self.max_corrections),
        )  # fmt: skip

    def residual(self, chain: ClosedChain, qdot: np.ndarray, dt: float) -> float:
        """|J_c q̇ − rhs|_∞ for this step's right-hand side."""
        rhs = self._rhs if self._rhs is not None else -self.gain / dt * self.error[self._rows]
        return float(np.max(np.abs(chain.J_c @ qdot - rhs)))

    @property
    def position_error(self) -> float:
        """Distance between the two loop frames' origins (m) at the last step."""
        return float(np.linalg.norm(self.error[:3]))

    @property
    def rotation_error(self) -> float:
        """Angle between the two loop frames (rad) at the last step."""
        return float(np.linalg.norm(self.error[3:]))
