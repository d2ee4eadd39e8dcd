"""Typed number fields (qpctrl/ui/fields.py, issue 27 item 1): applied on Enter or on leaving the
field, never while typed; never rewritten while a tab has them focused; what was typed is what is
checked, a refusal names it and the range in words, the field restored.

The first tests are the server's side (the channel's records, the input filter's checks on them,
the numbers' parsing, a commit's components); the others drive the UI in headless Chromium,
typing character by character (``press_sequentially``), with the helpers of
tests/test_app_browser.py (the ``ui_kit`` fixture).
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Iterator
from types import ModuleType
from typing import Any

import msgspec
import numpy as np
import pinocchio as pin
import pytest

from qpctrl.ui.fields import (
    MAX_RECORD,
    MAX_TEXT,
    Record,
    number_text,
    parse_number,
    parse_record,
)
from qpctrl.ui.guard import DraftInput, RefusedInputError
from qpctrl.ui.panel import Typed

UUID = "0f1e2d3c-uuid-of-a-field"
SIZES = {UUID: 3, "slider-uuid": 1}
#: a Python repr in a message (what the UI must never show)
REPR = re.compile(r"array\(|np\.|dtype|\[\s*-?\d+\.\s|nan\b")


def record(**changes: Any) -> dict[str, Any]:
    m: dict[str, Any] = {
        "u": UUID,
        "e": "enter",
        "t": ["-0.04", "0.02", "0.1035"],
        "d": [True, False, False],
        "s": 7,
        "k": "abc123def456",
    }
    m.update(changes)
    return m


# -- the server's side --------------------------------------------------------------------------------
def test_a_record_is_parsed() -> None:
    r = parse_record(json.dumps(record()), SIZES)
    assert r == Record(UUID, "enter", ("-0.04", "0.02", "0.1035"), (True, False, False), 7,
                       "abc123def456")  # fmt: skip
    one = parse_record(json.dumps(record(u="slider-uuid", t=["0.5"], d=[True])), SIZES)
    assert one.texts == ("0.5",)


@pytest.mark.parametrize(
    ("value", "says"),
    [
        ("{not json", "not JSON"),
        (json.dumps(record(u="another-uuid")), "no such field"),
        ("x" * (MAX_RECORD + 1), "expected at most"),
        (json.dumps(record(t=["a" * (MAX_TEXT + 1), "0", "0"])), "texts of at most"),
        (json.dumps(record(t=["1", "2"])), "expected 3 texts"),
        (json.dumps(record(t=[1.0, 2.0, 3.0])), "expected 3 texts"),
        (json.dumps(record(t="1, 2, 3")), "expected 3 texts"),
        (json.dumps(record(d=[1, 0, 0])), "true or false"),
        (json.dumps(record(d=[True])), "true or false"),
        (json.dumps(record(s=-1)), "sequence"),
        (json.dumps(record(s=1.5)), "sequence"),
        (json.dumps(record(s=True)), "sequence"),
        (json.dumps(record(s=2**60)), "sequence"),
        (json.dumps(record(k="no")), "token"),
        (json.dumps(record(k="UPPER-case!!")), "token"),
        (json.dumps(record(e="type")), "event"),
        (json.dumps(record(u=5)), "no such field"),
        (json.dumps({**record(), "extra": 1}), "expected the keys"),
        (json.dumps([1, 2, 3]), "expected the keys"),
        (5, "expected text"),
        (None, "expected text"),
    ],
)
def test_a_bad_record_is_refused(value: Any, says: str) -> None:
    with pytest.raises(RefusedInputError, match=re.escape(says)):
        parse_record(value, SIZES)


def _gui(uuid: str, value: Any) -> bytes:
    return msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid,
                                   "updates": {"value": value}})  # fmt: skip


def test_the_input_filter_checks_the_channel_and_drops_drafts(server_app: Any) -> None:
    """Through the App's own filter: a good record passes (as sent), a bad one is refused, a
    vector field's own update is a draft (dropped, not refused) unless malformed, a slider's track
    update passes."""
    inputs = server_app.guard.inputs
    fields = server_app.panel.fields
    channel = fields.channel._impl.uuid
    target = server_app.panel.target._impl.uuid
    good = json.dumps(record(u=target))
    assert msgspec.msgpack.decode(inputs.check(_gui(channel, good)))["updates"]["value"] == good
    for bad in ("{", json.dumps(record()), json.dumps(record(u=target, t=["1"])), 3.0, "x" * 5000):
        with pytest.raises(RefusedInputError, match="typed-field record"):
            inputs.check(_gui(channel, bad))
    with pytest.raises(DraftInput):
        inputs.check(_gui(target, [0.1, 0.2, 0.3]))
    with pytest.raises(RefusedInputError, match="expected 3 finite numbers"):
        inputs.check(_gui(target, [math.nan, 0.2, 0.3]))
    weight = server_app.panel.weight._impl.uuid
    assert msgspec.msgpack.decode(inputs.check(_gui(weight, 2.0)))["updates"]["value"] == 2.0


@pytest.mark.parametrize(
    ("text", "value"),
    [("-0.04", -0.04), ("12", 12.0), (" 0.5 ", 0.5), ("−0.04", -0.04), (".5", 0.5), ("1e1", 10.0)],
)
def test_a_typed_number_is_read_as_typed(text: str, value: float) -> None:
    assert parse_number(text, "x", -20.0, 20.0, "m") == value


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("12", "x “12” is outside the range; expected a number from −10 to 10 m"),
        ("1e308", "x “1e308” is outside the range; expected a number from −10 to 10 m"),
        ("1e9", "x “1e9” is outside the range"),
        ("1e309", "x “1e309” is too large a number; expected a number from −10 to 10 m"),
        ("NaN", "x “NaN” is not a number; expected a number from −10 to 10 m"),
        ("inf", "x “inf” is not a number"),
        ("abc", "x “abc” is not a number"),
        ("", "x nothing (an empty field) is not a number"),
        ("1_0", "x “1_0” is not a number"),
        ("0x10", "x “0x10” is not a number"),
        ("1,5", "x “1,5” is not a number"),
    ],
)
def test_a_typed_number_is_refused_naming_the_text_and_the_range(text: str, says: str) -> None:
    with pytest.raises(ValueError) as exc:
        parse_number(text, "x", -10.0, 10.0, "m")
    assert str(exc.value).startswith(says), str(exc.value)
    assert not REPR.search(str(exc.value))


def test_a_number_is_shown_rounded_without_trailing_zeros() -> None:
    assert [number_text(v, 4) for v in (0.17827993, 0.02, -0.04, -0.0, 1e-9, 12.0)] == [
        "0.1783", "0.02", "-0.04", "0", "0", "12"]  # fmt: skip


def test_a_commit_applies_the_boxes_typed_into_and_keeps_the_others(server_app: Any) -> None:
    """x typed into, y and z not: x as typed, y and z the value in force itself (not rounded as
    shown, nor what a field not rewritten while focused showed); z typed into as it read: as
    typed; every box typed into checked, the others never."""
    panel = server_app.panel
    in_force = np.array([0.17827993, 0.02000004, 0.1035447])
    ranges = [(-10.0, 10.0)] * 3
    typed = Typed(("-0.04", "0.0200", "0.119"), (True, False, False), (0.1783, 0.02, 0.1035))
    assert panel._numbers(typed, in_force, ranges, "m").tolist() == [-0.04, 0.02000004, 0.1035447]
    again = Typed(("-0.04", "0.0200", "0.1035"), (True, False, True), (0.1783, 0.02, 0.1035))
    assert panel._numbers(again, in_force, ranges, "m").tolist() == [-0.04, 0.02000004, 0.1035]
    with pytest.raises(ValueError, match="y “abc” is not a number"):
        panel._numbers(Typed(("0", "abc", "0"), (False, True, False), (0, 0, 0)), in_force,
                       ranges, "m")  # fmt: skip
    untouched = Typed(("", "abc", "1e999"), (False,) * 3, (0, 0, 0))
    assert panel._numbers(untouched, in_force, ranges, "m").tolist() == in_force.tolist()


def test_the_sessions_refusals_are_in_words(server_app: Any) -> None:
    session = server_app.session
    for call, says in (
        (lambda: session.set_goal([0.1, math.nan, 0.2]), "got (0.1, nan, 0.2)"),
        (lambda: session.set_goal(np.zeros(2)), "got (0, 0)"),
        (lambda: session.set_goal("abc"), "got “abc”"),
        (lambda: session.set_goal([20.0, 0.0, 0.0]), "within ±10 m, got (20, 0, 0)"),
        (lambda: session.set_goal([0.1, 0.0, 0.1], np.zeros((3, 3))), "got [0, 0, 0; 0, 0, 0;"),
    ):
        with pytest.raises(ValueError) as exc:
            call()
        assert says in str(exc.value) and "array(" not in str(exc.value), str(exc.value)


# -- the browser ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def server_app(app_module: ModuleType) -> Iterator[Any]:
    """The app (any free port), after its first step; the browser tests' too."""
    application = app_module.App(port=0)
    try:
        deadline = time.monotonic() + 30.0
        while application.session.result is None:
            assert time.monotonic() < deadline, "no first step within 30 s"
            time.sleep(0.02)
        yield application
    finally:
        application.close()


