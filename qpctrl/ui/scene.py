"""The UI's 3-D scene (viser): the robot from its URDF (the scenario's own file, or a catalogue
robot's, with its meshes when they all load, each in its file's or its URDF's colours or a neutral
grey, lit by a key and a fill light; else the model's primitive geometry, with each mesh not found
named in the messages and the log), the held object, a body between the arms' bases,
the ground grid and the world axes, the target gizmo (and the plane's, in point-on-plane mode),
the stack's half-spaces and a gizmo for each of its other tasks with a target (its handle: a drag
sets that term's target, :meth:`Scene._draw_term_gizmos`), warning markers on joints near a limit,
and the ghost with its own object. In compliance mode
(002, Jazidie et al. 1993) the target gizmo gives way to the force gizmo at the object's rest (in
the plane), with the force drawn as a purple arrow at the object's centre (from it to where the
gizmo is for that force at rest: the gizmo's gain), the obstacles as translucent thin boxes (red while a link's centreline is
inside), each virtual object as a frame on its link (x along it), and the object's and the
virtual objects' displacements from their rests as arrows magnified :attr:`Scene.arrow_scale`
times.

The camera frames the robot at load (its meshes' extent included), with the object and the
target's gizmo at each of the scenario's waypoints (:func:`framing`: their bounding box at most
80 % of the view's height, the gizmo inside the view, left of the control panel as it is in a
960 × 600 window: :data:`VIEW`). Static
geometry is built once per robot: a reset or a mode change on the same robot keeps it. A draw sends
only what changed (viser skips unchanged properties; the joints are not updated when q is not).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import tempfile
import warnings
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import viser
from viser.extras import ViserUrdf

from qpctrl.checks import shorten, shorten_path
from qpctrl.errors import ModelError
from qpctrl.kinematics import ClosedChain, ObjectFrame
from qpctrl.models import Robot, resolve_path

from . import compliance as cm
from . import mujoco_mode
from . import stack as stack_ui
from .guard import LOG
from .session import AT_LIMIT, NEAR_LIMIT, Session, World, _frame_with_z

ROBOT_FRACTION = 0.8  #: the robot's bounding box's projection: this fraction of the view's height
GIZMO_MARGIN = 0.06  #: the target gizmo's tips stay this far (of the half-view) inside its edges
GIZMO_SIZE = 0.25  #: the target gizmo's arrows' length, of the robot's size (:func:`gizmo_scale`)
WIDTH_FRACTION = 0.95  #: ... and within this fraction of the free half-width left of the panel
PANEL_PX = 400.0  #: the width viser's control panel (control_width "large") covers on the right
#: the window the framing is made for, the smallest the UI is made for: a client reports its
#: canvas in device pixels at a varying pixel ratio, not its window's width, so the panel's share
#: of the width is taken as this window's (42 %); in a wider window it covers less, and a robot
#: framed for this one stays clear of it (its shape, 16:10, until the client reports its own)
VIEW = (960.0, 600.0)
#: viser's camera before a tab applies the one the server sets (position, point looked at)
VIEWER_CAMERA = ((3.0, 3.0, 3.0), (0.0, 0.0, 0.0))
#: a mesh that neither its file nor its URDF colours: a mid grey with a blue cast, dark enough to
#: read against the white background and the ground grid, light enough to show its shading
NEUTRAL = (150, 156, 168)
#: the scene's lights (the default ones light from straight above, and the environment map at
#: full intensity lights every side alike: light meshes looked flat and washed out): the
#: environment dimmed to this, a key light from the camera's side (front, left, above) and a
#: weaker fill from the other side, so that a link's sides differ in shade
ENVIRONMENT = 0.2
KEY_LIGHT = ((1.2, 0.9, 1.6), 1.2)  #: (where it shines from, world axes; intensity)
FILL_LIGHT = ((0.4, -1.5, 0.6), 0.4)
WARNING = (255, 150, 0)  #: joints within NEAR_LIMIT of a limit
AT_LIMIT_COLOUR = (220, 30, 30)  #: joints at a limit
#: the ghost: translucent magenta (no other node's colour), its surfaces inflated by GHOST_SHELL
#: of the robot's size along their normals, so that where it overlaps the robot it shows as a
#: tinted shell around it instead of hiding inside
GHOST = (0.86, 0.2, 0.78, 0.4)
GHOST_OBJECT = (219, 51, 199)
GHOST_SHELL = 0.008
OBJECT = (230, 150, 40)
WALL = (120, 125, 135)  #: an obstacle
WALL_HIT = (230, 40, 40)  #: an obstacle a link's centreline is inside
FORCE = (112, 72, 232)  #: the force arrow (purple: not one of the gizmo's axis colours)
VIRTUAL = (47, 158, 68)  #: a virtual object (translucent under the object-only design)
VIRTUAL_ARROW = (8, 127, 91)  #: its displacement arrow
SQUEEZE = (200, 40, 120)  #: the MuJoCo plant's internal force on the object (issue 32)
#: rad: a joint that moved less since it was last drawn is not sent again (a robot converging
#: on its target moves by ~1e-10 rad a step: invisible, and ~60 kB/s a tab)
STILL_RAD = 1e-7
#: the drawn layers a user can hide (the View folder's toggles), each shown at the start
LAYERS = ("robot", "object", "ghost", "targets", "plane", "object frame", "joint axes",
          "joint markers", "forces", "obstacles", "ground and world axes", "half-spaces")  # fmt: skip
FOLLOW_STEP = 0.002  #: the object's motion (of the robot's size) a following camera waits for
#: m: a tab's camera report this near the path of the follow's last moves is a late one (stale)
FOLLOW_TOL = 1e-6
HIDDEN_LAYERS = ("object frame", "joint axes")  #: the layers hidden at the start
MESHES_NAMED = 3  #: meshes not found named in the message (the count says how many more)
HALF_SPACE = (70, 190, 120)  #: a stack's half-space: its plane (translucent) and its normal
HALF_SPACE_SIDE = 0.12  #: m: the side of the square drawn for a half-space's plane
HALF_SPACE_NORMAL = 0.05  #: m: the length of its normal's arrow
#: a stack task's target gizmo (qpctrl.ui.stack.target_handles): its size, of the target gizmo's
TERM_GIZMO = 0.5
#: the handles each target kind of a stack task gets: arrows (a point), rings (an orientation)
#: or both (a pose, a plane), as viser's transform controls' (disable_axes, disable_rotations)
TERM_HANDLES: dict[str, tuple[bool, bool]] = {
    "point": (False, True),
    "orientation": (True, False),
    "pose": (False, False),
    "plane": (False, False),
}


def _wxyz(R: np.ndarray) -> np.ndarray:
    q = pin.Quaternion(np.asarray(R, dtype=float))
    return np.array([q.w, q.x, q.y, q.z])


def _flat(world: World) -> bool:
    """The robot's joints at q0 lie in a horizontal plane (a planar robot)."""
    data = world.robot.model.createData()
    pin.forwardKinematics(world.robot.model, data, world.q0)
    z = np.array([m.translation[2] for m in data.oMi])
    return bool(np.ptp(z) < 1e-6)


def _yaw(angle: float) -> np.ndarray:
    """The rotation by ``angle`` (rad) about z."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _on_path(p: np.ndarray, points: list[np.ndarray], tol: float) -> bool:
    """``p`` within ``tol`` of the polyline through ``points`` (the camera positions a follow set,
    in order), short of its end: a report of where the camera was, or was going."""
    for a, b in itertools.pairwise(points):
        ab = b - a
        n2 = float(ab @ ab)
        t = 0.0 if n2 == 0.0 else min(max(float((p - a) @ ab) / n2, 0.0), 1.0)
        if t < 1.0 and float(np.linalg.norm(a + t * ab - p)) <= tol:
            return True
    return False


def rotation_of(wxyz: Any) -> np.ndarray:
    """A rotation matrix from a (w, x, y, z) quaternion (normalised); ValueError unless 4 finite
    numbers, not all (nearly) zero."""
    try:
        v = np.asarray(wxyz, dtype=float)
    except (TypeError, ValueError):
        v = np.full(1, np.nan)
    if v.shape != (4,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-12:
        raise ValueError(f"orientation: expected a finite quaternion (w, x, y, z), got {wxyz!r}")
    w, x, y, z = (float(c) for c in v)
    return np.asarray(pin.Quaternion(w, x, y, z).normalized().toRotationMatrix())


def _report_failure(done: Future[None]) -> None:
    """A gizmo's receiver failing otherwise than on its input (which it reports): in the log."""
    exc = done.exception() if not done.cancelled() else None
    if exc is not None:
        LOG.error(f"gizmo: {exc!r}")


def mesh_file(fname: str, urdf: Path) -> Path:
    """Where a URDF's mesh ``fname`` is: ``package://`` resolved (ModelError when its package or
    file is not found), ``file://`` and absolute paths as they are, others from the URDF's folder."""
    if fname.startswith("file://"):
        return Path(fname[len("file://") :])
    if "://" in fname:
        return resolve_path(fname, "mesh", urdf.parent)
    p = Path(fname)
    return p if p.is_absolute() else urdf.parent / p


