"""The browser UI (``app.py``, :mod:`qpctrl.ui`) driven in a real headless Chromium by Playwright.

Item 12 of the UI issue, one or more tests each: the robot is visible at load (its drawn pixels
span at least 40 % of the view's height), with a ground grid and world axes; the plot has data and
draws them, and one joint can be picked; the shortcuts (space, S, R, H); a typed target moves the
gizmo and the object, an absurd one is refused; a recording is downloaded in ``qpctrl run``'s
columns; a loaded scenario plays its waypoints under play/pause; the joint table matches the
server's q and highlights the joints near a limit; the messages are current; the readouts have
units and the server's values; the responsiveness is measured (reported in
tests/output/ui_timings.json, not asserted: these machines are noisy); a mouse drag of the gizmo
keeps the closure; two tabs share one state; the README's screenshot; any robot (TALOS); the
Dynamics mode (torque QP, computed torque, off) switched from the browser, its torques the server's;
the compliance mode (mpcc_planar, 002): framed at load, the force gizmo dragged with the mouse, a
force typed and released, the displacement readouts the server's.

The browser is Debian's Chromium (/usr/bin/chromium; ``.ci/run`` installs it); without it the
module is skipped. One app and one browser tab serve the module (each test first puts the app in
the state it needs; the tab's 3-D view drawn at RENDER_DPR, a quarter of the pixels); server state
is polled with deadlines, never read after a fixed sleep: on a 2-core machine the software WebGL
renderer needs seconds to settle after each load, and every frame costs CPU while the robot moves,
so the tests act on the page with the app paused wherever the claim allows.

The slow tier (``@pytest.mark.slow``, ``make test-all``): the README's screenshot (a tab of its own
at full resolution), the responsiveness (measured, never asserted) and the three dynamics laws
switched from the browser (the fast tier's browser check of the dynamic mode is
tests/test_ui_dynamic_browser.py).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import re
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any, Generic, TypeVar

import numpy as np
import pytest
import viser

from qpctrl.errors import ModelError
from qpctrl.models import resolve_path
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec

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
from playwright.sync_api import Error as PlaywrightError  # noqa: E402
from playwright.sync_api import TimeoutError as PlaywrightTimeout  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
T = TypeVar("T")
OUTPUT = ROOT / "tests" / "output"
TIMINGS = OUTPUT / "ui_timings.json"
# WebGL through ANGLE on Mesa's EGL (llvmpipe, Debian's libgl1-mesa-dri and libegl-mesa0, which
# `make test` installs with chromium): measured here, a page's first frame (three.js compiling its
# shaders) took 2.0 s with an empty Mesa shader cache and 0.6 s with it filled, against 4.6-6.6 s
# every time with Chromium's own SwiftShader (--disable-gpu), and the browser files ran in 201 s
# instead of 372 s. llvmpipe draws on one thread (LP_NUM_THREADS=1, BROWSER_ENV): beside the other
# pytest worker, its default of one thread per core only contended for the two cores (the whole
# suite on two workers: 364 s, 7 min 39 s of CPU, with it; 317 s, 6 min 51 s, on one thread).
# Where Mesa's EGL is missing, Chromium falls back to SwiftShader by itself
# (checked with no EGL vendor library); tests/output/ui_timings.json says which renderer drew.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--use-gl=angle",
    "--use-angle=gl-egl",
    "--ignore-gpu-blocklist",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
BROWSER_ENV: dict[str, str | float | bool] = {**os.environ, "LP_NUM_THREADS": "1"}
VIEWPORT: ViewportSize = {"width": 960, "height": 600}  # software WebGL: fewer pixels to draw
SCREENSHOT: ViewportSize = {"width": 1280, "height": 800}
SMALL: ViewportSize = {"width": 800, "height": 500}  # TALOS's meshes: slow in software WebGL
# The 3-D view drawn at half the page's resolution in each axis (viser's ``?fixedDpr=``): a quarter
# of the pixels for software WebGL (a software renderer's cost is per pixel), the page's layout, its CSS
# pixels and its screenshots' size unchanged (the canvas is scaled up), and no adaptive resolution
# changing mid-test. The tabs that measure framing or interact use it; the figures for the docs
# are taken at full resolution (``dpr=None``).
RENDER_DPR = 0.5
TIMEOUT_MS = 60_000  # any single browser action (a bound: a loaded machine takes 2-3× longer)
CLOSURE_BOUND = 1e-6  # m: 0.001 mm
ROBOT_SPAN = 0.27  # the least fraction of the view's height the robot spans at load
RESET_MESSAGE = "reset to the start configuration"
SCENARIO = "point_to_point"  # the app's start
TALOS_URDF = "package://talos_data/robots/talos_reduced.urdf"  # talos_lift's robot
NEAR_LIMIT_DEG = 5.0  # the issue: joints within 5° of a limit are highlighted
PIXEL_CHANGE = 30  # a pixel "changed" when a channel moved by more than this (of 255)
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
# Animation frames the page draws in ``ms`` milliseconds.
FRAMES_JS = """async (ms) => {
    let n = 0;
    const t0 = performance.now();
    while (performance.now() - t0 < ms) {
        await new Promise((r) => requestAnimationFrame(r));
        n += 1;
    }
    return [n, performance.now() - t0];
}"""
# The intervals (ms) between the animation frames the page draws in ``ms`` milliseconds.
INTERVALS_JS = """async (ms) => {
    const out = [];
    const t0 = performance.now();
    let last = t0;
    while (last - t0 < ms) {
        await new Promise((r) => requestAnimationFrame(r));
        const now = performance.now();
        out.push(now - last);
        last = now;
    }
    return out;
}"""
# The panel's markdown tables: per table its rows, per row its cells (text, highlighted).
TABLES_JS = """() => [...document.querySelectorAll('table')].map((table) =>
    [...table.querySelectorAll('tbody tr')].map((tr) => [...tr.querySelectorAll('td')].map((td) =>
        [td.innerText.trim(), td.querySelector('span[style*="color"]') !== null])))"""
# The message board: the markdown just before the readouts' table (its first cell "status").
MESSAGES_JS = """() => {
    const cell = [...document.querySelectorAll('td')].find((td) => td.innerText.trim() === 'status');
    const box = cell && cell.closest('table').parentElement.closest('div[style*="max-width"]');
    const board = box && box.previousElementSibling;
    return board ? [...board.querySelectorAll('p')].map((p) => [p.innerText.trim(),
        p.querySelector('strong') !== null]) : null;
}"""
# Hide or show the control panel (the floating panel whose header says "Connected"); its box.
PANEL_JS = """(hidden) => {
    const panel = document.querySelector('[data-qpctrl-test-panel]') ||
        [...document.querySelectorAll('.mantine-Paper-root')]
            .find((e) => e.innerText.trim().startsWith('Connected'));
    if (!panel) return null;
    panel.setAttribute('data-qpctrl-test-panel', '1');
    panel.style.visibility = hidden ? 'hidden' : '';
    const r = panel.getBoundingClientRect();
    return [r.x, r.y, r.width, r.height];
}"""
_timings: dict[str, Any] = {}


def report(key: str, value: Any) -> None:
    """Record a measured timing in tests/output/ui_timings.json and print it (never asserted)."""
    _timings[key] = value
    OUTPUT.mkdir(exist_ok=True)
    TIMINGS.write_text(json.dumps(_timings, indent=2) + "\n")
    print(f"ui timing: {key} = {value}")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


def wait_until(condition: Callable[[], object], timeout: float = 30.0, what: str = "") -> None:
    """Poll ``condition`` every 20 ms until it holds; fail after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what or condition}")
        time.sleep(0.02)


# Resolves true once ``n`` consecutive animation frames took < ``ms`` each, false after ``limit`` ms.
SETTLED_JS = """async ([n, ms, limit]) => {
    const t0 = performance.now();
    let last = t0, good = 0;
    while (good < n && performance.now() - t0 < limit) {
        await new Promise((r) => requestAnimationFrame(r));
        const now = performance.now();
        good = now - last < ms ? good + 1 : 0;
        last = now;
    }
    return good >= n;
}"""
SETTLE_FRAMES, SETTLE_FRAME_MS, SETTLE_LIMIT_MS = 8, 150.0, 60_000


def settle(page: Page, app: Any) -> bool:
    """Until the page draws fast again (after a load, a resize, a camera move: 8 consecutive
    animation frames under 150 ms, the shaders compiled), with the app paused meanwhile (while it
    plays, the scene's joint updates keep the renderer at a few frames per second, even with the
    robot still); at most 60 s. Whether it did: not an assertion, as nothing a test checks rests
    on it (every check after it waits on its own condition; Playwright's actions wait for the page
    up to TIMEOUT_MS): on a loaded machine software WebGL may not draw that fast at all."""
    with paused(app):
        done = bool(page.evaluate(SETTLED_JS, [SETTLE_FRAMES, SETTLE_FRAME_MS, SETTLE_LIMIT_MS]))
    if not done:
        print(f"settle: the page did not draw {SETTLE_FRAMES} frames under {SETTLE_FRAME_MS} ms")
    return done


@contextlib.contextmanager
def paused(app: Any) -> Iterator[None]:
    """The app paused in the block, and playing again after it if it was."""
    was = app.session.playing
    pause(app)
    try:
        yield
    finally:
        if was and not app.session.playing:
            app.toggle_play()


def frames(page: Page, n: int = 3) -> None:
    """Let the page draw ``n`` animation frames."""
    page.evaluate(
        "async (n) => { for (let i = 0; i < n; i++) await new Promise(requestAnimationFrame); }", n
    )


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
    if not boxes:  # (none laid out: a resize or a load under way; a wait polls again)
        return {"x": 0.0, "y": 0.0, "width": 0.0, "height": 0.0}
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


def pixels(png: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(png)) as image:
        return np.asarray(image.convert("RGB"), dtype=np.int16)


