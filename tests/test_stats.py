"""The figures of every run and the statistics of a comparison (scenarios/stats.py), each against an
independent computation:

- ``run_figures`` on synthetic runs with a known task-error curve (an exponential decay: the
  settling times in closed form, the RMS as a geometric series), a known q̇ (sines: the sign
  changes counted from their zeros; a cubic q: its jerk 6a), the success and its tolerance, a
  peer's run (no iterations of its own), a dynamic run's sample times;
- on real runs: point_to_point reaches its target (success 1, settled within the trajectory), its
  jerk equals the third difference of q / dt³, metrics.json carries the figures; a PlaCo run;
- ``summary``'s quantiles against the order statistics, its bootstrap interval against the
  asymptotic standard error of a normal sample's median, deterministic; a CSV table's strings;
- ``paired`` against scipy's Wilcoxon and binomial tests called on the differences by hand, a real
  shift found and no shift not; ``failure_rate``'s interval against Wilson's formula;
- bad input: a clear message naming the field and the value.
"""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Any

import numpy as np
import pytest
from scipy import stats as sps

from qpctrl.scenarios import peers, runner, spec, stats
from qpctrl.scenarios.result import RunResult
from qpctrl.scenarios.spec import Scenario, ScenarioError


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return spec.load("point_to_point")  # 400 steps of 10 ms, target_tolerance 1e-4


def synthetic(
    scenario: Scenario,
    error: np.ndarray,
    qdot: np.ndarray | None = None,
    **fields: Any,
) -> RunResult:
    """A run of the error curve ``error`` (one value per step) and q̇ ``qdot`` (steps × joints)."""
    n = len(error)
    dt = scenario.controller.dt
    qd = np.zeros((n, 2)) if qdot is None else qdot
    q = np.cumsum(qd, axis=0) * dt
    args: dict[str, Any] = dict(
        scenario=scenario, solver="daqp-direct", label="qp", joint_names=["a", "b"][: qd.shape[1]],
        lower=-np.ones(qd.shape[1]), upper=np.ones(qd.shape[1]), t=(np.arange(n) + 1) * dt,
        q=q, qdot=qd, task_error=np.asarray(error, dtype=float),
        closure_position=np.linspace(0.0, 2e-7, n), closure_rotation=np.linspace(0.0, 3e-6, n),
        solve_time=np.full(n, 5e-6), iterations=np.arange(n) % 4, violation=np.zeros(n),
        limit_margin=np.ones(n), step_status=["solved"] * n, step_time=(np.arange(n) + 1) * 1e-6,
        q0=np.zeros(qd.shape[1]),
    )  # fmt: skip
    args.update(fields)
    return RunResult(**args)


E0, TAU = 0.05, 0.3  # m, s: e(t) = E0 exp(−t / τ)


def decay(scenario: Scenario) -> np.ndarray:
    """The decay sampled at each step's start, t = k dt."""
    return E0 * np.exp(-np.arange(scenario.steps) * scenario.controller.dt / TAU)


def test_decay_figures_in_closed_form(scenario: Scenario) -> None:
    dt, n = scenario.controller.dt, scenario.steps
    f = stats.run_figures(synthetic(scenario, decay(scenario)))
    assert list(f) == list(stats.RUN_COLUMNS)
    # e(t) = level at t* = τ ln(E0 / level): the first sample at or after it
    for key, level in (("time_to_1mm_s", 1e-3), ("time_to_tol_s", 1e-4)):
        crossing = TAU * math.log(E0 / level)
        assert f[key] == pytest.approx(dt * math.ceil(crossing / dt), abs=1e-12)
    assert f["time_to_1mm_s"] == pytest.approx(1.18)  # τ ln 50 = 1.1736 s
    r2 = math.exp(-2 * dt / TAU)  # Σ E0² r^2k over the n samples, a geometric series
    assert f["tracking_rms_m"] == pytest.approx(E0 * math.sqrt((1 - r2**n) / (1 - r2) / n), 1e-12)
    assert f["tracking_max_m"] == E0
    assert f["tolerance"] == 1e-4 and f["success"] == 1  # final 0.05 e^(−3.99/0.3) = 8e-8
    assert f["softened_steps"] == 0 and f["iterations_median"] == 1.5  # 0,1,2,3 repeated
    assert f["closure_position_max_m"] == pytest.approx(2e-7)
    assert f["closure_rotation_max_rad"] == pytest.approx(3e-6)
    us = np.arange(n) + 1.0  # 1 … 400 µs
    assert f["step_us_median"] == pytest.approx(200.5)
    assert f["step_us_p90"] == pytest.approx(us[359] + 0.1 * (us[360] - us[359]))  # (n−1)·0.9
    assert f["step_us_max"] == pytest.approx(400.0)
    json.dumps(f, allow_nan=False)
    fields = stats.csv_fields(f)  # a table's row: read back the same
    assert [stats.number(v, k, 0) for k, v in zip(stats.RUN_COLUMNS, fields, strict=True)] == list(
        f.values()
    )
    with pytest.raises(
        ScenarioError, match=r"^tracking_rms_m: nan is no finite number to write in a table$"
    ):
        stats.csv_fields({**f, "tracking_rms_m": math.nan})
    with pytest.raises(ScenarioError, match=r"^figures: no 'step_us_max'"):
        stats.csv_fields({k: v for k, v in f.items() if k != "step_us_max"})


