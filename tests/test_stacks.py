"""Scenarios hold stacks (issue 29): ``[[tasks]]`` and ``[[constraints]]`` of any registered kind
(qpctrl.terms) or user-defined, each hard or soft with its weight; the old ``[task]`` is a stack
of one. The example stack (examples/whole_arm/stack.toml: TALOS lifts a box, hard, while a posture
pulls the elbows down, a user task turns a gripper, two half-spaces hold the elbows up) is run and
its claims recomputed from its files with pinocchio: no half-space crossed, the hard task at its
target, and the half-spaces are what held the elbows (without them the elbows go below)."""

from __future__ import annotations

import copy
import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from qpctrl import terms
from qpctrl.constraints import LinkHalfSpace, SingularityBarrier
from qpctrl.scenarios import runner, spec
from qpctrl.scenarios.cli import capture as cli
from qpctrl.scenarios.spec import ScenarioError
from qpctrl.tasks import DampingTask, JointLimitCriterion, LinkPointTask, PostureTask, UserTask

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "whole_arm" / "stack.toml"
#: the half-space check's tolerance (runner.HALF_SPACE_TOL: the row's linearisation over a step)
CROSSING = 1e-6
NAO_START = {"RShoulderPitch": 0.3, "LShoulderPitch": 0.3, "RShoulderRoll": -0.2,
             "LShoulderRoll": 0.2, "RElbowYaw": 1.0, "LElbowYaw": -1.0, "RElbowRoll": 0.8,
             "LElbowRoll": -0.8}  # fmt: skip


def nao(tasks: list[dict[str, Any]], constraints: list[dict[str, Any]] | None = None,
        **top: Any) -> dict[str, Any]:  # fmt: skip
    """A NAO scenario's table with this stack (the object point first unless given)."""
    data: dict[str, Any] = {"name": "stack", "model": "nao_t14", "duration": 0.3,
                            "initial": dict(NAO_START), "tasks": tasks, **top}  # fmt: skip
    if constraints is not None:
        data["constraints"] = constraints
    return data


POINT = {"type": "point_to_point", "priority": "hard",
         "waypoints": [{"offset": [0.0, 0.0, -0.01], "duration": 0.2}]}  # fmt: skip


# -- parsing ----------------------------------------------------------------------------------------
def test_a_stack_is_parsed_with_its_kinds_defaults_and_names() -> None:
    s = spec.parse(nao(
        [copy.deepcopy(POINT), {"type": "posture", "target": {"RElbowRoll": 0.9}},
         {"type": "damping"}, {"type": "damping", "weight": 1e-4}],
        [{"type": "link_half_space", "link": "RElbowRoll", "normal": [0, 0, 2], "offset": 0.05},
         {"type": "link_half_space", "link": "LElbowRoll", "normal": [0, 0, 1], "offset": 0.05,
          "priority": "soft", "name": "left"}],
    ))  # fmt: skip
    assert s.task.type == "point_to_point" and s.task.priority == "hard"
    assert [t.kind for t in s.tasks] == ["posture", "damping", "damping"]
    assert [t.name for t in s.tasks] == ["posture", "damping", "damping_2"]
    posture = s.tasks[0]
    assert posture.priority == "soft" and posture.weight == 1e-3  # the kind's defaults
    assert posture.values == {"target": {"RElbowRoll": 0.9}, "joints": None, "gain": 0.1,
                              "lm_damping": 0.0}  # fmt: skip
    assert s.tasks[2].weight == 1e-4 and s.tasks[1].weight == 1e-6
    right, left = s.constraints
    assert right.name == "link_half_space" and right.priority == "hard" and right.weight == 1e3
    assert right.values["normal"] == (0.0, 0.0, 1.0)  # kept as the unit vector
    assert left.name == "left" and left.priority == "soft" and left.where == "constraints[1]"


