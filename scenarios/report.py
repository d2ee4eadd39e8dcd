"""``qpctrl report TABLE.csv [--compare DIR ...] [--baseline SOLVER] --out report.html``: one
self-contained HTML page of a sweep table (issue 33, "One report").

The page holds, in this order:

- **provenance**: the table's path, its rows (and any torn or repeated line, not counted), its
  scenarios, solvers and cases, and the columns a sweep records about where each row was made
  (``commit``, ``qpctrl_version``, ``versions``, ``host``, ``load``): each value seen with its
  count, or "not recorded" when the table has no such column; a warning when the rows mix commits
  or qpctrl versions (or some rows record one and others none);
- **statistics** per scenario × case kind × solver (:mod:`qpctrl.scenarios.stats`): medians and quantiles with
  bootstrap confidence intervals of the final task error, the run's median step time and the
  closure maximum, over the runs that ended ``ok``; the failure rate with its binomial interval,
  over the runs the solver could express; the paired per-run differences against the baseline
  (the same scenario, case, seed and parameters: every solver gets the same targets);
- **figures** (PNG, inline as base64): ECDFs of the final task error and of the step time, one
  panel per scenario and case kind, and box plots of both per solver; every solver its own colour and marker,
  the same in every figure (:func:`qpctrl.scenarios.plots.solver_styles` of the page's sorted
  solver names);
- **the failure list**: every row that did not end ``ok`` (those a peer cannot express counted
  apart, by scenario and solver), with its status, HTML-escaped (a table's statuses are text
  from anywhere);
- **comparisons** (``--compare DIR``): each ``qpctrl compare --out DIR`` folder's table (its
  ``metrics.json`` "compare" list).

Nothing on the page is loaded from elsewhere: the CSS is in a ``<style>``, the figures are
``data:`` URLs. Bad input (a table that is missing or no sweep table, a compare folder without a
readable ``metrics.json``, a baseline that is not a solver of the table) raises ScenarioError
naming the option and the value as given.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from qpctrl.checks import shorten, shorten_path

from . import stats
from .plots import solver_styles
from .spec import ScenarioError
from .sweep import INEXPRESSIBLE, PROVENANCE, TableContents, mixed_provenance, read_table

#: the rows are summed up per scenario × case kind × solver (a reachable target's figures and an
#: unreachable one's are different populations), paired per scenario × case kind
GROUP = ("scenario", "case", "solver")
#: the figures summed up per group: (column, what it is, unit)
METRICS = (
    ("final_task_error", "final task error", "m"),
    ("step_us_median", "step time (each run's median)", "µs"),
    ("max_closure_position_m", "closure error (each run's largest)", "m"),
    # the run's figures (scenarios.stats RUN_COLUMNS), in the tables that have them
    ("tracking_rms_m", "tracking error RMS (each run's)", "m"),
    ("tracking_max_m", "tracking error (each run's largest)", "m"),
    ("time_to_1mm_s", "time to within 1 mm of the target, to the end", "s"),
    ("time_to_tol_s", "time to within the tolerance of the target, to the end", "s"),
    ("closure_rotation_max_rad", "closure rotation error (each run's largest)", "rad"),
    ("softened_steps", "softened steps (a hard task the limits forbade: a second QP)", "steps"),
    ("iterations_median", "solver iterations (each run's median)", "iterations"),
    ("qdot_jerk_rms", "joint jerk RMS (each run's: the third difference of q over dt³)", "rad/s³"),
    ("qdot_sign_reversals", "joint velocity sign reversals (each run's)", "reversals"),
    ("step_us_p90", "step time (each run's 90th percentile)", "µs"),
    ("step_us_max", "step time (each run's largest)", "µs"),
)
#: the figures the paired comparison against the baseline is made of
PAIRED = ("final_task_error", "step_us_median", "max_closure_position_m")
#: the figures drawn (ECDF and box plot): (column, axis label)
DRAWN = (
    ("final_task_error", "final task error (m)"),
    ("step_us_median", "step time, each run's median (µs)"),
)
#: a drawn value below this (an exact 0 among them) is drawn at it: the axes are logarithmic
FLOOR = 1e-18
DEFAULT_BASELINE = "daqp-direct"
CONFIDENCE = 0.95
#: per compare folder's row: (column title, metrics.json key, format)
COMPARE_COLUMNS = (
    ("scenario", "scenario", ""),
    ("solver", "solver", ""),
    ("status", "status", ""),
    ("steps", "steps", "d"),
    ("final task error", "final_task_error", ".3g"),
    ("closure m", "max_closure_position_error", ".2e"),
    ("closure rad", "max_closure_rotation_error", ".2e"),
    ("margin rad", "min_joint_limit_margin", ".4f"),
    ("violations", "limit_violations", "d"),
    ("step µs median", "step_time_us.median", ".1f"),
    ("step µs p90", "step_time_us.p90", ".1f"),
    ("solve µs median", "solve_time_us.median", ".1f"),
)
STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 78em; color: #222;
       line-height: 1.4; padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.25em; margin-top: 2em; border-bottom: 1px solid #ccc; }
h3 { font-size: 1.05em; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.86em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: right; vertical-align: top; }
th { background: #f2f2f2; } td.text, th.text { text-align: left; }
td.status { text-align: left; font-family: monospace; white-space: pre-wrap; max-width: 50em;
            overflow-wrap: anywhere; }
.warning { background: #fff3cd; border: 1px solid #e0b000; padding: 0.5em 0.8em; }
.note { color: #555; font-size: 0.9em; }
img { max-width: 100%; height: auto; display: block; margin: 0.5em 0; }
code { font-size: 0.95em; overflow-wrap: anywhere; }
.swatch { font-size: 1.1em; }
"""


