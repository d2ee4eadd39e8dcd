"""The compiled control step (qpctrl._step) against the Python step, the reference.

Each comparison runs one controller and, at every step, both implementations from the same state:
the compiled step, then the Python step after the controller's and the closure's state are put back
as they were (the drift estimate, the last q̇, the last q), on the same QP arrays; each keeps its own
daqp warm start, as each would alone. The next step starts from the Python step's q. So every
step's q̇ is compared from one state, whatever the rounding did to the trajectory before.

They agree to the bit: the compiled step runs pinocchio's own algorithms (its library), numpy's own
BLAS calls for the sums numpy makes (OpenBLAS's syrk, gemm, gemv, dot, called as numpy calls them)
and the daqp wheel's own solver functions. Without those (another numpy or daqp build) it sums in
loops and solves with its own build of daqp: the same to rounding (1e-11 on these scenarios, where
the damping λ = 1e-6 alone holds some directions), and ``test_bitwise_parts_are_found`` says so.
"""

from __future__ import annotations

from collections import Counter
from typing import Any, cast

import numpy as np
import pinocchio as pin
import pytest

import qpctrl.scenarios.benchmark as benchmark
from qpctrl.constraints import (
    JointPositionLimits,
    LinkHalfSpace,
    LoopClosure,
    SingularityBarrier,
    VelocityLimits,
)
from qpctrl.control import Controller, compiled
from qpctrl.errors import InfeasibleError
from qpctrl.kinematics import ClosedChain, LinkPoint, ObjectFrame
from qpctrl.models import Robot
from qpctrl.priority import Priority
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.runner import build_controller, build_robot, build_task
from qpctrl.tasks import (
    DampingTask,
    JointLimitCriterion,
    LinkOrientationTask,
    LinkPointTask,
    ObjectPointTask,
    ObjectPoseTask,
    PostureTask,
)

#: q̇ and q from both implementations, the same bits (see the module docstring)
EXACT = compiled.numpy_blas() is not None and compiled.daqp_functions() is not None
TOL = 0.0 if EXACT else 1e-11

pytestmark = pytest.mark.skipif(not compiled.available(), reason="qpctrl._step is not built")

#: every shipped kinematic scenario, and whether it runs compiled (the one that does not: a term
#: without a compiled counterpart, named)
SCENARIOS = {
    "benchmark": "",
    "fast_move": "",
    "joint_limit_optimisation": "",
    "limb_singularity": "",
    "passive_grasp_6dof": "",
    "point_on_plane": "",
    "point_on_plane_tilting": "",
    "point_to_point": "",
    "point_to_point_limits": "",
    "talos_lift": "",
}


class CoreProxy:
    """Stands for the compiled core: what it does not define is the core's (its attributes too)."""

    core: Any

    def __getattr__(self, name: str) -> Any:
        return getattr(self.core, name)

    def __setattr__(self, name: str, value: Any) -> None:  # the core's (its parameters)
        if name in self.__dict__ or name in ("core", "codes", "calls"):
            object.__setattr__(self, name, value)
        else:
            setattr(self.core, name, value)


class Recorder(CoreProxy):
    """Stands for the compiled core and records where each step handed back (0: nowhere)."""

    def __init__(self, core: Any) -> None:
        self.core = core
        self.codes: Counter[str] = Counter()

    def run(self, *args: Any) -> Any:
        out = self.core.run(*args)
        self.codes[str(out) if isinstance(out, int) else "0"] += 1
        return out

    def fast(self, *args: Any) -> Any:
        out = self.core.fast(*args)
        if out is not None:
            self.codes[str(out) if isinstance(out, int) else "0"] += 1
        return out

    def resolve(self, *args: Any) -> int:
        code = int(self.core.resolve(*args))
        self.codes[f"2->{code}"] += 1
        return code


def both(c: Controller, q: np.ndarray, codes: Counter[str]) -> tuple[Any, Any]:
    """One step of each implementation from the same state: (compiled result, Python result)."""
    closure = c.closure
    assert closure is not None
    state = (closure._predicted.copy(), closure._last_qdot.copy(), closure._q_next, c._last_q,
             c._inside, c._progress.copy(), c._progress_qdot.copy())  # fmt: skip
    if c._plan is not None and not isinstance(c._plan.core, Recorder):
        recorder = Recorder(c._plan.core)  # (a plan made by this step: from the next one on)
        c._plan.core, c._plan.fast = recorder, recorder.fast
    compiled_result = c.step(q)
    plan = c._plan
    if plan is not None and isinstance(plan.core, Recorder):
        codes.update(plan.core.codes)
        plan.core.codes.clear()
    if compiled_result.implementation != "compiled":
        return compiled_result, compiled_result
    closure._predicted[:] = state[0]
    closure._last_qdot[:] = state[1]
    closure._q_next, c._last_q, c._inside = state[2], state[3], state[4]
    compiled_progress = c._progress.copy(), c._progress_qdot.copy()
    c._progress[:], c._progress_qdot[:] = state[5], state[6]  # (the adaptive damping's)
    # each implementation keeps its own fast-step projections (their solvers' warm starts)
    assembly, own = c.assembly, c._projections
    saved = getattr(c, "python_projections", None)
    c._projections = saved[1] if saved is not None and saved[0] is assembly else {}
    implementation, c.implementation, c._plan = c.implementation, "python", None
    try:
        python_result = c.step(q)
    finally:
        c.implementation = implementation
        c.python_projections = (c.assembly, c._projections)  # type: ignore[attr-defined]
        if c.assembly is assembly:
            c._plan, c._projections = plan, own
        elif c.assembly is not None:  # the Python step re-laid the QP out (a conflict's end)
            c._plan, _ = compiled.plan(c, c.assembly)
    assert python_result.implementation == "python"
    # the soft tasks' adaptive damping (ν, the progress measured, the q̇ kept) the same bits, with
    # numpy's BLAS (its loops otherwise: ν and the tag the same, the sums to rounding)
    if compiled.numpy_blas() is not None:
        assert np.array_equal(c._progress, compiled_progress[0]), (c._progress, compiled_progress)
        assert np.array_equal(c._progress_qdot, compiled_progress[1])
    else:
        assert np.array_equal(c._progress[3:5], compiled_progress[0][3:5])
        np.testing.assert_allclose(c._progress[[0, 5]], compiled_progress[0][[0, 5]], rtol=1e-9)
        np.testing.assert_allclose(c._progress_qdot, compiled_progress[1], rtol=0, atol=1e-11)
    return compiled_result, python_result


