"""The UI's stack (issue 29, qpctrl/ui/stack.py): the Stack folder's list of the world's terms with
their current errors, live edits (toggle, re-weight, priority), a posture task and a link
half-space added from the panel, the half-spaces' handles in the scene.

The first tests drive :class:`qpctrl.ui.Session` and the App's panel on a server no browser looks
at; the errors and the half-spaces' distances are recomputed here with pinocchio on a model data of
their own. The last test drives the page in headless Chromium with the helpers of
tests/test_app_browser.py (the ``ui_kit`` fixture).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.scenarios import runner
from qpctrl.ui import App, Session
from qpctrl.ui.panel import ADD_HALF_SPACE, ADD_POSTURE, NO_TERM

ROOT = Path(__file__).resolve().parents[1]
STACK = str(ROOT / "examples" / "whole_arm" / "stack.toml")
#: the example's half-spaces: each elbow above z = 0.1036 m
ELBOWS = {"left_elbow_above": "arm_left_4_joint", "right_elbow_above": "arm_right_4_joint"}
PLANE_Z = 0.1036


def _talos_available() -> bool:
    try:
        from importlib.metadata import distribution

        distribution("example-robot-data")
        return True
    except Exception:
        return False


needs_talos = pytest.mark.skipif(
    not _talos_available(), reason="example-robot-data is not installed"
)


def wait_until(condition: Callable[[], object], timeout: float = 60.0, what: str = "") -> None:
    """Poll ``condition`` until it holds; fail naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"not within {timeout:g} s: {what}"
        time.sleep(0.02)


def height(session: Session, frame: str, q: np.ndarray) -> float:
    """z (m, base frame) of ``frame``'s origin at ``q``, on a pinocchio data of its own."""
    model = session.world.robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    return float(data.oMf[model.getFrameId(frame)].translation[2])


def names(session: Session) -> tuple[list[str], list[str]]:
    """The controller's tasks and constraints, by name."""
    c = session.world.controller
    return [t.name for t in c.tasks], [k.name for k in c.constraints]


def row(session: Session, name: str) -> Any:
    return next(r for r in session.stack_rows() if r.name == name)


# -- the default scenario: no stack -----------------------------------------------------------------
def test_the_nao_default_lists_the_object_task_alone() -> None:
    """point_to_point (the default): the stack is its object task; the controller is the one
    ``qpctrl run`` builds (same terms, in order)."""
    s = Session("point_to_point")
    rows = s.stack_rows()
    assert [(r.name, r.kind, r.object_task) for r in rows] == [
        ("object_point", "point_to_point", True)
    ]
    assert rows[0].error is None  # (not stepped yet)
    sc = s.world.scenario
    assert sc.tasks == () and sc.constraints == ()
    robot, _ = runner.build_robot(sc)
    task, _, _ = runner.build_task(sc, robot)
    own = runner.build_controller(sc, robot, task)
    assert names(s) == ([t.name for t in own.tasks], [c.name for c in own.constraints])
    s.step()
    assert [r.name for r in s.stack_rows()] == ["object_point"]
    with pytest.raises(
        ValueError, match=r"Stack term: no term named 'posture'; the stack's terms: none"
    ):
        s.set_stack_term("posture", weight=0.1)


# -- the list and its errors ------------------------------------------------------------------------
@needs_talos
def test_the_stack_is_listed_with_its_errors() -> None:
    """The TALOS example: the object task first, then the file's tasks and constraints with their
    kinds, priorities and weights; after a step, the posture's error is ‖target − q‖ at the step's
    start (its target: the file's two values, the start's for the others), each half-space's is
    its elbow's height above z = 0.1036 m at the configuration the step reached (mm)."""
    s = Session(STACK)
    listed = [(r.name, r.role, r.kind, r.priority, r.weight, r.on) for r in s.stack_rows()]
    assert listed == [
        ("object_point", "task", "point_to_point", "hard", 1.0, True),
        ("posture", "task", "posture", "soft", 1e-2, True),
        ("KeepLevel", "task", "my_tasks.py:KeepLevel", "soft", 0.1, True),
        ("left_elbow_above", "constraint", "link_half_space", "hard", 1e3, True),
        ("right_elbow_above", "constraint", "link_half_space", "hard", 1e3, True),
    ]
    robot = s.world.robot
    target = s.world.q0.copy()
    target[robot.joint_names.index("arm_left_3_joint")] = 0.3
    target[robot.joint_names.index("arm_right_3_joint")] = -0.3
    for _ in range(3):
        q_start = s.q.copy()
        assert s.step() is not None
    posture = row(s, "posture")
    assert posture.unit == "rad"
    assert posture.error == pytest.approx(float(np.linalg.norm(target - q_start)), rel=1e-12)
    for name, link in ELBOWS.items():
        r = row(s, name)
        assert r.unit == "mm"
        expected = (height(s, link, s.q) - PLANE_Z) * 1e3
        assert r.error == pytest.approx(expected, abs=1e-9)


