"""000 §5.2, Figs. 4-8: the joint-limit criterion in the minimum representation's null space keeps
the arm within its limits where the plain pseudoinverse law passes them; the QP keeps every limit.

On the shipped mirrored targets (``point_to_point_limits``: the left arm's LElbowRoll;
``joint_limit_optimisation``: the right arm's RElbowRoll), from ``qpctrl run``'s own outputs
(metrics.json's per-joint smallest margins of the QP and, under ``comparisons``, of "pseudo" and
"joint limit motion"), checked against the margins recomputed from the trajectory files: the
pseudoinverse past the named joint's limit by at least 2°, the criterion (the scenarios' settings)
every joint at least 1° inside, the QP on no step past a limit. The settings against the rule of
docs/scripts/joint_limit_study.py (every cell the rule would take before them fails it); the
figures' curves against the runs; the reference law's per-step guarantee (the null-space term
never brings the joint nearest a limit nearer) on random problems.
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from qpctrl.control.reference import guarded_law
from qpctrl.scenarios import plots, runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.cli import capture as cli

pytestmark = [pytest.mark.filterwarnings("ignore::UserWarning")]

SCRIPTS = Path(__file__).resolve().parents[1] / "docs" / "scripts"
#: arm -> (its shipped scenario, its q1-q5, the joint the move drives past its limit)
ARMS = {
    "left": ("point_to_point_limits",
             ["LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll", "LWristYaw"], "LElbowRoll"),
    "right": ("joint_limit_optimisation",
              ["RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll", "RWristYaw"], "RElbowRoll"),
}  # fmt: skip
PAST = math.radians(2.0)  # the pseudoinverse passes the named joint's limit by at least this
MARGIN = math.radians(1.0)  # the criterion keeps every joint at least this far inside (the rule's)
LIMIT_TOL = 1e-9  # runner.VIOLATION_TOL: the QP's bounds up to the solver's tolerance


def _script(name: str) -> ModuleType:
    """docs/scripts/<name>.py imported as a module."""
    loaded = importlib.util.spec_from_file_location(f"docs_{name}", SCRIPTS / f"{name}.py")
    assert loaded is not None and loaded.loader is not None
    module = importlib.util.module_from_spec(loaded)
    sys.modules[loaded.name] = module
    loaded.loader.exec_module(module)
    return module


@pytest.fixture(scope="module", params=list(ARMS))
def shipped(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, Path, dict]:
    """``qpctrl run`` of an arm's shipped scenario: (arm, its output folder, its metrics.json)."""
    arm = request.param
    out = tmp_path_factory.mktemp(f"jl_{arm}") / "run"
    res = cli(["run", ARMS[arm][0], "--out", str(out), "--quiet"])
    assert res.code == 0, res.err
    return arm, out, json.loads((out / "metrics.json").read_text())


def _recomputed(path: Path) -> dict[str, float]:
    """Each joint's smallest margin from a trajectory file (the start included)."""
    data = np.load(path)
    q = np.vstack((data["q0"][None, :], data["q"])) if "q0" in data.files else data["q"]
    m = np.minimum(q - data["lower"], data["upper"] - q).min(axis=0)
    return {str(n): float(v) for n, v in zip(data["joint_names"], m, strict=True)}