def compare_scenario(name: str) -> tuple[float, Counter[str], Counter[str]]:
    scenario = scenario_spec.load(name)
    robot, q = build_robot(scenario)
    task, set_target, _ = build_task(scenario, robot)
    c = build_controller(scenario, robot, task)
    dt = scenario.controller.dt
    worst = 0.0
    implementations: Counter[str] = Counter()
    codes: Counter[str] = Counter()
    for k in range(scenario.steps):
        set_target(k * dt)
        rc, rp = both(c, q, codes)
        implementations[rc.implementation] += 1
        worst = max(worst, float(np.abs(rc.qdot - rp.qdot).max()), float(np.abs(rc.q - rp.q).max()))
        assert rc.status == rp.status
        assert rc.violation == 0.0  # no position or velocity limit exceeded
        q = rp.q
    return worst, implementations, codes


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_shipped_scenario_gives_the_python_steps_qdot(name: str) -> None:
    worst, implementations, codes = compare_scenario(name)
    if SCENARIOS[name]:
        assert implementations == Counter({"python": implementations.total()})
        scenario = scenario_spec.load(name)
        robot, _ = build_robot(scenario)
        task, _, _ = build_task(scenario, robot)
        assert compiled.unsupported(build_controller(scenario, robot, task)) == SCENARIOS[name]
        return
    assert implementations["compiled"] == implementations.total()
    assert worst <= TOL, worst
    if name == "fast_move":  # the closure's drift model and the projection of fast steps
        assert codes["2"] > 0 and codes["2->3"] == codes["2"]


def test_bitwise_parts_are_found() -> None:
    """Here (numpy's and daqp's wheels) the compiled step finds numpy's BLAS and daqp's functions."""
    blas, solver = compiled.numpy_blas(), compiled.daqp_functions()
    assert blas is not None and len(blas) == 5 and all(blas)  # dsyrk, dgemv, ddot, dgemm, dgesdd
    assert solver is not None and len(solver) == len(compiled.DAQP_FUNCTIONS) and all(solver)


def test_kinematics_match_pinocchio() -> None:
    """The compiled step's frame placements and LOCAL_WORLD_ALIGNED Jacobians (pinocchio's library
    on the model rebuilt there) are pinocchio's Python ones, to the bit, at random configurations of
    the NAO and of TALOS (revolute joints about x, y and z)."""
    rng = np.random.default_rng(3)
    for name in ("benchmark", "talos_lift"):
        scenario = scenario_spec.load(name)
        robot, q0 = build_robot(scenario)
        task, _, _ = build_task(scenario, robot)
        c = build_controller(scenario, robot, task)
        c.step(q0)
        plan = c._plan
        assert plan is not None
        ids = [c.chain.frame_a, c.chain.frame_b, *(task.obj._frames or ())]  # type: ignore[attr-defined]
        data = robot.model.createData()
        for _ in range(20):
            q = rng.uniform(robot.lower, robot.upper)
            pin.computeJointJacobians(robot.model, data, q)
            pin.updateFramePlacements(robot.model, data)
            for k, fid in enumerate(ids):
                R, p, J = plan.core.kinematics(q, k)
                assert np.array_equal(np.reshape(R, (3, 3)), data.oMf[fid].rotation)
                assert np.array_equal(np.asarray(p), data.oMf[fid].translation)
                J_pin = pin.getFrameJacobian(robot.model, data, fid, pin.LOCAL_WORLD_ALIGNED)
                assert np.array_equal(np.reshape(J, J_pin.shape), J_pin)


def _random_episode(
    seed: int, hard: bool, steps: int = 150
) -> tuple[list[tuple[float, bool]], Counter[str], int]:
    """Random targets on the NAO (within reach and up to 0.15 m beyond, 2 to 40 steps each), an
    object point task (hard: on_conflict soften) or a pose task, the default limits. Returns each
    compared step's (|Δq̇|, whether both took as many solver iterations), the hand-backs and the
    steps a conflict ran in Python."""
    rng = np.random.default_rng(seed)
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    obj = ObjectFrame(robot)
    if seed % 3 == 2:
        task: Any = ObjectPoseTask(obj, priority="hard" if hard else "soft")
    else:
        task = ObjectPointTask(obj, priority="hard" if hard else "soft")
    c = Controller(robot, [task], dt=0.01, on_conflict="soften")
    codes: Counter[str] = Counter()
    steps_compared: list[tuple[float, bool]] = []
    python_steps = 0
    k = 0
    while k < steps:
        p0 = benchmark.object_point(robot, q)
        goal = p0 + rng.normal(size=3) * rng.uniform(0.01, 0.15)
        if isinstance(task, ObjectPoseTask):
            turn = pin.exp3(rng.normal(size=3) * 0.2)
            task.set_target(pin.SE3(turn @ obj.rotation, goal))
        else:
            task.set_target(goal)
        for _ in range(int(rng.integers(2, 40))):
            try:
                rc, rp = both(c, q, codes)
            except InfeasibleError:
                return steps_compared, codes, python_steps
            python_steps += rc.implementation == "python"
            d = float(np.abs(rc.qdot - rp.qdot).max())
            steps_compared.append((d, rc.iterations == rp.iterations))
            assert rc.status == rp.status
            q = rp.q
            k += 1
    return steps_compared, codes, python_steps


@pytest.mark.parametrize("hard", [False, True], ids=["soft", "hard"])
def test_random_episodes_give_the_python_steps_qdot(hard: bool) -> None:
    """Random episodes, every hand-back exercised: the closure's drift model and the projection
    (q̇ jumps), failed solves softened in Python (hard targets out of reach). (Without the bitwise
    parts, daqp's active-set path from two fills equal to 1e-16 may differ on a rare step, seen by
    the iteration counts; daqp calls a point within its primal tolerance, 1e-6, solved.)"""
    steps: list[tuple[float, bool]] = []
    codes: Counter[str] = Counter()
    python_steps = 0
    for seed in range(6):
        s, c, p = _random_episode(seed + (100 if hard else 0), hard)
        steps += s
        codes.update(c)
        python_steps += p
    off = [(d, same) for d, same in steps if d > TOL]
    if EXACT:
        assert not off, off
    else:
        assert len(off) <= 0.005 * len(steps), off
        assert all(d <= 1e-6 and not same for d, same in off), off
    assert codes["0"] > 0 and codes["2"] > 0 and codes["2->3"] > 0
    if not hard:
        assert python_steps == 0
    if hard:  # conflicts, softened in Python (the step that made a plan is not counted)
        assert python_steps > 0


