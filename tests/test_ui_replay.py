"""Replay in the UI (qpctrl.ui.replay): the loader refuses a bad trajectory.npz naming the key,
a ``qpctrl run`` output folder and a recording replay (the scene draws the recorded row nearest
the replay's time), the upload is size-capped at the input filter; and in a browser (Playwright):
record, replay, scrub, play at 2×, leave and control live again."""

from __future__ import annotations

import io
import math
import re
import time
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import msgspec
import numpy as np
import pytest

from qpctrl.kinematics import ClosedChain, ObjectFrame
from qpctrl.scenarios import runner
from qpctrl.ui import App
from qpctrl.ui import guard as ui_guard
from qpctrl.ui import replay as rp
from qpctrl.ui.session import MAX_RECORD_SECONDS

DURATION = 0.3  #: s of the run replayed (30 steps of 10 ms)


def wait_for(condition: Callable[[], object], what: str, timeout: float = 60.0) -> None:
    """Poll ``condition`` every 20 ms until it holds; fail after ``timeout`` s (a loaded machine
    with several browsers open can take tens of seconds to deliver a click)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ``qpctrl run`` output folder of point_to_point, 0.3 s."""
    out = tmp_path_factory.mktemp("replay") / "p2p_run"
    runner.run_scenario("point_to_point", sets=[f"duration={DURATION}"], out=out)
    return out


@pytest.fixture(scope="module")
def good(run_folder: Path) -> dict[str, np.ndarray]:
    with np.load(run_folder / "trajectory.npz") as data:
        return {k: data[k] for k in data.files}


def _npz(arrays: dict[str, Any]) -> bytes:
    out = io.BytesIO()
    np.savez(out, **arrays)
    return out.getvalue()


# -- the loader ---------------------------------------------------------------------------------------
def test_a_run_folder_reads_with_its_scenario(run_folder: Path, good: dict[str, Any]) -> None:
    traj = rp.read_folder(run_folder)
    assert traj.name == "p2p_run" and traj.scenario == "point_to_point"
    assert traj.steps == round(DURATION / 0.01) and traj.end == pytest.approx(DURATION)
    np.testing.assert_array_equal(traj.q, good["q"])
    assert list(traj.joint_names) == list(good["joint_names"])
    assert traj.target is None  # (a run's trajectory has none)


