"""The viewer, the ghost and the readouts (issue 27, items 4, 5 and 6): the session's side without a
browser, then the browser's (Debian's Chromium driven by Playwright, the helpers of
tests/test_app_browser.py through the ``ui_kit`` fixture).

Without a browser: the real-time factor (control steps per loop tick, refused out of its range),
the scenario's "finished" state, the Python step's label at an unreachable target, the ghost off
and said so under dynamics, the readouts' rows the same in every state, and the joint poser (the
drawn robot's frames) against yourdfpy's forward kinematics. In the browser: the ghost's checkbox,
drawing (a magenta shell visible over the robot) and row; the readouts table keeping its layout;
the plot in degrees with its y label inside the chart; the bytes a tab receives while nothing
changes; the View folder (camera reset, follow the object, the layers, the speed); the loading
indicator; a screenshot of each mode in docs/figures/ui_<mode>.png; the loop's rate with a mesh
robot (measured and reported in tests/output/ui_timings.json, not asserted).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest
import viser

from qpctrl.scenarios import spec as scenario_spec
from qpctrl.ui import Session
from qpctrl.ui import session as ui_session
from qpctrl.ui.panel import Panel
from qpctrl.ui.scene import (
    GIZMO_MARGIN,
    LAYERS,
    VIEW,
    JointPoser,
    box_corners,
    framing,
    free_fraction,
    gizmo_points,
    gizmo_scale,
    gizmo_tips,
    object_dims_of,
)

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "figures"


# -- without a browser ----------------------------------------------------------------------------
def _ticks(s: Session, n: int) -> int:
    """The control steps ``n`` loop ticks run."""
    before = s.steps
    for _ in range(n):
        s.step_if_playing()
    return s.steps - before


def test_the_speed_is_steps_per_tick_and_refused_outside_its_range() -> None:
    s = Session("point_to_point")
    assert s.speed == 1.0 and _ticks(s, 10) == 10
    s.set_speed(0.5)
    assert _ticks(s, 10) == 5  # one step every other tick
    s.set_speed(0.1)
    assert _ticks(s, 30) == 3
    s.set_speed(2.0)
    t = s.t
    assert _ticks(s, 10) == 20
    assert s.t - t == pytest.approx(20 * s.world.controller.dt)  # simulated time: 2× the ticks'
    for bad in (3.0, 0.0, math.nan, "fast", True):
        with pytest.raises(ValueError) as info:
            s.set_speed(bad)
        text = str(info.value)
        assert text.startswith("Speed (× real time): ") and "0.1" in text and "2" in text
        assert "array(" not in text
        assert s.speed == 2.0  # unchanged
    s.playing = False
    assert _ticks(s, 5) == 0


def test_the_speed_scales_the_dynamic_modes_simulated_time() -> None:
    s = Session("dynamic_pid_step")  # (opens under the torque QP)
    plant = s.world.plant
    assert plant is not None
    t = s.t
    s.set_speed(0.5)
    _ticks(s, 4)  # two ticks' worth of simulation: 2 × substeps integration steps
    assert s.t - t == pytest.approx(2 * plant.substeps * plant.dt)


def test_a_finished_scenario_says_so() -> None:
    s = Session("point_to_point")
    r = s.readouts()
    assert not r.finished and "on the scenario's waypoints" in Panel._readouts_text(r)
    while s.t < s.world.duration:
        s.step()
    r = s.readouts()
    assert r.finished
    text = Panel._readouts_text(r)
    assert "scenario finished" in text and "on the scenario's waypoints" not in text
    assert any(m.startswith("scenario finished at 4.00 s") for m in r.messages)
    s.reset()
    r = s.readouts()
    assert not r.finished and not any("scenario finished" in m for m in r.messages)


def test_the_step_label_names_why_python_ran_at_an_unreachable_target() -> None:
    """At a target out of reach the compiled step hands the step back to Python (the conflict's
    diagnosis and softening): the label says so, never "python ()"."""
    s = Session("point_to_point")
    s.step()
    s.set_goal(np.array(s.target().translation) + np.array([0.3, 0.0, 0.0]))
    labels = set()
    for _ in range(200):
        s.step()
        labels.add(s.readouts().implementation)
    python = [label for label in labels if label.startswith("python")]
    assert python, f"no Python step at an unreachable target: {labels}"
    for label in labels:
        assert ("()" not in label and label.strip() in ("compiled",)) or "handed it back" in label


def test_the_ghost_is_off_and_said_so_under_dynamics() -> None:
    s = Session("dynamic_pid_step")
    assert s.world.plant is not None and s.ghost_unavailable(s.world)
    s.configure(dynamics="off")
    s.set_ghost(True)
    assert s.ghost_on and s.readouts().ghost.startswith(ui_session.GHOST_LABEL + ": target error")
    s.configure(dynamics="torque QP")
    assert not s.ghost_on, "the ghost stayed on under dynamics"
    assert any(
        m.startswith("ghost off: the pseudoinverse law is kinematic") for m in s.messages.texts()
    )
    r = s.readouts()
    assert r.ghost == "" and "kinematic" in r.ghost_unavailable
    assert "off: the pseudoinverse law is kinematic" in Panel._readouts_text(r)
    with pytest.raises(ValueError, match=r"^ghost: the pseudoinverse law is kinematic"):
        s.set_ghost(True)
    s.configure(dynamics="off")
    assert s.ghost_unavailable(s.world) == ""
    s.set_ghost(True)
    assert s.ghost_on


def _rows(text: str) -> list[str]:
    """The readouts table's labels (the span's text of each row's first cell)."""
    rows = text.splitlines()[2:]
    return [row.split(">", 1)[1].split("<", 1)[0] for row in rows]