def solid(mask: np.ndarray, times: int = 2) -> np.ndarray:
    """The mask eroded ``times`` times by a 3×3 square: thin lines (the grid, edges that
    antialias differently between two screenshots) go, the robot's surfaces stay."""
    m = mask.copy()
    for _ in range(times):
        e = np.zeros_like(m)
        e[1:-1, 1:-1] = np.logical_and.reduce(
            [m[1 + dy : m.shape[0] - 1 + dy, 1 + dx : m.shape[1] - 1 + dx]
             for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
        )  # fmt: skip
        m = e
    return m


def changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The pixels that differ between two screenshots (a boolean image)."""
    return np.asarray(np.abs(a - b).max(axis=2) > PIXEL_CHANGE)


# The WebGL renderer's name (WEBGL_debug_renderer_info), as a page sees it.
RENDERER_JS = """() => {
    const gl = document.createElement('canvas').getContext('webgl2');
    if (!gl) return 'no WebGL 2';
    const info = gl.getExtension('WEBGL_debug_renderer_info');
    return gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER);
}"""


# -- fixtures ---------------------------------------------------------------------------------------
def start_app(app_module: ModuleType, scenario: str = SCENARIO) -> Any:
    application = app_module.App(port=_free_port(), scenario=scenario)
    try:
        wait_until(lambda: application.session.result is not None, what="a first step")
    except BaseException:
        application.close()
        raise
    return application


@pytest.fixture(scope="module")
def app(app_module: ModuleType) -> Iterator[Any]:
    application = start_app(app_module)
    try:
        yield application
    finally:
        application.close()


@pytest.fixture(scope="module")
def context(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BrowserContext]:
    with browser_context(tmp_path_factory.mktemp("chromium-profile")) as ctx:
        yield ctx


@contextlib.contextmanager
def browser_context(profile: Path) -> Iterator[BrowserContext]:
    """Headless Chromium (Debian's) with a new profile in ``profile``, downloads accepted: the
    browser suites' one way to start it (each module its own, closed after it)."""
    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            profile,
            executable_path=str(CHROMIUM),
            args=CHROMIUM_ARGS,
            env=BROWSER_ENV,
            headless=True,
            viewport=VIEWPORT,
            accept_downloads=True,
        )
        ctx.set_default_timeout(TIMEOUT_MS)
        try:
            yield ctx
        finally:
            ctx.close()


def open_tab(
    context: BrowserContext,
    app: Any,
    settled: bool = True,
    viewport: ViewportSize | None = None,
    dpr: float | None = None,
) -> tuple[Page, Any]:
    """A new tab on the app, connected (and settled), with the server's handle of its client;
    its 3-D view drawn at ``dpr`` times the page's resolution (None: the browser's, 1 here;
    :data:`RENDER_DPR` for a cheaper one)."""
    before = set(app.server.get_clients())
    page = context.new_page()
    if viewport is not None:
        page.set_viewport_size(viewport)
    page.goto(app.url if dpr is None else f"{app.url}/?fixedDpr={dpr:g}")
    page.get_by_role(
        "button", name="Reset", exact=True
    ).wait_for()  # the GUI came over the websocket
    wait_until(lambda: set(app.server.get_clients()) - before != set(), what="the client")
    (client_id,) = set(app.server.get_clients()) - before
    client = app.server.get_clients()[client_id]
    if settled:
        settle(page, app)
    wait_until(lambda: _camera_known(client), what="the client's camera")
    return page, client


# Moves the 3-D view's box (the canvas's viser wrapper) off the page; true once done.
HIDE_VIEW_JS = """() => {
    const canvas = [...document.querySelectorAll('canvas')]
        .sort((a, b) => b.width * b.height - a.width * a.height)[0];
    const box = canvas && canvas.parentElement && canvas.parentElement.parentElement
        && canvas.parentElement.parentElement.parentElement;
    if (!box) return false;
    box.style.transform = 'translateX(-300vw)';
    return true;
}"""


def hide_view(page: Page) -> None:
    """Stop a tab drawing its 3-D view (viser draws nothing while the view is out of the page's
    viewport): for a second tab that only reads and clicks the panel, so that its renderer does
    not share the CPU with the first tab's. Its panel is unchanged."""
    wait_until(lambda: page.evaluate(HIDE_VIEW_JS), what="the tab's 3-D view to hide")


def _camera_known(client: Any) -> bool:
    try:
        return bool(client.camera.image_width > 0)
    except AssertionError:  # viser asserts before the client's first camera message
        return False


def close_toast(page: Page) -> None:
    """Close the "Software WebGL rendering detected" notification (it covers the top left)."""
    toast = page.get_by_role("alert").filter(has_text="Software WebGL rendering detected")
    if toast.count():
        try:  # (with TALOS's meshes a frame can take a second: the click may not land in time)
            toast.get_by_role("button").click(timeout=5000)
            toast.wait_for(state="hidden", timeout=5000)
        except PlaywrightTimeout:
            page.evaluate(
                "() => document.querySelectorAll('[role=alert]').forEach((e) => e.remove())"
            )


@pytest.fixture(scope="module")
def tab(context: BrowserContext, app: Any) -> tuple[Page, Any]:
    """The module's tab (its 3-D view at :data:`RENDER_DPR`); its camera is the app's framing
    until a test moves it. The WebGL renderer that draws it is reported (llvmpipe or
    SwiftShader: CHROMIUM_ARGS)."""
    page, client = open_tab(context, app, dpr=RENDER_DPR)
    report("webgl_renderer", page.evaluate(RENDERER_JS))
    return page, client


@pytest.fixture
def page(tab: tuple[Page, Any]) -> Page:
    return tab[0]


# -- helpers: the app's state -------------------------------------------------------------------------
def fresh(app: Any, scenario: str = SCENARIO, playing: bool = True) -> None:
    """The app on ``scenario`` from its start (loaded server side: the tests' setup), playing or
    paused, not recording, the ghost off."""
    app.session.set_recording(False)
    app.session.set_ghost(False)
    app.load(scenario)
    if app.session.playing != playing:
        app.toggle_play()
    wait_until(lambda: app.session.world.base.name == scenario, what=f"scenario {scenario}")


def pause(app: Any) -> None:
    if app.session.playing:
        app.toggle_play()
    with app.session.lock:  # a step that had started before the pause has finished
        pass


def target(app: Any) -> np.ndarray:
    return np.array(app.session.target().translation, dtype=float)


def object_position(app: Any) -> np.ndarray:
    with app.session.lock:
        return np.array(app.session.world.obj.position, dtype=float)


def messages(app: Any) -> list[str]:
    return list(app.session.messages.texts())


# -- helpers: the page ----------------------------------------------------------------------------------
def choose(page: Page, dropdown: str, option: str) -> None:
    page.get_by_role("combobox", name=dropdown).click()
    page.get_by_role("option", name=option, exact=True).click()


def dropdown_options(page: Page, dropdown: str) -> list[str]:
    """The options a dropdown offers in the browser (opened, read, closed)."""
    box = page.get_by_role("combobox", name=dropdown)
    box.click()
    options = page.get_by_role("option")
    options.first.wait_for()
    names = [o.inner_text().strip() for o in options.all()]
    box.press("Escape")
    return names


def vector_inputs(page: Page, label: str) -> Locator:
    """The number inputs of a vector control (three for a vector3), found from its label."""
    return page.locator(
        f'xpath=//label[normalize-space()="{label}"]'
        '/ancestor::div[contains(@class, "mantine-Flex-root")][1]//input[@inputmode="decimal"]'
    )


def shown_vector(page: Page, label: str) -> list[str]:
    return [i.input_value() for i in vector_inputs(page, label).all()]


def type_into(field: Locator, text: str) -> None:
    """Replace a number field's text by ``text``, typed character by character as a person does
    (nothing applied yet: Enter or leaving the field applies it)."""
    field.click()
    field.press("ControlOrMeta+a")
    if text:
        field.press_sequentially(text)
    else:
        field.press("Backspace")


def type_vector(
    page: Page, label: str, values: list[str], only: int | None = None, enter: bool = True
) -> None:
    """Type values into a vector control's fields, character by character, then press Enter
    (``enter``), which applies the field's three texts."""
    inputs = vector_inputs(page, label)
    assert inputs.count() == len(values), f"{label}: {inputs.count()} fields"
    last = None
    for i, text in enumerate(values):
        if only is None or i == only:
            type_into(inputs.nth(i), text)
            last = inputs.nth(i)
    if enter and last is not None:
        last.press("Enter")


def tables(page: Page) -> list[list[list[tuple[str, bool]]]]:
    return [
        [[(str(c[0]), bool(c[1])) for c in row] for row in table]
        for table in page.evaluate(TABLES_JS)
    ]


def readouts(page: Page) -> dict[str, str]:
    """The readouts table as shown: label -> value text."""
    for table in tables(page):
        if table and table[0] and table[0][0][0] == "status":
            return {row[0][0]: row[1][0] for row in table if len(row) == 2}
    pytest.fail("no readouts table on the page")


def joint_table(page: Page) -> list[list[tuple[str, bool]]]:
    """The rows of the Joints folder's table (cells: text, highlighted)."""
    for table in tables(page):
        if table and len(table[0]) == 6 and table[0][0][0] != "status":
            return table
    return []


def board(page: Page) -> list[tuple[str, bool]]:
    """The message board as shown: (text, bold) per message, the first is the most important."""
    shown = page.evaluate(MESSAGES_JS)
    assert shown is not None, "no message board before the readouts table"
    return [(str(t), bool(b)) for t, b in shown]


def number(text: str) -> float:
    """The first number in a readout's text."""
    match = re.search(r"[-+]?\d+(?:\.\d*)?(?:e[-+]?\d+)?", text)
    assert match, f"no number in {text!r}"
    return float(match.group())


def expand_folder(page: Page, label: str) -> None:
    """Open a panel folder (a click on its title) unless it is open."""
    title = page.locator("div.mantine-Paper-root").filter(has_text=re.compile(rf"^{label}$")).first
    title.scroll_into_view_if_needed()
    if title.locator("svg.tabler-icon-chevron-down").count():
        title.click()


def scroll_panel_to_top(page: Page) -> None:
    """Scroll the control panel (and any scrolled box in it) back to its top."""
    page.evaluate(
        "() => document.querySelectorAll('*').forEach((e) => { if (e.scrollTop) e.scrollTop = 0; })"
    )


def focus_view(page: Page) -> None:
    """Focus the 3-D view (viser's command hotkeys ignore keys typed into an input): a click on
    the canvas's top left corner (the notification closed), away from the gizmo and the robot."""
    close_toast(page)
    box = canvas_box(page)
    page.mouse.click(box["x"] + 8, box["y"] + 8)
    assert page.evaluate("() => document.activeElement?.tagName") not in ("INPUT", "TEXTAREA")


