"""Tasks of the QP: each gives a Jacobian, a desired velocity, a gain, a priority and a weight;
and the reference trajectories their targets follow."""

from qpctrl.kinematics import LinkPoint, ObjectFrame
from qpctrl.priority import Priority

from .base import Task
from .cooperative import ObjectPointTask, ObjectPoseTask, PointOnPlaneTask
from .joints import DampingTask, JointLimitCriterion, PostureTask
from .link_point import LinkPointTask
from .trajectory import Segment, Trajectory, min_jerk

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
    "Segment",
    "Task",
    "Trajectory",
    "min_jerk",
]
