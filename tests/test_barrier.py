"""The singularity barrier (001 §5.1): its gradient, and the limb_singularity scenario with/without it."""

from __future__ import annotations

import numpy as np

from qpctrl.constraints import SingularityBarrier
from qpctrl.control import Controller
from qpctrl.kinematics import ClosedChain
from qpctrl.models import load
from qpctrl.scenarios import runner, spec
from qpctrl.tasks import ObjectFrame, ObjectPointTask


def test_barrier_gradient_matches_finite_differences() -> None:
    robot = load("nao_t14")
    q = robot.q_grasp + np.random.default_rng(0).normal(0.0, 0.05, robot.nq)
    barrier = SingularityBarrier(robot, threshold=0.05)
    chain = ClosedChain(robot)
    chain.update(q)
    C, lo, hi = np.zeros((2, robot.nq)), np.zeros(2), np.zeros(2)
    barrier.rows(chain, 0.01, C, lo, hi)
    h = 1e-6
    fd = np.zeros_like(C)
    for i in range(robot.nq):
        dq = np.zeros(robot.nq)
        dq[i] = h
        fd[:, i] = (barrier.measures(q + dq) - barrier.measures(q - dq)) / (2 * h)
    assert np.abs(C - fd).max() <= 1e-5
    assert np.allclose(barrier.sigma, barrier.measures(q))
    # the measure is σ_min of each arm's Jacobian, recomputed here with numpy
    for k, cols in enumerate((range(5), range(5, 10))):
        J = chain.J_A if k == 0 else chain.J_B
        assert np.isclose(barrier.sigma[k], np.linalg.svd(J[:, list(cols)], compute_uv=False)[-1])
    assert np.allclose(lo, 0.1 * (0.05 - barrier.sigma) / 0.01)


def _min_sigma(result: runner.RunResult, robot_name: str) -> float:
    robot = load(robot_name).grasp(result.q0)
    probe = SingularityBarrier(robot, threshold=0.01)
    return float(min(probe.measures(q).min() for q in result.q))


def test_limb_singularity_scenario_with_and_without_the_barrier() -> None:
    with_barrier = runner.run(spec.load("limb_singularity"))
    runner.check(with_barrier)
    assert with_barrier.passed, with_barrier.checks
    without = runner.run(spec.load("limb_singularity", ["controller.singularity_barrier=0"]))
    s_with, s_without = _min_sigma(with_barrier, "nao_t14"), _min_sigma(without, "nao_t14")
    assert s_with >= 0.05 - 1e-3  # linearised over one step
    assert s_without < 0.035 < s_with  # without it the arms go much closer to the singularity
    assert with_barrier.closure_position.max() <= 1e-6
    assert without.closure_position.max() > with_barrier.closure_position.max()


def test_step_result_carries_singularity_measures() -> None:
    robot = load("nao_t14")
    task = ObjectPointTask(ObjectFrame(robot))
    res = Controller(robot, [task]).step(robot.q_grasp)
    m = res.singularity_measures
    chain = ClosedChain(robot)
    chain.update(robot.q_grasp)
    assert np.isclose(m["limb_a"], np.linalg.svd(chain.J_A[:, :5], compute_uv=False)[-1])
    assert np.isclose(m["limb_b"], np.linalg.svd(chain.J_B[:, 5:], compute_uv=False)[-1])
    assert np.isclose(m["constraint"], np.linalg.svd(chain.J_c, compute_uv=False)[-1])
    assert np.isclose(m["task"], res.sigma_min_task)
