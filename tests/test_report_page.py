"""``qpctrl report`` (scenarios.report): the HTML page of a sweep table, and the solvers' colours
and markers (scenarios.plots.solver_styles, ``plots.errors``).

- the page of a small synthetic table: every median and quantile in its statistics tables is
  numpy's of the table's numbers, the failure rate's interval is Wilson's (computed here from its
  formula), the paired differences are numpy's median of the per-seed differences with their
  wins and losses counted here; the provenance says what the rows record and warns when they mix
  commits; every figure an inline PNG, nothing loaded from elsewhere;
- a hostile status (markup, quotes, an ampersand) is on the page as text, escaped;
- every solver its own colour and marker, the same in every figure: read back from the
  matplotlib artists as they are saved (``Figure.savefig`` wrapped), for the page's figures and
  for ``plots.errors`` (``qpctrl compare --plot``), where 000's labels keep their styles;
- ``qpctrl report docs/data/robustness.csv.gz --out X`` exits 0 with the page; bad input (the
  table missing, unreadable or no sweep table, ``--out`` that cannot be written, a ``--baseline``
  not in the table, a ``--compare`` folder that is none, ``--resamples`` out of range) is one
  line naming the option and the value, exit 2, never a traceback, no page.

The browser's view of the page is tests/test_report_browser.py.
"""

from __future__ import annotations

import csv
import html
import json
import math
import re
from collections.abc import Iterator
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.figure
import numpy as np
import pytest
from matplotlib.colors import to_hex

from qpctrl.scenarios import plots, report, runner, sweep
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.cli import capture

ROOT = Path(__file__).resolve().parents[1]
STORED = ROOT / "docs" / "data" / "robustness.csv.gz"
HOSTILE = 'failed at step 3: <script>alert("x")</script> & <img src=x onerror=alert(1)>'
SOLVERS = ("daqp-direct", "osqp", "placo")
SEEDS = 12
Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


# -- a synthetic table ---------------------------------------------------------------------------
def _row(scenario: str, solver: str, case: str, seed: int, status: str, error: float | None,
         step_us: float | None, commit: str) -> dict[str, str]:  # fmt: skip
    row = dict.fromkeys(sweep.COLUMNS, "")
    row.update(
        id=sweep.row_id(scenario, solver, case, seed, "{}"), scenario=scenario, solver=solver,
        case=case, seed=str(seed), parameters="{}", status=status, steps="150",
        final_task_error="" if error is None else repr(error),
        max_closure_position_m="" if error is None else repr(error / 7.0 + 1e-9),
        max_closure_rotation_rad="0.0", limit_violations="0", max_violation="0.0",
        min_limit_margin_rad="0.1", non_finite="False",
        step_us_median="" if step_us is None else repr(step_us), wall_s="0.5",
    )  # fmt: skip
    provenance = {"commit": commit, "qpctrl_version": "0.1.0",
                  "versions": '{"numpy": "2.3.5"}', "host": "test-host", "load": "0.5"}  # fmt: skip
    row.update({k: v for k, v in provenance.items() if k in row})
    return row


def write_table(path: Path, rows: list[dict[str, str]], columns: tuple[str, ...]) -> Path:
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(columns)
        writer.writerows([[r[c] for c in columns] for r in rows])
    return path


@pytest.fixture(scope="module")
def table_rows() -> list[dict[str, str]]:
    """Two case kinds × three solvers × 12 seeds of point_to_point (each solver's own random
    figures), one osqp run failed with a hostile status, one placo run failed, and a Pink row
    of a task it cannot express; the last rows run by another commit."""
    rng = np.random.default_rng(7)
    rows = []
    for case in ("reachable", "unreachable"):
        for solver in SOLVERS:
            scale = {"daqp-direct": 1e-9, "osqp": 3e-9, "placo": 2e-8}[solver]
            scale *= 1.0 if case == "reachable" else 1e6
            for seed in range(SEEDS):
                status = "ok"
                if (solver, case, seed) == ("osqp", "reachable", 4):
                    status = HOSTILE
                if (solver, case, seed) == ("placo", "unreachable", 9):
                    status = "error: RuntimeError: qp failed"
                commit = "c2c2c2c" if seed >= 10 else "a1a1a1a"
                rows.append(_row("point_to_point", solver, case, seed, status,
                                 float(scale * rng.lognormal()), float(rng.uniform(10, 300)),
                                 commit))  # fmt: skip
    rows.append(_row("point_on_plane", "pink", "reachable", 0,
                     "not expressible: Pink has no plane task", None, None, "a1a1a1a"))  # fmt: skip
    return rows


