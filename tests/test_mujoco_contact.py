"""The contact grasp of the MuJoCo plant (qpctrl.plants.contact, issue 32): the NAO holding its
object by friction alone, against Newton's law and Coulomb's.

The arms are held at q_grasp by the plant's position servos (``actuators="position"``, the lead's
default gains: full effort at 10 mrad), so the squeeze force N is what the servos make of the
pads' 2 mm preload; it settles in 0.3 s. The checks: only pad–face contacts exist and they sit
where pinocchio puts the hands; a held object stays put and the contact forces carry its weight
(Newton: ΣF = m (a − g), a from finite differences of MuJoCo's velocities); with too little
friction the object slides with Coulomb's acceleration g − 2 μ N / m at the cone's edge; the
least μ that holds, found by bisection in MuJoCo, is holding_squeeze's m g / (2 N).
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import mujoco  # a dependency (pyproject.toml): never skipped
import numpy as np
import pinocchio as pin
import pytest

import qpctrl
from qpctrl.models import Robot
from qpctrl.plants.contact import (
    FACES,
    PADS,
    TORSION,
    add_contact_grasp,
    contact_report,
    hand_stiffness,
    holding_squeeze,
)
from qpctrl.plants.mujoco import MujocoPlant, write_mjcf

G = 9.81
SETTLE = 0.3  # s: the servos' transient after the start (N settles within 1e-4 relative)


@cache
def nao() -> Robot:
    return qpctrl.load("nao_t14")


def plant(mass: float = 0.1, friction: float = 1.0, squeeze: float = 0.002) -> MujocoPlant:
    robot = nao()
    p = MujocoPlant(robot, grasp="contact", object_mass=mass, friction=friction, squeeze=squeeze,
                    actuators="position")  # fmt: skip
    p.reset(robot.q_grasp, np.zeros(robot.nq))
    return p


def run(p: MujocoPlant, seconds: float) -> None:
    for _ in range(round(seconds / p.model.opt.timestep)):
        mujoco.mj_step(p.model, p.data)


def set_friction(p: MujocoPlant, mu: float) -> None:
    """The pairs' friction (sliding μ, torsional μ · TORSION) changed in the compiled model."""
    p.model.pair_friction[:, :3] = [mu, mu, mu * TORSION]


def object_in_pad(p: MujocoPlant) -> np.ndarray:
    """The object's centre relative to pad A's centre (world axes, m)."""
    pad = p.model.geom(PADS["a"]).id
    return np.array(p.data.xpos[p.object_body] - p.data.geom_xpos[pad])


def test_only_pad_contacts_where_the_hands_are() -> None:
    """At q_grasp (mj_forward) the only contacts are pad–face ones, each pad's sphere a squeeze
    deep in its face at the hand's contact frame (pinocchio's r_gripper, l_gripper): MuJoCo's
    contact point is midway in the penetration, ½ squeeze on the hand's side of the frame."""
    squeeze = 0.002
    p = plant(squeeze=squeeze)
    m, d = p.model, p.data
    names = {(m.geom(int(c.geom1)).name, m.geom(int(c.geom2)).name) for c in d.contact}
    assert names == {(PADS["a"], FACES["a"]), (PADS["b"], FACES["b"])}
    assert d.ncon == 2
    # no geom collides by contype/conaffinity (MuJoCo's discardvisual drops the drawing geoms):
    # the two explicit pairs are all
    assert not np.any(m.geom_contype) and not np.any(m.geom_conaffinity)
    assert m.npair == 2
    robot = nao()
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q_grasp)
    hands = [data.oMf[robot.frame_id(n)].translation for n in ("r_gripper", "l_gripper")]
    axis = (hands[1] - hands[0]) / np.linalg.norm(hands[1] - hands[0])
    for c in d.contact:
        k = "a" if m.geom(int(c.geom1)).name == PADS["a"] else "b"
        hand, inward = (hands[0], axis) if k == "a" else (hands[1], -axis)
        assert c.dist == pytest.approx(-squeeze, abs=1e-9)
        np.testing.assert_allclose(c.pos, hand - 0.5 * squeeze * inward, atol=1e-9)
        np.testing.assert_allclose(c.frame[:3], inward, atol=1e-9)  # the normal, pad → object
    report = contact_report(m, d)
    assert report["a"].points == report["b"].points == 1
    assert report["a"].normal > 0.0 and report["b"].normal > 0.0


