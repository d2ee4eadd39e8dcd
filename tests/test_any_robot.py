"""Any dual-arm robot through every entry point: TALOS's two 7-DOF arms from example-robot-data's
URDF (a dev dependency), loaded by ``from_urdf``, analysed, run by scenario files through
``qpctrl run``, ``compare`` and ``analyze``; and every mistake in loading one named with its field.

Independent references: pinocchio's full model (the locked joints at their values) for the reduced
model's kinematics; the counting formulas for the mobility; numpy's rank of J_c.
"""

from __future__ import annotations

import json
import math
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import qpctrl
from qpctrl.analysis import mobility
from qpctrl.errors import ModelError
from qpctrl.kinematics import ClosedChain, ObjectFrame
from qpctrl.models import resolve_path
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.cli import main

URDF = "package://talos_data/robots/talos_reduced.urdf"
LOOP = ("gripper_left_base_link", "gripper_right_base_link")
ARMS = [f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 8)]
TORSO = ["torso_1_joint", "torso_2_joint"]
#: the grasp of the talos_lift scenario: grippers 0.28 m apart, forearms forward
GRASP = {
    "arm_left_1_joint": -0.3, "arm_left_2_joint": 0.5, "arm_left_3_joint": -0.4,
    "arm_left_4_joint": -2.0, "arm_right_1_joint": 0.3, "arm_right_2_joint": -0.5,
    "arm_right_3_joint": 0.4, "arm_right_4_joint": -2.0,
}  # fmt: skip


@pytest.fixture(scope="module")
def talos() -> qpctrl.Robot:
    return qpctrl.from_urdf(URDF, loop=LOOP, joints=ARMS, q_grasp=GRASP)


@pytest.fixture(scope="module")
def full_model() -> pin.Model:
    return pin.buildModelFromUrdf(str(resolve_path(URDF)))


def _full_q(full: pin.Model, values: dict[str, float]) -> np.ndarray:
    q = pin.neutral(full)
    for name, v in values.items():
        q[full.joints[full.getJointId(name)].idx_q] = v
    return q


def _cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


# -- from_urdf -------------------------------------------------------------------------------------
def test_talos_arms_load_closed_at_the_grasp(talos: qpctrl.Robot, full_model: pin.Model) -> None:
    assert talos.nq == 14 and talos.joint_names == ARMS
    assert talos.loop == ("grasp", LOOP[1]) and talos.contacts == LOOP
    distance, angle = talos.loop_gap(talos.q_grasp)
    assert distance < 1e-12 and angle < 1e-12
    # the reduced model's kinematics is the full model's with the other joints at 0
    rng = np.random.default_rng(1)
    data, full_data = talos.model.createData(), full_model.createData()
    for _ in range(5):
        q = talos.random_configuration(rng)
        pin.framesForwardKinematics(talos.model, data, q)
        pin.framesForwardKinematics(
            full_model, full_data, _full_q(full_model, dict(zip(ARMS, q, strict=True)))
        )
        for frame in (*LOOP, "arm_left_4_link"):
            a = data.oMf[talos.model.getFrameId(frame)]
            b = full_data.oMf[full_model.getFrameId(frame)]
            assert np.allclose(a.homogeneous, b.homogeneous, atol=1e-12)


def test_talos_mobility_four_ways(talos: qpctrl.Robot) -> None:
    """8 with the 14 arm joints (rank J_c 6), 10 with the torso's two joints, which move the object
    (its DOF stays 6) and so are not internal motions of the loop."""
    arms = mobility(talos, samples=4)
    assert arms.agree and arms.mobility == 8 and arms.rank.generic_rank == 6
    chain = ClosedChain(talos)
    chain.update(talos.q_grasp)
    assert np.linalg.matrix_rank(chain.J_c, 1e-9) == 6
    assert arms.screw.object_dof == 6 and arms.screw.internal == 2
    with_torso = qpctrl.from_urdf(URDF, loop=LOOP, joints=TORSO + ARMS, q_grasp=GRASP)
    m = mobility(with_torso, samples=4)
    assert (m.cgk.mobility, m.rank.mobility, m.gogu.mobility, m.screw.mobility) == (10,) * 4
    assert m.screw.object_dof == 6 and m.screw.internal == 4