@pytest.fixture(scope="module")
def table(table_rows: list[dict[str, str]], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_table(tmp_path_factory.mktemp("report") / "t.csv", table_rows, sweep.COLUMNS)


class Drawn:
    """What every figure saved while it was active drew: per figure, per labelled line, its
    (colour, marker, linestyle), read from the artists when ``savefig`` is called."""

    def __init__(self) -> None:
        self.figures: list[dict[str, set[tuple[str, str, str]]]] = []


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch) -> Iterator[Drawn]:
    record = Drawn()
    save = matplotlib.figure.Figure.savefig

    def savefig(fig: matplotlib.figure.Figure, *args: Any, **kwargs: Any) -> Any:
        lines: dict[str, set[tuple[str, str, str]]] = {}
        for ax in fig.axes:
            for line in ax.get_lines():
                label = str(line.get_label())
                if not label.startswith("_"):
                    lines.setdefault(label, set()).add(
                        (
                            to_hex(line.get_color()),
                            str(line.get_marker()),
                            str(line.get_linestyle()),
                        )
                    )
        record.figures.append(lines)
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    yield record


@pytest.fixture(scope="module")
def page(table: Path) -> report.Page:
    return report.build(table, resamples=400)


# -- reading the page ----------------------------------------------------------------------------
class Tables(HTMLParser):
    """The page's tables by their data-table (each row's cells: attributes and text) and its
    images' sources."""

    def __init__(self, text: str) -> None:
        super().__init__(convert_charrefs=True)
        self.tables: dict[str, list[list[dict[str, str]]]] = {}
        self.images: list[str] = []
        self.tags: set[str] = set()
        self._table: str | None = None
        self._cell: dict[str, str] | None = None
        self.feed(text)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        self.tags.add(tag)
        if tag == "table":
            self._table = a.get("data-table", f"table{len(self.tables)}")
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = {**a, "text": ""}
            self.tables[self._table][-1].append(self._cell)
        elif tag == "img":
            self.images.append(a.get("src", ""))

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th"):
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell["text"] += data


def records(parsed: Tables, name: str) -> dict[tuple[str, ...], dict[str, dict[str, str]]]:
    """A statistics table as {(scenario, case, solver): {data-key: cell}}."""
    out = {}
    for row in parsed.tables[name][1:]:
        cells = {c["data-key"]: c for c in row}
        key = tuple(cells[k]["text"].split(" ", 1)[-1] if k == "solver" else cells[k]["text"]
                    for k in ("scenario", "case", "solver"))  # fmt: skip
        out[key] = cells
    return out


def ok_values(rows: list[dict[str, str]], case: str, solver: str, column: str) -> np.ndarray:
    return np.array([float(r[column]) for r in rows if r["case"] == case
                     and r["solver"] == solver and r["status"] == "ok"])  # fmt: skip


# -- the page ------------------------------------------------------------------------------------
def test_the_statistics_on_the_page_are_numpys(
    page: report.Page, table_rows: list[dict[str, str]]
) -> None:
    parsed = Tables(page.html)
    for column in ("final_task_error", "step_us_median"):
        got = records(parsed, f"summary-{column}")
        assert len(got) == 6  # 2 cases × 3 solvers (Pink's row: no run)
        for case in ("reachable", "unreachable"):
            for solver in SOLVERS:
                x = ok_values(table_rows, case, solver, column)
                cells = got[("point_to_point", case, solver)]
                assert int(cells["n"]["data-value"]) == len(x)
                median = float(np.median(x))
                assert float(cells["median"]["data-value"]) == pytest.approx(median, rel=1e-12)
                assert cells["median"]["text"] == f"{median:.4g}"
                for q in (10, 25, 75, 90):
                    assert float(cells[f"q{q}"]["data-value"]) == pytest.approx(
                        float(np.percentile(x, q)), rel=1e-12
                    )
                low = float(cells["ci_low-ci_high"]["data-low"])
                high = float(cells["ci_low-ci_high"]["data-high"])
                assert x.min() <= low <= median <= high <= x.max()


