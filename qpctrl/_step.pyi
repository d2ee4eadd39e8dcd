"""Type stubs of the compiled control step (csrc/step.cpp; see qpctrl.control.compiled).

The records are the typed handoff: each class's fields are typed (a value of another type is refused
when set), an array field holds the term's own numpy array (float64, rows contiguous: the step reads
and writes it in place). Each class takes its fields by keyword.
"""

from collections.abc import Callable
from typing import Any

import numpy as np

class Model:
    nq: int
    parents: list[int]
    idx_q: list[int]
    placements: list[list[float]]
    axes: list[list[float]]
    kinds: list[str]
    frame_joints: list[int]
    frame_placements: list[list[float]]
    def __init__(self, **fields: Any) -> None: ...

class Damping:
    error: np.ndarray
    lm: np.ndarray | None
    sr: float
    sr_weight: np.ndarray | None
    def __init__(self, **fields: Any) -> None: ...

class Layout:
    n_in: int
    n_eq: int
    H: np.ndarray
    f: np.ndarray
    rows: np.ndarray
    upper: np.ndarray
    lower: np.ndarray
    Js: np.ndarray
    vs: np.ndarray
    sw_rows: np.ndarray
    Jw: np.ndarray
    vw: np.ndarray
    neg_sw: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    base_lb: np.ndarray
    base_ub: np.ndarray
    robot_lower: np.ndarray
    robot_upper: np.ndarray
    limited: bool
    damping: list[Damping]
    progress_state: np.ndarray
    progress_qdot: np.ndarray
    errors: np.ndarray
    progress_rows: list[int]
    progress_error_rows: list[int]
    progress_w: list[float]
    progress_tag: float
    nu_max: float
    progress_floor: float
    energy_floor: float
    reversal_floor: float
    nu_memory: float
    reversal_share: float
    blas: list[int]
    daqp: list[int]
    def __init__(self, **fields: Any) -> None: ...

class ObjectFrame:
    frame_a: int
    frame_b: int
    Ra: np.ndarray
    def __init__(self, **fields: Any) -> None: ...

class LinkPoint:
    frame: int
    offset: np.ndarray
    def __init__(self, **fields: Any) -> None: ...

class Term: ...

class TaskRows(Term):
    J: np.ndarray
    v: np.ndarray
    error: np.ndarray
    gain: float

class ObjectPointTask(TaskRows):
    target: np.ndarray
    target_velocity: np.ndarray
    def __init__(self, **fields: Any) -> None: ...

class PointOnPlaneTask(TaskRows):
    plane: np.ndarray
    def __init__(self, **fields: Any) -> None: ...

class ObjectPoseTask(TaskRows):
    target: np.ndarray
    target_velocity: np.ndarray
    def __init__(self, **fields: Any) -> None: ...

class JointLimitCriterion(TaskRows):
    lower: np.ndarray
    upper: np.ndarray
    middle: np.ndarray
    span: np.ndarray
    scale: np.ndarray
    bounded: np.ndarray
    Z: np.ndarray
    steep: bool
    zone: float
    max_step: float
    def __init__(self, **fields: Any) -> None: ...

class PostureTask(TaskRows):
    target: np.ndarray
    index: list[int]
    def __init__(self, **fields: Any) -> None: ...

class DampingTask(TaskRows):
    def __init__(self, **fields: Any) -> None: ...

class LinkPointTask(TaskRows):
    point: int
    target: np.ndarray
    target_velocity: np.ndarray
    held: np.ndarray
    def __init__(self, **fields: Any) -> None: ...

class LinkOrientationTask(TaskRows):
    frame: int
    aligned: bool
    R_ref: np.ndarray
    link_axis: np.ndarray
    direction: np.ndarray
    basis: np.ndarray
    target_velocity: np.ndarray
    def __init__(self, **fields: Any) -> None: ...

class ClosureRecord(Term):
    hard: bool
    rows: list[int]
    C: np.ndarray
    b: np.ndarray
    error: np.ndarray
    predicted: np.ndarray
    last_qdot: np.ndarray
    drift_compensation: bool
    gain: float
    jump: float
    check_step2: float
    check_change: float
    max_corrections: int
    def __init__(self, **fields: Any) -> None: ...

class HalfSpaceRows(Term):
    point: int
    C: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    normal: list[float]
    offset: float
    gain: float
    margin: float
    def __init__(self, **fields: Any) -> None: ...

class BarrierRows(Term):
    sides: list[int]
    columns: list[list[int]]
    C: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    sigma: np.ndarray
    gradient: np.ndarray
    threshold: float
    gain: float
    def __init__(self, **fields: Any) -> None: ...