@dataclass
class Figure:
    """One figure of the page: its title, the PNG, and what its artists drew per solver (the
    colour and marker of each labelled line, read back from matplotlib before the PNG is made)."""

    title: str
    png: bytes
    styles: dict[str, set[tuple[str, str]]] = field(default_factory=dict)


@dataclass
class Page:
    """The report: its HTML, the figures drawn and the mapping solver → (colour, marker)."""

    html: str
    figures: list[Figure]
    styles: dict[str, tuple[str, str]]
    baseline: str | None


# -- inputs --------------------------------------------------------------------------------------
def read_compare(folder: str | Path, option: str = "--compare") -> dict[str, Any]:
    """A ``qpctrl compare --out DIR`` folder's ``metrics.json``, checked: a JSON object with a
    "compare" list of objects (ScenarioError naming ``option`` and the folder as given)."""
    where = f"{option}: {shorten_path(folder)}"
    path = Path(folder)
    if not path.is_dir():
        what = "is not a folder" if path.exists() else "does not exist"
        raise ScenarioError(f"{where} {what}; expected a folder written by qpctrl compare --out")
    try:
        text = (path / "metrics.json").read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(
            f"{where} has no metrics.json; expected a folder written by qpctrl compare --out"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) else str(exc)
        raise ScenarioError(f"{where}: its metrics.json cannot be read: {reason}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{where}: its metrics.json is not JSON ({exc})") from None
    runs = data.get("compare") if isinstance(data, dict) else None
    if not isinstance(runs, list) or not all(isinstance(r, dict) for r in runs):
        raise ScenarioError(
            f'{where}: its metrics.json has no "compare" list of runs; expected a folder '
            "written by qpctrl compare --out (a qpctrl run folder has no comparison table)"
        )
    return data


def solvers_of(rows: Iterable[Mapping[str, str]]) -> list[str]:
    """The table's solvers, sorted."""
    return sorted({r["solver"] for r in rows})


def check_baseline(baseline: str | None, solvers: Sequence[str], given: bool) -> str | None:
    """The baseline of the paired comparison: ``baseline`` if a solver of the table (else
    ScenarioError naming ``--baseline`` when ``given``; the default absent: None, no comparison)."""
    name = baseline if baseline is not None else DEFAULT_BASELINE
    if name in solvers:
        return name
    if not given:
        return None
    listed = ", ".join(solvers) if solvers else "none: the table has no rows"
    raise ScenarioError(
        f"--baseline: {shorten(name)} is not a solver of the table; expected one of its solvers "
        f"({listed})"
    )


def _ran(row: Mapping[str, str]) -> bool:
    """The row is of a run its solver could express (a peer's "not expressible" is not a run)."""
    return not row["status"].startswith(INEXPRESSIBLE)


def _values(rows: Iterable[Mapping[str, str]], column: str) -> np.ndarray:
    """The column's finite numbers over ``rows`` (blank cells and non-finite ones left out)."""
    out = []
    for r in rows:
        text = r.get(column, "")
        if text:
            x = float(text)
            if math.isfinite(x):
                out.append(x)
    return np.asarray(out, dtype=float)


