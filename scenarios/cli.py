"""The ``qpctrl`` command line.

- ``qpctrl run SCENARIO [--solver NAME|reference] [--out DIR] [--set key=value ...] [--quiet]``
- ``qpctrl compare SCENARIO --solvers a,b,...,placo,pink [--set key=value ...] [--out DIR]
  [--csv FILE] [--plot FILE] [--quiet]``: our backends and the peers PlaCo and Pink (scenarios.peers)
- ``qpctrl sweep SPEC.toml --out TABLE.csv [--workers N | --scheduler tcp://HOST:PORT] [--quiet]``:
  a grid of scenarios × solvers × random cases × parameters on Dask (scenarios.sweep)
- ``qpctrl list``: the shipped scenarios, the models and the solvers installed here
- ``qpctrl analyze [--model NAME | --scenario FILE | --urdf FILE --loop A,B] [--q name=value ...]
  [--scheme q1,q2,q3,q7] [--per-arm K] [--json]``: the closed chain's mobility four ways, motion
  mode, singularities, actuation-scheme table and the schemes with K actuators on each arm (001's
  hundred symmetric schemes)
- ``qpctrl demo``: the NAO closed chain's mobility and the verdicts on two actuation schemes

Exit codes: 0 ok, 1 the run failed its checks (or was interrupted, or a solver failed), 2 bad input.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from qpctrl.analysis import actuation_scheme, mobility_rank
from qpctrl.checks import SAMPLES, SEED, suggestion
from qpctrl.control import available_solvers, check_solver
from qpctrl.errors import ModelError
from qpctrl.models import Robot, available, from_urdf, load

from . import spec as scenario_spec
from .outputs import FolderError, OutputError

_EXPECTED_MOBILITY = {"nao_t14": 4, "nao_t14_passive_grasp": 6}
_SCHEMES = (((1, 2, 3, 7), True), ((1, 2, 6, 7), False))


def demo(samples: int, seed: int) -> int:
    """Print the analysis; return 1 if a result differs from the papers' (000 eq. 16, 001 §5.2.2)."""
    ok = True
    print("qpctrl: closed-chain analysis of the NAO T14 dual arm holding one object")
    print(
        f"(rank of J_c = [0J11 -0J10] over {samples} random closed configurations, seed {seed})\n"
    )
    print(f"{'model':<24}{'joints l':>9}{'rank J_c':>10}{'mobility n':>12}   paper")
    for name, expected in _EXPECTED_MOBILITY.items():
        mob = mobility_rank(load(name), samples=samples, seed=seed)
        ok &= mob.mobility == expected
        print(f"{name:<24}{mob.l:>9}{mob.generic_rank:>10}{mob.mobility:>12}   {expected}")
    print(
        "\nActuation schemes of nao_t14 (q_p = the other joints; G = -G_p^-1 G_a, eq. 11 of 000):"
    )
    robot = load("nao_t14")
    for scheme, admissible in _SCHEMES:
        rep = actuation_scheme(robot, scheme, samples=samples, seed=seed)
        ok &= rep.admissible == admissible
        label = "q_a = " + rep.label
        print(
            f"  {label:<22} {rep.verdict:<46} G_p invertible at {rep.invertible}/{rep.samples}, "
            f"rank G_p {rep.rank_G_p}/{rep.size_G_p}   ({', '.join(rep.names)})"
        )
    if not ok:
        print("\nMISMATCH with the papers' results", file=sys.stderr)
    return 0 if ok else 1


def _progress(
    quiet: bool, label: str, total: int, unit: str = "step"
) -> tuple[Callable[[int, int], None] | None, Callable[[], None]]:
    if quiet:
        return None, lambda: None
    from tqdm import tqdm

    bar = tqdm(total=total, desc=label, unit=unit, file=sys.stderr, leave=False, mininterval=0.2)

    def update(done: int, _total: int) -> None:
        bar.update(done - bar.n)

    return update, bar.close


#: the signals a command takes as Ctrl-C: SIGTERM (``kill PID``, a scheduler's or a container's
#: stop) keeps what was done as SIGINT does
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: ``qpctrl compare --priority`` and ``--feed``: scenarios.peers' PRIORITY_CHOICES and FEEDS (not
#: imported to parse a command line: the peers load PlaCo, Pink and mink)
PRIORITY_FLAGS = ("scenario", "soft", "hard")
FEED_FLAGS = ("next", "start")


class Interrupts:
    """Ctrl-C or SIGTERM during a command (a context manager, in the main thread): the first sets
    ``event`` (the runs stop after their step, the command writes what was done with the status
    "interrupted" and exits 1); a second raises KeyboardInterrupt at once (exit 130, the output
    folder left with whole files only)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> threading.Event:
        try:
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handler)
        except ValueError:  # not the main thread: the signals keep their defaults
            pass
        return self.event

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def _handler(self, signum: int, frame: object) -> None:
        if self.event.is_set():
            raise KeyboardInterrupt
        self.event.set()
        what = "terminated (SIGTERM)" if signum == signal.SIGTERM else "interrupted"
        print(
            f"\nqpctrl: {what}; finishing the step and writing what was done "
            "(Ctrl-C again to stop at once)",
            file=sys.stderr,
        )


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt as Ctrl-C does (the commands without :class:`Interrupts`:
    analyze, list, demo, sweep-report), the previous handler given back after."""
    try:
        previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_one(
    scenario: scenario_spec.Scenario,
    solver: str | None,
    label: str,
    quiet: bool,
    stop: threading.Event,
    null_space: bool | None = None,
) -> Any:
    from .runner import run

    update, close = _progress(quiet, label, scenario.steps)
    try:
        return run(
            scenario, solver=solver, label=label, null_space=null_space, progress=update, stop=stop
        )
    finally:
        close()


def _check_solver(solver: str, field: str) -> str:
    try:
        return check_solver(solver, field)
    except ValueError as exc:
        raise scenario_spec.ScenarioError(str(exc)) from None


