"""``qpctrl sweep SPEC.toml``: a grid of scenarios × solvers × random cases × parameters, run on Dask
(a LocalCluster of worker processes, or an existing scheduler), one CSV row per run.

A sweep file::

    name = "robustness"
    scenarios = ["point_to_point", "point_on_plane"]   # shipped names or .toml files (kinematic)
    solvers = ["daqp-direct", "proxqp", "osqp"]         # ours, "reference", "placo", "pink[/backend]"
    cases = ["reachable", "unreachable"]                # "nominal", "reachable", "unreachable", "grasp"
    seeds = 10                                          # random cases per kind (seeds 0 … 9)
    move = 1.0                                          # s, the move to the random target
    hold = 0.5                                          # s, then held
    beyond = 0.3                                        # m: unreachable targets up to this past reach
    priority = "soft"                                   # the object task's, for every solver
    max_runs = 1000000                                  # the grid's bound (refused above it)
    [parameters]                                        # a grid of --set overrides
    "controller.dt" = [0.01, 0.005]

Its ranges (:data:`SEEDS`, :data:`MOVE`, :data:`HOLD`, :data:`BEYOND`, :data:`MAX_RUNS`,
:data:`MAX_NAMES`, :data:`MAX_PARAMETERS`, :data:`MAX_VALUES`; docs/reliability.md "Sweep tables")
are checked before any work: a sweep of more runs than ``max_runs`` (default 1e6) is refused with
its product, and a move and hold of more than ``MAX_STEPS`` steps (or less than one) too.

A case replaces the scenario's waypoints by one move to a random target (seeded by the scenario,
the kind and the seed, so every solver gets the same one): "nominal" keeps the scenario as it is;
"reachable" is the task's value at a random closed configuration near the grasp, within the limits
(kinematics.closed_state_near); "unreachable" lies up to ``beyond`` past the farthest the object
point reaches over random closed configurations (in a random direction, or height for a plane);
"grasp" takes the grasp at a random configuration within the limits and moves to a reachable
target from it.

Every solver of a sweep runs one formulation: the peers get the object task's priority the run's
scenario has (``run_peer(priority="scenario")``), ours the same, and ``priority`` ("soft" or
"hard"; default "scenario", each scenario's own) sets it for all, as the parameter
``task.priority`` of every run (in its parameters column, its id). A hard task of ours on an
unreachable target is softened at that step (the step's cost: a second QP); a hard peer's run
ends there (its status says so); the robustness sweep runs soft.

Each row has the run's inputs (scenario, solver, case, seed, the parameters; a scenario file by its
absolute path, resolved when the sweep file is read, so that a worker in any folder finds it), its
status (a run that fails or raises is a row with its status, never lost) and figures (steps, final
task error, closure, limit violations and the largest excess, smallest margin, any non-finite q,
step time median, wall time), where it ran (:data:`PROVENANCE`: the commit, ``+dirty`` for a tree
with changes, qpctrl's and the packages' versions, the host, the load at the run's start) and the
run's figures of scenarios.stats (:data:`FIGURES`: tracking, settling, success within the
tolerance, softened steps, smoothness, step-time quantiles; an empty cell: not measured). A table
written before the later columns still reads (:func:`columns_of`); a sweep into one gives its rows
the new columns, empty. Each process keeps the scenarios and robots it built (:func:`cached_scenario`,
:func:`cached_robot`, by the file's path, modification time and size, and the overrides) and each
scenario's reach, so that a run costs its steps and a few ms (bench/bench_sweep.py); a Controller
is built anew each run (it has no reset to a start state: its softening, damping and previous step
are its state). The table (:class:`SweepTable`) stays whole:

- **one writer**: a sweep holds an exclusive ``flock`` on ``.TABLE.lock`` beside the table, which
  names it (pid, command, start: as a run's output folder, scenarios.outputs); a second sweep into
  the table is refused naming the first. The lock goes with the process;
- **rows whole**: each row is one line written by one ``write`` (and fsync'ed); a write that fails
  is taken back (the file cut to its previous size). A sweep that finds a row cut short (a kill, a
  full disk: no line end), one that is no row of this table (its field count, a number that is not
  one, an id that does not match its fields: two rows run together) or a second row of one run sets
  them aside into ``TABLE.torn`` (the table rewritten whole, atomically), says so, and runs again
  the runs they stood for; so a rerun of the same sweep into the same table goes on where it
  stopped, each run once (resumable). ``retry_errors`` takes the rows that ended in ``error`` out
  the same way, and runs them again;
- :func:`report` (``qpctrl sweep-report``) reads the same checks: it counts whole rows only, once
  each, and names the lines that are not (the line, the column and the value); rows of more than one
  commit or set of package versions are a warning naming each (:func:`mixed_provenance`).

A worker that dies has its task retried by the Dask scheduler on another worker
(``allowed-failures``, set on the scheduler for the sweep, a LocalCluster's or an external one's:
:func:`allowed_failures`); ``stop`` (the first Ctrl-C or SIGTERM) ends the sweep with the rows done.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import glob
import gzip
import io
import itertools
import json
import logging
import math
import os
import re
import signal
import stat
import threading
import time
import zlib
from collections.abc import Callable, Generator, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qpctrl.checks import Choice, Range, shorten, shorten_path, shorten_text, suggestion

from . import spec as scenario_spec
from .outputs import (
    FolderError,
    OutputError,
    holder_text,
    interrupts_held,
    read_holder,
    take_lock,
)
from .spec import ScenarioError
from .stats import RUN_COLUMNS

CASES = ("nominal", "reachable", "unreachable", "grasp")
#: the columns of every table (a table written before the provenance columns has these only)
BASE_COLUMNS = ("id", "scenario", "solver", "case", "seed", "parameters", "status", "steps",
                "final_task_error", "max_closure_position_m", "max_closure_rotation_rad",
                "limit_violations", "max_violation", "min_limit_margin_rad", "non_finite",
                "step_us_median", "wall_s")  # fmt: skip
#: where a row was run (:func:`provenance`, once per process; ``load`` at the run's start)
PROVENANCE = ("commit", "qpctrl_version", "versions", "host", "load")
#: the run's figures (scenarios.stats ``run_figures``: tracking, settling, success, softened
#: steps, smoothness, ...), those not among the columns before; an empty cell: not measured
FIGURES = tuple(c for c in RUN_COLUMNS if c not in BASE_COLUMNS + PROVENANCE)
COLUMNS = BASE_COLUMNS + PROVENANCE + FIGURES
#: the columns two runs of one case differ in (clocks, the machine's load)
TIMES = ("wall_s", "load", *(c for c in COLUMNS if c.startswith("step_us_")))
_KEYS = ("name", "scenarios", "solvers", "cases", "seeds", "move", "hold", "beyond", "priority",
         "max_runs", "parameters")  # fmt: skip
#: the object task's priority for every solver of a sweep (ours and the peers alike): "scenario"
#: each scenario's own ``task.priority``; "soft" or "hard" that for all (the parameter
#: ``task.priority`` of every run, in its parameters column)
PRIORITIES = ("scenario", "soft", "hard")

#: the ranges of a sweep file's numbers (and of ``qpctrl sweep``'s counts)
SEEDS = Range(1, 100_000, integer=True, meaning="random cases per kind")
MOVE = Range(0.0, 1e4, low_open=True, unit="s")
HOLD = Range(0.0, 1e4, unit="s")
BEYOND = Range(0.0, 10.0, unit="m")
DEFAULT_MAX_RUNS = 1_000_000
MAX_RUNS = Range(1, 1e9, integer=True, meaning="the most runs the sweep may have")
WORKERS = Range(0, 256, integer=True, meaning="local worker processes, 0: this process")
MAX_NAMES = 100  #: scenarios, solvers: 1 … 100 names each
MAX_PARAMETERS = 16  #: [parameters]: at most 16 keys …
MAX_VALUES = 100  #: … of 1 … 100 values each
MAX_NAME = 100  #: the sweep's name: printable, 1 … 100 characters
SCHEDULER_TIMEOUT = 10.0  #: s: the longest ``--scheduler`` is waited for
_PARAMETER_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]*(\.([A-Za-z_][A-Za-z0-9_-]*|[0-9]+))*$")


@dataclass(frozen=True)
class Case:
    """One run of a sweep: its inputs; ``id`` keys the row (a rerun skips it)."""

    scenario: str
    solver: str
    case: str
    seed: int
    parameters: tuple[tuple[str, Any], ...] = ()
    move: float = 1.0
    hold: float = 0.5
    beyond: float = 0.3

    @property
    def id(self) -> str:
        return row_id(self.scenario, self.solver, self.case, self.seed, _params(self.parameters))


def _params(parameters: Iterable[tuple[str, Any]]) -> str:
    """The parameters column: the case's overrides as JSON, keys sorted."""
    return json.dumps(dict(parameters), sort_keys=True)


