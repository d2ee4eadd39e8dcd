"""Reference trajectories: min-jerk and linear segments with holds, evaluated without allocation."""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def min_jerk(tau: float) -> tuple[float, float, float]:
    """s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on τ ∈ [0, 1] (clamped), with ds/dτ and d²s/dτ²."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    return (
        t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau)),
        30.0 * t2 * (1.0 - tau) ** 2,
        60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau),
    )


PROFILES = ("min_jerk", "linear", "step")


@dataclass(frozen=True)
class Segment:
    """A move from ``start`` to ``end`` over ``duration`` s (``profile`` "min_jerk" or "linear";
    "step": the reference jumps to ``end`` at the segment's start, with no velocity, and stays
    there for ``duration`` and the hold), then a hold of ``hold`` s at ``end``."""

    start: np.ndarray
    end: np.ndarray
    duration: float
    hold: float = 0.0
    profile: str = "min_jerk"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.duration) and self.duration > 0.0):
            raise ValueError(f"duration: expected a finite number > 0, got {self.duration!r}")
        if not (np.isfinite(self.hold) and self.hold >= 0.0):
            raise ValueError(f"hold: expected a finite number ≥ 0, got {self.hold!r}")
        if self.profile not in PROFILES:
            raise ValueError(
                f"profile: expected one of {', '.join(PROFILES)}, got {self.profile!r}"
            )
        for name in ("start", "end"):
            value = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{name}: expected finite numbers, got {value}")


class Trajectory:
    """Piecewise reference: segments played one after the other; after the last, the last end holds.

    ``sample(t, out_p, out_v)`` writes the position and velocity at time t into preallocated arrays.
    """

    def __init__(self, segments: Sequence[Segment]) -> None:
        if not segments:
            raise ValueError("segments: expected at least one segment")
        self.segments = tuple(segments)
        self._starts = np.cumsum([0.0] + [s.duration + s.hold for s in self.segments])
        self._start_list = [float(t) for t in self._starts]
        self._delta = [np.asarray(s.end, float) - np.asarray(s.start, float) for s in self.segments]
        self.duration = float(self._starts[-1])

    def move_starts(self) -> np.ndarray:
        """Start time of each move."""
        return self._starts[:-1].copy()

    def sample(self, t: float, out_p: np.ndarray, out_v: np.ndarray) -> None:
        """Write the reference position and velocity at time t (s) into ``out_p`` and ``out_v`` (held at the last point after the end)."""
        k = bisect.bisect_right(self._start_list, t) - 1
        k = min(max(k, 0), len(self.segments) - 1)
        seg = self.segments[k]
        tau = (t - self._start_list[k]) / seg.duration
        if seg.profile == "min_jerk":
            s, ds, _ = min_jerk(tau)
        elif seg.profile == "step":
            s, ds = (1.0 if tau >= 0.0 else 0.0), 0.0
        else:
            s, ds = (min(max(tau, 0.0), 1.0), 1.0 if 0.0 < tau < 1.0 else 0.0)
        np.multiply(self._delta[k], s, out=out_p)
        out_p += seg.start
        np.multiply(self._delta[k], ds / seg.duration, out=out_v)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        p = np.empty_like(self._delta[0])
        v = np.empty_like(self._delta[0])
        self.sample(t, p, v)
        return p, v