def test_implementation_choice() -> None:
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    assert Controller(robot, [task]).step(q).implementation == "compiled"
    assert Controller(robot, [task], implementation="python").step(q).implementation == "python"
    osqp = Controller(robot, [task], solver="osqp")
    assert osqp.step(q).implementation == "python"
    assert osqp.python_reason == "solver 'osqp' (compiled: 'daqp-direct' only)"
    with pytest.raises(ValueError, match="implementation: 'compiled' cannot run this controller: "
                       "solver 'osqp'"):  # fmt: skip
        Controller(robot, [task], solver="osqp", implementation="compiled")

    class Custom(ObjectPointTask):  # a task of one's own: the Python step
        pass

    custom = Custom(ObjectFrame(robot), name="mine")
    with pytest.raises(ValueError, match=r"task 'mine' \(Custom\) has no compiled counterpart"):
        Controller(robot, [custom], implementation="compiled")
    mine = Controller(robot, [custom])
    assert mine.step(q).implementation == "python"  # custom tasks keep working
    assert mine.python_reason == "task 'mine' (Custom) has no compiled counterpart"
    ctrl = Controller(robot, [task], implementation="compiled")
    with pytest.raises(ValueError, match="'compiled' cannot run this controller: solver 'osqp'"):
        ctrl.set_solver("osqp")
    assert ctrl.solver_name == "daqp-direct"
    with pytest.raises(
        ValueError, match="implementation: expected 'auto' or 'compiled' or 'python', got 'fast'"
    ):
        Controller(robot, [task], implementation="fast")


class Spy(CoreProxy):
    """Stands for the compiled core and counts which entry each step took: ``fast`` (the whole
    usual step in one call) or ``run`` (after Controller.step's own checks)."""

    def __init__(self, core: Any) -> None:
        self.core = core
        self.calls: Counter[str] = Counter()

    def fast(self, *args: Any) -> Any:
        out = self.core.fast(*args)
        self.calls["fast" if out is not None else "declined"] += 1
        return out

    def run(self, *args: Any) -> Any:
        self.calls["run"] += 1
        return self.core.run(*args)


def test_the_one_call_step_declines_what_the_python_checks_must_see() -> None:
    """Controller.step's usual case (q the last step's q, dt its own or a positive float) runs in
    one call; a q of the caller's, a dt of another type or a bad one and a changed setting go
    through Controller.step's own checks (a bad dt or q named in the error), with the same q̇
    as the one-call step from the same state."""
    robot = benchmark.robot()
    q0 = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    c = Controller(robot, [task], implementation="compiled")
    task.set_target(benchmark.object_point(robot, q0) + np.array([0.03, 0.0, 0.0]))
    q = c.step(q0).q
    assert c._plan is not None
    spy = Spy(c._plan.core)
    c._plan.core, c._plan.fast = spy, spy.fast
    q = c.step(q).q
    q = c.step(q, 0.01).q
    assert spy.calls == Counter({"fast": 2})
    q = c.step(q.copy()).q  # a q of the caller's: checked in Python
    q = c.step(q, np.float64(0.01)).q  # not a float itself: PERIOD checks it
    assert spy.calls["run"] == 2 and spy.calls["declined"] == 2
    with pytest.raises(ValueError, match="dt"):
        c.step(q, -0.01)
    frozen = q.copy()
    frozen.setflags(write=False)  # a read-only q of the caller's: read, never written
    assert c.step(frozen).implementation == "compiled"
    q = c.last.q  # type: ignore[union-attr]
    bad = q.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="q"):
        c.step(bad)
    task.configure(gain=0.5)
    before = spy.calls["run"]
    q = c.step(q).q  # a setting changed (a compiled step reads it again)
    assert spy.calls["run"] == before + 1 and c._plan.parameters == spy.parameters
    assert spy.calls["fast"] == 2
    q = c.step(q).q
    assert spy.calls["fast"] == 3
    # the same q̇ from one state by either entry
    state = (c.closure._predicted.copy(), c.closure._last_qdot.copy(), c.closure._q_next,  # type: ignore[union-attr]
             c._last_q, c._inside)  # fmt: skip
    one = c.step(q)
    c.closure._predicted[:], c.closure._last_qdot[:] = state[0], state[1]  # type: ignore[union-attr]
    c.closure._q_next, c._last_q, c._inside = state[2], state[3], state[4]  # type: ignore[union-attr]
    other = c._compiled_step(c._plan, q, c.dt, 0.0)
    assert spy.calls["fast"] == 4 and np.array_equal(one.qdot, other.qdot)


def test_the_vectorcall_entry_is_the_bound_method() -> None:
    """``Plan.fast`` (CompiledStep.fast through CPython's vectorcall, the usual step's call) gives
    the bound method's result from the same state, field for field; its results are StepResults with
    every slot set (written in place when the class allows it); it refuses a wrong number of
    arguments, passes an error raised inside on, and keeps the core alive on its own."""
    import gc

    from qpctrl.control.result import StepResult

    robot = benchmark.robot()
    q0 = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    c = Controller(robot, [task], implementation="compiled")
    task.set_target(benchmark.object_point(robot, q0) + np.array([0.03, 0.0, 0.0]))
    q = q0
    for _ in range(30):  # past the first steps, which hand back to refine the drift model
        q = c.step(q).q
    plan = c._plan
    assert plan is not None and plan.core.writes_slots
    closure = c.closure
    assert closure is not None
    state = (closure._predicted.copy(), closure._last_qdot.copy(), closure._q_next, c._last_q,
             c._inside, c._progress.copy(), c._progress_qdot.copy())  # fmt: skip
    from qpctrl.priority import Prioritised

    counters = (Prioritised.revision, Prioritised.parameters)
    by_entry = plan.fast(q, None, *counters)
    assert c._last_q is by_entry.q and c.last is by_entry and c._chain_q is q
    closure._predicted[:], closure._last_qdot[:] = state[0], state[1]
    closure._q_next, c._last_q, c._inside = state[2], state[3], state[4]
    c._progress[:], c._progress_qdot[:] = state[5], state[6]  # (the adaptive damping's)
    by_method = plan.core.fast(q, None, *counters)
    assert type(by_entry) is StepResult and type(by_method) is StepResult
    for name in StepResult.__slots__:  # every slot set, and the same
        a, b = getattr(by_entry, name), getattr(by_method, name)
        if name in ("step_time", "solve_time"):  # (times: each its own)
            assert 0.0 < a < 1.0 and 0.0 < b < 1.0
        elif isinstance(a, np.ndarray):
            assert np.array_equal(a, b), name
        else:
            assert a == b if name != "_record" else a is b, name
    assert by_entry.closure_position_error == by_method.closure_position_error
    with pytest.raises(TypeError, match="takes 4 arguments, got 2"):
        plan.fast(q, None)
    q1 = c._last_q
    assert q1 is not None and q1 is by_method.q
    # counters that are not the layout's (or not ints): declined, for Controller.step's checks
    assert plan.fast(q1, None, float(counters[0]), counters[1]) is None
    assert plan.fast(q1, None, counters[0] + 1, counters[1]) is None
    assert plan.fast(q1, None, counters[0], counters[1] + 1) is None
    assert plan.fast(q1, None, counters[0], 2**70) is None
    assert c.last is by_method  # (nothing written by a declined call)
    # a result class with an __init__ of its own: called, its fields set through their slots'
    # descriptors
    import time

    from qpctrl.control.compiled import DAQP_STATUS, result_fields

    class Traced(StepResult):
        def __init__(self) -> None:
            self.made = True

    assembly = c.assembly
    assert assembly is not None
    step = compiled._step
    assert step is not None
    bound = step.Binding(result=Traced, fields=result_fields(Traced), record=assembly.record,
                         arena=assembly.qp.arena, memory=closure.memory, clock=time.perf_counter,
                         solver=c.solver_name, solved=DAQP_STATUS[1],
                         soft_violated=DAQP_STATUS[2], state=c._state,
                         box_dt=assembly.box_dt)  # fmt: skip
    plan.core.bind(bound)
    assert not plan.core.writes_slots
    closure._predicted[:], closure._last_qdot[:] = state[0], state[1]
    closure._q_next, c._last_q, c._inside = state[2], state[3], state[4]
    c._progress[:], c._progress_qdot[:] = state[5], state[6]  # (the adaptive damping's)
    traced = plan.fast(q, None, *counters)
    assert type(traced) is Traced and traced.made
    assert np.array_equal(traced.qdot, by_method.qdot) and traced.status == by_method.status
    bound.result = StepResult
    plan.core.bind(bound)
    assert plan.core.writes_slots
    entry = plan.fast
    del plan
    c._plan = None
    c._layouts.clear()
    gc.collect()
    # not the controller's last q: declined, the core alive
    assert entry(q.copy(), None, *counters) is None


