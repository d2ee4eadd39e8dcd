"""qpctrl's browser UI: drag task targets and watch the closed chain follow (viser).

    python app.py [--host 127.0.0.1] [--port 8080] [--scenario point_to_point] [--rate 100]

The scene draws both NAO arms from the model (the exported URDF: cylinders for links, spheres at
joints), the torso, the held object (a box between the grippers), the task's target as a
transform-controls gizmo, and for point on plane the plane itself with its own gizmo (move and tilt
it). Optional ghost arms run the pseudoinverse law (000 eq. 33) from the same start, beside the QP.
The control loop runs in its own thread at a fixed rate, never blocked by the UI; every browser tab
sees the same state. Bad inputs are refused with a message in the panel and the loop keeps running.
"""

from __future__ import annotations

import argparse
import signal
import socket
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import viser
from viser import uplot
from viser.extras import ViserUrdf

from qpctrl.checks import Range, shorten
from qpctrl.control import Controller, available_solvers
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.tasks import ObjectPointTask, ObjectPoseTask, PointOnPlaneTask, Task

#: the panel's task modes: the task type, and for the NAO's shipped models the model that mode needs
#: (its arms leave the object 4 DOF: a 6-D pose needs the passive grasp joints of 000 Table 2);
#: any other robot keeps its own model and only changes its task
MODES = {
    "point on plane": ("point_on_plane", "nao_t14"),
    "point to point": ("point_to_point", "nao_t14"),
    "6-DOF passive grasp": ("object_pose", "nao_t14_passive_grasp"),
}
NAO_MODELS = ("nao_t14", "nao_t14_passive_grasp")
SOLVERS = available_solvers()
HISTORY = 300  # samples in the joint plot
MAX_SPEED = 0.2  #: m/s: how fast the task's target follows a dragged gizmo
MAX_TURN = 2.0  #: rad/s: how fast the pose target turns towards a dragged gizmo
LM_DAMPING = 0.1  #: the tasks' Levenberg-Marquardt damping at start (the panel's slider)
RATE = Range(1.0, 1000.0, unit="Hz", meaning="the control loop's rate")
PORT = Range(0, 65535, integer=True, meaning="a TCP port, 0 for any free one")


def _wxyz(R: np.ndarray) -> np.ndarray:
    q = pin.Quaternion(R)
    return np.array([q.w, q.x, q.y, q.z])


def _rotation(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(v) for v in wxyz)
    return np.asarray(pin.Quaternion(w, x, y, z).normalized().toRotationMatrix())


