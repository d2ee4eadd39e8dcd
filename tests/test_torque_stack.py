"""The torque QP's stack (issue 29): the kinematic QP's tasks and constraints laid out by their own
priority and weight at acceleration level (:mod:`qpctrl.dynamics.torque`), against computations
of their own: a hard task's equality J q̈ + J̇ q̇ = a* with J̇ q̇ from pinocchio's classical
accelerations; two soft tasks' optimum, and a soft half-space's, as numpy's weighted least squares
over the closed chain's accelerations (the null space of J_c); a hard half-space in a dynamic
scenario's simulated run never crossed, the point's height recomputed by pinocchio; the terms
without an acceleration-level form refused by name; and the shipped single-task dynamic
scenarios' trajectories as they were before the stack (``tests/data/dynamic_before.npz``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import null_space

from qpctrl.constraints import (
    JointPositionLimits,
    LinkHalfSpace,
    LoopClosure,
    SingularityBarrier,
)
from qpctrl.dynamics import ClosedLoopDynamics
from qpctrl.dynamics.torque import ComputedTorque, TaskGains, TorqueQP
from qpctrl.errors import InfeasibleError
from qpctrl.kinematics import ClosedChain, LinkPoint
from qpctrl.models import Robot, load
from qpctrl.priority import Priority
from qpctrl.scenarios import dynamic, runner, spec
from qpctrl.scenarios.spec import ScenarioError
from qpctrl.tasks import (
    DampingTask,
    JointLimitCriterion,
    LinkPointTask,
    ObjectFrame,
    ObjectPointTask,
    PostureTask,
)

SCHEME = [0, 2, 5, 7]  # nao_t14's [q1 q3 q6 q8]: well conditioned near the grasp (test_torque_qp)
DT = 1e-3
STRONG = np.full(10, 100.0)  #: effort limits no step here reaches
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
BEFORE = Path(__file__).with_name("data") / "dynamic_before.npz"


@pytest.fixture(scope="module")
def nao() -> Robot:
    return load("nao_t14")


def _closed_state(
    robot: Robot, rng: np.random.Generator, speed: float
) -> tuple[np.ndarray, np.ndarray]:
    """A closed configuration near the grasp (Newton on the closure) and a closed velocity (in
    the null space of J_c) of norm ``speed``."""
    chain = ClosedChain(robot)
    q = robot.q_grasp + rng.normal(0.0, 0.03, robot.nq)
    e = np.zeros(6)
    for _ in range(30):
        chain.update(q)
        chain.closure_error_fast(e)
        if np.abs(e).max() < 1e-13:
            break
        q = q - np.linalg.pinv(chain.J_c) @ e
    chain.update(q)
    qd = null_space(chain.J_c) @ rng.normal(0.0, 1.0, robot.nq - 6)
    return q, speed * qd / np.linalg.norm(qd)


def _open(**kw: Any) -> dict[str, Any]:
    """Options that leave every bound inactive: the equalities and costs alone decide."""
    return dict(effort=STRONG, joint_limits=False, velocity_limits=False, dt=DT, **kw)


# -- a hard task: its equality at acceleration level ------------------------------------------------
@pytest.mark.parametrize("seed", range(3))
def test_a_hard_posture_holds_its_acceleration_equality(nao: Robot, seed: int) -> None:
    """One joint hard (the posture's PD: q̈_i = K_p (q*_i − q_i) − K_d q̇_i, J̇ = 0) beside the
    soft object point and a soft posture of every joint (13 rows on 4 degrees of freedom): q̈_i
    is that to 1e-9; the same joint soft gives another q̈_i."""
    rng = np.random.default_rng(seed)
    q, qd = _closed_state(nao, rng, 0.3)
    i = nao.joint_index("RElbowRoll")
    kp, kd = 50.0, 15.0
    target = q[i] + 0.05
    goal, rest_target = rng.normal(0.0, 0.005, 3), q + rng.normal(0.0, 0.05, nao.nq)

    def law(priority: Priority) -> TorqueQP:
        point = ObjectPointTask(ObjectFrame(nao))
        point.set_target(point.obj.initial.translation + goal)
        rest = PostureTask(nao, target=rest_target, weight=1e-2)
        posture = PostureTask(nao, target=np.array([target]), joints=["RElbowRoll"],
                              priority=priority, weight=1.0)  # fmt: skip
        gains = [TaskGains(100.0, 20.0), TaskGains(30.0, 10.0), TaskGains(kp, kd)]
        return TorqueQP(nao, [point, rest, posture], SCHEME, gains=gains, **_open())

    step = law("hard").step(q, qd)
    assert step.status == "solved"
    wanted = kp * (target - q[i]) - kd * qd[i]
    assert abs(step.qdd[i] - wanted) <= 1e-9 * max(1.0, abs(wanted)), (step.qdd[i], wanted)
    assert abs(law("soft").step(q, qd).qdd[i] - wanted) > 1e-3  # (the test can fail)


@pytest.mark.parametrize("seed", range(3))
def test_a_hard_link_point_holds_its_acceleration_equality(nao: Robot, seed: int) -> None:
    """The right wrist's point hard: J q̈ + J̇ q̇ = K_p (p* − p) − K_d J q̇ to 1e-9 m/s², with p, J
    and J̇ q̇ (the classical acceleration at q̈ = 0) from pinocchio's own algorithms; the torque
    QP takes J̇ q̇ by a forward difference of J along q̇, 1e-7 s."""
    rng = np.random.default_rng(10 + seed)
    q, qd = _closed_state(nao, rng, 0.3)
    kp, kd = 80.0, 18.0
    elbow = LinkPointTask(LinkPoint(nao, "RWristYaw"), priority="hard")
    model, data = nao.model, nao.model.createData()
    fid = model.getFrameId("RWristYaw")
    pin.forwardKinematics(model, data, q, qd, np.zeros(nao.nq))
    pin.updateFramePlacements(model, data)
    p = data.oMf[fid].translation.copy()
    jdot_qd = pin.getFrameClassicalAcceleration(model, data, fid, LWA).linear.copy()
    pin.computeJointJacobians(model, data, q)
    J = pin.getFrameJacobian(model, data, fid, LWA)[:3]
    target = p + rng.normal(0.0, 0.003, 3)
    elbow.set_target(target)
    point = ObjectPointTask(ObjectFrame(nao))
    ctrl = TorqueQP(nao, [point, elbow], SCHEME, gains=[TaskGains(100.0, 20.0), TaskGains(kp, kd)],
                    **_open())  # fmt: skip
    step = ctrl.step(q, qd)
    assert step.status == "solved"
    wanted = kp * (target - p) - kd * (J @ qd)
    got = J @ step.qdd + jdot_qd
    assert np.abs(got - wanted).max() <= 1e-9 * max(1.0, float(np.abs(wanted).max())), got - wanted
    assert np.abs(jdot_qd).max() > 1e-3  # (J̇ q̇ matters at this speed)


def test_hard_tasks_beyond_the_chains_freedom_are_refused_by_name(nao: Robot) -> None:
    """A hard posture of every joint (10 rows) on a closed chain of 4 degrees of freedom."""
    posture = PostureTask(nao, target=nao.q_grasp + 0.05, priority="hard")
    ctrl = TorqueQP(nao, [ObjectPointTask(ObjectFrame(nao)), posture], SCHEME, **_open())
    with pytest.raises(InfeasibleError, match=r"the hard tasks \['posture'\] cannot all hold") as e:
        ctrl.step(nao.q_grasp, np.zeros(nao.nq))
    assert e.value.conflicts == ["posture"]
    # softened on conflict: the step is the one of the posture soft, and says so
    kw = _open()
    soft = TorqueQP(nao, [ObjectPointTask(ObjectFrame(nao)), PostureTask(nao, target=nao.q_grasp
                    + 0.05)], SCHEME, **kw).step(nao.q_grasp, np.zeros(nao.nq))  # fmt: skip
    ctrl = TorqueQP(nao, [ObjectPointTask(ObjectFrame(nao)), posture], SCHEME, on_conflict="soften",
                    **kw)  # fmt: skip
    step = ctrl.step(nao.q_grasp, np.zeros(nao.nq))
    assert step.status == "softened: posture; solved"
    np.testing.assert_allclose(step.qdd, soft.qdd, rtol=0, atol=1e-12)  # (the sums' order)
    with pytest.raises(ValueError, match=r"on_conflict: expected 'raise' or 'soften'"):
        TorqueQP(nao, [posture], SCHEME, on_conflict="ignore")


# -- soft terms: the weights trade as a weighted least squares --------------------------------------
def _closed_accelerations(
    robot: Robot, q: np.ndarray, closure_kp: float
) -> tuple[np.ndarray, np.ndarray]:
    """At rest: q̈ = q̈₀ + N z, every q̈ with J_c q̈ = −K_p e_c (the torque QP's closure row at
    q̇ = 0), N an orthonormal basis of J_c's null space (scipy)."""
    chain = ClosedChain(robot)
    chain.update(q)
    e = np.zeros(6)
    chain.closure_error_fast(e)
    return np.linalg.pinv(chain.J_c) @ (-closure_kp * e[chain.rows]), null_space(chain.J_c)


def test_two_soft_tasks_trade_by_their_weights(nao: Robot) -> None:
    """At rest (a* = K_p e, no J̇ q̇) the object point (weight 1) and a posture of every joint
    (weight w): q̈ is numpy's least squares of √w-weighted rows over the closed chain's
    accelerations, to 1e-7; the larger w, the nearer the posture's a* and the farther the
    point's."""
    rng = np.random.default_rng(3)
    q, _ = _closed_state(nao, rng, 1.0)
    qd = np.zeros(nao.nq)
    chain = ClosedChain(nao)
    chain.update(q)
    obj = ObjectFrame(nao)
    obj.update(chain)
    goal = obj.position + np.array([0.004, -0.003, 0.005])
    q_star = q + rng.normal(0.0, 0.05, nao.nq)
    kp1, kp2 = 100.0, 30.0
    a1, a2 = kp1 * (goal - obj.position), kp2 * (q_star - q)
    J1, J2 = obj.J3.copy(), np.eye(nao.nq)
    q0, N = _closed_accelerations(nao, q, 400.0)
    misses = []
    for w in (1e-3, 1e-1, 10.0):
        point = ObjectPointTask(ObjectFrame(nao))
        point.set_target(goal)
        posture = PostureTask(nao, target=q_star, weight=w)
        ctrl = TorqueQP(nao, [point, posture], SCHEME, gains=[TaskGains(kp1, 20.0),
                        TaskGains(kp2, 10.0)], **_open())  # fmt: skip
        step = ctrl.step(q, qd)
        A = np.vstack((J1 @ N, np.sqrt(w) * J2 @ N))
        b = np.concatenate((a1 - J1 @ q0, np.sqrt(w) * (a2 - J2 @ q0)))
        ref = q0 + N @ np.linalg.lstsq(A, b, rcond=None)[0]
        np.testing.assert_allclose(step.qdd, ref, rtol=0, atol=1e-7 * float(np.abs(ref).max()))
        misses.append((float(np.linalg.norm(J1 @ step.qdd - a1)),
                       float(np.linalg.norm(J2 @ step.qdd - a2))))  # fmt: skip
    (p1, s1), (p2, s2), (p3, s3) = misses
    assert p1 < p2 < p3 and s1 > s2 > s3, misses


def test_a_soft_half_space_trades_its_slack_by_its_weight(nao: Robot) -> None:
    """At rest, the elbow's half-space soft (weight w) where the object point's a* (with a soft
    posture holding every joint, weight 0.01: 13 rows on 4 degrees of freedom) would take the
    elbow past its barrier: the step is the least squares of the tasks' rows and the row
    √w (C q̈ − low), low = −k_p h (numpy), to 1e-7; hard, C q̈ ≥ low holds; the larger w, the
    less the row is missed."""
    rng = np.random.default_rng(5)
    q, _ = _closed_state(nao, rng, 1.0)
    qd = np.zeros(nao.nq)
    chain = ClosedChain(nao)
    chain.update(q)
    obj = ObjectFrame(nao)
    obj.update(chain)
    goal = obj.position + np.array([0.0, 0.0, 0.02])
    elbow = LinkPoint(nao, "RElbowRoll")
    elbow.update(chain)
    n = np.array([0.0, 0.0, -1.0])  # the elbow kept below a plane 1 mm above it
    offset = float(n @ elbow.position) - 0.001
    kp, bkp = 100.0, 400.0
    a = kp * (goal - obj.position)
    C = (n @ elbow.J)[None, :]
    low = -bkp * (float(n @ elbow.position) - offset)
    q0, N = _closed_accelerations(nao, q, 400.0)
    rows = np.vstack((obj.J3, 0.1 * np.eye(nao.nq)))  # the point's and the posture's (√0.01)
    wanted = np.concatenate((a, np.zeros(nao.nq)))  # (the posture at its target: a* = 0)
    free = q0 + N @ np.linalg.lstsq(rows @ N, wanted - rows @ q0, rcond=None)[0]
    assert float((C @ free)[0]) < low - 0.1  # without it the elbow would go past the barrier
    missed = []
    cases: list[tuple[Priority, float]] = [("soft", 1e-2), ("soft", 1.0), ("hard", 1e3)]
    for priority, w in cases:
        point = ObjectPointTask(ObjectFrame(nao))
        point.set_target(goal)
        rest = PostureTask(nao, target=q, weight=1e-2)
        wall = LinkHalfSpace(LinkPoint(nao, "RElbowRoll"), n, offset, priority=priority, weight=w)
        ctrl = TorqueQP(nao, [point, rest], SCHEME, gains=[TaskGains(kp, 20.0), TaskGains(30.0, 10.0)],
                        constraints=[wall], barrier_kp=bkp, barrier_kd=40.0, **_open())  # fmt: skip
        step = ctrl.step(q, qd)
        row = float((C @ step.qdd)[0])
        if priority == "hard":
            assert row >= low - 1e-9 * abs(low)
            continue
        A = np.vstack((rows @ N, np.sqrt(w) * C @ N))
        b = np.concatenate((wanted - rows @ q0, np.sqrt(w) * (low - C @ q0)))
        ref = q0 + N @ np.linalg.lstsq(A, b, rcond=None)[0]
        assert float((C @ ref)[0]) < low  # the slack is in use: the least squares is the optimum
        np.testing.assert_allclose(step.qdd, ref, rtol=0, atol=1e-7 * float(np.abs(ref).max()))
        missed.append(low - row)
    assert missed[0] > missed[1] > 0.0, missed


# -- what has no acceleration-level form is refused -------------------------------------------------
def test_terms_without_an_acceleration_form_are_refused_by_name(nao: Robot) -> None:
    point = ObjectPointTask(ObjectFrame(nao))
    with pytest.raises(ValueError, match=r"tasks\[1\] \(joint_limit_criterion\): a "
                       r"joint_limit_criterion task has no form at acceleration level; the torque "
                       r"QP takes .*'posture'"):  # fmt: skip
        TorqueQP(nao, [point, JointLimitCriterion(nao)], SCHEME)
    with pytest.raises(ValueError, match=r"constraints\[0\] \(singularity_barrier\): a "
                       r"singularity_barrier constraint has no form at acceleration level; the "
                       r"torque QP takes 'link_half_space' constraints"):  # fmt: skip
        TorqueQP(nao, [point], SCHEME, constraints=[SingularityBarrier(nao)])
    with pytest.raises(ValueError, match=r"closes the loop itself"):
        TorqueQP(nao, [point], SCHEME, constraints=[LoopClosure(nao)])
    with pytest.raises(ValueError, match=r"joint limits and velocity bounds are the torque QP's"):
        TorqueQP(nao, [point], SCHEME, constraints=[JointPositionLimits(nao)])
    with pytest.raises(ValueError, match=r"barrier_kd: 10\.0 1/s with barrier_kp 400\.0 1/s² "
                       r"leaves the barrier underdamped.*expected barrier_kd ≥ 2√barrier_kp = 40"):  # fmt: skip
        TorqueQP(nao, [point], SCHEME, barrier_kd=10.0)
    with pytest.raises(ValueError, match=r"TaskGains\.weight: got 0\.001, .* task\.configure"):
        TaskGains(kp=25.0, kd=10.0, weight=1e-3)
    dyn = ClosedLoopDynamics(nao, [i + 1 for i in SCHEME])
    with pytest.raises(ValueError, match=r"computed-torque law takes one task, got 2"):
        ComputedTorque(dyn, [point, DampingTask(nao)])


def _dynamic(constraints: list[dict[str, Any]] | None = None, **dynamics: Any) -> dict[str, Any]:
    """dynamic_pid_step's table, with this stack's constraints and [dynamics] keys."""
    data: dict[str, Any] = spec._toml(
        spec.find("dynamic_pid_step").read_text(encoding="utf-8"), "dynamic_pid_step"
    )
    data["dynamics"].update(compare=["pd"], **dynamics)
    if constraints is not None:
        data["constraints"] = constraints
    return data


WRIST_WALL = {"type": "link_half_space", "link": "RWristYaw", "normal": [0.0, 0.0, -1.0],
              "offset": 0.0}  # fmt: skip


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(constraints=[{"type": "singularity_barrier"}]),
         "constraints[0].type: a 'singularity_barrier' constraint has no form at acceleration "
         "level, so a dynamic scenario's torque QP cannot take it; its constraints can be "
         "'link_half_space'"),
        (lambda d: (d.update(tasks=[{**d.pop("task"), "type": "object_pose"},
                                    {"type": "joint_limit_criterion"}])),
         "tasks[1].type: a 'joint_limit_criterion' task has no form at acceleration level"),
        (lambda d: (d.update(constraints=[dict(WRIST_WALL)]),
                    d["controller"].update(solver="reference")),
         "controller.solver: 'reference' is 000 Fig. 10's computed-torque law, which takes the "
         "object task alone"),
        (lambda d: (d.update(constraints=[dict(WRIST_WALL)]),
                    d["dynamics"].update(compare=["pd", "computed_torque"])),
         "dynamics.compare: the 'computed_torque' run (000 Fig. 10's law) takes the object task"),
        (lambda d: d["dynamics"].update(barrier_kp=900.0),
         "dynamics.barrier_kd: 40 1/s with barrier_kp 900 1/s² leaves the barrier underdamped (a "
         "point at rest could cross its plane); expected at least 2√barrier_kp = 60 1/s"),
    ],
)  # fmt: skip
def test_a_dynamic_scenarios_stack_is_refused_naming_the_field(edit: Any, message: str) -> None:
    data = _dynamic()
    edit(data)
    with pytest.raises(ScenarioError) as err:
        spec.parse(data)
    assert message in str(err.value), str(err.value)