def cmd_run(args: argparse.Namespace, stop: threading.Event) -> int:
    from . import plots
    from .outputs import OutputFolder, safe_name
    from .runner import build_robot, check, main_label, metrics_of, save
    from .runner import comparisons as comparison_runs

    scenario = scenario_spec.load(args.scenario, args.set)
    if scenario.type == "compliance":
        return _run_compliance(args, scenario, stop)
    solver = _check_solver(args.solver or scenario.controller.solver,
                           "--solver" if args.solver else "controller.solver")  # fmt: skip
    robot, q0 = build_robot(scenario)  # the model, [initial] and the joints to draw refused here,
    if scenario.type == "dynamic":  # before any folder is made (and a dynamic scenario's scheme)
        from .dynamic import preflight

        preflight(scenario, robot, q0)
    out = Path(args.out) if args.out else Path("out") / safe_name(scenario.name) / safe_name(solver)
    with OutputFolder(out, f"qpctrl run {safe_name(scenario.name)} --solver {solver}") as folder:
        result = _run_one(scenario, solver, main_label(scenario, solver), args.quiet, stop)
        comparisons = []
        for label, other, variant, null_space in comparison_runs(scenario, solver):
            if stop.is_set():  # Ctrl-C stops the command, not one run
                break
            comparisons.append(_run_one(variant, other, label, args.quiet, stop, null_space))
        if stop.is_set() and not result.status.startswith("interrupted"):
            cut = next((c for c in comparisons if c.status.startswith("interrupted")), None)
            during = f"the comparison run {cut.label!r}" if cut else "the comparison runs"
            result.status = f"interrupted during {during} (the run itself completed)"
        reference = next((c for c in comparisons if c.label in ("pseudo", "computed torque")), None)
        check(result, reference)
        with folder.writing():
            for run in [result, *comparisons]:
                save(run, folder, stem=_stem(run, result))
            if scenario.outputs.plots and result.steps:  # (a second Ctrl-C stops them at once)
                runs = [*comparisons, result]
                plots.joints(runs, folder.stage("joints.png"), joints=scenario.outputs.joints)
                plots.errors(runs, folder.stage("errors.png"))
                if result.dynamic:
                    plots.torques(runs, folder.stage("torques.png"))
                if result.plant_series:
                    plots.plant(runs, folder.stage("plant.png"))
        extra: dict[str, Any] = {
            "comparisons": {
                c.label: {k: v for k, v in c.metrics().items() if k not in ("versions", "checks")}
                for c in comparisons
            }
        }
        data = metrics_of(result, extra)
        if "finite" in data["checks"]:  # a NaN among the figures (null in metrics.json) fails too
            result.checks["finite"] = data["checks"]["finite"]
        written = folder.commit(data)
    _report(result, comparisons, written)
    return 0 if result.passed else 1


def _run_compliance(
    args: argparse.Namespace, scenario: scenario_spec.Scenario, stop: threading.Event
) -> int:
    """``qpctrl run`` of a compliance scenario (scenarios.compliance): both runs, their samples,
    Fig. 6-7's figures, metrics.json with the claims as checks; exit 1 if a claim fails."""
    from qpctrl.records import to_jsonable

    from . import plots
    from .compliance import CompliancePlant, claims, metrics, run_compliance, save_run
    from .outputs import OutputFolder, safe_name
    from .runner import build_robot, finite_metrics

    if args.solver:
        raise scenario_spec.ScenarioError(
            f"--solver: {args.solver!r}, but a compliance scenario runs 002's joint PD (no "
            "solver); leave --solver out"
        )
    robot, q0 = build_robot(scenario)
    plant = CompliancePlant(scenario, robot, q0)  # a bad design refused before any folder
    plant.preflight(scenario.controller.dt)
    out = Path(args.out) if args.out else Path("out") / safe_name(scenario.name) / "pd"
    say = None if args.quiet else (lambda text: print(f"  {text}", file=sys.stderr))
    with OutputFolder(out, f"qpctrl run {safe_name(scenario.name)}") as folder:
        _, runs = run_compliance(scenario, robot, q0, stop, say, plant)
        checks = claims(runs)
        with folder.writing():
            for run in runs:
                save_run(run, folder, scenario, robot)
            if scenario.outputs.plots and runs:
                plots.compliance_displacements(runs, folder.stage("displacements.png"))
                plots.compliance_postures(plant, runs, folder.stage("postures.png"))
        data = finite_metrics(metrics(scenario, runs, checks))
        written = folder.commit(to_jsonable(data))
    failed = [name for name, c in data["checks"].items() if not c["ok"]]
    print(f"scenario {scenario.name}: {_headline(data['status'], data['passed'], failed)}")
    for run in runs:
        m = run.metrics()
        obj = ", ".join(f"{x:.3g}" for x in m["object_displacement"] or [])
        virt = "; ".join(f"{n} ({', '.join(f'{x:.3g}' for x in v)})"
                         for n, v in (m["virtual_object_displacement"] or {}).items())  # fmt: skip
        units = (
            ("m, m, rad", "x_vo, y_vo m, φ_vo rad")
            if run.space == "plane"
            else ("m", "x_vo, y_vo, z_vo m")
        )
        print(f"  {run.label:<12} {run.status}: object ({obj}) {units[0]}; virtual {virt} ({units[1]})")  # fmt: skip
    for name, c in checks.items():
        print(f"  check {name:<24} {'ok' if c['ok'] else 'FAILED'}  {c.get('value')!s}"
              + (f" (limit {c['limit']})" if "limit" in c else ""))  # fmt: skip
    print("  wrote " + ", ".join(str(p) for p in written))
    return 0 if data["passed"] else 1


def _headline(status: str, passed: bool, failed: list[str]) -> str:
    """A run's headline word: its status when it passed, else FAILED with the checks that failed
    (the exit code is 1 then: the headline never says ok above a FAILED check)."""
    if passed:
        return status
    checks = [c for c in failed if c != "completed"]  # (the status says that one)
    named = f"check{'s' if len(checks) > 1 else ''} {', '.join(checks)} failed" if checks else ""
    if status == "ok":
        return f"FAILED ({named})" if named else "FAILED"
    return f"FAILED ({status}{'; ' + named if named else ''})"


def _stem(run: Any, main: Any) -> str:
    return "trajectory" if run is main else f"trajectory_{run.label.replace(' ', '_')}"


