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
from qpctrl.control import Controller, available_solvers, compiled
from qpctrl.models import from_urdf
from qpctrl.tasks import ObjectFrame, ObjectPointTask


def _controller(
    task: peers.BenchmarkTask, urdf_path: str | Path, solver: str, implementation: str
) -> tuple[Controller, ObjectPointTask, np.ndarray, np.ndarray]:
    """The benchmark's controller on the peers' URDF, its task, start q and the joints' order."""
    names = task.robot.joint_names
    urdf_robot = from_urdf(urdf_path, contacts=("r_gripper", "l_gripper"))
    index = peers.joint_permutation(names, urdf_robot.joint_names)
    q0 = np.empty(urdf_robot.nq)
    q0[index] = task.q0
    robot = urdf_robot.grasp(q0)
    point = ObjectPointTask(ObjectFrame(robot), gain=1.0)
    controller = Controller(robot, [point], solver=solver, dt=benchmark.DT, damping=1e-6,
                            implementation=implementation)  # fmt: skip
    return controller, point, q0, index


def run_qpctrl(
    solver: str,
    steps: int,
    task: peers.BenchmarkTask,
    urdf_path: str | Path,
    implementation: str = "python",
) -> peers.PeerRun:
    """The benchmark task with qpctrl on the same URDF as the peers (``from_urdf`` with the grippers
    as contacts, the grasp taken at the start): a soft ObjectPointTask (H₂ of 000 eq. 39) on the
    grippers' midpoint, the hard loop closure, joint position limits and velocity bounds (the
    controller's defaults)."""
    controller, point, q0, index = _controller(task, urdf_path, solver, implementation)
    control = controller.step
    state = [q0]

    def step() -> None:
        state[0] = control(state[0]).q

    name = f"qpctrl/{solver}" + (" (compiled)" if implementation == "compiled" else "")
    return peers.timed_run(name, steps, task, point.set_target, step, lambda: state[0][index])


def breakdown(task: peers.BenchmarkTask, urdf_path: str | Path, repeats: int = 20000) -> None:
    """Where the compiled step's time goes, mid-move on the benchmark task: its parts in C++
    (``CompiledStep.phase_times``) and the whole C++ step, repeated from one q; the whole
    ``Controller.step`` (its checks, the StepResult and its snapshot of the QP), each step from the
    last one's q with the target held."""
    import time

    controller, point, q, _ = _controller(task, urdf_path, compiled.SOLVER, "compiled")
    robot = controller.robot
    for k in range(150):  # to the middle of the first move
        point.set_target(task.reference((k + 1) * benchmark.DT)[0])
        q = controller.step(q).q
    plan = controller._plan
    assert plan is not None
    core, n = plan.core, robot.nq
    qdot, q_next = np.empty(n), np.empty(n)

    def median_us(call: Callable[[], object]) -> float:
        times = np.empty(repeats)
        clock = time.perf_counter
        for i in range(repeats):
            t0 = clock()
            call()
            times[i] = clock() - t0
        return float(np.median(times)) * 1e6

    inner = median_us(lambda: core.step(q, benchmark.DT, True, False, qdot, q_next))
    state = [controller.step(q).q]

    def along() -> None:  # each step from the last one's q, as a control loop runs
        state[0] = controller.step(state[0]).q

    whole = median_us(along)
    parts = {k: v / 1e3 for k, v in core.phase_times(q, benchmark.DT, True, repeats).items()}
    rest = inner - sum(parts.values())
    print(f"\nwhere the compiled step's time goes (medians of {repeats} steps mid-move, µs):")
    for name, value in parts.items():
        print(f"  {name:<28}{value:7.2f}")
    print(f"  {'clip, checks, integration':<28}{rest:7.2f}   (the C++ call {inner:.2f} in all)")
    print(
        f"  {'Python, the result object':<28}{whole - inner:7.2f}   (Controller.step {whole:.2f})"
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
    parser.add_argument(
        "--breakdown", action="store_true",
        help="also print where the compiled step's time goes (its parts, the C++ call, the Python)",
    )  # fmt: skip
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
            if compiled.available() and compiled.SOLVER in chosen:  # the compiled step, and the
                runs.append(  # Python one below it
                    (
                        f"qpctrl/{compiled.SOLVER} (compiled)",
                        functools.partial(
                            run_qpctrl, compiled.SOLVER, args.steps, task, path, "compiled"
                        ),
                    )
                )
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
    columns = [("run", "<33"), ("median µs", ">10"), ("p90 µs", ">9"), ("×PlaCo", ">8"),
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
    if args.breakdown and compiled.available():
        with tempfile.TemporaryDirectory(prefix="qpctrl-bench-") as folder:
            breakdown(task, peers.export_peer_urdf(folder))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
