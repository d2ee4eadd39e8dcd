"""Scenario files and runs in-process (scenarios/spec.py, runner.py, plots.py).

The parser and its overrides (``load(name, sets)``, ``apply_set``), runs of every shipped scenario on
a short horizon (checks passed, bit-identical from run to run and solver by solver), runs stopped by
Ctrl-C or by a solver error (partial results equal to the uninterrupted run's first steps, with the
status), a target out of reach (warning, closest point), and the figures of a run.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Callable
from dataclasses import replace
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import numpy.typing as npt
import pytest

from qpctrl.control import available_solvers
from qpctrl.models import available, load
from qpctrl.scenarios import plots, runner, spec
from qpctrl.scenarios.outputs import OutputFolder
from qpctrl.scenarios.spec import ScenarioError

Array = npt.NDArray[np.float64]
StopQp = Callable[[int, str], None]  #: the conftest fixture ``stop_qp_at``

pytestmark = [  # qpsolvers' "exited with status ...", osqp's notices
    pytest.mark.filterwarnings("ignore::UserWarning"),
    pytest.mark.filterwarnings("ignore::PendingDeprecationWarning"),
    # the pseudoinverse law without limits diverges near a singularity (limb_singularity, far targets)
    pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning"),
]

#: shipped scenario -> a horizon (s) that still reaches its (first) target
SHORT = {
    "point_to_point": 2.3,
    "point_to_point_limits": 2.3,
    "point_on_plane": 1.8,
    "point_on_plane_tilting": 4.2,
    "passive_grasp_6dof": 1.8,
    "benchmark": 2.6,
    "limb_singularity": 5.0,  # the barrier stops its first move short (by design): the whole run
    "fast_move": 0.6,  # the whole run: 0.1 s move, 0.5 s hold
    "talos_lift": 2.0,  # the lift (1.5 s) and its hold: TALOS's arms, a URDF robot
    "joint_limit_optimisation": 3.0,  # the whole run: the move (2 s) and its hold
    # dynamic (simulated at 1 kHz): the whole runs, the PID's error decaying to its tolerance (run
    # whole by tests/test_cli_run.py; here on DYNAMIC_HORIZON, below)
    "dynamic_pid_step": 3.0,
    "dynamic_pid_trajectory": 5.5,
    "torque_limits": 2.0,
}
ARRAYS = (
    "t", "q", "qdot", "task_error", "closure_position", "closure_rotation", "iterations",
    "violation", "limit_margin",
)  # fmt: skip  # every recorded array but the measured solve_time


def short(name: str, *sets: str) -> spec.Scenario:
    return spec.load(name, [f"duration={SHORT[name]}", *sets])


#: the dynamic scenarios' horizon (s) in process: 500 steps at 1 kHz, every part of the simulated
#: loop (the torque QP, the integrator, the PID's integral) run on each step. Their whole runs (the
#: target reached at SHORT's horizon) are checked through ``qpctrl run`` by tests/test_cli_run.py
#: (test_dynamic_scenario_passes_its_checks_with_its_outputs, the Fig. 10 tests): the same
#: runner.run and runner.check, on the same scenarios
DYNAMIC_HORIZON = 0.5


def horizon(name: str) -> spec.Scenario:
    """The scenario on its horizon here: SHORT's, or DYNAMIC_HORIZON for a dynamic one."""
    if spec.load(name).type == "dynamic":
        return spec.load(name, [f"duration={DYNAMIC_HORIZON}"])
    return short(name)


@cache
def first_run(name: str) -> runner.RunResult:
    """``runner.run(horizon(name))`` once per process: the run checked by
    test_every_shipped_scenario_passes_in_process is the first of the two compared by
    test_same_scenario_twice_is_bit_identical (nothing mutates it)."""
    return runner.run(horizon(name))


def same_trajectory(a: runner.RunResult, b: runner.RunResult) -> bool:
    return (
        all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ARRAYS)
        and a.step_status == b.step_status
        and a.status == b.status
        and np.array_equal(a.q0, b.q0)
    )


def raw(name: str) -> dict[str, Any]:
    return tomllib.loads(resources.files("qpctrl.scenarios").joinpath(f"{name}.toml").read_text())