def _report(result: Any, comparisons: list[Any], written: list[Path]) -> None:
    m = result.metrics()
    print(f"scenario {result.scenario.name} with {result.solver}: "
          f"{_headline(result.status, result.passed, result.failed_checks())}, "
          f"{result.steps}/{result.scenario.steps} steps")  # fmt: skip
    print(
        f"  final task error {m['final_task_error']:.3g}, closure ≤ {m['max_closure_position_error']:.2e} m / "
        f"{m['max_closure_rotation_error']:.2e} rad, min limit margin {m['min_joint_limit_margin']:.4f} rad, "
        f"violations {m['limit_violations']}; step time median {m['step_time_us']['median']:.1f} µs "
        f"(p90 {m['step_time_us']['p90']:.1f}, max {m['step_time_us']['max']:.1f}), of which the "
        f"solver's own solve {m['solve_time_us']['median']:.1f} µs"
        if result.steps
        else "  no step completed"
    )
    if result.dynamic and result.steps:
        print(
            f"  {m['dynamics']['law']}: largest |τ|/τ_max {m['max_torque_ratio']:.3g}, "
            f"{m['steps_saturated']} steps with an actuator at its effort limit, final pose error "
            f"{m['final_pose_error']:.3g}, closure drift ≤ {m['max_closure_drift']['position_m']:.2e} m"
        )
    if result.plant and result.steps:
        pl = m["plant"]
        squeeze = pl.get("squeeze_N")
        print(
            f"  MuJoCo plant ({pl['actuators']}, {pl['rate_hz']:g} Hz × {pl['substeps']} steps, "
            f"object {pl['object_mass_kg']:g} kg, {pl['grasp']}): object error final "
            f"{pl['object_error_m']['final']:.3g} m (largest {pl['object_error_m']['max']:.3g}), "
            f"hands' gap ≤ {pl['hands_gap_m']['max']:.2e} m"
            + (f", squeeze mean {squeeze['mean']:.3g} N (from {squeeze['min']:.3g} to "
               f"{squeeze['max']:.3g})" if squeeze else "")
            + f", largest servo |τ|/τ_max {pl.get('max_torque_ratio', 0.0):.3g}"
            + (f"; friction ratio ≤ {pl['friction_ratio']['max']:.3g} (1: slipping), slip ≤ "
               f"{pl['slip_m_s']['max']:.3g} m/s, m g/2μ = {pl['holding_squeeze_N']:.3g} N"
               if pl.get("friction_ratio") else "")
        )  # fmt: skip
    for c in comparisons:
        torques = (
            f", largest |τ|/τ_max asked {c.metrics()['max_torque_ratio']:.3g}" if c.dynamic else ""
        )
        print(
            f"  {c.label:<20} final task error {c.task_error[-1] if c.steps else float('nan'):.3g}, "
            f"limit violations {c.violations} (max {c.violation.max(initial=0.0):.3g}){torques}"
        )
    for name, c in result.checks.items():
        print(
            f"  check {name:<20} {'ok' if c['ok'] else 'FAILED'}  {c.get('value')!s}"
            + (f" (limit {c['limit']})" if "limit" in c else "")
        )
    for w in result.warnings:
        print(f"  warning: {w}", file=sys.stderr)
    print("  wrote " + ", ".join(str(p) for p in written))


def cmd_compare(args: argparse.Namespace, stop: threading.Event) -> int:
    """Our solvers and the peers (PlaCo, Pink: scenarios.peers) on one scenario: a table (and
    ``--csv``, ``--plot``, ``--out``)."""
    from contextlib import nullcontext

    from . import plots
    from .outputs import OutputFolder
    from .peers import check_scenario, is_peer, run_peer
    from .runner import build_robot, check, metrics_of, save

    sets = list(args.set or [])
    if args.priority != "scenario":  # one formulation for every solver: ours by the override
        sets.append(f"task.priority={args.priority}")
    scenario = scenario_spec.load(args.scenario, sets)
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    for s in solvers:
        if is_peer(s):
            check_scenario(scenario, s)
        else:
            _check_solver(s, "--solvers")
    robot, q0 = build_robot(scenario)  # the model and [initial] refused before any folder
    if scenario.type == "dynamic":
        from .dynamic import preflight

        preflight(scenario, robot, q0)
    if scenario.type == "compliance":
        raise scenario_spec.ScenarioError(
            f"scenario: {scenario.name!r} is a compliance scenario (002's joint PD, no solver to "
            "compare); run it with qpctrl run"
        )
    if not solvers:
        raise scenario_spec.ScenarioError("--solvers: expected a comma-separated list of solvers")
    if len(set(solvers)) != len(solvers):
        raise scenario_spec.ScenarioError(f"--solvers: a solver given twice in {args.solvers!r}")
    for flag, value in (("--csv", args.csv), ("--plot", args.plot)):  # before any run: a typo
        if value is not None:  # in a path costs no comparison
            _writable_file(value, flag)
    plants = _plants(args.plant, scenario)
    runs = [(s, p) for p in plants for s in solvers]
    rows = []
    ok = True
    folder = OutputFolder(args.out, f"qpctrl compare {args.solvers}") if args.out else None
    with folder if folder is not None else nullcontext():
        for s, p in runs:  # Ctrl-C stops the command, not one run
            if stop.is_set():
                break
            on = replace(scenario, plant=replace(scenario.plant, engine=p))
            result = (
                run_peer(on, s, stop, feed=args.feed, priority="scenario")
                if is_peer(s)
                else _run_one(on, s, s, args.quiet, stop)
            )
            check(result)
            if folder is not None and result.steps:
                stem = f"trajectory_{s.replace('/', '_')}" + (f"_{p}" if len(plants) > 1 else "")
                with folder.writing():
                    save(result, folder, stem=stem)
            ok &= result.status == "ok" or result.status.startswith("not expressible")
            rows.append(result)
        status = "ok"
        if stop.is_set():
            ok = False
            status = (f"interrupted during {rows[-1].solver!r} ({len(rows) - 1} of {len(solvers)} "
                      "solvers run whole)" if rows else "interrupted before the first run")  # fmt: skip
        if folder is not None:
            with folder.writing():
                if args.plot is None and [r for r in rows if r.steps]:
                    plots.errors([r for r in rows if r.steps], folder.stage("errors.png"))
            folder.commit({"compare": [metrics_of(r) for r in rows], "status": status,
                           "solvers": solvers, "plants": plants})  # fmt: skip
    table = _comparison_table(rows)
    print(
        f"scenario {scenario.name} ({scenario.model}): {scenario.steps} steps, dt {scenario.controller.dt} s; "
        "step = the whole control step, solve = the solver's own solve within it (a peer's: its step)"
    )
    first = max(14, *(len(row[0]) + 2 for row in table))  # (a peer's label: mink/proxqp@ours)
    widths = (first, 16, 12, 11, 12, 11, 11, 9, 9, 10) + ((8, 10, 10) if len(table[0]) > 10 else ())
    print(
        "".join(
            f"{h:>{w}}" if i > 1 else f"{h:<{w}}"
            for i, (h, w) in enumerate(zip(table[0], widths, strict=True))
        )
    )
    print("-" * sum(widths))
    for row in table[1:]:
        print(
            "".join(
                f"{v:>{w}}" if i > 1 else f"{v:<{w}}"
                for i, (v, w) in enumerate(zip(row, widths, strict=True))
            )
        )
    for r in rows:
        if r.status != "ok":
            print(f"    {r.solver}: {r.status}", file=sys.stderr)
    try:
        if args.csv:
            import csv

            with _written(args.csv, "--csv") as tmp, tmp.open("w", newline="") as fh:
                csv.writer(fh).writerows(_comparison_table(rows, raw=True))
        if args.plot and [r for r in rows if r.steps]:
            with _written(args.plot, "--plot") as tmp:
                plots.errors([r for r in rows if r.steps], tmp)
    except OutputError as exc:  # the table above is what was computed: kept on the terminal
        print(f"qpctrl compare: {exc.strerror}; the table above is what was computed",
              file=sys.stderr)  # fmt: skip
        return 1
    return 0 if ok else 1


