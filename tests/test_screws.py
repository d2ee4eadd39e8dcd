"""Screw algebra, the four mobility methods and the motion mode (001 §4) against independent numbers."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import brentq, least_squares

from qpctrl.analysis import mobility
from qpctrl.analysis import mobility_methods as mob_methods
from qpctrl.analysis import screws as sc
from qpctrl.analysis.loci import centres as nao_points
from qpctrl.kinematics import ClosedChain, closed_samples
from qpctrl.linalg import rank
from qpctrl.models import Robot, load
from qpctrl.models.nao import ELBOW_OFFSET_Y, UPPER_ARM_LENGTH
from qpctrl.records import to_jsonable

DELTA = math.atan(ELBOW_OFFSET_Y / UPPER_ARM_LENGTH)  # 8.13°: the upper arm's offset angle


@pytest.fixture(scope="module")
def nao() -> Robot:
    return load("nao_t14")


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return np.asarray(v / np.linalg.norm(v))


# -- reciprocal product (eq. 26) -----------------------------------------------------------------------
def test_reciprocal_product_is_the_mutual_moment_of_two_lines() -> None:
    """A unit rotation about (p1, s1) and a unit force along (p2, s2): power (p1 − p2)·(s1 × s2)."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        p1, p2, s1, s2 = rng.normal(size=3), rng.normal(size=3), _unit(rng), _unit(rng)
        power = sc.reciprocal_product(sc.rotation(s1, p1), sc.force(s2, p2))
        assert power == pytest.approx(float((p1 - p2) @ np.cross(s1, s2)), abs=1e-12)


def test_reciprocity_conditions_of_001() -> None:
    rng = np.random.default_rng(1)
    p, s = rng.normal(size=3), _unit(rng)
    u = np.cross(s, _unit(rng))
    u /= np.linalg.norm(u)  # s ⊥ u
    # 3: two zero-pitch screws on intersecting lines (both through p) or parallel lines are reciprocal
    assert sc.reciprocal_product(sc.rotation(s, p), sc.force(u, p)) == pytest.approx(0.0, abs=1e-14)
    assert sc.reciprocal_product(sc.rotation(s, p), sc.force(s, p + u)) == pytest.approx(
        0.0, abs=1e-14
    )
    # ... and not on skew lines
    skew = sc.reciprocal_product(sc.rotation(s, p), sc.force(u, p + np.cross(s, u)))
    assert skew == pytest.approx(-1.0)  # distance 1, at right angles
    # 1: a translation and a force are reciprocal iff normal to each other
    n = np.cross(s, u)
    assert sc.reciprocal_product(sc.translation(n), sc.force(s, p)) == pytest.approx(0.0, abs=1e-14)
    assert sc.reciprocal_product(sc.translation(s), sc.force(s, p)) == pytest.approx(1.0)
    # 2: a translation and a pure moment are always reciprocal
    assert sc.reciprocal_product(sc.translation(s), sc.couple(u)) == 0.0


def test_reciprocal_product_does_not_depend_on_the_origin() -> None:
    """Moving both screws to a point P (v_P = v_O + ω × P, m_P = m_O − P × f) keeps the power."""
    rng = np.random.default_rng(2)
    for _ in range(10):
        t = sc.screw_twist(_unit(rng), rng.normal(size=3), float(rng.normal()))
        w = rng.normal(size=6)
        P = rng.normal(size=3)
        t_P = sc.twist_at(t, P)
        w_P = np.concatenate((w[:3], w[3:] - np.cross(P, w[:3])))
        assert float(t_P @ w_P) == pytest.approx(sc.reciprocal_product(t, w), abs=1e-12)
        assert np.allclose(sc.twist_from(t_P, P), t)


def test_describe_recovers_pitch_and_axis() -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        s, p, h = _unit(rng), rng.normal(size=3), float(rng.normal())
        d = sc.describe_twist(2.5 * sc.screw_twist(s, p, h))
        foot = p - (p @ s) * s  # the axis point nearest O
        assert d.kind == "screw" and d.pitch == pytest.approx(h)
        assert np.allclose(d.direction, s) and np.allclose(d.line()[0], foot)
        assert d.magnitude == pytest.approx(2.5)
        w = sc.describe_wrench(-sc.force(s, p))
        assert w.kind == "force" and w.pitch == 0.0 and np.allclose(w.direction, -s)
        assert np.allclose(w.line()[0], foot)
    assert sc.describe_twist(sc.rotation([0, 0, 1], [1, 2, 3])).kind == "rotation"
    assert sc.describe_twist(sc.translation([0, 0, 2])).pitch == math.inf
    assert sc.describe_wrench(sc.couple([1, 0, 0])).kind == "moment"
    assert sc.describe_twist(np.zeros(6)).kind == "zero"


