"""000 §5.2, Fig. 4-8: the joint-limit criterion in the minimum representation's null space keeps
the right arm off its limits where the plain pseudoinverse does not.

From ``qpctrl run``'s own outputs (metrics.json's per-joint smallest margins of the QP and, under
``comparisons``, of "pseudo" and "joint limit motion"), checked against the margins recomputed from
the trajectory files; the figure's curves against the runs; the reference law's per-step guarantee
(the null-space term never brings the joint nearest a limit nearer) on random problems.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from qpctrl.control.reference import guarded_law
from qpctrl.scenarios import plots, runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.cli import capture as cli

pytestmark = [pytest.mark.filterwarnings("ignore::UserWarning")]

RIGHT_ARM = ["RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll", "RWristYaw"]  # q1-q5
NEAR = math.radians(2.0)  # the issue: "past its limit or within 2° of it"


@pytest.fixture(scope="module")
def figs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("jl") / "run"
    res = cli(["run", "joint_limit_optimisation", "--out", str(out), "--quiet"])
    assert res.code == 0, res.err
    return out, json.loads((out / "metrics.json").read_text())


def _recomputed(path: Path) -> dict[str, float]:
    """Each joint's smallest margin from a trajectory file (the start included)."""
    data = np.load(path)
    q = np.vstack((data["q0"][None, :], data["q"])) if "q0" in data.files else data["q"]
    m = np.minimum(q - data["lower"], data["upper"] - q).min(axis=0)
    return {str(n): float(v) for n, v in zip(data["joint_names"], m, strict=True)}


def test_the_joint_limit_motion_keeps_the_right_arm_off_its_limits(figs: tuple[Path, dict]) -> None:
    out, metrics = figs
    pseudo = metrics["comparisons"]["pseudo"]["joint_margins"]
    jlm = metrics["comparisons"]["joint limit motion"]["joint_margins"]
    qp = metrics["joint_margins"]
    for margins, stem in ((qp, "trajectory"), (pseudo, "trajectory_pseudo"),
                          (jlm, "trajectory_joint_limit_motion")):  # fmt: skip
        again = _recomputed(out / f"{stem}.npz")
        assert margins == pytest.approx(again, abs=1e-12), stem
    p_min = min(pseudo[n] for n in RIGHT_ARM)
    j_min = min(jlm[n] for n in RIGHT_ARM)
    assert p_min < NEAR, f"the pseudoinverse keeps {math.degrees(p_min):.2f}° on the right arm"
    assert all(jlm[n] > 0.0 for n in RIGHT_ARM)
    assert j_min >= (2.0 * p_min if p_min > 0.0 else 0.0), (
        f"joint limit motion {math.degrees(j_min):.2f}°, pseudo {math.degrees(p_min):.2f}°"
    )
    assert min(qp.values()) >= -1e-9  # the QP: the limits as inequalities
    assert metrics["limit_violations"] == 0 and metrics["passed"]
    # the same task reached by all three
    for run in (metrics, *metrics["comparisons"].values()):
        assert run["final_task_error"] < 1e-4
        assert run["max_closure_position_error"] < 1e-6


def test_the_figure_draws_q1_to_q5_of_each_run(figs: tuple[Path, dict], tmp_path: Path) -> None:
    out, _ = figs
    assert (out / "joints.png").stat().st_size > 10_000
    sc = scenario_spec.load("joint_limit_optimisation")
    assert sc.outputs.joints == tuple(RIGHT_ARM)
    runs = [runner.run(sc, solver="reference", label="pseudo", null_space=False),
            runner.run(sc, solver="reference", label="joint limit motion", null_space=True),
            runner.run(sc, label="qp")]  # fmt: skip
    drawn = plots.joints(runs, tmp_path / "joints.png", joints=sc.outputs.joints)
    assert list(drawn.curves) == RIGHT_ARM
    for name in RIGHT_ARM:
        i = runs[0].joint_names.index(name)
        assert drawn.lines[name] == (runs[0].lower[i], runs[0].upper[i])
        for run in runs:
            t, q = drawn.curves[name][run.label]
            np.testing.assert_array_equal(q[1:], run.q[:, i])
            assert q[0] == run.q0[i] and t[0] == 0.0
            np.testing.assert_array_equal(t[1:], run.t)
        # the saved runs are the ones drawn: the same margins as the command's
    saved = _recomputed(out / "trajectory_pseudo.npz")
    assert runs[0].joint_margins() == pytest.approx(saved, abs=1e-12)


def test_in_point_to_point_limits_the_joint_limit_motion_overshoots_less(tmp_path: Path) -> None:
    res = cli(["run", "point_to_point_limits", "--out", str(tmp_path / "r"), "--quiet"])
    assert res.code == 0, res.err
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    pseudo = metrics["comparisons"]["pseudo"]["joint_margins"]
    jlm = metrics["comparisons"]["joint limit motion"]["joint_margins"]
    assert min(pseudo.values()) < 0.0  # the pseudoinverse goes past a limit here
    assert min(jlm.values()) >= min(pseudo.values())  # the overshoot is no larger
    assert min(metrics["joint_margins"].values()) >= -1e-9  # the QP stays inside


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
