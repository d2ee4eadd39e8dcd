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

from qpctrl.dynamics import ClosedLoopDynamics, SingularSchemeError
from qpctrl.kinematics import ClosedChain
from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.ui import App, Session
from qpctrl.ui.panel import _torques_text
from qpctrl.ui.session import (
    LIMIT_SLACK,
    MAX_DRIFT,
    PASSIVE_GRASP_DYNAMICS,
    SPEED_MARGIN,
    DynamicStep,
)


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


def test_a_scheme_singular_at_the_start_is_refused_in_words_with_nothing_changed() -> None:
    """The default scenario's robot cannot take dynamics at its start: said in words (which
    joints, what is wrong, the way that works), no jargon; nothing changes."""
    s = Session("point_to_point")  # nao_t14's default scheme [q1 q2 q3 q7]: singular at its grasp
    robot = s.world.robot
    scheme = robot.facts.default_scheme
    assert scheme is not None
    with pytest.raises(SingularSchemeError):  # (independently: G_p is singular there)
        ClosedLoopDynamics(robot, list(scheme)).terms(s.world.q0, np.zeros(robot.nq))
    with pytest.raises(ValueError) as refused:
        s.configure(dynamics="torque QP")
    text = str(refused.value)
    assert text.startswith(
        "dynamics: the actuated joints RShoulderPitch, RShoulderRoll, RElbowYaw, LShoulderRoll "
        "(nao_t14's default actuation scheme) cannot drive the object at this posture"
    )
    assert f'click "{PASSIVE_GRASP_DYNAMICS}" (Controller)' in text
    for jargon in ("σ_min", "G_p", "eq. 11", "rank"):
        assert jargon not in text, f"{jargon!r} in {text!r}"
    assert s.world.plant is None and s.world.settings.dynamics == "off"
    with pytest.raises(ValueError, match=r"dynamics: expected 'off' or 'torque QP'"):
        s.configure(dynamics="fast")


def test_one_click_takes_the_default_scenario_into_dynamics_on_the_passive_grasp_model() -> None:
    """Where dynamics is refused, the passive-grasp model's 6-D pose mode is offered; taking it
    starts the torque QP there with a scheme that drives the chain from this start (checked
    independently: not singular, the motors hold the object at rest within 50 % of their limits),
    holding the object where it was under gravity."""
    s = Session("point_to_point")
    label = "6-D pose (passive grasp joints)"
    assert s.passive_grasp_offer() == label
    s.passive_grasp_dynamics()
    world, plant = s.world, s.world.plant
    assert plant is not None and world.mode == label and world.settings.dynamics == "torque QP"
    assert world.robot.name.startswith("nao_t14_passive_grasp") and s.t == 0.0
    assert plant.names == ["RShoulderPitch", "RElbowYaw", "RWristYaw", "LShoulderPitch",
                           "LElbowYaw", "LWristYaw"]  # fmt: skip
    assert any("on the passive-grasp model" in m for m in s.messages.texts())
    robot = world.robot
    terms = ClosedLoopDynamics(robot, plant.names, object_mass=0.1).terms(
        world.q0, np.zeros(robot.nq)
    )
    effort = robot.effort_limit[[robot.joint_names.index(n) for n in plant.names]]
    assert np.all(np.abs(terms.h_a) <= 0.5 * effort), terms.h_a / effort
    start = world.obj.position.copy()
    for _ in range(50):
        res = s.step()
        assert isinstance(res, DynamicStep) and res.status == "solved"
    r = s.readouts()
    assert r.status == "solved" and r.law == "torque QP (daqp-direct)" and len(r.torques) == 6
    assert max(abs(tau) for _, tau, _, _ in r.torques) > 0.1  # holding it against gravity
    assert all(abs(tau) <= limit for _, tau, _, limit in r.torques)
    assert np.linalg.norm(world.obj.position - start) < 1e-6  # m: held where it was
    assert s.passive_grasp_offer() == ""  # (dynamics on: the button is gone)
    with pytest.raises(ValueError, match=f"^{PASSIVE_GRASP_DYNAMICS}: only where dynamics is off"):
        s.passive_grasp_dynamics()
    s.reset()  # the scheme is kept over a reset
    assert s.world.plant is not None and s.world.plant.names == plant.names
    assert Session("dynamic_pid_step").passive_grasp_offer() == ""  # (its own scheme works)


def _stepped_up(law: str, rise: float = 0.016) -> Session:
    """The issue's reproducer: dynamic_pid_step in ``law``, 0.5 s played, then the target
    ``rise`` m higher (typed: followed at the session's MAX_SPEED)."""
    s = Session("dynamic_pid_step")
    if law != s.world.settings.dynamics:
        s.configure(dynamics=law)
    for _ in range(50):
        s.step()
    goal = s.target()
    s.set_goal(np.array(goal.translation) + np.array([0.0, 0.0, rise]), np.array(goal.rotation))
    return s