def test_the_written_plant_xml_has_the_same_contacts(tmp_path: Path) -> None:
    """plant.xml (write_mjcf) keeps the pairs, the cone, impratio and noslip: at the same state
    its contact forces are the model's in memory to 1e-4 relative (measured 7e-6: MuJoCo's writer
    prints the geoms' placements to 6 digits, and the stiff contact feels 1e-7 m)."""
    p = plant()
    path = write_mjcf(p.spec, tmp_path / "plant.xml")
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:], data.ctrl[:] = p.data.qpos, p.data.qvel, p.data.ctrl
    mujoco.mj_forward(model, data)
    assert model.npair == 2 and model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert model.opt.impratio == p.model.opt.impratio
    assert model.opt.noslip_iterations == p.model.opt.noslip_iterations
    ours, theirs = contact_report(p.model, p.data), contact_report(model, data)
    for k in ("a", "b"):
        assert theirs[k].points == ours[k].points == 1
        np.testing.assert_allclose(
            theirs[k].force, ours[k].force, rtol=0, atol=1e-4 * ours[k].normal
        )


def test_static_hold_balances_the_weight() -> None:
    """μ = 1, 0.1 kg, 2 mm squeeze: N ≈ 8 N ≫ m g / (2 μ) = 0.49 N. After the servos settle the
    object moves < 0.1 mm against the pad in 1 s (measured 0.006 mm: MuJoCo's soft friction
    creeps), and Newton's law on the object holds: the two contact forces sum to m (a − g) with
    a from finite differences of MuJoCo's velocities (1e-4 N; measured 2e-16 N), the normals are
    equal and opposite along the grasp axis and the friction forces share the weight."""
    mass = 0.1
    p = plant(mass=mass)
    m, d = p.model, p.data
    run(p, SETTLE)
    start = object_in_pad(p)
    run(p, 1.0)
    assert np.linalg.norm(object_in_pad(p) - start) < 1e-4
    mujoco.mj_forward(m, d)  # the forces the next step integrates
    report = contact_report(m, d)
    pad_a = next(c for c in d.contact if m.geom(int(c.geom1)).name == PADS["a"])
    u = np.array(pad_a.frame[:3])  # pad A's normal: the grasp axis, A → B
    v0 = np.array(d.qvel[p.object_dof[:3]])
    mujoco.mj_step(m, d)
    a = (d.qvel[p.object_dof[:3]] - v0) / m.opt.timestep
    total = report["a"].force + report["b"].force
    np.testing.assert_allclose(total, mass * (a - np.array(m.opt.gravity)), atol=1e-4)
    assert abs(total[2] - mass * G) < 1e-3 * mass * G
    na, nb = report["a"].force @ u, report["b"].force @ u
    assert na > 10.0 * holding_squeeze(mass, 1.0) and nb == pytest.approx(-na, rel=1e-4)
    for k in ("a", "b"):
        assert report[k].normal == pytest.approx(abs(report[k].force @ u), rel=1e-6)
        assert report[k].force[2] == pytest.approx(mass * G / 2.0, rel=1e-3)
        assert report[k].ratio < 0.1 and report[k].slip < 1e-4


def test_too_little_friction_slides_at_the_cone_edge() -> None:
    """Built with μ = 0.02 (2 μ N ≈ 0.32 N < m g = 0.98 N), the object falls out of the grasp
    (> 100 mm in 0.5 s). Held first with μ = 1 and then switched to μ = 0.03: it slides, every
    contact_report ratio is 1 (the cone's edge, 1e-3), its slip speed is the object's speed (10 %: the hands barely
    move), and
    its acceleration is Coulomb's, g − 2 μ N / m with N measured (2 %)."""
    mass = 0.1
    p = plant(mass=mass, friction=0.02)
    start = np.array(p.data.xpos[p.object_body])
    run(p, 0.5)
    assert start[2] - p.data.xpos[p.object_body][2] > 0.1
    assert contact_report(p.model, p.data)["a"].points == 0  # it has left the pads

    p = plant(mass=mass)
    m, d = p.model, p.data
    run(p, SETTLE)
    mu = 0.03
    set_friction(p, mu)
    run(p, 0.01)  # the slide starts
    for _ in range(5):
        mujoco.mj_forward(m, d)  # the forces the next step integrates
        report = contact_report(m, d)
        speed = float(np.linalg.norm(d.qvel[p.object_dof[:3]]))
        v0 = float(d.qvel[p.object_dof[2]])
        mujoco.mj_step(m, d)
        accel = -(float(d.qvel[p.object_dof[2]]) - v0) / m.opt.timestep  # downwards
        normal = 0.5 * (report["a"].normal + report["b"].normal)
        assert accel == pytest.approx(G - 2.0 * mu * normal / mass, rel=0.02)
        for k in ("a", "b"):
            assert report[k].ratio == pytest.approx(1.0, abs=1e-3)
            assert report[k].slip == pytest.approx(speed, rel=0.1)  # the hands barely move
            assert report[k].slip > 0.03
        run(p, 0.005)


