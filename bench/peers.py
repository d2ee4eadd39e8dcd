"""The benchmark task (:mod:`qpctrl.scenarios.benchmark`) solved by two peers, Pink and PlaCo, on our
``nao_t14`` exported to URDF, each step timed.

The task: the grippers ``r_gripper`` and ``l_gripper`` hold one object rigidly (hard closure: their
relative pose stays what it is at the start configuration); the object point (the grippers' midpoint at
the start, rigidly attached to the hands) follows ``benchmark.reference``; joint position and velocity
limits on; dt = ``benchmark.DT``.

Both peers get the same URDF (:func:`export_peer_urdf`): ``robot.to_urdf`` of ``nao_t14`` with an extra
frame ``object`` on the right hand, at the object point with the torso's orientation at the start.

Conventions shared by both peers (see :class:`PeerRun`):

* Step k (k = 0 … steps − 1) starts at time t_k = k·dt with configuration q_k, sets the object target to
  the reference position at t_{k+1}, solves, and integrates to q_{k+1}.
* ``step_ns[k]`` is ``time.perf_counter_ns()`` around the peer's own work of step k only (kinematics,
  QP build, solve, integration; the target update is outside it); the metrics below are computed
  afterwards from the configurations, with pinocchio on OUR ``nao_t14`` model, outside the timing.
* ``q[k]`` is q_{k+1} in OUR joint order (mapped by joint name: pinocchio's URDF loader orders the left
  arm first). ``object_error[k]`` = ‖p_object(q_{k+1}) − p_ref(t_{k+1})‖, i.e. after the step's
  integration against the reference at the time the step was aiming at.

Run standalone (``python bench/peers.py``) for the full task's table: Pink with every installed
qpsolvers backend, and PlaCo.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

import qpctrl.scenarios.benchmark as benchmark
from qpctrl.models import Robot
from qpctrl.tasks.trajectory import Trajectory

OBJECT_FRAME = "object"
RIGHT, LEFT = "r_gripper", "l_gripper"
URDF_NAME = "nao_t14_object.urdf"
PLACEMENT_TOL = 1e-12  #: m and rad: the URDF's ``object`` frame vs. the object point at the start
PINK_DAMPING = 1e-5  #: Pink's Tikhonov weight (see :func:`run_pink`)
#: OSQP settings that make it solve this task (its defaults, eps 1e-3, leave ~2 mm of object error)
OSQP_TIGHT: dict[str, float | int | bool] = {"eps_abs": 1e-6, "eps_rel": 0.0, "polish": True}


@dataclass
class PeerRun:
    """One peer's run of the benchmark task; arrays have one row per completed step.

    Attributes:
        name: peer and backend, e.g. ``"pink/proxqp"`` or ``"placo"``.
        step_ns: wall time of each step in ns (``time.perf_counter_ns``), the peer's work only.
        q: (steps, 10) configurations after each step, q_{k+1}, in OUR ``nao_t14`` joint order.
        object_error: ‖p_object(q_{k+1}) − p_ref(t_{k+1})‖ in m after each step.
        closure_position_error: ‖ʳp_l(q_{k+1}) − ʳp_l(q_0)‖ in m: the position of ``l_gripper`` in
            ``r_gripper``'s frame vs. the start (pinocchio FK of our model).
        closure_rotation_error: rotation angle in rad of ``(ʳR_l(q_0))ᵀ ʳR_l(q_{k+1})``.
        position_violation: max over joints of the amount (rad) by which q_{k+1} leaves
            [lower, upper]; 0 inside.
        velocity_violation: max over joints of the amount (rad/s) by which |q_{k+1} − q_k| / dt
            exceeds the velocity limit; 0 inside.
        limit_violation: max of the two above (the step's worst limit excess; 0 when inside).
        object_error0: ‖p_object(q_0) − p_ref(0)‖ (0 by construction), the error at the first move's
            start for :func:`settle_steps`.
        dt: the step (s).
        status: ``"ok"``, or the exception a peer raised, ``"step k: Type: message"``.
        failed: True if the peer raised; the arrays keep the steps completed before.
    """

    name: str
    step_ns: np.ndarray
    q: np.ndarray
    object_error: np.ndarray
    closure_position_error: np.ndarray
    closure_rotation_error: np.ndarray
    position_violation: np.ndarray
    velocity_violation: np.ndarray
    limit_violation: np.ndarray
    object_error0: float = 0.0
    dt: float = benchmark.DT
    status: str = "ok"
    failed: bool = False

    @property
    def steps(self) -> int:
        """Number of completed steps."""
        return len(self.step_ns)


@dataclass(frozen=True)
class BenchmarkTask:
    """The benchmark task on our model with the ``object`` frame: what both peers and the metrics
    need."""

    robot: Robot = field(repr=False)  #: ``nao_t14`` with the ``object`` frame
    q0: np.ndarray  #: start configuration, our joint order
    p0: np.ndarray  #: object point at the start
    reference: Trajectory = field(repr=False)


def with_object_frame(robot: Robot, q0: np.ndarray) -> Robot:
    """``robot`` with an OP_FRAME ``object`` on the parent joint of ``r_gripper``, at the object point
    (midpoint of the grippers) with the torso's orientation at ``q0``."""
    model = pin.Model(robot.model)
    data = model.createData()
    pin.framesForwardKinematics(model, data, q0)
    right = robot.frame_id(RIGHT)
    parent = model.frames[right].parentJoint
    target = pin.SE3(np.eye(3), benchmark.object_point(robot, q0))
    placement = data.oMi[parent].actInv(target)
    model.addFrame(pin.Frame(OBJECT_FRAME, parent, right, placement, pin.FrameType.OP_FRAME))
    return dataclasses.replace(robot, model=model)


def benchmark_task(steps: int = benchmark.STEPS) -> BenchmarkTask:
    """The benchmark's robot (with ``object``), start configuration, object point and reference."""
    robot = benchmark.robot()
    q0 = benchmark.start_configuration(robot)
    p0 = benchmark.object_point(robot, q0)
    return BenchmarkTask(
        with_object_frame(robot, q0), q0, p0, benchmark.reference(p0, steps, benchmark.DT)
    )


def export_peer_urdf(directory: str | Path | None = None) -> Path:
    """Write the peers' URDF (our ``nao_t14`` plus the ``object`` frame) and return its path.

    Args:
        directory: existing directory to write ``nao_t14_object.urdf`` into; None makes a fresh
            temporary directory (``tempfile.mkdtemp``, left for the caller to remove).

    Raises:
        AssertionError: pinocchio, loading the file back, does not put ``object`` at the object point
            with the torso's orientation at the start (to ``PLACEMENT_TOL``), or the limits differ.
    """
    task = benchmark_task(1)
    folder = (
        Path(tempfile.mkdtemp(prefix="qpctrl-peers-")) if directory is None else Path(directory)
    )
    path = folder / URDF_NAME
    task.robot.to_urdf(path)

    model = pin.buildModelFromUrdf(str(path))
    index = joint_permutation(task.robot.joint_names, [str(n) for n in model.names][1:])
    q_peer = np.empty(model.nq)
    q_peer[index] = task.q0
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_peer)
    placed = data.oMf[model.getFrameId(OBJECT_FRAME)]
    position_error = float(np.linalg.norm(placed.translation - task.p0))
    rotation_error = float(np.linalg.norm(pin.log3(placed.rotation)))
    if max(position_error, rotation_error) > PLACEMENT_TOL:
        raise AssertionError(
            f"{path}: frame {OBJECT_FRAME!r} at the start is {position_error:.3g} m and "
            f"{rotation_error:.3g} rad off the object point with the torso's orientation"
        )
    ours = task.robot
    for what, theirs, mine in (
        ("lower", model.lowerPositionLimit, ours.lower),
        ("upper", model.upperPositionLimit, ours.upper),
        ("velocity", model.velocityLimit, ours.velocity_limit),
    ):
        if not np.array_equal(np.asarray(theirs)[index], mine):
            raise AssertionError(f"{path}: {what} limits differ from nao_t14's")
    return path


