"""Limb, constraint and actuation singularities and the actuation-scheme table (001 §5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

from qpctrl.analysis import loci as lc
from qpctrl.analysis import schemes as sch
from qpctrl.analysis import screws as sc
from qpctrl.analysis import singularity as sg
from qpctrl.kinematics import ClosedChain, Partition
from qpctrl.linalg import rank
from qpctrl.models import Robot, load
from qpctrl.models.nao import ELBOW_OFFSET_Y as D3
from qpctrl.models.nao import UPPER_ARM_LENGTH as R3

ROLL_R = math.atan(-R3 / D3)  # −81.87°: the right S-joint centre on s1
ROLL_L = math.atan(R3 / D3)  # +81.87°


@pytest.fixture(scope="module")
def nao() -> Robot:
    return load("nao_t14")


@pytest.fixture(scope="module")
def table(nao: Robot) -> sch.SchemeTable:
    return sch.actuation_schemes(nao, samples=5, seed=0)


def _sigma_min_arm(robot: Robot, q: np.ndarray, joints: slice) -> float:
    return float(np.linalg.svd(sc.joint_twists(robot, q)[:, joints], compute_uv=False)[-1])


def _det_G_p(robot: Robot, q: np.ndarray, scheme: list[int]) -> float:
    held = robot.grasp(q)
    chain = ClosedChain(held, Partition.from_names(held, scheme))
    chain.update(held.q_grasp)
    return float(np.linalg.det(chain.blocks().G_p))


# -- limb singularities ----------------------------------------------------------------------------------
def test_limb_loci_in_the_robots_convention(nao: Robot) -> None:
    loci = {(x.joint, round(math.degrees(x.value), 2)): x for x in lc.limb_loci(nao)}
    assert set(loci) == {
        ("RElbowRoll", 0.0), ("RElbowRoll", -180.0), ("LElbowRoll", 0.0), ("LElbowRoll", -180.0),
        ("RShoulderRoll", -81.87), ("RShoulderRoll", 98.13),
        ("LShoulderRoll", 81.87), ("LShoulderRoll", -98.13),
    }  # fmt: skip
    assert loci["RShoulderRoll", -81.87].value == pytest.approx(ROLL_R)
    # in Table 1's θ₂ = roll + π/2 the right one is atan(d3/r3) = 8.13°
    assert loci["RShoulderRoll", -81.87].theta == pytest.approx(math.atan(D3 / R3))
    assert not any(x.inside_limits for x in loci.values())  # the NAO's limits exclude them all
    assert math.degrees(loci["RElbowRoll", 0.0].margin) == pytest.approx(2.0)
    assert math.degrees(loci["LElbowRoll", 0.0].margin) == pytest.approx(2.0)
    assert math.degrees(loci["RShoulderRoll", -81.87].margin) == pytest.approx(5.87, abs=0.005)
    assert math.degrees(loci["LShoulderRoll", 81.87].margin) == pytest.approx(5.87, abs=0.005)


def test_numerical_minimum_of_sigma_min_is_the_derived_shoulder_roll(nao: Robot) -> None:
    """Independently: minimise σ_min of the right arm's twists over RShoulderRoll."""
    rng = np.random.default_rng(0)
    for _ in range(2):
        q = nao.random_configuration(rng)

        def f(x: float, q: np.ndarray = q) -> float:
            qq = q.copy()
            qq[1] = x
            return _sigma_min_arm(nao, qq, slice(0, 5))

        res = minimize_scalar(f, bounds=(-2.0, -1.0), method="bounded", options={"xatol": 1e-11})
        assert res.x == pytest.approx(ROLL_R, abs=1e-6) and res.fun < 1e-8


@pytest.mark.parametrize(
    ("joint", "value", "chain"),
    [(3, 0.0, "a"), (3, math.pi, "a"), (1, ROLL_R, "a"), (1, ROLL_R + math.pi, "a"),
     (8, 0.0, "b"), (6, ROLL_L, "b"), (6, ROLL_L - math.pi, "b")],
)  # fmt: skip
def test_limb_detector_at_the_loci(nao: Robot, joint: int, value: float, chain: str) -> None:
    rng = np.random.default_rng(joint)
    q = nao.random_configuration(rng)
    q[joint] = value
    lim = sg.limb_singularity(nao, q, chain)
    assert lim.singular and lim.measure < 1e-12 and lim.rank == 4 and lim.generic_rank == 5
    assert not lim.inside_limits
    assert len(lim.degenerate) == 2  # the arm now resists a 2-system of wrenches
    if joint in (3, 8):  # ElbowRoll = 0: s3 ∥ s5, ElbowYaw and WristYaw give the same twist
        assert set(lim.dependency) == {nao.joint_names[joint - 1], nao.joint_names[joint + 1]}
    other = sg.limb_singularity(nao, q, "b" if chain == "a" else "a")
    assert not other.singular
    for dq in (-0.05, 0.05):
        q[joint] = value + dq
        near = sg.limb_singularity(nao, q, chain)
        assert not near.singular and near.measure > 1e-4


