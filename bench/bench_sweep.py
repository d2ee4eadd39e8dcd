"""Throughput of ``qpctrl sweep`` on the robustness sweep's reachable case
(scenarios/sweeps/robustness.toml: point to point, point on a plane, the 6-D pose; random reachable
targets, a 1 s move and 0.5 s hold, 150 steps a run), in one run of this script:

1. what a run spends besides its step loop (its scenario, random target, robot, the controller's
   build and first-step layout, and the figures): the median over runs of its wall time less its
   loop's (timed by the run's progress calls), in this process, with the per-process caches
   (scenarios.sweep ``cached_scenario``, ``cached_robot``) and without the closest approach, as a
   sweep's run now is, and without them (emptied before each run, the robot built anew by the run,
   the closest approach computed: the code before the caches); and
   the loop's time per step besides the controller's step (the target, the recording);
2. runs/s and steps/s of the same sweep (``--seeds`` seeds a scenario) in one process (a process
   of its own, as ``qpctrl sweep --workers 0`` runs it), on a Dask LocalCluster of one worker
   process and of two (``qpctrl sweep --workers N``'s own: ``sweep.dask_client``), and shared
   between two plain processes (no scheduler: the ceiling of two workers on this machine at that
   moment), each into a new table (written, locked and fsync'ed as a sweep
   does), ``--repeat`` sweeps of each kind taken in turn (a load that changes meanwhile touches
   every kind), their medians and the ratios to the one process, and each round's ratios (the
   machine's speed changes from one sweep to the next, by up to a half here); the CPU time a run takes in the
   process that writes the table (with a LocalCluster's scheduler and client) and in the workers,
   and the ratio that CPU allows on free cores. A process's start (its imports and first runs,
   ~2 s; a cluster's workers too) is timed apart, before any sweep; every process's caches are
   emptied before each sweep (each fills its own, as in a sweep).

Usage: ``python bench/bench_sweep.py [--seeds N] [--repeat K] [--workers 0,1,2] [--solvers S,...]
[--json FILE]``. The target on a 2-core machine: 2 workers ≥ 1.6× the one process.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from qpctrl.scenarios import runner, stats, sweep
from qpctrl.scenarios.sweep import SweepSpec

SCENARIOS = ("point_to_point", "point_on_plane", "passive_grasp_6dof")


def grid(seeds: int, solvers: tuple[str, ...]) -> SweepSpec:
    """The robustness sweep's reachable case, ``seeds`` seeds a scenario and solver, its
    parameters (its one formulation: the task soft, no null-space criterion)."""
    robustness = sweep.load(
        Path(__file__).resolve().parents[1] / "scenarios/sweeps/robustness.toml"
    )
    return SweepSpec(name="throughput", scenarios=SCENARIOS, solvers=solvers, cases=("reachable",),
                     seeds=seeds, move=robustness.move, hold=robustness.hold,
                     beyond=robustness.beyond, parameters=robustness.parameters)  # fmt: skip


def outside_steps(spec: SweepSpec, cached: bool, runs: int) -> dict[str, float]:
    """Medians over ``runs`` runs in this process: ``outside_ms``, a run's wall time besides its
    step loop (the loop timed from before its first step to its last, by ``run``'s progress calls),
    with the first step's extra over the median step (its controller's layout, built anew each
    run) counted outside; ``layout_ms``, that extra; ``loop_us``, the loop's time per step besides
    the controller's step (the target, the recording); ``besides_steps_ms``, the run's wall time
    less its controller's steps (the two before, the loop's own time too)."""
    figures: dict[str, list[float]] = {"outside_ms": [], "layout_ms": [], "loop_us": [],
                                       "besides_steps_ms": []}  # fmt: skip
    for case in spec.runs()[:runs]:
        if not cached:
            sweep.clear_caches()
        marks: list[float] = []

        def progress(done: int, total: int, marks: list[float] = marks) -> None:
            if done == 1 or done == total:
                marks.append(time.perf_counter())

        start = time.perf_counter()
        scenario, sets = sweep.scenario_and_sets(case)
        built = sweep.cached_robot(case.scenario, sets) if cached else None
        result = runner.run(
            scenario, solver=case.solver, built=built, progress=progress, closest=not cached
        )  # (cached, a sweep's run: no closest approach)
        stats.run_figures(result)  # (the row's figures, as run_case makes them)
        wall = time.perf_counter() - start
        steps = np.asarray(result.step_time, dtype=float)
        layout = float(steps[0] - np.median(steps))
        loop = marks[-1] - marks[0] + float(steps[0])  # (from before the first step)
        figures["outside_ms"].append(1e3 * (wall - loop + layout))
        figures["layout_ms"].append(1e3 * layout)
        figures["loop_us"].append(1e6 * (loop - float(steps.sum())) / len(steps))
        # everything but the controller's steps (the layout counted with the rest)
        figures["besides_steps_ms"].append(1e3 * (wall - float(steps.sum()) + layout))
    return {k: float(np.median(v)) for k, v in figures.items()}


def warm(spec: SweepSpec) -> str:
    """A process as a sweep's worker is after its first runs (imports, first layouts, a run of
    each scenario outside the grid), its caches then emptied; its pid."""
    for scenario in spec.scenarios:
        sweep.run_case(sweep.Case(scenario, spec.solvers[0], "reachable", 10**6, move=spec.move,
                                  hold=spec.hold))  # fmt: skip
    sweep.clear_caches()
    return str(os.getpid())


def cpu_seconds() -> float:
    """This process's CPU time so far (user and system), s."""
    t = os.times()
    return t.user + t.system