def joint_permutation(ours: Sequence[str], theirs: Sequence[str]) -> np.ndarray:
    """``index`` with ``q_theirs[index] == q_ours``: where each of our joints sits in their q."""
    missing = sorted(set(ours) - set(theirs))
    if missing:
        raise KeyError(f"joints {missing} missing from the peer's model (has {list(theirs)})")
    return np.array([list(theirs).index(name) for name in ours])


def evaluate(
    name: str,
    step_ns: Sequence[int] | np.ndarray,
    q: Sequence[np.ndarray] | np.ndarray,
    task: BenchmarkTask,
    status: str = "ok",
) -> PeerRun:
    """The metrics of :class:`PeerRun` from the configurations after each step (our joint order),
    with pinocchio on our model: object error vs. the reference at t_{k+1}, closure errors vs. the
    start, limit excesses."""
    model = task.robot.model
    data = model.createData()
    dt = benchmark.DT
    qs = np.asarray(q, dtype=float).reshape(-1, model.nq)
    n = len(qs)
    right, left = task.robot.frame_id(RIGHT), task.robot.frame_id(LEFT)
    obj = task.robot.frame_id(OBJECT_FRAME)

    def relative(qk: np.ndarray) -> pin.SE3:
        pin.framesForwardKinematics(model, data, qk)
        return data.oMf[right].actInv(data.oMf[left])

    start = relative(task.q0)
    object_error0 = float(np.linalg.norm(data.oMf[obj].translation - task.reference(0.0)[0]))
    object_error = np.empty(n)
    closure_p = np.empty(n)
    closure_r = np.empty(n)
    p_ref, v_ref = np.empty(3), np.empty(3)
    for k, qk in enumerate(qs):
        now = relative(qk)
        closure_p[k] = np.linalg.norm(now.translation - start.translation)
        closure_r[k] = np.linalg.norm(pin.log3(start.rotation.T @ now.rotation))
        task.reference.sample((k + 1) * dt, p_ref, v_ref)
        object_error[k] = np.linalg.norm(data.oMf[obj].translation - p_ref)
    robot = task.robot
    excess = np.maximum(qs - robot.upper, robot.lower - qs)
    position_violation = excess.max(axis=1, initial=0.0)
    qd = np.diff(np.vstack([task.q0, qs]), axis=0) / dt
    velocity_violation = (np.abs(qd) - robot.velocity_limit).max(axis=1, initial=0.0)
    return PeerRun(
        name=name,
        step_ns=np.asarray(step_ns, dtype=np.int64),
        q=qs,
        object_error=object_error,
        closure_position_error=closure_p,
        closure_rotation_error=closure_r,
        position_violation=position_violation,
        velocity_violation=velocity_violation,
        limit_violation=np.maximum(position_violation, velocity_violation),
        object_error0=object_error0,
        dt=dt,
        status=status,
        failed=status != "ok",
    )