def test_torsional_friction_holds_the_spin() -> None:
    """condim 4: the object cannot spin about the grasp axis u under a torque τ below the two pads'
    torsional friction 2 μ_t N (μ_t = μ · TORSION): at 0.9 of it the object turns < 2 mrad in
    0.3 s (measured 0.5 mrad) and the pads' moments balance τ about u (Euler's law on the
    object: the contact points lie on u, so the pads' forces have no moment about it; 2 %); at
    1.1 of it the object spins (> 1 rad/s about u after 0.1 s; measured 5 rad/s)."""
    for fraction, holds in ((0.9, True), (1.1, False)):
        p = plant()
        m, d = p.model, p.data
        run(p, SETTLE)
        mujoco.mj_forward(m, d)
        report = contact_report(m, d)
        pad_a = next(c for c in d.contact if m.geom(int(c.geom1)).name == PADS["a"])
        u = np.array(pad_a.frame[:3])  # pad A's normal: the grasp axis, A → B
        tau = fraction * 2.0 * TORSION * report["a"].normal  # μ = 1
        start = np.array(d.xquat[p.object_body])
        d.xfrc_applied[p.object_body, 3:] = tau * u
        run(p, 0.3 if holds else 0.1)
        if holds:
            turn = np.zeros(3)
            mujoco.mju_subQuat(turn, d.xquat[p.object_body], start)
            assert np.linalg.norm(turn) < 2e-3
            mujoco.mj_forward(m, d)
            report = contact_report(m, d)
            moment = report["a"].torsion - report["b"].torsion  # pad B's normal is −u
            assert moment == pytest.approx(-tau, rel=0.02)
        else:  # the free joint's angular velocity is in the body's axes
            spin = np.array(d.xmat[p.object_body]).reshape(3, 3) @ d.qvel[p.object_dof[3:]]
            assert float(spin @ u) > 1.0


@pytest.mark.parametrize("squeeze", [0.0005, 0.002])
def test_squeeze_force_is_the_servos_stiffness(squeeze: float) -> None:
    """The settled squeeze force is hand_stiffness · squeeze (002 eq. 12 with pinocchio's
    Jacobians and the plant's servo gains: 4.07 N/mm for the NAO) within 3 % (measured 1.1 to
    1.4 % below: the contact's own penetration). A hand that a free joint moves has none."""
    robot = nao()
    p = plant(squeeze=squeeze)
    assert p.gains is not None
    kp = np.zeros(robot.nq)
    kp[p.actuated] = p.gains[0]
    k = hand_stiffness(robot, kp)
    assert k[0] == pytest.approx(k[1], rel=1e-9)  # the NAO's grasp is symmetric
    run(p, SETTLE)
    mujoco.mj_forward(p.model, p.data)
    report = contact_report(p.model, p.data)
    for h, pad in enumerate("ab"):
        assert report[pad].normal == pytest.approx(k[h] * squeeze, rel=0.03)
    kp[robot.joint_index("RElbowRoll")] = 0.0  # the right arm's elbow free
    soft = hand_stiffness(robot, kp)
    assert soft[0] == 0.0 and soft[1] == pytest.approx(k[1], rel=1e-12)


