"""Data flows one way through the house: foundation → models → kinematics → tasks / constraints →
control → analysis / dynamics / compliance → scenarios → ui → app.py and bench/. Every qpctrl import
of every source file is read (with ast) and checked against its wing's level; wings on one level
(tasks and constraints; analysis, dynamics and compliance) do not import each other.

Three more checks of the house:

- app.py and bench/*.py are on top: they may import any public qpctrl module or name (the façade,
  any wing, the UI), never a private one (a module or name beginning with ``_``: ``qpctrl._step``,
  ``from qpctrl.control.solvers import _DAQP_STATUS``), and every name they import is bound in the
  module they name (read from its source, nothing imported), so a name moved away is caught here.
- No import cycle among qpctrl's modules at run time: an import anywhere in a module counts, at
  module level or inside a function or class (a function-level import only delays the cycle to the
  first call; it is how runner and dynamic hid theirs), with the packages whose ``__init__`` it
  runs; an import under ``if TYPE_CHECKING:`` does not (it never runs: the annotations are strings,
  ``from __future__ import annotations``).
- ``import qpctrl`` loads the core only: in a fresh interpreter it leaves the analysis, dynamics,
  compliance, scenario and UI layers, scipy and qpsolvers unloaded, and the lazy names of the
  façade load their layer on first use and work.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import tomllib
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
import pinocchio as pin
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
    ("plants",),  # independent plants (MuJoCo): a Robot and the dynamics' object model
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
    "plants": ROOT / "qpctrl" / "plants",
    "ui": ROOT / "qpctrl" / "ui",
}


#: the package each source folder holds (the façade's own folder and every wing's)
PACKAGES: dict[str, Path] = {"qpctrl": ROOT / "qpctrl"} | {
    f"qpctrl.{wing}": folder for wing, folder in FOLDERS.items()
}


def modules() -> dict[str, Path]:
    """Every qpctrl module by its import name (a package by its ``__init__.py``)."""
    out = {}
    for package, folder in PACKAGES.items():
        for path in sorted(folder.glob("*.py")):
            out[package if path.name == "__init__.py" else f"{package}.{path.stem}"] = path
    return out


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
    """The qpctrl modules ``source`` imports by absolute name (``from qpctrl import terms``: the
    submodule ``qpctrl.terms``, not the façade)."""
    known = modules()
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.split(".")[0] == "qpctrl":
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    found.add(sub if sub in known else node.module)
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
    assert imports("from qpctrl import terms, load\nfrom qpctrl.control import compiled") == {
        "qpctrl.terms",  # a foundation module
        "qpctrl",  # the façade's own name
        "qpctrl.control.compiled",
    }


def test_every_package_folder_is_checked() -> None:
    """Every sub-package of qpctrl/ is a wing of LEVELS (a new wing must be placed there)."""
    wings = {p.name for p in (ROOT / "qpctrl").iterdir() if (p / "__init__.py").is_file()}
    assert wings <= set(LEVEL), f"unplaced wings: {sorted(wings - set(LEVEL))}"
    assert len(sources()) > 40


# --- app.py and bench/: on top, public names only ---------------------------------------------


def bound_names(source: str) -> set[str]:
    """The names a module's top level binds: definitions, assignments and imports, also inside
    top-level ``if`` (``TYPE_CHECKING`` included: the façade's lazy names), ``try`` and ``with``."""
    names: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names.add(node.name)
            elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for target in targets:
                    names.update(n.id for n in ast.walk(target) if isinstance(n, ast.Name))
            elif isinstance(node, ast.Import):
                names.update((a.asname or a.name).split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                names.update(a.asname or a.name for a in node.names)
            elif isinstance(node, (ast.If, ast.With)):
                visit(node.body)
                visit(getattr(node, "orelse", []))
            elif isinstance(node, ast.Try):
                visit(node.body)
                visit(node.orelse)
                visit(node.finalbody)
                for handler in node.handlers:
                    visit(handler.body)

    visit(ast.parse(source).body)
    return names


def top_sources() -> list[Path]:
    return [ROOT / "app.py", *sorted((ROOT / "bench").glob("*.py"))]


def problems_of_top_imports(source: str, known: Mapping[str, Path]) -> list[str]:
    """What breaks the rule of app.py and bench/ in ``source``: an import of a qpctrl module that
    does not exist or is private, or of a name that is private or that the module does not bind."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            wanted: list[tuple[str, str | None]] = [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            wanted = [(node.module, a.name) for a in node.names]
        else:
            continue
        for module, name in wanted:
            if module.split(".")[0] != "qpctrl":
                continue
            if any(part.startswith("_") for part in module.split(".")):
                out.append(f"{module} is private")
            elif module not in known:
                out.append(f"{module} is not a qpctrl module")
            elif name is None:
                continue
            elif name.startswith("_"):
                out.append(f"{module}.{name} is private")
            elif (
                name not in bound_names(known[module].read_text())
                and f"{module}.{name}" not in known
            ):
                out.append(f"{module} has no {name!r}")
    return out


@pytest.mark.parametrize("path", top_sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_the_app_and_the_benches_import_public_names_that_exist(path: Path) -> None:
    found = problems_of_top_imports(path.read_text(), modules())
    assert not found, f"{path.relative_to(ROOT)}: {'; '.join(found)}"


def test_the_top_rule_sees_its_breaches() -> None:
    """A private module, a private name, a missing name and a missing module are each named; the
    app's own imports (the UI, its session's constants) are read as imports of qpctrl modules."""
    known = modules()
    bad = (
        "import qpctrl._step\n"
        "from qpctrl.control.solvers import _DAQP_STATUS\n"
        "from qpctrl.scenarios.runner import no_such_function\n"
        "from qpctrl.no_such_wing import Thing\n"
        "from qpctrl import analyze, Controller\n"  # the façade: a lazy name and a core one
        "from qpctrl.control import compiled\n"  # a submodule
        "import numpy\n"
    )
    assert problems_of_top_imports(bad, known) == [
        "qpctrl._step is private",
        "qpctrl.control.solvers._DAQP_STATUS is private",
        "qpctrl.scenarios.runner has no 'no_such_function'",
        "qpctrl.no_such_wing is not a qpctrl module",
    ]
    app = imports((ROOT / "app.py").read_text())
    assert {"qpctrl.ui", "qpctrl.ui.session"} <= app
    assert "run_scenario" in bound_names((ROOT / "qpctrl" / "__init__.py").read_text())
    assert len(top_sources()) > 5


# --- no import cycle at run time --------------------------------------------------------------


def _type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _import_nodes(body: list[ast.stmt]) -> Iterator[ast.Import | ast.ImportFrom]:
    """Every import statement of ``body`` at any depth, but those under ``if TYPE_CHECKING:``
    (their ``else:`` runs, so it is read)."""
    for node in body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
            continue
        if isinstance(node, ast.If) and _type_checking(node.test):
            yield from _import_nodes(node.orelse)
            continue
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.stmt):
                yield from _import_nodes([child])
            elif isinstance(child, ast.ExceptHandler):
                yield from _import_nodes(child.body)


def runtime_imports(
    name: str, is_package: bool, source: str, known: Mapping[str, Path]
) -> set[str]:
    """The qpctrl modules that importing ``name`` (a package if ``is_package``) may run: each
    import's target (``from pkg import sub``: the submodule, else the package), relative ones
    resolved, and the packages above the target whose ``__init__`` runs first (not ``qpctrl``'s
    own, nor the importer's: those have started before it)."""
    here = name if is_package else name.rpartition(".")[0]
    targets: set[str] = set()
    for node in _import_nodes(ast.parse(source).body):
        if isinstance(node, ast.Import):
            targets.update(a.name for a in node.names)
            continue
        if node.level:
            parts = here.split(".")
            base = ".".join(parts[: len(parts) - node.level + 1])
            module = f"{base}.{node.module}" if node.module else base
        else:
            module = node.module or ""
        for alias in node.names:
            sub = f"{module}.{alias.name}"
            targets.add(sub if sub in known else module)
    started = {".".join(name.split(".")[:k]) for k in range(1, name.count(".") + 2)}
    out = set()
    for target in targets:
        parts = target.split(".")
        for k in range(2, len(parts) + 1):
            out.add(".".join(parts[:k]))
    return {m for m in out if m in known and m not in started}


def import_graph(
    known: Mapping[str, Path], texts: Mapping[str, str] | None = None
) -> dict[str, set[str]]:
    """Each module's run-time imports (:func:`runtime_imports`); ``texts`` replaces sources."""
    graph = {}
    for name, path in known.items():
        source = texts[name] if texts is not None and name in texts else path.read_text()
        graph[name] = runtime_imports(name, path.name == "__init__.py", source, known)
    return graph


def find_cycle(graph: Mapping[str, set[str]]) -> list[str]:
    """One import cycle of ``graph`` as [a, b, ..., a], or [] if it has none (a depth-first
    search; an edge to a module on the current path closes a cycle)."""
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str]:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return []

    for start in sorted(graph):
        if start not in state and (found := visit(start)):
            return found
    return []


def test_no_two_qpctrl_modules_import_each_other_in_a_cycle() -> None:
    cycle = find_cycle(import_graph(modules()))
    assert not cycle, f"an import cycle: {' → '.join(cycle)}"


def test_the_cycle_check_sees_cycles() -> None:
    """The check reads the tree as it runs: the runner imports the dynamic run, which imports the
    run's record and not the runner; a submodule imported from its own package is the submodule.
    Put back the dynamic run's import of the runner inside its function and the cycle is found;
    under ``if TYPE_CHECKING:`` it is not one."""
    known = modules()
    graph = import_graph(known)
    runner, dynamic, result = (f"qpctrl.scenarios.{m}" for m in ("runner", "dynamic", "result"))
    assert {dynamic, result} <= graph[runner] and result in graph[dynamic]
    assert runner not in graph[dynamic]
    assert "qpctrl.control.compiled" in graph["qpctrl.control.controller"]
    assert "qpctrl.control" not in graph["qpctrl.control.controller"]  # its own package
    assert "qpctrl.kinematics" in graph["qpctrl.constraints.base"]  # a package's __init__ runs
    assert "qpctrl.control" in graph["qpctrl.dynamics.torque"]  # (from qpctrl.control.x import)
    source = known[dynamic].read_text()
    hidden = source + "\n\ndef _late() -> None:\n    from .runner import run\n"
    cycle = find_cycle(import_graph(known, {dynamic: hidden}))
    assert len(cycle) == 3 and cycle[0] == cycle[-1] and set(cycle) == {dynamic, runner}
    typed = source + "\nif TYPE_CHECKING:\n    from .runner import run\nelse:\n    pass\n"
    assert find_cycle(import_graph(known, {dynamic: typed})) == []
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) == []