def test_lock_values_and_q_grasp_by_name(full_model: pin.Model) -> None:
    lock = {"torso_1_joint": 0.3, "torso_2_joint": 0.1}
    robot = qpctrl.from_urdf(URDF, loop=LOOP, joints=ARMS, lock=lock, q_grasp=GRASP)
    vector = qpctrl.from_urdf(URDF, loop=LOOP, joints=ARMS, lock=lock,
                              q_grasp=robot.configuration(GRASP))  # fmt: skip
    np.testing.assert_array_equal(robot.q_grasp, vector.q_grasp)
    data, full_data = robot.model.createData(), full_model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q_grasp)
    pin.framesForwardKinematics(full_model, full_data, _full_q(full_model, {**lock, **GRASP}))
    for frame in LOOP:
        a = data.oMf[robot.model.getFrameId(frame)].translation
        assert np.allclose(a, full_data.oMf[full_model.getFrameId(frame)].translation, atol=1e-12)
    # lock= alone locks only those joints: the others (legs, head, grippers too) stay movable
    most = qpctrl.from_urdf(URDF, contacts=LOOP, lock={"head_1_joint": 0.0, "head_2_joint": 0.0})
    assert most.nq == full_model.nq - 2


def test_object_placement(talos: qpctrl.Robot) -> None:
    mid = ObjectFrame(talos).initial
    a, b = (talos.frame_id(f) for f in LOOP)
    data = talos.model.createData()
    pin.framesForwardKinematics(talos.model, data, talos.q_grasp)
    centre = 0.5 * (data.oMf[a].translation + data.oMf[b].translation)
    assert np.allclose(mid.translation, centre, atol=1e-12) and np.allclose(mid.rotation, np.eye(3))
    placed = pin.SE3(pin.rpy.rpyToMatrix(0.1, 0.0, 0.2), centre + np.array([0.0, 0.0, 0.05]))
    robot = qpctrl.from_urdf(URDF, loop=LOOP, joints=ARMS, q_grasp=GRASP, object=placed)
    assert ObjectFrame(robot).initial.isApprox(placed, 1e-12)
    # the object rides on the hands: after a closed motion it is where both hands put it
    moved = qpctrl.from_urdf(
        URDF, loop=LOOP, joints=ARMS, q_grasp=GRASP, object_offset=[0, 0, 0.05]
    )
    assert np.allclose(
        ObjectFrame(moved).initial.translation, centre + np.array([0.0, 0.0, 0.05]), atol=1e-12
    )


def test_a_loop_open_at_the_grasp_posture_is_refused_at_load_time() -> None:
    with pytest.raises(ModelError) as info:
        qpctrl.from_urdf(URDF, loop=LOOP, joints=ARMS)  # q_grasp forgotten: all joints at 0
    message = str(info.value)
    assert "are 0.588 m and 3.142 rad apart at its grasp posture" in message
    assert "Give q_grasp=" in message and "call robot.grasp(q)" in message


def test_unknown_names_give_the_closest_ones_only(full_model: pin.Model) -> None:
    with pytest.raises(KeyError) as info:
        qpctrl.from_urdf(URDF, loop=("gripper_left_base", LOOP[1]), joints=ARMS, q_grasp=GRASP)
    message = info.value.args[0]
    assert message.startswith("loop: unknown frame 'gripper_left_base' in model 'talos'; closest: ")
    assert "'gripper_left_base_link'" in message and message.count(",") <= 4
    assert len(message) < 400  # not the model's hundreds of frames
    with pytest.raises(ModelError, match=r"joints: unknown joint 'arm_left_8_joint'.*closest"):
        qpctrl.from_urdf(URDF, contacts=LOOP, joints=[*ARMS[:6], "arm_left_8_joint"])
    with pytest.raises(ModelError, match=r"lock: unknown joint 'torso_3_joint'.*'torso_1_joint'"):
        qpctrl.from_urdf(URDF, contacts=LOOP, joints=ARMS, lock={"torso_3_joint": 0.0})
    with pytest.raises(KeyError, match=r"q_grasp: unknown joint 'torso_1_joint'"):
        qpctrl.from_urdf(URDF, loop=LOOP, joints=ARMS, q_grasp={"torso_1_joint": 0.1})