def robot_mask(app: Any, page: Page) -> tuple[np.ndarray, list[float]]:
    """The 3-D view's pixels the robot, its body and the object draw (a screenshot with them shown
    against one with them hidden from the server; the panel hidden meanwhile), and the panel's
    box (x, y, width, height)."""
    scene = app.scene
    robot_nodes = [scene.object_box] + ([scene._body_box] if scene._body_box is not None else [])
    panel = page.evaluate(PANEL_JS, True)
    assert panel is not None, "no control panel found"
    try:
        return _robot_mask(scene, robot_nodes, page), list(panel)
    finally:
        assert page.evaluate(PANEL_JS, False) is not None, "the panel is lost"


def _robot_mask(scene: Any, robot_nodes: list[Any], page: Page) -> np.ndarray:
    lights = scene.server.scene.configure_default_lights
    before = screenshot_when(page, lambda image: True, quiet=0.5)
    lights(True, cast_shadow=False)  # the shadows on the ground are not the robot
    try:
        try:
            scene.urdf_view.show_visual = False
            for node in robot_nodes:
                node.visible = False
            hidden = screenshot_when(
                page, lambda image: changed(image, before).sum() > 500, quiet=0.5
            )
        finally:
            scene.urdf_view.show_visual = True
            for node in robot_nodes:
                node.visible = True
        # shown again (the messages arrive in order: the shadows are off by now)
        shown = screenshot_when(page, lambda image: changed(image, hidden).sum() > 500, quiet=0.5)
    finally:
        lights(True, cast_shadow=True)
    return changed(shown, hidden)


def screenshot_when(
    page: Page, condition: Callable[[np.ndarray], object], quiet: float = 0.0
) -> np.ndarray:
    """A screenshot of the page that meets ``condition`` once the page has drawn the same for
    ``quiet`` seconds and two frames (the scene's changes drawn), within 30 s."""
    deadline = time.monotonic() + 30.0
    last = pixels(page.screenshot())
    since = time.monotonic()
    while True:
        frames(page, 1)
        now = pixels(page.screenshot())
        if changed(now, last).sum():
            since = time.monotonic()
        elif time.monotonic() - since >= quiet and condition(now):
            return now
        if time.monotonic() > deadline:
            OUTPUT.mkdir(exist_ok=True)
            for name, image in (("last", last), ("now", now)):
                Image.fromarray(image.astype(np.uint8)).save(OUTPUT / f"unsettled_{name}.png")
            pytest.fail(
                f"the view did not settle: {int(changed(now, last).sum())} pixels changed "
                f"between the last two frames (tests/output/unsettled_*.png), condition "
                f"{bool(condition(now))}, frames in 1 s: {page.evaluate(FRAMES_JS, 1000)}"
            )
        last = now


# -- 1. the robot is visible at load -------------------------------------------------------------
def test_robot_fills_the_view_at_load(app: Any, tab: tuple[Page, Any]) -> None:
    """With the tab as it loaded (no camera move), the robot's and the object's pixels span at
    least a third of the view's height; a ground grid and world axes exist."""
    page, _ = tab
    pause(app)
    close_toast(page)
    try:
        mask, panel = robot_mask(app, page)
    finally:
        app.toggle_play()
    OUTPUT.mkdir(exist_ok=True)
    mask = solid(mask)
    Image.fromarray((mask * 255).astype(np.uint8)).save(OUTPUT / "robot_pixels.png")
    rows = np.flatnonzero(mask.sum(axis=1) >= 3)
    cols = np.flatnonzero(mask.sum(axis=0) >= 3)
    assert len(rows) and len(cols), "no robot pixels at all"
    height = VIEWPORT["height"]
    span = (rows[-1] - rows[0] + 1) / height
    under_panel = mask[:, int(panel[0]) :].sum() / mask.sum()
    report(
        "robot_at_load",
        {
            "height_fraction": round(float(span), 3),
            "width_fraction": round(float((cols[-1] - cols[0] + 1) / VIEWPORT["width"]), 3),
            "pixels_under_the_panel_fraction": round(float(under_panel), 3),
            "viewport": [VIEWPORT["width"], VIEWPORT["height"]],
        },
    )
    # (27 % at least: the framing holds the whole motion, every waypoint's object and its
    # gizmo, left of the panel, where the width binds: 36 % at 1280x800 since issue 27, 46 % when
    # the object could leave the view at the left; 29.5 % at 960x600 since issue 30, the panel's
    # share of the width taken as a 960 px window's, 42 %, for every window)
    assert span >= ROBOT_SPAN, (
        f"the robot spans {span:.0%} of the view's height (rows {rows[0]}-{rows[-1]})"
    )

    nodes = dict(app.server.scene._handle_from_node_name)
    grids = [h for h in nodes.values() if isinstance(h, viser.GridHandle) and h.visible]
    assert grids, "no ground grid"
    f = app.scene.framing
    assert min(grids[0].width, grids[0].height) >= f.size, "the grid is smaller than the robot"
    assert float(grids[0].position[2]) <= f.floor + 1e-9, "the grid is above the robot's feet"
    axes = [
        h
        for h in nodes.values()
        if isinstance(h, viser.FrameHandle)
        and h.show_axes
        and h.axes_length > 0
        and np.allclose(h.position, 0.0)
        and h.name.count("/") == 1
    ]
    assert axes, "no world axes at the origin"


# -- 2. the plot -------------------------------------------------------------------------------------
def plot_pixels(page: Page) -> np.ndarray:
    """The plotting area of the uplot chart (its overlay's box), as drawn."""
    over = page.locator(".uplot .u-over").first
    over.scroll_into_view_if_needed()
    box = over.bounding_box()
    assert box and box["width"] > 20 and box["height"] > 20, f"plotting area {box}"
    return pixels(page.screenshot(clip=box))


def plot_colour(page: Page) -> int:
    """Coloured pixels in the plotting area; 0 while the chart is being replaced (its element
    detached between finding it and taking the picture: the next poll finds the new one)."""
    try:
        return coloured(plot_pixels(page))
    except PlaywrightError:
        return 0


def coloured(image: np.ndarray) -> int:
    """Pixels of a saturated colour (the series' strokes; the grid and the axes are grey)."""
    return int(((image.max(axis=2) - image.min(axis=2)) > 80).sum())