def test_the_single_task_is_a_stack_of_one() -> None:
    """[task] and a one-element [[tasks]] give the same scenario, and the same run to the bit."""
    one = copy.deepcopy(POINT)
    waypoints = one.pop("waypoints")
    old = nao([], task={**one, "waypoints": waypoints})
    del old["tasks"]
    a, b = spec.parse(old), spec.parse(nao([copy.deepcopy(POINT)]))
    assert a == b and a.tasks == () and a.constraints == ()
    ra, rb = runner.run(a), runner.run(b)
    assert np.array_equal(ra.q, rb.q) and np.array_equal(ra.qdot, rb.qdot)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (nao([copy.deepcopy(POINT), {"type": "postur"}]),
         "tasks[1].type: unknown task kind 'postur'; closest: 'posture'"),
        (nao([copy.deepcopy(POINT)], [{"type": "posture"}]),
         "constraints[0].type: unknown constraint kind 'posture'"),
        (nao([copy.deepcopy(POINT), {"type": "posture", "targets": {}}]),
         "tasks[1]: unknown key 'targets' for a posture task; closest: 'target'"),
        (nao([copy.deepcopy(POINT), {"type": "posture", "target": {"RElbowRoll": "a"}}]),
         "tasks[1].target.RElbowRoll: expected"),
        (nao([copy.deepcopy(POINT), {"type": "damping", "priority": "hard"}]),
         "tasks[1].priority: expected 'soft', got 'hard'"),
        (nao([copy.deepcopy(POINT), {"type": "posture", "weight": 0.0}]),
         "tasks[1].weight: expected"),
        (nao([copy.deepcopy(POINT)], [{"type": "link_half_space", "link": "RElbowRoll",
                                       "normal": [0, 0, 0], "offset": 0.0}]),
         "constraints[0].normal: expected a non-zero vector"),
        (nao([copy.deepcopy(POINT)], [{"type": "link_half_space", "normal": [0, 0, 1],
                                       "offset": 0.0}]),
         "constraints[0]: missing required key 'link'"),
        (nao([copy.deepcopy(POINT), copy.deepcopy(POINT)]),
         "tasks[1].type: a second task on the held object ('point_to_point')"),
        (nao([{"type": "posture"}]), "tasks: expected one task on the held object"),
        (nao([copy.deepcopy(POINT), {"type": "posture", "name": "object_point"}]),
         "tasks[1].name: 'object_point' is also the object task's name"),
        (nao([copy.deepcopy(POINT)], [{"type": "link_half_space", "link": "RElbowRoll",
                                       "normal": [0, 0, 1], "offset": 0.0}],
             checks={"reference_violates": True}),
         "checks.reference_violates: the reference law (000 eq. 33) takes the object task alone"),
        (nao([copy.deepcopy(POINT), {"type": "my.py:"}]), "tasks[1].type: expected a registered"),
        (nao([copy.deepcopy(POINT), {"priority": "soft"}]), "tasks[1]: missing required key 'type'"),
        (nao({"type": "posture"}), "tasks: expected an array of tables ([[tasks]])"),  # type: ignore[arg-type]
        ({**nao([copy.deepcopy(POINT)]), "task": copy.deepcopy(POINT)},
         "tasks: give the task as [task] or the stack as [[tasks]], not both"),
        ({**nao([copy.deepcopy(POINT), {"type": "joint_limit_criterion"}]), "type": "dynamic"},
         "tasks[1].type: a 'joint_limit_criterion' task has no form at acceleration level"),
    ],
)  # fmt: skip
def test_a_bad_stack_is_refused_naming_the_field(data: dict[str, Any], message: str) -> None:
    with pytest.raises(ScenarioError) as err:
        spec.parse(data)
    assert message in str(err.value), str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"tasks": [{"type": "posture", "target": {"RElbowRol": 0.9}}]},
         "tasks[1].target: unknown joint 'RElbowRol' in model 'nao_t14'; closest: 'RElbowRoll'"),
        ({"tasks": [{"type": "link_point", "link": "RElbo"}]},
         "tasks[1].link: unknown frame 'RElbo'"),
        ({"constraints": [{"type": "link_half_space", "link": "LElbo", "normal": [0, 0, 1],
                           "offset": 0.0}]},
         "constraints[0].link: unknown frame 'LElbo'"),
    ],
)  # fmt: skip
def test_a_name_the_model_lacks_is_refused_when_built(extra: dict[str, Any], message: str) -> None:
    data = nao([copy.deepcopy(POINT), *extra.get("tasks", [])], extra.get("constraints"))
    scenario = spec.parse(data)
    robot, _ = runner.build_robot(scenario)
    with pytest.raises(ScenarioError) as err:
        runner.build_stack(scenario, robot)
    assert message in str(err.value), str(err.value)


