"""The browser UI on the MuJoCo plant (issue 32): a session with ``[plant] engine = "mujoco"`` (or
the panel's Plant list) steps MuJoCo as ``qpctrl run`` does (the same states, bit for bit, in the
kinematic QP on the servos and in the torque QP on the motors); the robot drawn is MuJoCo's q, the
object MuJoCo's body, the internal force an arrow of 2 cm per N with its value in the readouts;
switching the plant or resetting restarts it from the start; a bad Plant value is refused."""

from __future__ import annotations

import io
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from qpctrl.scenarios import runner
from qpctrl.scenarios import spec as scenario_spec
from qpctrl.ui import App, Session, mujoco_mode
from qpctrl.ui.guard import RefusedInputError, gui_value

pytest.importorskip("mujoco")

MUJOCO = ["plant.engine=mujoco"]


def wait_until(condition: Callable[[], bool], timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {condition}"
        time.sleep(0.02)


def _mujoco_session(name: str = "point_to_point", extra: tuple[str, ...] = ()) -> Session:
    return Session(scenario_spec.load(name, [*MUJOCO, *extra]))


def test_the_session_steps_the_plant_as_qpctrl_run_does() -> None:
    """30 panel steps of the QP on MuJoCo's position servos are the first 30 rows of ``qpctrl
    run``'s MuJoCo run (its own loop, :func:`qpctrl.scenarios.plant.run_kinematic`): the same q,
    bit for bit; the state shown is the plant's."""
    s = _mujoco_session()
    mj = s.world.mujoco
    assert mj is not None and s.world.settings.plant == "mujoco" and not mj.motors
    assert mj.substeps == 20 and mj.dt == 0.01  # (100 Hz, MuJoCo steps of 0.5 ms)
    s.set_recording(True)
    for _ in range(30):
        assert s.step() is not None
    q, qd = mj.plant.read()
    assert np.array_equal(s.q, q) and np.array_equal(s.qdot, qd)  # drawn: the plant's state
    assert s.t == pytest.approx(0.3) and s.steps == 30
    ran = runner.run(scenario_spec.load("point_to_point", [*MUJOCO, "duration=0.3"]))
    assert np.array_equal(s.q, ran.q[-1]) and np.array_equal(s.qdot, ran.qdot[-1])
    assert s.result is not None and np.array_equal(s.result.q, q)
    _, npz = s.export("npz")  # (recorded: the plant's states, every row)
    with np.load(io.BytesIO(npz)) as z:
        assert np.array_equal(z["q"], ran.q) and np.array_equal(z["qdot"], ran.qdot)
    assert Session("point_to_point").world.mujoco is None  # (the ideal plant by default)


SHIPPED = sorted((Path(scenario_spec.__file__).parent / "mujoco").glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_a_shipped_mujoco_scenario_opens_on_the_plant_as_qpctrl_run_runs_it(path: Path) -> None:
    """Each shipped ``[plant] engine = "mujoco"`` scenario opens on the plant, and 5 panel steps
    are ``qpctrl run``'s rows to the same time, bit for bit (welds, contacts, TALOS, the torque
    QP on motors)."""
    s = Session(path)
    assert s.world.mujoco is not None and s.world.settings.plant == "mujoco"
    for _ in range(5):
        assert s.step() is not None, s.diverged
    ran = runner.run(scenario_spec.load(path, [f"duration={s.t!r}"]))
    assert len(ran.q) == s.steps and np.array_equal(s.q, ran.q[-1])
    assert dict(s.readouts().plant)["squeeze (plant)"].endswith("arrow 2 cm per N)")


def test_the_object_the_arrow_and_the_readouts_are_mujocos() -> None:
    """The object drawn is MuJoCo's object body (within the soft welds' give of the controller's
    object frame at MuJoCo's q), the arrow starts at its centre and is 2 cm per N of the welds'
    internal force, and the readouts show the plant's squeeze, the hands' gap and the object's
    distance from its target as MuJoCo has them."""
    s = _mujoco_session()
    mj = s.world.mujoco
    assert mj is not None
    for _ in range(20):
        s.step()
    position, rotation = mujoco_mode.drawn_object(s.world)
    p_mj, R_mj = mj.plant.object_pose()
    assert np.array_equal(position, p_mj) and np.array_equal(rotation, R_mj)
    # the controller's model at the plant's q puts the object where MuJoCo has it, to the welds'
    # softness (tens of µm), not somewhere else
    assert np.linalg.norm(np.array(s.world.obj.position) - p_mj) < 1e-4
    start, end, value = mujoco_mode.arrow(s.world) or pytest.fail("no arrow")
    squeeze, internal = mj.plant.squeeze()
    assert np.array_equal(start, p_mj)
    np.testing.assert_allclose(end - start, 0.02 * internal, rtol=1e-12, atol=1e-15)
    assert value == squeeze and abs(squeeze) > 1e-3  # (the servos' sag squeezes it)
    rows = dict(s.readouts().plant)
    assert rows["squeeze (plant)"].startswith(f"{squeeze:.3g} N (internal force ")
    assert f"{np.linalg.norm(internal):.3g} N; arrow 2 cm per N" in rows["squeeze (plant)"]
    assert rows["plant rate, substeps"] == "100 Hz, 20 steps of 0.5 ms"
    assert rows["plant"].startswith("MuJoCo: position servos, weld (object), object 0.1 kg")
    gap, angle = mj.plant.hands_gap()
    assert rows["hands' gap (plant)"] == f"{gap * 1e6:.3g} µm · {np.degrees(angle):.2g}°"
    goal = s.world.task.goal()
    assert (
        rows["object to target (plant)"] == f"{s.world.task.distance_to(goal, p_mj) * 1e3:.3g} mm"
    )
    ideal = dict(Session("point_to_point").readouts().plant)
    assert ideal["plant"].startswith("ideal") and ideal["squeeze (plant)"] == "–"


def test_switching_the_plant_and_resetting_restart_it() -> None:
    s = Session("point_to_point")
    q0 = s.world.q0.copy()
    s.configure(plant="mujoco")
    mj = s.world.mujoco
    assert mj is not None and s.steps == 0 and np.array_equal(mj.plant.read()[0], q0)
    for _ in range(5):
        s.step()
    first = s.q.copy()
    assert not np.array_equal(first, q0)
    s.reset()  # a new plant at the start configuration, at time 0
    mj = s.world.mujoco
    assert mj is not None and mj.plant.data.time == 0.0 and s.steps == 0
    assert np.array_equal(mj.plant.read()[0], q0) and np.array_equal(s.q, q0)
    for _ in range(5):
        s.step()
    assert np.array_equal(s.q, first)  # (the same run again)
    s.configure(plant="ideal")
    assert s.world.mujoco is None and s.steps == 0 and np.array_equal(s.q, q0)
    assert not s.world.scenario.plant.mujoco
    assert "plant: ideal" in " ".join(s.messages.texts())
    s.configure(plant="mujoco")
    assert s.world.mujoco is not None and np.array_equal(s.world.mujoco.plant.read()[0], q0)


@pytest.mark.parametrize("name", ["point_to_point", "dynamic_pid_step"])
def test_a_state_mujoco_resets_stops_the_plant_never_jumps(name: str) -> None:
    """A velocity made NaN: MuJoCo resets its data to the model's qpos0 (the URDF's zero posture)
    and counts a warning; the session does not show that jump: it stops at the last state, says
    why, refuses steps until a reset, and a reset restarts the plant."""
    s = Session(name)
    s.configure(plant="mujoco")
    mj = s.world.mujoco
    assert mj is not None
    for _ in range(3):
        assert s.step() is not None
    shown = s.q.copy()
    mj.plant.data.qvel[mj.plant.dof_index[0]] = np.nan
    assert s.step() is None
    assert not np.array_equal(mj.plant.read()[0], shown)  # (MuJoCo's own reset: it jumped)
    assert np.array_equal(s.q, shown) and "velocity not finite or too large" in s.diverged
    assert "mjWARN_BADQVEL" in " ".join(s.messages.texts())
    steps = s.steps
    assert s.step() is None and s.steps == steps  # (refused until a reset)
    s.reset()
    assert not s.diverged and s.step() is not None


@pytest.mark.parametrize("value", ["bullet", "MuJoCo", "", 3, None, ["mujoco"]])
def test_a_bad_plant_is_refused(value: object) -> None:
    s = Session("point_to_point")
    world = s.world
    with pytest.raises(ValueError, match=r"^plant: expected 'ideal' or 'mujoco', got "):
        s.configure(plant=value)
    assert s.world is world and world.mujoco is None and world.settings.plant == "ideal"


def test_the_torque_qp_drives_the_plants_motors_as_qpctrl_run_does() -> None:
    """Dynamic mode on MuJoCo: each law step's torques on the motors for MuJoCo's substeps; 10
    panel steps (100 law steps of 1 ms) are ``qpctrl run``'s MuJoCo run of the scenario, bit for
    bit (:func:`qpctrl.scenarios.plant.run_dynamic`)."""
    s = Session("dynamic_pid_step")
    s.configure(plant="mujoco")
    mj = s.world.mujoco
    assert mj is not None and mj.motors and mj.substeps == 2 and s.world.plant is not None
    for _ in range(10):
        assert s.step() is not None, s.diverged
    assert np.array_equal(s.q, mj.plant.read()[0]) and s.steps == 100
    ran = runner.run(scenario_spec.load("dynamic_pid_step", [*MUJOCO, "duration=0.1"]))
    assert np.array_equal(s.q, ran.q[-1]) and np.array_equal(s.qdot, ran.qdot[-1])
    rows = dict(s.readouts().plant)
    assert rows["plant"].startswith("MuJoCo: motors (the law's torques)")
    assert rows["plant rate, substeps"] == "1000 Hz, 2 steps of 0.5 ms"


def test_a_contact_grasp_shows_its_pads_internal_force() -> None:
    """A contact grasp: the arrow is 002's internal force of the pads' forces on the object,
    (f_a − f_b)/2, read from :func:`qpctrl.plants.contact.contact_report` directly here."""
    contact = pytest.importorskip("qpctrl.plants.contact")
    s = _mujoco_session(extra=("plant.grasp=contact",))
    mj = s.world.mujoco
    assert mj is not None
    for _ in range(10):
        s.step()
    pads = contact.contact_report(mj.plant.model, mj.plant.data)
    f = 0.5 * (pads["a"].force - pads["b"].force)
    start, end, value = mujoco_mode.arrow(s.world) or pytest.fail("no arrow")
    np.testing.assert_allclose(end - start, 0.02 * f, rtol=1e-12, atol=1e-15)
    u = pads["b"].centre - pads["a"].centre
    assert value == pytest.approx(float(f @ u) / float(np.linalg.norm(u)), rel=1e-12)
    assert value > 0.5 * min(pads["a"].normal, pads["b"].normal) > 0.0  # (it presses)
    assert dict(s.readouts().plant)["squeeze (plant)"].startswith(f"{value:.3g} N")


@pytest.fixture
def app() -> Iterator[App]:
    application = App(port=0, scenario="point_to_point")
    try:
        yield application
    finally:
        application.close()


def test_the_app_draws_the_plants_state_and_offers_the_plant(app: App) -> None:
    panel, scene, session = app.panel, app.scene, app.session
    assert panel.plant.value == "ideal" and list(panel.plant.options) == ["ideal", "mujoco"]
    with pytest.raises(RefusedInputError, match="expected one of 'ideal', 'mujoco'"):
        gui_value(panel.plant, "bullet", "Plant")
    with session.lock:
        session.playing = False  # (the state still while it is read)
    panel.plant.value = "mujoco"  # type: ignore[misc]  # a user's choice: its callback
    wait_until(lambda: session.world.mujoco is not None)
    mj = session.world.mujoco
    assert mj is not None
    for _ in range(10):
        app.step_once()
    app._draw()
    with session.lock:
        q = mj.plant.read()[0]
        assert scene._drawn_q is not None and np.array_equal(scene._drawn_q, q)
        assert np.array_equal(session.q, q)
        p_mj, _ = mj.plant.object_pose()
        squeeze, internal = mj.plant.squeeze()
    np.testing.assert_allclose(scene.object_box.position, p_mj, atol=1e-6)  # (float32 on the wire)
    points = np.asarray(scene.squeeze_arrow.points)[0]
    np.testing.assert_allclose(points[0], p_mj, atol=1e-6)
    np.testing.assert_allclose(points[1] - points[0], 0.02 * internal, atol=1e-6)
    assert scene.squeeze_arrow.visible
    assert scene.squeeze_label.text == f"squeeze {squeeze:.3g} N (arrow 2 cm per N)"
    panel.refresh(session.t, session.q)
    text = panel.readouts.content
    assert f"{squeeze:.3g} N (internal force" in text and "100 Hz, 20 steps of 0.5 ms" in text
    panel.plant.value = "ideal"  # type: ignore[misc]
    wait_until(lambda: session.world.mujoco is None)
    app._draw()
    assert not scene.squeeze_arrow.visible and session.steps == 0
