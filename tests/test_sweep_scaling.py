"""A sweep's provenance, integrity and per-process caches (scenarios/sweep.py, issue 33):

- every row carries the commit (git's own HEAD, ``+dirty`` as git's status says), qpctrl's and
  the packages' installed versions (importlib.metadata, the modules' own ``__version__``), the
  host and the load; an installed copy (no checkout's top) is named by its version;
- a relative scenario path of a sweep file is resolved when the file is read, so that a worker in
  another folder finds it: a Dask worker moved to another folder, reached as an external
  scheduler, which also gets the sweep's ``allowed-failures`` for the sweep and its own back after;
  its workers' profilers are off for the sweep and on again after; a worker of two threads is
  named, and gives the rows of one process;
- the caches give the same scenario and robot for the same file and overrides, new ones once the
  file changes; a run on a cached robot (used by runs before it) is the same bits as one built anew;
- ``sweep-report`` names the row and the column of a bad cell, warns of rows of mixed commits naming
  them; a table written before the provenance columns still reads (the 30,000 rows of 2026-12-17), and a
  sweep into one gives its rows the new columns, empty.
"""

from __future__ import annotations

import csv
import io
import os
import socket
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
import qpsolvers

from qpctrl.scenarios import runner, spec, stats, sweep
from qpctrl.scenarios.cli import capture as cli

ROOT = Path(__file__).resolve().parents[1]
TINY = """\
name = "scaling"
scenarios = ["point_to_point"]
solvers = ["daqp"]
cases = ["reachable", "unreachable"]
seeds = 2
move = 0.05
hold = 0.02
"""


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True,
                          text=True).stdout  # fmt: skip


def test_rows_carry_the_commit_the_versions_and_the_host(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(TINY)
    sweep.sweep(sweep.load(path), tmp_path / "t.csv", workers=0)
    contents = sweep.read_table(tmp_path / "t.csv")
    assert contents.columns == sweep.COLUMNS and len(contents.rows) == 4
    head = _git("rev-parse", "HEAD").strip()
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no").strip())
    for row in contents.rows:
        assert row["commit"] == head + ("+dirty" if dirty else "")
        assert row["qpctrl_version"] == metadata.version("qpctrl")
        versions = dict(item.split("=") for item in row["versions"].split(";"))
        assert versions["pinocchio"] == pin.__version__
        assert versions["qpsolvers"] == qpsolvers.__version__
        assert versions["numpy"] == np.__version__
        assert set(versions) <= {name for name, _ in sweep.PACKAGES}
        assert row["host"] == socket.gethostname()
        assert 0.0 <= float(row["load"]) < 1e3
        reached = row["case"] == "reachable"  # (scenarios.stats: success, not just "ok")
        assert row["success"] == str(int(reached)) and (int(row["softened_steps"]) > 0 or reached)
    peer = sweep.run_case(
        sweep.Case("point_to_point", "placo", "reachable", 0, move=0.05, hold=0.02)
    )
    assert peer["iterations_median"] is None  # not measured: an empty cell
    with sweep.SweepTable(tmp_path / "peer.csv", "test") as out:
        out.add(peer)
    (written,) = sweep.read_table(tmp_path / "peer.csv").rows
    assert written["iterations_median"] == "" and written["success"] == str(peer["success"])
    # no checkout's top (an installed copy, or a copy inside another checkout): the version
    assert sweep.commit_of(tmp_path) == f"qpctrl-{metadata.version('qpctrl')}"
    assert sweep.commit_of(ROOT / "scenarios") == f"qpctrl-{metadata.version('qpctrl')}"
    assert sweep.provenance() is sweep.provenance()  # once per process


def test_a_relative_scenario_path_reaches_a_worker_in_another_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from distributed import Client, LocalCluster

    (tmp_path / "mine").mkdir()
    (tmp_path / "sweeps").mkdir()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "mine" / "p2p.toml").write_text(spec.find("point_to_point").read_text())
    (tmp_path / "sweeps" / "s.toml").write_text(
        TINY.replace('["point_to_point"]', '["../mine/p2p.toml"]')
    )
    monkeypatch.chdir(tmp_path)
    grid = sweep.load("sweeps/s.toml")  # relative, as typed
    assert grid.scenarios == (str(tmp_path / "mine" / "p2p.toml"),)
    seen: list[int] = []
    notes: list[str] = []
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:  # fmt: skip
        client.run(os.chdir, str(tmp_path / "elsewhere"))  # the worker in another folder
        assert set(client.run(os.getcwd).values()) == {str(tmp_path / "elsewhere")}
        before = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)

        def profiling() -> set[bool]:
            return set(client.run(lambda dask_worker: dask_worker.periodic_callbacks["profile"].is_running()).values())  # fmt: skip

        assert profiling() == {True}
        profiled: list[set[bool]] = []

        def progress(done: int, total: int) -> None:  # (called as rows come: the sweep running)
            seen.append(
                client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
            )
            profiled.append(profiling())

        summary = sweep.sweep(grid, tmp_path / "t.csv", scheduler=cluster.scheduler_address,
                              progress=progress, say=notes.append)  # fmt: skip
        after = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
        assert profiling() == {True}  # started again after the sweep
    assert profiled[1:] and all(p == {False} for p in profiled[1:])  # off during it
    assert summary["run"] == 4 and summary["not_ok"] == 0
    rows = sweep.read_table(tmp_path / "t.csv").rows
    assert {r["status"] for r in rows} == {"ok"}
    assert {r["scenario"] for r in rows} == {str(tmp_path / "mine" / "p2p.toml")}
    assert seen[1:] and set(seen[1:]) == {2}  # the sweep's retries, on the external scheduler
    assert after == before != 2  # given back
    assert len(notes) == 1 and "1 of its workers run more than one thread" in notes[0]
    sweep.sweep(grid, tmp_path / "here.csv", workers=0)  # two runs at a time, each its own robot:
    here = {r["id"]: r for r in sweep.read_table(tmp_path / "here.csv").rows}  # the same rows
    for row in rows:
        assert {k: v for k, v in row.items() if k not in sweep.TIMES} == {
            k: v for k, v in here[row["id"]].items() if k not in sweep.TIMES
        }