def urdf_with_meshes(path: Path) -> tuple[Any | None, str | None]:
    """The URDF at ``path`` loaded with its meshes to draw (yourdfpy), or None and why not: each
    visual mesh that cannot be found is named (its link, the file as the URDF writes it, where it
    was looked for), a mesh that does not load, a file that does not parse. (None, None): a URDF
    with no visual geometry (the model's primitives are drawn)."""
    import yourdfpy

    try:
        bare = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=False)
    except Exception as exc:  # yourdfpy's and lxml's own errors: named, never raised
        return None, f"{shorten_path(path)} could not be read to draw it: {exc}"
    missing: list[str] = []
    visuals = meshes = 0
    for link in bare.robot.links:
        for visual in link.visuals:
            visuals += 1
            mesh = visual.geometry.mesh if visual.geometry is not None else None
            if mesh is None:
                continue
            meshes += 1
            try:
                found = mesh_file(mesh.filename, path)
                where = (
                    "" if found.is_file() else f"no file {shorten_path(os.path.normpath(found))}"
                )
            except ModelError as exc:  # (its text starts with the field and the file: said before)
                where = str(exc).removeprefix("mesh: ").removeprefix(f"{mesh.filename!r}: ")
            if where:
                missing.append(f"{link.name}: {shorten_path(mesh.filename)} ({where})")
    if missing:
        shown = "; ".join(missing[:MESHES_NAMED])
        more = f"; and {len(missing) - MESHES_NAMED} more" if len(missing) > MESHES_NAMED else ""
        return None, f"{len(missing)} of {meshes} meshes not found: {shown}{more}"
    if not visuals:
        return None, None
    try:
        urdf = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=True,
                                  filename_handler=lambda fname: str(mesh_file(fname, path)))  # fmt: skip
    except Exception as exc:  # a mesh file that does not load (trimesh's own error)
        return None, f"its meshes could not be loaded: {exc}"
    drawn = len(urdf.scene.geometry) if urdf.scene is not None else 0
    if drawn < visuals:
        return (
            None,
            f"{visuals - drawn} of {visuals} visuals could not be loaded (a mesh file unreadable?)",
        )
    return urdf, None


def catalogue_urdf(name: str, folder: Path) -> Path | None:
    """The URDF the catalogue robot ``name`` (``model = NAME``: qpctrl.models.catalogue) is
    built from, to draw its meshes: its file, or a composed model's URDF text written to
    ``folder`` (its meshes its parts' ``package://`` files); None for a robot not in it, or a
    composed one without its text."""
    from qpctrl.models import catalogue as cat

    entry = cat.ENTRIES.get(name)
    if entry is None:
        return None
    if entry.compose is None:
        return resolve_path(entry.source, "urdf")
    if entry.urdf_text is None:
        return None
    path = folder / f"{name}.urdf"
    path.write_text(entry.urdf_text())
    return path


def has_colour(mesh: Any) -> bool:
    """A trimesh mesh carries a colour of its own: face or vertex colours (its file's, or its
    URDF material's, which yourdfpy writes into them), or a material with a base colour, a
    diffuse colour or a texture (a COLLADA or glTF file's)."""
    import trimesh

    visual = mesh.visual
    if isinstance(visual, trimesh.visual.ColorVisuals):
        return visual.kind is not None
    material = getattr(visual, "material", None)
    return material is not None and any(
        getattr(material, attr, None) is not None
        for attr in ("baseColorFactor", "baseColorTexture", "diffuse", "image")
    )


def shade_meshes(urdf: Any) -> int:
    """Colour each visual mesh of ``urdf`` (yourdfpy, loaded with its scene) that has no colour
    of its own (:func:`has_colour`) :data:`NEUTRAL`, in place; the others keep their file's or
    their URDF's colours. How many were shaded."""
    import trimesh

    shaded = 0
    for mesh in urdf.scene.geometry.values():
        if not has_colour(mesh):
            mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=(*NEUTRAL, 255))
            shaded += 1
    return shaded


def mesh_points(urdf: Any, cfg: np.ndarray) -> np.ndarray:
    """The corners of each visual mesh's bounding box (in the mesh's own axes) with ``urdf``
    (yourdfpy) at ``cfg`` (its actuated joints' values), in world axes: the drawn robot's
    extent, which its joint frames alone miss (an arm's links are ~10 cm thick)."""
    urdf.update_cfg(cfg)
    scene = urdf.scene
    points = []
    for node in scene.graph.nodes_geometry:
        T, name = scene.graph.get(node)
        mesh = scene.geometry.get(name)
        if mesh is None or not len(mesh.vertices):
            continue
        corners = box_corners(np.mean(mesh.bounds, axis=0), np.eye(3), np.ptp(mesh.bounds, axis=0))
        points.append(corners @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3])
    return np.vstack(points) if points else np.zeros((0, 3))


def drawn_posture(urdf: Any, locked: dict[str, float]) -> np.ndarray:
    """The drawn URDF's actuated joints' values where the model's q does not give them: a
    locked joint at its scenario's value, a joint the model locked without one at 0, or at the
    middle of its range where 0 is outside it (as qpctrl.models locks it:
    models.loading.default_posture)."""
    values = []
    for name, joint in zip(urdf.actuated_joint_names, urdf.actuated_joints, strict=True):
        value = locked.get(name)
        if value is None:
            lo = getattr(joint.limit, "lower", None)
            hi = getattr(joint.limit, "upper", None)
            value = 0.0
            if lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi):
                value = 0.5 * (lo + hi) if lo <= hi and (lo > 0.0 or hi < 0.0) else 0.0
        values.append(float(value))
    return np.array(values)


def window(client: viser.ClientHandle) -> tuple[float, float] | None:
    """The client's canvas size (device pixels), or None before its first camera message."""
    try:
        camera = client.camera
        w, h = float(camera.image_width), float(camera.image_height)
    except (AssertionError, AttributeError):  # viser asserts before the first camera message
        return None
    return (w, h) if w > 0 and h > 0 else None


class JointPoser:
    """A :class:`ViserUrdf`'s joint frames posed from a configuration of its actuated joints (its
    own ``update_cfg`` order), as its ``update_cfg`` poses them, but sending only the frames whose
    joint moved by more than :data:`STILL_RAD` since they were last sent, and without its scene
    graph's forward kinematics: with a mesh robot's 59 joint frames its ``update_cfg`` took ~20 ms a
    draw (each frame's transform from the scene graph, then converted and compared), which held
    the control loop at 23-39 Hz; this takes ~0.1 ms per joint that moved."""

    def __init__(self, view: ViserUrdf) -> None:
        urdf = view._urdf
        names = list(urdf.actuated_joint_names)
        joints = list(view._joint_map_values)
        self.frames: list[Any] = list(view._joint_frames)
        self.scale = float(view._scale)
        count = len(joints)
        self.origin = np.array([np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)
                                for j in joints]).reshape(count, 4, 4)  # fmt: skip
        self.axis = np.zeros((count, 3))
        self.kind = np.zeros(count, dtype=int)  #: 0 fixed (and floating, planar), 1 turns, 2 slides
        self.index = np.full(count, -1)  #: its value's index in the configuration (-1: none)
        self.multiplier = np.ones(count)
        self.offset = np.zeros(count)
        for i, j in enumerate(joints):
            if j.type not in ("revolute", "continuous", "prismatic"):
                continue
            self.kind[i] = 2 if j.type == "prismatic" else 1
            axis = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=float)
            self.axis[i] = axis / max(float(np.linalg.norm(axis)), 1e-12)
            if j.mimic is not None:  # (yourdfpy's rule: a mimic of a joint not actuated stays)
                self.index[i] = names.index(j.mimic.joint) if j.mimic.joint in names else -1
                self.multiplier[i], self.offset[i] = j.mimic.multiplier, j.mimic.offset
            elif j.name in names:
                self.index[i] = names.index(j.name)
        self.sent = np.full(count, np.nan)  #: each joint's value last sent (NaN: never)
        self._values = np.zeros(count)

    def update(self, cfg: np.ndarray) -> int:
        """Send the frames whose joint moved (all at the first call); how many were sent."""
        values = self._values
        values[:] = self.offset
        has = self.index >= 0
        values[has] += np.asarray(cfg, dtype=float)[self.index[has]] * self.multiplier[has]
        moved = np.isnan(self.sent) | ((self.kind > 0) & (np.abs(values - self.sent) > STILL_RAD))
        for i in np.flatnonzero(moved):
            T = self.origin[i]
            v = float(values[i])
            if self.kind[i] == 1:
                R = T[:3, :3] @ pin.exp3(self.axis[i] * v)
                t = T[:3, 3]
            elif self.kind[i] == 2:
                R = T[:3, :3]
                t = T[:3, 3] + T[:3, :3] @ (self.axis[i] * v)
            else:
                R, t = T[:3, :3], T[:3, 3]
            frame = self.frames[i]
            frame.wxyz = _wxyz(R)
            frame.position = t * self.scale
            self.sent[i] = v
        return int(moved.sum())


@dataclass(frozen=True)
class Framing:
    """The bounding box of the robot at its start and of the object at the scenario's waypoints
    (:func:`framing`), and the camera that frames it."""

    centre: np.ndarray
    size: float  #: the robot's box's largest side (m)
    floor: float  #: z of the robot's box's bottom
    position: np.ndarray
    look_at: np.ndarray


