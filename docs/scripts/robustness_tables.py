"""The robustness sweep's statistics as docs/comparison.md has them, from its stored table.

Reads docs/data/robustness.csv.gz (``qpctrl sweep scenarios/sweeps/robustness.toml``: the fair
harness, one formulation for every solver) and prints, per scenario × case × solver, over the runs
that ended ok: the median final task error, the median of each run's median step time, the median
tracking RMS and the number of softened steps in all, with the not-reached rate (the runs that did
not end within the tolerance of the target, of those run) and its Wilson interval; then, against
daqp-direct, the paired per-seed differences of the step time (its median, and the Wilcoxon test's
p-value). Every figure is scenarios.stats' (``qpctrl report`` has the same, with intervals and
plots).

Run: .venv/bin/python docs/scripts/robustness_tables.py [TABLE]
"""

from __future__ import annotations

import sys
from pathlib import Path

from qpctrl.scenarios import stats
from qpctrl.scenarios.sweep import read_table

GROUP = ("scenario", "case", "solver")
TABLE = Path(__file__).resolve().parents[1] / "data" / "robustness.csv.gz"


def _g(value: float | None, spec: str = ".2g") -> str:
    return "—" if value is None else format(value, spec)


def main(argv: list[str]) -> int:
    table = read_table(Path(argv[0]) if argv else TABLE, "TABLE")
    rows = table.rows
    ok = [r for r in rows if r["status"] == "ok"]
    solvers = list(dict.fromkeys(r["solver"] for r in rows))
    order = {s: i for i, s in enumerate(solvers)}

    def key(entry: dict[str, object]) -> tuple[object, ...]:
        return (entry["scenario"], entry["case"], order[str(entry["solver"])])

    figures = {
        column: {key(e): e for e in stats.summary(ok, column, by=GROUP, resamples=200)}
        for column in ("final_task_error", "step_us_median", "tracking_rms_m")
    }
    softened: dict[tuple[object, ...], float] = {}
    for r in ok:
        k = (r["scenario"], r["case"], order[r["solver"]])
        softened[k] = softened.get(k, 0.0) + float(r["softened_steps"] or 0)
    reached = {
        key(e): e
        for e in stats.failure_rate(rows, by=GROUP, failed=lambda r: r.get("success") != "1")
    }
    failed = {key(e): e for e in stats.failure_rate(rows, by=GROUP)}
    print(
        f"{len(rows)} rows ({len(ok)} ok); commits: "
        + ", ".join(sorted({r["commit"] for r in rows}))
    )
    print(
        "| scenario | case | solver | not ok | not reached (95 % CI) | final error median (m) | "
        "step median (µs) | tracking RMS median (m) | softened steps |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for k in sorted(reached):
        scenario, case, index = k
        rate = reached[k]
        interval = (
            f"{rate['rate']:.1%} ({rate['ci_low']:.1%}-{rate['ci_high']:.1%})"
            if rate["rate"] is not None
            else "—"
        )
        print(
            f"| {scenario} | {case} | {solvers[int(str(index))]} | {failed[k]['failures']} | "
            f"{interval} | {_g(figures['final_task_error'].get(k, {}).get('median'))} | "
            f"{_g(figures['step_us_median'].get(k, {}).get('median'), '.0f')} | "
            f"{_g(figures['tracking_rms_m'].get(k, {}).get('median'))} | "
            f"{int(softened.get(k, 0))} |"
        )
    if "daqp-direct" in solvers:
        print(
            "\n| scenario | case | solver | pairs | step µs, median difference to daqp-direct | Wilcoxon p |"
        )
        print("|---|---|---|---|---|---|")
        for e in stats.paired(ok, "step_us_median", baseline="daqp-direct",
                              group_by=GROUP[:2], resamples=200):  # fmt: skip
            print(
                f"| {e['scenario']} | {e['case']} | {e['solver']} | {e['n_pairs']} | "
                f"{_g(e['median_difference'], '.0f')} | {_g(e['wilcoxon_p'], '.1e')} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