def _plants(value: str | None, scenario: Any) -> list[str]:
    """``--plant``'s engines ("ideal,mujoco"), each checked; without it the scenario's own."""
    from qpctrl.plants.options import ENGINES

    if value is None:
        return [scenario.plant.engine]
    names = [v.strip() for v in value.split(",") if v.strip()]
    if not names:
        raise scenario_spec.ScenarioError(
            f"--plant: expected a comma-separated list of {' and '.join(ENGINES.values)}, got "
            f"{value!r}"
        )
    for name in names:
        try:
            ENGINES.check(name, "--plant")
        except ValueError as exc:
            raise scenario_spec.ScenarioError(str(exc)) from None
    if len(set(names)) != len(names):
        raise scenario_spec.ScenarioError(f"--plant: a plant given twice in {value!r}")
    if "mujoco" in names and scenario.type == "compliance":
        raise scenario_spec.ScenarioError("--plant: a compliance scenario has no MuJoCo plant")
    return names


def _writable_file(value: str, flag: str) -> Path:
    """``value`` as a file that can be written (its folder exists and takes a file; the file, if
    there, is not a folder and opens for writing), else ScenarioError naming ``flag``: checked
    before any run, so that nothing computed is lost to a typo in a path."""
    import tempfile

    from qpctrl.checks import shorten_path

    if not value.strip() or "\x00" in value:
        raise scenario_spec.ScenarioError(f"{flag}: expected a file's path, got {value!r}")
    path = Path(value)
    where = f"{flag}: {shorten_path(value)}"
    try:
        if path.is_dir():
            raise scenario_spec.ScenarioError(f"{where} is a folder; expected a file's path")
        folder = path.parent
        if not folder.is_dir():
            what = "is not a folder" if folder.exists() else "does not exist"
            raise scenario_spec.ScenarioError(f"{where}: its folder {shorten_path(folder)} {what}")
        if path.exists():
            with path.open("ab"):
                pass
        else:
            fd, probe = tempfile.mkstemp(dir=folder, prefix=f".{path.name[:40]}.", suffix=".tmp")
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        raise scenario_spec.ScenarioError(
            f"{where} cannot be written: {exc.strerror or exc}"
        ) from None
    return path


@contextlib.contextmanager
def _written(value: str, flag: str) -> Iterator[Path]:
    """A temporary path beside ``value`` to write it whole: it takes the name when the block
    ends (an OSError, a full disk, becomes an OutputError naming ``flag``; no partial file)."""
    from qpctrl.checks import shorten_path

    path = Path(value)
    tmp: Path | None = None
    try:
        tmp = path.parent / f".{path.name[:40]}.{os.getpid()}.tmp"  # (the umask's permissions)
        tmp.unlink(missing_ok=True)
        yield tmp
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise OutputError(
            exc.errno, f"{flag}: could not write {shorten_path(value)}: {exc.strerror or exc}"
        ) from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)


def cmd_sweep(args: argparse.Namespace, stop: threading.Event) -> int:
    """``qpctrl sweep SPEC.toml --out TABLE.csv``: scenarios.sweep on Dask (or in this process).
    Every option is checked before any work; the first Ctrl-C or SIGTERM stops the sweep with the
    rows done (exit 1, as the other commands), a rerun goes on from there."""
    from qpctrl.checks import shorten_path

    from . import sweep

    def checked(rule: Any, value: object, flag: str, given: object) -> float:
        try:
            return float(rule.check(value, flag))
        except ValueError:
            raise scenario_spec.ScenarioError(
                f"{flag}: expected {rule.describe()}, got {given!r}"
            ) from None

    table = sweep.check_table_path(args.out)  # --out first: a typo in it costs no work
    max_runs = None
    if args.max_runs is not None:
        try:
            value: object = float(args.max_runs)
        except ValueError:
            value = args.max_runs
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        max_runs = int(checked(sweep.MAX_RUNS, value, "--max-runs", args.max_runs))
    if args.workers is not None:
        checked(sweep.WORKERS, args.workers, "--workers", args.workers)
    if args.scheduler is not None and args.workers is not None:
        raise scenario_spec.ScenarioError("--workers: give it or --scheduler, not both")
    if args.scheduler is not None and not args.scheduler.startswith(
        ("tcp://", "tls://", "inproc://", "ws://", "wss://")
    ):
        raise scenario_spec.ScenarioError(
            f"--scheduler: expected an address like tcp://HOST:PORT, got {args.scheduler!r}"
        )
    spec = sweep.load(args.spec, max_runs)
    bar: list[Any] = []

    def update(done: int, total: int) -> None:
        if not bar:  # the runs to make are known once the table is read
            bar.extend(_progress(args.quiet, spec.name, total, "run"))
        if bar[0] is not None:
            bar[0](done, total)

    def say(text: str) -> None:
        print(f"qpctrl sweep: {text}", file=sys.stderr)

    try:
        summary = sweep.sweep(spec, table, args.workers, args.scheduler, update, stop,
                              retry_errors=args.retry_errors, say=say,
                              label=f"qpctrl sweep {args.spec} --out {args.out}"[:300])  # fmt: skip
    finally:
        if bar:
            bar[1]()
    where = args.scheduler or (
        "this process"
        if args.workers == 0
        else f"{args.workers or 'one per core'} worker processes"
    )
    head = (f"sweep {spec.name}: {summary['run']} rows run ({summary['skipped']} already in "
            f"{shorten_path(table)}), {summary['not_ok']} not ok, {summary['steps']} steps in "
            f"{summary['seconds']:.1f} s ({(summary['steps_per_second'] or 0.0):.0f} steps/s) "
            f"on {where}")  # fmt: skip
    if summary["interrupted"]:
        print(f"{head}; interrupted after {summary['run']} of the {summary['todo']} runs to make "
              "(kept in the table; the runs under way dropped): rerun the same command to go on")  # fmt: skip
        return 1
    print(head)
    return 0