def test_bad_values_are_named() -> None:
    with pytest.raises(
        ModelError,
        match=r"lock\.torso_2_joint: 1 is outside the joint.s limits \[-0\.261799, 0\.785398\]",
    ):
        qpctrl.from_urdf(URDF, contacts=LOOP, joints=ARMS, lock={"torso_2_joint": 1.0})
    with pytest.raises(ValueError, match=r"q_grasp\.arm_left_4_joint: 0\.5 is outside"):
        qpctrl.from_urdf(URDF, loop=LOOP, joints=ARMS, q_grasp={**GRASP, "arm_left_4_joint": 0.5})
    with pytest.raises(ModelError, match=r"urdf: no URDF file at '/nowhere/robot.urdf'"):
        qpctrl.from_urdf("/nowhere/robot.urdf", loop=LOOP)
    with pytest.raises(ModelError, match=r"package 'no_such_data' not found"):
        qpctrl.from_urdf("package://no_such_data/robot.urdf", loop=LOOP)
    with pytest.raises(ModelError, match=r"lock: joints both kept"):
        qpctrl.from_urdf(URDF, contacts=LOOP, joints=ARMS, lock={ARMS[0]: 0.0})


def test_a_urdf_that_does_not_parse_names_the_line(tmp_path: Path) -> None:
    broken = tmp_path / "broken.urdf"
    broken.write_text('<robot name="x">\n  <link name="a">\n  </lnk>\n</robot>\n')
    with pytest.raises(ModelError, match=r"is not valid XML: mismatched tag: line 3, column 4$"):
        qpctrl.from_urdf(broken, loop=("a", "b"))
    odd = tmp_path / "odd.urdf"
    odd.write_text('<robot name="x"><joint name="j" type="revolute"><parent link="a"/>'
                   '<child link="b"/></joint></robot>')  # fmt: skip
    with pytest.raises(ModelError, match=r"pinocchio cannot build a model from"):
        qpctrl.from_urdf(odd, loop=("a", "b"))
    with pytest.raises(ModelError, match=r"not a URDF: its root element is <sdf>"):
        (tmp_path / "w.urdf").write_text("<sdf/>")
        qpctrl.from_urdf(tmp_path / "w.urdf", loop=("a", "b"))


# -- the controller on TALOS ----------------------------------------------------------------------
@pytest.mark.parametrize("solver", qpctrl.available_solvers())
def test_talos_lift_with_every_backend(solver: str) -> None:
    """The shipped talos_lift scenario (a box 5 cm up and back, level): the closure within 1e-7 m,
    no limit or velocity violation, the target reached, with every backend and the reference."""
    result = qpctrl.run_scenario("talos_lift", solver=solver)
    assert result.status == "ok" and result.steps == 500
    assert result.closure_position.max() <= 1e-7 and result.closure_rotation.max() <= 1e-6
    assert result.violations == 0 and float(result.violation.max()) == 0.0
    assert result.task_error[-1] <= 1e-4 and result.passed
    # it lifted: the object went up 5 cm (the target's apex) and came back
    talos_open = runner.build_robot(result.scenario)[0]
    chain = ClosedChain(talos_open)
    obj = ObjectFrame(talos_open)
    heights = []
    for q in result.q[::10]:
        chain.update(q)
        obj.update(chain)
        heights.append(obj.position[2] - obj.initial.translation[2])
    assert max(heights) == pytest.approx(0.05, abs=1e-4) and abs(heights[-1]) < 1e-4