def test_the_pseudoinverse_passes_a_limit_the_criterion_keeps_inside_the_qp_keeps_every_limit(
    shipped: tuple[str, Path, dict],
) -> None:
    arm, out, metrics = shipped
    _, _, near = ARMS[arm]
    pseudo = metrics["comparisons"]["pseudo"]["joint_margins"]
    jlm = metrics["comparisons"]["joint limit motion"]["joint_margins"]
    qp = metrics["joint_margins"]
    for margins, stem in ((qp, "trajectory"), (pseudo, "trajectory_pseudo"),
                          (jlm, "trajectory_joint_limit_motion")):  # fmt: skip
        again = _recomputed(out / f"{stem}.npz")
        assert margins == pytest.approx(again, abs=1e-12), stem
        assert len(margins) == 10  # every joint of both arms
    # the pseudoinverse: past the named joint's limit by at least 2°, the run's deepest excursion
    assert pseudo[near] <= -PAST, f"pseudo {math.degrees(pseudo[near]):+.2f}° on {near}"
    assert min(pseudo, key=pseudo.__getitem__) == near
    assert metrics["comparisons"]["pseudo"]["limit_violations"] > 0
    assert metrics["comparisons"]["pseudo"]["max_violation"] == pytest.approx(
        -pseudo[near], abs=1e-12
    )
    # the criterion: every joint at least 1° inside
    low = min(jlm, key=jlm.__getitem__)
    assert jlm[low] >= MARGIN, f"joint limit motion {math.degrees(jlm[low]):+.2f}° on {low}"
    assert metrics["comparisons"]["joint limit motion"]["limit_violations"] == 0
    # the QP: the limits as inequalities, no step past one
    assert min(qp.values()) >= -LIMIT_TOL
    assert metrics["limit_violations"] == 0 and metrics["passed"]
    # the same task reached by all three, the chain closed
    for run in (metrics, *metrics["comparisons"].values()):
        assert run["final_task_error"] < 1e-4
        assert run["max_closure_position_error"] < 1e-6


def test_the_two_targets_are_mirrored() -> None:
    """The right arm's scenario is the left arm's mirrored (y and the joints' signs): the
    pseudoinverse runs' margins are the same joint for joint, left for right."""
    left, right = (scenario_spec.load(ARMS[arm][0]) for arm in ARMS)
    assert left.controller == right.controller and left.duration == right.duration
    a = runner.run(left, solver="reference", label="pseudo", null_space=False).joint_margins()
    b = runner.run(right, solver="reference", label="pseudo", null_space=False).joint_margins()
    swap = {n: ("R" + n[1:] if n[0] == "L" else "L" + n[1:]) for n in a}
    assert {swap[n]: v for n, v in a.items()} == pytest.approx(b, abs=1e-6)


def test_the_shipped_settings_are_the_studys_rule() -> None:
    """docs/scripts/joint_limit_study.py's rule (the smallest step, then gain, keeping every joint
    ≥ 1° inside on both targets): the shipped settings pass it, and every cell of the study's grid
    the rule would take before them fails it (on the left target: failing on one arm fails)."""
    study = _script("joint_limit_study")
    assert study.MARGIN == MARGIN
    assert {arm: ARMS[arm][0] for arm in ARMS} == study.TARGETS
    c = scenario_spec.load(ARMS["left"][0]).controller
    chosen = (c.null_space_gain, c.null_space_step)
    assert chosen in {(g, s) for g in study.GAINS for s in study.STEPS}
    grid = {chosen: {arm: study.criterion(arm, *chosen) for arm in ARMS}}
    for g in study.GAINS:
        for s in study.STEPS:
            if (s, g) < (chosen[1], chosen[0]):
                grid[(g, s)] = {"left": study.criterion("left", g, s)}
                assert not study.passes(grid[(g, s)]), (g, s)
    assert len(grid) > 1 and study.choose(grid) == chosen


@pytest.fixture(scope="module")
def three() -> dict[str, list[runner.RunResult]]:
    """Each arm's three runs as the figure script runs them."""
    figures = _script("joint_limit_figures")
    return {arm: figures.runs(ARMS[arm][0]) for arm in ARMS}