def test_the_readouts_have_the_same_rows_in_every_state() -> None:
    s = Session("point_to_point_limits")
    states = [_rows(Panel._readouts_text(s.readouts()))]  # before a step
    for _ in range(5):
        s.step()
    states.append(_rows(Panel._readouts_text(s.readouts())))
    s.set_ghost(True)
    s.set_recording(True)
    for _ in range(5):
        s.step()
    s.playing = False
    states.append(_rows(Panel._readouts_text(s.readouts())))
    s.load("dynamic_pid_step")  # (under the torque QP)
    s.step()
    states.append(_rows(Panel._readouts_text(s.readouts())))
    assert all(rows == states[0] for rows in states), states
    assert "ghost" in states[0] and "dynamics" in states[0] and "recording" in states[0]


URDF = """<?xml version="1.0"?>
<robot name="poser">
  <link name="base"/>{links}
  <joint name="turn" type="revolute">
    <parent link="base"/><child link="a"/><origin xyz="0.1 0.2 0.3" rpy="0.3 -0.2 0.5"/>
    <axis xyz="0 1 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="slide" type="prismatic">
    <parent link="a"/><child link="b"/><origin xyz="0 0 0.25" rpy="0 0.4 0"/>
    <axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="copy" type="revolute">
    <parent link="b"/><child link="c"/><origin xyz="0.05 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
    <mimic joint="turn" multiplier="-2" offset="0.1"/>
  </joint>
  <joint name="fixed" type="fixed">
    <parent link="c"/><child link="d"/><origin xyz="0 0.1 0" rpy="0.2 0 0"/>
  </joint>
</robot>
"""


BOX = '<visual><geometry><box size="0.02 0.03 0.04"/></geometry></visual>'


def test_the_joint_poser_poses_frames_as_yourdfpy_does(tmp_path: Path) -> None:
    """The drawn robot's frames (:class:`JointPoser`, which sends only the joints that moved) are
    where yourdfpy's forward kinematics puts them: revolute, prismatic, mimic and fixed joints."""
    import yourdfpy
    from viser.extras import ViserUrdf

    path = tmp_path / "poser.urdf"
    links = "".join(f'<link name="{n}">{BOX}</link>' for n in "abcd")
    path.write_text(URDF.replace("{links}", links))
    urdf = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=True)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        view = ViserUrdf(server, urdf, root_node_name="/poser")
        poser = JointPoser(view)
        rng = np.random.default_rng(4)
        assert poser.update(np.zeros(2)) == 4  # the first: every frame
        for k in range(5):
            cfg = rng.uniform(-1.0, 1.0, 2)
            sent = poser.update(cfg)
            assert sent == 3  # the fixed joint's frame is not sent again
            urdf.update_cfg(cfg)
            for joint, frame in zip(view._joint_map_values, poser.frames, strict=True):
                T = urdf.get_transform(joint.child, joint.parent)
                R = np.array(viser.transforms.SO3(np.asarray(frame.wxyz)).as_matrix())
                np.testing.assert_allclose(R, T[:3, :3], atol=1e-12, err_msg=f"{joint.name} {k}")
                np.testing.assert_allclose(frame.position, T[:3, 3], atol=1e-12)
        assert poser.update(cfg + 1e-9) == 0  # a joint that moved less than STILL_RAD: not sent
    finally:
        server.stop()


def test_the_layers_are_named_and_a_bad_one_refused() -> None:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        from qpctrl.ui.scene import Scene

        scene = Scene(server, lambda p, w: None, lambda p, w: None)
        s = Session("point_on_plane")
        scene.show(s)
        for name in LAYERS:
            scene.set_layer(name, False)
        assert scene.urdf_view is not None and not scene.urdf_view.show_visual
        assert not scene.object_box.visible and not scene.plane_mesh.visible
        assert not scene.plane_gizmo.visible and not any(n.visible for n in scene.ground)
        scene.set_layer("plane", True)
        assert scene.plane_mesh.visible and not scene.plane_gizmo.visible
        with pytest.raises(ValueError, match=r"^layer: expected one of robot, object, ghost"):
            scene.set_layer("robots", True)
        scene.close()
    finally:
        server.stop()


