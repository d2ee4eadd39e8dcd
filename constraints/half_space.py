"""Keep a point on a link in a half-space n·p ≥ d (an elbow off an obstacle)."""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from qpctrl.checks import Range, check_positive, unit_vector
from qpctrl.kinematics import ClosedChain, LinkPoint
from qpctrl.priority import Priority, setting
from qpctrl.terms import (
    LENGTH,
    REQUIRED,
    BuildContext,
    Built,
    Field,
    TermKind,
    TermSpec,
    check_normal,
    check_text,
    check_vector3,
    frame_of,
    register,
)

from .base import Constraint


class LinkHalfSpace(Constraint):
    """n·(p + J_p q̇ dt) ≥ d linearised over one step, with a ``gain`` ∈ (0, 1] on the approach:

    nᵀ J_p q̇ ≥ gain (d − nᵀ p) / dt.

    Hard by default; ``priority="soft"`` lets the point enter the half-space at the cost ``weight``
    · s² (s the slack of the row, m/s).
    """

    kind = "rows"
    dim = 1
    unit = "m/s"

    def __init__(
        self,
        point: LinkPoint,
        normal: np.ndarray,
        offset: float,
        gain: float = 1.0,
        margin: float = 0.0,
        name: str | None = None,
        priority: Priority = "hard",
        weight: float = 1e3,
    ) -> None:
        super().__init__(name or f"{point.frame}_half_space", priority, weight)
        self.point = point
        self.normal = unit_vector(normal, f"{self.name}.normal")
        self.offset = float(offset)
        if not np.isfinite(self.offset):
            raise ValueError(f"{self.name}.offset: expected a finite number, got {offset!r}")
        self.gain = check_positive(gain, f"{self.name}.gain", upper=1.0)
        self.margin = float(margin)
        if not (np.isfinite(self.margin) and self.margin >= 0.0):
            raise ValueError(
                f"{self.name}.margin: expected a finite number ≥ 0 (m), got {margin!r}"
            )

    # the settings a compiled step holds: a change tells it to read them again
    normal = setting("normal")
    """The half-space's unit normal n (frame-0 axes)."""
    offset = setting("offset")
    """The half-space's offset d (m): the point keeps n·p ≥ d."""
    gain = setting("gain")
    """The fraction of the gap to the boundary the point may close in one step (0 < gain ≤ 1)."""
    margin = setting("margin")
    """The distance (m) the point keeps from the boundary."""

    def distance(self, chain: ClosedChain) -> float:
        """n·p − d (m): ≥ 0 inside the half-space."""
        self.point.update(chain)
        return float(self.normal @ self.point.position - self.offset)

    def rows(
        self, chain: ClosedChain, dt: float, C: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> None:
        """Write the row n·J q̇ ≥ −gain · (n·p − d − margin)/dt, the half-space linearised over dt."""
        gap = self.distance(chain)
        C[0] = self.normal @ self.point.J
        lower[0] = -self.gain * (gap - self.margin) / dt
        upper[0] = np.inf

    def compiled(self, ctx: Any) -> Any:
        """Its record for the compiled step (qpctrl.control.compiled): its point and the settings
        n, d, gain and margin (its row and bounds the layout's)."""
        return ctx.step.HalfSpaceRows(
            point=ctx.point(self.point), normal=[float(x) for x in self.normal],
            offset=float(self.offset), gain=float(self.gain), margin=float(self.margin),
        )  # fmt: skip

    def barrier(self, chain: ClosedChain, C: np.ndarray, h: np.ndarray) -> None:
        """h = n·p − d − margin (m, ≥ 0 inside) and its gradient C = nᵀ J_p: what the torque QP
        keeps ≥ 0 at acceleration level, as a second-order barrier (qpctrl.dynamics.torque)."""
        h[0] = self.distance(chain) - self.margin
        C[0] = self.normal @ self.point.J

    def residual(self, chain: ClosedChain, qdot: np.ndarray, dt: float) -> float:
        """How far q̇ falls short of the half-space's row (m/s; 0 when it holds)."""
        self.point.update(chain)
        return float(
            max(
                0.0,
                -self.gain * self.distance(chain) / dt - float(self.normal @ self.point.J @ qdot),
            )
        )


# -- the scenario kind (qpctrl.terms) ------------------------------------------------------------
#: the approach's gain and the margin kept from the plane
GAIN = Range(0.0, 1.0, low_open=True, meaning="the fraction of the gap closed per step")
MARGIN = Range(0.0, 1e3, unit="m")


def _build(ctx: BuildContext, spec: TermSpec) -> Built:
    v = spec.values
    link = frame_of(ctx.robot, v["link"], f"{spec.where}.link")
    return Built(
        LinkHalfSpace(
            LinkPoint(ctx.robot, link, v["point"]),
            np.array(v["normal"]),
            v["offset"],
            gain=v["gain"],
            margin=v["margin"],
            name=spec.name,
            priority=cast(Priority, spec.priority),
            weight=spec.weight,
        )
    )


LINK_HALF_SPACE = register(
    TermKind(
        "link_half_space", "constraint", LinkHalfSpace,
        "a point on a link stays on one side of a plane: n·p ≥ offset",
        (Field("link", check_text(), REQUIRED, "a frame or joint name of the model"),
         Field("point", check_vector3(LENGTH), (0.0, 0.0, 0.0), "m, in that frame"),
         Field("normal", check_normal, REQUIRED, "the plane's normal n (base frame)"),
         Field("offset", LENGTH.check, REQUIRED, "m: the point keeps n·p ≥ offset"),
         Field("gain", GAIN.check, 1.0, "the fraction of the gap the point may close per step"),
         Field("margin", MARGIN.check, 0.0, "m kept from the plane")),
        _build, priority="hard", weight=1e3,
        acceleration="n·(J q̈ + J̇q̇) ≥ −k_p h − k_d n·J q̇, h = n·p − offset − margin: a second-order "
                     "barrier (`[dynamics] barrier_kp`, `barrier_kd`; from rest never crossed, "
                     "k_d ≥ 2√k_p); soft: a slack s on the row, the cost weight · s²",
    )
)  # fmt: skip