def timed_run(
    name: str,
    steps: int,
    task: BenchmarkTask,
    set_target: Callable[[np.ndarray], None],
    step: Callable[[], None],
    read_q: Callable[[], np.ndarray],
) -> PeerRun:
    """The one timed loop of every library: for k = 0 … steps − 1, the object target is set to the
    reference at t_{k+1} (``set_target``, not timed), ``step()`` does the library's control step
    (timed with ``time.perf_counter_ns``), and ``read_q()`` gives q_{k+1} in our joint order. An
    exception ends the run, which keeps the steps done and says why in its status."""
    dt = benchmark.DT
    p_ref, v_ref = np.empty(3), np.empty(3)
    step_ns = np.zeros(steps, dtype=np.int64)
    qs = np.zeros((steps, task.robot.nq))
    status = "ok"
    clock = time.perf_counter_ns
    reference = task.reference
    done = 0
    for k in range(steps):
        try:
            reference.sample((k + 1) * dt, p_ref, v_ref)
            set_target(p_ref)
            t0 = clock()
            step()
            t1 = clock()
            qs[k] = read_q()
        except Exception as error:  # keep what was done, with the status
            status = f"step {k}: {type(error).__name__}: {error}".replace("\n", " ")
            break
        step_ns[k] = t1 - t0
        done = k + 1
    return evaluate(name, step_ns[:done], qs[:done], task, status)


