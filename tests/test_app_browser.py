"""The browser UI (``app.py``) driven in a real headless Chromium by Playwright.

The page loads and connects, the panel is there, the mode and solver dropdowns change the server's
controller, Reset restores the start, a mouse drag of the target gizmo moves the target and the
closed chain follows it, two tabs share one state, and a screenshot is saved (tests/output/app.png
and docs/app_screenshot.png for the README).

The browser is Debian's Chromium (/usr/bin/chromium; ``.ci/run`` installs it); without it the
module is skipped. Server state is polled with deadlines, never read after a fixed sleep: on a
2-core machine the software WebGL renderer needs a few seconds to settle after each load.
"""

from __future__ import annotations

import functools
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any, Generic, TypeVar

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.tasks import ObjectPointTask, PointOnPlaneTask

CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.exists():
    pytest.skip(f"{CHROMIUM} is absent (apt-get install -y chromium)", allow_module_level=True)

from PIL import Image  # noqa: E402
from playwright.sync_api import (  # noqa: E402
    BrowserContext,
    FloatRect,
    Locator,
    Page,
    ViewportSize,
    sync_playwright,
)

ROOT = Path(__file__).resolve().parents[1]
T = TypeVar("T")
OUTPUT = ROOT / "tests" / "output"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT: ViewportSize = {"width": 960, "height": 600}  # software WebGL: fewer pixels to draw
SCREENSHOT: ViewportSize = {"width": 1280, "height": 800}
TIMEOUT_MS = 30_000  # any single browser action
CLOSURE_BOUND = 1e-6  # m: 0.001 mm
RESET_MESSAGE = "reset to the start configuration"
GIZMO_SCALE = 0.08  # app.py's target gizmo (m)
TORSO = np.array([-0.02, 0.0, 0.02])  # app.py's torso box (m)
# Resolves once 10 consecutive animation frames took < 50 ms each (shaders compiled), or after 30 s.
SETTLE_JS = """async () => {
    const t0 = performance.now();
    let last = t0, good = 0;
    while (good < 10 && performance.now() - t0 < 30000) {
        await new Promise((r) => requestAnimationFrame(r));
        const now = performance.now();
        good = now - last < 50 ? good + 1 : 0;
        last = now;
    }
    return good >= 10;
}"""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


def wait_until(condition: Callable[[], object], timeout: float = 15.0, what: str = "") -> None:
    """Poll ``condition`` every 20 ms until it holds; fail after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what or condition}")
        time.sleep(0.02)


def settle(page: Page) -> None:
    assert page.evaluate(SETTLE_JS), "the renderer did not settle within 30 s"


def _rotation(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(v) for v in np.asarray(wxyz) / np.linalg.norm(wxyz))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def project(camera: Any, canvas: FloatRect, point: np.ndarray) -> np.ndarray:
    """Page pixel (x right, y down) of a world point, with the camera the server reports.

    ``camera.wxyz`` is R_world_camera in OpenCV axes (z forward, y down), ``fov`` is vertical;
    ``image_width``/``image_height`` are the render size, which viser lowers when frames are slow
    (adaptive pixel ratio), so the result is scaled to the canvas's box on the page.
    """
    R = _rotation(np.asarray(camera.wxyz, dtype=float))
    p = R.T @ (np.asarray(point, dtype=float) - np.asarray(camera.position, dtype=float))
    assert p[2] > 0, f"{point} is behind the camera"
    w, h = float(camera.image_width), float(camera.image_height)
    f = h / 2 / np.tan(camera.fov / 2)
    u, v = w / 2 + f * p[0] / p[2], h / 2 + f * p[1] / p[2]
    return np.array([canvas["x"] + u * canvas["width"] / w, canvas["y"] + v * canvas["height"] / h])


def canvas_box(page: Page) -> FloatRect:
    """The page box of the 3D view (the largest canvas)."""
    boxes = [box for box in (c.bounding_box() for c in page.locator("canvas").all()) if box]
    return max(boxes, key=lambda b: b["width"] * b["height"])


class Sampler(Generic[T]):
    """Samples ``fn`` every 5 ms in a thread while in its ``with`` block."""

    def __init__(self, fn: Callable[[], T]) -> None:
        self.fn = fn
        self.values: list[T] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.values.append(self.fn())
            self._stop.wait(0.005)

    def __enter__(self) -> Sampler[T]:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


# -- fixtures ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def app(app_module: ModuleType) -> Iterator[Any]:
    application = app_module.App(port=_free_port())
    try:
        wait_until(lambda: getattr(application, "result", None) is not None, what="a first step")
        yield application
    finally:
        application.close()


@pytest.fixture(scope="module")
def context(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BrowserContext]:
    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            tmp_path_factory.mktemp("chromium-profile"),
            executable_path=str(CHROMIUM),
            args=CHROMIUM_ARGS,
            headless=True,
            viewport=VIEWPORT,
        )
        ctx.set_default_timeout(TIMEOUT_MS)
        try:
            yield ctx
        finally:
            ctx.close()


def open_tab(context: BrowserContext, app: Any, settled: bool = True) -> tuple[Page, Any]:
    """A new tab on the app, connected (and settled), with the server's handle of its client."""
    before = set(app.server.get_clients())
    page = context.new_page()
    page.goto(app.url)
    page.get_by_role("button", name="Reset").wait_for()  # the GUI came over the websocket
    wait_until(lambda: set(app.server.get_clients()) - before != set(), what="the client")
    (client_id,) = set(app.server.get_clients()) - before
    client = app.server.get_clients()[client_id]
    if settled:
        settle(page)
    wait_until(lambda: _camera_known(client), what="the client's camera")
    return page, client


