"""User-defined tasks (tasks/user.py): a task in the user's own file runs in the QP.

The task used throughout is the user guide's KeepLevel (docs/guide/user-tasks.md), taken from the
page itself and written as a file of a scratch folder, so the guide's example is the code tested.
Its error and Jacobian are checked here against pinocchio's forward kinematics on data of the
test's own, the Jacobian by central differences of that error; the closure and the object point
are measured the same way.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import qpctrl.scenarios.benchmark as benchmark
from qpctrl.constraints import JointPositionLimits, LoopClosure, VelocityLimits
from qpctrl.control import Controller, compiled
from qpctrl.models import Robot
from qpctrl.tasks import (
    ObjectFrame,
    ObjectPointTask,
    Task,
    TaskView,
    UserTask,
    UserTaskError,
    load_user_task,
)

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "guide" / "user-tasks.md"
DT = benchmark.DT


def _blocks(fence: str) -> list[str]:
    text = GUIDE.read_text(encoding="utf-8")
    return re.findall(rf"^```{fence}\n(.*?)^```$", text, re.S | re.M)


#: the guide's file my_tasks.py (its first ```python block)
KEEP_LEVEL = _blocks("python")[0]


@pytest.fixture(scope="module")
def robot() -> Robot:
    return benchmark.robot()


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    """A scenario's folder with the guide's my_tasks.py in it."""
    (tmp_path / "my_tasks.py").write_text(KEEP_LEVEL, encoding="utf-8")
    return tmp_path


def _write(folder: Path, name: str, source: str) -> Path:
    path = folder / name
    path.write_text(source, encoding="utf-8")
    return path


def _limits(robot: Robot) -> list[LoopClosure | JointPositionLimits | VelocityLimits]:
    return [LoopClosure(robot), JointPositionLimits(robot), VelocityLimits(robot)]


# -- independent kinematics -------------------------------------------------------------------------
def _placements(robot: Robot, q: np.ndarray, names: list[str]) -> list[pin.SE3]:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, np.asarray(q, dtype=float))
    return [data.oMf[robot.model.getFrameId(n)].copy() for n in names]


def level_x(robot: Robot, q: np.ndarray, axis: np.ndarray, frame: str = "r_gripper") -> np.ndarray:
    """x = the horizontal components of the frame's ``axis`` in the base frame (KeepLevel's x)."""
    (M,) = _placements(robot, q, [frame])
    a = M.rotation @ (axis / np.linalg.norm(axis))
    return np.asarray(a[:2])


def level_jacobian_fd(robot: Robot, q: np.ndarray, axis: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """∂x/∂q by central differences of :func:`level_x`."""
    J = np.zeros((2, robot.nq))
    for i in range(robot.nq):
        dq = np.zeros(robot.nq)
        dq[i] = h
        J[:, i] = (level_x(robot, q + dq, axis) - level_x(robot, q - dq, axis)) / (2 * h)
    return J


def closure_distance(robot: Robot, q: np.ndarray) -> float:
    a, b = _placements(robot, q, list(robot.loop_frames))
    return float(np.linalg.norm(a.translation - b.translation))


def gripper_midpoint(robot: Robot, q: np.ndarray) -> np.ndarray:
    a, b = _placements(robot, q, ["r_gripper", "l_gripper"])
    return np.asarray(0.5 * (a.translation + b.translation))


def _rows(controller: Controller, task: Task) -> tuple[np.ndarray, np.ndarray]:
    """The task's rows (J, v*) in the QP of the controller's last step."""
    assert controller.assembly is not None
    found = [(J, v) for t, J, v in controller.assembly.hard + controller.assembly.soft if t is task]
    assert len(found) == 1
    return found[0][0].copy(), found[0][1].copy()


# -- (a) the rows of a step against finite differences ---------------------------------------------
@pytest.mark.parametrize(
    ("priority", "axis", "gain"), [("soft", (0.0, 0.0, 1.0), 0.2), ("hard", (0.0, 1.0, 0.0), 0.05)]
)
def test_the_rows_in_a_step_are_the_error_and_its_derivative(
    robot: Robot, folder: Path, priority: str, axis: tuple[float, ...], gain: float
) -> None:
    user = load_user_task("my_tasks.py:KeepLevel", folder, {"axis": list(axis)})
    level = UserTask(user, robot, priority=priority, gain=gain)  # type: ignore[arg-type]
    held = ObjectPointTask(ObjectFrame(robot), priority="soft" if priority == "hard" else "hard")
    controller = Controller(robot, [held, level], _limits(robot), dt=DT)
    assert level.dim == 2 and level.unit == "" and level.name == "KeepLevel"
    q = robot.q_grasp.copy()
    a = np.asarray(axis)
    checked = 0
    for k in range(25):
        res = controller.step(q)
        if k in (0, 6, 24):
            J, v = _rows(controller, level)
            x = level_x(robot, q, a)
            np.testing.assert_allclose(
                level.error, -x, rtol=0, atol=1e-12
            )  # e = x_ref − x, x_ref 0
            np.testing.assert_allclose(v, gain * -x / DT, rtol=0, atol=1e-10)
            np.testing.assert_allclose(J, level_jacobian_fd(robot, q, a), rtol=0, atol=1e-8)
            checked += 1
        q = res.q
    assert checked == 3
    assert np.linalg.norm(level_x(robot, q, a)) < np.linalg.norm(level_x(robot, robot.q_grasp, a))


# -- (b) a control loop -----------------------------------------------------------------------------
def test_a_soft_user_task_beside_a_hard_object_point_falls(robot: Robot, folder: Path) -> None:
    """The object follows the benchmark's first move and hold, hard; KeepLevel (the gripper's z
    axis vertical) soft, 2 % of its error a step: its error falls to the least the one freedom left
    beside the object point allows (the derivative of ‖x‖² along that freedom, the null space of
    the closure's and the object point's Jacobians, vanishes: no joint is at a limit there), and
    the object stays on its reference."""
    z = np.array([0.0, 0.0, 1.0])
    level = UserTask(load_user_task("my_tasks.py:KeepLevel", folder, {}), robot, gain=0.02)
    held = ObjectPointTask(ObjectFrame(robot), priority="hard")
    controller = Controller(robot, [held, level], _limits(robot), dt=DT)
    q0 = robot.q_grasp.copy()
    ref = benchmark.reference(gripper_midpoint(robot, q0))
    q = q0
    errors = [float(np.linalg.norm(level_x(robot, q0, z)))]
    for k in range(250):  # the move (1 s) and its hold (1.5 s)
        target = ref((k + 1) * DT)[0]
        held.set_target(target)
        q = controller.step(q).q
        errors.append(float(np.linalg.norm(level_x(robot, q, z))))
        assert np.linalg.norm(gripper_midpoint(robot, q) - target) <= benchmark.TOLERANCE, k
        assert closure_distance(robot, q) <= benchmark.CLOSURE_POSITION_TOL, k
        assert np.all(q >= robot.lower) and np.all(q <= robot.upper), k
    assert errors[0] == pytest.approx(0.8247, abs=1e-4)  # the z axis 55.5° from vertical
    assert errors[30] < errors[1] < errors[0]  # it falls from the first steps
    assert errors[-1] < 0.8 * errors[0]
    # at rest: the least error the freedom left allows
    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, q)
    pin.updateFramePlacements(robot.model, data)

    def J(frame: str) -> np.ndarray:
        fid = robot.model.getFrameId(frame)
        return np.asarray(pin.getFrameJacobian(robot.model, data, fid, pin.LOCAL_WORLD_ALIGNED))

    a, b = robot.loop_frames
    held_rows = np.vstack((J(a) - J(b), 0.5 * (J("r_gripper") + J("l_gripper"))[:3]))
    _, sv, Vt = np.linalg.svd(held_rows)
    assert sv[-1] > 1e-3  # 9 independent rows: one freedom left, Vt[-1]
    free = Vt[-1]
    h = 1e-6
    slope = (
        np.sum(level_x(robot, q + h * free, z) ** 2) - np.sum(level_x(robot, q - h * free, z) ** 2)
    ) / (2 * h)
    assert abs(slope) < 1e-6, slope
    margin = np.minimum(q - robot.lower, robot.upper - q)
    assert margin.min() > 0.1  # not held there by a limit


def test_a_hard_user_task_converges_and_stays(robot: Robot, folder: Path) -> None:
    """KeepLevel hard on the gripper's y axis (42° from vertical at the start), 5 % of its error a
    step, the object point soft: the axis reaches the vertical and stays there, the loop closed."""
    y = np.array([0.0, 1.0, 0.0])
    user = load_user_task("my_tasks.py:KeepLevel", folder, {"axis": [0.0, 1.0, 0.0]})
    level = UserTask(user, robot, priority="hard", gain=0.05)
    held = ObjectPointTask(ObjectFrame(robot), priority="soft")
    controller = Controller(robot, [held, level], _limits(robot), dt=DT)
    q = robot.q_grasp.copy()
    start = float(np.linalg.norm(level_x(robot, q, y)))
    assert start == pytest.approx(0.6662, abs=1e-4)
    for k in range(400):
        q = controller.step(q).q
        error = float(np.linalg.norm(level_x(robot, q, y)))
        if k >= 300:
            assert error < 1e-6, k
        assert error <= start * (1 - 0.045) ** (k + 1) + 1e-6, k  # near the 5 % asked a step
        assert closure_distance(robot, q) <= benchmark.CLOSURE_POSITION_TOL, k


# -- (c) the Python step, named -----------------------------------------------------------------------
def test_a_user_task_runs_the_python_step_and_says_so(robot: Robot, folder: Path) -> None:
    level = UserTask(load_user_task("my_tasks.py:KeepLevel", folder, {}), robot, name="level")
    held = ObjectPointTask(ObjectFrame(robot), priority="hard")
    controller = Controller(robot, [held, level], _limits(robot), dt=DT)
    res = controller.step(robot.q_grasp)
    assert res.implementation == "python"
    assert "'level'" in controller.python_reason and "UserTask" in controller.python_reason
    if compiled.available():  # the same stack without it runs compiled
        alone = Controller(robot, [ObjectPointTask(ObjectFrame(robot))], _limits(robot), dt=DT)
        assert alone.step(robot.q_grasp).implementation == "compiled"
        assert alone.python_reason == ""


def test_the_guides_python_run_works_beside_the_file(
    folder: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The guide's ```py block (not run by tests/test_docs.py: it needs my_tasks.py beside it)."""
    (block,) = _blocks("py")
    monkeypatch.chdir(folder)
    exec(compile(block, str(GUIDE.relative_to(ROOT)), "exec"), {"__name__": "guide_example"})


