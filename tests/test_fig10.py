"""000 Fig. 10: a task-space PID on the object's 6-D pose, through the torque QP, on the passive-grasp
NAO (``axis="wrist"``, scheme [q1 q2 q3 q6 q7 q8]), simulated by :func:`qpctrl.dynamics.simulate`
under gravity. The controller's model holds a 0.09 kg object where the plant's holds 0.1 kg: the PD
leaves the offset that weight difference asks for, the integral term removes it; with the model
right, the PD alone reaches the target. The NAO's own effort limits hold throughout. The same PID
through the closed-loop inverse model (:class:`~qpctrl.dynamics.torque.ComputedTorque`, the motors
clipping its torques), its τ against the QP's, and a step the law cannot give within the limits."""

from __future__ import annotations

import numpy as np
import pytest

from qpctrl.dynamics import ClosedLoopDynamics, SimulationRecord, simulate
from qpctrl.dynamics.torque import ComputedTorque, TaskGains, TorqueQP
from qpctrl.kinematics import ClosedChain
from qpctrl.models import Robot
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.tasks import ObjectFrame, ObjectPoseTask

SCHEME = [1, 2, 3, 6, 7, 8]
#: the shipped posture has both wrist yaws at 0, where [q1 q2 q3 q6 q7 q8] is singular (G_p rank 5)
POSTURE = ["initial.RWristYaw=0.3", "initial.LWristYaw=0.2"]
STEP = np.array([0.0, 0.0, 0.01])  # the object 1 cm up
DT = 1e-3
DURATION = 3.0


def _start(
    controller_mass: float = 0.1,
) -> tuple[Robot, np.ndarray, ClosedLoopDynamics, ClosedLoopDynamics]:
    robot, q0 = runner.build_robot(scenario_spec.load("passive_grasp_6dof", POSTURE))
    plant = ClosedLoopDynamics(robot, SCHEME, object_mass=0.1)
    model = (
        plant
        if controller_mass == 0.1
        else ClosedLoopDynamics(robot, SCHEME, object_mass=controller_mass)
    )
    return robot, q0, plant, model


def _pose_task(robot: Robot, step: np.ndarray) -> ObjectPoseTask:
    task = ObjectPoseTask(ObjectFrame(robot))
    goal = task.obj.initial.copy()
    goal.translation = goal.translation + step
    task.set_target(goal)
    return task