# -- live edits ---------------------------------------------------------------------------------------
@needs_talos
def test_toggle_a_half_space_off_and_back_without_a_restart() -> None:
    s = Session(STACK)
    for _ in range(5):
        s.step()
    _, constraints = names(s)
    q, steps, t = s.q.copy(), s.steps, s.t
    s.set_stack_term("left_elbow_above", on=False)
    assert "left_elbow_above" not in names(s)[1] and "right_elbow_above" in names(s)[1]
    assert [c.name for c in s.world.scenario.constraints] == ["right_elbow_above"]
    assert np.array_equal(s.q, q) and (s.steps, s.t) == (steps, t)  # no restart
    r = row(s, "left_elbow_above")
    assert not r.on and r.weight == 1e3  # (kept, listed as off)
    assert any("left_elbow_above: off" in m for m in s.messages.texts())
    assert s.step() is not None and s.steps == steps + 1  # the run goes on
    s.set_stack_term("left_elbow_above", on=True)
    assert names(s)[1] == constraints  # back in its place
    assert any("left_elbow_above: on" in m for m in s.messages.texts())
    s.reset()  # a Reset keeps the edits; a load does not
    s.set_stack_term("right_elbow_above", on=False)
    s.reset()
    assert "right_elbow_above" not in names(s)[1]
    s.load(STACK)
    assert names(s)[1] == constraints


@needs_talos
def test_reweight_and_change_priority_live() -> None:
    s = Session(STACK)
    s.step()
    q = s.q.copy()
    s.set_stack_term("posture", weight=0.25)
    posture = next(t for t in s.world.controller.tasks if t.name == "posture")
    assert float(np.max(posture.weight)) == 0.25 and posture.priority == "soft"
    assert row(s, "posture").weight == 0.25
    assert any("posture: weight 0.01 → 0.25" in m for m in s.messages.texts())
    s.set_stack_term("posture", priority="hard")
    posture = next(t for t in s.world.controller.tasks if t.name == "posture")
    assert posture.priority == "hard"
    assert np.array_equal(s.q, q)
    s.set_stack_term("right_elbow_above", priority="soft", weight=50.0)
    right = next(c for c in s.world.controller.constraints if c.name == "right_elbow_above")
    assert right.priority == "soft" and float(np.max(right.weight)) == 50.0
    assert s.step() is not None


@needs_talos
@pytest.mark.parametrize(
    ("changes", "words"),
    [
        (
            {"weight": "0.1"},
            r"posture\.weight: expected a finite number in \[1e-06, 1e\+06\].*got '0\.1'",
        ),
        (
            {"weight": 0.0},
            r"posture\.weight: expected a finite number in \[1e-06, 1e\+06\].*got 0\.0",
        ),
        ({"weight": 1e7}, r"posture\.weight: .*got 10000000\.0"),
        ({"weight": float("nan")}, r"posture\.weight: expected a finite number"),
        ({"priority": "medium"}, r"posture\.priority: expected 'hard' or 'soft', got 'medium'"),
        ({"on": "yes"}, r"posture\.on: expected true or false, got 'yes'"),
    ],
)
def test_bad_edits_are_refused_naming_the_field(changes: dict[str, Any], words: str) -> None:
    s = Session(STACK)
    controller, stack = s.world.controller, list(s.stack.terms)
    with pytest.raises(ValueError, match=words):
        s.set_stack_term("posture", **changes)
    assert s.world.controller is controller and s.stack.terms == stack