# -- the view ---------------------------------------------------------------------------------------
def test_the_view_reads_the_controllers_kinematics(robot: Robot, folder: Path) -> None:
    """q, placement and jacobian are the step's (pinocchio on data of the test's own), read-only
    or copies; frame ids are looked up once per name; one view per controller."""
    seen: list[TaskView] = []

    class Spy:
        dim = 1

        def error(self, view: TaskView) -> np.ndarray:
            seen.append(view)
            return np.zeros(1)

        def jacobian(self, view: TaskView) -> np.ndarray:
            return np.zeros((1, view.robot.nq))

    task = UserTask(Spy(), robot)
    controller = Controller(robot, [task], _limits(robot), dt=DT)
    q = robot.q_grasp + 0.01
    controller.step(q, dt=0.02)
    view = seen[-1]
    assert view.dt == 0.02 and view.robot is robot
    np.testing.assert_array_equal(view.q, q)
    with pytest.raises(ValueError, match="read-only"):
        view.q[0] = 1.0
    M = view.placement("RElbowRoll")
    (expected,) = _placements(robot, q, ["RElbowRoll"])
    np.testing.assert_allclose(M.homogeneous, expected.homogeneous, rtol=0, atol=1e-14)
    M.translation[:] = 5.0  # a copy: the chain's placement is untouched
    np.testing.assert_allclose(view.placement("RElbowRoll").translation, expected.translation)
    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, q)
    pin.updateFramePlacements(robot.model, data)
    for frame in ("r_gripper", "RElbowRoll", robot.loop_frames[0]):
        fid = robot.model.getFrameId(frame)
        J_ref = pin.getFrameJacobian(robot.model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        J = view.jacobian(frame)
        np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-14)
        with pytest.raises(ValueError, match="read-only"):
            J[0, 0] = 1.0
    assert set(view._ids) == {"RElbowRoll", "r_gripper", robot.loop_frames[0]}
    controller.step(controller.last.q if controller.last else q)
    assert seen[-1] is view  # refreshed, not rebuilt
    assert task.view(controller.chain) is view


