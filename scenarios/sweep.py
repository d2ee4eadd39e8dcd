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

Each row has the run's inputs (scenario, solver, case, seed, the parameters), its status (a run that
fails or raises is a row with its status, never lost) and figures (steps, final task error, closure,
limit violations and the largest excess, smallest margin, any non-finite q, step time median, wall
time). The table (:class:`SweepTable`) stays whole:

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
  each, and names the lines that are not.

A worker that dies has its task retried by the Dask scheduler on another worker
(``allowed-failures``); ``stop`` (the first Ctrl-C or SIGTERM) ends the sweep with the rows done.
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

CASES = ("nominal", "reachable", "unreachable", "grasp")
COLUMNS = ("id", "scenario", "solver", "case", "seed", "parameters", "status", "steps",
           "final_task_error", "max_closure_position_m", "max_closure_rotation_rad",
           "limit_violations", "max_violation", "min_limit_margin_rad", "non_finite",
           "step_us_median", "wall_s")  # fmt: skip
_KEYS = ("name", "scenarios", "solvers", "cases", "seeds", "move", "hold", "beyond", "max_runs",
         "parameters")  # fmt: skip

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
    is the folder relative scenario files are in."""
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
        target = str(base / s) if s.endswith(".toml") and not Path(s).is_absolute() else s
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


# -- one run -------------------------------------------------------------------------------------
def scenario_of(case: Case) -> scenario_spec.Scenario:
    """The scenario of a case: the file with the case's parameters, its waypoints replaced by one
    move to the case's random target (module docstring)."""
    from .runner import build_robot

    sets = [f"{k}={literal(v)}" for k, v in case.parameters]
    base = scenario_spec.load(case.scenario, sets)
    if case.case == "nominal":
        return base
    rng = np.random.default_rng([case.seed, zlib.crc32(f"{case.scenario}|{case.case}".encode())])
    robot, q0 = build_robot(base)
    extra = []
    if case.case == "grasp":
        q0 = robot.random_configuration(rng, 0.1)
        extra = [f"initial.{n}={float(v)!r}" for n, v in zip(robot.joint_names, q0, strict=True)]
        base = scenario_spec.load(case.scenario, sets + extra)
        robot, q0 = build_robot(base)
    waypoint = _target(base, robot, case, rng)
    sets += [*extra, f"task.waypoints=[{waypoint}]", f"duration={case.move + case.hold!r}"]
    return scenario_spec.load(case.scenario, sets)


