"""The peers PlaCo and Pink on every shipped kinematic scenario (scenarios/peers.py), against
qpctrl's own run of it with the same damping and no null-space criterion (the peers have none):
the same final configuration where the problem's solution is unique, the same task convergence,
our closure no worse than theirs, and what each peer cannot do said in its row; and ``qpctrl
compare`` with peers, ``--csv`` and ``--plot``."""

from __future__ import annotations

import csv
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from qpctrl.scenarios import runner, spec
from qpctrl.scenarios.cli import capture as cli
from qpctrl.scenarios.peers import run_peer
from qpctrl.scenarios.spec import ScenarioError

KINEMATIC = sorted(n for n in spec.shipped() if spec.load(n).type == "kinematic")
#: the final configurations agree to this (rad) where the solution is unique; limb_singularity
#: drives the arm into a singular posture, where the closed chain's motion is not unique
SAME_Q = {"placo": 3e-4, "pink": 3e-4}  #: (neither feeds the target's velocity forward)
SINGULAR = {"limb_singularity": 5e-2}
PLANE = ("point_on_plane", "point_on_plane_tilting")


@cache
def ours(name: str) -> runner.RunResult:
    return runner.run(spec.load(name), null_space=False)


@pytest.mark.parametrize("peer", ["placo", "pink"])
@pytest.mark.parametrize("name", KINEMATIC)
def test_each_peer_on_each_shipped_scenario(name: str, peer: str) -> None:
    scenario = spec.load(name)
    mine, theirs = ours(name), run_peer(scenario, peer)
    assert theirs.status == "ok" and theirs.steps == mine.steps == scenario.steps
    np.testing.assert_array_equal(theirs.t, mine.t)
    # the same convergence: both at the final target (the task error at the last step's start)
    assert mine.task_error[-1] < 1e-9 and theirs.task_error[-1] < 1e-9
    # the same final configuration (our joint order)
    tol = SINGULAR.get(name, SAME_Q[peer])
    assert float(np.abs(theirs.q[-1] - mine.q[-1]).max()) < tol
    # our closure no worse than theirs, at every step's start
    assert mine.closure_position.max() <= theirs.closure_position.max()
    assert mine.closure_rotation.max() <= theirs.closure_rotation.max()
    assert mine.violations == 0
    if peer == "placo":
        assert theirs.violations == 0


def test_pink_exceeds_a_position_limit_by_up_to_a_few_micro_radians() -> None:
    """A finding (docs/comparison.md): on point_to_point_limits Pink's ConfigurationLimit lets q
    pass a joint limit by 7.1e-7 rad with daqp (on 201 of 400 steps) and 4.9e-6 rad with proxqp (23),
    unclamped (+raw: the harness clamps every peer by default); PlaCo and qpctrl stay within 1e-9."""
    scenario = spec.load("point_to_point_limits")
    daqp, proxqp = run_peer(scenario, "pink+raw"), run_peer(scenario, "pink/proxqp+raw")
    for run, top, steps in ((daqp, 1e-6, 201), (proxqp, 1e-5, 23)):
        excess = np.maximum(run.q - run.upper, run.lower - run.q).max()
        assert 1e-7 < excess < top and run.violations == steps
        assert run.violation.max() == pytest.approx(excess, rel=1e-9)  # the position limit
    assert (
        run_peer(scenario, "placo").violation.max() < 1e-9
        and ours("point_to_point_limits").violations == 0
    )