@needs_talos
def test_unknown_terms_and_the_object_task_are_refused() -> None:
    s = Session(STACK)
    controller = s.world.controller
    with pytest.raises(
        ValueError, match=r"Stack term: no term named 'postur'; the stack's terms: 'posture'"
    ):
        s.set_stack_term("postur", weight=0.1)
    with pytest.raises(ValueError, match=r"'object_point' is the object task"):
        s.set_stack_term("object_point", on=False)
    with pytest.raises(
        ValueError, match=r"Half-space link: expected 'arm_left_1_joint' or .*got 'elbow'"
    ):
        s.add_half_space("elbow")
    assert s.world.controller is controller


# -- adding terms -------------------------------------------------------------------------------------
@needs_talos
def test_add_a_posture_and_a_half_space() -> None:
    """A posture: soft, weight 1e-3, its target the joints' values when added (its error 0 at
    the next step's start), named posture_2 then posture_3 (the file has a posture); a half-space
    on a link: hard, z above the link's height then minus 1 cm (recomputed here)."""
    s = Session(STACK)
    for _ in range(10):
        s.step()
    q = s.q.copy()
    spec = s.add_posture()
    assert (spec.name, spec.priority, spec.weight) == ("posture_2", "soft", 1e-3)
    assert spec.values["target"] == dict(zip(s.world.robot.joint_names, q.tolist(), strict=True))
    assert "posture_2" in names(s)[0] and np.array_equal(s.q, q)
    s.step()
    assert row(s, "posture_2").error == pytest.approx(0.0, abs=1e-15)
    assert s.add_posture().name == "posture_3"
    link = "arm_right_2_joint"
    z = height(s, link, s.q)
    hs = s.add_half_space(link)
    assert hs.name == "link_half_space" and hs.priority == "hard"
    assert hs.values["normal"] == (0.0, 0.0, 1.0) and hs.values["link"] == link
    assert hs.values["offset"] == pytest.approx(z - 0.01, abs=1e-12)
    assert names(s)[1][-1] == "link_half_space"
    assert row(s, "link_half_space").error == pytest.approx(10.0, abs=1e-9)  # mm
    assert s.add_half_space(link).name == "link_half_space_2"
    assert any("link_half_space_2 added" in m for m in s.messages.texts())
    for _ in range(20):
        assert s.step() is not None
    assert height(s, link, s.q) >= hs.values["offset"] - 1e-6


def test_add_on_the_nao_default() -> None:
    """The default scenario: a first posture is named posture, a first half-space
    link_half_space; the controller holds them (the half-space after the loop closure and the
    limits)."""
    s = Session("point_to_point")
    s.step()
    assert s.add_posture().name == "posture"
    assert s.add_half_space("RElbowRoll").name == "link_half_space"
    tasks, constraints = names(s)
    assert "posture" in tasks and constraints[-1] == "link_half_space"
    assert s.step() is not None


# -- the App: the panel's Stack folder, the scene's handles, a few hundred steps -------------------------
@pytest.fixture(scope="module")
def talos_app() -> Iterator[App]:
    if not _talos_available():
        pytest.skip("example-robot-data is not installed")
    application = App(port=0, scenario=STACK)
    try:
        wait_until(lambda: application.session.result is not None, what="a first step")
        yield application
    finally:
        application.close()


def _messages(app: App, start: str) -> list[str]:
    return [m for m in app.session.messages.texts() if m.startswith(start)]


@needs_talos
def test_the_half_spaces_hold_while_the_app_steps(talos_app: App) -> None:
    """The app's loop plays the example (the posture pulls both elbows onto their planes) with a
    half-space added on the left wrist; over 300 recorded steps no half-space's point is past its
    plane by more than 1 µm (n·p ≥ d − 1e-6, recomputed with pinocchio at every recorded q)."""
    app = talos_app
    s = app.session
    app.load(STACK)
    name = app.add_half_space("arm_left_6_joint")
    spec = next(sp for _, sp in s.stack.terms if sp.name == name)
    s.set_recording(True)
    wait_until(lambda: len(s.record) >= 300, what="300 recorded steps")
    s.set_recording(False)
    qs = s.record.column("q")
    assert len(qs) >= 300
    planes = {**{n: (link, PLANE_Z) for n, link in ELBOWS.items()},
              name: ("arm_left_6_joint", float(spec.values["offset"]))}  # fmt: skip
    least = {n: min(height(s, link, q) - d for q in qs) for n, (link, d) in planes.items()}
    assert all(v >= -1e-6 for v in least.values()), least
    assert least["left_elbow_above"] < 1e-3  # (the posture did bring the elbow to its plane)