# -- scenario files -------------------------------------------------------------------------------
def test_shipped_lists_the_toml_files() -> None:
    # (and the compliance scenarios, which have no task: tests/test_compliance_runs.py)
    assert spec.shipped() == sorted([*SHORT, "mpcc_nao", "mpcc_planar", "mpcc_planar_paper_force"])


@pytest.mark.parametrize("name", sorted(SHORT))
def test_every_shipped_scenario_loads(name: str) -> None:
    s = spec.load(name)
    data = raw(name)
    assert s.name == data["name"] == name
    assert (s.model in available()) != (s.urdf is not None) and s.task.type == data["task"]["type"]
    assert s.duration == data["duration"]
    assert s.steps == math.ceil(round(s.duration / s.controller.dt, 9))
    assert len(s.task.waypoints) == len(data["task"]["waypoints"])
    for wp, wp_raw in zip(s.task.waypoints, data["task"]["waypoints"], strict=True):
        for key, value in wp_raw.items():
            if key == "normal":  # kept as the unit vector
                np.testing.assert_allclose(wp.normal, np.array(value) / np.linalg.norm(value))
                continue
            assert getattr(wp, key) == (tuple(value) if isinstance(value, list) else value)
    assert s.initial == data.get("initial", {})
    assert Path(s.source).name == f"{name}.toml"
    # a shipped file by its path gives the same scenario
    assert replace(spec.load(s.source), source="") == replace(s, source="")


def test_defaults_of_a_minimal_file(tmp_path: Path) -> None:
    path = tmp_path / "minimal.toml"
    path.write_text('name = "m"\nmodel = "nao_t14"\n[task]\n[[task.waypoints]]\n')
    s = spec.load(path)
    assert s.duration == 3.0 and s.controller == spec.ControllerSpec()
    assert s.checks == spec.ChecksSpec() and s.outputs == spec.OutputsSpec()
    assert s.task == spec.TaskSpec(waypoints=(spec.Waypoint(),))
    assert s.controller.solver == "daqp-direct" and s.controller.dt == 0.01
    assert s.checks.closure_position == 1e-6 and s.checks.max_violations == 0
    assert s.steps == 300


def test_overrides_with_set() -> None:
    s = spec.load(
        "point_to_point",
        [
            "duration=1.5",
            "controller.dt = 0.005",
            "controller.solver=osqp",  # not TOML: read as a string
            'description="a b"',
            "task.waypoints.0.offset=[0.0, 0.0, 0.01]",
            "task.waypoints.0.hold=0",
            "checks.max_violations=2",
            "outputs.plots=false",
        ],
    )
    assert s.duration == 1.5 and s.controller.dt == 0.005 and s.steps == 300
    assert s.controller.solver == "osqp" and s.description == "a b"
    assert s.task.waypoints[0].offset == (0.0, 0.0, 0.01) and s.task.waypoints[0].hold == 0.0
    assert s.checks.max_violations == 2 and s.outputs.plots is False
    # the rest as in the file
    assert s.task.waypoints[0].duration == 2.0 and s.controller.on_conflict == "soften"
    # the model's options, when the model is a table
    passive = spec.load("passive_grasp_6dof", ["model.axis=contact_line"])
    assert passive.model == "nao_t14_passive_grasp"
    assert passive.model_options == {"axis": "contact_line"}


