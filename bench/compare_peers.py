"""Every shipped kinematic scenario run by qpctrl's backends and the peers PlaCo, Pink and mink
(``qpctrl compare``'s runs: scenarios.peers, its fair harness), printed as the Markdown table of
docs/comparison.md.

qpctrl runs without its null-space criterion (``controller.null_space = false``: the peers have
none), with the scenario's damping and its task's priority, as the peers do; the peers' outputs
clamped as ours, each given the target of its step's end. Per run: the final task error (m), the largest
closure error at a step's start (m), the steps beyond a position or velocity limit (by more than
1e-9) and the largest excess, the step time's median (µs; the whole control step of each library,
all measured in this one process), and the largest joint difference of the final configuration
from daqp-direct's (rad).

Usage: ``python bench/compare_peers.py [--solvers daqp-direct,proxqp,osqp,placo,pink,mink]``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np

from qpctrl.scenarios import runner, spec
from qpctrl.scenarios.peers import is_peer, run_peer


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solvers", default="daqp-direct,proxqp,osqp,placo,pink,mink")
    args = parser.parse_args(argv)
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    names = [n for n in spec.shipped() if spec.load(n).type == "kinematic"]
    print(
        "| scenario | solver | status | final task error (m) | closure max (m) | violations (max excess) | step median (µs) | Δq final vs daqp-direct (rad) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in names:
        scenario = spec.load(name, ["controller.null_space=false"])
        base = None
        for s in solvers:
            run = run_peer(scenario, s) if is_peer(s) else runner.run(scenario, solver=s, label=s)
            if s == "daqp-direct":
                base = run
            if not run.steps:
                print(f"| {name} | {s} | {run.status} | — | — | — | — | — |")
                continue
            m = run.metrics()
            dq = (f"{float(np.abs(run.q[-1] - base.q[-1]).max()):.1e}"
                  if base is not None and base.steps == run.steps and run is not base else "—")  # fmt: skip
            excess = f"{run.violations} ({run.violation.max():.1e})" if run.violations else "0"
            print(f"| {name} | {s} | {run.status} | {m['final_task_error']:.1e} | "
                  f"{m['max_closure_position_error']:.1e} | {excess} | "
                  f"{m['step_time_us']['median']:.1f} | {dq} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