def row_id(scenario: str, solver: str, case: str, seed: int | str, parameters: str) -> str:
    """A row's id: its scenario, solver, case, seed and parameters column, joined by ``|``."""
    return f"{scenario}|{solver}|{case}|{seed}|{parameters}"


@dataclass(frozen=True)
class SweepSpec:
    name: str
    scenarios: tuple[str, ...]
    solvers: tuple[str, ...]
    cases: tuple[str, ...] = ("nominal",)
    seeds: int = 1
    move: float = 1.0
    hold: float = 0.5
    beyond: float = 0.3
    parameters: dict[str, tuple[Any, ...]] = field(default_factory=dict)
    max_runs: int = DEFAULT_MAX_RUNS

    @property
    def size(self) -> int:
        """The number of runs, without making them (:meth:`runs`)."""
        per_kind = sum(1 if kind == "nominal" else self.seeds for kind in self.cases)
        grid = math.prod(len(v) for v in self.parameters.values())
        return len(self.scenarios) * len(self.solvers) * per_kind * grid

    def runs(self) -> list[Case]:
        """The grid, scenario-major (a nominal case has seed 0 only)."""
        keys = sorted(self.parameters)
        grid = list(itertools.product(*(self.parameters[k] for k in keys))) or [()]
        out = []
        for sc, solver, kind in itertools.product(self.scenarios, self.solvers, self.cases):
            for seed in range(1 if kind == "nominal" else self.seeds):
                for values in grid:
                    out.append(Case(sc, solver, kind, seed, tuple(zip(keys, values, strict=True)),
                                    self.move, self.hold, self.beyond))  # fmt: skip
        return out


def load(path: str | Path, max_runs: int | None = None) -> SweepSpec:
    """Read and check a sweep file (ScenarioError naming the field). ``max_runs`` (``--max-runs``)
    replaces the file's bound on the number of runs."""
    p = Path(path)
    if not p.is_file():
        raise ScenarioError(f"sweep: no file {shorten_path(p)}")
    data = scenario_spec.read_toml(p, "a sweep file")
    return parse(data, p.parent, p.stem, max_runs)


def parse(data: Any, base: Path, default_name: str = "sweep", max_runs: int | None = None) -> SweepSpec:  # fmt: skip
    """A sweep file's data, checked (ScenarioError naming the field as the file has it): ``base``
    is the folder relative scenario files are in (each resolved to its absolute path)."""
    try:
        return _parse(data, base, default_name, max_runs)
    except ScenarioError:
        raise
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None


def _parse(data: Any, base: Path, default_name: str, max_runs: int | None) -> SweepSpec:
    if not isinstance(data, dict):
        raise ScenarioError(f"sweep: expected a table of keys, got {shorten(data)}")
    scenario_spec.check_shape(data)
    for key in data:
        if key not in _KEYS:
            raise ScenarioError(f"sweep: unknown key {shorten(key)}{suggestion(key, _KEYS)} "
                                f"(valid: {', '.join(_KEYS)})")  # fmt: skip
    for key in ("scenarios", "solvers"):
        if key not in data:
            raise ScenarioError(f"sweep: missing required key {key!r}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not 1 <= len(name) <= MAX_NAME or not name.isprintable():
        raise ScenarioError(
            f"name: expected a printable name of 1 to {MAX_NAME} characters, got {shorten(name)}"
        )

    def names(key: str) -> tuple[str, ...]:
        value = data[key]
        if (not isinstance(value, list) or not 1 <= len(value) <= MAX_NAMES
                or not all(isinstance(v, str) and v for v in value)):  # fmt: skip
            raise ScenarioError(f"{key}: expected a list of 1 to {MAX_NAMES} names, got "
                                f"{shorten(value)}")  # fmt: skip
        if len(set(value)) != len(value):
            raise ScenarioError(f"{key}: a name given twice in {shorten(value)}")
        return tuple(value)

    scenarios = names("scenarios")
    solvers = names("solvers")
    cases = names("cases") if "cases" in data else ("nominal",)
    for i, c in enumerate(cases):
        Choice(CASES).check(c, f"cases[{i}]")
    seeds = int(SEEDS.check(data.get("seeds", 1), "seeds"))
    move = MOVE.check(data.get("move", 1.0), "move")
    hold = HOLD.check(data.get("hold", 0.5), "hold")
    beyond = BEYOND.check(data.get("beyond", 0.3), "beyond")
    bound = int(MAX_RUNS.check(data.get("max_runs", DEFAULT_MAX_RUNS), "max_runs"))
    priority = Choice(PRIORITIES).check(data.get("priority", "scenario"), "priority")
    params = data.get("parameters", {})
    if not isinstance(params, dict):
        raise ScenarioError(
            f"parameters: expected a table of key = [values], got {shorten(params)}"
        )
    if len(params) > MAX_PARAMETERS:
        raise ScenarioError(
            f"parameters: {len(params)} keys; expected at most {MAX_PARAMETERS} (a grid of them)"
        )
    grid: dict[str, tuple[Any, ...]] = {}
    for key, values in params.items():
        if not _PARAMETER_KEY.match(key):
            raise ScenarioError(f"parameters: expected a scenario key like \"controller.dt\", got "
                                f"{shorten(key)}")  # fmt: skip
        if not isinstance(values, list) or not 1 <= len(values) <= MAX_VALUES:
            raise ScenarioError(f"parameters.{key}: expected a list of 1 to {MAX_VALUES} values, "
                                f"got {shorten(values)}")  # fmt: skip
        for i, v in enumerate(values):
            if not _plain(v):
                raise ScenarioError(f"parameters.{key}[{i}]: expected a number, string, boolean, "
                                    f"array or table, got {shorten(v)}")  # fmt: skip
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):  # (one run id)
            raise ScenarioError(f"parameters.{key}: a value given twice in {shorten(values)}")
        grid[key] = tuple(values)
    if priority != "scenario":  # every run's task.priority (ours: the override; peers: the same)
        if "task.priority" in grid:
            raise ScenarioError(
                f'priority: {priority!r} and parameters."task.priority" both set the object '
                "task's priority; give one"
            )
        grid["task.priority"] = (priority,)
    spec = SweepSpec(name, scenarios, solvers, cases, seeds, move, hold, beyond, grid, bound)
    limit, where = (bound, "max_runs") if max_runs is None else (max_runs, "--max-runs")
    if spec.size > limit:  # before any scenario is read: the grid's size is the lists' lengths
        per_kind = sum(1 if kind == "nominal" else seeds for kind in cases)
        combinations = math.prod(len(v) for v in grid.values())
        raise ScenarioError(
            f"{where}: the sweep has {spec.size:,} runs ({len(scenarios)} scenarios × "
            f"{len(solvers)} solvers × {per_kind:,} cases and seeds × {combinations:,} parameter "
            f"combinations), more than {where} = {limit:,}; lower seeds or the grid, or raise "
            f"{where} (at most {int(MAX_RUNS.high):,})"
        )
    resolved = []
    for i, s in enumerate(scenarios):
        # a file by its absolute path (base: the sweep file's folder), so that a worker in any
        # folder, or on another machine with the same tree, finds it
        target = str((base / s).resolve()) if s.endswith(".toml") else s
        sc = scenario_spec.load(target)  # refused here, with its own message
        if sc.type != "kinematic":
            raise ScenarioError(
                f"scenarios[{i}]: {s!r} is a {sc.type} scenario; a sweep runs kinematic ones"
            )
        if any(kind != "nominal" for kind in cases):
            _check_steps(sc, move + hold, grid.get("controller.dt", ()), f"scenarios[{i}]")
        resolved.append(target)
    for s in solvers:
        _check_solver(s)
    for key, values in grid.items():
        for v in values:  # each value must make a valid scenario
            scenario_spec.load(resolved[0], [f"{key}={literal(v)}"])
    return SweepSpec(name, tuple(resolved), solvers, cases, seeds, move, hold, beyond, grid, bound)


def _check_steps(sc: scenario_spec.Scenario, duration: float, dts: tuple[Any, ...], where: str) -> None:  # fmt: skip
    """A random case's move and hold make at least one step and at most MAX_STEPS, at the
    scenario's dt and at each dt of the grid."""
    for dt in [sc.controller.dt, *dts]:
        if isinstance(dt, bool) or not isinstance(dt, float | int) or not 0 < dt < math.inf:
            continue  # a bad dt of the grid is refused with the scenario's own message
        steps = scenario_spec.steps_of(duration, float(dt))
        if not 1 <= steps <= scenario_spec.MAX_STEPS:
            raise ScenarioError(
                f"move, hold: {duration:g} s at dt = {dt:g} s ({where}) makes {steps:,} steps; "
                f"expected 1 to {scenario_spec.MAX_STEPS:.0e}"
            )