def test_a_gain_changed_between_steps_is_the_compiled_steps_too() -> None:
    """configure(gain=...) and the closure's settings, changed mid-run, reach the compiled step."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(benchmark.object_point(robot, q) + np.array([0.0, 0.02, 0.01]))
    closure = LoopClosure(robot)
    c = Controller(robot, [task], [closure, JointPositionLimits(robot), VelocityLimits(robot)])
    codes: Counter[str] = Counter()
    for k in range(60):
        if k == 20:
            task.configure(gain=0.3)
        if k == 40:
            closure.gain = 0.5
            closure.drift_compensation = False
        rc, rp = both(c, q, codes)
        assert rc.implementation == "compiled"
        assert np.abs(rc.qdot - rp.qdot).max() <= TOL
        if k == 20:  # a different gain: a different step than the old gain's
            assert c._plan is not None and c._plan.terms[0].gain == 1.0
        q = rp.q


def test_the_python_chain_follows_a_compiled_run() -> None:
    """After compiled steps the controller's chain is at the last step's start when read."""
    robot: Robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(benchmark.object_point(robot, q) + 0.01)
    c = Controller(robot, [task])
    for _ in range(5):
        res = c.step(q)
        q = res.q
    assert res.implementation == "compiled"
    assert np.array_equal(c.chain.q, res.start)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, res.start)
    assert np.abs(c.chain.p_A - data.oMf[c.chain.frame_a].translation).max() <= 1e-15
    assert "loop_closure" in c.dump_status(file=None)


@pytest.mark.parametrize(
    "name", ["benchmark", "passive_grasp_6dof", "point_on_plane_tilting", "limb_singularity"]
)
def test_without_numpys_blas_and_daqps_functions_it_agrees_to_rounding(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Where numpy's BLAS or daqp's functions are not found, the compiled step sums in loops and
    solves with its own build of daqp's sources (and the barrier's σ_min with Eigen's SVD): the
    same q̇ to 1e-11 on these scenarios (the damping alone holds some directions there, cond(H)
    ~1e6)."""
    monkeypatch.setattr(compiled, "numpy_blas", lambda: None)
    monkeypatch.setattr(compiled, "daqp_functions", lambda: None)
    worst, implementations, _ = compare_scenario(name)
    assert implementations["compiled"] == implementations.total()
    assert 0.0 < worst <= 1e-11, worst  # not the same bits, the same to rounding


def _elbow() -> tuple[Robot, np.ndarray, LinkPoint, float]:
    """The benchmark's robot, its start q, a point on the right elbow and its height there."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    elbow = LinkPoint(robot, "RElbow", (0.02, 0.0, 0.0))
    start = ClosedChain(robot)
    start.update(q)
    elbow.update(start)
    return robot, q, elbow, float(elbow.position[2])


def test_joint_and_link_terms_give_the_python_steps_qdot() -> None:
    """The posture, damping and link-point tasks and a hard half-space on the right elbow, beside
    the object point, over random targets (the elbow's target held where it starts, seeded at the
    first fill as the Python task does; the half-space active on some steps)."""
    robot, q, elbow, height = _elbow()
    floor = height - 0.004  # 4 mm below the elbow: the object's moves reach it
    point = ObjectPointTask(ObjectFrame(robot))
    hold = LinkPointTask(elbow, weight=1e-3)  # no target: it holds where it is first used
    tasks = [
        point,
        PostureTask(robot, np.array([0.3]), joints=["LElbowRoll"], weight=1e-2),
        DampingTask(robot, weight=1e-5),
        hold,
    ]
    half_space = LinkHalfSpace(elbow, np.array([0.0, 0.0, 1.0]), floor, gain=0.5)
    constraints = [
        LoopClosure(robot),
        JointPositionLimits(robot),
        VelocityLimits(robot),
        half_space,
    ]
    c = Controller(robot, tasks, constraints, on_conflict="soften")
    rng = np.random.default_rng(7)
    codes: Counter[str] = Counter()
    worst, active, k = 0.0, 0, 0
    for _ in range(12):
        point.set_target(benchmark.object_point(robot, q) + rng.normal(size=3) * 0.05)
        if k == 60:
            half_space.offset -= 0.002  # a setting changed between steps
        for _ in range(int(rng.integers(5, 25))):
            rc, rp = both(c, q, codes)
            assert rc.implementation == "compiled", c.python_reason
            worst = max(worst, float(np.abs(rc.qdot - rp.qdot).max()))
            active += half_space.name in rc.active
            q, k = rp.q, k + 1
    assert worst <= TOL, worst
    assert hold._has_target
    assert active > 0  # the half-space's row bound some steps


def test_the_singularity_barrier_gives_the_python_steps_rows_and_qdot() -> None:
    """Both arms' barriers, binding (the threshold just below σ_min at the start, the object pushed
    towards the arms' stretch), over random targets: the compiled step's q̇ is the Python step's to
    the bit, its σ_min is pinocchio's Jacobians' through numpy (1e-12), its rows' gradient central
    differences of σ_min (1e-5), and a threshold changed between steps is read again."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    probe = SingularityBarrier(robot)
    start = float(probe.measures(q).min())
    barrier = SingularityBarrier(robot, threshold=start - 0.002, gain=0.5)
    point = ObjectPointTask(ObjectFrame(robot))
    constraints = [LoopClosure(robot), JointPositionLimits(robot), VelocityLimits(robot), barrier]
    c = Controller(robot, [point], constraints, on_conflict="soften")
    rng = np.random.default_rng(11)
    codes: Counter[str] = Counter()
    worst, active, k = 0.0, 0, 0
    for _ in range(10):
        push = np.array([0.0, 0.0, -0.08]) + rng.normal(size=3) * 0.03
        point.set_target(benchmark.object_point(robot, q) + push)
        if k == 40:
            barrier.threshold -= 0.004  # a setting changed between steps
        for _ in range(int(rng.integers(5, 15))):
            before = q.copy()
            rc, rp = both(c, q, codes)
            assert rc.implementation == "compiled", c.python_reason
            worst = max(worst, float(np.abs(rc.qdot - rp.qdot).max()))
            active += barrier.name in rc.active
            q, k = rp.q, k + 1
        # the compiled step's own rows, at the last q: σ_min and its gradient
        last = c.step(before)
        assert last.implementation == "compiled"
        sigma = barrier.sigma.copy()
        assert np.abs(sigma - barrier.measures(before)).max() <= 1e-12
        h = 1e-6
        fd = np.zeros_like(barrier._gradient)
        for i in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[i] = h
            fd[:, i] = (barrier.measures(before + dq) - barrier.measures(before - dq)) / (2 * h)
        assert np.abs(barrier._gradient - fd).max() <= 1e-5
        q = last.q
    assert worst <= TOL, worst
    assert active > 0  # the barrier bound some steps