def test_the_failure_rate_and_its_wilson_interval(page: report.Page) -> None:
    got = records(Tables(page.html), "failure-rate")
    for key, failures in ((("point_to_point", "reachable", "osqp"), 1),
                          (("point_to_point", "unreachable", "placo"), 1),
                          (("point_to_point", "reachable", "daqp-direct"), 0)):  # fmt: skip
        cells = got[key]
        n = SEEDS
        assert int(cells["failures"]["data-value"]) == failures
        assert int(cells["trials"]["data-value"]) == n
        p = failures / n
        assert float(cells["rate"]["data-value"]) == pytest.approx(p, rel=1e-12)
        centre = (p + Z95**2 / (2 * n)) / (1 + Z95**2 / n)
        half = Z95 / (1 + Z95**2 / n) * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n))
        assert float(cells["ci_low-ci_high"]["data-low"]) == pytest.approx(
            max(centre - half, 0.0), abs=1e-9
        )
        assert float(cells["ci_low-ci_high"]["data-high"]) == pytest.approx(centre + half, abs=1e-9)
    pink = got[("point_on_plane", "reachable", "pink")]  # a row it cannot express: no trial
    assert int(pink["trials"]["data-value"]) == 0 and pink["rate"]["text"] == "—"


def test_the_run_figures_and_the_not_reached_rate(
    table_rows: list[dict[str, str]], tmp_path: Path
) -> None:
    """A table with the run's figures: each figure's medians are numpy's over the ok runs; the
    not-reached rate counts the runs whose ``success`` is 0 (and a failed run without the figure)
    of those the solver could express, with Wilson's interval; a table without ``success`` has
    no such section."""
    rng = np.random.default_rng(11)
    rows = []
    for r in table_rows:
        r = dict(r)
        if r["status"] == "ok":
            r.update(tolerance="2e-08", success=str(int(float(r["final_task_error"]) <= 2e-8)),
                     time_to_tol_s=repr(float(rng.uniform(0.1, 1.0))),
                     softened_steps=str(int(rng.integers(0, 5))))  # fmt: skip
        rows.append(r)
    path = write_table(tmp_path / "figures.csv", rows, sweep.COLUMNS)
    parsed = Tables(report.build(path, resamples=200).html)
    for column in ("time_to_tol_s", "softened_steps"):
        got = records(parsed, f"summary-{column}")
        for case in ("reachable", "unreachable"):
            for solver in SOLVERS:
                x = ok_values(rows, case, solver, column)
                assert float(got[("point_to_point", case, solver)]["median"]["data-value"]) == (
                    pytest.approx(float(np.median(x)), rel=1e-12))  # fmt: skip
    reached = records(parsed, "not-reached-rate")
    for case in ("reachable", "unreachable"):
        for solver in SOLVERS:
            mine = [r for r in rows if r["case"] == case and r["solver"] == solver]
            failures = sum(r["success"] != "1" for r in mine)
            cells = reached[("point_to_point", case, solver)]
            assert int(cells["failures"]["data-value"]) == failures
            assert int(cells["trials"]["data-value"]) == len(mine) == SEEDS
            n, p = SEEDS, failures / SEEDS
            centre = (p + Z95**2 / (2 * n)) / (1 + Z95**2 / n)
            half = Z95 / (1 + Z95**2 / n) * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n))
            assert float(cells["ci_low-ci_high"]["data-high"]) == pytest.approx(
                min(centre + half, 1.0), abs=1e-9)  # fmt: skip
    assert (
        int(reached[("point_to_point", "unreachable", "osqp")]["failures"]["data-value"]) == SEEDS
    )
    assert (
        0 < int(reached[("point_to_point", "reachable", "placo")]["failures"]["data-value"]) < SEEDS
    )
    plain = Tables(report.build(write_table(tmp_path / "t.csv", table_rows, sweep.COLUMNS),
                                resamples=200).html)  # fmt: skip
    assert "not-reached-rate" not in plain.tables and "summary-time_to_tol_s" not in plain.tables


def test_the_paired_differences_against_the_baseline(
    page: report.Page, table_rows: list[dict[str, str]]
) -> None:
    assert page.baseline == "daqp-direct"
    got = records(Tables(page.html), "paired-final_task_error")
    assert {k[2] for k in got} == {"osqp", "placo"}
    for case in ("reachable", "unreachable"):
        for solver in ("osqp", "placo"):
            by_seed = {
                s: {r["seed"]: float(r["final_task_error"]) for r in table_rows
                    if r["case"] == case and r["solver"] == s and r["status"] == "ok"}
                for s in (solver, "daqp-direct")
            }  # fmt: skip
            seeds = sorted(set(by_seed[solver]) & set(by_seed["daqp-direct"]))
            d = np.array([by_seed[solver][s] - by_seed["daqp-direct"][s] for s in seeds])
            cells = got[("point_to_point", case, solver)]
            assert int(cells["n_pairs"]["data-value"]) == len(d)
            assert float(cells["median_difference"]["data-value"]) == pytest.approx(
                float(np.median(d)), rel=1e-12
            )
            assert int(cells["wins"]["data-value"]) == int((d < 0).sum())
            assert int(cells["losses"]["data-value"]) == int((d > 0).sum())


