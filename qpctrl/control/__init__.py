"""Control: the step, the QP's assembly, the step result, the conflict diagnosis and softening, the
backends and their registry, the projection of fast steps, and the reference law."""

from .assembly import Assembly
from .controller import Controller, OnConflict, format_status
from .qp import QP, polish
from .reference import null_space_projector, reference_law
from .result import StepRecord, StepResult
from .solvers import (
    REFERENCE,
    REGISTRY,
    Backend,
    DaqpDirect,
    ProxqpDense,
    QpsolversBackend,
    Solution,
    SolverEntry,
    available_solvers,
    check_solver,
    make_backend,
    solver_entry,
)

__all__ = [
    "QP",
    "REFERENCE",
    "REGISTRY",
    "Assembly",
    "Backend",
    "Controller",
    "DaqpDirect",
    "OnConflict",
    "ProxqpDense",
    "QpsolversBackend",
    "Solution",
    "SolverEntry",
    "StepRecord",
    "StepResult",
    "available_solvers",
    "check_solver",
    "format_status",
    "make_backend",
    "null_space_projector",
    "polish",
    "reference_law",
    "solver_entry",
]