def test_apply_set_on_a_table() -> None:
    data: dict[str, Any] = {"a": {"b": [{"c": 1}]}, "s": "x"}
    spec.apply_set(data, "a.b.0.c=2.5")
    spec.apply_set(data, "a.new.deep=true")
    spec.apply_set(data, "s=not toml")
    spec.apply_set(data, "a.b.0=7")
    assert data == {"a": {"b": [7], "new": {"deep": True}}, "s": "not toml"}
    for item, message in [
        ("nokey", "--set: expected key=value, got 'nokey'"),
        ("s.x=1", "--set s.x: 's' is not a table"),
        ("a.b.1=0", "--set a.b.1: expected an index below 1, got '1'"),
        ("a.b.x.y=0", "--set a.b.x: expected an index below 1, got 'x'"),
    ]:
        with pytest.raises(ScenarioError) as info:
            spec.apply_set(data, item)
        assert str(info.value) == message


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({}, "scenario: missing required key 'name'"),
        ({"name": "x", "task": {}}, "scenario: missing required key 'model'"),
        ({"name": "x", "model": "nao_t14"}, "scenario: missing required key 'task'"),
        ({"nme": "x"}, "scenario: unknown key 'nme'; did you mean 'name'?"),
        ({"name": "x", "model": "nao_t14", "task": []}, "task: expected a table, got []"),
        (
            {"name": "x", "model": "nao_t14", "task": {"waypoints": [{}]}, "checks": 3},
            "checks: expected a table, got 3",
        ),
        (
            {"name": "x", "model": "nao_t14", "task": {"waypoints": [3]}},
            "task.waypoints[0]: expected a table, got 3",
        ),
        (
            {"name": "x", "model": "nao_t14", "task": {"waypoints": [{}]}, "initial": [1]},
            "initial: expected a table of joint values, got [1]",
        ),
        (
            {"name": "x", "model": "nao_t14", "task": {"waypoints": [{}]}, "duration": math.inf},
            "duration: expected a finite number in (0, 1e+06] (s), got inf",
        ),
    ],
)
def test_parse_errors_name_the_field(data: dict[str, Any], message: str) -> None:
    with pytest.raises(ScenarioError) as info:
        spec.parse(data)
    assert str(info.value).startswith(message), str(info.value)
    assert isinstance(info.value, ValueError)


def test_unknown_key_lists_the_valid_ones() -> None:
    with pytest.raises(ScenarioError) as info:
        spec.load("point_to_point", ["controller.null_space_gian=0.1"])
    message = str(info.value)
    assert "controller: unknown key 'null_space_gian'; did you mean 'null_space_gain'?" in message
    valid = message.split("(valid: ")[1].rstrip(")").split(", ")
    assert valid == [f.name for f in spec.ControllerSpec.__dataclass_fields__.values()]


def test_initial_configuration_errors() -> None:
    with pytest.raises(ScenarioError) as info:
        runner.run(spec.load("point_to_point", ["initial.LElbowRoll=0.1"]))
    lo, hi = load("nao_t14").lower, load("nao_t14").upper
    i = load("nao_t14").joint_names.index("LElbowRoll")
    assert str(info.value) == (
        f"initial.LElbowRoll: 0.1 rad is outside the joint's limits [{lo[i]:.6g}, {hi[i]:.6g}]"
    )
    with pytest.raises(
        ScenarioError, match=r"initial\.LElbowRol: unknown joint; closest: 'LElbowRoll'"
    ):
        runner.run(spec.load("point_to_point", ["initial.LElbowRol=0.1"]))


def test_with_solver() -> None:
    s = spec.load("point_to_point")
    t = spec.with_solver(s, "osqp")
    assert t.controller.solver == "osqp" and s.controller.solver == "daqp-direct"
    assert replace(t, controller=s.controller) == s


# -- runs -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(SHORT))
def test_every_shipped_scenario_passes_in_process(name: str) -> None:
    """Every check passes on SHORT's horizon; a dynamic scenario's on DYNAMIC_HORIZON, all but
    target_reached (its target reached on the whole run: tests/test_cli_run.py)."""
    s = horizon(name)
    result = first_run(name)
    pseudo = law = None
    if s.checks.reference_violates:
        pseudo = runner.run(s, solver="reference", label="pseudo", null_space=False)
    if s.checks.law_saturates:  # a dynamic scenario's: the computed-torque law asks too much
        law = runner.run(s, solver="reference", label="computed torque")
    checks = runner.check(result, pseudo or law)
    if s.type == "dynamic":
        assert set(checks) > {"target_reached", "effort_limits"}
        assert all(c["ok"] for k, c in checks.items() if k != "target_reached"), checks
    else:
        assert result.passed, checks
    assert result.status == "ok" and result.steps == s.steps and not result.warnings
    assert result.solver == s.controller.solver and result.label == s.controller.solver
    n = len(result.joint_names)
    assert result.q.shape == result.qdot.shape == (s.steps, n)
    assert np.allclose(result.t, s.controller.dt * np.arange(1, s.steps + 1), rtol=0, atol=1e-12)
    assert not any(st.startswith("softened") for st in result.step_status)  # hard tasks held
    names = result.joint_names
    if s.urdf is None:
        assert names == load(s.model, **s.model_options).joint_names
    for joint, value in s.initial.items():
        assert result.q0[names.index(joint)] == value
    assert result.closure_position.max() <= 1e-6
    if s.controller.joint_limits and s.controller.velocity_limits:
        assert result.violations == 0
    if pseudo is not None:
        assert checks["reference_violates"] == {"ok": True, "value": pseudo.violations}
        assert pseudo.violations > 0
        # without the pseudoinverse run this check cannot pass
        assert runner.check(result)["reference_violates"]["ok"] is False
    if law is not None:
        assert checks["law_saturates"]["ok"] and checks["law_saturates"]["value"] > 1.0
        assert runner.check(result)["law_saturates"]["ok"] is False