def _camera_known(client: Any) -> bool:
    try:
        return bool(client.camera.image_width > 0)
    except AssertionError:  # viser asserts before the client's first camera message
        return False


@pytest.fixture(scope="module")
def tab(context: BrowserContext, app: Any) -> tuple[Page, Any]:
    return open_tab(context, app)


@pytest.fixture
def page(tab: tuple[Page, Any]) -> Page:
    return tab[0]


def choose(page: Page, dropdown: str, option: str) -> None:
    page.get_by_role("combobox", name=dropdown).click()
    page.get_by_role("option", name=option, exact=True).click()


def view(client: Any, page: Page, look_at: np.ndarray, position: np.ndarray) -> Any:
    """Set the client's camera (z up); once the page has drawn it, the camera it reports back."""
    client.camera.up_direction = (0.0, 0.0, 1.0)
    client.camera.position = position
    client.camera.look_at = look_at
    settle(page)
    camera = client.camera
    wait_until(
        lambda: (
            np.allclose(camera.look_at, look_at, atol=1e-6)
            and np.allclose(camera.position, position, atol=1e-6)
        ),
        what="the camera the client reports",
    )
    return camera


def view_target(app: Any, client: Any, page: Page, offset: tuple[float, float, float]) -> Any:
    """Point the client's camera at the target from ``offset`` (m)."""
    target = np.asarray(app.task.target, dtype=float).copy()
    return view(client, page, target, target + np.asarray(offset))


def choose_solver(app: Any, page: Page, solver: str) -> None:
    choose(page, "Solver", solver)
    wait_until(lambda: app.controller.solver_name == solver, what=f"solver {solver}")


def step_from_browser(app: Any, page: Page) -> float:
    """Click Step (paused); the step's closure error."""
    steps = app.steps
    page.get_by_role("button", name="Step").click()
    wait_until(lambda: app.steps > steps, what="a step")
    return float(app.result.closure_position_error)


def wait_mode(app: Any, mode: str) -> None:
    """Until the server runs ``mode``: ``load`` sets ``app.mode`` early, under ``app.lock``, and
    rebuilds the scene (a new target gizmo) after, so take the lock once to see it finished."""
    wait_until(lambda: app.mode == mode, what=f"mode {mode}")
    with app.lock:
        pass


def start_state(app: Any, page: Page) -> None:
    """Playing, point to point, at the start (through the browser)."""
    if not app.playing:
        page.get_by_role("button", name="Play").click()
        wait_until(lambda: app.playing, what="playing")
    if app.mode != "point to point":
        choose(page, "Task mode", "point to point")
        wait_mode(app, "point to point")


