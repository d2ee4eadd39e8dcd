"""The browser UI's compliance mode without a browser (002, Jazidie et al. 1993, multi-point
compliance control; :mod:`qpctrl.ui.compliance`): a ``type = "compliance"`` scenario opens in it;
the loop's ticks are the RK4 steps of :class:`~qpctrl.dynamics.Integrator` under the design's
:meth:`CompliancePlant.pd`, done here independently, bit for bit, for both designs and a force
changed mid-run; the force follows the gizmo's offset times its gain; a design change switches the
stiffness K and restarts from θ(0) with the force kept; a divergence (the multi-point design
buckling at 002's 50 N, a failed step) is shown and stops the simulation, never a NaN, until a
reset; bad input is refused naming the field; a kinematic scenario loads afterwards; and the App's
panel and scene show the mode."""

from __future__ import annotations

import math
import re
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from qpctrl.dynamics import Integrator, JointPD, simulate
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.scenarios.compliance import CompliancePlant, Recorder
from qpctrl.ui import App, Session
from qpctrl.ui import compliance as cm
from qpctrl.ui.compliance import ComplianceStep
from qpctrl.ui.panel import DISPLACEMENTS, Panel

SCENARIO = "mpcc_planar"
LABELS = {"mpcc": "multi-point compliance (virtual object on)", "object_only": "object only"}


def reference(label: str) -> tuple[CompliancePlant, JointPD, Integrator]:
    """The scenario's plant, the design's PD and the integrator, built here as ``qpctrl run``
    builds them (not the session's)."""
    sc = scenario_spec.load(SCENARIO)
    robot, q0 = runner.build_robot(sc)
    plant = CompliancePlant(sc, robot, q0)
    return plant, plant.pd(label), Integrator(plant.dynamics, sc.controller.dt, baumgarte=20.0)