def test_settling_success_and_tolerance(scenario: Scenario) -> None:
    dt = scenario.controller.dt
    error = decay(scenario)
    error[300] = 2e-3  # out again at the start of step 300: settled from step 301's start on
    f = stats.run_figures(synthetic(scenario, error))
    assert f["time_to_1mm_s"] == pytest.approx(301 * dt) and f["time_to_tol_s"] == pytest.approx(
        3.01
    )
    assert (
        stats.run_figures(synthetic(scenario, np.full(scenario.steps, 5e-5)))["time_to_tol_s"]
        == 0.0
    )
    # a final error above a tighter tolerance: not reached, never settled within it
    tight = stats.run_figures(synthetic(scenario, decay(scenario)), tolerance=1e-9)
    assert tight["tolerance"] == 1e-9 and tight["success"] == 0 and tight["time_to_tol_s"] is None
    assert tight["time_to_1mm_s"] == pytest.approx(1.18)
    # "ok" is not "reached", and a reached target is not a success of a run cut short
    far = stats.run_figures(synthetic(scenario, np.full(scenario.steps, 0.01)))
    assert far["success"] == 0 and far["time_to_1mm_s"] is None
    short = synthetic(scenario, decay(scenario)[:300], status="failed at step 300: SolverError: x")
    assert stats.run_figures(short)["success"] == 0
    steps = ["solved"] * scenario.steps
    steps[10:13] = ["softened: object_point", "softened: object_point (max iterations)", "solved"]
    assert (
        stats.run_figures(synthetic(scenario, decay(scenario), step_status=steps))["softened_steps"]
        == 2
    )
    for bad in (0.0, -1e-4, math.nan, math.inf, "1e-4", True):
        with pytest.raises(
            ScenarioError, match=r"^tolerance: expected a positive finite number.*got"
        ):
            stats.run_figures(synthetic(scenario, decay(scenario)), tolerance=bad)  # type: ignore[arg-type]


def test_not_measured_is_none_never_nan(scenario: Scenario) -> None:
    empty = stats.run_figures(synthetic(scenario, np.zeros(0), status="not expressible: no plane"))
    assert (
        empty["success"] == 0 and empty["softened_steps"] == 0 and empty["qdot_sign_reversals"] == 0
    )
    assert all(empty[k] is None for k in stats.RUN_COLUMNS if k not in ("success", "softened_steps", "qdot_sign_reversals", "tolerance"))  # fmt: skip
    error = decay(scenario)
    error[5] = math.nan
    qd = np.zeros((scenario.steps, 2))
    qd[7, 1] = math.nan
    nan = stats.run_figures(
        synthetic(scenario, error, qd, step_time=np.full(scenario.steps, math.nan))
    )
    assert nan["tracking_rms_m"] is None and nan["tracking_max_m"] is None
    assert nan["qdot_jerk_rms"] is None and nan["qdot_sign_reversals"] is None
    assert nan["step_us_median"] is None and nan["time_to_1mm_s"] == pytest.approx(1.18)
    json.dumps(nan, allow_nan=False)
    # a peer's run: no solve time of its own (NaN), no iterations
    peer = synthetic(
        scenario, decay(scenario), solver="placo", solve_time=np.full(scenario.steps, math.nan)
    )
    assert stats.run_figures(peer)["iterations_median"] is None