# -- tests ------------------------------------------------------------------------------------------
def test_page_loads_and_connects(app: Any, tab: tuple[Page, Any]) -> None:
    page, _ = tab
    assert len(app.server.get_clients()) == 1
    for name in ("Task mode", "Solver", "Scenario"):
        assert page.get_by_role("combobox", name=name).is_visible()
    assert page.get_by_role("combobox", name="Task mode").input_value() == "point to point"
    for name in (
        "Joint limits",
        "Velocity bounds",
        "Null-space joint-limit objective",
        "Ghost (pseudoinverse law)",
    ):
        assert page.get_by_role("checkbox", name=name).count() == 1
    assert page.get_by_role("checkbox", name="Joint limits").is_checked()
    assert not page.get_by_role("checkbox", name="Ghost (pseudoinverse law)").is_checked()
    # Sliders have no accessible name: their <label for=id> gives the slider's root element.
    for label in ("Task weight", "Task gain"):
        thumb, number = slider_input(page, label)
        assert thumb.get_attribute("aria-valuenow") == "1", label
        assert number.input_value() == "1", label
    for name in ("Pause", "Step", "Reset", "Load scenario"):
        assert page.get_by_role("button", name=name).is_visible()
    assert page.get_by_text("Readouts").is_visible()
    assert page.get_by_text("Closure error (m)").is_visible()


def test_mode_and_solver_from_the_browser(app: Any, page: Page, app_module: ModuleType) -> None:
    start_state(app, page)
    for solver in ("reference", "proxqp-dense"):
        choose_solver(app, page, solver)
        assert page.get_by_role("combobox", name="Solver").input_value() == solver

    choose(page, "Task mode", "point on plane")
    wait_mode(app, "point on plane")
    wait_until(lambda: isinstance(app.task, PointOnPlaneTask), what="a PointOnPlaneTask")
    # The panel shows the server's solver after the reload.
    wait_until(
        lambda: (
            page.get_by_role("combobox", name="Solver").input_value() == app.controller.solver_name
        ),
        what="the panel's solver to match the server's",
    )

    choose(page, "Task mode", "point to point")
    wait_mode(app, "point to point")
    wait_until(lambda: type(app.task) is ObjectPointTask, what="an ObjectPointTask")
    default = app_module.SOLVERS[0]
    if app.controller.solver_name != default:
        choose_solver(app, page, default)
    assert page.get_by_role("combobox", name="Task mode").input_value() == "point to point"


def slider_input(page: Page, label: str) -> tuple[Locator, Locator]:
    """A slider's thumb (``aria-valuenow``) and its number input, found from its label."""
    slider_id = page.locator("label", has_text=label).first.get_attribute("for")
    assert slider_id, label
    root = page.locator(f'[id="{slider_id}"]')
    return root.get_by_role("slider"), page.locator(f'[id="{slider_id}"] ~ div input[type="text"]')


def set_slider(page: Page, label: str, value: float) -> None:
    _, number = slider_input(page, label)
    number.fill(f"{value:g}")
    number.press("Enter")


def test_the_task_weight_survives_a_mode_change(app: Any, page: Page) -> None:
    start_state(app, page)
    thumb, _ = slider_input(page, "Task weight")
    try:
        set_slider(page, "Task weight", 5.0)
        wait_until(lambda: app.task.weight == 5.0, what="task weight 5")
        choose(page, "Task mode", "point on plane")
        wait_mode(app, "point on plane")
        shown = float(thumb.get_attribute("aria-valuenow") or "nan")
        applied = float(app.task.weight)
    finally:
        set_slider(page, "Task weight", 1.0)
        wait_until(lambda: app.task.weight == 1.0, what="task weight 1")
        start_state(app, page)
    assert shown == 5.0
    assert applied == shown, f"the panel shows weight {shown}, the task has {applied}"


def _lm_is(app: Any, value: float) -> bool:
    return bool(app.task.lm_damping == value)


def _reversals(qdot: np.ndarray) -> int:
    """Steps where some joint reverses a velocity of more than 1 rad/s."""
    flips = (np.sign(qdot[1:]) * np.sign(qdot[:-1]) < 0) & (np.abs(qdot[1:]) > 1.0)
    return int(flips.any(axis=1).sum())


