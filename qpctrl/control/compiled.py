"""The compiled control step: the Python step of :class:`~qpctrl.control.Controller` in one C++ call.

The Python step is the reference: every operation of the compiled one (``csrc/step.cpp``, the
extension ``qpctrl._step``) is the Python step's, in the same order, on the same arrays, so that the
two give the same q̇ to rounding (``tests/test_compiled.py`` holds them to 1e-12 on every shipped
scenario and on random episodes). The layout of the QP stays in Python
(:class:`~qpctrl.control.assembly.Assembly`); :class:`Plan` hands the compiled step the model's
kinematic tree and the layout's arrays (the QP, the task blocks, the weights, the boxes), and each
step then runs there: kinematics, the terms' rows, the boxes, the cost, daqp's solve (warm-started
as ``daqp-direct`` does), the clip of q̇, the integration and the drift the step predicts. What the
Python step does rarely is handed back to it at the point where it happens: a failed solve (the
diagnosis and the softening), the closure's drift model after a jump of q̇
(:meth:`LoopClosure.refine`, whose second solve is compiled again) and the projection of a fast step.

**How a term hands itself to the compiled step.** The handoff is typed: every piece is a record, a
class of ``qpctrl._step`` with typed fields (``_step.Model``, ``_step.Layout``, ``_step.Binding``,
and one per kind of term: ``_step.ObjectPointTask``, ``_step.LinkOrientationTask``,
``_step.ClosureRecord``, ``_step.HalfSpaceRows``, ...), whose arrays are the term's own numpy
arrays (the C++ reads and writes them in place, as the Python step does). Each term class builds its
record in its own module, in one method::

    def compiled(self, ctx: compiled.Context) -> record | str

which returns its record (made from ``ctx.step``, the extension module, with the term's own
arrays and settings; ``ctx.frame(frame_id)`` and ``ctx.point(link_point)`` give the index of a frame
or of a link point in the compiled kinematics) or a string saying why it has no compiled counterpart.
:class:`Plan` iterates the layout's terms, asks each for its record and adds what the layout knows
(a task's block of rows ``J``, its ``v``, its ``error`` and ``gain``; a row constraint's ``C``,
``lower``, ``upper``; the closure's ``C`` and ``b``); :func:`unsupported` asks the same method. A term
class without a ``compiled`` method of its own (a subclass that does not declare one, a user's task)
runs the Python step, its reason named. The C++ side reads no dict and no Python attribute by name:
when a setting changes (:attr:`Prioritised.parameters`) the plan asks the terms for their records
again and the step reads their settings (:meth:`Plan.refresh`). What a step reads and leaves of the
controller is its step state, a typed record too (:func:`step_state`: ``_step.StepState``, the
controller's ``_last_q``, ``_inside``, ``dt``, ``last``, ... are its fields; :class:`PythonStepState`
without the extension), the closure's last q its ``_step.ClosureMemory``, the base box's dt
``Assembly.box_dt`` (read in place); ``Prioritised``'s counters come as the one-call step's arguments
and the result's slots as their descriptors (:func:`result_fields`).

**A new kind with a kernel** (the link orientation task, ``tasks/link_orientation.py``, is the
example): its record (a struct deriving ``TaskRecord`` in ``csrc/step.cpp``, bound in its
``PYBIND11_MODULE``, and typed in ``qpctrl/_step.pyi``), its case of ``TaskKind`` and its kernel in
``Step::fill_task`` (for the link orientation: ``Step::fill_orientation``, the task's own numpy
operations in its order), and its ``compiled`` method in its module; nothing here changes.

A controller runs compiled when :func:`unsupported` finds nothing: solver ``"daqp-direct"``, every
task and constraint with a record (the built-in tasks: the object point, point on plane and pose on
the model's object frames, the joint-limit criterion, posture, damping, link point and link
orientation; the built-in constraints: the loop closure, joint position limits, velocity bounds,
half-spaces and singularity barriers, hard or soft), a loop closure, a model of revolute and
prismatic joints (a continuous joint carried by its angle, :mod:`qpctrl.models.joints`); a
layout made by a conflict (a task split or softened for one step) runs in Python for that step.
"""

from __future__ import annotations

import time
from types import ModuleType
from typing import Any

import numpy as np
import pinocchio as pin

from qpctrl.checks import Choice
from qpctrl.priority import Prioritised

from .assembly import NU_MAX, NU_MEMORY, PROGRESS_FLOOR, REVERSAL_SHARE, Assembly
from .result import StepResult
from .solvers import _DAQP_STATUS as DAQP_STATUS

try:
    import qpctrl._step as _compiled_step
