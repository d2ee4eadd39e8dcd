"""The UI's control panel (viser GUI): help and shortcuts, run controls with the recording, the
replay (qpctrl.ui.replay), the task (mode, typed target or plane, weight, gain, damping), the controller's settings, the readouts
with their units, the messages, the joint table and the plot.

In compliance mode (a ``type = "compliance"`` scenario: 002, Jazidie et al. 1993, multi-point
compliance control) the task's and the controller's folders give way to *Compliance*: the design
(multi-point or object only), the force's components, Release, the scenario's force, and the
magnification of the displacement arrows; the readouts show the force, the object's and the virtual
objects' displacements, the clearance to each wall and the simulation's speed and status.

Every control has a tooltip. An input is validated before anything changes (its kind first, by
:func:`~qpctrl.ui.guard.gui_value`, as the input filter checks a client's message): a refused value
leaves the app as it was and the control shows the value in force again. The number fields (the
vector fields, the sliders' number boxes) are :mod:`~qpctrl.ui.fields`'s: applied on Enter, a
stepper's click or leaving the field, their text checked as typed, never rewritten while a tab has
them focused. The Scenario dropdown offers the App's catalogue: Load names an
entry, never a path. The panel is refreshed from the session (what the controller
runs), and a text is sent only when it changed.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
import viser
from viser import uplot

from qpctrl.checks import WEIGHTS, shorten_text

from . import compliance as cm
from . import stack as stack_ui
from .compliance import ComplianceReadouts
from .fields import Fields, parse_number, range_words
from .guard import gui_value
from .mujoco_mode import PLANTS
from .replay import MAX_UPLOAD_BYTES, SPEEDS
from .scene import HIDDEN_LAYERS, LAYERS
from .session import (
    DYNAMICS,
    GAIN_SLIDER,
    LM_SLIDER,
    MAX_RECORD_SECONDS,
    MAX_SPEED,
    PASSIVE_GRASP_DYNAMICS,
    POSITION,
    RECORD_LIMIT,
    SPEED,
    WEIGHT_SLIDER,
    JointRow,
    Readouts,
    solvers,
)
from .stack import JointTarget, StackRow

if TYPE_CHECKING:
    from .app import App

GHOST_HINT = ("The same task run by the pseudoinverse law of 000 eq. 33 from the same start, drawn "
              "as a translucent magenta shell (kinematic modes only)")  # fmt: skip
RESET_VIEW = "Reset view"
LOAD = "Load scenario"  #: the Load button (it reads "Loading … …" while a scenario loads)
#: what each layer of the View folder's toggles draws
LAYER_HINTS = {
    "robot": "The robot (its meshes or its model's primitives) and the body between its arms",
    "object": "The held object (orange)",
    "ghost": "The ghost (magenta), when it is on (Controller: Ghost)",
    "targets": "The target's gizmo (the plane's in point-on-plane mode, the force's in compliance mode) and the stack's handles",
    "plane": "Point on plane: the translucent plane",
    "object frame": "The held object's frame (x red, y green, z blue)",
    "joint axes": "Each joint's frame (its axis among them)",
    "joint markers": "The spheres on joints near (orange) or at (red) a limit",
    "forces": "Compliance mode: the force arrow and the displacement arrows",
    "obstacles": "Compliance mode: the walls and the virtual objects",
    "ground and world axes": "The ground grid and the world's axes",
    "half-spaces": "The stack's half-spaces: each plane (a square under its link's point) and its normal",
}
#: the Stack folder's Add buttons
ADD_POSTURE = "Posture"
ADD_HALF_SPACE = "Half-space"
#: the Stack folder's posture button: a labelled group (viser draws no tooltip on a lone button)
HOLD_GROUP = "Posture"
HOLD_JOINTS = "Hold the joints now"
#: the joints a posture's target line names (those its target moves furthest from the start)
JOINTS_SHOWN = 4
#: the Stack term dropdown's one option when the stack is the object task alone (it is hidden then)
NO_TERM = "none beside the object task"
#: the Stack folder's table: 7 columns (the browser tests tell the tables apart by their widths)
STACK_HEAD = (
    "| term | role | kind | priority | weight | on | error |\n|:--|:--|:--|:--|--:|:--|--:|\n"
)
WEIGHT_DIGITS = 6  #: the Term weight box's decimals (1e-6, the least weight, shows)
Y_AXIS_PX = 56.0  #: the plot's y axis: its values and ticks (px)
Y_LABEL_PX = 22.0  #: ... and its label (px)
HISTORY = 200  #: plot samples (at the panel's refresh rate)
#: the typed roll, pitch and yaw's ranges (°): those Target roll, pitch, yaw shows
RPY_RANGES = ((-180.0, 180.0), (-90.0, 90.0), (-180.0, 180.0))
NORMAL_MAX = 1e3  #: a typed plane normal's components (any length up to this)
TARGET_DIGITS, ANGLE_DIGITS, NORMAL_DIGITS = 4, 2, 4  #: decimals the vector fields show
ALL_JOINTS = "all joints, normalised"
HELP = f"""\
**Drag the gizmo** on the orange object (arrows move the target, rings turn it in 6-D mode; in
point-on-plane mode the blue plane's gizmo moves and tilts the plane), or type the target under
*Task*. The arms follow at up to {MAX_SPEED:g} m/s within the loop closure, the joint limits and
the velocity bounds. Joints within 5° of a limit turn orange in 3-D and in *Joints*.
**Keys** (3-D view focused): **space** play/pause · **S** step · **R** reset · **H** help.
"""
HELP_COMPLIANCE = f"""\
**Compliance mode** (002, multi-point compliance control). **Drag the force gizmo** at the
object (its arrows or its square: in the plane): its offset from the object's rest times the
*gizmo gain* is the force (**0.2 N/cm** by default, up to 5 N/cm), its turn the moment,
**{cm.MOMENT_GAIN * math.pi / 180:g} N·m per degree**; or type the force under *Compliance*.
The purple arrow is the force (from the object to the gizmo at rest); the orange and green
arrows are the object's and the virtual object's displacements, magnified. The walls are translucent,
red while the link's centreline is inside one.
**Keys** (3-D view focused): **space** play/pause · **S** step · **R** reset · **H** help.
"""
DISPLACEMENTS = "displacements (mm, mrad)"
PALETTE = ("#1c7ed6", "#e8590c", "#2f9e44", "#ae3ec9", "#f08c00", "#0c8599", "#c2255c",
           "#5c940d", "#364fc7", "#862e9c", "#d9480f", "#087f5b", "#a61e4d", "#495057")  # fmt: skip


def _fmt(value: float | None, spec: str, unit: str) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:{spec}} {unit}"


def _torques_text(torques: tuple[tuple[str, float, float, float], ...]) -> str:
    """Each actuator's τ / τ_max (N·m) and percentage; at its limit in bold, with what the law
    asked where it asked more (the computed-torque law, clipped)."""
    parts = []
    for name, tau, asked, limit in torques:
        text = f"{name} {tau:+.3f} / {limit:.3g} ({100.0 * abs(tau) / limit:.0f} %)"
        if abs(asked) > limit * (1 + 1e-9):
            text += f", asked {asked:+.3g}"
        parts.append(f"**{text}**" if abs(tau) >= limit * (1 - 1e-9) else text)
    return " · ".join(parts) or "–"


STILL = 1e-7  #: rad (and mm, mrad): a plotted value that moved less is unchanged (nothing sent)


def _still(q0: np.ndarray, q1: np.ndarray, d0: np.ndarray, d1: np.ndarray) -> bool:
    """Two plot samples show the same (every value within STILL of the other's)."""
    return bool(
        q0.shape == q1.shape
        and d0.shape == d1.shape
        and (not len(q0) or np.abs(q0 - q1).max() < STILL)
        and (not len(d0) or np.abs(d0 - d1).max() < STILL)
    )


#: the readouts table's header (no titles: the label and the value)
READOUTS_HEAD = "| | |\n|:--|:--|\n"
LABEL_EM = 10.5  #: the width of the readouts table's labels' column (em): fixed, so it never moves


def _label(text: str) -> str:
    """A readouts label in a box of a fixed width (the table's first column never moves)."""
    return f'<span style="display:inline-block;width:{LABEL_EM}em">{text}</span>'


def _tabular(text: str) -> str:
    """A readouts value in tabular (fixed-width) figures: a changing number keeps its width."""
    return f'<span style="font-variant-numeric:tabular-nums">{text}</span>'


def _red(text: str) -> str:
    return f'<span style="color:#e03131"><b>{text}</b></span>'


#: a control that has shown no value yet (:meth:`Panel._put`)
_UNSHOWN = object()


def open_entry(app: Any) -> str:
    """The Scenario dropdown's entry of the scenario open: the App's catalogue entry whose file
    the open scenario was read from, however it was opened (``app.py --scenario FILE``, the
    dropdown's Open, Python's ``App.load(path)``), else the entry last loaded by name, else the
    first entry (the dropdown shows one of its options)."""
    entries: dict[str, Any] = app.catalogue.entries
    source = str(app.session.world.base.source or "")
    if source:
        with contextlib.suppress(OSError):
            opened = Path(source).resolve()
            if app.entry in entries and Path(entries[app.entry]).resolve() == opened:
                return str(app.entry)
            for entry, path in entries.items():
                if Path(path).resolve() == opened:
                    return str(entry)
    return str(app.entry) if app.entry in entries else next(iter(entries))


@dataclass(frozen=True)
class Typed:
    """A vector field's commit: its texts as typed, which boxes were typed into (or stepped; a
    commit with none applies nothing), and the value in force as the field shows it (rounded)."""

    texts: tuple[str, ...]
    edited: tuple[bool, ...]
    shown: tuple[float, ...]


def _three(v: Any, digits: int) -> tuple[float, float, float]:
    return (round(float(v[0]), digits), round(float(v[1]), digits), round(float(v[2]), digits))


class Panel:
    """See the module docstring; ``app`` takes the actions."""

    def __init__(self, server: viser.ViserServer, app: App) -> None:
        self.server = server
        self.app = app
        self._local = threading.local()  # echo suppression: per thread (see _updating)
        self._shown: dict[int, Any] = {}  # per control: the value in force it last showed (_put)
        self._texts: dict[int, str] = {}
        self._lock = threading.Lock()
        self._inputs_lock = threading.Lock()  #: a client's inputs, one at a time (:meth:`_listen`)
        #: the plot's history and chart: the loop's refresh and a user's choice (viser's thread)
        #: may rebuild it at once (viser refuses a folder entered from two threads)
        self._plot_lock = threading.RLock()
        gui = server.gui
        #: the typed fields (vectors, sliders' number boxes): applied on Enter, a stepper's click or
        #: leaving the field; never rewritten while a tab has one focused (qpctrl.ui.fields)
        self.fields = Fields(server)
        gui.configure_theme(control_width="large", show_share_button=False)  # (a public URL: no)
        self.help = gui.add_markdown(HELP)
        with gui.add_folder("Readouts"):
            self.messages = gui.add_markdown("")
            self.readouts = gui.add_markdown("")
        with gui.add_folder("Run"):
            # (button groups: viser draws the tooltip of a group, not of a lone button)
            self.run = gui.add_button_group("Loop", ("Pause", "Step", "Reset"),
                                            hint="Pause or play the control loop (space); one control step while paused (S); back to the start configuration and target (R)")  # fmt: skip
            self.record = gui.add_checkbox("Record", False,
                                           hint="Record every step (the columns of `qpctrl run`'s trajectory files), t from the "
                                                "recording's start; a Reset, a load or a mode change ends it and begins the next")  # fmt: skip
            self.record_limit = gui.add_number("Record limit (s)", MAX_RECORD_SECONDS, min=RECORD_LIMIT.low,
                                               max=RECORD_LIMIT.high, step=1.0,
                                               hint=f"A recording stops this long after its start ({RECORD_LIMIT.low:g} to "
                                                    f"{RECORD_LIMIT.high:g} s; Enter applies), its steps kept; the one in progress "
                                                    "takes a longer limit at once, a shorter one from the next recording")  # fmt: skip
            self.download = gui.add_button_group("Download", ("CSV", "npz"),
                                                 hint="The last finished recording (unticked, at its limit or at a Reset) as "
                                                      "trajectory.csv or .npz; before one has finished, the one in progress so far")  # fmt: skip
            self.scenario = gui.add_dropdown("Scenario", app.catalogue.names, initial_value=open_entry(app),
                                             hint="The scenario open, and the choice Open loads: the shipped ones and the files "
                                                  "app.py --scenario FILE named")  # fmt: skip
            self.load = gui.add_button_group("Open", (LOAD,),
                                             hint="Load the chosen scenario and play its waypoints and plane motion under play/pause")  # fmt: skip
        with gui.add_folder("Replay", expand_by_default=False):
            sources = app.replay_sources()
            self.replay_source = gui.add_dropdown("Source", sources, initial_value=sources[0],
                                                  hint="What to replay: the last recording (as Download gives it), a qpctrl run "
                                                       "output folder app.py --replay DIR offered, or the file uploaded last")  # fmt: skip
            self.replay_upload = gui.add_upload_button("Upload trajectory.npz", mime_type=".npz",
                                                       hint=f"A qpctrl run trajectory.npz (at most {MAX_UPLOAD_BYTES / 2**20:g} MiB) "
                                                            "of the robot in force, offered as a source")  # fmt: skip
            self.replay_open = gui.add_button_group("Replay", ("Start", "Leave"),
                                                    hint="Start: replay the source, paused at its start (live control paused where "
                                                         "it is). Leave: back to live control where it was, paused")  # fmt: skip
            self.replay_time = gui.add_slider("Replay time (s)", 0.0, 1.0, 0.01, 0.0, disabled=True,
                                              hint="The recording's time drawn: the recorded step nearest it")  # fmt: skip
            self.replay_play = gui.add_button_group("Playback", ("Play", "Step"),
                                                    hint="Play or pause the replay (from the start again once finished); one "
                                                         "recorded step on")  # fmt: skip
            self.replay_speed = gui.add_dropdown("Speed", list(SPEEDS), initial_value="1×",
                                                 hint="The replay's speed against wall time")  # fmt: skip
        world = app.session.world
        self._compliance_folder = gui.add_folder("Compliance (002)")
        with self._compliance_folder:
            self.design = gui.add_dropdown("Design", list(cm.DESIGN.values), initial_value=cm.DESIGN.values[0],
                                           hint="002's joint stiffness from the object's and the virtual object's desired compliances (Fig. 6), "
                                                "or from the object's alone (Fig. 7); a change restarts from the start posture, the force kept")  # fmt: skip
            lim, mom = cm.FORCE.high, cm.MOMENT.high
            self.force_fx = gui.add_slider("Force f_x (N)", -lim, lim, 0.01, 0.0,
                                           hint=f"The force on the object's centre along the base's x (±{lim:g} N)")  # fmt: skip
            self.force_fy = gui.add_slider("Force f_y (N)", -lim, lim, 0.01, 0.0,
                                           hint=f"The force on the object's centre along the base's y (±{lim:g} N)")  # fmt: skip
            self.force_mz = gui.add_slider("Moment m_z (N·m)", -mom, mom, 0.01, 0.0,
                                           hint=f"The moment on the object about the plane's normal (±{mom:g} N·m; the gizmo's turn, 0.01 N·m/°)")  # fmt: skip
            self.force_fz = gui.add_slider("Force f_z (N)", -lim, lim, 0.01, 0.0, visible=False,
                                           hint=f"The force on the object's centre along the base's z (±{lim:g} N)")  # fmt: skip
            self.gizmo_gain = gui.add_dropdown("Gizmo gain", list(cm.GAIN.values), initial_value=cm.GAIN.values[0],
                                               hint="The force per cm of the force gizmo's offset from the object's rest (0.2 N/cm: 1 N at 5 cm; 5 N/cm: 50 N at 10 cm)")  # fmt: skip
            self.force_buttons = gui.add_button_group("Force", ("Release", "Scenario's force"),
                                                      hint="Release: the force to zero (the object springs back). Scenario's force: the scenario's own")  # fmt: skip
            self.arrow_scale = gui.add_slider("Displacement arrows (×)", cm.ARROW_SCALE.low, cm.ARROW_SCALE.high, 1.0, 100.0,
                                              hint="The magnification of the object's (orange) and the virtual object's (green) displacement arrows")  # fmt: skip
        self._force_sliders = {"f_x": self.force_fx, "f_y": self.force_fy, "m_z": self.force_mz,
                               "f_z": self.force_fz}  # fmt: skip
        self._shown_force: np.ndarray | None = None
        self._task_folder = gui.add_folder("Task")
        with self._task_folder:
            self.mode = gui.add_dropdown("Task mode", list(world.modes), initial_value=world.mode,
                                         hint="The task: the modes this robot supports")  # fmt: skip
            target = app.session.target()
            self.target = gui.add_vector3("Target (m)", _three(target.translation, TARGET_DIGITS), step=0.001,
                                          hint=f"The object point's target, world axes, each {POSITION.low:g} to {POSITION.high:g} m. "
                                               "Type, then Enter, a click elsewhere or an arrow applies it; Esc restores")  # fmt: skip
            self.rpy = gui.add_vector3("Target roll, pitch, yaw (°)", _three(self._rpy(target.rotation), ANGLE_DIGITS), step=0.1,
                                       hint="6-D mode: the object's target orientation (fixed axes x, y, z; roll and yaw −180 to 180°, "
                                            "pitch −90 to 90°). Type, then Enter, a click elsewhere or an arrow applies it; Esc restores")  # fmt: skip
            self.normal = gui.add_vector3("Plane normal", (0.0, 0.0, 1.0), step=0.01,
                                          hint="Point on plane: the plane's normal, any length, not (0, 0, 0). "
                                               "Type, then Enter, a click elsewhere or an arrow applies it; Esc restores")  # fmt: skip
            self.plane_point = gui.add_vector3("Plane point (m)", _three(target.translation, TARGET_DIGITS), step=0.001,
                                               hint="Point on plane: a point the plane goes through (m). "
                                                    "Type, then Enter, a click elsewhere or an arrow applies it; Esc restores")  # fmt: skip
            s = world.settings
            self.weight = gui.add_slider("Task weight", WEIGHT_SLIDER.low, WEIGHT_SLIDER.high, 0.01, s.weight,
                                         hint=f"The task's weight in the QP's cost (soft tasks), {WEIGHT_SLIDER.low:g} to {WEIGHT_SLIDER.high:g}; "
                                              "a number typed in its box applies on Enter or a click elsewhere")  # fmt: skip
            self.gain = gui.add_slider("Task gain", GAIN_SLIDER.low, GAIN_SLIDER.high, 0.01, s.gain,
                                       hint=f"The fraction of the task error corrected per step, {GAIN_SLIDER.low:g} to {GAIN_SLIDER.high:g}; "
                                            "a number typed in its box applies on Enter or a click elsewhere")  # fmt: skip
            self.lm = gui.add_slider("Task LM damping", LM_SLIDER.low, LM_SLIDER.high, 0.01, s.lm_damping,
                                     hint=f"Levenberg-Marquardt damping μ = λ·‖e‖², λ {LM_SLIDER.low:g} to {LM_SLIDER.high:g}: a steady arm on a "
                                          "target out of reach; a number typed in its box applies on Enter or a click elsewhere")  # fmt: skip
        self._controller_folder = gui.add_folder("Controller")
        with self._controller_folder:
            options = solvers()
            self.solver = gui.add_dropdown("Solver", options, initial_value=s.solver if s.solver in options else options[0],
                                           hint="The QP backend of the controller")  # fmt: skip
            self.limits = gui.add_checkbox(
                "Joint limits", s.joint_limits, hint="Joint position limits as hard bounds"
            )
            self.velocity = gui.add_checkbox(
                "Velocity bounds", s.velocity_limits, hint="Joint velocity bounds as hard bounds"
            )
            self.null = gui.add_checkbox("Null-space joint-limit objective", s.null_space,
                                         hint="The joint-limit criterion Z of 000 §5.2 as a secondary cost")  # fmt: skip
            self.dynamics = gui.add_dropdown("Dynamics", list(DYNAMICS.values), initial_value=s.dynamics,
                                             hint="Off: the kinematic QP. Torque QP or computed torque: the closed chain simulated "
                                                  "(RK4, 1 ms) under that law's torques, a task-space PID (000 Fig. 10) within the "
                                                  "effort limits; restarts from the start")  # fmt: skip
            self.plant = gui.add_dropdown("Plant", list(PLANTS.values), initial_value=s.plant,
                                          hint="What the controller drives: ideal (its own model) or mujoco (a MuJoCo "
                                               "simulation of the same robot and object: servos, or motors under "
                                               "Dynamics; the state drawn is MuJoCo's, the squeeze an arrow at 2 cm "
                                               "per N); restarts from the start")  # fmt: skip
            self.passive_dynamics = gui.add_button(PASSIVE_GRASP_DYNAMICS, visible=False,
                                                   hint="This robot's motors cannot drive the object at this posture: simulate "
                                                        "000 §6's passive-grasp model instead (6-D pose mode, the scheme that holds "
                                                        "the object best from this start), the torque QP on, from the start")  # fmt: skip
            self.ghost = gui.add_checkbox("Ghost (pseudoinverse law)", False, hint=GHOST_HINT)
        self._stack_folder = gui.add_folder("Stack")
        with self._stack_folder:
            self.stack_table = gui.add_markdown("")
            self.stack_term = gui.add_dropdown("Stack term", [NO_TERM],
                                               hint="The term the fields below edit: a task or a constraint of the scenario's "
                                                    "stack (the object task is the Task folder's)")  # fmt: skip
            self.stack_priority = gui.add_dropdown("Term priority", ["hard", "soft"],
                                                   hint="Hard: an equality (a task) or a bound (a constraint) of the QP; soft: a "
                                                        "cost weighted by its weight. Among its kind's; applied at once, the run goes on")  # fmt: skip
            self.stack_weight = gui.add_number("Term weight", 1.0, min=WEIGHTS.low, max=WEIGHTS.high, step=0.001,
                                               hint=f"The term's weight in the QP's cost (a soft term's), {WEIGHTS.low:g} to "
                                                    f"{WEIGHTS.high:g}; Enter applies, the run goes on")  # fmt: skip
            self.stack_weight.precision = WEIGHT_DIGITS
            self.stack_on = gui.add_checkbox("Term on", True,
                                             hint="Untick: the term leaves the stack (its settings kept: tick it to bring it back)")  # fmt: skip
            self.stack_target = gui.add_markdown("", visible=False)
            self.stack_hold = gui.add_button_group(HOLD_GROUP, (HOLD_JOINTS,), visible=False,
                                                   hint="The chosen posture's target set to every one of its joints' values "
                                                        "now (it then holds the arms where they are); the run goes on")  # fmt: skip
            links = app.session.stack_links()
            self.stack_link = gui.add_dropdown("Half-space link", links or [NO_TERM],
                                               hint="The joint whose origin a half-space added with Add, Half-space keeps above "
                                                    "the horizontal plane 1 cm below where it is now")  # fmt: skip
            self.stack_add = gui.add_button_group("Add", (ADD_POSTURE, ADD_HALF_SPACE),
                                                  hint="Posture: a soft task (weight 1e-3) holding every joint at its value now. "
                                                       "Half-space: a hard constraint keeping the chosen link above a plane 1 cm "
                                                       "below it now. Each gets a fresh name")  # fmt: skip
        self._view_folder = gui.add_folder("View")
        with self._view_folder:
            self.camera = gui.add_button_group("Camera", (RESET_VIEW,),
                                               hint="The camera back to the scenario's framing: the robot and the target's gizmo in view")  # fmt: skip
            self.follow = gui.add_checkbox("Follow the object", False,
                                           hint="The camera moves with the held object, keeping it where it is in the view")  # fmt: skip
            self.speed = gui.add_slider("Speed (× real time)", SPEED.low, SPEED.high, 0.1, 1.0,
                                        hint="Simulated time per wall time: 0.5 runs the control loop's steps (a dynamic or compliance mode's "
                                             "simulation steps) at half speed, 2 at twice; 1 is real time at the loop's rate")  # fmt: skip
            with gui.add_folder("Layers", expand_by_default=False):
                self.layers = {
                    name: gui.add_checkbox(
                        f"Show {name}", name not in HIDDEN_LAYERS, hint=LAYER_HINTS[name]
                    )
                    for name in LAYERS
                }
        with gui.add_folder("Joints", expand_by_default=False):
            self.joints = gui.add_markdown("")
        self._plot_folder = gui.add_folder("Plot")
        with self._plot_folder:
            self.plot_choice = gui.add_dropdown("Plot", [ALL_JOINTS, *world.robot.joint_names], initial_value=ALL_JOINTS,
                                                hint="All joints' positions between their limits (0 and 1), or one joint in degrees (as the Joints table)")  # fmt: skip
        self.plot: Any = None
        self._history_t = np.zeros(0)
        self._history_q = np.zeros((0, world.robot.nq))
        self._history_d = np.zeros((0, 0))  # compliance mode: the displacements shown
        self._plot_key: tuple[Any, ...] | None = None
        self.refreshes = 0  #: refresh() calls so far
        self._stack_new: str | None = None  #: a term just added (the Stack folder selects it)
        self._wire()
        self.sync()

    def _value(self, handle: Any) -> Any:
        """A control's value, checked by its kind (a dropdown's one of its options, a checkbox's
        true or false): ValueError otherwise. In a client's input's callback, the value that client
        sent (:meth:`_input`)."""
        return gui_value(handle, self._input(handle))

    def _input(self, handle: Any) -> Any:
        """The value an input's callback acts on: in the callback of a client's input
        (:meth:`_listen`), the value the client last sent the control (the input filter's record,
        :meth:`qpctrl.ui.guard.ClientInputs.latest`), not the control's, which a sync in another
        thread may have overwritten before the callback ran; otherwise the control's."""
        heard = getattr(self._local, "heard", None)
        if heard is not None and heard is handle:
            return self.app.guard.inputs.latest(handle)
        return handle.value

    def _listen(self, handle: Any, fn: Callable[[Any], None]) -> None:
        """``handle.on_update(fn)``, with a client's input (viser's event names its client) acted
        on as the client last sent it (:meth:`_input`), one client input's callback at a time:
        viser runs the callbacks in a pool of threads, so two inputs in quick succession may run
        together and the first finish last; under the lock, whichever reads last reads the last
        value sent. (A control set by Python calls its callbacks in the setting thread, which may
        hold the panel's or the session's lock: those take no lock here.)"""

        def heard(event: Any) -> None:
            if getattr(event, "client_id", None) is None:  # (set by Python: at once, as set)
                fn(event)
                return
            with self._inputs_lock:  # (one at a time, each reading the last value sent)
                self._local.heard = handle
                try:
                    fn(event)
                finally:
                    self._local.heard = None

        handle.on_update(heard)

    @staticmethod
    def _rpy(R: np.ndarray) -> tuple[float, float, float]:
        r = np.degrees(pin.rpy.matrixToRpy(np.asarray(R)))
        return (float(r[0]), float(r[1]), float(r[2]))

    # -- actions ----------------------------------------------------------------------------------------
    def _run_button(self, option: str) -> None:
        app = self.app
        if option in ("Play", "Pause"):
            app.toggle_play()
        elif option == "Step":
            self._guard("Step", app.step_once)
        elif option == "Reset":
            self._guard("Reset", app.reset)
        else:  # (a button group's value is one of its options: the input filter sees to it)
            self._guard("Loop", lambda: self._value(self.run))

    def _wire(self) -> None:
        app = self.app
        self.run.on_click(lambda e: self._run_button(str(e.target.value)))
        self._listen(
            self.record,
            lambda _: self._guard(
                "Record", lambda: app.session.set_recording(self._value(self.record))
            ),
        )
        self.download.on_click(
            lambda e: self._guard(
                f"Download {e.target.value}",
                lambda: app.download(str(e.target.value).lower(), e.client),
            )
        )
        # (a number box: applied on Enter, a stepper's click or leaving it, as typed)
        self.fields.slider(self.record_limit, lambda texts, _: self._typed_slider(
            self.record_limit, texts, RECORD_LIMIT, app.session.set_recording_limit))  # fmt: skip
        self.replay_open.on_click(lambda e: self._replay_button(str(e.target.value)))
        self.replay_play.on_click(lambda e: self._replay_button(str(e.target.value)))
        self.replay_upload.on_upload(lambda e: self._uploaded(e.target))
        self._listen(self.replay_time,
            lambda _: self._guard("Replay time (s)", lambda: app.seek_replay(
                self._value(self.replay_time)))
        )  # fmt: skip
        self._listen(self.replay_speed,
            lambda _: self._guard("Speed", lambda: app.set_replay_speed(
                self._value(self.replay_speed)))
        )  # fmt: skip
        self.load.on_click(
            lambda e: (
                self._guard("Load scenario", lambda: app.load_entry(self.scenario.value))
                if e.target.value == LOAD
                else None
            )  # ("loading …": the load under way)
        )
        self._listen(
            self.mode,
            lambda _: self._guard("Task mode", lambda: app.set_mode(self._value(self.mode))),
        )
        # the vector fields: applied from their records only (their own updates are drafts)
        self._bind_vector(self.target, TARGET_DIGITS, self._typed_target)
        self._bind_vector(self.rpy, ANGLE_DIGITS, self._typed_rpy)
        self._bind_vector(self.normal, NORMAL_DIGITS, self._typed_normal)
        self._bind_vector(self.plane_point, TARGET_DIGITS, self._typed_plane_point)
        self._bind_slider(self.weight, "weight", WEIGHT_SLIDER)
        self._bind_slider(self.gain, "gain", GAIN_SLIDER)
        self._bind_slider(self.lm, "lm_damping", LM_SLIDER)
        self._listen(
            self.solver,
            lambda _: self._guard("Solver", lambda: app.configure(solver=self._value(self.solver))),
        )
        self._bind_flag(self.limits, "joint_limits")
        self._bind_flag(self.velocity, "velocity_limits")
        self._bind_flag(self.null, "null_space")
        self._listen(
            self.ghost,
            lambda _: self._guard("Ghost", lambda: app.session.set_ghost(self._value(self.ghost))),
        )
        self._listen(
            self.dynamics,
            lambda _: self._guard(
                "Dynamics", lambda: app.configure(dynamics=self._value(self.dynamics))
            ),
        )
        self._listen(
            self.plant,
            lambda _: self._guard("Plant", lambda: app.configure(plant=self._value(self.plant))),
        )
        self.passive_dynamics.on_click(
            lambda _: self._guard(PASSIVE_GRASP_DYNAMICS, app.passive_grasp_dynamics)
        )
        self._listen(self.plot_choice, lambda _: self._guard("Plot", self._plot_chosen))
        self._listen(
            self.stack_term,
            lambda _: self._guard("Stack term", lambda: self._value(self.stack_term)),
        )
        self._listen(self.stack_priority,
            lambda _: self._guard("Term priority", lambda: app.set_stack_term(
                self._stack_selected(), priority=self._value(self.stack_priority)))
        )  # fmt: skip
        self._listen(self.stack_on,
            lambda _: self._guard("Term on", lambda: app.set_stack_term(
                self._stack_selected(), on=self._value(self.stack_on)))
        )  # fmt: skip
        self.fields.slider(self.stack_weight, lambda texts, _: self._guard(
            "Term weight", lambda: self._typed_weight(texts[0])))  # fmt: skip
        self.stack_add.on_click(lambda e: self._stack_add(str(e.target.value)))
        self.stack_hold.on_click(lambda _: self._guard(f"{HOLD_GROUP}: {HOLD_JOINTS}", self._hold))
        self.camera.on_click(lambda e: self._guard("Camera", lambda: self._camera(e.target.value)))
        self._listen(
            self.follow,
            lambda _: self._guard(
                "Follow the object", lambda: app.set_follow(self._value(self.follow))
            ),
        )
        self._listen(
            self.speed,
            lambda _: self._guard(
                "Speed (× real time)", lambda: app.set_speed(self._input(self.speed))
            ),
        )
        self.fields.slider(self.speed, lambda texts, _: self._typed_slider(
            self.speed, texts, SPEED, app.set_speed))  # fmt: skip
        for name, handle in self.layers.items():
            self._bind_layer(name, handle)
        self._listen(
            self.design,
            lambda _: self._guard("Design", lambda: app.set_design(self._value(self.design))),
        )
        for name, slider in self._force_sliders.items():
            self._bind_force(slider, name)
        self.force_buttons.on_click(lambda e: self._force_button(str(e.target.value)))
        self._listen(
            self.gizmo_gain,
            lambda _: self._guard(
                "Gizmo gain", lambda: app.set_gizmo_gain(self._value(self.gizmo_gain))
            ),
        )
        self._listen(
            self.arrow_scale,
            lambda _: self._guard(
                "Displacement arrows (×)",
                lambda: app.set_arrow_scale(self._input(self.arrow_scale)),
            ),
        )
        self.fields.slider(self.arrow_scale, lambda texts, _: self._typed_slider(
            self.arrow_scale, texts, cm.ARROW_SCALE, self._typed_arrows))  # fmt: skip
        guard = getattr(app, "guard", None)
        if guard is not None:  # (the input filter asks the fields about their updates)
            guard.inputs.channel = self.fields
        self.fields.start()
        self._bind_key("Play / pause", "space", app.toggle_play)
        self._bind_key("Step", "S", app.step_once)
        self._bind_key("Reset", "R", app.reset)
        self._bind_key("Help", "H", self.toggle_help)

    # -- recording and replay ------------------------------------------------------------------------
    def _replay_button(self, option: str) -> None:
        app = self.app
        if option == "Start":
            self._guard("Replay Start", lambda: app.start_replay(self._value(self.replay_source)))
        elif option == "Leave":
            self._guard("Replay Leave", app.leave_replay)
        elif option in ("Play", "Pause"):
            self._guard(f"Replay {option}", lambda: app.play_replay(option == "Play"))
        elif option == "Step":
            self._guard("Replay Step", app.step_once)
        else:  # (a button group's value is one of its options: the input filter sees to it)
            self._guard("Replay", lambda: self._value(self.replay_open))

    def _uploaded(self, handle: Any) -> None:
        file = handle.value
        self._guard(
            "Upload trajectory.npz",
            lambda: self.app.upload_replay(str(file.name), bytes(file.content)),
        )

    def select_replay_source(self, source: str) -> None:
        """The Source dropdown shows ``source`` (one of the app's replay sources)."""
        with self._programmatic():
            self._sync_replay()
            if source in self.replay_source.options:
                self.replay_source.value = source

    def _sync_replay(self) -> None:
        """The Record box and limit, and the Replay folder, as in force (under _programmatic)."""
        app, session = self.app, self.app.session
        self._put(self.record, session.recording)
        limit = session.record_limit
        if self._due(self.record_limit, limit) and self.record_limit.value != limit:
            self.fields.show(self.record_limit, limit)  # (a typed field: not where it is focused)
        sources = app.replay_sources()
        if list(self.replay_source.options) != sources:
            chosen = self.replay_source.value
            self.replay_source.options = sources
            self.replay_source.value = chosen if chosen in sources else sources[0]
        speed = f"{app.replay_speed:g}×"
        if speed in SPEEDS:
            self._put(self.replay_speed, speed)
        player = app.player
        self.replay_time.disabled = player is None  # (viser's button groups cannot be disabled)
        if player is None:
            return
        traj = player.traj
        step = float(np.median(np.diff(traj.t))) if traj.steps > 1 else 0.01
        span = (traj.start, max(traj.end, traj.start + step), step)
        if (self.replay_time.min, self.replay_time.max, self.replay_time.step) != span:
            self.replay_time.min, self.replay_time.max, self.replay_time.step = span
        self._put(self.replay_time, round(min(max(player.time, span[0]), span[1]), 6))
        options = ("Pause" if player.playing else "Play", "Step")
        if tuple(self.replay_play.options) != options:
            self.replay_play.options = options

    def _refresh_replay(self) -> None:
        """While replaying: the replay's readouts, the recorded row in the joint table, the
        replay's time on the scrubber, and its q in the plot."""
        player = self.app.player
        if player is None:
            return
        frame = player.frame()
        rows = [("replay", player.headline(frame)), *player.readout_rows(frame)[1:]]
        self._set(self.readouts, READOUTS_HEAD + "\n".join(
            f"| {_label(k)} | {_tabular(v)} |" for k, v in rows))  # fmt: skip
        texts = self.app.session.messages.texts()
        self._set(self.messages, "\n\n".join(f"**{m}**" if i == 0 else m for i, m in enumerate(texts))
                  if texts else "*no messages*")  # fmt: skip
        self._set(self.joints, self._joints_text(player.joint_rows(frame)))
        with self._programmatic():
            self._sync_replay()
        self._sample(frame.time, frame.q)

    def _bind_layer(self, name: str, handle: Any) -> None:
        self._listen(
            handle,
            lambda _: self._guard(
                handle.label, lambda: self.app.set_layer(name, self._value(handle))
            ),
        )

    def show_loading(self, entry: str) -> None:
        """The Load button says a scenario is loading (``entry``; "" when done: Load again)."""
        options = (f"Loading {shorten_text(entry)} …",) if entry else (LOAD,)
        if tuple(self.load.options) != options:
            self.load.options = options

    def _camera(self, option: Any) -> None:
        if option != RESET_VIEW:  # (a button group's value is one of its options)
            self._value(self.camera)
        self.app.reset_camera()

    def _bind_slider(self, handle: Any, key: str, rng: Any) -> None:
        """A setting's slider: its track applies as it moves, its number box when typed."""
        self._listen(handle, lambda _: self._slider(handle, key, rng))
        self.fields.slider(handle, lambda texts, _: self._typed_slider(
            handle, texts, rng, lambda v: self.app.configure(**{key: v})))  # fmt: skip

    def _bind_vector(self, handle: Any, digits: int, apply: Callable[[Typed], None]) -> None:
        """A vector field: its texts checked and applied (``apply``) on Enter, a stepper's click
        or leaving it, a refusal said and the field restored (:mod:`qpctrl.ui.fields`)."""
        label = str(handle.label)

        def commit(texts: tuple[str, ...], edited: tuple[bool, ...]) -> None:
            typed = Typed(texts, edited, tuple(float(v) for v in handle.value))
            self._guard(label, lambda: apply(typed))

        self.fields.vector(handle, digits, commit)

    def _bind_force(self, handle: Any, name: str) -> None:
        rng = cm.MOMENT if name == "m_z" else cm.FORCE
        self._listen(handle, lambda _: self._slider(handle, name, rng, force=True))
        self.fields.slider(handle, lambda texts, _: self._typed_slider(
            handle, texts, rng, lambda v: self.app.set_force_component(name, v)))  # fmt: skip

    def _force_button(self, option: str) -> None:
        if option == "Release":
            self._guard("Release", self.app.release)
        elif option == "Scenario's force":
            self._guard(option, self.app.scenario_force)
        else:  # (a button group's value is one of its options: the input filter sees to it)
            self._guard("Force", lambda: self._value(self.force_buttons))

    def _bind_flag(self, handle: Any, key: str) -> None:
        self._listen(
            handle,
            lambda _: self._guard(
                handle.label, lambda: self.app.configure(**{key: self._value(handle)})
            ),
        )

    def _bind_key(self, label: str, key: Any, fn: Callable[[], Any]) -> None:
        command = self.server.gui.add_command(label, hotkey=key, description=f"key {key}")
        command.on_trigger(lambda _: self._guard(label, fn))

    @property
    def _updating(self) -> bool:
        """This thread is writing the panel's values: their callbacks (which viser calls at once,
        in the assigning thread) are echoes, not a user's input; other threads' inputs go on."""
        return bool(getattr(self._local, "updating", False))

    def toggle_help(self) -> None:
        self.help.visible = not self.help.visible

    def _guard(self, label: str, fn: Callable[[], Any]) -> None:
        """Run an action from a control; a refused input leaves everything as it was, says why,
        and the panel shows the values in force again."""
        if self._updating:
            return
        refused = False
        try:
            fn()
        except Exception as exc:  # the user's input, refused: the loop goes on
            self.app.session.messages.post("event.refused", "error", f"refused ({label}): {exc}")
            refused = True
        self._local.forced = refused  # (a refusal's sync shows every value in force: see _put)
        try:
            self.sync()
        finally:
            self._local.forced = False

    def _slider(self, handle: Any, key: str, rng: Any, force: bool = False) -> None:
        """A slider's value as its track (or Python) set it: applied, clamped to its range (said);
        a non-number refused. (Its number box's typed text: :meth:`_typed_slider`.)"""
        if self._updating:
            return
        value = self._input(handle)
        v = (
            float(value)
            if isinstance(value, int | float) and not isinstance(value, bool)
            else math.nan
        )
        if not math.isfinite(v):
            self.app.session.messages.post(
                "event.refused", "error", f"refused ({handle.label}): {value} is not a finite "
                f"number; expected a number {range_words(rng.low, rng.high)}")  # fmt: skip
            self.sync()
            return
        clamped = min(max(v, rng.low), rng.high)
        if clamped != v:
            self.app.session.messages.post(
                "event.clamped", "info", f"{handle.label}: {v:g} is outside the slider's range, "
                f"{range_words(rng.low, rng.high)}: {clamped:g} applied")  # fmt: skip
        if force:  # a component of the compliance mode's force
            self._guard(handle.label, lambda: self.app.set_force_component(key, clamped))
            return
        self._guard(handle.label, lambda: self.app.configure(**{key: clamped}))

    def _typed_slider(
        self, handle: Any, texts: tuple[str, ...], rng: Any, apply: Callable[[float], object]
    ) -> None:
        """A slider's number box as typed: a number within the slider's range, applied; refused
        (said, the box restored) otherwise."""
        unit = "" if rng.unit in ("", "×") or rng.unit.startswith("1/") else rng.unit
        self._guard(str(handle.label), lambda: apply(
            parse_number(texts[0], "", rng.low, rng.high, unit)))  # fmt: skip

    def _typed_arrows(self, value: float) -> None:
        self.app.set_arrow_scale(value)
        with self._programmatic():
            self.fields.show(self.arrow_scale, value)

    @staticmethod
    def _numbers(
        typed: Typed, in_force: Any, ranges: Any, unit: str, names: Any = ("x", "y", "z")
    ) -> np.ndarray:
        """A vector field's three texts as numbers: each box typed into (or stepped) as typed,
        within its (low, high), else ValueError naming the component, the text as typed and the
        range in words; a box not touched is the value in force itself (``in_force``: not its
        rounded display, nor a value a focused field was not shown)."""
        out = np.array(in_force, dtype=float)
        for i, (text, name, (lo, hi)) in enumerate(zip(typed.texts, names, ranges, strict=True)):
            if typed.edited[i]:
                out[i] = parse_number(text, name, lo, hi, unit)
        return out

    def _typed_target(self, typed: Typed) -> None:
        """Target (m): the goal's position (its rotation kept)."""
        in_force = self.app.session.target().translation
        p = self._numbers(typed, in_force, [(POSITION.low, POSITION.high)] * 3, "m")
        self.app.set_goal(p, None, source="the target")

    def _typed_rpy(self, typed: Typed) -> None:
        """Target roll, pitch, yaw (°): the goal's rotation (6-D mode), at the target in force."""
        if not self.app.session.world.pose:
            raise ValueError("the orientation is a 6-D mode's; this mode targets a point")
        target = self.app.session.target()
        rpy = self._numbers(typed, self._rpy(target.rotation), RPY_RANGES, "°",
                            ("roll", "pitch", "yaw"))  # fmt: skip
        R = pin.rpy.rpyToMatrix(*np.radians(rpy))
        self.app.set_goal(np.array(target.translation), R, source="the orientation")

    def _typed_normal(self, typed: Typed) -> None:
        """Plane normal: the plane's normal (any length, not zero), through the point in force."""
        target = self.app.session.target()
        n = self._numbers(typed, target.rotation[:, 2], [(-NORMAL_MAX, NORMAL_MAX)] * 3, "")
        if not np.abs(n).max() > 1e-9:
            shown = ", ".join(t.strip() or "nothing" for t in typed.texts)
            raise ValueError(
                f"({shown}) has no direction; expected three numbers not all zero (any length, "
                f"each from −{NORMAL_MAX:g} to {NORMAL_MAX:g}); the plane is unchanged"
            )
        self.app.set_plane(n, np.array(target.translation), source="the plane")

    def _typed_plane_point(self, typed: Typed) -> None:
        """Plane point (m): a point the plane goes through, its normal in force."""
        target = self.app.session.target()
        p = self._numbers(typed, target.translation, [(POSITION.low, POSITION.high)] * 3, "m")
        self.app.set_plane(np.array(target.rotation[:, 2]), p, source="the plane")

    # -- showing the session ------------------------------------------------------------------------------
    @contextlib.contextmanager
    def _programmatic(self) -> Iterator[None]:
        """Controls set by the panel itself (under its lock): their callbacks know it and do not
        echo the values back to the session."""
        with self._lock:
            self._local.updating = True
            try:
                yield
            finally:
                self._local.updating = False

    def _put(self, handle: Any, value: Any) -> None:
        """Show ``value``, the value in force, in a control (under :meth:`_programmatic`): always
        in the sync after a refused input (:meth:`_guard`'s, which shows what is in force again);
        in any other sync (the loop's, an accepted action's, another tab's) only when the value in
        force changed since this panel last showed it. A sync running in another thread therefore
        never overwrites what a user has just put in a control before viser has handed it to its
        callback (which reads the control's value): seen under load, a Record box unticked in the
        page ticked again by the loop's sync and the recording going on, and a Record box ticked
        right after a typed limit's Enter unticked by that Enter's sync, and a replay time typed
        into the scrubber's box put back to the player's time by the readouts' sync."""
        if self._due(handle, value) and handle.value != value:
            handle.value = value

    def _due(self, handle: Any, value: Any) -> bool:
        """Whether a sync shows ``value`` in ``handle`` (:meth:`_put`'s rule: after a refusal, or
        when the value in force changed since this panel last showed it), noting it shown."""
        key = id(handle)
        due = getattr(self._local, "forced", False) or self._shown.get(key, _UNSHOWN) != value
        self._shown[key] = value
        return bool(due)

    def sync(self) -> None:
        """Every control shows what is in force (after any action, refused or not)."""
        session = self.app.session
        with self._programmatic():
            world = session.world
            s = world.settings
            if list(self.mode.options) != list(world.modes):
                self.mode.options = list(world.modes)
            self._put(self.mode, world.mode)
            self._put(self.scenario, open_entry(self.app))  # (a choice not loaded yet: kept)
            if s.solver in self.solver.options:
                self._put(self.solver, s.solver)
            self._put(self.limits, s.joint_limits)
            self._put(self.velocity, s.velocity_limits)
            self._put(self.null, s.null_space)
            for slider, v in (
                (self.weight, s.weight),
                (self.gain, s.gain),
                (self.lm, s.lm_damping),
            ):
                self.fields.show(slider, v)
            self._put(self.ghost, session.ghost_on)
            why = session.ghost_unavailable(world)  # (dynamics: the law is kinematic)
            self.ghost.disabled = bool(why)
            self.ghost.hint = f"Off here: {why}" if why else GHOST_HINT
            self._put(self.follow, self.app.scene.follow)
            self.fields.show(self.speed, session.speed)
            for name, handle in self.layers.items():
                self._put(handle, self.app.scene.layers[name])
            self._put(self.dynamics, s.dynamics)
            self._put(self.plant, s.plant)
            self.passive_dynamics.visible = bool(session.passive_grasp_offer())
            self._sync_replay()  # (the Record box, its limit, the Replay folder)
            run = ("Pause" if session.playing else "Play", "Step", "Reset")
            if tuple(self.run.options) != run:
                self.run.options = run
            self.rpy.visible = world.pose
            self.target.visible = not world.plane
            self.normal.visible = self.plane_point.visible = world.plane
            names = self._plot_options()
            if list(self.plot_choice.options) != names:
                self.plot_choice.options = names
                self.plot_choice.value = names[0]
            self._show_target()
            self._show_mode()
            self._sync_stack()

    def _plot_options(self) -> list[str]:
        world = self.app.session.world
        first = [DISPLACEMENTS] if world.compliance is not None else []
        return [*first, ALL_JOINTS, *world.robot.joint_names]

    def _show_mode(self) -> None:
        """The folders and controls of the mode in force (compliance or a task mode)."""
        sim = self.app.session.world.compliance
        on = sim is not None
        self._compliance_folder.visible = on
        self._task_folder.visible = self._controller_folder.visible = not on
        self._stack_folder.visible = not on
        self.record.visible = self.download.visible = not on
        text = HELP_COMPLIANCE if on else HELP
        if self.help.content != text:
            self.help.content = text
        if sim is None:
            return
        self._put(self.design, sim.label)
        self._put(self.gizmo_gain, sim.gain)
        self.force_mz.visible = sim.space == "plane"
        self.force_fz.visible = sim.space != "plane"
        self._show_force(force=True)

    def _show_force(self, force: bool = False) -> None:
        """The force in force in its fields (sent only when it changed; never into a box a tab
        has focused: :meth:`Fields.show`), under _updating."""
        sim = self.app.session.world.compliance
        if sim is None:
            return
        f = sim.force
        if not force and self._shown_force is not None and np.array_equal(f, self._shown_force):
            return
        self._shown_force = f
        for (name, _), v in zip(cm.FORCES[sim.space], f, strict=True):
            self.fields.show(self._force_sliders[name], round(float(v), 2))

    def _show_target(self) -> None:
        """The target in force in the vector fields, as they show it (rounded to their decimals):
        sent when that changed, never into a field a tab has focused (:meth:`Fields.show`), under
        _updating."""
        target = self.app.session.target()
        p = _three(target.translation, TARGET_DIGITS)
        show = self.fields.show
        show(self.target, p)
        show(self.plane_point, p)
        if self.app.session.world.pose:
            show(self.rpy, _three(self._rpy(target.rotation), ANGLE_DIGITS))
        if self.app.session.world.plane:
            show(self.normal, _three(target.rotation[:, 2], NORMAL_DIGITS))

    def refresh(self, t: float, q: np.ndarray) -> None:
        """The readouts, the messages, the joint table and the plot (from the loop, ~10 Hz)."""
        session = self.app.session
        self.refreshes += 1
        if self.app.player is not None:  # replaying (the Replay folder)
            self._refresh_replay()
            return
        with self._programmatic():  # (stopped at its limit: unticked in every tab)
            self._put(self.record, session.recording)
        if session.world.compliance is not None:
            self._refresh_compliance()
            return
        r = session.readouts()
        self._set(self.readouts, self._readouts_text(r))
        self._set(self.messages, self._messages_text(r))
        self._set(self.joints, self._joints_text())
        self._set(self.stack_table, self._stack_text(session.stack_rows()))
        with self._programmatic():  # (the scenario's moving target too: a focused field is not)
            self._show_target()
        self._sample(t, q)

    def _refresh_compliance(self) -> None:
        session = self.app.session
        c = session.compliance_readouts()
        self._set(self.readouts, self._compliance_text(c))
        self._set(self.messages, self._messages_text(c))
        self._set(self.joints, self._joints_text())
        with self._programmatic():
            self._show_force()
        shown = [*c.object] + [x for v in c.virtual for x in v[1:]]
        self._sample(c.time_s, np.array(c.q), np.array(shown))

    @staticmethod
    def _compliance_text(c: ComplianceReadouts) -> str:
        """The compliance mode's readouts table (first row: the status)."""
        f = c.force
        if c.space == "plane":
            force = (f"({f[0]:+.3f}, {f[1]:+.3f}) N, m_z {f[2]:+.3f} N·m "
                     f"(‖f‖ {math.hypot(f[0], f[1]):.3f} N, {c.force_source})")  # fmt: skip
            gain = f"{c.gain} of offset, {cm.MOMENT_GAIN * math.pi / 180:g} N·m/° of turn"
        else:
            force = f"({f[0]:+.3f}, {f[1]:+.3f}, {f[2]:+.3f}) N (‖f‖ {math.sqrt(sum(x * x for x in f)):.3f} N, {c.force_source})"
            gain = f"{c.gain} of offset"

        def shown(values: tuple[float, ...], suffix: str = "") -> str:
            return ", ".join(
                f"{n}{suffix} {_fmt(v, '+.4f', u)}"
                for (n, u, _), v in zip(c.shown, values, strict=True)
            )

        status = c.status if not c.diverged else _red(c.status)
        rows = [
            ("status", status),
            ("design", f"{c.design}: {c.title}"),
            ("force" if c.space != "plane" else "force, moment", force),
            ("gizmo gain", gain),
            ("object displacement", shown(c.object) + " (base axes)"),
        ]
        for name, *values in c.virtual:
            rows.append((f"virtual object ({name})", shown(tuple(values), "_vo") +
                         (" (its link's frame: x along the link)" if c.space == "plane" else " (its frame)")))  # fmt: skip
        single = len(c.virtual) == 1
        for name, wall, mm in c.clearance:
            key = f"clearance to the {wall}" if single else f"clearance {name} to the {wall}"
            value = _fmt(mm, "+.3f", "mm")
            rows.append((key, _red(f"{value}: collision (inside)") if mm < 0 else value))
        speed = _fmt(c.real_time, ".2f", "× real time")
        rows += [
            ("time", f"{c.time_s:.3f} s simulated, {'playing' if c.playing else 'paused'}"),
            ("simulation speed", f"{speed} ({c.substeps} RK4 steps of {c.dt * 1e3:g} ms a tick)"),
            (
                "step time (avg 0.5 s)",
                _fmt(c.step_us, ".1f", "µs") + " (002's PD and one RK4 step)",
            ),
            ("closure error", _fmt(c.closure_um, ".3g", "µm")),
        ]
        return "| | |\n|:--|:--|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)

    # -- the Stack folder -----------------------------------------------------------------------------------
    def _stack_selected(self) -> str:
        """The term the Stack folder's fields edit (the dropdown's value, checked)."""
        name = self._value(self.stack_term)
        if name == NO_TERM:
            raise ValueError("Stack term: the stack is the object task alone (Add gives it terms)")
        return str(name)

    def _typed_weight(self, text: str) -> None:
        """Term weight as typed: a number within :data:`~qpctrl.checks.WEIGHTS`, applied to the
        selected term; refused (said, the box restored) otherwise."""
        name = self._stack_selected()
        weight = parse_number(text, f"{name}.weight", WEIGHTS.low, WEIGHTS.high)
        self.app.set_stack_term(name, weight=weight)

    def _hold(self) -> None:
        """Posture: hold the joints now: the chosen term's joints target set to q now."""
        self._value(self.stack_hold)
        stack_ui.hold_joints(self.app.session, self._stack_selected())

    def _stack_add(self, option: str) -> None:
        """The Add buttons: a posture, or a half-space on the chosen link; the new term selected."""
        app = self.app

        def add() -> None:
            if option == ADD_POSTURE:
                name = app.add_posture()
            elif option == ADD_HALF_SPACE:
                name = app.add_half_space(self._value(self.stack_link))
            else:  # (a button group's value is one of its options: the input filter sees to it)
                self._value(self.stack_add)
                return
            self._stack_new = name  # (selected by the sync that follows)

        self._guard(f"Add {option}", add)

    def _sync_stack(self) -> None:
        """The Stack folder's fields show the selected term in force (a term just added: that
        one); the editor hidden when the stack is the object task alone (in :meth:`sync`)."""
        select, self._stack_new = self._stack_new, None
        session = self.app.session
        every = session.stack_rows()
        self._set(self.stack_table, self._stack_text(every))
        rows = [r for r in every if not r.object_task]
        names = [r.name for r in rows] or [NO_TERM]
        if list(self.stack_term.options) != names:
            self.stack_term.options = names
        if select in names:
            self.stack_term.value = select
        elif self.stack_term.value not in names:
            self.stack_term.value = names[0]
        links = session.stack_links() or [NO_TERM]
        if list(self.stack_link.options) != links:
            self.stack_link.options = links
        row = next((r for r in rows if r.name == self.stack_term.value), None)
        editing = row is not None
        for handle in (self.stack_term, self.stack_priority, self.stack_weight, self.stack_on):
            handle.visible = editing
        joints = stack_ui.joint_target(session, row.name) if row is not None else None
        self.stack_target.visible = self.stack_hold.visible = joints is not None
        if joints is not None:
            self._set(self.stack_target, self._joints_target_text(joints))
        if row is None:
            return
        if list(self.stack_priority.options) != list(row.priorities):
            self.stack_priority.options = list(row.priorities)
        self._put(self.stack_priority, row.priority)
        self.fields.show(self.stack_weight, row.weight)
        self._put(self.stack_on, row.on)

    @staticmethod
    def _joints_target_text(target: JointTarget) -> str:
        """A posture's target in words: how many joints it holds and the :data:`JOINTS_SHOWN`
        whose target is furthest from their start value, in degrees (as the Joints table)."""
        moved = np.abs(target.values - target.start)
        order = sorted(range(len(target.joints)), key=lambda i: -float(moved[i]))
        shown = ", ".join(
            f"{target.joints[i]} {math.degrees(float(target.values[i])):+.1f}°"
            for i in order[:JOINTS_SHOWN]
        )
        more = len(order) - JOINTS_SHOWN
        rest = f", and {more} more" if more > 0 else ""
        count = len(target.joints)
        return f"**{target.name}** holds {count} joint{'s' if count != 1 else ''}: {shown}{rest}"

    @staticmethod
    def _stack_text(rows: list[StackRow]) -> str:
        """The Stack folder's table: per term its name, role (task or constraint), kind,
        priority, weight, on/off and its current error with its unit (a half-space's distance to
        its plane, mm: red when past it)."""
        lines = []
        for r in rows:
            error = "–" if r.error is None else f"{r.error:.3g} {r.unit}".rstrip()
            if r.unit == "mm" and r.error is not None:
                error = f"{r.error:+.3g} mm" if r.error >= 0.0 else _red(f"{r.error:+.3g} mm")
            on = "object task" if r.object_task else ("on" if r.on else "off")
            cells = (r.name, r.role, r.kind, r.priority, f"{r.weight:g}", on, error)
            lines.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
        return STACK_HEAD + "\n".join(lines)

    def _set(self, handle: Any, text: str) -> None:
        if self._texts.get(id(handle)) != text:
            self._texts[id(handle)] = text
            handle.content = text

    @staticmethod
    def _readouts_text(r: Readouts) -> str:
        """The readouts table: the same rows in every state (a row with nothing to show says so),
        its labels' column of a fixed width and its numbers in tabular (fixed-width) figures, so
        that the table keeps its layout as the values change (angles in degrees throughout)."""
        err = _fmt(r.target_error_mm, ".3g", "mm")
        if r.target_error_deg is not None:
            err += f" · {r.target_error_deg:.3g}°"
        arms = " · ".join(
            f"{v:.3g} ({k.removeprefix('limb_')})"
            for k, v in r.sigma.items()
            if k.startswith("limb_")
        )
        following = {"scenario": "on the scenario's waypoints", "target": "on your target",
                     "start": "at the start"}[r.following]  # fmt: skip
        if r.finished:
            following = "<b>scenario finished</b>"
        closure_deg = None if r.closure_rad is None else math.degrees(r.closure_rad)
        if r.ghost:
            ghost = r.ghost.replace("|", "/")
            if ": stopped at " in ghost:
                ghost = _red(ghost)
        elif r.ghost_unavailable:
            ghost = f"off: {r.ghost_unavailable}"
        else:
            ghost = "off (Controller: Ghost)"
        rows = [
            ("status", r.status.replace("|", "/")),
            ("object to target", err),
            ("target", "(" + ", ".join(f"{v:+.4f}" for v in r.target_m) + ") m"),
            (
                "closure error",
                f"{_fmt(r.closure_um, '.3g', 'µm')} · {_fmt(closure_deg, '.2g', '°')}",
            ),
            (
                "step time (avg 0.5 s)",
                _fmt(r.step_us, ".1f", "µs")
                + (f", {r.implementation} step" if r.implementation else ""),
            ),
            ("solver's own solve", _fmt(r.solve_us, ".1f", "µs")),
            ("control rate", _fmt(r.rate_hz, ".1f", "Hz")),
            ("smallest limit margin", f"{_fmt(r.margin_deg, '.2f', '°')} ({r.margin_joint})"),
            ("σ_min of each arm", arms or "–"),
            ("σ_min of the task", _fmt(r.sigma.get("task"), ".3g", "")),
            ("time", f"{r.time_s:.2f} s, {'playing' if r.playing else 'paused'}, {following}"),
            ("speed", f"{r.speed:.1f}× real time"),
            (
                "dynamics",
                f"{r.law}: the chain simulated under its torques"
                if r.law
                else "off: the kinematic QP",
            ),
            ("torques / effort limits", _torques_text(r.torques) if r.law else "–"),
            ("recording", f"{r.recording} steps" if r.recording else "none"),
            ("ghost", ghost),
            *((k, v.replace("|", "/")) for k, v in r.plant),
        ]
        return READOUTS_HEAD + "\n".join(f"| {_label(k)} | {_tabular(v)} |" for k, v in rows)

    @staticmethod
    def _messages_text(r: Readouts | ComplianceReadouts) -> str:
        if not r.messages:
            return "*no messages*"
        return "\n\n".join(f"**{m}**" if i == 0 else m for i, m in enumerate(r.messages))

    def _joints_text(self, recorded: list[JointRow] | None = None) -> str:
        """The joint table: the session's joints, or ``recorded`` (a replay's recorded row)."""
        joints = self.app.session.joint_rows() if recorded is None else recorded
        dynamic = any(j.effort is not None for j in joints)
        pd = not dynamic and any(j.tau is not None for j in joints)  # compliance mode: 002's PD
        extra = " τ (N·m) | τ_max (N·m) |" if dynamic else " τ (N·m) |" if pd else ""
        rows = [
            "| joint | q (°) | q̇ (°/s) | lower (°) | upper (°) | margin (°) |" + extra,
            "|:--|--:|--:|--:|--:|--:|" + ("--:|--:|" if dynamic else "--:|" if pd else ""),
        ]
        for j in joints:
            cells = [j.name] + [  # (a continuous joint has no limit: "none")
                f"{math.degrees(v):.2f}" if math.isfinite(v) else "none"
                for v in (j.q, j.qdot, j.lower, j.upper, j.margin)
            ]
            if dynamic:
                cells += [f"{v:.3f}" if v is not None else "–" for v in (j.tau, j.effort)]
            elif pd:
                cells.append(f"{j.tau:.4f}" if j.tau is not None else "–")
            if j.near:
                cells = [f'<span style="color:#d9480f"><b>{c}</b></span>' for c in cells]
            rows.append("| " + " | ".join(cells) + " |")
        return "\n".join(rows)

    # -- the plot ------------------------------------------------------------------------------------------
    def _sample(self, t: float, q: np.ndarray, shown: np.ndarray | None = None) -> None:
        """One sample of the plot's history: t, q and (compliance mode) the displacements shown."""
        with self._plot_lock:
            self._sample_locked(t, q, shown)

    def _sample_locked(self, t: float, q: np.ndarray, shown: np.ndarray | None) -> None:
        d = np.zeros(0) if shown is None else np.asarray(shown, dtype=float)
        restart = len(self._history_t) and (
            self._history_q.shape[1] != len(q) or self._history_d.shape[1] != len(d)
            or t < self._history_t[-1]  # a reset or a load: start again
        )  # fmt: skip
        if restart or not len(self._history_t):
            self._history_t, self._history_q = np.zeros(0), np.zeros((0, len(q)))
            self._history_d = np.zeros((0, len(d)))
        same = len(self._history_t) > 0 and _still(self._history_q[-1], q, self._history_d[-1], d)
        if len(self._history_t) and t == self._history_t[-1]:  # paused: the time stands still
            if same and self.plot is not None:
                return  # nothing new to send
            self._history_q[-1] = q  # (a step that changed nothing in time: a reset at t = 0)
            self._history_d[-1] = d
        elif (
            same
            and len(self._history_t) >= 2
            and _still(self._history_q[-2], q, self._history_d[-2], d)
            and self.plot is not None
        ):  # the state stands still as the time goes on: the flat end moves on, nothing is sent
            self._history_t[-1] = t  # (sent with the next change)
            return
        else:
            self._history_t = np.append(self._history_t, t)[-HISTORY:]
            self._history_q = np.vstack((self._history_q, q))[-HISTORY:]
            self._history_d = np.vstack((self._history_d, d))[-HISTORY:]
        world = self.app.session.world
        key = (self._choice(world), tuple(world.robot.joint_names))
        if key != self._plot_key or self.plot is None:
            self._rebuild_plot()
        if len(self._history_t) >= 2:
            self.plot.data = self._plot_data(None, world)

    def _plot_chosen(self) -> None:
        self._value(self.plot_choice)  # one of its options (else refused)
        self._rebuild_plot()

    def _rebuild_plot(self) -> None:
        """A new chart for the choice (only then: the data are updated in place)."""
        with self._plot_lock:
            self._rebuild_plot_locked()

    def _choice(self, world: Any) -> str:
        """The plot's choice for ``world``: all joints where the choice is not one of its own (a
        world swapped in before the panel's options follow)."""
        choice = str(self._input(self.plot_choice))
        if choice == DISPLACEMENTS and world.compliance is not None:
            return choice
        return choice if choice in world.robot.joint_names else ALL_JOINTS

    def _rebuild_plot_locked(self) -> None:
        world = self.app.session.world
        choice = self._choice(world)
        names = world.robot.joint_names
        sim = world.compliance
        if choice == DISPLACEMENTS and sim is not None:
            shown = cm.SHOWN[sim.space]
            series = [uplot.Series(label="t (s)")]
            labels = [f"object {n} ({u})" for n, u, _ in shown] + [
                f"{v} {n}_vo ({u})" for v in sim.virtual_names for n, u, _ in shown]  # fmt: skip
            for i, label in enumerate(labels):  # (the virtual objects' dashed)
                colour = PALETTE[i % 3]
                series.append(uplot.Series(label=label, stroke=colour, width=1.5, dash=(6.0, 3.0))
                              if i >= 3 else uplot.Series(label=label, stroke=colour, width=1.5))  # fmt: skip
            title, ylabel = "the object's and the virtual objects' displacements", "mm, mrad"
        elif choice == ALL_JOINTS:
            series = [uplot.Series(label="t (s)")]
            series += [
                uplot.Series(label=n, stroke=PALETTE[i % len(PALETTE)], width=1.5)
                for i, n in enumerate(names)
            ]
            series += [uplot.Series(label="lower limit", stroke="#868e96", dash=(6.0, 4.0)),
                       uplot.Series(label="upper limit", stroke="#868e96", dash=(6.0, 4.0))]  # fmt: skip
            title, ylabel = "joint positions between their limits", "normalised position"
        else:
            series = [uplot.Series(label="t (s)"), uplot.Series(label=f"{choice} (°)", stroke=PALETTE[0], width=1.5),
                      uplot.Series(label="lower limit", stroke="#e03131", dash=(6.0, 4.0)),
                      uplot.Series(label="upper limit", stroke="#e03131", dash=(6.0, 4.0))]  # fmt: skip
            title, ylabel = f"{choice} and its limits (°, as in the Joints table)", "°"
        data = self._plot_data(len(series), world)
        old = self.plot
        with self._plot_folder:  # (the new chart first: a failure leaves the old one in place)
            self.plot = self.server.gui.add_uplot(
                data=data,
                series=tuple(series),
                title=title,
                scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
                # (the y axis: room for its values and its label, never clipped at the left)
                axes=(
                    uplot.Axis(label="time (s)"),
                    uplot.Axis(label=ylabel, size=Y_AXIS_PX, labelSize=Y_LABEL_PX, labelGap=2.0),
                ),
                aspect=1.4,
            )
        self._plot_key = (choice, tuple(names))
        if old is not None:
            old.remove()

    def _plot_data(self, count: int | None = None, world: Any = None) -> tuple[np.ndarray, ...]:
        """The chart's series for ``world`` (None: the session's now) from the history (zeros
        where the history is another robot's: a world swapped in since the last sample)."""
        world = self.app.session.world if world is None else world
        t = self._history_t if len(self._history_t) >= 2 else np.zeros(2)
        qs = self._history_q if len(self._history_t) >= 2 else np.zeros((2, world.robot.nq))
        if qs.shape[1] != world.robot.nq:
            qs = np.zeros((len(t), world.robot.nq))
        lo, hi = world.robot.lower, world.robot.upper
        choice = self._choice(world)
        if choice == DISPLACEMENTS:
            width = 3 * (1 + len(world.compliance.virtual_names))
            ds = self._history_d if len(self._history_t) >= 2 else np.zeros((2, width))
            if ds.shape[1] != width:
                ds = np.zeros((len(t), width))
            out = (t, *ds.T)
        elif choice == ALL_JOINTS:
            # 0 at the lower limit, 1 at the upper; a continuous joint's angle over one turn
            limited = world.robot.limited
            lo = np.where(limited, lo, -math.pi)
            span = np.where(limited, np.where(hi > lo, hi - lo, 1.0), 2 * math.pi)
            turn = np.where(limited, qs, np.remainder(qs + math.pi, 2 * math.pi) - math.pi)
            normalised = (turn - lo) / span
            out = (t, *normalised.T, np.zeros_like(t), np.ones_like(t))
        else:
            j = world.robot.joint_names.index(choice)  # (in degrees, as the Joints table)
            deg = 180.0 / math.pi
            if world.robot.limited[j]:
                bounds = np.full_like(t, lo[j] * deg), np.full_like(t, hi[j] * deg)
            else:  # a continuous joint: no limit lines (they sit on its trace)
                bounds = qs[:, j] * deg, qs[:, j] * deg
            out = (t, qs[:, j] * deg, *bounds)
        assert count is None or len(out) == count
        return tuple(np.asarray(a, dtype=float) for a in out)