def _plain(value: Any) -> bool:
    """A value TOML and JSON both write: a number, string, boolean, or arrays and tables of them."""
    if isinstance(value, (bool, int, float, str)):
        return True
    if isinstance(value, list):
        return all(_plain(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    return False


def literal(value: Any) -> str:
    """``value`` as a TOML literal (for a ``--set``): it reads back as the same value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else ("inf" if value > 0 else "-inf")
            if math.isinf(value)
            else repr(value)
        )
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, list):
        return "[" + ", ".join(literal(v) for v in value) + "]"
    if isinstance(value, dict):
        return (
            "{ " + ", ".join(f"{literal(str(k))} = {literal(v)}" for k, v in value.items()) + " }"
        )
    raise ValueError(f"no TOML literal for {shorten(value)}")


def _check_solver(name: str) -> None:
    from qpctrl.control import check_solver

    from .peers import check_peer, is_peer

    if is_peer(name):
        check_peer(name, "solvers")
        return
    try:
        check_solver(name, "solvers")
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None


# -- provenance ----------------------------------------------------------------------------------
#: the packages a row's ``versions`` names (those installed), by their distributions' names
PACKAGES = (("pinocchio", "pin"), ("qpsolvers", "qpsolvers"), ("placo", "placo"),
            ("pink", "pin-pink"), ("mink", "mink"), ("mujoco", "mujoco"), ("numpy", "numpy"))  # fmt: skip


def source_root() -> Path:
    """The folder above this module's (a git checkout's top when qpctrl is installed editable from
    it; an installed copy's package folder else)."""
    return Path(__file__).resolve().parents[1]


def commit_of(root: Path) -> str:
    """The commit the code at ``root`` is (``git rev-parse HEAD``), with ``+dirty`` when its
    tracked files have changes; when ``root`` is no git checkout's top (an installed copy, git
    missing), ``qpctrl-VERSION`` (the installed version)."""
    import subprocess

    from qpctrl.version import __version__

    installed = f"qpctrl-{__version__}"
    git = ["git", "-C", str(root)]
    try:
        top, head = subprocess.run([*git, "rev-parse", "--show-toplevel", "HEAD"], check=True,
                                   capture_output=True, text=True, timeout=30).stdout.split()  # fmt: skip
        changes = subprocess.run([*git, "status", "--porcelain", "--untracked-files=no"],
                                 check=True, capture_output=True, text=True, timeout=60).stdout  # fmt: skip
    except (OSError, ValueError, subprocess.SubprocessError):
        return installed
    if Path(top).resolve() != root.resolve() or not re.fullmatch(r"[0-9a-f]{40,64}", head):
        return installed  # (a copy inside some other checkout: not its commit)
    return head + ("+dirty" if changes.strip() else "")


def package_versions() -> str:
    """The installed versions of :data:`PACKAGES`, as ``name=version;...`` (those not installed
    left out)."""
    from importlib import metadata

    found = []
    for name, distribution in PACKAGES:
        try:
            found.append(f"{name}={metadata.version(distribution)}")
        except metadata.PackageNotFoundError:
            continue
    return ";".join(found)


_PROVENANCE: dict[str, str] = {}  #: this process's (:func:`provenance`)


def provenance() -> dict[str, str]:
    """Where this process runs rows: ``commit`` (:func:`commit_of` the code's checkout),
    ``qpctrl_version``, ``versions`` (:func:`package_versions`) and ``host`` (the machine's
    name); computed once per process (a worker's first row), then the same dict."""
    if not _PROVENANCE:
        import platform

        from qpctrl.version import __version__

        _PROVENANCE.update(commit=commit_of(source_root()), qpctrl_version=__version__,
                           versions=package_versions(), host=platform.node())  # fmt: skip
    return _PROVENANCE


# -- the per-process caches ----------------------------------------------------------------------
#: the most scenarios, and robots, a process keeps (the oldest let go first)
CACHE_SIZE = 32
_FileKey = tuple[str, int, int]
_SCENARIOS: dict[tuple[_FileKey, tuple[str, ...]], scenario_spec.Scenario] = {}
_ROBOTS: dict[tuple[_FileKey, tuple[str, ...], int], tuple[Any, np.ndarray]] = {}


#: each scenario name's file, as :func:`file_key` found it (its absolute path), in a process
_FOUND: dict[str, Path] = {}


def file_key(name: str) -> _FileKey:
    """A scenario's file (a path or a shipped name) as a cache's key: its absolute path, its
    modification time (ns) and its size; a file changed since is another key. Where a shipped
    name's file or an absolute path's is, is found once per process (a relative path's each time:
    it depends on the working folder), its file stat'ed each time: a file removed since is looked
    for again, and its error is ``spec.find``'s."""
    path = _FOUND.get(name)
    if path is not None:
        try:
            info = path.stat()
        except OSError:
            _FOUND.pop(name, None)
        else:
            return str(path), info.st_mtime_ns, info.st_size
    found = scenario_spec.find(name)
    info = found.stat()
    path = found.resolve()
    if found.is_absolute():  # (a shipped name's, or an absolute path's: not one of the cwd's)
        _FOUND[name] = path
    return str(path), info.st_mtime_ns, info.st_size


def _keep(cache: dict[Any, Any], key: Any, value: Any) -> Any:
    if len(cache) >= CACHE_SIZE:  # (a worker of several threads: another may change it meanwhile)
        with contextlib.suppress(RuntimeError, StopIteration):
            cache.pop(next(iter(cache)), None)
    cache[key] = value
    return value


def cached_scenario(name: str, sets: Iterable[str] = ()) -> scenario_spec.Scenario:
    """``spec.load(name, sets)``, kept per process by the file's key (:func:`file_key`) and the
    overrides: the same Scenario (frozen) for the same file and overrides."""
    sets = tuple(sets)
    key = (file_key(name), sets)
    found = _SCENARIOS.get(key)
    return found if found is not None else _keep(_SCENARIOS, key, scenario_spec.load(name, list(sets)))  # fmt: skip


def cached_robot(name: str, sets: Iterable[str] = ()) -> tuple[Any, np.ndarray]:
    """``runner.build_robot`` of :func:`cached_scenario` ``(name, sets)``: the held robot and a
    copy of its start configuration, kept per process and thread (a Robot's pinocchio data is
    written by the runs that use it, one at a time) by the file's key and the overrides."""
    from .runner import build_robot

    sets = tuple(sets)
    key = (file_key(name), sets, threading.get_ident())
    found = _ROBOTS.get(key)
    if found is None:
        found = _keep(_ROBOTS, key, build_robot(cached_scenario(name, sets)))
    return found[0], found[1].copy()


def clear_caches() -> None:
    """Empty this process's caches (scenarios, robots, reaches)."""
    _SCENARIOS.clear()
    _ROBOTS.clear()
    _REACH.clear()
    _FOUND.clear()


# -- one run -------------------------------------------------------------------------------------
def scenario_of(case: Case) -> scenario_spec.Scenario:
    """The scenario of a case: the file with the case's parameters, its waypoints replaced by one
    move to the case's random target (module docstring)."""
    return scenario_and_sets(case)[0]


def scenario_and_sets(case: Case) -> tuple[scenario_spec.Scenario, list[str]]:
    """:func:`scenario_of`, and the overrides its robot is built from (the parameters, and a grasp
    case's initial configuration): its target's are not the robot's (:func:`cached_robot`)."""
    sets = [f"{k}={literal(v)}" for k, v in case.parameters]
    base = cached_scenario(case.scenario, sets)
    if case.case == "nominal":
        return base, sets
    rng = np.random.default_rng([case.seed, zlib.crc32(f"{case.scenario}|{case.case}".encode())])
    robot, q0 = cached_robot(case.scenario, sets)
    if case.case == "grasp":
        q0 = robot.random_configuration(rng, 0.1)
        sets = sets + [f"initial.{n}={float(v)!r}" for n, v in zip(robot.joint_names, q0, strict=True)]  # fmt: skip
        base = scenario_spec.load(case.scenario, sets)
        robot, q0 = cached_robot(case.scenario, sets)
    waypoint = _target(base, robot, case, rng)
    task = [f"task.waypoints=[{waypoint}]", f"duration={case.move + case.hold!r}"]
    return scenario_spec.load(case.scenario, sets + task), sets


#: the reach of each scenario (its file's key, the parameters), in a process
_REACH: dict[tuple[_FileKey, tuple[tuple[str, Any], ...]], float] = {}


def _target(
    scenario: scenario_spec.Scenario, robot: Any, case: Case, rng: np.random.Generator
) -> str:
    """One waypoint (an inline TOML table) at the case's random target."""
    import pinocchio as pin

    from qpctrl.kinematics import (
        ClosedChain,
        ObjectFrame,
        closed_state_near,
        well_conditioned_scheme,
    )

    def start() -> tuple[ClosedChain, ObjectFrame, Any, np.ndarray, np.ndarray]:
        chain, obj = ClosedChain(robot), ObjectFrame(robot)
        chain.update(robot.q_grasp)
        obj.update(chain)
        return chain, obj, well_conditioned_scheme(chain), obj.position.copy(), obj.rotation.copy()

    # the robot's chain and object frame (this thread's: they are written), its well-conditioned
    # scheme and the object's start pose, made once per robot (a sweep's robots are its cache's)
    chain, obj, fixed, p0, R0 = robot.memo(("sweep.target", threading.get_ident()), start)
    kind = scenario.task.type
    timing = f"duration = {case.move!r}, hold = {case.hold!r}"
    if case.case == "unreachable":
        key = (file_key(case.scenario), case.parameters)
        if key not in _REACH:  # the farthest the object point goes over 64 random closed states
            reach = 0.0
            for k in range(64):
                q, _ = closed_state_near(robot, np.random.default_rng(k), fixed, 0.6, 0.6)
                chain.update(q)
                obj.update(chain)
                reach = max(reach, float(np.linalg.norm(obj.position - p0)))
            _REACH[key] = reach
        reach = _REACH[key]
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        far = reach + float(rng.uniform(0.0, case.beyond))
        if kind == "point_on_plane":
            normal = np.array(scenario.task.waypoints[0].normal)
            return f"{{ normal = {normal.tolist()}, height = {far * float(np.sign(rng.uniform(-1, 1)))!r}, {timing} }}"
        return f"{{ offset = {(far * u).tolist()}, {timing} }}"
    for _ in range(1000):  # reachable: a random closed configuration within the limits
        q, _ = closed_state_near(robot, rng, fixed, 0.3, 0.3)
        if np.all(q >= robot.lower) and np.all(q <= robot.upper):
            break
    else:
        raise ScenarioError(
            f"{case.scenario}: no closed configuration within the limits near its grasp"
        )
    chain.update(q)
    obj.update(chain)
    offset = obj.position - p0
    if kind == "point_on_plane":
        normal = np.array(scenario.task.waypoints[0].normal, dtype=float)
        normal /= np.linalg.norm(normal)
        return f"{{ normal = {normal.tolist()}, height = {float(normal @ offset)!r}, {timing} }}"
    if kind == "object_pose":
        rotation = pin.log3(obj.rotation @ R0.T)
        return f"{{ offset = {offset.tolist()}, rotation = {np.asarray(rotation).tolist()}, {timing} }}"
    return f"{{ offset = {offset.tolist()}, {timing} }}"


def run_case(case: Case, stop: threading.Event | None = None) -> dict[str, Any]:
    """One row: the case's run by its solver, its status and figures (a failure is a row).
    ``stop`` (in this process only) ends the run after its step: its status then says so. The
    row's :data:`PROVENANCE` is this process's (:func:`provenance`) and the load (the 1-minute
    average) at the run's start; its scenario and robot come from this process's caches
    (:func:`cached_scenario`, :func:`cached_robot`: the same bits as built anew)."""
    from .peers import is_peer, run_peer
    from .runner import run

    start = time.perf_counter()
    row: dict[str, Any] = {"id": case.id, "scenario": case.scenario, "solver": case.solver,
                           "case": case.case, "seed": case.seed,
                           "parameters": _params(case.parameters)}  # fmt: skip
    try:
        row.update(provenance(), load=os.getloadavg()[0])
        scenario, sets = scenario_and_sets(case)
        built = cached_robot(case.scenario, sets)
        if is_peer(case.solver):
            result = run_peer(scenario, case.solver, stop, priority="scenario", built=built)
        else:
            result = run(scenario, solver=case.solver, stop=stop, built=built, closest=False)
        m = result.metrics()
        row.update(
            status=result.status, steps=result.steps, final_task_error=m["final_task_error"],
            max_closure_position_m=m["max_closure_position_error"],
            max_closure_rotation_rad=m["max_closure_rotation_error"],
            limit_violations=m["limit_violations"], max_violation=m["max_violation"],
            min_limit_margin_rad=m["min_joint_limit_margin"],
            non_finite=bool(result.steps and not np.all(np.isfinite(result.q))),
            step_us_median=m["step_time_us"]["median"],
        )  # fmt: skip
        figures = m["figures"]  # (run_figures of the run, as metrics made them)
        row.update((name, figures[name]) for name in FIGURES)
    except Exception as exc:
        row.update(status=f"error: {type(exc).__name__}: {exc}", steps=0)
    row["wall_s"] = time.perf_counter() - start
    return row


# -- the table -----------------------------------------------------------------------------------
HEADER = ",".join(COLUMNS)
_INTEGERS = ("seed", "steps", "limit_violations")
_FLOATS = ("final_task_error", "max_closure_position_m", "max_closure_rotation_rad",
           "max_violation", "min_limit_margin_rad", "step_us_median", "wall_s", "load",
           *FIGURES)  # fmt: skip
#: how many of a table's bad rows a message names (the others counted)
NAMED = 5


def lock_path(table: Path) -> Path:
    """The lock file of a table: ``.NAME.lock`` beside it."""
    return table.with_name(f".{table.name}.lock")


def torn_path(table: Path) -> Path:
    """Where a table's rows set aside go: ``NAME.torn`` beside it."""
    return table.with_name(f"{table.name}.torn")


@dataclass(frozen=True)
class BadRow:
    """A line of a table that is not one whole row of it, or a second row of one run."""

    line: int  #: in the file, the header being line 1
    reason: str
    id: str | None  #: the run it stands for, when its id can be read
    raw: bytes  #: the line as it is in the file (with its line end, if any)

    def describe(self) -> str:
        run = f" (run {shorten(self.id)})" if self.id else ""
        return f"line {self.line}: {self.reason}{run}"


@dataclass
class TableContents:
    """A sweep table as read (:func:`read_table`): its whole rows, each run once (the first), the
    lines as they are in the file, and the lines that are not whole rows or repeat a run."""

    path: Path
    rows: list[dict[str, str]]
    raws: list[bytes]
    torn: list[BadRow]
    duplicates: list[BadRow]
    header: bool  #: the file has the header (an empty file or a header cut short has not)
    ended: bool = True  #: the file ends with a line end (or is empty)
    #: the header's columns: :data:`COLUMNS`, or an older table's (:func:`columns_of`); a row has
    #: every one of COLUMNS, those its table has not empty
    columns: tuple[str, ...] = COLUMNS
    lines: list[int] = field(default_factory=list)  #: each row's line in the file

    @property
    def whole(self) -> bool:
        return not self.torn and not self.duplicates

    @property
    def ids(self) -> set[str]:
        return {r["id"] for r in self.rows}

    def being_written(self) -> TableContents:
        """The table as a sweep writing it now leaves it between two writes: its last line, cut
        short with no line end, is the row being written (not counted, and not a problem)."""
        tail = [b for b in self.torn if not b.raw.endswith(b"\n")]
        torn = [b for b in self.torn if b.raw.endswith(b"\n")]
        return TableContents(self.path, self.rows, self.raws, torn, self.duplicates,
                             self.header, True, self.columns, self.lines) if tail else self  # fmt: skip

    def problems(self) -> str:
        """What is wrong, in one line ("" if whole)."""
        parts = []
        for kind, bad in (("torn", self.torn), ("duplicate", self.duplicates)):
            if bad:
                named = "; ".join(b.describe() for b in bad[:NAMED])
                more = f"; and {len(bad) - NAMED} more" if len(bad) > NAMED else ""
                parts.append(f"{len(bad)} {kind} row{'s' if len(bad) > 1 else ''}: {named}{more}")
        return "; ".join(parts)


def writer_of(table: Path) -> str | None:
    """Who holds the table's lock (a sweep writing it now, in words), or None."""
    lock = lock_path(table)
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return read_holder(lock)
    finally:
        os.close(fd)  # (a shared lock had: released with the file)
    return None


def check_table_path(text: str, field: str = "--out") -> Path:
    """The path of a table to write, checked without touching it (FolderError naming ``field``):
    a path (not empty), not compressed, not a folder or a device, in a folder that exists; an
    existing file must open for writing."""
    if not isinstance(text, str) or not text.strip() or "\x00" in text:
        raise FolderError(f"{field}: expected the path of a CSV table, got {shorten(text)}")
    path = Path(text)
    where = f"{field}: {shorten_path(path)}"
    if path.name.lower().endswith((".gz", ".gzip", ".bz2", ".xz", ".zst", ".zip")):
        raise FolderError(
            f"{where}: a compressed table cannot be written a row at a time; give a .csv path "
            "(compress it when the sweep is done: sweep-report reads a .csv.gz)"
        )
    try:
        info: os.stat_result | None = path.stat()
    except FileNotFoundError:
        info = None
    except OSError as exc:  # a name too long, a file as a folder of the path
        raise FolderError(f"{where} cannot be used: {exc.strerror or exc}") from None
    if info is None:
        parent = path.parent
        if not parent.is_dir():
            raise FolderError(f"{where}: its folder {shorten_path(parent)} "
                              + ("is not a folder" if parent.exists() else "does not exist"))  # fmt: skip
        return path
    if path.is_symlink():  # the table is the file it names (its lock and rewrites beside it)
        path = path.resolve()
    if stat.S_ISDIR(info.st_mode):
        raise FolderError(f"{where} is a folder; expected a CSV file in it, e.g. "
                          f"{shorten_path(path / 'table.csv')}")  # fmt: skip
    if not stat.S_ISREG(info.st_mode):
        raise FolderError(f"{where} is not a regular file (a device, a pipe or a socket); "
                          "expected a CSV file")  # fmt: skip
    try:
        os.close(os.open(path, os.O_WRONLY | os.O_APPEND))
    except OSError as exc:
        raise FolderError(f"{where} cannot be written: {exc.strerror or exc}") from None
    return path


def read_table(path: str | Path, field: str = "TABLE", compressed: bool = True,
               empty_ok: bool = False) -> TableContents:  # fmt: skip
    """Read a sweep table (a CSV file, or one compressed with gzip when ``compressed``), every line
    checked: a whole row has its line end, a field for each of its header's columns (those of
    :data:`COLUMNS`, or an older table's: :func:`columns_of`), its numbers as numbers, its case
    one of :data:`CASES`, and an id made of its scenario, solver, case, seed and parameters. ScenarioError
    naming ``field`` if it is no sweep table (its first line not the header; an empty file or a
    header cut short too, unless ``empty_ok``: a table a sweep is to start)."""
    p = Path(path)
    where = f"{field}: {shorten_path(p)}"
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(f"{field}: no sweep table at {shorten_path(p)}") from None
    except OSError as exc:
        raise ScenarioError(f"{where} cannot be read: {exc.strerror or exc}") from None
    if data[:2] == b"\x1f\x8b":  # a gzip file's magic (docs/data's table)
        if not compressed:
            raise FolderError(f"{where} is compressed (gzip); a sweep appends to a plain CSV table")
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError, zlib.error) as exc:
            raise ScenarioError(f"{where} is not a sweep table (a CSV file, or one compressed with "
                                f"gzip): {exc}") from None  # fmt: skip
    contents = TableContents(p, [], [], [], [], header=False)
    if not data:
        if not empty_ok:
            raise ScenarioError(f"{where} is empty: not a sweep table (no header)")
        return contents
    lines = data.split(b"\n")
    tail = lines.pop()  # after the last line end: b"" for a file that ends whole
    contents.ended = not tail
    pieces = [(line + b"\n", True) for line in lines] + ([(tail, False)] if tail else [])
    first, ended = pieces[0]
    head = first.rstrip(b"\r\n").decode("utf-8", errors="replace")
    columns = columns_of(head)
    if columns is None:
        if not ended and HEADER.startswith(head) and empty_ok:  # the header itself cut short
            contents.torn.append(BadRow(1, "the header cut short (no line end)", None, first))
            return contents
        raise ScenarioError(f"{where} is not a sweep table (its first line: {shorten(head)}); "
                            f"expected the columns {HEADER}")  # fmt: skip
    contents.header = True
    contents.columns = columns
    missing = {c: "" for c in COLUMNS if c not in columns}  # (an older table's)
    seen: dict[str, int] = {}
    for number, (raw, ended) in enumerate(pieces[1:], start=2):
        text = raw.rstrip(b"\r\n")
        if ended and not text:
            continue  # a blank line
        fields, reason = _fields(text, columns)
        run = fields[0] if fields and len(fields) > 1 and "|" in fields[0] else None
        if not ended:  # the last line, with no line end: a write cut short
            reason = "cut short (no line end" + (f"; {reason})" if reason else ")")
        if reason is not None:
            contents.torn.append(BadRow(number, reason, run, raw))
            continue
        row = dict(zip(columns, fields, strict=True))
        row.update(missing)
        if row["id"] in seen:
            contents.duplicates.append(
                BadRow(number, f"a second row of the run on line {seen[row['id']]}", row["id"], raw)
            )
            continue
        seen[row["id"]] = number
        contents.rows.append(row)
        contents.raws.append(raw)
        contents.lines.append(number)
    return contents


def columns_of(head: str) -> tuple[str, ...] | None:
    """The columns a table's header line names: :data:`COLUMNS`, or an older table's (the 17 of
    :data:`BASE_COLUMNS`, then some of the later columns in their order: a table written before
    them); None if it is no sweep table's header."""
    if head == HEADER:
        return COLUMNS
    names = tuple(head.split(","))
    extra = names[len(BASE_COLUMNS) :]
    if names[: len(BASE_COLUMNS)] != BASE_COLUMNS or len(set(extra)) != len(extra):
        return None
    later = COLUMNS[len(BASE_COLUMNS) :]
    return names if tuple(c for c in later if c in extra) == extra else None


def _fields(text: bytes, columns: tuple[str, ...] = COLUMNS) -> tuple[list[str], str | None]:
    """A line's fields, and what makes it no whole row (None if it is one)."""
    try:
        line = text.decode("utf-8")
    except UnicodeDecodeError as exc:
        return [], f"not UTF-8 text ({exc.reason} at byte {exc.start})"
    try:
        fields = next(csv.reader([line], strict=True), [])
    except csv.Error as exc:
        return [], f"not a CSV row ({exc})"
    if len(fields) != len(columns):
        return fields, f"{len(fields)} fields, expected {len(columns)}"
    row = dict(zip(columns, fields, strict=True))
    for name in _INTEGERS:
        if not (row[name].isdigit() or (row[name] == "" and name != "seed")):
            return fields, f"{name} {shorten(row[name])} is not a count"
    for name in _FLOATS:
        try:
            if row.get(name):
                float(row[name])
        except ValueError:
            return fields, f"{name} {shorten(row[name])} is not a number"
    if row["non_finite"] not in ("True", "False", ""):
        return fields, f"non_finite {shorten(row['non_finite'])} is not True or False"
    if not row["status"]:
        return fields, "no status"
    if row["case"] not in CASES:
        return fields, f"case {shorten(row['case'])} is not one of {', '.join(CASES)}"
    if row["id"] != row_id(
        row["scenario"], row["solver"], row["case"], row["seed"], row["parameters"]
    ):
        return fields, "its id is not its scenario|solver|case|seed|parameters (rows run together?)"
    return fields, None


class SweepTable:
    """The table a sweep writes (module docstring), a context manager: opening checks the path
    (:func:`check_table_path`), takes the lock (a second sweep refused naming the first), reads the
    table and sets its bad rows aside (``retry_errors``: its rows that ended in error too);
    :meth:`add` appends one row whole."""

    def __init__(self, path: str | Path, label: str, field: str = "--out",
                 retry_errors: bool = False) -> None:  # fmt: skip
        self.text = str(path)
        self.path = Path(path)
        self.label = label
        self.field = field
        self.retry_errors = retry_errors
        self.ids: set[str] = set()
        self.set_aside: list[BadRow] = []  #: the torn and duplicate rows moved to torn_path
        self.retried: list[str] = []  #: the ids of the error rows taken out to be run again
        #: an older table's columns and rows, given the columns of COLUMNS it had not (empty)
        self.extended: tuple[tuple[str, ...], int] | None = None
        self._lock_fd: int | None = None
        self._fd: int | None = None

    def __enter__(self) -> SweepTable:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def where(self) -> str:
        return f"{self.field}: {shorten_path(self.path)}"

    def open(self) -> None:
        self.path = check_table_path(self.text, self.field)
        self._lock()
        try:
            self._recover()
        except BaseException:
            self.close()
            raise

    def _lock(self) -> None:
        lock = lock_path(self.path)
        for _ in range(10):  # a lock file removed between our open and our flock: open it again
            try:
                fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise FolderError(f"{self.where}: cannot write in its folder (its lock file "
                                  f"{lock.name}): {exc.strerror or exc}") from None  # fmt: skip
            take_lock(fd, lock, f"{self.where} is in use by another sweep", "table")
            try:
                same = os.stat(lock).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        else:  # pragma: no cover - ten sweeps in a row ending as this one started
            raise FolderError(f"{self.where}: its lock file {lock.name} keeps being replaced")
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, holder_text(self.label).encode(), 0)
        except OSError as exc:
            os.close(fd)
            raise FolderError(f"{self.where}: cannot write its lock file {lock.name}: "
                              f"{exc.strerror or exc}") from None  # fmt: skip
        self._lock_fd = fd

    def _recover(self) -> None:
        """Read the table; set its bad rows aside (and the error rows, to retry them)."""
        for tmp in self.path.parent.glob(f".{glob.escape(self.path.name)}.*.tmp"):
            tmp.unlink(missing_ok=True)  # a rewrite cut short (we hold the lock)
        if not self.path.exists():
            return
        contents = read_table(self.path, self.field, compressed=False, empty_ok=True)
        keep = list(zip(contents.rows, contents.raws, strict=True))
        if self.retry_errors:
            self.retried = [r["id"] for r, _ in keep if r["status"].startswith("error")]
            keep = [(r, raw) for r, raw in keep if not r["status"].startswith("error")]
        self.set_aside = sorted(contents.torn + contents.duplicates, key=lambda b: b.line)
        if contents.header and contents.columns != COLUMNS:  # an older table: its rows given
            self.extended = (contents.columns, len(keep))  # the columns it has not, empty
            keep = [(r, _line(r)) for r, _ in keep]
        if self.set_aside or self.retried or not contents.ended or self.extended:
            self._rewrite([raw for _, raw in keep])
        self.ids = {r["id"] for r, _ in keep}

    def _rewrite(self, raws: list[bytes]) -> None:
        """Move the bad rows to torn_path, and the table to its header and ``raws``, atomically."""
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            if self.set_aside:
                side = os.open(torn_path(self.path), os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
                try:
                    for bad in self.set_aside:
                        _write_all(side, bad.raw if bad.raw.endswith(b"\n") else bad.raw + b"\n")
                    os.fsync(side)
                finally:
                    os.close(side)
            with interrupts_held():
                with tmp.open("wb") as fh:
                    fh.write((HEADER + "\r\n").encode())
                    fh.writelines(raws)
                    fh.flush()
                    os.fsync(fh.fileno())
                os.chmod(tmp, stat.S_IMODE(self.path.stat().st_mode))
                os.replace(tmp, self.path)
                _fsync_folder(self.path.parent)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise OutputError(exc.errno, f"could not set the bad rows of {shorten_path(self.path)} "
                              f"aside: {exc.strerror or exc}; the table is as it was") from None  # fmt: skip

    def add(self, row: dict[str, Any]) -> None:
        """Append one row as one line, in one write, fsync'ed; a write that fails is taken back
        (OutputError: the table keeps its whole rows)."""
        data = _line(row)
        with interrupts_held():  # a second Ctrl-C comes after the row, never in its middle
            try:
                if self._fd is None:
                    self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
                    if os.fstat(self._fd).st_size == 0:
                        self._write(self._fd, (HEADER + "\r\n").encode())
                size = os.fstat(self._fd).st_size
            except OSError as exc:
                raise self._failed(exc) from None
            try:
                self._write(self._fd, data)
                os.fsync(self._fd)
            except OSError as exc:
                with contextlib.suppress(OSError):  # else the next sweep sets the cut row aside
                    os.ftruncate(self._fd, size)
                raise self._failed(exc) from None
        self.ids.add(str(row.get("id")))

    @staticmethod
    def _write(fd: int, data: bytes) -> None:
        _write_all(fd, data)

    def _failed(self, exc: OSError) -> OutputError:
        return OutputError(exc.errno, f"could not write a row to {shorten_path(self.path)}: "
                           f"{exc.strerror or exc}; the table keeps its whole rows (rerun to go on)")  # fmt: skip

    def close(self) -> None:
        with interrupts_held():
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None
            if self._lock_fd is not None:
                lock_path(self.path).unlink(missing_ok=True)  # (while still holding it)
                os.close(self._lock_fd)
                self._lock_fd = None


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def _fsync_folder(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _line(row: dict[str, Any]) -> bytes:
    """A row as one CSV line (its cells on one line: line ends in a status become spaces)."""
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\r\n").writerow([_cell(row.get(k)) for k in COLUMNS])
    return buffer.getvalue().encode("utf-8")


def _cell(value: Any) -> Any:
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    if isinstance(value, str):
        return value.replace("\r\n", " ").replace("\n", " ").replace("\r", " ")
    return "" if value is None else value


def done_ids(table: Path) -> set[str]:
    """The ids of the whole rows a table already has (each run once)."""
    if not table.is_file():
        return set()
    return read_table(table, compressed=False, empty_ok=True).ids


# -- the report ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReportRow:
    """One scenario × solver of a sweep table: how many runs it has (and the sweep file asks for),
    how many a peer could not express (its task beyond the peer's terms: not failures), how many
    did not end ``ok`` (and in which case kinds), how many had a non-finite q, how many passed a
    joint position or velocity limit and by how much at most (rad or rad/s), and the worst closure
    error (m)."""

    scenario: str
    solver: str
    runs: int
    expected: int | None
    inexpressible: int
    not_ok: int
    not_ok_cases: dict[str, int]
    non_finite: int
    violating: int
    max_violation: float
    max_closure_m: float
    statuses: dict[str, int]

    @property
    def rate(self) -> float:
        """The share of its runs that did not end ``ok`` (of those its solver could express)."""
        ran = self.runs - self.inexpressible
        return self.not_ok / ran if ran else 0.0


#: the status of a run whose task its peer cannot express (scenarios.peers)
INEXPRESSIBLE = "not expressible"


def _number(value: str | None) -> float:
    try:
        return float(value) if value not in (None, "") else 0.0
    except ValueError:
        return 0.0


def report(table: str | Path | TableContents, spec: SweepSpec | None = None) -> list[ReportRow]:
    """The sweep table's rows by scenario and solver (in the sweep file's order when ``spec`` is
    given, with the runs it asks for; else in the table's order). Whole rows only, each run once
    (:func:`read_table`; its ``problems`` name the others). A failed status is counted by its
    kind, the text before its first colon and any step number (``failed at step k``)."""
    contents = table if isinstance(table, TableContents) else read_table(table)
    groups: dict[tuple[str, str], list[dict[str, str]]] = {}
    for r in contents.rows:
        groups.setdefault((r["scenario"], r["solver"]), []).append(r)
    expected: dict[tuple[str, str], int] = {}
    if spec is not None:
        for case in spec.runs():
            key = (case.scenario, case.solver)
            expected[key] = expected.get(key, 0) + 1
        order = list(expected) + [k for k in groups if k not in expected]
    else:
        order = list(groups)
    out = []
    for key in order:
        runs = groups.get(key, [])
        inexpressible = sum(r["status"].startswith(INEXPRESSIBLE) for r in runs)
        bad = [r for r in runs if r["status"] != "ok" and not r["status"].startswith(INEXPRESSIBLE)]
        cases: dict[str, int] = {}
        statuses: dict[str, int] = {}
        for r in bad:
            cases[r["case"]] = cases.get(r["case"], 0) + 1
            kind = r["status"].split(":")[0].strip()
            if kind.startswith("failed at step"):
                kind = "failed"
            statuses[kind] = statuses.get(kind, 0) + 1
        out.append(ReportRow(
            scenario=key[0], solver=key[1], runs=len(runs), expected=expected.get(key),
            inexpressible=inexpressible, not_ok=len(bad), not_ok_cases=cases,
            non_finite=sum(r["non_finite"] == "True" for r in runs),
            violating=sum(_number(r["limit_violations"]) > 0 for r in runs),
            max_violation=max((_number(r["max_violation"]) for r in runs), default=0.0),
            max_closure_m=max((_number(r["max_closure_position_m"]) for r in runs), default=0.0),
            statuses=statuses,
        ))  # fmt: skip
    return out


def mixed_provenance(contents: TableContents) -> list[str]:
    """What in a table's whole rows says they were not all run by one code: more than one
    ``commit`` (or rows with none: written before rows carried it; a ``+dirty`` one said to be no
    commit's code), more than one set of package ``versions``; one line each, naming each value
    with its count of rows and the line of its first ([] when all agree)."""
    out = []
    for column, what in (("commit", "commits"), ("versions", "package versions")):
        first: dict[str, int] = {}
        count: dict[str, int] = {}
        for row, line in zip(contents.rows, contents.lines, strict=True):
            value = row.get(column, "")
            first.setdefault(value, line)
            count[value] = count.get(value, 0) + 1
        dirty = column == "commit" and any(v.endswith("+dirty") for v in count)
        if len(count) < 2:
            continue
        named = "; ".join(f"{shorten_text(v, 200) if v else 'none recorded (written before the column)'}: "
                          f"{count[v]:,} row{'s' if count[v] != 1 else ''} from line {first[v]}"
                          for v in sorted(count, key=first.__getitem__))  # fmt: skip
        text = f"rows of {len(count)} {what} ({named})"
        if dirty:
            text += "; '+dirty': the code had changes not committed, so no commit names it"
        out.append(text)
    return out


def completeness(contents: TableContents, spec: SweepSpec) -> tuple[bool, str]:
    """Whether the table has every run the sweep file asks for, each once in a whole row and
    nothing else torn or repeated, and that in words."""
    wanted = [c.id for c in spec.runs()]
    have = contents.ids
    missing = [i for i in wanted if i not in have]
    other = len(have - set(wanted))
    extra = f"; {other} row{'s' if other != 1 else ''} not of this sweep file" if other else ""
    if not missing and contents.whole:
        return True, f"complete: all {len(wanted)} runs the sweep file asks for, each once{extra}"
    text = (
        f"not complete: {len(wanted) - len(missing)} of {len(wanted)} runs the sweep file asks for"
    )
    if missing:
        text += f", {len(missing)} missing (the first: {shorten(missing[0])})"
    if not contents.whole:
        text += "; the table has torn or duplicate rows (a rerun of the sweep sets them aside)"
    return False, text + extra


def format_report(rows: list[ReportRow], markdown: bool = False) -> str:
    """The report as a text table (or a Markdown one)."""
    header = ["scenario", "solver", "runs", "cannot express", "not ok", "rate", "non-finite",
              "past a limit", "max excess", "max closure m", "not ok by case", "statuses"]  # fmt: skip
    body = []
    for r in rows:
        runs = f"{r.runs}" + (f"/{r.expected}" if r.expected is not None else "")
        body.append([
            r.scenario, r.solver, runs, str(r.inexpressible), str(r.not_ok), f"{100 * r.rate:.2f} %",
            str(r.non_finite),
            str(r.violating), f"{r.max_violation:.2g}", f"{r.max_closure_m:.1e}",
            ", ".join(f"{k} {v}" for k, v in sorted(r.not_ok_cases.items())) or "-",
            ", ".join(f"{k} {v}" for k, v in sorted(r.statuses.items())) or "-",
        ])  # fmt: skip
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in body]
        return "\n".join(lines)
    widths = [max(len(h), *(len(row[i]) for row in body)) if body else len(h)
              for i, h in enumerate(header)]  # fmt: skip
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))]
    lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in body]
    return "\n".join(line.rstrip() for line in lines)