@needs_talos
def test_the_panel_edits_the_stack_and_the_scene_draws_it(talos_app: App) -> None:
    """The Stack folder: its table lists every term; Add gives a half-space (selected, drawn),
    Term on unticked drops it from the controller and hides its handle, a weight typed out of range
    is refused naming the term's field (nothing changed), one in range applies."""
    app = talos_app
    s = app.session
    panel: Any = app.panel  # (its handles' values set as a client's input sets them)
    app.load(STACK)
    panel.sync()
    assert panel.stack_term.options == (
        "posture",
        "KeepLevel",
        "left_elbow_above",
        "right_elbow_above",
    )
    wait_until(lambda: "right_elbow_above" in panel.stack_table.content, what="the table")
    assert panel.stack_table.content.count("\n") == 2 + 5 - 1
    panel._stack_add(ADD_HALF_SPACE)
    assert panel.stack_term.value == "link_half_space" and panel.stack_on.value
    wait_until(
        lambda: app.scene.half_space_shown("link_half_space") is True, what="its handle drawn"
    )
    panel.stack_on.value = False  # (as a click: the callback applies it)
    assert "link_half_space" not in names(s)[1]
    wait_until(
        lambda: app.scene.half_space_shown("link_half_space") is False, what="its handle hidden"
    )
    panel.stack_term.value = "posture"
    panel._guard("Term weight", lambda: panel._typed_weight("2e6"))
    assert _messages(app, "refused (Term weight): posture.weight “2e6” is outside the range")
    assert row(s, "posture").weight == 1e-2
    panel._guard("Term weight", lambda: panel._typed_weight("0.05"))
    assert row(s, "posture").weight == 0.05 and panel.stack_weight.value == 0.05
    panel._stack_add(ADD_POSTURE)
    assert panel.stack_term.value == "posture_2"
    app.load("point_to_point")
    panel.sync()
    assert panel.stack_term.options == (NO_TERM,) and not panel.stack_term.visible
    wait_until(
        lambda: app.scene.half_space_shown("left_elbow_above") is None, what="handles removed"
    )


# -- the page ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def kit(ui_kit: ModuleType) -> ModuleType:
    return ui_kit


@needs_talos
def test_the_stack_folder_in_the_browser(
    kit: ModuleType, talos_app: App, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """From the page: open the Stack folder, choose left_elbow_above and untick Term on, choose
    posture and type 0.05 into Term weight then Enter; the server has the half-space off (out
    of its controller) and the posture's weight 0.05, and the page's table says so."""
    app = talos_app
    s = app.session
    app.load(STACK)
    kit.pause(app)  # (the page is quicker with the robot still)
    with kit.browser_context(tmp_path_factory.mktemp("chromium-stack")) as ctx:
        page, _ = kit.open_tab(ctx, app, dpr=kit.RENDER_DPR)
        kit.close_toast(page)
        kit.expand_folder(page, "Stack")
        kit.choose(page, "Stack term", "left_elbow_above")
        wait_until(lambda: app.panel.stack_term.value == "left_elbow_above", what="the choice")
        page.get_by_role("checkbox", name="Term on").click()
        wait_until(lambda: "left_elbow_above" in s.stack.off, what="the half-space off")
        assert "left_elbow_above" not in names(s)[1]
        kit.choose(page, "Stack term", "posture")
        wait_until(lambda: app.panel.stack_term.value == "posture", what="the posture chosen")
        box = page.get_by_label("Term weight")
        kit.type_into(box, "0.05")
        assert row(s, "posture").weight == 1e-2  # (typed, not applied)
        box.press("Enter")
        wait_until(lambda: row(s, "posture").weight == 0.05, what="the weight applied")
        posture = next(t for t in s.world.controller.tasks if t.name == "posture")
        assert float(np.max(posture.weight)) == 0.05

        def shown() -> bool:
            for table in kit.tables(page):
                cells = {r[0][0]: [c[0] for c in r] for r in table if len(r) == 7}
                if "posture" in cells and "left_elbow_above" in cells:
                    return cells["posture"][4] == "0.05" and cells["left_elbow_above"][5] == "off"
            return False

        wait_until(shown, what="the page's table showing the edits")