except ImportError as exc:  # not built: the Python step only
    _IMPORT_ERROR = str(exc)
    _step: ModuleType | None = None
else:
    _IMPORT_ERROR = ""
    _step = _compiled_step

#: a controller's implementation
IMPLEMENTATION = Choice(("auto", "compiled", "python"))
SOLVER = "daqp-direct"
_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0),
         "JointModelRZ": (0.0, 0.0, 1.0), "JointModelPX": (1.0, 0.0, 0.0),
         "JointModelPY": (0.0, 1.0, 0.0), "JointModelPZ": (0.0, 0.0, 1.0)}  # fmt: skip
_UNALIGNED = ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned")


def available() -> bool:
    """Whether the extension is built and imports."""
    return _step is not None


class PythonStepState:
    """A controller's step state where the extension is not built: the fields of
    ``_step.StepState`` (which the compiled step reads and writes in place), in Python."""

    __slots__ = ("chain_q", "inside", "last", "last_q", "layout_key", "period", "solver_revision")

    def __init__(self) -> None:
        #: the q the last step produced (None: none, or a q of the caller's)
        self.last_q: np.ndarray | None = None
        #: the q the Python chain has yet to be updated to (None: up to date)
        self.chain_q: np.ndarray | None = None
        #: the last step's result
        self.last: StepResult | None = None
        #: the last q produced was inside its position limits (the bounds cannot cross)
        self.inside = False
        #: Prioritised.revision * 1000003 + solver_revision of the layout the controller has
        #: (-1: a new layout is due)
        self.layout_key = -1
        #: bumped by each change of solver
        self.solver_revision = 0
        #: the controller's period dt (s)
        self.period = 0.01


def step_state() -> Any:
    """A new controller's step state: the extension's ``StepState`` (typed, read and written in
    place by the compiled step), or :class:`PythonStepState` when the extension is not built."""
    return PythonStepState() if _step is None else _step.StepState()


#: the fields of StepResult a compiled step writes, in its order (csrc/step.cpp's
#: CompiledStep::Field): their slots' descriptors are handed to it (Binding.fields)
RESULT_FIELDS = ("_record", "q", "qdot", "start", "dt", "status", "softened", "solver",
                 "iterations", "solve_time", "implementation", "_arena", "step_time")  # fmt: skip


def result_fields(cls: type) -> list[Any]:
    """The slots' descriptors of ``cls`` (StepResult or a subclass) for :data:`RESULT_FIELDS`."""
    out = []
    for name in RESULT_FIELDS:
        owner = next((k for k in cls.__mro__ if name in vars(k)), None)
        if owner is None:
            raise ValueError(f"result: {cls.__name__} has no field {name!r} (StepResult's)")
        out.append(vars(owner)[name])
    return out


class Context:
    """What a term's ``compiled(ctx)`` method builds its record with (see the module docstring):
    ``step``, the extension module (its record classes), and the indices of the frames and link
    points the compiled kinematics computes, each registered once."""

    def __init__(self, step: ModuleType, frames: list[int]) -> None:
        self.step = step
        #: the model's frame ids the compiled kinematics updates, in its order (the loop's two first)
        self.frames = list(frames)
        #: the link points' records, in the order of their indices
        self.points: list[Any] = []
        #: the held object's record (None: no task on the object)
        self.object: Any = None
        self._points: dict[int, int] = {}
        self._object: int | None = None

    def frame(self, frame_id: int) -> int:
        """The index of the model's frame ``frame_id`` in the compiled kinematics (added once)."""
        frame_id = int(frame_id)
        if frame_id not in self.frames:
            self.frames.append(frame_id)
        return self.frames.index(frame_id)

    def point(self, point: Any) -> int:
        """The index of a :class:`~qpctrl.kinematics.LinkPoint` (its frame and its offset, read in
        place) among the compiled step's link points (added once: terms on one point share it)."""
        index = self._points.get(id(point))
        if index is None:
            index = self._points[id(point)] = len(self.points)
            self.points.append(self.step.LinkPoint(frame=self.frame(point.frame_id),
                                                   offset=point.offset))  # fmt: skip
        return index

    def object_frame(self, obj: Any, frames: tuple[int, int], Ra: np.ndarray) -> str:
        """Register the held object (its two frames in the model, its orientation in frame A):
        "" or why not (a second object)."""
        if self._object is not None and self._object != id(obj):
            return "tasks on more than one object frame"
        if self._object is None:
            self._object = id(obj)
            self.object = self.step.ObjectFrame(
                frame_a=self.frame(frames[0]), frame_b=self.frame(frames[1]), Ra=Ra
            )
        return ""


