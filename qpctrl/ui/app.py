"""qpctrl's browser UI: drag task targets and watch the closed chain follow (viser).

    python app.py [--host 127.0.0.1] [--port 8080] [--scenario point_to_point ...] [--rate 100]
                  [--allow-origin ORIGIN ...] [--replay DIR ...]

:class:`App` puts a :class:`~qpctrl.ui.session.Session` behind a viser server: the
:class:`~qpctrl.ui.scene.Scene` (the robot from its URDF, the object, the gizmos, the ghost) and the
:class:`~qpctrl.ui.panel.Panel`. The control loop runs in its own thread at ``rate`` Hz; the scene
is drawn at :data:`DRAW_HZ` (and at once after a target moved), the panel refreshed at
:data:`PANEL_HZ`. UI actions build what they change outside the loop's lock and swap it in, so the
loop is never held longer than one step. Every browser tab sees the same state. A
``type = "compliance"`` scenario opens in compliance mode (002's planar simulation, the user
pulling the object with the force gizmo: :mod:`qpctrl.ui.compliance`).

Who may drive it (:mod:`qpctrl.ui.guard`, docs/reliability.md "The UI's security model"): a
websocket only from the UI's own page (or an ``--allow-origin``), every message a client sends
checked before viser reads it, and the Scenario dropdown naming an entry of the server's
:class:`Catalogue` (the shipped scenarios and the files ``--scenario`` named), never a path.
"""

from __future__ import annotations

import argparse
import errno
import logging
import signal
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import viser

from qpctrl.checks import Range, shorten, shorten_path, shorten_text
from qpctrl.errors import ModelError
from qpctrl.scenarios import spec as scenario_spec

from . import compliance as cm
from .guard import LOG, Guard, OriginPolicy, UnguardedServerError, allowed_origin, guarded_serve
from .panel import Panel
from .replay import (
    LAST_RECORDING,
    MAX_UPLOAD_BYTES,
    Player,
    ReplayError,
    Trajectory,
    check_robot,
    from_recording,
    read_folder,
    read_npz,
    size_text,
    speed_of,
)
from .scene import Scene, rotation_of
from .session import Session

RATE = Range(1.0, 1000.0, unit="Hz", meaning="the control loop's rate")
PORT = Range(0, 65535, integer=True, meaning="a TCP port, 0 for any free one")
DRAW_HZ = 30.0  #: scene updates per second
PANEL_HZ = 8.0  #: readout, table and plot updates per second


class Catalogue:
    """The scenarios the server offers, by entry: the shipped ones (its scenarios folder) and the
    files named with ``--scenario`` (each entry the text given, its file resolved at start). A
    client names an entry, never a path: :meth:`path` refuses anything else before any file is
    read."""

    def __init__(self, named: Sequence[str | Path] = ()) -> None:
        root = resources.files("qpctrl.scenarios")
        self.entries: dict[str, Path] = {
            name: Path(str(root.joinpath(f"{name}.toml"))) for name in scenario_spec.shipped()
        }
        for item in named:
            label = str(item)
            if label not in self.entries:  # a file (a shipped name is there already)
                self.entries[label] = scenario_spec.find(item).resolve()

    @property
    def names(self) -> list[str]:
        return list(self.entries)

    def path(self, entry: Any, field: str = "Scenario") -> Path:
        """The file of ``entry``; ValueError naming ``field`` when it is not one of the entries."""
        if isinstance(entry, str) and entry in self.entries:
            return self.entries[entry]
        names = list(self.entries)
        listed = ", ".join(map(repr, names[:8])) + (", …" if len(names) > 8 else "")
        got = shorten_path(entry) if isinstance(entry, str) else shorten(entry)
        raise ValueError(
            f"{field}: expected one of the scenarios this server offers ({listed}; app.py "
            f"--scenario FILE offers a file), got {got}; nothing was read"
        )