# --- a light `import qpctrl` ------------------------------------------------------------------

#: what ``import qpctrl`` must not load: the layers above the core and the heavy dependencies
#: the core does not need until it solves (scipy: the analysis, the polish; qpsolvers: its backends)
NOT_AT_IMPORT = (
    "qpctrl.analysis",
    "qpctrl.dynamics",
    "qpctrl.compliance",
    "qpctrl.scenarios",
    "qpctrl.ui",
    "scipy",
    "qpsolvers",
)

LIGHT_IMPORT = f"""
import json, sys
import qpctrl

out = {{}}
def loaded():
    return sorted(m for m in {NOT_AT_IMPORT!r} if m in sys.modules or any(
        k.startswith(m + ".") for k in sys.modules))
out["at_import"] = loaded()
out["lazy_bound_at_import"] = sorted(set(qpctrl.LAZY) & set(vars(qpctrl)))
out["missing_from_dir"] = sorted(set(qpctrl.__all__) - set(dir(qpctrl)))
out["lazy"] = sorted(qpctrl.LAZY)
robot = qpctrl.load("nao_t14")
report = qpctrl.analyze(robot, samples=4, seed=0)
out["mobility"] = [report["mobility"][k]["mobility"] for k in ("cgk", "rank", "gogu", "screw")]
out["after_analyze"] = loaded()
from qpctrl import run_scenario
result = run_scenario("point_to_point")
out["passed"] = result.passed
out["steps"] = [result.steps, result.scenario.steps]
out["q0"], out["q_end"] = result.q0.tolist(), result.q[-1].tolist()
out["after_run"] = loaded()
out["unresolved"] = [n for n in qpctrl.__all__ if not hasattr(qpctrl, n)]
print(json.dumps(out))
"""


