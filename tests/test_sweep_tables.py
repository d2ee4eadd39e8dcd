"""Sweep tables that stay whole (scenarios/sweep.py ``SweepTable``, ``read_table``), and the sweep's
bad inputs and interrupts:

- one writer per table: a second sweep into it is refused (exit 2) naming the first's pid, command
  and start (in this process, and a real second process);
- rows written whole: a table cut mid-row, at a field's end or before its line end, two rows run
  together, a short row, a repeated row, a line that is not UTF-8: the next sweep sets them aside
  into TABLE.torn, says which lines, and runs their runs again, so the table ends with every run
  once, equal to a sweep never cut; ``kill -9`` of a real sweep in the middle of a row's write;
- ``sweep-report`` counts whole rows only, names the others (exit 1), and ``--spec`` never says
  complete for such a table; ``--retry-errors`` runs the error rows again, replacing them;
- ``--out``, ``--max-runs``, ``--workers`` and ``--scheduler`` checked before any work (exit 2, one
  line naming the option); the grid bounded by ``max_runs``; every range of a sweep file;
- the first Ctrl-C or SIGTERM stops a sweep with the rows done (exit 1), even with no worker to
  run anything, and a Ctrl-C at the terminal (the whole process group, the Dask workers too) prints
  no worker's traceback;
- property-based: any JSON-like value at any key of a sweep file, through the command line, exits
  0 or 2 and never a traceback; any bytes appended to a table: sweep-report and the next sweep
  never a traceback, and the table whole after the sweep.
"""

from __future__ import annotations

import csv
import errno
import io
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from qpctrl.scenarios import sweep
from qpctrl.scenarios.cli import capture as cli
from qpctrl.scenarios.spec import MAX_STEPS, ScenarioError, steps_of

TIMES = sweep.TIMES
#: six short runs (a Python-step backend: 7 steps each)
TINY = """\
name = "tables"
scenarios = ["point_to_point"]
solvers = ["daqp"]
cases = ["reachable", "unreachable"]
seeds = 3
move = 0.05
hold = 0.02
"""


def _rows(table: Path) -> dict[str, dict[str, str]]:
    """The table's rows by id, times aside; the table must be whole, each run once."""
    contents = sweep.read_table(table)
    assert contents.whole, contents.problems()
    assert table.read_bytes().endswith(b"\n")
    with table.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len({r["id"] for r in rows}), "a run written twice"
    return {r["id"]: {k: v for k, v in r.items() if k not in TIMES} for r in rows}


def _sweep(spec: Path, table: Path, *extra: str) -> Any:
    return cli(["sweep", str(spec), "--out", str(table), "--workers", "0", "--quiet", *extra])


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bytes, dict[str, Any]]:
    """The sweep file, its table made whole in one go (bytes), and its rows."""
    folder = tmp_path_factory.mktemp("tables")
    spec = folder / "tiny.toml"
    spec.write_text(TINY)
    res = _sweep(spec, folder / "whole.csv")
    assert res.code == 0, res.err
    rows = _rows(folder / "whole.csv")
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows.values())
    return spec, (folder / "whole.csv").read_bytes(), rows


def _lines(data: bytes) -> list[bytes]:
    return data.splitlines(keepends=True)


# -- one writer ----------------------------------------------------------------------------------
def test_a_second_sweep_into_a_table_is_refused_naming_the_first(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path
) -> None:
    spec, _, rows = tiny
    table = tmp_path / "t.csv"
    with sweep.SweepTable(table, "qpctrl sweep the-first"):
        assert sweep.lock_path(table).exists()
        res = _sweep(spec, table)
        assert res.code == 2 and res.err.count("\n") == 1 and "Traceback" not in res.err
        assert (f"--out: '{table}' is in use by another sweep (pid {os.getpid()}, qpctrl sweep "
                "the-first, since 20") in res.err  # fmt: skip
        assert "wait for it to end or choose another table" in res.err
        assert not table.exists()  # the second wrote nothing
    assert not sweep.lock_path(table).exists()  # the lock goes with its holder
    assert _sweep(spec, table).code == 0 and _rows(table) == rows