def test_every_kind_builds_its_term_with_its_fields() -> None:
    """Each registered kind but the object ones, built from a table: the term's class, its
    priority and weight, and the fields it was given (read back from the term)."""
    s = spec.parse(nao(
        [copy.deepcopy(POINT),
         {"type": "posture", "target": {"RElbowRoll": 0.9}, "joints": ["RElbowRoll", "RElbowYaw"]},
         {"type": "damping", "weight": 1e-5},
         {"type": "link_point", "link": "RElbowRoll", "point": [0.01, 0, 0], "target": [0.1, -0.1, 0.1],
          "priority": "hard"},
         {"type": "joint_limit_criterion", "kind": "classic", "weight": 1e-2}],
        [{"type": "link_half_space", "link": "RElbowRoll", "normal": [0, 0, 1], "offset": 0.02,
          "margin": 0.001, "gain": 0.5},
         {"type": "singularity_barrier", "threshold": 0.01, "chains": "a"}],
    ))  # fmt: skip
    robot, _ = runner.build_robot(s)
    tasks, constraints = runner.build_stack(s, robot)
    posture, damping, point, criterion = tasks
    assert isinstance(posture, PostureTask) and posture.priority == "soft"
    elbow_roll, elbow_yaw = robot.joint_index("RElbowRoll"), robot.joint_index("RElbowYaw")
    assert list(posture.index) == [elbow_roll, elbow_yaw]
    assert posture.target.tolist() == [0.9, robot.q_grasp[elbow_yaw]]  # the start for the others
    assert isinstance(damping, DampingTask) and damping.weight == 1e-5
    assert isinstance(point, LinkPointTask) and point.priority == "hard"
    assert point.point.frame == "RElbowRoll" and point.target.tolist() == [0.1, -0.1, 0.1]
    assert isinstance(criterion, JointLimitCriterion)
    assert criterion.kind == "classic" and criterion.weight == 1e-2
    half, barrier = constraints
    assert isinstance(half, LinkHalfSpace) and half.offset == 0.02 and half.margin == 0.001
    assert half.gain == 0.5 and half.priority == "hard"
    assert (
        isinstance(barrier, SingularityBarrier)
        and barrier.threshold == 0.01
        and barrier.name == "singularity_barrier"
    )
    assert {k.name for k in terms.kinds()} == {
        "point_to_point", "point_on_plane", "object_pose", "posture", "damping", "link_point",
        "joint_limit_criterion", "link_half_space", "singularity_barrier",
        *({"link_orientation"} & {k.name for k in terms.kinds()}),
    }  # fmt: skip


# -- the example: TALOS, five terms ------------------------------------------------------------------
def _elbows(robot: Any, qs: np.ndarray) -> np.ndarray:
    """Both elbow points' heights (base frame) at each configuration, by pinocchio's own
    forward kinematics (independent of the controller's chain)."""
    model, data = robot.model, robot.model.createData()
    ids = [model.getFrameId(f) for f in ("arm_left_4_joint", "arm_right_4_joint")]
    out = np.empty((len(qs), 2))
    for k, q in enumerate(qs):
        pin.framesForwardKinematics(model, data, q)
        out[k] = [data.oMf[i].translation[2] for i in ids]
    return out


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    out = tmp_path_factory.mktemp("stack")
    res = cli(["run", str(EXAMPLE), "--out", str(out), "--quiet"])
    return out, res