def timed(spec: SweepSpec, table: Path, scheduler: str | None, client: Any) -> dict[str, Any]:
    """One sweep of ``spec`` into a new table: in this process (``scheduler`` None) or on the
    cluster at ``scheduler`` (its workers' caches emptied first, as this process's); with the CPU
    time it took, in this process (with a LocalCluster's scheduler and the client) and in the
    workers."""
    sweep.clear_caches()
    workers_before = sum(client.run(cpu_seconds).values()) if client is not None else 0.0
    if client is not None:
        client.run(sweep.clear_caches)
    here = cpu_seconds()
    if scheduler is None:
        summary = sweep.sweep(spec, table, workers=0)
    else:
        summary = sweep.sweep(spec, table, scheduler=scheduler)
    here = cpu_seconds() - here
    there = sum(client.run(cpu_seconds).values()) - workers_before if client is not None else 0.0
    return {**summary, "cpu_here_s": here, "cpu_workers_s": there}


def part(spec: SweepSpec, table: Path, index: int, parts: int) -> dict[str, Any]:
    """Part ``index`` of ``parts`` of the sweep's runs (every ``parts``-th, from ``index``) in this
    process into a new table, as a sweep in one process runs and writes them (``run_local``, a
    :class:`~qpctrl.scenarios.sweep.SweepTable`), with no scheduler: two such processes side by
    side are what two processes can do on this machine now, the ceiling of two workers'."""
    sweep.clear_caches()
    cases = spec.runs()[index::parts]
    cpu, started = cpu_seconds(), time.perf_counter()
    steps = not_ok = 0
    with sweep.SweepTable(table, "bench_sweep part") as out:
        for row in sweep.run_local(cases):
            out.add(row)
            steps += int(row.get("steps") or 0)
            not_ok += row.get("status") != "ok"
    return {"run": len(cases), "steps": steps, "not_ok": not_ok,
            "seconds": time.perf_counter() - started, "cpu_here_s": cpu_seconds() - cpu}  # fmt: skip


#: the one process: a process of its own (as ``qpctrl sweep --workers 0`` is, with none of this
#: one's clusters' threads beside it), started and warmed once; a table's path a line on its stdin,
#: a sweep's summary (with its CPU time) a line of JSON on its stdout
ONE_PROCESS = """
import json, sys
sys.path.insert(0, sys.argv[1])
import bench_sweep as b
spec = b.grid(int(sys.argv[2]), tuple(sys.argv[3].split(",")))
b.warm(spec)
print("ready", flush=True)
for line in sys.stdin:
    table, *share = line.split()
    if share:  # a part of the runs (index, parts): b.part
        summary = b.part(spec, b.Path(table), int(share[0]), int(share[1]))
    else:
        summary = b.timed(spec, b.Path(table), None, None)
    print(json.dumps(summary), flush=True)
"""