@pytest.mark.parametrize("priority", ["soft", "hard"])
def test_soft_rows_with_their_slack_give_the_python_steps_qdot(priority: Priority) -> None:
    """A soft half-space under the right elbow (its slack variable a column of the QP) beside a
    soft singularity barrier on both arms (or both hard): over random targets that push the elbow
    through the half-space, the compiled step's q̇ is the Python step's to the bit; the soft rows
    give way (a slack > 0 on some steps) where the hard ones hold."""
    robot, q, elbow, height = _elbow()
    floor = height - 0.002
    probe = SingularityBarrier(robot)
    sigma0 = float(probe.measures(q).min())
    half_space = LinkHalfSpace(elbow, np.array([0.0, 0.0, 1.0]), floor, gain=0.5,
                               priority=priority, weight=1e2)  # fmt: skip
    barrier = SingularityBarrier(robot, threshold=sigma0 - 0.002, gain=0.5, priority=priority,
                                 weight=1e2)  # fmt: skip
    point = ObjectPointTask(ObjectFrame(robot))
    constraints = [LoopClosure(robot), JointPositionLimits(robot), VelocityLimits(robot),
                   half_space, barrier]  # fmt: skip
    c = Controller(robot, [point], constraints, on_conflict="soften")
    rng = np.random.default_rng(5)
    codes: Counter[str] = Counter()
    worst, slack, below = 0.0, 0.0, 0.0
    for _ in range(10):
        point.set_target(benchmark.object_point(robot, q) + np.array([0.0, 0.0, -0.06])
                         + rng.normal(size=3) * 0.03)  # fmt: skip
        for _ in range(int(rng.integers(5, 15))):
            rc, rp = both(c, q, codes)
            assert rc.implementation == "compiled", c.python_reason
            worst = max(worst, float(np.abs(rc.qdot - rp.qdot).max()))
            assert c.assembly is not None
            if c.assembly.slack:
                slack = max(slack, float(np.abs(c._plan.core.x[robot.nq :]).max()))  # type: ignore[union-attr]
            q = rp.q
            chain = ClosedChain(robot)
            chain.update(q)
            elbow.update(chain)
            below = max(below, floor - float(elbow.position[2]))
    assert worst <= TOL, worst
    if priority == "soft":
        assert c.assembly is not None and c.assembly.slack == 3
        assert slack > 0.0  # the soft rows gave way on some steps
    else:
        assert c.assembly is not None and c.assembly.slack == 0
        assert below <= 1e-4  # the hard half-space holds (linearised over a step)


def test_settings_and_arrays_changed_between_steps_are_read_by_both_steps() -> None:
    """The joint-limit criterion's kind, zone and max_step, the joint limits' gain, targets and a
    link point's offset assigned anew (copied into the arrays the compiled step reads), a
    feed-forward velocity written in place: each changed mid-run, the compiled step's q̇ stays the
    Python step's to the bit, across a weight changed and back (a kept layout and plan)."""
    robot, q, elbow, _ = _elbow()
    point = ObjectPointTask(ObjectFrame(robot))
    criterion = JointLimitCriterion(robot, gain=0.5, weight=1e-3)
    posture = PostureTask(robot, np.array([0.3]), joints=["LElbowRoll"], weight=1e-2)
    hold = LinkPointTask(elbow, target=np.zeros(3), weight=1e-3)
    limits = JointPositionLimits(robot)
    c = Controller(robot, [point, criterion, posture, hold],
                   [LoopClosure(robot), limits, VelocityLimits(robot)])  # fmt: skip
    target = benchmark.object_point(robot, q)
    point.set_target(target + np.array([0.02, 0.01, -0.01]))
    hold.set_target(target)
    changes = {
        5: lambda: setattr(criterion, "zone", 0.45),
        10: lambda: setattr(criterion, "kind", "classic"),
        15: lambda: setattr(criterion, "max_step", 0.002),
        20: lambda: setattr(limits, "gain", 0.3),
        25: lambda: setattr(point, "target", target + np.array([-0.02, 0.0, 0.01])),
        30: lambda: setattr(posture, "target", np.array([0.1])),
        35: lambda: setattr(elbow, "offset", (0.0, 0.01, 0.0)),
        40: lambda: point.target_velocity.__setitem__(slice(None), (0.0, 0.0, 0.01)),
        45: lambda: point.configure(weight=2.0),
        47: lambda: point.configure(weight=1.0),  # the first layout, and its plan, again
        50: lambda: setattr(criterion, "zone", 0.3),
    }
    codes: Counter[str] = Counter()
    worst = 0.0
    for k in range(60):
        if k in changes:
            changes[k]()
        rc, rp = both(c, q, codes)
        assert rc.implementation == "compiled", c.python_reason
        worst = max(worst, float(np.abs(rc.qdot - rp.qdot).max()))
        q = rp.q
    assert worst <= TOL, worst
    assert len(c._layouts) == 2
    with pytest.raises(ValueError, match=r"joint_limit_criterion\.zone"):
        criterion.zone = 0.9
    with pytest.raises(ValueError, match=r"object_point\.target: expected"):
        point.target = np.array([np.nan, 0.0, 0.0])


