"""``qpctrl grasp``'s scenario file: a grasp found by :func:`qpctrl.kinematics.grasp.find_grasp`
written as a scenario that ``qpctrl run``, ``qpctrl analyze --scenario`` and ``app.py --scenario``
take as they are.

The file holds the ``[model]`` table (the URDF, the loop frames, the kept joints, the locked
joints' values, the object's width: the loop frames' distance at the grasp), ``[initial]`` (every
kept joint's value, written to 17 significant digits: the grasp is taken there, so the written file
holds exactly the configuration found) and a small task: the object's point up 3 cm in 1 s, held,
and back (``point_to_point``: three of the object's DOF, which any closed chain of mobility ≥ 3
can move), with the run's default checks (the closure within 1e-6 m, the target reached, no violation).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path

from qpctrl.kinematics.grasp import Grasp

from .spec import parse

#: m: the written task's move (up, and back)
LIFT = 0.03


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _list(names: tuple[str, ...] | list[str]) -> str:
    inner = ",\n".join(f"    {_toml_string(n)}" for n in names)
    return f"[\n{inner},\n]"


def urdf_reference(urdf: str, out: Path | None) -> str:
    """The URDF as the scenario names it: ``package://`` paths as given; a file in the scenario
    file's folder or below it relative to that folder (the two move together); else absolute."""
    if urdf.startswith("package://"):
        return urdf
    target = Path(urdf).resolve()
    if out is not None and target.is_relative_to(out.resolve().parent):
        return target.relative_to(out.resolve().parent).as_posix()
    return str(target)


def scenario_text(
    grasp: Grasp,
    urdf: str,
    *,
    name: str = "grasp",
    lock: Mapping[str, float] | None = None,
    out: Path | None = None,
) -> str:
    """The scenario file's text (checked: it parses as a scenario, ScenarioError otherwise)."""
    a, b = grasp.frames
    c = ", ".join(f"{x:.4f}" for x in grasp.centre)
    lines = [
        f"name = {_toml_string(name)}",
        f"description = {_toml_string(f'{grasp.robot_name}: a grasp found by qpctrl grasp, the object up 3 cm and back')}",
        "duration = 3.0",
        "",
        "# found by `qpctrl grasp`:",
        *(f"#   {line}" for line in grasp.report().splitlines()),
        "",
        "[model]",
        f"urdf = {_toml_string(urdf_reference(urdf, out))}",
        f"loop = [{_toml_string(a)}, {_toml_string(b)}]",
        f"joints = {_list(list(grasp.joint_names))}",
    ]  # fmt: skip
    if lock:
        lines += ["", "[model.locked]"]
        lines += [f"{_toml_string(k)} = {float(v)!r}" for k, v in lock.items()]
    lines += [
        "",
        "[model.object]",
        f"width = {grasp.width!r}                # m: the loop frames' distance at the grasp",
        "",
        f"[initial]                          # the grasp (the object's centre at [{c}] m)",
    ]
    lines += [f"{_toml_string(n)} = {float(v)!r}" for n, v in grasp.values.items()]
    lines += [
        "",
        "[task]",
        'type = "point_to_point"',
        'priority = "hard"',
        "",
        "[[task.waypoints]]                 # the object's point up 3 cm",
        f"offset = [0.0, 0.0, {LIFT}]",
        "duration = 1.0",
        "hold = 0.5",
        "",
        "[[task.waypoints]]                 # and back",
        "offset = [0.0, 0.0, 0.0]",
        "duration = 1.0",
        "hold = 0.5",
        "",
    ]
    text = "\n".join(lines)
    parse(tomllib.loads(text), str(out) if out is not None else "")
    return text