def cmd_sweep_report(args: argparse.Namespace) -> int:
    """``qpctrl sweep-report TABLE.csv [--spec SPEC.toml] [--markdown]``: a sweep table's rows by
    scenario and solver (runs, failures and their kinds, non-finite runs, limits passed). Whole
    rows only, each run once; torn or duplicate rows are named on stderr (exit 1), and with
    ``--spec`` whether the table has every run it asks for."""
    from . import sweep

    spec = sweep.load(args.spec) if args.spec else None
    contents = sweep.read_table(args.table)
    writer = sweep.writer_of(contents.path)
    if writer is not None:  # a sweep is writing it: its last line may be the row being written
        contents = contents.being_written()
    print(sweep.format_report(sweep.report(contents, spec), markdown=args.markdown))
    sys.stdout.flush()
    if writer is not None:
        print(f"qpctrl sweep-report: TABLE: {contents.path} is being written by a sweep "
              f"({writer}): the rows so far", file=sys.stderr)  # fmt: skip
    problems = contents.problems()
    if problems:
        print(f"qpctrl sweep-report: TABLE: {contents.path} is not whole: {problems} (not "
              "counted; a rerun of its sweep sets them aside and runs them again)", file=sys.stderr)  # fmt: skip
    for line in sweep.mixed_provenance(contents):  # a warning: the rows are counted all the same
        print(f"qpctrl sweep-report: TABLE: {contents.path}: warning: {line}", file=sys.stderr)
    if spec is not None:
        _, text = sweep.completeness(contents, spec)
        print(f"qpctrl sweep-report: {text}", file=sys.stderr)
    return 1 if problems else 0


#: ``qpctrl report --resamples``'s bounds (the bootstrap's resamples: scenarios.stats)
RESAMPLES = (100, 1_000_000)


def cmd_report(args: argparse.Namespace) -> int:
    """``qpctrl report TABLE.csv [--compare DIR ...] [--baseline SOLVER] --out report.html``: one
    self-contained HTML page of a sweep table (scenarios.report: provenance, statistics, ECDFs
    and box plots, the failure list, compare folders' tables). Every input is checked before any
    work (exit 2 naming the option); the page is written whole or not at all. A table with torn
    or repeated lines gets its page of the whole rows, the others named on stderr (exit 1)."""
    from . import report, sweep

    out = _writable_file(args.out, "--out")
    low, high = RESAMPLES
    if not low <= args.resamples <= high:
        raise scenario_spec.ScenarioError(
            f"--resamples: expected a whole number of bootstrap resamples from {low} to {high}, "
            f"got {args.resamples}"
        )
    contents = sweep.read_table(args.table)
    writer = sweep.writer_of(contents.path)
    if writer is not None:  # a sweep is writing it: its last line may be the row being written
        contents = contents.being_written()
    page = report.build(contents, args.compare, args.baseline, resamples=args.resamples)
    with _written(args.out, "--out") as tmp:
        report.write(page, tmp)
    baseline = f", paired against {page.baseline}" if page.baseline else ", no paired comparison"
    print(f"qpctrl report: wrote {out} ({len(contents.rows)} rows, {len(page.figures)} figures"
          f"{baseline}, {len(args.compare)} compare folder{'s' if len(args.compare) != 1 else ''})")  # fmt: skip
    if writer is not None:
        print(f"qpctrl report: TABLE: {contents.path} is being written by a sweep ({writer}): "
              "the rows so far", file=sys.stderr)  # fmt: skip
    for line in sweep.mixed_provenance(contents):
        print(f"qpctrl report: TABLE: {contents.path}: warning: {line}", file=sys.stderr)
    problems = contents.problems()
    if problems:
        print(f"qpctrl report: TABLE: {contents.path} is not whole: {problems} (not counted)",
              file=sys.stderr)  # fmt: skip
    return 1 if problems else 0


def _comparison_table(rows: list[Any], raw: bool = False) -> list[list[str]]:
    """The comparison's header and one row per run (``raw``: full-precision values for CSV)."""
    header = ["solver", "status", "task error", "closure m", "closure rad", "margin rad",
              "violations", "step µs", "p90 µs", "solve µs"]  # fmt: skip
    if raw:
        header = ["solver", "status", "final_task_error", "max_closure_position_m",
                  "max_closure_rotation_rad", "min_limit_margin_rad", "limit_violations",
                  "step_us_median", "step_us_p90", "solve_us_median"]  # fmt: skip
    plants = any(r.scenario.plant.mujoco for r in rows)  # (the plant's columns: with MuJoCo)
    if plants:
        header += ["plant", "object_error_m", "mean_squeeze_N"] if raw else [
            "plant", "object m", "squeeze N"]  # fmt: skip
    out = [header]

    def fmt(value: Any, spec: str) -> str:
        if value is None or (isinstance(value, float) and value != value):
            return "" if raw else "—"
        return repr(float(value)) if raw else format(value, spec)

    for r in rows:
        m = r.metrics()
        st, sv = m["step_time_us"], m["solve_time_us"]
        short = (
            "ok"
            if r.status == "ok"
            else "n/a"
            if r.status.startswith("not expressible")
            else "FAILED"
        )
        out.append([
            r.solver, r.status if raw else short,
            fmt(m["final_task_error"], ".3g"), fmt(m["max_closure_position_error"] if r.steps else None, ".2e"),
            fmt(m["max_closure_rotation_error"] if r.steps else None, ".2e"),
            fmt(m["min_joint_limit_margin"], ".4f"), str(m["limit_violations"]) if r.steps else ("" if raw else "—"),
            fmt(st["median"], ".1f"), fmt(st["p90"], ".1f"), fmt(sv["median"], ".1f"),
        ])  # fmt: skip
        if plants:  # MuJoCo's object at the end (the ideal plant's: the task error), the squeeze
            obj = (r.plant.get("object_error_m") or {}).get("final") if r.plant else (
                m["final_task_error"] if not r.scenario.plant.mujoco else None)  # fmt: skip
            squeeze = (r.plant.get("squeeze_N") or {}).get("mean") if r.plant else None
            out[-1] += [r.scenario.plant.engine, fmt(obj, ".3g"), fmt(squeeze, ".3g")]
    return out


def _analyze_robot(args: argparse.Namespace) -> tuple[Robot, str]:
    """The robot ``qpctrl analyze`` looks at, and its label: a shipped model, a scenario's (its
    grasp at its [initial]), or a URDF with its loop."""
    chosen = [k for k in ("scenario", "urdf") if getattr(args, k)]
    if len(chosen) > 1 or (chosen and args.model):
        raise scenario_spec.ScenarioError("analyze: give one of --model, --scenario, --urdf")
    for flag, value, needs in (("--set", args.set, "scenario"), ("--loop", args.loop, "urdf"),
                               ("--joints", args.joints, "urdf"), ("--lock", args.lock, "urdf")):  # fmt: skip
        if value and not getattr(args, needs):
            raise scenario_spec.ScenarioError(
                f"{flag}: {value!r} is an option of --{needs} (give --{needs} with it)"
            )
    if args.scenario:
        from .runner import build_robot

        sc = scenario_spec.load(args.scenario, args.set)
        robot, _ = build_robot(sc)
        return robot, sc.model
    if args.urdf:
        if not args.loop:
            raise scenario_spec.ScenarioError(
                "--loop: expected the two frames that hold the object, e.g. --loop frame_a,frame_b"
            )
        loop = [f.strip() for f in args.loop.split(",")]
        if len(loop) != 2:
            raise scenario_spec.ScenarioError(
                f"--loop: expected two frame names a,b, got {args.loop!r}"
            )
        joints = [j.strip() for j in args.joints.split(",") if j.strip()] if args.joints else None
        lock = dict(_name_values(args.lock, "--lock"))
        try:
            robot = from_urdf(args.urdf, contacts=(loop[0], loop[1]), joints=joints, lock=lock)
        except (ModelError, KeyError, ValueError) as exc:
            text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
            raise scenario_spec.ScenarioError(text.replace("contacts:", "--loop:", 1)) from None
        return robot.grasp(robot.q_grasp), robot.name
    name = args.model or "nao_t14"
    if name not in available():
        raise scenario_spec.ScenarioError(
            f"--model: unknown model {name!r}; shipped: {', '.join(available())} (any other "
            "robot: --urdf FILE --loop A,B, or --scenario FILE)"
        )
    return load(name), name