# -- (d) every error, named ---------------------------------------------------------------------------
BAD_TASKS = '''
import numpy as np


class Level:
    """KeepLevel's rows, then whatever ``mode`` breaks."""

    def __init__(self, mode="", dim=None):
        self.mode = mode
        if dim is not None:
            self.dim = dim
        self.calls = 0

    def error(self, view):
        self.calls += 1
        a = view.placement("r_gripper").rotation[:, 2]
        if self.mode == "raise" and self.calls > 1:
            raise ZeroDivisionError("the user's own bug")
        if self.mode == "shape" and self.calls > 1:
            return -a
        if self.mode == "nan" and self.calls > 1:
            return np.array([-a[0], np.nan])
        if self.mode == "text":
            return "level"
        if self.mode == "frame" and self.calls > 1:
            return view.placement("r_grippr").translation[:2]
        if self.mode == "empty":
            return np.zeros(0)
        return -a[:2]

    def jacobian(self, view):
        J = view.jacobian("r_gripper")[:2].copy()
        if self.mode == "jacobian_shape":
            return J[:, :-1]
        if self.mode == "jacobian_inf":
            J[1, 3] = np.inf
        if self.mode == "jacobian_raise":
            raise RuntimeError("no Jacobian today")
        return J


class NoJacobian:
    def error(self, view):
        return np.zeros(2)


class NeedsRobot:
    def __init__(self, robot, frame):
        self.robot = robot
        self.frame = frame

    def error(self, view):
        return np.zeros(1)

    def jacobian(self, view):
        return np.zeros((1, self.robot.nq))


class Breaks:
    def __init__(self, size=1):
        raise ValueError(f"size: expected 2, got {size}")

    def error(self, view):
        return np.zeros(1)

    def jacobian(self, view):
        return np.zeros((1, 1))


def not_a_class(view):
    return None
'''