def record(term: Any, ctx: Context, role: str) -> Any:
    """``term``'s record for the compiled step, or a string: why it has none (its class declares no
    ``compiled`` method of its own, or the method says why)."""
    own = type(term).__dict__.get("compiled")
    if own is None:
        return f"{role} {term.name!r} ({type(term).__name__}) has no compiled counterpart"
    out = term.compiled(ctx)
    if isinstance(out, str):
        return f"{role} {term.name!r}: {out}"
    return out


def unsupported(controller: Any) -> str:
    """Why ``controller`` cannot run compiled ("" if it can): the solver, the first term without a
    compiled counterpart (asked to its class: its ``compiled`` method), or a joint."""
    if _step is None:
        return f"the extension qpctrl._step is not built ({_IMPORT_ERROR})"
    if controller.solver_name != SOLVER:
        return f"solver {controller.solver_name!r} (compiled: {SOLVER!r} only)"
    ctx = Context(_step, [controller.chain.frame_a, controller.chain.frame_b])
    limits = 0
    for role, terms in (("task", controller.tasks), ("constraint", controller.constraints)):
        for term in terms:
            out = record(term, ctx, role)
            if isinstance(out, str):
                return out
            limits += isinstance(out, _step.PositionLimits)
    if controller.closure is None:
        return "no loop closure"
    if limits > 1:
        return "more than one set of joint position limits"
    return _unsupported_model(controller.robot.model)


def _unsupported_model(model: pin.Model) -> str:
    if model.nq != model.nv:
        return f"the model has nq = {model.nq} ≠ nv = {model.nv}"
    for j in range(1, model.njoints):
        joint = model.joints[j]
        kind = joint.shortname()
        if kind not in _AXES and kind not in _UNALIGNED:
            return f"joint {model.names[j]!r} is a {kind} (compiled: revolute and prismatic joints)"
    return ""


def closed_loop(
    model: pin.Model,
    frames: tuple[int, int],
    rows: list[int],
    actuated: list[int],
    dependent: list[int],
    rtol: float,
    arrays: dict[str, np.ndarray],
) -> tuple[Any, str]:
    """The compiled kernels of a closed-loop dynamic model (qpctrl.dynamics.ClosedLoopDynamics:
    ``_step.ClosedLoop``) on ``model`` (its joints, inertias, armature and gravity; ``frames`` the
    loop's A and B), writing into ``arrays`` (the model's own: ``Sc``, ``M_a``, ``h_a``, ``M``,
    ``J_c``, ``error``); or None and why not (the extension not built, a joint it has not)."""
    if _step is None:
        return None, f"the extension qpctrl._step is not built ({_IMPORT_ERROR})"
    reason = _unsupported_model(model)
    if reason:
        return None, reason
    inertias = []
    for Y in model.inertias:
        inertias.append([float(Y.mass), *(float(c) for c in Y.lever),
                         *np.asarray(Y.inertia, dtype=float).reshape(-1).tolist()])  # fmt: skip
    core = _step.ClosedLoop(
        model=_model(_step, model, list(frames)), inertias=inertias,
        armature=[float(a) for a in model.armature],
        gravity=[float(g) for g in model.gravity.linear], rows=rows, actuated=actuated,
        dependent=dependent, rtol=rtol, **arrays,
    )  # fmt: skip
    return core, ""


def _addresses(lib: Any, names: list[str]) -> tuple[int, ...]:
    """The addresses of these C functions of a loaded library (AttributeError if one is missing)."""
    import ctypes

    found = tuple(ctypes.cast(getattr(lib, name), ctypes.c_void_p).value or 0 for name in names)
    if not all(found):
        raise AttributeError("a function at address 0")
    return found


def numpy_blas() -> tuple[int, ...] | None:
    """The addresses of cblas_dsyrk, cblas_dgemv, cblas_ddot, cblas_dgemm and LAPACK's dgesdd in
    the OpenBLAS numpy calls (the one its wheel bundles, ``numpy.libs/libscipy_openblas64_*``), or
    None (another numpy build: the compiled step then sums in loops and takes Eigen's SVD, the same
    to rounding)."""
    global _BLAS
    if _BLAS is None:
        import ctypes
        from pathlib import Path

        _BLAS = ()
        libs = Path(np.__file__).resolve().parent.parent / "numpy.libs"
        for path in sorted(libs.glob("libscipy_openblas64_*.so")):
            try:
                names = [f"scipy_cblas_{n}64_" for n in ("dsyrk", "dgemv", "ddot", "dgemm")]
                names.append("scipy_dgesdd_64_")
                _BLAS = _addresses(ctypes.CDLL(str(path)), names)
                break
            except (OSError, AttributeError):
                continue
    return _BLAS or None