def test_screw_systems_span_intersection_reciprocal() -> None:
    rng = np.random.default_rng(4)
    A, B = rng.normal(size=(6, 4)), rng.normal(size=(6, 4))
    assert rank(A) == 4 and sc.reciprocal(A).shape == (6, 2)
    assert np.abs(A.T @ sc.reciprocal(A)).max() < 1e-12
    inter = sc.intersection(A, B)
    assert inter.shape[1] == 2  # 4 + 4 − 6
    # the same subspace by the dual route of eq. (28): (A^⊥ ⊕ B^⊥)^⊥
    dual = sc.reciprocal(sc.span(sc.reciprocal(A), sc.reciprocal(B)))
    assert np.allclose(inter @ inter.T, dual @ dual.T, atol=1e-10)
    for M in (A, B):  # inside both
        assert np.linalg.matrix_rank(np.hstack((M, inter)), 1e-9) == 4
    C = np.column_stack((A[:, 0], A[:, 0] + A[:, 1]))
    assert sc.intersection(A, C).shape[1] == 2 and sc.span(A, C).shape[1] == 4
    with pytest.raises(ValueError, match="6×k"):
        sc.as_system(np.zeros((5, 2)))


# -- joint twists ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["nao_t14", "nao_t14_passive_grasp", "planar_5_5"])
def test_joint_twists_are_the_world_jacobian_columns(name: str) -> None:
    robot = load(name)
    q = robot.random_configuration(np.random.default_rng(5))
    model, data = robot.model, robot.model.createData()
    pin.computeJointJacobians(model, data, q)
    T = sc.joint_twists(robot, q)
    for j in range(1, model.njoints):
        i = model.joints[j].idx_q
        assert np.allclose(
            T[:, i], pin.getJointJacobian(model, data, j, pin.WORLD)[:, i], atol=1e-14
        )
        # and [r × s; s] with s the MDH z axis and r the MDH origin on it (eq. 25, 33)
        s, r = data.oMi[j].rotation[:, 2], data.oMi[j].translation
        assert np.allclose(T[:, i], np.concatenate((np.cross(r, s), s)), atol=1e-14)


def test_joint_twists_moved_to_the_loop_frame_are_J_c(nao: Robot) -> None:
    held = nao.grasp(nao.random_configuration(np.random.default_rng(6)))
    chain = ClosedChain(held)
    chain.update(held.q_grasp)
    T = sc.joint_twists(held, held.q_grasp)
    moved = np.column_stack([sc.twist_at(T[:, i], chain.p_A) for i in range(10)])
    sign = np.array([1.0] * 5 + [-1.0] * 5)
    assert np.allclose(moved * sign, chain.J_c, atol=1e-13)


def test_each_arm_applies_one_force_through_its_u_and_s_joint_centres(nao: Robot) -> None:
    """001 §4.4.1: each 5-DOF arm's reciprocal is a pure force through U (axes 1-2) and S (3-4-5)."""
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = nao.random_configuration(rng)
        cs = sc.chain_screws(nao, q)
        pts = nao_points(nao, q)
        for W, U, E in ((cs.W_a, pts["U_r"], pts["A"]), (cs.W_b, pts["U_l"], pts["B"])):
            assert W.shape == (6, 1)
            zeta = sc.describe_wrench(W[:, 0])
            assert zeta.kind == "force"
            p, s = zeta.line()
            for point in (U, E):
                assert np.linalg.norm(np.cross(point - p, s)) < 1e-12
        assert cs.W_c.shape[1] == 2 and cs.T_obj.shape[1] == 4
        assert np.abs(cs.T_obj.T @ cs.W_c).max() < 1e-12


# -- mobility four ways -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "kwargs", "n", "dof"),
    [
        ("nao_t14", {}, 4, 4),
        ("nao_t14_passive_grasp", {"axis": "contact_line"}, 6, 6),
        ("nao_t14_passive_grasp", {"axis": "wrist"}, 6, 6),
        ("planar_5_5", {}, 7, 3),
    ],
)
def test_mobility_four_ways_agree(name: str, kwargs: dict[str, str], n: int, dof: int) -> None:
    robot = load(name, **kwargs)
    mob = mobility(robot, samples=6, seed=3)
    assert (mob.cgk.mobility, mob.rank.mobility, mob.gogu.mobility, mob.screw.mobility) == (n,) * 4
    assert mob.agree and mob.screw.object_dof == dof
    # sample by sample, Gogu and screw theory equal l − rank J_c at the same closed configuration
    for chain, g, s in zip(
        closed_samples(robot, 6, 3), mob.gogu.samples, mob.screw.samples, strict=True
    ):
        assert g.mobility == s.mobility == robot.nq - rank(chain.J_c)
    assert to_jsonable(mob)["screw"]["object_dof"] == dof


def test_screw_systems_of_the_nao(nao: Robot) -> None:
    mob = mob_methods.mobility_screw(nao, samples=4)
    assert mob.dim_T == (5, 5) and mob.dim_W == (1, 1) and mob.dim_W_c == 2
    assert (mob.object_dof, mob.internal) == (4, 0)
    gogu = mob_methods.mobility_gogu(nao, samples=4)
    assert gogu.dim_E == (5, 5) and gogu.dim_intersection == 4  # eq. (23)
    assert mob_methods.mobility_cgk(load("planar_5_5")).mobility == 7  # l − 3 for a planar loop