@pytest.mark.parametrize("solver", available_solvers(reference=False))
def test_every_backend_passes_the_limit_scenario(solver: str) -> None:
    """point_to_point_limits in full (hard task, bounds active for hundreds of steps, H the damping
    λ I alone): every backend completes it within its checks (piqp needs the objective scaled)."""
    s = spec.load("point_to_point_limits")
    result = runner.run(s, solver=solver)
    assert result.status == "ok" and result.steps == s.steps, result.status
    checks = runner.check(result)
    assert all(c["ok"] for name, c in checks.items() if name != "reference_violates"), checks
    assert result.violations == 0


@pytest.mark.parametrize("name", sorted(SHORT))
def test_same_scenario_twice_is_bit_identical(name: str) -> None:
    """Two runs of the scenario (its first the one the test above checked), and two of its
    reference law, bit for bit (a dynamic one on DYNAMIC_HORIZON)."""
    s = horizon(name)
    a, b = first_run(name), runner.run(s)
    assert same_trajectory(a, b) and b.steps == s.steps
    ref_a = runner.run(s, solver="reference", null_space=False)
    ref_b = runner.run(s, solver="reference", null_space=False)
    assert same_trajectory(ref_a, ref_b)


# proxsuite's two backends are left out: their trajectories are not always bit-identical from run
# to run (two outcomes, |Δq| ≈ 1e-10 rad, depending on the process: see the report)
DETERMINISTIC = [s for s in available_solvers() if not s.startswith("proxqp")]


@pytest.mark.parametrize("solver", DETERMINISTIC)
def test_every_solver_repeats_itself_bit_for_bit(solver: str) -> None:
    s = short("point_to_point_limits")
    first = runner.run(s, solver=solver)
    runner.run(s, solver="daqp-direct")  # another run between: no state carried over
    assert same_trajectory(first, runner.run(s, solver=solver))


def test_progress_is_called_after_every_step() -> None:
    calls: list[tuple[int, int]] = []
    s = spec.load("point_to_point", ["duration=0.2"])
    runner.run(s, progress=lambda done, total: calls.append((done, total)))
    assert calls == [(k, 20) for k in range(1, 21)]


# -- stopped runs ---------------------------------------------------------------------------------
def assert_partial(part: runner.RunResult, full: runner.RunResult, k: int) -> None:
    assert part.steps == k and len(part.step_status) == k
    for key in ARRAYS:
        assert np.array_equal(getattr(part, key), getattr(full, key)[:k]), key
    assert part.step_status == full.step_status[:k]
    checks = runner.check(part)
    assert checks["completed"] == {"ok": False, "value": part.status}
    assert not part.passed


@pytest.mark.parametrize("k", [1, 53])
def test_ctrl_c_in_a_step_keeps_the_steps_done(k: int, stop_qp_at: StopQp) -> None:
    s = spec.load("point_to_point", ["duration=1.0"])
    full = runner.run(s)
    stop_qp_at(k, "interrupt")
    part = runner.run(s)
    assert part.status == f"interrupted at step {k}"
    assert_partial(part, full, k)


def test_ctrl_c_in_the_progress_callback_keeps_the_steps_done() -> None:
    s = spec.load("point_to_point", ["duration=1.0"])
    full = runner.run(s)

    def progress(done: int, total: int) -> None:
        if done == 40:
            raise KeyboardInterrupt

    part = runner.run(s, progress=progress)
    assert part.status == "interrupted at step 40"
    assert_partial(part, full, 40)


