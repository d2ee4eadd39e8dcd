"""The loop closure V_rel = 0 (000 eq. 7, 28-33) with correction of the position-level error."""

from __future__ import annotations

import numpy as np

from qpctrl.checks import check_positive
from qpctrl.closed_chain import ClosedChain
from qpctrl.models import Robot

from .base import Constraint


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
    leaves an error the compensation mispredicts (2e-6 m seen at dt = 0.02 s); and so may a step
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

    Hard (an equality) by default; ``hard=False`` makes it the cost ``weight`` · ‖J_c q̇ − rhs‖².
    """

    kind = "equality"

    def __init__(
        self,
        robot: Robot,
        gain: float = 1.0,
        hard: bool = True,
        weight: float = 1e4,
        drift_compensation: bool = True,
        name: str = "loop_closure",
        check_step: float = 0.01,
        check_change: float = 2.5e-6,
        tolerance: float = 1e-8,
        max_corrections: int = 3,
    ) -> None:
        super().__init__(name)
        robot.loop_frames  # noqa: B018  (raises for an open chain)
        self.dim = len(robot.loop_rows)
        self.gain = check_positive(gain, f"{name}.gain", upper=1.0)
        self.hard = bool(hard)
        self.weight = check_positive(weight, f"{name}.weight")
        self.error = np.zeros(6)  #: the closure error found by the last step, frame-0 axes
        self.drift_compensation = bool(drift_compensation)
        self._rows = np.array(robot.loop_rows, dtype=int)
        self._all_rows = self.dim == 6
        self._predicted = np.zeros(self.dim)  # (error the last step's motion should leave) / dt
        self._C = np.zeros((self.dim, robot.nq))
        self._scaled = np.zeros(self.dim)
        self._last_qdot = np.zeros(robot.nq)  # at rest before the first step
        self._continuing = False
        self.jump = 0.05  #: rad/s: a q̇ change beyond this triggers :meth:`refine`
        self.check_step = check_step
        self.tolerance = check_positive(tolerance, f"{name}.tolerance")
        if (
            isinstance(max_corrections, bool)
            or not isinstance(max_corrections, int)
            or max_corrections < 0
        ):
            raise ValueError(
                f"{name}.max_corrections: expected an integer ≥ 0, got {max_corrections!r}"
            )
        self.max_corrections = max_corrections
        self.check_change = check_positive(check_change, f"{name}.check_change")
        self.change2 = 0.0  #: ‖q̇ − q̇_last‖² (rad²/s²) found by the last :meth:`needs_refinement`
        self._next_error = np.zeros(6)
        self._q_next: np.ndarray | None = None  # q the last step produced
        self._rhs: np.ndarray | None = None

    def rows(
        self, chain: ClosedChain, dt: float, C: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> None:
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
        self._last_qdot = qdot

    @property
    def check_step(self) -> float:
        """rad: the controller checks the closure a step leaves when ‖q̇‖ dt exceeds this."""
        return self._check_step

    @check_step.setter
    def check_step(self, value: float) -> None:
        self._check_step = check_positive(value, f"{self.name}.check_step")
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
        self._last_qdot = np.zeros_like(self._last_qdot)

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