_REACH: dict[tuple[str, tuple[tuple[str, Any], ...]], float] = {}  #: per scenario, in a process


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

    chain, obj = ClosedChain(robot), ObjectFrame(robot)
    chain.update(robot.q_grasp)
    obj.update(chain)
    fixed = well_conditioned_scheme(chain)
    p0, R0 = obj.position.copy(), obj.rotation.copy()
    kind = scenario.task.type
    timing = f"duration = {case.move!r}, hold = {case.hold!r}"
    if case.case == "unreachable":
        key = (case.scenario, case.parameters)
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
    ``stop`` (in this process only) ends the run after its step: its status then says so."""
    from .peers import is_peer, run_peer
    from .runner import run

    start = time.perf_counter()
    row: dict[str, Any] = {"id": case.id, "scenario": case.scenario, "solver": case.solver,
                           "case": case.case, "seed": case.seed,
                           "parameters": _params(case.parameters)}  # fmt: skip
    try:
        scenario = scenario_of(case)
        result = (
            run_peer(scenario, case.solver, stop)
            if is_peer(case.solver)
            else run(scenario, solver=case.solver, stop=stop)
        )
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
    except Exception as exc:
        row.update(status=f"error: {type(exc).__name__}: {exc}", steps=0)
    row["wall_s"] = time.perf_counter() - start
    return row


# -- the table -----------------------------------------------------------------------------------
HEADER = ",".join(COLUMNS)
_INTEGERS = ("seed", "steps", "limit_violations")
_FLOATS = ("final_task_error", "max_closure_position_m", "max_closure_rotation_rad",
           "max_violation", "min_limit_margin_rad", "step_us_median", "wall_s")  # fmt: skip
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
                             self.header, ended=True) if tail else self  # fmt: skip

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
    checked: a whole row has its line end, the 17 fields of :data:`COLUMNS`, its numbers as
    numbers and an id made of its scenario, solver, case, seed and parameters. ScenarioError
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
    if head != HEADER:
        if not ended and HEADER.startswith(head) and empty_ok:  # the header itself cut short
            contents.torn.append(BadRow(1, "the header cut short (no line end)", None, first))
            return contents
        raise ScenarioError(f"{where} is not a sweep table (its first line: {shorten(head)}); "
                            f"expected the columns {HEADER}")  # fmt: skip
    contents.header = True
    seen: dict[str, int] = {}
    for number, (raw, ended) in enumerate(pieces[1:], start=2):
        text = raw.rstrip(b"\r\n")
        if ended and not text:
            continue  # a blank line
        fields, reason = _fields(text)
        run = fields[0] if fields and len(fields) > 1 and "|" in fields[0] else None
        if not ended:  # the last line, with no line end: a write cut short
            reason = "cut short (no line end" + (f"; {reason})" if reason else ")")
        if reason is not None:
            contents.torn.append(BadRow(number, reason, run, raw))
            continue
        row = dict(zip(COLUMNS, fields, strict=True))
        if row["id"] in seen:
            contents.duplicates.append(
                BadRow(number, f"a second row of the run on line {seen[row['id']]}", row["id"], raw)
            )
            continue
        seen[row["id"]] = number
        contents.rows.append(row)
        contents.raws.append(raw)
    return contents


def _fields(text: bytes) -> tuple[list[str], str | None]:
    """A line's fields, and what makes it no whole row (None if it is one)."""
    try:
        line = text.decode("utf-8")
    except UnicodeDecodeError as exc:
        return [], f"not UTF-8 text ({exc.reason} at byte {exc.start})"
    try:
        fields = next(csv.reader([line], strict=True), [])
    except csv.Error as exc:
        return [], f"not a CSV row ({exc})"
    if len(fields) != len(COLUMNS):
        return fields, f"{len(fields)} fields, expected {len(COLUMNS)}"
    row = dict(zip(COLUMNS, fields, strict=True))
    for name in _INTEGERS:
        if not (row[name].isdigit() or (row[name] == "" and name != "seed")):
            return fields, f"{name} {shorten(row[name])} is not a count"
    for name in _FLOATS:
        try:
            if row[name]:
                float(row[name])
        except ValueError:
            return fields, f"{name} {shorten(row[name])} is not a number"
    if row["non_finite"] not in ("True", "False", ""):
        return fields, f"non_finite {shorten(row['non_finite'])} is not True or False"
    if not row["status"]:
        return fields, "no status"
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
        if self.set_aside or self.retried or not contents.ended:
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


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None,
                timeout: float | None = None) -> Iterator[Any]:  # fmt: skip
    """A Dask client: of a LocalCluster of ``workers`` processes (default one per core, one thread
    each), or of the scheduler at ``scheduler``, waited for at most ``timeout`` s (default
    :data:`SCHEDULER_TIMEOUT`; ScenarioError naming ``--scheduler`` if it does not answer)."""
    from distributed import Client, LocalCluster

    if scheduler is None:
        # A Ctrl-C at the terminal reaches the whole process group: it is this process's to
        # handle (the sweep stops, then closes its cluster), so the worker processes ignore it:
        # they are started with SIGINT ignored (a disposition a new process keeps), and a worker
        # started again later ignores it from its setup on (_IgnoreInterrupts).
        ignoring = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if ignoring else None
        try:
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                   processes=True, dashboard_address=None,
                                   silence_logs=logging.ERROR)  # fmt: skip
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


def run_dask(cases: list[Case], workers: int | None = None, scheduler: str | None = None,
             retries: int = 2, stop: threading.Event | None = None,
             client: Any = None) -> Rows:  # fmt: skip
    """The rows from Dask as they finish (on ``client``, else on :func:`dask_client`'s). A task
    whose worker dies is retried: by the scheduler (``allowed-failures``), and by this function
    when its result cannot be had (a worker killed holding a finished row), up to ``retries`` more
    times. ``stop`` ends it at once, even with no worker to run anything: the rows finished by then
    are yielded, the others let go."""
    from dask import config

    with config.set({"distributed.scheduler.allowed-failures": retries}):
        if client is None:
            with dask_client(workers, scheduler) as own:
                yield from _dask_rows(own, cases, retries, stop)
        else:
            yield from _dask_rows(client, cases, retries, stop)


def _dask_rows(client: Any, cases: list[Case], retries: int,
               stop: threading.Event | None) -> Rows:  # fmt: skip
    from distributed import as_completed

    which: dict[str, tuple[Case, int]] = {}
    live: dict[str, Any] = {}

    def submit(case: Case, attempt: int) -> Any:
        key = f"case-{zlib.crc32(case.id.encode()):08x}-{len(which)}"
        future = client.submit(run_case, case, key=key, retries=retries, pure=False)
        which[key] = (case, attempt)
        live[key] = future
        return future

    pending = as_completed([submit(c, 0) for c in cases])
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
            case, attempt = which[key]
            try:
                row = future.result()
            except Exception as exc:  # the row was lost with its worker: run it again
                if attempt >= retries:
                    row = {"id": case.id, "scenario": case.scenario, "solver": case.solver,
                           "case": case.case, "seed": case.seed, "steps": 0,
                           "parameters": _params(case.parameters),
                           "status": f"error: lost {attempt + 1} times on the cluster: "
                                     f"{type(exc).__name__}: {exc}"}  # fmt: skip
                else:
                    pending.add(submit(case, attempt + 1))
                    continue
            yield row
        else:
            return
        for key, future in list(live.items()):  # stopped: keep the rows finished meanwhile
            if future.status == "finished":
                live.pop(key)
                yield future.result()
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
    if table.retried:
        n = len(table.retried)
        lines.append(f"--retry-errors: {n} row{'s' if n > 1 else ''} that ended in error taken "
                     "out of the table, to be run again")  # fmt: skip
    return lines
