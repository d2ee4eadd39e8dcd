"""The browser UI's logic without a browser: :class:`qpctrl.ui.Session` (modes per robot, the
scenario played as ``qpctrl run`` plays it, transactional inputs, the recording in ``qpctrl run``'s
columns, messages, the ghost) and the App's panel and scene on a server no browser looks at
(readouts with units, sliders clamped, the camera framing, the latency record)."""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.kinematics import ClosedChain, ObjectFrame
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.outputs import OutputFolder
from qpctrl.tasks import ObjectPointTask, ObjectPoseTask, PointOnPlaneTask
from qpctrl.ui import App, Session, pose_dof
from qpctrl.ui import session as ui_session
from qpctrl.ui.scene import (
    GIZMO_MARGIN,
    ROBOT_FRACTION,
    VIEW,
    WIDTH_FRACTION,
    box_corners,
    framing,
    free_fraction,
    gizmo_points,
    waypoint_targets,
)

ROOT = Path(__file__).resolve().parents[1]
PASSIVE_MODE = "6-D pose (passive grasp joints)"


def _talos_available() -> bool:
    try:
        from importlib.metadata import distribution

        distribution("example-robot-data")
        return True
    except Exception:
        return False


# -- modes ----------------------------------------------------------------------------------------
def test_the_modes_are_those_the_robot_supports() -> None:
    """NAO T14: its arms leave the object 4 DOF (pose_dof 4), so the 6-D mode goes through its
    passive-grasp variant (6 DOF); the point modes always."""
    s = Session("point_to_point")
    assert list(s.world.modes) == ["point to point", "point on plane", PASSIVE_MODE]
    assert pose_dof(s.world.robot, s.world.q0) == 4
    s.set_mode(PASSIVE_MODE)
    assert isinstance(s.world.task, ObjectPoseTask) and s.world.robot.nq == 12
    assert pose_dof(s.world.robot, s.world.q0) == 6
    s.set_mode("point on plane")
    assert isinstance(s.world.task, PointOnPlaneTask) and s.world.robot.nq == 10


@pytest.mark.skipif(not _talos_available(), reason="example-robot-data is not installed")
def test_a_urdf_robot_with_six_dof_offers_its_own_pose_mode() -> None:
    s = Session("talos_lift")
    assert s.world.mode == "6-D pose" and "6-D pose" in s.world.modes
    assert s.world.modes["6-D pose"].model is None  # its own robot, no variant
    assert pose_dof(s.world.robot, s.world.q0) == 6


def test_no_robot_geometry_is_written_in_the_ui() -> None:
    """The NAO's knowledge stays in its model (POSE_VARIANTS, its joints): the UI names no robot."""
    for path in sorted((ROOT / "qpctrl" / "ui").glob("*.py")):
        text = path.read_text().lower()
        for word in ("nao", "shoulder", "elbow", "torso", "talos"):
            assert word not in text, f"{path.name} names {word!r}"


# -- the scenario played ----------------------------------------------------------------------------
def test_a_loaded_scenario_plays_as_qpctrl_run_plays_it() -> None:
    """The session's steps on point_to_point are the runner's, bit for bit (same controller, same
    target at each step's start)."""
    scenario = scenario_spec.load("point_to_point", ["duration=1.5"])
    ran = runner.run(scenario)
    s = Session(scenario)
    qs = []
    for _ in range(ran.steps):
        res = s.step()
        assert res is not None
        qs.append(res.q)
    assert np.array_equal(np.array(qs), ran.q)
    assert s.readouts().following == "scenario"


def test_pause_and_reset() -> None:
    s = Session("point_to_point")
    for _ in range(30):
        s.step()
    assert s.t == pytest.approx(0.3) and not np.array_equal(s.q, s.world.q0)
    robot = s.world.robot
    s.reset()
    assert s.t == 0.0 and np.array_equal(s.q, s.world.q0) and s.world.robot is not robot
    assert "reset to the start configuration" in s.messages.texts()
    s.playing = False
    assert any(m.startswith("paused") for m in s.readouts().messages)