# -- motion mode (001 §4.4.2) -----------------------------------------------------------------------------
def _lines_distance(robot: Robot, q: np.ndarray) -> float:
    """Signed distance between the lines U_r A and U_l B (the two constraint forces)."""
    p = nao_points(robot, q)
    n = np.cross(p["A"] - p["U_r"], p["B"] - p["U_l"])
    return float((p["U_l"] - p["U_r"]) @ n / np.linalg.norm(n))


def test_symmetric_posture_is_1T3R_about_the_meeting_point(nao: Robot) -> None:
    mm = mob_methods.motion_mode(nao)  # the default grasp posture is mirror-symmetric
    assert mm.mode == "1T3R" and mm.relation == "intersecting" and mm.dof == 4
    assert mm.counts == {"translation": 1, "rotation": 3}
    c = np.array(mm.centre)
    z1, z2 = mm.constraint_wrenches
    for z in (z1, z2):
        p, s = z.line()
        assert np.linalg.norm(np.cross(c - p, s)) < 1e-12
    normal = np.cross(z1.direction, z2.direction)
    trans = [t for t in mm.twists if t.kind == "translation"]
    assert abs(abs(float(np.dot(trans[0].direction, normal / np.linalg.norm(normal)))) - 1) < 1e-12
    for t in mm.twists:
        if t.kind == "rotation":  # every rotation axis through the meeting point
            p, s = t.line()
            assert np.linalg.norm(np.cross(c - p, s)) < 1e-10
        assert abs(float(np.array(z1.vector) @ np.array(t.vector))) < 1e-12


def test_intersecting_forces_solved_numerically_give_1T3R(nao: Robot) -> None:
    """Solve LShoulderPitch so the two force lines meet: the root is RShoulderPitch (both lines then
    lie in one plane through the common shoulder axis)."""
    q = nao.random_configuration(np.random.default_rng(2), margin=0.1)
    assert mob_methods.motion_mode(nao, q).mode == "general"

    def dist(x: float) -> float:
        qq = q.copy()
        qq[5] = x
        return _lines_distance(nao, qq)

    root = brentq(dist, -1.0, 1.0, xtol=1e-14)
    assert root == pytest.approx(q[0], abs=1e-9)
    q[5] = root
    mm = mob_methods.motion_mode(nao, q)
    assert mm.mode == "1T3R" and mm.relation == "intersecting"


def test_parallel_forces_give_2T2R(nao: Robot) -> None:
    """Equal shoulder pitches and RShoulderRoll − LShoulderRoll = 2 atan(d3/r3): parallel forces."""
    rng = np.random.default_rng(8)
    for _ in range(3):
        q = nao.random_configuration(rng, margin=0.1)
        q[5] = q[0]
        q[1] = DELTA + float(rng.uniform(-0.3, 0.2))
        q[6] = q[1] - 2 * DELTA
        mm = mob_methods.motion_mode(nao, q)
        assert mm.mode == "2T2R" and mm.relation == "parallel"
        assert mm.counts == {"translation": 2, "rotation": 2}
        f = np.array(mm.constraint_wrenches[0].direction)
        for t in mm.twists:
            if t.kind == "translation":  # normal to the forces (condition 1)
                assert abs(float(np.dot(t.direction, f))) < 1e-12
        rot = [t for t in mm.twists if t.kind == "rotation"]
        assert any(abs(abs(float(np.dot(t.direction, f))) - 1) < 1e-12 for t in rot)


def test_parallel_forces_solved_numerically(nao: Robot) -> None:
    """Least squares on (LShoulderPitch, LShoulderRoll) so the left force is parallel to the right."""
    q = nao.random_configuration(np.random.default_rng(9), margin=0.1)

    def residual(x: np.ndarray) -> np.ndarray:
        qq = q.copy()
        qq[5:7] = x
        p = nao_points(nao, qq)
        d1, d2 = p["A"] - p["U_r"], p["B"] - p["U_l"]
        return np.asarray(np.cross(d1 / np.linalg.norm(d1), d2 / np.linalg.norm(d2)))

    sol = least_squares(residual, q[5:7], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert np.abs(residual(sol.x)).max() < 1e-12
    q[5:7] = sol.x
    assert mob_methods.motion_mode(nao, q).mode == "2T2R"


def test_skew_forces_are_general(nao: Robot) -> None:
    rng = np.random.default_rng(10)
    for _ in range(3):
        q = nao.random_configuration(rng)
        mm = mob_methods.motion_mode(nao, q)
        assert mm.relation == "skew" and mm.mode == "general" and mm.dof == 4
        assert abs(_lines_distance(nao, q)) > 1e-6
        pitches = [t.pitch for t in mm.twists if t.kind == "screw"]
        assert pitches and all(abs(h) > 1e-6 for h in pitches)


def test_other_models_motion_modes() -> None:
    assert mob_methods.motion_mode(load("nao_t14_passive_grasp")).mode == "3T3R"
    planar = mob_methods.motion_mode(load("planar_5_5"))
    assert planar.mode == "2T1R" and planar.relation == "n/a"
    rot = next(t for t in planar.twists if t.kind == "rotation")
    assert np.allclose(np.abs(rot.direction), [0, 0, 1])
