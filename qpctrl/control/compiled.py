"""The compiled control step: the Python step of :class:`~qpctrl.control.Controller` in one C++ call.

The Python step is the reference: every operation of the compiled one (``csrc/step.cpp``, the
extension ``qpctrl._step``) is the Python step's, in the same order, on the same arrays, so that the
two give the same q̇ to rounding (``tests/test_compiled.py`` holds them to 1e-12 on every shipped
scenario and on random episodes). The layout of the QP stays in Python
(:class:`~qpctrl.control.assembly.Assembly`); :func:`plan` hands the compiled step the model's
kinematic tree and the addresses of the layout's arrays (the QP, the task blocks, the weights, the
boxes, the tasks' targets and errors, the closure's drift state), and each step then runs there:
kinematics, the terms' rows, the boxes, the cost, daqp's solve (warm-started as ``daqp-direct``
does), the clip of q̇, the integration and the drift the step predicts. What the Python step does
rarely is handed back to it at the point where it happens: a failed solve (the diagnosis and the
softening), the closure's drift model after a jump of q̇ (:meth:`LoopClosure.refine`, whose second
solve is compiled again) and the projection of a fast step.

A controller runs compiled when :func:`unsupported` finds nothing: solver ``"daqp-direct"``, tasks
among :class:`ObjectPointTask`, :class:`PointOnPlaneTask`, :class:`ObjectPoseTask` (on the model's
object frames), :class:`JointLimitCriterion`, :class:`PostureTask`, :class:`DampingTask`,
:class:`LinkPointTask`, constraints among :class:`LoopClosure`, :class:`JointPositionLimits`,
:class:`VelocityLimits`, :class:`LinkHalfSpace` and :class:`SingularityBarrier` rows (hard or soft), a
model of revolute joints; a layout made by a conflict (a task split or softened for one step) runs
in Python for that step.
"""

from __future__ import annotations

import time
from types import ModuleType
from typing import Any

import numpy as np
import pinocchio as pin

from qpctrl.checks import Choice
from qpctrl.constraints import (
    JointPositionLimits,
    LinkHalfSpace,
    LoopClosure,
    SingularityBarrier,
    VelocityLimits,
)
from qpctrl.priority import Prioritised
from qpctrl.tasks import (
    DampingTask,
    JointLimitCriterion,
    LinkPointTask,
    ObjectPointTask,
    ObjectPoseTask,
    PointOnPlaneTask,
    PostureTask,
)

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
TASKS: dict[type, int] = {ObjectPointTask: 0, PointOnPlaneTask: 1, ObjectPoseTask: 2,
                          JointLimitCriterion: 3, PostureTask: 4, DampingTask: 5,
                          LinkPointTask: 6}  # fmt: skip
CONSTRAINTS = (LoopClosure, JointPositionLimits, VelocityLimits, LinkHalfSpace, SingularityBarrier)
SOLVER = "daqp-direct"
_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0),
         "JointModelRZ": (0.0, 0.0, 1.0)}  # fmt: skip


def available() -> bool:
    """Whether the extension is built and imports."""
    return _step is not None


def unsupported(controller: Any) -> str:
    """Why ``controller`` cannot run compiled ("" if it can): the first term, solver or joint that
    has no compiled counterpart."""
    if _step is None:
        return f"the extension qpctrl._step is not built ({_IMPORT_ERROR})"
    if controller.solver_name != SOLVER:
        return f"solver {controller.solver_name!r} (compiled: {SOLVER!r} only)"
    objects = set()
    for task in controller.tasks:
        if type(task) not in TASKS:
            return f"task {task.name!r} ({type(task).__name__}) has no compiled counterpart"
        if hasattr(task, "obj"):
            objects.add(id(task.obj))
            if task.obj._frames is None:
                return (f"task {task.name!r}: its object frame is not the model's (a placement of "
                        "its own; compiled: the model's object frames)")  # fmt: skip
    if len(objects) > 1:
        return "tasks on more than one object frame"
    for c in controller.constraints:
        if type(c) not in CONSTRAINTS:
            return f"constraint {c.name!r} ({type(c).__name__}) has no compiled counterpart"
        if isinstance(c, SingularityBarrier) and min(len(cols) for _, cols in c._sides) < 2:
            return f"constraint {c.name!r}: an arm of fewer than 2 joints (numpy's products differ)"
    if not any(isinstance(c, LoopClosure) for c in controller.constraints):
        return "no loop closure"
    if sum(isinstance(c, JointPositionLimits) for c in controller.constraints) > 1:
        return "more than one set of joint position limits"
    return _unsupported_model(controller.robot.model)


def _unsupported_model(model: pin.Model) -> str:
    if model.nq != model.nv:
        return f"the model has nq = {model.nq} ≠ nv = {model.nv}"
    for j in range(1, model.njoints):
        joint = model.joints[j]
        kind = joint.shortname()
        if kind not in _AXES and kind != "JointModelRevoluteUnaligned":
            return f"joint {model.names[j]!r} is a {kind} (compiled: revolute joints)"
    return ""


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


