"""The dynamic mode in a real browser (Chromium, Playwright), as a user meets it on the default
scenario: choosing dynamics is refused in words, the "Dynamics on the passive-grasp model" button
is there (only there), one click switches to the passive-grasp model with the torque QP on, the
simulation runs and the readouts show each actuator's torque against its limit, the server's; and a
diverging simulation (the computed-torque law, a 16 mm step) is stopped, said first on the board.
First, the MuJoCo plant (issue 32): *Controller → Plant: mujoco*, play, pause, and the readouts
show the plant's rows (the engine, its rate and substeps, the squeeze) with the server's values;
back to the ideal plant.

One app and one tab serve the module (its 3-D view at ui_kit.RENDER_DPR: nothing here reads
pixels)."""

from __future__ import annotations

from collections.abc import Iterator
from types import ModuleType
from typing import Any

import numpy as np
import pytest
from playwright.sync_api import BrowserContext, Page

from qpctrl.ui import mujoco_mode
from qpctrl.ui.session import PASSIVE_GRASP_DYNAMICS

PASSIVE_MODE = "6-D pose (passive grasp joints)"


@pytest.fixture(scope="module")
def kit(ui_kit: ModuleType) -> ModuleType:
    return ui_kit


@pytest.fixture(scope="module")
def app(kit: ModuleType, app_module: ModuleType) -> Iterator[Any]:
    application = kit.start_app(app_module)  # the default scenario (point_to_point)
    try:
        yield application
    finally:
        application.close()


