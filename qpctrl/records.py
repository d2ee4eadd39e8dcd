"""One serialiser for every result record of qpctrl: :func:`to_jsonable`.

Result types are frozen dataclasses. :func:`to_jsonable` turns one (or any nesting of dataclasses,
dicts, sequences, numpy arrays and scalars) into plain JSON values: every field, except those declared
with ``field(metadata={"json": False})`` (a robot model, say), plus the derived values a class lists
in ``__json_extra__`` (names of properties, e.g. ``("label", "counts")``). Non-finite floats become
the strings ``"inf"``, ``"-inf"`` and ``"nan"``, so ``json.dumps`` accepts the result without
``allow_nan``. Anything else raises a TypeError naming its type: nothing is silently stringified.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import PurePath
from typing import Any

import numpy as np

#: ``field(metadata=NOT_JSON)`` keeps a dataclass field out of :func:`to_jsonable`
NOT_JSON = {"json": False}


def to_jsonable(value: Any) -> Any:
    """``value`` as JSON-ready Python values (see the module docstring)."""
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isfinite(v):
            return v
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {
            f.name: to_jsonable(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if f.metadata.get("json", True)
        }
        for name in getattr(type(value), "__json_extra__", ()):
            out[name] = to_jsonable(getattr(value, name))
        return out
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [to_jsonable(v) for v in value.tolist()]
    if isinstance(value, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, PurePath):
        return str(value)
    raise TypeError(f"to_jsonable: cannot serialise a {type(value).__name__}: {value!r}")
