"""The MuJoCo plant (qpctrl.plants.mujoco, issue 32) against pinocchio and the project's dynamics.

MuJoCo is the independent reference here: its own URDF importer, its own kinematics, and its own
constrained forward dynamics (welds, a Newton solve of its soft-constraint problem). The checks:
MuJoCo's body and site placements at q equal pinocchio's (the URDF export and MuJoCo's compile
keep the kinematics); the same joint torques on the same closed chain give the same q̈ in MuJoCo
(``mj_forward``) and in ClosedLoopDynamics (000 §4), within the welds' softness; the MJCF written
opens with ``mujoco.MjModel.from_xml_path`` and is the same model.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import mujoco  # a dependency (pyproject.toml): never skipped
import numpy as np
import pinocchio as pin
import pytest

import qpctrl
from qpctrl.dynamics import ClosedLoopDynamics
from qpctrl.errors import ModelError
from qpctrl.kinematics import closed_state_near
from qpctrl.models import Robot, resolve_path
from qpctrl.plants.mujoco import (
    PASSIVE_ARMATURE,
    SITE_PREFIX,
    MujocoPlant,
    mujoco_model,
    write_mjcf,
)

SCHEME = (1, 2, 3, 7)  # [q1 q2 q3 q7], 000 §3.3
TALOS_URDF = "package://talos_data/robots/talos_reduced.urdf"
TALOS_LOOP = ("gripper_left_base_link", "gripper_right_base_link")
TALOS_ARMS = [f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 8)]
TALOS_GRASP = {
    "arm_left_1_joint": -0.3, "arm_left_2_joint": 0.5, "arm_left_3_joint": -0.4,
    "arm_left_4_joint": -2.0, "arm_right_1_joint": 0.3, "arm_right_2_joint": -0.5,
    "arm_right_3_joint": 0.4, "arm_right_4_joint": -2.0,
}  # fmt: skip


@cache
def robot_and_scheme(name: str) -> tuple[Robot, tuple[str | int, ...]]:
    if name == "nao_t14":  # an asymmetric grasp ([q1 q2 q3 q7] is singular at the symmetric one)
        nao = qpctrl.load("nao_t14")
        q = nao.q_grasp.copy()
        q[0] += 0.1
        return nao.grasp(q), SCHEME
    if name == "nao_passive":  # 000 Table 2's passive grasp joints, as dynamic_pid_step's NAO
        nao = qpctrl.load("nao_t14_passive_grasp", axis="wrist")
        q = nao.q_grasp.copy()
        q[[4, 9]] = (0.3, 0.2)  # the wrist yaws off 0, where [q1 q2 q3 q6 q7 q8] is singular
        held = nao.grasp(q)
        for joint in held.passive:  # the armature MuJoCo's plant gives them, in ours too
            held.model.armature[held.model.joints[held.model.getJointId(joint)].idx_v] = (
                PASSIVE_ARMATURE
            )
        return held, (1, 2, 3, 6, 7, 8)
    if name == "talos":
        try:
            resolve_path(TALOS_URDF)
        except ModelError:
            pytest.skip("example-robot-data's TALOS is not installed")
        robot = qpctrl.from_urdf(
            TALOS_URDF, loop=TALOS_LOOP, joints=TALOS_ARMS, q_grasp=TALOS_GRASP
        )
        return robot, (*TALOS_ARMS[:7], TALOS_ARMS[7])
    raise KeyError(name)


def closed_state(
    robot: Robot, actuated: list[int], rng: np.random.Generator, speed: float
) -> tuple[np.ndarray, np.ndarray]:
    q, v = closed_state_near(robot, rng, actuated, attempts=50)
    return q, speed * v / np.linalg.norm(v)


@pytest.mark.parametrize("name", ["nao_t14", "talos"])
def test_kinematics_match_pinocchio(name: str) -> None:
    """At random q, every joint's body and the loop/object sites sit where pinocchio puts them
    (to 1e-9 m and 1e-9 in the rotation matrix)."""
    robot, _ = robot_and_scheme(name)
    plant = MujocoPlant(robot)
    m, d = plant.model, plant.data
    data = robot.model.createData()
    rng = np.random.default_rng(2)
    names = [*robot.loop_frames, "object_a"]
    for _ in range(5):
        q = robot.q_grasp + rng.normal(0.0, 0.3, robot.nq)
        d.qpos[plant.qpos_index] = q
        mujoco.mj_kinematics(m, d)
        pin.framesForwardKinematics(robot.model, data, q)
        for j in range(1, robot.model.njoints):
            body = int(m.jnt_bodyid[m.joint(robot.model.names[j]).id])
            assert np.abs(d.xpos[body] - data.oMi[j].translation).max() <= 1e-9
            R = d.xmat[body].reshape(3, 3)
            assert np.abs(R - data.oMi[j].rotation).max() <= 1e-9
        for frame in names:
            oMf = data.oMf[robot.model.getFrameId(frame)]
            s = m.site(SITE_PREFIX + frame).id
            assert np.abs(d.site_xpos[s] - oMf.translation).max() <= 1e-9
            assert np.abs(d.site_xmat[s].reshape(3, 3) - oMf.rotation).max() <= 1e-9


def rigid_limit(plant: MujocoPlant, eps: float = 1e-6) -> np.ndarray:
    """q̈ of the robot's joints from MuJoCo's own equations with the welds made rigid, at the state
    of the last ``plant.accelerations``: [M Jᵀ; J 0] [q̈; λ] = [τ − qfrc_bias; −J̇ q̇], M from
    ``mj_fullM``, J the welds' ``efc_J``, J̇ q̇ by central differences of efc_J along q̇ (ε = 1e-6 s)."""
    m, d = plant.model, plant.data
    J = np.array(d.efc_J).reshape(d.nefc, m.nv)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)

    def jacobian_at(t: float) -> np.ndarray:
        other = mujoco.MjData(m)
        other.qpos[:] = d.qpos
        mujoco.mj_integratePos(m, other.qpos, d.qvel, t)
        mujoco.mj_forward(m, other)
        return np.array(other.efc_J).reshape(other.nefc, m.nv)

    Jd = (jacobian_at(eps) - jacobian_at(-eps)) / (2.0 * eps)
    K = np.block([[M, J.T], [J, np.zeros((len(J), len(J)))]])
    rhs = np.concatenate([d.qfrc_applied - d.qfrc_bias, -Jd @ d.qvel])
    x = np.linalg.lstsq(K, rhs, rcond=None)[0]  # the 12 weld rows are rank 6 (one closure)
    return np.asarray(x[: m.nv][plant.dof_index])


