"""The MuJoCo plant's measures and runs (issue 32), each against an independent computation.

- **The welds' wrenches by statics.** The NAO held still at its grasp by its position servos: the
  two welds' forces on the object balance its weight (Newton, the mass and gravity pinocchio's
  model and the plant's option), and the servos' torques balance the arms' statics computed by
  pinocchio (``computeGeneralizedGravity`` and the hands' frame Jacobians) with the object's
  wrenches on the hands, in both weld layouts.
- **The servo law.** A joint's servo torque at a known error is kp e + kv ė, clamped at the
  joint's effort limit.
- **Runs.** A MuJoCo run's files (plant.xml opened by MuJoCo, trajectory.npz's plant series,
  metrics.json's plant summary) agree with each other, two runs are bit-identical, the plant's
  object mass override reaches the model and the torques; every shipped kinematic scenario runs on
  MuJoCo; bad ``[plant]`` input is refused; 000 Fig. 10's PID runs on MuJoCo's motors.
"""

from __future__ import annotations

import csv
import json
import time
from functools import cache
from pathlib import Path
from typing import Any

import mujoco  # a dependency (pyproject.toml): never skipped
import numpy as np
import pinocchio as pin
import pytest

import qpctrl
from qpctrl.models import Robot
from qpctrl.plants.mujoco import MujocoPlant
from qpctrl.scenarios import spec
from qpctrl.scenarios.result import RunResult
from qpctrl.scenarios.runner import build_robot, run_scenario
from qpctrl.scenarios.spec import ScenarioError

MUJOCO = ["plant.engine=mujoco"]
#: the held plant's state counts as at rest below this joint speed (rad/s, every dof)
AT_REST = 1e-8
#: the welds' statics at rest (a 0.25 kg object, max|q̇| < 1e-8 after 332 and 346 steps of 1 ms):
#: measured ≤ 1e-8 relative (Newton on the object 1.5e-9 with welds="object", 1.0e-8 with
#: "loop"; the arms' statics 2.5e-9 and 4.9e-9); the residual is the motion left (at
#: max|q̇| < 1e-6 it was 1.4e-6), not MuJoCo's weld softness
STATICS_RTOL = 1e-7
#: dynamic_pid_step's final object error on MuJoCo (m): measured 7.2e-6 (the step is 1 cm)
PID_FINAL_ERROR = 2e-5


@cache
def nao() -> Robot:
    return qpctrl.load("nao_t14")


def hold(plant: MujocoPlant, cap: int = 5000) -> int:
    """Hold the plant at the grasp with its servos (set-point q_grasp, q̇_ref 0), one MuJoCo step per
    call, until every dof's speed is below :data:`AT_REST`; the steps it took."""
    robot = plant.robot
    zero = np.zeros(robot.nq)
    plant.reset(robot.q_grasp, zero)
    for k in range(1, cap + 1):
        plant.servo(robot.q_grasp, zero, 1)
        if np.abs(plant.data.qvel).max() < AT_REST:
            return k
    raise AssertionError(
        f"the servos did not hold the NAO still in {cap} steps: max |q̇| "
        f"{np.abs(plant.data.qvel).max():.3g}"
    )


