"""Checks of arguments: a ValueError that names the field, the value (shortened) and what was
expected, and the closest valid names for a mistyped one (never the whole list).

A :class:`Range` is the one statement of a number's valid values: the library checks its arguments
with it and the scenario files' schema (:mod:`qpctrl.scenarios.spec`) refers to the same objects,
so a scenario, a ``--set`` value and a Python call are refused alike.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

#: how many valid names an "unknown name" message suggests at most
SUGGESTIONS = 5
#: the longest text of a value an error message quotes
QUOTE = 60


def shorten(value: object, limit: int = QUOTE) -> str:
    """``repr(value)``, cut to ``limit`` characters (with its length) for an error message."""
    text = repr(value)
    if len(text) <= limit:
        return text
    return f"{text[: limit - 1]}… ({len(text)} characters)"


def shorten_text(text: str, limit: int = QUOTE) -> str:
    """A name or key as it is when short and printable, else :func:`shorten`'s quote."""
    return text if len(text) <= limit and text.isprintable() else shorten(text, limit)


def shorten_path(path: object, limit: int = 200) -> str:
    """A path for a message, quoted; a long one keeps its end (where the file's name is)."""
    text = str(path)
    if len(text) <= limit and text.isprintable():
        return repr(text)
    tail = text[-(limit - 1) :].encode("unicode_escape").decode("ascii")[-(limit - 1) :]
    return f"'…{tail}' ({len(text)} characters)"


def _fmt(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


@dataclass(frozen=True)
class Range:
    """The valid values of one number: between ``low`` and ``high`` (each bound included unless
    ``low_open``/``high_open``), finite, an integer if ``integer``; ``unit`` and ``meaning`` go into
    the message."""

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    unit: str = ""
    meaning: str = ""

    def describe(self) -> str:
        """What is expected, in words: "a number in [0, 1] (the fraction ...)"."""
        kind = "an integer" if self.integer else "a finite number"
        lo, hi = math.isfinite(self.low), math.isfinite(self.high)
        if lo and hi:
            left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
            text = f"{kind} in {left}{_fmt(self.low)}, {_fmt(self.high)}{right}"
        elif lo:
            text = f"{kind} {'>' if self.low_open else '≥'} {_fmt(self.low)}"
        elif hi:
            text = f"{kind} {'<' if self.high_open else '≤'} {_fmt(self.high)}"
        else:
            text = kind
        if self.unit:
            text += f" ({self.unit})"
        if self.meaning:
            text += f": {self.meaning}"
        return text

    def contains(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        if v < self.low or v > self.high:
            return False
        return not ((self.low_open and v == self.low) or (self.high_open and v == self.high))

    def check(self, value: object, field: str) -> float:
        """``value`` as a float (an int if ``integer``), else ValueError naming ``field``."""
        number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
            value, (bool, np.bool_)
        )
        if self.integer and number and not isinstance(value, (int, np.integer)):
            number = False
        v = cast(float, value)
        try:
            inside = number and self.contains(float(v))
        except OverflowError:  # an int beyond a float's range
            inside = False
        if not inside:
            raise ValueError(f"{field}: expected {self.describe()}, got {shorten(value)}")
        return int(v) if self.integer else float(v)


@dataclass(frozen=True)
class Choice:
    """The valid values of a string option."""

    values: tuple[str, ...]

    def check(self, value: object, field: str) -> str:
        if not isinstance(value, str) or value not in self.values:
            near = closest(value, self.values) if isinstance(value, str) else []
            hint = f"; did you mean {near[0]!r}?" if near else ""
            expected = " or ".join(repr(v) for v in self.values)
            raise ValueError(f"{field}: expected {expected}, got {shorten(value)}{hint}")
        return value


#: numbers > 0 and ≥ 0
POSITIVE = Range(0.0, low_open=True)
NONNEGATIVE = Range(0.0)
#: a count of things
COUNT = Range(0, integer=True)

# -- the practical range of each class of number (docs/reliability.md, "Inputs") ------------------
# Each class has one range, far outside what a real use needs and inside what double precision and
# the run's budget can carry; the library's arguments and the scenario files are checked with the
# same objects (the modules' named ranges are these, with their own unit).

#: a cost term's weight (a task's, a constraint's, a row's): the QP adds weighted squares, and a
#: term lighter than another by more than 1e12 is lost below the solvers' tolerances (1e-9
#: relative, squared in the cost); 0 is no term at all (remove the task instead). The defaults span
#: 1e-3 (the joint-limit criterion) to 1e4 (a soft loop closure)
WEIGHTS = Range(1e-6, 1e6, meaning="a cost term's weight")
#: a damping (the controller's λ‖q̇‖², a task's Levenberg-Marquardt or singularity-robust one): a
#: weight on the step itself, so on the weights' scale (0: none); above 1e6 the step is frozen
DAMPINGS = Range(0.0, 1e6, meaning="a damping, 0 for none")
#: a held object's mass: a two-arm robot's payload is kilograms (TALOS's arm 6 kg, the NAO's
#: 0.1); 10 t is beyond any, and the 1e300 kg the reliability issue tried gave torques of 1e133 N·m
MASSES = Range(0.0, 1e4, unit="kg", meaning="the held object's mass")
#: the gravity's magnitude: Earth's 9.81, Jupiter's 24.8; 100 m/s² (10 g) covers any planet and an
#: accelerating base
GRAVITY = Range(0.0, 100.0, unit="m/s²", meaning="the gravity's magnitude; Earth's is 9.81")
#: a run's steps: at the fastest step (40 µs) 1e6 steps are 40 s and a CSV of 0.6 GB for 10 joints;
#: a dynamic step (about 1 ms) makes them 20 minutes
MAX_STEPS = 1_000_000
#: random configurations sampled for a generic rank (``analyze --samples``, ``demo --samples``):
#: each costs a few ms, 1e5 about 10 minutes; the rank is generic from a few
SAMPLES = Range(1, 100_000, integer=True, meaning="random closed configurations")
#: a random generator's seed (numpy takes any integer ≥ 0; a seed is a label: the integers a
#: double holds exactly are plenty)
SEED = Range(0, 2**53 - 1, integer=True, meaning="a random seed")


def check_magnitude(value: object, rng: Range, field: str) -> np.ndarray:
    """3 finite numbers whose norm is within ``rng`` (a gravity vector, say), else ValueError
    naming ``field``."""
    v = check_vector(value, (3,), field)
    big = float(np.abs(v).max())
    norm = big * float(np.linalg.norm(v / big)) if big > 0.0 else 0.0
    if not rng.contains(norm):
        raise ValueError(
            f"{field}: expected 3 numbers of magnitude in [{_fmt(rng.low)}, {_fmt(rng.high)}] "
            f"{rng.unit} ({rng.meaning}), got {shorten(v.tolist())} (magnitude {norm:.4g})"
        )
    return v


def check_positive(value: float, field: str, upper: float | None = None) -> float:
    """``value`` as a float, finite and > 0 (and ≤ ``upper`` if given)."""
    rng = POSITIVE if upper is None else Range(0.0, upper, low_open=True)
    return rng.check(value, field)


def check_nonnegative(value: float, field: str, unit: str = "") -> float:
    """``value`` as a float, finite and ≥ 0 (in ``unit``)."""
    return Range(0.0, unit=unit).check(value, field)


def check_vector(value: object, shape: tuple[int, ...], field: str) -> np.ndarray:
    """``value`` as a finite float array of ``shape``, else ValueError naming ``field``."""
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.shape == shape
        and math.isfinite(value.sum())  # NaN and ±inf propagate (a sum overflows only past 1e307)
    ):
        return value  # the common case, checked cheaply
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(
            f"{field}: expected numbers of shape {shape}, got {shorten(value)} ({exc})"
        ) from None
    if arr.shape != shape:
        raise ValueError(f"{field}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{field}: expected finite numbers, got {shorten(arr.tolist())}")
    return arr


