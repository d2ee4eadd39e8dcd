"""The browser UI's dynamic mode without a browser: a dynamic scenario loads in its law, the panel
step advances the simulated closed chain as ``qpctrl run`` does (the same states, bit for bit),
the torques are shown against the effort limits, switching the law or turning dynamics off
restarts from the start, a robot whose scheme is singular at the start is refused, and the
recording carries the torques in ``qpctrl run``'s columns."""

from __future__ import annotations

import csv
import io
import time

import numpy as np
import pytest

from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.ui import App, Session
from qpctrl.ui.panel import _torques_text
from qpctrl.ui.session import DynamicStep


def test_a_dynamic_scenario_loads_in_its_law() -> None:
    s = Session("dynamic_pid_step")
    plant = s.world.plant
    assert plant is not None and s.world.settings.dynamics == "torque QP"
    assert plant.law_name == "torque QP (daqp-direct)" and plant.dt == 1e-3
    assert plant.substeps == 10  # the loop's 100 Hz in real time
    assert plant.names == ["RShoulderPitch", "RShoulderRoll", "RElbowYaw", "LShoulderPitch",
                           "LShoulderRoll", "LElbowYaw"]  # fmt: skip
    assert Session("point_to_point").world.plant is None


def test_panel_steps_are_qpctrl_runs_simulation_steps() -> None:
    """30 panel steps of 10 ms are 300 simulation steps of the run of the same scenario: the same
    state, bit for bit; the panel's torques are the run's last ones."""
    s = Session("dynamic_pid_step")
    for _ in range(30):
        res = s.step()
        assert isinstance(res, DynamicStep) and res.substeps == 10
    ran = runner.run(scenario_spec.load("dynamic_pid_step", ["duration=0.3"]))
    assert s.t == pytest.approx(0.3) and s.steps == 300
    assert np.array_equal(s.q, ran.q[-1]) and np.array_equal(s.qdot, ran.qdot[-1])
    assert isinstance(s.result, DynamicStep)
    np.testing.assert_array_equal(s.result.tau, ran.tau[-1])


def test_the_torques_against_their_limits_are_shown() -> None:
    s = Session("torque_limits")
    for _ in range(5):
        s.step()
    r = s.readouts()
    assert r.law == "torque QP (daqp-direct)" and len(r.torques) == 6
    plant = s.world.plant
    assert plant is not None
    for (_, tau, asked, limit), expected in zip(r.torques, plant.effort, strict=True):
        assert limit == expected and abs(tau) <= limit * (1 + 1e-9) and asked == tau
    assert any(abs(tau) >= limit * (1 - 1e-9) for _, tau, _, limit in r.torques)  # saturating
    rows = {j.name: j for j in s.joint_rows()}
    for name, tau, _, limit in r.torques:
        assert rows[name].tau == tau and rows[name].effort == limit
    assert rows["RWristYaw"].tau is None  # passive
    # the panel's text: each actuator's τ / τ_max, those at their limit in bold
    text = _torques_text(r.torques)
    assert text.count(" / ") == 6 and "**" in text and "N·m" not in text


def test_the_computed_torque_law_asks_beyond_and_is_clipped() -> None:
    s = Session("torque_limits")
    s.configure(dynamics="computed torque")
    assert s.t == 0.0 and s.world.plant is not None
    assert s.world.plant.law_name == "computed torque (000 Fig. 10)"
    s.step()
    r = s.readouts()
    assert any(abs(asked) > limit for _, _, asked, limit in r.torques)
    assert all(abs(tau) <= limit for _, tau, _, limit in r.torques)
    assert "asked" in _torques_text(r.torques)


def test_dynamics_off_and_on_restart_from_the_start() -> None:
    s = Session("dynamic_pid_step")
    q0 = s.world.q0.copy()
    for _ in range(3):
        s.step()
    assert not np.array_equal(s.q, q0)
    s.configure(dynamics="off")
    assert s.world.plant is None and np.array_equal(s.q, q0) and s.t == 0.0
    res = s.step()
    assert res is not None and not isinstance(res, DynamicStep)
    s.configure(dynamics="torque QP")
    assert s.world.plant is not None and np.array_equal(s.q, q0)
    assert any("restarted from the start" in m for m in s.messages.texts())


def test_a_scheme_singular_at_the_start_is_refused_with_nothing_changed() -> None:
    s = Session("point_to_point")  # nao_t14's default scheme [q1 q2 q3 q7]: singular at its grasp
    with pytest.raises(
        ValueError, match=r"^dynamics: the actuation scheme is singular at the start"
    ):
        s.configure(dynamics="torque QP")
    assert s.world.plant is None and s.world.settings.dynamics == "off"
    with pytest.raises(ValueError, match=r"dynamics: expected 'off' or 'torque QP'"):
        s.configure(dynamics="fast")


def test_the_ghost_is_kinematic() -> None:
    s = Session("dynamic_pid_step")
    with pytest.raises(ValueError, match="ghost: the pseudoinverse law is kinematic"):
        s.set_ghost(True)
    assert not s.ghost_on


def test_a_solver_change_keeps_the_pids_integral() -> None:
    s = Session("dynamic_pid_step")
    for _ in range(5):
        s.step()
    plant = s.world.plant
    assert plant is not None
    before = [a.copy() for a in plant.law.integral]
    assert np.abs(before[0]).max() > 0
    s.configure(velocity_limits=False)
    assert s.world.plant is not None and s.world.plant is not plant
    np.testing.assert_array_equal(s.world.plant.law.integral[0], before[0])
    assert s.steps == 50  # not restarted


def test_the_recording_carries_the_torques_in_qpctrl_runs_columns() -> None:
    s = Session("dynamic_pid_step")
    s.set_recording(True)
    for _ in range(4):
        s.step()
    name, content = s.export("csv")
    assert name == "dynamic_pid_step_recording.csv"
    rows = list(csv.reader(io.StringIO(content.decode())))
    header = rows[0]
    plant = s.world.plant
    assert plant is not None
    assert [h for h in header if h.startswith("tau:")] == [f"tau:{n}" for n in plant.names]
    assert len(rows) == 5
    last = rows[-1]
    assert isinstance(s.result, DynamicStep)
    taus = [float(last[header.index(f"tau:{n}")]) for n in plant.names]
    assert np.array_equal(taus, s.result.tau)
    _, npz = s.export("npz")
    with np.load(io.BytesIO(npz)) as z:
        assert list(z["torque_names"]) == plant.names
        assert np.array_equal(z["effort"], plant.effort) and z["tau"].shape == (4, 6)


def test_the_app_offers_the_dynamics_and_shows_the_torques() -> None:
    app = App(port=0, scenario="dynamic_pid_step")
    try:
        assert app.panel.dynamics.value == "torque QP"
        app.step_once()
        app.panel.refresh(app.session.t, app.session.q)
        text = app.panel.readouts.content
        assert "torques / effort limits" in text and "torque QP (daqp-direct)" in text
        assert "τ (N·m)" in app.panel.joints.content
        app.panel.dynamics.value = "off"  # type: ignore[misc]  # a user's choice: its callback
        deadline = time.monotonic() + 30.0  # (a new world and its scene: slow on a busy machine)
        while app.session.world.plant is not None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert app.session.world.plant is None
    finally:
        app.close()