def test_the_computed_torques_divergence_stops_with_its_reason() -> None:
    """The 16 mm step under the computed-torque law (which knows no limit) diverged without end
    (a grasp joint spun to -64,818°, the law asked 1.5e5 N·m): the guard stops it at the last
    state within its bounds, finite, says why with numbers, and steps no more until a reset."""
    s = _stepped_up("computed torque")
    robot = s.world.robot
    asked = 0.0
    for _ in range(300):  # 3 s: it diverges within 1.2 s
        res = s.step()
        if s.diverged:
            break
        assert isinstance(res, DynamicStep)
        asked = max(asked, float(np.abs(res.asked).max()))
    assert s.diverged.startswith("stopped (a joint too fast: LGrasp at "), s.diverged
    assert "more than 2 × its velocity bound (20 rad/s)" in s.diverged
    # N·m: the law's own ask near the scheme's actuation singularity (262 N·m here, through
    # (J S)⁺; not the PID's output), stopped long before the 1.5e5 N·m it reached unguarded
    assert 1.0 < s.t < 1.2 and asked < 1e3
    # the state kept: finite, within the guard's bounds (recomputed here)
    q, qd = s.q.copy(), s.qdot.copy()
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd))
    assert np.all(q >= robot.lower - LIMIT_SLACK) and np.all(q <= robot.upper + LIMIT_SLACK)
    assert np.all(np.abs(qd) <= SPEED_MARGIN * robot.velocity_limit)
    chain = ClosedChain(robot)
    chain.update(q)
    assert np.linalg.norm(chain.closure_error()) < MAX_DRIFT
    r = s.readouts()
    assert r.status == "stopped: a joint too fast"
    (lasting,) = [m for m in r.messages if "simulation stopped" in m]
    assert f"simulation stopped at t = {s.t:.3f} s: LGrasp at " in lasting
    assert "Reset (R) restarts from the start configuration" in lasting
    assert "the torque QP (Dynamics), which keeps the effort, velocity and joint limits" in lasting
    t, steps = s.t, s.steps
    for _ in range(3):  # stopped: no step until a reset
        assert s.step() is None
    assert (s.t, s.steps) == (t, steps) and np.array_equal(s.q, q)
    assert any("not stepped: the simulation stopped" in m for m in s.messages.texts())
    s.reset()
    assert s.diverged == "" and isinstance(s.step(), DynamicStep) and s.steps == 10
    assert not any("simulation stopped" in m for m in s.messages.texts())


def test_the_guard_refuses_each_kind_of_state_with_its_numbers() -> None:
    """Each bound of the guard on a state built for it: too fast, beyond a limit, the loop
    open, not finite (the numbers in its reason recomputed here)."""
    s = Session("dynamic_pid_step")
    plant, robot = s.world.plant, s.world.robot
    assert plant is not None
    guard, q, qd = plant.guard, s.world.q0.copy(), np.zeros(robot.nq)
    assert guard.check(q, qd, 0.0) == ("", "")
    fast = qd.copy()
    fast[7] = -2.01 * robot.velocity_limit[7]  # LElbowYaw
    assert guard.check(q, fast, 0.5) == ("a joint too fast", (
        f"LElbowYaw at {2.01 * robot.velocity_limit[7]:.3g} rad/s at t = 0.500 s, more than 2 × "
        f"its velocity bound ({robot.velocity_limit[7]:.3g} rad/s)"))  # fmt: skip
    fast[7] = -1.99 * robot.velocity_limit[7]
    assert guard.check(q, fast, 0.5) == ("", "")
    beyond = q.copy()
    beyond[3] = robot.upper[3] + np.radians(1.5)  # RElbowRoll
    what, why = guard.check(beyond, qd, 1.0)
    assert what == "a joint beyond its limit"
    assert why == (f"RElbowRoll at {np.degrees(beyond[3]):.1f}° at t = 1.000 s, 1.5° beyond its "
                   f"upper limit ({np.degrees(robot.upper[3]):.1f}°)")  # fmt: skip
    opened = q.copy()
    opened[0] += 0.05  # one arm's joint alone: the hands part
    chain = ClosedChain(robot)
    chain.update(opened)
    e = chain.closure_error()
    assert np.linalg.norm(e[:3]) > MAX_DRIFT
    what, why = guard.check(opened, qd, 2.0)
    assert what == "the loop opened" and why.startswith("the loop opened by ")
    assert why.endswith("at t = 2.000 s (more than 1 mm or 0.001 rad)")
    gap_mm = float(why.split("by ")[1].split(" mm")[0])
    assert gap_mm > 1.0
    bad = qd.copy()
    bad[10] = np.nan
    assert guard.check(q, bad, 0.0) == (
        "not finite",
        "RGrasp's velocity is not finite at t = 0.000 s",
    )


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
    assert name == "dynamic_pid_step_recording1.csv"  # (the first recording)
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


