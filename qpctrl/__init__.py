"""qpctrl: an optimisation-based QP whole-arm controller for two arms holding one object.

The public API::

    import qpctrl
    robot = qpctrl.load("nao_t14")                     # or qpctrl.from_urdf(path, loop=(a, b), ...)
    obj = qpctrl.ObjectFrame(robot)
    task = qpctrl.ObjectPointTask(obj, priority="hard")
    controller = qpctrl.Controller(robot, [task, qpctrl.JointLimitCriterion(robot)])
    result = controller.step(robot.q_grasp)
    qpctrl.find_grasp(path, loop=(a, b))               # a grasp posture of any URDF robot
    qpctrl.analyze(robot)                              # mobility, singularities, actuation schemes
    qpctrl.run_scenario("point_to_point")              # a scripted run, its trajectory and checks

The wings, data flowing one way: ``qpctrl.models`` → ``qpctrl.kinematics`` → ``qpctrl.tasks`` /
``qpctrl.constraints`` → ``qpctrl.control`` → ``qpctrl.analysis`` → ``qpctrl.scenarios``.

``import qpctrl`` loads the core only: the models, kinematics, tasks, constraints, control and
errors, what building a robot, its tasks and a Controller and stepping it takes (qpsolvers and
scipy not yet: the first Controller loads them, checking its solver's backend). The analysis and
scenario names (:data:`LAZY`) load their layer on first use (PEP 562's module ``__getattr__``) and
are kept.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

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
from qpctrl.tasks import (
    DampingTask,
    JointLimitCriterion,
    LinkOrientationTask,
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

if TYPE_CHECKING:  # the lazy names, as the type checker and the docs see them
    from qpctrl.analysis import actuation_scheme, analyze, format_report, mobility
    from qpctrl.kinematics.grasp import Grasp, find_grasp
    from qpctrl.scenarios.runner import run_scenario

#: the names loaded on first use, each with the module that defines it: the analysis and scenario
#: layers are not part of ``import qpctrl``
LAZY: dict[str, str] = {
    "actuation_scheme": "qpctrl.analysis",
    "analyze": "qpctrl.analysis",
    "find_grasp": "qpctrl.kinematics.grasp",
    "format_report": "qpctrl.analysis",
    "Grasp": "qpctrl.kinematics.grasp",
    "mobility": "qpctrl.analysis",
    "run_scenario": "qpctrl.scenarios.runner",
}

__all__ = [
    "ClosedChain",
    "ClosureError",
    "Constraint",
    "Controller",
    "DampingTask",
    "Grasp",
    "InfeasibleError",
    "JointLimitCriterion",
    "JointPositionLimits",
    "LinkHalfSpace",
    "LinkOrientationTask",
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
    "find_grasp",
    "format_report",
    "from_urdf",
    "load",
    "mobility",
    "run_scenario",
]


if not TYPE_CHECKING:  # the type checker sees the lazy names as imported above, and a typo as one

    def __getattr__(name: str) -> Any:
        """A name of :data:`LAZY`, imported from its module on first use and kept here (PEP 562)."""
        module = LAZY.get(name)
        if module is None:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        globals()[name] = value
        return value


def __dir__() -> list[str]:
    """The module's names with the lazy ones not loaded yet."""
    return sorted(set(globals()) | set(LAZY))