def test_the_page_is_self_contained_with_its_figures_and_provenance(page: report.Page) -> None:
    parsed = Tables(page.html)
    assert len(parsed.images) == len(page.figures) == 4  # ECDF and box plots of error, step time
    for src in parsed.images:
        assert src.startswith("data:image/png;base64,")
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", page.html)
    assert "script" not in parsed.tags and "link" not in parsed.tags
    provenance = {r[0]["text"]: r[1]["text"] for r in parsed.tables["provenance"]}
    assert provenance["rows"].startswith(f"{6 * SEEDS + 1} ")
    assert "a1a1a1a (61 rows)" in provenance["commit"]
    assert "c2c2c2c (12 rows)" in provenance["commit"]
    assert provenance["host"] == "test-host (73 rows)"
    assert "The table mixes code versions: rows of 2 commits" in html.unescape(page.html)
    failures = parsed.tables["failures"][1:]
    assert sorted((r[1]["text"].split(" ", 1)[-1], r[3]["text"]) for r in failures) == [
        ("osqp", "4"), ("placo", "9")
    ]  # fmt: skip
    (cannot,) = parsed.tables["inexpressible"][1:]
    assert cannot[3]["text"] == "not expressible: Pink has no plane task"


def test_a_table_without_provenance_says_not_recorded(
    table_rows: list[dict[str, str]], tmp_path: Path
) -> None:
    older = write_table(tmp_path / "old.csv", table_rows, sweep.BASE_COLUMNS)
    built = report.build(older, resamples=100)
    provenance = {r[0]["text"]: r[1]["text"] for r in Tables(built.html).tables["provenance"]}
    for column in ("commit", "qpctrl_version", "versions", "host", "load"):
        assert provenance[column].startswith("not recorded"), column
    assert "mixes code versions" not in built.html


def test_a_hostile_status_is_escaped(page: report.Page) -> None:
    assert HOSTILE not in page.html and "<script" not in page.html and "<img src=x" not in page.html
    assert html.escape(HOSTILE, quote=True) in page.html
    parsed = Tables(page.html)
    statuses = [r[6]["text"] for r in parsed.tables["failures"][1:]]
    assert HOSTILE in statuses  # the text as it was, once the page is read


# -- colours and markers -------------------------------------------------------------------------
def test_every_solver_its_own_colour_and_marker() -> None:
    names = [f"solver{k:02d}" for k in range(24)]
    styles = plots.solver_styles(names[::-1])
    assert list(styles) == sorted(names)  # the mapping is of the sorted names, whatever the order
    assert len({c for c, _ in styles.values()}) == 24  # every colour distinct
    assert len({m for _, m in styles.values()}) == len(plots.SOLVER_MARKERS)  # (16, then repeat)
    first = plots.solver_styles(names[:16])
    assert len(set(first.values())) == len({m for _, m in first.values()}) == 16
    assert plots.solver_styles(["b", "a"]) == plots.solver_styles(["a", "b", "a"])


def test_the_page_draws_each_solver_the_same_in_every_figure(table: Path, drawn: Drawn) -> None:
    built = report.build(table, resamples=100)
    assert len(drawn.figures) == len(built.figures) == 4
    solvers = set(SOLVERS)
    colours = {built.styles[s][0] for s in solvers}
    markers = {built.styles[s][1] for s in solvers}
    assert len(colours) == len(markers) == len(solvers)
    for lines in drawn.figures:
        assert set(lines) == solvers  # every solver, in every figure, labelled by its name
        for solver in solvers:
            colour, marker = built.styles[solver]
            assert {(c, m) for c, m, _ in lines[solver]} == {(to_hex(colour), marker)}
    for figure in built.figures:  # what the page records of its figures is what was drawn
        assert figure.styles == {s: {(to_hex(built.styles[s][0]), built.styles[s][1])}
                                 for s in solvers}  # fmt: skip


@pytest.fixture(scope="module")
def short_runs() -> list[runner.RunResult]:
    """point_to_point for 0.3 s: daqp-direct, osqp and the reference (labelled by their solver,
    as qpctrl compare labels its rows) and 000's "pseudo" and "qp"."""
    s = scenario_spec.load("point_to_point", ["duration=0.3"])
    runs = [runner.run(s, solver=name, label=name) for name in ("osqp", "reference", "daqp-direct")]
    runs.append(runner.run(s, solver="reference", label="pseudo", null_space=False))
    runs.append(runner.run(s, label="qp"))
    return runs