# -- running it ----------------------------------------------------------------------------------
Rows = Generator[dict[str, Any], None, None]


def run_local(cases: Iterable[Case], stop: threading.Event | None = None) -> Rows:
    """The rows in this process, one after the other (the reference for the distributed run).
    ``stop`` ends them after the current run's step: that run's row is dropped (it is run again
    by the next sweep)."""
    for case in cases:
        if stop is not None and stop.is_set():
            return
        row = run_case(case, stop)
        if stop is not None and stop.is_set() and str(row["status"]).startswith("interrupted"):
            return
        yield row


#: the settings of a LocalCluster of :func:`dask_client`: no profiler (:func:`no_profiling`), and
#: the event loops' diagnostics and the memory checks at a slower pace than Dask's defaults (the
#: loop's tick 20 ms, the system monitor 0.5 s, the worker's memory monitor 0.1 s, for the
#: dashboard's plots: a sweep's cluster has none), still within a run's time; an idle cluster of
#: two workers here then takes 2.0 % of a core in all, against 8.2 % (bench/bench_sweep.py's
#: cluster is this one)
LOCAL_CLUSTER = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
}


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None,
                timeout: float | None = None) -> Iterator[Any]:  # fmt: skip
    """A Dask client: of a LocalCluster of ``workers`` processes (default one per core, one thread
    each; its scheduler's ``allowed-failures`` :data:`RETRIES`), or of the scheduler at
    ``scheduler``, waited for at most ``timeout`` s (default :data:`SCHEDULER_TIMEOUT`;
    ScenarioError naming ``--scheduler`` if it does not answer)."""
    from dask import config
    from distributed import Client, LocalCluster

    if scheduler is None:
        # A Ctrl-C at the terminal reaches the whole process group: it is this process's to
        # handle (the sweep stops, then closes its cluster), so the worker processes ignore it:
        # they are started with SIGINT ignored (a disposition a new process keeps), and a worker
        # started again later ignores it from its setup on (_IgnoreInterrupts).
        ignoring = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if ignoring else None
        try:
            with config.set({**LOCAL_CLUSTER, "distributed.scheduler.allowed-failures": RETRIES}):
                cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                       threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.ERROR)  # fmt: skip
        finally:
            if ignoring:
                signal.signal(signal.SIGINT, previous)
        with cluster, Client(cluster) as client:
            client.register_plugin(_ignore_interrupts())
            yield client
        return
    wait = SCHEDULER_TIMEOUT if timeout is None else timeout
    try:
        client = _client(Client, scheduler, wait)
    except (ValueError, TypeError) as exc:
        raise ScenarioError(
            f"--scheduler: expected an address like tcp://HOST:PORT, got {shorten(scheduler)} "
            f"({shorten_text(str(exc))})"
        ) from None
    except OSError:
        raise ScenarioError(
            f"--scheduler: no Dask scheduler answered at {shorten(scheduler)} within {wait:g} s; "
            "start one (dask scheduler --port PORT) or check the address"
        ) from None
    try:
        yield client
    finally:
        client.close()


