"""Tasks of the QP: each gives a Jacobian, a desired velocity, a gain, a priority and a weight;
and the reference trajectories their targets follow."""

from qpctrl.kinematics import LinkPoint, ObjectFrame
from qpctrl.priority import Priority

from .base import Task
from .cooperative import ObjectPointTask, ObjectPoseTask, PointOnPlaneTask
from .joints import DampingTask, JointLimitCriterion, PostureTask
from .link_orientation import LinkOrientationTask
from .link_point import LinkPointTask
from .trajectory import Segment, Trajectory, min_jerk
from .user import TaskView, UserTask, UserTaskError, load_user_task

__all__ = [
    "DampingTask",
    "JointLimitCriterion",
    "LinkOrientationTask",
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
    "TaskView",
    "Trajectory",
    "UserTask",
    "UserTaskError",
    "load_user_task",
    "min_jerk",
]