def test_a_target_out_of_reach_gives_a_steady_arm(app: Any, page: Page) -> None:
    """The goal 0.3 m out of reach, 150 steps from the browser's Step button each time: with the
    panel's LM damping (0.1 at start) q̇ settles; set to 0 in the browser, the softened task's q̇
    reverses at its bounds on most steps. The loop stays closed either way."""
    start_state(app, page)
    thumb, _ = slider_input(page, "Task LM damping")
    assert thumb.get_attribute("aria-valuenow") == "0.1"
    assert app.task.lm_damping == 0.1
    page.get_by_role("button", name="Pause").click()
    wait_until(lambda: not app.playing, what="paused")
    runs: dict[float, tuple[int, float]] = {}
    try:
        for lm in (0.1, 0.0):
            set_slider(page, "Task LM damping", lm)
            wait_until(functools.partial(_lm_is, app, lm), what=f"LM damping {lm}")
            reset_from_browser(app, page)
            with app.lock:
                app.goal = pin.SE3(np.eye(3), app.task.target + np.array([0.3, 0.0, 0.0]))
            qdot, closure = [], []
            for _ in range(150):
                app.step_once()
                qdot.append(app.result.qdot.copy())
                closure.append(float(app.result.closure_position_error))
            runs[lm] = (_reversals(np.array(qdot)), max(closure))
    finally:
        set_slider(page, "Task LM damping", 0.1)
        wait_until(lambda: app.task.lm_damping == 0.1, what="LM damping 0.1")
        page.get_by_role("button", name="Play").click()
        wait_until(lambda: app.playing, what="playing")
        reset_from_browser(app, page)
    assert runs[0.1][0] <= 5, runs
    assert runs[0.0][0] > 50, runs
    assert max(runs[0.1][1], runs[0.0][1]) <= CLOSURE_BOUND, runs


def test_reset_restores_the_start(app: Any, page: Page) -> None:
    start_state(app, page)
    start = np.asarray(app.task.obj.initial.translation, dtype=float).copy()
    app.set_target(start + np.array([0.0, 0.0, 0.03]))
    wait_until(lambda: np.linalg.norm(app.q - app.q0) > 1e-3, what="the arms to move")
    wait_until(lambda: np.linalg.norm(app.task.obj.position - start) > 0.01, what="the object")

    app.message = ""  # so that the reset's own message proves it finished
    page.get_by_role("button", name="Reset").click()
    wait_until(lambda: app.message == RESET_MESSAGE, what="the reset to finish")
    with app.lock:  # the loop steps under this lock: a consistent snapshot
        # From q0 the start target is already reached: the steps since the reset kept q0.
        np.testing.assert_allclose(app.q, app.q0, atol=1e-6)
        np.testing.assert_allclose(app.task.target, start, atol=1e-12)
        np.testing.assert_allclose(app.task.obj.position, start, atol=1e-6)
        np.testing.assert_allclose(app.target_gizmo.position, start, atol=1e-12)
    page.wait_for_function(
        "t => [...document.querySelectorAll('input')].some((i) => i.value === t)",
        arg=RESET_MESSAGE,
    )


def grab_target_z_arrow(app: Any, client: Any, page: Page) -> tuple[np.ndarray, np.ndarray, float]:
    """Where to grab the target gizmo's z arrow on the page, the arrow's direction there (a unit
    vector in pixels) and its pixels per metre, seen from a camera close to the target."""
    camera = view_target(app, client, page, (0.45, 0.30, 0.20))
    gizmo = app.target_gizmo
    axis = _rotation(np.asarray(gizmo.wxyz, dtype=float))[:, 2]
    # Halfway along the arrow: clear of the plane squares (0.14-0.37 of the gizmo's scale off
    # the axes), of the rotation arcs (radius 0.65 of the scale) and above the object box.
    grab = np.asarray(gizmo.position, dtype=float) + 0.5 * GIZMO_SCALE * axis
    canvas = canvas_box(page)
    start_px = project(camera, canvas, grab)
    direction_px = project(camera, canvas, grab + 0.01 * axis) - start_px
    px_per_m = float(np.linalg.norm(direction_px)) / 0.01
    return start_px, direction_px / np.linalg.norm(direction_px), px_per_m


def drag(page: Page, start: np.ndarray, end: np.ndarray, moves: int) -> None:
    """Mouse down at ``start``, ``moves`` equal moves to ``end``, up. Each move returns once the
    page has handled it, so each reaches the server as one gizmo update."""
    page.mouse.move(*start)
    page.mouse.down()
    for k in range(1, moves + 1):
        page.mouse.move(*(start + (end - start) * k / moves))
    page.mouse.up()


def readout(page: Page, label: str) -> str:
    """The value shown in a read-only text field of the panel: the first input after its label."""
    return (
        page.locator("label", has_text=label)
        .first.locator("xpath=following::input[1]")
        .input_value()
    )


def goal(app: Any) -> np.ndarray:
    """Where the dragged gizmo asks the target to go (the task's target follows it at a bounded
    speed, app.MAX_SPEED)."""
    g = app.goal
    return np.asarray(app.task.target if g is None else g.translation, dtype=float).copy()


