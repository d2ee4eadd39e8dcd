"""qpctrl: an optimisation-based QP whole-arm controller for two arms holding one object.

The public API::

    import qpctrl
    robot = qpctrl.load("nao_t14")                     # or qpctrl.from_urdf(path, loop=(a, b), ...)
    obj = qpctrl.ObjectFrame(robot)
    task = qpctrl.ObjectPointTask(obj, priority="hard")
    controller = qpctrl.Controller(robot, [task, qpctrl.JointLimitCriterion(robot)])
    result = controller.step(robot.q_grasp)
    qpctrl.analyze(robot)                              # mobility, singularities, actuation schemes
    qpctrl.run_scenario("point_to_point")              # a scripted run, its trajectory and checks

The wings, data flowing one way: ``qpctrl.models`` → ``qpctrl.kinematics`` → ``qpctrl.tasks`` /
``qpctrl.constraints`` → ``qpctrl.control`` → ``qpctrl.analysis`` → ``qpctrl.scenarios``.
"""

from __future__ import annotations

from qpctrl.analysis import actuation_scheme, analyze, format_report, mobility
from qpctrl.constraints import (
    Constraint,
    JointPositionLimits,
    LinkHalfSpace,
    LoopClosure,
    SingularityBarrier,
    VelocityLimits,
)
from qpctrl.control import Controller, StepResult, available_solvers
from qpctrl.errors import (
    ClosureError,
    InfeasibleError,
    ModelError,
    QpctrlError,
    SingularSchemeError,
    SolverError,
)
from qpctrl.kinematics import ClosedChain, LinkPoint, ObjectFrame, Partition
from qpctrl.models import Robot, available, from_urdf, load
from qpctrl.scenarios.runner import run_scenario
from qpctrl.tasks import (
    DampingTask,
    JointLimitCriterion,
    LinkPointTask,
    ObjectPointTask,
    ObjectPoseTask,
    PointOnPlaneTask,
    PostureTask,
    Segment,
    Task,
    Trajectory,
)
from qpctrl.version import __version__

__all__ = [
    "ClosedChain",
    "ClosureError",
    "Constraint",
    "Controller",
    "DampingTask",
    "InfeasibleError",
    "JointLimitCriterion",
    "JointPositionLimits",
    "LinkHalfSpace",
    "LinkPoint",
    "LinkPointTask",
    "LoopClosure",
    "ModelError",
    "ObjectFrame",
    "ObjectPointTask",
    "ObjectPoseTask",
    "Partition",
    "PointOnPlaneTask",
    "PostureTask",
    "QpctrlError",
    "Robot",
    "Segment",
    "SingularSchemeError",
    "SingularityBarrier",
    "SolverError",
    "StepResult",
    "Task",
    "Trajectory",
    "VelocityLimits",
    "__version__",
    "actuation_scheme",
    "analyze",
    "available",
    "available_solvers",
    "format_report",
    "from_urdf",
    "load",
    "mobility",
    "run_scenario",
]