class Statics:
    """Pinocchio's side of the statics at the plant's q: gravity torques, frames' positions and
    LOCAL_WORLD_ALIGNED Jacobians."""

    def __init__(self, robot: Robot, q: np.ndarray) -> None:
        self.model = robot.model
        self.data = self.model.createData()
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        self.gravity = pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def position(self, frame: str) -> np.ndarray:
        return np.array(self.data.oMf[self.model.getFrameId(frame)].translation)

    def rotation(self, frame: str) -> np.ndarray:
        return np.array(self.data.oMf[self.model.getFrameId(frame)].rotation)

    def jacobian(self, frame: str) -> np.ndarray:
        return pin.getFrameJacobian(
            self.model, self.data, self.model.getFrameId(frame), pin.LOCAL_WORLD_ALIGNED
        )

    def on_hand(self, frame: str, wrench_on_object: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """The generalized force of the object's reaction on the hand at ``frame``: minus the
        weld's wrench on the object (force, torque about the object's centre ``centre``, world
        axes) moved to the frame's origin, τ_site = τ_centre − (p_site − p_centre) × f, mapped by
        the frame's Jacobian."""
        f, t = -wrench_on_object[:3], -wrench_on_object[3:]
        t_site = t - np.cross(self.position(frame) - centre, f)
        return self.jacobian(frame).T @ np.concatenate([f, t_site])


def applied_torques(plant: MujocoPlant) -> np.ndarray:
    """The servos' applied torques at every robot joint (0 where none acts), robot order."""
    tau = np.zeros(plant.robot.nq)
    tau[plant.actuated] = plant.servo_torques()[1]
    return tau


def weight(robot: Robot, mass: float) -> np.ndarray:
    """m g, the object's weight (N, world axes) with pinocchio's gravity."""
    return mass * np.array(robot.model.gravity.linear)


@pytest.mark.parametrize("welds", ["object", "loop"])
def test_weld_forces_balance_the_object_and_the_arms(welds: str) -> None:
    """At rest under its servos, (a) the welds' forces on the object sum to −m g (welds="object":
    both welds are on the object; "loop": the object hangs from hand A's weld alone), and (b) the
    applied servo torques equal g(q) − Σ J_handᵀ w_hand (pinocchio's gravity and frame
    Jacobians, w_hand the object's wrench on each hand at its weld's site), to
    :data:`STATICS_RTOL` relative.

    welds="object": the object weld joins the object's centre to ``object_a`` on hand A, the
    closure weld the object's copy of loop frame A to loop frame B on hand B, so both hands'
    wrenches come from ``grasp_wrenches``. welds="loop": the hand-to-hand weld puts a force f
    (``grasp_wrenches()[1, :3]``, on hand A at loop frame A, −f on hand B at loop frame B) and a
    torque τ_w (on A, −τ_w on B) between the hands; τ_w comes from the weld's rotation rows (at a
    small violation MuJoCo's weld rotation rows are ½ the angular velocity difference in site
    A's axes, so τ_w = −½ R_A f_rot), checked against the τ_w that best fits the arms' statics
    (three unknowns from the ten equations)."""
    robot = nao()
    mass = 0.25
    plant = MujocoPlant(robot, welds=welds, actuators="position", object_mass=mass)
    assert plant.model.body_mass[plant.object_body] == mass
    hold(plant)
    q = plant.read()[0].copy()
    st = Statics(robot, q)
    w = plant.grasp_wrenches()
    centre = np.array(plant.data.xpos[plant.object_body])
    tau = applied_torques(plant)
    asked, applied = plant.servo_torques()
    np.testing.assert_array_equal(asked, applied)  # no servo at its effort limit here
    assert np.all(np.abs(applied) < plant.effort)
    scale = float(np.abs(tau).max())
    name_a, name_b = robot.loop_frames

    on_object = w[:, :3].sum(axis=0) if welds == "object" else w[0, :3]
    np.testing.assert_allclose(
        on_object, -weight(robot, mass), rtol=0, atol=STATICS_RTOL * mass * 9.81
    )

    if welds == "object":
        hands = st.on_hand("object_a", w[0], centre) + st.on_hand(name_b, w[1], centre)
        np.testing.assert_allclose(tau, st.gravity - hands, rtol=0, atol=STATICS_RTOL * scale)
        return

    # "loop": the object's weld on hand A, and the hands' weld between them
    np.testing.assert_array_equal(w[1, 3:], 0.0)  # (grasp_wrenches gives no torque off the object)
    f = w[1, :3]
    JA, JB = st.jacobian(name_a), st.jacobian(name_b)
    known = tau - st.gravity + st.on_hand("object_a", w[0], centre) + (JA[:3] - JB[:3]).T @ f
    # the statics: known + (JA_ω − JB_ω)ᵀ τ_w = 0
    A = (JA[3:] - JB[3:]).T
    fitted = np.linalg.lstsq(A, -known, rcond=None)[0]
    np.testing.assert_allclose(known + A @ fitted, 0.0, rtol=0, atol=STATICS_RTOL * scale)
    d = plant.data
    eq = plant.model.equality(f"grasp_{name_b}").id
    rows = np.flatnonzero(
        (d.efc_type == int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)) & (d.efc_id == eq)
    )
    assert len(rows) == 6
    t_w = -0.5 * st.rotation(name_a) @ d.efc_force[rows[3:]]
    np.testing.assert_allclose(t_w, fitted, rtol=0, atol=STATICS_RTOL * np.abs(fitted).max())
    np.testing.assert_allclose(known + A @ t_w, 0.0, rtol=0, atol=STATICS_RTOL * scale)


