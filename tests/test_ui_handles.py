"""The stack's target handles (issue 29, qpctrl/ui/stack.py and scene.py): a gizmo for every
stack task with a target, drawn at its goal, a drag setting that term's target through its
``set_goal`` (the dragged value checked first), hidden while the term is off, removed with the
scenario; a posture's joints target shown in the Stack folder with its "hold the joints now" button.

Without a browser: the App's scene and panel on a server no browser looks at (port 0), paused, its
steps made here; a drag is the gizmo's pose set as viser sets it from a client's message, then its
``on_update`` callback awaited as viser awaits it. The goals and the links' placements are
recomputed with pinocchio on a model data of their own.
"""

from __future__ import annotations

import asyncio
import math
import re
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from viser import TransformControlsEvent

from qpctrl.scenarios import spec
from qpctrl.ui import App, Session
from qpctrl.ui import stack as stack_ui
from qpctrl.ui.panel import HOLD_JOINTS

#: the NAO's point to point held still, with a point on the left elbow, the right wrist's
#: orientation and a posture, all soft (the NAO's closed chain has 4 DOF: a hard object point
#: would leave the elbow and the wrist one between them)
SCENARIO = """name = "ui_handles"
description = "the stack's target handles"
model = "nao_t14"
duration = 1.0

[initial]
RShoulderPitch = 0.3
LShoulderPitch = 0.3
RShoulderRoll = -0.2
LShoulderRoll = 0.2
RElbowYaw = 1.0
LElbowYaw = -1.0
RElbowRoll = 0.8
LElbowRoll = -0.8

[controller]
on_conflict = "soften"

[[tasks]]
type = "point_to_point"
priority = "soft"
[[tasks.waypoints]]
offset = [0.0, 0.0, 0.0]
duration = 0.1

[[tasks]]
type = "link_point"
name = "elbow"
link = "LElbowRoll"
priority = "soft"
weight = 1.0

[[tasks]]
type = "link_orientation"
name = "hand"
link = "RWristYaw"
priority = "soft"
weight = 1.0

[[tasks]]
type = "posture"
priority = "soft"
weight = 1e-3
[tasks.target]
RElbowRoll = 0.9
"""


def wait_until(condition: Callable[[], object], timeout: float = 60.0, what: str = "") -> None:
    """Poll ``condition`` until it holds; fail naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"not within {timeout:g} s: {what}"
        time.sleep(0.02)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("handles") / "ui_handles.toml"
    path.write_text(SCENARIO)
    return path


@pytest.fixture
def app(scenario: Path) -> Iterator[App]:
    application = App(port=0, scenario=scenario)
    try:
        wait_until(lambda: application.session.result is not None, what="a first step")
        if application.session.playing:
            application.toggle_play()  # (the steps are the test's)
        application.step_once()
        yield application
    finally:
        application.close()


def task(app: App, name: str) -> Any:
    return next(t for t in app.session.world.controller.tasks if t.name == name)


def frame(app: App, name: str, q: np.ndarray) -> pin.SE3:
    """The frame ``name``'s placement at ``q``, on a pinocchio data of its own."""
    model = app.session.world.robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    return pin.SE3(data.oMf[model.getFrameId(name)])


def rotation(wxyz: Any) -> np.ndarray:
    w, x, y, z = (float(v) for v in wxyz)
    return np.asarray(pin.Quaternion(w, x, y, z).normalized().toRotationMatrix())


def drag(app: App, name: str, position: Any = None, wxyz: Any = None) -> None:
    """A client's drag of the term's gizmo, as viser handles its messages: the callbacks awaited
    with the phase "start", the pose stored from the update message (under the session's lock: a
    draw of the loop's is not half-way), the callbacks awaited with "update" then "end"; the
    receiver's work waited for (the gizmos' worker thread)."""
    gizmo = app.scene.term_gizmo(name)
    assert gizmo is not None, f"{name} has no gizmo"

    def fire(phase: Any) -> None:
        event = TransformControlsEvent(client=None, client_id=None, target=gizmo, phase=phase)
        for callback in gizmo._impl_aux.update_cb:
            asyncio.run(callback(event))

    fire("start")  # (from here the draws leave the gizmo where the drag puts it)
    with app.session.lock:
        if position is not None:
            gizmo._impl.position = np.array(position, dtype=float)  # (viser writes into it)
        if wxyz is not None:
            gizmo._impl.wxyz = np.array(wxyz, dtype=float)
    fire("update")
    fire("end")
    app.scene._inbox.submit(lambda: None).result(timeout=60)  # (the moves before it handled)


