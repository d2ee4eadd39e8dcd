"""The robot as the UI shows it (issue 30, item 4): a catalogue robot (``model = "romeo"``) drawn
with its meshes in their own colours (the mesh file's, else the URDF material's, else a neutral
grey: never the renderer's default white), the camera framing the whole robot, its meshes
included, clear of the control panel at 960×600, and the Scenario dropdown showing the scenario
open, however it was opened.

The expected colours and the robot's extent are recomputed here from pinocchio's own visual
model (``buildGeomFromUrdf``: each visual's mesh file, scale, URDF material and placement at the
posture) and the mesh files read with trimesh, not from the scene's yourdfpy scene graph; the
drawn colours are read back from the GLB the server sends. In a browser (Playwright, skipped
without Chromium like the other browser suites): the camera the tab reports projects every
mesh vertex inside the view left of the panel as the page lays it out, and the dropdown as the
page shows it.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Iterator
from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
import trimesh

from qpctrl.models import CATALOGUE, resolve_path
from qpctrl.models import catalogue as cat
from qpctrl.models.loading import default_posture
from qpctrl.ui import App
from qpctrl.ui.scene import NEUTRAL, framing

NAMES = sorted(CATALOGUE)
VIEW = (960.0, 600.0)  #: the smallest window the UI is made for
#: px: where viser's control panel (control_width "large") starts in a 960 px wide page,
#: measured in Chromium (the browser test below measures it again)
PANEL_LEFT = 561.0
COLOUR_TOL = 2  #: of 255: a colour's rounding through floats and the GLB


def _scenario_text(name: str) -> str:
    return (
        f'name = "{name}_view"\nmodel = "{name}"\nduration = 1.0\n'
        '[task]\ntype = "point_to_point"\npriority = "hard"\n'
        "[[task.waypoints]]\noffset = [0.0, 0.0, 0.03]\nduration = 0.5\nhold = 0.5\n"
    )


@cache
def _visual_model(name: str) -> tuple[pin.Model, pin.GeometryModel]:
    """The catalogue robot's full model (no joint locked) and its visual geometry, as pinocchio
    reads its URDF (the two-Panda cell: its composed URDF text)."""
    entry = cat.ENTRIES[name]
    urdf = resolve_path(entry.source.split(" ")[0], "urdf")
    share = next(p for p in urdf.parents if p.name == "share")
    if entry.compose is None:
        model = pin.buildModelFromUrdf(str(urdf))
        geom = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.VISUAL, [str(share)])
    else:
        text = cat.two_pandas_urdf()
        model = pin.buildModelFromXML(text)
        geom = pin.buildGeomFromUrdfString(model, text, pin.GeometryType.VISUAL, [str(share)])
    return model, geom


@cache
def _mesh(path: str) -> Any:
    """A mesh file as trimesh reads it by itself (a scene of its parts, with their materials)."""
    return trimesh.load(path, force="scene")


def _colours_of(loaded: Any) -> set[tuple[int, int, int]]:
    """The distinct RGB colours a trimesh scene's meshes carry of their own (their material's
    base or diffuse colour, or their face or vertex colours); empty when none has one."""
    out: set[tuple[int, int, int]] = set()
    for mesh in loaded.geometry.values():
        visual = mesh.visual
        if isinstance(visual, trimesh.visual.ColorVisuals):
            if visual.kind is None:
                continue
            rows = visual.vertex_colors if visual.kind == "vertex" else visual.face_colors
            out |= {_rgb(row) for row in np.unique(rows, axis=0)}
            continue
        material = getattr(visual, "material", None)
        colour = getattr(material, "baseColorFactor", None)
        if colour is None:
            colour = getattr(material, "diffuse", None)
        if colour is not None:
            out.add(_rgb(colour))
    return out


def _rgb(colour: Any) -> tuple[int, int, int]:
    r, g, b = (int(c) for c in np.asarray(colour)[:3])
    return (r, g, b)


def _expected_colours(name: str) -> set[tuple[int, int, int]]:
    """Each visual's colour as the model gives it: its mesh file's own, else its URDF material's
    (pinocchio's meshColor where overrideMaterial says the URDF gave one), else NEUTRAL."""
    _, geom = _visual_model(name)
    out: set[tuple[int, int, int]] = set()
    for obj in geom.geometryObjects:
        own = _colours_of(_mesh(obj.meshPath)) if Path(obj.meshPath).is_file() else set()
        if own:
            out |= own
        elif obj.overrideMaterial:
            out.add(_rgb(np.round(255 * np.asarray(obj.meshColor))))
        else:
            out.add(NEUTRAL)
    return out


def _drawn_colours(app: App) -> tuple[set[tuple[int, int, int]], int]:
    """The distinct colours of the robot's meshes as the server sends them (each GLB read back),
    and how many meshes carry none (a renderer draws those its default white)."""
    assert app.scene.urdf_view is not None
    colours: set[tuple[int, int, int]] = set()
    bare = 0
    for handle in app.scene.urdf_view._meshes:
        data = handle.glb_data  # type: ignore[attr-defined]  # (a GlbHandle: add_mesh_trimesh's)
        loaded = trimesh.load(io.BytesIO(data), file_type="glb", force="scene")
        own = _colours_of(loaded)
        bare += not own
        colours |= own
    return colours, bare


def _close(a: set[tuple[int, int, int]], b: set[tuple[int, int, int]]) -> bool:
    """Every colour of ``a`` within COLOUR_TOL of one of ``b``, and the other way round."""

    def near(c: tuple[int, ...], pool: set[tuple[int, int, int]]) -> bool:
        return any(max(abs(x - y) for x, y in zip(c, d, strict=True)) <= COLOUR_TOL for d in pool)

    return all(near(c, b) for c in a) and all(near(c, a) for c in b)


def robot_points(app: App) -> np.ndarray:
    """Every vertex of the robot's visual meshes at the world's start configuration (world axes):
    pinocchio's geometry placements for the full model (the kept joints at q0, the locked ones
    at qpctrl.models's default posture) and the mesh files' vertices at their scale."""
    world = app.session.world
    name = world.scenario.model
    model, geom = _visual_model(name)
    q, rest = pin.neutral(model), default_posture(model)
    for joint in model.joints[1:]:
        if joint.nq == 1:
            q[joint.idx_q] = rest[joint.idx_q]
    for k, joint in enumerate(world.robot.joint_names):
        full = model.joints[model.getJointId(joint)]
        angle = float(world.q0[k])  # (a continuous joint: its cos and sin in the full model)
        q[full.idx_q : full.idx_q + full.nq] = (
            [angle] if full.nq == 1 else [math.cos(angle), math.sin(angle)]
        )
    data, gdata = model.createData(), geom.createData()
    pin.updateGeometryPlacements(model, data, geom, gdata, q)
    points = []
    for obj, placement in zip(geom.geometryObjects, gdata.oMg, strict=True):
        vertices = _shape_points(obj) * np.asarray(obj.meshScale)
        points.append(vertices @ placement.rotation.T + placement.translation)
    return np.vstack(points)


def _shape_points(obj: Any) -> np.ndarray:
    """A visual's points in its own axes: its mesh file's vertices, or a URDF primitive's
    extremes (a box's corners, a sphere's six poles, a cylinder's rims; coal's shapes)."""
    if Path(obj.meshPath).is_file():
        mesh: Any = trimesh.load(obj.meshPath, force="mesh")
        return np.asarray(mesh.vertices, dtype=float)
    shape = obj.geometry
    kind = type(shape).__name__
    if kind == "Box":
        half = np.asarray(shape.halfSide, dtype=float)
        return np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
    if kind == "Sphere":
        return float(shape.radius) * np.vstack((np.eye(3), -np.eye(3)))
    if kind in ("Cylinder", "Capsule"):
        r = float(shape.radius)
        h = float(shape.halfLength) + (r if kind == "Capsule" else 0.0)
        a = np.linspace(0.0, 2 * math.pi, 24, endpoint=False)
        rim = np.column_stack((r * np.cos(a), r * np.sin(a)))
        return np.vstack([np.column_stack((rim, np.full(len(a), z))) for z in (-h, h)])
    raise AssertionError(f"{obj.name}: a visual of a kind not handled here ({kind})")


def _pixels(
    points: np.ndarray, position: Any, look_at: Any, fov: float, size: tuple[float, float]
) -> np.ndarray:
    """Page pixels (x right, y down) of world points seen by a pinhole camera at ``position``
    looking at ``look_at``, +z up, vertical field of view ``fov``, in a view ``size`` px."""
    w, h = size
    forward = np.asarray(look_at, dtype=float) - np.asarray(position, dtype=float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = points - np.asarray(position, dtype=float)
    depth = rel @ forward
    assert np.all(depth > 0.0), "a point behind the camera"
    f = h / 2.0 / math.tan(fov / 2.0)
    return np.column_stack((w / 2 + f * (rel @ right) / depth, h / 2 - f * (rel @ up) / depth))


@pytest.fixture(scope="module")
def apps(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Callable[[str], App]]:
    """``apps(name)``: an App (any free port) on a scenario file of catalogue robot ``name``,
    paused, one per robot for the module."""
    folder = tmp_path_factory.mktemp("robot_view")
    made: dict[str, App] = {}

    def get(name: str) -> App:
        if name not in made:
            path = folder / f"{name}_view.toml"
            path.write_text(_scenario_text(name))
            app = App(port=0, scenario=str(path))
            if app.session.playing:
                app.toggle_play()
            made[name] = app
        return made[name]

    try:
        yield get
    finally:
        for app in made.values():
            app.close()


@pytest.mark.parametrize("name", NAMES)
def test_a_catalogue_robot_is_drawn_with_its_meshes_in_their_colours(
    apps: Callable[[str], App], name: str
) -> None:
    """``model = "NAME"``: the robot's own meshes drawn (its primitives before), each mesh in a
    colour the model gives it (its file's, else its URDF material's as pinocchio reads it, else
    NEUTRAL), the set of colours drawn the model's, none left to the renderer's default white."""
    app = apps(name)
    assert app.scene.meshes and app.scene.mesh_problem is None, app.scene.mesh_problem
    _, geom = _visual_model(name)
    assert app.scene.urdf_view is not None
    assert len(app.scene.urdf_view._meshes) >= len(geom.geometryObjects) > 0
    drawn, bare = _drawn_colours(app)
    assert bare == 0, f"{name}: {bare} meshes sent without a colour (drawn white)"
    expected = _expected_colours(name)
    assert _close(drawn, expected), f"{name}: drawn {sorted(drawn)}, the model's {sorted(expected)}"
    assert (255, 255, 255) not in drawn or (255, 255, 255) in expected


@pytest.mark.parametrize("name", NAMES)
def test_the_start_camera_frames_every_mesh_left_of_the_panel(
    apps: Callable[[str], App], name: str
) -> None:
    """With the camera the server gives a new tab (viser's initial camera, for a 960×600
    window), every vertex of the robot's meshes at the start (pinocchio's placements, the
    files' vertices) projects inside the view and left of the control panel (PANEL_LEFT, as
    Chromium lays it out at 960 px), and the robot fills at least a third of its height. The
    framing before (a 1280 px window's panel share, the joint frames only) put Baxter's right
    arm and the two Pandas' right arm under the panel."""
    app = apps(name)
    camera = app.server.initial_camera
    assert camera.up is not None and np.allclose(camera.up, (0.0, 0.0, 1.0))
    px = _pixels(robot_points(app), camera.position, camera.look_at, float(camera.fov), VIEW)
    x, y = px[:, 0], px[:, 1]
    where = f"{name}: x {x.min():.0f} to {x.max():.0f} px, y {y.min():.0f} to {y.max():.0f} px"
    assert x.min() >= 0.0 and x.max() <= PANEL_LEFT, f"{where} (the panel from {PANEL_LEFT})"
    assert y.min() >= 0.0 and y.max() <= VIEW[1], where
    assert (y.max() - y.min()) / VIEW[1] >= 1 / 3, where


def test_the_dropdown_shows_the_scenario_open(tmp_path: Path) -> None:
    """After ``app.py --scenario FILE`` the Scenario dropdown holds FILE's entry; a shipped one
    chosen and opened from it loads and shows; a load by path from Python (FILE again) shows
    FILE's entry again, not the last one chosen; a choice not opened yet stays as chosen."""
    text = (Path(__file__).parents[1] / "scenarios" / "point_to_point.toml").read_text()
    path = tmp_path / "my_nao.toml"
    path.write_text(text.replace('name = "point_to_point"', 'name = "my_nao"', 1))
    app = App(port=0, scenario=str(path))
    try:
        assert app.session.world.base.name == "my_nao"
        assert app.panel.scenario.value == str(path)
        assert {"benchmark", "fast_move"} <= set(app.panel.scenario.options)  # (shipped: kept)
        app.load_entry("fast_move")
        assert app.session.world.base.name == "fast_move"
        assert app.panel.scenario.value == "fast_move"
        app.load(path)  # (by path, as a test or a replay does)
        assert app.session.world.base.name == "my_nao"
        assert app.panel.scenario.value == str(path)
        app.panel.scenario.value = "benchmark"  # type: ignore[misc]  # a choice, not loaded yet
        app.toggle_play()  # (a sync: the choice is kept, the value in force did not change)
        assert app.panel.scenario.value == "benchmark"
    finally:
        app.close()


# -- in a browser --------------------------------------------------------------------------------------
#: the two whose right arm went under the panel (Baxter's meshes: 29 s in software WebGL, the slow
#: tier; the start camera's framing of every robot is checked fast without a browser, above)
BROWSER_ROBOTS = (pytest.param("baxter", marks=pytest.mark.slow), "two_pandas")


@pytest.fixture(scope="module")
def context(ui_kit: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    with ui_kit.browser_context(tmp_path_factory.mktemp("chromium-robot-view")) as ctx:
        yield ctx


@pytest.mark.parametrize("name", BROWSER_ROBOTS)
def test_the_tabs_camera_frames_the_robot_clear_of_the_panel(
    apps: Callable[[str], App], context: Any, ui_kit: ModuleType, name: str
) -> None:
    """A 960×600 tab on the robot: once the tab has reported its window and been framed for it,
    every mesh vertex at the start, projected with the camera the tab reports (ui_kit.project),
    is inside the 3-D view and left of the control panel's box as the page lays it out; the
    dropdown shows the scenario file open. The tab's picture: tests/output/robot_view_NAME.png."""
    kit, app = ui_kit, apps(name)
    page, client = kit.open_tab(context, app, settled=False, dpr=kit.RENDER_DPR)
    try:
        scene = app.scene

        def framed() -> bool:  # (framed again for its window's shape once known: App._reframe)
            if not kit._camera_known(client):
                return False
            camera = client.camera
            f = framing(app.session.world, float(camera.fov),
                        float(camera.image_width) / float(camera.image_height),
                        reach=scene.gizmo_reach, object_dims=scene.object_dims,
                        extent=scene._extent)  # fmt: skip
            return bool(
                np.allclose(camera.position, f.position, atol=1e-3)
                and np.allclose(camera.look_at, f.look_at, atol=1e-3)
            )

        kit.wait_until(framed, what="the tab framed for its window", timeout=90.0)
        kit.wait_until(lambda: page.evaluate(kit.PANEL_JS, False) is not None, what="the panel")
        kit.close_toast(page)
        # the page drawn the same for a second (its late camera reports in: a tab still loading
        # reported viser's default camera, or the point looked at lost, after the framing), and
        # the camera it reports then is the framing's
        kit.screenshot_when(page, lambda image: True, quiet=1.0)
        kit.wait_until(framed, what="the tab framed once settled", timeout=60.0)
        canvas = kit.canvas_box(page)
        panel = page.evaluate(kit.PANEL_JS, False)
        assert canvas["width"] == VIEW[0] and canvas["height"] == VIEW[1], canvas
        assert abs(panel[0] - PANEL_LEFT) <= 2.0, f"the panel starts at {panel[0]} px"
        camera = client.camera
        points = robot_points(app)
        px = np.array(
            [kit.project(camera, canvas, p) for p in points[:: max(1, len(points) // 4000)]]
        )
        x, y = px[:, 0], px[:, 1]
        where = f"{name}: x {x.min():.0f} to {x.max():.0f} px, y {y.min():.0f} to {y.max():.0f}"
        assert x.min() >= canvas["x"] and x.max() <= panel[0], f"{where} (the panel at {panel[0]})"
        assert y.min() >= canvas["y"] and y.max() <= canvas["y"] + canvas["height"], where
        shown = page.get_by_role("combobox", name="Scenario").input_value()
        assert shown == app.entry and shown.endswith(f"{name}_view.toml"), shown
        kit.OUTPUT.mkdir(exist_ok=True)
        page.screenshot(path=str(kit.OUTPUT / f"robot_view_{name}.png"))
    finally:
        page.close()