def test_sign_reversals_of_sines_counted_from_their_zeros(scenario: Scenario) -> None:
    n, dt = scenario.steps, scenario.controller.dt
    t = (np.arange(n) + 1) * dt
    omega, phase = np.array([2.7, 11.3, 0.9]), np.array([0.1, 1.3, -0.4])
    qd = 0.5 * np.sin(omega * t[:, None] + phase)
    # sin(ωt + φ) changes sign at each multiple of π that ωt + φ passes between t_1 and t_n
    zeros = np.floor((omega * t[-1] + phase) / np.pi) - np.floor((omega * t[0] + phase) / np.pi)
    assert zeros.sum() > 10
    at_rest = 1e-12 * (-1.0) ** np.arange(n)  # noise below REST_SPEED: no sign, no reversal
    qd = np.column_stack((qd, at_rest))
    f = stats.run_figures(synthetic(scenario, decay(scenario), qd))
    assert f["qdot_sign_reversals"] == int(zeros.sum())
    assert stats.sign_reversals(np.array([[1.0], [0.0], [-1.0], [0.0], [1e-12], [-2.0]])) == 1


def test_jerk_of_a_cubic(scenario: Scenario) -> None:
    n, dt = scenario.steps, scenario.controller.dt
    t = (np.arange(n) + 1) * dt
    a, b, c = np.array([0.4, -1.1]), np.array([0.3, 0.2]), np.array([-0.1, 0.05])
    qd = 3 * a * t[:, None] ** 2 + 2 * b * t[:, None] + c  # q = a t³ + b t² + c t: q⃛ = 6a
    f = stats.run_figures(synthetic(scenario, decay(scenario), qd))
    assert f["qdot_jerk_rms"] == pytest.approx(6 * np.linalg.norm(a), rel=1e-6)
    assert (
        stats.run_figures(synthetic(scenario, decay(scenario)[:2], qd[:2]))["qdot_jerk_rms"] is None
    )


def test_dynamic_runs_sample_at_t(scenario: Scenario) -> None:
    run = synthetic(scenario, decay(scenario), torque_names=["a", "b"])
    assert np.array_equal(stats.sample_times(run), run.t)
    assert stats.run_figures(run)["time_to_1mm_s"] == pytest.approx(1.19)  # one dt later


def test_point_to_point_run(scenario: Scenario) -> None:
    result = runner.run(scenario)
    assert result.status == "ok"
    f = stats.run_figures(result)
    wp = scenario.task.waypoints[-1]
    assert f["success"] == 1 and f["tolerance"] == scenario.checks.target_tolerance
    assert f["time_to_tol_s"] is not None and 0.0 <= f["time_to_tol_s"] <= wp.duration + wp.hold
    assert f["tracking_max_m"] == pytest.approx(float(result.task_error.max()))
    assert f["softened_steps"] == 0 and f["iterations_median"] is not None
    # the jerk, a second way: the third difference of the configurations the run went through
    dt = scenario.controller.dt
    qs = np.vstack((result.q0, result.q))
    jerk = np.diff(qs, n=3, axis=0) / dt**3
    assert f["qdot_jerk_rms"] == pytest.approx(
        math.sqrt(np.mean(np.sum(jerk**2, axis=1))), rel=1e-6
    )
    metrics = result.metrics()
    assert metrics["figures"] == f
    json.dumps(metrics["figures"], allow_nan=False)


def test_a_peer_run(scenario: Scenario) -> None:
    result = peers.run_peer(scenario, "placo")
    assert result.status == "ok", result.status
    f = stats.run_figures(result)
    assert f["iterations_median"] is None and f["softened_steps"] == 0
    assert f["success"] == 1 and f["step_us_median"] is not None
    assert f["closure_position_max_m"] == pytest.approx(float(result.closure_position.max()))


# -- statistics ---------------------------------------------------------------------------------


def rows_of(values: dict[str, np.ndarray], scenario: str = "s") -> list[dict[str, Any]]:
    """One row per solver and seed (a sweep table's columns)."""
    return [
        {"scenario": scenario, "solver": solver, "case": "reachable", "seed": seed,
         "parameters": "", "status": "ok", "final_task_error": float(v)}
        for solver, vs in values.items() for seed, v in enumerate(vs)
    ]  # fmt: skip


def test_summary_quantiles_are_the_order_statistics() -> None:
    x = np.random.default_rng(3).lognormal(size=101)
    y = np.random.default_rng(4).normal(size=11)
    rows = rows_of({"b": x, "a": y})
    rows.append({**rows[0], "final_task_error": ""})  # not measured: counted apart
    out = stats.summary(rows, "final_task_error")
    assert [(e["scenario"], e["solver"]) for e in out] == [("s", "a"), ("s", "b")]
    b = out[1]
    s = np.sort(x)  # 101 values: the p quantile is the order statistic 100 p exactly
    assert (b["n"], b["n_missing"]) == (101, 1)
    assert [b["q10"], b["q25"], b["median"], b["q75"], b["q90"]] == [
        s[10],
        s[25],
        s[50],
        s[75],
        s[90],
    ]
    assert b["mean"] == pytest.approx(math.fsum(x) / 101)
    assert b["ci_low"] <= b["median"] <= b["ci_high"] and b["ci_method"] == "percentile"
    assert out[0]["n"] == 11 and out[0]["median"] == np.sort(y)[5]