def _view(f: Any, fov: float, aspect: float, points: np.ndarray) -> np.ndarray:
    """``points`` seen by a pinhole camera at the framing's position looking at its look-at
    point, z up, vertical field of view ``fov``: normalised view coordinates (u, v), -1 to 1 from
    the left (bottom) edge to the right (top) one."""
    forward = (f.look_at - f.position) / np.linalg.norm(f.look_at - f.position)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = np.atleast_2d(points) - f.position
    depth = rel @ forward
    assert np.all(depth > 0.0), "a point behind the camera"
    t = math.tan(fov / 2.0)
    return np.column_stack(((rel @ right) / (depth * t * aspect), (rel @ up) / (depth * t)))


@pytest.mark.parametrize("name", scenario_spec.shipped())
def test_the_framing_keeps_every_waypoint_and_its_gizmo_in_view(name: str) -> None:
    """With the camera the scene frames a VIEW-sized tab with (the robot at q0, the scenario's
    waypoints, the target's gizmo at its size), the target the session plays, sampled over the
    whole scenario, and the target gizmo's arrows' tips and rings there, and the object's box,
    are inside the view left of the control panel; at the start and the end of each waypoint's
    hold (a target the object is brought to and held at) the gizmo's tips are GIZMO_MARGIN
    inside the edges. The framing before (the robot's frames and the object's centre at q0 only,
    a 4 cm gizmo on the NAO) fails this in all 12 scenarios with waypoints on the NAO: the
    object's box at the start reached past the left edge (u −1.01 to −1.07), and the gizmo's
    tips at the last waypoint to u −0.97 to −1.01, past the margin (dynamic_pid_step,
    dynamic_pid_trajectory, fast_move, passive_grasp_6dof, torque_limits). A compliance
    scenario plays no waypoints: its object at rest is inside."""
    s = Session(name)
    world = s.world
    fov, aspect = math.radians(75.0), VIEW[0] / VIEW[1]  # (viser's initial camera's fov)
    dims = object_dims_of(world)
    reach = gizmo_scale(framing(world, fov).size, dims)  # as the scene sizes the gizmo
    f = framing(world, fov, aspect, reach=reach, object_dims=dims)
    right_edge = 2.0 * free_fraction(VIEW[0]) - 1.0  # (u of the control panel's left side)
    if world.compliance is not None:
        u, v = _view(f, fov, aspect, np.array(world.obj.position))[0]
        assert -1.0 < u < right_edge and -1.0 < v < 1.0, f"{name}: the object at ({u}, {v})"
        return
    spec = world.scenario.task
    ends = np.cumsum([w.duration + w.hold for w in spec.waypoints])
    starts = ends - [w.hold for w in spec.waypoints]  # (each waypoint's target reached)
    times = np.concatenate((np.linspace(0.0, world.duration, 241), starts, ends))
    rotation0 = np.array(world.obj.rotation)
    for t in times:
        world.play(float(t))
        target = s.target()  # where the scene draws the gizmo (the plane's point in its mode)
        gizmo = np.vstack(
            (gizmo_points(target.translation, target.rotation, reach), target.translation)
        )
        box = box_corners(target.translation, target.rotation if world.pose else rotation0, dims)
        uv = _view(f, fov, aspect, np.vstack((gizmo, box)))
        where = f"{name} at t = {t:.2f} s: target {np.round(target.translation, 4)}"
        assert np.all(uv[:, 0] >= -1.0) and np.all(uv[:, 0] <= right_edge), f"{where}: u {uv[:, 0]}"
        assert np.all(np.abs(uv[:, 1]) <= 1.0), f"{where}: v {uv[:, 1]}"
        if np.any(np.isclose(t, starts)) or np.any(np.isclose(t, ends)):
            edge = 1.0 - GIZMO_MARGIN + 1e-6
            tips = _view(f, fov, aspect, gizmo_tips(target.translation, target.rotation, reach))
            assert np.all(tips[:, 0] >= -edge) and np.all(np.abs(tips[:, 1]) <= edge), (
                f"{where}: the gizmo's tips at u {tips[:, 0]}, v {tips[:, 1]}: at the edge"
            )
            assert np.all(tips[:, 0] <= right_edge - GIZMO_MARGIN + 1e-6), f"{where}: the panel"


# -- in the browser -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def kit(ui_kit: ModuleType) -> ModuleType:
    return ui_kit


@pytest.fixture(scope="module")
def app(kit: ModuleType, app_module: ModuleType) -> Iterator[Any]:
    application = kit.start_app(app_module)
    try:
        yield application
    finally:
        application.close()