def least_holding_friction(p: MujocoPlant, lo: float, hi: float, steps: int) -> tuple[float, float]:
    """(The least μ that holds the object, to hi/lo = (hi/lo)^(2^-steps), and the settled N):
    held with μ = 1 for SETTLE s, then μ set; held if it moves < 1 mm against the pad in 0.5 s."""
    robot = nao()
    normal = math.nan
    for _ in range(steps):
        mu = math.sqrt(lo * hi)
        set_friction(p, 1.0)
        p.reset(robot.q_grasp, np.zeros(robot.nq))
        run(p, SETTLE)
        normal = contact_report(p.model, p.data)["a"].normal
        start = object_in_pad(p)
        set_friction(p, mu)
        run(p, 0.5)
        if np.linalg.norm(object_in_pad(p) - start) < 1e-3:
            hi = mu
        else:
            lo = mu
    return hi, normal


@pytest.mark.parametrize(("mass", "squeeze"), [(0.1, 0.002), (0.05, 0.001)])
def test_least_holding_friction_is_holding_squeeze(mass: float, squeeze: float) -> None:
    """Bisection in MuJoCo (8 runs, μ to 1 %) of the least friction that holds, against
    holding_squeeze: the measured N (8.05 N at 2 mm, 4.02 N at 1 mm) equals holding_squeeze(m,
    μ*) within 2 % (measured 0.1 %: the spherical pads touch at one point on the grasp axis, so
    the weight loads the friction alone; impratio 10 and MuJoCo's noslip pass leave little creep
    inside the cone)."""
    p = plant(mass=mass, squeeze=squeeze)
    mu_star, normal = least_holding_friction(p, 0.005, 0.5, 8)
    assert normal > 3.0
    assert holding_squeeze(mass, mu_star) == pytest.approx(normal, rel=0.02)


def test_holding_squeeze_numbers() -> None:
    """2 μ N = m (g + a): N = 0.1 · 9.81 / 2 = 0.4905 N at μ = 1, ten times more at μ = 0.1."""
    assert holding_squeeze(0.1, 1.0) == pytest.approx(0.4905, rel=1e-12)
    assert holding_squeeze(0.1, 0.1) == pytest.approx(4.905, rel=1e-12)
    assert holding_squeeze(0.1, 0.5, gravity=1.62) == pytest.approx(0.162, rel=1e-12)
    assert holding_squeeze(0.1, 1.0, acceleration=2.0) == pytest.approx(0.5905, rel=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"friction": 0.0}, "friction"),
        ({"friction": -1.0}, "friction"),
        ({"friction": float("nan")}, "friction"),
        ({"squeeze": -0.001}, "squeeze"),
        ({"squeeze": 0.5}, "squeeze"),
        ({"squeeze": float("inf")}, "squeeze"),
        ({"squeeze": "2 mm"}, "squeeze"),
    ],
)
def test_bad_grasp_input(kwargs: dict[str, object], field: str) -> None:
    options: dict[str, object] = {"friction": 1.0, "squeeze": 0.002, **kwargs}
    with pytest.raises(ValueError, match=rf"^{field}: expected .*got '?{kwargs[field]!s}"):
        MujocoPlant(nao(), grasp="contact", **options)


def test_bad_inputs_of_the_helpers() -> None:
    with pytest.raises(ValueError, match=r"^friction: expected .*\(0, 10\].*got 0$"):
        holding_squeeze(0.1, 0)
    with pytest.raises(ValueError, match=r"^mass: expected .*got -1"):
        holding_squeeze(-1, 1.0)
    with pytest.raises(ValueError, match=r"^acceleration: expected .*got -20"):
        holding_squeeze(0.1, 1.0, acceleration=-20)
    with pytest.raises(ValueError, match=r"^kp: expected shape \(10,\)"):
        hand_stiffness(nao(), [1.0, 2.0])
    with pytest.raises(ValueError, match=r"^kp: expected gains ≥ 0"):
        hand_stiffness(nao(), -np.ones(10))
    weld = MujocoPlant(nao())
    with pytest.raises(ValueError, match=r"^model: no geom 'qpctrl_pad_a'"):
        contact_report(weld.model, weld.data)
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="box")
    same = (pin.SE3.Identity(), pin.SE3.Identity())
    with pytest.raises(ValueError, match=r"^robot: the hands' contact points .* 0 m apart"):
        add_contact_grasp(spec, nao(), body, (spec.worldbody, spec.worldbody), same, same,
                          np.array([0.1, 0.05, 0.05]), 1.0, 0.002)  # fmt: skip
