"""The closure as equalities (what qpctrl does) against eliminating it through a null-space basis
(what PlaCo does in C++), both in Python on the benchmark task's QPs.

Elimination: J_cᵀ = Q R (complete QR), N = Q[:, m:] spans null(J_c), q̇_p = Q[:, :m] R₁⁻ᵀ b solves
J_c q̇ = b, and the reduced QP in y (q̇ = q̇_p + N y, n − m unknowns) has H_r = Nᵀ H N,
f_r = Nᵀ (H q̇_p + f) and the bounds as general rows lb − q̇_p ≤ N y ≤ ub − q̇_p. Both give the same
q̇ (checked at every sampled step); the script prints the median time of each, per step, over QPs
sampled along the benchmark run.

Usage: ``python bench/bench_nullspace.py [STEPS]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence

import daqp
import numpy as np

import qpctrl.scenarios.benchmark as benchmark
from qpctrl.control import QP, Controller
from qpctrl.tasks import ObjectFrame, ObjectPointTask


def sampled_qps(steps: int, every: int = 25) -> list[QP]:
    """Copies of the daqp-direct QP at every ``every``-th step of the benchmark task."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    ctrl = Controller(robot, [task], solver="daqp-direct", dt=benchmark.DT)
    ref = benchmark.reference(benchmark.object_point(robot, q), steps)
    p, v = np.empty(3), np.empty(3)
    out = []
    for k in range(steps):
        ref.sample((k + 1) * benchmark.DT, p, v)
        task.set_target(p)
        res = ctrl.step(q)
        q = res.q
        if k % every == 0:
            copy = QP(ctrl.qp.n, ctrl.qp.n_eq, ctrl.qp.n_in)
            copy.arena[:] = res._arena[: copy.arena.size]
            out.append(copy)
    return out


def eliminated(qp: QP) -> np.ndarray:
    """q̇ from the reduced QP in the null space of J_c."""
    m = qp.n_eq
    Q, R = np.linalg.qr(qp.A.T, mode="complete")
    N = Q[:, m:]
    q_p = Q[:, :m] @ np.linalg.solve(R[:m].T, qp.b)
    H_r = N.T @ qp.H @ N
    f_r = N.T @ (qp.H @ q_p + qp.f)
    sense = np.zeros(qp.n, dtype=np.intc)
    y, _, flag, _ = daqp.solve(H_r, f_r, N, qp.ub - q_p, qp.lb - q_p, sense)
    if flag != 1:
        raise RuntimeError(f"daqp on the reduced QP: exit flag {flag}")
    return np.asarray(q_p + N @ np.asarray(y))


def with_equalities(qp: QP) -> np.ndarray:
    """q̇ from the full QP with the closure rows as equalities (daqp's ``sense`` 5), as qpctrl."""
    sense = np.zeros(qp.n + qp.n_in + qp.n_eq, dtype=np.intc)
    sense[qp.n + qp.n_in :] = 5
    qp.sync()
    x, _, flag, _ = daqp.solve(qp.H, qp.f, qp.rows, qp.upper, qp.lower, sense)
    if flag != 1:
        raise RuntimeError(f"daqp on the full QP: exit flag {flag}")
    return np.asarray(x)


def median_us(fn: Callable[[QP], np.ndarray], qps: list[QP], repeat: int = 200) -> float:
    times = []
    for qp in qps:
        fn(qp)
        start = time.perf_counter_ns()
        for _ in range(repeat):
            fn(qp)
        times.append((time.perf_counter_ns() - start) / repeat / 1e3)
    return float(np.median(times))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("steps", nargs="?", type=int, default=500)
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"STEPS must be ≥ 1, got {args.steps}")
    qps = sampled_qps(args.steps)
    gap = max(float(np.abs(eliminated(qp) - with_equalities(qp)).max()) for qp in qps)
    full = median_us(with_equalities, qps)
    reduced = median_us(eliminated, qps)
    print(f"{len(qps)} QPs of the benchmark task (n = {qps[0].n}, {qps[0].n_eq} closure rows)")
    print(f"closure as equalities (daqp.solve):       {full:8.1f} µs median")
    print(f"null-space elimination (QR + reduced QP): {reduced:8.1f} µs median")
    print(f"ratio elimination / equalities: {reduced / full:.2f}; largest |Δq̇| {gap:.1e} rad/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
