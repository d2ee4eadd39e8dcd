"""Scenario files (TOML): the model, the start, the grasp, one task with its targets over time, the
controller's settings, the duration, the checks and the outputs.

A scenario file looks like this (every key but ``name``, ``model`` and ``[task]`` has a default)::

    name = "point_to_point"
    description = "000 Fig. 4-8: the object point moves to a point"
    model = "nao_t14"                 # a shipped model, or a table (below)
    duration = 3.0                    # s

    [initial]                         # joint values by name (rad); the grasp is taken here
    RShoulderPitch = 0.3

    [controller]
    solver = "daqp-direct"            # a name of qpctrl.control.available_solvers() ("reference": eq. 33-34)
    dt = 0.01
    damping = 1e-6
    joint_limits = true
    velocity_limits = true
    null_space = true                 # the joint-limit criterion Z of 000 §5.2
    null_space_gain = 0.05
    null_space_weight = 1e-3
    closure_gain = 1.0
    closure_corrections = 3           # Newton projections onto the closure on fast steps (0: off)
    on_conflict = "raise"             # or "soften"
    singularity_barrier = 0.0         # > 0: keep σ_min of each arm's Jacobian above this

    [task]
    type = "point_to_point"           # point_on_plane | point_to_point | object_pose
    priority = "soft"
    gain = 1.0
    weight = 1.0
    lm_damping = 0.0                  # Levenberg-Marquardt μ = lm_damping · weight · ‖e‖² (soft)

    [[task.waypoints]]                # offsets from the start (m); rotation as a rotation vector (rad)
    offset = [0.0, 0.03, 0.03]
    duration = 1.0
    hold = 1.5
    profile = "min_jerk"              # or "linear"

    [checks]
    target_tolerance = 1e-4           # final task error (m)
    closure_position = 1e-6           # m, every step
    closure_rotation = 1e-5           # rad, every step
    max_violations = 0                # steps that exceed a position or velocity limit
    reference_violates = false        # true: the pseudoinverse law must exceed a limit here

    [outputs]
    npz = true
    csv = true
    plots = true
    compare_reference = true          # also run "pseudo" and "joint limit motion" for the plots

``[model]`` as a table names a shipped model with its builder's options (``name = "nao_t14_passive_grasp"``,
``axis = "wrist"``) or any URDF robot::

    [model]
    urdf = "robots/talos_arms.urdf"   # relative to the scenario file, absolute, or package://...
    loop = ["gripper_left_base_link", "gripper_right_base_link"]   # the frames holding the object
    joints = ["arm_left_1_joint", "arm_left_2_joint"]   # optional: the joints kept; others locked
    passive = []                      # optional: unactuated joints
    [model.locked]                    # optional: values of locked joints (default 0)
    torso_1_joint = 0.0
    [model.object]                    # optional: the object point from the loop frames' midpoint
    offset = [0.0, 0.0, 0.0]          # m, base axes

``[initial]`` then gives the grasp configuration by joint name (joints not named: 0).

A point-on-plane waypoint gives the plane: ``normal`` and ``height`` (the plane's offset d = uᵀp₀ +
height, p₀ the object point at the start). Validation errors are :class:`ScenarioError` (a
ValueError) naming the field, the value and what was expected, with the closest valid key for a typo.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

TASK_TYPES = ("point_on_plane", "point_to_point", "object_pose")
PROFILES = ("min_jerk", "linear")


class ScenarioError(ValueError):
    """A bad scenario file or override; the message names the field."""


@dataclass(frozen=True)
class Waypoint:
    """One move of the task's target, then a hold. Fields used depend on the task type."""

    duration: float = 1.0
    hold: float = 0.0
    profile: str = "min_jerk"
    offset: tuple[float, ...] = (0.0, 0.0, 0.0)  #: m, from the start object point
    rotation: tuple[float, ...] = (
        0.0,
        0.0,
        0.0,
    )  #: rad, rotation vector from the start (object_pose)
    normal: tuple[float, ...] = (0.0, 0.0, 1.0)  #: plane normal (point_on_plane)
    height: float = 0.0  #: m, plane offset relative to the start point (point_on_plane)


@dataclass(frozen=True)
class TaskSpec:
    type: str = "point_to_point"
    priority: str = "soft"
    gain: float = 1.0
    weight: float = 1.0
    lm_damping: float = 0.0
    waypoints: tuple[Waypoint, ...] = ()


@dataclass(frozen=True)
class ControllerSpec:
    solver: str = "daqp-direct"
    dt: float = 0.01
    damping: float = 1e-6
    joint_limits: bool = True
    velocity_limits: bool = True
    null_space: bool = True
    null_space_gain: float = 0.05
    null_space_weight: float = 1e-3
    closure_gain: float = 1.0
    closure_corrections: int = 3
    on_conflict: str = "raise"
    singularity_barrier: float = 0.0  #: σ_min threshold of each arm's Jacobian; 0 = no barrier


