"""``qpctrl sweep`` (scenarios/sweep.py): the sweep file's checks, the rows of a sweep on a Dask
LocalCluster of two worker processes equal to the same sweep in one process (times aside), each row
equal to the run it stands for, a worker killed mid-sweep losing no row, a stopped sweep resumed
without a row twice, and a failure kept as a row with its status."""

from __future__ import annotations

import csv
import gzip
import json
import os
import signal
import threading
from pathlib import Path
from typing import Any

import pytest

from qpctrl.scenarios import runner, sweep
from qpctrl.scenarios.cli import capture as cli
from qpctrl.scenarios.spec import ScenarioError

TIMES = sweep.TIMES
SMALL = """
name = "small"
scenarios = ["point_to_point", "point_on_plane"]
solvers = ["daqp-direct", "placo", "pink"]
cases = ["reachable", "unreachable", "grasp"]
seeds = 2
move = 0.3
hold = 0.1
priority = "soft"
parameters = { "controller.null_space" = [false] }
"""


def _write(tmp: Path, text: str = SMALL) -> Path:
    path = tmp / "sweep.toml"
    path.write_text(text)
    return path


def _rows(table: Path) -> dict[str, dict[str, str]]:
    with table.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    ids = [r["id"] for r in rows]
    assert len(ids) == len(set(ids)), "a row written twice"
    return {r["id"]: {k: v for k, v in r.items() if k not in TIMES} for r in rows}


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[sweep.SweepSpec, dict[str, Any]]:
    folder = tmp_path_factory.mktemp("sweep")
    spec = sweep.load(_write(folder))
    summary = sweep.sweep(spec, folder / "one.csv", workers=0)
    assert summary["run"] == len(spec.runs()) == 2 * 3 * 3 * 2
    return spec, _rows(folder / "one.csv")


def test_two_workers_give_the_rows_of_one_process(
    reference: tuple[sweep.SweepSpec, dict[str, Any]], tmp_path: Path
) -> None:
    spec, one = reference
    summary = sweep.sweep(spec, tmp_path / "two.csv", workers=2)
    assert summary["run"] == len(one) and not summary["interrupted"]
    assert _rows(tmp_path / "two.csv") == one


def test_each_row_is_the_run_it_stands_for(
    reference: tuple[sweep.SweepSpec, dict[str, Any]],
) -> None:
    """Rows recomputed directly (runner.run / peers.run_peer on scenario_of(case)): the same
    status, steps and final task error; every run the sweep's one formulation (``priority =
    "soft"``: the parameter task.priority of each, the peers given the same soft task; ours
    without the null-space criterion, which the peers have not: beside a soft task it is a
    weighted cost, and it leaves ours up to 1.4e-4 m off a reachable target), no NaN,
    no limit violation by our solver or PlaCo; unreachable targets end far, reachable ones at 0."""
    from qpctrl.scenarios.peers import run_peer

    spec, one = reference
    for case in spec.runs():
        assert ("task.priority", "soft") in case.parameters
        assert json.loads(one[case.id]["parameters"]) == {
            "controller.null_space": False, "task.priority": "soft"}  # fmt: skip
    for case in spec.runs()[::7]:
        row = one[case.id]
        scenario = sweep.scenario_of(case)
        assert scenario.task.priority == "soft"
        run = (
            run_peer(scenario, case.solver, priority="soft")
            if case.solver in ("placo", "pink")
            else runner.run(scenario, solver=case.solver)
        )
        assert row["status"] == run.status and int(row["steps"]) == run.steps
        if run.steps:
            assert float(row["final_task_error"]) == float(run.task_error[-1])
    for row in one.values():
        assert row["non_finite"] in ("False", "")
        assert row["status"] == "ok" and row["limit_violations"] == (
            "0" if row["solver"] != "pink" else row["limit_violations"]
        )
        error = float(row["final_task_error"])
        assert (error > 1e-2) if row["case"] == "unreachable" else (error < 1e-6)


def test_a_killed_worker_loses_no_row(
    reference: tuple[sweep.SweepSpec, dict[str, Any]], tmp_path: Path
) -> None:
    from distributed import Client, LocalCluster

    spec, one = reference
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:  # fmt: skip
        with Client(cluster) as client:  # (closed before the sweep's own client connects)
            pids = list(client.run(os.getpid).values())
        killed: list[int] = []

        def progress(done: int, total: int) -> None:
            if done == 3 and not killed:  # mid-sweep: one worker dies with its tasks
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        summary = sweep.sweep(
            spec, tmp_path / "killed.csv", scheduler=cluster.scheduler_address, progress=progress
        )
    assert killed and summary["run"] == len(one)
    assert _rows(tmp_path / "killed.csv") == one