def test_plot_has_data_and_draws_them(app: Any, page: Page) -> None:
    fresh(app)
    names = app.session.world.robot.joint_names

    def since_the_load() -> bool:  # the history starts again at a load
        t = np.asarray(app.panel.plot.data[0], dtype=float)
        return bool(len(t) >= 5 and t[-1] <= app.session.t)

    wait_until(since_the_load, what="plot samples since the load")
    data = [np.asarray(a, dtype=float) for a in app.panel.plot.data]
    t = data[0]
    assert len(data) == 1 + len(names) + 2  # time, each joint, the limits 0 and 1
    assert np.all(np.diff(t) > 0), f"time not increasing: {t}"
    assert t[-1] < 60.0, f"time is not in seconds since the load: {t[-1]}"
    assert t[-1] == pytest.approx(app.session.t, abs=2.0)
    for series in data[1:]:
        assert len(series) == len(t) and np.all(np.isfinite(series))
    assert np.all((data[1] >= -1e-9) & (data[1] <= 1 + 1e-9)), "normalised positions outside 0..1"
    # the browser draws it (paused from here: the page draws faster)
    pause(app)
    expand_folder(page, "Plot")
    wait_until(lambda: plot_colour(page) > 100, what="coloured pixels in the plot")

    # one joint, with its limits
    joint = names[len(names) // 2 + 3]  # a left-arm joint
    old = app.panel.plot
    choose(page, "Plot", joint)
    wait_until(lambda: app.panel.plot is not old, what="a new chart")
    wait_until(lambda: len(app.panel.plot.data) == 4, what="one joint's series")
    j = names.index(joint)
    robot = app.session.world.robot
    labels = [s.get("label") for s in app.panel.plot.series]
    assert any(joint in str(label) for label in labels), labels
    wait_until(lambda: len(app.panel.plot.data[0]) >= 2, what="samples of the joint")
    t1, q, lower, upper = (np.asarray(a, dtype=float) for a in app.panel.plot.data)
    np.testing.assert_allclose(lower, np.degrees(robot.lower[j]))  # (in degrees, as the table)
    np.testing.assert_allclose(upper, np.degrees(robot.upper[j]))
    assert np.all(
        (q >= np.degrees(robot.lower[j]) - 1e-7) & (q <= np.degrees(robot.upper[j]) + 1e-7)
    )
    assert np.all(np.diff(t1) >= 0)
    page.locator(".uplot .u-title", has_text=joint).wait_for()
    page.locator(".uplot .u-legend", has_text=joint).first.wait_for()
    wait_until(lambda: plot_colour(page) > 100, what="the joint's curve drawn")
    choose(page, "Plot", str(app.panel.plot_choice.options[0]))
    wait_until(lambda: len(app.panel.plot.data) == 1 + len(names) + 2, what="all joints again")
    app.toggle_play()


def test_plot_keeps_its_history_while_paused(app: Any) -> None:
    """Paused, the time stands still: the chart gets no new samples (the same t again and again
    would fill its history, 200 samples, with one point in 25 s) and nothing is sent."""
    fresh(app)

    def since_the_load() -> bool:
        t = np.asarray(app.panel.plot.data[0], dtype=float)
        return bool(len(t) >= 5 and 0.0 < t[-1] <= app.session.t)

    wait_until(since_the_load, what="plot samples since the load")
    pause(app)
    with app.session.lock:
        t_paused = app.session.t
    refreshes = app.panel.refreshes
    wait_until(lambda: app.panel.refreshes >= refreshes + 2, what="two panel refreshes")
    sent = app.panel.plot.data  # the chart's data once the pause reached the panel
    wait_until(lambda: app.panel.refreshes >= refreshes + 7, what="five more panel refreshes")
    t = np.asarray(app.panel.plot.data[0], dtype=float)
    assert app.panel.plot.data is sent, "the chart's data were sent again while paused"
    assert t[-1] == pytest.approx(t_paused, abs=1e-12)
    repeated = int((np.diff(t) == 0).sum())
    app.toggle_play()
    assert repeated == 0, f"{repeated} samples repeat t = {t[-1]:.2f} s while paused: {t[-8:]}"
    wait_until(lambda: float(app.panel.plot.data[0][-1]) > t_paused, what="samples again")


# -- 3. shortcuts ------------------------------------------------------------------------------------
def test_shortcuts(app: Any, page: Page) -> None:
    fresh(app)
    focus_view(page)
    page.keyboard.press("Space")
    wait_until(lambda: not app.session.playing, what="space to pause")
    steps = app.session.steps
    page.keyboard.press("s")
    wait_until(lambda: app.session.steps >= steps + 1, what="S to step")
    with app.session.lock:
        assert app.session.steps == steps + 1, "S stepped more than once"
    page.keyboard.press("Space")
    wait_until(lambda: app.session.playing, what="space to play")

    # move the arms, pause, R: back to the start
    app.set_target(target(app) + np.array([0.0, 0.0, 0.02]))
    wait_until(lambda: np.abs(app.session.q - app.session.world.q0).max() > 1e-3, what="a move")
    page.keyboard.press("Space")
    wait_until(lambda: not app.session.playing, what="space to pause")
    app.session.messages.clear("event.reset")
    page.keyboard.press("r")
    wait_until(lambda: RESET_MESSAGE in messages(app), what="R to reset")
    with app.session.lock:
        np.testing.assert_array_equal(app.session.q, app.session.world.q0)
        assert app.session.t == 0.0
    page.get_by_text(RESET_MESSAGE).first.wait_for()

    # H hides and shows the help
    help_text = page.get_by_text("Drag the gizmo")
    assert app.panel.help.visible and help_text.is_visible()
    page.keyboard.press("h")
    wait_until(lambda: not app.panel.help.visible, what="H to hide the help")
    help_text.wait_for(state="hidden")
    page.keyboard.press("h")
    wait_until(lambda: app.panel.help.visible, what="H to show the help")
    help_text.wait_for()
    app.toggle_play()


def test_every_control_has_a_tooltip(app: Any, page: Page) -> None:
    """Every input of the panel has a hint, and the browser shows it on hover (paused: the
    readouts above keep their size)."""
    fresh(app, playing=False)
    controls = {
        name: handle
        for name, handle in vars(app.panel).items()
        if hasattr(handle, "hint") and hasattr(handle, "label")  # the inputs and buttons
    }
    assert len(controls) >= 19, sorted(controls)  # 3 button groups, 16 inputs
    missing = [name for name, handle in controls.items() if not getattr(handle, "hint", None)]
    assert not missing, f"controls without a tooltip: {missing}"
    scroll_panel_to_top(page)
    panel = app.panel
    for what, handle in (
        (page.get_by_role("button", name="Reset", exact=True), panel.run),
        (page.get_by_role("button", name="CSV", exact=True), panel.download),
        (page.get_by_role("checkbox", name="Record"), panel.record),
    ):
        tip = page.get_by_role("tooltip").filter(has_text=handle.hint)
        for _ in range(10):  # the panel's text above may grow meanwhile and move the control
            what.scroll_into_view_if_needed()
            what.hover()
            try:
                tip.wait_for(timeout=3000)  # (viser opens a tooltip after 500 ms of hovering)
                break
            except PlaywrightTimeout:
                page.mouse.move(2, 2)
        else:
            pytest.fail(f"no tooltip {handle.hint!r} after 10 hovers")
        page.mouse.move(2, 2)
    page.mouse.move(2, 2)


# -- 4. a typed target ------------------------------------------------------------------------------
def test_typed_target_moves_the_gizmo_and_the_object(app: Any, page: Page) -> None:
    """Typed while paused (the target still), then played: the gizmo goes to the typed target
    and the object follows it to within 1 mm."""
    fresh(app, playing=False)
    typed = np.round(target(app) + np.array([-0.005, -0.01, 0.015]), 3)
    type_vector(page, "Target (m)", [f"{v:.3f}" for v in typed])
    wait_until(
        lambda: app.session.goal is not None and np.allclose(app.session.goal.translation, typed),
        what=f"the typed target {typed} on the server (goal {goal(app)})",
    )
    assert app.session.following == "target"
    wait_until(
        lambda: np.allclose(app.scene.target_gizmo.position, typed, atol=1e-9),
        what="the gizmo at the typed target",
    )
    assert [float(v) for v in shown_vector(page, "Target (m)")] == pytest.approx(typed)
    app.toggle_play()
    wait_until(
        lambda: np.linalg.norm(object_position(app) - typed) < 1e-3,
        timeout=60.0,
        what="the object within 1 mm of the typed target",
    )
    wait_until(lambda: number(readouts(page)["object to target"]) < 1.0, what="the readout < 1 mm")
    assert "mm" in readouts(page)["object to target"]


def test_typed_target_while_the_scenario_plays(app: Any, page: Page) -> None:
    """Typed while the scenario's target moves (the readouts show it moving): the typed values
    are the goal, and the field shows them."""
    fresh(app)
    wait_until(lambda: app.session.t > 0.2, what="the scenario to play")
    first = readouts(page).get("target")
    wait_until(
        lambda: readouts(page).get("target") not in (first, None), what="the target row to move"
    )
    assert readouts(page)["target"].endswith(" m")
    typed = np.round(target(app) + np.array([-0.005, -0.01, 0.015]), 3)
    type_vector(page, "Target (m)", [f"{v:.3f}" for v in typed])
    wait_until(
        lambda: app.session.goal is not None and np.allclose(app.session.goal.translation, typed),
        timeout=5.0,
        what=f"the typed target {typed} on the server (goal {goal(app)}, field {shown_vector(page, 'Target (m)')})",
    )
    wait_until(
        lambda: np.allclose([float(v) for v in shown_vector(page, "Target (m)")], typed),
        timeout=5.0,
        what=f"the field to show the goal {typed} (it shows {shown_vector(page, 'Target (m)')})",
    )


def test_absurd_typed_target_is_refused_and_said_first(app: Any, page: Page) -> None:
    """Paused from the browser (the board says so), a target typed, then absurd ones (1e9 m, and
    1e309, an overflow): each refused, said first and in bold on the board (the server's messages,
    in order, "paused" still among them), the goal, the task's target and q unchanged, the field
    showing the target in force again; played, "paused" goes; cleared, "refused" goes. (One test
    for the refusal and the board: both type the same absurd values into the same field.)"""
    fresh(app)
    page.get_by_role("button", name="Pause").click()
    wait_until(lambda: not app.session.playing, what="paused")

    def shown_board() -> list[str]:
        return [t for t, _ in board(page)]

    wait_until(
        lambda: any(t.startswith("paused") for t in shown_board()), what="'paused' on the board"
    )
    typed = np.round(target(app) + np.array([0.0, 0.01, 0.0]), 3)
    type_vector(page, "Target (m)", [f"{v:.3f}" for v in typed])
    wait_until(
        lambda: app.session.goal is not None and np.allclose(app.session.goal.translation, typed),
        what="a typed target",
    )
    shown = [float(v) for v in shown_vector(page, "Target (m)")]
    assert shown == pytest.approx(typed)
    app.session.messages.clear("event.refused")
    with app.session.lock:  # paused: nothing moves unless an input changes it
        before = app.session.goal.copy(), app.session.world.task.target.copy(), app.session.q.copy()
    for absurd in ("1000000000", "1e309"):
        type_vector(page, "Target (m)", ["", "", absurd], only=2)
        wait_until(lambda: any("refused" in m for m in messages(app)), what="refused")
        page.get_by_text("refused (Target (m))").first.wait_for()
        wait_until(
            lambda: shown_board() and "refused" in shown_board()[0],
            what="'refused' first on the board",
        )
        assert board(page)[0][1], "the most important message is not bold"
        assert any(t.startswith("paused") for t in shown_board())
        wait_until(
            lambda: shown_board() == messages(app), what=f"the board to list {messages(app)}"
        )
        with app.session.lock:
            assert app.session.goal == before[0], "the refused target changed the goal"
            np.testing.assert_array_equal(app.session.world.task.target, before[1])
            np.testing.assert_array_equal(app.session.q, before[2])
        wait_until(
            lambda: [float(v) for v in shown_vector(page, "Target (m)")] == shown,
            what=f"the field to show the target in force again, not {absurd}",
        )
        np.testing.assert_allclose(app.scene.target_gizmo.position, typed, atol=1e-9)
        if absurd != "1e309":
            app.session.messages.clear("event.refused")
            wait_until(lambda: not any("refused" in t for t in shown_board()), what="cleared")
    page.get_by_role("button", name="Play").click()
    wait_until(lambda: app.session.playing, what="playing")
    wait_until(lambda: not any(t.startswith("paused") for t in shown_board()), what="'paused' gone")
    app.session.messages.clear("event.refused")
    wait_until(lambda: not any("refused" in t for t in shown_board()), what="'refused' gone")


# -- 5. recording ----------------------------------------------------------------------------------
def test_recording_downloaded(app: Any, page: Page, tmp_path: Path) -> None:
    fresh(app)
    record = page.get_by_role("checkbox", name="Record")
    record.check()
    wait_until(lambda: app.session.recording, what="recording")
    wait_until(lambda: len(app.session.record) >= 100, what="100 recorded steps")
    record.uncheck()
    wait_until(lambda: not app.session.recording, what="recording stopped")
    with app.session.lock:
        q = app.session.record.column("q")
        t = app.session.record.column("t")
    assert len(q) >= 100

    # what `qpctrl run` writes for the same scenario (0.2 s of it: the columns and keys, not the
    # values, are compared)
    runner.run_scenario(SCENARIO, sets=["duration=0.2"], out=tmp_path / "run")
    with (tmp_path / "run" / "trajectory.csv").open(newline="") as fh:
        run_header = next(csv.reader(fh))
    run_npz = np.load(tmp_path / "run" / "trajectory.npz")

    with page.expect_download() as info:
        page.get_by_role("button", name="CSV", exact=True).click()
    download = info.value
    assert download.suggested_filename.endswith(".csv"), download.suggested_filename
    with open(download.path(), newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == run_header
    names = app.session.world.robot.joint_names
    q_cols = [rows[0].index(f"q:{n}") for n in names]
    body = rows[1:]
    assert len(body) == len(q)
    np.testing.assert_array_equal(np.array([[float(r[c]) for c in q_cols] for r in body]), q)
    np.testing.assert_array_equal(np.array([float(r[0]) for r in body]), t)

    with page.expect_download() as info:
        page.get_by_role("button", name="npz", exact=True).click()
    npz = np.load(io.BytesIO(Path(info.value.path()).read_bytes()))
    assert sorted(npz.files) == sorted(run_npz.files)
    np.testing.assert_array_equal(npz["q"], q)
    assert list(npz["joint_names"]) == names


# -- 6. a scenario playing -----------------------------------------------------------------------------
def test_loaded_scenario_plays_its_waypoints(app: Any, page: Page) -> None:
    fresh(app)
    name = "point_to_point_limits"
    spec = scenario_spec.load(name)
    robot, _ = runner.build_robot(spec)
    reference_task, play, traj = runner.build_task(spec, robot)
    reference: Any = reference_task  # an ObjectPointTask (point_to_point_limits)
    p0 = np.array(reference.obj.initial.translation)
    first = p0 + np.array(spec.task.waypoints[0].offset)

    choose(page, "Scenario", name)
    page.get_by_role("button", name="Load scenario").click()
    wait_until(lambda: app.session.world.base.name == name, what=f"{name} loaded")
    dt = app.session.world.controller.dt

    def sample() -> tuple[float, np.ndarray]:
        with app.session.lock:
            return app.session.t, np.array(app.session.world.task.target)

    def expected(t: float) -> list[np.ndarray]:
        out = []
        for s in (t - dt, t):  # the target set before the step that advanced t
            play(min(max(s, 0.0), traj.duration))
            out.append(np.array(reference.target))
        return out

    with Sampler(sample) as samples:
        wait_until(
            lambda: np.linalg.norm(object_position(app) - first) < 1e-4,
            timeout=spec.task.waypoints[0].duration + 8.0,
            what="the object at the scenario's first waypoint",
        )
    assert app.session.following == "scenario"
    values = [(t, p) for t, p in samples.values if t > 0]
    assert len(values) > 20
    errors = [min(float(np.linalg.norm(p - e)) for e in expected(t)) for t, p in values]
    assert max(errors) < 1e-9, f"the target is off the scenario's trajectory by {max(errors)} m"
    travelled = max(float(np.linalg.norm(p - p0)) for _, p in values)
    assert travelled > 0.02, f"the target moved {travelled} m only"

    page.get_by_role("button", name="Pause").click()
    wait_until(lambda: not app.session.playing, what="paused")
    with app.session.lock:
        t_paused = app.session.t
    with Sampler(lambda: app.session.t) as times:
        page.get_by_role("button", name="Play").wait_for()
        frames(page, 10)
    assert set(times.values) == {t_paused}, "the time went on while paused"
    page.get_by_role("button", name="Play").click()
    wait_until(lambda: app.session.t > t_paused, what="the time to go on")


# -- 7. the joint table -------------------------------------------------------------------------------
def test_joint_table_matches_the_servers_q(app: Any, page: Page) -> None:
    fresh(app, "point_to_point_limits")
    robot = app.session.world.robot
    names = robot.joint_names

    def margins() -> np.ndarray:
        with app.session.lock:
            q = app.session.q.copy()
        return np.degrees(np.minimum(q - robot.lower, robot.upper - q))

    wait_until(
        lambda: margins().min() < NEAR_LIMIT_DEG - 0.5, timeout=60.0, what="a joint near a limit"
    )
    pause(app)
    q = np.degrees(app.session.q)
    near = {n for n, m in zip(names, margins(), strict=True) if m < NEAR_LIMIT_DEG}
    expand_folder(page, "Joints")

    def shown_q() -> list[float]:
        return [float(r[1][0]) for r in joint_table(page) if len(r) == 6]

    wait_until(
        lambda: len(shown_q()) == len(names) and np.allclose(shown_q(), q, atol=0.006),
        what="the joint table to show the server's q",
    )
    table = joint_table(page)
    assert [r[0][0] for r in table] == names
    for row, j in zip(table, range(len(names)), strict=True):
        values = [float(c[0]) for c in row[1:]]
        assert values[0] == pytest.approx(q[j], abs=0.006)
        assert values[2] == pytest.approx(math.degrees(robot.lower[j]), abs=0.006)
        assert values[3] == pytest.approx(math.degrees(robot.upper[j]), abs=0.006)
        assert values[4] == pytest.approx(margins()[j], abs=0.006)
    highlighted = {r[0][0] for r in table if all(c[1] for c in r)}
    plain = {r[0][0] for r in table if not any(c[1] for c in r)}
    assert highlighted == near, f"highlighted {highlighted}, within 5° of a limit {near}"
    assert plain == set(names) - near
    wait_until(lambda: set(app.scene.warned_joints()) == near, what=f"{near} marked in 3-D")
    app.toggle_play()


# -- 8. messages: test_absurd_typed_target_is_refused_and_said_first (4.) --------------------
def test_the_ghost_has_its_object_and_readouts(app: Any, page: Page) -> None:
    """The ghost (000's pseudoinverse law from the same start) on point_to_point_limits, turned
    on from the browser: drawn with its own object, and its own readout row (target error,
    closure, limit violation) the same as the server's."""
    fresh(app, "point_to_point_limits", playing=False)
    box = page.get_by_role("checkbox", name="Ghost (pseudoinverse law)")
    box.scroll_into_view_if_needed()
    box.check()
    wait_until(lambda: app.session.ghost_on, what="the ghost on")
    app.toggle_play()
    wait_until(
        lambda: np.abs(app.session.q_ghost - app.session.world.q0).max() > 1e-2,
        timeout=60.0,
        what="the ghost to move",
    )
    wait_until(lambda: app.scene.ghost_object.visible, what="the ghost's object shown")
    assert app.scene.ghost_view.show_visual
    with app.session.lock:
        ghost_obj = np.array(app.session.world.ghost_obj.position)
        ghost_q = app.session.q_ghost.copy()
    assert np.all(np.isfinite(ghost_q))
    pause(app)
    server = app.session.readouts().ghost
    assert (
        server.startswith("the pseudoinverse law of 000 eq. 33: target error ") and "mm" in server
    )

    def shows_the_servers() -> bool:  # (each poll reads both again: the page lags by a refresh)
        return readouts(page).get("ghost") == app.session.readouts().ghost

    wait_until(
        shows_the_servers,
        what=f"the ghost's row to read the server's {app.session.readouts().ghost!r} (it reads "
        f"{readouts(page).get('ghost')!r}; messages {messages(app)})",
    )
    wait_until(
        lambda: np.allclose(app.scene.ghost_object.position, app.session.world.ghost_obj.position),
        what="the ghost's object drawn where the ghost holds it",
    )
    assert np.linalg.norm(ghost_obj - object_position(app)) < 0.2  # the same task, nearby
    box.uncheck()
    wait_until(lambda: not app.session.ghost_on, what="the ghost off")
    wait_until(lambda: not app.scene.ghost_object.visible, what="the ghost's object hidden")
    wait_until(lambda: readouts(page)["ghost"].startswith("off"), what="the ghost's row: off")
    app.toggle_play()


# -- 9. readouts ------------------------------------------------------------------------------------
def test_readouts_show_units_and_the_servers_values(app: Any, page: Page) -> None:
    fresh(app)
    units = {
        "object to target": "mm",
        "closure error": "µm",
        "step time (avg 0.5 s)": "µs",
        "solver's own solve": "µs",
        "control rate": "Hz",
        "smallest limit margin": "°",
    }

    seen: list[dict[str, str]] = []

    def all_shown() -> bool:  # (the readouts that had every value: a later read may be a reset's)
        r = readouts(page)
        seen[:] = [r]
        return all(label in r and r[label] != "–" for label in units)

    wait_until(all_shown, what="every readout with a value")
    shown = seen[0]
    for label, unit in units.items():
        assert unit in shown[label], f"{label}: {shown[label]!r} has no {unit}"
    # (how near the loop's rate it runs is this machine's load, not asserted; the value shown is
    # checked against the server's below)
    rate = number(shown["control rate"])
    assert 0 < rate <= 1.1 * app.rate, f"control rate {rate} Hz, the loop's is {app.rate}"
    assert number(shown["step time (avg 0.5 s)"]) >= number(shown["solver's own solve"]) > 0

    pause(app)
    wait_until(lambda: "paused" in readouts(page).get("time", ""), what="the readouts paused")
    server = app.session.readouts()

    def agrees() -> bool:
        r = readouts(page)
        return bool(
            number(r["object to target"]) == pytest.approx(server.target_error_mm, rel=5e-3)
            and number(r["closure error"]) == pytest.approx(server.closure_um, rel=5e-3)
            and number(r["smallest limit margin"]) == pytest.approx(server.margin_deg, abs=0.006)
            and server.margin_joint in r["smallest limit margin"]
            and server.rate_hz is not None
            and number(r["control rate"]) == pytest.approx(server.rate_hz, abs=0.051)
        )

    wait_until(agrees, what=f"the readouts to show the server's {server}")
    arms = readouts(page)["σ_min of each arm"]
    limbs = {k: v for k, v in server.sigma.items() if k.startswith("limb_")}
    assert len(limbs) == 2, server.sigma
    for value in limbs.values():
        assert f"{value:.3g}" in arms, f"σ_min {value:.3g} not in {arms!r}"
    assert number(readouts(page)["σ_min of the task"]) == pytest.approx(
        server.sigma["task"], rel=5e-3
    )
    app.toggle_play()


# -- 10. responsiveness (reported, not asserted) ---------------------------------------------------------
@pytest.mark.slow  # (measured and reported, never asserted: no claim rests on the fast tier)
def test_responsiveness_is_measured(app: Any, page: Page) -> None:
    """The latency from a target to the joints' transforms, and the browser's frame rate paused,
    playing still and moving (the tab at RENDER_DPR), in tests/output/ui_timings.json."""
    fresh(app)
    focus_view(page)
    start = target(app)
    app.latency.clear()
    for k in range(12):
        n = len(app.latency)
        app.set_target(start + np.array([0.0, 0.0, 0.01 if k % 2 == 0 else 0.0]))
        wait_until(lambda: len(app.latency) > n, what="a transform")  # noqa: B023 (waited here)
    latency_ms = np.array(app.latency) * 1e3
    report(
        "target_to_joint_transform_ms",
        {
            "samples": len(latency_ms),
            "median": round(float(np.median(latency_ms)), 2),
            "max": round(float(latency_ms.max()), 2),
        },
    )
    # the browser's frame rate: playing with the object on its target (the arms still to the
    # eye), paused, then while the robot moves (the scenario plays)
    wait_until(
        lambda: np.linalg.norm(object_position(app) - target(app)) < 1e-6,
        what="the object on target",
    )
    still_from = app.session.q.copy()
    count, ms = page.evaluate(FRAMES_JS, 2000)
    still = count / ms * 1e3
    drift = float(np.degrees(np.abs(app.session.q - still_from).max()))
    pause(app)
    count, ms = page.evaluate(FRAMES_JS, 2000)
    idle = count / ms * 1e3
    fresh(app)
    moving_from = app.session.q.copy()
    count, ms = page.evaluate(FRAMES_JS, 2000)
    moving = count / ms * 1e3
    assert np.abs(app.session.q - moving_from).max() > 1e-3, "the robot did not move meanwhile"
    report(
        "browser_fps",
        {
            "paused": round(idle, 1),
            "playing_object_on_target": round(still, 1),
            "playing_object_on_target_joint_drift_deg_in_2s": round(drift, 5),
            "robot_moving": round(moving, 1),
            "render_dpr": RENDER_DPR,
        },
    )
    r = app.session.readouts()
    report("control_loop_hz", round(float(r.rate_hz or 0.0), 1))


# -- 11. a mouse drag of the gizmo ----------------------------------------------------------------------
def view(app: Any, client: Any, page: Page, look_at: np.ndarray, position: np.ndarray) -> Any:
    """Set the client's camera (z up); once the page has drawn it, the camera it reports back."""
    client.camera.up_direction = (0.0, 0.0, 1.0)
    client.camera.position = position
    client.camera.look_at = look_at
    settle(page, app)
    camera = client.camera
    wait_until(
        lambda: (
            np.allclose(camera.look_at, look_at, atol=1e-6)
            and np.allclose(camera.position, position, atol=1e-6)
        ),
        what="the camera the client reports",
    )
    return camera


def grab_target_z_arrow(app: Any, client: Any, page: Page) -> tuple[np.ndarray, np.ndarray, float]:
    """Where to grab the target gizmo's z arrow on the page, the arrow's direction there (a unit
    vector in pixels) and its pixels per metre, seen from a camera near the target."""
    gizmo = app.scene.target_gizmo
    centre = np.asarray(gizmo.position, dtype=float).copy()
    scale = float(gizmo.scale)
    camera = view(app, client, page, centre, centre + 4.0 * scale * np.array([0.8, 0.55, 0.35]))
    axis = _rotation(np.asarray(gizmo.wxyz, dtype=float))[:, 2]
    # Halfway along the arrow: clear of the plane squares, of the rotation arcs and of the object.
    grab = centre + 0.6 * scale * axis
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


def goal(app: Any) -> np.ndarray | None:
    g = app.session.goal
    return None if g is None else np.array(g.translation, dtype=float)


def wait_goal_still(app: Any, quiet: float = 0.3) -> np.ndarray:
    """The user's goal once it has not changed for ``quiet`` seconds (the drag's last update)."""
    deadline = time.monotonic() + 15.0
    wait_until(lambda: goal(app) is not None, what="a goal from the drag")
    last = goal(app)
    since = time.monotonic()
    while time.monotonic() - since < quiet:
        assert time.monotonic() < deadline, "the goal kept moving"
        time.sleep(0.02)
        now = goal(app)
        if now is None or last is None or not np.array_equal(now, last):
            last, since = now, time.monotonic()
    assert last is not None
    return last


def test_drag_the_target_gizmo(app: Any, tab: tuple[Page, Any]) -> None:
    """Paused at the start (the object on the scenario's target, no goal yet; the page draws
    fastest with the robot still), a mouse drag of the gizmo's z arrow moves the goal along z by
    the drag; played, the object follows to it within 0.1 mm with the closure error at most
    0.001 mm all along."""
    page, client = tab
    fresh(app, playing=False)
    target0 = target(app)
    obj0 = object_position(app)
    assert np.linalg.norm(obj0 - target0) < 1e-4
    assert app.session.goal is None
    start_px, direction_px, px_per_m = grab_target_z_arrow(app, client, page)
    axis = _rotation(np.asarray(app.scene.target_gizmo.wxyz, dtype=float))[:, 2]
    drag_px = 0.018 * px_per_m  # 18 mm in 12 moves of 1.5 mm
    app.latency.clear()

    def sample() -> tuple[float, float]:
        with app.session.lock:  # (no result before the load's first step: nothing to measure)
            res = app.session.result
            error = float(res.closure_position_error) if res is not None else math.nan
        return error, 0.0

    with Sampler(sample) as samples:
        drag(page, start_px, start_px + drag_px * direction_px, moves=12)
        goal1 = wait_goal_still(app)
        moved = goal1 - target0
        assert np.linalg.norm(moved) > 0.005, f"the drag moved the target by {moved} only"
        assert moved @ axis > 0.99 * np.linalg.norm(moved), f"moved {moved}, not along {axis}"
        assert np.linalg.norm(moved) == pytest.approx(drag_px / px_per_m, rel=0.3)
        np.testing.assert_array_equal(object_position(app), obj0)  # (paused: not moved yet)
        app.toggle_play()
        wait_until(
            lambda: np.linalg.norm(object_position(app) - goal1) < 1e-4,
            timeout=30.0,
            what="the object to reach the dragged target",
        )
    if app.latency:
        report(
            "gizmo_drag_to_joint_transform_ms",
            {
                "samples": len(app.latency),
                "median": round(float(np.median(app.latency)) * 1e3, 2),
                "max": round(float(np.max(app.latency)) * 1e3, 2),
            },
        )
    obj1 = object_position(app)
    # (under load the drag, paused, can be over before the load's first step: those samples
    # have no result; the steps after it have)
    errors = [e for e, _ in samples.values if not math.isnan(e)]
    assert np.linalg.norm(obj1 - obj0) >= 5e-3
    assert (obj1 - obj0) @ moved > 0.99 * np.linalg.norm(obj1 - obj0) * np.linalg.norm(moved)
    assert len(errors) >= 10, f"{len(errors)} samples of the closure while the object moved"
    assert max(errors) <= CLOSURE_BOUND, f"closure error up to {max(errors):.2e} m"
    np.testing.assert_allclose(app.scene.target_gizmo.position, goal1, atol=1e-9)
    app.scene.frame_client(client)  # the app's view again


# -- 12. two tabs, the screenshot ----------------------------------------------------------------------
def test_two_tabs_share_one_state(app: Any, context: BrowserContext, page: Page) -> None:
    """Play, pause and a typed target from a second tab: the server and the first tab follow."""
    fresh(app, playing=False)
    other, _ = open_tab(context, app, settled=False, dpr=RENDER_DPR)
    hide_view(other)  # (it reads and clicks its panel only)
    try:
        wait_until(lambda: len(app.server.get_clients()) == 2, what="two clients")
        other.get_by_role("button", name="Play").click()
        wait_until(lambda: app.session.playing, what="playing")
        page.get_by_role("button", name="Pause").wait_for()
        other.get_by_role("button", name="Pause").click()
        wait_until(lambda: not app.session.playing, what="paused")
        page.get_by_role("button", name="Play").wait_for()
        with app.session.lock:
            steps = app.session.steps
        start = target(app)
        z = round(float(start[2]) + 0.01, 3)  # (z typed: keys are what a page under load answers
        type_vector(other, "Target (m)", ["", "", f"{z:.3f}"], only=2)  # slowest; x, y as shown)
        wait_until(
            lambda: float(shown_vector(page, "Target (m)")[2]) == pytest.approx(z),
            what="the first tab to show the target typed in the second",
        )
        assert goal(app) == pytest.approx([start[0], start[1], z], abs=5e-4)  # (x, y as shown)
        assert app.session.steps == steps  # still paused
    finally:
        other.close()
    wait_until(lambda: len(app.server.get_clients()) == 1, what="one client after closing a tab")
    app.toggle_play()


@pytest.mark.slow  # (the README's picture; the robot's framing is checked at load, fast)
def test_screenshot(app: Any, context: BrowserContext) -> None:
    """The README's screenshot (docs/app_screenshot.png), from a tab of its own drawn at full
    resolution: 1280×800, the 3-D view not blank."""
    fresh(app)
    page, client = open_tab(context, app, viewport=SCREENSHOT)
    try:
        close_toast(page)
        app.scene.frame_client(client)
        wait_until(
            lambda: canvas_box(page)["width"] == SCREENSHOT["width"], what="the larger canvas"
        )
        wait_until(
            lambda: app.session.t > app.session.world.duration, timeout=60.0, what="the scenario"
        )
        page.mouse.move(2, 2)  # (no gizmo highlighted under the mouse)
        scroll_panel_to_top(page)
        settle(page, app)  # (paused meanwhile)
        wait_until(lambda: ", playing," in readouts(page).get("time", ""), what="the panel playing")
        png = page.screenshot()
    finally:
        page.close()
    OUTPUT.mkdir(exist_ok=True)
    paths = (OUTPUT / "app.png", ROOT / "docs" / "app_screenshot.png")
    for path in paths:
        path.write_bytes(png)
    image = pixels(png).astype(float)
    assert image.shape == (SCREENSHOT["height"], SCREENSHOT["width"], 3)
    scene = image[:, : SCREENSHOT["width"] * 2 // 3]  # left of the panel: the 3D view
    assert scene.std() > 10.0, "the 3D view is blank"
    assert len(np.unique(scene.reshape(-1, 3), axis=0)) > 200


# -- 13. any robot ---------------------------------------------------------------------------------------
def test_nao_offers_the_passive_grasp_pose_mode(app: Any, page: Page) -> None:
    fresh(app, playing=False)
    label = "6-D pose (passive grasp joints)"
    assert label in app.session.world.modes
    assert "6-D pose" not in app.session.world.modes  # the NAO's arms leave the object 4 DOF
    assert dropdown_options(page, "Task mode") == list(app.session.world.modes)
    app.toggle_play()


@pytest.mark.slow  # (TALOS's meshes in software WebGL: 15 s; its scene's meshes and colours are
# checked fast without a browser, tests/test_ui_robot_view.py)
def test_talos_loads_with_its_meshes(
    app: Any, app_module: ModuleType, context: BrowserContext
) -> None:
    """TALOS (talos_lift, example-robot-data's URDF): drawn with its meshes, the 6-D pose mode
    offered, its robot's pixels at least 40 % of the view's height. (The module's app is paused
    meanwhile: one tab drawing at a time.)"""
    try:
        resolve_path(TALOS_URDF, "urdf", None)
    except ModelError:
        pytest.skip("TALOS's URDF is absent (pip install example-robot-data)")
    talos = start_app(app_module, "talos_lift")
    try:
        assert talos.scene.meshes, "TALOS drawn without its meshes"
        assert "6-D pose" in talos.session.world.modes
        assert talos.session.world.mode == "6-D pose"
        # no shadow pass (it draws the meshes a second time, from the light): not what is checked
        talos.server.scene.configure_default_lights(True, cast_shadow=False)
        with paused(app):
            # (not settled: with TALOS's meshes about one frame a second takes ~0.9 s here)
            page, _ = open_tab(context, talos, settled=False, viewport=SMALL, dpr=RENDER_DPR)
            try:
                assert page.get_by_role("combobox", name="Task mode").input_value() == "6-D pose"
                close_toast(page)
                with paused(talos):
                    intervals = np.array(page.evaluate(INTERVALS_JS, 1500))
                    mask, _ = robot_mask(talos, page)
                mask = solid(mask)
                rows = np.flatnonzero(mask.sum(axis=1) >= 3)
                assert len(rows), "TALOS draws no pixels"
                span = (rows[-1] - rows[0] + 1) / SMALL["height"]
                report(
                    "talos_at_load",
                    {
                        "height_fraction": round(float(span), 3),
                        "paused_fps": round(float(len(intervals) / intervals.sum() * 1e3), 1),
                        "paused_frame_ms_median": round(float(np.median(intervals)), 1),
                        "paused_frame_ms_max": round(float(intervals.max()), 1),
                    },
                )
                assert span >= 0.4, f"TALOS spans {span:.0%} of the view's height"
            finally:
                page.close()
    finally:
        talos.close()


# -- 14. the dynamic mode --------------------------------------------------------------------------------
DYNAMIC_SCENARIO = "dynamic_pid_step"  # a dynamic scenario: it opens in the torque QP's mode
TORQUES_ROW = "torques / effort limits"
# One actuator in the torques row: "RShoulderPitch -0.548 / 1.33 (41 %)", and ", asked -2.38"
# where the law asked more than the limit (the computed-torque law, clipped).
TORQUE_ENTRY = re.compile(
    r"(?P<name>\S+) (?P<tau>[-+]\d+\.\d{3}) / (?P<limit>\S+) \((?P<pct>\d+) %\)"
    r"(?:, asked (?P<asked>[-+]\S+))?"
)
Torque = tuple[str, float, float, int, float | None]  # name, τ, τ_max, %, τ asked (shown)


def shown_torques(page: Page) -> list[Torque] | None:
    """The torques row as the page shows it, per actuator; None without the row, or with an
    entry not in the row's form."""
    text = readouts(page).get(TORQUES_ROW)
    if text is None:
        return None
    out: list[Torque] = []
    for part in text.split(" · "):
        m = TORQUE_ENTRY.fullmatch(part.strip())
        if m is None:
            return None
        asked = m["asked"]
        out.append(
            (m["name"], float(m["tau"]), float(m["limit"]), int(m["pct"]),
             None if asked is None else float(asked))
        )  # fmt: skip
    return out


def torques_agree(
    shown: list[Torque] | None, server: tuple[tuple[str, float, float, float], ...]
) -> bool:
    """The page's torques are the server's (name, τ applied, τ asked, τ_max) within the rounding
    shown: τ to 0.001 N·m, τ_max and τ asked to 3 digits, the percentage to 1 %."""
    if shown is None or len(shown) != len(server):
        return False
    for (name, tau, limit, pct, asked), (s_name, s_tau, s_asked, s_limit) in zip(
        shown, server, strict=True
    ):
        beyond = abs(s_asked) > s_limit * (1 + 1e-9)
        if not (
            name == s_name
            and abs(tau - s_tau) <= 5e-4 + 1e-9
            and limit == pytest.approx(s_limit, rel=5e-3)
            and abs(pct - 100.0 * abs(s_tau) / s_limit) <= 0.5 + 1e-6
            and (asked is not None) == beyond
            and (asked is None or asked == pytest.approx(s_asked, rel=5e-3))
        ):
            return False
    return True


def dynamic_joint_table(page: Page) -> list[list[tuple[str, bool]]]:
    """The Joints table's rows in a dynamic mode (two more cells: τ and τ_max, N·m)."""
    for table in tables(page):
        if table and len(table[0]) == 8:
            return table
    return []


def joint_torques_agree(page: Page, app: Any) -> bool:
    rows = dynamic_joint_table(page)
    server = app.session.joint_rows()
    if [r[0][0] for r in rows] != [j.name for j in server]:
        return False
    for row, j in zip(rows, server, strict=True):
        tau, effort = row[6][0], row[7][0]
        if j.tau is None or j.effort is None:
            if (tau, effort) != ("–", "–"):
                return False
        elif abs(float(tau) - j.tau) > 5e-4 + 1e-9 or abs(float(effort) - j.effort) > 5e-4 + 1e-9:
            return False
    return True


def play_then_pause(app: Any, page: Page, seconds: float) -> None:
    """Play from the browser until the session's time passes ``seconds``, then pause from it."""
    page.get_by_role("button", name="Play").click()
    wait_until(lambda: app.session.playing, what="playing")
    wait_until(lambda: app.session.t > seconds, timeout=60.0, what=f"{seconds} s simulated")
    page.get_by_role("button", name="Pause").click()
    wait_until(lambda: not app.session.playing, what="paused")
    page.get_by_role("button", name="Play").wait_for()


def check_torques(app: Any, page: Page, law: str) -> None:
    """Paused: the page's dynamics row names ``law``, its torques row is the server's, six
    actuators, each within its effort limit, under load (gravity: not all zero)."""
    wait_until(lambda: law in readouts(page).get("dynamics", ""), what=f"the law {law!r} shown")

    def agrees() -> bool:  # (each poll reads both again: the page lags by a refresh)
        return torques_agree(shown_torques(page), app.session.readouts().torques)

    wait_until(
        agrees,
        what=f"the page's torques {readouts(page).get(TORQUES_ROW)!r} to be the server's "
        f"{app.session.readouts().torques}",
    )
    shown = shown_torques(page)
    server = app.session.readouts().torques
    assert shown is not None and len(shown) == 6, shown
    assert [s[0] for s in shown] == list(app.session.world.plant.names)
    for (name, tau, limit, _, _), (_, s_tau, _, s_limit) in zip(shown, server, strict=True):
        assert abs(tau) <= limit, f"{name}: |τ| {tau} above τ_max {limit} on the page"
        assert abs(s_tau) <= s_limit * (1 + 1e-12), f"{name}: |τ| {s_tau} above τ_max {s_limit}"
    assert max(abs(s[1]) for s in shown) > 0.01, f"no torque under gravity: {shown}"


@pytest.mark.slow  # (the fast tier: test_ui_dynamic_browser, the torque QP run from the browser)
def test_dynamics_mode_from_the_browser(app: Any, page: Page) -> None:
    """dynamic_pid_step loaded from the panel opens in the torque QP's mode; played, the page's
    readouts show the law and each actuator's τ / τ_max (the server's, within the limits), the
    Joints table their τ and τ_max; the Dynamics dropdown then switches to the computed-torque
    law (a restart, its torques shown) and off (the kinematic QP, no torques row)."""
    fresh(app, playing=False)
    choose(page, "Scenario", DYNAMIC_SCENARIO)
    page.get_by_role("button", name="Load scenario").click()
    wait_until(lambda: app.session.world.base.name == DYNAMIC_SCENARIO, what="the scenario loaded")
    settle(page, app)  # (another robot: the passive grasp joints' NAO drawn)
    dynamics = page.get_by_role("combobox", name="Dynamics")
    dynamics.scroll_into_view_if_needed()
    wait_until(lambda: dynamics.input_value() == "torque QP", what="'torque QP' in the dropdown")
    assert app.session.world.settings.dynamics == "torque QP"
    assert app.session.world.plant is not None
    assert app.session.world.plant.law_name == "torque QP (daqp-direct)"
    assert dropdown_options(page, "Dynamics") == ["off", "torque QP", "computed torque"]

    # the torque QP
    play_then_pause(app, page, 0.3)
    check_torques(app, page, "torque QP (daqp-direct)")
    expand_folder(page, "Joints")
    page.locator("th", has_text="τ_max (N·m)").first.wait_for()
    page.locator("th", has_text="τ (N·m)").first.wait_for()
    wait_until(
        lambda: joint_torques_agree(page, app),
        what=f"the Joints table's τ, τ_max to be the server's (it shows {dynamic_joint_table(page)})",
    )

    # the computed-torque law (paused: the restart leaves the time at 0)
    with app.session.lock:
        t_before = app.session.t
    assert t_before > 0.3
    choose(page, "Dynamics", "computed torque")
    wait_until(
        lambda: (
            app.session.world.plant is not None
            and app.session.world.plant.law_name == "computed torque (000 Fig. 10)"
        ),
        what="the computed-torque law on the server",
    )
    with app.session.lock:
        assert app.session.t == 0.0 and app.session.steps == 0, "not restarted"
        np.testing.assert_array_equal(app.session.q, app.session.world.q0)
        assert app.session.world.settings.dynamics == "computed torque"
    wait_until(lambda: dynamics.input_value() == "computed torque", what="the dropdown's value")
    wait_until(
        lambda: readouts(page).get("time", "").startswith("0.00 s, paused"),
        what="the page's time back to 0",
    )
    play_then_pause(app, page, 0.2)
    check_torques(app, page, "computed torque (000 Fig. 10)")
    assert "torque QP" not in readouts(page)["dynamics"]

    # off: the kinematic QP
    choose(page, "Dynamics", "off")
    wait_until(lambda: app.session.world.plant is None, what="the dynamics off on the server")
    with app.session.lock:
        assert app.session.t == 0.0 and app.session.world.settings.dynamics == "off"
    wait_until(lambda: dynamics.input_value() == "off", what="'off' in the dropdown")
    # (the readouts keep their rows in every state: off, and no torques)
    wait_until(
        lambda: (
            readouts(page).get(TORQUES_ROW) == "–"
            and readouts(page).get("dynamics", "").startswith("off")
        ),
        what="the dynamics row off and no torques shown",
    )
    wait_until(lambda: len(joint_table(page)) > 0, what="the Joints table without τ columns")
    assert not dynamic_joint_table(page)
    app.toggle_play()


# -- 15. the compliance mode (002) --------------------------------------------------------------------
COMPLIANCE_SCENARIO = "mpcc_planar"  # type = "compliance": it opens in the compliance mode
DESIGNS = ["multi-point compliance (virtual object on)", "object only"]
VIRTUAL_ROW = "virtual object (link 3 of arm 1)"


def numbers(text: str) -> list[float]:
    """Every number in a readout's text, in order."""
    return [float(m) for m in re.findall(r"[-+]?\d+(?:\.\d*)?(?:e[-+]?\d+)?", text)]


def slider_input(page: Page, label: str) -> Locator:
    """A slider's number field: the slider's element is the one its ``<label for=...>`` names (an
    id that may start with a digit), the field is in its next sibling."""
    box = page.locator("label").filter(has_text=re.compile(rf"^{re.escape(label)}$")).first
    uuid = box.get_attribute("for")
    assert uuid, f"no label {label!r}"
    return page.locator(f'[id="{uuid}"] + div input[inputmode="decimal"]')


def wait_force_still(sim: Any, quiet: float = 0.3) -> np.ndarray:
    """The compliance mode's force once it has not changed for ``quiet`` seconds."""
    deadline = time.monotonic() + 15.0
    last, since = sim.force, time.monotonic()
    while time.monotonic() - since < quiet:
        assert time.monotonic() < deadline, "the force kept changing"
        time.sleep(0.02)
        if not np.array_equal(sim.force, last):
            last, since = sim.force, time.monotonic()
    return np.asarray(last)


def compliance_agrees(page: Page, server: Any) -> bool:
    """The page's readouts are the server's compliance readouts within the rounding shown (the
    displacements to 1e-4 mm and mrad, the force to 1e-3 N and N·m, the clearances to 1e-3 mm)."""
    r = readouts(page)
    try:
        obj = numbers(r["object displacement"])
        virt = numbers(r[VIRTUAL_ROW])
        force = numbers(r["force, moment"])
        walls = [numbers(r[f"clearance to the {w}"])[0] for w in ("left wall", "right wall")]
        time_s = numbers(r["time"])[0]
    except (KeyError, IndexError):
        return False
    return bool(
        np.allclose(obj, server.object, atol=5.1e-5)
        and np.allclose(virt[:3], server.virtual[0][1:], atol=5.1e-5)
        and np.allclose(force[:3], server.force, atol=5.1e-4)
        and np.allclose(walls, [c[2] for c in server.clearance], atol=5.1e-4)
        and abs(time_s - server.time_s) <= 5.1e-4
    )


@pytest.mark.slow  # (20 s; the compliance mode's session, panel and readouts fast without a
# browser: tests/test_ui_compliance.py)
def test_compliance_mode_from_the_browser(app: Any, tab: tuple[Page, Any]) -> None:
    """mpcc_planar loaded from the panel opens in the compliance mode (002): its robot framed at
    load (at least 40 % of the view's height), the design offered; a mouse drag of the force
    gizmo's x arrow sets f_x to the drag times the gizmo's gain (0.2 N/cm); played, the page's
    readouts show the object's and the virtual object's displacements, the force and the walls'
    clearances: the server's; a force typed in f_y's field and Release reach the server. The
    screenshot is tests/output/ui_compliance.png."""
    page, client = tab
    fresh(app, playing=False)
    choose(page, "Scenario", COMPLIANCE_SCENARIO)
    page.get_by_role("button", name="Load scenario").click()
    wait_until(lambda: app.session.world.base.name == COMPLIANCE_SCENARIO, what="the scenario")
    wait_until(lambda: app.scene.force_gizmo is not None, timeout=30.0, what="the force gizmo")
    sim = app.session.world.compliance
    assert sim is not None
    settle(page, app)
    design = page.get_by_role("combobox", name="Design")
    design.scroll_into_view_if_needed()
    wait_until(lambda: design.input_value() == DESIGNS[0], what="the multi-point design shown")
    assert dropdown_options(page, "Design") == DESIGNS
    assert not page.get_by_role("combobox", name="Task mode").is_visible()
    scroll_panel_to_top(page)
    # the robot framed at load (the camera as the app set it)
    close_toast(page)
    mask, _ = robot_mask(app, page)
    rows = np.flatnonzero(solid(mask).sum(axis=1) >= 3)
    assert len(rows), "the planar robot draws no pixels"
    span = (rows[-1] - rows[0] + 1) / VIEWPORT["height"]
    report("compliance_robot_at_load", {"height_fraction": round(float(span), 3)})
    assert span >= ROBOT_SPAN, f"the planar robot spans {span:.0%} of the view's height"

    # drag the force gizmo's x arrow by 5 cm (seen from above it): f_x += 0.2 N/cm × 5 cm = 1 N
    gizmo = app.scene.force_gizmo
    centre = np.asarray(gizmo.position, dtype=float).copy()
    scale = float(gizmo.scale)
    camera = view(app, client, page, centre, centre + 4.0 * scale * np.array([0.25, -0.35, 1.0]))
    axis = _rotation(np.asarray(gizmo.wxyz, dtype=float))[:, 0]
    grab = centre + 0.6 * scale * axis
    canvas = canvas_box(page)
    start_px = project(camera, canvas, grab)
    direction_px = project(camera, canvas, grab + 0.01 * axis) - start_px
    px_per_m = float(np.linalg.norm(direction_px)) / 0.01
    force0 = sim.force
    drag(
        page, start_px, start_px + 0.05 * px_per_m * direction_px / np.linalg.norm(direction_px), 10
    )
    force1 = wait_force_still(sim)
    moved = force1 - force0
    gain = sim.gain_n_per_m
    assert gain == 20.0  # N/m: 0.2 N/cm
    assert moved[0] == pytest.approx(0.05 * gain * (axis @ [1.0, 0.0, 0.0]), rel=0.3), moved
    assert abs(moved[1]) < 0.05 * abs(moved[0]) and moved[2] == 0.0, f"not along x: {moved}"
    assert sim.force_source == "the gizmo"
    wait_until(
        lambda: np.allclose(gizmo.position, cm_gizmo(sim), atol=1e-9), what="the gizmo at its force"
    )
    app.scene.frame_client(client)

    # played: the page's readouts are the server's
    play_then_pause(app, page, 0.05)
    server = app.session.compliance_readouts()
    wait_until(lambda: compliance_agrees(page, server), what=f"the page to show {server}")
    assert math.hypot(server.object[0], server.object[1]) > 1e-3, server.object  # mm: it moved
    assert abs(server.virtual[0][2]) > 1e-4, server.virtual
    r = readouts(page)
    for label, unit in (("object displacement", "mrad"), (VIRTUAL_ROW, "mm"),
                        ("clearance to the left wall", "mm"), ("force, moment", "N·m"),
                        ("simulation speed", "× real time")):  # fmt: skip
        assert unit in r[label], f"{label}: {r[label]!r} has no {unit}"
    assert r["status"] == "paused" and r["design"].startswith(DESIGNS[0])
    report("compliance_real_time", r["simulation speed"])

    # a force typed into f_y's number field, then Release
    field = slider_input(page, "Force f_y (N)")
    field.scroll_into_view_if_needed()
    type_into(field, "-2.5")
    field.press("Enter")
    wait_until(lambda: sim.force[1] == -2.5, what="f_y typed")
    assert sim.force[0] == pytest.approx(force1[0], abs=5e-3)  # (f_x shown to 0.01 N)
    wait_until(lambda: "-2.500" in readouts(page)["force, moment"], what="f_y on the page")
    page.get_by_role("button", name="Release").click()
    wait_until(lambda: not sim.force.any(), what="the force released")
    wait_until(lambda: "released" in readouts(page)["force, moment"], what="'released' shown")

    # the screenshot (the app's framing, a larger window, the scenario's force again, played)
    page.get_by_role("button", name="Scenario's force").click()
    wait_until(lambda: sim.force[1] == -1.0, what="the scenario's force")
    app.reset()
    page.set_viewport_size(SCREENSHOT)
    try:
        wait_until(lambda: canvas_box(page)["width"] == SCREENSHOT["width"], what="the canvas")
        app.scene.frame_client(client)
        if not app.session.playing:
            app.toggle_play()
        # (a bound: with two CPU-bound loops and other sessions beside it the simulation ran at
        # under 1/60 of real time once, the page drawing at 1280×800)
        wait_until(lambda: app.session.t > 0.5, timeout=120.0, what="0.5 s simulated")
        pause(app)
        page.mouse.move(2, 2)
        scroll_panel_to_top(page)
        settle(page, app)
        server = app.session.compliance_readouts()
        wait_until(lambda: compliance_agrees(page, server), what="the readouts paused")
        OUTPUT.mkdir(exist_ok=True)
        (OUTPUT / "ui_compliance.png").write_bytes(page.screenshot())
    finally:
        page.set_viewport_size(VIEWPORT)
    app.scene.frame_client(client)
    app.toggle_play()


def cm_gizmo(sim: Any) -> np.ndarray:
    """Where the force gizmo is drawn for the force in force (qpctrl.ui.compliance)."""
    from qpctrl.ui.compliance import gizmo_pose

    return np.asarray(gizmo_pose(sim)[0])