@pytest.fixture
def bad(tmp_path: Path) -> Path:
    _write(tmp_path, "bad_tasks.py", BAD_TASKS)
    return tmp_path


def _controller(robot: Robot, task: UserTask) -> Controller:
    return Controller(robot, [ObjectPointTask(ObjectFrame(robot)), task], _limits(robot), dt=DT)


@pytest.mark.parametrize(
    ("mode", "said"),
    [
        ("shape", r"error\(view\) returned an array of shape \(3,\), expected \(2,\)"),
        ("nan", r"error\(view\) returned non-finite values \(nan\) at \(1,\); expected finite"),
        ("jacobian_shape", r"jacobian\(view\) returned an array of shape \(2, 9\), expected \(2, 10\)"),
        ("jacobian_inf", r"jacobian\(view\) returned non-finite values \(inf\) at \(1, 3\)"),
        ("frame", r"frame 'r_grippr': expected the name of a frame of model 'nao_t14'; closest: 'r_gripper'"),
    ],
)  # fmt: skip
def test_a_bad_value_stops_the_step_naming_file_and_class(
    robot: Robot, bad: Path, mode: str, said: str
) -> None:
    user = load_user_task("bad_tasks.py:Level", bad, {"mode": mode})
    task = UserTask(user, robot)
    assert task.dim == 2  # (the first call is sound)
    controller = _controller(robot, task)
    with pytest.raises(UserTaskError, match=said) as info:
        controller.step(robot.q_grasp)
    message = str(info.value)
    assert message.startswith("user task Level (") and str(bad / "bad_tasks.py") in message
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    ("mode", "said", "cause"),
    [
        ("raise", r"error\(view\) raised ZeroDivisionError: the user's own bug", ZeroDivisionError),
        (
            "jacobian_raise",
            r"jacobian\(view\) raised RuntimeError: no Jacobian today",
            RuntimeError,
        ),
    ],
)
def test_an_exception_in_the_users_code_is_named_and_chained(
    robot: Robot, bad: Path, mode: str, said: str, cause: type
) -> None:
    task = UserTask(load_user_task("bad_tasks.py:Level", bad, {"mode": mode}), robot)
    with pytest.raises(UserTaskError, match=said) as info:
        _controller(robot, task).step(robot.q_grasp)
    assert "user task Level (" in str(info.value) and "bad_tasks.py" in str(info.value)
    assert isinstance(info.value.__cause__, cause)