@dataclass(frozen=True)
class ChecksSpec:
    target_tolerance: float = 1e-4
    closure_position: float = 1e-6
    closure_rotation: float = 1e-5
    max_violations: int = 0
    reference_violates: bool = False


@dataclass(frozen=True)
class OutputsSpec:
    npz: bool = True
    csv: bool = True
    plots: bool = True
    compare_reference: bool = True


@dataclass(frozen=True)
class UrdfSpec:
    """A URDF robot of a scenario: the file (``package://`` or a path, relative ones from the
    scenario file's folder ``base``), the loop frames, the joints kept (None: all but ``locked``),
    the locked joints' values, the object's offset from the loop frames' midpoint, passive joints."""

    path: str
    loop: tuple[str, str]
    joints: tuple[str, ...] | None = None
    locked: dict[str, float] = field(default_factory=dict)
    object_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    passive: tuple[str, ...] = ()
    base: str = ""


@dataclass(frozen=True)
class Scenario:
    name: str
    model: str  #: a shipped model's name, or a URDF robot's label (its file's stem)
    task: TaskSpec
    description: str = ""
    model_options: dict[str, Any] = field(default_factory=dict)
    urdf: UrdfSpec | None = None
    duration: float = 3.0
    initial: dict[str, float] = field(default_factory=dict)
    controller: ControllerSpec = ControllerSpec()
    checks: ChecksSpec = ChecksSpec()
    outputs: OutputsSpec = OutputsSpec()
    source: str = ""  #: where it was read from

    @property
    def steps(self) -> int:
        return math.ceil(self.duration / self.controller.dt - 1e-9)


_TOP_KEYS = (
    "name",
    "description",
    "model",
    "duration",
    "initial",
    "controller",
    "task",
    "checks",
    "outputs",
)
_MODEL_OPTIONS = ("name", "axis", "base_distance")
_URDF_KEYS = ("urdf", "loop", "joints", "locked", "object", "passive")