def gizmo_scale(size: float, object_dims: tuple[float, ...]) -> float:
    """The target gizmo's scale (its arrows' length and its rings' radius, m) for a robot whose
    bounding box's largest side is ``size`` holding an object of ``object_dims``: a quarter of
    the robot's size (~14 % of the view's height), which the framing keeps in view at every
    waypoint with the robot at ~75 % of the view's height (it is drawn over the object, never
    hidden inside it). (It was 15 % while the framing saw the start only and the object's last
    waypoints took the gizmo out of the view at the left; docs/ui.md "The viewer".)"""
    return max(0.2 * max(object_dims), GIZMO_SIZE * size)


def gizmo_tips(position: Any, rotation: Any, reach: float) -> np.ndarray:
    """The tips of a transform gizmo's three arrows (along its frame's x, y and z, ``reach`` m
    long, from ``position``): its rings are quarter arcs between them."""
    return np.asarray(position, dtype=float) + reach * np.asarray(rotation, dtype=float).T


def gizmo_points(position: Any, rotation: Any, reach: float) -> np.ndarray:
    """A transform gizmo's extremes: its arrows' tips (:func:`gizmo_tips`) and its rings' middles
    (the quarter arcs between two tips bulge out of the line between them to ``reach`` from
    ``position`` at 45°)."""
    p = np.asarray(position, dtype=float)
    axes = reach * np.asarray(rotation, dtype=float).T
    arcs = [(axes[i] + axes[j]) / math.sqrt(2.0) for i, j in ((0, 1), (1, 2), (0, 2))]
    return np.vstack((p + axes, p + np.array(arcs)))


def waypoint_targets(world: World) -> list[pin.SE3]:
    """The targets the scenario's waypoints lead to (the world's scenario: its mode applied), the
    start first, as :func:`scenarios.runner.build_task` makes them and the target's gizmo is drawn
    at them (:meth:`Session.target`): a point target at the start object point plus the
    waypoint's ``offset`` (the world's axes); a pose at that point turned by the waypoint's
    ``rotation`` (a rotation vector, from the start orientation); a plane's point at the start
    object point moved by ``height`` along the waypoint's normal, its frame's z along it. A
    compliance world plays no waypoints: its start only."""
    start = ObjectFrame(world.robot).initial
    p0, R0 = np.array(start.translation), np.array(start.rotation)
    spec = world.scenario.task
    waypoints = spec.waypoints if world.compliance is None else ()
    if world.plane:
        first = np.asarray(spec.waypoints[0].normal if spec.waypoints else (0.0, 0.0, 1.0), float)
        targets = [pin.SE3(_frame_with_z(first), p0)]
        for w in waypoints:
            u = np.asarray(w.normal, dtype=float) / float(np.linalg.norm(w.normal))
            targets.append(pin.SE3(_frame_with_z(u), p0 + float(w.height) * u))
        return targets
    if world.pose:
        return [pin.SE3(R0, p0)] + [
            pin.SE3(pin.exp3(np.asarray(w.rotation, dtype=float)) @ R0, p0 + np.asarray(w.offset))
            for w in waypoints
        ]
    return [pin.SE3(np.eye(3), p0)] + [
        pin.SE3(np.eye(3), p0 + np.asarray(w.offset, dtype=float)) for w in waypoints
    ]


def box_corners(position: Any, rotation: Any, dims: Any) -> np.ndarray:
    """The 8 corners of a box of sides ``dims`` centred at ``position``, turned by ``rotation``."""
    half = 0.5 * np.asarray(dims, dtype=float)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return np.asarray(position, dtype=float) + (signs * half) @ np.asarray(rotation, float).T


def object_dims_of(world: World) -> tuple[float, float, float]:
    """The drawn object's box (m): 4 cm deep and high, 2 cm short of the hands' distance at q0
    (from one contact to the other) across."""
    data = world.robot.model.createData()
    pin.framesForwardKinematics(world.robot.model, data, world.q0)
    a, b = world.robot.contacts or world.robot.loop_frames
    width = float(np.linalg.norm(data.oMf[world.robot.frame_id(a)].translation
                                 - data.oMf[world.robot.frame_id(b)].translation))  # fmt: skip
    return (0.04, max(width - 0.02, 0.02), 0.04)


def free_fraction(width_px: float) -> float:
    """The fraction of a view ``width_px`` wide left of the control panel (at least half)."""
    return max(0.5, 1.0 - PANEL_PX / max(float(width_px), 1.0))


def framing(
    world: World,
    fov: float,
    aspect: float = VIEW[0] / VIEW[1],
    free: float | None = None,
    reach: float = 0.0,
    object_dims: tuple[float, ...] = (),
    extent: np.ndarray | None = None,
) -> Framing:
    """Frame the robot: its joints, frames and object at q0, seen from the front, to the side and
    above (a robot lying flat in a horizontal plane, as the planar ones do: from above, tilted
    towards its bases, which are then at the bottom of the view), at the distance where their bounding box's projection is ``ROBOT_FRACTION`` of the
    view's height (vertical field of view ``fov``, rad) and within WIDTH_FRACTION of the half-width
    left of the control panel from its middle, centred there (``free``: its fraction of the width, by
    default that of a VIEW-sized window). The box includes the points the object will visit: the
    scenario's waypoint targets (:func:`waypoint_targets`; between two, the object moves along
    the line joining them), and the object's box (``object_dims``, in its start orientation, or
    the target's in a pose task) at each. ``reach`` (m): the target gizmo's arrows' length: its
    extremes (:func:`gizmo_points`) at each target are kept inside the view too, left of the
    panel; the framing's ``size`` is the robot's. ``extent``: points of the drawn geometry at q0
    (its meshes' boxes' corners, :func:`mesh_points`), in the robot's box too."""
    free = free_fraction(VIEW[0]) if free is None else min(max(float(free), 0.2), 1.0)
    data = world.robot.model.createData()
    pin.framesForwardKinematics(world.robot.model, data, world.q0)
    chain = ClosedChain(world.robot)  # (the object at q0, not where it is now)
    chain.update(world.q0)
    held = ObjectFrame(world.robot)
    held.update(chain)
    robot = np.array([f.translation for f in data.oMf] + [held.position])
    if extent is not None and len(extent):
        robot = np.vstack((robot, np.asarray(extent, dtype=float).reshape(-1, 3)))
    size = max(float((robot.max(axis=0) - robot.min(axis=0)).max()), 0.05)
    floor = float(robot[:, 2].min())
    # where the object goes (its box at each waypoint's target) and the gizmo there: the box
    # holds the first, the gizmo's extremes stay inside the view, not in the box
    targets = waypoint_targets(world)
    R0 = np.array(held.rotation)
    visited = [robot] + [
        box_corners(t.translation, t.rotation if world.pose else R0, object_dims)
        if object_dims
        else np.array([t.translation])
        for t in targets
    ]
    points = np.vstack(visited)
    tips = (
        np.vstack([gizmo_points(t.translation, t.rotation, reach) for t in targets])
        if reach > 0.0
        else np.zeros((0, 3))
    )
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    flat = float(hi[2] - lo[2]) < 1e-3 * size
    direction = np.array([0.0, -0.35, 1.0]) if flat else np.array([1.0, 0.6, 0.75])
    direction /= np.linalg.norm(direction)
    forward = -direction
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan = math.tan(fov / 2.0)

    def camera(d: float) -> np.ndarray:
        # at distance d, shifted sideways so that the box's centre is at the middle of the free
        # part of the view: normalised u = free - 1 (u from -1 at the left to 1)
        return centre + d * direction + (1.0 - free) * d * tan * aspect * right

    def fractions(d: float) -> tuple[float, float]:
        # seen from camera(d), in normalised view coordinates (-1 to 1): half the box's height,
        # and how far its farther side reaches from the middle of the free part (u = free - 1)
        rel = corners - camera(d)
        z = rel @ forward
        v, u = (rel @ up) / (z * tan), (rel @ right) / (z * tan * aspect)
        # (seen from above, the near side is the larger: within the view's middle ± the fraction)
        half = float(np.abs(v).max()) if flat else float(v.max() - v.min()) / 2.0
        return half, float(np.abs(u - (free - 1.0)).max())

    def tips_out(d: float) -> bool:
        # a gizmo's tip outside the view (less GIZMO_MARGIN) or the free part of its width
        rel = tips - camera(d)
        z = rel @ forward
        v, u = (rel @ up) / (z * tan), (rel @ right) / (z * tan * aspect)
        edge = 1.0 - GIZMO_MARGIN
        return bool(len(tips)) and bool(
            (np.abs(v) > edge).any()
            or (u < -edge).any()
            or (u > 2.0 * free - 1.0 - GIZMO_MARGIN).any()
        )

    near, far = 0.6 * size, 50.0 * size  # the projection shrinks with the distance: bisect
    for _ in range(60):
        d = 0.5 * (near + far)
        height, reach = fractions(d)
        too_big = height > ROBOT_FRACTION or reach > WIDTH_FRACTION * free or tips_out(d)
        near, far = (d, far) if too_big else (near, d)
    position = camera(far)
    look_at = position - far * direction
    return Framing(centre, size, floor, position, look_at)