def test_what_the_first_call_and_the_attributes_must_be(robot: Robot, bad: Path) -> None:
    def level(**fields: object) -> object:
        return load_user_task("bad_tasks.py:Level", bad, fields)

    where = re.escape(str(bad / "bad_tasks.py"))
    with pytest.raises(UserTaskError, match=rf"Level \('{where}'\): error\(view\) returned 'level', "
                       r"not an array of numbers; expected shape \(m,\)"):  # fmt: skip
        UserTask(level(mode="text"), robot)
    with pytest.raises(UserTaskError, match=r"returned an array of shape \(0,\), expected \(m,\)"):
        UserTask(level(mode="empty"), robot)
    for dim, shown in ((0, "0"), ("2", "'2'"), (True, "True"), (1.5, "1.5")):
        with pytest.raises(UserTaskError, match=rf"Level .*: dim: expected a whole number of rows "
                           rf"≥ 1, got {re.escape(shown)}"):  # fmt: skip
            UserTask(level(dim=dim), robot)
    # a declared dim is used as is, and held to at the step
    declared = UserTask(level(dim=3), robot)
    assert declared.dim == 3
    with pytest.raises(UserTaskError, match=r"error\(view\) returned an array of shape \(2,\), "
                       r"expected \(3,\)"):  # fmt: skip
        _controller(robot, declared).step(robot.q_grasp)
    with pytest.raises(UserTaskError, match=r"Level .*: name: expected a non-empty string, got ''"):
        UserTask(level(), robot, name="")
    odd = level()
    odd.unit = 3  # type: ignore[attr-defined]
    with pytest.raises(UserTaskError, match=r"Level .*: unit: expected a string, got 3"):
        UserTask(odd, robot)

    class NoJacobian:
        def error(self, view: TaskView) -> np.ndarray:
            return np.zeros(2)

    with pytest.raises(UserTaskError, match=r"user task .*NoJacobian \('.*test_user_task\.py'\): "
                       r"expected methods error\(view\) and jacobian\(view\), missing: jacobian"):  # fmt: skip
        UserTask(NoJacobian(), robot)
    with pytest.raises(
        ValueError, match=r"Level.weight: expected"
    ):  # every task's options, checked
        UserTask(level(), robot, weight=[1.0, 2.0, 3.0])  # type: ignore[arg-type]
    per_row = UserTask(level(), robot, weight=np.array([1.0, 2.0]), priority="soft")
    np.testing.assert_array_equal(per_row.row_weights(), [1.0, 2.0])


def test_a_bad_frame_is_named_at_the_first_call(robot: Robot, folder: Path) -> None:
    user = load_user_task("my_tasks.py:KeepLevel", folder, {"frame": "r_hand"})
    with pytest.raises(UserTaskError, match=r"user task KeepLevel \('.*my_tasks\.py'\): frame "
                       r"'r_hand': expected the name of a frame of model 'nao_t14'; closest: "):  # fmt: skip
        UserTask(user, robot)


# -- loading ------------------------------------------------------------------------------------------
def test_a_file_relative_to_the_scenario_and_absolute(robot: Robot, folder: Path) -> None:
    relative = load_user_task("my_tasks.py:KeepLevel", folder, {"frame": "l_gripper"})
    absolute = load_user_task(f"{folder / 'my_tasks.py'}:KeepLevel", None, {"axis": [1, 0, 0]})
    nested = folder / "tasks"
    nested.mkdir()
    _write(nested, "level.py", KEEP_LEVEL)
    inner = load_user_task("tasks/level.py:KeepLevel", folder, {})
    assert type(relative).__name__ == type(absolute).__name__ == type(inner).__name__ == "KeepLevel"
    assert relative.frame == "l_gripper" and np.allclose(absolute.axis, [1, 0, 0])  # type: ignore[attr-defined]
    assert sys.modules[type(inner).__module__].__file__ == str((nested / "level.py").resolve())


