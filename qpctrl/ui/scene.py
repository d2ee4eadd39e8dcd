"""The UI's 3-D scene (viser): the robot from its URDF (the scenario's own file with its meshes when
they all load, else the model's primitive geometry, with each mesh not found named in the messages
and the log), the held object, a body between the arms' bases,
the ground grid and the world axes, the target gizmo (and the plane's, in point-on-plane mode),
warning markers on joints near a limit, and the ghost with its own object. In compliance mode
(002, Jazidie et al. 1993) the target gizmo gives way to the force gizmo at the object's rest (in
the plane), with the force drawn as a purple arrow at the object's centre (from it to where the
gizmo is for that force at rest: the gizmo's gain), the obstacles as translucent thin boxes (red while a link's centreline is
inside), each virtual object as a frame on its link (x along it), and the object's and the
virtual objects' displacements from their rests as arrows magnified :attr:`Scene.arrow_scale`
times.

The camera frames the robot at load (its bounding box about 60 % of the view's height). Static
geometry is built once per robot: a reset or a mode change on the same robot keeps it. A draw sends
only what changed (viser skips unchanged properties; the joints are not updated when q is not).
"""

from __future__ import annotations

import contextlib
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

from qpctrl.checks import shorten_path
from qpctrl.errors import ModelError
from qpctrl.models import resolve_path

from . import compliance as cm
from .guard import LOG
from .session import AT_LIMIT, NEAR_LIMIT, Session, World

ROBOT_FRACTION = 0.8  #: the robot's bounding box's projection: this fraction of the view's height
WIDTH_FRACTION = 0.95  #: ... and within this fraction of the free half-width left of the panel
PANEL_PX = 400.0  #: the width viser's control panel (control_width "large") covers on the right
VIEW = (1280.0, 800.0)  #: the window size assumed until a client reports its own
WARNING = (255, 150, 0)  #: joints within NEAR_LIMIT of a limit
AT_LIMIT_COLOUR = (220, 30, 30)  #: joints at a limit
GHOST = (0.55, 0.6, 0.95, 0.35)
OBJECT = (230, 150, 40)
WALL = (120, 125, 135)  #: an obstacle
WALL_HIT = (230, 40, 40)  #: an obstacle a link's centreline is inside
FORCE = (112, 72, 232)  #: the force arrow (purple: not one of the gizmo's axis colours)
VIRTUAL = (47, 158, 68)  #: a virtual object (translucent under the object-only design)
VIRTUAL_ARROW = (8, 127, 91)  #: its displacement arrow
MESHES_NAMED = 3  #: meshes not found named in the message (the count says how many more)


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


def window(client: viser.ClientHandle) -> tuple[float, float] | None:
    """The client's canvas size (device pixels), or None before its first camera message."""
    try:
        camera = client.camera
        w, h = float(camera.image_width), float(camera.image_height)
    except (AssertionError, AttributeError):  # viser asserts before the first camera message
        return None
    return (w, h) if w > 0 and h > 0 else None


@dataclass(frozen=True)
class Framing:
    """The robot's bounding box at its start and the camera that frames it."""

    centre: np.ndarray
    size: float  #: the box's largest side (m)
    floor: float  #: z of the box's bottom
    position: np.ndarray
    look_at: np.ndarray


def free_fraction(width_px: float) -> float:
    """The fraction of a view ``width_px`` wide left of the control panel (at least half)."""
    return max(0.5, 1.0 - PANEL_PX / max(float(width_px), 1.0))