class PositionLimits(Term):
    lower: np.ndarray
    upper: np.ndarray
    gain: float
    def __init__(self, **fields: Any) -> None: ...

class ConstantBox(Term):
    def __init__(self, **fields: Any) -> None: ...

class StepState:
    """A controller's step state (read and written in place by the compiled step)."""

    last_q: np.ndarray | None
    chain_q: np.ndarray | None
    last: Any
    inside: bool
    layout_key: int
    solver_revision: int
    period: float
    def __init__(self, **fields: Any) -> None: ...

class ClosureMemory:
    """The loop closure's memory of the last step: the q it produced."""

    q_next: np.ndarray | None
    def __init__(self, **fields: Any) -> None: ...

class Binding:
    result: type
    #: the result's slots' descriptors, in the order of qpctrl.control.compiled.RESULT_FIELDS
    fields: list[Any]
    record: Any
    arena: np.ndarray
    memory: ClosureMemory
    clock: Callable[[], float]
    solver: str
    solved: str
    soft_violated: str
    state: StepState
    #: the dt the layout's base box was made for (Assembly.box_dt, an array of one)
    box_dt: np.ndarray
    def __init__(self, **fields: Any) -> None: ...

class CompiledStep:
    @property
    def exitflag(self) -> int: ...
    @property
    def iterations(self) -> int: ...
    @property
    def solve_time(self) -> float: ...
    @property
    def change2(self) -> float: ...
    @property
    def x(self) -> np.ndarray: ...
    @property
    def last_qdot(self) -> np.ndarray: ...
    @property
    def last_q_next(self) -> np.ndarray: ...
    @property
    def last_continuing(self) -> bool: ...
    @property
    def last_t0(self) -> float: ...
    #: Prioritised.parameters when the terms' settings were last read (configure)
    parameters: int
    def __init__(
        self,
        model: Model,
        layout: Layout,
        object: ObjectFrame | None,
        points: list[LinkPoint],
        terms: list[Term],
    ) -> None: ...
    def step(
        self,
        q: np.ndarray,
        dt: float,
        was_inside: bool,
        continuing: bool,
        qdot: np.ndarray,
        q_next: np.ndarray,
    ) -> int: ...
    def run(self, q: np.ndarray, dt: float, was_inside: bool, t0: float) -> Any: ...
    def fast(self, q: np.ndarray, dt: float | None, revision: int, parameters: int) -> Any: ...
    def fast_entry(self) -> Callable[[np.ndarray, float | None, int, int], Any]: ...
    @property
    def writes_slots(self) -> bool: ...
    def bind(self, objects: Binding) -> None: ...
    def resolve(self, q: np.ndarray, dt: float, qdot: np.ndarray, q_next: np.ndarray) -> int: ...
    def configure(self, terms: list[Term]) -> None: ...
    def kinematics(
        self, q: np.ndarray, frame: int
    ) -> tuple[list[float], list[float], list[float]]: ...
    def phase_times(
        self, q: np.ndarray, dt: float, was_inside: bool, repeats: int
    ) -> dict[str, float]: ...

class ClosedLoop:
    """The closed-loop dynamics' kernels (csrc/dynamics.cpp; qpctrl.dynamics.ClosedLoopDynamics):
    every call on the tree's order, its results written into the arrays given at construction;
    each returns 0 (done), 1 (the passive block singular) or 2 (M_a not positive definite)."""

    def __init__(
        self,
        model: Model,
        inertias: list[list[float]],
        armature: list[float],
        gravity: list[float],
        rows: list[int],
        actuated: list[int],
        dependent: list[int],
        rtol: float,
        Sc: np.ndarray,
        M_a: np.ndarray,
        h_a: np.ndarray,
        M: np.ndarray,
        J_c: np.ndarray,
        error: np.ndarray,
    ) -> None: ...
    @property
    def nq(self) -> int: ...
    def kinematics(self, q: np.ndarray, qd: np.ndarray) -> None: ...
    def prepare(self, q: np.ndarray, qd: np.ndarray) -> int: ...
    def inverse(self, q: np.ndarray, qd: np.ndarray, qdd_a: np.ndarray, tau: np.ndarray) -> int: ...
    def direct(
        self, q: np.ndarray, qd: np.ndarray, tau_a: np.ndarray, qdd_a: np.ndarray
    ) -> int: ...
    def accelerations(
        self, q: np.ndarray, qd: np.ndarray, tau_a: np.ndarray, qdd: np.ndarray
    ) -> int: ...
    def stage(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        tau_a: np.ndarray,
        kp: float,
        kd: float,
        qdd: np.ndarray,
    ) -> int: ...
    def potential(self) -> float: ...