def refused(app: App, start: str) -> list[str]:
    return [m for m in app.session.messages.texts() if m.startswith(start)]


def test_each_target_has_its_gizmo_at_its_goal(app: App) -> None:
    """The point's gizmo (arrows only) at its goal: where the elbow was at the first step (the
    start, recomputed with pinocchio); the orientation's (rings only) at its link now, turned as
    its goal: the wrist's orientation at the start; none for the posture (the Stack folder's) nor
    for the object task (the target gizmo's)."""
    s = app.session
    q0 = s.world.q0
    elbow = app.scene.term_gizmo("elbow")
    assert elbow is not None and elbow.visible
    assert elbow.disable_rotations and not elbow.disable_axes
    np.testing.assert_allclose(elbow.position, task(app, "elbow").goal(), atol=1e-12)
    np.testing.assert_allclose(elbow.position, frame(app, "LElbowRoll", q0).translation, atol=1e-9)
    hand = app.scene.term_gizmo("hand")
    assert hand is not None and hand.visible
    assert hand.disable_axes and not hand.disable_rotations
    np.testing.assert_allclose(rotation(hand.wxyz), task(app, "hand").goal(), atol=1e-9)
    np.testing.assert_allclose(rotation(hand.wxyz), frame(app, "RWristYaw", q0).rotation, atol=1e-9)
    np.testing.assert_allclose(hand.position, frame(app, "RWristYaw", s.q).translation, atol=1e-9)
    assert app.scene.term_gizmo("posture") is None
    assert app.scene.term_gizmo(s.world.task.name) is None


def test_a_drag_moves_the_point_target_and_the_elbow_follows(app: App) -> None:
    """The point's gizmo dragged 2 cm up: the term's goal is there; over the next 100 steps the
    elbow (recomputed with pinocchio) gets closer to it and the task's error shrinks."""
    s = app.session
    goal = task(app, "elbow").goal() + np.array([0.0, 0.0, 0.02])
    drag(app, "elbow", position=goal)
    np.testing.assert_allclose(task(app, "elbow").goal(), goal, atol=1e-12)
    before = float(np.linalg.norm(frame(app, "LElbowRoll", s.q).translation - goal))
    assert before == pytest.approx(0.02, abs=1e-3)
    for _ in range(100):
        app.step_once()
    after = float(np.linalg.norm(frame(app, "LElbowRoll", s.q).translation - goal))
    assert after < 0.9 * before
    assert task(app, "elbow").error_norm() < 0.9 * before
    np.testing.assert_allclose(app.scene.term_gizmo("elbow").position, goal, atol=1e-12)


def test_a_turn_of_the_orientation_gizmo_turns_its_target(app: App) -> None:
    """The orientation's gizmo turned 0.3 rad about z: its goal is that rotation; over the next
    100 steps the wrist turns towards it (the angle recomputed with pinocchio shrinks)."""
    s = app.session
    hand = app.scene.term_gizmo("hand")
    R = pin.exp3(np.array([0.0, 0.0, 0.3])) @ rotation(hand.wxyz)
    q = pin.Quaternion(R)
    drag(app, "hand", wxyz=[q.w, q.x, q.y, q.z])
    np.testing.assert_allclose(task(app, "hand").goal(), R, atol=1e-9)

    def angle() -> float:
        return float(np.linalg.norm(pin.log3(R @ frame(app, "RWristYaw", s.q).rotation.T)))

    before = angle()
    assert before == pytest.approx(0.3, abs=1e-3)
    for _ in range(100):
        app.step_once()
    assert angle() < 0.9 * before


