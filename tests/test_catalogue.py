"""The robot catalogue (issue 30): example-robot-data's dual-arm robots by name, closed at a stored
grasp, and ``qpctrl robots``.

The stored grasps are checked against the grasp finder's equations recomputed here from pinocchio's
own placements; the composed two-Panda cell against the single Panda's URDF; a short move on each
robot by ``qpctrl run`` with the runner's own checks.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.errors import ModelError
from qpctrl.kinematics.grasp import approach_axis
from qpctrl.models import CATALOGUE, load, parse_urdf
from qpctrl.models import catalogue as cat
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.cli import capture

NAMES = sorted(CATALOGUE)
AXES = {"x": 0, "y": 1, "z": 2}


def _axis(text: str) -> np.ndarray:
    u = np.zeros(3)
    u[AXES[text.lstrip("-")]] = -1.0 if text.startswith("-") else 1.0
    return u


def _across(robot: object) -> np.ndarray:
    """The horizontal unit direction from A's first own joint to B's, at the middle of the
    ranges (recomputed from pinocchio's joint placements)."""
    model = robot.model  # type: ignore[attr-defined]
    data = model.createData()
    mid = robot.middle  # type: ignore[attr-defined]
    pin.forwardKinematics(model, data, mid)
    fa, fb = (model.getFrameId(f) for f in robot.contacts)  # type: ignore[attr-defined]
    first = []
    for fid in (fa, fb):
        own = [j for j in model.supports[model.frames[fid].parentJoint] if j > 0]
        other = fb if fid == fa else fa
        theirs = set(model.supports[model.frames[other].parentJoint])
        first.append(next(j for j in own if j not in theirs))
    u = data.oMi[first[1]].translation - data.oMi[first[0]].translation
    u[2] = 0.0
    return np.asarray(u / np.linalg.norm(u))


def test_the_catalogue_names_six_robots() -> None:
    assert NAMES == ["baxter", "icub", "pr2", "romeo", "talos", "two_pandas"]
    assert set(cat.stored_grasps()) == set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_each_robot_is_closed_at_a_stored_grasp_that_holds_the_object(name: str) -> None:
    """The stored q: the two loop frames ``width`` apart facing each other along the first one's
    approach axis (recomputed from pinocchio's frame placements), inside the limits."""
    entry = CATALOGUE[name]
    robot = load(name)
    assert robot.nq == len(entry.joints) == 14 and robot.loop is not None
    q = robot.q_grasp
    lo, hi = np.array(robot.lower), np.array(robot.upper)
    assert np.all(q > lo) and np.all(q < hi)
    open_robot = cat.open_catalogue(name)
    model = open_robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    a, b = (data.oMf[model.getFrameId(f)] for f in entry.loop)
    if entry.approach is None:
        ua, ub = (approach_axis(open_robot, f) for f in entry.loop)
    else:
        ua, ub = (_axis(t) for t in entry.approach)
    d = a.rotation @ ua
    assert np.linalg.norm(b.translation - a.translation - entry.width * d) < 1e-9
    if entry.direction == "across":  # side to side: horizontal, from A's shoulder towards B's
        assert abs(d[2]) < 1e-9 and float(d @ _across(open_robot)) > 1 - 1e-9
    assert float((b.rotation @ ub) @ -d) > 1 - 1e-9
    stored = cat.stored_grasps()[name]
    assert stored["width"] == pytest.approx(entry.width)
    np.testing.assert_allclose(0.5 * (a.translation + b.translation), stored["centre"], atol=1e-9)
    distance, angle = robot.loop_gap(q)
    assert distance < 1e-12 and angle < 1e-12  # closed at its grasp (the grasp frame taken there)


def test_the_two_pandas_are_the_panda_twice() -> None:
    """Each arm of the composed cell is the single Panda's URDF moved by ±0.3 m along y."""
    single = parse_urdf(cat.PANDA)
    both = cat.two_pandas()
    assert both.nq == 2 * single.nq
    rng = np.random.default_rng(5)
    q1 = rng.uniform(single.lowerPositionLimit, single.upperPositionLimit)
    q2 = rng.uniform(single.lowerPositionLimit, single.upperPositionLimit)
    q = np.zeros(both.nq)
    for prefix, qs in (("left_", q1), ("right_", q2)):
        for j in range(1, single.njoints):
            q[both.joints[both.getJointId(prefix + single.names[j])].idx_q] = qs[
                single.joints[j].idx_q
            ]
    ds, db = single.createData(), both.createData()
    pin.framesForwardKinematics(both, db, q)
    for prefix, qs, y in (("left_", q1, 0.3), ("right_", q2, -0.3)):
        pin.framesForwardKinematics(single, ds, qs)
        hand = ds.oMf[single.getFrameId("panda_hand_tcp")]
        got = db.oMf[both.getFrameId(prefix + "panda_hand_tcp")]
        np.testing.assert_allclose(
            got.translation, hand.translation + np.array([0.0, y, 0.0]), atol=1e-12
        )
        np.testing.assert_allclose(got.rotation, hand.rotation, atol=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_a_short_move_on_each_robot(name: str, tmp_path: Path) -> None:
    """The object point up 5 cm in 1 s and held 1 s, by ``qpctrl run``: its checks pass (the
    target reached, no violation, the closure within 1e-7 m), and the closure recomputed here from
    the recorded q stays within 1e-7 m at every step (docs/reliability.md's table)."""
    path = tmp_path / f"{name}.toml"
    path.write_text(
        f'name = "{name}_move"\nmodel = "{name}"\nduration = 2.0\n'
        '[task]\ntype = "point_to_point"\npriority = "hard"\n'
        "[[task.waypoints]]\noffset = [0.0, 0.0, 0.05]\nduration = 1.0\nhold = 1.0\n"
        "[checks]\nclosure_position = 1e-7\n"
    )
    scenario_spec.load(path)
    run = capture(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    assert run.code == 0, run.out + run.err
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert "closure_position" in json.dumps(metrics)
    # the closure recomputed from the recorded q with pinocchio's placements (the loop frames'
    # distance at every step), and the limits from the model's
    robot = load(name)
    q = np.load(tmp_path / "out" / "trajectory.npz")["q"]
    assert q.shape[1] == 14 and len(q) > 100
    gaps = [robot.loop_gap(row)[0] for row in q]
    assert max(gaps) <= 1e-7, f"{name}: the loop opened by {max(gaps):.3g} m"
    assert np.all(q >= np.array(robot.lower)) and np.all(q <= np.array(robot.upper))


def test_qpctrl_robots_lists_them_with_their_mobility() -> None:
    r = capture(["robots"])
    assert r.code == 0, r.err
    for name in NAMES:
        line = next(line for line in r.out.splitlines() if line.strip().startswith(name + " "))
        assert "14 joints, mobility 8" in line, line


def test_bad_catalogue_input_is_named() -> None:
    with pytest.raises(ModelError, match=r"model: 'romeo' takes q_grasp= only, got axis"):
        load("romeo", axis="x")
    with pytest.raises(
        KeyError, match=r"catalogue robots: baxter, icub, pr2, romeo, talos, two_pandas"
    ):
        load("romeoo")
    with pytest.raises(scenario_spec.ScenarioError, match=r"model.axis: the catalogue robot"):
        scenario_spec.parse(
            {
                "name": "t",
                "model": {"name": "talos", "axis": "x"},
                "task": {
                    "type": "point_to_point",
                    "waypoints": [{"offset": [0, 0, 0.01], "duration": 1.0}],
                },
            }
        )