class App:
    """The server, the scene, the panel and the control loop (see the module docstring).
    ``scenario`` opens first; it and each of ``offer`` (names or files) are offered with the shipped
    scenarios; ``allow_origins`` are origins besides the UI's own page whose websockets are accepted
    (a proxy's)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        scenario: str | Path = "point_to_point",
        rate: float = 100.0,
        allow_origins: Sequence[str] = (),
        offer: Sequence[str | Path] = (),
        replays: Sequence[str | Path] = (),
    ) -> None:
        self.rate = RATE.check(rate, "--rate")
        port = int(PORT.check(port, "--port"))
        origins = [allowed_origin(o) for o in allow_origins]
        _check_address(host, port)  # (again after the start: viser moves on from a busy port)
        # the scenarios refused here, before the server
        self.catalogue = Catalogue([scenario, *offer])
        for extra in offer:
            scenario_spec.load(self.catalogue.path(str(extra), "--scenario"))
        self.session = Session(scenario, self.rate)
        #: the replay: the ``--replay`` folders offered by name (read and checked here), the last
        #: file a client uploaded, the player while replaying (None: live control)
        self.replays: dict[str, Trajectory] = {}
        for folder in replays:
            traj = read_folder(folder)
            name, k = f"folder: {traj.name}", 2
            while name in self.replays:
                name, k = f"folder: {traj.name} ({k})", k + 1
            self.replays[name] = traj
        self.uploaded: Trajectory | None = None
        self.player: Player | None = None
        self.replay_speed = 1.0
        self.entry = str(scenario)  #: the catalogue's entry in force
        self.guard = Guard(OriginPolicy(host, origins), self._refused)
        try:
            with guarded_serve(self.guard):
                self.server = viser.ViserServer(host=host, port=port, verbose=False)
        except (OSError, OverflowError, UnicodeError) as exc:
            reason = getattr(exc, "strerror", None) or exc
            raise ValueError(
                f"--host/--port: cannot serve on {shorten(host)}:{port}: {reason}"
            ) from None
        try:
            self.guard.require_installed()
            self.guard.inputs.attach(self.server)
            if port and self.server.get_port() != port:  # taken since the check: viser moved on
                shown = f"[{host}]" if ":" in host else host
                raise ValueError(
                    f"--port {port}: cannot serve on {shown}:{port}: another program took it as "
                    "the UI started; choose another port, or --port 0 for any free one"
                )
        except BaseException:
            self.server.stop()
            raise
        self.host, self.port = host, self.server.get_port()  # --port 0: the one it got
        self.server.scene.set_up_direction("+z")
        self._scene_lock = threading.RLock()
        self._loading_lock = threading.Lock()
        self.loading = ""  #: the entry being loaded ("" when none)
        self.scene = Scene(self.server, self._drag_target, self._drag_plane, self._drag_force)
        self.scene.show(self.session)
        self._scene_generation = self.session.generation
        self.panel = Panel(self.server, self)
        self.server.on_client_connect(self._on_connect)
        self._stop = threading.Event()
        self._urgent = threading.Event()  # a target moved: draw after the next step
        self.goal_time = 0.0  #: time.perf_counter() of the last target a user gave
        self.latency: list[float] = []  #: s from a target update to the first joint transform sent
        self.draws = 0
        self._thread = threading.Thread(target=self._loop, name="qpctrl-control", daemon=True)
        self._thread.start()

    # -- actions (from the panel, the gizmos, the keys, or Python) --------------------------------------
    def toggle_play(self) -> None:
        """Play or pause; under the session's lock, so no step starts after a pause returns."""
        with self.session.lock:
            self.session.playing = not self.session.playing
        self.panel.sync()

    def step_once(self) -> None:
        """One control step (and a draw), as the Step button does; while replaying, one
        recorded row on."""
        if self.player is not None:
            self.player.step()
            self._urgent.set()
            return
        self.session.step()
        self._draw()

    def reset(self) -> None:
        self.session.reset()
        self._rescene()

    def load(self, scenario: str | Path) -> None:
        """Load a scenario by name or file (from Python; a client names an entry:
        :meth:`load_entry`)."""
        self.session.load(scenario)
        self._rescene()

    def load_entry(self, entry: Any) -> None:
        """Load the catalogue's ``entry`` (the Scenario dropdown's Load): anything else is refused
        before any file is read."""
        path = self.catalogue.path(entry)
        with self._loading_lock:
            if self.loading:
                raise ValueError(
                    f"Load scenario: {shorten_text(self.loading)} is loading; wait until it is loaded"
                )
            self.loading = str(entry)
        board = self.session.messages
        start = time.perf_counter()
        board.hold("event.loading", "info", f"loading {shorten_text(str(entry))} …")
        self.panel.show_loading(str(entry))
        try:
            self.session.load(path)
            self.entry = str(entry)
            self._rescene()
        finally:
            board.clear("event.loading")
            with self._loading_lock:
                self.loading = ""
            self.panel.show_loading("")
        spent = time.perf_counter() - start
        said = next((m.text for m in board.current() if m.key == "event.loaded"), "")
        board.post("event.loaded", "info", f"{said or f'loaded {entry}'} (loaded in {spent:.1f} s)")

    def _refused(self, text: str) -> None:
        """A connection or a client's input the guard refused: named in the messages (and the
        guard's log line)."""
        self.session.messages.post("event.refused.client", "error", text)

    def set_mode(self, mode: str) -> None:
        self.session.set_mode(mode)
        self._rescene()

    def configure(self, **changes: Any) -> None:
        self.session.configure(**changes)
        if "dynamics" in changes or "plant" in changes:  # a restart from the start configuration
            self._rescene()

    # the stack (the Stack folder; qpctrl.ui.stack): edited live, the run going on
    def set_stack_term(
        self, name: Any, priority: Any = None, weight: Any = None, on: Any = None
    ) -> None:
        """A stack term's priority, weight or on/off (:meth:`Session.set_stack_term`)."""
        self.session.set_stack_term(name, priority, weight, on)
        self._urgent.set()  # (its handle drawn or hidden at the next draw)

    def add_posture(self) -> str:
        """A posture task on the joints' values now; its name."""
        spec = self.session.add_posture()
        self._urgent.set()
        return spec.name

    def add_half_space(self, link: Any) -> str:
        """A half-space 1 cm below ``link`` now; its name."""
        spec = self.session.add_half_space(link)
        self._urgent.set()
        return spec.name

    def passive_grasp_dynamics(self) -> None:
        """The "Dynamics on the passive-grasp model" button: that model's 6-D pose mode with the
        torque QP on, from the start (:meth:`Session.passive_grasp_dynamics`); a new robot's
        scene."""
        self.session.passive_grasp_dynamics()
        self._rescene()

    def set_goal(self, position: Any, rotation: Any | None = None, source: str = "target") -> None:
        self._live(source)
        self.session.set_goal(position, rotation, source)
        self._target_moved()

    def set_target(self, position: Any) -> None:
        """Move the target from Python, as a user's drag or typed target would."""
        self.set_goal(position, None, "target")

    def set_plane(self, normal: Any, point: Any, source: str = "plane") -> None:
        self._live(source)
        self.session.set_plane(normal, point, source)
        self._target_moved()

    # compliance mode (002): the force on the object, the design, the arrows' magnification
    def set_force(self, force: Any) -> None:
        """The force (f_x N, f_y N, m_z N·m) from Python, as the panel's fields set it."""
        self.session.set_force(force)
        self._force_moved()

    def set_force_component(self, name: str, value: Any) -> None:
        self.session.set_force_component(name, value)
        self._force_moved()

    def release(self) -> None:
        self.session.release()
        self._force_moved()

    def scenario_force(self) -> None:
        self.session.scenario_force()
        self._force_moved()

    def set_design(self, design: str) -> None:
        """The compliance design (a restart from the start posture, the force kept)."""
        self.session.set_design(design)
        self._rescene()

    def set_gizmo_gain(self, gain: str) -> None:
        self.session.set_gizmo_gain(gain)
        self._force_moved()

    def set_arrow_scale(self, value: Any) -> None:
        self.scene.arrow_scale = cm.ARROW_SCALE.check(value, "Displacement arrows (×)")
        self._urgent.set()

    # the view (the View folder): the camera, the layers, the real-time factor
    def reset_camera(self) -> None:
        """Every tab's camera back to the framing (the robot and the gizmo in view)."""
        with self._scene_lock:
            self.scene.reset_camera()

    def set_follow(self, on: Any) -> None:
        """The cameras follow the held object (or stay where they are)."""
        if not isinstance(on, bool):
            raise ValueError(f"Follow the object: expected on or off, got {shorten(on)}")
        with self._scene_lock:
            self.scene.set_follow(on)

    def set_layer(self, name: str, on: Any) -> None:
        """Show or hide a drawn layer (:data:`~qpctrl.ui.scene.LAYERS`)."""
        if not isinstance(on, bool):
            raise ValueError(f"layer {shorten(name)}: expected shown or hidden, got {shorten(on)}")
        with self._scene_lock, self.session.lock:
            self.scene.set_layer(name, on)
        self._urgent.set()

    def set_speed(self, value: Any) -> None:
        """The real-time factor (simulated time per wall time, 0.1 to 2)."""
        self.session.set_speed(value)

    def _drag_force(self, position: np.ndarray, wxyz: np.ndarray) -> None:
        try:
            self.session.set_force_from_gizmo(position, rotation_of(wxyz))
        except ValueError as exc:  # a non-finite gizmo: refused, the force stays
            self.session.messages.post("event.refused", "error", f"refused (force gizmo): {exc}")
        self._force_moved()

    def _force_moved(self) -> None:
        self._urgent.set()  # (drawn after the next step; the panel shows it at its refresh)

    def download(self, kind: str, client: viser.ClientHandle | None) -> None:
        name, content = self.session.export(kind)
        target = client if client is not None else self.server
        target.send_file_download(name, content, save_immediately=True)

    # -- replay (qpctrl.ui.replay): a recording or a qpctrl run folder, the controller not stepped --
    def replay_sources(self) -> list[str]:
        """The replay's sources offered: the last recording, the ``--replay`` folders by name, the
        file uploaded last."""
        upload = [f"upload: {self.uploaded.name}"] if self.uploaded is not None else []
        return [LAST_RECORDING, *self.replays, *upload]

    def _replay_source(self, source: Any) -> Trajectory:
        if source == LAST_RECORDING:
            rec = self.session.last_recording()
            if rec is None:
                raise ReplayError("nothing recorded yet (tick Record, then play)")
            return from_recording(rec)
        if isinstance(source, str) and source in self.replays:
            return self.replays[source]
        if self.uploaded is not None and source == f"upload: {self.uploaded.name}":
            return self.uploaded
        offered = ", ".join(repr(s) for s in self.replay_sources())
        raise ValueError(f"Source: expected one of {offered}, got {shorten(source)}")

    def start_replay(self, source: Any) -> None:
        """Replay ``source`` (one of :meth:`replay_sources`), paused at its start; live control is
        paused where it is. A trajectory of another robot than the one in force is refused,
        unless its scenario (a recording's, a folder's metrics.json) is one this server offers:
        that scenario is then loaded first (and said so)."""
        traj = self._replay_source(source)
        session = self.session
        try:
            check_robot(traj, session.world.robot, session.world.base.name)
        except ReplayError:
            other_scenario = traj.scenario in self.catalogue.entries and traj.scenario != self.entry
            other_mode = traj.mode is not None and traj.mode != session.world.mode
            if not (other_scenario or (traj.scenario == self.entry and other_mode)):
                raise
            if other_scenario:
                self.load_entry(traj.scenario)  # (refused with its reason: nothing else changed)
            if traj.mode is not None and traj.mode != session.world.mode:
                self.set_mode(traj.mode)
            did = "loaded" if other_scenario else "switched to"
            session.messages.post("event.replay.load", "info",
                                  f"{did} {traj.scenario} ({session.world.mode}) to replay {traj.name}")  # fmt: skip
            check_robot(traj, session.world.robot, session.world.base.name)
        with session.lock:
            session.playing = False
            player = Player(traj, session.world.robot)
            player.set_speed(self.replay_speed)
            self.player = player
        session.messages.post(
            "event.replay", "info",
            f"replaying {traj.name}: {traj.steps} steps, {traj.start:.2f} s to {traj.end:.2f} s; "
            f"live control paused at t = {session.t:.2f} s (Leave replay goes back to it)",
        )  # fmt: skip
        self.panel.sync()
        self._urgent.set()

    def leave_replay(self) -> None:
        """Back to live control where it was, paused (nothing to leave: nothing changes)."""
        player, self.player = self.player, None
        if player is None:
            return
        session = self.session
        with self._scene_lock, session.lock:
            world = session.world
            if self._scene_generation == session.generation:  # the live state drawn again
                self.scene.draw_configuration(world, session.q, world.chain.data,
                                              world.obj.position, world.obj.rotation,
                                              session.target(), time.perf_counter())  # fmt: skip
            session.playing = False
        session.messages.post("event.replay", "info", f"left the replay of {player.traj.name}: "
                              f"live control at t = {session.t:.2f} s, paused (space plays)")  # fmt: skip
        self.panel.sync()
        self._draw()

    def upload_replay(self, name: str, content: bytes) -> None:
        """A trajectory.npz a client uploaded (checked: :func:`~qpctrl.ui.replay.read_npz`, at
        most MAX_UPLOAD_BYTES), offered as the source "upload: NAME" (the last upload only)."""
        if len(content) > MAX_UPLOAD_BYTES:
            raise ReplayError(f"{shorten(name)}: {size_text(len(content))}, more than the "
                              f"{size_text(MAX_UPLOAD_BYTES)} a replay takes")  # fmt: skip
        traj = read_npz(content, name)
        self.uploaded = traj
        self.session.messages.post("event.replay", "info",
                                   f"uploaded {traj.name}: {traj.steps} steps, {traj.end:.2f} s; "
                                   f"Start replays it")  # fmt: skip
        self.panel.select_replay_source(f"upload: {traj.name}")

    def _replaying(self) -> Player:
        player = self.player
        if player is None:
            raise ValueError("not replaying (choose a source, then Start)")
        return player

    def seek_replay(self, t: Any) -> None:
        """The replay's time (s, within the recording's)."""
        self._replaying().seek(t)
        self._urgent.set()

    def play_replay(self, on: bool) -> None:
        self._replaying().play(on)
        self.panel.sync()

    def set_replay_speed(self, speed: Any) -> None:
        """The replay's speed (× wall time: a label of SPEEDS or a number in [0.1, 10])."""
        self.replay_speed = speed_of(speed)  # (kept for the next replay)
        player = self.player
        if player is not None:
            player.set_speed(self.replay_speed)

    def _draw_replay(self) -> None:
        """The replay's row drawn (the scene's :meth:`~qpctrl.ui.scene.Scene.draw_configuration`)."""
        player = self.player
        if player is None:
            return
        with self._scene_lock, self.session.lock:
            if self._scene_generation != self.session.generation:
                return  # the scene for the new world is being built
            frame = player.frame()
            self.scene.draw_configuration(self.session.world, frame.q, player.chain.data,
                                          player.obj.position, player.obj.rotation, frame.target,
                                          time.perf_counter())  # fmt: skip
            self.draws += 1

    def _live(self, source: str) -> None:
        """ValueError while replaying: the target is live control's."""
        if self.player is not None:
            raise ValueError(f"{source}: replaying {self.player.traj.name}; Leave replay (Replay) "
                             "to move the target")  # fmt: skip

    def _drag_target(self, position: np.ndarray, wxyz: np.ndarray) -> None:
        try:
            rotation = rotation_of(wxyz)
            self.set_goal(position, rotation if self.session.world.pose else None, "gizmo")
        except ValueError as exc:  # a non-finite gizmo: refused, the target stays
            self.session.messages.post("event.refused", "error", f"refused (gizmo): {exc}")

    def _drag_plane(self, point: np.ndarray, wxyz: np.ndarray) -> None:
        try:
            self.set_plane(rotation_of(wxyz)[:, 2], point, "plane gizmo")
        except ValueError as exc:
            self.session.messages.post("event.refused", "error", f"refused (plane gizmo): {exc}")

    def _target_moved(self) -> None:
        self.goal_time = time.perf_counter()
        self._urgent.set()

    def _rescene(self) -> None:
        """After a new world: the scene's nodes for it (a new robot's geometry only if the robot
        changed), built here, not in the loop; the panel shows the world in force."""
        with self._scene_lock:
            self.scene.show(self.session)
            self._scene_generation = self.session.generation
        player, names = self.player, tuple(self.session.world.robot.joint_names)
        if player is not None and player.traj.joint_names != names:
            self.player = None  # (another robot: the replay cannot go on)
            self.session.messages.post("event.replay", "info", f"left the replay of "
                                       f"{player.traj.name}: the robot changed")  # fmt: skip
        self.panel.sync()
        self._draw()

    def _on_connect(self, client: viser.ClientHandle) -> None:
        self.scene.frame_client(client)
        threading.Thread(target=self._reframe, args=(client,), daemon=True).start()

    def _reframe(self, client: viser.ClientHandle, timeout: float = 30.0) -> None:
        """Frame a new client again for its window's shape once it reports it, and again each
        time it reports a camera the framing did not leave (Scene.camera_state "unset": a tab
        still loading reports viser's default camera after the framing was sent, or loses the
        point looked at), for ``timeout`` s, unless its camera was moved meanwhile ("moved")."""
        framing = self.scene.framing
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self._stop.is_set():
            with self._scene_lock:
                if self.scene.framing is not framing:
                    return
                state = self.scene.camera_state(client)
                if state == "moved":
                    return
                if state == "unset":
                    self.scene.frame_client(client)
            time.sleep(0.1)

    # -- the loop -----------------------------------------------------------------------------------------
    def _draw(self) -> None:
        if self.player is not None:
            self._draw_replay()
            return
        with self._scene_lock, self.session.lock:
            if self._scene_generation != self.session.generation:
                return  # the scene for the new world is being built
            before = self.scene.last_update
            self.scene.draw(self.session, time.perf_counter())
            self.draws += 1
            if (
                self.goal_time
                and self.scene.last_update != before
                and self.scene.last_update > self.goal_time
            ):
                self.latency.append(self.scene.last_update - self.goal_time)
                del self.latency[:-100]
                self.goal_time = 0.0

    def _loop(self) -> None:
        period = 1.0 / self.rate
        next_tick = time.perf_counter()
        last_draw = last_panel = 0.0
        while not self._stop.is_set():
            next_tick += period
            player = self.player
            if player is None:
                self.session.step_if_playing()
            else:  # replaying: the controller is not stepped; the replay's time moves
                player.advance()
            now = time.perf_counter()
            try:
                if self._urgent.is_set() or now - last_draw >= 1.0 / DRAW_HZ:
                    self._urgent.clear()
                    last_draw = now
                    self._draw()
                if now - last_panel >= 1.0 / PANEL_HZ:
                    last_panel = now
                    with self.session.lock:
                        t, q = self.session.t, self.session.q.copy()
                    self.panel.refresh(t, q)
            except Exception as exc:  # a client that disconnects mid-update, say
                self.session.messages.post("event.display", "warning", f"display: {exc}")
            delay = next_tick - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_tick = time.perf_counter()

    def close(self) -> None:
        """Stop the loop and the server."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
        self.scene.close()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host  # an IPv6 address
        return f"http://{host}:{self.port}"


def _check_address(host: str, port: int) -> None:
    """``host`` resolves and this machine can serve on it (viser would retry for ever), and
    ``port`` (unless 0: any free one) is free on each of its addresses (viser would move on to the
    next free port): probed as asyncio's server binds (SO_REUSEADDR, IPv6 only on IPv6)."""
    where = f"--host: cannot serve on {shorten(host)}"
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{where}: {getattr(exc, 'strerror', None) or exc}") from None
    seen: set[tuple[int, str]] = set()
    for family, kind, proto, _, address in infos:
        if (family, str(address[0])) in seen:
            continue
        seen.add((family, str(address[0])))
        for probe_port in (0, port) if port else (0,):
            try:
                with socket.socket(family, kind, proto) as probe:
                    probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                    if family == socket.AF_INET6:
                        probe.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
                    probe.bind((address[0], probe_port, *address[2:]))
            except OSError as exc:
                reason = exc.strerror or str(exc)
                if probe_port == 0:
                    raise ValueError(f"{where}: {reason}") from None
                shown = f"[{address[0]}]" if family == socket.AF_INET6 else str(address[0])
                taken = " (another program serves there)" if exc.errno == errno.EADDRINUSE else ""
                raise ValueError(
                    f"--port {port}: cannot serve on {shown}:{port}: {reason}{taken}; choose "
                    "another port, or --port 0 for any free one"
                ) from None


