"""Per-step time of the benchmark task: qpctrl (every backend and the reference law) against Pink
(every backend, hard closure through ``solve_ik(..., constraints=...)``) and PlaCo (hard relative
frame task, joint and velocity limits), all on our ``nao_t14`` exported to URDF, in one process.

A step is what each library does per control period: the kinematics, building and solving the QP, and
the integration (the target update happens outside the timed region, for every library). The metrics (object error, closure errors, limit excesses,
settle steps) are computed afterwards from the configurations, with pinocchio on our model
(``bench/peers.py``), identically for every library.

Usage: ``python bench/bench_step.py [STEPS] [--only qpctrl|peers] [--json FILE]``. Prints one row per
run with the median and p90 step time and the ratios to PlaCo and to Pink's best median.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import peers

import qpctrl.scenarios.benchmark as benchmark
from qpctrl.control import Controller, available_solvers
from qpctrl.models import from_urdf
from qpctrl.tasks import ObjectFrame, ObjectPointTask


def run_qpctrl(
    solver: str, steps: int, task: peers.BenchmarkTask, urdf_path: str | Path
) -> peers.PeerRun:
    """The benchmark task with qpctrl on the same URDF as the peers (``from_urdf`` with the grippers
    as contacts, the grasp taken at the start): a soft ObjectPointTask (H₂ of 000 eq. 39) on the
    grippers' midpoint, the hard loop closure, joint position limits and velocity bounds (the
    controller's defaults)."""
    names = task.robot.joint_names
    urdf_robot = from_urdf(urdf_path, contacts=("r_gripper", "l_gripper"))
    index = peers.joint_permutation(names, urdf_robot.joint_names)
    q0 = np.empty(urdf_robot.nq)
    q0[index] = task.q0
    robot = urdf_robot.grasp(q0)
    point = ObjectPointTask(ObjectFrame(robot), gain=1.0)
    controller = Controller(robot, [point], solver=solver, dt=benchmark.DT, damping=1e-6)
    control = controller.step
    state = [q0]

    def step() -> None:
        state[0] = control(state[0]).q

    return peers.timed_run(
        f"qpctrl/{solver}", steps, task, point.set_target, step, lambda: state[0][index]
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("steps", nargs="?", type=int, default=benchmark.STEPS)
    parser.add_argument("--only", choices=("qpctrl", "peers"), default=None)
    parser.add_argument(
        "--solvers", default=None, help="qpctrl's solvers to run, comma-separated (default: all)"
    )
    parser.add_argument("--json", type=Path, default=None, help="write the rows to this file")
    parser.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="run everything this many times, one library after the other; each run's figures are "
        "from its best round (the lowest median): this VM's speed drifts by up to 2x between "
        "processes and over time (default 3)",
    )
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"STEPS must be ≥ 1, got {args.steps}")
    if args.rounds < 1:
        parser.error(f"--rounds must be ≥ 1, got {args.rounds}")
    from qpsolvers.warnings import SparseConversionWarning

    warnings.filterwarnings("ignore", category=SparseConversionWarning)
    task = peers.benchmark_task(args.steps)
    move_starts = task.reference.move_starts()
    best: dict[str, dict[str, object]] = {}
    with tempfile.TemporaryDirectory(prefix="qpctrl-bench-") as folder:
        path = peers.export_peer_urdf(folder)
        runs: list[tuple[str, Callable[[], peers.PeerRun]]] = []
        if args.only != "peers":
            chosen = args.solvers.split(",") if args.solvers else available_solvers()
            for solver in chosen:
                runs.append(
                    (
                        f"qpctrl/{solver}",
                        functools.partial(run_qpctrl, solver, args.steps, task, path),
                    )
                )
        if args.only != "qpctrl":
            for backend in peers.pink_backends():
                runs.append(
                    (
                        f"pink/{backend}",
                        functools.partial(peers.run_pink, backend, args.steps, path),
                    )
                )
            runs.append(("placo", functools.partial(peers.run_placo, args.steps, path)))
        for round_ in range(args.rounds):
            for name, run in runs:
                print(f"round {round_ + 1}/{args.rounds}: {name} ...", file=sys.stderr, flush=True)
                row = peers.summary(run(), move_starts)
                row["rounds"] = args.rounds
                if name not in best or float(row["median_us"]) < float(best[name]["median_us"]):  # type: ignore[arg-type]
                    best[name] = row
    rows = [best[name] for name, _ in runs]
    placo = float(next((r["median_us"] for r in rows if r["name"] == "placo"), float("nan")))  # type: ignore[arg-type]
    pink = [r for r in rows if str(r["name"]).startswith("pink/") and r["status"] == "ok"]
    pink_best = min(pink, key=lambda r: float(r["median_us"])) if pink else None  # type: ignore[arg-type]
    pink_us = float(pink_best["median_us"]) if pink_best else float("nan")  # type: ignore[arg-type]
    print(
        f"\nbenchmark task: {args.steps} steps, dt {benchmark.DT} s; per-step time = kinematics + QP "
        "+ solve + integration (target updates not timed)"
    )
    if pink_best:
        print(f"Pink's best: {pink_best['name']} ({pink_us:.1f} µs median)")
    columns = [("run", "<22"), ("median µs", ">10"), ("p90 µs", ">9"), ("×PlaCo", ">8"),
               ("÷Pink best", ">11"), ("closure m", ">11"), ("closure rad", ">12"),
               ("limit viol", ">11"), ("obj err m", ">11"), ("settle", ">9"), ("  status", "")]  # fmt: skip
    table = []
    for r in rows:
        med = float(r["median_us"])  # type: ignore[arg-type]
        settle = f"{r['settle_max']}" if r["settle_max"] is not None else "-"
        if r["unsettled"]:
            settle += "!"
        r["ratio_placo"] = med / placo
        r["speedup_vs_pink_best"] = pink_us / med
        figures = (r["p90_us"], r["closure_position_max"], r["closure_rotation_max"],
                   r["limit_violation_max"], r["object_error_max"])  # fmt: skip
        p90, cp, cr, lv, oe = (float(x) for x in figures)  # type: ignore[arg-type]
        table.append([
            str(r["name"]), f"{med:.1f}", f"{p90:.1f}", f"{med / placo:.2f}", f"{pink_us / med:.2f}",
            f"{cp:.2e}", f"{cr:.2e}", f"{lv:.2e}", f"{oe:.2e}", settle, f"  {r['status']}",
        ])  # fmt: skip
    peers.print_table(columns, table)
    print(
        "×PlaCo: median / PlaCo's median; ÷Pink best: Pink's best median / median (how many times "
        "faster); settle: the most steps any move needed to get within 0.1 mm of its reference for good"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