# -- the page --------------------------------------------------------------------------------------
def build(
    table: str | Path | TableContents,
    compares: Sequence[str | Path] = (),
    baseline: str | None = None,
    resamples: int = 2000,
    seed: int = 0,
) -> Page:
    """The report of a sweep table (module docstring): ``baseline`` the solver the paired
    comparison is against (None: daqp-direct if the table has it, else no comparison; a given one
    absent from the table: ScenarioError naming ``--baseline``), ``compares`` the ``qpctrl compare
    --out`` folders whose tables the page shows, ``resamples`` and ``seed`` the bootstrap's."""
    contents = table if isinstance(table, TableContents) else read_table(table, "TABLE")
    folders = [(str(c), read_compare(c)) for c in compares]  # all inputs checked before any work
    rows = contents.rows
    solvers = solvers_of(rows)
    chosen = check_baseline(baseline, solvers, given=baseline is not None)
    compared = [str(r.get("solver")) for _, data in folders for r in data["compare"]]
    styles = solver_styles([*solvers, *compared])
    figures: list[Figure] = []
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>qpctrl report: {_e(contents.path.name)}</title>",
        f"<style>{STYLE}</style></head><body>",
        f"<h1>qpctrl report: {_e(contents.path.name)}</h1>",
        _provenance(contents),
    ]
    ran = [r for r in rows if _ran(r)]
    ok = [r for r in ran if r["status"] == "ok"]
    parts.append('<h2 id="statistics">Statistics per scenario × case × solver</h2>')
    if not rows:
        parts.append('<p class="note">The table has no rows.</p>')
    else:
        parts.append(
            f'<p class="note">Medians and quantiles over the {len(ok)} runs that ended ok, with '
            f"{CONFIDENCE:.0%} bootstrap confidence intervals ({resamples} resamples, seed "
            f"{seed}); the failure rate over the {len(ran)} runs the solvers could express, with "
            "its binomial interval. Each cell's full-precision value is its data-value.</p>"
        )
        for column, what, unit in METRICS:
            if not any(r.get(column) for r in ok):
                continue
            summary = stats.summary(ok, column, by=GROUP, confidence=CONFIDENCE,
                                    resamples=resamples, seed=seed)  # fmt: skip
            parts.append(f"<h3>{_e(what)} ({_e(unit)})</h3>")
            parts.append(_dict_table(summary, f"summary-{column}", styles, SUMMARY_COLUMNS))
        parts.append("<h3>Failure rate (runs not ok, of those the solver could express)</h3>")
        rates = stats.failure_rate(rows, by=GROUP, confidence=CONFIDENCE)
        parts.append(_dict_table(rates, "failure-rate", styles, FAILURE_COLUMNS))
        # ("ok" is not "reached": a run may complete off its target); a row without the figure
        # (an error's, an inexpressible one's) is judged by its status; a table without the
        # column (written before it) has no such section
        judged = [r for r in rows if r.get("success") in ("0", "1") or r["status"] != "ok"]
        if any(r.get("success") in ("0", "1") for r in rows):
            tolerances = sorted({r["tolerance"] for r in judged if r.get("tolerance")}, key=float)
            parts.append(
                "<h3>Not reached (runs that did not end within the tolerance of the target, of "
                "those the solver could express)</h3>"
                f'<p class="note">A run is reached (its <code>success</code>) when it completed '
                f"and its final task error is within the tolerance (the scenario's "
                f"<code>checks.target_tolerance</code>: {_e(', '.join(tolerances) or '—')}, in "
                "the task error's unit); an unreachable target is not reached by any solver, by "
                "construction.</p>"
            )
            reached = stats.failure_rate(judged, by=GROUP, confidence=CONFIDENCE,
                                         failed=lambda r: r.get("success") != "1")  # fmt: skip
            parts.append(_dict_table(reached, "not-reached-rate", styles, REACHED_COLUMNS))
        parts.append(_paired_section(ok, chosen, styles, resamples, seed))
    parts.append('<h2 id="figures">Figures</h2>')
    if ran:
        parts.append(_legend(styles, solvers))
        for column, label in DRAWN:
            if not any(r.get(column) for r in ran):
                continue
            for figure in (ecdf(ran, column, label, styles), boxes(ran, column, label, styles)):
                figures.append(figure)
                parts.append(f"<h3>{_e(figure.title)}</h3>")
                parts.append(_image(figure))
        parts.append(
            f'<p class="note">Every run the solver could express (failed runs included, with '
            f"their figure at the step they stopped), per scenario and case kind; a value below "
            f"{FLOOR:g} (an exact 0 among them) drawn at {FLOOR:g}; an axis logarithmic where a "
            "panel's values span two decades or more.</p>"
        )
    else:
        parts.append('<p class="note">No run to draw.</p>')
    parts.append(_failures(rows, styles))
    for name, data in folders:
        parts.append(_compare_section(name, data, styles))
    parts.append("</body></html>")
    return Page("\n".join(parts), figures, styles, chosen)