def test_the_example_stack_runs_and_holds_its_half_spaces(example: tuple[Path, Any]) -> None:
    out, res = example
    assert res.code == 0, res.out + res.err
    m = json.loads((out / "metrics.json").read_text())
    assert m["passed"] and m["checks"]["half_spaces_held"]["ok"]
    assert set(m["stack"]) == {"posture", "KeepLevel", "left_elbow_above", "right_elbow_above"}
    assert m["stack"]["KeepLevel"]["kind"] == "my_tasks.py:KeepLevel"
    scenario = spec.load(EXAMPLE)
    robot, _ = runner.build_robot(scenario)
    with np.load(out / "trajectory.npz") as z:
        q, q0 = z["q"], z["q0"]
    heights = _elbows(robot, np.vstack((q0[None, :], q)))
    plane = 0.1036
    assert heights.min() >= plane - CROSSING, heights.min() - plane  # never crossed
    # the planes held the elbows: each was at its plane (the posture pulled it there)
    assert np.all(heights.min(axis=0) - plane < 1e-5), heights.min(axis=0) - plane
    least = min(
        m["stack"][n]["least_distance_m"] for n in ("left_elbow_above", "right_elbow_above")
    )
    assert least == pytest.approx(heights.min() - plane, abs=1e-9)
    # the hard task converged: the object point back at its start (recomputed)
    assert m["checks"]["target_reached"]["ok"] and m["final_task_error"] < 1e-6


def test_without_its_half_spaces_the_elbows_go_below() -> None:
    """The same stack without [[constraints]]: the posture takes the elbows below the plane."""
    data = tomllib.loads(EXAMPLE.read_text())
    del data["constraints"]
    scenario = spec.parse(data, str(EXAMPLE))
    result = runner.run(scenario)
    assert result.status == "ok"
    robot, _ = runner.build_robot(scenario)
    assert _elbows(robot, result.q).min() < 0.1036 - 3e-3  # 4.4 mm below, as measured


def test_the_example_builds_a_user_task_from_the_file_beside_it() -> None:
    scenario = spec.load(EXAMPLE)
    robot, q = runner.build_robot(scenario)
    tasks, constraints = runner.build_stack(scenario, robot)
    user = next(t for t in tasks if isinstance(t, UserTask))
    assert user.name == "KeepLevel" and user.priority == "soft" and user.weight == 0.1
    assert [c.name for c in constraints] == ["left_elbow_above", "right_elbow_above"]
    controller = runner.build_controller(scenario, robot, runner.build_task(scenario, robot)[0])
    assert controller.step(q).implementation == "python"
    assert "KeepLevel" in controller.python_reason  # a user task runs the Python step


def test_set_reaches_a_stacks_key_as_the_messages_name_it() -> None:
    s = spec.load(EXAMPLE, ["tasks[1].weight=0.5", "constraints.1.offset=0.2"])
    assert s.tasks[0].weight == 0.5 and s.constraints[1].values["offset"] == 0.2
    with pytest.raises(ScenarioError, match=r"expected an index below 3, got '9'"):
        spec.load(EXAMPLE, ["tasks[9].weight=0.1"])
    with pytest.raises(ScenarioError, match=r"tasks\[1\]\.weight: expected"):
        spec.load(EXAMPLE, ["tasks[1].weight=-1"])


# -- any table: parsed and built, or refused in one line -------------------------------------------
hypothesis = pytest.importorskip("hypothesis")
st = hypothesis.strategies
_KEYS = sorted({key for kind in terms.kinds() for key in kind.keys} | {"nonsense"})
_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-10, 10), st.floats(allow_nan=True),
    st.text(max_size=12), st.lists(st.floats(-1, 1), max_size=4),
    st.dictionaries(st.sampled_from(["RElbowRoll", "q3", "LElbowRol", "x"]), st.floats(-2, 2), max_size=3),
    st.sampled_from(["RElbowRoll", "LElbowRoll", "torso", "hard", "soft", "steep", "both"]),
)  # fmt: skip
_TABLE = st.dictionaries(st.sampled_from(_KEYS), _VALUES, max_size=6)
_KIND = st.sampled_from([k.name for k in terms.kinds() if not k.object_task] + ["x.py:Y", "nope"])


@pytest.fixture(scope="module")
def nao_robot() -> Any:
    robot, _ = runner.build_robot(spec.parse(nao([copy.deepcopy(POINT)])))
    return robot


@hypothesis.settings(max_examples=300, deadline=None, database=None,
                     suppress_health_check=[hypothesis.HealthCheck.function_scoped_fixture])  # fmt: skip
