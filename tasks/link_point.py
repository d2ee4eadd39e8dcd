"""Whole-arm points: a point on any link (an elbow, say) with a position target."""

from __future__ import annotations

from typing import Any, Unpack, cast

import numpy as np

from qpctrl.checks import in_place
from qpctrl.kinematics import ClosedChain, LinkPoint
from qpctrl.priority import Priority
from qpctrl.terms import (
    LENGTH,
    REQUIRED,
    BuildContext,
    Built,
    Field,
    TermKind,
    TermSpec,
    check_text,
    check_vector3,
    frame_of,
    register,
)

from .base import GAIN, LM_DAMPING, SR_DAMPING, SR_DAMPING_RANGE, Task, TaskOptions
from .target import PointTarget


class LinkPointTask(PointTarget, Task):
    """A point on a link (an elbow, say) follows a position target: e = p_ref − p, J = ⁰J_p."""

    dim = 3
    unit = "m"

    def __init__(
        self,
        point: LinkPoint,
        target: np.ndarray | None = None,
        name: str | None = None,
        **options: Unpack[TaskOptions],
    ) -> None:
        super().__init__(name or f"{point.frame}_point", **options)
        self.point = point
        self.target = np.zeros(3) if target is None else target  # (checked, copied)
        self._held = np.zeros(1)  # 1 once it has a target (a compiled step reads it in place)
        self._has_target = target is not None
        self.target_velocity = np.zeros(3)

    # read in place by a compiled step: assigning them copies into them
    target = in_place("target", 3)
    """The point's target position (m, frame-0 axes; assigning copies in place)."""
    target_velocity = in_place("target_velocity", 3)
    """The target's feed-forward velocity (m/s, frame-0 axes; assigning copies in place)."""

    def set_target(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Target position (m) and feed-forward velocity (m/s, default 0), frame-0 axes."""
        self.target = position  # (checked and copied in place)
        if velocity is None:
            self.target_velocity[:] = 0.0
        else:
            self.target_velocity = velocity
        self._has_target = True

    # (its target interface: a point, qpctrl.tasks.target.PointTarget's)

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write the rows: the point's Jacobian and v* = v_ff + gain · (p_target − p)/dt (the point held where it is when no target was set)."""
        self.point.update(chain)
        if not self._has_target:  # hold where the point is when first used
            self.target[:] = self.point.position
            self._has_target = True
        np.subtract(self.target, self.point.position, out=self._error)
        J[:] = self.point.J
        np.multiply(self._error, self.gain / dt, out=v)
        v += self.target_velocity

    # -- the compiled step (qpctrl.control.compiled) ------------------------------------------------
    @property
    def _has_target(self) -> bool:
        """Whether it has a target (else its first fill holds the point where it is): the flag
        ``_held`` that a compiled step reads, and sets when it seeds the target, in place."""
        return bool(self._held[0])

    @_has_target.setter
    def _has_target(self, value: bool) -> None:
        self._held[0] = 1.0 if value else 0.0

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step: its point, the target, its velocity and the flag
        saying it has one (the step seeds the target where the point is at its first fill, as
        :meth:`fill` does), all read in place."""
        return ctx.step.LinkPointTask(point=ctx.point(self.point), target=self.target,
                                      target_velocity=self.target_velocity, held=self._held)  # fmt: skip


# -- the scenario kind (qpctrl.terms) ------------------------------------------------------------
#: a point on a link: its frame (a joint's or a frame's name) and its offset in that frame
LINK = Field("link", check_text(), REQUIRED, "a frame or joint name of the model")
POINT = Field("point", check_vector3(LENGTH), (0.0, 0.0, 0.0), "m, in that frame")


def link_point(ctx: BuildContext, spec: TermSpec) -> LinkPoint:
    """The spec's point on a link (its ``link`` and ``point`` fields), the link's name checked."""
    link = frame_of(ctx.robot, spec.values["link"], f"{spec.where}.link")
    return LinkPoint(ctx.robot, link, spec.values["point"])


def _build(ctx: BuildContext, spec: TermSpec) -> Built:
    v = spec.values
    task = LinkPointTask(link_point(ctx, spec), name=spec.name, gain=v["gain"], weight=spec.weight,
                         priority=cast(Priority, spec.priority), lm_damping=v["lm_damping"],
                         sr_damping=v["sr_damping"])  # fmt: skip
    if v["target"] is not None:
        task.set_target(np.array(v["target"]))
    return Built(task)


LINK_POINT = register(
    TermKind(
        "link_point", "task", LinkPointTask, "a point on a link toward a position (or held where it starts)",
        (LINK, POINT,
         Field("target", check_vector3(LENGTH), None, "m, base frame (default: where it starts)"),
         Field("gain", GAIN.check, 1.0, "the fraction of the error corrected per step"),
         Field("lm_damping", LM_DAMPING.check, 0.0, "Levenberg-Marquardt damping"),
         Field("sr_damping", SR_DAMPING_RANGE.check, SR_DAMPING, "singularity-robust damping")),
        _build, target="point",
    )
)  # fmt: skip