def write(page: Page, path: str | Path) -> None:
    """The page's HTML into ``path`` (UTF-8)."""
    Path(path).write_text(page.html, encoding="utf-8")


def _e(value: object) -> str:
    """``value`` as text, HTML-escaped (quotes too)."""
    return html.escape(str(value), quote=True)


def _provenance(contents: TableContents) -> str:
    """The table's path, rows, names and the provenance columns' values (each with its rows), and
    a warning when its rows were not all run by one code (sweep.mixed_provenance: commits or
    package versions; and qpctrl versions)."""
    rows = contents.rows
    out = ['<h2 id="provenance">Provenance</h2>', '<table data-table="provenance">']

    def line(name: str, value: str) -> None:
        out.append(f'<tr><th class="text">{_e(name)}</th><td class="text">{value}</td></tr>')

    line("table", f"<code>{_e(contents.path.resolve())}</code>")
    line("rows", f"{len(rows)} (whole, each run once)")
    problems = contents.problems()
    if problems:
        line("not counted", _e(problems))
    for column in ("scenario", "solver", "case"):
        counts = Counter(r[column] for r in rows)
        line(column + "s", _e(", ".join(f"{k} ({n})" for k, n in sorted(counts.items())) or "—"))
    warnings = mixed_provenance(contents)
    for column in PROVENANCE:
        if column not in contents.columns:
            line(column, '<span class="note">not recorded (the table has no such column)</span>')
            continue
        counts = Counter(r.get(column, "") for r in rows)
        blank = counts.pop("", 0)
        if column == "load" and counts:
            line(column, _load(rows, blank))
        else:
            seen = "<br>".join(
                f"<code>{_e(v)}</code> ({n} row{'s' if n != 1 else ''})"
                for v, n in counts.most_common()
            )
            none = f"{'<br>' if seen else ''}not recorded ({blank} rows)" if blank else ""
            line(column, seen + none)
        if column == "qpctrl_version" and len(counts) + (1 if blank and counts else 0) > 1:
            warnings.append(f"rows of {len(counts) + (1 if blank else 0)} qpctrl versions")
    out.append("</table>")
    out += [
        f'<p class="warning">The table mixes code versions: {_e(w)}. Its rows were not all run '
        "by the same code: compare them with care.</p>"
        for w in warnings
    ]
    return "\n".join(out)


def _title(column: str) -> str:
    """A figure's name in words, with its unit."""
    for name, what, unit in METRICS:
        if name == column:
            return f"{what} ({unit})"
    return column.replace("_", " ")


def _load(rows: Sequence[Mapping[str, str]], blank: int) -> str:
    """The load column: its range and median over the rows that record a number."""
    values = _values(rows, "load")
    if not len(values):
        return "not a number in any row"
    text = (f"median {np.median(values):.3g}, from {values.min():.3g} to {values.max():.3g} "
            f"({len(values)} rows)")  # fmt: skip
    return _e(text + (f"; not recorded in {blank} rows" if blank else ""))


def _cell(value: Any) -> tuple[str, str]:
    """A statistic as (text, full-precision data-value)."""
    if value is None:
        return "—", ""
    if isinstance(value, bool):
        return str(value), str(value)
    if isinstance(value, (int, np.integer)):
        return str(int(value)), str(int(value))
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return (f"{x:.4g}" if math.isfinite(x) else "—"), repr(x)
    return str(value), str(value)