def test_the_law_of_a_stack_scenario_needs_its_stack() -> None:
    """A caller that builds the law without the stack is told so (never a stack left out)."""
    sc = spec.parse(_dynamic([dict(WRIST_WALL, offset=-1.0)]))
    robot, _ = runner.build_robot(sc)
    task, _, _ = runner.build_task(sc, robot)
    _, model = dynamic.build_dynamics(sc, robot)
    with pytest.raises(ValueError, match=r"stack: the scenario has a stack .* stack=runner"):
        dynamic.TorqueLaw(sc, model, task, "daqp-direct", sc.controller.dt)
    law = dynamic.TorqueLaw(sc, model, task, "daqp-direct", sc.controller.dt,
                            runner.build_stack(sc, robot))  # fmt: skip
    assert [t.name for t in law.tasks] == ["object_pose"]
    assert [c.name for c in law.constraints] == ["link_half_space"]


# -- a hard half-space in a simulated dynamic run ---------------------------------------------------
def _wrist_heights(robot: Robot, qs: np.ndarray) -> np.ndarray:
    """The right wrist's height (m) at each configuration, by pinocchio."""
    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId("RWristYaw")
    out = np.empty(len(qs))
    for k, q in enumerate(qs):
        pin.framesForwardKinematics(model, data, q)
        out[k] = data.oMf[fid].translation[2]
    return out


