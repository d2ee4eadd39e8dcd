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
    [parameters]                                        # a grid of --set overrides
    "controller.dt" = [0.01, 0.005]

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
time). The table is written as rows finish (append, flushed), so a rerun of the same sweep into the
same table skips the rows it has (resumable); a worker that dies has its task retried by the Dask
scheduler on another worker (``allowed-failures``).
"""

from __future__ import annotations

import csv
import gzip
import itertools
import json
import math
import os
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from qpctrl.checks import Choice, Range

from . import spec as scenario_spec
from .spec import ScenarioError

CASES = ("nominal", "reachable", "unreachable", "grasp")
COLUMNS = ("id", "scenario", "solver", "case", "seed", "parameters", "status", "steps",
           "final_task_error", "max_closure_position_m", "max_closure_rotation_rad",
           "limit_violations", "max_violation", "min_limit_margin_rad", "non_finite",
           "step_us_median", "wall_s")  # fmt: skip
_KEYS = ("name", "scenarios", "solvers", "cases", "seeds", "move", "hold", "beyond", "parameters")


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
        params = json.dumps(dict(self.parameters), sort_keys=True)
        return f"{self.scenario}|{self.solver}|{self.case}|{self.seed}|{params}"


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


def load(path: str | Path) -> SweepSpec:
    """Read and check a sweep file (ScenarioError naming the field)."""
    try:
        return _load(path)
    except ScenarioError:
        raise
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None


def _load(path: str | Path) -> SweepSpec:
    import tomllib

    p = Path(path)
    if not p.is_file():
        raise ScenarioError(f"sweep: no file {p}")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{p}: not a valid TOML sweep file: {exc}") from None
    for key in data:
        if key not in _KEYS:
            raise ScenarioError(f"sweep: unknown key {key!r} (valid: {', '.join(_KEYS)})")
    for key in ("scenarios", "solvers"):
        if key not in data:
            raise ScenarioError(f"sweep: missing required key {key!r}")

    def names(key: str) -> tuple[str, ...]:
        value = data[key]
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise ScenarioError(f"{key}: expected a non-empty list of names, got {value!r}")
        if len(set(value)) != len(value):
            raise ScenarioError(f"{key}: a name given twice in {value!r}")
        return tuple(value)

    scenarios = names("scenarios")
    base = p.parent
    resolved = []
    for i, s in enumerate(scenarios):
        target = str(base / s) if s.endswith(".toml") and not Path(s).is_absolute() else s
        sc = scenario_spec.load(target)  # refused here, with its own message
        if sc.type != "kinematic":
            raise ScenarioError(
                f"scenarios[{i}]: {s!r} is a {sc.type} scenario; a sweep runs kinematic ones"
            )
        resolved.append(target)
    solvers = names("solvers")
    for s in solvers:
        _check_solver(s)
    cases = names("cases") if "cases" in data else ("nominal",)
    for i, c in enumerate(cases):
        Choice(CASES).check(c, f"cases[{i}]")
    seeds = data.get("seeds", 1)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= 100_000:
        raise ScenarioError(f"seeds: expected an integer in 1..100000, got {seeds!r}")
    move = Range(0.0, 1e4, low_open=True, unit="s").check(data.get("move", 1.0), "move")
    hold = Range(0.0, 1e4, unit="s").check(data.get("hold", 0.5), "hold")
    beyond = Range(0.0, 10.0, unit="m").check(data.get("beyond", 0.3), "beyond")
    params = data.get("parameters", {})
    if not isinstance(params, dict):
        raise ScenarioError(f"parameters: expected a table of key = [values], got {params!r}")
    grid: dict[str, tuple[Any, ...]] = {}
    for key, values in params.items():
        if not isinstance(values, list) or not values:
            raise ScenarioError(
                f"parameters.{key}: expected a non-empty list of values, got {values!r}"
            )
        for v in values:  # each value must make a valid scenario
            scenario_spec.load(resolved[0], [f"{key}={json.dumps(v)}"])
        grid[key] = tuple(values)
    return SweepSpec(str(data.get("name", p.stem)), tuple(resolved), solvers, cases, seeds,
                     move, hold, beyond, grid)  # fmt: skip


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

    sets = [f"{k}={json.dumps(v)}" for k, v in case.parameters]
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


def run_case(case: Case) -> dict[str, Any]:
    """One row: the case's run by its solver, its status and figures (a failure is a row)."""
    from .peers import is_peer, run_peer
    from .runner import run

    start = time.perf_counter()
    row: dict[str, Any] = {"id": case.id, "scenario": case.scenario, "solver": case.solver,
                           "case": case.case, "seed": case.seed,
                           "parameters": json.dumps(dict(case.parameters), sort_keys=True)}  # fmt: skip
    try:
        scenario = scenario_of(case)
        result = (
            run_peer(scenario, case.solver)
            if is_peer(case.solver)
            else run(scenario, solver=case.solver)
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
        row.update(status=f"error: {type(exc).__name__}: {exc}".replace("\n", " "), steps=0)
    row["wall_s"] = time.perf_counter() - start
    return row


# -- the table -----------------------------------------------------------------------------------
def done_ids(table: Path) -> set[str]:
    """The ids of the rows a table already has."""
    if not table.is_file():
        return set()
    with table.open(newline="") as fh:
        return {r["id"] for r in csv.DictReader(fh) if r.get("id")}


class Table:
    """The CSV, appended a row at a time (flushed and synced), its header written once."""

    def __init__(self, path: Path) -> None:
        self.path = path
        new = not path.is_file() or path.stat().st_size == 0
        if not new:
            with path.open(newline="") as fh:
                header = next(csv.reader(fh), [])
            if tuple(header) != COLUMNS:
                raise ScenarioError(
                    f"--out: {path} is not a sweep table of these columns; choose another file"
                )
        self._fh = path.open("a", newline="")
        self._writer = csv.DictWriter(self._fh, COLUMNS)
        if new:
            self._writer.writeheader()

    def add(self, row: dict[str, Any]) -> None:
        self._writer.writerow({k: _cell(row.get(k)) for k in COLUMNS})
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


def _cell(value: Any) -> Any:
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return "" if value is None else value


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


def report(table: str | Path, spec: SweepSpec | None = None) -> list[ReportRow]:
    """The sweep table's rows by scenario and solver (in the sweep file's order when ``spec`` is
    given, with the runs it asks for; else in the table's order). A failed status is counted by its
    kind, the text before its first colon and any step number (``failed at step k``)."""
    path = Path(table)
    if not path.is_file():
        raise ScenarioError(f"TABLE: no sweep table at {path}")
    with path.open("rb") as head:
        gzipped = head.read(2) == b"\x1f\x8b"  # a gzip file's magic (docs/data's table)
    try:
        with gzip.open(path, "rt", newline="") if gzipped else path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            if tuple(reader.fieldnames or ()) != COLUMNS:
                raise ScenarioError(
                    f"TABLE: {path} is not a sweep table (its columns: {reader.fieldnames})"
                )
            rows = list(reader)
    except (UnicodeDecodeError, OSError, EOFError, csv.Error) as exc:
        raise ScenarioError(
            f"TABLE: {path} is not a sweep table (a CSV file, or one compressed with gzip): {exc}"
        ) from None
    groups: dict[tuple[str, str], list[dict[str, str]]] = {}
    for r in rows:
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
def run_local(cases: Iterable[Case]) -> Iterator[dict[str, Any]]:
    """The rows in this process, one after the other (the reference for the distributed run)."""
    for case in cases:
        yield run_case(case)


def run_dask(cases: list[Case], workers: int | None = None, scheduler: str | None = None,
             retries: int = 2) -> Iterator[dict[str, Any]]:  # fmt: skip
    """The rows from Dask as they finish: a LocalCluster of ``workers`` processes (default one
    per core, one thread each) or the scheduler at ``scheduler`` (tcp://host:port). A task whose
    worker dies is retried: by the scheduler (``allowed-failures``), and by this function when its
    result cannot be had (a worker killed holding a finished row), up to ``retries`` more times."""
    from dask import config
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    with config.set({"distributed.scheduler.allowed-failures": retries}):
        if scheduler is None:
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                   processes=True, dashboard_address=None)  # fmt: skip
            client = Client(cluster)
        else:
            client = Client(scheduler)
        try:
            which: dict[str, tuple[Case, int]] = {}

            def submit(case: Case, attempt: int) -> Any:
                key = f"case-{zlib.crc32(case.id.encode()):08x}-{len(which)}"
                future = client.submit(run_case, case, key=key, retries=retries, pure=False)
                which[key] = (case, attempt)
                return future

            pending = as_completed([submit(c, 0) for c in cases])
            for future in pending:
                case, attempt = which[str(future.key)]
                try:
                    row = future.result()
                except Exception as exc:  # the row was lost with its worker: run it again
                    if attempt >= retries:
                        row = {"id": case.id, "scenario": case.scenario, "solver": case.solver,
                               "case": case.case, "seed": case.seed, "steps": 0,
                               "parameters": json.dumps(dict(case.parameters), sort_keys=True),
                               "status": f"error: lost {attempt + 1} times on the cluster: "
                                         f"{type(exc).__name__}: {exc}"}  # fmt: skip
                    else:
                        pending.add(submit(case, attempt + 1))
                        continue
                yield row
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def sweep(spec: SweepSpec, table: Path, workers: int | None = None, scheduler: str | None = None,
          progress: Callable[[int, int], None] | None = None,
          stop: threading.Event | None = None) -> dict[str, Any]:  # fmt: skip
    """Run the sweep's rows missing from ``table`` (``workers = 0``: in this process), appending
    each as it finishes; returns a summary (rows run, skipped, not ok, steps, steps per second,
    whether it was interrupted). ``stop`` (set by a Ctrl-C) ends it after the rows done: they are
    in the table, and a rerun goes on from there."""
    cases = spec.runs()
    have = done_ids(table)
    todo = [c for c in cases if c.id not in have]
    out = Table(table)
    started = time.perf_counter()
    steps = failed = done = 0
    interrupted = False
    try:
        rows = (run_local(todo) if workers == 0 or not todo
                else run_dask(todo, workers, scheduler))  # fmt: skip
        for row in rows:
            out.add(row)
            done += 1
            steps += int(row.get("steps") or 0)
            failed += row.get("status") != "ok"
            if progress is not None:
                progress(done, len(todo))
            if stop is not None and stop.is_set():
                interrupted = done < len(todo)
                break
    finally:
        out.close()
    seconds = time.perf_counter() - started
    return {"rows": len(cases), "run": done, "skipped": len(cases) - len(todo), "not_ok": failed,
            "steps": steps, "seconds": seconds, "steps_per_second": steps / seconds if seconds else None,
            "interrupted": interrupted}  # fmt: skip