@pytest.mark.parametrize(
    ("position", "wxyz", "words"),
    [
        ((math.nan, 0.0, 0.1), None, r"elbow gizmo: position: expected 3 finite numbers \(m\)"),
        ((100.0, 0.0, 0.1), None, r"expected coordinates within ±10 m, got \(100, 0, 0\.1\)"),
        (None, (0.0, 0.0, 0.0, 0.0), r"orientation: expected a finite quaternion"),
        (None, (math.inf, 0.0, 0.0, 0.0), r"orientation: expected a finite quaternion"),
    ],
)
def test_a_refused_drag_changes_nothing_and_is_said(
    app: App, position: Any, wxyz: Any, words: str
) -> None:
    """A non-finite or far out of range position, a zero or non-finite quaternion: the goal is
    unchanged, the refusal is in the messages, and the next draw puts the gizmo back on the goal."""
    goal = task(app, "elbow").goal()
    drag(app, "elbow", position=position, wxyz=wxyz)
    np.testing.assert_array_equal(task(app, "elbow").goal(), goal)
    texts = refused(app, "refused (elbow gizmo): ")
    assert texts and any(re.search(words, t) for t in texts), texts
    app.step_once()  # (a step and a draw)
    gizmo = app.scene.term_gizmo("elbow")
    np.testing.assert_allclose(gizmo.position, goal, atol=1e-12)
    np.testing.assert_allclose(gizmo.wxyz, (1.0, 0.0, 0.0, 0.0), atol=1e-12)


def test_toggling_off_hides_the_gizmo_and_back_keeps_the_dragged_target(app: App) -> None:
    """Off: the gizmo hidden, the term out of the controller; on again (and a re-weight, both
    rebuilding the controller): the gizmo shown, the target the one dragged; a load removes it."""
    s = app.session
    goal = task(app, "elbow").goal() + np.array([0.01, 0.0, 0.0])
    drag(app, "elbow", position=goal)
    app.set_stack_term("elbow", on=False)
    app.step_once()
    assert "elbow" not in [t.name for t in s.world.controller.tasks]
    assert app.scene.term_gizmo("elbow") is not None and not app.scene.term_gizmo("elbow").visible
    assert app.scene.term_gizmo("hand").visible
    app.set_stack_term("elbow", on=True)
    app.set_stack_term("hand", weight=0.2)
    app.step_once()
    assert app.scene.term_gizmo("elbow").visible
    np.testing.assert_allclose(task(app, "elbow").goal(), goal, atol=1e-12)
    app.scene.set_layer("targets", False)
    assert not app.scene.term_gizmo("elbow").visible
    app.scene.set_layer("targets", True)
    assert app.scene.term_gizmo("elbow").visible
    app.reset()  # (a Reset: the scenario's targets again)
    app.step_once()
    assert float(np.linalg.norm(task(app, "elbow").goal() - goal)) > 5e-3
    app.load("point_to_point")
    assert app.scene.term_gizmo("elbow") is None and app.scene.term_gizmo("hand") is None
    app.step_once()
    assert app.scene.term_gizmo("elbow") is None


def test_the_posture_target_and_its_hold_button(app: App) -> None:
    """The Stack folder with the posture chosen: its target line (its 10 joints, RElbowRoll's
    0.9 rad first: the one it moves from the start) and the button; pressed, the posture's goal is
    q now (and said); the elbow chosen: neither shown. A refused press (the term off) is said."""
    s = app.session
    panel: Any = app.panel
    panel.stack_term.value = "posture"  # (as a choice: the callback syncs)
    assert panel.stack_target.visible and panel.stack_hold.visible
    text = panel.stack_target.content
    assert text.startswith("**posture** holds 10 joints: RElbowRoll +51.6°")
    assert text.endswith(", and 6 more")
    for _ in range(5):
        app.step_once()
    assert float(np.abs(task(app, "posture").goal() - s.q).max()) > 1e-4
    panel.stack_hold.value = HOLD_JOINTS  # (a click: the callback applies it)
    np.testing.assert_array_equal(task(app, "posture").goal(), s.q)
    assert any(m.startswith("posture: its target set to the joints' values now")
               for m in s.messages.texts())  # fmt: skip
    held = s.q.copy()
    app.set_stack_term("posture", weight=2e-3)  # (a rebuild keeps it)
    np.testing.assert_array_equal(task(app, "posture").goal(), held)
    panel.stack_term.value = "elbow"
    assert not panel.stack_target.visible and not panel.stack_hold.visible
    app.set_stack_term("posture", on=False)
    with pytest.raises(ValueError, match=r"Posture: hold the joints now: 'posture' is off"):
        stack_ui.hold_joints(s, "posture")
    with pytest.raises(ValueError, match=r"'hand' has an orientation target, not joint values"):
        stack_ui.hold_joints(s, "hand")