class Scene:
    """See the module docstring. ``on_target(position, wxyz)``, ``on_plane(position, wxyz)`` and
    ``on_force(position, wxyz)`` are called with a gizmo's pose when a user moves it (validated
    there: :func:`rotation_of`)."""

    def __init__(
        self,
        server: viser.ViserServer,
        on_target: Callable[[np.ndarray, np.ndarray], None],
        on_plane: Callable[[np.ndarray, np.ndarray], None],
        on_force: Callable[[np.ndarray, np.ndarray], None] | None = None,
    ) -> None:
        self.server = server
        self.on_target = on_target
        self.on_plane = on_plane
        self.on_force = on_force  #: compliance mode: the force gizmo moved (position, rotation)
        self.force_gizmo: Any = None
        self._compliance_nodes: list[Any] = []
        self.arrow_scale = 100.0  #: the displacement arrows' magnification (cm.ARROW_SCALE)
        self._tmp = tempfile.TemporaryDirectory(prefix="qpctrl-scene-")
        self._robot_key: tuple[Any, ...] | None = None
        self._count = 0
        self.meshes = False  #: the robot drawn with its URDF's meshes (else primitives)
        #: why the scenario's URDF is drawn as primitives (its meshes not found, ...), or None
        self.mesh_problem: str | None = None
        self._body_box: Any = None
        self._locked: dict[str, float] = {}  #: the drawn URDF's locked joints' scenario values
        #: the drawn meshes' boxes' corners at the framed world's q0 (None: drawn as primitives)
        self._extent: np.ndarray | None = None
        self.lights = self._light()
        self.framing: Framing | None = None
        #: the framing for a window's (fov, shape): :meth:`_window_framing`
        self._framings: dict[tuple[float, float], Framing] = {}
        self._world: World | None = None
        self.urdf_view: ViserUrdf | None = None
        self.ghost_view: ViserUrdf | None = None
        self.target_gizmo: Any = None
        self.plane_gizmo: Any = None
        self._drawn_q: np.ndarray | None = None
        self._drawn_ghost: np.ndarray | None = None
        self._mode_key: tuple[Any, ...] | None = None
        self.dragging = False
        #: each layer of LAYERS shown (True) or hidden by the user
        self.layers: dict[str, bool] = {k: k not in HIDDEN_LAYERS for k in LAYERS}
        self.follow = False  #: the clients' cameras keep the object in view as it moves
        self._followed: np.ndarray | None = None  #: where the object was when they last moved
        #: per client: the camera positions the follow set, the last one last
        self._camera_set: dict[int, list[np.ndarray]] = {}
        self.ground: list[Any] = []  #: the grid and the world axes
        self.plane_mesh: Any = None
        self._plane_mode = False  #: the task nodes are point-on-plane mode's
        #: the stack's half-spaces drawn, by term name: (square, normal arrow, what was sent)
        self._half_spaces: dict[str, tuple[Any, Any, tuple[Any, ...]]] = {}
        self._half_space_nodes = 0
        #: the stack's target gizmos drawn, by term name: (gizmo, its target kind, the term on)
        self._term_gizmos: dict[str, tuple[Any, str, bool]] = {}
        self._term_nodes = 0
        #: the term whose gizmo a user is dragging (the draw leaves it where it is), or None
        self.term_dragging: str | None = None
        #: a stack term's gizmo moved: (term name, position, wxyz); None: :meth:`_drag_term`
        self.on_term: Callable[[str, np.ndarray, np.ndarray], None] | None = None
        self._session: Session | None = None  #: the session last shown (the drags' receiver's)
        self._drawn_force: tuple[Any, ...] | None = None
        self.last_update = 0.0  #: time.perf_counter() of the last joint transform sent
        #: the gizmos' moves, one at a time, in the order they came (see _on_target)
        self._inbox = ThreadPoolExecutor(max_workers=1, thread_name_prefix="qpctrl-gizmo")

    def close(self) -> None:
        self._inbox.shutdown(wait=False, cancel_futures=True)
        self._tmp.cleanup()

    def _light(self) -> list[Any]:
        """The scene's lighting (:data:`ENVIRONMENT`, :data:`KEY_LIGHT`, :data:`FILL_LIGHT`):
        viser's environment map dimmed, a key and a fill light; the lights' handles."""
        scene = self.server.scene
        scene.configure_environment_map("city", environment_intensity=ENVIRONMENT)
        return [
            scene.add_light_directional(f"/lights/{name}", position=where, intensity=intensity)
            for name, (where, intensity) in (("key", KEY_LIGHT), ("fill", FILL_LIGHT))
        ]

    # -- building -----------------------------------------------------------------------------------
    def show(self, session: Session) -> None:
        """Build what the session's world needs that is not there yet (called from the loop when the
        world changed): the robot's geometry only for a new robot, the task's nodes per mode."""
        world = session.world
        self._session = session
        key = (world.robot.name, world.robot.nq, world.scenario.urdf, world.scenario.model_options)
        if key != self._robot_key:
            self._build_robot(world)
            self._robot_key = key
            self._mode_key = None
            if (
                self.mesh_problem
            ):  # named in the messages (kept while this robot is shown) and the log
                session.messages.hold("scene.meshes", "warning", self.mesh_problem)
                LOG.warning(self.mesh_problem)
            else:
                session.messages.clear("scene.meshes")
        mode_key = (key, world.mode, session.generation)
        if mode_key != self._mode_key:
            if self._world is not world:  # (another scenario's waypoints on the same robot)
                loaded = self._world is not None and self._world.base.name != world.base.name
                self._frame(world)
                if loaded:  # a scenario loaded: the tabs framed for it
                    for client in self.server.get_clients().values():
                        self.frame_client(client)
            self._build_task_nodes(world, session)
            self._mode_key = mode_key
        self._drawn_q = self._drawn_ghost = None

    def _build_robot(self, world: World) -> None:
        scene = self.server.scene
        with warnings.catch_warnings():  # ViserUrdf removes children its root removal took
            warnings.simplefilter("ignore", UserWarning)
            for view in (self.urdf_view, self.ghost_view):
                if view is not None:
                    view.remove()
        self._count += 1
        root, ghost_root = f"/robot{self._count}", f"/ghost{self._count}"
        for marker in getattr(self, "markers", []):  # (the other nodes are replaced by name)
            marker.remove()
        urdf, self.meshes = self._urdf(world)
        self.urdf_view = ViserUrdf(self.server, urdf, root_node_name=root)
        self.ghost_view = ViserUrdf(
            self.server, urdf, root_node_name=ghost_root, mesh_color_override=GHOST
        )
        self.ghost_view.show_visual = False
        self._poser, self._ghost_poser = JointPoser(self.urdf_view), JointPoser(self.ghost_view)
        # (any pose of the drawn robot goes through its poser, a caller of ViserUrdf's own
        # update_cfg too: the poser knows what each frame shows)
        self.urdf_view.update_cfg = self._poser.update  # type: ignore[method-assign, assignment]
        self.ghost_view.update_cfg = self._ghost_poser.update  # type: ignore[method-assign, assignment]
        names = list(self.urdf_view.get_actuated_joint_names())
        robot_names = world.robot.joint_names
        # the drawn URDF's joints from q: the robot's own, the locked ones at their values
        self._urdf_index = np.array(
            [robot_names.index(n) if n in robot_names else -1 for n in names]
        )
        self._urdf_fixed = drawn_posture(self.urdf_view._urdf, self._locked)
        self._urdf_mask = self._urdf_index >= 0
        self._cfg = self._urdf_fixed.copy()  # (filled in place by _urdf_cfg)
        fov = float(self.server.initial_camera.fov)
        self.object_dims = object_dims_of(world)
        # (the gizmo's reach from the robot's own size: the framing then keeps it in view)
        self.gizmo_reach = gizmo_scale(framing(world, fov).size, self.object_dims)
        f = self._frame(world)
        cell = 0.05 if f.size < 1.0 else 0.1
        grid = scene.add_grid(
            "/ground", width=max(2.0, 6 * f.size), height=max(2.0, 6 * f.size), cell_size=cell,
            section_size=5 * cell, position=(f.centre[0], f.centre[1], f.floor - 0.02),
        )  # fmt: skip
        axes = scene.add_frame("/world", axes_length=0.2 * f.size, axes_radius=0.004 * f.size)
        self.ground = [grid, axes]
        if not self.meshes and not _flat(world):  # (with its meshes it has its own; a planar
            self._body(world)  # robot's bases sit in its plane, on no body)
        if (self.meshes or _flat(world)) and self._body_box is not None:
            self._body_box.remove()
            self._body_box = None
        for client in self.server.get_clients().values():
            self.frame_client(client)
        self.object_box = scene.add_box("/object", color=OBJECT, dimensions=self.object_dims,
                                        opacity=0.85)  # fmt: skip
        self.object_frame = scene.add_frame("/object_frame", axes_length=0.12 * f.size,
                                            axes_radius=0.003 * f.size)  # fmt: skip
        for frame in self._poser.frames:  # the joint axes (a layer, shown at the start)
            frame.axes_length, frame.axes_radius = 0.06 * f.size, 0.0015 * f.size
        self.ghost_object = scene.add_box("/ghost_object", color=GHOST_OBJECT,
                                          dimensions=self.object_dims, opacity=0.4, visible=False)  # fmt: skip
        # a stopped ghost is frozen where it stopped: said so in 3-D too
        self.ghost_label = scene.add_label("/ghost_object/stopped", "ghost stopped (frozen)",
                                           font_screen_scale=0.8, anchor="bottom-center",
                                           position=(0.0, 0.0, 0.03), visible=False)  # fmt: skip
        self._inflate_ghost(GHOST_SHELL * f.size)
        # a marker per joint, shown in the warning colour near a limit
        radius = 0.045 * f.size
        self.markers = [
            scene.add_icosphere(f"/joints/{name}", radius=radius, color=WARNING, visible=False)
            for name in robot_names
        ]
        self._marker_state = [""] * len(robot_names)
        self._joint_ids = np.array([world.robot.model.getJointId(n) for n in robot_names])

    def _frame(self, world: World) -> Framing:
        """The framing of ``world`` (:func:`framing`: the robot, its meshes' extent at q0 when
        drawn with them, and the object and the target's gizmo at each of its waypoints) in a
        VIEW-sized window, kept with the world it frames and given to the tabs that connect later
        (viser's initial camera)."""
        self._extent = (
            mesh_points(self.urdf_view._urdf, self._urdf_cfg(world.q0).copy())
            if self.meshes and self.urdf_view is not None
            else None
        )
        f = framing(world, float(self.server.initial_camera.fov), reach=self.gizmo_reach,
                    object_dims=self.object_dims, extent=self._extent)  # fmt: skip
        self.framing, self._world = f, world
        self._framings.clear()
        self.server.initial_camera.position = tuple(f.position)
        self.server.initial_camera.look_at = tuple(f.look_at)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        return f

    def _inflate_ghost(self, distance: float) -> None:
        """Move the ghost's mesh vertices ``distance`` (m) out along their normals (its shell)."""
        import trimesh

        assert self.ghost_view is not None
        meshes: list[Any] = list(self.ghost_view._meshes)  # (viser's MeshHandles: colour override)
        for mesh in meshes:
            vertices = np.array(mesh.vertices, dtype=np.float64)
            faces = np.asarray(mesh.faces)
            if not len(vertices) or not len(faces):
                continue
            normals = trimesh.Trimesh(vertices, faces, process=False).vertex_normals
            mesh.vertices = (vertices + distance * normals).astype(np.float32)

    def set_layer(self, name: str, on: bool) -> None:
        """Show or hide one of :data:`LAYERS` (ValueError naming it otherwise)."""
        if name not in self.layers:
            raise ValueError(f"layer: expected one of {', '.join(LAYERS)}, got {shorten(name)}")
        self.layers[name] = bool(on)
        self.apply_layers()

    def apply_layers(self) -> None:
        """The nodes of each layer shown or hidden as :attr:`layers` says (those a draw shows
        by the state, the ghost, the markers, the forces, follow it at the next draw)."""
        shown = self.layers
        if self.urdf_view is not None:
            self.urdf_view.show_visual = shown["robot"]
        if self._body_box is not None:
            self._body_box.visible = shown["robot"]
        if getattr(self, "object_box", None) is not None:
            self.object_box.visible = shown["object"]
            self.object_frame.visible = shown["object frame"]
            for frame in self._poser.frames:
                frame.show_axes = shown["joint axes"]
        for node in self.ground:
            node.visible = shown["ground and world axes"]
        plane = self._plane_mode
        if self.target_gizmo is not None:
            self.target_gizmo.visible = shown["targets"] and not plane
        if self.plane_gizmo is not None:
            self.plane_gizmo.visible = shown["targets"]
        if self.plane_mesh is not None:
            self.plane_mesh.visible = shown["plane"]
        if self.force_gizmo is not None:
            self.force_gizmo.visible = shown["targets"]
        for gizmo, _, on in self._term_gizmos.values():
            gizmo.visible = shown["targets"] and on
        for node in getattr(self, "walls", []) + getattr(self, "virtual_frames", []):
            node.visible = shown["obstacles"]
        if not shown["joint markers"]:
            for marker in getattr(self, "markers", []):
                marker.visible = False
            self._marker_state = [""] * len(self._marker_state)
        self._drawn_force = None  # (the forces' arrows: drawn again)

    def _window_framing(self, fov: float, aspect: float) -> Framing:
        """The framing of the world framed (:meth:`_frame`) for a window of this shape and field
        of view, kept until the next (a tab's reframe polls it: ~10 ms each)."""
        assert self._world is not None
        key = (round(fov, 9), round(aspect, 9))
        found = self._framings.get(key)
        if found is None:
            found = framing(self._world, fov, aspect, reach=self.gizmo_reach,
                            object_dims=self.object_dims, extent=self._extent)  # fmt: skip
            if len(self._framings) > 16:  # (windows of many shapes: the latest kept)
                self._framings.clear()
            self._framings[key] = found
        return found

    def camera_state(self, client: viser.ClientHandle) -> str | None:
        """How a client's camera stands against the framing for its window (None: no report of
        its window yet): "framed" (its position and the point it looks at the framing's),
        "unset" (viser's default camera, reported by a tab still loading after the framing was
        sent, or the framing's position looking at another point: the point looked at lost, seen
        under load, the robot then centred in the view and its arm under the panel), or "moved"
        (anything else: a user's or a caller's camera)."""
        size = window(client)
        if size is None or self.framing is None or self._world is None:
            return None
        f = self._window_framing(float(client.camera.fov), size[0] / size[1])
        position = np.asarray(client.camera.position, dtype=float)
        look_at = np.asarray(client.camera.look_at, dtype=float)
        tol = 1e-4 * max(self.framing.size, 1.0)
        at = [np.allclose(position, g.position, atol=tol) for g in (f, self.framing)]
        if at[0] and np.allclose(look_at, f.look_at, atol=tol):
            return "framed"
        default = np.allclose(position, VIEWER_CAMERA[0]) and np.allclose(look_at, VIEWER_CAMERA[1])
        return "unset" if any(at) or default else "moved"

    def frame_client(self, client: viser.ClientHandle) -> None:
        """Point a client's camera at the robot (at load, and for a new robot), framed for the
        shape of the client's window once it has reported it (a VIEW-shaped one until then).
        The panel's share of the width is that of a VIEW-wide window: the client reports its
        canvas in device pixels at a varying pixel ratio, not the window's CSS width."""
        f = self.framing
        if f is None:
            return
        size = window(client)
        if size is not None and self._world is not None:
            f = self._window_framing(float(client.camera.fov), size[0] / size[1])
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.position = tuple(f.position)
        client.camera.look_at = tuple(f.look_at)

    def _urdf(self, world: World) -> tuple[Any, bool]:
        """The URDF drawn: the scenario's own (a catalogue robot's: :func:`catalogue_urdf`) with
        its meshes when they all load, each in its file's or its URDF's colours or else
        :data:`NEUTRAL` (:func:`shade_meshes`), else the model's primitive geometry (what
        :meth:`Robot.to_urdf` writes), with why in :attr:`mesh_problem` (each mesh not found
        named)."""
        spec = world.scenario.urdf
        self.mesh_problem = None
        self._locked = dict(spec.locked) if spec is not None else {}
        path: Path | None
        try:
            if spec is not None:
                path = resolve_path(spec.path, "urdf", Path(spec.base) if spec.base else None)
            else:  # a catalogue robot (model = NAME): its own URDF's meshes
                path = catalogue_urdf(world.scenario.model, Path(self._tmp.name))
        except ModelError as exc:
            self.mesh_problem = f"{world.robot.name}: drawn as primitives: {exc}"
        else:
            urdf, why = urdf_with_meshes(path) if path is not None else (None, None)
            if urdf is not None:
                shade_meshes(urdf)
                return urdf, True
            if why:
                self.mesh_problem = f"{world.robot.name}: drawn as primitives: {why}"
        path = Path(self._tmp.name) / f"{world.robot.name}_{self._count}.urdf"
        world.robot.to_urdf(path)
        return path, False

    def _body(self, world: World) -> None:
        """A translucent box between the joints that hang from the base (an arm's first), from the
        model: no robot's geometry is written here."""
        model = world.robot.model
        data = model.createData()
        pin.forwardKinematics(model, data, world.q0)
        bases = [data.oMi[j].translation for j in range(1, model.njoints) if model.parents[j] == 0]
        if self._body_box is not None:
            self._body_box.remove()
            self._body_box = None
        if len(bases) < 2:
            return
        a, b = np.array(bases[0]), np.array(bases[-1])
        width = float(np.linalg.norm(a - b))
        if width < 1e-3:
            return
        centre = (a + b) / 2 - np.array([0.0, 0.0, 0.5 * width])
        self._body_box = self.server.scene.add_box(
            "/body", color=(185, 185, 190), dimensions=(0.45 * width, 0.8 * width, 1.0 * width),
            position=centre + np.array([-0.3 * width, 0.0, 0.0]), opacity=0.55,
        )  # fmt: skip

    def _build_task_nodes(self, world: World, session: Session) -> None:
        scene = self.server.scene
        self._remove_term_gizmos()  # (a new world: drawn again for its stack at the next draw)
        for handle in (self.target_gizmo, self.plane_gizmo, getattr(self, "plane_mesh", None)):
            if handle is not None:
                handle.remove()
        self.plane_gizmo = self.plane_mesh = self.target_gizmo = None
        for handle in self._compliance_nodes:
            handle.remove()
        self._compliance_nodes, self.force_gizmo = [], None
        self.walls: list[Any] = []  # (removed with the compliance nodes)
        self.virtual_frames: list[Any] = []
        self._plane_mode = world.plane
        if world.compliance is not None:
            self._build_compliance(world, world.compliance)
            self.apply_layers()
            return
        target = session.target()
        # its arrows stick out of the object, and it is drawn over it (never hidden inside)
        size = self.framing.size if self.framing else 0.3
        scale = gizmo_scale(size, self.object_dims)
        self.target_gizmo = scene.add_transform_controls(
            "/target", scale=scale, line_width=4.0, depth_test=False, position=target.translation,
            wxyz=_wxyz(target.rotation), disable_rotations=not world.pose, disable_sliders=True,
            visible=not world.plane,
        )  # fmt: skip
        self.target_gizmo.on_update(self._target_moved)
        if world.plane:
            self.plane_gizmo = scene.add_transform_controls(
                "/plane", scale=scale, line_width=4.0, depth_test=False, disable_sliders=True,
                position=target.translation, wxyz=_wxyz(target.rotation),
            )  # fmt: skip
            side = 1.5 * max(self.object_dims) + 0.1
            # (its own node, not the gizmo's child: the gizmo is drawn without a depth test, over
            # everything, and the plane would be too)
            self.plane_mesh = scene.add_box("/plane_surface", color=(90, 160, 230),
                                            dimensions=(side, side, 0.002), opacity=0.35,
                                            cast_shadow=False, position=target.translation,
                                            wxyz=_wxyz(target.rotation))  # fmt: skip
            self.plane_gizmo.on_update(self._plane_moved)
        self.apply_layers()

    def _build_compliance(self, world: World, sim: cm.ComplianceSim) -> None:
        """The compliance mode's nodes (module docstring), at the start posture."""
        scene = self.server.scene
        size = self.framing.size if self.framing else 0.5
        z = sim.plane_z
        spec = world.scenario.compliance
        nodes = self._compliance_nodes
        self.walls = []
        for k, (o, name) in enumerate(zip(spec.obstacles, sim.obstacle_names, strict=True)):
            lo, hi = np.array(o.min, dtype=float), np.array(o.max, dtype=float)
            box = scene.add_box(f"/compliance/wall{k}", color=WALL, opacity=0.45,
                                dimensions=(hi[0] - lo[0], hi[1] - lo[1], 0.03),
                                position=((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, z))  # fmt: skip
            # (the label on the wall's outer side: away from the walls' middle)
            middle = np.mean(
                [(np.array(w.min) + np.array(w.max)) / 2 for w in spec.obstacles], axis=0
            )
            left = (lo[0] + hi[0]) / 2 < middle[0]
            scene.add_label(f"/compliance/wall{k}/label", name, font_screen_scale=0.8,
                                    position=(-(hi[0] - lo[0]) / 2 - 0.005 if left else (hi[0] - lo[0]) / 2 + 0.005, 0.0, 0.02),
                                    anchor="center-right" if left else "center-left")  # fmt: skip
            self.walls.append(box)
            nodes.append(box)  # (its label goes with it)
        # the virtual objects: their link's joint, point, and rest point (at θ(0))
        model = world.robot.model
        data = model.createData()
        pin.forwardKinematics(model, data, world.q0)
        self._virtual: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.virtual_frames = []
        self.virtual_boxes: list[Any] = []
        for k, (v, name) in enumerate(zip(spec.virtual_objects, sim.virtual_names, strict=True)):
            jid = int(model.getJointId(v.link))
            point = np.array(v.point, dtype=float)
            rest = np.array(data.oMi[jid].act(point))
            frame = scene.add_frame(f"/compliance/virtual{k}", axes_length=0.06 * size / 0.85,
                                    axes_radius=0.003, position=rest,
                                    wxyz=_wxyz(data.oMi[jid].rotation))  # fmt: skip
            box = scene.add_box(f"/compliance/virtual{k}/box", color=VIRTUAL, opacity=0.85,
                                dimensions=(0.035, 0.035, 0.035))  # fmt: skip
            scene.add_label(f"/compliance/virtual{k}/label", f"virtual object ({name})",
                                    font_screen_scale=0.8, position=(0.0, 0.0, 0.03),
                                    anchor="bottom-center")  # fmt: skip
            self._virtual.append((jid, point, rest))
            self.virtual_frames.append(frame)
            self.virtual_boxes.append(box)
            nodes.append(frame)  # (its box and label go with it)
        self._virtual_design = ""
        head = 0.025 * size / 0.85
        # (thick: it shows around the gizmo's lines, drawn over it)
        self.force_arrow = scene.add_arrows("/compliance/force", points=np.zeros((1, 2, 3)),
                                            colors=FORCE, shaft_radius=0.25 * head,
                                            head_radius=0.6 * head, head_length=head,
                                            visible=False)  # fmt: skip
        self.force_label = scene.add_label("/compliance/force_label", "", font_screen_scale=0.8,
                                           anchor="center-right", visible=False)  # fmt: skip
        count = 1 + len(self._virtual)
        colours = np.array([OBJECT] + [VIRTUAL_ARROW] * len(self._virtual), dtype=np.uint8)
        self.displacement_arrows = scene.add_arrows("/compliance/displacements",
                                                    points=np.zeros((count, 2, 3)), colors=colours,
                                                    shaft_radius=0.15 * head, head_radius=0.35 * head,
                                                    head_length=0.7 * head, visible=False)  # fmt: skip
        marker = scene.add_icosphere("/compliance/object_rest", radius=0.006, color=(90, 90, 90),
                                     position=sim.rest)  # fmt: skip
        nodes += [self.force_arrow, self.force_label, self.displacement_arrows, marker]
        plane = sim.space == "plane"
        position, yaw = cm.gizmo_pose(sim)
        self.force_gizmo = scene.add_transform_controls(
            "/compliance/force_gizmo", scale=0.12 * size, line_width=2.5,
            depth_test=False, active_axes=(True, True, not plane), disable_sliders=not plane,
            disable_rotations=not plane, position=position, wxyz=_wxyz(_yaw(yaw)),
        )  # fmt: skip
        self.force_gizmo.on_update(self._force_moved)
        nodes.append(self.force_gizmo)
        self._drawn_force = None

    # -- user drags -----------------------------------------------------------------------------------
    # viser awaits these on its event loop in the order the client's messages came (its thread pool
    # would run plain callbacks in any order: a drag's end before its last move, an older target
    # after a newer one). The drag's phase and the gizmo's pose are taken here at once (before the
    # draw loop puts a gizmo no one drags back on its target) and handed, in order, to one worker
    # thread: the receiver validates the pose and takes the session's lock there, not on the loop.
    async def _target_moved(self, event: Any) -> None:
        self._moved(event, self.target_gizmo, self.on_target, at_once=False)

    async def _force_moved(self, event: Any) -> None:
        self._moved(event, self.force_gizmo, self.on_force, at_once=False)

    async def _plane_moved(self, event: Any) -> None:
        self._moved(event, self.plane_gizmo, self.on_plane, at_once=False)

    # (the same, in the calling thread: a gizmo moved from Python)
    def _on_target(self, event: Any = None) -> None:
        self._moved(event, self.target_gizmo, self.on_target)

    def _on_force(self, event: Any = None) -> None:
        self._moved(event, self.force_gizmo, self.on_force)

    def _on_plane(self, event: Any = None) -> None:
        self._moved(event, self.plane_gizmo, self.on_plane)

    def _moved(
        self,
        event: Any,
        gizmo: Any,
        receiver: Callable[[np.ndarray, np.ndarray], None] | None,
        at_once: bool = True,
    ) -> None:
        self.dragging = event is not None and getattr(event, "phase", "update") != "end"
        gizmo = getattr(event, "target", None) or gizmo  # (a late move of a gizmo replaced since)
        if receiver is None or gizmo is None:
            return
        pose = np.array(gizmo.position), np.array(gizmo.wxyz)
        if at_once:
            receiver(*pose)
            return
        with contextlib.suppress(RuntimeError):  # (the scene closed)
            self._inbox.submit(receiver, *pose).add_done_callback(_report_failure)

    # -- drawing --------------------------------------------------------------------------------------
    def draw(self, session: Session, now: float) -> None:
        """Send what changed since the last draw (call with the session's lock held)."""
        world = session.world
        assert self.urdf_view is not None and self.ghost_view is not None
        if self._drawn_q is None or np.abs(self._drawn_q - session.q).max() > STILL_RAD:
            self._poser.update(self._urdf_cfg(session.q))
            self._drawn_q = session.q.copy()
            self.last_update = now
            # (it moves with q only; on the MuJoCo plant, MuJoCo's object body)
            position, rotation = mujoco_mode.drawn_object(world)
            self.object_box.position = position
            self.object_box.wxyz = _wxyz(rotation)
            self.object_frame.position = position
            self.object_frame.wxyz = self.object_box.wxyz
            if self.follow:
                self._follow(position)
        self._draw_squeeze(session)
        ghost = session.ghost_on and self.layers.get("ghost", True)
        self.ghost_view.show_visual = ghost
        self.ghost_object.visible = ghost
        self.ghost_label.visible = bool(session.ghost_stopped)
        if ghost and (
            self._drawn_ghost is None
            or np.abs(self._drawn_ghost - session.q_ghost).max() > STILL_RAD
        ):
            self._ghost_poser.update(self._urdf_cfg(session.q_ghost))
            self._drawn_ghost = session.q_ghost.copy()
            self.ghost_object.position = world.ghost_obj.position
            self.ghost_object.wxyz = _wxyz(world.ghost_obj.rotation)
        if world.compliance is not None:
            self._draw_compliance(session, world, world.compliance)
        elif not self.dragging:  # typed targets and the scenario's reference move the gizmo
            target = session.target()
            gizmo = self.plane_gizmo if world.plane else self.target_gizmo
            if gizmo is not None:
                gizmo.position = target.translation
                gizmo.wxyz = _wxyz(target.rotation)
        if world.plane and world.compliance is None and self.plane_mesh is not None:
            target = session.target()  # (the plane as the session has it, dragged or not)
            self.plane_mesh.position = target.translation
            self.plane_mesh.wxyz = _wxyz(target.rotation)
        self._markers(session)
        self._draw_half_spaces(session)
        self._draw_term_gizmos(session)

    def _draw_squeeze(self, session: Session) -> None:
        """On the MuJoCo plant: the internal force squeezing the object as an arrow at its centre
        (:func:`.mujoco_mode.arrow`, :data:`~.mujoco_mode.ARROW_M_PER_N` per N), its value and
        scale beside it (the "forces" layer); hidden on the ideal plant."""
        drawn = mujoco_mode.arrow(session.world)
        shown = drawn is not None and self.layers["forces"]
        if getattr(self, "squeeze_arrow", None) is None:
            if not shown:
                return
            head = 0.008
            scene = self.server.scene
            self.squeeze_arrow = scene.add_arrows("/plant/squeeze", points=np.zeros((1, 2, 3)),
                                                  colors=SQUEEZE, shaft_radius=0.25 * head,
                                                  head_radius=0.6 * head, head_length=head)  # fmt: skip
            self.squeeze_label = scene.add_label("/plant/squeeze_label", "", font_screen_scale=0.8,
                                                 anchor="bottom-left")  # fmt: skip
        self.squeeze_arrow.visible = self.squeeze_label.visible = shown
        if drawn is None or not shown:
            return
        start, end, value = drawn
        self.squeeze_arrow.points = np.array([[start, end]])
        text = (f"squeeze {mujoco_mode.squeeze_text(value)} "
                f"(arrow {mujoco_mode.ARROW_M_PER_N * 1e2:g} cm per N)")  # fmt: skip
        if self.squeeze_label.text != text:
            self.squeeze_label.text = text
        self.squeeze_label.position = end + np.array([0.0, 0.0, 0.01])

    def _draw_term_gizmos(self, session: Session) -> None:
        """A gizmo per task of the stack with a target (:func:`.stack.target_handles`): arrows at
        a point target, rings at an orientation's link (turned as its target), both for a pose or a
        plane; hidden while its term is off (or the targets' layer hidden), removed once its term is
        gone; none for a term without a target or with a joints one (the Stack folder's). The gizmo
        a user drags is left where it is; the others are put on their targets (sent only when they
        moved: viser skips an unchanged pose). Lock held."""
        handles = stack_ui.target_handles(session) if session.world.compliance is None else []
        if not handles and not self._term_gizmos:
            return
        names = {h.name for h in handles}
        for name in [n for n in self._term_gizmos if n not in names]:
            self._term_gizmos.pop(name)[0].remove()
        shown = self.layers["targets"]
        for h in handles:
            nodes = self._term_gizmos.get(h.name)
            if nodes is not None and nodes[1] != h.kind:
                nodes[0].remove()
                nodes = None
            if nodes is None:
                if h.placement is None:  # (off and never drawn: nothing to draw)
                    continue
                gizmo = self._add_term_gizmo(h)
            else:
                gizmo = nodes[0]
            if h.placement is not None and self.term_dragging != h.name:
                # (compared with what the gizmo holds, a client's refused drag included: viser's
                # own check of an unchanged assignment took ~60 µs a gizmo here, this ~10)
                position, wxyz = h.placement.translation, _wxyz(h.placement.rotation)
                if not np.array_equal(gizmo.position, position):
                    gizmo.position = position
                if not np.array_equal(gizmo.wxyz, wxyz):
                    gizmo.wxyz = wxyz
            gizmo.visible = h.on and shown
            self._term_gizmos[h.name] = (gizmo, h.kind, h.on)

    def _add_term_gizmo(self, h: stack_ui.TargetHandle) -> Any:
        """A stack term's gizmo (:data:`TERM_HANDLES` by its kind) at its placement, labelled
        with the term's name, its moves handed to :meth:`_term_moved`."""
        assert h.placement is not None
        self._term_nodes += 1  # (a node path per gizmo made: never reused)
        path = f"/stack/target_{self._term_nodes}"
        no_axes, no_rings = TERM_HANDLES[h.kind]
        gizmo = self.server.scene.add_transform_controls(
            path, scale=TERM_GIZMO * getattr(self, "gizmo_reach", 0.1), line_width=3.0,
            depth_test=False, disable_sliders=True, disable_axes=no_axes,
            disable_rotations=no_rings, position=h.placement.translation,
            wxyz=_wxyz(h.placement.rotation),
        )  # fmt: skip
        self.server.scene.add_label(f"{path}/label", h.name, font_screen_scale=0.7,
                                    anchor="bottom-left", position=(0.01, 0.01, 0.01))  # fmt: skip
        name = h.name

        async def moved(event: Any) -> None:
            self._term_moved(event, name, at_once=False)

        gizmo.on_update(moved)
        return gizmo

    def term_gizmo(self, name: str) -> Any:
        """The gizmo of the stack term ``name`` (None: it has none drawn)."""
        nodes = self._term_gizmos.get(name)
        return None if nodes is None else nodes[0]

    def _remove_term_gizmos(self) -> None:
        for gizmo, _, _ in self._term_gizmos.values():
            gizmo.remove()
        self._term_gizmos.clear()
        self.term_dragging = None

    def _term_moved(self, event: Any, name: str, at_once: bool = True) -> None:
        """A stack term's gizmo moved (by a user: viser's event; from Python: None): its pose
        taken at once and handed to the receiver (:attr:`on_term`, else :meth:`_drag_term`), in
        order on the gizmos' worker thread unless ``at_once``."""
        dragging = event is not None and getattr(event, "phase", "update") != "end"
        self.term_dragging = name if dragging else None
        gizmo = getattr(event, "target", None) or self.term_gizmo(name)
        if gizmo is None:
            return
        receiver = self.on_term or self._drag_term
        pose = np.array(gizmo.position), np.array(gizmo.wxyz)
        if at_once:
            receiver(name, *pose)
            return
        with contextlib.suppress(RuntimeError):  # (the scene closed)
            self._inbox.submit(receiver, name, *pose).add_done_callback(_report_failure)

    def _drag_term(self, name: str, position: np.ndarray, wxyz: np.ndarray) -> None:
        """A stack term's gizmo moved to (position, wxyz) (a browser's values: untrusted): the
        term's target set (:func:`.stack.set_goal_from_gizmo`, which checks them); a refusal is
        said in the messages, the target left as it was, and the next draw puts the gizmo back on
        it once no one drags it."""
        session = self._session
        if session is None:
            return
        try:
            stack_ui.set_goal_from_gizmo(session, name, position, rotation_of(wxyz))
        except ValueError as exc:
            session.messages.post("event.refused", "error", f"refused ({name} gizmo): {exc}")

    def _draw_half_spaces(self, session: Session) -> None:
        """Each half-space of the stack (:meth:`Session.stack_planes`): a translucent square of
        its plane around its link point's foot on it, and its normal as an arrow from there; one
        switched off (or the layer hidden) is not shown; one gone from the stack is removed. Sent
        only when it moved (lock held)."""
        handles = session.stack_planes() if session.world.compliance is None else []
        names = {h.name for h in handles}
        for name in [n for n in self._half_spaces if n not in names]:
            square, arrow, _ = self._half_spaces.pop(name)
            square.remove()
            arrow.remove()
        shown = self.layers["half-spaces"]
        scene = self.server.scene
        for h in handles:
            key = (h.on and shown, tuple(np.round(h.foot, 4)), tuple(np.round(h.normal, 6)))
            nodes = self._half_spaces.get(h.name)
            if nodes is not None and nodes[2] == key:
                continue
            wxyz = _wxyz(_frame_with_z(h.normal))
            tip = np.array([[h.foot, h.foot + HALF_SPACE_NORMAL * h.normal]])
            if nodes is None:
                self._half_space_nodes += 1  # (a node path per handle made: never reused)
                path = f"/stack/half_space_{self._half_space_nodes}"
                square = scene.add_box(f"{path}/plane", color=HALF_SPACE,
                                       dimensions=(HALF_SPACE_SIDE, HALF_SPACE_SIDE, 0.001),
                                       opacity=0.35, cast_shadow=False, position=h.foot, wxyz=wxyz)  # fmt: skip
                arrow = scene.add_arrows(f"{path}/normal", points=tip, colors=HALF_SPACE,
                                         shaft_radius=0.002, head_radius=0.005, head_length=0.012)  # fmt: skip
            else:
                square, arrow, _ = nodes
                square.position, square.wxyz = h.foot, wxyz
                arrow.points = tip
            square.visible = arrow.visible = key[0]
            self._half_spaces[h.name] = (square, arrow, key)

    def half_space_shown(self, name: str) -> bool | None:
        """Whether the half-space ``name`` is drawn now (None: it has no handle)."""
        nodes = self._half_spaces.get(name)
        return None if nodes is None else bool(nodes[2][0])

    def set_follow(self, on: bool) -> None:
        """The cameras follow the object (each keeps its offset from it as it moves) or not."""
        self.follow = bool(on)
        box = getattr(self, "object_box", None)  # (from where the object is drawn now)
        self._followed = np.array(box.position) if box is not None and on else None
        self._camera_set.clear()

    def _follow(self, position: np.ndarray) -> None:
        """Move each client's camera (its position and the point it looks at) by the object's
        motion since the last move, once that is over FOLLOW_STEP of the robot's size."""
        p = np.asarray(position, dtype=float)
        if self._followed is None:
            self._followed = p.copy()
            return
        delta = p - self._followed
        size = self.framing.size if self.framing is not None else 0.3
        if float(np.linalg.norm(delta)) < FOLLOW_STEP * size:
            return
        self._followed = p.copy()
        for cid, client in self.server.get_clients().items():
            with contextlib.suppress(AssertionError):  # (before its first camera message)
                camera = client.camera  # (viser moves the point looked at with the position)
                base = np.asarray(camera.position, dtype=float)
                sent = self._camera_set.setdefault(int(cid), [])
                # a tab reports its camera as it was: a report of a position set before the last
                # one (or one on its way there, or the one before the follow's first move) came
                # after the last was set, and moving from it would lose a move: from the last set
                if sent and _on_path(base, sent, FOLLOW_TOL):
                    base = sent[-1]
                elif not sent:
                    sent.append(base.copy())  # (where it was: a late report of it is stale too)
                camera.position = tuple(base + delta)
                sent[:] = [*sent[-7:], base + delta]

    def reset_camera(self) -> None:
        """Every client's camera back to the framing (:meth:`frame_client`)."""
        box = getattr(self, "object_box", None)
        self._followed = np.array(box.position) if box is not None and self.follow else None
        self._camera_set.clear()
        for client in self.server.get_clients().values():
            self.frame_client(client)

    def _draw_compliance(self, session: Session, world: World, sim: cm.ComplianceSim) -> None:
        """The force arrow, the displacement arrows, the virtual objects, the walls' colours and
        (unless dragged) the force gizmo, for the state and the force in force."""
        if self.force_gizmo is None:
            return
        data = world.chain.data  # (at session.q: the session's display update)
        centre = np.array(data.oMf[sim.frame].translation)
        f = sim.force
        vector = (np.array([f[0], f[1], 0.0]) if sim.space == "plane" else f) / sim.gain_n_per_m
        points = [centre]
        for jid, point, _ in self._virtual:
            points.append(np.array(data.oMi[jid].act(point)))
        key = (tuple(f), tuple(session.q), self.arrow_scale, sim.design, sim.gain, self.dragging)
        if key == self._drawn_force:
            return
        self._drawn_force = key
        long = float(np.linalg.norm(vector)) > 1e-6
        if long:
            self.force_arrow.points = np.array([[centre, centre + vector]])
        forces = self.layers["forces"]
        self.force_arrow.visible = long and forces
        self.force_label.visible = long and forces
        if long:  # its size beside it, left of the arrow's middle (the gizmo's handles: right)
            names = cm.FORCES[sim.space]
            text = ", ".join(f"{n} {v:+.2f} {u}" for (n, u), v in zip(names, f, strict=True) if v)
            if self.force_label.text != text:
                self.force_label.text = text
            self.force_label.position = centre + 0.5 * vector - np.array([0.015, 0.0, 0.0])
        rests = [sim.rest] + [rest for _, _, rest in self._virtual]
        arrows = np.array(
            [[r, r + self.arrow_scale * (p - r)] for r, p in zip(rests, points, strict=True)]
        )
        moved = bool(np.linalg.norm(arrows[:, 1] - arrows[:, 0], axis=1).max() > 1e-4)
        if moved:
            self.displacement_arrows.points = arrows
        self.displacement_arrows.visible = moved and forces
        for frame, (jid, _, _), p in zip(
            self.virtual_frames, self._virtual, points[1:], strict=True
        ):
            frame.position = p
            frame.wxyz = _wxyz(data.oMi[jid].rotation)
        if sim.design != self._virtual_design:  # translucent when the design ignores it
            self._virtual_design = sim.design
            for box in self.virtual_boxes:
                box.opacity = 0.85 if sim.design == "mpcc" else 0.3
        if self.walls:
            _, _, clear = session.compliance_measure()
            hit = np.asarray((np.asarray(clear) < 0.0).any(axis=0))
            for box, inside in zip(self.walls, hit, strict=True):
                box.color = WALL_HIT if inside else WALL
        if not self.dragging:
            position, yaw = cm.gizmo_pose(sim)
            self.force_gizmo.position = position
            self.force_gizmo.wxyz = _wxyz(_yaw(yaw))

    def _urdf_cfg(self, q: np.ndarray) -> np.ndarray:
        """The drawn URDF's configuration for ``q`` (its locked joints at their values), in one
        buffer filled in place (read at once by :meth:`JointPoser.update`)."""
        cfg = self._cfg
        cfg[self._urdf_mask] = q[self._urdf_index[self._urdf_mask]]
        return cfg

    def _markers(self, session: Session) -> None:
        self._markers_at(session.world.robot, session.q, session.world.chain.data)

    def _markers_at(self, r: Robot, q: np.ndarray, data: pin.Data) -> None:
        """The joint markers for ``q`` (``data``: the kinematics there): orange near a limit,
        red at it, hidden elsewhere or when their layer is off."""
        margins = np.minimum(q - r.lower, r.upper - q)
        shown = self.layers["joint markers"]
        for i, marker in enumerate(self.markers):
            state = "at" if margins[i] < AT_LIMIT else "near" if margins[i] < NEAR_LIMIT else ""
            state = state if shown else ""
            if state:
                marker.position = data.oMi[int(self._joint_ids[i])].translation
            if state != self._marker_state[i]:
                if state:
                    marker.color = AT_LIMIT_COLOUR if state == "at" else WARNING
                marker.visible = bool(state)
                self._marker_state[i] = state

    def warned_joints(self) -> list[str]:
        """The joints drawn in a warning colour now (for the tests and the panel)."""
        names = [m.name.rsplit("/", 1)[-1] for m in getattr(self, "markers", [])]
        return [n for n, s in zip(names, self._marker_state, strict=False) if s]

    def draw_configuration(
        self,
        world: World,
        q: np.ndarray,
        data: pin.Data,
        object_position: np.ndarray,
        object_rotation: np.ndarray,
        target: pin.SE3 | None,
        now: float,
    ) -> None:
        """Draw a given configuration instead of the session's (a replay's recorded row; call
        with the session's lock held): the chain at ``q`` (``data``: its kinematics there), the
        object at its pose, the joint markers for ``q``, the target's gizmo at ``target`` (hidden
        when None: none recorded), the ghost and the stack's handles hidden. :meth:`draw` draws the
        session again."""
        assert self.urdf_view is not None and self.ghost_view is not None
        if self._drawn_q is None or not np.array_equal(self._drawn_q, q):
            self.urdf_view.update_cfg(self._urdf_cfg(q))
            self._drawn_q = np.array(q)
            self.last_update = now
        self.object_box.position = object_position
        self.object_box.wxyz = _wxyz(object_rotation)
        frame = getattr(self, "object_frame", None)  # (its axes, a layer) and the camera follow
        if frame is not None:
            frame.position, frame.wxyz = object_position, self.object_box.wxyz
        if getattr(self, "follow", False):
            self._follow(object_position)
        self.ghost_view.show_visual = False
        self.ghost_object.visible = False
        self._drawn_ghost = None
        for gizmo, _, _ in self._term_gizmos.values():  # (live targets: none recorded)
            gizmo.visible = False
        if world.compliance is None:
            gizmo = self.plane_gizmo if world.plane else self.target_gizmo
            if gizmo is not None:
                gizmo.visible = target is not None
                if target is not None and not self.dragging:
                    gizmo.position = target.translation
                    gizmo.wxyz = _wxyz(target.rotation)
        self._markers_at(world.robot, q, data)