class App:
    """The server, the scene, the panel and the control loop (a thread at ``rate`` Hz)."""

    MAX_SPEED = MAX_SPEED
    MAX_TURN = MAX_TURN

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        scenario: str = "point_to_point",
        rate: float = 100.0,
    ) -> None:
        self.rate = RATE.check(rate, "--rate")
        port = int(PORT.check(port, "--port"))
        runner.build_robot(scenario_spec.load(scenario))  # refused here, before the server starts
        _check_address(host, port)
        self.lock = threading.RLock()
        try:
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
        except (OSError, OverflowError, UnicodeError) as exc:
            reason = getattr(exc, "strerror", None) or exc
            raise ValueError(
                f"--host/--port: cannot serve on {shorten(host)}:{port}: {reason}"
            ) from None
        self.host, self.port = host, self.server.get_port()  # viser moves on from a busy port
        self._tmp = tempfile.TemporaryDirectory(prefix="qpctrl-app-")
        self.playing = True
        self.ghost_on = False
        self.steps = 0
        self.message = ""
        self._stop = threading.Event()
        self._updating = False  # gizmo moves made by the server itself, not by a user
        self._build_panel()
        self.load(scenario)
        self._thread = threading.Thread(target=self._loop, name="qpctrl-control", daemon=True)
        self._thread.start()

    # -- model and controllers ----------------------------------------------------------------------
    def load(self, name: str, mode: str | None = None) -> None:
        """(Re)build everything from a scenario (its model, start, task type and settings)."""
        with self.lock:
            sc = scenario_spec.load(name)
            if mode is not None:
                task_type, model = MODES[mode]
                if sc.urdf is not None or sc.model not in NAO_MODELS:
                    model = sc.model  # a robot of its own: the mode changes the task only
                if sc.task.type != task_type or sc.model != model:
                    sc = replace(sc, task=replace(sc.task, type=task_type), model=model)
                    if model == "nao_t14_passive_grasp":
                        sc = replace(sc, model_options={"axis": "wrist"})
                    elif model in NAO_MODELS:
                        sc = replace(sc, model_options={})
            self.scenario = sc
            self.mode = mode or next(
                (m for m, (t, _) in MODES.items() if t == sc.task.type), "point to point"
            )
            self.robot, self.q0 = runner.build_robot(sc)
            self.task, _, _ = runner.build_task(sc, self.robot)
            self.ghost_task, _, _ = runner.build_task(sc, self.robot)
            self.q = self.q0.copy()
            self.q_ghost = self.q0.copy()
            self.goal: pin.SE3 | None = None
            for task in (self.task, self.ghost_task):  # the panel's settings outlive a reload
                self._configure(task)
            self.controller = self._controller(self.task, sc.controller.solver)
            self.ghost = self._controller(self.ghost_task, "reference")
            self.history_t: list[float] = []
            self.history_q: list[np.ndarray] = []
            self.steps = 0
            self._build_scene()
            self._sync_panel()
            self.message = f"loaded {sc.name} ({self.mode})"

    def _controller(self, task: Task, solver: str) -> Controller:
        sc = self.scenario
        c = sc.controller
        c = replace(
            c,
            joint_limits=self.gui_limits.value if hasattr(self, "gui_limits") else c.joint_limits,
            velocity_limits=self.gui_velocity.value
            if hasattr(self, "gui_velocity")
            else c.velocity_limits,
            null_space=self.gui_null.value if hasattr(self, "gui_null") else c.null_space,
            solver=solver,
            on_conflict="soften",
        )
        return runner.build_controller(replace(sc, controller=c), self.robot, task)

    def rebuild_controllers(self) -> None:
        """New controllers with the panel's settings, from the current configuration."""
        with self.lock:
            self._configure(self.task)
            self.controller = self._controller(self.task, self.gui_solver.value)
            self.ghost = self._controller(self.ghost_task, "reference")

    def _configure(self, task: Task) -> None:
        """The panel's weight, gain and LM damping on a task."""
        task.configure(
            weight=self.gui_weight.value,
            gain=self.gui_gain.value,
            lm_damping=self.gui_lm.value,
        )

    def reset(self) -> None:
        """Back to the start configuration and the start target."""
        with self.lock:
            self.q = self.q0.copy()
            self.q_ghost = self.q0.copy()
            self.load(self.scenario.source or self.scenario.name, self.mode)
            self.message = "reset to the start configuration"

    # -- scene --------------------------------------------------------------------------------------
    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.reset()
        urdf = Path(self._tmp.name) / f"{self.robot.name}.urdf"
        self.robot.to_urdf(urdf)
        self.urdf_view = ViserUrdf(self.server, urdf, root_node_name="/robot")
        self.ghost_view = ViserUrdf(
            self.server, urdf, root_node_name="/ghost", mesh_color_override=(0.6, 0.6, 0.9, 0.35)
        )
        self.ghost_view.show_visual = self.ghost_on
        self._urdf_names = list(self.urdf_view.get_actuated_joint_names())
        self._urdf_index = np.array([self.robot.joint_names.index(n) for n in self._urdf_names])
        scene.add_box(
            "/torso",
            color=(180, 180, 180),
            dimensions=(0.08, 0.16, 0.2),
            position=(-0.02, 0.0, 0.02),
        )
        obj = self.task.obj  # type: ignore[attr-defined]
        p0 = obj.initial.translation
        width = float(np.linalg.norm(self._contact_distance()))
        self.object_box = scene.add_box(
            "/object",
            color=(230, 150, 40),
            dimensions=(0.04, max(width - 0.02, 0.02), 0.04),
            position=p0,
        )
        self.target_gizmo = scene.add_transform_controls(
            "/target", scale=0.08, position=p0, wxyz=_wxyz(obj.initial.rotation)
        )
        self.target_gizmo.on_update(self._on_target)
        self.plane_gizmo = None
        self.plane_mesh = None
        if isinstance(self.task, PointOnPlaneTask):
            u = self.task.normal
            R = self._frame_with_z(u)
            self.plane_gizmo = scene.add_transform_controls(
                "/plane", scale=0.1, position=p0, wxyz=_wxyz(R)
            )
            self.plane_mesh = scene.add_box(
                "/plane/surface", color=(90, 160, 230), dimensions=(0.25, 0.25, 0.002), opacity=0.35
            )
            self.plane_gizmo.on_update(self._on_plane)
            self.target_gizmo.visible = False
        self._draw()

    def _contact_distance(self) -> np.ndarray:
        data = self.robot.model.createData()
        pin.framesForwardKinematics(self.robot.model, data, self.q0)
        a, b = self.robot.contacts or self.robot.loop_frames
        return np.asarray(
            data.oMf[self.robot.frame_id(a)].translation
            - data.oMf[self.robot.frame_id(b)].translation
        )

    @staticmethod
    def _frame_with_z(u: np.ndarray) -> np.ndarray:
        z = u / np.linalg.norm(u)
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        return np.column_stack((x, np.cross(z, x), z))

    def _draw(self) -> None:
        self.urdf_view.update_cfg(self.q[self._urdf_index])
        if self.ghost_on:
            self.ghost_view.update_cfg(self.q_ghost[self._urdf_index])
        obj = self.task.obj  # type: ignore[attr-defined]
        self.object_box.position = obj.position.copy()
        self.object_box.wxyz = _wxyz(obj.rotation)

    # -- targets from the browser -------------------------------------------------------------------
    def _on_target(self, event: Any) -> None:
        if self._updating:
            return
        with self.lock:
            gizmo = self.target_gizmo
            p = np.asarray(gizmo.position, dtype=float)
            wxyz = np.asarray(gizmo.wxyz, dtype=float)
            if not (np.all(np.isfinite(p)) and np.all(np.isfinite(wxyz))):
                self.message = "refused a non-finite target"
                return
            # the tasks follow the gizmo at a bounded speed (_follow): a drag is not a trajectory
            self.goal = pin.SE3(_rotation(wxyz), p)

    def _follow(self) -> None:
        """Move the tasks' targets towards the gizmo by at most MAX_SPEED·dt (and MAX_TURN·dt)."""
        goal = self.goal
        if goal is None:
            return
        dt = self.controller.dt
        for task in (self.task, self.ghost_task):
            if isinstance(task, ObjectPointTask):
                d = goal.translation - task.target
                n = float(np.linalg.norm(d))
                step = d if n <= self.MAX_SPEED * dt else d * (self.MAX_SPEED * dt / n)
                task.set_target(task.target + step, step / dt if n > 1e-12 else None)
            elif isinstance(task, ObjectPoseTask):
                cur = task.target
                d = goal.translation - cur.translation
                n = float(np.linalg.norm(d))
                step = d if n <= self.MAX_SPEED * dt else d * (self.MAX_SPEED * dt / n)
                w = pin.log3(goal.rotation @ cur.rotation.T)
                a = float(np.linalg.norm(w))
                turn = w if a <= self.MAX_TURN * dt else w * (self.MAX_TURN * dt / a)
                task.set_target(pin.SE3(pin.exp3(turn) @ cur.rotation, cur.translation + step))

    def _on_plane(self, event: Any) -> None:
        gizmo = self.plane_gizmo
        assert gizmo is not None
        p = np.asarray(gizmo.position, dtype=float)
        R = _rotation(np.asarray(gizmo.wxyz, dtype=float))
        if not np.all(np.isfinite(p)):
            self.message = "refused a non-finite plane"
            return
        with self.lock:
            for task in (self.task, self.ghost_task):
                if isinstance(task, PointOnPlaneTask):
                    task.set_plane_through(R[:, 2], p)

    def set_target(self, position: np.ndarray) -> None:
        """Move the target (and its gizmo) from Python, as a user's drag would."""
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"target: expected 3 finite numbers, got {position!r}")
        with self.lock:
            self.target_gizmo.position = p
            self._on_target(None)

    # -- panel --------------------------------------------------------------------------------------
    def _build_panel(self) -> None:
        gui = self.server.gui
        self.gui_mode = gui.add_dropdown("Task mode", list(MODES), initial_value="point to point")
        self.gui_solver = gui.add_dropdown("Solver", SOLVERS, initial_value=SOLVERS[0])
        self.gui_limits = gui.add_checkbox("Joint limits", True)
        self.gui_velocity = gui.add_checkbox("Velocity bounds", True)
        self.gui_null = gui.add_checkbox("Null-space joint-limit objective", True)
        self.gui_ghost = gui.add_checkbox("Ghost (pseudoinverse law)", False)
        self.gui_weight = gui.add_slider("Task weight", 0.01, 10.0, 0.01, 1.0)
        self.gui_gain = gui.add_slider("Task gain", 0.01, 1.0, 0.01, 1.0)
        # μ = lm_damping · w ‖e‖²: a target dragged out of reach gives a steady arm, not a chatter
        self.gui_lm = gui.add_slider("Task LM damping", 0.0, 1.0, 0.01, LM_DAMPING)
        self.gui_play = gui.add_button("Pause")
        self.gui_step = gui.add_button("Step")
        self.gui_reset = gui.add_button("Reset")
        self.gui_scenario = gui.add_dropdown(
            "Scenario", scenario_spec.shipped(), initial_value="point_to_point"
        )
        self.gui_load = gui.add_button("Load scenario")
        with gui.add_folder("Readouts"):
            # text fields: a number field would round to its step in the browser
            self.gui_status = gui.add_text("Status", "", disabled=True)
            self.gui_solve = gui.add_text("Solve time (µs)", "", disabled=True)
            self.gui_task_error = gui.add_text("Task error", "", disabled=True)
            self.gui_closure = gui.add_text("Closure error (m)", "", disabled=True)
            self.gui_margin = gui.add_text("Joint-limit margin (rad)", "", disabled=True)
            self.gui_sigma = gui.add_text("Singularity σ_min", "", disabled=True)
            self.gui_message = gui.add_text("Message", "", disabled=True)
        self.gui_plot = gui.add_uplot(
            data=(np.zeros(2), np.zeros(2), np.zeros(2)),
            series=(
                uplot.Series(label="t"),
                uplot.Series(label="q", stroke="blue"),
                uplot.Series(label="limit", stroke="red"),
            ),
            title="joint angles (rad)",
            aspect=1.6,
        )
        self.gui_mode.on_update(
            lambda _: self._guarded(lambda: self.load(self.scenario.name, self.gui_mode.value))
        )
        self.gui_solver.on_update(lambda _: self._guarded(self.rebuild_controllers))
        for box in (self.gui_limits, self.gui_velocity, self.gui_null):
            box.on_update(lambda _: self._guarded(self.rebuild_controllers))
        self.gui_ghost.on_update(lambda _: self._guarded(self._toggle_ghost))
        self.gui_weight.on_update(
            lambda _: self._guarded(lambda: self.task.configure(weight=self.gui_weight.value))
        )
        self.gui_gain.on_update(
            lambda _: self._guarded(lambda: self.task.configure(gain=self.gui_gain.value))
        )
        self.gui_lm.on_update(
            lambda _: self._guarded(lambda: self.task.configure(lm_damping=self.gui_lm.value))
        )
        self.gui_play.on_click(lambda _: self._toggle_play())
        self.gui_step.on_click(lambda _: self._guarded(self.step_once))
        self.gui_reset.on_click(lambda _: self._guarded(self.reset))
        self.gui_load.on_click(lambda _: self._guarded(lambda: self.load(self.gui_scenario.value)))

    def _sync_panel(self) -> None:
        self._updating = True
        try:
            self.gui_mode.value = self.mode
            self.gui_solver.value = (
                self.controller.solver_name if hasattr(self, "controller") else SOLVERS[0]
            )
        finally:
            self._updating = False

    def _guarded(self, fn: Any) -> None:
        """Run a panel action; a bad input becomes a message in the panel, never a dead loop."""
        if self._updating:
            return
        try:
            fn()
        except Exception as exc:  # shown to the user, the loop goes on
            self.message = f"refused: {exc}"

    def _toggle_play(self) -> None:
        self.playing = not self.playing
        self.gui_play.label = "Pause" if self.playing else "Play"

    def _toggle_ghost(self) -> None:
        with self.lock:
            self.ghost_on = bool(self.gui_ghost.value)
            self.q_ghost = self.q.copy()
            self.ghost_view.show_visual = self.ghost_on

    # -- the control loop ---------------------------------------------------------------------------
    def step_once(self) -> None:
        """One control step of the QP (and of the ghost, when shown)."""
        with self.lock:
            self._follow()
            try:
                res = self.controller.step(self.q)
            except Exception as exc:  # a conflict or a solver failure: keep q, report, keep looping
                self.message = f"step refused: {exc}"
                return
            self.q = res.q
            self.result = res
            if self.ghost_on:
                try:
                    self.q_ghost = self.ghost.step(self.q_ghost).q
                except Exception as exc:
                    self.message = f"ghost: {exc}"
            self.steps += 1
            self.history_t.append(self.steps * self.controller.dt)
            self.history_q.append(self.q.copy())
            if len(self.history_t) > HISTORY:
                del self.history_t[0], self.history_q[0]

    def _loop(self) -> None:
        period = 1.0 / self.rate
        next_tick = time.perf_counter()
        last_ui = 0.0
        while not self._stop.is_set():
            next_tick += period
            if self.playing:
                self.step_once()
            now = time.perf_counter()
            if now - last_ui > 0.05:  # the scene and readouts at 20 Hz, whatever the control rate
                last_ui = now
                try:
                    with self.lock:
                        self._draw()
                        self._readouts()
                except Exception as exc:  # a client that disconnects mid-update, say
                    self.message = f"display: {exc}"
            delay = next_tick - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_tick = time.perf_counter()

    def _readouts(self) -> None:
        res = getattr(self, "result", None)
        if res is None:
            self.gui_message.value = self.message
            return
        self.gui_status.value = res.status
        self.gui_solve.value = f"{res.solve_time * 1e6:.1f}"
        self.gui_task_error.value = f"{self.task.error_norm():.4g}"
        self.gui_closure.value = f"{res.closure_position_error:.3g}"
        self.gui_margin.value = f"{res.limit_margin:.4f}"
        self.gui_sigma.value = f"{res.sigma_min_task:.4g}"
        tol = self.scenario.checks.target_tolerance
        if self.task.error_norm() > 100 * tol and res.softened:
            self.message = (
                f"target out of reach: task error {self.task.error_norm():.3g} ({res.status})"
            )
        self.gui_message.value = self.message
        if len(self.history_t) > 1:
            t = np.asarray(self.history_t)
            qs = np.asarray(self.history_q)
            j = int(np.argmin(np.minimum(qs[-1] - self.robot.lower, self.robot.upper - qs[-1])))
            bound = (
                self.robot.upper[j]
                if self.robot.upper[j] - qs[-1, j] < qs[-1, j] - self.robot.lower[j]
                else self.robot.lower[j]
            )
            self.gui_plot.data = (t, qs[:, j], np.full_like(t, bound))
            self.gui_plot.title = f"{self.robot.joint_names[j]} (closest to a limit) and its limit"

    def close(self) -> None:
        """Stop the loop and the server."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
        self._tmp.cleanup()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host  # an IPv6 address
        return f"http://{host}:{self.port}"


def _check_address(host: str, port: int) -> None:
    """``host`` resolves and this machine can serve on it (viser would retry for ever); ``port``
    may be busy (viser moves on to the next free one)."""
    where = f"--host: cannot serve on {shorten(host)}"
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError, ValueError) as exc:
        raise ValueError(f"{where}: {getattr(exc, 'strerror', None) or exc}") from None
    family, kind, proto, _, address = infos[0]
    try:
        with socket.socket(family, kind, proto) as probe:
            probe.bind((address[0], 0, *address[2:]))
    except OSError as exc:
        raise ValueError(f"{where}: {exc.strerror or exc}") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="qpctrl's browser UI (viser)")
    parser.add_argument(
        "--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)"
    )
    parser.add_argument("--port", type=int, default=8080)
    parser.add_argument(
        "--scenario", default="point_to_point", help="a shipped scenario or a .toml file"
    )
    parser.add_argument("--rate", type=float, default=100.0, help="control loop rate (Hz)")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse has said what is wrong (exit 2)
        return int(exc.code or 0)
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        if stop.is_set():  # a second Ctrl-C: at once
            raise KeyboardInterrupt
        stop.set()

    # Ctrl-C and SIGTERM set ``stop`` (also where a shell started the app with SIGINT ignored)
    previous = signal.signal(signal.SIGINT, on_signal), signal.signal(signal.SIGTERM, on_signal)
    try:
        try:
            app = App(args.host, args.port, args.scenario, args.rate)
        except (scenario_spec.ScenarioError, ValueError) as exc:
            print(f"app: {exc}", file=sys.stderr)
            return 2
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
    print("stopped", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