def test_bootstrap_interval_of_a_normal_median() -> None:
    n = 2000
    x = np.random.default_rng(7).normal(2.0, 0.5, n)  # the true median 2.0
    (e,) = stats.summary(rows_of({"a": x}), "final_task_error", confidence=0.95)
    assert e["ci_low"] < e["median"] < e["ci_high"] and e["ci_high"] - e["ci_low"] < 0.1
    assert stats.summary(rows_of({"a": x}), "final_task_error") == [e]  # seeded: the same
    other = stats.summary(rows_of({"a": x}), "final_task_error", seed=1)[0]
    assert other["ci_low"] != e["ci_low"] and other["median"] == e["median"]
    narrow = stats.summary(rows_of({"a": x}), "final_task_error", confidence=0.5)[0]
    assert e["ci_low"] < narrow["ci_low"] < narrow["ci_high"] < e["ci_high"]
    one = stats.summary(rows_of({"a": x[:1]}), "final_task_error")[0]
    assert one["median"] == x[0] and one["ci_low"] is None and one["ci_high"] is None


def test_bootstrap_interval_covers_the_true_median() -> None:
    """Of 60 normal samples of 201 (σ = 0.5), the 95 % interval holds the true median about 57
    times (binomial: 57 ± 1.7; 52 is 3 standard deviations below), and its mean width is about
    2 × 1.96 of the median's asymptotic standard error σ √(π / 2n) (one width's spread: 17 %)."""
    rng = np.random.default_rng(0)
    covered, widths = 0, []
    for k in range(60):
        low, high = stats.median_ci(rng.normal(2.0, 0.5, 201), 0.95, seed=k)
        assert low is not None and high is not None
        covered += low < 2.0 < high
        widths.append(high - low)
    assert covered >= 52
    assert np.mean(widths) == pytest.approx(2 * 1.96 * 0.5 * math.sqrt(math.pi / 402), rel=0.12)


def test_strings_from_a_csv_table() -> None:
    x = np.random.default_rng(5).exponential(size=40)
    rows = rows_of({"a": x, "b": 2 * x})
    rows[3]["final_task_error"] = None
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows({k: ("" if v is None else repr(v) if isinstance(v, float) else v) for k, v in r.items()} for r in rows)  # fmt: skip
    parsed = list(csv.DictReader(io.StringIO(buffer.getvalue())))
    assert isinstance(parsed[0]["final_task_error"], str)
    from_csv = stats.summary(parsed, "final_task_error")
    assert from_csv == stats.summary(rows, "final_task_error")
    assert from_csv[0]["n_missing"] == 1
    assert stats.paired(parsed, "final_task_error", "a") == stats.paired(
        rows, "final_task_error", "a"
    )
    assert stats.failure_rate(parsed) == stats.failure_rate(rows)


def test_bad_values_are_named() -> None:
    rows = rows_of({"a": np.ones(3)})
    for bad, why in (("abc", "is not a number"), ("nan", "is not a finite number"),
                     (math.inf, "is not a finite number"), ([1.0], "is not a number")):  # fmt: skip
        rows[1]["final_task_error"] = bad
        with pytest.raises(ScenarioError, match=rf"^final_task_error of row 2: .* {why}"):
            stats.summary(rows, "final_task_error")
    with pytest.raises(
        ScenarioError, match=r"^row 1 has no column 'wall_s' \(its columns: scenario, solver"
    ):
        stats.summary(rows, "wall_s")
    for kwargs, field in (({"confidence": 1.0}, "confidence"), ({"resamples": 10}, "resamples"),
                          ({"confidence": "0.95"}, "confidence")):  # fmt: skip
        with pytest.raises(ScenarioError, match=rf"^{field}: expected .*, got"):
            stats.summary(rows_of({"a": np.ones(3)}), "final_task_error", **kwargs)