@pytest.fixture(scope="module")
def context(kit: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    with kit.browser_context(tmp_path_factory.mktemp("chromium-profile")) as ctx:
        yield ctx


def _settle(kit: ModuleType, page: Any, app: Any) -> None:
    """:func:`ui_kit.settle`: until the page draws fast again, at most its 60 s (not an
    assertion: every check after it waits on its own condition)."""
    kit.settle(page, app)


@pytest.fixture(scope="module")
def _tabs(kit: ModuleType, context: Any, app: Any) -> dict[str, Any]:
    return {}


def _alive(page: Any) -> bool:
    """The tab still shows the UI: its panel and its 3-D view (a renderer that crashed or lost
    its page under load shows neither)."""
    try:
        return bool(
            not page.is_closed()
            and page.get_by_role("button", name="Reset", exact=True).count()
            and page.locator("canvas").count()
        )
    except Exception:  # (a crashed page answers nothing)
        return False


def _module_tab(
    kit: ModuleType, context: Any, app: Any, tabs: dict[str, Any], dpr: float | None
) -> tuple[Any, Any]:
    """The module's tab drawn at ``dpr`` (None: full resolution), opened again if the one
    before no longer shows the UI (one crash must not fail every test after it)."""
    key = f"tab at {dpr}"
    current = tabs.get(key)
    if current is None or not _alive(current[0]):
        if current is not None and not current[0].is_closed():
            current[0].close()
        page, client = kit.open_tab(context, app, settled=False, dpr=dpr)
        _settle(kit, page, app)
        current = tabs[key] = (page, client)
    return current


@pytest.fixture
def tab(kit: ModuleType, context: Any, app: Any, _tabs: dict[str, Any]) -> tuple[Any, Any]:
    """The module's tab, its 3-D view drawn at half resolution (a quarter of the pixels for
    software WebGL to fill: the layout and every pixel check the same, :data:`ui_kit.RENDER_DPR`)."""
    return _module_tab(kit, context, app, _tabs, kit.RENDER_DPR)


@pytest.fixture
def full_tab(kit: ModuleType, context: Any, app: Any, _tabs: dict[str, Any]) -> tuple[Any, Any]:
    """The module's tab at full resolution (the docs' screenshots)."""
    return _module_tab(kit, context, app, _tabs, None)


MODES = {  # the screenshots: (scenario, task mode or None, dynamics)
    "point_target": ("point_to_point", None, "off"),
    "pose_6d": ("passive_grasp_6dof", None, "off"),
    "point_on_plane": ("point_on_plane", None, "off"),
    "dynamics": ("dynamic_pid_step", None, "off"),  # (its own: the torque QP)
    "compliance": ("mpcc_planar", None, "off"),
}


# the slow tier: each retakes a tracked picture of docs/; the framing they check is checked in
# make test by test_the_framing_keeps_every_waypoint_and_its_gizmo_in_view (every shipped
# scenario), test_robot_fills_the_view_at_load and test_the_object_stays_in_view_at_a_scenarios_end
@pytest.mark.slow
@pytest.mark.parametrize("mode", list(MODES))
def test_a_screenshot_of_each_mode(
    kit: ModuleType, app: Any, full_tab: tuple[Any, Any], mode: str
) -> None:
    """docs/figures/ui_<mode>.png: the view framed for the mode, the target's gizmo inside it (its
    arrows' tips and rings projected inside the view, left of the panel)."""
    page, client = full_tab
    scenario, task_mode, dynamics = MODES[mode]
    kit.fresh(app, scenario)
    if task_mode is not None:
        app.set_mode(task_mode)
    if dynamics != "off":
        app.configure(dynamics=dynamics)
    kit.close_toast(page)
    page.set_viewport_size(kit.SCREENSHOT)
    app.panel.help.visible = False  # (the readouts in view, under the panel's top)
    try:
        kit.wait_until(
            lambda: kit.canvas_box(page)["width"] == kit.SCREENSHOT["width"], what="the canvas"
        )
        kit.wait_until(
            lambda: kit._camera_known(client) and client.camera.image_width > 1000,
            what="the larger window reported",
        )
        app.reset_camera()
        kit.wait_until(
            lambda: app.session.t > 1.0, timeout=60.0, what=f"{mode}: a second simulated"
        )
        page.mouse.move(2, 2)
        kit.scroll_panel_to_top(page)
        _settle(kit, page, app)
        png = page.screenshot()
        box = kit.canvas_box(page)
        panel = page.evaluate(kit.PANEL_JS, False)
        target = app.session.target()  # the gizmo's arrows' tips, projected
        tips = gizmo_tips(target.translation, target.rotation, app.scene.gizmo_reach)
        drawn = [kit.project(client.camera, box, p) for p in tips]
    finally:
        app.panel.help.visible = True
        page.set_viewport_size(kit.VIEWPORT)
    FIGURES.mkdir(parents=True, exist_ok=True)
    (FIGURES / f"ui_{mode}.png").write_bytes(png)
    image = kit.pixels(png)
    assert image[:, : image.shape[1] * 2 // 3].std() > 10.0, "the 3-D view is blank"
    if app.session.world.compliance is None:  # the target gizmo inside the view
        for p, (u, v) in zip(tips, drawn, strict=True):
            assert box["x"] <= u <= panel[0] and box["y"] <= v <= box["y"] + box["height"], (
                f"{mode}: the gizmo's extreme {p} drawn at ({u:.0f}, {v:.0f}) px, outside the view"
            )


def test_the_object_stays_in_view_at_a_scenarios_end(
    kit: ModuleType, app: Any, tab: tuple[Any, Any]
) -> None:
    """passive_grasp_6dof played to its end (the object moved by 1 cm up and 1 cm across, and
    turned by 0.05 rad about two axes) with the camera framed at its load: the drawn object's
    box corners, projected with the camera the tab reports, are inside the 3-D view and left of
    the control panel. (The framing of the robot alone left a corner of the box just out of the
    view's left edge, u −1.01, at the start and at the end.)"""
    page, client = tab
    kit.fresh(app, "passive_grasp_6dof", playing=False)
    kit.close_toast(page)
    app.reset_camera()
    kit.wait_until(lambda: kit._camera_known(client), what="the camera")
    app.set_speed(2.0)
    try:
        app.toggle_play()
        kit.wait_until(lambda: app.session.scenario_finished, timeout=60.0, what="the end")
        kit.pause(app)
    finally:
        app.set_speed(1.0)
    box_node = app.scene.object_box
    kit.wait_until(
        lambda: np.allclose(box_node.position, app.session.world.obj.position, atol=1e-9),
        what="the object drawn where it is",
    )
    corners = box_corners(box_node.position, kit._rotation(np.array(box_node.wxyz)),
                          app.scene.object_dims)  # fmt: skip
    canvas = kit.canvas_box(page)
    panel = page.evaluate(kit.PANEL_JS, False)
    drawn = np.array([kit.project(client.camera, canvas, c) for c in corners])
    kit.report("object's box at passive_grasp_6dof's end (px, x range)",
               [round(float(drawn[:, 0].min())), round(float(drawn[:, 0].max()))])  # fmt: skip
    assert np.all(drawn[:, 0] >= canvas["x"]) and np.all(drawn[:, 0] <= panel[0]), drawn
    assert np.all(drawn[:, 1] >= canvas["y"]), drawn
    assert np.all(drawn[:, 1] <= canvas["y"] + canvas["height"]), drawn
    app.toggle_play()


def _ghost_pixels(image: np.ndarray) -> np.ndarray:
    """The pixels tinted the ghost's magenta: red and blue above green (the robot is grey, the
    object orange, the plane and the ground blue-grey or white)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return np.asarray((r - g > 25) & (b - g > 25))


def test_the_ghost_in_the_browser(kit: ModuleType, app: Any, tab: tuple[Any, Any]) -> None:
    """Ticked from the browser, the ghost is drawn as a magenta shell that shows where it overlaps
    the robot (at the start they coincide), its row says what it is; a stopped ghost is marked as
    such (its row red, a label in 3-D); under dynamics its box is disabled, with the reason."""
    page, _ = tab
    kit.fresh(app, "point_to_point", playing=False)
    kit.close_toast(page)
    app.reset_camera()
    _settle(kit, page, app)
    before = _ghost_pixels(kit.screenshot_when(page, lambda image: True, quiet=0.5))
    box = page.get_by_role("checkbox", name="Ghost (pseudoinverse law)")
    box.scroll_into_view_if_needed()
    box.check()
    kit.wait_until(lambda: app.session.ghost_on, what="the ghost on")
    page.mouse.move(2, 2)
    after = kit.screenshot_when(
        page, lambda image: (_ghost_pixels(image) & ~before).sum() > 1500, quiet=0.5
    )  # (the new magenta: the ghost's shell over the robot it coincides with)
    kit.OUTPUT.mkdir(exist_ok=True)
    from PIL import Image

    Image.fromarray(after.astype(np.uint8)).save(kit.OUTPUT / "ghost_over_the_robot.png")
    kit.wait_until(
        lambda: (
            kit.readouts(page)
            .get("ghost", "")
            .startswith("the pseudoinverse law of 000 eq. 33: target error ")
        ),
        what="the ghost's row",
    )
    # stopped: its row red, marked frozen, and said so in 3-D
    world = app.session.world
    step = world.ghost.step

    def diverging(q: np.ndarray) -> Any:
        res = step(q)
        res.q = res.q + 0.5
        return res

    world.ghost.step = diverging
    app.step_once()
    kit.wait_until(lambda: app.session.ghost_stopped, what="the ghost stopped")
    kit.wait_until(lambda: ": stopped at " in kit.readouts(page).get("ghost", ""), what="its row")
    row = {r[0][0]: r for t in kit.tables(page) for r in t if r and len(r) == 2}["ghost"]
    assert "frozen where it stopped" in row[1][0] and row[1][1], "the stopped row is not red"
    assert app.scene.ghost_label.visible
    box.uncheck()
    kit.wait_until(lambda: not app.session.ghost_on, what="the ghost off")
    kit.wait_until(lambda: kit.readouts(page).get("ghost", "").startswith("off"), what="'off'")
    # under dynamics: off, the box disabled, the reason in the row
    kit.fresh(app, "dynamic_pid_step", playing=False)
    kit.wait_until(box.is_disabled, what="the ghost's box disabled under dynamics")
    kit.wait_until(  # (the readouts' table follows at its own refresh, after the panel's box)
        lambda: (
            kit.readouts(page)
            .get("ghost", "")
            .startswith("off: the pseudoinverse law is kinematic")
        ),
        what="the ghost's row under dynamics",
    )
    with pytest.raises(ValueError):
        app.session.set_ghost(True)


LAYOUT_JS = """() => {
    const cell = [...document.querySelectorAll('td')].find((td) => td.innerText.trim() === 'status');
    if (!cell) return null;
    const rows = [...cell.closest('table').querySelectorAll('tbody tr')];
    return rows.map((tr) => { const [a, b] = tr.querySelectorAll('td');
        return [a.innerText.trim(), Math.round(b.getBoundingClientRect().left * 10) / 10,
                Math.round(a.getBoundingClientRect().width * 10) / 10]; });
}"""


def test_the_readouts_keep_their_layout(kit: ModuleType, app: Any, tab: tuple[Any, Any]) -> None:
    """Sampled while the scenario plays, finishes, pauses and the ghost turns on: the same rows,
    the values' column at the same place (no re-layout as the numbers change)."""
    page, _ = tab
    kit.fresh(app, "point_to_point", playing=False)
    kit.expand_folder(page, "Readouts")
    app.toggle_play()
    samples = []
    deadline = time.monotonic() + 60.0
    while app.session.t < app.session.world.duration + 0.5 and time.monotonic() < deadline:
        samples.append(page.evaluate(LAYOUT_JS))
        time.sleep(0.1)
    app.session.set_ghost(True)
    kit.pause(app)
    for _ in range(10):
        samples.append(page.evaluate(LAYOUT_JS))
        time.sleep(0.1)
    app.session.set_ghost(False)
    assert len(samples) >= 15 and all(s is not None for s in samples)
    labels = {tuple(row[0] for row in s) for s in samples}
    assert len(labels) == 1, f"the rows changed: {labels}"
    columns = {row[1] for s in samples for row in s}
    widths = {row[2] for s in samples for row in s}
    assert len(columns) == 1 and len(widths) == 1, (
        f"the table re-laid itself out: the values' column at {sorted(columns)} px, the labels' "
        f"width {sorted(widths)} px"
    )


PLOT_JS = """() => {
    const root = [...document.querySelectorAll('.uplot')].pop();
    if (!root) return null;
    return [...root.querySelectorAll('.u-legend .u-label')].map((e) => e.innerText.trim());
}"""


def _left_ink(kit: ModuleType, page: Any) -> tuple[int, int]:
    """The chart's dark pixels (its text: the y axis's label is drawn rotated at its left edge)
    in its two leftmost columns and in the 24 columns after them; the label whole (its ink away
    from the chart's top, where a label longer than the axis is cut)."""
    for attempt in range(3):  # (a chart replaced meanwhile, as a choice rebuilds it: again)
        chart = page.locator(".uplot").last
        try:
            chart.scroll_into_view_if_needed()
            png = chart.screenshot()
            break
        except kit.PlaywrightError:
            if attempt == 2:
                raise
    kit.OUTPUT.mkdir(exist_ok=True)
    (kit.OUTPUT / "plot_y_label.png").write_bytes(png)
    image = kit.pixels(png)
    dark = image.max(axis=2) < 110
    rows = np.flatnonzero(dark[:, 2:26].any(axis=1))
    assert not len(rows) or rows.min() > 40, f"the y label reaches the chart's top: rows {rows}"
    return int(dark[:, :2].sum()), int(dark[:, 2:26].sum())


def test_the_plot_is_in_degrees_with_its_label_inside(
    kit: ModuleType, app: Any, tab: tuple[Any, Any]
) -> None:
    """One joint plotted: in degrees as the Joints table (its data the history's q in degrees),
    the y axis's label drawn inside the chart (ink left of its values, none cut at its edge); the
    normalised plot's label too."""
    page, _ = tab
    kit.fresh(app, "point_to_point")
    kit.expand_folder(page, "Plot")
    joint = "LElbowRoll"
    kit.choose(page, "Plot", joint)
    kit.wait_until(
        lambda: (page.evaluate(PLOT_JS) or [None, None])[1:2] == [f"{joint} (°)"],
        what="the joint's series in degrees",
    )
    kit.pause(app)
    edge, label = _left_ink(kit, page)
    assert label > 5 and edge == 0, f"the y label: {label} dark pixels, {edge} at the very edge"
    with app.panel._plot_lock:
        data = app.panel._plot_data(None, app.session.world)
        q = app.panel._history_q.copy()
    j = app.session.world.robot.joint_names.index(joint)
    np.testing.assert_allclose(data[1], np.degrees(q[:, j]), rtol=1e-12)
    lower = math.degrees(float(app.session.world.robot.lower[j]))
    np.testing.assert_allclose(data[2], lower, rtol=1e-12)
    kit.choose(page, "Plot", "all joints, normalised")
    kit.wait_until(
        lambda: (
            "lower limit" in (page.evaluate(PLOT_JS) or [])
            and joint in (page.evaluate(PLOT_JS) or [])
        ),
        what="the normalised plot",
    )
    edge, label = kit_left = _left_ink(kit, page)
    assert label > 20 and edge == 0, f"the normalised plot's y label: {kit_left}"
    app.toggle_play()


class _Bytes:
    """The bytes the server sends its websockets (every tab's), counted while in its block."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        import websockets.asyncio.server as server

        self.sent: list[tuple[float, int]] = []
        original = server.ServerConnection.send

        async def send(connection: Any, message: Any, *args: Any, **kwargs: Any) -> Any:
            self.sent.append((time.monotonic(), len(message)))
            return await original(connection, message, *args, **kwargs)

        monkeypatch.setattr(server.ServerConnection, "send", send)

    def rate(self, seconds: float) -> float:
        """Bytes per second over the next ``seconds``."""
        start, n = time.monotonic(), len(self.sent)
        end = start + seconds
        while time.monotonic() < end:
            time.sleep(0.05)
        return sum(b for _, b in self.sent[n:]) / (time.monotonic() - start)


def test_a_tab_receives_little_while_nothing_changes(
    kit: ModuleType, app: Any, tab: tuple[Any, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Paused: nothing is sent (the issue saw ~170 kB/s; the readouts' timings no longer drain
    after a pause). Playing with the robot at rest on the
    scenario's last waypoint: only the clock's readout (it was ~114 kB/s before: the plot's 200
    samples 8 times a second and the joints' transforms for moves of 1e-10 rad)."""
    page, _ = tab
    counter = _Bytes(monkeypatch)
    kit.fresh(app, "point_to_point")
    kit.expand_folder(page, "Readouts")
    app.set_speed(2.0)  # (to the robot at rest sooner: ~10 s simulated)
    try:
        kit.wait_until(lambda: app.session.t > 11.0, timeout=60.0, what="the robot at rest")
        app.set_speed(1.0)
        still = counter.rate(3.0)
        kit.pause(app)
        app.session.messages.clear_prefix("event.")  # (an event expiring changes the board)
        kit.wait_until(
            lambda: (
                "paused" in kit.readouts(page).get("time", "")
                and [t for t, _ in kit.board(page)] == app.session.messages.texts()
            ),
            what="paused shown, the board as the server's",
        )
        paused = counter.rate(3.0)
    finally:
        app.set_speed(1.0)
        if not app.session.playing:
            app.toggle_play()
    kit.report("bytes per second, paused", round(paused))
    kit.report("bytes per second, playing at rest", round(still))
    # Paused, nothing changes: 0 B/s. (Before, the step time, solve time and control rate,
    # averaged over the last 0.5 s of wall time, drained for 0.5 s after the pause: 4 readouts
    # updates of ~0.7 kB each, which under load arrived after "paused" was shown: 977 B/s once;
    # they now hold the last 0.5 s played.) One readouts update (>= 0.7 kB) in the 3 s window
    # is over this bound; the issue's ~170 kB/s is the failure it was first written against.
    assert paused < 200.0, f"{paused:.0f} B/s sent while paused"
    assert still < 20_000.0, f"{still:.0f} B/s sent with the robot at rest"


def test_the_view_folder(kit: ModuleType, app: Any, tab: tuple[Any, Any]) -> None:
    """Reset view puts a moved camera back on the framing; Follow the object moves the camera
    with the object; a layer's box hides its nodes (the robot's pixels gone); the speed typed in
    its box is the session's."""
    page, client = tab
    kit.fresh(app, "point_to_point", playing=False)
    kit.close_toast(page)
    kit.expand_folder(page, "View")
    app.reset_camera()
    kit.wait_until(lambda: kit._camera_known(client), what="the camera")
    framed = np.array(client.camera.position)
    client.camera.position = tuple(framed + np.array([0.4, -0.3, 0.2]))
    kit.wait_until(
        lambda: not np.allclose(client.camera.position, framed, atol=1e-3), what="the camera moved"
    )
    page.get_by_role("button", name="Reset view").click()
    kit.wait_until(
        lambda: np.allclose(client.camera.position, framed, atol=1e-3), what="the framing again"
    )
    # follow: the camera moves by what the object moves
    follow = page.get_by_role("checkbox", name="Follow the object")
    follow.check()
    kit.wait_until(lambda: app.scene.follow, what="following")
    look, seat = np.array(client.camera.look_at), np.array(client.camera.position)
    start = kit.object_position(app)
    app.set_target(kit.target(app) + np.array([0.0, 0.03, 0.0]))
    app.toggle_play()
    kit.wait_until(
        lambda: np.linalg.norm(kit.object_position(app) - start - [0.0, 0.03, 0.0]) < 1e-3,
        what="the object at its new target",
    )
    kit.pause(app)
    moved = kit.object_position(app) - start
    deadline = time.monotonic() + 15.0
    while True:
        point = np.array(client.camera.look_at) - look
        seated = np.array(client.camera.position) - seat
        if max(np.linalg.norm(point - moved), np.linalg.norm(seated - moved)) < 2e-3:
            break
        if time.monotonic() > deadline:
            pytest.fail(
                f"the camera did not follow the object's {moved} m: its point moved {point}, "
                f"its position {seated}"
            )
        time.sleep(0.02)
    follow.uncheck()
    kit.wait_until(lambda: not app.scene.follow, what="not following")
    # a layer hidden: its nodes, and its pixels
    kit.expand_folder(page, "Layers")
    robot = page.get_by_role("checkbox", name="Show robot")
    page.mouse.move(2, 2)
    shown = kit.screenshot_when(page, lambda image: True, quiet=0.5)
    robot.uncheck()
    kit.wait_until(lambda: not app.scene.urdf_view.show_visual, what="the robot hidden")
    hidden = kit.screenshot_when(
        page, lambda image: kit.changed(image, shown).sum() > 1000, quiet=0.5
    )
    assert kit.changed(hidden, shown).sum() > 1000
    robot.check()
    kit.wait_until(lambda: app.scene.urdf_view.show_visual, what="the robot shown")
    markers = page.get_by_role("checkbox", name="Show joint markers")
    markers.uncheck()
    kit.wait_until(lambda: not app.scene.layers["joint markers"], what="the markers hidden")
    markers.check()
    # the speed: typed, applied on Enter
    box = kit.slider_input(page, "Speed (× real time)")
    box.scroll_into_view_if_needed()
    kit.type_into(box, "0.5")
    assert app.session.speed == 1.0
    box.press("Enter")
    kit.wait_until(lambda: app.session.speed == 0.5, what="the speed 0.5")
    kit.wait_until(lambda: kit.readouts(page).get("speed") == "0.5× real time", what="its row")
    app.set_speed(1.0)
    app.panel.sync()


def test_a_load_shows_that_it_is_loading(
    kit: ModuleType, app: Any, tab: tuple[Any, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """While a scenario loads the Load button reads "Loading …" (a click there loads nothing),
    the board says so; once loaded, how long it took."""
    page, _ = tab
    kit.fresh(app, "point_to_point", playing=False)
    release = threading.Event()
    load = app.session.load

    def slow(scenario: Any) -> None:
        release.wait(30.0)  # (the test's hold on the load: a slow one, 5-40 s with meshes)
        load(scenario)

    monkeypatch.setattr(app.session, "load", slow)
    kit.choose(page, "Scenario", "point_to_point_limits")
    page.get_by_role("button", name="Load scenario").click()
    try:
        loading = page.get_by_role("button", name="Loading point_to_point_limits …")
        loading.wait_for()
        kit.wait_until(
            lambda: any(t.startswith("loading point_to_point_limits") for t, _ in kit.board(page)),
            what="the board's 'loading'",
        )
        with pytest.raises(ValueError, match="is loading; wait until it is loaded"):
            app.load_entry("point_on_plane")
    finally:
        release.set()
    kit.wait_until(lambda: app.session.world.base.name == "point_to_point_limits", what="loaded")
    page.get_by_role("button", name="Load scenario").wait_for()
    kit.wait_until(
        lambda: any("(loaded in " in t for t, _ in kit.board(page)), what="'loaded in N s'"
    )
    said = next(t for t, _ in kit.board(page) if "(loaded in " in t)
    assert said.startswith("loaded point_to_point_limits") and said.endswith(" s)")


@pytest.mark.slow  # (it reports a rate, asserts only that the loop steps, and loads TALOS again)
def test_the_loop_rate_with_a_mesh_robot(kit: ModuleType, app: Any, tab: tuple[Any, Any]) -> None:
    """talos_lift (TALOS with its meshes) with a tab connected: the control loop's rate reached,
    measured and reported (the issue saw 23-39 Hz of 100; not asserted: this machine is shared)."""
    if not any("talos" in name for name in app.catalogue.names):
        pytest.skip("no mesh robot scenario offered")
    _page, _ = tab  # (a tab connected: the scene is drawn to it)
    start = time.monotonic()
    app.load_entry("talos_lift")
    kit.report("talos_lift load (s)", round(time.monotonic() - start, 1))
    if not app.scene.meshes:
        pytest.skip(f"TALOS drawn as primitives: {app.scene.mesh_problem}")
    if not app.session.playing:
        app.toggle_play()
    rates: list[float] = []
    deadline = time.monotonic() + 20.0
    while len(rates) < 10 and time.monotonic() < deadline:
        time.sleep(0.5)
        rate = app.session.readouts().rate_hz
        if rate is not None:
            rates.append(rate)
    kit.report("talos_lift loop rate (Hz, 0.5 s windows)", [round(r, 1) for r in rates])
    assert rates, "the loop never stepped"
    kit.fresh(app, "point_to_point")
