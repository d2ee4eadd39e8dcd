"""The closed-loop dynamics' cost per call against pinocchio's constrained dynamics, same states.

On ``nao_t14`` holding the default 0.1 kg box at an asymmetric grasp (the default, mirror-symmetric
one is an actuation singularity of [q1 q2 q3 q7]), random closed states (q closed by ClosedChain's
Newton projection, q̇ in the null space of J_c) and random torques: the median time of
``ClosedLoopDynamics.inverse`` (eq. 13, RNEA, eq. 21), ``.direct`` and ``.accelerations`` (§4.3),
each by the compiled kernels (``qpctrl._step.ClosedLoop``) and by the Python reference, one RK4
step of ``simulate`` (four direct models) by each, one step of the torque-level QP
(``TorqueQP.step``, the object point held: its whole step, kinematics, J̇ q̇, the QP), and pinocchio's ``constraintDynamics`` (a 6-D
``RigidConstraintModel`` between the loop frames, memory allocated once, μ = 0), all timed in the
same rounds (each state calls every operation in turn, so the VM's drift hits them alike). The
largest |q̈ − q̈_pinocchio| over the states is printed too.

Usage: ``python bench/bench_dynamics.py [--states 200] [--rounds 5]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin

import qpctrl
from qpctrl.dynamics import ClosedLoopDynamics, simulate
from qpctrl.dynamics.torque import TorqueQP
from qpctrl.kinematics import ObjectFrame, closed_state_near
from qpctrl.tasks import ObjectPointTask

SCHEME = (1, 2, 3, 7)


def states(
    robot: qpctrl.Robot, count: int, seed: int = 0
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``count`` random closed (q, q̇) with random torques τ_a."""
    rng = np.random.default_rng(seed)
    a = [k - 1 for k in SCHEME]
    out: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    while len(out) < count:
        q, qd = closed_state_near(robot, rng, a)
        out.append((q, qd, rng.normal(0.0, 0.3, len(a))))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=200, help="random closed states")
    parser.add_argument("--rounds", type=int, default=5, help="passes over the states")
    args = parser.parse_args(argv)
    if args.states < 1 or args.rounds < 1:
        parser.error("--states and --rounds must be ≥ 1")
    nao = qpctrl.load("nao_t14")
    q = nao.q_grasp.copy()
    q[0] += 0.1
    robot = nao.grasp(q)
    dyn = ClosedLoopDynamics(robot, SCHEME, implementation="compiled")
    ref = ClosedLoopDynamics(robot, SCHEME, implementation="python")  # (the Python reference)
    model = dyn.model  # the same object and gravity for pinocchio (its joints are depth first)
    A, B = (model.frames[model.getFrameId(n)] for n in robot.loop_frames)
    contact = pin.RigidConstraintModel(
        pin.ContactType.CONTACT_6D, model, A.parentJoint, A.placement, B.parentJoint, B.placement,
        pin.LOCAL,
    )  # fmt: skip
    models, datas = [contact], [contact.createData()]
    data = model.createData()
    pin.initConstraintDynamics(model, data, models)
    settings = pin.ProximalSettings(1e-14, 0.0, 1)
    sample = states(robot, args.states)
    a = list(dyn.actuated)
    full = [np.zeros(robot.nq) for _ in sample]
    for tau, (_, _, tau_a) in zip(full, sample, strict=True):
        tau[a] = tau_a
    qdd_a = [dyn.direct(q, v, t) for q, v, t in sample]

    gap = max(
        float(
            np.abs(
                d.accelerations(q, v, t)
                - pin.constraintDynamics(model, data, q, v, tau, models, datas, settings)
            ).max()
        )
        for (q, v, t), tau in zip(sample, full, strict=True)
        for d in (dyn, ref)
    )
    agree = max(
        float(np.abs(dyn.accelerations(q, v, t) - ref.accelerations(q, v, t)).max())
        for q, v, t in sample
    )
    zero_t = np.zeros(dyn.n)
    step_q, step_v = sample[0][0], sample[0][1]

    def calls(d: ClosedLoopDynamics) -> dict[str, Callable[[int], object]]:
        return {
            "inverse": lambda i: d.inverse(sample[i][0], sample[i][1], qdd_a[i]),
            "direct": lambda i: d.direct(*sample[i]),
            "accelerations": lambda i: d.accelerations(*sample[i]),
        }

    ops: dict[str, Callable[[int], object]] = {}
    for label, d in (("compiled", dyn), ("python", ref)):
        ops.update({f"{name} ({label})": call for name, call in calls(d).items()})
    ops["pinocchio constraintDynamics"] = lambda i: pin.constraintDynamics(
        model, data, sample[i][0], sample[i][1], full[i], models, datas, settings
    )
    times: dict[str, list[float]] = {name: [] for name in ops}
    for _ in range(args.rounds):
        for i in range(len(sample)):
            for name, op in ops.items():
                t0 = time.perf_counter_ns()
                op(i)
                times[name].append((time.perf_counter_ns() - t0) / 1e3)
    # one RK4 step of simulate: 200 steps of a free run, per step (record and checks included)
    sim: dict[str, list[float]] = {"compiled": [], "python": []}
    for _ in range(args.rounds):
        for label, d in (("compiled", dyn), ("python", ref)):
            t0 = time.perf_counter_ns()
            simulate(d, step_q, step_v, zero_t, duration=0.2, dt=1e-3)
            sim[label].append((time.perf_counter_ns() - t0) / 1e3 / 200)

    # one torque-QP step (000 Fig. 10's controller): the object point held, on the same states
    task = ObjectPointTask(ObjectFrame(robot))
    torque_qp = TorqueQP.from_dynamics(dyn, [task], effort=np.full(robot.nq, 100.0))
    qp_times: list[float] = []
    for _ in range(args.rounds):
        for q_i, v_i, _ in sample:
            t0 = time.perf_counter_ns()
            torque_qp.step(q_i, v_i)
            qp_times.append((time.perf_counter_ns() - t0) / 1e3)

    reference = float(np.median(times["pinocchio constraintDynamics"]))
    print(
        f"nao_t14, scheme [q1 q2 q3 q7], 0.1 kg box; {len(sample)} random closed states × "
        f"{args.rounds} rounds"
    )
    header = f"{'operation':<36}{'median µs':>11}{'p90 µs':>9}{'× pinocchio':>13}"
    print(header)
    print("-" * len(header))
    for name, values in times.items():
        med, p90 = float(np.median(values)), float(np.percentile(values, 90))
        print(f"{name:<36}{med:>11.1f}{p90:>9.1f}{med / reference:>13.2f}")
    for label, values in sim.items():
        med = float(np.median(values))
        name = f"simulate: one RK4 step ({label})"
        print(f"{name:<36}{med:>11.1f}{'':>9}{med / reference:>13.2f}")
    med, p90 = float(np.median(qp_times)), float(np.percentile(qp_times, 90))
    print(f"{'TorqueQP.step (object point)':<36}{med:>11.1f}{p90:>9.1f}{med / reference:>13.2f}")
    print(f"largest |q̈ − q̈_pinocchio| over the states: {gap:.1e} rad/s² (both implementations); "
          f"compiled − python: {agree:.1e} rad/s²")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
