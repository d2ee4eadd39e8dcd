"""The fair harness of scenarios/peers.py (issue 33): mink as a third peer against PlaCo and our
own run of the same problem, the plane as a one-row task for Pink and mink against finite
differences and against PlaCo's masked position task, the clamp every peer's output gets (as
qpctrl's controller clamps its own), the peers' names, and ``qpctrl compare`` on a plane scenario
with a result in every row."""

from __future__ import annotations

import csv
import re
from functools import cache
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.scenarios import runner, spec
from qpctrl.scenarios.cli import capture as cli
from qpctrl.scenarios.peers import (
    OBJECT,
    Clamp,
    _mink_model,
    _mink_plane_class,
    _object_placement,
    _pink_plane_class,
    export,
    parse_peer,
    run_peer,
)
from qpctrl.scenarios.spec import ScenarioError
from qpctrl.tasks.target import Plane

#: measured on point_to_point (null_space off, 400 steps): mink's final q is PlaCo's and Pink's to
#: 1.1e-9 rad (their trajectories to 8.3e-8), ours to 4.0e-7 (ours feeds the target's velocity
#: forward, the peers get the next target)
SAME_Q = 2e-6
#: mink's closure at each step's start on point_to_point: 2.2e-6 m and 1.4e-5 rad, PlaCo's to 1e-9
CLOSURE = (5e-6, 3e-5)
#: Pink's and mink's plane task against PlaCo's masked position task on point_on_plane: the
#: trajectories agree to 7.2e-10 rad, the task errors to 1.7e-10 m (measured)
SAME_PLANE_Q, SAME_PLANE_ERROR = 1e-8, 1e-8


@cache
def _runs(name: str, solver: str) -> runner.RunResult:
    scenario = spec.load(name, ["controller.null_space=false"])
    if solver == "ours":
        return runner.run(scenario, solver="daqp-direct", null_space=False)
    return run_peer(scenario, solver)


def test_mink_solves_point_to_point_as_placo_and_ours_do() -> None:
    ours, placo, mink = (_runs("point_to_point", s) for s in ("ours", "placo", "mink"))
    assert mink.status == "ok" and mink.steps == ours.steps == placo.steps
    assert mink.solver == mink.label == "mink/daqp"
    np.testing.assert_array_equal(mink.t, ours.t)
    # at the final target, on our model (MuJoCo's model of the URDF: 1e-11 m from ours)
    assert mink.task_error[-1] < 1e-10 and ours.task_error[-1] < 1e-10
    assert float(np.abs(mink.q[-1] - placo.q[-1]).max()) < SAME_Q
    assert float(np.abs(mink.q[-1] - ours.q[-1]).max()) < SAME_Q
    # mink and Pink solve the same problem (the same costs, damping and equality): the same motion
    pink = _runs("point_to_point", "pink")
    assert float(np.abs(mink.q - pink.q).max()) < 1e-6
    assert float(np.abs(mink.q[-1] - pink.q[-1]).max()) < 1e-8
    # its closure as an equality of its QP: within the bound, as PlaCo's hard task
    assert mink.closure_position.max() < CLOSURE[0] and mink.closure_rotation.max() < CLOSURE[1]
    assert mink.closure_position.max() == pytest.approx(placo.closure_position.max(), rel=1e-2)
    assert mink.violations == 0


def test_feeding_the_next_target_tracks_as_ours_does() -> None:
    """The target of t_{k+1} (the peers' equivalent of our p(t_k) with ṗ(t_k) fed forward) gives a
    tracking error of ours' order; the target of t_k lags a step behind (measured: RMS 3.2e-7 m
    against 1.2e-4 m, ours 1.1e-6 m)."""
    scenario = spec.load("point_to_point", ["controller.null_space=false"])
    rms = {
        feed: float(np.sqrt(np.mean(run_peer(scenario, "mink", feed=feed).task_error ** 2)))
        for feed in ("next", "start")
    }
    ours = float(np.sqrt(np.mean(_runs("point_to_point", "ours").task_error ** 2)))
    assert rms["next"] < 3 * ours < rms["start"] / 10
    with pytest.raises(ScenarioError, match="feed: expected one of next, start, got 'later'"):
        run_peer(scenario, "mink", feed="later")


def _plane(rng: np.random.Generator) -> Plane:
    u = rng.normal(size=3)
    return Plane(u / np.linalg.norm(u), float(rng.normal()) * 0.1)


