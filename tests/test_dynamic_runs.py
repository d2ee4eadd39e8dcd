"""Dynamic scenarios in process (scenarios/dynamic.py): the ``[dynamics]`` table's validation, a
run's rows against the simulation and the controller that made them, its figures against its
arrays, and runs that fail or are interrupted keeping what they had."""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from qpctrl.dynamics import ClosedLoopDynamics, simulate
from qpctrl.dynamics.torque import TaskGains, TorqueQP, TorqueStep
from qpctrl.errors import SolverError
from qpctrl.scenarios import plots, runner, spec
from qpctrl.scenarios.dynamic import saturation, without_integral
from qpctrl.scenarios.spec import ScenarioError
from qpctrl.tasks.trajectory import Segment, Trajectory

SHORT = ["duration=0.2"]


def base(**dynamics: Any) -> dict[str, Any]:
    """A minimal dynamic scenario's table (dynamic_pid_step's robot and scheme)."""
    data: dict[str, Any] = spec._toml(
        spec.find("dynamic_pid_step").read_text(encoding="utf-8"), "dynamic_pid_step"
    )
    data["dynamics"].update(dynamics)
    return data


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(type="dynamik"), "type: expected 'kinematic' or 'dynamic' or 'compliance', got 'dynamik'; did you mean 'dynamic'?"),
        (lambda d: d.pop("type"), 'dynamics: a dynamic scenario\'s table; give type = "dynamic"'),
        (lambda d: d["dynamics"].update(actuated=[]), "dynamics.actuated: expected a list of joint"),
        (lambda d: d["dynamics"].update(actuated=[1, 2.5]), "dynamics.actuated[1]: expected a joint"),
        (lambda d: d["dynamics"].update(object_mass=-1.0), "dynamics.object_mass: expected a finite"),
        (lambda d: d["dynamics"].update(ki=math.nan), "dynamics.ki: expected a finite number"),
        (lambda d: d["dynamics"].update(gravity=[0, 0]), "dynamics.gravity: expected a list of 3"),
        (lambda d: d["dynamics"].update(compare=["pid"]), "dynamics.compare[0]: expected 'pd' or 'computed_torque' or 'torque_qp', got 'pid'"),
        (lambda d: d["dynamics"].update(compare=["pd", "pd"]), "dynamics.compare: a run named twice"),
        (lambda d: d["dynamics"].update(kpp=1.0), "dynamics: unknown key 'kpp'; did you mean 'kp'?"),
        (lambda d: d["dynamics"].update(baumgarte=2000.0),
         "dynamics.baumgarte: 2000 rad/s with controller.dt 0.001 s; expected at most 1/dt = 1000"),
        (lambda d: d["checks"].update(reference_violates=True),
         "checks.reference_violates: a kinematic scenario's check"),
        (lambda d: (d["checks"].update(law_saturates=True), d["dynamics"].update(compare=["pd"])),
         "checks.law_saturates: needs the computed-torque comparison run"),
    ],
)  # fmt: skip
def test_dynamics_table_errors_name_the_field(edit: Any, message: str) -> None:
    data = base()
    edit(data)
    with pytest.raises(ScenarioError) as info:
        spec.parse(data)
    assert str(info.value).startswith(message), str(info.value)


def test_law_saturates_belongs_to_a_dynamic_scenario() -> None:
    data = spec._toml(spec.find("point_to_point").read_text(encoding="utf-8"), "p")
    data.setdefault("checks", {})["law_saturates"] = True
    with pytest.raises(ScenarioError, match=r"^checks\.law_saturates: a dynamic scenario's check"):
        spec.parse(data)


def test_bad_actuators_are_named_when_the_run_builds_the_model() -> None:
    for scheme, words in (([1, 2, 99], "actuated"), (["RShoulderPitchh"], "RShoulderPitchh")):
        s = spec.parse(base(actuated=scheme))
        with pytest.raises(ScenarioError, match=r"^dynamics\.") as info:
            runner.run(s)
        assert words in str(info.value)
    s = spec.parse(base(actuated=["RGrasp", 1, 2, 3, 6, 7]))  # a grasp joint has no motor
    with pytest.raises(ScenarioError, match=r"^dynamics\.actuated: \['RGrasp'\] are passive"):
        runner.run(s)