def _triple(text: str | None, flag: str) -> list[float] | None:
    """``x,y,z`` (m) as 3 finite numbers, else ScenarioError naming ``flag``."""
    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise scenario_spec.ScenarioError(f"{flag}: expected x,y,z (3 numbers, m), got {text!r}")
    return values


def cmd_grasp(args: argparse.Namespace) -> int:
    """``qpctrl grasp``: a grasp posture found (qpctrl.kinematics.grasp) and its scenario file
    written (scenarios/grasp.py), or printed; the grasp's report on stderr."""
    from qpctrl.kinematics.grasp import find_grasp

    from .grasp import scenario_text

    loop = [f.strip() for f in args.loop.split(",")]
    if len(loop) != 2 or not all(loop):
        raise scenario_spec.ScenarioError(
            f"--loop: expected two frame names a,b, got {args.loop!r}"
        )
    joints = [j.strip() for j in args.joints.split(",") if j.strip()] if args.joints else None
    lock = dict(_name_values(args.lock, "--lock"))
    approach = None
    if args.approach:
        axes = [a.strip() for a in args.approach.split(",")]
        if len(axes) != 2:
            raise scenario_spec.ScenarioError(
                f"--approach: expected two axes a,b (e.g. z,-z), got {args.approach!r}"
            )
        approach = (axes[0], axes[1])
    out = Path(args.out) if args.out else None
    if out is not None and (out.is_dir() or not out.parent.is_dir()):
        raise scenario_spec.ScenarioError(
            f"--out: expected a file path in an existing folder, got {args.out!r}"
        )
    try:
        grasp = find_grasp(
            args.urdf, loop=(loop[0], loop[1]), joints=joints, lock=lock, width=args.width,
            centre=_triple(args.centre, "--centre"),
            object_offset=_triple(args.object_offset, "--object-offset"),
            approach=approach, starts=args.starts, seed=args.seed,
            direction=(args.direction if args.direction in ("across", "free")
                       else _triple(args.direction, "--direction")),
        )  # fmt: skip
    except (ModelError, KeyError, ValueError) as exc:
        text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        for ours, theirs in (("contacts:", "--loop:"), ("loop:", "--loop:"),
                             ("joints:", "--joints:"), ("lock", "--lock"),
                             ("object_offset:", "--object-offset:"), ("centre:", "--centre:"),
                             ("approach", "--approach"), ("width:", "--width:"),
                             ("direction:", "--direction:"),
                             ("starts:", "--starts:")):  # fmt: skip
            if text.startswith(ours):
                text = theirs + text[len(ours) :]
                break
        raise scenario_spec.ScenarioError(text) from None
    name = out.stem if out is not None else "grasp"
    text = scenario_text(grasp, args.urdf, name=name, lock=lock, out=out)
    print(grasp.report(), file=sys.stderr)
    if out is None:
        print(text, end="")
        return 0
    try:
        out.write_text(text)
    except OSError as exc:
        raise scenario_spec.ScenarioError(
            f"--out: cannot write {args.out!r}: {exc.strerror}"
        ) from None
    print(f"wrote {out}: qpctrl run {out}", file=sys.stderr)
    return 0


def _name_values(items: list[str], flag: str) -> list[tuple[str, float]]:
    """``name=value`` items, each value a joint value (scenarios.spec.JOINT_VALUE: finite, within
    ±1e3 rad or m), else ScenarioError naming ``flag`` and the joint."""
    out = []
    for item in items:
        if "=" not in item:
            raise scenario_spec.ScenarioError(f"{flag}: expected name=value, got {item!r}")
        name, raw = item.split("=", 1)
        try:
            value = float(raw)
        except ValueError:
            raise scenario_spec.ScenarioError(
                f"{flag} {name}: expected a number (rad), got {raw!r}"
            ) from None
        try:
            scenario_spec.JOINT_VALUE.check(value, f"{flag} {name.strip()}")
        except ValueError as exc:
            raise scenario_spec.ScenarioError(str(exc)) from None
        out.append((name.strip(), value))
    return out


def _count(rule: Any, value: int, flag: str) -> int:
    """An integer option within ``rule`` (a Range), else ScenarioError in the words of ``--samples:
    expected ≥ 1 and at most 100000 (...)``."""
    if not rule.contains(value):
        raise scenario_spec.ScenarioError(
            f"{flag}: expected ≥ {rule.low:g} and at most {rule.high:.0f} ({rule.meaning}), got "
            f"{value}"
        )
    return int(value)


def cmd_analyze(args: argparse.Namespace) -> int:
    """``qpctrl analyze``: mobility four ways, motion mode, singularities, actuation schemes."""
    import json

    from qpctrl.analysis import analyze, format_report

    robot, label = _analyze_robot(args)
    q = robot.q_grasp.copy()
    for name, value in _name_values(args.q, "--q"):
        if name not in robot.joint_names:
            raise scenario_spec.ScenarioError(
                f"--q: unknown joint {name!r}{suggestion(name, robot.joint_names)} ({robot.nq} "
                f"joints of {label})"
            )
        q[robot.joint_names.index(name)] = value
    scheme = [s.strip() for s in args.scheme.split(",")] if args.scheme else None
    samples = _count(SAMPLES, args.samples, "--samples")
    seed = _count(SEED, args.seed, "--seed")
    try:
        report = analyze(robot, q=q, scheme=scheme, samples=samples, seed=seed,
                         per_arm=args.per_arm)  # fmt: skip
    except (KeyError, ValueError) as exc:
        text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        for ours, flag in (("scheme:", "--scheme:"), ("q:", "--q:"), ("per_arm:", "--per-arm:")):
            if text.startswith(ours):
                raise scenario_spec.ScenarioError(flag + text[len(ours) :]) from None
        raise scenario_spec.ScenarioError(f"analyze: {text}") from None
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def cmd_list(_: argparse.Namespace) -> int:
    print("scenarios:")
    for name in scenario_spec.shipped():
        s = scenario_spec.load(name)
        kind = f"({s.type}) " if s.type != "kinematic" else ""
        print(f"  {name:<26} {s.model:<24} {kind}{s.description}")
    print("models:")
    for name in available():
        robot = load(name)
        print(
            f"  {name:<26} {robot.nq} joints, loop {robot.loop}, passive {list(robot.passive) or '-'}"
        )
    print("solvers: " + ", ".join(available_solvers()))
    return 0