# -- rows whole ----------------------------------------------------------------------------------
def _cut_mid_row(data: bytes) -> bytes:
    last = _lines(data)[-1]
    return data[: len(data) - len(last) // 2]


def _cut_at_a_field(data: bytes) -> bytes:
    last = _lines(data)[-1]
    start = len(data) - len(last)
    return data[: start + last.index(b",ok,") + 1]  # "…,{}," : the status to come


def _cut_before_the_line_end(data: bytes) -> bytes:
    return data[:-3]  # the wall time's last digit and "\r\n"


def _glued(data: bytes) -> bytes:
    """Rows run together (as a resume before whole rows did): a row cut mid-way, the next row
    appended to it on the same line, then the rows after."""
    lines = _lines(data)
    return b"".join([*lines[:3], lines[3][: len(lines[3]) // 2] + lines[4], *lines[5:]])


def _short_row(data: bytes) -> bytes:
    lines = _lines(data)
    return b"".join([*lines[:2], b"point_to_point|daqp|reachable|1|{},point_to_point,daqp\r\n",
                     *lines[3:]])  # fmt: skip


def _repeated(data: bytes) -> bytes:
    lines = _lines(data)
    return b"".join([*lines[:5], lines[2], *lines[5:]])


def _not_utf8(data: bytes) -> bytes:
    lines = _lines(data)
    return b"".join([*lines[:4], b"\xff\xfe garbage\r\n", *lines[4:]])


def _number_garbled(data: bytes) -> bytes:
    lines = _lines(data)
    return b"".join([*lines[:3], lines[3].replace(b",ok,7,", b",ok,seven,"), *lines[4:]])


DAMAGES = {
    "cut mid-row": (_cut_mid_row, "line 7: cut short (no line end; "),
    "cut at a field's end": (
        _cut_at_a_field,
        f"line 7: cut short (no line end; 7 fields, expected {len(sweep.COLUMNS)})",
    ),
    "cut before its line end": (_cut_before_the_line_end, "line 7: cut short (no line end)"),
    "two rows run together": (_glued, "line 4: "),
    "a short row": (_short_row, f"line 3: 3 fields, expected {len(sweep.COLUMNS)}"),
    "a row repeated": (_repeated, "line 6: a second row of the run on line 3"),
    "not UTF-8": (_not_utf8, "line 5: not UTF-8 text"),
    "a count that is none": (_number_garbled, "line 4: steps 'seven' is not a count"),
}


@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_a_damaged_table_is_set_aside_and_its_runs_run_again(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path, damage: str
) -> None:
    """The damage found at the start: set aside (named on stderr, moved to TABLE.torn), its run
    run again; the table then has every run once, each row equal to the sweep never cut (ids,
    seeds and figures, times aside); sweep-report --spec then says complete."""
    spec, whole, rows = tiny
    make, named = DAMAGES[damage]
    table = tmp_path / "t.csv"
    damaged = make(whole)
    table.write_bytes(damaged)
    report = cli(["sweep-report", str(table), "--spec", str(spec)])
    assert report.code == 1 and "Traceback" not in report.err, report.err
    assert named in report.err and "is not whole" in report.err
    assert "not complete" in report.err and "complete: all" not in report.err
    res = _sweep(spec, table)
    assert res.code == 0 and "Traceback" not in res.err, res.err
    assert f"--out: '{table}': set 1 row aside into '{table}.torn' ({named}" in res.err
    assert _rows(table) == rows
    torn = (tmp_path / "t.csv.torn").read_bytes()
    assert torn and torn in damaged + b"\n"  # the bytes set aside, as they were
    report = cli(["sweep-report", str(table), "--spec", str(spec)])
    assert report.code == 0 and "complete: all 6 runs the sweep file asks for" in report.err


KILLED = r"""
import os, signal, sys
from qpctrl.scenarios import sweep
from qpctrl.scenarios.cli import main
rows = []
def half_then_killed(fd, data):
    if not data.startswith(b"id,"):
        rows.append(data)
        if len(rows) == int(sys.argv[1]):  # this row: half of it written, then kill -9
            os.write(fd, data[: len(data) // 2])
            os.kill(os.getpid(), signal.SIGKILL)
    sweep._write_all(fd, data)
sweep.SweepTable._write = staticmethod(half_then_killed)
sys.exit(main(sys.argv[2:]))
"""


def test_a_sweep_killed_in_the_middle_of_a_row_resumes_whole(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path
) -> None:
    """``kill -9`` of a real sweep process while it writes its fourth row (half of the row on
    disk): the lock went with it, and the next sweep sets the half row aside and ends whole."""
    spec, _, rows = tiny
    table = tmp_path / "t.csv"
    args = ["sweep", str(spec), "--out", str(table), "--workers", "0", "--quiet"]
    proc = subprocess.run([sys.executable, "-c", KILLED, "4", *args], capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    data = table.read_bytes()
    assert data.count(b"\n") == 4 and not data.endswith(b"\n")  # header, 3 rows, half a row
    res = _sweep(spec, table)
    assert res.code == 0, res.err
    assert "set 1 row aside" in res.err and "line 5: cut short (no line end" in res.err
    assert "3 rows run (3 already in" in res.out
    assert _rows(table) == rows
    assert not sweep.lock_path(table).exists()


def test_a_failed_write_is_taken_back(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The disk full in the middle of the third row (half of it written, then ENOSPC): the row is
    taken back, exit 1 with one line; the table keeps its two whole rows, and a rerun goes on."""
    spec, _, rows = tiny
    table = tmp_path / "t.csv"
    written: list[bytes] = []

    def full(fd: int, data: bytes) -> None:
        if not data.startswith(b"id,"):
            written.append(data)
            if len(written) == 3:
                os.write(fd, data[: len(data) // 2])
                raise OSError(errno.ENOSPC, "No space left on device")
        sweep._write_all(fd, data)

    monkeypatch.setattr(sweep.SweepTable, "_write", staticmethod(full))
    res = _sweep(spec, table)
    assert res.code == 1 and res.err.count("\n") == 1 and "Traceback" not in res.err, res.err
    assert (f"could not write a row to '{table}': No space left on device; the table keeps its "
            "whole rows (rerun to go on)") in res.err  # fmt: skip
    assert len(_rows(table)) == 2 and not sweep.lock_path(table).exists()
    monkeypatch.undo()
    res = _sweep(spec, table)
    assert res.code == 0 and "4 rows run (2 already in" in res.out and "aside" not in res.err
    assert _rows(table) == rows


# -- sweep-report --------------------------------------------------------------------------------
def test_the_report_names_torn_and_repeated_rows_and_never_says_complete(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path
) -> None:
    spec, whole, _ = tiny
    lines = _lines(whole)
    table = tmp_path / "t.csv"
    table.write_bytes(b"".join([lines[0], b"a,b,c\r\n", *lines[1:4], lines[1], lines[4]]))
    res = cli(["sweep-report", str(table), "--spec", str(spec)])
    assert res.code == 1 and "Traceback" not in res.err
    assert f"1 torn row: line 2: 3 fields, expected {len(sweep.COLUMNS)}" in res.err
    assert "1 duplicate row: line 6: a second row of the run on line 3" in res.err
    assert "not complete: 4 of 6 runs the sweep file asks for, 2 missing" in res.err
    assert "4/6" in res.out  # whole rows only, each once
    (tmp_path / "short.csv").write_bytes(lines[0] + b"x,y\r\n")  # the short row
    res = cli(["sweep-report", str(tmp_path / "short.csv")])
    assert res.code == 1 and f"line 2: 2 fields, expected {len(sweep.COLUMNS)}" in res.err
    assert "Traceback" not in res.err and res.err.count("\n") == 1
    for empty in (b"", lines[0][:20]):  # no header, or half of one: no table
        (tmp_path / "empty.csv").write_bytes(empty)
        res = cli(["sweep-report", str(tmp_path / "empty.csv")])
        assert res.code == 2 and "Traceback" not in res.err and "not a sweep table" in res.err


def test_the_report_of_a_table_being_written_counts_the_rows_so_far(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path
) -> None:
    """While a sweep holds the table, a last line with no line end is the row it is writing:
    not counted, not called torn; the report says who is writing."""
    spec, whole, _ = tiny
    table = tmp_path / "t.csv"
    last = _lines(whole)[-1]
    table.write_bytes(whole[: -len(last)])
    with sweep.SweepTable(table, "qpctrl sweep writing"):
        with table.open("ab") as fh:  # the writer's row, half written
            fh.write(last[: len(last) // 2])
        res = cli(["sweep-report", str(table), "--spec", str(spec)])
    assert res.code == 0 and "5/6" in res.out and "torn" not in res.err, res.err
    assert f"is being written by a sweep (pid {os.getpid()}, qpctrl sweep writing" in res.err
    assert "not complete: 5 of 6 runs" in res.err
    res = cli(["sweep-report", str(table)])  # the writer gone: the cut row is torn
    assert res.code == 1 and "line 7: cut short (no line end" in res.err


# -- --retry-errors ------------------------------------------------------------------------------
def test_retry_errors_runs_the_error_rows_again_in_place(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path
) -> None:
    spec, whole, rows = tiny
    lines = _lines(whole)
    table = tmp_path / "t.csv"
    errors = []
    for i in (2, 5):  # two rows that ended in error (a run that raised, a row lost on a cluster)
        fields = next(csv.reader([lines[i].decode()]))
        errors.append(fields[0])
        fields[6:] = ["error: RuntimeError: the machine caught fire", "0", *[""] * 8, "0.1",
                      *[""] * (len(sweep.COLUMNS) - len(sweep.BASE_COLUMNS))]  # fmt: skip
        out = io.StringIO()
        csv.writer(out, lineterminator="\r\n").writerow(fields)
        lines[i] = out.getvalue().encode()
    table.write_bytes(b"".join(lines))
    res = _sweep(spec, table)  # without the flag: the error rows are rows, kept
    assert res.code == 0 and "0 rows run (6 already in" in res.out
    res = _sweep(spec, table, "--retry-errors")
    assert res.code == 0 and "2 rows run (4 already in" in res.out
    assert "--retry-errors: 2 rows that ended in error taken out of the table" in res.err
    assert _rows(table) == rows and all(r["status"] == "ok" for r in _rows(table).values())
    assert [r["id"] for r in sweep.read_table(table).rows][-2:] == errors  # run again, appended
    assert not (tmp_path / "t.csv.torn").exists()  # nothing torn: nothing set aside


# -- options checked before any work ---------------------------------------------------------------
@pytest.fixture
def no_run(monkeypatch: pytest.MonkeyPatch) -> None:
    def ran(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("a run was made")

    monkeypatch.setattr(sweep, "run_case", ran)


def _out_cases(tmp: Path) -> dict[str, tuple[str, str]]:
    (tmp / "folder").mkdir()
    (tmp / "a_file").write_text("x")
    (tmp / "other.csv").write_text("a,b\n1,2\n")
    (tmp / "packed.csv").write_bytes(b"\x1f\x8b\x08\x00rest")
    readonly = tmp / "readonly"
    readonly.mkdir()
    readonly.chmod(0o555)
    locked_out = "/sys/t.csv" if os.geteuid() == 0 else str(readonly / "t.csv")  # root writes 0o555
    return {
        "a folder": (str(tmp / "folder"), "is a folder; expected a CSV file in it"),
        "empty": ("", "--out: expected the path of a CSV table, got ''"),
        "the null device": ("/dev/null", "is not a regular file (a device, a pipe or a socket)"),
        "a missing parent": (str(tmp / "none" / "t.csv"), "/none' does not exist"),
        "a file as its folder": (str(tmp / "a_file" / "t.csv"), "cannot be used: Not a directory"),
        "gzip": (str(tmp / "t.csv.gz"), "a compressed table cannot be written a row at a time"),
        "read-only": (locked_out, "cannot write in its folder (its lock file .t.csv.lock)"),
        "not a table": (str(tmp / "other.csv"), "is not a sweep table (its first line: 'a,b')"),
        "gzip inside": (str(tmp / "packed.csv"), "is compressed (gzip)"),
    }


@pytest.mark.parametrize("case", ["a folder", "empty", "the null device", "a missing parent",
                                  "a file as its folder", "gzip", "read-only", "not a table",
                                  "gzip inside"])  # fmt: skip
def test_a_bad_out_is_refused_before_any_work(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path, no_run: None, case: str
) -> None:
    spec = tiny[0]
    out, message = _out_cases(tmp_path)[case]
    before = sorted(p.name for p in tmp_path.rglob("*"))
    res = cli(["sweep", str(spec), "--out", out, "--workers", "0", "--quiet"])
    assert res.code == 2 and res.err.count("\n") == 1 and "Traceback" not in res.err, res.err
    assert res.err.startswith("qpctrl sweep: --out: ") and message in res.err, res.err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing made
    (tmp_path / "readonly").chmod(0o755)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--max-runs", "0"], "--max-runs: expected an integer in [1, 1e+09]: the most runs the sweep may have, got '0'"),
        (["--max-runs", "1e10"], "--max-runs: expected an integer in [1, 1e+09]"),
        (["--max-runs", "2.5"], "--max-runs: expected an integer in [1, 1e+09]"),
        (["--max-runs", "many"], "--max-runs: expected an integer in [1, 1e+09]"),
        (["--max-runs", "nan"], "--max-runs: expected an integer in [1, 1e+09]"),
        (["--max-runs", "5"], "--max-runs: the sweep has 6 runs (1 scenarios × 1 solvers × 6 cases and seeds × 1 parameter combinations), more than --max-runs = 5"),
        (["--workers", "-1"], "--workers: expected an integer in [0, 256]"),
        (["--workers", "100000"], "--workers: expected an integer in [0, 256]"),
        (["--scheduler", "localhost:8786"], "--scheduler: expected an address like tcp://HOST:PORT"),
        (["--scheduler", "tcp://127.0.0.1:x"], "--scheduler: expected an address like tcp://HOST:PORT, got 'tcp://127.0.0.1:x'"),
    ],
)  # fmt: skip
def test_a_bad_option_is_refused_before_any_work(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path, no_run: None,
    argv: list[str], message: str,
) -> None:  # fmt: skip
    table = tmp_path / "t.csv"
    res = cli(["sweep", str(tiny[0]), "--out", str(table), "--quiet", *argv])
    assert res.code == 2 and res.err.count("\n") == 1 and "Traceback" not in res.err, res.err
    assert message in res.err, res.err
    assert not table.exists()


def test_an_unreachable_scheduler_is_one_line_within_the_timeout(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Nothing listens on loopback port 1: one line naming --scheduler once the connect timeout
    is over (10 s by default; 1 s here), nothing written."""
    assert sweep.SCHEDULER_TIMEOUT <= 10
    monkeypatch.setattr(sweep, "SCHEDULER_TIMEOUT", 1.0)
    table = tmp_path / "t.csv"
    res = cli(["sweep", str(tiny[0]), "--out", str(table), "--quiet",
               "--scheduler", "tcp://127.0.0.1:1"])  # fmt: skip
    assert res.code == 2 and res.err.count("\n") == 1 and "Traceback" not in res.err, res.err
    assert "--scheduler: no Dask scheduler answered at 'tcp://127.0.0.1:1' within 1 s" in res.err
    assert not table.exists() and not sweep.lock_path(table).exists()


def test_a_client_whose_event_loop_did_not_start_is_tried_again() -> None:
    """distributed's LoopRunner asserts when its event-loop thread does not start within its own
    10 s (seen once under load): the client is made again, up to LOOP_TRIES times, then one
    line says so."""
    calls: list[tuple[str, float]] = []

    def flaky(fails: int) -> Any:
        def make(scheduler: str, timeout: float) -> Any:
            calls.append((scheduler, timeout))
            if len(calls) <= fails:
                raise AssertionError
            return "client"

        return make

    assert sweep._client(flaky(sweep.LOOP_TRIES - 1), "tcp://h:1", 2.0) == "client"
    assert calls == [("tcp://h:1", 2.0)] * sweep.LOOP_TRIES
    calls.clear()
    with pytest.raises(
        ScenarioError, match=r"--scheduler: Dask's client did not start its event loop"
    ):
        sweep._client(flaky(sweep.LOOP_TRIES), "tcp://h:1", 2.0)
    assert len(calls) == sweep.LOOP_TRIES


# -- the grid bounded, the file's ranges ---------------------------------------------------------
def _spec(tmp: Path, text: str) -> Path:
    path = tmp / "s.toml"
    path.write_text(text)
    return path


def test_a_grid_above_max_runs_is_refused_before_any_work(tmp_path: Path, no_run: None) -> None:
    """The issue's 24 M runs: 100000 seeds × 2 cases × a grid of 120: refused at once, with the
    product; raised with max_runs or --max-runs, lowered with either."""
    gains = ", ".join(str(round(0.01 * k, 2)) for k in range(1, 41))
    text = (
        TINY.replace("seeds = 3", "seeds = 100000")
        + "{bound}"
        + (f'[parameters]\n"controller.dt" = [0.01, 0.005, 0.002]\n"task.gain" = [{gains}]\n')
    )
    res = _sweep(_spec(tmp_path, text.format(bound="")), tmp_path / "t.csv")
    assert res.code == 2 and res.err.count("\n") == 1, res.err
    assert ("max_runs: the sweep has 24,000,000 runs (1 scenarios × 1 solvers × 200,000 cases "
            "and seeds × 120 parameter combinations), more than max_runs = 1,000,000") in res.err  # fmt: skip
    with pytest.raises(ScenarioError, match="more than max_runs = 23,999,999"):
        sweep.load(_spec(tmp_path, text.format(bound="max_runs = 23999999\n")))
    wide = _spec(tmp_path, text.format(bound="max_runs = 24000000\n"))
    assert sweep.load(wide).size == 24_000_000
    with pytest.raises(ScenarioError, match="more than --max-runs = 1,000,000"):
        sweep.load(wide, max_runs=1_000_000)
    small = _spec(tmp_path, TINY + "max_runs = 5\n")
    assert "more than max_runs = 5" in _sweep(small, tmp_path / "t.csv").err
    assert sweep.load(small, max_runs=6).size == 6  # --max-runs replaces the file's bound


_BOUND = f"{MAX_STEPS:.0e}"
_DT = 5000.02 / (2 * MAX_STEPS)  #: a dt of the grid that makes twice the steps a scenario may have


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ("seeds = 0", "seeds: expected an integer in [1, 100000]: random cases per kind, got 0"),
        ("seeds = 100001", "seeds: expected an integer in [1, 100000]"),
        ("seeds = 2.5", "seeds: expected an integer in [1, 100000]"),
        ("seeds = true", "seeds: expected an integer in [1, 100000]"),
        ("move = 0", "move: expected a finite number in (0, 10000] (s), got 0"),
        ("move = 1e5", "move: expected a finite number in (0, 10000] (s)"),
        ("hold = -1", "hold: expected a finite number in [0, 10000] (s)"),
        ("hold = nan", "hold: expected a finite number in [0, 10000] (s), got nan"),
        ("beyond = 11", "beyond: expected a finite number in [0, 10] (m)"),
        ("max_runs = 0", "max_runs: expected an integer in [1, 1e+09]"),
        ("max_runs = 1e12", "max_runs: expected an integer in [1, 1e+09]"),
        ("move = 1e-12\nhold = 0", "move, hold: 1e-12 s at dt = 0.01 s (scenarios[0]) makes 0 steps; expected 1 to " + _BOUND),
        (f'move = 5000\n[parameters]\n"controller.dt" = [0.01, {_DT!r}]', f"move, hold: 5000.02 s at dt = {_DT:g} s (scenarios[0]) makes {steps_of(5000.02, _DT):,} steps; expected 1 to " + _BOUND),
        ('name = ""', "name: expected a printable name of 1 to 100 characters"),
        ("name = 3", "name: expected a printable name of 1 to 100 characters, got 3"),
        ('solvers = []', "solvers: expected a list of 1 to 100 names, got []"),
        ("solvers = [1]", "solvers: expected a list of 1 to 100 names, got [1]"),
        ('cases = ["reachable", "reachable"]', "cases: a name given twice"),
        ('seedz = 3', "sweep: unknown key 'seedz'; closest: 'seeds' (valid: name, scenarios"),
        ("parameters = 3", "parameters: expected a table of key = [values], got 3"),
        ('parameters = { "a b" = [1] }', "parameters: expected a scenario key like \"controller.dt\", got 'a b'"),
        ('parameters = { "task.gain" = [] }', "parameters.task.gain: expected a list of 1 to 100 values, got []"),
        ('parameters = { "task.gain" = 0.5 }', "parameters.task.gain: expected a list of 1 to 100 values"),
        ('parameters = { "task.gain" = [1, 0.5, 1] }', "parameters.task.gain: a value given twice in [1, 0.5, 1]"),
        ("parameters = { \"task.gain\" = [1979-05-27] }", "parameters.task.gain[0]: expected a number, string, boolean, array or table"),
        ('parameters = { "task.gain" = [2.0] }', "task.gain"),
        ('priority = "firm"', "priority: expected 'scenario' or 'soft' or 'hard', got 'firm'"),
        ('priority = 1', "priority: expected 'scenario' or 'soft' or 'hard', got 1"),
        ('priority = "soft"\nparameters = { "task.priority" = ["hard"] }', "priority: 'soft' and parameters.\"task.priority\" both set the object task's priority; give one"),
    ],
)  # fmt: skip
def test_every_range_of_a_sweep_file_is_stated(
    tmp_path: Path, no_run: None, edit: str, message: str
) -> None:
    keys = {line.split("=")[0].strip() for line in edit.splitlines()}
    lines = [line for line in TINY.splitlines() if line.split("=")[0].strip() not in keys]
    res = _sweep(_spec(tmp_path, "\n".join([*lines, edit]) + "\n"), tmp_path / "t.csv")
    assert res.code == 2 and res.err.count("\n") == 1 and "Traceback" not in res.err, res.err
    assert message in res.err, res.err


# -- interrupts ----------------------------------------------------------------------------------
GATED = r"""
import sys
from qpctrl.scenarios import sweep
from qpctrl.scenarios.cli import main
real = sweep.run_case
calls = []
def gated(case, stop=None):
    calls.append(case)
    if len(calls) == int(sys.argv[1]) + 1:  # the run under way when the signal comes
        assert stop is not None and stop.wait(600)
    return real(case, stop)
sweep.run_case = gated
sys.exit(main(sys.argv[2:]))
"""


def _wait_rows(table: Path, n: int, proc: subprocess.Popen[str], timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if table.exists() and table.read_bytes().count(b"\n") >= n + 1:
            return
        time.sleep(0.01)
    raise AssertionError(f"{n} rows not written (exit {proc.poll()})")


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_the_first_signal_stops_a_sweep_keeping_its_rows(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path, signum: int
) -> None:
    """A real sweep process, its fourth run under way: a second sweep into its table is refused
    naming its pid; then SIGTERM (or SIGINT): exit 1, the three rows kept whole, the run under way
    dropped, the lock gone; the next sweep makes the three others, each once."""
    spec, _, rows = tiny
    table = tmp_path / "t.csv"
    args = ["sweep", str(spec), "--out", str(table), "--workers", "0", "--quiet"]
    proc = subprocess.Popen([sys.executable, "-c", GATED, "3", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        _wait_rows(table, 3, proc)
        second = _sweep(spec, table)
        assert (
            second.code == 2
            and f"in use by another sweep (pid {proc.pid}, qpctrl sweep " in second.err
        )
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 1, err
    said = "terminated (SIGTERM)" if signum == signal.SIGTERM else "interrupted"
    assert "Traceback" not in err and f"qpctrl: {said}; finishing the step" in err
    assert "3 rows run (0 already in" in out
    assert (
        "interrupted after 3 of the 6 runs to make (kept in the table; the runs under way " in out
    )
    kept = _rows(table)
    assert len(kept) == 3 and all(rows[k] == v for k, v in kept.items())
    assert not sweep.lock_path(table).exists()
    res = _sweep(spec, table)
    assert res.code == 0 and "3 rows run (3 already in" in res.out and _rows(table) == rows


def test_a_stop_is_seen_with_no_worker_to_run_anything(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path
) -> None:
    """A scheduler with no worker: no row ever comes; the stop (as the first Ctrl-C sets it) ends
    the sweep all the same, with nothing run and the table untouched."""
    from distributed import Client, LocalCluster

    spec = sweep.load(tiny[0])
    stop = threading.Event()
    with (LocalCluster(n_workers=0, dashboard_address=None, scheduler_port=0) as cluster,
          Client(cluster) as watcher):  # fmt: skip

        def stop_once_submitted() -> None:
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                if watcher.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)):
                    break
                time.sleep(0.02)
            stop.set()

        thread = threading.Thread(target=stop_once_submitted)
        thread.start()
        summary = sweep.sweep(spec, tmp_path / "t.csv", scheduler=cluster.scheduler_address,
                              stop=stop)  # fmt: skip
        thread.join()
    assert summary["interrupted"] and summary["run"] == 0 and summary["todo"] == 6
    assert not (tmp_path / "t.csv").exists() and not sweep.lock_path(tmp_path / "t.csv").exists()


def test_ctrl_c_at_the_terminal_stops_a_sweep_on_workers_quietly(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path
) -> None:
    """SIGINT to the whole process group (a Ctrl-C at the terminal: the Dask worker processes get
    it too): exit 1, the rows done kept, and no worker's traceback on stderr."""
    spec, _, rows = tiny
    many = tmp_path / "many.toml"
    many.write_text(spec.read_text().replace("seeds = 3", "seeds = 200"))
    table = tmp_path / "t.csv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "qpctrl.scenarios.cli", "sweep", str(many), "--out", str(table),
         "--workers", "1", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    try:
        _wait_rows(table, 2, proc)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 1, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert "interrupted after" in out
    kept = _rows(table)
    assert 2 <= len(kept) < 400 and all(rows[k] == v for k, v in kept.items() if k in rows)


# -- property-based ------------------------------------------------------------------------------
hypothesis = pytest.importorskip("hypothesis")
st = hypothesis.strategies

#: numbers that make cheap runs when valid (a short move, a coarse dt) and every kind of invalid one
_numbers = st.one_of(
    st.integers(-3, 4), st.sampled_from([10**6, 10**12, -(10**9)]),
    st.floats(0.01, 0.08), st.floats(-1.0, 0.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, 5e-324, 1e-300, -0.0]),
)  # fmt: skip
_atoms = st.one_of(st.booleans(), _numbers, st.text(max_size=20),
                   st.sampled_from(["point_to_point", "point_on_plane", "daqp", "placo", "pink",
                                    "reachable", "unreachable", "grasp", "nominal", "../x.toml"]))  # fmt: skip
_values = st.recursive(_atoms, lambda inner: st.lists(inner, max_size=3)
                       | st.dictionaries(st.text(max_size=8), inner, max_size=3), max_leaves=8)  # fmt: skip
_keys = st.one_of(st.sampled_from(sweep._KEYS), st.text(max_size=10))
#: changes that keep a sweep valid (or nearly): so that some examples run
_plausible = st.sampled_from([
    ("seeds", 2), ("move", 0.03), ("hold", 0.0), ("beyond", 0.5), ("cases", ["nominal"]),
    ("cases", ["grasp"]), ("cases", ["unreachable", "nominal"]), ("solvers", ["quadprog"]),
    ("solvers", ["daqp", "placo"]), ("solvers", ["pink"]), ("scenarios", ["point_on_plane"]),
    ("max_runs", 2), ("name", "x" * 100), ("parameters", {"controller.dt": [0.02]}),
    ("parameters", {"task.gain": [0.5, 1.0]}), ("parameters", {"duration": [0.05]}),
])  # fmt: skip
_changes = st.one_of(st.tuples(_keys, _values), _plausible)
#: a grid's values: any, or a short list of values most keys take
_grid_values = st.one_of(_values, st.lists(st.sampled_from([0.01, 0.02, 0.05, 0.5, 1.0]), min_size=1,
                                           max_size=2, unique=True))  # fmt: skip
_grid_keys = st.sampled_from(["controller.dt", "task.gain", "duration", "name", "bogus.key", "a b"])


def _toml_value(value: Any) -> str:
    """A JSON-like value as TOML (None has no TOML form: a string says so)."""
    if value is None:
        return '"none"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return (
            "{ "
            + ", ".join(f"{sweep.literal(k)} = {_toml_value(v)}" for k, v in value.items())
            + " }"
        )
    return sweep.literal(value)


def _examples(n: int) -> Any:
    """Hypothesis' settings here: ``n`` examples, no deadline (a loaded machine), tmp_path shared."""
    return hypothesis.settings(max_examples=n, deadline=None,
                               suppress_health_check=[hypothesis.HealthCheck.function_scoped_fixture])  # fmt: skip


def _edited(changes: list[tuple[str, Any]], grid: dict[str, Any]) -> dict[str, Any]:
    """TINY's data with ``changes`` (key, value) made, and ``grid`` as its [parameters]."""
    import tomllib

    data = tomllib.loads(TINY)
    for key, value in changes:
        data[key] = value
    if grid:
        data["parameters"] = grid
    return data


def _toml(data: dict[str, Any]) -> str:
    return "".join(f"{sweep.literal(k)} = {_toml_value(v)}\n" for k, v in data.items())


@_examples(150)
@hypothesis.given(changes=st.lists(_changes, max_size=3),
                  grid=st.dictionaries(_grid_keys, _grid_values, max_size=2))  # fmt: skip
def test_any_sweep_data_parses_or_is_refused_in_one_line(
    tmp_path: Path, changes: list[tuple[str, Any]], grid: dict[str, Any]
) -> None:
    try:
        spec = sweep.parse(_edited(changes, grid), tmp_path)
    except ScenarioError as exc:
        hypothesis.event("refused")
        assert "\n" not in str(exc) and len(str(exc)) < 1500
        return
    hypothesis.event("parsed")
    assert 1 <= spec.size <= spec.max_runs and len(spec.runs()) == spec.size


@_examples(40)
@hypothesis.given(changes=st.lists(_changes, max_size=2),
                  grid=st.dictionaries(_grid_keys, _grid_values, max_size=1))  # fmt: skip
def test_any_sweep_file_exits_0_or_2_and_never_a_traceback(
    tmp_path: Path, changes: list[tuple[str, Any]], grid: dict[str, Any]
) -> None:
    """Through the command line, in this process (at most 4 runs, --max-runs; 2 as it is): a file
    TOML can hold, any value at any key."""
    data = _edited([("seeds", 1), *changes], grid)
    folder = tmp_path / f"x{time.monotonic_ns()}"
    folder.mkdir()
    path = folder / "s.toml"
    path.write_text(_toml(data))
    res = _sweep(path, folder / "t.csv", "--max-runs", "4")
    hypothesis.event(f"exit {res.code}")
    assert res.code in (0, 2), res.err
    assert "Traceback" not in res.err
    if res.code == 2:
        assert res.err.count("\n") == 1 and res.err.startswith("qpctrl sweep: ")
    else:
        assert _rows(folder / "t.csv")


_garbage = st.lists(st.one_of(
    st.binary(max_size=40), st.text(max_size=60).map(str.encode),
    st.lists(st.text(max_size=8), max_size=20).map(lambda f: (",".join(f) + "\r\n").encode()),
), max_size=4)  # fmt: skip


@_examples(30)
@hypothesis.given(cut=st.integers(0, 2000), garbage=_garbage)
def test_any_damage_to_a_table_is_reported_and_repaired(
    tiny: tuple[Path, bytes, dict[str, Any]], tmp_path: Path, cut: int, garbage: list[bytes]
) -> None:
    """A whole table cut anywhere after its header and any bytes appended: sweep-report exits 0
    (whole) or 1 (naming the lines that are not), never a traceback; the next sweep leaves it
    whole with every run once, each as the sweep never cut."""
    spec, whole, rows = tiny
    header = len(_lines(whole)[0])
    folder = tmp_path / f"x{time.monotonic_ns()}"
    folder.mkdir()
    table = folder / "t.csv"
    table.write_bytes(whole[: header + cut] + b"".join(garbage))
    res = cli(["sweep-report", str(table), "--spec", str(spec)])
    hypothesis.event(f"sweep-report exit {res.code}")
    assert res.code in (0, 1) and "Traceback" not in res.err, res.err
    assert (res.code == 0) == sweep.read_table(table).whole
    res = _sweep(spec, table)
    assert res.code == 0 and "Traceback" not in res.err, res.err
    assert _rows(table) == rows
