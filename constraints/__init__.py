"""Constraints of the QP: loop closure, joint position limits, velocity bounds, link half-spaces."""

from .base import Constraint
from .closure import LoopClosure
from .half_space import LinkHalfSpace
from .limits import JointPositionLimits, VelocityLimits
from .singularity import SingularityBarrier

__all__ = [
    "Constraint",
    "JointPositionLimits",
    "LinkHalfSpace",
    "LoopClosure",
    "SingularityBarrier",
    "VelocityLimits",
]