def _grasp_scenario(urdf: str | None, loop: str | None, joints: str | None) -> str:
    """``--urdf FILE --loop A,B [--joints ...]``: a grasp found (qpctrl.kinematics.grasp) and its
    scenario file written to a temporary folder (its path printed, to keep or edit)."""
    from qpctrl.kinematics.grasp import find_grasp
    from qpctrl.scenarios.grasp import scenario_text

    if not urdf or not loop:
        raise scenario_spec.ScenarioError(
            "--urdf and --loop: give both (the robot's URDF and its two frames holding the object, "
            "--loop a,b)"
        )
    frames = [f.strip() for f in loop.split(",")]
    if len(frames) != 2 or not all(frames):
        raise scenario_spec.ScenarioError(f"--loop: expected two frame names a,b, got {loop!r}")
    kept = [j.strip() for j in joints.split(",") if j.strip()] if joints else None
    grasp = find_grasp(urdf, loop=(frames[0], frames[1]), joints=kept)
    out = Path(tempfile.mkdtemp(prefix="qpctrl-grasp-")) / f"{Path(urdf).stem or 'robot'}.toml"
    out.write_text(scenario_text(grasp, urdf, name=out.stem, out=out))
    print(grasp.report(), file=sys.stderr)
    print(f"app: the grasp's scenario: {out}", file=sys.stderr)
    return str(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="qpctrl's browser UI (viser)")
    parser.add_argument(
        "--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)"
    )
    parser.add_argument(
        "--port", type=int, default=8080, help="TCP port (default 8080; 0: any free one, printed)"
    )
    parser.add_argument(
        "--scenario",
        action="append",
        help="a shipped scenario or any .toml file, opened first (repeat it to offer more files in "
        "the Scenario dropdown; default point_to_point)",
    )
    parser.add_argument("--rate", type=float, default=100.0, help="control loop rate (Hz)")
    parser.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="ORIGIN",
        help="accept the UI's websocket from pages of this origin too, http(s)://HOST[:PORT] (a "
        "proxy's; repeatable). Without it only the UI's own page may drive it",
    )
    parser.add_argument(
        "--replay",
        action="append",
        default=[],
        metavar="DIR",
        help="offer a qpctrl run output folder (its trajectory.npz) in the Replay folder, by its "
        "name (repeatable); checked at start",
    )
    parser.add_argument(
        "--urdf",
        help="any dual-arm URDF robot (with --loop): a grasp is found (qpctrl grasp) and its "
        "scenario, written to a temporary folder and printed, opened first",
    )
    parser.add_argument("--loop", help="with --urdf: the two frames holding the object, a,b")
    parser.add_argument("--joints", help="with --urdf: the joints kept, a,b,...; the others locked")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse has said what is wrong (exit 2)
        return int(exc.code or 0)
    scenarios = args.scenario or ["point_to_point"]
    if args.urdf or args.loop or args.joints:
        try:
            found = _grasp_scenario(args.urdf, args.loop, args.joints)
        except (scenario_spec.ScenarioError, ModelError, ValueError) as exc:
            print(f"app: {exc}", file=sys.stderr)
            return 2
        scenarios = [found, *(args.scenario or [])]
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        if stop.is_set():  # a second Ctrl-C: at once
            raise KeyboardInterrupt
        stop.set()

    # Ctrl-C and SIGTERM set ``stop`` (also where a shell started the app with SIGINT ignored)
    previous = signal.signal(signal.SIGINT, on_signal), signal.signal(signal.SIGTERM, on_signal)
    log = logging.StreamHandler(sys.stderr)  # the UI's log: refusals, meshes not found
    log.setFormatter(logging.Formatter("app: %(levelname)s: %(message)s"))
    LOG.addHandler(log)
    try:
        try:
            app = App(args.host, args.port, scenarios[0], args.rate, args.allow_origin,
                      scenarios[1:], args.replay)  # fmt: skip
        except (scenario_spec.ScenarioError, ValueError) as exc:
            print(f"app: {exc}", file=sys.stderr)
            return 2
        except UnguardedServerError as exc:
            print(f"app: {exc}", file=sys.stderr)
            return 1
        print(f"qpctrl UI at {app.url}  (Ctrl-C to stop)", flush=True)
        while not stop.wait(0.5):
            pass
        app.close()
    except KeyboardInterrupt:
        print("stopped at once", flush=True)
        return 130
    finally:
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])
        LOG.removeHandler(log)
    print("stopped", flush=True)
    return 0