def unit_vector(value: object, field: str) -> np.ndarray:
    """A finite non-zero 3-vector scaled to unit length (scaled by its largest entry first, so
    that [1e300, 1e300, 0] gives (1, 1, 0)/√2 instead of overflowing)."""
    v = check_vector(value, (3,), field)
    big = float(np.abs(v).max())
    if big == 0.0:
        raise ValueError(f"{field}: expected a non-zero vector, got {v.tolist()}")
    u = v / big
    return np.asarray(u / np.linalg.norm(u))


def check_names(value: object, field: str) -> list[str]:
    """A list of strings (names), else ValueError."""
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise ValueError(f"{field}: expected a list of names, got {shorten(value)}")
    if not all(isinstance(v, str) for v in value):
        raise ValueError(f"{field}: expected a list of names, got {shorten(list(value))}")
    return list(value)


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


def in_place(name: str, size: str | int) -> property:
    """An array attribute that a compiled step reads in place: assigning it copies the value into
    the array it has (checked: finite, ``size`` entries, or the attribute ``size`` names), so that
    the array stays the one the step reads."""
    key = "_" + name

    def get(self: object) -> Any:
        return getattr(self, key)

    def set_(self: object, value: Any) -> None:
        n = size if isinstance(size, int) else int(getattr(self, size))
        owner = getattr(self, "name", None) or getattr(self, "frame", type(self).__name__)
        field = f"{owner}.{name}"
        checked = check_vector(value, (n,), field)
        array = getattr(self, key, None)
        if array is None:
            setattr(self, key, np.array(checked, dtype=float))
        else:
            array[:] = checked

    return property(get, set_)