#: how many times a client's start is tried when distributed's own event-loop thread does not start
LOOP_TRIES = 3


def _client(client_class: Any, scheduler: str, wait: float) -> Any:
    """``Client(scheduler, timeout=wait)``, tried again when distributed's event-loop thread did not
    start within distributed's own 10 s (an AssertionError from its ``LoopRunner``: seen once on a
    2-core machine under a load of 4-5, before any connection was tried); after
    :data:`LOOP_TRIES` tries, a ScenarioError saying so."""
    for attempt in range(LOOP_TRIES):
        try:
            return client_class(scheduler, timeout=wait)
        except AssertionError:
            if attempt == LOOP_TRIES - 1:
                raise ScenarioError(
                    f"--scheduler: Dask's client did not start its event loop ({LOOP_TRIES} tries "
                    "of distributed's 10 s): the machine is too busy; try again"
                ) from None
    raise AssertionError("not reached")


def _ignore_interrupts() -> Any:
    """A Dask worker plugin: the worker process ignores SIGINT (its main thread, at setup)."""
    from distributed import WorkerPlugin

    class IgnoreInterrupts(WorkerPlugin):
        name = "qpctrl-ignore-interrupts"

        def setup(self, worker: Any) -> None:
            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGINT, signal.SIG_IGN)

    return IgnoreInterrupts()