def test_a_hard_half_space_in_a_dynamic_run_is_never_crossed() -> None:
    """dynamic_pid_step's 1 cm step of the object (soft, its PID) with the right wrist kept within 3 mm
    above where it starts by a hard half-space, simulated 0.6 s (RK4 at 1 kHz): the wrist, whose
    height is recomputed here from every recorded q, never goes past the plane (1 µm, the
    sampling's), where without the half-space it rises 6.9 mm; the run completes with the closure
    and the effort limits held, its check ``half_spaces_held`` passes and ``metrics.json``'s
    ``stack`` entry has its least distance."""
    sc = spec.parse(_dynamic())
    robot, q0 = runner.build_robot(sc)
    z0 = float(_wrist_heights(robot, q0[None, :])[0])
    sets = ["duration=0.6"]
    free = runner.run(spec.load("dynamic_pid_step", sets))
    assert float(_wrist_heights(robot, free.q).max()) > z0 + 0.006
    wall = dict(WRIST_WALL, offset=-(z0 + 0.003))  # −z ≥ −(z0 + 3 mm): z ≤ z0 + 3 mm
    data = _dynamic([wall])
    data["duration"] = 0.6
    held = runner.run(spec.parse(data))
    assert held.status == "ok", held.status
    heights = _wrist_heights(robot, held.q)
    assert float(heights.max()) <= z0 + 0.003 + 1e-6, float(heights.max()) - z0
    assert float(heights.max()) > z0 + 0.0025  # it goes up to the plane (the barrier binds)
    checks = runner.check(held)
    assert checks["half_spaces_held"]["ok"], checks["half_spaces_held"]
    assert checks["effort_limits"]["ok"] and checks["closure_position"]["ok"]
    entry = held.stack["link_half_space"]
    assert entry["priority"] == "hard"
    assert entry["least_distance_m"] == pytest.approx(z0 + 0.003 - float(heights.max()), abs=1e-12)
    assert held.dynamics["barrier"] == {"kp": 400.0, "kd": 40.0}