_BLAS: tuple[int, ...] | None = None

#: daqp's functions the compiled step calls, in its order
DAQP_FUNCTIONS = ("allocate_daqp_settings", "setup_daqp_main", "daqp_update_ldp", "daqp_solve",
                  "free_daqp_workspace", "free_daqp_ldp")  # fmt: skip


def daqp_functions() -> tuple[int, ...] | None:
    """The addresses of daqp's C functions in the daqp wheel's extension module, the solver of the
    Python step's ``daqp-direct`` (it exports them), or None (the compiled step then calls its own
    build of daqp's sources)."""
    global _DAQP
    if _DAQP is None:
        import ctypes

        import daqp

        try:
            _DAQP = _addresses(ctypes.CDLL(daqp.__file__), list(DAQP_FUNCTIONS))
        except (OSError, AttributeError):
            _DAQP = ()
    return _DAQP or None


_DAQP: tuple[int, ...] | None = None


def _placement(M: pin.SE3) -> list[float]:
    return [*np.asarray(M.rotation, dtype=float).reshape(-1).tolist(), *M.translation.tolist()]


def _model(step: ModuleType, model: pin.Model, frames: list[int]) -> Any:
    """The model's record: its joints (revolute, prismatic), placements and axes, and ``frames`` (their
    parent joints and placements), in the compiled kinematics' order."""
    axes: list[list[float]] = [[0.0, 0.0, 1.0]]
    for j in range(1, model.njoints):
        joint = model.joints[j]
        aligned = _AXES.get(joint.shortname())
        # revolute or prismatic along an unaligned axis otherwise
        axes.append(list(aligned or (float(a) for a in joint.extract().axis)))
    return step.Model(
        nq=model.nq,
        parents=[int(p) for p in model.parents],
        idx_q=[int(model.joints[j].idx_q) if j else 0 for j in range(model.njoints)],
        placements=[_placement(model.jointPlacements[j]) for j in range(model.njoints)],
        axes=axes,
        kinds=["", *(model.joints[j].shortname() for j in range(1, model.njoints))],
        frame_joints=[int(model.frames[f].parentJoint) for f in frames],
        frame_placements=[_placement(model.frames[f].placement) for f in frames],
    )