def wait_goal_still(app: Any, quiet: float = 0.3) -> np.ndarray:
    """The gizmo's goal once it has not changed for ``quiet`` seconds (the drag's last update)."""
    deadline = time.monotonic() + 15.0
    last = goal(app)
    since = time.monotonic()
    while time.monotonic() - since < quiet:
        assert time.monotonic() < deadline, "the goal kept moving"
        time.sleep(0.02)
        now = goal(app)
        if not np.array_equal(now, last):
            last, since = now, time.monotonic()
    return last


def wait_target_still(app: Any, quiet: float = 0.3) -> np.ndarray:
    """The task's target once it has not changed for ``quiet`` seconds (the drag's last update)."""
    deadline = time.monotonic() + 15.0
    last = np.asarray(app.task.target, dtype=float).copy()
    since = time.monotonic()
    while time.monotonic() - since < quiet:
        assert time.monotonic() < deadline, "the target kept moving"
        time.sleep(0.02)
        now = np.asarray(app.task.target, dtype=float).copy()
        if not np.array_equal(now, last):
            last, since = now, time.monotonic()
    return last


def reset_from_browser(app: Any, page: Page) -> None:
    app.message = ""  # so that the reset's own message proves it finished
    page.get_by_role("button", name="Reset").click()
    wait_until(lambda: app.message == RESET_MESSAGE, what="the reset to finish")


def test_drag_the_target_gizmo(app: Any, tab: tuple[Page, Any]) -> None:
    page, client = tab
    start_state(app, page)
    target0 = np.asarray(app.task.target, dtype=float).copy()
    obj0 = np.asarray(app.task.obj.position, dtype=float).copy()
    assert np.linalg.norm(obj0 - target0) < 1e-6
    start_px, direction_px, px_per_m = grab_target_z_arrow(app, client, page)
    axis = _rotation(np.asarray(app.target_gizmo.wxyz, dtype=float))[:, 2]
    drag_px = 0.018 * px_per_m  # 18 mm in 12 moves of 1.5 mm

    def sample() -> tuple[float, float]:
        with app.lock:
            error = float(app.result.closure_position_error)
            distance = float(np.linalg.norm(app.task.obj.position - app.task.target))
        return error, distance

    with Sampler(sample) as samples:
        drag(page, start_px, start_px + drag_px * direction_px, moves=12)
        target1 = wait_target_still(app)
        moved = target1 - target0
        assert np.linalg.norm(moved) > 0.005, f"the drag moved the target by {moved} only"
        assert moved @ axis > 0.99 * np.linalg.norm(moved), f"moved {moved}, not along {axis}"
        assert np.linalg.norm(moved) == pytest.approx(drag_px / px_per_m, rel=0.3)
        wait_until(
            lambda: np.linalg.norm(app.task.obj.position - target1) < 1e-4,
            timeout=5.0,
            what="the object to reach the target",
        )
    obj1 = np.asarray(app.task.obj.position, dtype=float).copy()
    errors = [e for e, _ in samples.values]
    distances = [d for _, d in samples.values]
    # The object went from 18 mm short of the dragged target to on it, along the drag.
    assert np.linalg.norm(obj0 - target1) > 0.005 and distances[-1] < 1e-4
    assert np.linalg.norm(obj1 - obj0) >= 1e-3
    assert (obj1 - obj0) @ moved > 0.99 * np.linalg.norm(obj1 - obj0) * np.linalg.norm(moved)
    assert len(errors) > 50
    assert max(errors) <= CLOSURE_BOUND, f"closure error up to {max(errors):.2e} m"

    reset_from_browser(app, page)
    np.testing.assert_allclose(app.task.target, target0, atol=1e-12)