#: how many more times a task is tried when its worker dies (``allowed-failures``, ``retries``)
RETRIES = 2


def run_dask(cases: list[Case], workers: int | None = None, scheduler: str | None = None,
             retries: int = RETRIES, stop: threading.Event | None = None,
             client: Any = None) -> Rows:  # fmt: skip
    """The rows from Dask as they finish (on ``client``, else on :func:`dask_client`'s), a task
    making a batch of up to :data:`MAX_BATCH` runs (:func:`batch_size`). A task whose worker dies
    is retried: by the scheduler (``allowed-failures``), and by this function when its result
    cannot be had (a worker killed holding finished rows), up to ``retries`` more times. ``stop``
    ends it at once, even with no worker to run anything: the rows of the tasks finished by then
    are yielded, the others let go (a batch under way is run again by the next sweep).

    What reaches where: ``allowed-failures`` is the scheduler's: a LocalCluster of
    :func:`dask_client` is made with it (:data:`RETRIES`), and any scheduler (an external one too)
    has it set through the client for the sweep (:func:`allowed_failures`, its own value given back
    at the end); the workers' profilers are off, a LocalCluster's from their start, an external
    cluster's workers' stopped for the sweep (:func:`no_profiling`); ``retries`` goes with each task; a worker takes nothing else from here (a
    run reads no Dask setting). A LocalCluster's workers ignore SIGINT (:func:`dask_client`);
    an external scheduler's are not in this terminal's process group."""
    if client is None:
        with (dask_client(workers, scheduler) as own, allowed_failures(own, retries),
              no_profiling(own)):  # fmt: skip
            yield from _dask_rows(own, cases, retries, stop)
    else:
        with allowed_failures(client, retries), no_profiling(client):
            yield from _dask_rows(client, cases, retries, stop)