def _object_point(q: np.ndarray) -> np.ndarray:
    """The object point of the NAO at q, from pinocchio alone: the midpoint of its two object
    frames (one per chain; they coincide on a closed configuration)."""
    from qpctrl.models import load
    from qpctrl.models.robot import OBJECT_FRAMES

    model = load("nao_t14").model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    a, b = (data.oMf[model.getFrameId(f)].translation for f in OBJECT_FRAMES)
    return np.asarray(0.5 * (a + b))


def test_import_qpctrl_loads_the_core_and_the_rest_on_first_use(tmp_path: Path) -> None:
    """In a fresh interpreter: after ``import qpctrl`` none of :data:`NOT_AT_IMPORT` is loaded and
    no lazy name is bound yet, though ``dir`` lists every export; ``qpctrl.analyze`` then loads the
    analysis and finds the NAO's mobility 4 four ways (as tests/test_report.py);
    ``from qpctrl import run_scenario`` loads the scenario layer, not the UI, and its run moves the
    object point by the scenario's offset (checked here from pinocchio's frames)."""
    done = subprocess.run(
        [sys.executable, "-c", LIGHT_IMPORT],
        cwd=tmp_path,  # not the checkout: the package as installed
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["at_import"] == [], f"import qpctrl loaded {out['at_import']}"
    assert out["lazy_bound_at_import"] == [] and out["missing_from_dir"] == []
    assert sorted(out["lazy"]) == [
        "Grasp",
        "actuation_scheme",
        "analyze",
        "find_grasp",
        "format_report",
        "mobility",
        "run_scenario",
    ]
    assert out["mobility"] == [4, 4, 4, 4]
    assert "qpctrl.analysis" in out["after_analyze"]
    assert "qpctrl.scenarios" not in out["after_analyze"]
    assert "qpctrl.scenarios" in out["after_run"] and "qpctrl.ui" not in out["after_run"]
    assert out["passed"] and out["steps"][0] == out["steps"][1] > 0
    scenario = tomllib.loads((ROOT / "scenarios" / "point_to_point.toml").read_text())
    (waypoint,) = scenario["task"]["waypoints"]
    start, end = _object_point(np.array(out["q0"])), _object_point(np.array(out["q_end"]))
    tolerance = scenario["checks"]["target_tolerance"]
    assert np.linalg.norm(end - (start + np.array(waypoint["offset"]))) < tolerance
    assert out["unresolved"] == []


def test_an_unknown_name_of_the_facade_is_an_attribute_error() -> None:
    import qpctrl

    with pytest.raises(AttributeError, match="module 'qpctrl' has no attribute 'analyse'"):
        _ = qpctrl.analyse  # type: ignore[attr-defined]  # mypy sees the names, not the hook
    assert set(qpctrl.LAZY) <= set(qpctrl.__all__) and set(qpctrl.__all__) <= set(dir(qpctrl))