#: the measured worst |q̈_MuJoCo − q̈_project|∞ / max(1, |q̈|∞) of mj_forward's soft welds over the
#: draws below (docs/guide/mujoco-plant.md), the same at both speeds: NAO 0.017 (welds "loop") and
#: 0.037 ("object"), TALOS 4.2e-4 and 0.022, the passive-grasp NAO 0.068 and 0.105 (its passive
#: joints' armature of 1e-5 kg·m², in both models, is what MuJoCo's soft welds regularise by);
#: asserted with < 1.5× headroom. The rigid limit measured ≤ 7.1e-12 (asserted 1e-9: the central
#: differences of J̇ q̇), 3.3e-9 on the passive NAO (its KKT system's conditioning; asserted 1e-8)
SOFT_BOUNDS = {
    ("nao_t14", "loop"): 0.025,
    ("nao_t14", "object"): 0.05,
    ("nao_passive", "loop"): 0.1,
    ("nao_passive", "object"): 0.15,
    ("talos", "loop"): 6e-4,
    ("talos", "object"): 0.03,
}


@pytest.mark.parametrize("welds", ["loop", "object"])
@pytest.mark.parametrize("speed", [0.0, 1.0])
@pytest.mark.parametrize("name", ["nao_t14", "nao_passive", "talos"])
def test_accelerations_match_closed_loop_dynamics(name: str, speed: float, welds: str) -> None:
    """The same joint torques τ (τ_a on the scheme's joints, 0 on the others) at the same closed
    state (q̇ = 0 or |q̇| = 1 rad/s in J_c's null space): MuJoCo's equations with the welds rigid give
    ClosedLoopDynamics.accelerations's q̈ to 1e-9 (relative); mj_forward's soft welds (impedance d
    = 0.9999, MuJoCo's stiffest) within SOFT_BOUNDS. The project's model has no joint friction or
    damping (RNEA), so the check zeroes MuJoCo's (TALOS's URDF has friction)."""
    robot, scheme = robot_and_scheme(name)
    dyn = ClosedLoopDynamics(robot, scheme, object_mass=0.3)
    plant = MujocoPlant(robot, object_mass=0.3, welds=welds)
    plant.model.dof_frictionloss[:] = 0.0
    plant.model.dof_damping[:] = 0.0
    armature = np.zeros(robot.nq)  # MuJoCo's (on the passive joints, as in the robot's model)
    armature[[robot.joint_index(j) for j in robot.passive]] = PASSIVE_ARMATURE
    assert np.array_equal(plant.model.dof_armature[plant.dof_index], armature)
    a = list(dyn.actuated)
    rng = np.random.default_rng(11)
    worst_rigid = worst_soft = 0.0
    for _ in range(5):
        q, v = closed_state(robot, a, rng, speed)
        tau_a = rng.normal(0.0, 0.3, dyn.n)
        tau = np.zeros(robot.nq)
        tau[a] = tau_a
        ours = dyn.accelerations(q, v, tau_a)
        soft = plant.accelerations(q, v, tau)
        assert plant.data.nefc == 12  # the two welds only: no limit, no contact, no friction
        assert np.abs(plant.data.qfrc_constraint).max() > 1e-3  # the welds hold something
        scale = max(1.0, float(np.abs(ours).max()))
        worst_rigid = max(worst_rigid, float(np.abs(rigid_limit(plant) - ours).max()) / scale)
        worst_soft = max(worst_soft, float(np.abs(soft - ours).max()) / scale)
    print(f"{name} |q̇| {speed} welds {welds}: rigid {worst_rigid:.3g}, soft {worst_soft:.3g}")
    assert worst_rigid <= (1e-8 if name == "nao_passive" else 1e-9), worst_rigid
    assert worst_soft <= SOFT_BOUNDS[(name, welds)], worst_soft