# -- scenario files and the command line ------------------------------------------------------------
def _scenario_file(tmp_path: Path, urdf: str, **model: object) -> Path:
    """talos_lift's first move (5 cm up in 1.5 s, held 0.5 s) with its URDF at ``urdf`` (relative to
    the file) and ``model`` keys."""
    text = (Path(qpctrl.__file__).parents[1] / "scenarios" / "talos_lift.toml").read_text()
    data = tomllib.loads(text)
    data["model"].update({"urdf": urdf, **model})
    data["duration"] = 2.0
    lines = [f"name = {json.dumps(data['name'])}", f"duration = {data['duration']}", "[model]"]
    for key, value in data["model"].items():
        if isinstance(value, dict):
            continue
        lines.append(f"{key} = {json.dumps(value)}")
    for key, value in data["model"].items():
        if isinstance(value, dict):
            lines.append(f"[model.{key}]")
            lines += [f"{k} = {json.dumps(v)}" for k, v in value.items()]
    lines.append("[initial]")
    lines += [f"{k} = {v}" for k, v in data["initial"].items()]
    lines += ["[task]", 'type = "object_pose"', 'priority = "hard"', "[[task.waypoints]]",
              "offset = [0.0, 0.0, 0.05]", "duration = 1.5", "hold = 0.5"]  # fmt: skip
    lines += ["[checks]", "closure_position = 1e-7", "[outputs]", "plots = false"]
    path = tmp_path / "lift.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def local_urdf(tmp_path: Path) -> str:
    """The TALOS URDF copied next to the scenario file (a user's own robot), by relative path."""
    (tmp_path / "robots").mkdir()
    shutil.copy(resolve_path(URDF), tmp_path / "robots" / "talos.urdf")
    return "robots/talos.urdf"