def test_pink_plane_task_jacobian_is_the_derivative_of_its_error(tmp_path: Path) -> None:
    """uᵀ J_p against central differences of uᵀp(q) computed with pinocchio's own kinematics, and
    the point form's J_p against those of p(q)."""
    import pink

    robot, _ = runner.build_robot(spec.load("point_on_plane"))
    urdf, _ = export(robot, tmp_path)
    model = pin.buildModelFromUrdf(str(urdf))
    data, fid = model.createData(), model.getFrameId(OBJECT)
    rng = np.random.default_rng(3)
    q = pin.randomConfiguration(model, -0.5 * np.ones(model.nq), 0.5 * np.ones(model.nq))
    plane = _plane(rng)
    task = _pink_plane_class()(OBJECT, cost=1.0)
    task.set_plane(plane)
    configuration = pink.Configuration(model, model.createData(), q)

    def e(x: np.ndarray) -> float:
        pin.framesForwardKinematics(model, data, x)
        return float(plane.normal @ data.oMf[fid].translation) - plane.offset

    h = 1e-6
    fd = np.array([(e(q + h * d) - e(q - h * d)) / (2 * h) for d in np.eye(model.nv)])
    J = task.compute_jacobian(configuration)
    assert J.shape == (1, model.nv)
    np.testing.assert_allclose(J[0], fd, atol=1e-8)
    assert task.compute_error(configuration)[0] == pytest.approx(e(q), abs=1e-15)
    # its three-row form, the point p = p* (point_to_point): the derivative of p itself
    goal = rng.normal(size=3)
    task.set_point(goal)

    def p(x: np.ndarray) -> np.ndarray:
        pin.framesForwardKinematics(model, data, x)
        return data.oMf[fid].translation.copy()

    fd3 = np.array([(p(q + h * d) - p(q - h * d)) / (2 * h) for d in np.eye(model.nv)]).T
    np.testing.assert_allclose(task.compute_jacobian(configuration), fd3, atol=1e-8)
    np.testing.assert_allclose(task.compute_error(configuration), p(q) - goal, atol=1e-15)


def test_mink_plane_task_jacobian_is_the_derivative_of_its_error() -> None:
    """mink's plane row against central differences of uᵀp(q), p the site's MuJoCo position, and
    that site at our object point (pinocchio's kinematics of our model)."""
    import mink
    import mujoco

    robot, _ = runner.build_robot(spec.load("point_on_plane"))
    model = _mink_model(robot, _object_placement(robot)[1])
    rng = np.random.default_rng(4)
    q = rng.uniform(-0.5, 0.5, model.nq)
    plane = _plane(rng)
    task = _mink_plane_class()(OBJECT, cost=1.0)
    task.set_plane(plane)
    configuration = mink.Configuration(model, q)
    data = mujoco.MjData(model)
    sid = model.site(OBJECT).id

    def e(x: np.ndarray) -> float:
        data.qpos[:] = x
        mujoco.mj_kinematics(model, data)
        return float(plane.normal @ data.site_xpos[sid]) - plane.offset

    h = 1e-6
    fd = np.array([(e(q + h * d) - e(q - h * d)) / (2 * h) for d in np.eye(model.nv)])
    np.testing.assert_allclose(task.compute_jacobian(configuration)[0], fd, atol=1e-8)
    # the site is our object point (MuJoCo's joint order is ours here: checked by name)
    names = [model.joint(i).name for i in range(model.njnt)]
    assert names == robot.joint_names
    pmodel, pdata = robot.model, robot.model.createData()
    a = robot.frame_id(robot.loop_frames[0])
    pin.framesForwardKinematics(pmodel, pdata, robot.q_grasp)
    offset = pdata.oMf[a].actInv(robot.object_placement())  # the object on frame A at the grasp
    pin.framesForwardKinematics(pmodel, pdata, q)
    p = (pdata.oMf[a] * offset).translation
    np.testing.assert_allclose(configuration.data.site_xpos[sid], p, atol=1e-9)


@pytest.mark.parametrize("name", ["point_on_plane", "point_on_plane_tilting"])
def test_pink_and_mink_on_a_plane_match_placo(name: str) -> None:
    placo = _runs(name, "placo")
    for peer in ("pink", "mink"):
        run = _runs(name, peer)
        assert run.status == "ok" and run.steps == placo.steps
        assert run.task_error[-1] < 1e-10
        assert float(np.abs(run.q - placo.q).max()) < SAME_PLANE_Q
        assert float(np.abs(run.task_error - placo.task_error).max()) < SAME_PLANE_ERROR


def test_the_scenarios_priority_makes_the_peers_task_hard() -> None:
    """priority="scenario" on point_on_plane (hard): Pink's and mink's plane row an equality of
    their QP, PlaCo's task hard, each reaching the plane as its soft run does, the three together
    to 1e-8 rad; an unknown priority is refused in words."""
    scenario = spec.load("point_on_plane", ["controller.null_space=false"])
    runs = {p: run_peer(scenario, p, priority="scenario") for p in ("placo", "pink", "mink")}
    for run in runs.values():
        assert run.status == "ok" and run.steps == scenario.steps and run.task_error[-1] < 1e-10
    assert float(np.abs(runs["pink"].q - runs["placo"].q).max()) < SAME_PLANE_Q
    assert float(np.abs(runs["mink"].q - runs["placo"].q).max()) < SAME_PLANE_Q
    with pytest.raises(
        ScenarioError, match="priority: expected one of soft, hard, scenario, got 'firm'"
    ):
        run_peer(scenario, "pink", priority="firm")