#: a table's column: its title and the record's key, or (low, high) keys of an interval
Column = tuple[str, "str | tuple[str, str]"]
SUMMARY_COLUMNS: tuple[Column, ...] = (
    ("scenario", "scenario"), ("case", "case"), ("solver", "solver"), ("runs", "n"),
    ("no value", "n_missing"),
    ("median", "median"), (f"median's {CONFIDENCE:.0%} CI", ("ci_low", "ci_high")),
    ("q10", "q10"), ("q25", "q25"), ("q75", "q75"), ("q90", "q90"), ("mean", "mean"),
)  # fmt: skip
FAILURE_COLUMNS: tuple[Column, ...] = (
    ("scenario", "scenario"), ("case", "case"), ("solver", "solver"), ("rows", "n"),
    ("not expressible", "n_inexpressible"), ("runs", "trials"), ("not ok", "failures"),
    ("rate", "rate"), (f"rate's {CONFIDENCE:.0%} CI (Wilson)", ("ci_low", "ci_high")),
)  # fmt: skip
REACHED_COLUMNS: tuple[Column, ...] = (
    *FAILURE_COLUMNS[:6],
    ("not reached", "failures"),
    *FAILURE_COLUMNS[7:],
)
PAIRED_COLUMNS: tuple[Column, ...] = (
    ("scenario", "scenario"), ("case", "case"), ("solver", "solver"), ("pairs", "n_pairs"),
    ("unpaired", "n_unpaired"), ("median difference", "median_difference"),
    (f"its {CONFIDENCE:.0%} CI", ("ci_low", "ci_high")), ("lower", "wins"),
    ("higher", "losses"), ("equal", "ties"), ("Wilcoxon p", "wilcoxon_p"), ("sign test p", "sign_p"),
)  # fmt: skip


def _dict_table(records: Sequence[Mapping[str, Any]], name: str,
                styles: Mapping[str, tuple[str, str]], columns: Sequence[Column]) -> str:  # fmt: skip
    """A list of dicts (the stats module's answers) as a table of ``columns``: each number's
    full precision in its cell's data-value, an interval as [low, high] (data-low, data-high), a
    solver's name with its colour and marker."""
    if not records:
        return '<p class="note">No group to sum up.</p>'
    head = "".join(f'<th class="{"text" if k in GROUP else ""}">{_e(t)}</th>' for t, k in columns)
    body = []
    for rec in records:
        cells = []
        for _, key in columns:
            if isinstance(key, tuple):
                (low, lo), (high, hi) = _cell(rec.get(key[0])), _cell(rec.get(key[1]))
                text = "—" if not lo and not hi else f"[{low}, {high}]"
                cells.append(f'<td data-key="{_e(key[0])}-{_e(key[1])}" data-low="{_e(lo)}" '
                             f'data-high="{_e(hi)}">{_e(text)}</td>')  # fmt: skip
                continue
            value = rec.get(key)
            if key == "solver":
                cells.append(f'<td class="text" data-key="solver">{_swatch(str(value), styles)}'
                             f"{_e(value)}</td>")  # fmt: skip
            elif isinstance(value, str):
                cells.append(f'<td class="text" data-key="{_e(key)}">{_e(value)}</td>')
            else:
                text, data = _cell(value)
                cells.append(f'<td data-key="{_e(key)}" data-value="{_e(data)}">{_e(text)}</td>')
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (f'<table class="stats" data-table="{_e(name)}"><thead><tr>{head}</tr></thead><tbody>'
            + "".join(body) + "</tbody></table>")  # fmt: skip


#: matplotlib's markers drawn as a character beside a solver's name in the tables
_MARKER_TEXT = {"o": "●", "s": "■", "^": "▲", "v": "▼", "D": "◆", "P": "✚", "X": "✖", "*": "★",
                "<": "◀", ">": "▶", "h": "⬢", "p": "⬟", "d": "◆", "8": "⯃", "H": "⬣", "1": "Y"}  # fmt: skip


def _swatch(solver: str, styles: Mapping[str, tuple[str, str]]) -> str:
    if solver not in styles:
        return ""
    color, marker = styles[solver]
    return (f'<span class="swatch" style="color:{_e(color)}" title="marker {_e(marker)}">'
            f"{_MARKER_TEXT.get(marker, '●')}</span> ")  # fmt: skip


def _legend(styles: Mapping[str, tuple[str, str]], solvers: Sequence[str]) -> str:
    items = " &nbsp; ".join(f"{_swatch(s, styles)}{_e(s)}" for s in solvers)
    return f'<p class="legend">Each solver\'s colour and marker, in every figure: {items}</p>'