@pytest.fixture(scope="module")
def kit(ui_kit: ModuleType) -> ModuleType:
    return ui_kit


@pytest.fixture(scope="module")
def context(kit: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    with kit.browser_context(tmp_path_factory.mktemp("chromium-fields")) as ctx:
        yield ctx


@pytest.fixture(scope="module")
def tab(kit: ModuleType, context: Any, server_app: Any) -> Any:
    page, _ = kit.open_tab(context, server_app, dpr=kit.RENDER_DPR)
    kit.close_toast(page)
    return page


def _target(app: Any) -> np.ndarray:
    return np.array(app.session.target().translation, dtype=float)


def _refusal(app: Any, label: str) -> str | None:
    for m in app.session.messages.texts():
        if m.startswith(f"refused ({label})"):
            return str(m)
    return None


def _in_force_texts(app: Any) -> list[str]:
    return [number_text(v, 4) for v in _target(app)]


def _shown_in_force(kit: ModuleType, tab: Any, app: Any) -> list[str]:
    """The target's field once it shows the value in force (after a load the page can still show
    the previous scenario's target for a few frames)."""
    expected = _in_force_texts(app)
    kit.wait_until(lambda: kit.shown_vector(tab, "Target (m)") == expected,
                   what=f"the field to show the target in force {expected}")  # fmt: skip
    return expected


def _click_elsewhere(page: Any) -> None:
    """A click on the readouts (nothing there takes the focus)."""
    page.get_by_text("object to target").first.click()


def test_a_typed_target_applies_on_enter_only(kit: ModuleType, server_app: Any, tab: Any) -> None:
    """ "-0.04" typed character by character into x: the session's target unchanged after each
    character (no draft reaches it), the field shows what was typed; Enter applies exactly −0.04,
    y and z kept as they were in force (not rounded as shown)."""
    app = server_app
    kit.fresh(app, playing=False)
    before = _target(app)
    x = kit.vector_inputs(tab, "Target (m)").nth(0)
    kit.type_into(x, "")
    for i, ch in enumerate("-0.04"):
        x.press_sequentially(ch)
        kit.wait_until(lambda n=i: x.input_value() == "-0.04"[: n + 1], what="the character")
        assert np.array_equal(_target(app), before) and app.session.goal is None
    drafts = app.guard.accepted["draft"]
    x.press("Enter")
    kit.wait_until(lambda: _target(app)[0] == -0.04, what="the target's x at −0.04")
    assert _target(app)[1:].tolist() == before[1:].tolist()
    assert x.input_value() == "-0.04" and app.guard.accepted["draft"] == drafts
    assert _refusal(app, "Target (m)") is None


def test_a_typed_target_applies_on_leaving_the_field(
    kit: ModuleType, server_app: Any, tab: Any
) -> None:
    app = server_app
    kit.fresh(app, playing=False)
    before = _target(app)
    y = kit.vector_inputs(tab, "Target (m)").nth(1)
    kit.type_into(y, "0.035")
    assert np.array_equal(_target(app), before)
    _click_elsewhere(tab)
    kit.wait_until(lambda: _target(app)[1] == 0.035, what="the target's y at 0.035 on blur")
    assert _target(app)[[0, 2]].tolist() == before[[0, 2]].tolist()


def test_a_stepper_click_applies_and_the_channel_is_hidden(
    kit: ModuleType, server_app: Any, tab: Any
) -> None:
    """A click of z's up arrow applies z + 0.001 m (x and y kept in force); the channel's text
    field is neither shown nor reachable by Tab."""
    app = server_app
    kit.fresh(app, playing=False)
    before = _target(app)
    shown = _shown_in_force(kit, tab, app)
    z = kit.vector_inputs(tab, "Target (m)").nth(2)
    z.hover()
    z.locator("xpath=..//button[@data-direction='up']").click()
    kit.wait_until(lambda: _target(app)[2] != before[2], what="the step applied")
    assert _target(app)[2] == pytest.approx(float(shown[2]) + 0.001, abs=1e-12)
    assert _target(app)[:2].tolist() == before[:2].tolist()
    _click_elsewhere(tab)
    hidden = tab.evaluate(
        """(uuid) => {
            const label = document.querySelector(`label[for="${CSS.escape(uuid)}"]`);
            let box = label;
            while (box && !box.querySelector("input")) box = box.parentElement;
            const input = box.querySelector("input");
            return [input.offsetParent === null, input.tabIndex, label.offsetParent === null];
        }""",
        app.panel.fields.channel._impl.uuid,
    )
    assert hidden == [True, -1, True], hidden


# (typed in the browser: "12", "abc" and "" in make test, the other texts in the slow tier; the
# parsing of every text is checked without a browser above)
@pytest.mark.parametrize(
    "text",
    ["12", "abc", ""] + [pytest.param(t, marks=pytest.mark.slow) for t in ("1e308", "1e9", "NaN")],
)
def test_a_bad_typed_target_is_refused_and_the_field_restored(
    kit: ModuleType, server_app: Any, tab: Any, text: str
) -> None:
    app = server_app
    kit.fresh(app, playing=False)
    app.session.messages.clear("event.refused")
    before = _target(app)
    shown = _shown_in_force(kit, tab, app)
    kit.type_vector(tab, "Target (m)", ["", "", text], only=2)
    kit.wait_until(lambda: _refusal(app, "Target (m)") is not None, what="the refusal")
    message = _refusal(app, "Target (m)")
    assert message is not None
    quoted = f"z “{text}”" if text else "z nothing (an empty field)"
    assert quoted in message and "from −10 to 10 m" in message, message
    assert not REPR.search(message), message
    tab.get_by_text(f"refused (Target (m)): {quoted}").first.wait_for()
    kit.wait_until(lambda: kit.shown_vector(tab, "Target (m)") == shown,
                   what=f"the field restored to {shown}")  # fmt: skip
    assert np.array_equal(_target(app), before) and app.session.goal is None
    kit.vector_inputs(tab, "Target (m)").nth(2).press("Escape")


def test_a_zero_plane_normal_is_refused(kit: ModuleType, server_app: Any, tab: Any) -> None:
    app = server_app
    kit.fresh(app, "point_on_plane", playing=False)
    app.session.messages.clear("event.refused")
    task = app.session.world.task
    normal, offset = np.array(task.normal), float(task.offset)
    kit.wait_until(lambda: kit.vector_inputs(tab, "Plane normal").count() == 3, what="the normal")
    shown = kit.shown_vector(tab, "Plane normal")
    kit.type_vector(tab, "Plane normal", ["0", "0", "0"])
    kit.wait_until(lambda: _refusal(app, "Plane normal") is not None, what="the refusal")
    message = _refusal(app, "Plane normal")
    assert message is not None and "(0, 0, 0) has no direction" in message, message
    assert "the plane is unchanged" in message and not REPR.search(message), message
    assert np.array_equal(task.normal, normal) and task.offset == offset
    kit.wait_until(lambda: kit.shown_vector(tab, "Plane normal") == shown, what="restored")
    # a normal of any length is the plane's direction
    kit.type_vector(tab, "Plane normal", ["0", "0", "2"])
    kit.wait_until(lambda: np.allclose(app.session.world.task.normal, [0, 0, 1], atol=0),
                   what="the normal (0, 0, 1)")  # fmt: skip
    kit.fresh(app)


def test_a_typed_orientation_applies_on_enter(kit: ModuleType, server_app: Any, tab: Any) -> None:
    app = server_app
    kit.fresh(app, playing=False)
    app.set_mode("6-D pose (passive grasp joints)")
    kit.wait_until(lambda: app.session.world.pose, what="6-D mode")
    label = "Target roll, pitch, yaw (°)"
    kit.wait_until(lambda: kit.vector_inputs(tab, label).count() == 3, what="the orientation")
    rpy0 = np.degrees(pin.rpy.matrixToRpy(app.session.target().rotation))
    roll = round(float(rpy0[0]) + 5.0, 1)
    kit.type_vector(tab, label, [f"{roll:g}", "", ""], only=0, enter=False)
    assert np.allclose(np.degrees(pin.rpy.matrixToRpy(app.session.target().rotation)), rpy0)
    kit.vector_inputs(tab, label).nth(0).press("Enter")
    kit.wait_until(lambda: app.session.goal is not None, what="the goal")
    got = np.degrees(pin.rpy.matrixToRpy(app.session.goal.rotation))
    assert got[0] == pytest.approx(roll, abs=1e-9) and got[1:] == pytest.approx(rpy0[1:], abs=1e-9)
    kit.type_vector(tab, label, ["", "95", ""], only=1)
    kit.wait_until(lambda: _refusal(app, label) is not None, what="pitch 95 refused")
    assert "pitch “95” is outside the range; expected a number from −90 to 90 °" in str(
        _refusal(app, label)
    )
    kit.fresh(app)


def test_a_focused_field_is_not_rewritten_by_another_tab(
    kit: ModuleType, context: Any, server_app: Any, tab: Any
) -> None:
    """Tab A types into x (not applied yet) while tab B types a target and Python moves it: A's
    field keeps its text (B's shows the new target); A's Escape shows the target in force; then
    A's typed x applied on leaving the field keeps y and z in force."""
    app = server_app
    kit.fresh(app, playing=False)
    other, _ = kit.open_tab(context, app, dpr=kit.RENDER_DPR)  # (settled: a click lands at once)
    try:
        a = kit.vector_inputs(tab, "Target (m)")
        kit.type_into(a.nth(0), "0.1")
        kit.wait_until(lambda: app.panel.fields.focused(app.panel.target), what="A's focus")
        shown_a = kit.shown_vector(tab, "Target (m)")
        moved = np.round(_target(app) + np.array([0.0, 0.01, 0.0]), 4)
        kit.type_vector(other, "Target (m)", [f"{moved[1]:.4f}"] * 3, only=1)
        kit.wait_until(lambda: _target(app)[1] == moved[1], what="B's target")
        _click_elsewhere(other)  # (B leaves its field: B's own focused field is not rewritten)
        app.set_target(_target(app) + np.array([0.0, 0.0, 0.005]))  # and from Python
        expected = _in_force_texts(app)
        kit.wait_until(lambda: kit.shown_vector(other, "Target (m)") == expected,
                       what=f"B showing {expected}")  # fmt: skip
        assert kit.shown_vector(tab, "Target (m)") == shown_a  # A's focused field untouched
        assert a.nth(0).input_value() == "0.1"
        a.nth(0).press("Escape")  # A gives up: the target in force
        kit.wait_until(lambda: kit.shown_vector(tab, "Target (m)") == expected,
                       what=f"A showing {expected}")  # fmt: skip
        kit.type_into(a.nth(0), "0.1")
        in_force = _target(app)
        _click_elsewhere(tab)
        kit.wait_until(lambda: _target(app)[0] == 0.1, what="A's x applied on leaving")
        assert _target(app)[1:].tolist() == in_force[1:].tolist()
        kit.wait_until(lambda: kit.shown_vector(other, "Target (m)") == _in_force_texts(app),
                       what="B showing A's target")  # fmt: skip
        kit.wait_until(lambda: not app.panel.fields.focused(app.panel.target), what="no focus")
    finally:
        other.close()


def test_a_sliders_box_applies_on_enter_only(kit: ModuleType, server_app: Any, tab: Any) -> None:
    app = server_app
    kit.fresh(app, playing=False)
    app.configure(weight=1.0)
    app.panel.sync()
    box = kit.slider_input(tab, "Task weight")
    box.scroll_into_view_if_needed()
    kit.type_into(box, "")
    for ch in "0.5":
        box.press_sequentially(ch)
        assert app.session.world.settings.weight == 1.0
    box.press("Enter")
    kit.wait_until(lambda: app.session.world.settings.weight == 0.5, what="the weight 0.5")
    app.session.messages.clear("event.refused")
    kit.type_into(box, "12")
    box.press("Enter")
    _weight_refused(kit, app, box, "12", 0.5)
    box.press("Escape")
    app.configure(weight=1.0)
    app.panel.sync()


def _weight_refused(kit: ModuleType, app: Any, box: Any, text: str, kept: float) -> None:
    """The Task weight box's ``text`` was refused naming it and the range in words, the box
    restored to the weight in force, ``kept``, which did not change."""
    kit.wait_until(lambda: _refusal(app, "Task weight") is not None, what=f"{text} refused")
    assert f"“{text}” is outside the range; expected a number from 0.01 to 10" in str(
        _refusal(app, "Task weight")
    )
    kit.wait_until(lambda: box.input_value() == f"{kept:g}", what="the box restored")
    assert app.session.world.settings.weight == kept


def test_the_arrow_keys_step_a_target_and_a_sliders_box(
    kit: ModuleType, server_app: Any, tab: Any
) -> None:
    """The keyboard's Up then Down arrow in the target's z box: z + 0.001 m then z again, applied
    at each key as a stepper's click (x and y kept in force); in the Task weight slider's box:
    1 + 0.01 then 1 again; Up at the slider's top (10) is refused naming 10.01 and the range."""
    app = server_app
    kit.fresh(app, playing=False)
    before = _target(app)
    z = kit.vector_inputs(tab, "Target (m)").nth(2)
    shown = float(z.input_value())
    z.click()
    z.press("ArrowUp")
    up = float(number_text(shown + 0.001, 6))  # (the text stepped: to the step's decimals)
    kit.wait_until(lambda: _target(app)[2] == up, what=f"z at {up} (Up)")
    assert _target(app)[:2].tolist() == before[:2].tolist() and z.input_value() == f"{up:g}"
    z.press("ArrowDown")
    kit.wait_until(lambda: _target(app)[2] == shown, what=f"z back at {shown} (Down)")
    assert _target(app)[:2].tolist() == before[:2].tolist()
    _click_elsewhere(tab)
    app.configure(weight=1.0)
    app.panel.sync()
    box = kit.slider_input(tab, "Task weight")
    box.scroll_into_view_if_needed()
    box.click()
    box.press("ArrowUp")
    kit.wait_until(lambda: app.session.world.settings.weight == 1.01, what="the weight 1.01")
    kit.wait_until(lambda: box.input_value() == "1.01", what="the box at 1.01")
    box.press("ArrowDown")
    kit.wait_until(lambda: app.session.world.settings.weight == 1.0, what="the weight 1 again")
    app.session.messages.clear("event.refused")
    _click_elsewhere(tab)  # (a focused box is not rewritten by the server)
    app.configure(weight=10.0)
    app.panel.sync()
    kit.wait_until(lambda: box.input_value() == "10", what="the box at 10")
    box.click()
    box.press("ArrowUp")
    _weight_refused(kit, app, box, "10.01", 10.0)
    _click_elsewhere(tab)
    app.configure(weight=1.0)
    app.panel.sync()


def test_the_fields_show_the_target_in_force(
    kit: ModuleType, context: Any, server_app: Any
) -> None:
    """While the scenario plays and after it: the fields follow the target in force (issue 27:
    the fields showed the start while the readouts showed the last waypoint), and a tab opened
    then shows it at load."""
    app = server_app
    kit.fresh(app)
    app.set_speed(2.0)  # (the scenario's end sooner: the same waypoints, twice the steps a tick)
    try:
        kit.wait_until(lambda: app.session.t >= app.session.world.duration, timeout=60.0,
                       what="the scenario's end")  # fmt: skip
    finally:
        app.set_speed(1.0)
    page, _ = kit.open_tab(context, app, settled=False, dpr=kit.RENDER_DPR)
    try:
        kit.wait_until(lambda: kit.shown_vector(page, "Target (m)") == _in_force_texts(app),
                       what=f"the fields at the target in force {_target(app)}")  # fmt: skip
        assert (
            kit.readouts(page)["target"]
            .replace("+", "")
            .startswith("(" + ", ".join(f"{v:.4f}" for v in _target(app)))
        )
    finally:
        page.close()