def test_paired_differences_against_scipy() -> None:
    rng = np.random.default_rng(11)
    n = 60
    base = rng.lognormal(-8, 1, n)
    shifted = base + 0.5e-3 + rng.normal(0, 1e-3, n)  # a real shift
    same = base + rng.normal(0, 1e-3, n)  # none
    same[:6] = base[:6]  # ties: zero differences
    rows = rows_of({"daqp-direct": base, "slow": shifted, "same": same})
    rows += rows_of({"daqp-direct": base[:5], "slow": shifted[:5]}, scenario="t")
    rows.append({**rows_of({"slow": np.ones(1)})[0], "seed": 999})  # no baseline row to pair with
    order = np.random.default_rng(0).permutation(len(rows))  # pairs found by key, not by order
    out = stats.paired([rows[i] for i in order], "final_task_error", "daqp-direct")
    assert [(e["scenario"], e["solver"]) for e in out] == [
        ("s", "same"),
        ("s", "slow"),
        ("t", "slow"),
    ]
    same_e, slow_e, t_e = out
    for entry, values in ((slow_e, shifted), (same_e, same)):
        d = values - base
        assert entry["n_pairs"] == n and entry["median_difference"] == np.median(d)
        assert entry["wilcoxon_p"] == sps.wilcoxon(d[d != 0]).pvalue
        wins, losses = int(np.sum(d < 0)), int(np.sum(d > 0))
        assert (entry["wins"], entry["losses"], entry["ties"]) == (wins, losses, n - wins - losses)
        assert entry["sign_p"] == sps.binomtest(wins, wins + losses).pvalue
        assert entry["ci_low"] <= entry["median_difference"] <= entry["ci_high"]
    assert slow_e["n_unpaired"] == 1 and same_e["ties"] == 6
    assert slow_e["wilcoxon_p"] < 0.01 and slow_e["sign_p"] < 0.01 and slow_e["losses"] > 40
    assert same_e["wilcoxon_p"] > 0.05 and same_e["sign_p"] > 0.05
    assert t_e["n_pairs"] == 5 and t_e["baseline"] == "daqp-direct"
    higher = stats.paired(rows, "final_task_error", "daqp-direct", lower_is_better=False)
    assert higher[1]["wins"] == slow_e["losses"] and higher[1]["sign_p"] == slow_e["sign_p"]
    tied = stats.paired(rows_of({"a": base, "b": base}), "final_task_error", "a")[0]
    assert tied["ties"] == n and tied["wilcoxon_p"] == 1.0 and tied["sign_p"] == 1.0
    with pytest.raises(
        ScenarioError,
        match=r"^baseline: 'osqp' is no solver of the rows \(their solvers: daqp-direct, same, slow\)",
    ):
        stats.paired(rows, "final_task_error", "osqp")
    with pytest.raises(
        ScenarioError,
        match=r"^pair_by: rows \d+ and \d+ are both solver 'daqp-direct' at scenario 's', case 'reachable': pair_by must single out one run per solver$",
    ):
        stats.paired(rows, "final_task_error", "daqp-direct", pair_by=("scenario", "case"))


def wilson(k: int, n: int, confidence: float) -> tuple[float, float]:
    """Wilson's score interval, by its formula."""
    z = sps.norm.ppf(0.5 + confidence / 2)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


def test_failure_rate_and_its_wilson_interval() -> None:
    rows = rows_of({"osqp": np.zeros(100), "pink": np.zeros(10), "placo": np.zeros(4)})
    for r in rows[:7]:
        r["status"] = "failed at step 12: SolverError: osqp: maximum iterations reached"
    for r in rows[100:110]:
        r["status"] = "not expressible: Pink has no plane task"
    out = {e["solver"]: e for e in stats.failure_rate(rows, confidence=0.9)}
    osqp = out["osqp"]
    assert (osqp["n"], osqp["trials"], osqp["failures"], osqp["n_inexpressible"]) == (
        100,
        100,
        7,
        0,
    )
    assert osqp["rate"] == 0.07
    assert (osqp["ci_low"], osqp["ci_high"]) == pytest.approx(wilson(7, 100, 0.9), rel=1e-9)
    pink = out["pink"]
    assert (pink["n_inexpressible"], pink["trials"], pink["rate"], pink["ci_low"]) == (
        10,
        0,
        None,
        None,
    )
    placo = out["placo"]
    assert placo["rate"] == 0.0 and placo["ci_low"] == 0.0
    assert placo["ci_high"] == pytest.approx(wilson(0, 4, 0.9)[1], rel=1e-9)
    # another definition of a failure: not reached within its tolerance
    rows[108]["final_task_error"] = 1.0
    far = stats.failure_rate(
        rows, by=("scenario",), failed=lambda r: float(r["final_task_error"]) > 1e-4
    )
    assert far[0]["failures"] == 0 and far[0]["n_inexpressible"] == 10 and far[0]["trials"] == 104
    rows[110]["final_task_error"] = 1.0
    far = stats.failure_rate(
        rows, by=("scenario",), failed=lambda r: float(r["final_task_error"]) > 1e-4
    )
    assert far[0]["failures"] == 1