def test_a_file_runs_afresh_at_each_load(robot: Robot, folder: Path) -> None:
    first = load_user_task("my_tasks.py:KeepLevel", folder, {})
    path = folder / "my_tasks.py"
    path.write_text(KEEP_LEVEL.replace('unit = ""', 'unit = "1"'), encoding="utf-8")  # same second
    second = load_user_task("my_tasks.py:KeepLevel", folder, {})
    assert type(first) is not type(second)
    assert type(first).unit == "" and type(second).unit == "1"  # type: ignore[attr-defined]
    assert UserTask(second, robot).unit == "1"
    assert not (folder / "__pycache__").exists()  # nothing written beside the user's file


def test_module_and_class(robot: Robot, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``module:Class`` and ``package.module:Class`` from the import path."""
    package = tmp_path / "qpctrl_test_user_pkg"
    package.mkdir()
    _write(package, "__init__.py", "")
    _write(package, "levels.py", KEEP_LEVEL)
    _write(tmp_path, "qpctrl_test_user_levels.py", KEEP_LEVEL)
    _write(tmp_path, "qpctrl_test_user_broken.py", "import qpctrl_no_such_dependency\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    names = ["qpctrl_test_user_pkg", "qpctrl_test_user_pkg.levels", "qpctrl_test_user_levels"]
    try:
        flat = load_user_task("qpctrl_test_user_levels:KeepLevel", None, {"frame": "l_gripper"})
        dotted = load_user_task("qpctrl_test_user_pkg.levels:KeepLevel", tmp_path, {})
        task = UserTask(dotted, robot)
        assert task.dim == 2 and task.origin.endswith(f"({str(package / 'levels.py')!r})"), (
            task.origin
        )
        assert flat.frame == "l_gripper"  # type: ignore[attr-defined]
        # imported once, as any module: a second load takes the module already imported
        again = load_user_task("qpctrl_test_user_levels:KeepLevel", None, {})
        assert type(again) is type(flat)
        with pytest.raises(UserTaskError, match=r"type: 'qpctrl_test_user_nothing:KeepLevel': no "
                           r"module 'qpctrl_test_user_nothing' on the import path"):  # fmt: skip
            load_user_task("qpctrl_test_user_nothing:KeepLevel", None, {})
        with pytest.raises(UserTaskError, match=r"importing module 'qpctrl_test_user_broken' raised "
                           r"ModuleNotFoundError: No module named 'qpctrl_no_such_dependency'"):  # fmt: skip
            load_user_task("qpctrl_test_user_broken:KeepLevel", None, {})
    finally:
        for name in [*names, "qpctrl_test_user_broken"]:
            sys.modules.pop(name, None)


def test_the_constructor_takes_the_fields_by_name(robot: Robot, bad: Path) -> None:
    made = load_user_task("bad_tasks.py:NeedsRobot", bad, {"frame": "RElbowRoll"}, robot=robot)
    assert made.robot is robot and made.frame == "RElbowRoll"  # type: ignore[attr-defined]
    task = UserTask(made, robot)
    assert task.dim == 1
    where = re.escape(f"file '{bad / 'bad_tasks.py'}'")
    with pytest.raises(UserTaskError, match=rf"type 'bad_tasks.py:NeedsRobot' \({where}\): "
                       r"missing field 'frame' for NeedsRobot; NeedsRobot's parameters: robot, frame"):  # fmt: skip
        load_user_task("bad_tasks.py:NeedsRobot", bad, {}, robot=robot)
    with pytest.raises(UserTaskError, match=r"unknown field 'fram' for NeedsRobot; NeedsRobot's "
                       r"parameters: robot, frame"):  # fmt: skip
        load_user_task("bad_tasks.py:NeedsRobot", bad, {"fram": "x"}, robot=robot)
    with pytest.raises(UserTaskError, match=r"NeedsRobot takes a robot parameter but no robot"):
        load_user_task("bad_tasks.py:NeedsRobot", bad, {"frame": "x"})
    with pytest.raises(UserTaskError, match=r"field 'robot': reserved"):
        load_user_task("bad_tasks.py:NeedsRobot", bad, {"robot": "nao", "frame": "x"}, robot=robot)
    with pytest.raises(UserTaskError, match=r"unknown field 'size' \(and \['colour'\]\) for Level; "
                       r"Level's parameters: mode, dim"):  # fmt: skip
        load_user_task("bad_tasks.py:Level", bad, {"size": 1, "colour": "red"})
    with pytest.raises(UserTaskError, match=r"Breaks\(size\) raised ValueError: size: expected 2, "
                       r"got 3") as info:  # fmt: skip
        load_user_task("bad_tasks.py:Breaks", bad, {"size": 3})
    assert isinstance(info.value.__cause__, ValueError)


def test_a_bad_spec_path_or_class_is_named(bad: Path) -> None:
    cases = [
        ("KeepLevel", r"type: expected 'path/to/file.py:ClassName' or 'package.module:ClassName', "
                      r"got 'KeepLevel'"),
        ("my_tasks.py:", r"type: 'my_tasks.py:': expected a class name after the last ':', got ''"),
        ("my_tasks.py:Keep Level", r"expected a class name after the last ':', got 'Keep Level'"),
        ("nowhere.py:KeepLevel", rf"type: 'nowhere.py:KeepLevel': no file "
                                 rf"'{re.escape(str(bad / 'nowhere.py'))}' \(relative to "
                                 rf"'{re.escape(str(bad))}'\)"),
        ("tasks/level.txt:KeepLevel", r"expected a Python file \(name ending in .py\) before the "
                                      r"':', got 'tasks/level.txt'"),
        ("my-tasks:KeepLevel", r"expected a file path ending in .py or a dotted module name before "
                               r"the ':', got 'my-tasks'"),
        ("bad_tasks.py:Level2", r"no class 'Level2' in it; closest: 'Level'"),
        ("bad_tasks.py:not_a_class", r"'not_a_class' is a function, expected a class with methods "
                                     r"error\(view\) and jacobian\(view\)"),
        ("bad_tasks.py:NoJacobian", r"class NoJacobian has no jacobian\(view\); expected methods "
                                    r"error\(view\) -> \(m,\) and jacobian\(view\) -> \(m, n\)"),
    ]  # fmt: skip
    for spec, said in cases:
        with pytest.raises(UserTaskError, match=said):
            load_user_task(spec, bad, {})
    with pytest.raises(UserTaskError, match=r"tasks\[2\].type: expected 'path/to/file.py"):
        load_user_task(3, bad, {}, field_name="tasks[2].type")  # type: ignore[arg-type]
    with pytest.raises(UserTaskError, match=r"fields: expected a table of named values, got"):
        load_user_task("bad_tasks.py:Level", bad, {1: 2})  # type: ignore[dict-item]


def test_a_file_that_fails_to_run_is_named(tmp_path: Path) -> None:
    _write(tmp_path, "broken.py", "import numpy as np\n\nraise RuntimeError('half-written')\n")
    _write(tmp_path, "syntax.py", "class KeepLevel(:\n")
    path = re.escape(str(tmp_path / "broken.py"))
    with pytest.raises(UserTaskError, match=rf"type: 'broken.py:KeepLevel': running '{path}' "
                       r"raised RuntimeError: half-written") as info:  # fmt: skip
        load_user_task("broken.py:KeepLevel", tmp_path, {})
    assert isinstance(info.value.__cause__, RuntimeError)
    with pytest.raises(UserTaskError, match=r"running '.*syntax\.py' raised SyntaxError"):
        load_user_task("syntax.py:KeepLevel", tmp_path, {})
    left = [
        n
        for n in sys.modules
        if n.startswith(("qpctrl_user_task_broken_", "qpctrl_user_task_syntax_"))
    ]
    assert not left  # a file that failed leaves no half-made module behind
