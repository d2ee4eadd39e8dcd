"""Checks of scalar arguments: a ValueError that names the field, the value and what was expected."""

from __future__ import annotations

import math


def check_positive(value: float, field: str, upper: float | None = None) -> float:
    """``value`` as a float, finite and > 0 (and ≤ ``upper`` if given)."""
    v = float(value)
    if not math.isfinite(v) or v <= 0.0 or (upper is not None and v > upper):
        bound = f" and ≤ {upper}" if upper is not None else ""
        raise ValueError(f"{field}: expected a finite number > 0{bound}, got {value!r}")
    return v


def check_nonnegative(value: float, field: str, unit: str = "") -> float:
    """``value`` as a float, finite and ≥ 0 (``unit``, e.g. " (s)", follows the expectation)."""
    v = float(value)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{field}: expected a finite number ≥ 0{unit}, got {value!r}")
    return v
