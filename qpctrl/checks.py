"""Checks of arguments: a ValueError that names the field, the value and what was expected, and the
closest valid names for a mistyped one (never the whole list)."""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable

import numpy as np

#: how many valid names an "unknown name" message suggests at most
SUGGESTIONS = 5


def check_positive(value: float, field: str, upper: float | None = None) -> float:
    """``value`` as a float, finite and > 0 (and ≤ ``upper`` if given)."""
    v = _number(value, field)
    if not math.isfinite(v) or v <= 0.0 or (upper is not None and v > upper):
        bound = f" and ≤ {upper}" if upper is not None else ""
        raise ValueError(f"{field}: expected a finite number > 0{bound}, got {value!r}")
    return v


def check_nonnegative(value: float, field: str, unit: str = "") -> float:
    """``value`` as a float, finite and ≥ 0 (``unit``, e.g. " (s)", follows the expectation)."""
    v = _number(value, field)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{field}: expected a finite number ≥ 0{unit}, got {value!r}")
    return v


def check_fraction(value: float, field: str, what: str = "") -> float:
    """``value`` as a float in [0, 1] (``what`` says what the fraction is of)."""
    v = _number(value, field)
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        raise ValueError(f"{field}: expected a number in [0, 1]{what}, got {value!r}")
    return v


def _number(value: object, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{field}: expected a number, got {value!r}")
    return float(value)


def check_vector(value: object, shape: tuple[int, ...], field: str) -> np.ndarray:
    """``value`` as a finite float array of ``shape``, else ValueError naming ``field``."""
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.shape == shape
        and math.isfinite(value.ravel().dot(value.ravel()))
    ):
        return value  # the common case, checked cheaply
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{field}: expected numbers of shape {shape}, got {value!r} ({exc})"
        ) from None
    if arr.shape != shape:
        raise ValueError(f"{field}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{field}: expected finite numbers, got {arr}")
    return arr


def closest(name: str, valid: Iterable[str], n: int = SUGGESTIONS) -> list[str]:
    """Up to ``n`` valid names closest to ``name`` (by difflib's ratio, then by shared prefix)."""
    names = list(dict.fromkeys(str(v) for v in valid))
    found = difflib.get_close_matches(name, names, n=n, cutoff=0.5)
    if len(found) < n:  # same start or containing the name: "arm_left" → arm_left_1_joint, ...
        low = name.lower()
        extra = [v for v in names if v not in found and (low in v.lower() or v.lower() in low)]
        found += extra[: n - len(found)]
    return found


def suggestion(name: str, valid: Iterable[str], n: int = SUGGESTIONS) -> str:
    """``"; closest: 'a', 'b'"`` for a message about an unknown ``name``; when none is close, the
    first ``n`` valid names (``"; valid: 'a', 'b', ... (40 in all)"``), never the whole list."""
    names = list(dict.fromkeys(str(v) for v in valid))
    near = closest(name, names, n)
    if near:
        return f"; closest: {', '.join(repr(v) for v in near)}"
    if not names:
        return "; there are none"
    more = f", ... ({len(names)} in all)" if len(names) > n else ""
    return f"; valid: {', '.join(repr(v) for v in names[:n])}{more}"