def test_the_clamp_is_the_controllers() -> None:
    """Synthetic steps against the bounds computed by hand: a q̇ beyond ±q̇_max is cut to it, a q
    beyond its limit put on it, a q outside its range never steps further out, an inside step
    unchanged; with ``enabled = False`` nothing changes."""
    robot, q0 = runner.build_robot(spec.load("point_to_point"))
    dt = 0.01
    clamp = Clamp(robot, dt, joint_limits=True, velocity_limits=True)
    vmax, lower, upper = robot.velocity_limit, robot.lower, robot.upper
    q = q0.copy()
    fast = q + 2.0 * vmax * dt  # twice the speed limit on every joint
    np.testing.assert_allclose(clamp(q, fast), np.minimum(q + vmax * dt, upper), rtol=0, atol=1e-15)
    assert clamp.changed == 1
    at = upper.copy()
    beyond = at + 0.5 * vmax * dt  # within the speed, beyond the position limit
    np.testing.assert_array_equal(clamp(at, beyond), upper)
    outside = upper + 0.1
    np.testing.assert_array_equal(clamp(outside, outside + 0.01 * vmax * dt), outside)
    inside = q + 0.1 * vmax * dt
    inside = np.clip(inside, lower, upper)
    np.testing.assert_array_equal(clamp(q, inside), inside)
    assert clamp.changed == 3 and clamp.largest == pytest.approx(float((vmax * dt).max()))
    off = Clamp(robot, dt, joint_limits=True, velocity_limits=True, enabled=False)
    assert off(q, fast) is fast and "none" in off.describe(1)


def test_a_peer_beyond_a_limit_is_clamped_and_its_row_says_so() -> None:
    """point_to_point_limits: mink's ConfigurationLimit lets q pass a joint limit by 7.1e-7 rad
    (201 of 400 steps, +raw); clamped, no step passes it and the row's warning counts the steps."""
    scenario = spec.load("point_to_point_limits", ["controller.null_space=false"])
    raw, clamped = run_peer(scenario, "mink+raw"), run_peer(scenario, "mink")
    excess = float(np.maximum(raw.q - raw.upper, raw.lower - raw.q).max())
    assert 1e-7 < excess < 1e-5 and raw.violations > 100
    assert raw.solver == "mink/daqp+raw" and raw.warnings[0].startswith("post-processing: none")
    assert clamped.violations == 0 and clamped.violation.max() <= 1e-12
    assert clamped.warnings[0].startswith("post-processing: the clamp of qpctrl's controller")
    found = re.search(r"(\d+) of (\d+) steps changed, by at most (\S+) rad", clamped.warnings[0])
    assert found is not None and int(found[2]) == clamped.steps
    assert int(found[1]) > 0 and float(found[3]) == pytest.approx(excess, rel=0.5)


def test_peer_names_are_checked_and_named_in_the_row() -> None:
    assert parse_peer("pink").label == "pink/daqp"
    assert parse_peer("mink/proxqp@ours").options()["eps_abs"] == 1e-10  # our registry's proxqp
    assert parse_peer("mink/daqp@ours+raw").label == "mink/daqp@ours+raw"
    assert parse_peer("placo").label == "placo"
    for bad, words in (
        ("placo@ours", "PlaCo has its own solver"),
        ("mink/", "is not a peer"),
        ("drake", "is not a peer"),
        ("mink/nosuch", "mink's backend 'nosuch' is not an installed qpsolvers solver"),
    ):
        with pytest.raises(ScenarioError, match=f"--solvers: {bad!r}.*{words}"):
            parse_peer(bad)


def test_compare_on_a_plane_has_a_result_in_every_row(tmp_path: Path) -> None:
    out = tmp_path / "table.csv"
    solvers = "daqp-direct,reference,placo,pink,mink"
    res = cli(["compare", "point_on_plane", "--solvers", solvers, "--quiet", "--csv", str(out)])
    assert res.code == 0, res.err
    rows = list(csv.DictReader(out.open()))
    assert [r["solver"] for r in rows] == [
        "daqp-direct",
        "reference",
        "placo",
        "pink/daqp",
        "mink/daqp",
    ]
    for r in rows:
        assert r["status"] == "ok" and float(r["final_task_error"]) < 1e-9, r