#: a Dask worker's statistical profiler (its stack sampled every 10 ms, for the dashboard):
#: a quarter of a run's CPU time on a worker here (bench/bench_sweep.py), so off for a sweep
_PROFILER = ("profile", "profile-cycle")


@contextlib.contextmanager
def no_profiling(client: Any) -> Iterator[int]:
    """The workers' profilers (:data:`_PROFILER`: the dashboard's profile) stopped for the block,
    through ``client`` (``client.run``, on each worker's event loop; a function sent by value), and
    started again after on the workers they ran on; yields how many were stopped. A LocalCluster of
    :func:`dask_client` has none (made so); a worker that joins during the sweep keeps its own."""

    def switch(dask_worker: Any, on: bool = False) -> bool:  # (run on each worker)
        callbacks = [dask_worker.periodic_callbacks.get(name) for name in _PROFILER]
        running = any(c is not None and c.is_running() for c in callbacks)
        for c in callbacks:
            if c is not None and on:
                c.start()
            elif c is not None:
                c.stop()
        return running

    stopped = [w for w, running in client.run(switch).items() if running]
    try:
        yield len(stopped)
    finally:
        with contextlib.suppress(Exception):  # (a scheduler gone: nothing to start again)
            alive = set(client.scheduler_info().get("workers", {})) if stopped else set()
            # only on the workers still there: a killed worker's address would be waited for
            # (distributed's 30 s connect timeout) before the sweep could return
            if back := [w for w in stopped if w in alive]:
                client.run(switch, on=True, workers=back, on_error="ignore")


