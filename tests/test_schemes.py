"""001 §5.2.2's "one hundred" symmetric actuation schemes (qpctrl.analysis.schemes.per_arm_schemes,
``qpctrl analyze --per-arm``): two actuators on each arm, C(5, 2)² = 100 on the NAO, counted and
classified, the verdicts checked scheme by scheme against the rank of the loop's passive columns
(G_p, 000 eq. 8 and 11) computed here from pinocchio's frame Jacobians at random closed
configurations, not from qpctrl's ranks or wrench systems."""

from __future__ import annotations

import json
import math
from itertools import combinations, product

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.analysis import actuation_schemes, analyze, per_arm_schemes
from qpctrl.models import Robot, load
from qpctrl.scenarios.cli import capture as cli

RIGHT, LEFT = range(5), range(5, 10)  #: the NAO's q indices: right arm q1-q5, left arm q6-q10
SHOULDER_PITCH = (0, 5)  #: q1 and q6: their axes are one line (the shoulders' common y axis)
EXAMPLE_1 = (0, 1, 5, 6)  #: [q1 q2 q6 q7], 001's inadmissible Example 1


@pytest.fixture(scope="module")
def nao() -> Robot:
    return load("nao_t14")


def closed_loop_jacobians(robot: Robot, samples: int, seed: int) -> list[np.ndarray]:
    """J_c = ⁰J_A − ⁰J_B (6 × 10, 000 eq. 7-9 / 001 eq. 17) at ``samples`` random configurations,
    each with its grasp taken there (the loop closes at it: checked), from pinocchio's frame
    Jacobians of the two loop frames."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(samples):
        q = rng.uniform(robot.lower + 0.1, robot.upper - 0.1)
        held = robot.grasp(q)
        model, data = held.model, held.model.createData()
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        a, b = (model.getFrameId(n) for n in held.loop_frames)
        gap = data.oMf[a].inverse() * data.oMf[b]
        assert np.linalg.norm(pin.log6(gap).vector) < 1e-9  # closed at q
        J = [
            pin.getFrameJacobian(model, data, f, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            for f in (a, b)
        ]
        out.append(J[0] - J[1])
    return out


def rank_verdicts(robot: Robot, schemes: list[tuple[int, ...]]) -> dict[tuple[int, ...], bool]:
    """A scheme drives the closed chain where J_c's passive columns (G_p) are invertible: its
    largest rank over 4 random closed configurations is 6 (σ_min > 1e-8 σ_max)."""
    Jcs = closed_loop_jacobians(robot, 4, seed=7)
    out = {}
    for act in schemes:
        passive = [j for j in range(robot.nq) if j not in act]
        sv = [np.linalg.svd(J[:, passive], compute_uv=False) for J in Jcs]
        out[act] = max(int(np.sum(s > 1e-8 * s[0])) for s in sv) == 6
    return out


def test_the_hundred_two_per_arm_schemes_against_the_rank_of_G_p(nao: Robot) -> None:
    table = per_arm_schemes(nao, per_arm=2, samples=5, seed=0)
    expected = [
        tuple(sorted(a + b)) for a, b in product(combinations(RIGHT, 2), combinations(LEFT, 2))
    ]
    assert len(expected) == math.comb(5, 2) ** 2 == 100
    assert sorted(s.actuated for s in table.schemes) == sorted(expected)
    ranks = rank_verdicts(nao, expected)
    assert {s.actuated: s.admissible for s in table.schemes} == ranks  # scheme by scheme
    assert sum(ranks.values()) == 63 and table.counts["admissible"] == 63
    assert table.counts["inadmissible"] == 37
    # why, independently: G_p singular exactly where both shoulder pitches are passive (their axes
    # are one line, checked here with pinocchio: the rotation about it moves no loop frame
    # relative to the other) plus 001's Example 1; the verdict machinery names the same causes
    both_passive = {k for k in expected if not set(SHOULDER_PITCH) & set(k)}
    assert len(both_passive) == math.comb(4, 2) ** 2 == 36
    assert {k for k, ok in ranks.items() if not ok} == both_passive | {EXAMPLE_1}
    for J in closed_loop_jacobians(nao, 2, seed=3):
        np.testing.assert_allclose(J[:, 0] + J[:, 5], 0.0, atol=1e-12)  # q̇1 = q̇6 closes the loop
    for s in table.schemes:
        if s.actuated in both_passive:
            assert s.category == "coaxial passive joints", s.label
    assert table.find([1, 2, 6, 7]).category == "line through two joint centres"
    assert table.counts == {
        "total": 100, "admissible": 63, "inadmissible": 37,
        "coaxial passive joints": 36, "line through two joint centres": 1,
    }  # fmt: skip


def test_the_mirrored_reading_gives_ten(nao: Robot) -> None:
    table = per_arm_schemes(nao, per_arm=2, samples=5, seed=0)
    mirrored = [tuple(sorted(p + tuple(i + 5 for i in p))) for p in combinations(RIGHT, 2)]
    assert sorted(table.mirrored) == sorted(mirrored) and len(mirrored) == 10
    ranks = rank_verdicts(nao, mirrored)
    assert table.mirrored_counts is not None
    assert table.mirrored_counts["total"] == 10
    assert table.mirrored_counts["admissible"] == sum(ranks.values()) == 3
    assert {k for k, ok in ranks.items() if ok} == {(0, 2, 5, 7), (0, 3, 5, 8), (0, 4, 5, 9)}
    # a scheme and its mirror image counted once: (210 + 10) / 2 orbits, not 100 either
    every = list(combinations(range(10), 4))
    orbits = {min(k, tuple(sorted((j + 5) % 10 for j in k))) for k in every}
    assert len(every) == 210 and len(orbits) == 110


def test_the_per_arm_table_is_the_full_tables_subset(nao: Robot) -> None:
    full = actuation_schemes(nao, samples=5, seed=0)
    sub = per_arm_schemes(nao, 2, table=full)
    again = per_arm_schemes(nao, 2, samples=5, seed=0)
    assert [s.admissible for s in sub.schemes] == [s.admissible for s in again.schemes]
    assert sub.counts == again.counts and full.mirrored_counts is None


@pytest.mark.parametrize("bad", [3, 0, True, 2.0])
def test_a_per_arm_count_that_does_not_fit_is_refused(nao: Robot, bad: object) -> None:
    with pytest.raises(ValueError, match=rf"per_arm: expected \(nq − 6\) / 2 = 2 .*got {bad!r}"):
        per_arm_schemes(nao, bad)  # type: ignore[arg-type]


def test_analyze_prints_the_hundred_beside_the_paper(nao: Robot) -> None:
    res = cli(["analyze", "--samples", "3", "--per-arm", "2"])
    assert res.code == 0, res.err
    section = res.out.split("Actuation schemes with 2 actuators on each arm")[1]
    assert "one hundred actuation schemes remain" in section and "001 §5.2.2" in section
    assert "100 schemes" in section and "admissible 63, inadmissible 37" in section
    assert "36  coaxial passive joints" in section and "mirrored" in section
    assert "Example 2 [q1 q2 q3 q7]: not among them" in section
    report = analyze(nao, samples=3)  # by default too, for the NAO (2 = (10 − 6) / 2)
    assert report["per_arm"]["table"]["counts"]["total"] == 100
    assert report["per_arm"]["table"]["mirrored_counts"]["admissible"] == 3
    js = json.loads(cli(["analyze", "--samples", "3", "--json"]).out)
    assert js["per_arm"]["table"]["counts"]["admissible"] == 63
    bad = cli(["analyze", "--per-arm", "3"])
    assert bad.code == 2 and "--per-arm: expected (nq − 6) / 2 = 2 for 'nao_t14'" in bad.err
    assert "got 3" in bad.err and bad.out == ""