# -- the shipped single-task dynamic scenarios as before --------------------------------------------
#: the steps compared: each scenario's start, where its errors are largest (torque_limits at an
#: effort limit in 296 of them, dynamic_pid_step in 26: every effort limit that binds in a whole
#: run binds here)
BEFORE_STEPS = 300


@pytest.mark.parametrize("name", ["dynamic_pid_step", "dynamic_pid_trajectory", "torque_limits"])
def test_the_shipped_single_task_dynamic_scenarios_run_as_before(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """q and τ of the first 300 steps, bit for bit, against those the torque QP gave before the
    stack (``tests/data/dynamic_before.npz``: commit 6c2c338's torque.py and dynamic.py, its own
    assembly and ``TaskGains.weight`` = 1, run on this tree; the whole runs agree bit for bit as
    well, 3, 5.5 and 2 s): a soft object task alone is the cost it was. Bit for bit on the
    closed-loop dynamics' Python reference (what made the file); on the compiled kernels (the
    default: Eigen's LU and Cholesky where the reference calls LAPACK) to rounding, which the
    PID's derivative amplifies in τ (measured 1.3e-11 rad in q and 6e-9 N·m in τ of 1.8)."""
    from qpctrl.control import compiled

    before = np.load(BEFORE)
    sets = [f"duration={BEFORE_STEPS * 1e-3}"]
    fast = runner.run(spec.load(name, sets))
    monkeypatch.setattr(compiled, "closed_loop", lambda *args: (None, "the Python reference"))
    result = runner.run(spec.load(name, sets))
    for run in (result, fast):
        assert run.status == "ok" and run.steps == BEFORE_STEPS
        saturated = ["effort limit" in s for s in run.step_status]
        assert saturated == before[f"{name}:saturated"].tolist()
    assert np.array_equal(result.q, before[f"{name}:q"])
    assert np.array_equal(result.tau, before[f"{name}:tau"])
    assert np.allclose(fast.q, before[f"{name}:q"], rtol=0.0, atol=1e-9)
    assert np.allclose(fast.tau, before[f"{name}:tau"], rtol=0.0, atol=1e-7)