# -- transactional inputs ----------------------------------------------------------------------------
def _state(s: Session) -> tuple[Any, ...]:
    w = s.world
    target = w.task.target.copy() if hasattr(w.task, "target") else None
    return (w, w.settings, w.controller, w.ghost, s.goal, s.q.copy(), s.following,
            np.array(target) if target is not None and not isinstance(target, pin.SE3) else target)  # fmt: skip


def _same(a: tuple[Any, ...], b: tuple[Any, ...]) -> bool:
    return all(
        (np.array_equal(x, y) if isinstance(x, np.ndarray) else x is y or x == y)
        for x, y in zip(a, b, strict=True)
    )


@pytest.mark.parametrize(
    ("action", "fragment"),
    [
        (lambda s: s.set_goal([math.nan, 0.0, 0.0]), "expected 3 finite numbers"),
        (lambda s: s.set_goal("abc"), "expected 3 finite numbers"),
        (lambda s: s.set_goal([1e9, 0.0, 0.0]), "within ±10 m"),
        (lambda s: s.set_goal([0.1, 0.0, 0.1], np.eye(3) * 2), "rotation matrix"),
        (lambda s: s.configure(weight=math.nan), "weight"),
        (lambda s: s.configure(weight=99999.0), "weight"),
        (lambda s: s.configure(gain=0.0), "gain"),
        (lambda s: s.configure(solver="nope"), "solver"),
        (lambda s: s.configure(joint_limits="yes"), "joint_limits"),
        (lambda s: s.configure(speed=3), "settings"),
        (lambda s: s.set_mode("bogus"), "mode"),
        (lambda s: s.set_plane([0, 0, 1], [0, 0, 0]), "not point on plane"),
        (lambda s: s.load("point_to_pint"), "point_to_point"),
    ],
)
def test_a_refused_input_changes_nothing(action: Any, fragment: str) -> None:
    s = Session("point_to_point")
    for _ in range(5):
        s.step()
    before = _state(s)
    with pytest.raises((ValueError, scenario_spec.ScenarioError)) as info:
        action(s)
    assert fragment in str(info.value)
    assert _same(before, _state(s))
    s.step()  # and the loop goes on


def test_what_runs_is_what_the_settings_say() -> None:
    """A mode change then a solver choice: the controller running is built with both (the issue:
    a later solver choice was silently not applied)."""
    s = Session("point_to_point")
    s.configure(weight=3.0)
    s.set_mode(PASSIVE_MODE)
    s.configure(solver="osqp")
    w = s.world
    assert w.controller.solver_name == "osqp" and w.settings.solver == "osqp"
    assert w.task in w.controller.tasks and w.task.weight == 3.0
    s.configure(velocity_limits=False)
    assert not any(type(c).__name__ == "VelocityLimits" for c in s.world.controller.constraints)
    assert s.world.controller.solver_name == "osqp"