def test_the_caches_follow_the_file(tmp_path: Path) -> None:
    path = tmp_path / "p2p.toml"
    path.write_text(spec.find("point_to_point").read_text())
    name, sets = str(path), ["controller.dt=0.01"]
    a = sweep.cached_scenario(name, sets)
    assert sweep.cached_scenario(name, sets) is a
    assert sweep.cached_scenario(name) is not a  # other overrides: another entry
    robot, q = sweep.cached_robot(name, sets)
    again, q2 = sweep.cached_robot(name, sets)
    assert again is robot and q2 is not q and np.array_equal(q, q2)
    q2[0] += 1.0  # a copy: the cache's start is not written by a run
    assert np.array_equal(sweep.cached_robot(name, sets)[1], q)
    info = path.stat()
    path.write_text(path.read_text().replace("duration = 4.0", "duration = 3.0"))
    os.utime(path, ns=(info.st_atime_ns, info.st_mtime_ns + 1_000_000_000))
    b = sweep.cached_scenario(name, sets)
    assert b is not a and b.duration == 3.0 and a.duration == 4.0
    assert sweep.cached_robot(name, sets)[0] is not robot


CASES = [
    sweep.Case("point_to_point", "daqp-direct", "reachable", 3, move=0.2, hold=0.1),
    sweep.Case("point_on_plane", "daqp", "unreachable", 1, move=0.2, hold=0.1),
    sweep.Case("passive_grasp_6dof", "daqp-direct", "reachable", 2, move=0.2, hold=0.1),
    sweep.Case("point_to_point", "daqp-direct", "grasp", 0, move=0.2, hold=0.1),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c.scenario}-{c.case}")
def test_a_cached_run_is_the_same_bits_as_one_built_anew(case: sweep.Case) -> None:
    sweep.run_case(case)  # the caches warm, the robot used by a run before
    row = sweep.run_case(case)
    scenario, sets = sweep.scenario_and_sets(case)
    cached = runner.run(scenario, solver=case.solver, built=sweep.cached_robot(case.scenario, sets))
    sweep.clear_caches()
    fresh = runner.run(sweep.scenario_of(case), solver=case.solver)  # its own build_robot
    assert fresh.status == cached.status == row["status"] == "ok" and fresh.steps == 30
    for name in ("q", "qdot", "task_error", "closure_position", "closure_rotation", "iterations"):
        assert np.array_equal(getattr(cached, name), getattr(fresh, name)), name
    assert float(row["final_task_error"]) == float(fresh.task_error[-1])
    figures = stats.run_figures(fresh)  # the row's figures: the run's (scenarios.stats)
    for name in sweep.FIGURES:
        if name not in sweep.TIMES:
            assert row[name] == figures[name], name