def test_run_compare_analyze_a_urdf_scenario(
    tmp_path: Path, local_urdf: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _scenario_file(tmp_path, local_urdf)
    out = tmp_path / "out"
    code, text, err = _cli(capsys, "run", str(path), "--out", str(out), "--quiet")
    assert code == 0, text + err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "ok" and metrics["passed"] and metrics["steps"] == 200
    assert metrics["max_closure_position_error"] <= 1e-7 and metrics["limit_violations"] == 0
    step, solve = metrics["step_time_us"], metrics["solve_time_us"]
    assert step["median"] > solve["median"] > 0 and step["p90"] >= step["median"]
    assert "step time median" in text and "solver's own solve" in text
    code, text, err = _cli(capsys, "compare", str(path), "--solvers", "daqp-direct,quadprog",
                           "--quiet")  # fmt: skip
    assert code == 0, text + err
    rows = {line.split()[0]: line.split() for line in text.splitlines()[3:]}
    assert set(rows) == {"daqp-direct", "quadprog"} and all(r[1] == "ok" for r in rows.values())
    code, text, err = _cli(capsys, "analyze", "--scenario", str(path), "--samples", "3")
    assert code == 0, err
    assert "qpctrl analyze: talos (14 joints)" in text
    assert "n = l − rank J_c = 14 − 6 = 8" in text and "object DOF 6 + 2 internal = 8" in text
    code, text, err = _cli(capsys, "analyze", "--scenario", str(path), "--json", "--samples", "2")
    report = json.loads(text)
    assert report["schemes"]["counts"]["total"] == math.comb(14, 8) == 3003
    assert report["loci"] is None and report["scheme"] is None  # a URDF robot declares no facts


def test_analyze_a_urdf_by_its_loop(
    tmp_path: Path, local_urdf: str, capsys: pytest.CaptureFixture[str]
) -> None:
    urdf = str(tmp_path / local_urdf)
    joints = ",".join(TORSO + ARMS)
    code, text, err = _cli(capsys, "analyze", "--urdf", urdf, "--loop", ",".join(LOOP),
                           "--joints", joints, "--samples", "2")  # fmt: skip
    assert code == 0, err
    assert "n = l − Σc = 16 − 6 = 10" in text and "object DOF 6 + 4 internal = 10" in text
    assert "8008 choices of 10 actuated joints, more than the table enumerates" in text
    code, text, err = _cli(capsys, "analyze", "--urdf", urdf, "--loop", "gripper_left,x")
    assert code == 2 and "--loop: unknown frame 'gripper_left'" in err and "closest" in err


BAD_MODELS = [
    ("missing-file", {"urdf": "robots/none.urdf"}, "model.urdf: no URDF file at"),
    ("frame", {"loop": ["gripper_left_base", LOOP[1]]},
     "model.loop: unknown frame 'gripper_left_base' in model 'talos'; closest: 'gripper_left_base_link'"),
    ("kept-joint", {"joints": ["arm_left_1_joint", "arm_left_9_joint"]},
     "model.joints: unknown joint 'arm_left_9_joint' in the URDF; closest"),
    ("locked-joint", {"locked": {"torso_9_joint": 0.0}}, "model.locked: unknown joint 'torso_9_joint'"),
    ("locked-value", {"locked": {"torso_2_joint": 2.0}},
     "model.locked.torso_2_joint: 2 is outside the joint's limits [-0.261799, 0.785398]"),
    ("no-loop", {"loop": None}, "model.loop: missing"),
    ("shipped-option", {"axis": "wrist"}, "model.axis: a shipped model's option"),
    ("typo", {"jionts": []}, "model: unknown key 'jionts'"),
]  # fmt: skip


@pytest.mark.parametrize(("case", "change", "expected"), BAD_MODELS, ids=[b[0] for b in BAD_MODELS])
def test_model_mistakes_exit_2_naming_the_field(
    tmp_path: Path,
    local_urdf: str,
    capsys: pytest.CaptureFixture[str],
    case: str,
    change: dict[str, object],
    expected: str,
) -> None:
    model = {k: v for k, v in change.items() if k != "urdf" and v is not None}
    path = _scenario_file(tmp_path, str(change.get("urdf", local_urdf)), **model)
    if change.get("loop", "") is None:
        path.write_text(
            "\n".join(x for x in path.read_text().splitlines() if not x.startswith("loop"))
        )
    code, text, err = _cli(capsys, "run", str(path), "--quiet", "--out", str(tmp_path / "o"))
    assert code == 2, text + err
    assert expected in err, err
    assert "Traceback" not in err


def test_a_broken_urdf_in_a_scenario(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "bad.urdf").write_text('<robot name="x">\n<link name="a">\n</robot>\n')
    path = _scenario_file(tmp_path, "robots/bad.urdf")
    code, _, err = _cli(capsys, "run", str(path), "--quiet")
    assert code == 2 and "model.urdf:" in err and "is not valid XML" in err and ": line 3," in err


def test_shipped_scenario_names_its_urdf() -> None:
    sc = scenario_spec.load("talos_lift")
    assert sc.urdf is not None and sc.urdf.path == URDF and sc.urdf.loop == LOOP
    assert sc.model == "talos_reduced" and sc.urdf.joints == tuple(ARMS)


def test_joints_outside_the_loop() -> None:
    """TALOS's head kept movable: its joints move neither hand, so they add to the mobility as
    internal motions (not to the object's DOF), and a scheme that leaves one passive is refused."""
    head = ["head_1_joint", "head_2_joint"]
    robot = qpctrl.from_urdf(URDF, loop=LOOP, joints=ARMS + head, q_grasp=GRASP)
    m = mobility(robot, samples=3)
    assert m.agree and m.mobility == 10 and m.screw.object_dof == 6 and m.screw.internal == 4
    from qpctrl.analysis import actuation_scheme

    good = actuation_scheme(robot, [*range(1, 8), 8, 15, 16], samples=3)  # the head actuated
    assert good.admissible, good.reason
    bad = actuation_scheme(robot, list(range(1, 11)), samples=3)  # both head joints passive
    assert not bad.admissible and bad.category == "passive joint outside the loop"
    assert "head_1_joint, head_2_joint moves neither loop frame" in bad.reason