def run_pink(
    solver: str,
    steps: int,
    urdf_path: str | Path,
    *,
    damping: float = PINK_DAMPING,
    name: str | None = None,
    **solver_options: float | int | bool,
) -> PeerRun:
    """The benchmark task with Pink 4.4 and qpsolvers backend ``solver``.

    Tasks: ``FrameTask("object", position_cost=1.0, orientation_cost=0.0)`` whose target translation
    is the reference at t_{k+1} (its rotation is set to the object's current one, which the zero
    orientation cost ignores anyway; it makes the position part of the task's log₆ error exactly the
    position error). Closure: ``constraints=[RelativeFrameTask("r_gripper", "l_gripper", 1.0, 1.0)]``
    with its target set from the start configuration (``set_target_from_configuration``: the pose of
    ``r_gripper`` in ``l_gripper``), which Pink 4.4 turns into the hard equality J Δq = −e (gain 1).
    Limits: ``ConfigurationLimit`` and ``VelocityLimit`` built from the URDF model (the same as Pink's
    defaults, velocity limits included). ``dt = benchmark.DT``;
    ``configuration.integrate_inplace(velocity, dt)``, which also runs the forward kinematics and
    Jacobians (``Configuration.update``) for the next step.

    Regularisation: position (3) plus closure (6) leave one of the 10 joint directions to no task
    (the object's spin about the closed chain's fourth DOF). With Pink's default Tikhonov damping
    (1e-12) the interior-point backends (clarabel, piqp) return large, arbitrary motions along it and
    the closure drifts to ~1e-4 m; ``damping`` (``solve_ik``'s Tikhonov weight, H += damping·I, the
    same QP as a ``DampingTask(cost=√damping)`` without its Python cost) defaults to
    :data:`PINK_DAMPING`, the same for every backend. No posture task.

    Timed per step (the target update is not): ``solve_ik`` (QP build and solve) and
    ``integrate_inplace`` (integration and kinematics update). ``solver_options`` go to the backend
    (e.g. ``eps_abs`` for osqp); by default none: the backends' qpsolvers defaults. ``name``
    overrides the run's name (``"pink/<solver>"``).
    """
    import pink
    from pink.limits import ConfigurationLimit, VelocityLimit
    from pink.tasks import FrameTask, RelativeFrameTask

    task = benchmark_task(steps)
    model = pin.buildModelFromUrdf(str(urdf_path))
    index = joint_permutation(task.robot.joint_names, [str(n) for n in model.names][1:])
    q_peer = np.empty(model.nq)
    q_peer[index] = task.q0
    configuration = pink.Configuration(model, model.createData(), q_peer)
    frame_task = FrameTask(OBJECT_FRAME, position_cost=1.0, orientation_cost=0.0)
    frame_task.set_target_from_configuration(configuration)
    closure = RelativeFrameTask(RIGHT, LEFT, position_cost=1.0, orientation_cost=1.0)
    closure.set_target_from_configuration(configuration)
    tasks = [frame_task]
    limits = [ConfigurationLimit(model), VelocityLimit(model)]
    dt = benchmark.DT
    target = configuration.get_transform_frame_to_world(OBJECT_FRAME).copy()  # orientation unused

    def set_target(p: np.ndarray) -> None:
        target.translation = p
        frame_task.set_target(target)

    def step() -> None:
        velocity = pink.solve_ik(
            configuration,
            tasks,
            dt,
            solver=solver,
            damping=damping,
            limits=limits,
            constraints=[closure],
            **solver_options,
        )
        configuration.integrate_inplace(velocity, dt)

    return timed_run(
        name or f"pink/{solver}", steps, task, set_target, step, lambda: configuration.q[index]
    )