@pytest.fixture(scope="module")
def context(kit: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> Iterator[BrowserContext]:
    with kit.browser_context(tmp_path_factory.mktemp("chromium-profile")) as ctx:
        yield ctx


@pytest.fixture(scope="module")
def page(kit: ModuleType, context: BrowserContext, app: Any) -> Page:
    # (not waiting for the renderer to settle: on a loaded machine it may not within its 30 s,
    # and nothing here reads pixels; Playwright waits for each control)
    return kit.open_tab(context, app, settled=False, dpr=kit.RENDER_DPR)[0]


def test_the_panel_shows_the_plants_readouts_after_play(
    kit: ModuleType, app: Any, page: Page
) -> None:
    session = app.session
    assert session.world.base.name == "point_to_point" and session.world.mujoco is None
    kit.expand_folder(page, "Controller")
    assert kit.dropdown_options(page, "Plant") == ["ideal", "mujoco"]
    kit.wait_until(
        lambda: kit.readouts(page).get("plant", "").startswith("ideal"), what="the ideal plant"
    )
    kit.choose(page, "Plant", "mujoco")
    kit.wait_until(lambda: session.world.mujoco is not None, timeout=60.0,
                   what="the MuJoCo plant on the server")  # fmt: skip
    if not session.playing:
        app.toggle_play()
    kit.wait_until(lambda: session.t > 0.3, timeout=60.0, what="0.3 s on the plant")
    kit.pause(app)
    mj = session.world.mujoco
    assert mj is not None
    with session.lock:
        squeeze = mujoco_mode.squeeze_text(mj.plant.squeeze()[0])

    def shown() -> bool:
        r = kit.readouts(page)
        return (
            r.get("plant", "").startswith("MuJoCo: position servos")
            and r.get("plant rate, substeps") == "100 Hz, 20 steps of 0.5 ms"
            and r.get("squeeze (plant)", "").startswith(f"{squeeze} (internal force")
            and "paused" in r.get("time", "")
        )

    kit.wait_until(shown, what=f"the plant's rows with the server's squeeze {squeeze}")
    r = kit.readouts(page)
    assert r["hands' gap (plant)"].endswith("°") and r["object to target (plant)"].endswith("mm")
    kit.choose(page, "Plant", "ideal")
    kit.wait_until(lambda: session.world.mujoco is None, timeout=60.0, what="the ideal plant")


def test_one_click_from_the_default_scenario_into_dynamics(
    kit: ModuleType, app: Any, page: Page
) -> None:
    session = app.session
    assert session.world.base.name == "point_to_point" and session.world.plant is None
    button = page.get_by_role("button", name=PASSIVE_GRASP_DYNAMICS)
    kit.expand_folder(page, "Controller")
    button.scroll_into_view_if_needed()
    button.wait_for(state="visible")

    # choosing dynamics in the dropdown: refused in words, pointing at the button
    kit.choose(page, "Dynamics", "torque QP")
    kit.wait_until(
        lambda: any("cannot drive the object at this posture" in m for m in kit.messages(app)),
        what="the refusal in the messages",
    )
    (refusal,) = [m for m in kit.messages(app) if "cannot drive the object" in m]
    assert PASSIVE_GRASP_DYNAMICS in refusal and "σ_min" not in refusal
    assert session.world.plant is None
    dynamics = page.get_by_role("combobox", name="Dynamics")
    kit.wait_until(lambda: dynamics.input_value() == "off", what="the dropdown back to 'off'")

    # the button: the passive-grasp model, the torque QP on, running, torques shown
    button.click()
    kit.wait_until(
        lambda: session.world.plant is not None and session.world.mode == PASSIVE_MODE,
        timeout=60.0,
        what="dynamics on the passive-grasp model on the server",
    )
    plant = session.world.plant
    assert plant is not None
    assert plant.law_name == "torque QP (daqp-direct)"
    kit.wait_until(lambda: dynamics.input_value() == "torque QP", what="'torque QP' shown")
    kit.wait_until(
        lambda: page.get_by_role("combobox", name="Task mode").input_value() == PASSIVE_MODE,
        what="the task mode shown",
    )
    button.wait_for(state="hidden")  # (it applies no more)
    if not session.playing:
        app.toggle_play()
    kit.wait_until(lambda: session.t > 0.3, timeout=60.0, what="0.3 s simulated")
    kit.pause(app)
    kit.check_torques(app, page, "torque QP (daqp-direct)")
    status = kit.readouts(page)["status"]
    assert status.startswith("solved"), status
    shown = kit.shown_torques(page)
    assert shown is not None and [s[0] for s in shown] == plant.names


def test_a_diverging_simulation_stops_and_says_so(kit: ModuleType, app: Any, page: Page) -> None:
    """test_ui_dynamics's reproducer driven from the browser: dynamic_pid_step switched to the
    computed-torque law in the Dynamics dropdown, played 0.5 s (Play, Pause), the target 16 mm
    higher, played again: the guard stops the simulation (a joint too fast or beyond its limit)
    and steps it no more; the page's board lists it (the server's messages, the first in bold),
    and its status row is the session's."""
    session = app.session
    kit.fresh(app, "dynamic_pid_step", playing=False)
    kit.choose(page, "Dynamics", "computed torque")
    kit.wait_until(
        lambda: (
            session.world.plant is not None
            and session.world.plant.law_name.startswith("computed torque")
        ),
        what="the computed-torque law on the server",
    )
    kit.play_then_pause(app, page, 0.5)
    assert not session.diverged
    app.set_target(kit.target(app) + np.array([0.0, 0.0, 0.016]))
    page.get_by_role("button", name="Play").click()
    kit.wait_until(lambda: bool(session.diverged), timeout=90.0, what="the guard's stop")
    # (too fast, or beyond its limit: which bound the guard meets first depends on when the
    # step was set, and the loop's ticks are the wall clock's)
    assert session.diverged.startswith("stopped (a joint "), session.diverged
    said = next(m for m in kit.messages(app) if m.startswith("simulation stopped at t = "))

    def on_the_board() -> bool:  # (as the server lists them, the stop among them, bold first)
        shown = kit.board(page)
        texts = [t for t, _ in shown]
        return bool(shown and shown[0][1] and said in texts and texts == kit.messages(app))

    kit.wait_until(on_the_board, timeout=60.0, what=f"the board to say {said!r}")
    kit.wait_until(
        lambda: kit.readouts(page).get("status") == session.readouts().status,
        what=f"the status row to read the session's {session.readouts().status!r}",
    )
    steps, refreshes = session.steps, app.panel.refreshes
    kit.wait_until(lambda: app.panel.refreshes >= refreshes + 3, what="three panel refreshes")
    assert session.steps == steps, "the simulation was stepped after its stop"