@pytest.mark.parametrize("welds", ["object", "loop"])
def test_squeeze_is_the_internal_force_of_the_hands(welds: str) -> None:
    """At rest, ``squeeze`` is 002's internal force of the two hands' forces on the object along
    the grasp axis: welds="object", ½ (f_A − f_B) with f_A, f_B the welds' forces on the object;
    "loop", F/2 − f (F the object weld's force, f the hands' weld's force on hand A, which hand B
    passes through A), the grasp axis u (the object frame's axis from hand A's contact frame to
    hand B's at the grasp, pinocchio's kinematics) rotated into the world by MuJoCo's object.
    With the forces checked by statics above, this checks which forces ``squeeze`` combines and
    along which axis. (The two layouts' squeezes at one state differ: the internal force of a
    closed chain is statically indeterminate, set by the welds' softness.)"""
    robot = nao()
    plant = MujocoPlant(robot, welds=welds, actuators="position")
    hold(plant)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q_grasp)
    assert robot.contacts is not None  # the NAO's hands: r_gripper, l_gripper
    hand_a, hand_b = (data.oMf[robot.model.getFrameId(n)] for n in robot.contacts)
    obj = data.oMf[robot.model.getFrameId("object_a")]
    u = obj.rotation.T @ (hand_b.translation - hand_a.translation)
    u = plant.data.xmat[plant.object_body].reshape(3, 3) @ (u / np.linalg.norm(u))
    w = plant.grasp_wrenches()
    internal = 0.5 * (w[0, :3] - w[1, :3]) if welds == "object" else 0.5 * w[0, :3] - w[1, :3]
    squeeze, f_int = plant.squeeze()
    np.testing.assert_allclose(f_int, internal, rtol=0, atol=1e-12)
    assert squeeze == pytest.approx(float(internal @ u), abs=1e-12)


@pytest.mark.parametrize("joint", ["RElbowRoll", "LShoulderPitch"])
def test_servo_law_and_its_effort_clamp(joint: str) -> None:
    """One joint's position servo at a known error (the state by ``set_state``, every actuator's
    ctrl by hand, ``mj_forward``): asked = kp (q_ref − q) + kv (q̇_ref − q̇) with the plant's gains,
    applied the same below the effort limit, and applied = ±effort (asked beyond) at a large
    error; every other joint, its set-point at its state, gets no torque."""
    robot = nao()
    plant = MujocoPlant(robot, actuators="position")
    m, d = plant.model, plant.data
    rng = np.random.default_rng(7)
    q = robot.q_grasp + rng.normal(0.0, 0.05, robot.nq)
    qd = rng.normal(0.0, 0.3, robot.nq)
    plant.set_state(q, qd)
    j = robot.joint_names.index(joint)
    k = int(np.flatnonzero(plant.actuated == j)[0])
    kp, kv = plant.gains  # type: ignore[misc]
    effort = float(robot.effort_limit[j])

    def servo_at(dq: float, dqd: float) -> tuple[np.ndarray, np.ndarray]:
        for i in plant.actuated.tolist():
            name = robot.joint_names[i]
            d.ctrl[m.actuator(f"pos_{name}").id] = q[i] + (dq if i == j else 0.0)
            d.ctrl[m.actuator(f"vel_{name}").id] = qd[i] + (dqd if i == j else 0.0)
        mujoco.mj_forward(m, d)
        return plant.servo_torques()

    for dq, dqd in ((2e-3, 0.05), (-1e-3, 0.4), (0.0, -0.2)):
        asked, applied = servo_at(dq, dqd)
        expected = kp[k] * dq + kv[k] * dqd
        assert abs(expected) < effort
        assert asked[k] == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert applied[k] == pytest.approx(expected, rel=1e-12, abs=1e-12)
        others = np.arange(len(plant.actuated)) != k
        np.testing.assert_allclose(asked[others], 0.0, atol=1e-12)
    for sign in (1.0, -1.0):
        asked, applied = servo_at(sign * 0.2, 0.0)
        assert asked[k] == pytest.approx(sign * kp[k] * 0.2, rel=1e-12)
        assert abs(asked[k]) > effort
        assert applied[k] == sign * effort


