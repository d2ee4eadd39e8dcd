"""User-defined tasks without forking: a task written in the user's own file, run by the QP.

A user task is any class with the Pink-like pair

    error(view) -> (m,)        e = x_ref − x, the task's error in its own coordinates
    jacobian(view) -> (m, n)   J = ∂x/∂q (n = robot.nq), so that J q̇ = ẋ

and the controller asks of it what it asks of every task (:mod:`qpctrl.tasks.base`):

    J q̇ = v* = (gain / dt) · e

(hard: an equality; soft: the cost ``weight`` · ‖J q̇ − v*‖²). The sign matters: ``error`` is
where the task wants to go minus where it is, as the built-in tasks' e; a task that returns
x − x_ref runs away from its target. ``view`` is a :class:`TaskView`: the configuration ``q``,
the step ``dt``, the ``robot``, and any frame's ``placement`` and ``jacobian`` (LOCAL_WORLD_ALIGNED,
the twist convention of :mod:`qpctrl.kinematics.chain`), read from the controller's own kinematics
pass: a user task adds no forward kinematics.

:class:`UserTask` wraps such an object as a :class:`~qpctrl.tasks.Task` (priority, weight, gain,
dampings as every task's options) and checks every value it returns: a wrong shape, a NaN or an
exception raised in the user's code stops the step with a :class:`UserTaskError` naming the file,
the class and what was wrong, never a NaN in the QP. :func:`load_user_task` makes the object from
a scenario's ``type = "my_tasks.py:KeepLevel"`` and the fields of its ``[[tasks]]`` table.

A user task has no compiled counterpart: a controller with one runs the Python step, and its
``python_reason`` names the task.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import keyword
import sys
import weakref
from collections.abc import Callable, Mapping
from pathlib import Path
from types import ModuleType
from typing import Any, Unpack

import numpy as np
import pinocchio as pin

from qpctrl.checks import shorten, shorten_path, suggestion
from qpctrl.errors import QpctrlError
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot

from .base import Task, TaskOptions

__all__ = ["TaskView", "UserTask", "UserTaskError", "describe", "load_user_task"]

#: the two methods a user task's class must have
METHODS = ("error", "jacobian")
#: the prefix of the module names under which user files are loaded (see :func:`load_user_task`)
MODULE_PREFIX = "qpctrl_user_task_"
#: the period the view shows at the first call of ``error`` (the one that gives the task's dim)
PROBE_DT = 0.01


class UserTaskError(QpctrlError, ValueError):
    """A user-defined task that cannot be loaded or run: a file or class that is not there, a
    constructor that does not take the fields given, a method that raised or returned a wrong shape
    or a non-finite value. The message names the file and the class (and the field or frame)."""


def describe(cls: type) -> str:
    """``"user task KeepLevel ('/home/me/my_tasks.py')"``: a user task's class and where it comes
    from, for messages (its file's path, or its module when it has no file)."""
    module = sys.modules.get(cls.__module__)
    where = getattr(module, "__file__", None)
    origin = shorten_path(where) if where else f"module {cls.__module__!r}"
    return f"user task {cls.__qualname__} ({origin})"


class TaskView:
    """What a user task sees at each step: the controller's kinematics at this step's q.

    Made once per controller (per :class:`~qpctrl.kinematics.ClosedChain`) and refreshed by each
    step (:meth:`refresh`: the step's ``dt``; the chain's own update has done the kinematics). Frame
    names are checked and their ids looked up once per name.

    Attributes:
        robot: the :class:`~qpctrl.models.Robot` the controller drives.
        dt: this step's period (s).
    """

    def __init__(self, robot: Robot, chain: ClosedChain, owner: str = "user task") -> None:
        self.robot = robot
        self.dt = 0.0
        self._chain = chain
        self._owner = owner
        self._ids: dict[str, int] = {}
        self._q: np.ndarray | None = None
        self._q_stamp = -1

    def refresh(self, dt: float) -> None:
        """Start a step of period ``dt`` (s) at the chain's last update (no kinematics here)."""
        self.dt = dt

    @property
    def q(self) -> np.ndarray:
        """This step's configuration (nq,), a read-only view (rad, m for a prismatic joint)."""
        chain = self._chain
        if self._q is None or self._q_stamp != chain.stamp:
            q = np.asarray(chain.q).view()
            q.flags.writeable = False
            self._q, self._q_stamp = q, chain.stamp
        return self._q

    def frame_id(self, frame: str) -> int:
        """The pinocchio id of ``frame`` (looked up once per name); :class:`UserTaskError` naming
        the task, the frame and the closest valid names when the model has no such frame."""
        fid = self._ids.get(frame) if isinstance(frame, str) else None
        if fid is not None:
            return fid
        model = self.robot.model
        if not isinstance(frame, str) or not model.existFrame(frame):
            valid = sorted({str(f.name) for f in model.frames})
            hint = suggestion(frame, valid) if isinstance(frame, str) else ""
            raise UserTaskError(
                f"{self._owner}: frame {shorten(frame)}: expected the name of a frame of model "
                f"{self.robot.name!r}{hint}"
            )
        fid = int(model.getFrameId(frame))
        self._ids[frame] = fid
        return fid

    def placement(self, frame: str) -> pin.SE3:
        """⁰M_frame: the frame's placement in the base frame at this step (a copy)."""
        return self._chain.data.oMf[self.frame_id(frame)].copy()

    def jacobian(self, frame: str) -> np.ndarray:
        """⁰J_frame (6 × nq, LOCAL_WORLD_ALIGNED: the twist [v; ω] of the frame's origin in the base
        frame's axes), read-only; computed from this step's joint Jacobians once per frame."""
        J = self._chain.frame_jacobian(self.frame_id(frame)).view()
        J.flags.writeable = False
        return J


class UserTask(Task):
    """A task whose error and Jacobian come from a user's object (the Pink-like pair).

    ``user`` has ``error(view) -> (m,)``, the error e = x_ref − x (where the task wants to go minus
    where it is, as every task's e of :mod:`qpctrl.tasks.base`), and ``jacobian(view) -> (m, n)``,
    J = ∂x/∂q with n = ``robot.nq``; the controller asks J q̇ = gain · e / dt (the task law of
    :mod:`qpctrl.tasks.base`, without a feed-forward velocity). ``view`` is a :class:`TaskView`.

    The task's dimension m is the user object's ``dim`` attribute if it has one, else the length
    of its first error, taken here at ``q`` (default ``robot.q_grasp``, else q = 0 clipped into the
    joints' ranges) on a kinematics pass of its own, with ``view.dt`` = 0.01 s. Its ``unit`` is the object's
    ``unit`` attribute if it has one. ``name`` defaults to the class's name; priority, weight
    (one number or one per row), gain and dampings are every task's options (:class:`Task`).

    Every value returned is checked at every step: shape (m,) and (m, n), finite; a wrong one,
    or an exception raised by the user's code (chained), raises :class:`UserTaskError` naming the
    file, the class and what was wrong.
    """

    def __init__(
        self,
        user: object,
        robot: Robot,
        name: str | None = None,
        q: np.ndarray | None = None,
        **options: Unpack[TaskOptions],
    ) -> None:
        cls = type(user)
        self.user = user
        #: the class and where it comes from, as messages name it
        self.origin = describe(cls)
        self.robot = robot
        missing = [m for m in METHODS if not callable(getattr(user, m, None))]
        if missing:
            raise UserTaskError(
                f"{self.origin}: expected methods error(view) and jacobian(view), missing: "
                f"{', '.join(missing)}"
            )
        self._error_of: Callable[[TaskView], object] = user.error  # type: ignore[attr-defined]
        self._jacobian_of: Callable[[TaskView], object] = user.jacobian  # type: ignore[attr-defined]
        unit = getattr(user, "unit", "")
        if not isinstance(unit, str):
            raise UserTaskError(f"{self.origin}: unit: expected a string, got {shorten(unit)}")
        self.unit = unit
        self._views: weakref.WeakKeyDictionary[ClosedChain, TaskView] = weakref.WeakKeyDictionary()
        self._nq = robot.nq
        declared = getattr(user, "dim", None)
        if declared is not None:
            if isinstance(declared, bool) or not isinstance(declared, (int, np.integer)):
                raise UserTaskError(
                    f"{self.origin}: dim: expected a whole number of rows ≥ 1, got {shorten(declared)}"
                )
            if declared < 1:
                raise UserTaskError(
                    f"{self.origin}: dim: expected a whole number of rows ≥ 1, got {declared}"
                )
            self.dim = int(declared)
        else:
            self.dim = self._first_dim(robot, q)
        if name is not None and (not isinstance(name, str) or not name):
            raise UserTaskError(
                f"{self.origin}: name: expected a non-empty string, got {shorten(name)}"
            )
        super().__init__(name if name is not None else cls.__name__, **options)

    def _first_dim(self, robot: Robot, q: np.ndarray | None) -> int:
        """m from a first call of ``error`` at ``q`` (see the class), on a chain of its own."""
        if q is None:
            if len(robot.q_grasp) == robot.nq:
                q = robot.q_grasp
            else:
                lo, hi = robot.lower, robot.upper
                q = np.clip(np.zeros(robot.nq), lo, hi)
        chain = ClosedChain(robot)
        chain.update(robot.check_configuration(q, "q"))
        view = TaskView(robot, chain, self.origin)
        view.refresh(PROBE_DT)
        e = self._call(self._error_of, "error", view)
        return len(self._checked(e, "error", None))

    def view(self, chain: ClosedChain) -> TaskView:
        """The :class:`TaskView` of ``chain`` (made at its first step, then kept)."""
        view = self._views.get(chain)
        if view is None:
            view = TaskView(self.robot, chain, self.origin)
            self._views[chain] = view
        return view

    def _call(self, method: Callable[[TaskView], object], what: str, view: TaskView) -> object:
        try:
            return method(view)
        except UserTaskError:
            raise  # (the view's own: it names the task already)
        except Exception as exc:
            raise UserTaskError(
                f"{self.origin}: {what}(view) raised {type(exc).__name__}: {exc}"
            ) from exc

    def _checked(self, value: object, what: str, rows: int | None) -> np.ndarray:
        """``value`` as a finite float array of shape (rows,) for ``error``, (rows, nq) for
        ``jacobian`` (rows None: any length ≥ 1), else UserTaskError saying what it was."""
        expected = (
            ("(m,): one number per row" if rows is None else f"({rows},)")
            if what == "error"
            else f"({rows}, {self._nq}): one row per error row, one column per joint"
        )
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise UserTaskError(
                f"{self.origin}: {what}(view) returned {shorten(value)}, not an array of numbers; "
                f"expected shape {expected}"
            ) from exc
        ndim = 1 if what == "error" else 2
        ok = arr.ndim == ndim and (
            (rows is None and arr.shape[0] >= 1) or (rows is not None and arr.shape[0] == rows)
        )
        if ok and what == "jacobian":
            ok = arr.shape[1] == self._nq
        if not ok:
            raise UserTaskError(
                f"{self.origin}: {what}(view) returned an array of shape {arr.shape}, expected "
                f"{expected}"
            )
        if not np.isfinite(arr).all():
            bad = np.argwhere(~np.isfinite(arr))
            where = ", ".join(str(tuple(int(i) for i in b)) for b in bad[:5])
            more = f" ({len(bad)} in all)" if len(bad) > 5 else ""
            first = arr[tuple(bad[0])]
            raise UserTaskError(
                f"{self.origin}: {what}(view) returned non-finite values ({first}) at {where}{more}; "
                "expected finite numbers"
            )
        return arr

    def fill(self, chain: ClosedChain, dt: float, J: np.ndarray, v: np.ndarray) -> None:
        """Write the rows: J from the user's ``jacobian(view)``, v* = gain · e / dt with e from its
        ``error(view)`` (the task law of :mod:`qpctrl.tasks.base`), both checked."""
        view = self.view(chain)
        view.refresh(dt)
        e = self._checked(self._call(self._error_of, "error", view), "error", self.dim)
        Jm = self._checked(self._call(self._jacobian_of, "jacobian", view), "jacobian", self.dim)
        self._error[:] = e
        J[:] = Jm
        np.multiply(e, self.gain / dt, out=v)


# -- loading ---------------------------------------------------------------------------------------
def load_user_task(
    spec: str,
    base: Path | None,
    fields: Mapping[str, object],
    robot: Robot | None = None,
    field_name: str = "type",
) -> object:
    """The user's task object named by ``spec``, made with ``fields`` (wrap it in :class:`UserTask`).

    ``spec`` is ``"path/to/file.py:ClassName"`` (a path relative to ``base``, the scenario's folder,
    or to the working folder when ``base`` is None; or absolute) or ``"package.module:ClassName"``
    (an importable module). ``fields`` are passed to the class's constructor by name (the fields of
    the scenario's ``[[tasks]]`` table but every task's own: ``type``, ``name``, ``priority``,
    ``weight``, ``gain``, ``lm_damping``, ``sr_damping``); a constructor
    with a ``robot`` parameter is given ``robot`` as well. The class must have ``error(view)`` and
    ``jacobian(view)``.

    A file is executed afresh by each call, as a new module (named ``qpctrl_user_task_<stem>_<hash
    of its path>`` in ``sys.modules``, the last load's): a file edited between two loads of a
    scenario runs as it is now, and two scenarios' tasks share no module state. A module is
    imported by Python's import system, once per process as any import (its later loads take the
    module already imported).

    Security: naming a file runs that file's code, with the rights of the process, as importing any
    Python module does. Load only files you trust; a server (the browser UI) should load only files
    given on its own side, never a path sent by a browser.

    Errors (:class:`UserTaskError`, naming ``field_name``, the spec as typed, the file and the
    class): a spec of the wrong form, no such file or module, an import that raises, no such class,
    a class without the two methods, a missing or unknown constructor keyword (listing the
    constructor's parameters), a constructor that raises.
    """
    if not isinstance(spec, str) or spec.count(":") < 1:
        raise UserTaskError(
            f"{field_name}: expected 'path/to/file.py:ClassName' or 'package.module:ClassName', "
            f"got {shorten(spec)}"
        )
    if not isinstance(fields, Mapping) or not all(isinstance(k, str) for k in fields):
        raise UserTaskError(
            f"{field_name} {spec!r}: fields: expected a table of named values, got {shorten(fields)}"
        )
    where, _, class_name = spec.rpartition(":")
    if not class_name.isidentifier() or keyword.iskeyword(class_name):
        raise UserTaskError(
            f"{field_name}: {spec!r}: expected a class name after the last ':', got {class_name!r}"
        )
    if where.endswith(".py") or "/" in where or "\\" in where:
        module = _load_file(where, base, spec, field_name)
    else:
        module = _import_module(where, spec, field_name)
    cls = getattr(module, class_name, None)
    origin = f"{field_name} {spec!r} ({_module_origin(module)})"
    if cls is None:
        classes = [
            n for n, v in vars(module).items() if inspect.isclass(v) and not n.startswith("_")
        ]
        raise UserTaskError(
            f"{origin}: no class {class_name!r} in it{suggestion(class_name, classes)}"
        )
    if not inspect.isclass(cls):
        raise UserTaskError(
            f"{origin}: {class_name!r} is a {type(cls).__name__}, expected a class with methods "
            "error(view) and jacobian(view)"
        )
    missing = [m for m in METHODS if not callable(getattr(cls, m, None))]
    if missing:
        raise UserTaskError(
            f"{origin}: class {class_name} has no {' and no '.join(m + '(view)' for m in missing)}; "
            "expected methods error(view) -> (m,) and jacobian(view) -> (m, n)"
        )
    kwargs = _constructor_arguments(cls, fields, robot, origin)
    try:
        return cls(**kwargs)
    except UserTaskError:
        raise
    except Exception as exc:
        raise UserTaskError(
            f"{origin}: {class_name}({', '.join(kwargs)}) raised {type(exc).__name__}: {exc}"
        ) from exc


def _module_origin(module: ModuleType) -> str:
    where = getattr(module, "__file__", None)
    return f"file {shorten_path(where)}" if where else f"module {module.__name__!r}"


def _load_file(where: str, base: Path | None, spec: str, field_name: str) -> ModuleType:
    """The file ``where`` (relative to ``base``) executed as a new module."""
    path = Path(where)
    if not path.is_absolute():
        path = (base if base is not None else Path.cwd()) / path
    relative = (
        ""
        if Path(where).is_absolute()
        else (f" (relative to {shorten_path(base) if base is not None else 'the working folder'})")
    )
    if path.suffix != ".py":
        raise UserTaskError(
            f"{field_name}: {spec!r}: expected a Python file (name ending in .py) before the ':', "
            f"got {where!r}"
        )
    if not path.is_file():
        raise UserTaskError(f"{field_name}: {spec!r}: no file {shorten_path(path)}{relative}")
    path = path.resolve()
    stem = "".join(c if c.isalnum() or c == "_" else "_" for c in path.stem)
    digest = hashlib.sha1(str(path).encode("utf-8"), usedforsecurity=False).hexdigest()[:10]
    name = f"{MODULE_PREFIX}{stem}_{digest}"
    loaded = importlib.util.spec_from_file_location(name, path)
    if loaded is None:
        raise UserTaskError(f"{field_name}: {spec!r}: cannot load {shorten_path(path)} as Python")
    module = importlib.util.module_from_spec(loaded)
    previous = sys.modules.get(name)
    sys.modules[name] = module  # (dataclasses and typing look the module up while it runs)
    try:
        # compiled from the source each time, never from a __pycache__ (which keys on the file's
        # mtime in seconds and its size: an edit within the second could run the old code), and
        # nothing written into the user's folder
        code = compile(path.read_bytes(), str(path), "exec", dont_inherit=True)
        exec(code, module.__dict__)
    except Exception as exc:
        if previous is not None:
            sys.modules[name] = previous
        else:
            del sys.modules[name]
        raise UserTaskError(
            f"{field_name}: {spec!r}: running {shorten_path(path)} raised "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    return module


def _import_module(where: str, spec: str, field_name: str) -> ModuleType:
    parts = where.split(".")
    if not where or not all(p.isidentifier() and not keyword.iskeyword(p) for p in parts):
        raise UserTaskError(
            f"{field_name}: {spec!r}: expected a file path ending in .py or a dotted module name "
            f"before the ':', got {where!r}"
        )
    try:
        return importlib.import_module(where)
    except ModuleNotFoundError as exc:
        if exc.name is not None and (where == exc.name or where.startswith(exc.name + ".")):
            raise UserTaskError(
                f"{field_name}: {spec!r}: no module {where!r} on the import path (sys.path)"
            ) from exc
        raise UserTaskError(
            f"{field_name}: {spec!r}: importing module {where!r} raised ModuleNotFoundError: {exc}"
        ) from exc
    except Exception as exc:
        raise UserTaskError(
            f"{field_name}: {spec!r}: importing module {where!r} raised {type(exc).__name__}: {exc}"
        ) from exc


def _constructor_arguments(
    cls: type, fields: Mapping[str, object], robot: Robot | None, origin: str
) -> dict[str, Any]:
    """The keyword arguments of ``cls(...)``: the fields by name, and ``robot`` if it takes one."""
    try:
        signature = inspect.signature(cls)
    except (TypeError, ValueError):  # a class whose signature Python cannot read: pass as given
        return dict(fields)
    params = signature.parameters
    named = [p.name for p in params.values() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    listing = (
        f"{cls.__name__}'s parameters: {', '.join(named)}" if named else
        f"{cls.__name__} takes no parameters"
    )  # fmt: skip
    positional = [p.name for p in params.values() if p.kind == p.POSITIONAL_ONLY and
                  p.default is p.empty]  # fmt: skip
    if positional:
        raise UserTaskError(
            f"{origin}: {cls.__name__}'s constructor has positional-only parameters "
            f"({', '.join(positional)}); expected parameters that can be given by name"
        )
    any_keyword = any(p.kind == p.VAR_KEYWORD for p in params.values())
    if "robot" in fields:
        raise UserTaskError(
            f"{origin}: field 'robot': reserved (the robot is passed by the controller to a "
            f"constructor with a robot parameter); {listing}"
        )
    unknown = [k for k in fields if k not in named and not any_keyword]
    if unknown:
        raise UserTaskError(
            f"{origin}: unknown field {unknown[0]!r}{'' if len(unknown) == 1 else f' (and {unknown[1:]})'}"
            f" for {cls.__name__}; {listing}"
        )
    kwargs: dict[str, Any] = dict(fields)
    if "robot" in named:
        if robot is None:
            raise UserTaskError(
                f"{origin}: {cls.__name__} takes a robot parameter but no robot was given"
            )
        kwargs["robot"] = robot
    missing = [
        p.name
        for p in params.values()
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        and p.default is p.empty
        and p.name not in kwargs
    ]
    if missing:
        raise UserTaskError(
            f"{origin}: missing field {missing[0]!r}"
            f"{'' if len(missing) == 1 else f' (and {missing[1:]})'} for {cls.__name__}; {listing}"
        )
    return kwargs
