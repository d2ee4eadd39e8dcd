"""Throughput of ``qpctrl sweep``: one sweep in this process, on one worker process and on two
(a Dask LocalCluster, as ``qpctrl sweep --workers N`` makes it), in steps per second with each run's
setup included (the scenario, its random target, PlaCo's URDF), and the ratios to the one process.

The sweep: the three scenario families of the robustness sweep × daqp-direct (the compiled step)
and PlaCo × reachable and unreachable targets × ``--seeds`` seeds (8: 96 runs of 150 steps).

Usage: ``python bench/bench_sweep.py [--seeds N] [--workers 0,1,2] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from qpctrl.scenarios.sweep import SweepSpec, sweep


def spec(seeds: int) -> SweepSpec:
    return SweepSpec(
        name="throughput",
        scenarios=("point_to_point", "point_on_plane", "passive_grasp_6dof"),
        solvers=("daqp-direct", "placo"),
        cases=("reachable", "unreachable"),
        seeds=seeds,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8, help="seeds per case (default 8)")
    parser.add_argument("--workers", default="0,1,2",
                        help="worker counts, comma-separated; 0: this process (default 0,1,2)")  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="write the rows to this file")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be ≥ 1, got {args.seeds}")
    try:
        counts = [int(w) for w in args.workers.split(",")]
    except ValueError:
        parser.error(f"--workers: expected integers separated by commas, got {args.workers!r}")
    if any(w < 0 for w in counts):
        parser.error(f"--workers: expected counts ≥ 0, got {args.workers!r}")
    grid = spec(args.seeds)
    rows = []
    with tempfile.TemporaryDirectory(prefix="qpctrl-bench-sweep-") as folder:
        for workers in counts:
            table = Path(folder) / f"sweep_{workers}.csv"
            print(f"{len(grid.runs())} runs, workers={workers} ...", file=sys.stderr, flush=True)
            summary = sweep(grid, table, workers=workers)
            rows.append({"workers": workers, **summary})
    base = next((r["steps_per_second"] for r in rows if r["workers"] == 0), None)
    print(f"\nqpctrl sweep: {len(grid.runs())} runs (3 scenarios × daqp-direct, placo × reachable, "
          f"unreachable × {args.seeds} seeds), setup included")  # fmt: skip
    print(f"{'workers':<28}{'runs':>6}{'not ok':>8}{'steps':>8}{'seconds':>9}{'steps/s':>9}"
          f"{'× 1 process':>13}")  # fmt: skip
    for r in rows:
        label = "this process" if r["workers"] == 0 else f"{r['workers']} worker process(es)"
        ratio = f"{r['steps_per_second'] / base:.2f}" if base else "-"
        print(f"{label:<28}{r['run']:>6}{r['not_ok']:>8}{r['steps']:>8}{r['seconds']:>9.1f}"
              f"{r['steps_per_second']:>9.0f}{ratio:>13}")  # fmt: skip
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