def test_a_plan_that_cannot_be_made_leaves_the_python_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """A compiled plan that raises on a term's data: "auto" runs the Python step on the new layout
    (the reason named), "compiled" raises it; a q of None is refused naming q."""
    robot = benchmark.robot()
    q0 = benchmark.start_configuration(robot)
    tasks = [ObjectPointTask(ObjectFrame(robot)) for _ in range(2)]
    for t in tasks:
        t.set_target(benchmark.object_point(robot, q0) + np.array([0.02, 0.0, 0.0]))

    def refuse(*_: Any) -> Any:
        raise TypeError("an array the compiled step cannot read")

    c = Controller(robot, [tasks[0]])
    reference = Controller(robot, [tasks[1]], implementation="python")
    q, q_ref = c.step(q0).q, reference.step(q0).q
    monkeypatch.setattr(compiled, "Plan", refuse)
    for t in tasks:
        t.configure(weight=3.0)  # a new layout
    res, expected = c.step(q), reference.step(q_ref)
    assert res.implementation == "python" and np.abs(res.qdot).max() > 0.0
    assert c.python_reason.startswith("the compiled step could not read its terms (TypeError")
    assert np.abs(res.qdot - expected.qdot).max() <= 1e-12
    task = tasks[0]
    task.configure(weight=4.0)
    with pytest.raises(ValueError, match="implementation: 'compiled' cannot run this controller"):
        Controller(robot, [task], implementation="compiled").step(q)
    with pytest.raises(ValueError, match="q: expected shape"):
        Controller(robot, [task]).step(None)  # type: ignore[arg-type]


# -- the link orientation task: its record and its kernel (Step::fill_orientation) ---------------
def _orientation_episode(
    robot: Robot, q: np.ndarray, task: LinkOrientationTask, point: ObjectPointTask, seed: int,
    antipodes: bool = False,
) -> tuple[float, Counter[str], int]:  # fmt: skip
    """Random object targets (about 5 mm away) and orientation targets (turns of up to 0.2 rad
    from where the frame is, or of its axis for the alignment; with ``antipodes`` some just off the
    axis's opposite, and exactly opposite, where the alignment takes the turn's rows), each
    compiled step against the Python step from the same state. Returns the largest |Δq̇|, the
    hand-backs and the compiled steps."""
    rng = np.random.default_rng(seed)
    c = Controller(robot, [point, task], on_conflict="soften")
    codes: Counter[str] = Counter()
    worst, steps = 0.0, 0
    chain, probe = ClosedChain(robot), ObjectFrame(robot)  # (the controller's own untouched)
    for episode in range(8):
        chain.update(q)
        probe.update(chain)
        R = chain.data.oMf[task.frame_id].rotation.copy()
        point.set_target(probe.position + rng.normal(size=3) * 0.003)
        if task.link_axis is None:
            turn = rng.normal(size=3)
            task.set_target(pin.exp3(turn / np.linalg.norm(turn) * rng.uniform(0.0, 0.2)) @ R,
                            rng.normal(size=3) * 0.05)  # fmt: skip
        else:
            a = R @ task.link_axis
            if antipodes and episode % 4 == 1:  # just off the opposite: sin θ < ANTIPODE
                d = -a + np.cross(a, rng.normal(size=3)) * 2e-4
            elif antipodes and episode % 4 == 3:  # exactly opposite: u lost (sin θ < LOST_AXIS)
                d = -a
            else:
                turn = rng.normal(size=3)
                d = pin.exp3(turn / np.linalg.norm(turn) * rng.uniform(0.0, 0.2)) @ a
            task.set_target(d / np.linalg.norm(d), rng.normal(size=3) * 0.05)
        for _ in range(int(rng.integers(4, 16))):
            rc, rp = both(c, q, codes)
            if rc.implementation == "compiled":
                steps += 1
                worst = max(worst, float(np.abs(rc.qdot - rp.qdot).max()),
                            float(np.abs(rc.q - rp.q).max()))  # fmt: skip
            assert rc.status == rp.status
            q = rp.q
    return worst, codes, steps


def _talos() -> tuple[Robot, np.ndarray]:
    return build_robot(scenario_spec.load("talos_lift"))


ORIENTATION_CASES = {
    # (robot, frame, link axis (None: the whole orientation), its priority, the object point's)
    "nao_whole_hard": ("nao", "RWristYaw", None, "hard", "soft"),
    "nao_whole_soft": ("nao", "RWristYaw", None, "soft", "soft"),
    "nao_aligned_hard": ("nao", "RWristYaw", (0.0, 0.0, 1.0), "hard", "soft"),
    "nao_aligned_soft": ("nao", "RElbowRoll", (1.0, 0.0, 0.0), "soft", "hard"),
    "talos_whole_hard": ("talos", "arm_left_4_joint", None, "hard", "hard"),
    "talos_aligned_soft": ("talos", "gripper_left_base_link", (1.0, 0.0, 0.0), "soft", "hard"),
}


@pytest.mark.parametrize("case", sorted(ORIENTATION_CASES))
def test_the_link_orientation_task_gives_the_python_steps_qdot(case: str) -> None:
    """The link orientation task, whole and aligned, hard and soft, on the NAO's and TALOS's arms
    beside the object point (random targets, a feed-forward ω): the compiled step (its record
    from its module, its kernel in step.cpp) gives the Python step's q̇ and q to the bit, every
    step compiled (none handed to Python for want of a counterpart)."""
    name, frame, axis, priority, point_priority = ORIENTATION_CASES[case]
    if name == "nao":
        robot = benchmark.robot()
        q = benchmark.start_configuration(robot)
    else:
        robot, q = _talos()
    align = None if axis is None else (axis, None)
    task = LinkOrientationTask(robot, frame, align=align, priority=cast(Priority, priority),
                               weight=0.1, gain=0.1)  # fmt: skip
    point = ObjectPointTask(ObjectFrame(robot), priority=cast(Priority, point_priority))
    controller = Controller(robot, [point, task])
    assert compiled.unsupported(controller) == ""
    worst, codes, steps = _orientation_episode(robot, q, task, point, seed=len(case),
                                               antipodes=axis is not None and priority == "soft")  # fmt: skip
    assert steps > 40, (steps, codes)
    assert worst <= TOL, worst