def cmd_robots(args: argparse.Namespace) -> int:
    """``qpctrl robots``: the catalogue robots (qpctrl.models.catalogue), each with its joints,
    its mobility at the stored grasp (l − rank J_c, 001 eq. 16-18) and where its URDF comes from;
    ``--find-grasps`` finds their grasps again and rewrites the stored file (maintainers)."""
    from qpctrl.kinematics import ClosedChain
    from qpctrl.models import catalogue

    if args.find_grasps:
        from qpctrl.kinematics.grasp import find_grasp

        chosen = catalogue.names() if args.find_grasps == "all" else args.find_grasps.split(",")
        for name in chosen:
            if name not in catalogue.ENTRIES:
                raise scenario_spec.ScenarioError(
                    f"--find-grasps: {name!r} is not a catalogue robot"
                    f"{suggestion(name, catalogue.names())}"
                )
        found: dict[str, Any] = dict(catalogue.stored_grasps())  # the others kept as stored
        for name in chosen:
            entry = catalogue.ENTRIES[name]
            grasp = find_grasp(catalogue.open_catalogue(name), width=entry.width,
                               approach=entry.approach, direction=entry.direction)  # fmt: skip
            print(grasp.report(), file=sys.stderr)
            found[name] = grasp
        catalogue.GRASPS.write_text(catalogue.grasps_text(found))
        print(f"wrote {catalogue.GRASPS}", file=sys.stderr)
    print('catalogue robots (example-robot-data; qpctrl.load(NAME), model = "NAME"):')
    for name in catalogue.names():
        entry = catalogue.ENTRIES[name]
        try:
            robot = load(name)
        except ModelError as exc:
            print(f"  {name:<12} not available: {exc}")
            continue
        chain = ClosedChain(robot)
        chain.update(robot.q_grasp)
        rank = int(np.linalg.matrix_rank(chain.J_c, tol=1e-9))
        print(f"  {name:<12} {robot.nq} joints, mobility {robot.nq - rank}, loop {entry.loop[0]}, "
              f"{entry.loop[1]}: {entry.description}")  # fmt: skip
        print(f"  {'':<12} {entry.source}")
    return 0