def _tree(model: pin.Model, frames: list[int]) -> dict[str, Any]:
    axes: list[tuple[float, ...]] = [(0.0, 0.0, 1.0)]
    for j in range(1, model.njoints):
        joint = model.joints[j]
        aligned = _AXES.get(joint.shortname())
        # revolute about an unaligned axis otherwise
        axes.append(aligned or tuple(float(a) for a in joint.extract().axis))
    return {
        "nq": model.nq,
        "parents": [int(p) for p in model.parents],
        "idx_q": [int(model.joints[j].idx_q) if j else 0 for j in range(model.njoints)],
        "placements": [_placement(model.jointPlacements[j]) for j in range(model.njoints)],
        "axes": [list(a) for a in axes],
        "kinds": ["", *(model.joints[j].shortname() for j in range(1, model.njoints))],
        "frames": [
            (int(model.frames[f].parentJoint), _placement(model.frames[f].placement))
            for f in frames
        ],
    }


class Plan:
    """A compiled step for one layout (:class:`Assembly`) of a controller's QP."""

    def __init__(self, controller: Any, assembly: Assembly) -> None:
        assert _step is not None
        robot = controller.robot
        model = robot.model
        chain = controller.chain
        closure = controller.closure
        qp = assembly.qp
        frames = [chain.frame_a, chain.frame_b]
        obj = next((t.obj for t in controller.tasks if hasattr(t, "obj")), None)
        spec: dict[str, Any] = {"n_in": qp.n_in, "n_eq": qp.n_eq, "object": obj is not None}
        if obj is not None:  # its two frames in the model (unsupported() checked they exist)
            assert obj._frames is not None
            frames += list(obj._frames)
            spec["object_frame"] = {"frames": (2, 3), "Ra": obj._Ra.reshape(-1)}
        # the link points of the tasks and half-spaces, each once, with its frame
        points: dict[int, int] = {}
        point_specs: list[dict[str, Any]] = []
        for term in [*controller.tasks, *controller.constraints]:
            if not isinstance(term, (LinkPointTask, LinkHalfSpace)):
                continue
            point = term.point
            if id(point) not in points:
                points[id(point)] = len(point_specs)
                point_specs.append({"frame": len(frames), "offset": point.offset})
                frames.append(point.frame_id)
        spec["points"] = point_specs
        spec.update(_tree(model, frames))
        blas = numpy_blas()
        if blas is not None:
            spec["blas"] = blas
        solver = daqp_functions()
        if solver is not None:
            spec["daqp"] = solver
        spec["qp"] = {
            "H": qp.H, "f": qp.f, "rows": qp.rows, "upper": qp.upper, "lower": qp.lower,
            "Js": assembly.Js, "vs": assembly.vs, "sw_rows": assembly._sw_rows,
            "Jw": assembly._Jw, "vw": assembly._vw, "neg_sw": assembly._neg_sw,
        }  # fmt: skip
        self.tasks: list[Any] = []
        tasks = []
        for fill, J, v in assembly._task_fills:
            task = fill.__self__  # type: ignore[attr-defined]  # a bound fill (not a split task's)
            entry: dict[str, Any] = {"kind": TASKS[type(task)], "gain": task.gain, "J": J, "v": v,
                                     "error": task._error}  # fmt: skip
            if isinstance(task, PointOnPlaneTask):
                entry["plane"] = task.plane
            elif isinstance(task, PostureTask):
                entry.update(target=task.target, index=[int(i) for i in task.index])
            elif isinstance(task, LinkPointTask):
                entry.update(target=task.target, target_velocity=task.target_velocity,
                             point=points[id(task.point)], task=task,
                             has_target=bool(task._has_target))  # fmt: skip
            elif isinstance(task, DampingTask):
                pass
            elif isinstance(task, JointLimitCriterion):
                entry.update(
                    lower=task.lower, upper=task.upper, middle=task.middle, span=task.span,
                    scale=task.scale, bounded=task.bounded.astype(float), Z=task.Z,
                    steep=task.kind == "steep", zone=task.zone, max_step=task.max_step,
                )  # fmt: skip
            elif isinstance(task, ObjectPoseTask):
                entry["target"] = task.target_buffer
                entry["target_velocity"] = task.target_velocity
            else:
                entry["target"] = task.target
                entry["target_velocity"] = task.target_velocity
            tasks.append(entry)
            self.tasks.append(task)
        spec["tasks"] = tasks
        damping = []
        for e, lm, sr in assembly.damping_terms:
            d: dict[str, Any] = {"error": e}
            if lm is not None:
                d["lm"] = np.ascontiguousarray(lm, dtype=float)
            if type(sr) is float:
                d["sr"] = sr
            else:
                d["sr_weight"] = np.ascontiguousarray(sr, dtype=float)
            damping.append(d)
        spec["damping"] = damping
        spec["progress"] = {
            "state": controller._progress, "qdot": controller._progress_qdot,
            "errors": assembly.errors, "rows": assembly.progress_rows.tolist(),
            "error_rows": assembly._progress_errors.tolist(),
            "w": assembly._progress_w.tolist(), "tag": assembly.progress_tag,
            "nu_max": NU_MAX, "floor": PROGRESS_FLOOR,
            "energy_floor": assembly.progress_energy_floor,
            "reversal_floor": controller._reversal_floor, "nu_memory": NU_MEMORY,
            "reversal_share": REVERSAL_SHARE,
        }  # fmt: skip
        assert closure is not None
        C, b = next((J, v) for c, J, v in assembly.hard + assembly.soft if c is closure)
        self.closure_rows = (C, b)
        closure._C = C  # the views its rows() would set (its after_step and refine read them)
        closure._rhs = b
        spec["closure"] = {
            "hard": closure.hard, **_closure_settings(closure),
            "rows": [int(r) for r in closure._rows], "C": C, "b": b, "error": closure.error,
            "predicted": closure._predicted, "last_qdot": closure._last_qdot,
        }  # fmt: skip
        limits = controller.position_limits
        box: dict[str, Any] = {
            "lb": assembly.lb, "ub": assembly.ub, "base_lb": assembly.base_lb,
            "base_ub": assembly.base_ub, "robot_lower": np.array(robot.lower, dtype=float),
            "robot_upper": np.array(robot.upper, dtype=float),
            "limited": bool(controller._limited),
        }  # fmt: skip
        #: the joint position limits whose box the step makes (their gain a setting)
        self.limits: JointPositionLimits | None = None
        if assembly.dynamic_boxes:
            assert assembly.dynamic_boxes == [limits]
            self.limits = limits
            box.update(q_lower=limits.lower, q_upper=limits.upper, gain=limits.gain)
        spec["box"] = box
        #: the half-spaces' and barriers' rows, hard or soft (a soft row's slack variable is a
        #: column of the QP after the joints', set once by the layout; unsupported() refused others)
        self.half_spaces: list[LinkHalfSpace] = []
        self.barriers: list[SingularityBarrier] = []
        rows, barriers = [], []
        for c, C, lo, hi in assembly.rows:
            if isinstance(c, SingularityBarrier):
                self.barriers.append(c)
                arms = [
                    (0 if side == "a" else 1, [int(i) for i in cols]) for side, cols in c._sides
                ]
                barriers.append({"arms": arms, "C": C, "lower": lo, "upper": hi, "sigma": c.sigma,
                                 "gradient": c._gradient})  # fmt: skip
                continue
            assert isinstance(c, LinkHalfSpace)
            self.half_spaces.append(c)
            rows.append({"point": points[id(c.point)], "C": C, "lower": lo, "upper": hi})
        spec["half_spaces"] = rows
        spec["barriers"] = barriers
        self.spec = spec
        self.core = _step.CompiledStep(spec)
        self.core.bind({
            "result": StepResult, "record": assembly.record, "arena": qp.arena,
            "closure": closure, "clock": time.perf_counter, "solver": controller.solver_name,
            "solved": DAQP_STATUS[1], "soft_violated": DAQP_STATUS[2], "prioritised": Prioritised,
            "assembly": assembly,
        })  # fmt: skip
        #: ``core.fast`` through CPython's vectorcall (Controller.step's usual call)
        self.fast = self.core.fast_entry()
        self.closure = closure
        self.refresh()

    def adopt(self) -> None:
        """Make this plan the controller's again (a cached layout's): the closure's views of its
        rows are this layout's."""
        self.closure._C, self.closure._rhs = self.closure_rows

    def refresh(self) -> None:
        """Read the settings it holds again (the tasks' gains, the closure's), when one changed."""
        half_spaces = [
            {"normal": [float(x) for x in c.normal], "offset": float(c.offset),
             "gain": float(c.gain), "margin": float(c.margin)}
            for c in self.half_spaces
        ]  # fmt: skip
        barriers = [(float(c.threshold), float(c.gain)) for c in self.barriers]
        criteria = [(t.kind == "steep", float(t.zone), float(t.max_step)) for t in self.tasks
                    if isinstance(t, JointLimitCriterion)]  # fmt: skip
        limits = self.limits
        self.core.configure([t.gain for t in self.tasks], _closure_settings(self.closure),
                            half_spaces, barriers, criteria,
                            float(limits.gain) if limits is not None else 1.0)  # fmt: skip
        self.parameters = self.core.parameters = Prioritised.parameters


def _closure_settings(closure: LoopClosure) -> dict[str, Any]:
    return {
        "drift_compensation": bool(closure.drift_compensation), "gain": float(closure.gain),
        "jump": float(closure.jump), "check_step2": float(closure.check_step2),
        "check_change": float(closure.check_change),
        "max_corrections": int(closure.max_corrections),
    }  # fmt: skip


def plan(controller: Any, assembly: Assembly) -> tuple[Plan | None, str]:
    """The compiled step of this layout, or None and why not."""
    reason = unsupported(controller)
    if not reason:
        if any(not hasattr(fill, "__self__") for fill, _, _ in assembly._task_fills):
            reason = "a task split between the equalities and the cost (a conflict)"
        elif len(assembly.dynamic_boxes) > 1 or any(
            not isinstance(c, JointPositionLimits) for c in assembly.dynamic_boxes
        ):
            reason = "a box that is not the joint position limits"
    if reason:
        return None, reason
    return Plan(controller, assembly), ""
