"""The figures of every run and the statistics of a comparison (issue 33: "Metrics for every run",
"Statistics").

:func:`run_figures` reads one :class:`~qpctrl.scenarios.result.RunResult` (ours or a peer's) and
gives the figures of :data:`RUN_COLUMNS`: tracking, settling, success within a stated tolerance,
softened steps, iterations, smoothness of q̇, closure and step time. A figure that was not measured
(a peer reports no solver iterations, a run of no step has no error, a run with a NaN has no RMS) is
``None``: an empty field in a CSV table, never a NaN.

:func:`summary`, :func:`paired` and :func:`failure_rate` read rows of a table (the sweep table's
rows, scenarios.sweep ``read_table``: every value a string; or dicts of numbers): per group the
median and quantiles with a bootstrap confidence interval of the median, the paired per-seed
differences against a baseline solver with the Wilcoxon signed-rank and sign tests, and the
failure rate with its Wilson interval. scipy does the tests; every result is deterministic (the
bootstrap is seeded).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from qpctrl.checks import shorten

from .spec import ScenarioError

if TYPE_CHECKING:
    from .result import RunResult

#: the figures :func:`run_figures` gives, in this order (a sweep table's columns)
RUN_COLUMNS: tuple[str, ...] = (
    "tracking_rms_m", "tracking_max_m", "time_to_1mm_s", "time_to_tol_s", "tolerance",
    "success", "softened_steps", "iterations_median", "qdot_jerk_rms", "qdot_sign_reversals",
    "closure_position_max_m", "closure_rotation_max_rad", "step_us_median", "step_us_p90",
    "step_us_max",
)  # fmt: skip
MM = 1e-3  #: m: the level of ``time_to_1mm_s``
#: rad/s: a joint speed below this is at rest (no sign of its own for the sign reversals)
REST_SPEED = 1e-9
#: how a bootstrap interval is made (scipy.stats.bootstrap's ``method``)
CI_METHOD = "percentile"
#: the most values one bootstrap batch resamples at once (resamples × group size)
_BATCH_VALUES = 2_000_000


def sample_times(result: RunResult) -> np.ndarray:
    """The time (s) at which each recorded task error was measured: a kinematic run's (ours, a
    peer's, on the MuJoCo plant) row k is the step that ends at t_k and its error is measured at
    the step's start, t_k − dt; a dynamic run's row is the sample at t_k itself."""
    t = np.asarray(result.t, dtype=float)
    return t if result.dynamic else t - result.scenario.controller.dt


def settle_time(error: np.ndarray, times: np.ndarray, level: float) -> float | None:
    """The first sample time from which ``error`` stays ≤ ``level`` to the end of the run (the
    time of the first sample of its last stretch within the level), or None when the last sample
    is above it (or not finite: a NaN is never within)."""
    if not len(error) or not error[-1] <= level:
        return None
    outside = np.flatnonzero(~(error <= level))
    return float(times[outside[-1] + 1 if outside.size else 0])


def _finite_max(values: np.ndarray) -> float | None:
    """The largest value, or None with no value or a value not finite."""
    v = np.asarray(values, dtype=float)
    return float(v.max()) if v.size and np.isfinite(v).all() else None


def _tolerance(value: Any) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ScenarioError(
            f"tolerance: expected a positive finite number (the task error's unit, m for a "
            f"point), got {shorten(value)}"
        )
    return float(value)


def run_figures(result: RunResult, tolerance: float | None = None) -> dict[str, float | int | None]:
    """The figures of one run (ours or a peer's), by :data:`RUN_COLUMNS` name; None: not measured.

    - ``tracking_rms_m``, ``tracking_max_m``: the RMS and the largest of the task error over the
      run (``RunResult.task_error``: at each step's start, against the target of that time); None
      without steps or with an error not finite.
    - ``time_to_1mm_s``, ``time_to_tol_s``: the first sample time (:func:`sample_times`) from
      which the task error stays within 1 mm, resp. within ``tolerance``, to the end
      (:func:`settle_time`); 0 when always within; None when the run ends outside.
    - ``tolerance``: the tolerance of ``time_to_tol_s`` and ``success`` (default the scenario's
      ``checks.target_tolerance``).
    - ``success``: 1 when the run completed (status "ok", every planned step) and its final task
      error is ≤ ``tolerance``, else 0: distinct from the status "ok", which says only that no
      step failed.
    - ``softened_steps``: the steps whose status starts with "softened" (a hard task in conflict,
      solved soft for the step; a peer's steps never are).
    - ``iterations_median``: the median of the solver's iterations per step; None when no step has
      a solve time of its own (a peer's run: PlaCo, Pink report no iterations).
    - ``qdot_jerk_rms``: the RMS over the recorded steps of ‖Δ²q̇ / dt²‖ (the second difference
      of the recorded q̇, joint-space Euclidean norm: rad/s³), which for a kinematic run equals
      the third difference of q / dt³; None with fewer than 3 steps or a q̇ not finite.
    - ``qdot_sign_reversals``: the sign changes of q̇, per joint, summed over the joints; a speed
      below :data:`REST_SPEED` has no sign (+, rest, − is one reversal); None with a q̇ not finite.
    - ``closure_position_max_m``, ``closure_rotation_max_rad``: the largest closure error.
    - ``step_us_median``, ``step_us_p90``, ``step_us_max``: the whole control step's time (µs).
    """
    tol = result.scenario.checks.target_tolerance if tolerance is None else _tolerance(tolerance)
    n = result.steps
    error = np.asarray(result.task_error, dtype=float)
    finite = n > 0 and bool(np.isfinite(error).all())
    times = sample_times(result)
    completed = result.status == "ok" and n == result.scenario.steps
    solve_time = np.asarray(result.solve_time, dtype=float)
    measured = n > 0 and bool(np.isfinite(solve_time).any())
    qd = np.asarray(result.qdot, dtype=float)
    if qd.ndim != 2:  # (a run of no step may hold an empty q̇ of no joints)
        qd = qd.reshape(len(qd), 1)
    qd_finite = bool(np.isfinite(qd).all())
    dt = result.scenario.controller.dt
    jerk = None
    if n >= 3 and qd_finite:
        d2 = np.diff(qd, n=2, axis=0) / (dt * dt)
        jerk = float(math.sqrt(np.einsum("ij,ij->", d2, d2) / len(d2)))
    us = np.asarray(result.step_time, dtype=float) * 1e6
    us = us[np.isfinite(us)]
    return {
        "tracking_rms_m": float(math.sqrt(error @ error / n)) if finite else None,
        "tracking_max_m": float(error.max()) if finite else None,
        "time_to_1mm_s": settle_time(error, times, MM),
        "time_to_tol_s": settle_time(error, times, tol),
        "tolerance": tol,
        "success": int(completed and n > 0 and bool(error[-1] <= tol)),
        "softened_steps": sum(1 for s in result.step_status if s.startswith("softened")),
        "iterations_median": float(np.median(result.iterations)) if measured else None,
        "qdot_jerk_rms": jerk,
        "qdot_sign_reversals": sign_reversals(qd) if qd_finite else None,
        "closure_position_max_m": _finite_max(result.closure_position),
        "closure_rotation_max_rad": _finite_max(result.closure_rotation),
        "step_us_median": float(np.median(us)) if us.size else None,
        "step_us_p90": float(np.percentile(us, 90)) if us.size else None,
        "step_us_max": float(us.max()) if us.size else None,
    }


def csv_fields(figures: Mapping[str, float | int | None]) -> list[str]:
    """The figures of :data:`RUN_COLUMNS`, in that order, as a CSV row's fields: a float at full
    precision (``repr``: it reads back the same), an integer as it is, "" for None (not measured).
    ScenarioError naming the figure for a NaN or an infinity (never written into a table)."""
    out = []
    for name in RUN_COLUMNS:
        if name not in figures:
            raise ScenarioError(
                f"figures: no {shorten(name)} (run_figures gives every RUN_COLUMNS name)"
            )
        value = figures[name]
        if value is None:
            out.append("")
        elif isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            out.append(str(int(value)))
        elif isinstance(value, (float, np.floating)) and math.isfinite(value):
            out.append(repr(float(value)))
        else:
            raise ScenarioError(f"{name}: {shorten(value)} is no finite number to write in a table")
    return out


def sign_reversals(qdot: np.ndarray) -> int:
    """The sign changes of each column of ``qdot`` (steps × joints) from one signed value to the
    next, summed: values below :data:`REST_SPEED` in magnitude are skipped (no sign)."""
    s = np.sign(qdot).T  # joints × steps: a column's run of signs, one row of it
    s[np.abs(qdot).T < REST_SPEED] = 0.0
    joint, _ = np.nonzero(s)  # row-major: each joint's signed values in step order
    signs = s[s != 0.0]
    return int(np.count_nonzero((signs[1:] != signs[:-1]) & (joint[1:] == joint[:-1])))


# -- statistics of a table's rows --------------------------------------------------------------


def _check_confidence(confidence: Any) -> float:
    if (
        isinstance(confidence, bool)
        or not isinstance(confidence, numbers.Real)
        or not 0.0 < float(confidence) < 1.0
    ):
        raise ScenarioError(
            f"confidence: expected a level between 0 and 1 (exclusive), e.g. 0.95, got "
            f"{shorten(confidence)}"
        )
    return float(confidence)


def _check_resamples(resamples: Any) -> int:
    if (
        isinstance(resamples, bool)
        or not isinstance(resamples, numbers.Integral)
        or not 100 <= int(resamples) <= 1_000_000
    ):
        raise ScenarioError(
            f"resamples: expected a whole number of bootstrap resamples from 100 to 1000000, got "
            f"{shorten(resamples)}"
        )
    return int(resamples)


def _column(row: Mapping[str, Any], name: str, index: int) -> Any:
    """A row's value in a column, or a ScenarioError naming the row and the columns it has."""
    try:
        return row[name]
    except KeyError:
        raise ScenarioError(
            f"row {index + 1} has no column {shorten(name)} (its columns: "
            f"{', '.join(map(str, row))})"
        ) from None


def number(value: Any, metric: str, index: int) -> float | None:
    """A table's value as a number: None for an empty one (None, "", blanks: not measured); a
    string as a CSV holds it is parsed. ScenarioError naming the metric, the row and the value as
    typed for anything else (text, a NaN or an infinity: a table leaves "not measured" empty)."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    where = f"{metric} of row {index + 1}"
    if isinstance(value, str):
        try:
            x = float(value.strip())
        except ValueError:
            raise ScenarioError(f"{where}: {shorten(value)} is not a number") from None
    elif isinstance(value, numbers.Real):
        x = float(value)
    else:
        raise ScenarioError(f"{where}: {shorten(value)} is not a number")
    if not math.isfinite(x):
        raise ScenarioError(
            f"{where}: {shorten(value)} is not a finite number (a figure not measured is left empty)"
        )
    return x


def _groups(
    rows: Sequence[Mapping[str, Any]], by: Sequence[str]
) -> dict[tuple[str, ...], list[int]]:
    """The rows' indices by their values (as text) in the columns ``by``, groups sorted."""
    out: dict[tuple[str, ...], list[int]] = {}
    for i, row in enumerate(rows):
        out.setdefault(tuple(str(_column(row, k, i)) for k in by), []).append(i)
    return dict(sorted(out.items()))


def _values(
    rows: Sequence[Mapping[str, Any]], indices: list[int], metric: str
) -> tuple[np.ndarray, int]:
    """The metric's numbers of the rows ``indices``, and how many rows had none."""
    xs = [number(_column(rows[i], metric, i), metric, i) for i in indices]
    values = np.array([x for x in xs if x is not None], dtype=float)
    return values, len(xs) - len(values)


def median_ci(values: np.ndarray, confidence: float = 0.95, resamples: int = 2000,
              seed: int = 0) -> tuple[float | None, float | None]:  # fmt: skip
    """The bootstrap confidence interval of the median (scipy.stats.bootstrap, percentile method,
    ``resamples`` resamples from a generator seeded with ``seed``: the same values give the same
    interval); (None, None) with fewer than 2 values."""
    from scipy import stats as sps

    x = np.asarray(values, dtype=float)
    if x.size < 2:
        return None, None
    if np.all(x == x[0]):  # every resample's median is the value (scipy warns of degenerate data)
        return float(x[0]), float(x[0])
    res = sps.bootstrap(
        (x,),
        lambda s, axis: np.median(s, axis=axis),
        n_resamples=resamples,
        batch=max(1, min(resamples, _BATCH_VALUES // x.size)),
        vectorized=True,
        confidence_level=confidence,
        method=CI_METHOD,
        rng=np.random.default_rng(seed),
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def summary(
    rows: Sequence[Mapping[str, Any]],
    metric: str,
    by: Sequence[str] = ("scenario", "solver"),
    confidence: float = 0.95,
    resamples: int = 2000,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Per group of the rows (by their values in the columns ``by``; groups sorted): ``n`` (the
    rows with a value), ``n_missing`` (the rows with none: empty, not measured), ``median``,
    ``q10``, ``q25``, ``q75``, ``q90`` (numpy's quantiles, linear interpolation), ``mean``, and
    the bootstrap confidence interval of the median ``ci_low``, ``ci_high`` (:func:`median_ci`:
    percentile method, seeded, so deterministic) at ``confidence``. A group with no value has its
    figures None; with one value, its interval None. Values may be strings (a CSV table's)."""
    confidence = _check_confidence(confidence)
    resamples = _check_resamples(resamples)
    out = []
    for key, indices in _groups(rows, by).items():
        values, missing = _values(rows, indices, metric)
        entry: dict[str, Any] = dict(zip(by, key, strict=True))
        entry.update(metric=metric, n=int(values.size), n_missing=missing)
        if values.size:
            q10, q25, median, q75, q90 = np.quantile(values, (0.1, 0.25, 0.5, 0.75, 0.9))
            entry.update(median=float(median), q10=float(q10), q25=float(q25), q75=float(q75),
                         q90=float(q90), mean=float(values.mean()))  # fmt: skip
        else:
            entry.update(dict.fromkeys(("median", "q10", "q25", "q75", "q90", "mean")))
        low, high = median_ci(values, confidence, resamples, seed)
        entry.update(ci_low=low, ci_high=high, confidence=confidence, ci_method=CI_METHOD)
        out.append(entry)
    return out


def paired(
    rows: Sequence[Mapping[str, Any]],
    metric: str,
    baseline: str,
    pair_by: Sequence[str] = ("scenario", "case", "seed", "parameters"),
    group_by: Sequence[str] = ("scenario",),
    confidence: float = 0.95,
    resamples: int = 2000,
    seed: int = 0,
    lower_is_better: bool = True,
) -> list[dict[str, Any]]:
    """Paired per-run differences against ``baseline`` (a solver of the rows): for each group
    (``group_by``) × solver ≠ baseline, the rows of that solver and of the baseline that match on
    ``pair_by`` (the same scenario, case, seed and parameters: the same random target), both with
    a value of ``metric``; d = solver − baseline.

    Per pair of group and solver: ``n_pairs``, ``n_unpaired`` (the solver's rows without a baseline
    row to match, or a value missing on either side), ``median_difference`` with its bootstrap
    interval ``ci_low``, ``ci_high`` (:func:`median_ci`), ``wins``, ``losses``, ``ties`` (d < 0, >
    0, = 0 when ``lower_is_better``, the other way round if not; exact equality), ``wilcoxon_p``
    (scipy.stats.wilcoxon, two-sided, ``zero_method="wilcox"``: the zero differences are dropped,
    as the sign test drops them) and ``sign_p`` (scipy.stats.binomtest of the wins among the wins
    and losses, p = 0.5, two-sided). With every difference zero (or no pair) both p are 1: nothing
    against "no difference". Two rows of one solver that match on ``pair_by`` within a group are
    refused (the pairing would be ambiguous)."""
    from scipy import stats as sps

    confidence = _check_confidence(confidence)
    resamples = _check_resamples(resamples)
    solvers = sorted({str(_column(r, "solver", i)) for i, r in enumerate(rows)})
    if baseline not in solvers:
        raise ScenarioError(
            f"baseline: {shorten(baseline)} is no solver of the rows (their solvers: "
            f"{', '.join(solvers) or 'none'})"
        )
    # (group, solver) → pair key → (row index, value)
    index: dict[tuple[tuple[str, ...], str], dict[tuple[str, ...], tuple[int, float | None]]] = {}
    for i, row in enumerate(rows):
        group = tuple(str(_column(row, k, i)) for k in group_by)
        key = tuple(str(_column(row, k, i)) for k in pair_by)
        cell = index.setdefault((group, str(row["solver"])), {})
        if key in cell:
            where = ", ".join(f"{k} {shorten(v)}" for k, v in zip(pair_by, key, strict=True))
            raise ScenarioError(
                f"pair_by: rows {cell[key][0] + 1} and {i + 1} are both solver "
                f"{shorten(row['solver'])} at {where}: pair_by must single out one run per solver"
            )
        cell[key] = (i, number(_column(row, metric, i), metric, i))
    out = []
    for group, solver in sorted(index):
        if solver == baseline:
            continue
        base = index.get((group, baseline), {})
        d_list = []
        for key, (_, value) in index[(group, solver)].items():
            other = base.get(key)
            if value is not None and other is not None and other[1] is not None:
                d_list.append(value - other[1])
        d = np.array(d_list, dtype=float)
        better, worse = (d < 0, d > 0) if lower_is_better else (d > 0, d < 0)
        wins, losses = int(better.sum()), int(worse.sum())
        if wins + losses:
            wilcoxon_p = float(sps.wilcoxon(d, zero_method="wilcox").pvalue)
            sign_p = float(sps.binomtest(wins, wins + losses, 0.5).pvalue)
        else:
            wilcoxon_p = sign_p = 1.0
        low, high = median_ci(d, confidence, resamples, seed)
        entry: dict[str, Any] = dict(zip(group_by, group, strict=True))
        entry.update(
            solver=solver, baseline=baseline, metric=metric, n_pairs=int(d.size),
            n_unpaired=len(index[(group, solver)]) - int(d.size),
            median_difference=float(np.median(d)) if d.size else None,
            ci_low=low, ci_high=high, confidence=confidence, ci_method=CI_METHOD,
            wins=wins, losses=losses, ties=int(d.size) - wins - losses,
            wilcoxon_p=wilcoxon_p, sign_p=sign_p,
        )  # fmt: skip
        out.append(entry)
    return out


def inexpressible(row: Mapping[str, Any]) -> bool:
    """A row of a task its solver cannot express (a peer's "not expressible: …"): no trial."""
    return str(row.get("status", "")).startswith("not expressible")


def failure_rate(
    rows: Sequence[Mapping[str, Any]],
    by: Sequence[str] = ("scenario", "solver"),
    failed: Callable[[Mapping[str, Any]], bool] | None = None,
    confidence: float = 0.95,
) -> list[dict[str, Any]]:
    """Per group of the rows (``by``; groups sorted): ``n`` (every row), ``n_inexpressible`` (the
    rows whose status starts with "not expressible": counted apart, never failures nor trials),
    ``trials`` (the others), ``failures`` (by default the trials whose status is not "ok";
    ``failed(row)`` decides otherwise, e.g. ``lambda r: r["success"] != "1"``), ``rate`` (failures
    / trials; None without a trial) and its Wilson score interval ``ci_low``, ``ci_high`` at
    ``confidence`` (scipy.stats.binomtest(failures, trials).proportion_ci(method="wilson"))."""
    from scipy import stats as sps

    confidence = _check_confidence(confidence)
    out = []
    for key, indices in _groups(rows, by).items():
        status = [str(_column(rows[i], "status", i)) for i in indices]
        trials = [
            i for i, s in zip(indices, status, strict=True) if not s.startswith("not expressible")
        ]
        if failed is None:
            failures = sum(1 for i in trials if str(rows[i]["status"]) != "ok")
        else:
            failures = sum(1 for i in trials if failed(rows[i]))
        entry: dict[str, Any] = dict(zip(by, key, strict=True))
        entry.update(n=len(indices), n_inexpressible=len(indices) - len(trials),
                     trials=len(trials), failures=failures)  # fmt: skip
        if trials:
            ci = sps.binomtest(failures, len(trials)).proportion_ci(confidence, method="wilson")
            entry.update(rate=failures / len(trials), ci_low=float(ci.low), ci_high=float(ci.high))
        else:
            entry.update(rate=None, ci_low=None, ci_high=None)
        entry.update(confidence=confidence, ci_method="wilson")
        out.append(entry)
    return out