def framing(
    world: World, fov: float, aspect: float = VIEW[0] / VIEW[1], free: float | None = None
) -> Framing:
    """Frame the robot: its joints, frames and object at q0, seen from the front, to the side and
    above (a robot lying flat in a horizontal plane, as the planar ones do: from above, tilted
    towards its bases, which are then at the bottom of the view), at the distance where their bounding box's projection is ``ROBOT_FRACTION`` of the
    view's height (vertical field of view ``fov``, rad) and within WIDTH_FRACTION of the half-width
    left of the control panel from its middle, centred there (``free``: its fraction of the width, by
    default that of a VIEW-sized window)."""
    free = free_fraction(VIEW[0]) if free is None else min(max(float(free), 0.2), 1.0)
    data = world.robot.model.createData()
    pin.framesForwardKinematics(world.robot.model, data, world.q0)
    points = np.array([f.translation for f in data.oMf] + [world.obj.position])
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    size = max(float((hi - lo).max()), 0.05)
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

    near, far = 0.6 * size, 50.0 * size  # the projection shrinks with the distance: bisect
    for _ in range(60):
        d = 0.5 * (near + far)
        height, reach = fractions(d)
        too_big = height > ROBOT_FRACTION or reach > WIDTH_FRACTION * free
        near, far = (d, far) if too_big else (near, d)
    position = camera(far)
    look_at = position - far * direction
    return Framing(centre, size, float(lo[2]), position, look_at)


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
        self.framing: Framing | None = None
        self._world: World | None = None
        self.urdf_view: ViserUrdf | None = None
        self.ghost_view: ViserUrdf | None = None
        self.target_gizmo: Any = None
        self.plane_gizmo: Any = None
        self._drawn_q: np.ndarray | None = None
        self._drawn_ghost: np.ndarray | None = None
        self._mode_key: tuple[Any, ...] | None = None
        self.dragging = False
        self.last_update = 0.0  #: time.perf_counter() of the last joint transform sent
        #: the gizmos' moves, one at a time, in the order they came (see _on_target)
        self._inbox = ThreadPoolExecutor(max_workers=1, thread_name_prefix="qpctrl-gizmo")

    def close(self) -> None:
        self._inbox.shutdown(wait=False, cancel_futures=True)
        self._tmp.cleanup()

    # -- building -----------------------------------------------------------------------------------
    def show(self, session: Session) -> None:
        """Build what the session's world needs that is not there yet (called from the loop when the
        world changed): the robot's geometry only for a new robot, the task's nodes per mode."""
        world = session.world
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
        names = list(self.urdf_view.get_actuated_joint_names())
        robot_names = world.robot.joint_names
        locked = dict(world.scenario.urdf.locked) if world.scenario.urdf is not None else {}
        # the drawn URDF's joints from q: the robot's own, the locked ones at their values
        self._urdf_index = np.array(
            [robot_names.index(n) if n in robot_names else -1 for n in names]
        )
        self._urdf_fixed = np.array([locked.get(n, 0.0) for n in names])
        fov = float(self.server.initial_camera.fov)
        f = framing(world, fov)
        self.framing = f
        self._world = world
        cell = 0.05 if f.size < 1.0 else 0.1
        scene.add_grid(
            "/ground", width=max(2.0, 6 * f.size), height=max(2.0, 6 * f.size), cell_size=cell,
            section_size=5 * cell, position=(f.centre[0], f.centre[1], f.floor - 0.02),
        )  # fmt: skip
        scene.add_frame("/world", axes_length=0.2 * f.size, axes_radius=0.004 * f.size)
        if not self.meshes and not _flat(world):  # (with its meshes it has its own; a planar
            self._body(world)  # robot's bases sit in its plane, on no body)
        if (self.meshes or _flat(world)) and self._body_box is not None:
            self._body_box.remove()
            self._body_box = None
        self.server.initial_camera.position = tuple(f.position)
        self.server.initial_camera.look_at = tuple(f.look_at)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        for client in self.server.get_clients().values():
            self.frame_client(client)
        width = float(np.linalg.norm(self._contact_distance(world)))
        self.object_dims = (0.04, max(width - 0.02, 0.02), 0.04)
        self.object_box = scene.add_box("/object", color=OBJECT, dimensions=self.object_dims,
                                        opacity=0.85)  # fmt: skip
        self.ghost_object = scene.add_box("/ghost_object", color=(140, 150, 240),
                                          dimensions=self.object_dims, opacity=0.35, visible=False)  # fmt: skip
        # a marker per joint, shown in the warning colour near a limit
        radius = 0.045 * f.size
        self.markers = [
            scene.add_icosphere(f"/joints/{name}", radius=radius, color=WARNING, visible=False)
            for name in robot_names
        ]
        self._marker_state = [""] * len(robot_names)
        self._joint_ids = np.array([world.robot.model.getJointId(n) for n in robot_names])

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
            w, h = size
            f = framing(self._world, float(client.camera.fov), w / h)
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.position = tuple(f.position)
        client.camera.look_at = tuple(f.look_at)

    def _urdf(self, world: World) -> tuple[Any, bool]:
        """The URDF drawn: the scenario's own with its meshes when they all load, else the
        model's primitive geometry (what :meth:`Robot.to_urdf` writes), with why in
        :attr:`mesh_problem` (each mesh not found named)."""
        spec = world.scenario.urdf
        self.mesh_problem = None
        if spec is not None:
            try:
                path = resolve_path(spec.path, "urdf", Path(spec.base) if spec.base else None)
            except ModelError as exc:
                self.mesh_problem = f"{world.robot.name}: drawn as primitives: {exc}"
            else:
                urdf, why = urdf_with_meshes(path)
                if urdf is not None:
                    return urdf, True
                if why:
                    self.mesh_problem = f"{world.robot.name}: drawn as primitives: {why}"
        path = Path(self._tmp.name) / f"{world.robot.name}_{self._count}.urdf"
        world.robot.to_urdf(path)
        return path, False

    def _contact_distance(self, world: World) -> np.ndarray:
        data = world.robot.model.createData()
        pin.framesForwardKinematics(world.robot.model, data, world.q0)
        a, b = world.robot.contacts or world.robot.loop_frames
        return np.asarray(
            data.oMf[world.robot.frame_id(a)].translation
            - data.oMf[world.robot.frame_id(b)].translation
        )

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
        for handle in (self.target_gizmo, self.plane_gizmo, getattr(self, "plane_mesh", None)):
            if handle is not None:
                handle.remove()
        self.plane_gizmo = self.plane_mesh = self.target_gizmo = None
        for handle in self._compliance_nodes:
            handle.remove()
        self._compliance_nodes, self.force_gizmo = [], None
        if world.compliance is not None:
            self._build_compliance(world, world.compliance)
            return
        target = session.target()
        # its arrows stick out of the object, and it is drawn over it (never hidden inside)
        size = self.framing.size if self.framing else 0.3
        scale = max(0.55 * max(self.object_dims), 0.2 * size)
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
            self.plane_mesh = scene.add_box("/plane/surface", color=(90, 160, 230),
                                            dimensions=(side, side, 0.002), opacity=0.35)  # fmt: skip
            self.plane_gizmo.on_update(self._plane_moved)

    def _build_compliance(self, world: World, sim: cm.ComplianceSim) -> None:
        """The compliance mode's nodes (module docstring), at the start posture."""
        scene = self.server.scene
        size = self.framing.size if self.framing else 0.5
        z = sim.plane_z
        spec = world.scenario.compliance
        nodes = self._compliance_nodes
        self.walls: list[Any] = []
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
        self.virtual_frames: list[Any] = []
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
        self._drawn_force: tuple[Any, ...] | None = None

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
        if self._drawn_q is None or not np.array_equal(self._drawn_q, session.q):
            self.urdf_view.update_cfg(self._urdf_cfg(session.q))
            self._drawn_q = session.q.copy()
            self.last_update = now
        self.object_box.position = world.obj.position
        self.object_box.wxyz = _wxyz(world.obj.rotation)
        ghost = session.ghost_on
        self.ghost_view.show_visual = ghost
        self.ghost_object.visible = ghost
        if ghost and (
            self._drawn_ghost is None or not np.array_equal(self._drawn_ghost, session.q_ghost)
        ):
            self.ghost_view.update_cfg(self._urdf_cfg(session.q_ghost))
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
        self._markers(session)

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
        self.force_arrow.visible = long
        self.force_label.visible = long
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
        self.displacement_arrows.visible = moved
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
        cfg = self._urdf_fixed.copy()
        mask = self._urdf_index >= 0
        cfg[mask] = q[self._urdf_index[mask]]
        return cfg

    def _markers(self, session: Session) -> None:
        world = session.world
        r = world.robot
        margins = np.minimum(session.q - r.lower, r.upper - session.q)
        data = world.chain.data
        for i, marker in enumerate(self.markers):
            state = "at" if margins[i] < AT_LIMIT else "near" if margins[i] < NEAR_LIMIT else ""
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
