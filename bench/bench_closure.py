"""How closed the loop stays as moves get faster: the benchmark task's first move (3 cm towards
(0, 1, 1)/√2, min-jerk, then a hold) done in shorter and shorter times, with qpctrl's closure
handling on and off.

Columns: the plain closure correction J_c q̇ = −e/dt ("plain"), with the drift compensation
("drift"), and with the drift compensation and the projection of fast steps onto the closure
("drift + projection", the default). Each cell is the largest closure error (m, between the two
grippers, by pinocchio) over the run, and the largest joint step ‖q̇‖·dt (rad) of the default run.

Usage: ``python bench/bench_closure.py [--dt 0.01]``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np

import qpctrl.scenarios.benchmark as benchmark
from qpctrl.constraints import JointPositionLimits, LoopClosure, VelocityLimits
from qpctrl.control import Controller
from qpctrl.kinematics import ClosedChain
from qpctrl.tasks import ObjectFrame, ObjectPointTask
from qpctrl.tasks.trajectory import Segment, Trajectory

DURATIONS = (1.0, 0.5, 0.25, 0.15, 0.1, 0.07, 0.05)  #: s, for the 3 cm move
VARIANTS: dict[str, dict[str, bool | int]] = {
    "plain": {"drift_compensation": False, "max_corrections": 0},
    "drift": {"drift_compensation": True, "max_corrections": 0},
    "drift + projection": {"drift_compensation": True, "max_corrections": 3},
}


def run(duration: float, dt: float, closure_options: dict[str, bool | int]) -> tuple[float, float]:
    """Largest closure error (m) and largest ‖q̇‖·dt (rad) of one move of ``duration`` s."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    p0 = benchmark.object_point(robot, q)
    offset = 0.03 * np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)
    traj = Trajectory([Segment(p0, p0 + offset, duration, 0.3, "min_jerk")])
    task = ObjectPointTask(ObjectFrame(robot))
    closure = LoopClosure(
        robot,
        drift_compensation=bool(closure_options["drift_compensation"]),
        max_corrections=int(closure_options["max_corrections"]),
    )
    constraints = [closure, JointPositionLimits(robot), VelocityLimits(robot)]
    ctrl = Controller(robot, [task], constraints, solver="daqp-direct", dt=dt)
    chain = ClosedChain(robot)
    p, v = np.zeros(3), np.zeros(3)
    worst = step = 0.0
    for k in range(round((duration + 0.3) / dt)):
        traj.sample((k + 1) * dt, p, v)
        task.set_target(p, v)
        res = ctrl.step(q)
        q = res.q
        chain.update(q)
        worst = max(worst, float(np.linalg.norm(chain.closure_error()[:3])))
        step = max(step, float(np.linalg.norm(res.qdot)) * dt)
    return worst, step


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dt", type=float, default=benchmark.DT, help="control period (s)")
    args = parser.parse_args(argv)
    if not args.dt > 0.0:
        parser.error(f"--dt must be > 0, got {args.dt}")
    header = f"{'move (s)':>9}{'peak m/s':>10}{'max step rad':>14}" + "".join(
        f"{name:>20}" for name in VARIANTS
    )
    print(f"closure error max (m) of a 3 cm move, dt = {args.dt} s")
    print(header)
    print("-" * len(header))
    for duration in DURATIONS:
        cells = {name: run(duration, args.dt, options) for name, options in VARIANTS.items()}
        peak = 1.875 * 0.03 / duration  # min-jerk peak speed
        step = cells["drift + projection"][1]
        row = f"{duration:>9.2f}{peak:>10.3f}{step:>14.4f}"
        row += "".join(f"{cells[name][0]:>20.2e}" for name in VARIANTS)
        print(row)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
