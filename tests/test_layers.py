"""Data flows one way through the house: foundation → models → kinematics → tasks / constraints →
control → analysis / dynamics / compliance → scenarios / app. Every qpctrl import of every source
file is read (with ast) and checked against its wing's level; wings on one level (tasks and
constraints; analysis, dynamics and compliance) do not import each other."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: the levels, lowest first; a wing may import its own modules and those of lower levels only
LEVELS: list[tuple[str, ...]] = [
    ("foundation",),  # qpctrl's own modules: errors, checks, linalg, records, priority
    ("models",),
    ("kinematics",),
    ("tasks", "constraints"),
    ("control",),
    ("analysis", "dynamics", "compliance"),
    ("scenarios",),
    ("ui",),  # the browser UI (app.py starts it)
]
LEVEL = {wing: k for k, wings in enumerate(LEVELS) for wing in wings}
#: where each wing's sources are (the card's top-level folders are mapped into the namespace)
FOLDERS = {
    "models": ROOT / "models",
    "tasks": ROOT / "tasks",
    "constraints": ROOT / "constraints",
    "scenarios": ROOT / "scenarios",
    "kinematics": ROOT / "qpctrl" / "kinematics",
    "control": ROOT / "qpctrl" / "control",
    "analysis": ROOT / "qpctrl" / "analysis",
    "dynamics": ROOT / "qpctrl" / "dynamics",
    "compliance": ROOT / "qpctrl" / "compliance",
    "ui": ROOT / "qpctrl" / "ui",
}


def wing_of(module: str) -> str:
    """The wing a ``qpctrl...`` module belongs to (``qpctrl`` itself: the façade)."""
    parts = module.split(".")
    if parts == ["qpctrl"]:
        return "facade"
    if len(parts) >= 2 and parts[1] in LEVEL:
        return parts[1]
    return "foundation"


def allowed(importer: str, imported: str) -> bool:
    if imported == importer:
        return True
    if imported == "facade" or (importer == "foundation" and imported != "foundation"):
        return False
    return LEVEL[imported] < LEVEL[importer]


def sources() -> list[tuple[str, Path]]:
    out = [
        ("foundation", p)
        for p in sorted((ROOT / "qpctrl").glob("*.py"))
        if p.name != "__init__.py"  # the façade re-exports the public API of every wing
    ]
    for wing, folder in FOLDERS.items():
        out += [(wing, p) for p in sorted(folder.glob("*.py"))]
    return out


def imports(source: str) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.split(".")[0] == "qpctrl":
                found.add(node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "qpctrl"}
    return found


@pytest.mark.parametrize(("wing", "path"), sources(), ids=lambda v: str(v))
def test_no_module_imports_a_wing_above_its_own(wing: str, path: Path) -> None:
    above = {m for m in imports(path.read_text()) if not allowed(wing, wing_of(m))}
    assert not above, f"{path.relative_to(ROOT)} ({wing}) imports from above: {sorted(above)}"


def test_the_check_sees_imports() -> None:
    """The controller imports tasks and constraints; the wings are told apart; a constraint that
    imports analysis code, a task that imports a constraint and a foundation module that imports a
    model are each caught."""
    found = imports((ROOT / "qpctrl" / "control" / "controller.py").read_text())
    assert {"qpctrl.tasks", "qpctrl.constraints", "qpctrl.kinematics"} <= found
    assert wing_of("qpctrl.tasks.base") == "tasks"
    assert wing_of("qpctrl.kinematics.chain") == "kinematics"
    assert wing_of("qpctrl.checks") == "foundation"
    assert not allowed("constraints", wing_of("qpctrl.analysis.screws"))
    assert not allowed("constraints", wing_of("qpctrl.tasks"))
    assert not allowed("analysis", wing_of("qpctrl.dynamics"))
    assert not allowed("foundation", wing_of("qpctrl.models"))
    assert not allowed("control", wing_of("qpctrl"))  # no wing imports the façade
    assert allowed("control", wing_of("qpctrl.kinematics.points"))
    assert imports("from qpctrl.analysis.screws import x\nimport qpctrl.tasks") == {
        "qpctrl.analysis.screws",
        "qpctrl.tasks",
    }


def test_every_package_folder_is_checked() -> None:
    """Every sub-package of qpctrl/ is a wing of LEVELS (a new wing must be placed there)."""
    wings = {p.name for p in (ROOT / "qpctrl").iterdir() if (p / "__init__.py").is_file()}
    assert wings <= set(LEVEL), f"unplaced wings: {sorted(wings - set(LEVEL))}"
    assert len(sources()) > 40
