"""000 Fig. 10: a task-space PID on the object's 6-D pose, through the torque QP, on the passive-grasp
NAO (``axis="wrist"``, scheme [q1 q2 q3 q6 q7 q8]), simulated by :func:`qpctrl.dynamics.simulate`
under gravity. The controller's model holds a 0.09 kg object where the plant's holds 0.1 kg: the PD
leaves the offset that weight difference asks for, the integral term removes it; with the model
right, the PD alone reaches the target. The NAO's own effort limits hold throughout."""

from __future__ import annotations

import numpy as np
import pytest

from qpctrl.dynamics import ClosedLoopDynamics, SimulationRecord, simulate
from qpctrl.dynamics.torque import TaskGains, TorqueQP
from qpctrl.kinematics import ClosedChain
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.tasks import ObjectFrame, ObjectPoseTask

SCHEME = [1, 2, 3, 6, 7, 8]
#: the shipped posture has both wrist yaws at 0, where [q1 q2 q3 q6 q7 q8] is singular (G_p rank 5)
POSTURE = ["initial.RWristYaw=0.3", "initial.LWristYaw=0.2"]
STEP = np.array([0.0, 0.0, 0.01])  # the object 1 cm up
DT = 1e-3
DURATION = 3.0


def _run(controller_mass: float, ki: float) -> tuple[SimulationRecord, ObjectPoseTask, TorqueQP]:
    robot, q0 = runner.build_robot(scenario_spec.load("passive_grasp_6dof", POSTURE))
    plant = ClosedLoopDynamics(robot, SCHEME, object_mass=0.1)
    model = (
        plant
        if controller_mass == 0.1
        else ClosedLoopDynamics(robot, SCHEME, object_mass=controller_mass)
    )
    task = ObjectPoseTask(ObjectFrame(robot))
    goal = task.obj.initial.copy()
    goal.translation = goal.translation + STEP
    task.set_target(goal)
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