def test_the_figures_draw_the_limits_and_the_three_laws(
    three: dict[str, list[runner.RunResult]], tmp_path: Path
) -> None:
    """docs/figures/joint_limits.png (docs/scripts/joint_limit_figures.py): each arm's q1-q5 and its
    elbow zoomed at its limit, the curves the runs' (in degrees, exactly), the lines the limits;
    and the run's own joints figure (qpctrl.scenarios.plots.joints) of the right arm's q1-q5."""
    figures = _script("joint_limit_figures")
    drawn = figures.figure(three, tmp_path / "joint_limits.png")
    assert (tmp_path / "joint_limits.png").stat().st_size > 50_000
    for arm, runs in three.items():
        assert [r.label for r in runs] == ["pseudo", "joint limit motion", "qp"]
        _, joints, near = ARMS[arm]
        first = runs[0]
        for key in [f"{arm} {j}" for j in joints] + [f"{arm} {near} zoom"]:
            name = key.split()[1]
            i = first.joint_names.index(name)
            lower, upper = math.degrees(first.lower[i]), math.degrees(first.upper[i])
            if key.endswith("zoom"):  # the limit the pseudoinverse passed, and 1° inside it
                # LElbowRoll bends down to its lower limit, RElbowRoll (mirrored) up to its upper
                limit, inside = (lower, 1.0) if arm == "left" else (upper, -1.0)
                assert drawn.lines[key] == pytest.approx((limit, limit + inside), abs=1e-12)
            else:
                assert drawn.lines[key] == (lower, upper)
            for run in runs:
                t, q = drawn.curves[key][run.label]
                np.testing.assert_array_equal(q[1:], np.degrees(run.q[:, i]))
                assert q[0] == math.degrees(run.q0[i]) and t[0] == 0.0
                np.testing.assert_array_equal(t[1:], run.t)
    runs = three["right"]
    sc = runs[0].scenario
    assert list(sc.outputs.joints) == ARMS["right"][1]
    own = plots.joints(runs, tmp_path / "joints.png", joints=sc.outputs.joints)
    assert list(own.curves) == ARMS["right"][1]
    for name in ARMS["right"][1]:
        i = runs[0].joint_names.index(name)
        assert own.lines[name] == (runs[0].lower[i], runs[0].upper[i])
        for run in runs:
            np.testing.assert_array_equal(own.curves[name][run.label][1][1:], run.q[:, i])


def test_the_figure_scripts_runs_are_the_commands(
    three: dict[str, list[runner.RunResult]], shipped: tuple[str, Path, dict]
) -> None:
    """The runs the figures draw are those ``qpctrl run`` saves: the same margins, per law."""
    arm, out, _ = shipped
    for run, stem in zip(three[arm], ("trajectory_pseudo", "trajectory_joint_limit_motion",
                                      "trajectory"), strict=True):  # fmt: skip
        assert run.joint_margins() == pytest.approx(_recomputed(out / f"{stem}.npz"), abs=1e-12)


@pytest.mark.parametrize("seed", range(20))
def test_the_null_space_term_never_brings_the_nearest_joint_nearer(seed: int) -> None:
    """Random task and closure rows, a Z and a configuration with joints near their limits: the
    step with the (shortened) null-space term leaves the smallest margin no smaller than the step
    without it; and where Z helps it is kept whole."""
    rng = np.random.default_rng(seed)
    n = 10
    A, B = rng.normal(size=(6, n)), rng.normal(size=(3, n))
    r, v = rng.normal(scale=0.01, size=6), rng.normal(scale=0.05, size=3)
    lower, upper = -np.ones(n), np.ones(n)
    q = rng.uniform(-0.9, 0.9, n)
    q[rng.integers(n)] = 0.999 * rng.choice([-1.0, 1.0])
    dt = 0.01
    Z = rng.normal(scale=5.0, size=n)
    vmax = np.full(n, 50.0)

    def smallest(qd: np.ndarray) -> float:
        end = q + qd * dt
        return float(np.minimum(end - lower, upper - end).min())

    plain = guarded_law(B, v, A, r, None, vmax)
    step = guarded_law(B, v, A, r, Z, vmax, limits=(q, lower, upper, dt))
    assert smallest(step.qdot) >= smallest(plain.qdot) - 1e-15
    assert step.null_scale in (0.0, 1.0, 0.5, 0.25, 0.125, 0.0625)
    free = guarded_law(B, v, A, r, Z, vmax)  # unguarded: the whole P Z
    if smallest(free.qdot) >= smallest(plain.qdot):
        assert step.null_scale == 1.0
        np.testing.assert_allclose(step.qdot, free.qdot, atol=1e-14)