def test_the_error_plot_draws_each_solver_its_own_colour_and_marker(
    short_runs: list[runner.RunResult], drawn: Drawn, tmp_path: Path
) -> None:
    plots.errors(short_runs, tmp_path / "errors.png")
    (lines,) = drawn.figures
    styles = plots.solver_styles(["osqp", "reference", "daqp-direct"])
    seen = set()
    for solver, (colour, marker) in styles.items():
        for label in (solver, f"{solver}: position (m)", f"{solver}: rotation (rad)"):
            assert lines[label] == {(to_hex(colour), marker, "-")}, label
        seen.add((colour, marker))
    assert len(seen) == 3 and len({c for c, _ in seen}) == 3
    # 000's labels keep their styles: "pseudo" red dashed, "qp" blue solid, no marker
    assert lines["pseudo"] == {(to_hex("tab:red"), "None", "--")}
    assert lines["qp"] == {(to_hex("tab:blue"), "None", "-")}


# -- the command ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def compare_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("compare") / "cmp"
    res = capture(["compare", "point_to_point", "--solvers", "daqp-direct,placo",
                   "--set", "duration=0.3", "--out", str(out), "--quiet"])  # fmt: skip
    assert res.code == 0, res.err
    return out


def test_report_of_the_stored_table_with_a_compare_folder(
    compare_folder: Path, tmp_path: Path
) -> None:
    out = tmp_path / "report.html"
    res = capture(["report", str(STORED), "--compare", str(compare_folder), "--resamples", "200",
                   "--out", str(out)])  # fmt: skip
    assert res.code == 0, res.err
    assert f"wrote {out} (33000 rows, 4 figures, paired against daqp-direct" in res.out
    parsed = Tables(out.read_text(encoding="utf-8"))
    summary = parsed.tables["summary-final_task_error"]
    assert len(summary) - 1 == 3 * 2 * 11  # scenarios × cases × solvers (the peers' planes too)
    assert len(parsed.images) == 4
    failures = parsed.tables["failures"][1:]
    assert len(failures) == 63  # docs/comparison.md: osqp on 63 unreachable 6-D poses
    reached = records(parsed, "not-reached-rate")  # docs/comparison.md: 18 of ours, 19 a peer's
    for solver, n in (("daqp-direct", 18), ("osqp", 18), ("placo", 19), ("mink", 19)):
        cells = reached[("passive_grasp_6dof", "reachable", solver)]
        assert (
            int(cells["failures"]["data-value"]) == n and int(cells["trials"]["data-value"]) == 500
        )
    compared = parsed.tables["compare"][1:]
    metrics = json.loads((compare_folder / "metrics.json").read_text())["compare"]
    assert [r[1]["text"].split(" ", 1)[-1] for r in compared] == [m["solver"] for m in metrics]
    for row, m in zip(compared, metrics, strict=True):
        assert float(row[4]["data-value"]) == m["final_task_error"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["{missing}"], "qpctrl report: TABLE: no sweep table at "),
        (["{notcsv}"], "is not a sweep table (its first line: "),
        (["{table}", "--out", "{folder}/no/such/report.html"], "--out: "),
        (["{table}", "--out", "{folder}"], "is a folder; expected a file's path"),
        (["{table}", "--baseline", "mink<b>"], "--baseline: 'mink<b>' is not a solver of the "
         "table; expected one of its solvers (daqp-direct, osqp, pink, placo)"),
        (["{table}", "--compare", "{folder}/none"], "--compare: "),
        (["{table}", "--compare", "{folder}"], "has no metrics.json"),
        (["{table}", "--compare", "{badjson}"], "its metrics.json is not JSON"),
        (["{table}", "--compare", "{runfolder}"], 'has no "compare" list of runs'),
        (["{table}", "--resamples", "5"], "--resamples: expected a whole number of bootstrap "
         "resamples from 100 to 1000000, got 5"),
    ],
)  # fmt: skip
def test_bad_input_is_one_line_naming_the_option(
    args: list[str], message: str, table: Path, tmp_path: Path
) -> None:
    (tmp_path / "not.csv").write_text("solver,status\nx,ok\n")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metrics.json").write_text("{not json")
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps({"status": "ok", "steps": 3}))
    names = {"missing": tmp_path / "none.csv", "notcsv": tmp_path / "not.csv", "table": table,
             "folder": tmp_path, "badjson": bad, "runfolder": run}  # fmt: skip
    argv = ["report", *(a.format(**names) for a in args)]
    out = tmp_path / "page.html"
    if "--out" not in argv:
        argv += ["--out", str(out)]
    res = capture(argv)
    assert res.code == 2, (res.out, res.err)
    assert message in res.err and "Traceback" not in res.err
    assert len(res.err.strip().splitlines()) == 1
    assert not out.exists() and res.out == ""