def shipped() -> list[str]:
    """Names of the scenario files shipped in ``qpctrl.scenarios``."""
    root = resources.files("qpctrl.scenarios")
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def find(name_or_path: str | Path) -> Path:
    """A scenario file by path, or by the name of a shipped one."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ScenarioError(f"scenario: no file {str(path)!r}")
        return path
    root = resources.files("qpctrl.scenarios")
    candidate = root.joinpath(f"{name_or_path}.toml")
    if not candidate.is_file():
        close = difflib.get_close_matches(str(name_or_path), shipped(), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ScenarioError(
            f"scenario: unknown scenario {str(name_or_path)!r}{hint}; shipped: {', '.join(shipped())}"
        )
    return Path(str(candidate))


def load(name_or_path: str | Path, sets: list[str] | None = None) -> Scenario:
    """Read, override (``--set key=value``, dotted keys) and validate a scenario."""
    path = find(name_or_path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    for item in sets or []:
        apply_set(data, item)
    return parse(data, source=str(path))


def apply_set(data: dict[str, Any], item: str) -> None:
    """Apply one ``key=value`` override; the value is read as TOML (a string if that fails)."""
    if "=" not in item:
        raise ScenarioError(f"--set: expected key=value, got {item!r}")
    key, raw = item.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    parts = key.split(".")
    node: Any = data
    for i, part in enumerate(parts[:-1]):
        if isinstance(node, list):
            node = _index(node, part, ".".join(parts[: i + 1]))
            continue
        node = node.setdefault(part, {})
        if not isinstance(node, (dict, list)):
            raise ScenarioError(f"--set {key}: {'.'.join(parts[: i + 1])!r} is not a table")
    if isinstance(node, list):
        node[_index_key(node, parts[-1], key)] = value
    else:
        node[parts[-1]] = value


def _index_key(node: list[Any], part: str, where: str) -> int:
    if not part.isdigit() or int(part) >= len(node):
        raise ScenarioError(f"--set {where}: expected an index below {len(node)}, got {part!r}")
    return int(part)


def _index(node: list[Any], part: str, where: str) -> Any:
    return node[_index_key(node, part, where)]


def _unknown(where: str, key: str, valid: tuple[str, ...] | list[str]) -> ScenarioError:
    close = difflib.get_close_matches(key, list(valid), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return ScenarioError(f"{where}: unknown key {key!r}{hint} (valid: {', '.join(valid)})")


def _typed(where: str, value: Any, kind: type, extra: str = "") -> Any:
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{where}: expected a number{extra}, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{where}: expected a finite number{extra}, got {value!r}")
        return float(value)
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where}: expected an integer{extra}, got {value!r}")
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: expected true or false, got {value!r}")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: expected a string{extra}, got {value!r}")
        return value
    raise TypeError(kind)  # pragma: no cover


def _vector(where: str, value: Any, n: int = 3) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        raise ScenarioError(f"{where}: expected a list of {n} numbers, got {value!r}")
    return tuple(_typed(f"{where}[{i}]", v, float) for i, v in enumerate(value))


def _section(where: str, data: Any, cls: type, positive: tuple[str, ...] = ()) -> Any:
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: expected a table, got {data!r}")
    names = tuple(f.name for f in fields(cls))
    kinds = {f.name: f.type for f in fields(cls)}
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key not in names:
            raise _unknown(where, key, names)
        kind = {"float": float, "int": int, "bool": bool, "str": str}[str(kinds[key])]
        values[key] = _typed(f"{where}.{key}", value, kind)
        if key in positive and values[key] <= 0:
            raise ScenarioError(f"{where}.{key}: expected a number > 0, got {value!r}")
    return cls(**values)


def parse(data: dict[str, Any], source: str = "") -> Scenario:
    """Validate a scenario read from TOML (see the module docstring for the keys)."""
    for key in data:
        if key not in _TOP_KEYS:
            raise _unknown("scenario", key, _TOP_KEYS)
    for key in ("name", "model", "task"):
        if key not in data:
            raise ScenarioError(f"scenario: missing required key {key!r}")
    name = _typed("name", data["name"], str)
    description = _typed("description", data.get("description", ""), str)
    model = data["model"]
    options: dict[str, Any] = {}
    urdf: UrdfSpec | None = None
    if isinstance(model, dict) and "urdf" in model:
        urdf = _urdf(model, source)
        model = Path(urdf.path.removeprefix("package://")).stem or "urdf"
    elif isinstance(model, dict):
        for key in model:
            if key not in _MODEL_OPTIONS:
                raise _unknown("model", key, (*_MODEL_OPTIONS, *_URDF_KEYS))
        if "name" not in model:
            raise ScenarioError(
                "model.name: missing (a shipped model, e.g. 'nao_t14'; or give urdf = \"path\")"
            )
        options = {k: v for k, v in model.items() if k != "name"}
        model = model["name"]
    model = _typed("model", model, str)
    from qpctrl.models import available

    if urdf is None and model not in available():
        close = difflib.get_close_matches(model, available(), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ScenarioError(
            f"model: unknown model {model!r}{hint} (shipped: {', '.join(available())}; any other "
            'robot: [model] urdf = "path")'
        )
    duration = _typed("duration", data.get("duration", 3.0), float)
    if duration <= 0:
        raise ScenarioError(f"duration: expected a number > 0 (s), got {duration!r}")
    initial_raw = data.get("initial", {})
    if not isinstance(initial_raw, dict):
        raise ScenarioError(f"initial: expected a table of joint values, got {initial_raw!r}")
    initial = {str(k): _typed(f"initial.{k}", v, float) for k, v in initial_raw.items()}
    controller = _section("controller", data.get("controller", {}), ControllerSpec, ("dt",))
    if controller.closure_corrections < 0:
        raise ScenarioError(
            f"controller.closure_corrections: expected an integer ≥ 0, got {controller.closure_corrections!r}"
        )
    if controller.on_conflict not in ("raise", "soften"):
        raise ScenarioError(
            f"controller.on_conflict: expected 'raise' or 'soften', got {controller.on_conflict!r}"
        )
    if duration / controller.dt > 1e7:
        raise ScenarioError(
            f"controller.dt: {controller.dt!r} s gives {duration / controller.dt:.3g} steps over "
            f"{duration} s; expected at most 1e7 steps"
        )
    checks = _section("checks", data.get("checks", {}), ChecksSpec)
    outputs = _section("outputs", data.get("outputs", {}), OutputsSpec)
    task = _task(data["task"])
    return Scenario(
        name=name,
        description=description,
        model=model,
        model_options=options,
        urdf=urdf,
        duration=duration,
        initial=initial,
        controller=controller,
        task=task,
        checks=checks,
        outputs=outputs,
        source=source,
    )


def _names(where: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ScenarioError(f"{where}: expected a list of names, got {value!r}")
    return tuple(value)


def _urdf(data: dict[str, Any], source: str) -> UrdfSpec:
    """The ``[model]`` table of a URDF robot."""
    for key in data:
        if key not in _URDF_KEYS:
            if key in _MODEL_OPTIONS:
                raise ScenarioError(
                    f"model.{key}: a shipped model's option; with urdf give {', '.join(_URDF_KEYS)}"
                )
            raise _unknown("model", key, _URDF_KEYS)
    path = _typed("model.urdf", data["urdf"], str, " (a URDF file's path)")
    if not path.strip():
        raise ScenarioError("model.urdf: expected a URDF file's path, got an empty string")
    if "loop" not in data:
        raise ScenarioError(
            "model.loop: missing (the two frames that hold the object, e.g. the grippers: "
            'loop = ["frame_a", "frame_b"])'
        )
    loop = _names("model.loop", data["loop"])
    if len(loop) != 2 or loop[0] == loop[1]:
        raise ScenarioError(f"model.loop: expected two different frame names, got {list(loop)!r}")
    joints = _names("model.joints", data["joints"]) if "joints" in data else None
    locked_raw = data.get("locked", {})
    if not isinstance(locked_raw, dict):
        raise ScenarioError(f"model.locked: expected a table of joint values, got {locked_raw!r}")
    locked = {
        str(k): _typed(f"model.locked.{k}", v, float, " (rad or m)") for k, v in locked_raw.items()
    }
    offset = (0.0, 0.0, 0.0)
    obj = data.get("object", {})
    if not isinstance(obj, dict):
        raise ScenarioError(f"model.object: expected a table (offset = [x, y, z]), got {obj!r}")
    for key in obj:
        if key != "offset":
            raise _unknown("model.object", key, ("offset",))
    if "offset" in obj:
        x, y, z = _vector("model.object.offset", obj["offset"])
        offset = (x, y, z)
    passive = _names("model.passive", data["passive"]) if "passive" in data else ()
    base = str(Path(source).resolve().parent) if source else ""
    return UrdfSpec(path, (loop[0], loop[1]), joints, locked, offset, passive, base)


def _task(data: Any) -> TaskSpec:
    if not isinstance(data, dict):
        raise ScenarioError(f"task: expected a table, got {data!r}")
    names = tuple(f.name for f in fields(TaskSpec))
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key not in names:
            raise _unknown("task", key, names)
        if key == "waypoints":
            continue
        kind = {"type": str, "priority": str, "gain": float, "weight": float, "lm_damping": float}[
            key
        ]
        values[key] = _typed(f"task.{key}", value, kind)
    task_type = values.get("type", "point_to_point")
    if task_type not in TASK_TYPES:
        close = difflib.get_close_matches(task_type, TASK_TYPES, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ScenarioError(
            f"task.type: unknown task type {task_type!r}{hint} (valid: {', '.join(TASK_TYPES)})"
        )
    if values.get("priority", "soft") not in ("hard", "soft"):
        raise ScenarioError(f"task.priority: expected 'hard' or 'soft', got {values['priority']!r}")
    raw = data.get("waypoints", [])
    if not isinstance(raw, list) or not raw:
        raise ScenarioError("task.waypoints: expected at least one [[task.waypoints]] table")
    wp_names = tuple(f.name for f in fields(Waypoint))
    waypoints = []
    for i, wp in enumerate(raw):
        where = f"task.waypoints[{i}]"
        if not isinstance(wp, dict):
            raise ScenarioError(f"{where}: expected a table, got {wp!r}")
        kw: dict[str, Any] = {}
        for key, value in wp.items():
            if key not in wp_names:
                raise _unknown(where, key, wp_names)
            if key in ("offset", "rotation", "normal"):
                kw[key] = _vector(f"{where}.{key}", value)
            elif key == "profile":
                kw[key] = _typed(f"{where}.profile", value, str)
                if kw[key] not in PROFILES:
                    raise ScenarioError(
                        f"{where}.profile: expected one of {', '.join(PROFILES)}, got {value!r}"
                    )
            else:
                kw[key] = _typed(f"{where}.{key}", value, float)
        if kw.get("duration", 1.0) <= 0:
            raise ScenarioError(
                f"{where}.duration: expected a number > 0 (s), got {kw['duration']!r}"
            )
        if kw.get("hold", 0.0) < 0:
            raise ScenarioError(f"{where}.hold: expected a number ≥ 0 (s), got {kw['hold']!r}")
        if "normal" in kw and float(np.linalg.norm(kw["normal"])) < 1e-9:
            raise ScenarioError(
                f"{where}.normal: expected a non-zero vector, got {list(kw['normal'])}"
            )
        waypoints.append(Waypoint(**kw))
    return TaskSpec(**values, waypoints=tuple(waypoints))


def with_solver(scenario: Scenario, solver: str) -> Scenario:
    """The scenario with another solver."""
    return replace(scenario, controller=replace(scenario.controller, solver=solver))