def test_the_defaults_of_the_dynamics_table() -> None:
    d = spec.DynamicsSpec()
    assert (d.kp, d.kd, d.ki, d.object_mass, d.controller_mass) == (400.0, 40.0, 0.0, 0.1, 0.1)
    assert d.gravity == (0.0, 0.0, -9.81) and d.compare == ("pd",)
    s = spec.load("dynamic_pid_step")
    assert s.type == "dynamic" and s.dynamics.controller_mass == 0.09
    assert spec.load("point_to_point").type == "kinematic"


# -- a run's rows ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_run() -> runner.RunResult:
    return runner.run(spec.load("dynamic_pid_step", SHORT))


def test_rows_are_the_simulations_samples_under_the_laws_torques(
    short_run: runner.RunResult,
) -> None:
    """The same closed chain simulated here, with the torques the run recorded played back: the
    same states, bit for bit (row k: the sample t_k and the torque held over the step ending
    there)."""
    r = short_run
    s = r.scenario
    robot, q0 = runner.build_robot(s)
    plant = ClosedLoopDynamics(robot, list(s.dynamics.actuated), object_mass=0.1)
    taus = np.vstack((r.tau, r.tau[-1:]))  # (the command at the last sample is not applied)
    rec = simulate(plant, q0, np.zeros(robot.nq), lambda t, q, qd: taus[round(t / 1e-3)],
                   0.2, 1e-3)  # fmt: skip
    assert rec.status == "completed"
    np.testing.assert_array_equal(rec.q[1:], r.q)
    np.testing.assert_array_equal(rec.qd[1:], r.qdot)
    np.testing.assert_array_equal(rec.drift_position[1:], r.closure_position)
    assert r.steps == 200 and r.tau.shape == (200, 6) and np.array_equal(r.q0, q0)
    assert r.torque_names == [robot.joint_names[int(i) - 1] for i in s.dynamics.actuated]


def test_the_torques_are_the_torque_qps_at_each_recorded_state(short_run: runner.RunResult) -> None:
    """A second torque QP, fed the run's states in turn, gives the torques the run applied."""
    r = short_run
    s = r.scenario
    robot, q0 = runner.build_robot(s)
    model = ClosedLoopDynamics(robot, list(s.dynamics.actuated), object_mass=0.09)
    task, set_target, _ = runner.build_task(s, robot)

    qp = TorqueQP.from_dynamics(model, [task], gains=[TaskGains(400.0, 40.0, 1000.0)], dt=1e-3)  # fmt: skip
    states = [(q0, np.zeros(robot.nq)), *zip(r.q, r.qdot, strict=True)]
    for k in range(r.steps):
        set_target(k * 1e-3)
        step = qp.step(*states[k])
        np.testing.assert_allclose(step.tau[model.actuated], r.tau[k], rtol=0, atol=1e-12)
        assert step.status == r.step_status[k]
        assert float(np.linalg.norm(task.error_norm())) == pytest.approx(
            r.task_error[k - 1] if k else float(np.linalg.norm([0.0, 0.0, 0.01])), rel=1e-12
        )


def test_two_runs_are_bit_identical(short_run: runner.RunResult) -> None:
    again = runner.run(spec.load("dynamic_pid_step", SHORT))
    for key, value in short_run.arrays().items():
        if key not in ("solve_time", "step_time"):
            assert np.array_equal(value, again.arrays()[key]), key


def test_metrics_of_a_dynamic_run(short_run: runner.RunResult) -> None:
    m = short_run.metrics()
    ratio = float((np.abs(short_run.tau) / short_run.effort).max())
    assert m["max_torque_ratio"] == ratio == max(m["torque_ratios"].values())
    assert set(m["torque_ratios"]) == set(short_run.torque_names)
    assert (m["max_torque_ratio"], m["steps_saturated"], m["effort_violations"]) == (
        saturation(short_run)
    )
    assert m["dynamics"]["gains"] == {"kp": 400.0, "kd": 40.0, "ki": 1000.0}
    assert m["dynamics"]["model_object_mass_kg"] == 0.09
    assert "RK4" in m["dynamics"]["integrator"] and "Baumgarte" in m["dynamics"]["stabilisation"]