@pytest.mark.parametrize("welds", ["object", "loop"])
def test_set_state_carries_the_object_on_hand_a(welds: str) -> None:
    """``set_state`` at any (q, q̇) (open or closed: the object's weld needs only hand A) puts the
    object where hand A carries it, moving with it: MuJoCo's own residual and velocity of the
    object's weld (``efc_pos``, ``efc_vel`` = J q̇ of its six rows) vanish to round-off, and the
    object's centre is pinocchio's ``object_a`` frame."""
    robot = nao()
    plant = MujocoPlant(robot, welds=welds)
    rng = np.random.default_rng(11)
    d = plant.data
    eq = plant.model.equality("grasp_object_a").id
    for _ in range(3):
        q = robot.q_grasp + rng.normal(0.0, 0.2, robot.nq)
        qd = rng.normal(0.0, 1.0, robot.nq)
        plant.set_state(q, qd)
        mujoco.mj_forward(plant.model, d)
        rows = np.flatnonzero(d.efc_id == eq)
        assert len(rows) == 6
        assert np.abs(d.efc_pos[rows]).max() < 1e-12
        assert np.abs(d.efc_vel[rows]).max() < 1e-12 * max(1.0, float(np.abs(qd).max()))
        st = Statics(robot, q)
        np.testing.assert_allclose(d.xpos[plant.object_body], st.position("object_a"), atol=1e-12)


def test_given_gains_are_the_servos() -> None:
    """kp and kv given as numbers are every servo's gains (plant.gains and MuJoCo's actuators),
    and the defaults are kp = effort / 0.01 rad and kv = 2 √(kp M_ii), M_ii pinocchio's CRBA
    at the grasp (critical damping of each joint alone)."""
    robot = nao()
    given = MujocoPlant(robot, actuators="position", kp=50.0, kv=2.0)
    np.testing.assert_array_equal(given.gains[0], 50.0)  # type: ignore[index]
    np.testing.assert_array_equal(given.gains[1], 2.0)  # type: ignore[index]
    m = given.model
    for i in given.actuated.tolist():
        name = robot.joint_names[i]
        assert m.actuator_gainprm[m.actuator(f"pos_{name}").id, 0] == 50.0
        assert m.actuator_gainprm[m.actuator(f"vel_{name}").id, 0] == 2.0
    default = MujocoPlant(robot, actuators="position")
    M = pin.crba(robot.model, robot.model.createData(), robot.q_grasp)
    kp = robot.effort_limit[default.actuated] / 0.01
    np.testing.assert_allclose(default.gains[0], kp, rtol=1e-15)  # type: ignore[index]
    kv = 2.0 * np.sqrt(kp * np.diag(M)[default.actuated])
    np.testing.assert_allclose(default.gains[1], kv, rtol=1e-12)  # type: ignore[index]


# --- runs ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def p2p(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunResult, Path]:
    """point_to_point on MuJoCo, written (≈ 1 s)."""
    out = tmp_path_factory.mktemp("p2p_mujoco")
    return run_scenario("point_to_point", sets=MUJOCO, out=out), out


def test_run_writes_the_model_it_ran(p2p: tuple[RunResult, Path]) -> None:
    """plant.xml opens with ``MjModel.from_xml_path``: the robot's joints and the object's free
    joint (nq = n + 7, nv = n + 6), the object body's mass metrics.json's object_mass_kg, the
    timestep and gravity the run's."""
    result, out = p2p
    assert result.status == "ok" and result.checks["completed"]["ok"]
    metrics = json.loads((out / "metrics.json").read_text())
    plant = metrics["plant"]
    model = mujoco.MjModel.from_xml_path(str(out / "plant.xml"))
    n = len(result.joint_names)
    assert (model.nq, model.nv) == (n + 7, n + 6)
    assert model.body("qpctrl_object").mass[0] == plant["object_mass_kg"] == 0.1
    assert model.opt.timestep == pytest.approx(plant["timestep_s"], rel=1e-15)
    assert plant["timestep_s"] * plant["substeps"] == pytest.approx(1.0 / plant["rate_hz"])
    np.testing.assert_allclose(model.opt.gravity, nao().model.gravity.linear, rtol=1e-15)
    assert model.nu == 2 * len(plant["actuated"])  # a position and a velocity servo per joint