@pytest.mark.parametrize("peer", ["placo", "pink", "mink"])
def test_a_peer_on_its_kept_models_is_the_same_bits_as_one_built_anew(
    peer: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A sweep's peer run on the cached robot uses the models kept for it (peers.MODELS: the URDF,
    Pink's model, mink's MjModel made once) and gives the rows of a run whose robot and models are
    built anew, to the bit; the clamp and the fair harness the same."""
    from qpctrl.scenarios import peers

    case = sweep.Case("point_on_plane", peer, "reachable", 1, move=0.2, hold=0.1)
    scenario, sets = sweep.scenario_and_sets(case)
    built = sweep.cached_robot(case.scenario, sets)
    first = peers.run_peer(scenario, peer, built=built)
    made: list[str] = []
    export, mink_model = peers.export, peers._mink_model

    def counted_export(*args: Any) -> Any:
        made.append("urdf")
        return export(*args)

    def counted_mink_model(*args: Any) -> Any:
        made.append("mjcf")
        return mink_model(*args)

    monkeypatch.setattr(peers, "export", counted_export)
    monkeypatch.setattr(peers, "_mink_model", counted_mink_model)
    kept = peers.run_peer(scenario, peer, built=sweep.cached_robot(case.scenario, sets))
    assert made == [], "the kept robot's models were made again"
    fresh = peers.run_peer(sweep.scenario_of(case), peer)  # its own robot and models
    assert made == (["mjcf"] if peer == "mink" else ["urdf"])
    assert fresh.status == kept.status == first.status == "ok" and fresh.steps == 30
    for name in ("q", "qdot", "task_error", "closure_position", "closure_rotation", "violation"):
        assert np.array_equal(getattr(kept, name), getattr(fresh, name)), name
        assert np.array_equal(getattr(first, name), getattr(fresh, name)), name
    assert kept.warnings == fresh.warnings


def test_a_robot_is_built_once_per_process(monkeypatch: pytest.MonkeyPatch) -> None:
    """Runs of one scenario and parameters build its robot once (it was twice a run), and its file
    is read once more per run (the case's target; three times a run before)."""
    built: list[str] = []
    loads: list[str] = []
    build_robot, load = runner.build_robot, spec.load

    def counted_build(scenario: spec.Scenario) -> Any:
        built.append(scenario.name)
        return build_robot(scenario)

    def counted_load(*args: Any, **kwargs: Any) -> spec.Scenario:
        loads.append(str(args[0]))
        return load(*args, **kwargs)

    monkeypatch.setattr(runner, "build_robot", counted_build)
    monkeypatch.setattr(spec, "load", counted_load)
    sweep.clear_caches()
    for seed in range(4):
        row = sweep.run_case(
            sweep.Case("point_to_point", "daqp", "reachable", seed, move=0.05, hold=0.02)
        )
        assert row["status"] == "ok"
    assert built == ["point_to_point"] and len(loads) == 1 + 4


def _table(tmp_path: Path) -> tuple[Path, list[bytes]]:
    path = tmp_path / "s.toml"
    path.write_text(TINY)
    table = tmp_path / "t.csv"
    sweep.sweep(sweep.load(path), table, workers=0)
    return table, table.read_bytes().splitlines(keepends=True)


def _with(line: bytes, **cells: str) -> bytes:
    fields = next(csv.reader([line.decode()]))
    for name, value in cells.items():
        fields[sweep.COLUMNS.index(name)] = value
    out = io.StringIO()
    csv.writer(out, lineterminator="\r\n").writerow(fields)
    return out.getvalue().encode()


def test_sweep_report_names_a_bad_cell_and_mixed_commits(tmp_path: Path) -> None:
    table, lines = _table(tmp_path)
    bad = tmp_path / "bad.csv"
    bad.write_bytes(b"".join([lines[0], lines[1], _with(lines[2], load="heavy"),
                              _with(lines[3], case="sideways"), lines[4]]))  # fmt: skip
    res = cli(["sweep-report", str(bad)])
    assert res.code == 1 and "Traceback" not in res.err
    assert "line 3: load 'heavy' is not a number" in res.err
    assert "line 4: case 'sideways' is not one of nominal, reachable, unreachable, grasp" in res.err
    mixed = tmp_path / "mixed.csv"
    other = "0" * 40
    mixed.write_bytes(b"".join([*lines[:3], _with(lines[3], commit=other),
                                _with(lines[4], commit="")]))  # fmt: skip
    res = cli(["sweep-report", str(mixed)])
    assert res.code == 0, res.err  # counted all the same: a warning
    ours = sweep.read_table(table).rows[0]["commit"]
    assert f"warning: rows of 3 commits ({ours}: 2 rows from line 2; {other}: 1 row from line 4; " \
           "none recorded (written before the column): 1 row from line 5)" in res.err  # fmt: skip
    header = tmp_path / "header.csv"
    header.write_bytes(lines[0].replace(b",host,", b",hostname,") + b"".join(lines[1:]))
    res = cli(["sweep-report", str(header)])
    assert res.code == 2 and "is not a sweep table (its first line:" in res.err


#: the robustness sweep's table of 2026-12-17, written before the provenance and figures columns
OLD_TABLE = ROOT / "docs" / "data" / "robustness_2026-12-17.csv.gz"


def test_an_older_table_still_reads_and_is_extended(tmp_path: Path) -> None:
    shipped = sweep.read_table(OLD_TABLE)
    assert shipped.columns == sweep.BASE_COLUMNS and shipped.whole and len(shipped.rows) == 30_000
    assert {r["commit"] for r in shipped.rows} == {""}
    res = cli(["sweep-report", str(OLD_TABLE)])
    assert res.code == 0 and "warning" not in res.err and "passive_grasp_6dof" in res.out
    _, lines = _table(tmp_path)
    base = len(sweep.BASE_COLUMNS)
    old = [b",".join(line.rstrip(b"\r\n").split(b",")[:base]) + b"\r\n" for line in lines[:3]]
    assert all(line.count(b",") == base - 1 for line in old)  # (no comma inside these cells)
    older = tmp_path / "older.csv"
    older.write_bytes(b"".join(old))
    before = sweep.read_table(older)
    assert before.columns == sweep.BASE_COLUMNS and len(before.rows) == 2
    notes: list[str] = []
    path = tmp_path / "s.toml"
    summary = sweep.sweep(sweep.load(path), older, workers=0, say=notes.append)
    assert summary["run"] == 2 and summary["skipped"] == 2
    new = sweep.COLUMNS[len(sweep.BASE_COLUMNS) :]
    assert len(notes) == 1 and notes[0].endswith(
        f": a table of 17 columns (written before commit); its 2 rows given the {len(new)} new "
        f"columns ({', '.join(new)}), empty"
    )
    after = sweep.read_table(older)
    assert after.columns == sweep.COLUMNS and after.whole and len(after.rows) == 4
    for was, now in zip(before.rows, after.rows[:2], strict=True):
        assert now == was  # the same cells, the new ones empty
    assert all(r["commit"] for r in after.rows[2:])


def test_a_runs_limit_figures_are_those_of_its_steps() -> None:
    """A run makes its steps' limit figures after its loop, from its rows of q and q̇
    (result.limit_rows); they are each step's own (StepResult.violation, .limit_margin, the run
    remade here step by step), to the bit: on the reference law, which crosses a limit there."""
    scenario = runner.with_solver(spec.load("point_to_point_limits"), "reference")
    result = runner.run(scenario)
    robot, q = runner.build_robot(scenario)
    task, set_target, _ = runner.build_task(scenario, robot)
    controller = runner.build_controller(scenario, robot, task)
    violation, margin = [], []
    for k in range(scenario.steps):
        set_target(k * scenario.controller.dt)
        res = controller.step(q)
        q = res.q
        violation.append(res.violation)
        margin.append(res.limit_margin)
    assert result.steps == scenario.steps
    assert np.array_equal(result.violation, violation)
    assert np.array_equal(result.limit_margin, margin)
    assert result.violation.max() > 1e-3 and result.limit_margin.min() < 0.0  # (it crosses one)


def test_a_robots_memo_is_computed_once_and_stays_with_it() -> None:
    """Robot.memo computes a value once per robot (the reach, the compiled kinematics' record
    kept there); a robot made from it (dataclasses.replace) has none of it; the reach kept is the
    one computed at the grasp posture."""
    from dataclasses import replace

    from qpctrl.kinematics.loops import reach

    robot, _ = runner.build_robot(spec.load("point_to_point"))
    calls: list[int] = []

    def make(value: int) -> int:
        calls.append(value)
        return value

    assert robot.memo("k", lambda: make(7)) == 7
    assert robot.memo("k", lambda: make(8)) == 7 and calls == [7]
    assert reach(robot) == reach(robot, robot.q_grasp) == robot.memo(("reach",), lambda: -1.0)
    other = replace(robot)
    assert other.memo("k", lambda: 9) == 9 and robot.memo("k", lambda: 0) == 7


def test_a_files_key_finds_a_relative_path_from_where_it_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """file_key finds a shipped name's file once per process, a relative path's each time (from
    the working folder then): two folders' files of one relative name are two keys; a file
    removed is ScenarioError naming it."""
    sweep.clear_caches()
    found: list[str] = []
    find = spec.find

    def counted(name: Any) -> Path:
        found.append(str(name))
        return find(name)

    monkeypatch.setattr(spec, "find", counted)
    shipped = sweep.file_key("point_to_point")
    assert sweep.file_key("point_to_point") == shipped and found == ["point_to_point"]
    text = find("point_to_point").read_text()
    for folder, extra in (("a", ""), ("b", "\n# another file\n")):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "s.toml").write_text(text + extra)
    monkeypatch.chdir(tmp_path / "a")
    a = sweep.file_key("s.toml")
    monkeypatch.chdir(tmp_path / "b")
    b = sweep.file_key("s.toml")
    assert a[0] == str(tmp_path / "a" / "s.toml") and b[0] == str(tmp_path / "b" / "s.toml")
    assert a[2] != b[2] and found.count("s.toml") == 2
    absolute = str(tmp_path / "a" / "s.toml")
    assert sweep.file_key(absolute) == a
    (tmp_path / "a" / "s.toml").unlink()
    with pytest.raises(spec.ScenarioError, match="no file"):
        sweep.file_key(absolute)


