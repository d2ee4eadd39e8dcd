"""Tasks of the QP: each gives a Jacobian, a desired velocity, a gain, a weight and a priority."""

from .base import Priority, Task
from .cooperative import ObjectFrame, ObjectPointTask, ObjectPoseTask, PointOnPlaneTask
from .joints import DampingTask, JointLimitCriterion, PostureTask
from .link_point import LinkPoint, LinkPointTask

__all__ = [
    "DampingTask",
    "JointLimitCriterion",
    "LinkPoint",
    "LinkPointTask",
    "ObjectFrame",
    "ObjectPointTask",
    "ObjectPoseTask",
    "PointOnPlaneTask",
    "PostureTask",
    "Priority",
    "Task",
]