def test_the_alignment_near_its_antipode_takes_the_turns_rows_compiled_too() -> None:
    """The alignment's three forms at one configuration, the compiled rows against the Python
    task's own fill (the exact Jacobian, the turn's rows within ANTIPODE of θ = π, u = b₁ at θ = π
    itself): error, J and v* the same bits."""
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    chain = ClosedChain(robot)
    chain.update(q)
    task = LinkOrientationTask(robot, "RWristYaw", align=((0.0, 0.0, 1.0), None), weight=1.0)
    point = ObjectPointTask(ObjectFrame(robot))
    a = chain.data.oMf[task.frame_id].rotation @ task.link_axis
    for d, form in ((pin.exp3(np.array([0.3, -0.2, 0.1])) @ a, "exact"),
                    (-a + np.cross(a, [1.0, 0.0, 0.0]) * 3e-4, "antipode"), (-a, "lost axis")):  # fmt: skip
        task.set_target(d / np.linalg.norm(d), np.array([0.01, -0.02, 0.03]))
        c = Controller(robot, [point, task], implementation="compiled")
        rc = c.step(q)
        assert rc.implementation == "compiled", c.python_reason
        J, v = np.zeros((2, robot.nq)), np.zeros(2)
        error = task.error.copy()
        task.fill(chain, c.dt, J, v)  # the Python rows, from the same q
        assembly = c.assembly
        assert assembly is not None
        ((Jc, vc),) = [(Jb, vb) for t, Jb, vb in assembly.soft if t is task]
        assert np.array_equal(error, task.error), form
        assert np.array_equal(Jc, J) and np.array_equal(vc, v), form


def test_the_records_are_typed_and_their_arrays_checked() -> None:
    """The handoff's records refuse a field of another type and an unknown field (TypeError), and
    the step refuses an array that is not a float64 one of the term's size, naming the record and
    the field (ValueError)."""
    step = compiled._step
    assert step is not None
    robot = benchmark.robot()
    q = benchmark.start_configuration(robot)
    c = Controller(robot, [ObjectPointTask(ObjectFrame(robot))], implementation="compiled")
    c.step(q)
    plan = c._plan
    assert plan is not None
    with pytest.raises(TypeError):
        step.ObjectPointTask(gain="fast")
    with pytest.raises(TypeError):
        step.PostureTask(index=[0.5])
    with pytest.raises(TypeError, match="ObjectPointTask\\(\\): unknown field 'targt'"):
        step.ObjectPointTask(targt=np.zeros(3))
    with pytest.raises(TypeError):
        step.CompiledStep({"nq": robot.nq})  # no dict: typed records
    for value, message in ((np.zeros(4), r"ObjectPointTask\.target: expected an array of 3, got 4"),
                           (np.zeros(3, dtype=np.float32),
                            r"ObjectPointTask\.target must be a 1-D float64 array")):  # fmt: skip
        terms = plan.records()
        terms[0].target = value
        with pytest.raises(ValueError, match=message):
            step.CompiledStep(plan.model, plan.layout, plan.ctx.object, plan.ctx.points, terms)
    terms = plan.records()  # the plan's own records make a step that gives its q̇
    core = step.CompiledStep(plan.model, plan.layout, plan.ctx.object, plan.ctx.points, terms)
    assert isinstance(core, step.CompiledStep)


def test_the_compiled_plan_names_no_term_class() -> None:
    """compiled.py imports no task or constraint and calls isinstance on no term class: every
    term hands itself over through its own ``compiled`` method; the C++ side takes no dict."""
    import ast
    from pathlib import Path

    source = Path(compiled.__file__).read_text()
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            assert node.module not in ("qpctrl.tasks", "qpctrl.constraints"), node.module
        if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "isinstance":
            kind = node.args[1]
            assert (isinstance(kind, ast.Name) and kind.id == "str") or (
                isinstance(kind, ast.Attribute) and getattr(kind.value, "id", "") == "_step"
            ), ast.unparse(node)
    cpp = (Path(__file__).resolve().parents[1] / "csrc" / "step.cpp").read_text()
    assert "const py::dict&" not in cpp and ".contains(" not in cpp


#: what reads a Python attribute or a dict entry by a name the C++ side spells (issue 29: it takes
#: typed records and the step state's fields): a private attribute, an interned name, the C API's
#: lookups by name, a type's dictionary, a dict taken as an argument
NAMED_READS = {
    r'attr\("_(?!_)': "a private attribute by name",
    r"PyUnicode_Intern": "an interned name",
    r"PyObject_(Get|Set|Has|Del)Attr": "an attribute by name (the C API)",
    r"_PyType_Lookup|PyObject_GenericGetAttr": "a type's attribute by name",
    r"PyDict_GetItem|PyDict_SetItem|py::dict&|\.cast<py::dict>": "a dict by key",
}


def named_reads(source: str) -> list[str]:
    """The lines of C++ ``source`` that read or write by name (see NAMED_READS), each with its
    number and why; comments are not code."""
    import re

    found = []
    for number, line in enumerate(source.splitlines(), 1):
        code = line.split("//", 1)[0]
        for pattern, why in NAMED_READS.items():
            if re.search(pattern, code):
                found.append(f"csrc/step.cpp:{number}: {why}: {line.strip()}")
    return found


def test_the_compiled_step_reads_no_attribute_by_name() -> None:
    """csrc/step.cpp reads and writes no Python attribute by a name of its own and no dict by key:
    the controller's state is a typed StepState, the closure's a ClosureMemory, the counters come
    as arguments, the result's slots as their descriptors (the failure names each line)."""
    from pathlib import Path

    # the check finds what it looks for (each kind of named read, and not in a comment)
    sample = '\n'.join([
        'py::object v = obj.attr("_last_q");',
        "PyObject* n = PyUnicode_InternFromString(\"dt\");",
        "PyObject_GetAttr(c, n_dt_.ptr());",
        "PyObject* d = _PyType_Lookup(type, name);",
        "void f(const py::dict& d);",
        '// obj.attr("_last_q") in a comment',
        'py::str(cls.attr("__name__"));',
    ])  # fmt: skip
    assert [line.split(":")[1] for line in named_reads(sample)] == ["1", "2", "3", "4", "5"]
    cpp = (Path(__file__).resolve().parents[1] / "csrc" / "step.cpp").read_text()
    found = named_reads(cpp)
    assert not found, "\n".join(found)