def _run(controller_mass: float, ki: float) -> tuple[SimulationRecord, ObjectPoseTask, TorqueQP]:
    robot, q0, plant, model = _start(controller_mass)
    task = _pose_task(robot, STEP)
    ctrl = TorqueQP.from_dynamics(model, [task], gains=[TaskGains(kp=400.0, kd=40.0, ki=ki)], dt=DT)

    def torque(t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return np.asarray(ctrl.step(q, qd).tau[plant.actuated])

    rec = simulate(plant, q0, np.zeros(robot.nq), torque, DURATION, DT)
    assert rec.status == "completed", rec.message
    limit = robot.effort_limit[plant.actuated]
    assert np.all(np.abs(rec.tau) <= limit * (1 + 1e-9)), "an effort limit exceeded"
    assert float(rec.drift_position.max()) < 1e-6
    return rec, task, ctrl


def _pose_error(task: ObjectPoseTask, rec: SimulationRecord, k: int) -> float:
    """The 6-D pose error (position m, rotation scaled by the task's length) at row k, recomputed."""
    chain = ClosedChain(runner.build_robot(scenario_spec.load("passive_grasp_6dof", POSTURE))[0])
    chain.update(rec.q[k])
    J = np.zeros((6, rec.q.shape[1]))
    v = np.zeros(6)
    task.fill(chain, DT, J, v)
    return float(np.linalg.norm(task.error))


@pytest.fixture(scope="module")
def runs() -> dict[str, tuple[SimulationRecord, ObjectPoseTask, TorqueQP]]:
    return {"pd model right": _run(0.1, 0.0), "pd": _run(0.09, 0.0), "pid": _run(0.09, 2000.0)}


def test_the_pd_with_the_right_model_reaches_the_target(runs: dict) -> None:
    rec, task, _ = runs["pd model right"]
    assert _pose_error(task, rec, len(rec.t) - 1) < 1e-6


def test_a_pd_leaves_an_offset_the_integral_term_removes(runs: dict) -> None:
    rec_pd, task_pd, _ = runs["pd"]
    rec_pid, task_pid, _ = runs["pid"]
    end = len(rec_pd.t) - 1
    offset = _pose_error(task_pd, rec_pd, end)
    assert offset > 1e-3, f"the PD's offset {offset:.3g}"
    assert abs(_pose_error(task_pd, rec_pd, end - 1000) - offset) < 1e-5 * max(1.0, offset / 1e-3)
    assert _pose_error(task_pid, rec_pid, end) < 1e-6
    assert _pose_error(task_pid, rec_pid, end) < 1e-3 * offset


def test_the_computed_torque_law_is_the_qps_where_no_limit_is_active() -> None:
    """The PID through the closed-loop inverse model (eq. 21-24) and through the torque QP give
    the same τ_a on a 6-D task with as many actuators as the object's DOF."""
    robot, q0, plant, _ = _start()
    rng = np.random.default_rng(3)
    qd = plant.velocity(q0, rng.normal(0.0, 0.02, 6))
    gains = [TaskGains(kp=400.0, kd=40.0, ki=0.0)]
    law = ComputedTorque(plant, [_pose_task(robot, STEP)], gains=gains, dt=DT).step(q0, qd)
    strong = np.where(robot.effort_limit > 0, 100.0, 0.0)  # no limit active (the law has none)
    # with the QP's defaults: its joint damping acts only on motions no task controls (none
    # here: the 6-D task takes all six), so it biases nothing even though J S is ill conditioned
    # (σ_min 0.045; a damping on every joint moved τ by 0.25 N·m here)
    qp = TorqueQP.from_dynamics(plant, [_pose_task(robot, STEP)], gains=gains, dt=DT,
                                effort=strong).step(q0, qd)  # fmt: skip
    assert qp.status == "solved"
    np.testing.assert_allclose(qp.tau[plant.actuated], law.tau_a, atol=1e-5)
    off = TorqueQP.from_dynamics(plant, [_pose_task(robot, STEP)], gains=gains, dt=DT,
                                 effort=strong, damping_weight=0.0, regularisation=1e-12).step(q0, qd)  # fmt: skip
    np.testing.assert_allclose(qp.tau, off.tau, atol=1e-5)


def test_the_computed_torque_pid_removes_the_offset_too() -> None:
    robot, q0, plant, light = _start(0.09)
    errors = {}
    for ki in (0.0, 1000.0):  # (K_i = 2000, which the QP takes, makes the clipped law diverge)
        task = _pose_task(robot, STEP)
        law = ComputedTorque(light, [task], gains=[TaskGains(kp=400.0, kd=40.0, ki=ki)], dt=DT)
        limit = robot.effort_limit[plant.actuated]  # the motors saturate

        def torque(
            t: float, q: np.ndarray, qd: np.ndarray, law: ComputedTorque = law,
            limit: np.ndarray = limit,
        ) -> np.ndarray:  # fmt: skip
            return np.clip(law.step(q, qd).tau_a, -limit, limit)

        rec = simulate(plant, q0, np.zeros(robot.nq), torque, DURATION, DT)
        assert rec.status == "completed", rec.message
        errors[ki] = _pose_error(task, rec, len(rec.t) - 1)
    assert errors[0.0] > 1e-3 and errors[1000.0] < 1e-5 and errors[1000.0] < 2e-3 * errors[0.0]


def test_a_demanding_step_the_law_asks_beyond_the_limits_the_qp_holds_them() -> None:
    """5 cm in one step with K_p = 1e4: the computed-torque law asks more than the NAO's motors
    give; the torque QP's τ stays within every limit and names the joints at their limits, the
    accelerations it gives being the chain's under those torques (the direct model)."""
    robot, q0, plant, _ = _start()
    big = np.array([0.0, 0.0, 0.05])
    gains = [TaskGains(kp=1e4, kd=200.0)]
    qd = np.zeros(robot.nq)
    law = ComputedTorque(plant, [_pose_task(robot, big)], gains=gains, dt=DT).step(q0, qd)
    assert law.ratio > 1.0 and law.beyond
    step = TorqueQP.from_dynamics(plant, [_pose_task(robot, big)], gains=gains, dt=DT).step(q0, qd)
    limit = robot.effort_limit[plant.actuated]
    tau_a = step.tau[plant.actuated]
    assert np.all(np.abs(tau_a) <= limit * (1 + 1e-9))
    assert step.saturated and step.status.startswith("effort limit: ")
    np.testing.assert_allclose(step.qdd, plant.accelerations(q0, qd, tau_a), atol=1e-6)