def test_a_sweeps_local_cluster_has_its_settings_on_every_process() -> None:
    """dask_client's LocalCluster runs with LOCAL_CLUSTER's settings on its scheduler and its
    workers (each a process of its own): no profiler, the event loop's tick every 1 s, the
    system monitor every 2 s, the worker's memory monitor every 1 s (Dask's defaults: 20 ms,
    0.5 s, 0.1 s), as their periodic callbacks run them."""

    def periods(server: Any) -> dict[str, Any]:
        return {n: c.callback_time for n, c in server.periodic_callbacks.items()
                if n in ("tick", "monitor", "memory_monitor")}  # fmt: skip

    def of_worker(dask_worker: Any) -> dict[str, Any]:
        profiling = any(c.is_running() for n, c in dask_worker.periodic_callbacks.items()
                        if n in ("profile", "profile-cycle"))  # fmt: skip
        return {**periods(dask_worker), "profiling": profiling, "pid": os.getpid()}

    def of_scheduler(dask_scheduler: Any) -> dict[str, Any]:
        return periods(dask_scheduler)

    with sweep.dask_client(1) as client:
        (worker,) = client.run(of_worker).values()
        scheduler = client.run_on_scheduler(of_scheduler)
    assert worker.pop("pid") != os.getpid() and worker.pop("profiling") is False
    assert worker == {"tick": 1000, "monitor": 2000, "memory_monitor": 1000}, worker
    assert scheduler == {"tick": 1000, "monitor": 2000}, scheduler


def test_a_sweeps_batches_mix_its_scenarios() -> None:
    """Dask's batches hold every case once, at most the batch size each, and each mixes the
    sweep's scenarios as the whole sweep does (the 6-D runs, three times a point's, spread over
    them: the batches end together)."""
    spec_ = sweep.SweepSpec(name="mix", scenarios=("point_to_point", "point_on_plane",
                                                    "passive_grasp_6dof"),
                            solvers=("daqp-direct",), cases=("reachable",), seeds=40)  # fmt: skip
    cases = spec_.runs()
    assert [c.scenario for c in cases[:3]] == ["point_to_point"] * 3  # (the sweep's own order)
    size = sweep.batch_size(len(cases), 2)
    out = sweep.batches(cases, size)
    assert sorted(c.id for b in out for c in b) == sorted(c.id for c in cases)
    assert max(len(b) for b in out) <= size and len(out) == -(-len(cases) // size)
    for b in out:
        counts = [sum(c.scenario == s for c in b) for s in spec_.scenarios]
        assert max(counts) - min(counts) <= 1, counts
    assert sweep.batches(cases[:1], 16) == [cases[:1]] and sweep.batches([], 4) == []