def test_run_series_agree_across_files(p2p: tuple[RunResult, Path]) -> None:
    """trajectory.npz's plant_<name> series have one row per step, metrics.json's plant summary
    is their last row and largest value, and trajectory.csv's plant:<name> columns are the same
    numbers."""
    result, out = p2p
    steps = result.scenario.steps
    npz = np.load(out / "trajectory.npz")
    plant = json.loads((out / "metrics.json").read_text())["plant"]
    names = ["object_error", "hands_gap", "hands_angle", "weld_gap", "weld_angle", "squeeze",
             "internal_force"]  # fmt: skip
    for name in names:
        assert npz[f"plant_{name}"].shape == (steps,), name
    n = len(plant["actuated"])
    assert npz["plant_torque_applied"].shape == npz["plant_torque_asked"].shape == (steps, n)
    assert npz["q"].shape == (steps, len(result.joint_names))
    for name, key in (("object_error", "object_error_m"), ("hands_gap", "hands_gap_m"),
                      ("weld_gap", "weld_gap_m"), ("internal_force", "internal_force_N")):  # fmt: skip
        assert plant[key]["final"] == float(npz[f"plant_{name}"][-1]), name
        assert plant[key]["max"] == float(npz[f"plant_{name}"].max()), name
    assert plant["squeeze_N"]["min"] == float(npz["plant_squeeze"].min())
    effort = np.array([plant["effort_limit"][j] for j in plant["actuated"]])
    ratio = np.abs(npz["plant_torque_applied"]) / effort
    assert plant["max_applied_ratio"] == pytest.approx(float(ratio.max()), rel=1e-15)
    # the run's closure check reads MuJoCo's hands
    np.testing.assert_array_equal(npz["closure_position"], npz["plant_hands_gap"])
    with (out / "trajectory.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    assert len(body) == steps
    for name in names:
        col = header.index(f"plant:{name}")
        np.testing.assert_array_equal([float(r[col]) for r in body], npz[f"plant_{name}"])
    for j, joint in enumerate(plant["actuated"]):
        col = header.index(f"plant:torque_applied:{joint}")
        np.testing.assert_array_equal(
            [float(r[col]) for r in body], npz["plant_torque_applied"][:, j]
        )


def object_errors(result: RunResult, q_rows: np.ndarray) -> np.ndarray:
    """The object's distance from its final target at each of ``q_rows``, by pinocchio: the object
    frame ``object_a`` of the scenario's robot (where MuJoCo's object sits, to its weld's gap)
    against its start plus the last waypoint's offset (base axes)."""
    robot, _ = build_robot(result.scenario)
    model, data = robot.model, robot.model.createData()
    frame = model.getFrameId("object_a")

    def position(q: np.ndarray) -> np.ndarray:
        pin.framesForwardKinematics(model, data, q)
        return np.array(data.oMf[frame].translation)

    target = position(result.q0) + np.asarray(result.scenario.task.waypoints[-1].offset)
    return np.array([np.linalg.norm(position(q) - target) for q in q_rows])


def test_run_object_error_from_its_joints(p2p: tuple[RunResult, Path]) -> None:
    """metrics.json's plant.object_error_m.final recomputed from trajectory.npz's q alone: the
    plant's row k is measured at the period's start (the state of row k − 1), where pinocchio's
    object frame is MuJoCo's object to within the object weld's gap (at the end, at rest:
    measured 3e-9 m apart for a 3.6e-4 m error)."""
    result, out = p2p
    npz = np.load(out / "trajectory.npz")
    final = json.loads((out / "metrics.json").read_text())["plant"]["object_error_m"]["final"]
    recomputed = object_errors(result, npz["q"][-2:-1])[0]
    assert abs(recomputed - final) <= float(npz["plant_weld_gap"][-1]) + 1e-9


def test_run_is_deterministic(p2p: tuple[RunResult, Path]) -> None:
    """The same scenario on MuJoCo again: bit-identical q, q̇ and plant series (MuJoCo and the
    controller are deterministic; MuJoCo's object position is not in the npz, so this is what
    stands for recomputing the object error)."""
    result, out = p2p
    again = run_scenario("point_to_point", sets=MUJOCO)
    npz = np.load(out / "trajectory.npz")
    np.testing.assert_array_equal(npz["q"], result.q)  # (the npz is the run, as written)
    np.testing.assert_array_equal(again.q, npz["q"])
    np.testing.assert_array_equal(again.qdot, npz["qdot"])
    for name, values in again.plant_series.items():
        np.testing.assert_array_equal(values, npz[f"plant_{name}"], err_msg=name)


def test_object_mass_override(p2p: tuple[RunResult, Path], tmp_path: Path) -> None:
    """``plant.object_mass=0.3`` (the plant's object; point_to_point's default 0.1 kg): plant.xml's
    object body weighs 0.3 kg, metrics.json says so, the servos carry more weight (mean |torque applied| over
    the run and the joints: measured 0.179 → 0.247 N·m) and the squeeze changes."""
    base, _ = p2p
    heavy = run_scenario("point_to_point", sets=[*MUJOCO, "plant.object_mass=0.3"], out=tmp_path)
    assert heavy.status == "ok"
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "plant.xml"))
    assert model.body("qpctrl_object").mass[0] == 0.3
    assert json.loads((tmp_path / "metrics.json").read_text())["plant"]["object_mass_kg"] == 0.3
    light = float(np.abs(base.plant_series["torque_applied"]).mean())
    loaded = float(np.abs(heavy.plant_series["torque_applied"]).mean())
    assert loaded > light * 1.2
    assert not np.array_equal(heavy.plant_series["squeeze"], base.plant_series["squeeze"])