def run_steps(
    plant: CompliancePlant,
    pd: JointPD,
    integ: Integrator,
    q: np.ndarray,
    qd: np.ndarray,
    k: int,
    n: int,
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` steps from step ``k``: τ_a = pd(t, q, q̇), then one RK4 step."""
    for i in range(n):
        q, qd = integ.step(q, qd, pd((k + i) * integ.dt, q, qd))
    return q, qd


def test_a_compliance_scenario_opens_in_compliance_mode() -> None:
    s = Session(SCENARIO)
    sim = s.world.compliance
    assert sim is not None and s.world.mode == cm.MODE and list(s.world.modes) == [cm.MODE]
    assert sim.design == "mpcc" and sim.label == LABELS["mpcc"]
    np.testing.assert_array_equal(sim.force, [-0.1, -1.0, 0.0])  # the scenario's
    assert sim.dt == 2e-4 and s.world.dt == 2e-4
    # the steps that fit in 60 % of the loop's 10 ms at their cost here, at most real time (50)
    assert 1 <= sim.substeps <= 50
    assert sim.virtual_names == ["link 3 of arm 1"]
    assert sim.obstacle_names == ["left wall", "right wall"]
    np.testing.assert_allclose(sim.rest, [0.0, 0.8464101615, 0.0], atol=1e-9)
    r = s.compliance_readouts()
    assert r.status == "not stepped yet" and r.time_s == 0.0
    assert r.object == (0.0, 0.0, 0.0) and r.virtual[0][1:] == (0.0, 0.0, 0.0)
    assert [c[2] for c in r.clearance] == pytest.approx([1.0, 1.0], abs=1e-6)  # 1 mm each side
    # the task mode's inputs are refused, naming why
    with pytest.raises(ValueError, match=r"^mode: expected 'compliance \(002\)'"):
        s.set_mode("point to point")
    with pytest.raises(ValueError, match=r"^settings: solver: compliance mode has no task"):
        s.configure(solver="daqp-direct")
    with pytest.raises(ValueError, match=r"^gizmo: compliance mode has no task target"):
        s.set_goal([0.0, 0.5, 0.0], source="gizmo")
    with pytest.raises(ValueError, match=r"^recording: not in compliance mode"):
        s.set_recording(True)
    with pytest.raises(ValueError, match=r"^ghost: "):
        s.set_ghost(True)
    s.set_ghost(False)  # (off is fine)
    s.set_recording(False)


@pytest.mark.parametrize("label", ["mpcc", "object_only"])
def test_ticks_are_the_integrators_steps_bit_for_bit(label: str) -> None:
    """9 ticks at a fixed force are 9 × substeps steps of Integrator + the design's PD done here
    (and qpctrl.dynamics.simulate's); then the force changed (the simulation goes on) and 4 more
    ticks: the same states, bit for bit; the readouts are Recorder's displacements there."""
    s = Session(SCENARIO)
    if label == "object_only":
        s.set_design(LABELS[label])
    force = np.array([0.3, -2.0, 0.05])
    s.set_force(force)
    sim = s.world.compliance
    assert sim is not None
    n = sim.substeps
    for _ in range(9):
        res = s.step()
        assert isinstance(res, ComplianceStep) and res.substeps == n and res.stopped == ""
    plant, pd, integ = reference(label)
    plant.force = force.copy()
    q, qd = run_steps(plant, pd, integ, plant.q0, np.zeros(len(plant.q0)), 0, 9 * n)
    assert s.steps == 9 * n and s.t == 9 * n * 2e-4
    assert np.array_equal(s.q, q) and np.array_equal(s.qdot, qd)
    np.testing.assert_array_equal(s.result.tau, pd.last)  # type: ignore[union-attr]
    # qpctrl run's simulate from the same start: the same state (its torque called once a step)
    rec = simulate(plant.dynamics, plant.q0, np.zeros(len(plant.q0)), plant.pd(label),
                   9 * n * 2e-4, 2e-4)  # fmt: skip
    assert rec.status == "completed" and len(rec.t) == 9 * n + 1
    assert np.array_equal(rec.q[-1], q) and np.array_equal(rec.qd[-1], qd)
    # the force changed mid-run: the next steps see it
    s.set_force([-1.5, 0.5, -0.2])
    plant.force = np.array([-1.5, 0.5, -0.2])
    for _ in range(4):
        s.step()
    q, qd = run_steps(plant, pd, integ, q, qd, 9 * n, 4 * n)
    assert np.array_equal(s.q, q) and np.array_equal(s.qdot, qd)
    obj, virt, clear = Recorder(plant).at(q)
    r = s.compliance_readouts()
    assert r.object == pytest.approx(tuple(obj * 1e3), rel=0, abs=0)
    assert r.virtual[0][1:] == pytest.approx(tuple(virt[0] * 1e3), rel=0, abs=0)
    assert [c[2] for c in r.clearance] == [float(c) * 1e3 for c in clear[0]]
    assert np.linalg.norm(obj[:2]) > 1e-5  # the object moved (m)
    assert r.design == LABELS[label] and r.status == "running"
    # the speed against real time and the step's cost are measured (their values not asserted)
    assert r.real_time is not None and r.real_time > 0 and r.step_us is not None and r.step_us > 0


def test_the_force_follows_the_gizmo_offset_times_the_gain() -> None:
    s = Session(SCENARIO)
    sim = s.world.compliance
    assert sim is not None
    rest = sim.rest
    turn = math.radians(10.0)
    R = np.array([[math.cos(turn), -math.sin(turn), 0.0], [math.sin(turn), math.cos(turn), 0.0],
                  [0.0, 0.0, 1.0]])  # fmt: skip
    offset = np.array([0.03, -0.02, 0.0])  # m
    for label, per_cm in (("0.2 N/cm", 0.2), ("1 N/cm", 1.0), ("5 N/cm", 5.0)):
        s.set_gizmo_gain(label)
        f = s.set_force_from_gizmo(rest + offset, R)
        expected = [per_cm * 3.0, per_cm * -2.0, 0.1]  # N, N, N·m (0.01 N·m per degree)
        np.testing.assert_allclose(f, expected, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(sim.force, f)
        assert sim.force_source == "the gizmo"
        position, yaw = cm.gizmo_pose(sim)  # the gizmo drawn where the force puts it
        np.testing.assert_allclose(position, rest + offset, atol=1e-15)
        assert yaw == pytest.approx(turn, rel=1e-12)
    # the gain changed: the force kept, the gizmo moves
    s.set_gizmo_gain("0.2 N/cm")
    np.testing.assert_allclose(cm.gizmo_pose(sim)[0], rest + 25.0 * offset, atol=1e-14)
    # beyond the ranges: clamped to ±50 N and ±1.5 N·m, and said so
    far = s.set_force_from_gizmo(rest + np.array([-3.0, 0.1, 0.0]), np.eye(3))
    np.testing.assert_allclose(far, [-50.0, 2.0, 0.0], atol=1e-12)
    assert any("force gizmo: f_x clamped to ±50 N" in m for m in s.messages.texts())
    # a non-finite gizmo is refused, the force kept
    with pytest.raises(ValueError, match=r"^force gizmo: expected a finite position"):
        s.set_force_from_gizmo([math.nan, 0.0, 0.0], np.eye(3))
    np.testing.assert_array_equal(sim.force, far)


def test_the_force_changes_the_load_the_pd_sees() -> None:
    """Three ticks at the scenario's force, then the gizmo's force and three more: the states of
    the independent steps with the force changed at the same step."""
    s = Session(SCENARIO)
    sim = s.world.compliance
    assert sim is not None
    for _ in range(3):
        s.step()
    f = s.set_force_from_gizmo(sim.rest + np.array([0.1, 0.05, 0.0]), np.eye(3))  # 2 N, 1 N
    for _ in range(3):
        s.step()
    plant, pd, integ = reference("mpcc")
    n = sim.substeps
    q, qd = run_steps(plant, pd, integ, plant.q0, np.zeros(len(plant.q0)), 0, 3 * n)
    plant.force = f
    q, qd = run_steps(plant, pd, integ, q, qd, 3 * n, 3 * n)
    assert np.array_equal(s.q, q) and np.array_equal(s.qdot, qd)


def test_switching_the_design_changes_K_and_restarts_with_the_force_kept() -> None:
    s = Session(SCENARIO)
    sim = s.world.compliance
    assert sim is not None
    plant = sim.plant
    assert np.array_equal(sim.pd.K, plant.designs["mpcc"].K)
    s.set_force([0.0, -3.0, 0.0])
    for _ in range(5):
        s.step()
    assert s.t > 0 and not np.array_equal(s.q, s.world.q0)
    s.set_design(LABELS["object_only"])
    assert sim.design == "object_only" and s.world.compliance is sim
    assert np.array_equal(sim.pd.K, plant.designs["object_only"].K)
    assert np.array_equal(sim.pd.B, plant.designs["object_only"].B)
    assert not np.allclose(plant.designs["object_only"].K, plant.designs["mpcc"].K)
    assert s.t == 0.0 and s.steps == 0 and np.array_equal(s.q, s.world.q0)
    assert not s.qdot.any()
    np.testing.assert_array_equal(sim.force, [0.0, -3.0, 0.0])  # kept
    assert any("restarted from the start posture" in m for m in s.messages.texts())
    assert s.compliance_readouts().design == LABELS["object_only"]
    # the same design again changes nothing (a repeated dropdown event does not restart)
    s.step()
    steps = s.steps
    s.set_design("object_only")
    assert s.steps == steps
    # back: the multi-point K again
    s.set_design("mpcc")
    assert np.array_equal(sim.pd.K, plant.designs["mpcc"].K) and s.steps == 0
    with pytest.raises(ValueError, match=r"^design: expected 'multi-point compliance"):
        s.set_design("rigid")
    assert sim.design == "mpcc"


def finite_readouts(s: Session) -> str:
    """The panel's readouts table for the session; every number in it finite (no NaN shown)."""
    r = s.compliance_readouts()
    numbers = [*r.force, *r.object, *(x for v in r.virtual for x in v[1:]),
               *(c[2] for c in r.clearance), r.time_s, r.closure_um, *r.q]  # fmt: skip
    assert all(math.isfinite(x) for x in numbers), numbers
    text = Panel._compliance_text(r)
    assert "nan" not in text.lower() and "inf " not in text.lower()
    return text


def test_the_multipoint_design_buckles_at_50_N_stopped_and_shown() -> None:
    """002's (−5 N, −50 N, 0): the multi-point design buckles (a joint turns beyond 45° from θ(0)
    within half a second); the simulation stops there, says so, shows the last (finite) state,
    steps no more; Reset restores the start and the scenario's force, the design kept."""
    s = Session(SCENARIO)
    s.set_force([-5.0, -50.0, 0.0])
    while s.t < 2.0 and s.step() is not None:  # (2 s simulated at most)
        pass
    assert s.diverged.startswith("diverged: the chain buckled: "), s.diverged
    assert re.search(r"turned 4[5-9]\.\d° from the start posture at t = 0\.\d+ s", s.diverged)
    assert np.all(np.isfinite(s.q)) and np.all(np.isfinite(s.qdot))
    assert np.abs(s.q - s.world.q0).max() > cm.BUCKLED
    r = s.compliance_readouts()
    assert r.status == s.diverged and r.diverged
    text = finite_readouts(s)
    assert "diverged: the chain buckled" in text and "color:#e03131" in text
    assert any(m.startswith("simulation stopped, diverged") for m in r.messages)
    assert r.collisions, "the buckled link is inside a wall"
    steps, q = s.steps, s.q.copy()
    assert s.step() is None and s.steps == steps and np.array_equal(s.q, q)
    assert any("not stepped: the simulation diverged" in m for m in s.messages.texts())
    s.reset()
    sim = s.world.compliance
    assert sim is not None and sim.design == "mpcc"
    assert s.diverged == "" and s.t == 0.0 and np.array_equal(s.q, s.world.q0)
    np.testing.assert_array_equal(sim.force, [-0.1, -1.0, 0.0])
    assert isinstance(s.step(), ComplianceStep)
    assert not any("diverged" in m for m in s.messages.texts())


def test_a_failed_step_keeps_the_last_finite_state() -> None:
    """A PD that returns a NaN torque at the 5th step of the second tick: the tick keeps the
    steps before it (the independent steps' state), the simulation stops, says which step failed
    and shows no NaN."""
    s = Session(SCENARIO)
    sim = s.world.compliance
    assert sim is not None
    good = sim.pds["mpcc"]
    calls = [0]
    bad = sim.substeps + 5  # the call that fails

    def failing(t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        calls[0] += 1
        tau = good(t, q, qd)
        return tau * math.nan if calls[0] == bad else tau

    failing.last = good.last  # type: ignore[attr-defined]
    sim.pds["mpcc"] = failing  # type: ignore[assignment]
    s.step()
    assert s.step() is not None  # (the tick's four good steps are kept)
    done = bad - 1
    assert s.steps == done and s.diverged.startswith(
        f"diverged: the step from t = {done * 2e-4:.4f} s failed (tau_a: expected finite numbers"
    ), s.diverged
    plant, pd, integ = reference("mpcc")
    q, qd = run_steps(plant, pd, integ, plant.q0, np.zeros(len(plant.q0)), 0, done)
    assert np.array_equal(s.q, q) and np.array_equal(s.qdot, qd)
    finite_readouts(s)


def test_bad_input_is_refused_naming_the_field() -> None:
    s = Session(SCENARIO)
    sim = s.world.compliance
    assert sim is not None
    before = sim.force
    cases = [
        ([0.0, 60.0, 0.0], r"^force\.f_y: expected a finite number in \[-50, 50\] \(N\)"),
        ([0.0, 0.0, 2.0], r"^force\.m_z: expected a finite number in \[-1\.5, 1\.5\] \(N·m\)"),
        ([math.nan, 0.0, 0.0], r"^force\.f_x: expected a finite number"),
        ("abc", r"^force: expected 3 numbers \(f_x N, f_y N, m_z N·m\)"),
        ([1.0, 2.0], r"^force: expected 3 numbers"),
    ]
    for value, message in cases:
        with pytest.raises(ValueError, match=message):
            s.set_force(value)
        np.testing.assert_array_equal(sim.force, before)
    with pytest.raises(ValueError, match=r"^force component: expected 'f_x' or 'f_y' or 'm_z'"):
        s.set_force_component("f_z", 1.0)
    with pytest.raises(ValueError, match=r"^force\.f_x: expected a number, got 'x'"):
        s.set_force_component("f_x", "x")
    with pytest.raises(ValueError, match=r"^force\.f_x: expected a finite number in \[-50, 50\]"):
        s.set_force_component("f_x", 51.0)
    with pytest.raises(ValueError, match=r"^gizmo gain: expected '0\.2 N/cm' or '1 N/cm'"):
        s.set_gizmo_gain("3 N/cm")
    np.testing.assert_array_equal(sim.force, before)
    assert sim.gain == "0.2 N/cm"
    s.set_force_component("f_x", 2.5)
    np.testing.assert_array_equal(sim.force, [2.5, -1.0, 0.0])
    assert sim.force_source == "typed"
    s.release()
    assert not sim.force.any() and sim.force_source == "released"
    s.scenario_force()
    np.testing.assert_array_equal(sim.force, [-0.1, -1.0, 0.0])


def test_a_kinematic_scenario_loads_afterwards() -> None:
    s = Session(SCENARIO)
    for _ in range(3):
        s.step()
    s.load("point_to_point")
    assert s.world.compliance is None and s.world.mode == "point to point"
    assert s.t == 0.0 and s.diverged == ""
    res = s.step()
    assert res is not None and not isinstance(res, ComplianceStep) and res.status == "solved"
    s.set_goal(np.array(s.target().translation) + np.array([0.0, 0.0, 0.01]))
    s.step()
    with pytest.raises(ValueError, match=r"^force: only in compliance mode"):
        s.set_force([0.0, 0.0, 0.0])
    r = s.readouts()
    assert r.closure_um is not None and r.closure_um < 1.0
    s.load(SCENARIO)  # and back
    assert s.world.compliance is not None and isinstance(s.step(), ComplianceStep)


def test_the_joint_table_shows_the_pds_torques() -> None:
    s = Session(SCENARIO)
    s.step()
    sim = s.world.compliance
    assert sim is not None
    rows = {j.name: j for j in s.joint_rows()}
    names = s.world.robot.joint_names
    for k, j in enumerate(sim.pd.joints):
        assert rows[names[j]].tau == float(sim.pd.last[k]) and rows[names[j]].effort is None
    assert rows["contact_1"].tau is None  # a passive contact joint


# -- the App: its panel and scene, no browser ---------------------------------------------------------
@pytest.fixture(scope="module")
def app() -> Iterator[App]:
    application = App(port=0, scenario="point_to_point")
    try:
        yield application
    finally:
        application.close()


def wait_until(condition: Any, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {condition}"
        time.sleep(0.02)


def test_the_app_shows_the_compliance_mode_and_back(app: App) -> None:
    panel, scene = app.panel, app.scene
    assert not panel._compliance_folder.visible and panel._task_folder.visible
    app.load(SCENARIO)
    assert panel._compliance_folder.visible
    assert not panel._task_folder.visible and not panel._controller_folder.visible
    assert not panel.record.visible
    assert scene.target_gizmo is None and scene.force_gizmo is not None
    assert len(scene.walls) == 2 and len(scene.virtual_frames) == 1
    assert "Compliance mode" in panel.help.content
    assert panel.design.value == LABELS["mpcc"] and panel.gizmo_gain.value == "0.2 N/cm"
    assert panel.force_fy.value == -1.0 and panel.force_mz.visible and not panel.force_fz.visible
    assert panel.plot_choice.value == DISPLACEMENTS
    # a force typed in the panel (a slider's callback): the session's, the gizmo moved to it
    with app.session.lock:  # (paused: the state still while the panel is read)
        app.session.playing = False
    panel.force_fy.value = -2.5  # a user's input: its callback
    sim = app.session.world.compliance
    assert sim is not None
    wait_until(lambda: sim.force[1] == -2.5)
    app._draw()
    np.testing.assert_allclose(
        scene.force_gizmo.position, sim.rest + np.array([-0.005, -0.125, 0.0]), atol=1e-9
    )
    np.testing.assert_allclose(scene.force_arrow.points[0, 1] - scene.force_arrow.points[0, 0],
                               [-0.005, -0.125, 0.0], atol=1e-9)  # fmt: skip
    # the gizmo dragged (its callback): the force follows
    scene.force_gizmo.position = sim.rest + np.array([0.05, 0.0, 0.0])
    scene._on_force(None)
    np.testing.assert_allclose(sim.force, [1.0, 0.0, 0.0], atol=1e-12)
    app.step_once()
    panel.refresh(app.session.t, app.session.q)
    text = panel.readouts.content
    for row in ("| status | paused |", "| object displacement | dx ", " mm, dy ", " mrad (base axes)",
                "| clearance to the left wall | +", f" ({sim.substeps} RK4 steps of 0.2 ms a tick)",
                "| force, moment | (+1.000, +0.000) N, m_z +0.000 N·m"):  # fmt: skip
        assert row in text, (row, text)
    assert "τ (N·m)" in panel.joints.content and "τ_max" not in panel.joints.content
    panel.design.value = LABELS["object_only"]
    wait_until(lambda: sim.design == "object_only" and app.session.steps == 0)
    np.testing.assert_allclose(sim.force, [1.0, 0.0, 0.0], atol=1e-12)
    # back to a kinematic scenario: its task nodes and folders again
    app.load("point_to_point")
    assert scene.force_gizmo is None and scene.target_gizmo is not None
    assert panel._task_folder.visible and not panel._compliance_folder.visible
    assert panel.record.visible and panel.plot_choice.value != DISPLACEMENTS
    with app.session.lock:
        app.session.playing = True
    app.step_once()
    assert app.session.result is not None and app.session.result.status == "solved"