def _settling(
    offset: tuple[float, float, float],
) -> tuple[Session, np.ndarray, np.ndarray, np.ndarray]:
    """The issue's reproducer in the torque QP: dynamic_pid_step, 0.5 s played, then the target
    moved by ``offset`` (m, typed: followed at the session's MAX_SPEED) and 4 s stepped. Returns the
    session, the object's distance to the typed target (m), q̇ and whether a motor was at its effort
    limit after each panel step."""
    s = Session("dynamic_pid_step")
    assert s.world.settings.dynamics == "torque QP"
    for _ in range(50):
        s.step()
    start = s.target()
    goal = np.array(start.translation) + np.array(offset)
    s.set_goal(goal, np.array(start.rotation))
    plant = s.world.plant
    assert plant is not None
    distance, qdot = np.zeros(400), np.zeros((400, s.world.robot.nq))
    limited = np.zeros(400, dtype=bool)
    for k in range(400):
        res = s.step()
        assert isinstance(res, DynamicStep), s.diverged
        distance[k] = np.linalg.norm(np.array(s.world.obj.position) - goal)
        qdot[k] = res.qdot
        limited[k] = np.any(np.abs(res.tau) >= plant.effort * (1.0 - 1e-9))
    assert plant.law.settle  # on at the user's target (the scenario's waypoints: qpctrl run's law)
    return s, distance, qdot, limited


@pytest.mark.parametrize(
    ("offset", "error_mm"),
    [
        ((0.0, 0.0, 0.016), 1.0),
        pytest.param((0.0, 0.016, 0.0), 0.7, marks=pytest.mark.slow),
    ],  # (8 s: the slow tier)
    ids=["up", "sideways"],
)
def test_the_torque_qps_steps_at_the_edge_of_the_reach_settle_without_chatter(
    offset: tuple[float, float, float], error_mm: float
) -> None:
    """The issue's 16 mm steps up and sideways: the target is at the edge of the arms' reach (‖S‖
    ~ 2,000, the static torque of LShoulderPitch at the posture reached upwards 105 % of its
    limit). Without the torque QP's settling option the error wandered (0.79-1.16 mm up, 0.76-1.65
    mm sideways, per 0.5 s window from 1 s to 4 s), a joint's q̇ reversed 6-22 (up) and 18-24
    (sideways) times a second, the passive grasp joints at up to 3.9 (up) and 19 rad/s (sideways),
    a motor at its limit in every panel step; with it (measured: up 0.88-0.93 mm, 4 reversals a
    second of q̇ ≤ 0.2 rad/s, a limit in 1-6 of 50 steps; sideways 0.64-0.65 mm, 0-2 reversals a
    second, q̇ ≤ 0.03 rad/s) the object rests where the reach and the efforts let it."""
    _, distance, qdot, limited = _settling(offset)
    late = slice(150, 400)  # 1.5 s to 4 s after the step
    assert distance[late].max() < error_mm * 1e-3, distance[late].max()
    # at rest: the error steady over the last 0.5 s (it wandered by 0.14-0.5 mm without the option)
    assert np.ptp(distance[350:]) < 2e-5, np.ptp(distance[350:])
    # reversals of any joint's q̇ between panel steps, per second (the worst joint)
    v = qdot[late]
    reversals = (np.sign(v[1:]) * np.sign(v[:-1]) < 0).sum(axis=0).max() / 2.5
    assert reversals <= 8.0, reversals
    assert np.abs(qdot[200:]).max() < 0.5  # rad/s (up: ≥ 1.15 in every window without the option)
    assert limited.sum() < 100  # of the 400 panel steps (all of the last 300 without it)


def test_the_torque_qps_settling_keeps_a_reachable_step_converging() -> None:
    """The 16 mm step down is within reach: with the settling option on, the object still comes to
    the target (the PID's integral off the effort limits is its own), 0.1 µm left at 4 s
    (0.2 µm at 3.5 s without the option)."""
    _, distance, qdot, limited = _settling((0.0, 0.0, -0.016))
    assert distance[-1] < 1e-6, distance[-1]
    assert np.abs(qdot[-50:]).max() < 1e-4 and not limited[100:].any()  # (rad/s; after 1 s)