def run_placo(steps: int, urdf_path: str | Path) -> PeerRun:
    """The benchmark task with PlaCo's ``KinematicsSolver``.

    ``RobotWrapper(urdf, Flags.ignore_collisions)`` (PlaCo adds a floating base, masked with
    ``mask_fbase(True)``), the start configuration set by joint name, ``update_kinematics()``;
    ``solver.dt = benchmark.DT``, joint and velocity limits enabled; a soft position task on
    ``object`` (weight 1) whose target is the reference at t_{k+1}; a hard relative frame task
    ``r_gripper`` → ``l_gripper`` at the start relative pose (both its position and orientation parts
    hard; their axis masks are left at the default, all three axes, so the closure is the full 6-D
    equality, eliminated by PlaCo's default QR elimination).

    Timed per step (the target update is not): ``solver.solve(True)`` (solve and integrate) and
    ``robot.update_kinematics()``.
    """
    import placo

    task = benchmark_task(steps)
    robot = placo.RobotWrapper(str(urdf_path), placo.Flags.ignore_collisions)
    names = task.robot.joint_names
    for name, value in zip(names, task.q0, strict=True):
        robot.set_joint(name, float(value))
    robot.update_kinematics()
    solver = placo.KinematicsSolver(robot)
    solver.mask_fbase(True)
    solver.dt = benchmark.DT
    solver.enable_joint_limits(True)
    solver.enable_velocity_limits(True)
    position = solver.add_position_task(OBJECT_FRAME, task.p0.copy())
    position.configure("object", "soft", 1.0)
    closure = solver.add_relative_frame_task(RIGHT, LEFT, robot.get_T_a_b(RIGHT, LEFT))
    closure.configure("closure", "hard", 1.0, 1.0)

    def set_target(p: np.ndarray) -> None:
        position.target_world = p

    def step() -> None:
        solver.solve(True)
        robot.update_kinematics()

    def read_q() -> np.ndarray:
        return np.array([robot.get_joint(name) for name in names])

    return timed_run("placo", steps, task, set_target, step, read_q)


def settle_steps(
    run: PeerRun,
    reference_move_starts: Sequence[float] | np.ndarray,
    dt: float = benchmark.DT,
    tol: float = benchmark.TOLERANCE,
) -> list[int | None]:
    """Per move, the number of steps from its start until the object error is ≤ ``tol`` and stays
    ≤ ``tol`` until the next move.

    With E_j the object error at time j·dt (E_0 = ``run.object_error0``, E_{k+1} =
    ``run.object_error[k]``), a move starting at step s = round(t/dt) and followed by the next at step
    e (or by the end of the run) settles in the smallest n ≥ 0 with E_j ≤ tol for every j in
    [s + n, e]; 0 means the error never left the tolerance. None: not settled by e. Moves that start
    at or after the run's last step are left out.
    """
    errors = np.concatenate([[run.object_error0], run.object_error])
    last = len(errors) - 1
    starts = [round(float(t) / dt) for t in reference_move_starts]
    starts = [s for s in starts if s < last]
    out: list[int | None] = []
    for i, s in enumerate(starts):
        e = starts[i + 1] if i + 1 < len(starts) else last
        window = errors[s : e + 1]
        outside = np.flatnonzero(window > tol)
        if len(outside) == 0:
            out.append(0)
        elif outside[-1] == len(window) - 1:
            out.append(None)
        else:
            out.append(int(outside[-1]) + 1)
    return out


def pink_backends() -> list[str]:
    """The installed qpsolvers backends (each is tried with Pink)."""
    import qpsolvers

    return sorted(qpsolvers.available_solvers)


def summary(run: PeerRun, move_starts: Sequence[float] | np.ndarray) -> dict[str, object]:
    """The figures of the standalone table for one run."""
    settle = settle_steps(run, move_starts)
    settled = [s for s in settle if s is not None]
    us = run.step_ns / 1e3

    def peak(values: np.ndarray) -> float:
        return float(values.max()) if len(values) else float("nan")

    return {
        "name": run.name,
        "steps": run.steps,
        "median_us": float(np.median(us)) if len(us) else float("nan"),
        "p90_us": float(np.percentile(us, 90)) if len(us) else float("nan"),
        "closure_position_max": peak(run.closure_position_error),
        "closure_rotation_max": peak(run.closure_rotation_error),
        "limit_violation_max": peak(run.limit_violation),
        "object_error_max": peak(run.object_error),
        "settle": settle,
        "settle_min": min(settled) if settled else None,
        "settle_max": max(settled) if settled else None,
        "unsettled": len(settle) - len(settled),
        "status": run.status,
    }


