"""The grasp finder (issue 30): qpctrl.kinematics.grasp.find_grasp and ``qpctrl grasp``.

Every number is checked against an independent computation: the equations' Jacobians against
finite differences; a found grasp's geometry, margins and σ_min recomputed from pinocchio's own
frame placements and Jacobians with numpy's SVD; its score against a plain least-squares solve
from the middle of the ranges (scipy, written here), which the search must not do worse than; the
written scenario run by ``qpctrl run`` (the closure and the limits checked by the runner's own
checks, and the grasp frames' distance at [initial] recomputed here).
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.errors import ModelError
from qpctrl.kinematics import grasp as gr
from qpctrl.models import Robot, from_urdf
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.cli import capture

URDF = "package://talos_data/robots/talos_reduced.urdf"
LOOP = ("gripper_left_base_link", "gripper_right_base_link")
ARMS = [f"arm_{side}_{i}_joint" for side in ("left", "right") for i in range(1, 8)]
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@pytest.fixture(scope="module")
def talos() -> Robot:
    return from_urdf(URDF, contacts=LOOP, joints=ARMS)


@pytest.fixture(scope="module")
def found(talos: Robot) -> gr.Grasp:
    return gr.find_grasp(talos, starts=6, seed=1)


def _fd(fn: Callable[[np.ndarray], np.ndarray], q: np.ndarray, h: float = 1e-7) -> np.ndarray:
    return np.array([(fn(q + h * e) - fn(q - h * e)) / (2 * h) for e in np.eye(len(q))]).T


def test_the_equations_jacobians_are_their_finite_differences(talos: Robot) -> None:
    axes = (gr.approach_axis(talos, LOOP[0]), gr.approach_axis(talos, LOOP[1]))
    problem = gr.GraspProblem(talos, LOOP, 0.2, np.array([0.4, 0.0, 0.1]), axes)
    rng = np.random.default_rng(3)
    for _ in range(3):
        q = rng.uniform(problem.lower, problem.upper)
        np.testing.assert_allclose(problem.jacobian(q), _fd(problem.residual, q), atol=1e-7)
        np.testing.assert_allclose(
            problem.search_jacobian(q), _fd(problem.search_residual, q), atol=1e-7
        )


def test_a_found_grasp_holds_the_object_as_asked(talos: Robot, found: gr.Grasp) -> None:
    """The geometry, the margins and σ_min recomputed from pinocchio's placements and Jacobians."""
    model = talos.model
    data = model.createData()
    q = found.q
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    a, b = (data.oMf[model.getFrameId(f)] for f in LOOP)
    d = a.rotation @ found.approach[0]
    assert np.linalg.norm(b.translation - a.translation - found.width * d) < 1e-9
    assert abs(d[2]) < 1e-9 and d[1] < -1 + 1e-9  # across: left gripper to right, along −y
    back = b.rotation @ found.approach[1]
    assert float(back @ -d) > 1 - 1e-12  # B points back at A
    np.testing.assert_allclose(0.5 * (a.translation + b.translation), found.centre, atol=1e-9)
    assert abs(np.linalg.norm(b.translation - a.translation) - found.width) < 1e-9
    lo, hi = np.array(talos.lower), np.array(talos.upper)
    assert np.all(q > lo) and np.all(q < hi)
    margins = np.minimum(q - lo, hi - q) / ((hi - lo) / 2)
    assert found.margin == pytest.approx(margins.min(), abs=1e-12)
    assert found.margin_joint == talos.joint_names[int(np.argmin(margins))]
    # σ_min of each arm's own columns, its linear rows over the shorter arm's length
    ja = pin.getFrameJacobian(model, data, model.getFrameId(LOOP[0]), LWA).copy()
    jb = pin.getFrameJacobian(model, data, model.getFrameId(LOOP[1]), LWA).copy()
    problem = gr.GraspProblem(talos, LOOP, found.width, found.centre, found.approach)
    scale = np.array([1 / problem.length] * 3 + [1.0] * 3)[:, None]
    left = [i for i, n in enumerate(talos.joint_names) if "left" in n]
    right = [i for i, n in enumerate(talos.joint_names) if "right" in n]
    sa = np.linalg.svd((scale * ja)[:, left], compute_uv=False)[-1]
    sb = np.linalg.svd((scale * jb)[:, right], compute_uv=False)[-1]
    sc = np.linalg.svd(scale * (ja - jb), compute_uv=False)[-1]
    assert found.sigma["arm A"] == pytest.approx(sa, rel=1e-9)
    assert found.sigma["arm B"] == pytest.approx(sb, rel=1e-9)
    assert found.sigma["closure"] == pytest.approx(sc, rel=1e-9)
    assert found.score == pytest.approx(min(margins.min(), sa, sb, sc), rel=1e-9)
    assert found.position_error < 1e-9 and found.facing_error < 1e-6
    assert found.converged >= 1 and found.starts == 7
    assert "facing each other" in found.report() and "σ_min" in found.report()


