"""The analysis report (what ``qpctrl analyze`` prints) and its JSON form."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from qpctrl.analysis.report import analyze, format_report
from qpctrl.models import load
from qpctrl.models.nao import ELBOW_OFFSET_Y, UPPER_ARM_LENGTH
from qpctrl.records import to_jsonable as jsonable


@pytest.fixture(scope="module")
def nao_report() -> dict[str, object]:
    return analyze(load("nao_t14"), samples=4, seed=0)


def test_report_is_json_round_trippable(nao_report: dict[str, object]) -> None:
    text = json.dumps(nao_report, allow_nan=False)
    assert json.loads(text) == nao_report


def test_report_contents_for_the_nao(nao_report: dict[str, object]) -> None:
    d = json.loads(json.dumps(nao_report))
    assert d["model"] == "nao_t14" and d["inside_limits"] is True
    mob = d["mobility"]
    assert [mob[k]["mobility"] for k in ("cgk", "rank", "gogu", "screw")] == [4, 4, 4, 4]
    assert mob["agree"] and mob["screw"]["object_dof"] == 4 and mob["gogu"]["dim_E"] == [5, 5]
    assert d["motion_mode"]["mode"] == "1T3R" and d["motion_mode"]["relation"] == "intersecting"
    sing = d["singularities"]
    assert not sing["limb"]["a"]["singular"] and not sing["limb"]["b"]["singular"]
    assert not sing["constraint"]["singular"] and sing["constraint"]["info"]["object_dof"] == 4
    act = sing["actuation"]  # [q1 q2 q3 q7] by default: singular at the symmetric grasp posture
    assert act["name"] == "q_a = [q1 q2 q3 q7]" and act["singular"] and act["rank"] == 5
    assert abs(d["scheme_conditions"]["A_in_plane_s6_B"]) < 1e-12
    roll = [x["value"] for x in d["loci"]["limb"] if x["joint"] == "RShoulderRoll"]
    assert roll[0] == pytest.approx(math.atan(-UPPER_ARM_LENGTH / ELBOW_OFFSET_Y))
    assert all(x["verified"] and x["measure"] < 1e-8 for x in d["loci"]["limb"])
    (constraint,) = d["loci"]["constraint"]
    assert constraint["joints"] == ["RShoulderRoll", "LShoulderRoll"]
    assert constraint["inside_limits"] is False
    counts = d["schemes"]["counts"]
    assert (counts["total"], counts["admissible"], counts["inadmissible"]) == (210, 139, 71)
    bad = next(s for s in d["schemes"]["schemes"] if s["label"] == "[q1 q2 q6 q7]")
    assert not bad["admissible"] and (bad["rank_W"], bad["rank_W_c"], bad["rank_W_a"]) == (5, 2, 4)
    assert d["motion_mode"]["twists"][0]["pitch"] == "inf"  # JSON has no infinity


def test_format_report(nao_report: dict[str, object]) -> None:
    text = format_report(nao_report)
    assert "Chebychev-Grübler-Kutzbach  n = l − Σc = 10 − 6 = 4" in text
    assert "n = l − rank J_c = 10 − 6 = 4" in text
    assert "(5 + 5) + 4 = 4" in text and "object DOF 4 + 0 internal = 4" in text
    assert "Motion mode (001 §4.4.2): 1T3R" in text
    assert "actuation q_a = [q1 q2 q3 q7]      SINGULAR" in text
    assert "RShoulderRoll  =   -81.87°" in text and "outside by 5.87°" in text
    assert "admissible 139, inadmissible 71" in text
    assert "  [q1 q2 q6 q7]         inadmissible      5   5    2    4" in text
    rows = [ln for ln in text.splitlines() if re.match(r"^  \[q[^]]*\] +(in)?admissible ", ln)]
    assert len(rows) == 210


def test_report_at_a_given_configuration_and_scheme() -> None:
    robot = load("nao_t14")
    q = robot.configuration(RShoulderPitch=0.4, LShoulderPitch=0.1, RElbowRoll=0.5, LElbowRoll=-0.6)
    d = analyze(
        robot, q, scheme=["RShoulderPitch", "q2", 3, "LShoulderRoll"], samples=2, table=False
    )
    assert d["schemes"] is None and d["scheme"] == [1, 2, 3, 7]
    assert np.allclose(d["q"], q) and d["motion_mode"]["mode"] == "general"
    assert d["singularities"]["actuation"]["singular"] is False
    assert "Actuation schemes" not in format_report(d)
    q[1] = math.atan(-UPPER_ARM_LENGTH / ELBOW_OFFSET_Y)  # the right S-joint centre on s1
    d = analyze(robot, q, samples=2, table=False)
    assert d["singularities"]["limb"]["a"]["singular"] and d["inside_limits"] is False
    assert d["singularities"]["constraint"]["info"]["object_dof"] == 3
    assert "SINGULAR" in format_report(d) and "OUTSIDE the joint limits" in format_report(d)


@pytest.mark.parametrize(
    ("name", "mobility", "mode"), [("nao_t14_passive_grasp", 6, "3T3R"), ("planar_5_5", 7, "2T1R")]
)
def test_report_other_models(name: str, mobility: int, mode: str) -> None:
    d = analyze(load(name), samples=2, table=name == "planar_5_5")
    assert {d["mobility"][k]["mobility"] for k in ("cgk", "rank", "gogu", "screw")} == {mobility}
    assert d["motion_mode"]["mode"] == mode and d["loci"] is None
    assert d["singularities"]["actuation"] is None
    if d["schemes"] is not None:
        assert d["schemes"]["counts"]["total"] == 120
    json.dumps(d, allow_nan=False)
    assert name in format_report(d)


def test_jsonable() -> None:
    out = jsonable({"a": np.float64(math.inf), "b": (np.int64(3), np.bool_(True)), 1: np.zeros(2)})
    assert out == {"a": "inf", "b": [3, True], "1": [0.0, 0.0]}
    assert jsonable(float("nan")) == "nan" and jsonable(-math.inf) == "-inf"