def test_a_solver_error_keeps_the_steps_done(stop_qp_at: StopQp) -> None:
    s = spec.load("point_to_point", ["duration=1.0"])
    full = runner.run(s)
    stop_qp_at(61, "fail")
    part = runner.run(s)
    assert part.status.startswith("failed at step 61: SolverError: solver daqp-direct failed")
    assert "forced failure" in part.status
    assert_partial(part, full, 61)
    # the reference law does not use the backend: unaffected
    assert runner.run(s, solver="reference").status == "ok"


def test_partial_results_are_saved_with_their_status(tmp_path: Path, stop_qp_at: StopQp) -> None:
    s = spec.load("point_to_point", ["duration=1.0"])
    stop_qp_at(25, "interrupt")
    part = runner.run(s)
    runner.check(part)
    with OutputFolder(tmp_path, "test") as folder:
        assert runner.save(part, folder) == ["trajectory.npz", "trajectory.csv"]
        paths = folder.commit(runner.metrics_of(part, {"extra": 1}))
    assert [p.name for p in paths] == ["trajectory.csv", "trajectory.npz", "metrics.json"]
    metrics_path = paths[-1]
    with np.load(tmp_path / "trajectory.npz") as z:
        assert z["q"].shape == (25, len(part.joint_names)) and len(z["status"]) == 25
        assert np.array_equal(z["q"], part.q) and np.array_equal(z["q0"], part.q0)
    assert len((tmp_path / "trajectory.csv").read_text().splitlines()) == 26
    m = json.loads(metrics_path.read_text())
    assert m["status"] == "interrupted at step 25" and m["passed"] is False
    assert m["steps"] == 25 and m["steps_planned"] == 100 and m["extra"] == 1
    assert m["final_task_error"] == float(part.task_error[-1])
    assert m["files"] == ["trajectory.csv", "trajectory.npz", "metrics.json"]


def test_a_run_stopped_before_its_first_step(tmp_path: Path, stop_qp_at: StopQp) -> None:
    s = spec.load("point_to_point", ["duration=0.3"])
    stop_qp_at(0, "interrupt")
    part = runner.run(s)
    assert part.status == "interrupted at step 0" and part.steps == 0
    assert part.closest == {} and part.warnings == []
    checks = runner.check(part)
    assert checks["completed"]["ok"] is False and checks["target_reached"]["ok"] is False
    m = part.metrics()
    assert m["final_task_error"] is None and m["min_joint_limit_margin"] is None
    assert m["solve_time_us"] == {"median": None, "p90": None, "max": None}
    with OutputFolder(tmp_path, "test") as folder:
        runner.save(part, folder)
        metrics_path = folder.commit(runner.metrics_of(part))[-1]
    with np.load(tmp_path / "trajectory.npz") as z:
        assert z["q"].shape == (0, len(part.joint_names))
    assert json.loads(metrics_path.read_text())["steps"] == 0


# -- a target out of reach ------------------------------------------------------------------------
FAR = [
    "task.waypoints.0.offset=[0.2, 0.0, 0.0]",
    "task.waypoints.0.duration=0.5",
    "task.waypoints.0.hold=0.2",
    "duration=0.7",
]


def test_a_target_out_of_reach_warns_with_the_closest_point() -> None:
    result = runner.run(spec.load("point_to_point", [*FAR, "task.priority=soft"]))
    assert result.status == "ok" and result.steps == 70
    checks = runner.check(result)
    assert checks["target_reached"]["ok"] is False and checks["target_reached"]["value"] > 0.1
    [warning] = result.warnings
    assert warning.startswith("target not reached: final task error 0.19")
    assert "closest" in warning and "object point [" in warning
    assert set(result.closest) == {"distance_to_final_target", "t", "object_point"}
    assert result.closest["t"] in result.t.tolist() and len(result.closest["object_point"]) == 3


def test_no_warning_when_the_horizon_ends_before_the_target() -> None:
    """Stopped early by --set duration, the run has not failed to reach the target: no warning."""
    result = runner.run(spec.load("point_to_point", [*FAR[:3], "duration=0.3"]))
    assert result.warnings == [] and result.status == "ok"