@hypothesis.given(tables=st.lists(st.tuples(_KIND, _TABLE, st.booleans()), max_size=3))
def test_any_stack_table_is_built_or_refused_in_one_line(
    nao_robot: Any, tables: list[tuple[str, dict[str, Any], bool]]
) -> None:
    tasks: list[dict[str, Any]] = [copy.deepcopy(POINT)]
    constraints: list[dict[str, Any]] = []
    for kind, table, as_constraint in tables:
        (constraints if as_constraint else tasks).append({**table, "type": kind})
    try:
        scenario = spec.parse(nao(tasks, constraints))
        runner.build_stack(scenario, nao_robot)
    except ScenarioError as exc:
        assert "\n" not in str(exc) and str(exc).split(":")[0].strip(), str(exc)


NAO_STACK = """
name = "nao_stack"
model = "nao_t14"
duration = 0.3
[initial]
RShoulderPitch = 0.3
LShoulderPitch = 0.3
RShoulderRoll = -0.2
LShoulderRoll = 0.2
RElbowYaw = 1.0
LElbowYaw = -1.0
RElbowRoll = 0.8
LElbowRoll = -0.8
[[tasks]]
type = "point_to_point"
priority = "hard"
[[tasks.waypoints]]
offset = [0.0, 0.0, -0.01]
duration = 0.2
[[tasks]]
type = "posture"
[tasks.target]
RWristYaw = 0.2
[[constraints]]
type = "link_half_space"
link = "RElbowRoll"
normal = [0.0, 0.0, 1.0]
offset = 0.0
"""


def test_compare_runs_a_stack_on_our_solvers_and_refuses_a_peer_before_any_run(
    tmp_path: Path,
) -> None:
    path = tmp_path / "nao_stack.toml"
    path.write_text(NAO_STACK)
    res = cli(
        ["compare", str(path), "--solvers", "daqp-direct,placo", "--csv", str(tmp_path / "c.csv")]
    )
    assert res.code == 2 and res.err.count("\n") == 1 and "Traceback" not in res.err, res.err
    assert "--solvers: 'placo' runs a scenario's object task alone" in res.err
    assert "tasks[1] posture, constraints[0] link_half_space" in res.err
    assert "daqp-direct" not in res.out and not (tmp_path / "c.csv").exists()  # nothing ran
    res = cli(["compare", str(path), "--solvers", "daqp-direct,proxqp,osqp"])
    assert res.code == 0, res.out + res.err
    runs = {s: runner.run(spec.load(path), solver=s) for s in ("daqp-direct", "proxqp")}
    # the backends solve the same stack: the same trajectory to the solvers' tolerances
    np.testing.assert_allclose(runs["daqp-direct"].q, runs["proxqp"].q, atol=1e-6)
    assert all(r.status == "ok" for r in runs.values())


def test_a_link_orientation_in_a_stack_turns_a_hand_toward_level() -> None:
    """The link orientation kind from a scenario: the right gripper's z axis toward the world's z
    (soft, beside the hard object point, which leaves the NAO's closed chain one free motion):
    the axis ends 0.35 rad nearer vertical than without the task (recomputed with pinocchio), and
    the stack's final error is that angle."""
    angles = []
    for with_task in (False, True):
        tasks: list[dict[str, Any]] = [
            {**copy.deepcopy(POINT), "waypoints": [{"offset": [0.0, 0.0, 0.01], "duration": 0.2}]}
        ]
        if with_task:
            tasks.append({"type": "link_orientation", "link": "r_gripper", "axis": [0, 0, 1],
                          "direction": [0, 0, 1]})  # fmt: skip
        s = spec.parse(nao(tasks, duration=1.0))
        result = runner.run(s)
        assert result.status == "ok" and result.task_error[-1] < 1e-4
        robot, _ = runner.build_robot(s)
        data = robot.model.createData()
        # (a task's final error is its error at the last step's start, as the run's task_error)
        pin.framesForwardKinematics(robot.model, data, result.q[-2])
        z = data.oMf[robot.model.getFrameId("r_gripper")].rotation[:, 2]
        angles.append(float(np.arccos(np.clip(z[2], -1.0, 1.0))))
        if with_task:
            entry = result.stack["link_orientation"]
            assert entry["final_error"] == pytest.approx(angles[-1], abs=1e-9)
            assert entry["kind"] == "link_orientation" and entry["unit"] == "rad"
    assert angles[1] < angles[0] - 0.3, angles