def _paired_section(ok: Sequence[Mapping[str, str]], baseline: str | None,
                    styles: Mapping[str, tuple[str, str]], resamples: int, seed: int) -> str:  # fmt: skip
    """The paired comparison against ``baseline`` (stats.paired), per figure of :data:`PAIRED`."""
    if baseline is None:
        return (f'<p class="note">No paired comparison: the table has no {DEFAULT_BASELINE} '
                "rows (give --baseline SOLVER).</p>")  # fmt: skip
    out = [f'<h2 id="paired">Paired against {_e(baseline)}</h2>',
           '<p class="note">Per run, the solver\'s figure minus the baseline\'s on the same '
           "scenario, case, seed and parameters (both ended ok), per scenario and case kind: the median "
           f"difference with its {CONFIDENCE:.0%} bootstrap interval, the runs where the solver's "
           "figure is lower, higher and equal, the Wilcoxon signed-rank and sign tests' two-sided "
           "p.</p>"]  # fmt: skip
    if not any(r["solver"] == baseline for r in ok):
        out.append(f'<p class="note">No run of {_e(baseline)} ended ok: nothing to pair.</p>')
        return "\n".join(out)
    for column in PAIRED:
        if not any(r.get(column) for r in ok):
            continue
        out.append(f"<h3>{_e(_title(column))} − {_e(baseline)}'s</h3>")
        pairs = stats.paired(ok, column, baseline, group_by=GROUP[:2], confidence=CONFIDENCE,
                             resamples=resamples, seed=seed)  # fmt: skip
        out.append(_dict_table(pairs, f"paired-{column}", styles, PAIRED_COLUMNS))
    return "\n".join(out)


def _failures(rows: Sequence[Mapping[str, str]], styles: Mapping[str, tuple[str, str]]) -> str:
    failed = [r for r in rows if r["status"] != "ok" and _ran(r)]
    out = [f'<h2 id="failures">Failures: {len(failed)} run{"s" if len(failed) != 1 else ""} '
           "not ok</h2>"]  # fmt: skip
    if failed:
        out.append('<table data-table="failures"><thead><tr><th class="text">scenario</th>'
                   '<th class="text">solver</th><th class="text">case</th><th>seed</th>'
                   '<th class="text">parameters</th><th>steps</th><th class="text">status</th>'
                   "</tr></thead><tbody>")  # fmt: skip
        for r in failed:
            out.append(
                f'<tr><td class="text">{_e(r["scenario"])}</td><td class="text">'
                f'{_swatch(r["solver"], styles)}{_e(r["solver"])}</td><td class="text">'
                f'{_e(r["case"])}</td><td>{_e(r["seed"])}</td><td class="text">'
                f"<code>{_e(r['parameters'])}</code></td><td>{_e(r['steps'])}</td>"
                f'<td class="status">{_e(r["status"])}</td></tr>'
            )
        out.append("</tbody></table>")
    else:
        out.append('<p class="note">Every run the solvers could express ended ok.</p>')
    cannot: Counter[tuple[str, str, str]] = Counter(
        (r["scenario"], r["solver"], r["status"]) for r in rows if not _ran(r)
    )
    if cannot:
        out.append("<h3>Not expressible (not failures: the task is beyond the peer's terms)</h3>")
        out.append('<table data-table="inexpressible"><thead><tr><th class="text">scenario</th>'
                   '<th class="text">solver</th><th>rows</th><th class="text">status</th></tr>'
                   "</thead><tbody>")  # fmt: skip
        for (scenario, solver, status), n in sorted(cannot.items()):
            out.append(f'<tr><td class="text">{_e(scenario)}</td><td class="text">'
                       f"{_swatch(solver, styles)}{_e(solver)}</td><td>{n}</td>"
                       f'<td class="status">{_e(status)}</td></tr>')  # fmt: skip
        out.append("</tbody></table>")
    return "\n".join(out)


def _dig(data: Mapping[str, Any], key: str) -> Any:
    value: Any = data
    for part in key.split("."):
        value = value.get(part) if isinstance(value, Mapping) else None
    return value


