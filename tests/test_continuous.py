"""Continuous joints (qpctrl.models.joints): carried by their angle, checked against pinocchio's own
unbounded revolute joints (nq = 2) on the original model.

References, none of them reading qpctrl's conversion: pinocchio's placements, CRBA, RNEA, frame
Jacobians and constrained dynamics (``constraintDynamics`` with a 6-D rigid constraint between the
loop frames) on the URDF's model as pinocchio loads it, at the configuration (cos θ, sin θ) written
out here; the compiled step against the Python step; the URDF written back parsed by pinocchio.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

import qpctrl
from qpctrl.constraints import JointPositionLimits, LoopClosure, VelocityLimits
from qpctrl.control import Controller
from qpctrl.dynamics import ClosedLoopDynamics
from qpctrl.errors import ModelError
from qpctrl.kinematics import ClosedChain
from qpctrl.models import from_urdf, joints, resolve_path
from qpctrl.models.loading import parse_urdf
from qpctrl.tasks import PostureTask

PR2 = "package://pr2_description/urdf/pr2.urdf"
ROLLS = ("l_forearm_roll_joint", "l_wrist_roll_joint", "r_forearm_roll_joint", "r_wrist_roll_joint")


@pytest.fixture(scope="module")
def pr2_urdf() -> pin.Model:
    try:
        resolve_path(PR2)
    except ModelError:
        pytest.skip("example-robot-data's PR2 is not installed")
    return parse_urdf(PR2)


def pinocchio_q(model: pin.Model, q: np.ndarray) -> np.ndarray:
    """pinocchio's configuration of ``model`` for one angle per joint, written out here: (cos θ,
    sin θ) for an unbounded revolute joint (not joints.to_pinocchio: the reference's own)."""
    out = []
    for j in range(1, model.njoints):
        joint = model.joints[j]
        theta = q[joint.idx_v]
        out += [math.cos(theta), math.sin(theta)] if joint.nq == 2 else [theta]
    return np.array(out)


def run_both(
    robot: qpctrl.Robot, tasks: Any, implementation: str, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """q and q̇ of ``steps`` steps from the grasp of a controller with ``tasks()``, the loop
    closure, the position limits and the velocity bounds, run by ``implementation``."""
    c = Controller(robot, tasks(), [LoopClosure(robot), JointPositionLimits(robot),
                   VelocityLimits(robot)], dt=0.01, implementation=implementation)  # fmt: skip
    q = robot.q_grasp.copy()
    qs, qds = np.zeros((steps, robot.nq)), np.zeros((steps, robot.nq))
    for k in range(steps):
        res = c.step(q)
        assert res.implementation == implementation, c.python_reason
        q = qs[k] = res.q
        qds[k] = res.qdot
    return qs, qds


def test_the_angle_model_is_pinocchio_s_at_every_angle(pr2_urdf: pin.Model) -> None:
    """PR2 as pinocchio loads it (34 coordinates, 30 velocities, four continuous rolls) against
    its angle model (30 and 30): every frame's placement, the mass matrix, RNEA and the grippers'
    Jacobians the same at random states, the continuous angles drawn over ±7 rad (past ±π); the
    limits, names and frames kept; to/from_pinocchio inverse to each other up to a turn."""
    full = pr2_urdf
    assert (full.nq, full.nv) == (34, 30)
    assert joints.continuous_names(full) == list(ROLLS)
    model = joints.angles_for_continuous(full)
    assert (model.nq, model.nv) == (30, 30) and model.nframes == full.nframes
    assert [str(n) for n in model.names] == [str(n) for n in full.names]
    assert [str(f.name) for f in model.frames] == [str(f.name) for f in full.frames]
    rolls = [model.joints[model.getJointId(n)].idx_q for n in ROLLS]
    assert np.all(np.isneginf(model.lowerPositionLimit[rolls]))
    assert np.all(np.isposinf(model.upperPositionLimit[rolls]))
    others = np.setdiff1d(np.arange(model.nq), rolls)
    full_lo = np.array(
        [full.lowerPositionLimit[full.joints[j].idx_q] for j in range(1, full.njoints)]
    )
    assert np.array_equal(model.lowerPositionLimit[others], full_lo[others])
    assert np.array_equal(model.velocityLimit, full.velocityLimit)
    assert np.array_equal(model.effortLimit, full.effortLimit)
    rng = np.random.default_rng(3)
    d_full, d_ang = full.createData(), model.createData()
    grippers = [full.getFrameId(f) for f in ("l_gripper_tool_frame", "r_gripper_tool_frame")]
    for _ in range(5):
        q = rng.uniform(-1.0, 1.0, model.nq)
        q[rolls] = rng.uniform(-7.0, 7.0, len(rolls))
        v, a = rng.normal(size=model.nv), rng.normal(size=model.nv)
        qp = pinocchio_q(full, q)
        pin.framesForwardKinematics(full, d_full, qp)
        pin.framesForwardKinematics(model, d_ang, q)
        for f in range(full.nframes):
            np.testing.assert_allclose(
                d_ang.oMf[f].homogeneous, d_full.oMf[f].homogeneous, rtol=0, atol=1e-12
            )
        M_full = pin.crba(full, d_full, qp)
        M_ang = pin.crba(model, d_ang, q)
        np.testing.assert_allclose(np.triu(M_ang), np.triu(M_full), rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            pin.rnea(model, d_ang, q, v, a), pin.rnea(full, d_full, qp, v, a), rtol=0, atol=1e-10
        )
        pin.computeJointJacobians(full, d_full, qp)
        pin.computeJointJacobians(model, d_ang, q)
        for f in grippers:
            np.testing.assert_allclose(
                pin.getFrameJacobian(model, d_ang, f, pin.LOCAL_WORLD_ALIGNED),
                pin.getFrameJacobian(full, d_full, f, pin.LOCAL_WORLD_ALIGNED),
                rtol=0, atol=1e-12,
            )  # fmt: skip
        np.testing.assert_allclose(joints.to_pinocchio(full, q), qp, rtol=0, atol=1e-15)
        back = joints.from_pinocchio(full, qp)
        turns = (q - back) / (2 * math.pi)
        np.testing.assert_allclose(turns, np.round(turns), rtol=0, atol=1e-12)
        assert np.all(np.abs(back[rolls]) <= math.pi)


def test_an_unaligned_continuous_joint_and_what_is_refused() -> None:
    """A hand-made URDF: a continuous joint about an unaligned axis, a revolute and a floating
    joint. Its angle model moves as pinocchio's; ``Robot`` refuses the (cos, sin) form
    and says how to carry it; ``from_urdf`` refuses the floating joint by name, type and fix, and
    takes the model once it is locked."""
    axis = np.array([0.6, 0.8, 0.0])
    inertial = ('<inertial><mass value="0.5"/><inertia ixx="0.01" iyy="0.01" izz="0.002" '
                'ixy="0" ixz="0" iyz="0"/></inertial>')  # fmt: skip
    urdf = f"""<robot name="hand_made"><link name="base"/>
      <link name="a">{inertial}</link><link name="b">{inertial}</link><link name="c">{inertial}</link>
      <link name="tip"/>
      <joint name="spin" type="continuous"><parent link="base"/><child link="a"/>
        <axis xyz="0.6 0.8 0"/><limit effort="3" velocity="2"/></joint>
      <joint name="bend" type="revolute"><parent link="a"/><child link="b"/>
        <origin xyz="0 0 0.3"/><axis xyz="1 0 0"/>
        <limit lower="-1" upper="1" effort="5" velocity="2"/></joint>
      <joint name="ball" type="floating"><parent link="b"/><child link="c"/>
        <origin xyz="0 0.2 0"/></joint>
      <joint name="tip_joint" type="fixed"><parent link="c"/><child link="tip"/>
        <origin xyz="0.1 0 0"/></joint>
    </robot>"""
    m = pin.buildModelFromXML(urdf)
    assert str(m.joints[1].shortname()) == "JointModelRevoluteUnboundedUnaligned"
    assert str(m.joints[3].shortname()) == "JointModelFreeFlyer"
    angles = joints.angles_for_continuous(m)
    assert str(angles.joints[1].shortname()) == "JointModelRevoluteUnaligned"
    np.testing.assert_allclose(angles.joints[1].extract().axis, axis)
    d1, d2 = m.createData(), angles.createData()
    for theta in (-4.0, 0.3, 2.9):
        free = np.concatenate(
            ([0.1, -0.2, 0.05], pin.Quaternion(pin.utils.rotate("y", 0.4)).coeffs())
        )
        q_pin = np.concatenate(([math.cos(theta), math.sin(theta), 0.5], free))
        q_ang = np.concatenate(([theta, 0.5], free))
        pin.framesForwardKinematics(m, d1, q_pin)
        pin.framesForwardKinematics(angles, d2, q_ang)
        tip = m.getFrameId("tip")
        np.testing.assert_allclose(d2.oMf[tip].homogeneous, d1.oMf[tip].homogeneous, atol=1e-14)
    with pytest.raises(ModelError, match=r"spin.*angles_for_continuous"):
        qpctrl.Robot(name="hand_made", model=pin.buildReducedModel(m, [3], pin.neutral(m)))
    with pytest.raises(ModelError) as err:
        from_urdf(m, joints=["spin", "ball"])
    text = str(err.value)
    assert text.startswith("joints:") and "ball (FreeFlyer, 7 coordinates)" in text
    assert "revolute, prismatic and continuous" in text and "Lock them" in text
    with pytest.raises(ModelError, match=r"^urdf: .*ball \(FreeFlyer"):
        from_urdf(m)
    robot = from_urdf(m, contacts=("tip", "a"), joints=["spin", "bend"])
    assert robot.nq == 2 and robot.continuous == ("spin",)
    assert robot.limited.tolist() == [False, True]
    assert robot.middle.tolist() == [0.0, 0.0]


def test_pr2_as_shipped_winds_a_continuous_joint_past_pi(pr2_urdf: pin.Model) -> None:
    """The catalogue's PR2 (its URDF unedited) holding the object, a posture task turning its
    left wrist roll 4 rad on (past π): the roll winds through ±π with no position limit, at most
    its velocity bound; the loop stays closed to 1e-7 m; the compiled step and the Python step,
    each from its own run, agree to 1e-9 rad over the whole run."""
    robot = qpctrl.load("pr2")
    assert set(ROLLS) == set(robot.continuous)
    i = robot.joint_names.index("l_wrist_roll_joint")
    q0 = robot.q_grasp.copy()
    target = q0.copy()
    target[i] += 4.0

    def tasks() -> list[Any]:
        return [PostureTask(robot, target[[i]], joints=["l_wrist_roll_joint"], gain=0.5,
                            weight=1.0)]  # fmt: skip

    runs = {impl: run_both(robot, tasks, impl, 400) for impl in ("compiled", "python")}
    q_run, qd_run = runs["compiled"]
    assert np.abs(q_run - runs["python"][0]).max() <= 1e-9
    roll = q_run[:, i]
    assert roll.max() > math.pi + 0.5 and abs(roll[-1] - (q0[i] + 4.0)) < 0.05
    vmax = robot.velocity_limit
    assert np.all(np.abs(qd_run) <= vmax * (1 + 1e-9))
    assert np.abs(qd_run[:, i]).max() > 0.5 * vmax[i]  # it moved, bound or not
    gaps = [robot.loop_gap(row)[0] for row in q_run[::10]]
    assert max(gaps) <= 1e-7
    limited = robot.limited
    assert np.all(q_run[:, limited] >= robot.lower[limited])
    assert np.all(q_run[:, limited] <= robot.upper[limited])


def test_pr2_closed_loop_dynamics_against_pinocchio_s_on_the_urdf(pr2_urdf: pin.Model) -> None:
    """000 §4's direct model on PR2's angle model against pinocchio's constrained dynamics on the
    URDF's own model (the same joints locked, the grasp frame added where qpctrl put it), at
    random closed states near the stored grasp with the rolls a turn on: q̈ the same to 1e-8."""
    robot = qpctrl.load("pr2")
    names = robot.joint_names
    locked = [full_id for full_id in range(1, pr2_urdf.njoints)
              if str(pr2_urdf.names[full_id]) not in names]  # fmt: skip
    at: list[
        float
    ] = []  # the locked joints where qpctrl locks them: 0, or mid-range where 0 is outside
    for j in range(1, pr2_urdf.njoints):
        joint, iq = pr2_urdf.joints[j], pr2_urdf.joints[j].idx_q
        lo, hi = pr2_urdf.lowerPositionLimit[iq], pr2_urdf.upperPositionLimit[iq]
        at += [1.0, 0.0] if joint.nq == 2 else [0.0 if lo <= 0.0 <= hi else 0.5 * (lo + hi)]
    reference = pin.buildReducedModel(pr2_urdf, locked, np.array(at))
    assert [str(n) for n in reference.names][1:] == names
    grasp = robot.model.frames[robot.model.getFrameId(robot.loop_frames[0])]
    ref_a = reference.addFrame(
        pin.Frame("grasp_ref", grasp.parentJoint, 0, grasp.placement, pin.FrameType.OP_FRAME)
    )
    b = reference.frames[reference.getFrameId(robot.loop_frames[1])]
    contact = pin.RigidConstraintModel(
        pin.ContactType.CONTACT_6D, reference, grasp.parentJoint, grasp.placement, b.parentJoint,
        b.placement, pin.LOCAL,
    )  # fmt: skip
    assert reference.frames[ref_a].parentJoint == grasp.parentJoint
    scheme = [1, 2, 3, 4, 6, 7, 9, 14]  # passive: q5, q8, q10-q13 (not both wrist rolls)
    dyn = ClosedLoopDynamics(robot, scheme, object_mass=0.0)  # (the reference holds none)
    a = list(dyn.actuated)
    chain = ClosedChain(robot)
    rng = np.random.default_rng(11)
    rolls = [names.index(n) for n in ROLLS]
    for _ in range(3):
        q = robot.q_grasp.copy()
        q[rolls] += 2 * math.pi * rng.choice([-1.0, 1.0], len(rolls))  # the same posture a turn on
        chain.update(q)
        _, _, vt = np.linalg.svd(chain.J_c)
        v = vt[6:].T @ rng.normal(size=robot.nq - 6)  # a velocity that keeps the loop closed
        v *= 0.5 / np.linalg.norm(v)
        tau_a = rng.normal(0.0, 2.0, dyn.n)
        qdd = dyn.accelerations(q, v, tau_a)
        tau = np.zeros(robot.nq)
        tau[a] = tau_a
        data = reference.createData()
        models, datas = [contact], [contact.createData()]
        pin.initConstraintDynamics(reference, data, models)
        ref = pin.constraintDynamics(reference, data, pinocchio_q(reference, q), v, tau, models,
                                     datas, pin.ProximalSettings(1e-14, 0.0, 1))  # fmt: skip
        scale = max(1.0, float(np.abs(qdd).max()))
        assert np.abs(qdd - np.asarray(ref)).max() <= 1e-8 * scale


def test_the_urdf_written_back_has_continuous_joints(pr2_urdf: pin.Model, tmp_path: Path) -> None:
    """``to_urdf`` writes each continuous joint as a URDF continuous joint (no lower or upper),
    which pinocchio loads as its unbounded revolute joint and from_urdf carries by its angle again,
    with the same placements; for the peers (``continuous_as="revolute"``) as a revolute joint
    with limits ±WIDE_LIMIT."""
    import xml.etree.ElementTree as ET

    from qpctrl.models.urdf import WIDE_LIMIT

    robot = qpctrl.load("pr2")
    text = robot.to_urdf(tmp_path / "pr2.urdf")
    root = ET.fromstring(text)
    kinds = {j.get("name"): j for j in root.iter("joint")}
    for name in ROLLS:
        assert kinds[name].get("type") == "continuous"
        limit = kinds[name].find("limit")
        assert limit is not None and "lower" not in limit.attrib and "velocity" in limit.attrib
    assert kinds["l_elbow_flex_joint"].get("type") == "revolute"
    back_model = pin.buildModelFromUrdf(str(tmp_path / "pr2.urdf"))
    assert joints.continuous_names(back_model) == list(ROLLS)
    back = from_urdf(tmp_path / "pr2.urdf", contacts=robot.loop_frames)
    assert back.joint_names == robot.joint_names and back.continuous == robot.continuous
    rng = np.random.default_rng(4)
    q = robot.random_configuration(rng)
    q[[robot.joint_names.index(n) for n in ROLLS]] += 5.0
    d1, d2 = robot.model.createData(), back.model.createData()
    pin.framesForwardKinematics(robot.model, d1, q)
    pin.framesForwardKinematics(back.model, d2, q)
    for name in robot.loop_frames:
        np.testing.assert_allclose(
            d2.oMf[back.model.getFrameId(name)].homogeneous,
            d1.oMf[robot.model.getFrameId(name)].homogeneous, rtol=0, atol=1e-12,
        )  # fmt: skip
    wide = ET.fromstring(robot.to_urdf(continuous_as="revolute"))
    roll = next(j for j in wide.iter("joint") if j.get("name") == ROLLS[0])
    limit = roll.find("limit")
    assert roll.get("type") == "revolute" and limit is not None
    assert float(limit.get("lower", "nan")) == -WIDE_LIMIT
    with pytest.raises(ValueError, match="continuous_as: expected 'continuous' or 'revolute'"):
        robot.to_urdf(continuous_as="angle")


def test_a_pr2_scenario_runs_compares_and_analyses(pr2_urdf: pin.Model, tmp_path: Path) -> None:
    """The grasp finder on PR2's URDF as shipped writes a scenario that ``qpctrl run``,
    ``compare`` (PlaCo and Pink included, on the exported URDF) and ``analyze --scenario`` take:
    every value finite (the continuous joints have no margin entry), the closure within 1e-7 m,
    no violation, mobility 8."""
    from qpctrl.scenarios.cli import main

    arm = ("shoulder_pan_joint", "shoulder_lift_joint", "upper_arm_roll_joint",
           "elbow_flex_joint", "forearm_roll_joint", "wrist_flex_joint", "wrist_roll_joint")  # fmt: skip
    names = [f"{s}_{j}" for s in "lr" for j in arm]
    path = tmp_path / "pr2.toml"
    assert main(["grasp", "--urdf", PR2, "--loop", "l_gripper_tool_frame,r_gripper_tool_frame",
                 "--joints", ",".join(names), "--starts", "4", "--out", str(path)]) == 0  # fmt: skip
    assert main(["run", str(path), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["passed"] and metrics["limit_violations"] == 0
    assert metrics["max_closure_position_error"] <= 1e-7
    assert set(metrics["joint_margins"]) == set(names) - set(ROLLS)
    table = tmp_path / "compare.csv"
    assert main(["compare", str(path), "--solvers", "daqp-direct,placo,pink", "--csv", str(table),
                 "--quiet"]) == 0  # fmt: skip
    rows = table.read_text().splitlines()
    assert len(rows) == 4 and all(",ok," in r for r in rows[1:]), rows
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["analyze", "--scenario", str(path), "--json"]) == 0
    assert "Infinity" not in out.getvalue() and "NaN" not in out.getvalue()
    data = json.loads(out.getvalue())
    assert data["mobility"]["agree"] and data["mobility"]["mobility"] == 8
    assert data["inside_limits"]


def wait_until(condition: Any, timeout: float = 60.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


def test_the_ui_shows_pr2_s_continuous_joints_without_limits(
    pr2_urdf: pin.Model, tmp_path: Path
) -> None:
    """The UI on the catalogue's PR2 (no browser: the server's own panel): it steps; the joint
    table says "none" for a continuous joint's limits and margin and gives the other joints' in
    degrees; the chart's series are finite, all joints normalised within [0, 1] (a continuous
    joint over one turn), a continuous joint's own without limit lines off its trace."""
    from qpctrl.ui import App
    from qpctrl.ui.panel import ALL_JOINTS

    path = tmp_path / "pr2_ui.toml"
    path.write_text(
        'name = "pr2_ui"\nmodel = "pr2"\nduration = 2.0\n[task]\ntype = "point_to_point"\n'
        'priority = "hard"\n[[task.waypoints]]\noffset = [0.0, 0.0, 0.03]\nduration = 1.0\n'
    )
    app = App(port=0, scenario=path)
    try:
        wait_until(lambda: app.session.result is not None, what="a first step")
        if app.session.playing:
            app.toggle_play()
        for _ in range(30):
            app.step_once()
        robot = app.session.world.robot
        assert set(robot.continuous) == set(ROLLS)
        rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[2:7]]
                for r in app.panel._joints_text().splitlines()[2:]}  # fmt: skip
        for name in ROLLS:
            assert rows[name][2:] == ["none", "none", "none"], rows[name]
            assert math.isfinite(float(rows[name][0]))
        elbow = robot.joint_names.index("l_elbow_flex_joint")
        assert float(rows["l_elbow_flex_joint"][2]) == pytest.approx(
            math.degrees(robot.lower[elbow]), abs=0.01
        )
        for choice in (ALL_JOINTS, "l_wrist_roll_joint"):
            app.panel.plot_choice.value = choice  # type: ignore[misc]
            series = app.panel._plot_data()
            assert all(np.all(np.isfinite(s)) for s in series), choice
            if choice == ALL_JOINTS:
                joints = np.array(series[1:-2])
                assert joints.min() >= 0.0 and joints.max() <= 1.0
            else:
                assert np.array_equal(series[2], series[1]) and np.array_equal(series[3], series[1])
    finally:
        app.close()


def test_pr2_with_its_prismatic_torso_runs_compiled(pr2_urdf: pin.Model) -> None:
    """PR2's prismatic torso lift kept beside the arms (15 joints: prismatic, revolute and
    continuous), the grasp taken at the stored one with the torso half-way up, the object point
    driven 5 cm down and forward: the compiled step runs (its kinematics take prismatic joints)
    and agrees with the Python step over the run; the torso moves, within its 13 mm/s bound and
    its range; the loop stays closed to 1e-7 m."""
    from qpctrl.kinematics import ObjectFrame
    from qpctrl.models import catalogue
    from qpctrl.tasks import ObjectPointTask

    entry = catalogue.ENTRIES["pr2"]
    grasp = {str(k): float(v) for k, v in catalogue.stored_grasps()["pr2"]["q"].items()}
    robot = from_urdf(PR2, loop=entry.loop, joints=["torso_lift_joint", *entry.joints],
                      q_grasp={**grasp, "torso_lift_joint": 0.15})  # fmt: skip
    assert robot.nq == 15 and robot.joint_names[0] == "torso_lift_joint"
    start = ObjectFrame(robot).initial.translation

    def tasks() -> list[Any]:
        point = ObjectPointTask(ObjectFrame(robot))
        point.set_target(start + np.array([0.03, 0.0, -0.05]))
        return [point]

    runs = {impl: run_both(robot, tasks, impl, 150) for impl in ("compiled", "python")}
    q_run, qd_run = runs["compiled"]
    assert np.abs(q_run - runs["python"][0]).max() <= 1e-9
    torso = q_run[:, 0]
    assert abs(torso[-1] - 0.15) > 1e-4  # it took part (0.7 mm here: the arms do most)
    assert np.all(np.abs(qd_run) <= robot.velocity_limit * (1 + 1e-9))
    assert torso.min() >= robot.lower[0] and torso.max() <= robot.upper[0]
    assert max(robot.loop_gap(row)[0] for row in q_run[::5]) <= 1e-7
