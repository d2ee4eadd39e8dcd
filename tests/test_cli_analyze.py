"""``qpctrl analyze``: the report's text and JSON, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qpctrl.analysis import mobility_rank as mobility
from qpctrl.analysis.singularity import actuation_singularity
from qpctrl.models import load
from qpctrl.scenarios.cli import main


def test_analyze_prints_the_report(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "--samples", "3"]) == 0
    out = capsys.readouterr().out
    assert "Mobility" in out and "the four methods agree" in out
    assert out.count("= 4") >= 4  # CGK, rank, Gogu and screws each give 4
    assert "1T3R" in out  # the symmetric default posture: the two constraint forces meet
    assert "[q1 q2 q3 q7]" in out and "SINGULAR" in out  # ... and is an actuation singularity of it


def test_analyze_json_matches_the_library(capsys: pytest.CaptureFixture[str]) -> None:
    q = {"RShoulderPitch": 0.5, "LElbowRoll": -0.6}
    args = ["analyze", "--json", "--samples", "3", "--scheme", "q1,q2,q3,q7"]
    args += [x for k, v in q.items() for x in ("--q", f"{k}={v}")]
    assert main(args) == 0
    report = json.loads(capsys.readouterr().out)
    robot = load("nao_t14")
    qv = robot.q_grasp.copy()
    for k, v in q.items():
        qv[robot.joint_index(k)] = v
    assert report["joint_names"] == robot.joint_names
    text = json.dumps(report)
    assert str(mobility(robot, samples=3).mobility) in text
    # the actuation measure reported is the library's at that configuration (independent call)
    sing = actuation_singularity(robot.grasp(qv), robot.grasp(qv).q_grasp, ["q1", "q2", "q3", "q7"])
    found = [
        v
        for v in _walk(report)
        if isinstance(v, float) and np.isclose(v, sing.measure, rtol=1e-9, atol=0.0)
    ]
    assert found, f"σ_min {sing.measure} of W not in the JSON report"
    assert sing.singular is False  # the asymmetric posture is not an actuation singularity


def _walk(node: object) -> list[object]:
    if isinstance(node, dict):
        return [x for v in node.values() for x in _walk(v)]
    if isinstance(node, list):
        return [x for v in node for x in _walk(v)]
    return [node]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--model", "nope"], "--model: unknown model 'nope'"),
        (["--q", "Foo=1"], "--q: unknown joint 'Foo'"),
        (["--q", "RElbowRoll"], "--q: expected name=value"),
        (["--q", "RElbowRoll=fast"], "expected a number"),
        (["--samples", "0"], "--samples: expected ≥ 1"),
    ],
)
def test_analyze_bad_input_exits_2(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["analyze", *args]) == 2
    assert message in capsys.readouterr().err
