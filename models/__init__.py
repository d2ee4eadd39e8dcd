"""Robot models of qpctrl: MDH tables, pinocchio models, URDF export, and the shipped robots.

``qpctrl.models.load(name)`` returns a :class:`Robot` whose ``.model`` is the ``pinocchio.Model``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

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
from .nao import GRASP_POSTURE, nao_t14, nao_t14_passive_grasp
from .planar import planar_5_5
from .robot import GRASP_FRAME, Robot, add_grasp_frame

_REGISTRY: dict[str, Callable[..., Robot]] = {
    "nao_t14": nao_t14,
    "nao_t14_passive_grasp": nao_t14_passive_grasp,
    "planar_5_5": planar_5_5,
}


def available() -> list[str]:
    """Names accepted by :func:`load`."""
    return sorted(_REGISTRY)


def load(name: str, **kwargs: Any) -> Robot:
    """A shipped robot by name (see :func:`available`); keyword arguments go to its builder
    (e.g. ``q_grasp`` for the grasp configuration)."""
    if name not in _REGISTRY:
        raise KeyError(f"unknown model {name!r}; available models: {', '.join(available())}")
    return _REGISTRY[name](**kwargs)


def from_urdf(
    path: str | Path,
    loop: tuple[str, str] | None = None,
    q_grasp: np.ndarray | None = None,
    passive: tuple[str, ...] = (),
) -> Robot:
    """A robot from any URDF that pinocchio loads, with an optional loop-closure spec.

    ``loop`` names two frames (A, B). With ``q_grasp`` the grasp is taken there: a frame ``grasp`` is
    added on A's body coinciding with B (eq. 1 of 000) and the loop is (``grasp``, B); without it, A
    and B themselves must coincide when the chain is closed.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"path: no URDF file at {str(path)!r}")
    model = pin.buildModelFromUrdf(str(path))
    robot = Robot(name=str(model.name), model=model, loop=loop, contacts=loop, passive=passive,
                  q_grasp=np.zeros(model.nq))  # fmt: skip
    if loop is not None and q_grasp is not None:
        robot = add_grasp_frame(
            robot, loop[0], loop[1], robot.check_configuration(q_grasp, "q_grasp")
        )
    return robot


__all__ = [
    "FIXED",
    "GRASP_FRAME",
    "GRASP_POSTURE",
    "PRISMATIC",
    "REVOLUTE",
    "LinkInertia",
    "MDHRow",
    "MDHTable",
    "Robot",
    "TableError",
    "add_grasp_frame",
    "available",
    "build_model",
    "from_urdf",
    "load",
    "mdh_from_transform",
    "mdh_transform",
    "nao_t14",
    "nao_t14_passive_grasp",
    "planar_5_5",
]
