"""The panel's sync never overwrites a user's input that viser has not yet handed to its callback
(issue 28: under load a Record box unticked in the page was ticked again by the loop's sync, and the
recording went on), and still shows every value in force after an action, a refused one included.
Without a browser: the App's panel, its controls set as viser sets them on a client's message."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from types import ModuleType
from typing import Any

import pytest


@pytest.fixture(scope="module")
def app(app_module: ModuleType) -> Iterator[Any]:
    application = app_module.App(port=0)
    try:
        deadline = time.monotonic() + 120
        while application.session.result is None:  # its first step: the loop's start is over
            assert time.monotonic() < deadline, "the app made no first step in 120 s"
            time.sleep(0.02)
        if application.session.playing:
            application.toggle_play()  # (no step, no scenario end, while the tests set values)
        yield application
    finally:
        application.close()


def _elsewhere(fn: Any) -> None:
    """``fn`` in another thread (as the loop's sync runs), waited for."""
    thread = threading.Thread(target=fn)
    thread.start()
    thread.join(timeout=60)
    assert not thread.is_alive()


def _from_the_page(handle: Any, value: Any) -> None:
    """What viser does with a client's update before it calls the control's callback."""
    handle._impl.value = value


def test_a_sync_elsewhere_leaves_an_input_its_callback_has_not_read(app: Any) -> None:
    panel, session = app.panel, app.session
    session.set_recording(True)
    panel._guard("Record", lambda: None)
    record = panel.record
    assert record.value is True
    _from_the_page(record, False)  # unticked in the page; the callback not yet called
    _elsewhere(panel.sync)
    assert record.value is False, "the loop's sync ticked the box again"
    assert session.recording  # (nothing applied yet)
    panel._guard("Record", lambda: session.set_recording(panel._value(record)))  # the callback
    assert not session.recording and record.value is False
    # a value in force that changed elsewhere is shown by any sync
    session.set_recording(True)
    _elsewhere(panel.sync)
    assert record.value is True
    session.set_recording(False)
    _elsewhere(panel.sync)
    assert record.value is False


def test_a_refused_input_is_shown_as_in_force_again(app: Any) -> None:
    panel, session = app.panel, app.session
    panel._guard("Joint limits", lambda: None)
    limits = panel.limits
    before = session.world.settings.joint_limits
    _from_the_page(limits, not before)

    def refuse() -> None:
        raise ValueError("refused for the test")

    panel._guard("Joint limits", refuse)  # its sync shows the value in force again
    assert limits.value is before
    assert any(
        "refused (Joint limits): refused for the test" in m for m in session.messages.texts()
    )


def test_an_accepted_action_elsewhere_leaves_another_controls_pending_input(app: Any) -> None:
    """A typed limit's Enter (its sync, in the fields' thread) while a Record tick from the page
    waits for its callback: the tick stays, and its callback then starts the recording."""
    panel, session = app.panel, app.session
    session.set_recording(False)
    panel._guard("Record", lambda: None)
    record = panel.record
    _from_the_page(record, True)
    _elsewhere(lambda: panel._guard("Record limit (s)", lambda: session.set_recording_limit(2.0)))
    assert record.value is True and session.record_limit == 2.0
    panel._guard("Record", lambda: session.set_recording(panel._value(record)))
    assert session.recording
    session.set_recording(False)
    session.set_recording_limit(600)


def test_the_readouts_sync_leaves_a_typed_replay_time_its_callback_has_not_read(app: Any) -> None:
    """Seen under load in the browser: the replay's time typed into the scrubber's box (1.5 s),
    the replay's readouts' sync (the loop's thread) put the player's time back before the
    callback read the box, and the replay stayed at its start."""
    panel, session = app.panel, app.session
    session.set_recording(True)
    for _ in range(40):
        session.step()
    session.set_recording(False)
    rec = session.last_recording()
    assert rec is not None and rec.duration > 0.2
    app.start_replay(app.replay_sources()[0])
    try:
        player = app.player
        assert player is not None and not player.playing
        scrubber = panel.replay_time
        start = float(scrubber.value)
        assert start == pytest.approx(player.time)
        later = round(start + 0.2, 6)
        _from_the_page(scrubber, later)
        _elsewhere(panel._refresh_replay)  # the readouts' sync
        assert scrubber.value == later, "the readouts' sync put the player's time back"
        panel._guard("Replay time (s)", lambda: app.seek_replay(panel._value(scrubber)))
        assert player.time == pytest.approx(later)
        # a time in force that changed elsewhere is shown by any sync
        app.seek_replay(start)
        _elsewhere(panel._refresh_replay)
        assert scrubber.value == pytest.approx(start)
    finally:
        app.leave_replay()


class _Camera:
    def __init__(self, position: Any) -> None:
        self.position = tuple(position)


class _Client:
    def __init__(self, position: Any) -> None:
        self.camera = _Camera(position)


def test_a_following_camera_ignores_a_late_report_of_where_it_was(
    app: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Seen in a clean clone's run: the camera followed 22 mm of the object's 30 mm. A tab
    reports its camera as it was, so a report of a position the follow set before its last one, of
    one on its way there, or of the one before the follow's first move, arriving after the last
    set, is stale: the next move starts from the last position set, and none is lost. A camera
    the user moved elsewhere is moved from there."""
    import numpy as np

    scene = app.scene
    client = _Client((1.0, -1.0, 0.5))
    monkeypatch.setattr(scene.server, "get_clients", lambda: {7: client})
    monkeypatch.setattr(scene, "_camera_set", {})
    step = 0.01
    up = np.array([0.0, step, 0.0])
    p = np.array([0.1, 0.0, 0.2])
    scene._followed = p.copy()
    start = np.array(client.camera.position)
    moves = 0
    for late in ("before the first", "an older one", "on its way", None):
        p = p + up
        scene._follow(p)
        moves += 1
        if late == "before the first":
            client.camera.position = tuple(start)
        elif late == "an older one":
            client.camera.position = tuple(start + up)
        elif late == "on its way":
            client.camera.position = tuple(start + (moves - 0.5) * up)
    p = p + up
    scene._follow(p)
    moves += 1
    np.testing.assert_allclose(client.camera.position, start + moves * up, atol=1e-12)
    # the user moves the camera elsewhere: the next move starts there
    user = np.array(client.camera.position) + np.array([0.3, 0.0, -0.2])
    client.camera.position = tuple(user)
    p = p + up
    scene._follow(p)
    np.testing.assert_allclose(client.camera.position, user + up, atol=1e-12)