class Plan:
    """A compiled step for one layout (:class:`Assembly`) of a controller's QP: the terms' records
    (each from its ``compiled`` method) with the layout's blocks, and the step made from them."""

    def __init__(self, controller: Any, assembly: Assembly) -> None:
        assert _step is not None
        robot = controller.robot
        chain = controller.chain
        closure = controller.closure
        assert closure is not None
        #: the equality constraints (compiled: the loop closure alone)
        self.equalities = [c for c in controller.constraints if c.kind == "equality"]
        self.assembly = assembly
        self.closure = closure
        self.ctx = Context(_step, [chain.frame_a, chain.frame_b])
        #: the closure's block of the QP (its rows C and right-hand side b)
        self.closure_rows = next(
            (J, v) for c, J, v in assembly.hard + assembly.soft if c is closure
        )
        closure.use_rows(*self.closure_rows)  # (its after_step and refine read them)
        terms = self.records()
        qp = assembly.qp
        layout = _step.Layout(
            n_in=qp.n_in, n_eq=qp.n_eq, H=qp.H, f=qp.f, rows=qp.rows, upper=qp.upper,
            lower=qp.lower, Js=assembly.Js, vs=assembly.vs, sw_rows=assembly._sw_rows,
            Jw=assembly._Jw, vw=assembly._vw, neg_sw=assembly._neg_sw, lb=assembly.lb,
            ub=assembly.ub, base_lb=assembly.base_lb, base_ub=assembly.base_ub,
            robot_lower=np.array(robot.lower, dtype=float),
            robot_upper=np.array(robot.upper, dtype=float), limited=bool(controller._limited),
            damping=[_damping(_step, e, lm, sr) for e, lm, sr in assembly.damping_terms],
            progress_state=controller._progress, progress_qdot=controller._progress_qdot,
            errors=assembly.errors, progress_rows=assembly.progress_rows.tolist(),
            progress_error_rows=assembly._progress_errors.tolist(),
            progress_w=assembly._progress_w.tolist(), progress_tag=assembly.progress_tag,
            nu_max=NU_MAX, progress_floor=PROGRESS_FLOOR,
            energy_floor=assembly.progress_energy_floor,
            reversal_floor=controller._reversal_floor, nu_memory=NU_MEMORY,
            reversal_share=REVERSAL_SHARE, blas=list(numpy_blas() or ()),
            daqp=list(daqp_functions() or ()),
        )  # fmt: skip
        ctx = self.ctx
        frames = list(ctx.frames)  # (the record is read, never written, by the steps made from it)
        self.model = robot.memo(("compiled.model", tuple(frames)),
                                lambda: _model(_step, robot.model, frames))  # fmt: skip
        self.layout = layout
        self.terms = terms
        self.core = _step.CompiledStep(self.model, layout, ctx.object, ctx.points, terms)
        memory = closure.memory
        if not isinstance(memory, _step.ClosureMemory):  # (shared by every plan of the closure)
            memory = closure.use_memory(_step.ClosureMemory())  # (it carries its q over)
        self.binding = _step.Binding(
            result=StepResult, fields=result_fields(StepResult), record=assembly.record,
            arena=qp.arena, memory=memory, clock=time.perf_counter, solver=controller.solver_name,
            solved=DAQP_STATUS[1], soft_violated=DAQP_STATUS[2], state=controller._state,
            box_dt=assembly.box_dt,
        )  # fmt: skip
        self.core.bind(self.binding)
        #: ``core.fast`` through CPython's vectorcall (Controller.step's usual call)
        self.fast = self.core.fast_entry()
        self.parameters = self.core.parameters = Prioritised.parameters

    def records(self, blocks: bool = True) -> list[Any]:
        """Every term's record, with the layout's blocks (``blocks``; without them for
        :meth:`refresh`, which reads the settings only): the tasks' (in the layout's order of
        fills), the closure's, the row constraints' and the boxes'; ValueError if a term has none
        (:func:`plan` asked :func:`unsupported` first) or the layout is not one the step makes."""
        assert _step is not None
        ctx, assembly = self.ctx, self.assembly
        out: list[Any] = []

        def take(term: Any, role: str) -> Any:
            rec = record(term, ctx, role)
            if isinstance(rec, str):
                raise ValueError(rec)
            out.append(rec)
            return rec

        for fill, J, v in assembly._task_fills:
            task = fill.__self__  # type: ignore[attr-defined]  # a bound fill (not a split task's)
            rec = take(task, "task")
            rec.gain = float(task.gain)
            if blocks:
                rec.J, rec.v, rec.error = J, v, task.error
        if len(self.equalities) > 1:
            raise ValueError("more than one equality constraint (compiled: the loop closure)")
        rec = take(self.closure, "constraint")
        if blocks:
            rec.C, rec.b = self.closure_rows
        #: the half-spaces' and barriers' rows, hard or soft (a soft row's slack variable is a
        #: column of the QP after the joints', set once by the layout)
        for c, C, lo, hi in assembly.rows:
            rec = take(c, "constraint")
            if blocks:
                rec.C, rec.lower, rec.upper = C, lo, hi
        for c in assembly.boxes:
            rec = take(c, "constraint")
            dynamic = any(c is d for d in assembly.dynamic_boxes)
            if dynamic != isinstance(rec, _step.PositionLimits):
                raise ValueError(
                    f"constraint {c.name!r}: a box that is not the joint position limits"
                )
        if len(assembly.dynamic_boxes) > 1:
            raise ValueError("more than one box that changes with q")
        return out

    def adopt(self) -> None:
        """Make this plan the controller's again (a cached layout's): the closure's views of its
        rows are this layout's."""
        self.closure.use_rows(*self.closure_rows)

    def refresh(self) -> None:
        """Read the terms' settings again (a gain, the closure's, a half-space's, ...: one changed),
        from their records made anew."""
        self.core.configure(self.records(blocks=False))
        self.parameters = self.core.parameters = Prioritised.parameters


def _damping(step: ModuleType, error: np.ndarray, lm: np.ndarray | None,
             sr: np.ndarray | float) -> Any:  # fmt: skip
    """A soft task's damping μ (:attr:`Assembly.damping_terms`) as its record."""
    d = step.Damping(error=error)
    if lm is not None:
        d.lm = np.ascontiguousarray(lm, dtype=float)
    if type(sr) is float:
        d.sr = sr
    else:
        d.sr_weight = np.ascontiguousarray(sr, dtype=float)
    return d


def plan(controller: Any, assembly: Assembly) -> tuple[Plan | None, str]:
    """The compiled step of this layout, or None and why not."""
    reason = unsupported(controller)
    if not reason:
        if any(not hasattr(fill, "__self__") for fill, _, _ in assembly._task_fills):
            reason = "a task split between the equalities and the cost (a conflict)"
        elif len(assembly.dynamic_boxes) > 1:
            reason = "more than one box that changes with q"
    if reason:
        return None, reason
    return Plan(controller, assembly), ""