def _cases(g: dict[str, np.ndarray]) -> list[tuple[str, bytes, str]]:
    """(case, bytes, what the refusal says): each names the key and what was expected."""
    n, nq = g["q"].shape

    def but(**changes: Any) -> bytes:
        arrays = {**g, **changes}
        return _npz({k: v for k, v in arrays.items() if v is not None})

    data = _npz(g)
    backwards = g["t"].copy()
    backwards[5] = backwards[3]
    nan_q = g["q"].copy()
    nan_q[7, 2] = math.nan
    swapped = g["lower"].copy(), g["upper"].copy()
    return [
        ("cut short", data[: len(data) // 2], "not a readable .npz"),
        ("empty", b"", "not a readable .npz"),
        ("not a zip", b"t,q\n0.01,0.2\n", "not a readable .npz"),
        ("no q", but(q=None), "no key 'q' (the joint positions (rad), one row per step)"),
        ("no joint names", but(joint_names=None), "no key 'joint_names'"),
        ("q a row short", but(q=g["q"][:-1]),
         f"key 'q' (the joint positions (rad), one row per step ({n} steps, {nq} joints)): "
         f"expected {n} rows × {nq} columns, got {n - 1} rows × {nq} columns"),
        ("qdot a column short", but(qdot=g["qdot"][:, :-1]),
         f"key 'qdot' (the joint velocities (rad/s), one row per step ({n} steps, {nq} joints)): "
         f"expected {n} rows × {nq} columns, got {n} rows × {nq - 1} columns"),
        ("q flat", but(q=g["q"].ravel()), f"key 'q' (the joint positions (rad), one row per step "
         f"({n} steps, {nq} joints)): expected {n} rows × {nq} columns, got {n * nq} values"),
        ("q as texts", but(q=g["q"].astype(str)), "key 'q' (the joint positions (rad), one row "
         f"per step ({n} steps, {nq} joints)): expected numbers, got texts"),
        ("q with a NaN", but(q=nan_q), "key 'q'"),
        ("t going back", but(t=backwards), "key 't' (the time of each step (s)): expected "
         "increasing times, got 0.05 s then 0.04 s at rows 5 and 6"),
        ("t empty", but(t=np.zeros(0), q=np.zeros((0, nq)), qdot=np.zeros((0, nq))),
         "key 't' (the time of each step (s)): expected at least one step, got none"),
        ("t of booleans", but(t=np.ones(n, dtype=bool)), "key 't' (the time of each step (s)): "
         "expected numbers, got true/false values"),
        ("names as numbers", but(joint_names=np.arange(nq)), "key 'joint_names' (the joints' "
         "names): expected texts, got numbers"),
        ("names repeated", but(joint_names=np.array(["a"] * nq)), "key 'joint_names'"),
        ("lower a joint short", but(lower=g["lower"][:-1]), f"key 'lower' (the joints' lower "
         f"limits (rad)): expected {nq} numbers (one per joint), got {nq - 1} values"),
        ("limits swapped", but(lower=swapped[1], upper=swapped[0]), "keys 'lower', 'upper': "
         "expected lower ≤ upper"),
        ("status a step short", but(status=g["status"][:-1]), "key 'status'"),
        ("a pickled object", but(q0=np.array([{"x": 1}], dtype=object)), "key 'q0': unreadable"),
    ]  # fmt: skip


def test_the_loader_refuses_a_bad_npz_naming_the_key(good: dict[str, Any]) -> None:
    failures = []
    for case, data, what in _cases(good):
        try:
            rp.read_npz(data, "bad.npz")
        except rp.ReplayError as exc:
            text = str(exc)
            if what not in text or not text.startswith("bad.npz: ") or "array(" in text:
                failures.append(f"{case}: {text}")
        else:
            failures.append(f"{case}: accepted")
    assert not failures, "\n".join(failures)


def test_the_loader_caps_the_size(good: dict[str, Any]) -> None:
    data = _npz(good)
    with pytest.raises(rp.ReplayError, match=r"big.npz: 1\d\.\d KiB, more than the 9.77 KiB a "
                       "replay takes"):  # fmt: skip
        rp.read_npz(data, "big.npz", max_bytes=10_000)
    bomb = io.BytesIO()  # 4 kB that unpack to 64 MiB
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("t.npy", b"\0" * (64 * 2**20))
    with pytest.raises(rp.ReplayError, match=r"unpack to 64 MiB, more than the"):
        rp.read_npz(bomb.getvalue(), "bomb.npz", max_bytes=2**20)


def test_another_robot_is_refused_with_its_scenario(good: dict[str, Any]) -> None:
    app_robot = rp.read_npz(_npz(good), "x.npz")
    names = good["joint_names"].copy()
    names[2] = "Elbow"
    other = rp.read_npz(_npz({**good, "joint_names": names}), "other.npz", scenario="talos_lift")
    from qpctrl.ui import Session

    s = Session("point_to_point")
    rp.check_robot(app_robot, s.world.robot, "point_to_point")  # the same: accepted
    with pytest.raises(rp.ReplayError, match=re.escape(
            f"replay other.npz: its robot (scenario talos_lift) is not the one in force "
            f"(point_to_point): joint 3 is Elbow, not {good['joint_names'][2]}; load talos_lift "
            "first (Scenario, Load) and replay again")):  # fmt: skip
        rp.check_robot(other, s.world.robot, "point_to_point")
    lower = good["lower"].copy()
    lower[0] -= 0.1
    wider = rp.read_npz(_npz({**good, "lower": lower}), "wider.npz")
    with pytest.raises(rp.ReplayError, match=r"RShoulderPitch's lower limit is -125\.2° against "
                       r"-119\.5°"):  # fmt: skip
        rp.check_robot(wider, s.world.robot, "point_to_point")


# -- the App, without a browser -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def app(run_folder: Path) -> Iterator[App]:
    application = App(port=0, replays=[run_folder])
    try:
        yield application
    finally:
        application.close()


def _drawn(app: App, q: np.ndarray, atol: float = 0.0) -> Callable[[], bool]:
    """A condition: the scene draws the chain at ``q`` (the joint configuration it sent last)."""

    def check() -> bool:
        drawn = app.scene._drawn_q
        return drawn is not None and bool(np.allclose(drawn, q, rtol=0.0, atol=atol))

    return check


def _object_drawn(app: App, q: np.ndarray) -> Callable[[], bool]:
    """A condition: the scene's object is where the kinematics put it at ``q``, to viser's own
    tolerance (it sends no move within np.allclose's: 1e-5 relative, ~2 µm here)."""
    where = _object_at(app, q)
    return lambda: bool(np.allclose(app.scene.object_box.position, where))


def _object_at(app: App, q: np.ndarray) -> np.ndarray:
    """The object's position at q (the kinematics, not the replay's code)."""
    robot = app.session.world.robot
    chain, obj = ClosedChain(robot), ObjectFrame(robot)
    chain.update(q)
    obj.update(chain)
    return np.array(obj.position)


def test_a_run_folder_replays_the_recorded_row_nearest(app: App, good: dict[str, Any]) -> None:
    """The folder offered by name; scrubbed to a time, the scene draws the recorded q of the
    row nearest it (not an interpolation), the object at its kinematics, the readouts and the
    joint table say so; the controller is not stepped meanwhile."""
    assert app.replay_sources() == [rp.LAST_RECORDING, "folder: p2p_run"]
    app.start_replay("folder: p2p_run")
    assert app.player is not None and not app.session.playing
    steps = app.session.steps
    app.session.playing = True  # (even so: the loop advances the replay, not the controller)
    try:
        t = good["t"]
        for asked in (0.123, 0.01, DURATION, 0.155, 0.2449):
            app.seek_replay(asked)
            k = int(np.argmin(np.abs(t - asked) + 1e-9 * (t > asked)))  # (ties: the earlier)
            wait_for(_drawn(app, good["q"][k]), f"the recorded row {k} drawn")
            wait_for(_object_drawn(app, good["q"][k]), "the object at the row's kinematics")
        wait_for(lambda: "t = 0.24 s of 0.30 s" in app.panel.readouts.content, "the readouts")
        assert "replaying p2p_run, t = 0.24 s of 0.30 s" in app.panel.readouts.content
        assert f"step {k + 1} of {len(t)}" in app.panel.readouts.content
        shown = f"{math.degrees(good['q'][k][0]):.2f}"  # (the table's first joint, q in °)
        wait_for(lambda: app.panel.joints.content.splitlines()[2].split(" | ")[1] == shown,
                 "the recorded row in the joint table")  # fmt: skip
        assert app.session.steps == steps, "the controller was stepped while replaying"
        with pytest.raises(ValueError, match=r"Replay time \(s\): expected a finite number in "
                           r"\[0\.01, 0\.3\] \(s\): the recording's time, got 5"):  # fmt: skip
            app.seek_replay(5)
        with pytest.raises(ValueError, match="replaying p2p_run; Leave replay"):
            app.set_target([0.2, 0.0, 0.1])
    finally:
        app.session.playing = False
        app.leave_replay()
    assert app.player is None and not app.session.playing
    wait_for(lambda: _drawn(app, app.session.q)(), "the live state drawn")


def test_a_recording_replays_with_its_target(app: App) -> None:
    """The last recording replays with the target recorded at each step (the gizmo there)."""
    s = app.session
    s.set_recording(True)
    with s.lock:
        s.playing = True
    wait_for(lambda: len(s.record) >= 40, "40 recorded steps")
    s.set_recording(False)
    with s.lock:
        s.playing = False
    rec = s.last_recording()
    assert rec is not None
    app.start_replay(rp.LAST_RECORDING)
    try:
        t, q, target = rec.column("t"), rec.column("q"), rec.column("target")
        app.seek_replay(float(t[20]))
        wait_for(_drawn(app, q[20]), "row 21 drawn")
        # (the draw loop moves the robot, then the gizmo: a frame may be between the two)
        wait_for(lambda: np.allclose(app.scene.target_gizmo.position, target[20], rtol=0,
                                     atol=1e-12), "the gizmo at row 21's target")  # fmt: skip
        assert app.scene.target_gizmo.visible
    finally:
        app.leave_replay()


def test_a_recording_of_another_mode_replays_in_its_mode(app: App) -> None:
    """Recorded in point to point (10 joints), replayed from the passive-grasp 6-D mode (12): the
    recording's mode is set again first, and said so; a file of another robot with no scenario
    the server offers is refused naming the joints."""
    s = app.session
    s.set_recording(True)
    for _ in range(5):
        s.step()
    s.set_recording(False)
    app.set_mode("6-D pose (passive grasp joints)")
    assert s.world.robot.nq == 12
    app.start_replay(rp.LAST_RECORDING)
    try:
        assert s.world.mode == "point to point" and app.player is not None
        assert any("switched to point_to_point (point to point) to replay recording" in m
                   for m in s.messages.texts())  # fmt: skip
    finally:
        app.leave_replay()
    app.set_mode("6-D pose (passive grasp joints)")
    try:
        with pytest.raises(rp.ReplayError, match=r"replay p2p_run: its robot \(scenario "
                           r"point_to_point\) is not the one in force"):  # fmt: skip
            app.uploaded = None
            app.start_replay("folder: p2p_run")  # (the same scenario: its mode unknown)
    finally:
        app.set_mode("point to point")


def test_the_limit_unticks_the_panels_box(app: App) -> None:
    s = app.session
    s.set_recording_limit(1.0)
    try:
        s.set_recording(True)
        wait_for(lambda: app.panel.record.value is True, "the box ticked (the panel's refresh)")
        with s.lock:
            s.playing = True
        wait_for(lambda: not s.recording, "the stop at the limit")
        wait_for(lambda: app.panel.record.value is False, "the box unticked")
        assert any("stopped at its limit, 1 s" in m for m in s.messages.texts())
    finally:
        with s.lock:
            s.playing = False
        s.set_recording_limit(600)


def _upload_start(app: App, **changes: Any) -> bytes:
    m = {"type": "FileTransferStartUpload", "source_component_uuid": app.panel.replay_upload._impl.uuid,
         "transfer_uuid": "u1", "filename": "trajectory.npz", "mime_type": "", "part_count": 1,
         "size_bytes": 1000, **changes}  # fmt: skip
    return msgspec.msgpack.encode(m)


def _part(**changes: Any) -> bytes:
    m = {"type": "FileTransferPart", "source_component_uuid": None, "transfer_uuid": "u1",
         "part_index": 0, "content": b"x" * 1000, **changes}  # fmt: skip
    return msgspec.msgpack.encode(m)


def test_the_upload_is_size_capped_at_the_input_filter(app: App) -> None:
    inputs = app.guard.inputs
    cap = ui_guard.MAX_UPLOAD
    for message, what in (
        (_upload_start(app, size_bytes=cap + 1, part_count=-(-(cap + 1) // 524288)),
         "upload: a file of at most 32 MiB"),
        (_upload_start(app, source_component_uuid=app.panel.record._impl.uuid), "no upload button"),
        (_upload_start(app, part_count=5000), "part_count: expected 1 parts"),
        (_upload_start(app, size_bytes=-1), "a file of at most"),
        (_part(transfer_uuid="never"), "no upload 'never' under way"),
    ):  # fmt: skip
        with pytest.raises(ui_guard.RefusedInputError, match=re.escape(what)):
            inputs.check(message)
    inputs.check(_upload_start(app))
    with pytest.raises(ui_guard.RefusedInputError, match="expected at most 524288 bytes"):
        inputs.check(_part(content=b"x" * (524288 + 1)))
    with pytest.raises(ui_guard.RefusedInputError, match="part_index: expected 0 to 0"):
        inputs.check(_part(part_index=1))
    inputs.check(_part())  # the whole file: the transfer is done
    with pytest.raises(ui_guard.RefusedInputError, match="no upload 'u1' under way"):
        inputs.check(_part())


def test_an_uploaded_file_is_checked_and_offered(app: App, good: dict[str, Any]) -> None:
    with pytest.raises(rp.ReplayError, match="key 'q'"):
        app.upload_replay("cut.npz", _npz({**good, "q": good["q"][:-1]}))
    assert app.uploaded is None
    app.upload_replay("mine.npz", _npz(good))
    assert app.replay_sources()[-1] == "upload: mine.npz"
    assert app.panel.replay_source.value == "upload: mine.npz"


def test_replay_folders_are_checked_at_start(app_module: ModuleType, tmp_path: Path) -> None:
    assert app_module.main(["--port", "0", "--replay", str(tmp_path)]) == 2


# -- in a browser --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def live(app_module: ModuleType, ui_kit: ModuleType) -> Iterator[Any]:
    application = ui_kit.start_app(app_module)
    try:
        yield application
    finally:
        application.close()


@pytest.fixture(scope="module")
def context(ui_kit: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    with ui_kit.browser_context(tmp_path_factory.mktemp("chromium-replay")) as ctx:
        yield ctx


def _tab(
    kit: ModuleType, context: Any, app: Any, settled: bool = True, dpr: float | None = None
) -> Any:
    """A connected tab (its 3-D view at ``dpr``: ui_kit.open_tab), its renderer given time to
    settle (ui_kit.settle: on a loaded machine software WebGL may not, and the actions then wait
    for the page)."""
    page, _ = kit.open_tab(context, app, settled=False, dpr=dpr)
    page.get_by_role("checkbox", name="Record").wait_for(timeout=90_000)  # (the panel drawn)
    if settled:
        kit.settle(page, app)
    kit.close_toast(page)
    return page


@pytest.fixture(scope="module")
def live_tab(live: Any, context: Any, ui_kit: ModuleType) -> Iterator[Any]:
    """The browser tests' one tab on ``live`` (at full resolution: tests/output/ui_replay.png is
    the docs' picture), shared: a page load costs tens of seconds on a loaded machine."""
    page = _tab(ui_kit, context, live)
    try:
        yield page
    finally:
        page.close()


@pytest.fixture
def left(live: Any, ui_kit: ModuleType) -> Iterator[None]:
    """A browser test leaves no replay open, passed or not (the next one starts from live control,
    paused)."""
    try:
        yield
    finally:
        live.leave_replay()
        ui_kit.pause(live)


def _replay_rows(kit: ModuleType, page: Any) -> dict[str, str]:
    """The readouts table while replaying (its first row "replay"), label -> value."""
    for table in kit.tables(page):
        if table and table[0] and table[0][0][0] == "replay":
            return {row[0][0]: row[1][0] for row in table if len(row) == 2}
    return {}


def test_record_replay_scrub_play_and_leave(
    live: Any, live_tab: Any, ui_kit: ModuleType, left: None
) -> None:
    """Record 3 s in the browser, replay it: the scrubber typed to a time draws the recorded row
    nearest it (the server's scene) and the readouts say so; at 2× the replay's time runs about
    twice the wall time; Leave goes back to live control, paused, and Play steps it again."""
    kit, app, page = ui_kit, live, live_tab
    record = page.get_by_role("checkbox", name="Record")
    with kit.paused(app):  # (the clicks: the page is quicker with the robot still)
        record.click()
        wait_for(lambda: app.session.recording, "recording")
    wait_for(lambda: len(app.session.record) >= 300, "3 s recorded")
    with kit.paused(app):
        record.click()
        wait_for(lambda: not app.session.recording, "the recording's end")
    rec = app.session.last_recording()
    t, q = rec.column("t"), rec.column("q")

    kit.expand_folder(page, "Replay")
    page.get_by_role("button", name="Start", exact=True).click()
    wait_for(lambda: app.player is not None, "the replay")
    steps = app.session.steps
    assert not app.session.playing

    field = kit.slider_input(page, "Replay time (s)")
    field.click()
    field.press("Control+a")
    field.press_sequentially("1.5")
    field.press("Enter")
    wait_for(lambda: app.player.time == pytest.approx(1.5), "the replay at 1.5 s")
    k = int(np.argmin(np.abs(t - 1.5)))
    wait_for(_drawn(app, q[k]), "the recorded row drawn")
    wait_for(_object_drawn(app, q[k]), "the object at the recorded row's kinematics")
    headline = f"replaying {rec.name}, t = 1.50 s of {t[-1]:.2f} s"
    wait_for(lambda: _replay_rows(kit, page).get("replay") == headline, "the readouts")
    page.mouse.move(2, 2)  # (no tooltip)
    kit.scroll_panel_to_top(page)
    kit.OUTPUT.mkdir(exist_ok=True)
    page.screenshot(path=str(kit.OUTPUT / "ui_replay.png"))  # (kept: docs/figures/ui_replay.png)

    kit.choose(page, "Speed", "2×")
    wait_for(lambda: app.player.speed == 2.0, "2×")
    app.seek_replay(float(t[0]))
    page.get_by_role("button", name="Play", exact=True).last.click()
    wait_for(lambda: app.player.playing, "playing")
    samples = []
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        samples.append((time.perf_counter(), app.player.time))
        time.sleep(0.05)
    (w0, r0), (w1, r1) = samples[1], samples[-1]
    ratio = (r1 - r0) / (w1 - w0)
    kit.report("replay at 2×: replay time / wall time", round(ratio, 3))
    assert 1.3 < ratio < 2.7, f"at 2× the replay ran {ratio:.2f}× the wall time"
    assert app.session.steps == steps, "the controller was stepped while replaying"

    page.get_by_role("button", name="Leave", exact=True).click()
    wait_for(lambda: app.player is None, "the replay's end")
    assert not app.session.playing and app.session.steps == steps
    page.get_by_role("button", name="Play", exact=True).first.click()
    wait_for(lambda: app.session.steps > steps + 20, "live control stepping again")
    wait_for(lambda: _drawn(app, app.session.q, atol=0.05)(), "the live state drawn")


def test_the_limit_unticks_every_tab_and_an_upload_is_offered(
    live: Any, live_tab: Any, context: Any, ui_kit: ModuleType, run_folder: Path, left: None
) -> None:
    """The limit typed in one tab: the recording stops there, its box unticked in both tabs and
    the held message on both boards. A trajectory.npz uploaded from the page is checked and
    offered as a source."""
    kit, app = ui_kit, live
    kit.pause(app)  # (the clicks: the page is quicker with the robot still)
    one = live_tab
    two = _tab(kit, context, app, settled=False, dpr=kit.RENDER_DPR)  # (two: read only)
    kit.hide_view(two)  # (its panel read, its 3-D view not drawn: one renderer at work)
    limit = one.get_by_label("Record limit (s)")
    limit.click()
    limit.press("Control+a")
    limit.press_sequentially("2")
    assert app.session.record_limit == MAX_RECORD_SECONDS  # (typed, not applied before Enter)
    limit.press("Enter")
    wait_for(lambda: app.session.record_limit == 2.0, "the limit of 2 s")
    one.get_by_role("checkbox", name="Record").click()
    wait_for(lambda: app.session.recording, "recording")
    app.toggle_play()
    wait_for(lambda: not app.session.recording, "the stop at 2 s")
    kit.pause(app)  # (the rest reads and clicks the panels: quicker with the robot still)
    rec = app.session.last_recording()
    assert rec is not None and rec.duration == pytest.approx(2.0)
    said = "stopped at its limit, 2 s from its start: 200 steps"
    for page in (one, two):

        def unticked(page: Any = page) -> bool:
            return not page.get_by_role("checkbox", name="Record").is_checked()

        def held(page: Any = page) -> bool:
            return any(said in text for text, _ in kit.board(page))

        wait_for(unticked, "the box unticked in the tab")
        wait_for(held, "the held message on the tab's board")
    app.session.set_recording_limit(600)

    kit.expand_folder(one, "Replay")
    one.locator('input[type="file"]').set_input_files(str(run_folder / "trajectory.npz"))
    wait_for(lambda: app.uploaded is not None, "the upload")
    assert app.replay_sources()[-1] == "upload: trajectory.npz"
    wait_for(lambda: app.panel.replay_source.value == "upload: trajectory.npz", "the source")
    one.get_by_role("button", name="Start", exact=True).click()
    wait_for(lambda: app.player is not None and app.player.traj.name == "trajectory.npz",
             "the upload replayed")  # fmt: skip
    one.get_by_role("button", name="Leave", exact=True).click()
    wait_for(lambda: app.player is None, "the replay's end")
    two.close()