def test_a_quick_drag_keeps_the_closure(app: Any, tab: tuple[Page, Any]) -> None:
    page, client = tab
    start_state(app, page)
    target0 = np.asarray(app.task.target, dtype=float).copy()
    start_px, direction_px, px_per_m = grab_target_z_arrow(app, client, page)
    page.get_by_role("button", name="Pause").click()
    wait_until(lambda: not app.playing, what="paused")
    errors: list[float] = []
    try:
        # One quick 25 mm drag while paused, then control steps from the browser's Step button.
        drag(page, start_px, start_px + 0.025 * px_per_m * direction_px, moves=1)
        target1 = wait_goal_still(app)
        jump = float(np.linalg.norm(target1 - target0))
        if jump < 0.02:
            pytest.fail(f"the drag moved the goal by {target1 - target0} only")
        # the target follows at most MAX_SPEED·dt per step: the jump takes this many steps, plus a few
        steps = int(np.ceil(jump / (app.MAX_SPEED * app.controller.dt))) + 4
        errors += [step_from_browser(app, page) for _ in range(steps)]
        if np.linalg.norm(app.task.obj.position - target1) > 1e-4:
            pytest.fail(f"the object did not reach the target in {steps} steps")
    finally:
        page.get_by_role("button", name="Play").click()
        wait_until(lambda: app.playing, what="playing")
        reset_from_browser(app, page)
    assert max(errors) <= CLOSURE_BOUND, f"closure error after the jump: {errors}"


def test_readouts_show_the_server_values(app: Any, page: Page) -> None:
    start_state(app, page)
    page.get_by_role("button", name="Pause").click()
    wait_until(lambda: not app.playing, what="paused")
    try:
        shown: dict[str, float] = {}
        for label, handle in (
            ("Joint-limit margin (rad)", app.gui_margin),
            ("Singularity σ_min", app.gui_sigma),
        ):
            shown[label] = float(readout(page, label))
            server = float(handle.value)
            if not 0.0 < server < 1.0:
                pytest.fail(f"{label}: {server} on the server, expected a fraction to compare")
    finally:
        page.get_by_role("button", name="Play").click()
        wait_until(lambda: app.playing, what="playing")
    assert shown["Joint-limit margin (rad)"] == pytest.approx(float(app.gui_margin.value), rel=1e-3)
    assert shown["Singularity σ_min"] == pytest.approx(float(app.gui_sigma.value), rel=1e-3)


def test_two_tabs(app: Any, context: BrowserContext, page: Page) -> None:
    start_state(app, page)
    other, _ = open_tab(context, app, settled=False)
    try:
        wait_until(lambda: len(app.server.get_clients()) == 2, what="two clients")
        other.get_by_role("button", name="Pause").click()
        wait_until(lambda: not app.playing, what="paused")
        page.get_by_role("button", name="Play").wait_for()
        time.sleep(0.05)  # a step that had started before the pause
        steps = app.steps
        time.sleep(0.2)
        assert app.steps == steps  # the loop really is paused

        page.get_by_role("button", name="Play").click()
        wait_until(lambda: app.playing, what="playing")
        other.get_by_role("button", name="Pause").wait_for()
        wait_until(lambda: app.steps > steps + 5, what="steps again")
    finally:
        other.close()
    wait_until(lambda: len(app.server.get_clients()) == 1, what="one client after closing a tab")


def test_screenshot(app: Any, tab: tuple[Page, Any]) -> None:
    page, client = tab
    start_state(app, page)
    toast = page.get_by_role("alert").filter(has_text="Software WebGL rendering detected")
    if toast.count():
        toast.get_by_role("button").click()
        toast.wait_for(state="hidden")
    page.set_viewport_size(SCREENSHOT)
    try:
        wait_until(
            lambda: canvas_box(page)["width"] == SCREENSHOT["width"], what="the larger canvas"
        )
        # Torso, both arms and the object, a little left of centre (the panel is on the right).
        middle = (np.asarray(app.task.target, dtype=float) + TORSO) / 2
        offset = np.array([0.32, -0.30, 0.18])
        right = np.cross(-offset, (0.0, 0.0, 1.0))
        shift = 0.07 * right / np.linalg.norm(right)
        view(client, page, middle + shift, middle + shift + offset)
        png = page.screenshot()
    finally:
        page.set_viewport_size(VIEWPORT)
    OUTPUT.mkdir(exist_ok=True)
    paths = (OUTPUT / "app.png", ROOT / "docs" / "app_screenshot.png")
    for path in paths:
        path.write_bytes(png)
    with Image.open(paths[0]) as image:
        pixels = np.asarray(image.convert("RGB"), dtype=float)
    assert pixels.shape == (SCREENSHOT["height"], SCREENSHOT["width"], 3)
    scene = pixels[:, : SCREENSHOT["width"] * 2 // 3]  # left of the panel: the 3D view
    assert scene.std() > 10.0, "the 3D view is blank"
    assert len(np.unique(scene.reshape(-1, 3), axis=0)) > 200