def test_new_worlds_and_controllers_are_built_outside_the_lock(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A mode change, a reset, a load and a solver change build their controllers without holding
    the loop's lock (so the loop waits one step at most, whatever the build costs)."""
    s = Session("point_to_point")
    held: list[bool] = []
    build = runner.build_controller

    def spy(*args: Any, **kwargs: Any) -> Any:
        held.append(s.lock._is_owned())  # type: ignore[attr-defined]
        return build(*args, **kwargs)

    monkeypatch.setattr(runner, "build_controller", spy)
    s.set_mode("point on plane")
    s.reset()
    s.load("point_on_plane")
    s.configure(solver="quadprog")
    assert len(held) == 8 and not any(held)


# -- targets ---------------------------------------------------------------------------------------
def test_a_typed_target_is_followed_at_a_bounded_speed() -> None:
    s = Session("point_to_point")
    task = s.world.task
    assert isinstance(task, ObjectPointTask)
    goal = s.world.obj.position + np.array([0.0, 0.02, 0.02])
    s.set_goal(goal)
    dt = s.world.controller.dt
    previous = np.array(task.target)
    for _ in range(60):
        s.step()
        moved = float(np.linalg.norm(task.target - previous))
        assert moved <= ui_session.MAX_SPEED * dt * (1 + 1e-9)
        previous = np.array(task.target)
    r = s.readouts()
    assert r.following == "target" and r.target_error_mm is not None and r.target_error_mm < 1e-3
    assert r.closure_um is not None and r.closure_um < 1.0


def test_a_target_out_of_reach_says_so_with_the_closest_distance() -> None:
    s = Session("point_to_point")
    s.set_goal(s.world.obj.position + np.array([0.3, 0.0, 0.0]))
    for _ in range(300):
        s.step()
    r = s.readouts()
    assert r.target_error_mm is not None and r.target_error_mm > 100.0
    out = [m for m in r.messages if m.startswith("target out of reach")]
    assert out and f"{r.target_error_mm:.3g} mm" in out[0]


def test_the_plane_is_typed() -> None:
    s = Session("point_on_plane")
    s.set_plane([0.0, 0.0, 2.0], s.world.obj.position + np.array([0.0, 0.0, -0.02]))
    task = s.world.task
    assert isinstance(task, PointOnPlaneTask)
    assert np.allclose(task.normal, [0, 0, 1]) and task.offset == pytest.approx(
        s.world.obj.position[2] - 0.02
    )
    for _ in range(200):
        s.step()
    assert s.readouts().target_error_mm == pytest.approx(0.0, abs=1e-3)


# -- recording -------------------------------------------------------------------------------------
def test_the_recording_has_qpctrl_runs_columns(tmp_path: Path) -> None:
    s = Session("point_to_point")
    s.set_recording(True)
    for _ in range(40):
        s.step()
    s.set_recording(False)
    name, content = s.export("csv")
    assert name == "point_to_point_recording1.csv"
    ran = runner.run(scenario_spec.load("point_to_point", ["duration=0.1"]))
    with OutputFolder(tmp_path / "run", "test") as folder:
        runner.save(ran, folder)
        folder.commit(runner.metrics_of(ran))
    header = (tmp_path / "run" / "trajectory.csv").read_text().splitlines()[0]
    rows = list(csv.reader(io.StringIO(content.decode())))
    assert ",".join(rows[0]) == header and len(rows) == 41
    q = np.array([[float(v) for v in row[1 : 1 + s.world.robot.nq]] for row in rows[1:]])
    assert np.array_equal(q, s.record.column("q"))
    _, npz = s.export("npz")
    with np.load(io.BytesIO(npz)) as data, np.load(tmp_path / "run" / "trajectory.npz") as ref:
        assert set(data.files) == set(ref.files)
        assert np.array_equal(data["q"], q)
    with pytest.raises(ValueError, match="kind"):
        s.export("xls")


def test_nothing_recorded_is_said() -> None:
    with pytest.raises(ValueError, match="nothing recorded yet"):
        Session("point_to_point").export("csv")


def _held(s: Session, text: str) -> list[str]:
    """The held messages (no expiry) containing ``text``."""
    return [m.text for m in s.messages.current() if m.until is None and text in m.text]


def test_a_session_open_past_600_s_records_until_its_own_limit() -> None:
    """The issue's bug: the cap was checked against the session's clock, so a session open over
    10 minutes recorded 1 step. The clock at 700 s: a recording records, t from its own start
    (k·dt, as `qpctrl run` counts), and stops at its limit counted from there: the box unticked,
    a held message with the steps, the rows kept for the download."""
    s = Session("point_to_point")
    dt = scenario_spec.load("point_to_point").controller.dt
    with s.lock:
        s.steps, s.t = 70_000, 70_000 * dt  # (11 min 40 s of a session left open)
    s.set_recording(True)
    for _ in range(50):
        s.step()
    assert s.recording and len(s.record) == 50  # (before: 1 step, then unticked)
    assert s.set_recording_limit(1.0) == 1.0  # (0.5 s recorded: the recording takes it)
    for _ in range(80):
        s.step()
    assert not s.recording, "the recording did not stop at its limit"
    rec = s.last_recording()
    assert rec is s.record and rec.ended == "its limit"
    steps = round(1.0 / dt)
    assert len(rec) == steps, len(rec)
    np.testing.assert_allclose(rec.column("t"), dt * np.arange(1, steps + 1), rtol=0, atol=1e-12)
    (text,) = _held(s, "stopped at its limit")
    assert f"{steps} steps recorded" in text and "1 s from its start" in text
    time.sleep(0.01)
    assert _held(s, "stopped at its limit") == [text]  # (held: not an 8 s event)
    rows = list(csv.reader(io.StringIO(s.export("csv")[1].decode())))
    assert len(rows) == steps + 1 and float(rows[-1][0]) == pytest.approx(1.0, abs=1e-12)
    s.set_recording(True)  # a new one: the message goes, t from 0 again
    s.step()
    assert not _held(s, "stopped at its limit")
    assert s.record.number == 2 and s.record.column("t").tolist() == [pytest.approx(dt)]


@pytest.mark.parametrize(
    "value", [0, 0.5, 1800.5, 1e9, -600, math.nan, math.inf, "600", True, None, [600]]
)
def test_the_record_limit_is_checked(value: Any) -> None:
    s = Session("point_to_point")
    with pytest.raises(ValueError, match=r"Record limit \(s\): expected a finite number in "
                       r"\[1, 1800\] \(s\): a recording's length, from its own start, got"):  # fmt: skip
        s.set_recording_limit(value)
    assert s.record_limit == ui_session.MAX_RECORD_SECONDS  # (nothing changed)


def test_a_shorter_limit_never_stops_the_recording_in_progress() -> None:
    """A limit typed on the way to another ("1" of "1200") does not cut the recording in progress
    (it keeps its own, and says so); the next recording takes it."""
    s = Session("point_to_point")
    s.set_recording(True)
    for _ in range(150):
        s.step()
    s.set_recording_limit(1)
    assert s.record.limit == ui_session.MAX_RECORD_SECONDS
    assert any("from the next recording on" in t for t in s.messages.texts())
    for _ in range(10):
        s.step()
    assert s.recording and len(s.record) == 160
    s.set_recording(False)
    s.set_recording(True)
    assert s.record.limit == 1.0


def test_a_reset_while_recording_gives_two_recordings() -> None:
    """The issue's bug: a Reset while recording joined two runs in one CSV (t from 126.01 back to
    0.01). Now the Reset ends recording 1 and begins recording 2, each t from its own start,
    increasing; the downloads give the last one that ended."""
    s = Session("point_to_point")
    dt = scenario_spec.load("point_to_point").controller.dt
    s.set_recording(True)
    for _ in range(30):
        s.step()
    s.reset()
    first = s.last_recording()
    assert first is not None and first.number == 1 and first.ended == "the reset"
    assert any(
        "recording 1 ended at the reset (30 steps" in t and "recording 2 began" in t
        for t in s.messages.texts()
    ), s.messages.texts()
    assert s.recording and s.record.number == 2
    for _ in range(20):
        s.step()
    assert s.export("csv")[0] == "point_to_point_recording1.csv"  # (the last that ended)
    s.set_recording(False)
    second = s.last_recording()
    assert second is not None and second.number == 2
    for rec, n in ((first, 30), (second, 20)):
        t = rec.column("t")
        np.testing.assert_allclose(t, dt * np.arange(1, n + 1), rtol=0, atol=1e-12)
        assert (np.diff(t) > 0).all()
    name, content = s.export("csv")
    assert name == "point_to_point_recording2.csv"
    rows = list(csv.reader(io.StringIO(content.decode())))[1:]
    assert [float(r[0]) for r in rows] == second.column("t").tolist()
    # a load and a mode change end it too (the box still ticked: a new one each time)
    s.set_recording(True)
    s.step()
    s.set_mode("point on plane")
    third = s.last_recording()
    assert third is not None and third.number == 3 and s.record.number == 4 and s.recording
    s.load("mpcc_planar")  # compliance mode records nothing: the box unticked, said so
    assert not s.recording and s.last_recording() is third
    assert any("compliance mode records nothing" in t for t in s.messages.texts())


# -- messages, chatter, the ghost ---------------------------------------------------------------------
def test_chatter_is_detected_from_q_dot_reversals() -> None:
    s = Session("point_to_point")
    n = s.world.robot.nq
    j = s.world.robot.joint_names.index("LElbowYaw")
    vmax = s.world.robot.velocity_limit[j]
    for k in range(ui_session.CHATTER_STEPS):
        v = np.zeros(n)
        v[j] = vmax * (1 if k % 2 else -1)
        s._qdots[k] = v
    s._k = ui_session.CHATTER_STEPS
    assert s.chatter() == ("LElbowYaw", ui_session.CHATTER_STEPS - 1)
    s._qdots[:, j] *= 0.05  # slow reversals: not chatter
    assert s.chatter() == (None, 0)
    s._qdots[:, j] = vmax  # fast but one way: not chatter
    assert s.chatter() == (None, 0)


def test_chatter_counts_the_last_steps_of_the_ring_in_order() -> None:
    """The count of qpctrl.ui.readouts (vectorised over the ring of the last CHATTER_STEPS q̇,
    which has wrapped round) against a loop over the steps in the order they were taken; the
    session's names of its parts are the parts' own (one constant, never two that drift)."""
    from qpctrl.ui import readouts

    for name in ("WINDOW", "CHATTER_STEPS", "CHATTER_REVERSALS", "STALL_STEPS", "NEAR_LIMIT",
                 "AT_LIMIT", "Readouts", "JointRow"):  # fmt: skip
        assert getattr(ui_session, name) is getattr(readouts, name), name
    s = Session("point_to_point")
    robot, n = s.world.robot, readouts.CHATTER_STEPS
    rng = np.random.default_rng(7)
    steps = n + 37  # the ring wrapped: its oldest row is not row 0
    history = rng.normal(0.0, 0.3, (steps, robot.nq)) * robot.velocity_limit
    j = robot.joint_names.index("RElbowRoll")
    history[:, j] = np.where(rng.random(steps) < 0.8, -1.0, 1.0) * robot.velocity_limit[j]
    history[steps - n :: 2, j] *= -1.0  # the last n steps: mostly reversing (some slow below)
    history[steps - 20 :, j] *= 0.05
    for k, v in enumerate(history):
        s._qdots[k % n] = v
    s._k = steps
    last = history[steps - n :]
    counts = [0] * robot.nq
    for i in range(robot.nq):
        bound = 0.1 * robot.velocity_limit[i]
        for a, b in zip(last[:-1, i], last[1:, i], strict=True):
            counts[i] += int(a * b < 0 and abs(a) > bound and abs(b) > bound)
    worst = max(range(robot.nq), key=lambda i: (counts[i], -i))
    assert counts[worst] > readouts.CHATTER_REVERSALS and worst == j
    assert s.chatter() == readouts.chatter(s) == (robot.joint_names[j], counts[j])


def test_turning_a_running_ghost_on_again_changes_nothing() -> None:
    """A repeated checkbox event (two tabs, a re-sent value) must not restart the ghost."""
    s = Session("point_to_point_limits")
    s.set_ghost(True)
    for _ in range(50):
        s.step()
    ghost = s.q_ghost.copy()
    assert not np.array_equal(ghost, s.world.q0)
    s.set_ghost(True)
    np.testing.assert_array_equal(s.q_ghost, ghost)
    s.set_ghost(False)
    s.set_ghost(True)  # off and on again: from the current state
    np.testing.assert_array_equal(s.q_ghost, s.q)


def test_the_ghost_says_what_the_pseudoinverse_law_does_and_stops_when_it_diverges() -> None:
    s = Session("point_to_point_limits")
    s.set_ghost(True)
    for _ in range(250):
        s.step()
    line = s.readouts().ghost
    assert line.startswith("the pseudoinverse law of 000 eq. 33: target error ")
    assert "beyond its limit" in line  # the scenario's point: the law crosses LElbowRoll's limit
    world = s.world
    ghost_step = world.ghost.step

    def diverging(q: np.ndarray) -> Any:
        res = ghost_step(q)
        res.q = res.q + 0.5  # the loop opens by centimetres
        return res

    world.ghost.step = diverging  # type: ignore[method-assign,assignment]
    before = s.q_ghost.copy()
    s.step()
    assert s.ghost_stopped.startswith("ghost stopped: the pseudoinverse law diverged")
    assert np.array_equal(s.q_ghost, before)
    r = s.readouts()
    assert r.ghost.startswith("the pseudoinverse law of 000 eq. 33: stopped at 2.51 s, frozen")
    assert any(m.startswith("ghost stopped") for m in r.messages)
    s.step()
    assert np.array_equal(s.q_ghost, before)  # it stays stopped until the ghost is turned on again


def test_joint_rows_flag_the_joints_near_a_limit() -> None:
    s = Session("point_to_point")
    robot = s.world.robot
    j = robot.joint_names.index("LElbowRoll")
    s.q = s.q.copy()
    s.q[j] = robot.upper[j] - math.radians(3.0)
    rows = {r.name: r for r in s.joint_rows()}
    assert rows["LElbowRoll"].near and math.isclose(
        rows["LElbowRoll"].margin, math.radians(3.0), rel_tol=1e-9
    )
    assert [r.name for r in rows.values() if r.near] == ["LElbowRoll"]
    assert rows["RShoulderPitch"].q == s.q[0] and rows["RShoulderPitch"].upper == robot.upper[0]


# -- the App on a server no browser looks at ---------------------------------------------------------
@pytest.fixture(scope="module")
def app() -> Iterator[App]:
    application = App(port=0)
    try:
        yield application
    finally:
        application.close()


def test_the_readouts_have_units(app: App) -> None:
    deadline = time.monotonic() + 10
    while app.session.readouts().rate_hz is None and time.monotonic() < deadline:
        time.sleep(0.05)
    text = app.panel._readouts_text(app.session.readouts())
    for unit in ("mm", "µm", "µs", "Hz", "°", "× real time"):
        assert unit in text, unit
    table = app.panel._joints_text()
    assert table.startswith("| joint | q (°) | q̇ (°/s) | lower (°) | upper (°) | margin (°) |")
    assert table.count("\n") == 1 + app.session.world.robot.nq


def test_a_slider_is_clamped_to_its_range_and_a_non_number_refused(app: App) -> None:
    panel = app.panel
    panel.weight.value = 99999.0  # type: ignore[misc]  # what the slider's number field may send
    panel._slider(panel.weight, "weight", ui_session.WEIGHT_SLIDER)
    assert app.session.world.settings.weight == 10.0 and panel.weight.value == 10.0
    assert any("outside the slider's range" in m for m in app.session.messages.texts())
    panel.weight.value = math.nan  # type: ignore[misc]
    panel._slider(panel.weight, "weight", ui_session.WEIGHT_SLIDER)
    assert app.session.world.settings.weight == 10.0 and panel.weight.value == 10.0
    assert any(m.startswith("refused (Task weight)") for m in app.session.messages.texts())
    app.configure(weight=1.0)
    panel.sync()


@pytest.mark.parametrize("aspect", [1.6, 1.0, 2.2])
def test_the_camera_frames_the_robot(app: App, aspect: float) -> None:
    """The start camera sees the robot's bounding box at ROBOT_FRACTION of the view's height (or
    reaching WIDTH_FRACTION of the half-width left of the panel from its middle, or farther where
    a tip of the target gizmo's arrows would leave the view), centred there and inside it, the
    gizmo's tips inside it too: recomputed here with a pinhole camera of the same pose."""
    fov = float(app.server.initial_camera.fov)
    reach = app.scene.gizmo_reach  # (the target gizmo about the object: inside the view too)
    assert reach > 0.0
    dims = app.scene.object_dims  # (the object's box at each waypoint's target: in the box)
    f = framing(app.session.world, fov, aspect, reach=reach, object_dims=dims)
    if aspect == pytest.approx(VIEW[0] / VIEW[1]):
        assert np.allclose(app.server.initial_camera.position, f.position)
        assert np.allclose(app.server.initial_camera.look_at, f.look_at)
    free = free_fraction(VIEW[0])
    data = app.session.world.robot.model.createData()
    pin.framesForwardKinematics(app.session.world.robot.model, data, app.session.world.q0)
    chain = ClosedChain(app.session.world.robot)  # the object at q0
    chain.update(app.session.world.q0)
    held = ObjectFrame(app.session.world.robot)
    held.update(chain)
    targets = waypoint_targets(app.session.world)
    points = np.vstack([np.array([fr.translation for fr in data.oMf] + [held.position])]
                       + [box_corners(t.translation, held.rotation, dims) for t in targets])  # fmt: skip
    tips = np.vstack([gizmo_points(t.translation, t.rotation, reach) for t in targets])
    lo, hi = points.min(axis=0), points.max(axis=0)
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    forward = (f.look_at - f.position) / np.linalg.norm(f.look_at - f.position)
    right = np.cross(forward, (0, 0, 1))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = corners - f.position
    v = (rel @ up) / (rel @ forward) / math.tan(fov / 2)
    u = (rel @ right) / (rel @ forward) / math.tan(fov / 2) / aspect
    height, reach = (v.max() - v.min()) / 2, np.abs(u - (free - 1)).max()
    rel = tips - f.position
    tv = (rel @ up) / (rel @ forward) / math.tan(fov / 2)
    tu = (rel @ right) / (rel @ forward) / math.tan(fov / 2) / aspect
    assert np.all(np.abs(tv) <= 1 + 1e-6) and np.all((tu >= -1 - 1e-6) & (tu <= 2 * free - 1))
    edge = max(np.abs(tv).max(), -tu.min(), (tu - (2 * free - 2)).max())  # a tip at an edge
    assert height >= 0.35 and (  # (0.38 in a square window: the panel takes 42 % of VIEW)
        height == pytest.approx(ROBOT_FRACTION, abs=1e-6)
        or reach == pytest.approx(WIDTH_FRACTION * free, abs=1e-6)
        or edge == pytest.approx(1.0 - GIZMO_MARGIN, abs=1e-6)
    )
    assert height <= ROBOT_FRACTION + 1e-6 and reach <= WIDTH_FRACTION * free + 1e-6
    assert u.min() >= -1.0 and u.max() <= 2 * free - 1, "the box leaves the free part of the view"
    # the box's centre at the middle of the free part of the view (u from -1 to 2·free - 1)
    c = (lo + hi) / 2 - f.position
    assert (c @ right) / (c @ forward) / math.tan(fov / 2) / aspect == pytest.approx(free - 1)
    assert (c @ up) / (c @ forward) == pytest.approx(0.0, abs=1e-9)
    u_all = (points - f.position) @ right / ((points - f.position) @ forward)
    assert np.all(u_all / math.tan(fov / 2) / aspect < 2 * free - 1), "a point under the panel"


def test_a_target_update_reaches_the_joints_and_is_timed(app: App) -> None:
    """The App records the time from a target update to the first joint transform sent (reported
    by the browser suite; no bound asserted here: timings are the machine's)."""
    app.latency.clear()
    app.set_target(app.session.world.obj.position + np.array([0.0, 0.01, 0.0]))
    deadline = time.monotonic() + 10
    while not app.latency and time.monotonic() < deadline:
        time.sleep(0.01)
    assert app.latency and 0.0 < app.latency[-1] < 10.0
    app.reset()


def test_no_step_follows_a_pause(app: App) -> None:
    """Paused under the lock, the loop takes no further step (it checks under the same lock)."""
    if not app.session.playing:
        app.toggle_play()
    deadline = time.monotonic() + 10
    while app.session.steps < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    app.toggle_play()
    assert not app.session.playing
    steps = app.session.steps
    time.sleep(0.2)  # 20 periods of the loop
    assert app.session.steps == steps
    assert app.session.step_if_playing() is None and app.session.steps == steps
    app.toggle_play()