# -- dynamics: the torque QP takes the terms the Stack folder edits ------------------------------------
def _dynamic_stack() -> Any:
    """dynamic_pid_step (the passive-grasp NAO's object pose under the torque QP) with a soft point
    on the left elbow and a hard half-space far below the right wrist (never binding)."""
    data: dict[str, Any] = spec._toml(
        spec.find("dynamic_pid_step").read_text(encoding="utf-8"), "dynamic_pid_step"
    )
    data["dynamics"]["compare"] = ["pd"]  # (000 Fig. 10's law takes the object task alone)
    data["tasks"] = [data.pop("task"), {"type": "link_point", "name": "elbow",
                                        "link": "LElbowRoll", "priority": "soft"}]  # fmt: skip
    data["constraints"] = [{"type": "link_half_space", "link": "RWristYaw",
                            "normal": [0.0, 0.0, -1.0], "offset": -1.0}]  # fmt: skip
    return spec.parse(data)


def test_in_dynamics_the_torque_qp_takes_the_edited_terms_and_the_dragged_targets() -> None:
    """A dynamic scenario with a stack: the torque QP's stack terms are the very tasks and
    constraints of the world's controller (the Stack folder's and the handles'); a term switched
    off leaves the torque QP and comes back, a weight typed reaches it, the object task's PID
    integral is kept through an edit; a target dragged reaches it (and a setting's rebuild keeps
    it), and the simulated elbow (recomputed with pinocchio) moves towards it."""
    s = Session(_dynamic_stack())
    assert s.world.plant is not None
    law = s.world.plant.law
    controller = s.world.controller
    assert [t.name for t in law.tasks] == ["object_pose", "elbow"]
    assert law.tasks[1] is next(t for t in controller.tasks if t.name == "elbow")
    assert law.constraints == [c for c in controller.constraints if c.name == "link_half_space"]
    for _ in range(3):
        assert s.step() is not None
    integral = np.array(law.integral[0])
    assert float(np.abs(integral).max()) > 0.0
    s.set_stack_term("link_half_space", on=False)
    assert s.world.plant.law is not law and s.world.plant.law.constraints == []
    np.testing.assert_array_equal(s.world.plant.law.integral[0], integral)
    s.set_stack_term("link_half_space", on=True)
    assert [c.name for c in s.world.plant.law.constraints] == ["link_half_space"]
    s.set_stack_term("elbow", weight=0.25)
    elbow = s.world.plant.law.tasks[1]
    assert elbow is next(t for t in s.world.controller.tasks if t.name == "elbow")
    assert float(np.max(elbow.weight)) == 0.25
    handle = next(h for h in stack_ui.target_handles(s) if h.name == "elbow")
    assert handle.placement is not None
    goal = handle.placement.translation + np.array([0.0, 0.0, 0.01])
    stack_ui.set_goal_from_gizmo(s, "elbow", goal, np.eye(3))
    s.configure(joint_limits=not s.world.settings.joint_limits)  # (a setting: the law rebuilt)
    elbow = s.world.plant.law.tasks[1]
    np.testing.assert_array_equal(elbow.goal(), goal)

    def distance() -> float:
        model = s.world.robot.model
        data = model.createData()
        pin.framesForwardKinematics(model, data, s.q)
        return float(np.linalg.norm(data.oMf[model.getFrameId("LElbowRoll")].translation - goal))

    before = distance()
    assert before == pytest.approx(0.01, abs=1e-3)
    for _ in range(30):
        assert s.step() is not None and not s.diverged
    assert distance() < 0.9 * before