def test_a_stopped_sweep_resumes_without_a_row_twice(
    reference: tuple[sweep.SweepSpec, dict[str, Any]], tmp_path: Path
) -> None:
    spec, one = reference
    stop = threading.Event()

    def progress(done: int, total: int) -> None:
        if done == 5:
            stop.set()

    first = sweep.sweep(spec, tmp_path / "t.csv", workers=0, progress=progress, stop=stop)
    assert first["interrupted"] and first["run"] == 5 and len(_rows(tmp_path / "t.csv")) == 5
    second = sweep.sweep(spec, tmp_path / "t.csv", workers=0)
    assert second["skipped"] == 5 and second["run"] == len(one) - 5
    assert _rows(tmp_path / "t.csv") == one


def test_a_run_that_raises_is_a_row_with_its_status(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    spec = sweep.load(
        _write(tmp_path, SMALL.replace('["daqp-direct", "placo", "pink"]', '["daqp-direct"]'))
    )

    def broken(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("the machine caught fire")

    monkeypatch.setattr(runner, "run", broken)
    sweep.sweep(spec, tmp_path / "t.csv", workers=0)
    rows = _rows(tmp_path / "t.csv")
    assert len(rows) == len(spec.runs()) and all(
        r["status"] == "error: RuntimeError: the machine caught fire" for r in rows.values()
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (SMALL + "colour = 1\n", "sweep: unknown key 'colour'"),
        (SMALL.replace('cases = ["reachable", "unreachable", "grasp"]', 'cases = ["reachabel"]'), r"cases\[0\]: expected .nominal. or .reachable."),
        (SMALL.replace('"placo", "pink"', '"placo", "drake"'), "solvers"),
        (SMALL.replace('"point_on_plane"', '"dynamic_pid_step"'), r"scenarios\[1\]: 'dynamic_pid_step' is a dynamic scenario"),
        (SMALL.replace("seeds = 2", "seeds = 0"), r"seeds: expected an integer in \[1, 100000\]: random cases per kind, got 0"),
        (SMALL.replace('"controller.null_space" = [false]', '"controller.dt" = [-1.0]'), "controller.dt"),
        (SMALL.replace('scenarios = ["point_to_point", "point_on_plane"]', ""), "sweep: missing required key 'scenarios'"),
    ],
)  # fmt: skip
def test_a_bad_sweep_file_is_refused_naming_the_field(
    tmp_path: Path, text: str, message: str
) -> None:
    with pytest.raises(ScenarioError, match=message):
        sweep.load(_write(tmp_path, text))


def test_the_command_line(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        SMALL.replace('["daqp-direct", "placo", "pink"]', '["placo"]').replace(
            "seeds = 2", "seeds = 1"
        ),
    )
    res = cli(["sweep", str(path), "--out", str(tmp_path / "t.csv"), "--workers", "0", "--quiet"])
    assert res.code == 0 and "6 rows run (0 already in" in res.out
    res = cli(["sweep", str(path), "--out", str(tmp_path / "t.csv"), "--workers", "0", "--quiet"])
    assert res.code == 0 and "0 rows run (6 already in" in res.out
    assert cli(["sweep", str(path), "--out", str(tmp_path / "u.csv"), "--workers", "-1"]).code == 2
    res = cli(
        ["sweep", str(path), "--out", str(tmp_path / "u.csv"), "--scheduler", "localhost:8786"]
    )
    assert res.code == 2 and "--scheduler: expected an address like tcp://HOST:PORT" in res.err


def _table(path: Path, rows: list[dict[str, Any]]) -> Path:
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, sweep.COLUMNS)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r.get(k, "") for k in sweep.COLUMNS})
    return path