def _compare_section(name: str, data: Mapping[str, Any],
                     styles: Mapping[str, tuple[str, str]]) -> str:  # fmt: skip
    runs = data["compare"]
    out = [f"<h2>Comparison: <code>{_e(name)}</code></h2>",
           f'<p class="note">qpctrl compare\'s runs ({len(runs)}; the folder\'s status: '
           f"{_e(data.get('status', 'not recorded'))}).</p>",
           '<table data-table="compare"><thead><tr>'
           + "".join(f'<th class="{"text" if not f else ""}">{_e(t)}</th>'
                     for t, _, f in COMPARE_COLUMNS) + "</tr></thead><tbody>"]  # fmt: skip
    for run in runs:
        cells = []
        for _, key, spec in COMPARE_COLUMNS:
            value = _dig(run, key)
            if not spec:
                badge = _swatch(str(value), styles) if key == "solver" else ""
                cls = "status" if key == "status" else "text"
                cells.append(
                    f'<td class="{cls}">{badge}{_e(value if value is not None else "—")}</td>'
                )
            elif (
                isinstance(value, (int, float))
                and not isinstance(value, bool)
                and math.isfinite(value)
            ):
                text = format(int(value), "d") if spec == "d" else format(float(value), spec)
                cells.append(f'<td data-value="{_e(repr(value))}">{_e(text)}</td>')
            else:
                cells.append("<td>—</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _image(figure: Figure) -> str:
    data = base64.b64encode(figure.png).decode("ascii")
    return f'<img alt="{_e(figure.title)}" src="data:image/png;base64,{data}">'


# -- figures ---------------------------------------------------------------------------------------
def _groups(rows: Sequence[Mapping[str, str]], column: str) -> dict[str, dict[str, np.ndarray]]:
    """Per scenario and case kind ("point_to_point, reachable": in the table's order) per solver
    (sorted) the column's finite values."""
    by: dict[str, dict[str, list[Mapping[str, str]]]] = {}
    for r in rows:
        by.setdefault(f"{r['scenario']}, {r['case']}", {}).setdefault(r["solver"], []).append(r)
    return {
        panel: {s: _values(group[s], column) for s in sorted(group)} for panel, group in by.items()
    }


#: inches: a panel's plot, the title above it, the figure's title, a legend row, the left margin
PANEL_WIDTH, PANEL_HEIGHT, PANEL_TITLE, TITLE, LEGEND_ROW, LEFT = 5.2, 2.8, 0.35, 0.5, 0.25, 0.75
LEGEND_COLUMNS = 6


def _panels(n: int, below: float, entries: int) -> tuple[Any, list[Any]]:
    """``n`` panels, 3 a row, ``below`` inches under each for its axis labels, a legend of
    ``entries`` below them all: laid out here, once (a layout engine would draw every figure
    twice, and drawing is most of the page's time on a large table)."""
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    legend = LEGEND_ROW * math.ceil(entries / LEGEND_COLUMNS) + 0.2
    width = PANEL_WIDTH * cols
    height = rows * (PANEL_HEIGHT + below + PANEL_TITLE) + TITLE + legend
    fig, axes = plt.subplots(rows, cols, figsize=(width, height), squeeze=False)
    fig.subplots_adjust(left=LEFT / width, right=1 - 0.15 / width, top=1 - (TITLE + PANEL_TITLE) / height,
                        bottom=(legend + below) / height, wspace=(LEFT + 0.1) / (PANEL_WIDTH - LEFT),
                        hspace=(below + PANEL_TITLE) / PANEL_HEIGHT)  # fmt: skip
    flat = [ax for row in axes for ax in row]
    for ax in flat[n:]:
        ax.axis("off")
    return fig, flat[:n]


def _scale(ax: Any, which: str, values: Sequence[np.ndarray]) -> None:
    """The panel's value axis (``which``: "x" or "y"): logarithmic when the values span two
    decades or more (:func:`_log_axis`), else linear (a narrow range: a log axis would have no
    decade in it to label)."""
    pooled = np.concatenate([np.asarray(v, dtype=float) for v in values] or [np.empty(0)])
    if pooled.size and pooled.max() >= 100.0 * pooled.min():
        (ax.set_xscale if which == "x" else ax.set_yscale)("log")
        _log_axis(ax.xaxis if which == "x" else ax.yaxis)


def _log_axis(axis: Any) -> None:
    """A logarithmic axis labelled 1e-16, 1e-14 … (plain text: matplotlib's mathtext labels cost
    most of a figure's drawing), its minor ticks unlabelled."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter, NullLocator

    axis.set_major_locator(LogLocator(base=10.0, numticks=8))
    axis.set_major_formatter(
        FuncFormatter(lambda x, _: f"{x:.0e}".replace("e+0", "e").replace("e-0", "e-"))
    )
    axis.set_minor_locator(NullLocator())  # (no minor ticks: cheaper to draw, as readable)
    axis.set_minor_formatter(NullFormatter())


def _finish(fig: Any, title: str, legend: Sequence[tuple[Any, str]]) -> Figure:
    """The figure's legend (below the panels), title and PNG; the styles its artists drew."""
    drawn: dict[str, set[tuple[str, str]]] = {}
    for ax in fig.axes:
        for line in ax.get_lines():
            label = str(line.get_label())
            if not label.startswith("_"):
                drawn.setdefault(label, set()).add(
                    (matplotlib.colors.to_hex(line.get_color()), str(line.get_marker()))
                )
    handles = [h for h, _ in legend]
    if handles:
        fig.legend(handles, [t for _, t in legend], loc="lower center", fontsize=8,
                   ncol=min(len(legend), LEGEND_COLUMNS), frameon=False)  # fmt: skip
    fig.suptitle(title, fontsize=11, y=1 - 0.12 / fig.get_figheight())
    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=90, format="png")
    plt.close(fig)
    return Figure(title, buffer.getvalue(), drawn)