def test_limb_detector_quiet_inside_the_limits(nao: Robot) -> None:
    rng = np.random.default_rng(1)
    for _ in range(40):
        q = nao.random_configuration(rng)
        for chain in ("a", "b"):
            lim = sg.limb_singularity(nao, q, chain, generic_rank=5)
            assert not lim.singular and lim.measure > 1e-3 and lim.inside_limits


# -- constraint singularities ----------------------------------------------------------------------------
def test_constraint_singularity_eq_35(nao: Robot) -> None:
    rng = np.random.default_rng(2)
    for _ in range(3):
        q = nao.random_configuration(rng)
        q[1], q[6] = ROLL_R, ROLL_L
        res = sg.singularities(nao, q)
        con = res.constraint
        assert con.singular and con.measure < 1e-12 and not con.inside_limits
        assert con.info["object_dof"] == 3  # §5.2.1: W^c becomes a 3-system of four wrenches
        assert con.rank == 3 and con.info["dim_W_r"] == con.info["dim_W_l"] == 2
        assert res.limb["a"].singular and res.limb["b"].singular
        (zeta,) = con.degenerate  # ζ₀₁ = ζ₀₂: the force along the common shoulder axis
        p, s = zeta.line()
        assert zeta.kind == "force" and abs(abs(s[1]) - 1) < 1e-12
        assert np.allclose(p, [0.0, 0.0, 0.1], atol=1e-12)
    (locus,) = lc.constraint_loci(nao)
    assert locus.values["RShoulderRoll"][0] == pytest.approx(ROLL_R) and not locus.inside_limits


def test_constraint_detector_quiet_elsewhere(nao: Robot) -> None:
    rng = np.random.default_rng(3)
    q = nao.random_configuration(rng)
    q[1] = ROLL_R  # only the right arm at its limb singularity
    one = sg.constraint_singularity(nao, q)
    assert not one.singular and one.measure > 1e-3 and one.info["object_dof"] == 3
    for _ in range(10):
        con = sg.constraint_singularity(nao, nao.random_configuration(rng), generic_shared=0)
        assert not con.singular and con.measure > 1e-3 and con.info["object_dof"] == 4
        assert con.inside_limits


# -- actuation singularities -----------------------------------------------------------------------------
def test_default_grasp_is_an_actuation_singularity_of_1237(nao: Robot) -> None:
    """README's finding, located: the mirror-symmetric posture puts A in the plane of s6 and B."""
    act = sg.actuation_singularity(nao, nao.q_grasp, [1, 2, 3, 7])
    assert act.singular and act.measure < 1e-12 and act.inside_limits
    assert act.info["rank_W"] == 5 and act.info["rank_G_p"] == 5 and act.info["rank_W_c"] == 2
    cond = lc.nao_1237_conditions(nao, nao.q_grasp)
    assert abs(cond["A_in_plane_s6_B"]) < 1e-12 and abs(cond["B_in_Pi45"]) > 0.05
    (twist,) = act.degenerate  # a rotation about Π45 ∩ plane(s6, B), through A
    p, s = twist.line()
    pts = lc.centres(nao, nao.q_grasp)
    assert twist.kind == "rotation" and np.linalg.norm(np.cross(pts["A"] - p, s)) < 1e-12
    # breaking the symmetry restores full rank
    q = nao.q_grasp.copy()
    q[5] += 0.1
    assert not sg.actuation_singularity(nao, q, [1, 2, 3, 7]).singular


def test_B_in_the_forearm_plane_is_an_actuation_singularity(nao: Robot) -> None:
    q = nao.random_configuration(np.random.default_rng(5), margin=0.05)

    def f(x: float) -> float:
        qq = q.copy()
        qq[2] = x
        return lc.nao_1237_conditions(nao, qq)["B_in_Pi45"]

    q[2] = brentq(f, nao.lower[2], 0.0, xtol=1e-14)
    act = sg.actuation_singularity(nao, q, ["RShoulderPitch", "RShoulderRoll", "q3", 7])
    assert act.singular and act.measure < 1e-10 and act.inside_limits
    assert act.info["rank_G_p"] == 5
    (twist,) = act.degenerate  # the rotation about AB: every wrench meets AB
    pts = lc.centres(nao, q)
    p, s = twist.line()
    for point in (pts["A"], pts["B"]):
        assert np.linalg.norm(np.cross(point - p, s)) < 1e-9