def test_the_report_counts_each_scenario_and_solver(tmp_path: Path) -> None:
    """sweep-report on a table of known rows: the runs (against what the sweep file asks for), the
    failures by case and kind, the non-finite runs, those past a limit and the largest excess."""

    def row(solver: str, case: str, seed: int, status: str = "ok", **extra: Any) -> dict[str, Any]:
        return {"id": f"point_to_point|{solver}|{case}|{seed}|{{}}", "scenario": "point_to_point",
                "solver": solver, "case": case, "seed": seed, "parameters": "{}",
                "status": status, "limit_violations": 0, "max_violation": 0.0,
                "max_closure_position_m": 1e-8, "non_finite": False, **extra}  # fmt: skip

    table = _table(tmp_path / "t.csv", [
        row("daqp-direct", "reachable", 0),
        row("daqp-direct", "unreachable", 0, "failed at step 12: SolverError: daqp: cycling"),
        row("daqp-direct", "unreachable", 1, "error: ValueError: bad", max_closure_position_m=3e-7),
        row("pink", "reachable", 0, limit_violations=2, max_violation=9.4e-5, non_finite=True),
        row("pink", "unreachable", 0, "not expressible: Pink cannot express point_on_plane"),
    ])  # fmt: skip
    spec = sweep.SweepSpec("t", ("point_to_point",), ("pink", "daqp-direct", "placo"),
                           ("reachable", "unreachable"), seeds=2)  # fmt: skip
    rows = {r.solver: r for r in sweep.report(table, spec)}
    assert [r.solver for r in sweep.report(table, spec)] == ["pink", "daqp-direct", "placo"]
    d = rows["daqp-direct"]
    assert (d.runs, d.expected, d.not_ok, d.violating, d.non_finite) == (3, 4, 2, 0, 0)
    assert d.not_ok_cases == {"unreachable": 2} and d.statuses == {"failed": 1, "error": 1}
    assert d.rate == pytest.approx(2 / 3) and d.max_closure_m == 3e-7
    p = rows["pink"]
    assert (p.runs, p.inexpressible, p.not_ok, p.rate) == (2, 1, 0, 0.0)  # not a failure
    assert (p.violating, p.non_finite, p.max_violation) == (1, 1, 9.4e-5)
    assert (rows["placo"].runs, rows["placo"].expected) == (0, 4)
    text = sweep.format_report(list(rows.values()))
    assert "3/4" in text and "66.67 %" in text and "unreachable 2" in text
    md = sweep.format_report(list(rows.values()), markdown=True)
    assert md.splitlines()[1].startswith("|---|") and md.count("\n") == 4
    res = cli(["sweep-report", str(table), "--markdown"])
    assert res.code == 0 and "| point_to_point | daqp-direct | 3 | 0 | 2 |" in res.out
    res = cli(["sweep-report", str(tmp_path / "none.csv")])
    assert res.code == 2 and "TABLE: no sweep table at" in res.err
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    res = cli(["sweep-report", str(tmp_path / "other.csv")])
    assert res.code == 2 and "is not a sweep table" in res.err
    packed = tmp_path / "t.csv.gz"  # as docs/data keeps it: the same report
    packed.write_bytes(gzip.compress(table.read_bytes()))
    assert (
        cli(["sweep-report", str(packed), "--markdown"]).out
        == cli(["sweep-report", str(table), "--markdown"]).out
    )
    (tmp_path / "bytes.csv").write_bytes(bytes(range(128, 256)))
    res = cli(["sweep-report", str(tmp_path / "bytes.csv")])
    assert res.code == 2 and "bytes.csv' is not a sweep table (its first line" in res.err
    (tmp_path / "cut.csv.gz").write_bytes(packed.read_bytes()[:40])
    res = cli(["sweep-report", str(tmp_path / "cut.csv.gz")])
    assert res.code == 2 and "cut.csv.gz' is not a sweep table (a CSV file" in res.err


def test_the_report_piped_into_a_reader_that_stops(tmp_path: Path) -> None:
    """`qpctrl sweep-report T.csv | head -1`: the reader closes the pipe after its line; the
    command ends quietly (no traceback) with the shell's code for SIGPIPE, 141."""
    import subprocess
    import sys

    rows = [{"id": f"point_to_point|{s}|reachable|{k}|{{}}", "scenario": "point_to_point",
             "solver": s, "case": "reachable", "seed": k, "parameters": "{}", "status": "ok",
             "limit_violations": 0, "max_violation": 0.0, "max_closure_position_m": 1e-8,
             "non_finite": False} for s in ("daqp-direct", "osqp", "quadprog") for k in range(3)]  # fmt: skip
    table = _table(tmp_path / "t.csv", rows)
    code = ("import sys; from qpctrl.scenarios.cli import main; "
            "sys.stdout.reconfigure(write_through=False); sys.exit(main(sys.argv[1:]))")  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-c", code, "sweep-report", str(table)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader is gone before the first line is written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "Traceback" not in err and "BrokenPipeError" not in err
