"""The peers of ``bench/peers.py`` (Pink with two qpsolvers backends, PlaCo) on short runs of the
benchmark task: they run, keep the closure tight, stay inside the limits and settle after a move.

Only behaviour is checked here, never timing.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

import qpctrl.scenarios.benchmark as benchmark

STEPS = 300  # the first move (1 s), its hold (1.5 s) and half of the move back
HOLD_END = round(
    (benchmark.MOVE + benchmark.HOLD) / benchmark.DT
)  # step index of the first hold's end
PEERS = ["pink/proxqp", "pink/daqp", "placo"]
# What the peers reach in 300 steps (measured): closure 8.2e-7 m and 7.1e-6 rad for all three,
# object error ≤ 5.4e-6 m during the move and ~1e-7 m at the end of the hold. The bounds leave 10×.
CLOSURE_POSITION_BOUND = 1e-5  # m
CLOSURE_ROTATION_BOUND = 1e-4  # rad
HOLD_END_BOUND = 1e-3  # m
LIMIT_BOUND = 1e-12  # rad and rad/s: round-off of the finite differences, nothing more


def _load_peers() -> ModuleType:
    path = Path(__file__).resolve().parents[1] / "bench" / "peers.py"
    spec = importlib.util.spec_from_file_location("qpctrl_bench_peers", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


peers = _load_peers()


@pytest.fixture(scope="module")
def urdf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path: Path = peers.export_peer_urdf(tmp_path_factory.mktemp("peers"))
    return path


@pytest.fixture(scope="module")
def runs(urdf: Path) -> dict[str, Any]:
    return {
        "pink/proxqp": peers.run_pink("proxqp", STEPS, urdf),
        "pink/daqp": peers.run_pink("daqp", STEPS, urdf),
        "placo": peers.run_placo(STEPS, urdf),
    }


def test_urdf_object_frame_at_object_point(urdf: Path) -> None:
    robot = benchmark.robot()
    q0 = benchmark.start_configuration(robot)
    p0 = benchmark.object_point(robot, q0)
    model = pin.buildModelFromUrdf(str(urdf))
    index = peers.joint_permutation(robot.joint_names, [str(n) for n in model.names][1:])
    assert sorted(index.tolist()) == list(range(10))
    q = np.empty(10)
    q[index] = q0
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    placed = data.oMf[model.getFrameId("object")]
    np.testing.assert_allclose(placed.translation, p0, atol=1e-12)
    np.testing.assert_allclose(placed.rotation, np.eye(3), atol=1e-12)


def test_placo_loads_the_urdf_with_object_frame(urdf: Path) -> None:
    import placo

    robot = benchmark.robot()
    q0 = benchmark.start_configuration(robot)
    wrapper = placo.RobotWrapper(str(urdf), placo.Flags.ignore_collisions)
    for name, value in zip(robot.joint_names, q0, strict=True):
        wrapper.set_joint(name, float(value))
    wrapper.update_kinematics()
    T = wrapper.get_T_world_frame("object")
    np.testing.assert_allclose(T[:3, 3], benchmark.object_point(robot, q0), atol=1e-12)


@pytest.mark.parametrize("name", PEERS)
def test_peer_runs(runs: dict[str, Any], name: str) -> None:
    run = runs[name]
    assert run.name == name
    assert not run.failed, run.status
    assert run.status == "ok"
    assert run.steps == STEPS
    assert run.q.shape == (STEPS, 10)
    for values in (
        run.step_ns,
        run.object_error,
        run.closure_position_error,
        run.closure_rotation_error,
        run.limit_violation,
    ):
        assert values.shape == (STEPS,)
    assert np.all(run.step_ns > 0)
    assert run.object_error0 == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("name", PEERS)
def test_closure_stays_tight(runs: dict[str, Any], name: str) -> None:
    run = runs[name]
    assert run.closure_position_error.max() <= CLOSURE_POSITION_BOUND
    assert run.closure_rotation_error.max() <= CLOSURE_ROTATION_BOUND


@pytest.mark.parametrize("name", PEERS)
def test_no_limit_violation(runs: dict[str, Any], name: str) -> None:
    run = runs[name]
    assert run.position_violation.max() <= LIMIT_BOUND
    assert run.velocity_violation.max() <= LIMIT_BOUND
    assert run.limit_violation.max() <= LIMIT_BOUND


@pytest.mark.parametrize("name", PEERS)
def test_object_follows_the_move_and_settles(runs: dict[str, Any], name: str) -> None:
    run = runs[name]
    robot = benchmark.robot()
    p0 = benchmark.object_point(robot, benchmark.start_configuration(robot))
    # the object really went: 3 cm along the direction at the end of the first move's hold
    reached = benchmark.reference(p0)(HOLD_END * benchmark.DT)[0]
    np.testing.assert_allclose(reached - p0, benchmark.AMPLITUDE * benchmark.DIRECTION, atol=1e-12)
    assert run.object_error[HOLD_END - 1] <= HOLD_END_BOUND
    settle = peers.settle_steps(run, benchmark.reference(p0).move_starts())
    assert len(settle) == 2  # moves at 0 s and 2.5 s; the later ones start after the run
    assert settle[0] is not None and settle[0] <= HOLD_END


def test_pink_q_in_our_joint_order(runs: dict[str, Any]) -> None:
    """The first step barely moves: q[0] is the start configuration in OUR order, not pinocchio's
    URDF order (left arm first)."""
    q0 = benchmark.start_configuration(benchmark.robot())
    for name in PEERS:
        np.testing.assert_allclose(runs[name].q[0], q0, atol=0.01)


def test_failure_keeps_partial_results(urdf: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import pink

    solve_ik = pink.solve_ik
    calls = {"n": 0}

    def failing(*args: Any, **kwargs: Any) -> Any:
        calls["n"] += 1
        if calls["n"] > 20:
            raise RuntimeError("injected")
        return solve_ik(*args, **kwargs)

    monkeypatch.setattr(pink, "solve_ik", failing)
    run = peers.run_pink("proxqp", 50, urdf)
    assert run.failed
    assert run.status == "step 20: RuntimeError: injected"
    assert run.steps == 20
    assert run.q.shape == (20, 10)
    assert run.object_error.shape == (20,)
    assert run.closure_position_error.max() <= CLOSURE_POSITION_BOUND


def test_unknown_backend_is_a_failed_run(urdf: Path) -> None:
    run = peers.run_pink("no-such-backend", 10, urdf)
    assert run.failed
    assert run.steps == 0
    assert run.q.shape == (0, 10)
    assert run.status.startswith("step 0: ")


def _synthetic(errors: list[float], error0: float = 0.0) -> Any:
    n = len(errors)
    zeros = np.zeros(n)
    return peers.PeerRun(
        name="synthetic",
        step_ns=np.ones(n, dtype=np.int64),
        q=np.zeros((n, 10)),
        object_error=np.array(errors),
        closure_position_error=zeros,
        closure_rotation_error=zeros,
        position_violation=zeros,
        velocity_violation=zeros,
        limit_violation=zeros,
        object_error0=error0,
    )


def test_settle_steps_convention() -> None:
    dt, tol = 0.01, 1e-4
    big, small = 1e-3, 1e-5
    # E_0 … E_10: move A at step 0, move B at step 5; errors after each step (E_1 … E_10)
    errors = [big, big, small, small, small, big, small, big, small, small]
    # move A: E_0..E_5 = 0, big, big, small, small, small -> settled from E_3: 3 steps
    # move B: E_5..E_10 = small, big, small, big, small, small -> settled from E_9: 4 steps
    assert peers.settle_steps(_synthetic(errors), [0.0, 0.05], dt, tol) == [3, 4]
    # never out of tolerance: 0; still out at the next move's start: None
    assert peers.settle_steps(_synthetic([small] * 10), [0.0, 0.05], dt, tol) == [0, 0]
    assert peers.settle_steps(_synthetic([small] * 4 + [big] * 6), [0.0, 0.05], dt, tol) == [
        None,
        None,
    ]
    # moves at or after the run's last step are left out
    assert peers.settle_steps(_synthetic([small] * 10), [0.0, 0.1, 0.2], dt, tol) == [0]
    # the first move's start uses object_error0
    assert peers.settle_steps(_synthetic([small] * 10, error0=big), [0.0], dt, tol) == [1]