def test_the_closure_holds_when_a_hard_task_is_softened() -> None:
    """A hard task on a target 0.2 m out of reach, softened every step: q̇ runs into its velocity
    bounds (steps of up to 0.19 rad), where the Newton projections onto the closure keep the loop closed
    to 1e-6 m at every step; without them (max_corrections 0) it opens by more than 1e-5 m."""
    result = runner.run(spec.load("point_to_point", FAR))
    assert any(st.startswith("softened") for st in result.step_status)
    steps = np.linalg.norm(result.qdot, axis=1) * result.scenario.controller.dt
    assert steps.max() > 0.15  # fast steps happen
    assert result.closure_position.max() <= 1e-6
    assert result.violation.max() <= 0.0
    uncorrected = runner.run(
        spec.load("point_to_point", [*FAR, "controller.closure_corrections=0"])
    )
    assert uncorrected.closure_position.max() > 1e-5


def _flips(qdot: np.ndarray) -> int:
    """Steps where some joint reverses a velocity of more than 1 rad/s."""
    reverse = (np.sign(qdot[1:]) * np.sign(qdot[:-1]) < 0) & (np.abs(qdot[1:]) > 1.0)
    return int(reverse.any(axis=1).sum())


def test_lm_damping_stops_the_chatter_on_a_target_out_of_reach() -> None:
    """A soft task of weight 1000 on a target 0.2 m out of reach: without any damping (sr_damping 0,
    lm_damping 0) q̇ reverses at its bounds on most of the 70 steps (54); with lm_damping 0.1 (μ =
    0.1 · 1000 · ‖e‖² ≈ 4) it settles, and so it does with the default singularity-robust damping
    alone (μ_s = 0.01 · 1000 · ‖e‖ ≈ 2); the object ends as close to the target (the least-squares
    point) within 1 mm."""
    soft = [*FAR, "task.priority=soft", "task.weight=1000"]
    chatter = runner.run(spec.load("point_to_point", [*soft, "task.sr_damping=0"]))
    damped = runner.run(
        spec.load("point_to_point", [*soft, "task.sr_damping=0", "task.lm_damping=0.1"])
    )
    robust = runner.run(spec.load("point_to_point", soft))
    assert _flips(chatter.qdot) > 40  # of 70 steps
    for run in (damped, robust):
        assert _flips(run.qdot) <= 2
        assert abs(run.task_error[-1] - chatter.task_error[-1]) < 1e-3
        assert run.closure_position.max() <= 1e-6 and run.violation.max() <= 0.0


# -- figures --------------------------------------------------------------------------------------
def not_blank(path: Path) -> None:
    img = np.asarray(matplotlib.image.imread(path), dtype=float)
    rgb = img[..., :3].reshape(-1, 3)
    assert float(rgb.var()) > 0.0
    codes = np.round(rgb * 255).astype(np.int64) @ np.array([1 << 16, 1 << 8, 1])
    assert len(np.unique(codes)) > 10


def test_figures_of_runs(tmp_path: Path, stop_qp_at: StopQp) -> None:
    s = spec.load("passive_grasp_6dof", ["duration=0.5"])  # 12 joints (the CLI tests draw 10)
    runs: list[runner.RunResult] = [runner.run(s, label="qp")]
    runs.insert(0, runner.run(s, solver="reference", label="pseudo", null_space=False))
    stop_qp_at(20, "interrupt")  # a partial run is drawn as far as it went
    runs.append(runner.run(s, label="interrupted"))
    draw: list[Callable[[list[runner.RunResult], Path], plots.Drawn]] = [plots.joints, plots.errors]
    for fn, file in zip(draw, ("joints.png", "errors.png"), strict=True):
        drawn = fn(runs, tmp_path / file)
        path = drawn.path
        assert path == tmp_path / file and path.stat().st_size > 10_000
        not_blank(path)
        for panel, curves in drawn.curves.items():  # every run drawn, as far as it went
            assert [len(tq[1]) for tq in curves.values()] == [
                len(r.t) + (file == "joints.png") for r in runs
            ]
            for r in runs:  # the curves are the runs' own numbers
                t, y = curves[r.label]
                if file == "joints.png":
                    i = r.joint_names.index(panel)
                    np.testing.assert_array_equal(y, np.concatenate(([r.q0[i]], r.q[:, i])))
                    assert drawn.lines[panel] == (r.lower[i], r.upper[i])
                else:
                    own = {"task error": r.task_error, "closure position": r.closure_position,
                           "closure rotation": r.closure_rotation}[panel]  # fmt: skip
                    np.testing.assert_array_equal(y, own)
                    np.testing.assert_array_equal(t, r.t)