def print_table(columns: Sequence[tuple[str, str]], rows: Sequence[Sequence[str]]) -> None:
    """A fixed-width table with a rule under its header: ``columns`` are (title, format spec of
    its alignment and width, e.g. "<22" or ">10"); every row gives each column's text."""
    header = "".join(f"{title:{spec}}" for title, spec in columns)
    print(header)
    print("-" * len(header))
    for row in rows:
        print("".join(f"{text:{spec}}" for text, (_, spec) in zip(row, columns, strict=True)))


def main(argv: Sequence[str] | None = None) -> int:
    """Print the full task's table for Pink (every installed backend) and PlaCo."""
    args = list(sys.argv[1:] if argv is None else argv)
    steps = int(args[0]) if args else benchmark.STEPS
    from qpsolvers.warnings import SparseConversionWarning

    # clarabel, osqp and piqp get Pink's dense matrices converted to CSC at every step; the cost is
    # timed, the warning is noise.
    warnings.filterwarnings("ignore", category=SparseConversionWarning)
    move_starts = benchmark_task(steps).reference.move_starts()
    with tempfile.TemporaryDirectory(prefix="qpctrl-peers-") as folder:
        path = export_peer_urdf(folder)
        runners: list[tuple[str, Callable[[], PeerRun]]] = [
            (f"pink/{backend}", functools.partial(run_pink, backend, steps, path))
            for backend in pink_backends()
        ]
        if "osqp" in pink_backends():
            runners.append(
                (
                    "pink/osqp*",
                    functools.partial(
                        run_pink, "osqp", steps, path, name="pink/osqp*", **OSQP_TIGHT
                    ),
                )
            )
        runners.append(("placo", functools.partial(run_placo, steps, path)))
        rows = []
        for label, runner in runners:
            print(f"running {label} ({steps} steps) ...", file=sys.stderr, flush=True)
            rows.append(summary(runner(), move_starts))
    moves = sum(1 for t in move_starts if round(t / benchmark.DT) < steps)
    print(
        f"benchmark task: {steps} steps, dt {benchmark.DT} s, {moves} moves; settle = steps from a "
        f"move's start until ‖p_object − p_ref‖ ≤ {benchmark.TOLERANCE:g} m for good "
        f"(benchmark SETTLE_STEPS = {benchmark.SETTLE_STEPS})"
    )
    columns = [("peer", "<14"), ("steps", ">6"), ("median µs", ">11"), ("p90 µs", ">9"),
               ("closure m", ">11"), ("closure rad", ">12"), ("limit viol", ">11"),
               ("obj err max", ">12"), ("settle min/max", ">22"), ("  status", "")]  # fmt: skip
    table = []
    for r in rows:
        settle = f"{_fmt(r['settle_min'])}/{_fmt(r['settle_max'])}"
        if r["unsettled"]:
            settle += f" ({r['unsettled']} never)"
        table.append([
            str(r["name"]), str(r["steps"]), f"{r['median_us']:.1f}", f"{r['p90_us']:.1f}",
            f"{r['closure_position_max']:.2e}", f"{r['closure_rotation_max']:.2e}",
            f"{r['limit_violation_max']:.2e}", f"{r['object_error_max']:.2e}", settle,
            f"  {r['status']}",
        ])  # fmt: skip
    print_table(columns, table)
    for r in rows:
        print(f"settle steps per move, {r['name']}: {r['settle']}")
    print(
        f"pink: Tikhonov damping {PINK_DAMPING:g} for every backend, qpsolvers' default backend "
        f"settings; pink/osqp*: osqp with {OSQP_TIGHT}"
    )
    return 0


def _fmt(value: object) -> str:
    return "-" if value is None else str(value)


if __name__ == "__main__":
    raise SystemExit(main())