@cache
def kinematic_scenarios() -> list[str]:
    return [n for n in spec.shipped() if spec.load(n).type == "kinematic"]


#: each shipped kinematic scenario's run on MuJoCo (run_scenario with out, measured on the shared
#: 2-core machine, unloaded): benchmark 3.6 s (2500 steps), talos_lift 1.1 s, the others ≤ 0.7 s;
#: none is slow-marked (> 20 s)
@pytest.mark.parametrize("name", kinematic_scenarios())
def test_every_kinematic_scenario_runs_on_mujoco(name: str, tmp_path: Path) -> None:
    """Each shipped kinematic scenario, with ``--set plant.engine=mujoco``: completed (status
    "ok", every step), every recorded value finite (the run's arrays and the npz as written),
    plant.xml written and opened by MuJoCo with the run's robot and the object."""
    start = time.perf_counter()
    result = run_scenario(name, sets=MUJOCO, out=tmp_path)
    elapsed = time.perf_counter() - start
    assert result.status == "ok", (name, result.status)
    assert result.steps == result.scenario.steps
    assert result.non_finite() == []
    assert result.checks["completed"]["ok"] and result.checks["finite"]["ok"]
    npz = np.load(tmp_path / "trajectory.npz")
    plant_keys = [k for k in npz.files if k.startswith("plant_")]
    assert "plant_object_error" in plant_keys and "plant_torque_applied" in plant_keys
    for key in npz.files:
        if np.issubdtype(npz[key].dtype, np.floating):
            assert np.all(np.isfinite(npz[key])), (name, key)
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "plant.xml"))
    assert model.nq == len(result.joint_names) + 7
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["plant"]["engine"] == "mujoco"
    print(f"{name}: {elapsed:.1f} s")  # (reported with -s; never asserted)


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("plant.engine=mujo", "plant.engine: expected 'ideal' or 'mujoco', got 'mujo'; did you mean 'mujoco'?"),
        ("plant.rate=-1", "plant.rate: expected a finite number in [0, 20000] (Hz): 0 for 1 / controller.dt, else the control rate, got -1"),
        ("plant.kp=-3", "plant.kp: expected a finite number in [0, 1e+07]: 0 for the default per joint, else one gain for every joint, got -3"),
        ("plant.grasp=glue", "plant.grasp: expected 'weld' or 'contact', got 'glue'"),
        ("plant.substeps=1.5", "plant.substeps: expected an integer in [0, 10000]: MuJoCo steps per control period; 0 for steps of at most 0.5 ms, got 1.5"),
    ],
)  # fmt: skip
def test_bad_plant_input_is_refused(setting: str, message: str) -> None:
    """Each bad ``[plant]`` value is refused by name, with the value as typed and what was
    expected."""
    with pytest.raises(ScenarioError) as info:
        spec.load("point_to_point", [setting])
    assert str(info.value) == message