def _repeated(parser: argparse.ArgumentParser, flag: str, metavar: str, help: str) -> None:
    """An option that may be given several times (a list)."""
    parser.add_argument(flag, action="append", default=[], metavar=metavar, help=help)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="qpctrl", description="QP whole-arm controller for two arms holding one object"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p_demo = sub.add_parser(
        "demo", help="print the NAO closed chain's mobility and actuation verdicts"
    )
    p_demo.add_argument(
        "--samples", type=int, default=50, help="random closed configurations (default 50)"
    )
    p_demo.add_argument("--seed", type=int, default=0)
    p_run = sub.add_parser("run", help="run a scenario and write its outputs")
    p_run.add_argument("scenario", help="a shipped scenario's name or a .toml file")
    p_run.add_argument("--solver", help="a solver of `qpctrl list`, or reference")
    p_run.add_argument("--out", help="output folder (default out/SCENARIO/SOLVER)")
    _repeated(p_run, "--set", "KEY=VALUE", "override a scenario key, e.g. controller.dt=0.005")
    p_run.add_argument("--quiet", action="store_true", help="no progress bar")
    p_cmp = sub.add_parser("compare", help="run a scenario with several solvers and compare")
    p_cmp.add_argument("scenario")
    p_cmp.add_argument(
        "--solvers",
        required=True,
        help="comma-separated, e.g. daqp-direct,osqp,reference,placo,pink (pink/<backend>: Pink on that qpsolvers backend)",
    )
    _repeated(p_cmp, "--set", "KEY=VALUE", "override a scenario key")
    p_cmp.add_argument("--plant", help="the plants to run on, comma-separated: ideal,mujoco "
                       "(default: the scenario's [plant] engine)")  # fmt: skip
    p_cmp.add_argument(
        "--priority", choices=PRIORITY_FLAGS, default="scenario",
        help="the object task's priority for every solver, ours and the peers': the scenario's "
        "own (default), or soft or hard for all")  # fmt: skip
    p_cmp.add_argument(
        "--feed", choices=FEED_FLAGS, default="next",
        help="the target a peer gets for a step: the step's end (next, default: the peers have "
        "no velocity feed-forward) or its start")  # fmt: skip
    p_cmp.add_argument("--out", help="also write each run's trajectory here")
    p_cmp.add_argument("--csv", help="write the table as CSV here (full precision)")
    p_cmp.add_argument("--plot", help="draw the task and closure errors against time here (PNG)")
    p_cmp.add_argument("--quiet", action="store_true")
    p_sw = sub.add_parser("sweep", help="run a grid of scenarios, solvers and random cases on Dask")
    p_sw.add_argument(
        "spec", help="a sweep file (TOML: scenarios, solvers, cases, seeds, parameters)"
    )
    p_sw.add_argument(
        "--out",
        required=True,
        help="the results table (CSV; a rerun goes on where it stopped, each run once)",
    )
    p_sw.add_argument(
        "--workers",
        type=int,
        help="local worker processes, 0 to 256 (default one per core; 0: this process)",
    )
    p_sw.add_argument("--scheduler", help="an existing Dask scheduler, tcp://HOST:PORT (waited "
                      "for at most 10 s)")  # fmt: skip
    p_sw.add_argument("--max-runs", help="refuse a sweep of more runs (default: the sweep file's "
                      "max_runs, else 1e6; at most 1e9)")  # fmt: skip
    p_sw.add_argument("--retry-errors", action="store_true",
                      help="run again the table's rows that ended in error (replacing them)")  # fmt: skip
    p_sw.add_argument("--quiet", action="store_true", help="no progress bar")
    p_rep = sub.add_parser(
        "sweep-report", help="a sweep table by scenario and solver: failures, NaN, limits passed"
    )
    p_rep.add_argument("table", help="a table written by qpctrl sweep (CSV)")
    p_rep.add_argument("--spec", help="its sweep file: the runs it asks for, in its order")
    p_rep.add_argument("--markdown", action="store_true", help="a Markdown table")
    p_html = sub.add_parser(
        "report", help="one self-contained HTML page of a sweep table: statistics, plots, failures"
    )
    p_html.add_argument("table", help="a table written by qpctrl sweep (CSV, or .csv.gz)")
    _repeated(p_html, "--compare", "DIR", "a qpctrl compare --out folder: its table on the page")
    p_html.add_argument("--baseline", help="the solver of the paired comparison (default "
                        "daqp-direct, if the table has it)")  # fmt: skip
    p_html.add_argument("--resamples", type=int, default=2000,
                        help="bootstrap resamples of the confidence intervals (default 2000)")  # fmt: skip
    p_html.add_argument("--out", required=True, help="the HTML page to write")
    p_an = sub.add_parser(
        "analyze", help="mobility four ways, motion mode, singularities, actuation schemes"
    )
    p_an.add_argument("--model", help="a shipped model (default nao_t14)")
    p_an.add_argument("--scenario", help="a scenario's model at its initial configuration")
    _repeated(p_an, "--set", "KEY=VALUE", "override a key of --scenario")
    p_an.add_argument("--urdf", help="any URDF robot (with --loop)")
    p_an.add_argument("--loop", help="with --urdf: the two frames holding the object, a,b")
    p_an.add_argument("--joints", help="with --urdf: the joints kept, a,b,...; the others locked")
    _repeated(p_an, "--lock", "NAME=VALUE", "with --urdf: a locked joint's value (rad)")
    _repeated(p_an, "--q", "NAME=VALUE", "joint value (rad); default: the model's grasp posture")
    p_an.add_argument("--scheme", help="actuated joints, e.g. q1,q2,q3,q7 or joint names")
    p_an.add_argument(
        "--per-arm", type=int, help="the schemes with K actuators on each arm (001's hundred "
        "symmetric schemes: 2 on the NAO, the default where (nq − 6) / 2 is an integer)"
    )  # fmt: skip
    p_an.add_argument(
        "--samples", type=int, default=5, help="random closed configurations for the generic ranks"
    )
    p_an.add_argument("--seed", type=int, default=0)
    p_an.add_argument("--json", action="store_true", help="all of it as JSON")
    p_gr = sub.add_parser(
        "grasp", help="find a grasp posture of a URDF robot and write a ready scenario file"
    )
    p_gr.add_argument("--urdf", required=True, help="the robot's URDF (a path or package://...)")
    p_gr.add_argument("--loop", required=True, help="the two frames holding the object, a,b")
    p_gr.add_argument("--joints", help="the joints kept, a,b,...; the others locked")
    _repeated(p_gr, "--lock", "NAME=VALUE", "a locked joint's value (rad or m; default 0)")
    p_gr.add_argument("--width", type=float, help="m: the object's size between the frames")
    p_gr.add_argument("--object-offset", help="m: x,y,z from the default object centre")
    p_gr.add_argument("--centre", help="m: x,y,z, the object's centre in the base frame")
    p_gr.add_argument("--approach", help="each frame's approach axis, e.g. z,-z (default: found)")
    p_gr.add_argument("--direction", default="across",
                      help="the object from A to B: across (horizontal, shoulder to shoulder: the "
                           "default), free, or x,y,z")  # fmt: skip
    p_gr.add_argument("--starts", type=int, default=16, help="random starts (default 16)")
    p_gr.add_argument("--seed", type=int, default=0)
    p_gr.add_argument("--out", help="the scenario file to write (default: print it)")
    sub.add_parser("list", help="shipped scenarios, models, solvers installed")
    sub.add_parser("models", help="the shipped models")
    p_rob = sub.add_parser("robots", help="the catalogue robots of example-robot-data")
    p_rob.add_argument("--find-grasps", nargs="?", const="all", metavar="NAMES",
                       help="find their grasps again (all, or NAMES: comma-separated) and rewrite "
                            "the stored file, the others kept (maintainers)")  # fmt: skip
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad input already
        return int(exc.code or 0)
    try:
        with _terminate_as_interrupt():
            code = _command(args)
            sys.stdout.flush()  # a closed pipe is found here, not at the interpreter's exit
        return code
    except (scenario_spec.ScenarioError, FolderError) as exc:
        print(f"qpctrl {args.command}: {exc}", file=sys.stderr)
        return 2
    except OutputError as exc:
        print(f"qpctrl {args.command}: {exc.strerror}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # `qpctrl sweep-report T.csv | head`: the reader has what it wanted
        _quiet_stdout()
        return 141  # as a shell reports a command ended by SIGPIPE (128 + 13)
    except KeyboardInterrupt:
        if args.command not in _INTERRUPTIBLE:  # its first Ctrl-C or SIGTERM: nothing to keep
            print(f"qpctrl {args.command}: interrupted", file=sys.stderr)
            return 130
        print(f"qpctrl {args.command}: interrupted again: stopped at once; the output folder "
              "keeps whole files only", file=sys.stderr)  # fmt: skip
        return 130
    except Exception as exc:  # a library's cleanup failing on the second Ctrl-C it was cut by
        if not isinstance(exc.__context__, KeyboardInterrupt):
            raise
        print(f"qpctrl {args.command}: interrupted again: stopped at once; the output folder "
              "keeps whole files only", file=sys.stderr)  # fmt: skip
        return 130


#: the commands that keep what was done on the first Ctrl-C or SIGTERM (:class:`Interrupts`)
_INTERRUPTIBLE = ("run", "compare", "sweep")


def _command(args: argparse.Namespace) -> int:
    """Run the parsed command (``main`` turns its errors into messages and exit codes)."""
    if args.command == "demo":
        if args.samples < 1:
            print(f"qpctrl demo: --samples must be ≥ 1, got {args.samples}", file=sys.stderr)
            return 2
        return demo(_count(SAMPLES, args.samples, "--samples"), _count(SEED, args.seed, "--seed"))
    if args.command in _INTERRUPTIBLE:
        with Interrupts() as stop:
            command = {"run": cmd_run, "compare": cmd_compare, "sweep": cmd_sweep}[args.command]
            return command(args, stop)
    if args.command == "analyze":
        return cmd_analyze(args)
    if args.command == "grasp":
        return cmd_grasp(args)
    if args.command == "robots":
        return cmd_robots(args)
    if args.command == "sweep-report":
        return cmd_sweep_report(args)
    if args.command == "report":
        return cmd_report(args)
    if args.command in ("list", "models"):
        return cmd_list(args)
    return 2  # pragma: no cover


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's flush at exit does not report the
    closed pipe again (the recipe of Python's signal module documentation)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, io.UnsupportedOperation):  # stdout captured: nothing to flush
        pass


@dataclass(frozen=True)
class Captured:
    """One command's exit code, stdout and stderr (:func:`capture`)."""

    code: int
    out: str
    err: str


def capture(argv: Sequence[str]) -> Captured:
    """Run ``qpctrl ARGV`` in this process with its output captured (for scripts and tests):
    ``capture(["run", "point_to_point", "--quiet"]).code``."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return Captured(code, out.getvalue(), err.getvalue())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
