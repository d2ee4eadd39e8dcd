"""Randomised episodes: random grasps, targets (some far out of reach), priorities, LM damping,
secondary objective, control periods and backends. Whatever happens, a step returns a finite q
within every limit and a loop closed to 2e-6 m / 2e-6 rad (measured here by pinocchio through a
ClosedChain of its own), or raises a typed error naming what failed.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.control import Controller
from qpctrl.errors import InfeasibleError, SolverError
from qpctrl.kinematics import ClosedChain
from qpctrl.models import load
from qpctrl.tasks import JointLimitCriterion, ObjectFrame, ObjectPointTask, ObjectPoseTask, Task

CLOSURE_BOUND = 2e-6  # m and rad; 1.1e-6 is the worst seen (dt = 0.02 s), 1e-6 at dt ≤ 0.01 s
STEPS = 60

pytestmark = [
    pytest.mark.filterwarnings("ignore::UserWarning"),  # qpsolvers' "exited with status ..."
]


def _episode(seed: int) -> tuple[Controller, np.ndarray, str]:
    rng = np.random.default_rng(seed)
    name = str(rng.choice(["nao_t14", "nao_t14_passive_grasp"]))
    robot = load(name).grasp(load(name).random_configuration(rng, margin=0.15))
    obj = ObjectFrame(robot)
    options = {
        "priority": str(rng.choice(["soft", "hard"])),
        "lm_damping": float(rng.choice([0.0, 0.1])),
        "weight": float(rng.choice([1.0, 1e3])),
    }
    task: Task
    if name == "nao_t14_passive_grasp" and rng.random() < 0.5:
        pose = ObjectPoseTask(obj, **options)  # type: ignore[arg-type]
        turn = pin.exp3(rng.normal(size=3) * 0.3)
        move = rng.normal(size=3) * 0.1
        pose.set_target(pin.SE3(turn @ obj.initial.rotation, obj.initial.translation + move))
        task = pose
    else:
        point = ObjectPointTask(obj, **options)  # type: ignore[arg-type]
        reach = float(rng.choice([0.01, 0.05, 0.3]))
        point.set_target(obj.initial.translation + rng.normal(size=3) * reach)
        task = point
    tasks = [task, *([JointLimitCriterion(robot)] if rng.random() < 0.5 else [])]
    solver = str(rng.choice(["daqp-direct", "proxqp-dense", "quadprog"]))
    dt = float(rng.choice([0.001, 0.005, 0.01, 0.02]))
    ctrl = Controller(robot, tasks, solver=solver, dt=dt, on_conflict="soften")
    return ctrl, robot.q_grasp.copy(), f"seed {seed}: {name}, {options}, {solver}, dt {dt}"


@pytest.mark.parametrize("seed", range(24))
def test_random_episode_keeps_every_guarantee(seed: int) -> None:
    ctrl, q, what = _episode(seed)
    robot = ctrl.robot
    chain = ClosedChain(robot)
    e = np.zeros(6)
    for k in range(STEPS):
        try:
            res = ctrl.step(q)
        except (InfeasibleError, SolverError) as exc:  # typed, and it names what failed
            assert str(exc), what
            return
        q = res.q
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(res.qdot)), f"{what}, step {k}"
        assert np.all(q >= robot.lower) and np.all(q <= robot.upper), f"{what}, step {k}"
        assert np.all(np.abs(res.qdot) <= robot.velocity_limit), f"{what}, step {k}"
        assert res.violation == 0.0, f"{what}, step {k}"
        chain.update(q)
        chain.closure_error_fast(e)
        worst = float(np.abs(e).max())
        assert worst <= CLOSURE_BOUND, f"{what}, step {k}: closure {worst:.2e}"
