"""Data flows one way: models → core → tasks/constraints → controller → scenarios/app. Every
qpctrl import of every source file is read (with ast) and checked against its layer."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONTROLLER = {"qpctrl.controller", "qpctrl.projection"}  # the controller level, in qpctrl/
#: the packages a layer may import from (besides its own modules)
ALLOWED = {
    "models": {"qpctrl.models"},
    "core": {"qpctrl.models", "qpctrl.core"},
    "tasks": {"qpctrl.models", "qpctrl.core", "qpctrl.tasks"},
    "constraints": {"qpctrl.models", "qpctrl.core", "qpctrl.tasks", "qpctrl.constraints"},
    "controller": {
        "qpctrl.models",
        "qpctrl.core",
        "qpctrl.tasks",
        "qpctrl.constraints",
        "qpctrl.controller",
    },
}


def _layer_of_module(name: str) -> str:
    """The layer a ``qpctrl...`` module belongs to."""
    parts = name.split(".")
    if len(parts) >= 2 and parts[1] in ("models", "tasks", "constraints", "scenarios"):
        return f"qpctrl.{parts[1]}"
    if name in CONTROLLER:
        return "qpctrl.controller"
    return "qpctrl.core"  # qpctrl itself and its other modules


def _sources() -> list[tuple[str, Path]]:
    out = [("models", p) for p in sorted((ROOT / "models").glob("*.py"))]
    out += [("tasks", p) for p in sorted((ROOT / "tasks").glob("*.py"))]
    out += [("constraints", p) for p in sorted((ROOT / "constraints").glob("*.py"))]
    for p in sorted((ROOT / "qpctrl").glob("*.py")):
        out.append(("controller" if f"qpctrl.{p.stem}" in CONTROLLER else "core", p))
    return out


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.split(".")[0] == "qpctrl":
                found.add(node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "qpctrl"}
    return found


@pytest.mark.parametrize(("layer", "path"), _sources(), ids=lambda v: str(v))
def test_no_module_imports_a_layer_above_its_own(layer: str, path: Path) -> None:
    above = {m for m in _imports(path) if _layer_of_module(m) not in ALLOWED[layer]}
    assert not above, f"{path.relative_to(ROOT)} ({layer}) imports from above: {sorted(above)}"


def test_the_check_sees_imports() -> None:
    """The controller imports tasks and constraints (so the reader finds what is there)."""
    found = _imports(ROOT / "qpctrl" / "controller.py")
    assert {"qpctrl.tasks", "qpctrl.constraints", "qpctrl.projection"} <= found
    assert _layer_of_module("qpctrl.tasks.base") == "qpctrl.tasks"
    assert _layer_of_module("qpctrl.closed_chain") == "qpctrl.core"