@contextlib.contextmanager
def allowed_failures(client: Any, count: int) -> Iterator[int]:
    """The scheduler's ``allowed-failures`` (how many workers may die running a task before it is
    given up) set to ``count`` for the block, through ``client`` (``run_on_scheduler``: a function
    sent by value, so the scheduler needs no qpctrl), and given back after; yields the value the
    scheduler had."""

    def swap(dask_scheduler: Any, value: int | None = None) -> int:  # (run on the scheduler)
        previous = int(dask_scheduler.allowed_failures)
        if value is not None:
            dask_scheduler.allowed_failures = value
        return previous

    previous = int(client.run_on_scheduler(swap, value=count))
    try:
        yield previous
    finally:
        if previous != count:  # (a LocalCluster of dask_client's has it from its start)
            with contextlib.suppress(Exception):  # (a scheduler gone: nothing to give back)
                client.run_on_scheduler(swap, value=previous)


#: the most runs one Dask task makes (:func:`batch_size`; bench/bench_sweep.py, 2026-12-24: 2
#: workers 1.38× one process at 4, 1.51× at 16, the client's CPU 8 → 5 ms a run)
MAX_BATCH = 16


def batch_size(runs: int, threads: int) -> int:
    """How many runs one Dask task makes: each task costs the scheduler and the client some ms of
    this process's CPU (about 5 ms here), as much as a tenth of a run, so runs go by up to
    :data:`MAX_BATCH` a task, while every worker thread still gets at least 4 tasks (the last
    tasks keep every worker busy); 1 for a sweep too small."""
    return max(1, min(MAX_BATCH, runs // (4 * max(1, threads))))


def batches(cases: list[Case], size: int) -> list[list[Case]]:
    """``cases`` in batches of at most ``size``, each every k-th case from its first (k the number
    of batches): a mix of the sweep's scenarios and solvers (a run of the 6-D pose costs three of a
    point's), so that the batches take about as long and the last ones end together. Batches of
    consecutive cases ended a sweep of 120 runs on 2 workers with one worker alone on the last 6-D
    batch: 2 workers then gave 78-89 % of what two plain processes did, 94 % spread
    (bench/bench_sweep.py)."""
    count = -(-len(cases) // max(1, size))
    return [cases[i::count] for i in range(count)]


def run_cases(cases: list[Case]) -> list[dict[str, Any]]:
    """The rows of a batch of cases, one after the other (a Dask task: :func:`run_case` each)."""
    return [run_case(c) for c in cases]


def _lost_row(case: Case, attempts: int, exc: Exception) -> dict[str, Any]:
    return {"id": case.id, "scenario": case.scenario, "solver": case.solver, "case": case.case,
            "seed": case.seed, "steps": 0, "parameters": _params(case.parameters),
            "status": f"error: lost {attempts} times on the cluster: {type(exc).__name__}: {exc}"}  # fmt: skip


def _dask_rows(client: Any, cases: list[Case], retries: int,
               stop: threading.Event | None) -> Rows:  # fmt: skip
    """The rows of ``cases`` on ``client``'s workers, by batches (:func:`batch_size`, each of cases
    spread over the sweep) as they finish; a batch lost with its worker is run again (its runs'
    rows come whole or not at all)."""
    from distributed import as_completed

    which: dict[str, tuple[list[Case], int]] = {}
    live: dict[str, Any] = {}
    size = batch_size(len(cases), sum(client.nthreads().values()))

    def submit(batch: list[Case], attempt: int) -> Any:
        key = f"cases-{zlib.crc32(batch[0].id.encode()):08x}-{len(which)}"
        future = client.submit(run_cases, batch, key=key, retries=retries, pure=False)
        which[key] = (batch, attempt)
        live[key] = future
        return future

    pending = as_completed([submit(batch, 0) for batch in batches(cases, size)])
    try:
        while not pending.is_empty():
            if stop is not None:
                if stop.is_set():
                    break
                if not pending.has_ready():
                    stop.wait(0.05)  # (a Ctrl-C is seen here, even when no row comes)
                    continue
            future = next(pending)
            key = str(future.key)
            live.pop(key, None)
            batch, attempt = which[key]
            try:
                rows = future.result()
            except Exception as exc:  # the rows were lost with their worker: run them again
                if attempt >= retries:
                    rows = [_lost_row(c, attempt + 1, exc) for c in batch]
                else:
                    pending.add(submit(batch, attempt + 1))
                    continue
            yield from rows
        else:
            return
        for key, future in list(live.items()):  # stopped: keep the rows finished meanwhile
            if future.status == "finished":
                live.pop(key)
                yield from future.result()
    finally:  # the tasks left are let go (dropped by the scheduler once the client has none)
        pending.clear()
        live.clear()


def sweep(spec: SweepSpec, table: str | Path, workers: int | None = None,
          scheduler: str | None = None, progress: Callable[[int, int], None] | None = None,
          stop: threading.Event | None = None, *, retry_errors: bool = False,
          say: Callable[[str], None] | None = None, label: str | None = None,
          timeout: float | None = None) -> dict[str, Any]:  # fmt: skip
    """Run the sweep's rows missing from ``table`` (``workers = 0``: in this process), appending
    each whole as it finishes (:class:`SweepTable`: locked, its bad rows set aside and run again,
    ``retry_errors``: its error rows too; ``say`` is told what was set aside). Returns a summary:
    rows run, skipped, not ok, steps, steps per second, rows set aside and retried, whether it was
    interrupted. ``stop`` (set by a Ctrl-C or SIGTERM) ends it with the rows done: they are in the
    table, and a rerun goes on from there. ``progress(done, total)`` is called at the start too."""
    cases = spec.runs()
    started = time.perf_counter()
    steps = failed = done = 0
    with contextlib.ExitStack() as stack:
        local = workers == 0 and scheduler is None
        client = None  # a scheduler named is asked first: one that does not answer costs nothing
        if scheduler is not None and workers != 0:
            client = stack.enter_context(dask_client(None, scheduler, timeout))
            threaded = {w: n for w, n in client.nthreads().items() if n > 1}
            if threaded and say is not None:
                say(f"--scheduler: {len(threaded)} of its workers run more than one thread (the "
                    f"first: {next(iter(threaded))}, {max(threaded.values())} threads): their runs "
                    "run side by side in one process (each thread its own robots), their step "
                    "times longer; start the workers with --nthreads 1 for step times of one run "
                    "at a time")  # fmt: skip
        label = label or f"qpctrl sweep {spec.name}"
        out = stack.enter_context(SweepTable(table, label, retry_errors=retry_errors))
        if say is not None:
            for line in _repairs(out):
                say(line)
        todo = [c for c in cases if c.id not in out.ids]
        if progress is not None:
            progress(0, len(todo))
        if local or not todo:
            rows = run_local(todo, stop)
        else:
            if client is None:
                client = stack.enter_context(dask_client(workers, None, timeout))
            rows = run_dask(todo, stop=stop, client=client)
        stack.callback(rows.close)  # (a failed write: the tasks left are cancelled at once)
        for row in rows:
            out.add(row)
            done += 1
            steps += int(row.get("steps") or 0)
            failed += row.get("status") != "ok"
            if progress is not None:
                progress(done, len(todo))
        set_aside, retried, path = len(out.set_aside), len(out.retried), out.path
    seconds = time.perf_counter() - started
    return {"rows": len(cases), "run": done, "skipped": len(cases) - len(todo), "not_ok": failed,
            "steps": steps, "seconds": seconds, "steps_per_second": steps / seconds if seconds else None,
            "interrupted": bool(stop is not None and stop.is_set() and done < len(todo)),
            "todo": len(todo), "set_aside": set_aside, "retried": retried,
            "torn_file": str(torn_path(path)) if set_aside else None}  # fmt: skip


def _repairs(table: SweepTable) -> list[str]:
    """What opening the table set aside and took out to run again, in lines for the user."""
    lines = []
    if table.set_aside:
        named = "; ".join(b.describe() for b in table.set_aside[:NAMED])
        more = f"; and {len(table.set_aside) - NAMED} more" if len(table.set_aside) > NAMED else ""
        n = len(table.set_aside)
        lines.append(f"{table.where}: set {n} row{'s' if n > 1 else ''} aside into "
                     f"{shorten_path(torn_path(table.path))} ({named}{more}); "
                     + ("its run is" if n == 1 else "their runs are") + " run again")  # fmt: skip
    if table.extended:
        had, n = table.extended
        new = [c for c in COLUMNS if c not in had]
        lines.append(f"{table.where}: a table of {len(had)} columns (written before {new[0]}); "
                     f"its {n} row{'s' if n != 1 else ''} given the {len(new)} new columns "
                     f"({', '.join(new)}), empty")  # fmt: skip
    if table.retried:
        n = len(table.retried)
        lines.append(f"--retry-errors: {n} row{'s' if n > 1 else ''} that ended in error taken "
                     "out of the table, to be run again")  # fmt: skip
    return lines
