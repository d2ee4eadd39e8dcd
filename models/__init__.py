"""Robot models of qpctrl: MDH tables, pinocchio models, URDF export, and the shipped robots.

``qpctrl.models.load(name)`` returns a shipped :class:`Robot` (its ``.model`` is the
``pinocchio.Model``); :func:`from_urdf` makes one from any URDF.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from qpctrl.checks import Choice, Range, closest

from .catalogue import ENTRIES as CATALOGUE
from .catalogue import load_catalogue
from .loading import from_urdf, package_roots, parse_urdf, resolve_path
from .mdh import (
    FIXED,
    PRISMATIC,
    REVOLUTE,
    LinkInertia,
    MDHRow,
    MDHTable,
    TableError,
    build_model,
    mdh_from_transform,
    mdh_transform,
)
from .nao import GRASP_POSTURE, PASSIVE_AXES, POSE_VARIANT, nao_t14, nao_t14_passive_grasp
from .planar import (
    BASE_DISTANCE,
    CONTACTS,
    ContactMatrices,
    contact_matrices,
    contact_matrix,
    planar_5_5,
)
from .robot import GRASP_FRAME, JointLocus, Robot, RobotFacts, add_grasp_frame

_REGISTRY: dict[str, Callable[..., Robot]] = {
    "nao_t14": nao_t14,
    "nao_t14_passive_grasp": nao_t14_passive_grasp,
    "planar_5_5": planar_5_5,
}
#: each shipped model's builder options and their valid values (what its builder checks, and what a
#: scenario's ``[model]`` table may give)
OPTIONS: dict[str, dict[str, Range | Choice]] = {
    "nao_t14": {},
    "nao_t14_passive_grasp": {"axis": PASSIVE_AXES},
    "planar_5_5": {"base_distance": BASE_DISTANCE, "contact": CONTACTS},
}
#: for a shipped model whose arms leave the object fewer than 6 DOF, the model (and its options)
#: that gives it a full 6-D pose: the same arms with passive grasp joints (000 §5.3)
POSE_VARIANTS: dict[str, tuple[str, dict[str, str]]] = {"nao_t14": POSE_VARIANT}


def available() -> list[str]:
    """Names accepted by :func:`load`."""
    return sorted(_REGISTRY)


def load(name: str, **kwargs: Any) -> Robot:
    """A shipped robot by name (see :func:`available`), or a catalogue robot of
    example-robot-data (``"talos"``, ``"romeo"``, ...: :data:`CATALOGUE`, closed at its stored
    grasp); any other robot: :func:`from_urdf`. Keyword arguments go to its builder (e.g.
    ``q_grasp`` for the grasp configuration)."""
    if name in CATALOGUE:
        return load_catalogue(name, **kwargs)
    if name not in _REGISTRY:
        every = [*available(), *sorted(CATALOGUE)]
        near = closest(str(name), every)
        hint = f" (closest: {', '.join(repr(n) for n in near)})" if near else ""
        raise KeyError(
            f"model: unknown model {name!r}{hint}; shipped models: {', '.join(available())}; "
            f"catalogue robots: {', '.join(sorted(CATALOGUE))} (any other robot: from_urdf)"
        )
    return _REGISTRY[name](**kwargs)


__all__ = [
    "CATALOGUE",
    "FIXED",
    "GRASP_FRAME",
    "GRASP_POSTURE",
    "OPTIONS",
    "POSE_VARIANTS",
    "PRISMATIC",
    "REVOLUTE",
    "ContactMatrices",
    "JointLocus",
    "LinkInertia",
    "MDHRow",
    "MDHTable",
    "Robot",
    "RobotFacts",
    "TableError",
    "add_grasp_frame",
    "available",
    "build_model",
    "contact_matrices",
    "contact_matrix",
    "from_urdf",
    "load",
    "mdh_from_transform",
    "mdh_transform",
    "nao_t14",
    "nao_t14_passive_grasp",
    "package_roots",
    "parse_urdf",
    "planar_5_5",
    "resolve_path",
]