def test_mjcf_written_opens_and_is_the_same_model(tmp_path: Path) -> None:
    """plant.xml opens with MjModel.from_xml_path and gives the same q̈ as the model in memory."""
    robot, _ = robot_and_scheme("nao_t14")
    plant = MujocoPlant(robot)
    path = write_mjcf(mujoco_model(robot), tmp_path / "plant.xml")
    loaded = mujoco.MjModel.from_xml_path(str(path))
    assert (loaded.nq, loaded.nv, loaded.neq) == (plant.model.nq, plant.model.nv, 2)
    rng = np.random.default_rng(4)
    q, v = closed_state(robot, [0, 1, 2, 6], rng, 1.0)
    tau = rng.normal(0.0, 0.3, robot.nq)
    ours = plant.accelerations(q, v, tau)
    d = mujoco.MjData(loaded)
    d.qpos[:], d.qvel[:], d.qfrc_applied[:] = (
        plant.data.qpos,
        plant.data.qvel,
        plant.data.qfrc_applied,
    )
    mujoco.mj_forward(loaded, d)
    assert np.abs(d.qacc[plant.dof_index] - ours).max() <= 1e-9 * max(1.0, np.abs(ours).max())


def test_bad_input_is_named() -> None:
    robot, _ = robot_and_scheme("nao_t14")
    with pytest.raises(ValueError, match="object_box"):
        mujoco_model(robot, object_box=(0.1, -0.05, 0.05))
    with pytest.raises(ValueError, match="object_mass"):
        mujoco_model(robot, object_mass=-1.0)
    with pytest.raises(ValueError, match="solimp"):
        mujoco_model(robot, solimp=(1.5, 0.9, 0.001, 0.5, 2.0))
    with pytest.raises(ValueError, match="welds"):
        mujoco_model(robot, welds="hands")