def test_paper_special_cases_of_zeta3(nao: Robot) -> None:
    """001: singular when the line ζᵃ₀₃ = Π12 ∩ Π45 contains B (a special case of B ∈ Π45) or A
    (only possible with A on s1: A − U_r ⊥ s2, so the distance of A to Π12 is |r3 cos q2 + d3 sin q2|)."""
    rng = np.random.default_rng(6)
    for _ in range(5):
        q = nao.random_configuration(rng)
        c = lc.nao_1237_conditions(nao, q)
        assert abs(c["A_in_Pi12"]) == pytest.approx(abs(R3 * math.cos(q[1]) + D3 * math.sin(q[1])))
    q = nao.random_configuration(np.random.default_rng(0), margin=0.1)
    for joint, key in ((0, "B_in_Pi12"), (2, "B_in_Pi45")):  # Π12 through B, then Π45 through B

        def f(x: float, joint: int = joint, key: str = key) -> float:
            qq = q.copy()
            qq[joint] = x
            return lc.nao_1237_conditions(nao, qq)[key]

        xs = np.linspace(nao.lower[joint], nao.upper[joint], 60)
        v = [f(x) for x in xs]
        i = next(i for i in range(59) if v[i] * v[i + 1] < 0)
        q[joint] = brentq(f, xs[i], xs[i + 1], xtol=1e-14)
    assert lc.nao_1237_conditions(nao, q)["B_on_zeta3"] < 1e-12
    assert sg.actuation_singularity(nao, q, [1, 2, 3, 7]).singular


def test_1237_singular_set_is_the_two_conditions(nao: Robot) -> None:
    """det G_p changes sign exactly with B_in_Pi45 · A_in_plane_s6_B on random configurations, so the
    two conditions are the whole actuation-singular set of [q1 q2 q3 q7] inside the limits."""
    rng = np.random.default_rng(7)
    signs = set()
    for _ in range(40):
        q = nao.random_configuration(rng)
        c = lc.nao_1237_conditions(nao, q)
        signs.add(np.sign(_det_G_p(nao, q, [1, 2, 3, 7]) * c["B_in_Pi45"] * c["A_in_plane_s6_B"]))
        if min(abs(c["B_in_Pi45"]), abs(c["A_in_plane_s6_B"])) > 1e-3:
            assert not sg.actuation_singularity(nao, q, [1, 2, 3, 7]).singular
    assert signs == {-1.0}


@pytest.mark.parametrize(
    "scheme", [[1, 2, 3, 7], [1, 2, 6, 7], [3, 4, 8, 9], [2, 3, 4, 5], [1, 6, 8, 10]]
)
def test_rank_W_six_iff_G_p_invertible(nao: Robot, scheme: list[int]) -> None:
    rng = np.random.default_rng(8)
    for _ in range(4):
        q = nao.random_configuration(rng)
        act = sg.actuation_singularity(nao, q, scheme)
        assert (act.info["rank_W"] == 6) == (act.info["rank_G_p"] == 6)
        assert (act.measure < 1e-9) == (act.info["sigma_min_G_p"] < 1e-9)


def test_paper_actuation_wrenches_of_1267(nao: Robot) -> None:
    """Example 1 of 001 §5.2.2: six pure forces, all meeting AB; rank W = 5, W^c 2, W^a 4."""
    q = nao.random_configuration(np.random.default_rng(9))
    cs = sc.chain_screws(nao, q)
    zeta = {j: sg.actuation_wrench(cs, j) for j in (0, 1, 5, 6)}
    forces = [cs.W_a[:, 0], cs.W_b[:, 0], *(z for z in zeta.values() if z is not None)]
    assert len(forces) == 6 and all(sc.describe_wrench(w).kind == "force" for w in forces)
    pts = lc.centres(nao, q)
    about_AB = sc.rotation(pts["B"] - pts["A"], pts["A"])
    assert max(abs(sc.reciprocal_product(about_AB, w)) for w in forces) < 1e-12
    assert rank(np.column_stack(forces)) == 5
    assert rank(np.column_stack(forces[2:])) == 4
    # ζᵃ₁ is a force through A; 001's representative (∥ s2 through A) is in span(ζ₀₁, ζᵃ₁)
    s2 = sc.joint_axes(nao, q)[1].direction
    paper = sc.force(s2, pts["A"])
    assert rank(np.column_stack((cs.W_a[:, 0], forces[2], paper))) == 2
    # the per-joint wrenches span the W^a of actuation_systems
    sysw = sg.actuation_systems(cs, [0, 1, 5, 6])
    assert np.allclose(
        sysw.W_a @ sysw.W_a.T, sc.span(*forces[2:]) @ sc.span(*forces[2:]).T, atol=1e-9
    )