def ecdf(rows: Sequence[Mapping[str, str]], column: str, label: str,
         styles: Mapping[str, tuple[str, str]]) -> Figure:  # fmt: skip
    """The empirical distribution function of ``column`` per solver, one panel per scenario and
    case kind: the
    fraction of a solver's runs at or below each value (a step at each run's value)."""
    groups = _groups(rows, column)
    fig, axes = _panels(len(groups), 0.45, len({s for by in groups.values() for s in by}))
    legend: dict[str, Any] = {}
    for ax, (scenario, by) in zip(axes, groups.items(), strict=True):
        for solver, values in by.items():
            if not len(values):
                continue
            x = np.sort(np.maximum(values, FLOOR))
            y = np.arange(1, len(x) + 1) / len(x)
            color, marker = styles[solver]
            every = max(1, len(x) // 8)
            start = sorted(styles).index(solver) * every // max(len(styles), 1)
            (line,) = ax.step(x, y, where="post", color=color, marker=marker, markersize=4,
                              markevery=(start, every), lw=1.2, label=solver)  # fmt: skip
            legend.setdefault(solver, line)
        _scale(ax, "x", [np.maximum(v, FLOOR) for v in by.values() if len(v)])
        ax.set_ylim(0, 1.02)
        ax.set_title(scenario, fontsize=9)
        ax.set_xlabel(label, fontsize=8)
        ax.set_ylabel("fraction of runs ≤ x", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    title = f"ECDF of the {label}"
    return _finish(fig, title, [(legend[s], s) for s in sorted(legend)])


def boxes(rows: Sequence[Mapping[str, str]], column: str, label: str,
          styles: Mapping[str, tuple[str, str]]) -> Figure:  # fmt: skip
    """Box plots of ``column`` per solver, one panel per scenario and case kind: the box the
    quartiles, the
    whiskers 1.5 interquartile ranges (matplotlib's), the outliers and the median in the solver's
    marker and colour."""
    groups = _groups(rows, column)
    fig, axes = _panels(len(groups), 0.95, len({s for by in groups.values() for s in by}))
    legend: dict[str, Any] = {}
    for ax, (scenario, by) in zip(axes, groups.items(), strict=True):
        names = [s for s, v in by.items() if len(v)]
        data = [np.maximum(by[s], FLOOR) for s in names]
        if not names:
            ax.set_title(f"{scenario}: no value", fontsize=9)
            continue
        parts = ax.boxplot(data, positions=range(len(names)), widths=0.6, patch_artist=True,
                           showfliers=False)  # fmt: skip
        for k, (solver, patch) in enumerate(zip(names, parts["boxes"], strict=True)):
            color, marker = styles[solver]
            patch.set_facecolor(matplotlib.colors.to_rgba(color, 0.35))
            patch.set_edgecolor(color)
            for artist in (
                *parts["whiskers"][2 * k : 2 * k + 2],
                *parts["caps"][2 * k : 2 * k + 2],
            ):
                artist.set_color(color)
                artist.set_label("_")
            parts["medians"][k].set_color(color)
            parts["medians"][k].set_label("_")
            values = data[k]
            q1, q3 = np.quantile(values, (0.25, 0.75))
            span = 1.5 * (q3 - q1)
            out = values[(values < q1 - span) | (values > q3 + span)]
            if len(out):
                ax.plot(np.full(len(out), k), out, linestyle="none", marker=marker, color=color,
                        markersize=3, markerfacecolor="none", alpha=0.6, label="_outliers")  # fmt: skip
            (mark,) = ax.plot([k], [np.median(values)], linestyle="none", marker=marker,
                              color=color, markersize=7, label=solver)  # fmt: skip
            legend.setdefault(solver, mark)
        _scale(ax, "y", data)
        ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=7)
        ax.set_title(scenario, fontsize=9)
        ax.set_ylabel(label, fontsize=8)
        ax.tick_params(axis="y", labelsize=7)
        ax.grid(alpha=0.3, axis="y")
    title = f"Box plots of the {label} (the solver's marker: its median)"
    return _finish(fig, title, [(legend[s], s) for s in sorted(legend)])