class OneProcess:
    """The one-process sweeps' process (:data:`ONE_PROCESS`)."""

    def __init__(self, seeds: int, solvers: tuple[str, ...]) -> None:
        here = str(Path(__file__).resolve().parent)
        self.proc = subprocess.Popen([sys.executable, "-c", ONE_PROCESS, here, str(seeds),
                                      ",".join(solvers)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)  # fmt: skip
        assert self.proc.stdout is not None and self.proc.stdout.readline().strip() == "ready"

    def sweep(self, table: Path) -> dict[str, Any]:
        self.send(f"{table}")
        return self.receive()

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(f"{line}\n")
        self.proc.stdin.flush()

    def receive(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        return dict(json.loads(self.proc.stdout.readline()))

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=60)


def side_by_side(plain: list[OneProcess], folder: Path, k: int) -> dict[str, Any]:
    """The sweep's runs shared between the ``plain`` processes (:func:`part`), all started at
    once: its wall time until the last is done, the runs, the processes' CPU."""
    started = time.perf_counter()
    for i, proc in enumerate(plain):
        proc.send(f"{folder / f'plain_{k}_{i}.csv'} {i} {len(plain)}")
    parts = [proc.receive() for proc in plain]
    seconds = time.perf_counter() - started
    steps = sum(p["steps"] for p in parts)
    return {"run": sum(p["run"] for p in parts), "not_ok": sum(p["not_ok"] for p in parts),
            "seconds": seconds, "steps_per_second": steps / seconds,
            "cpu_here_s": sum(p["cpu_here_s"] for p in parts), "cpu_workers_s": 0.0}  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20,
                        help="seeds a scenario and solver (default 20: 60 runs of 150 steps)")  # fmt: skip
    parser.add_argument("--repeat", type=int, default=3,
                        help="sweeps of each kind, taken in turn (default 3; medians)")  # fmt: skip
    parser.add_argument("--workers", default="0,1,2",
                        help="worker counts, comma-separated; 0: this process (default 0,1,2)")  # fmt: skip
    parser.add_argument("--solvers", default="daqp-direct",
                        help="comma-separated (default daqp-direct: the compiled step)")  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="write the figures to this file")
    parser.add_argument("--no-plain", dest="plain", action="store_false",
                        help="without the 2 plain processes beside 2 workers (the ceiling)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.repeat < 1:
        parser.error(f"--seeds, --repeat: expected counts ≥ 1, got {args.seeds}, {args.repeat}")
    try:
        counts = [int(w) for w in args.workers.split(",")]
    except ValueError:
        parser.error(f"--workers: expected integers separated by commas, got {args.workers!r}")
    if any(w < 0 for w in counts) or len(set(counts)) != len(counts):
        parser.error(f"--workers: expected distinct counts ≥ 0, got {args.workers!r}")
    solvers = tuple(s.strip() for s in args.solvers.split(",") if s.strip())
    spec = grid(args.seeds, solvers)
    n = len(spec.runs())
    probe = min(n, 15)
    warm(spec)  # (imports and first layouts, outside every figure)
    before = outside_steps(spec, cached=False, runs=probe)
    after = outside_steps(spec, cached=True, runs=probe)
    # the kinds of sweep: the worker counts, and "plain" (two processes of their own, no
    # scheduler: the ceiling of two workers on this machine now) beside 2 workers
    kinds: list[int | str] = [*counts, *(["plain"] if 2 in counts and args.plain else [])]
    sweeps: dict[int | str, list[dict[str, Any]]] = {w: [] for w in kinds}
    starts: dict[int | str, float] = {}
    with contextlib.ExitStack() as stack:
        folder = Path(
            stack.enter_context(tempfile.TemporaryDirectory(prefix="qpctrl-bench-sweep-"))
        )
        clusters: dict[int, tuple[str | None, Any]] = {0: (None, None)}
        one = None
        if 0 in counts:
            started = time.perf_counter()
            one = OneProcess(args.seeds, solvers)
            stack.callback(one.close)
            starts[0] = time.perf_counter() - started
        plain: list[OneProcess] = []
        if "plain" in kinds:
            started = time.perf_counter()
            for _ in range(2):
                plain.append(OneProcess(args.seeds, solvers))
                stack.callback(plain[-1].close)
            starts["plain"] = time.perf_counter() - started
        for workers in (w for w in counts if w):  # started and warmed before any timing
            started = time.perf_counter()
            client = stack.enter_context(sweep.dask_client(workers))  # (qpctrl sweep's own)
            client.wait_for_workers(workers)
            client.run(warm, spec)
            starts[workers] = time.perf_counter() - started
            clusters[workers] = (client.scheduler.address, client)
        for k in range(args.repeat):  # in turn: a load that changes meanwhile touches every kind
            for kind in kinds:
                print(f"{n} runs, workers={kind}, sweep {k + 1} of {args.repeat} ...",
                      file=sys.stderr, flush=True)  # fmt: skip
                table = folder / f"sweep_{kind}_{k}.csv"
                if kind == "plain":
                    sweeps[kind].append(side_by_side(plain, folder, k))
                elif kind == 0 and one is not None:
                    sweeps[0].append(one.sweep(table))
                else:
                    assert isinstance(kind, int)
                    sweeps[kind].append(timed(spec, table, *clusters[kind]))
    load = os.getloadavg()
    print(f"\nqpctrl sweep, the robustness sweep's reachable case: {len(SCENARIOS)} scenarios × "
          f"{', '.join(solvers)} × {args.seeds} seeds = {n} runs of 150 steps, {args.repeat} "
          f"sweeps of each kind in turn, medians (load {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at "
          f"the end, {os.cpu_count()} cores)")  # fmt: skip
    print(f"a run besides its step loop (median of {probe}, this process): "
          f"{before['outside_ms']:.1f} ms built anew, {after['outside_ms']:.1f} ms with the caches "
          f"(of which its controller's layout {after['layout_ms']:.1f} ms); the loop "
          f"{after['loop_us']:.0f} µs a step besides the controller's step; all but its "
          f"controller's steps {after['besides_steps_ms']:.1f} ms")  # fmt: skip
    rows = []
    for kind in kinds:
        done = sweeps[kind]
        rows.append({"workers": kind, "start_s": starts.get(kind, 0.0),
                     "runs": done[0]["run"], "not_ok": max(d["not_ok"] for d in done),
                     "seconds": float(np.median([d["seconds"] for d in done])),
                     "runs_per_second": float(np.median([d["run"] / d["seconds"] for d in done])),
                     "steps_per_second": float(np.median([d["steps_per_second"] for d in done])),
                     "cpu_here_ms": 1e3 * float(np.median([d["cpu_here_s"] / d["run"] for d in done])),
                     "cpu_workers_ms": 1e3 * float(np.median([d["cpu_workers_s"] / d["run"] for d in done])),
                     "sweeps": done})  # fmt: skip
    base = next((r for r in rows if r["workers"] == 0), None)
    cores = os.cpu_count() or 1
    print(f"{'':<24}{'start s':>8}{'runs':>6}{'not ok':>8}{'seconds':>9}{'runs/s':>8}"
          f"{'steps/s':>9}{'× 1 process':>13}{'CPU ms/run':>18}{'bound ×':>9}")  # fmt: skip
    for r in rows:
        label = {0: "one process", "plain": "2 plain processes"}.get(
            r["workers"], f"{r['workers']} worker process(es)")  # fmt: skip
        r["ratio"] = r["runs_per_second"] / base["runs_per_second"] if base else None
        # what the CPU a run takes allows on free cores: the workers' share of runs at a time, and
        # every process's CPU (this one's: the scheduler, the client, the table) over the cores
        here, there = r["cpu_here_ms"], r["cpu_workers_ms"]
        if r["workers"] == 0:
            per_second = 1e3 / here
        elif r["workers"] == "plain":  # (two processes: their CPU a run, over the cores)
            per_second = min(2, cores) * 1e3 / here
        else:
            per_second = min(r["workers"] * 1e3 / there, cores * 1e3 / (here + there))
        r["bound_ratio"] = per_second * base["cpu_here_ms"] / 1e3 if base else None
        ratio = f"{r['ratio']:.2f}" if r["ratio"] else "-"
        bound = f"{r['bound_ratio']:.2f}" if r["bound_ratio"] else "-"
        cpu = f"{here:.0f}" if r["workers"] in (0, "plain") else f"{here:.0f} + {there:.0f}"
        print(f"{label:<24}{r['start_s']:>8.1f}{r['runs']:>6}{r['not_ok']:>8}{r['seconds']:>9.2f}"
              f"{r['runs_per_second']:>8.1f}{r['steps_per_second']:>9.0f}{ratio:>13}{cpu:>18}"
              f"{bound:>9}")  # fmt: skip
    print(
        "CPU ms/run: this process's (+ the workers'; 2 plain processes: both's); bound ×: the "
        f"runs/s that CPU allows on {cores} free cores, × the one process's (the machine's other "
        "load aside)"
    )
    paired = {}
    if 0 in sweeps and 2 in sweeps:  # each round's 2 workers against that round's one process
        rate = {w: [d["run"] / d["seconds"] for d in sweeps[w]] for w in sweeps}
        paired["two_workers_per_round"] = [a / b for a, b in zip(rate[2], rate[0], strict=True)]
        line = ("2 workers × the one process of the same round: "
                + ", ".join(f"{x:.2f}" for x in paired["two_workers_per_round"])
                + f" (median {np.median(paired['two_workers_per_round']):.2f})")  # fmt: skip
        if "plain" in sweeps:
            paired["plain_per_round"] = [a / b for a, b in zip(rate["plain"], rate[0], strict=True)]
            paired["two_workers_of_plain"] = [a / b for a, b in zip(rate[2], rate["plain"], strict=True)]  # fmt: skip
            line += ("; 2 plain processes × it: "
                     + ", ".join(f"{x:.2f}" for x in paired["plain_per_round"])
                     + f" (median {np.median(paired['plain_per_round']):.2f}): 2 workers reach "
                     f"{np.median(paired['two_workers_of_plain']):.0%} of what two processes "
                     "do on this machine now")  # fmt: skip
        print(line)
    if args.json is not None:
        args.json.write_text(json.dumps({"built_anew": before, "cached": after, "load": load,
                                         "rows": rows, "paired": paired}, indent=2))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