# -- the table of the 210 schemes ------------------------------------------------------------------------
def test_scheme_table_counts(table: sch.SchemeTable) -> None:
    assert table.counts == {
        "total": 210, "admissible": 139, "inadmissible": 71,
        "coaxial passive joints": 70, "line through two joint centres": 1,
    }  # fmt: skip
    assert all(s.agree for s in table.schemes)
    # independently: coaxial ⇔ neither shoulder pitch (q1, q6: one line, the y axis) is actuated
    both_passive = [s for s in table.schemes if 0 not in s.actuated and 5 not in s.actuated]
    assert len(both_passive) == math.comb(8, 4) == 70
    assert all(s.category == "coaxial passive joints" for s in both_passive)


def test_named_schemes(table: sch.SchemeTable) -> None:
    bad = table.find([1, 2, 6, 7])
    assert not bad.admissible and bad.category == "line through two joint centres"
    assert bad.ranks_W == (5,) * 5 and (bad.rank_W, bad.rank_W_c, bad.rank_W_a) == (5, 2, 4)
    assert bad.rank_G_p == 5 and "q3 q4 q5" in bad.reason and "q8 q9 q10" in bad.reason
    good = table.find([1, 2, 3, 7])
    assert good.admissible and good.ranks_W == (6,) * 5 and good.rank_G_p == 6
    assert (good.rank_W_c, good.rank_W_a) == (2, 4) and good.reason == ""
    assert table.find([3, 4, 8, 9]).category == "coaxial passive joints"
    with pytest.raises(KeyError):
        table.find([1, 2, 3])


def test_scheme_table_is_stable_across_seeds(nao: Robot, table: sch.SchemeTable) -> None:
    other = sch.actuation_schemes(nao, samples=3, seed=11)
    assert other.counts == table.counts and other.counts["admissible"] == 139
    assert [s.admissible for s in other.schemes] == [s.admissible for s in table.schemes]


def test_passive_grasp_contact_line_makes_arm_only_schemes_inadmissible() -> None:
    tab = sch.actuation_schemes(load("nao_t14_passive_grasp"), samples=3)
    assert tab.counts["total"] == 924 and all(s.agree for s in tab.schemes)
    arm_only = [s for s in tab.schemes if max(s.actuated) < 10]
    assert len(arm_only) == 210 and not any(s.admissible for s in arm_only)
    assert all("q11 (RGrasp) and q12 (LGrasp) are coaxial" in s.reason for s in arm_only)


def test_bad_scheme_input(nao: Robot) -> None:
    with pytest.raises(ValueError, match="twice"):
        nao.joint_indices([1, 1, 2, 3], "scheme")
    with pytest.raises(ValueError, match="out of range"):
        nao.joint_indices([0, 1, 2, 3], "scheme")
    with pytest.raises(KeyError, match="scheme: unknown joint 'Nope'"):
        nao.joint_indices(["Nope", 1, 2, 3], "scheme")
    assert nao.joint_indices(["LShoulderRoll", "q1", 2, "RElbowYaw"]) == (0, 1, 2, 6)


def test_declared_loci_are_verified_on_the_model(nao: Robot) -> None:
    """The NAO's loci come from its model's facts and each is checked there; a wrong declaration is
    flagged (its measure stays away from 0), and a robot without facts has none."""
    import dataclasses

    from qpctrl.models import JointLocus, RobotFacts

    assert all(x.verified and x.measure < 1e-8 for x in lc.limb_loci(nao))
    wrong = dataclasses.replace(
        nao, facts=RobotFacts(limb_loci=(JointLocus("RElbowRoll", 0.5, "not a singularity"),))
    )
    (locus,) = lc.limb_loci(wrong)
    assert not locus.verified and locus.measure > 1e-2
    assert lc.limb_loci(dataclasses.replace(nao, facts=RobotFacts())) == []
    assert (
        lc.scheme_conditions(
            dataclasses.replace(nao, facts=RobotFacts()), nao.q_grasp, [1, 2, 3, 7]
        )
        is None
    )