def test_the_search_does_no_worse_than_a_plain_solve(talos: Robot, found: gr.Grasp) -> None:
    """A least-squares solve of the same equations from the middle of the ranges (scipy, here):
    a grasp too, but the search's maximises the smallest margin and σ_min, so it scores at least
    as well."""
    from scipy.optimize import least_squares

    problem = gr.GraspProblem(talos, LOOP, found.width, found.centre, found.approach)
    lo, hi = problem.lower + 1e-6, problem.upper - 1e-6
    w = np.array([1, 1, 1, 0.1, 0.1, 0.1, 1, 1, 1])
    sol = least_squares(
        lambda q: w * problem.search_residual(q), problem.middle,
        jac=lambda q: w[:, None] * problem.search_jacobian(q), bounds=(lo, hi),
        xtol=1e-15, ftol=1e-15, gtol=1e-15,
    )  # fmt: skip
    if np.linalg.norm(problem.residual(sol.x)) < 1e-8 and problem.errors(sol.x)[2]:
        assert found.score >= problem.score(sol.x) - 1e-9
    assert found.score > 0.05  # away from the limits and the singularities


def test_the_grasp_found_runs_as_a_scenario(tmp_path: Path) -> None:
    """``qpctrl grasp`` writes a scenario that ``qpctrl run`` and ``qpctrl analyze --scenario``
    take as they are: the closure within the runner's default 1e-6 m, no violation, the target
    reached; [initial] holds the found q exactly (the frames ``width`` apart there)."""
    out = tmp_path / "talos_grasp.toml"
    r = capture(["grasp", "--urdf", URDF, "--loop", ",".join(LOOP), "--joints", ",".join(ARMS),
                 "--width", "0.25", "--starts", "4", "--out", str(out)])  # fmt: skip
    assert r.code == 0, r.err
    assert "facing each other" in r.err and f"wrote {out}" in r.err
    data = tomllib.loads(out.read_text())
    assert data["model"]["loop"] == list(LOOP) and data["model"]["joints"] == ARMS
    assert data["model"]["object"]["width"] == pytest.approx(0.25, abs=1e-9)
    robot = from_urdf(URDF, contacts=LOOP, joints=ARMS)
    q = robot.configuration(data["initial"])
    distance, _ = robot.loop_gap(q, LOOP)
    assert distance == pytest.approx(0.25, abs=1e-9)
    scenario_spec.load(out)  # parses
    run = capture(["run", str(out), "--out", str(tmp_path / "run")])
    assert run.code == 0, run.err + run.out
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    qp = metrics["runs"][0] if "runs" in metrics else metrics
    text = json.dumps(qp)
    assert '"limit_violations": 0' in text
    an = capture(["analyze", "--scenario", str(out)])
    assert an.code == 0, an.err
    assert "14 − 6 = 8" in an.out