def test_the_pd_comparison_is_the_same_run_without_its_integral() -> None:
    s = spec.load("dynamic_pid_step", SHORT)
    pd = without_integral(s)
    assert pd.dynamics.ki == 0.0 and pd.dynamics.kp == s.dynamics.kp
    runs = runner.comparisons(s, "daqp-direct")
    assert [(label, solver) for label, solver, _, _ in runs] == [
        ("pd", "daqp-direct"),
        ("computed torque", "reference"),
    ]
    assert runs[0][2] == pd
    assert runner.comparisons(s, "reference") == [("pd", "reference", pd, None)]
    assert runner.main_label(s, "reference") == "computed torque"


def test_the_torque_figure_draws_the_runs_arrays_and_the_limits(tmp_path: Path) -> None:
    s = spec.load("torque_limits", ["duration=0.1"])
    qp = runner.run(s, label="qp")
    law = runner.run(s, solver="reference", label="computed torque")
    drawn = plots.torques([law, qp], tmp_path / "torques.png")
    assert (tmp_path / "torques.png").stat().st_size > 10_000
    assert list(drawn.curves) == qp.torque_names
    for i, name in enumerate(qp.torque_names):
        assert drawn.lines[name] == (-qp.effort[i], qp.effort[i])
        for run in (qp, law):
            t, tau = drawn.curves[name][run.label]
            assert np.array_equal(t, run.t) and np.array_equal(tau, run.tau[:, i])
        if np.any(law.tau_asked[:, i] != law.tau[:, i]):  # the law asked beyond: drawn too
            assert np.array_equal(drawn.curves[name]["computed torque: asked"][1],
                                  law.tau_asked[:, i])  # fmt: skip
    assert any("computed torque: asked" in c for c in drawn.curves.values())
    assert not any("qp: asked" in c for c in drawn.curves.values())


# -- failed and interrupted runs ------------------------------------------------------------------
def test_a_failing_torque_qp_keeps_the_rows_done(monkeypatch: pytest.MonkeyPatch) -> None:
    s = spec.load("dynamic_pid_step", SHORT)
    full = runner.run(s)
    step = TorqueQP.step
    calls = [0]

    def failing(self: TorqueQP, q: np.ndarray, qd: np.ndarray) -> TorqueStep:
        calls[0] += 1
        if calls[0] > 61:  # the 62nd call: the sample t_61
            raise SolverError("torque QP: forced failure", "daqp", "forced")
        return step(self, q, qd)

    monkeypatch.setattr(TorqueQP, "step", failing)
    part = runner.run(s)
    assert part.status.startswith("failed at step 60: failed: at t = 0.061 s: SolverError")
    assert "forced failure" in part.status
    assert part.steps == 60
    for key, value in part.arrays().items():
        if key not in ("solve_time", "step_time"):
            assert np.array_equal(value, full.arrays()[key][:60]), key
    assert runner.check(part)["completed"] == {"ok": False, "value": part.status}


def test_a_stop_request_ends_the_run_with_its_rows() -> None:
    s = spec.load("dynamic_pid_step", SHORT)
    stop = threading.Event()
    seen: list[int] = []

    def progress(done: int, total: int) -> None:
        seen.append(done)
        if done == 40:
            stop.set()

    part = runner.run(s, progress=progress, stop=stop)
    assert part.status == "interrupted at step 40" and part.steps == 40
    assert seen == list(range(1, 41)) and part.t[-1] == pytest.approx(0.04)


def test_a_keyboard_interrupt_without_a_stop_event_ends_the_run_with_its_rows() -> None:
    s = spec.load("dynamic_pid_step", SHORT)

    def progress(done: int, total: int) -> None:
        if done == 25:
            raise KeyboardInterrupt

    part = runner.run(s, progress=progress)
    assert part.status == "interrupted at step 24" and part.steps == 24
    # with a stop event, a KeyboardInterrupt (the second Ctrl-C) goes through
    with pytest.raises(KeyboardInterrupt):
        runner.run(s, progress=progress, stop=threading.Event())


def test_a_step_profile_jumps_with_no_velocity() -> None:
    traj = Trajectory([Segment(np.zeros(2), np.array([1.0, 2.0]), 0.5, 0.5, "step")])
    for t in (0.0, 0.1, 0.7, 2.0):
        p, v = traj(t)
        assert np.array_equal(p, [1.0, 2.0]) and not v.any()
    with pytest.raises(ValueError, match="profile: expected one of min_jerk, linear, step"):
        Segment(np.zeros(1), np.ones(1), 1.0, 0.0, "cubic")