def test_compliance_scenario_refuses_mujoco() -> None:
    """A compliance scenario runs 002's joint PD on its own model: the MuJoCo plant is refused,
    saying which types take it."""
    with pytest.raises(ScenarioError, match=r"^plant\.engine: a compliance scenario .*"
                       r'\(type = "kinematic" or "dynamic"\)$'):  # fmt: skip
        spec.load("mpcc_nao", MUJOCO)


def test_pid_step_on_mujoco_motors() -> None:
    """000 Fig. 10's PID (dynamic_pid_step: 3 s at 1 kHz, the passive grasp joints free hinges in
    MuJoCo, the plant's object 0.1 kg against the law's 0.09 kg) on MuJoCo's motors: completed,
    no limit passed, the object within :data:`PID_FINAL_ERROR` of its 1 cm step at the end
    (measured 7.2e-6 m), every applied torque within its effort limit (recomputed from the
    series; metrics' max_applied_ratio ≤ 1 + 1e-9: measured 1.0, 27 steps saturated)."""
    result = run_scenario("dynamic_pid_step", sets=MUJOCO)
    assert result.status == "ok" and result.steps == 3000
    assert result.violations == 0 and float(result.violation.max()) == 0.0
    plant: dict[str, Any] = result.plant
    assert plant["actuators"] == "motor"
    final = plant["object_error_m"]["final"]
    assert final == float(result.plant_series["object_error"][-1])
    assert final < PID_FINAL_ERROR
    # the same from the run's joints (pinocchio's object frame, to the object weld's gap)
    recomputed = object_errors(result, result.q[-2:-1])[0]
    assert abs(recomputed - final) <= float(result.plant_series["weld_gap"][-1]) + 1e-9
    assert plant["object_error_m"]["max"] == pytest.approx(0.01, rel=1e-9)  # the step itself
    assert plant["max_applied_ratio"] <= 1.0 + 1e-9
    effort = np.array([plant["effort_limit"][j] for j in plant["actuated"]])
    applied = result.plant_series["torque_applied"]
    assert np.all(np.abs(applied) <= effort * (1.0 + 1e-9))
    # the law's commanded torques (clamped) are what MuJoCo's motors applied (no servo between)
    np.testing.assert_allclose(applied, result.tau, rtol=0, atol=1e-12)
    assert result.non_finite() == []


@pytest.mark.parametrize("actuators", ["motor", "position"])
def test_measures_are_of_the_state_read(actuators: str) -> None:
    """After a control period, ``object_pose`` is the object at the q ``read`` gives (pinocchio's
    object frame at that q, to the welds' gap), while the arms move (motors at 0.3 N·m each, or
    position servos following a set-point moving 2 rad/s)."""
    robot = nao()
    plant = MujocoPlant(robot, actuators=actuators)
    zero = np.zeros(robot.nq)
    plant.reset(robot.q_grasp, zero)
    speed = np.where(np.arange(robot.nq) % 2 == 0, 2.0, -2.0)
    for k in range(1, 51):
        if actuators == "motor":
            plant.torque(np.full(len(plant.actuated), 0.3), 2)
        else:
            plant.servo(robot.q_grasp + speed * k * 0.002, speed, 2)
    q, qd = plant.read()
    assert np.abs(qd).max() > 0.5  # moving
    position, _ = plant.object_pose()
    gap = float(plant.weld_gaps()[:, 0].max())
    st = Statics(robot, q.copy())
    assert np.linalg.norm(position - st.position("object_a")) <= gap + 1e-9