def test_the_step_state_is_typed_and_the_python_fallback_has_its_fields() -> None:
    """A controller's step state is a ``_step.StepState`` (typed fields, read and written in place
    by the compiled step): the controller's properties read it; the fallback used without the
    extension has the same fields with the same first values."""
    step = compiled._step
    assert step is not None
    robot = benchmark.robot()
    q0 = benchmark.start_configuration(robot)
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(benchmark.object_point(robot, q0) + np.array([0.02, 0.0, 0.0]))
    c = Controller(robot, [task], implementation="compiled")
    state = c._state
    assert type(state) is step.StepState
    fallback = compiled.PythonStepState()
    for name in compiled.PythonStepState.__slots__:
        assert hasattr(state, name), name
    fresh = step.StepState()
    assert {n: getattr(fresh, n) for n in fallback.__slots__} == {
        n: getattr(fallback, n) for n in fallback.__slots__
    }
    q = q0
    for _ in range(5):
        res = c.step(q)
        assert res.implementation == "compiled"
        assert state.last is res and c.last is res and c._last_q is res.q and state.last_q is res.q
        assert state.chain_q is None or state.chain_q is q
        q = res.q
    assert c._layout_key == state.layout_key >= 0 and state.solver_revision == c._solver_revision
    assert c.closure is not None and c.closure._q_next is res.q  # (its memory: the step's own)
    assert type(c.closure.memory) is step.ClosureMemory
    with pytest.raises(TypeError):
        state.inside = "yes"
    with pytest.raises(TypeError):
        state.layout_key = 1.5
    with pytest.raises(TypeError, match="unknown field 'last_qdot'"):
        step.StepState(last_qdot=None)
    with pytest.raises(ValueError, match=r"dt: .*got -0\.01"):
        c.dt = -0.01
    assert c.dt == 0.01 and state.period == 0.01


def test_a_new_period_reaches_the_one_call_step() -> None:
    """``controller.dt`` is the step state's period: a new one is the compiled step's dt (its base
    box made once in Python, Assembly.box_dt, then the one-call step), with the Python step's q̇
    to the bit, step for step."""
    robot = benchmark.robot()
    q0 = benchmark.start_configuration(robot)
    target = benchmark.object_point(robot, q0) + np.array([0.03, 0.01, 0.0])
    controllers = []
    for implementation in ("compiled", "python"):
        task = ObjectPointTask(ObjectFrame(robot))
        task.set_target(target)
        controllers.append(Controller(robot, [task], implementation=implementation))
    fast, slow = controllers
    qs = [q0, q0]
    spy = None
    for k in range(40):
        if k == 20:
            for c in controllers:
                c.dt = 0.005
        ra, rb = fast.step(qs[0]), slow.step(qs[1])
        assert ra.implementation == "compiled" and rb.implementation == "python"
        assert ra.dt == rb.dt == (0.01 if k < 20 else 0.005)
        assert np.abs(ra.qdot - rb.qdot).max() <= TOL
        qs = [ra.q, rb.q]
        if k == 10:
            assert fast._plan is not None
            spy = Spy(fast._plan.core)
            fast._plan.core, fast._plan.fast = spy, spy.fast
    assert spy is not None and fast.assembly is not None
    assert fast.assembly.box_dt[0] == 0.005
    # the one call at every step but the first of the new dt (its base box made in Python)
    assert spy.calls == Counter({"fast": 28, "declined": 1, "run": 1}), spy.calls


def test_without_the_extension_the_python_step_runs_on_its_own_state(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Without the extension (as when it is not built) a controller keeps its step state in Python
    (``PythonStepState``), says why it runs in Python, and steps as ``implementation="python"``."""
    robot = benchmark.robot()
    q0 = benchmark.start_configuration(robot)
    target = benchmark.object_point(robot, q0) + np.array([0.0, 0.03, 0.0])
    task = ObjectPointTask(ObjectFrame(robot))
    task.set_target(target)
    reference = Controller(robot, [task], implementation="python")
    monkeypatch.setattr(compiled, "_step", None)
    other = ObjectPointTask(ObjectFrame(robot))
    other.set_target(target)
    c = Controller(robot, [other])
    assert type(c._state) is compiled.PythonStepState
    qa = qb = q0
    for _ in range(10):
        ra, rb = c.step(qa), reference.step(qb)
        assert ra.implementation == "python" and np.array_equal(ra.qdot, rb.qdot)
        qa, qb = ra.q, rb.q
    assert c.python_reason.startswith("the extension qpctrl._step is not built")
    assert c.last is ra and c._last_q is ra.q and c._inside is True


def test_the_binding_is_checked_naming_its_field() -> None:
    """A Binding whose state, memory, result fields or base box's dt are not what the step reads
    is refused when bound, naming the field and what it holds."""
    import time

    from qpctrl.control.compiled import DAQP_STATUS, result_fields
    from qpctrl.control.result import StepResult

    step = compiled._step
    assert step is not None
    robot = benchmark.robot()
    c = Controller(robot, [ObjectPointTask(ObjectFrame(robot))], implementation="compiled")
    c.step(benchmark.start_configuration(robot))
    plan, assembly = c._plan, c.assembly
    assert plan is not None and assembly is not None and c.closure is not None

    def binding(**change: Any) -> Any:
        fields = dict(result=StepResult, fields=result_fields(StepResult), record=assembly.record,
                      arena=assembly.qp.arena, memory=c.closure.memory, clock=time.perf_counter,  # type: ignore[union-attr]
                      solver=c.solver_name, solved=DAQP_STATUS[1], soft_violated=DAQP_STATUS[2],
                      state=c._state, box_dt=assembly.box_dt)  # fmt: skip
        fields.update(change)
        return step.Binding(**fields)

    with pytest.raises(TypeError, match=r"Binding\.state: expected a _step\.StepState, got Contr"):
        plan.core.bind(binding(state=c))
    with pytest.raises(TypeError, match=r"Binding\.memory: expected a _step\.ClosureMemory, got"):
        plan.core.bind(binding(memory=compiled.PythonStepState()))
    with pytest.raises(ValueError, match=r"Binding\.fields: expected the 13 slots' descriptors"):
        plan.core.bind(binding(fields=result_fields(StepResult)[:12]))
    swapped = result_fields(StepResult)
    swapped[1] = StepResult.limit_margin  # a property, not a slot
    with pytest.raises(TypeError, match=r"Binding\.fields\[1\] \(the result's q\): expected a "
                                        r"writable __slots__ descriptor of StepResult, got property"):  # fmt: skip
        plan.core.bind(binding(fields=swapped))
    with pytest.raises(ValueError, match=r"Binding\.box_dt: expected an array of 1"):
        plan.core.bind(binding(box_dt=np.zeros(2)))
    with pytest.raises(ValueError, match="result: int has no field '_record'"):
        result_fields(int)
    plan.core.bind(binding())  # (the plan's own again: it steps)
    assert c.step(c.last.q).implementation == "compiled"  # type: ignore[union-attr]