def test_bad_input_is_named() -> None:
    cases = [
        (["--loop", "gripper_left_base,gripper_right_base_link"], "--loop: unknown frame"),
        (["--loop", "a"], "--loop: expected two frame names"),
        (["--width", "-0.1"], "--width: expected a length in (0, 10) m, got -0.1"),
        (["--centre", "1,2"], "--centre: expected x,y,z (3 numbers, m), got '1,2'"),
        (["--approach", "w,z"], "--approach[0]: expected an axis"),
        (["--starts", "0"], "--starts: expected a whole number in [1, 1000], got 0"),
        (["--centre", "5,0,0"], "no grasp found: none of"),
        (["--out", "/nowhere/x.toml"], "--out: expected a file path in an existing folder"),
    ]
    for extra, said in cases:
        args = ["grasp", "--urdf", URDF, "--loop", ",".join(LOOP), "--joints", ",".join(ARMS),
                "--starts", "2"]  # fmt: skip
        for flag in {extra[0]}:
            if flag in args:
                i = args.index(flag)
                del args[i : i + 2]
        r = capture([*args, *extra])
        assert r.code == 2, (extra, r.err)
        assert said in r.err, (extra, r.err)
    with pytest.raises(ValueError, match="object_offset: expected 3 finite numbers"):
        gr.find_grasp(
            from_urdf(URDF, contacts=LOOP, joints=ARMS), object_offset=[0, float("nan"), 0]
        )
    with pytest.raises(ModelError, match="loop: expected the two frames"):
        gr.find_grasp(URDF)


PANDA = "package://example-robot-data/robots/panda_description/urdf/panda.urdf"


def test_a_joint_nobody_gave_a_value_starts_inside_its_limits() -> None:
    """Panda's joint 4 has limits [−3.07, −0.07]: a posture nobody chose puts it at the middle of
    its range (not at 0, outside it), kept or locked, and no error blames lock=, a key the user
    never wrote."""
    from qpctrl.models import parse_urdf
    from qpctrl.models.loading import default_posture

    model = parse_urdf(PANDA)
    q = default_posture(model)
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    assert np.all(q >= lo) and np.all(q <= hi)
    j4 = model.joints[model.getJointId("panda_joint4")].idx_q
    assert lo[j4] > -3.1 and hi[j4] < 0.0
    assert q[j4] == pytest.approx(0.5 * (lo[j4] + hi[j4]))
    others = [i for i in range(model.nq) if lo[i] <= 0.0 <= hi[i]]
    assert np.all(q[others] == 0.0)
    # kept: the robot's default posture is inside the limits
    loop = ("panda_link7", "panda_hand")
    kept = from_urdf(PANDA, contacts=loop, joints=[f"panda_joint{i}" for i in range(1, 8)])
    assert kept.q_grasp[kept.joint_names.index("panda_joint4")] == pytest.approx(q[j4])
    kept.check_limits(kept.q_grasp, "q_grasp")
    # locked without a value: at the middle too (the hand frame's height says where joint 4 is)
    locked = from_urdf(PANDA, contacts=loop, joints=["panda_joint1", "panda_joint2"])
    data = locked.model.createData()
    pin.framesForwardKinematics(locked.model, data, np.zeros(2))
    full = model.createData()
    q_full = q.copy()
    pin.framesForwardKinematics(model, full, q_full)
    np.testing.assert_allclose(
        data.oMf[locked.model.getFrameId("panda_hand")].translation,
        full.oMf[model.getFrameId("panda_hand")].translation, atol=1e-12,
    )  # fmt: skip
    with pytest.raises(ModelError, match=r"lock.panda_joint4: 0 is outside the joint's limits"):
        from_urdf(PANDA, contacts=loop, joints=["panda_joint1"], lock={"panda_joint4": 0.0})


def test_the_app_finds_the_grasp_of_a_urdf_given_without_a_scenario() -> None:
    """``app.py --urdf FILE --loop A,B``: the scenario the UI opens first is the grasp's (written
    to a temporary folder); a missing --loop is named before anything starts."""
    from qpctrl.ui.app import _grasp_scenario, main

    path = Path(_grasp_scenario(URDF, ",".join(LOOP), ",".join(ARMS)))
    scenario = scenario_spec.load(path)
    assert scenario.urdf is not None and scenario.urdf.loop == LOOP
    robot = from_urdf(URDF, contacts=LOOP, joints=ARMS)
    distance, _ = robot.loop_gap(robot.configuration(scenario.initial), LOOP)
    assert scenario.urdf.width == pytest.approx(distance, abs=1e-12)
    assert main(["--urdf", URDF, "--port", "0"]) == 2