def test_compare_with_peers_writes_the_table_as_csv_and_a_plot(tmp_path: Path) -> None:
    out, png = tmp_path / "table.csv", tmp_path / "errors.png"
    res = cli(["compare", "point_on_plane", "--solvers", "daqp-direct,osqp,reference,placo,pink,mink",
               "--quiet", "--set", "controller.null_space=false", "--csv", str(out), "--plot",
               str(png)])  # fmt: skip
    assert res.code == 0, res.err
    every = list(csv.DictReader(out.open()))
    assert [r["solver"] for r in every] == [
        "daqp-direct", "osqp", "reference", "placo", "pink/daqp", "mink/daqp"]  # fmt: skip
    for r in every:  # every one a result: a whole run to the plane
        assert r["status"] == "ok" and float(r["final_task_error"]) < 1e-9, r
        assert float(r["max_closure_position_m"]) < 1e-6 and r["limit_violations"] == "0", r
    rows = [every[0], every[3], every[4]]
    placo = run_peer(spec.load("point_on_plane", ["controller.null_space=false"]), "placo")
    assert float(rows[1]["max_closure_position_m"]) == float(placo.closure_position.max())
    assert float(rows[1]["final_task_error"]) == float(placo.task_error[-1])
    assert rows[1]["solve_us_median"] == ""  # a peer has no solve time of its own
    assert png.stat().st_size > 10_000


def test_compare_gives_every_solver_one_priority_and_the_peers_their_feed(tmp_path: Path) -> None:
    """``--priority soft --feed start``: ours on the scenario with task.priority soft, the peers
    the same soft task and the target of the step's start: the CSV's figures those of the runs made
    directly so, and not those of the defaults (the scenario's hard task, the step's end)."""
    from qpctrl.scenarios import cli as cli_module
    from qpctrl.scenarios import peers, runner

    assert set(cli_module.PRIORITY_FLAGS) == set(peers.PRIORITY_CHOICES)
    assert cli_module.FEED_FLAGS == peers.FEEDS and peers.PRIORITY == "scenario"
    out = tmp_path / "table.csv"
    res = cli(["compare", "point_to_point", "--solvers", "daqp-direct,placo", "--quiet",
               "--priority", "soft", "--feed", "start", "--csv", str(out)])  # fmt: skip
    assert res.code == 0, res.err
    rows = {r["solver"]: r for r in csv.DictReader(out.open())}
    soft = spec.load("point_to_point", ["task.priority=soft"])
    ours = runner.run(soft, solver="daqp-direct")
    placo = run_peer(soft, "placo", feed="start")
    default = run_peer(spec.load("point_to_point"), "placo")
    assert float(rows["daqp-direct"]["final_task_error"]) == float(ours.task_error[-1])
    assert float(rows["placo"]["final_task_error"]) == float(placo.task_error[-1])
    assert float(rows["placo"]["max_closure_position_m"]) == float(placo.closure_position.max())
    assert float(placo.task_error.max()) > 10 * float(default.task_error.max())  # a step behind
    res = cli(["compare", "point_to_point", "--solvers", "placo", "--priority", "firm"])
    assert res.code == 2 and "--priority: invalid choice: 'firm'" in res.err


def test_peer_names_and_scenario_types_are_checked() -> None:
    res = cli(["compare", "point_to_point", "--solvers", "pink/nosuch", "--quiet"])
    assert (
        res.code == 2
        and "--solvers: 'pink/nosuch': Pink's backend 'nosuch' is not an installed" in res.err
    )
    res = cli(["compare", "dynamic_pid_step", "--solvers", "placo", "--quiet"])
    assert (
        res.code == 2
        and "'placo' runs kinematic scenarios; 'dynamic_pid_step' is dynamic" in res.err
    )
    with pytest.raises(ScenarioError, match="is not a peer"):
        run_peer(spec.load("point_to_point"), "drake")


def test_a_peer_failing_mid_run_keeps_its_rows(monkeypatch: pytest.MonkeyPatch) -> None:
    import placo

    calls = {"n": 0}
    solve = placo.KinematicsSolver.solve

    def failing(self: object, apply: bool) -> object:
        calls["n"] += 1
        if calls["n"] > 5:
            raise RuntimeError("infeasible")
        return solve(self, apply)

    monkeypatch.setattr(placo.KinematicsSolver, "solve", failing)
    run = run_peer(spec.load("point_to_point"), "placo")
    assert run.steps == 5 and run.status == "failed at step 5: RuntimeError: infeasible"
