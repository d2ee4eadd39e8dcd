"""The benchmark's daqp-direct step of this tree against another checkout's (an older commit), in
one run: each round starts one process per tree, alternating which goes first, and each process
runs the benchmark task (``bench_step.run_qpctrl``, 2500 steps) ``--repeats`` times. Reported per
tree: every round's best median and the best of all rounds, and the difference.

Usage::

    git worktree add ../old <commit>      # the older code, installed in its own virtualenv:
    (cd ../old && python -m venv .venv && .venv/bin/pip install -c constraints.txt -e .)
    python bench/bench_versions.py ../old --python ../old/.venv/bin/python

Both trees must have ``bench/bench_step.py`` with ``run_qpctrl(solver, steps, task, urdf)`` and
``bench/peers.py`` with ``benchmark_task`` and ``export_peer_urdf``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: what each process runs: the task, the URDF, ``repeats`` runs of the solver; prints one JSON line
PROBE = """
import json, sys, tempfile, warnings
sys.path.insert(0, sys.argv[1])
warnings.simplefilter("ignore")
import numpy as np
import bench_step, peers
steps, repeats, solver = int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
task = peers.benchmark_task(steps)
with tempfile.TemporaryDirectory() as folder:
    path = peers.export_peer_urdf(folder)
    runs = [bench_step.run_qpctrl(solver, steps, task, path) for _ in range(repeats)]
medians = [float(np.median(r.step_ns)) / 1e3 for r in runs]
best = runs[int(np.argmin(medians))]
print(json.dumps({"medians": medians, "status": best.status,
                  "closure": float(best.closure_position_error.max()),
                  "object": float(best.object_error.max())}))
"""


def probe(python: str, tree: Path, steps: int, repeats: int, solver: str) -> dict[str, object]:
    """One process of ``python`` on ``tree``'s bench: its medians (µs) and figures."""
    out = subprocess.run(
        [python, "-c", PROBE, str(tree / "bench"), str(steps), str(repeats), solver],
        capture_output=True,
        text=True,
        check=False,
        cwd=tree,
    )
    if out.returncode != 0:
        raise SystemExit(f"{tree}: the probe failed:\n{out.stderr[-2000:]}")
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("other", type=Path, help="the other checkout (its root folder)")
    parser.add_argument("--python", default=None, help="its interpreter (default: its .venv)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3, help="runs per process (best median)")
    parser.add_argument("--steps", type=int, default=2500)
    parser.add_argument("--solver", default="daqp-direct")
    args = parser.parse_args(argv)
    other = args.other.resolve()
    python = args.python or str(other / ".venv" / "bin" / "python")
    trees = {"this": (sys.executable, HERE.parent), "other": (python, other)}
    rounds: dict[str, list[float]] = {"this": [], "other": []}
    figures: dict[str, dict[str, object]] = {}
    for r in range(args.rounds):
        order = ["this", "other"] if r % 2 == 0 else ["other", "this"]
        for side in order:
            exe, tree = trees[side]
            res = probe(exe, tree, args.steps, args.repeats, args.solver)
            medians = [float(m) for m in res["medians"]]  # type: ignore[attr-defined]
            rounds[side].append(min(medians))
            figures[side] = res
            print(f"round {r + 1}/{args.rounds} {side:<5} {min(medians):.2f} µs", file=sys.stderr)
    best = {side: min(values) for side, values in rounds.items()}
    print(f"{args.solver} median step over {args.steps} steps, best of {args.repeats} runs a process, "
          f"{args.rounds} rounds alternating (this tree: {HERE.parent}; other: {other})")  # fmt: skip
    for side in ("this", "other"):
        f = figures[side]
        print(f"  {side:<6} rounds " + " ".join(f"{v:6.2f}" for v in rounds[side])
              + f"   best {best[side]:6.2f} µs   closure max {f['closure']:.2e} m, object error "
              f"max {f['object']:.2e} m, {f['status']}")  # fmt: skip
    diff = best["this"] - best["other"]
    print(f"  this − other: {diff:+.2f} µs (best rounds); median of rounds: "
          f"{sorted(rounds['this'])[len(rounds['this']) // 2] - sorted(rounds['other'])[len(rounds['other']) // 2]:+.2f} µs")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
