"""Closed-chain kinematics (000 §3) against finite differences and a second formulation."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from qpctrl.analysis import actuation_scheme
from qpctrl.analysis import mobility_rank as mobility
from qpctrl.errors import ClosureError, SingularSchemeError
from qpctrl.kinematics import ClosedChain, Partition
from qpctrl.models import Robot, load

SCHEME = ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "LShoulderRoll")  # [q1 q2 q3 q7]


@pytest.fixture(scope="module")
def nao() -> Robot:
    return load("nao_t14")


def _pose(robot: Robot, q: np.ndarray, frame: str) -> pin.SE3:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return data.oMf[robot.frame_id(frame)].copy()


def _fd_twist_jacobian(robot: Robot, q: np.ndarray, frame: str, h: float = 1e-6) -> np.ndarray:
    """Central differences of the frame's pose: [v; ω] columns in frame-0 axes at the frame origin."""
    J = np.zeros((6, robot.nq))
    for i in range(robot.nq):
        dq = np.zeros(robot.nq)
        dq[i] = h
        plus, minus = _pose(robot, q + dq, frame), _pose(robot, q - dq, frame)
        J[:3, i] = (plus.translation - minus.translation) / (2 * h)
        J[3:, i] = pin.log3(plus.rotation @ minus.rotation.T) / (2 * h)
    return J


def _random_closed(robot: Robot, seed: int) -> Robot:
    rng = np.random.default_rng(seed)
    return robot.grasp(robot.random_configuration(rng, margin=0.1))


@pytest.mark.parametrize("name", ["nao_t14", "nao_t14_passive_grasp", "planar_5_5"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_loop_jacobians_match_finite_differences(name: str, seed: int) -> None:
    robot = _random_closed(load(name), seed)
    q = robot.q_grasp + np.random.default_rng(seed + 10).normal(
        0.0, 0.05, robot.nq
    )  # also off-closure
    chain = ClosedChain(robot)
    chain.update(q)
    JA = _fd_twist_jacobian(robot, q, robot.loop_frames[0])
    JB = _fd_twist_jacobian(robot, q, robot.loop_frames[1])
    assert np.abs(chain.J_A - JA).max() <= 1e-6
    assert np.abs(chain.J_B - JB).max() <= 1e-6
    rows = list(robot.loop_rows)
    assert np.abs(chain.J_c - (JA - JB)[rows]).max() <= 1e-6


@pytest.mark.parametrize("name", ["nao_t14", "nao_t14_passive_grasp"])
def test_closure_jacobian_matches_finite_differences(name: str) -> None:
    robot = _random_closed(load(name), 3)
    q = robot.q_grasp + np.random.default_rng(4).normal(0.0, 0.1, robot.nq)
    chain = ClosedChain(robot)
    chain.update(q)
    J = chain.closure_jacobian()
    h = 1e-6
    fd = np.zeros_like(J)
    for i in range(robot.nq):
        dq = np.zeros(robot.nq)
        dq[i] = h
        chain.update(q + dq)
        plus = chain.closure_error()
        chain.update(q - dq)
        fd[:, i] = (plus - chain.closure_error()) / (2 * h)
    assert np.abs(J - fd).max() <= 1e-6
    # The error is the log of the relative pose, independently recomputed.
    chain.update(q)
    M = _pose(robot, q, robot.loop_frames[1]).actInv(_pose(robot, q, robot.loop_frames[0]))
    assert np.allclose(chain.closure_error(), pin.log6(M).vector, atol=1e-14)


def test_closure_error_is_zero_at_the_grasp(nao: Robot) -> None:
    chain = ClosedChain(nao)
    chain.update(nao.q_grasp)
    assert np.linalg.norm(chain.closure_error()) <= 1e-14
    # at closure, J_c equals the LOCAL closure Jacobian rotated to frame-0 axes
    R = chain.data.oMf[chain.frame_a].rotation
    rot = np.kron(np.eye(2), R)
    assert np.abs(rot @ chain.closure_jacobian() - chain.J_c).max() <= 1e-12


def test_loop_frame_placements_follow_every_update(nao: Robot) -> None:
    """p_A, R_A, p_B, R_B (read-only views of pinocchio's placements) show the last update's poses,
    and the fast closure error is [p_A − p_B; log₃(R_A R_Bᵀ)] of poses computed from scratch."""
    chain = ClosedChain(nao)
    a, b = nao.loop_frames
    held = chain.p_A  # a reference kept across updates sees the latest pose too
    rng = np.random.default_rng(5)
    error = np.zeros(6)
    for _ in range(3):
        q = nao.random_configuration(rng, margin=0.1)
        chain.update(q)
        A, B = _pose(nao, q, a), _pose(nao, q, b)
        np.testing.assert_allclose(chain.p_A, A.translation, atol=1e-14)
        np.testing.assert_allclose(chain.R_A, A.rotation, atol=1e-14)
        np.testing.assert_allclose(chain.p_B, B.translation, atol=1e-14)
        np.testing.assert_allclose(chain.R_B, B.rotation, atol=1e-14)
        assert held is chain.p_A
        chain.closure_error_fast(error)
        np.testing.assert_allclose(error[:3], A.translation - B.translation, atol=1e-14)
        np.testing.assert_allclose(error[3:], pin.log3(A.rotation @ B.rotation.T), atol=1e-12)
    with pytest.raises(ValueError, match="read-only"):
        chain.p_A[0] = 1.0


@pytest.mark.parametrize("cut", [(), ("LWristYaw",)])
def test_blocks_structure_and_G(nao: Robot, cut: tuple[str, ...]) -> None:
    held = _random_closed(nao, 11)
    part = Partition.from_names(held, SCHEME, cut)
    chain = ClosedChain(held, part)
    chain.update(held.q_grasp)
    b = chain.blocks()
    assert np.allclose(b.Q.T @ b.Q, np.eye(6), atol=1e-14)
    # [G_a G_p 0; G_ac G_pc G_c] is Qᵀ J_c with its columns rearranged (eq. 8)
    rotated = b.Q.T @ chain.J_c
    top = 6 - len(cut)
    assert np.allclose(rotated[:top][:, list(part.cut)], 0.0, atol=1e-14)
    assert np.allclose(rotated[:top][:, list(part.actuated)], b.G_a)
    assert np.allclose(rotated[:top][:, list(part.passive)], b.G_p)
    assert b.G_p.shape == (top, top)
    assert b.G_c.shape == (len(cut), len(cut))
    G = chain.G()
    assert np.allclose(b.G_p @ G, -b.G_a, atol=1e-12)
    # every q̇ = S q̇_a satisfies the loop constraint J_c q̇ = 0 (eq. 9)
    S = chain.velocity_map()
    qa = np.random.default_rng(5).normal(size=4)
    assert np.abs(chain.J_c @ (S @ qa)).max() <= 1e-12
    assert np.allclose((S @ qa)[list(part.passive)], G @ qa)
    if cut:
        assert np.allclose((S @ qa)[list(part.cut)], chain.G_cut() @ qa)


@pytest.mark.parametrize("cut", [(), ("LWristYaw",)])
def test_velocity_map_matches_newton_projection(nao: Robot, cut: tuple[str, ...]) -> None:
    """q̇_p = G q̇_a (eq. 10, 12) against finite differences of the position-level closure (eq. 3)."""
    held = _random_closed(nao, 12)
    part = Partition.from_names(held, SCHEME, cut)
    chain = ClosedChain(held, part)
    q0 = held.q_grasp
    chain.update(q0)
    S = chain.velocity_map()
    qa_dot = np.array([0.3, -0.2, 0.5, 0.1])
    h = 1e-6
    closed = []
    for sign in (1.0, -1.0):
        q = q0 + sign * h * (S @ qa_dot)  # first-order guess, then closed exactly with q_a held
        q[list(part.actuated)] = q0[list(part.actuated)] + sign * h * qa_dot
        closed.append(chain.close(q, tol=1e-14))
    fd = (closed[0] - closed[1]) / (2 * h)
    assert np.abs(fd - S @ qa_dot).max() <= 1e-6


def test_closed_loop_jacobian_through_either_arm(nao: Robot) -> None:
    """J_a q̇_a (eq. 17-19) is the object twist through the right arm and through the left arm."""
    chain = ClosedChain(_random_closed(nao, 6), Partition.from_names(nao, SCHEME))
    chain.update(chain.robot.q_grasp)
    qa = np.random.default_rng(7).normal(size=4)
    qdot = chain.velocity_map() @ qa
    right = chain.J_A[:, :5] @ qdot[:5]  # ⁰J₁₁ q̇_r
    left = chain.J_B[:, 5:] @ qdot[5:]  # ⁰J₁₀ q̇_l
    assert np.allclose(right, left, atol=1e-12)
    assert np.allclose(chain.J_a() @ qa, right, atol=1e-12)
    assert np.allclose(chain.J_a(through="B") @ qa, left, atol=1e-12)
    # eq. (18)-(19): J_a = ⁰J₁₁ [I₃ 0; 0 0 0 1 …; G(1,:); G(2,:)] for this scheme
    G = chain.G()
    stack = np.vstack((np.eye(4)[:3], G[0], G[1]))
    assert np.allclose(chain.J_a(), chain.J_A[:, :5] @ stack, atol=1e-12)


def test_acceleration_term_matches_finite_differences(nao: Robot) -> None:
    """J̇_c q̇ of eq. (13) against the derivative of J_c along q̇."""
    held = _random_closed(nao, 13)
    chain = ClosedChain(held, Partition.from_names(held, SCHEME))
    q = held.q_grasp
    qdot = np.random.default_rng(8).normal(size=10)
    bias = chain.acceleration_term(q, qdot)
    h = 1e-6
    chain.update(q + h * qdot)
    plus = chain.J_c.copy()
    chain.update(q - h * qdot)
    fd = (plus - chain.J_c) / (2 * h) @ qdot
    assert np.abs(bias - fd).max() <= 1e-6


def test_dependent_accelerations_match_a_closed_trajectory(nao: Robot) -> None:
    """q̈_p from eq. (13) against second differences of a trajectory kept closed by Newton."""
    held = _random_closed(nao, 14)
    part = Partition.from_names(held, SCHEME)
    chain = ClosedChain(held, part)
    q0 = held.q_grasp
    chain.update(q0)
    S = chain.velocity_map()
    qa_dot, qa_ddot = np.array([0.4, -0.3, 0.2, 0.5]), np.array([1.0, 0.5, -0.8, 0.3])
    a = list(part.actuated)
    h = 2e-4
    traj = {}
    for t in (-h, 0.0, h):
        guess = q0 + t * (S @ qa_dot)
        guess[a] = q0[a] + t * qa_dot + 0.5 * t * t * qa_ddot
        traj[t] = chain.close(guess, tol=1e-14)
    qdot = (traj[h] - traj[-h]) / (2 * h)
    qddot = (traj[h] - 2 * traj[0.0] + traj[-h]) / h**2
    chain.update(q0)
    bias = chain.acceleration_term(q0, S @ qa_dot)
    qdd_p, qdd_c = chain.dependent_accelerations(qa_ddot, bias)
    assert qdd_c.shape == (0,)
    assert np.abs(qdot - S @ qa_dot).max() <= 1e-5
    assert np.abs(qdd_p - qddot[list(part.passive)]).max() <= 1e-4


@pytest.mark.parametrize("name", ["nao_t14", "nao_t14_passive_grasp", "planar_5_5"])
def test_newton_projection_closes_the_loop(name: str) -> None:
    robot = load(name)
    rng = np.random.default_rng(9)
    scheme = {
        "nao_t14": SCHEME,
        "planar_5_5": ("q1_1", "q1_2", "q1_3", "q1_4", "q1_5", "q2_1", "q2_2"),
    }
    actuated = scheme.get(
        name,
        (
            "RShoulderPitch",
            "RShoulderRoll",
            "RElbowYaw",
            "LShoulderPitch",
            "LShoulderRoll",
            "LElbowYaw",
        ),
    )
    if name == "nao_t14_passive_grasp":
        robot = load(name, axis="wrist")
    for k in range(5):
        robot = _random_closed(robot, 20 + k)  # a generic closed configuration (not symmetric)
        part = Partition.from_names(robot, actuated)
        chain = ClosedChain(robot, part)
        q = robot.q_grasp + rng.normal(0.0, 0.05, robot.nq)  # the free joints start well off
        # the actuated joints move too, except on the passive-grasp model whose wrist-parallel grasp
        # axes leave G_p ill-conditioned (σ_min ~ 1e-3): there a small actuated step can be out of reach
        shift = 0.0 if name == "nao_t14_passive_grasp" else 1e-3
        q[list(part.actuated)] = robot.q_grasp[list(part.actuated)] + rng.normal(
            0.0, shift, len(part.actuated)
        )
        closed = chain.close(q)
        assert np.allclose(closed[list(part.actuated)], q[list(part.actuated)], atol=0.0)
        chain.update(closed)
        assert np.linalg.norm(chain.closure_error()) <= 1e-10
        # independent check: the two loop frames coincide
        assert np.allclose(
            _pose(robot, closed, robot.loop_frames[0]).homogeneous,
            _pose(robot, closed, robot.loop_frames[1]).homogeneous,
            atol=1e-10,
        )


def test_symmetric_posture_is_an_actuation_singularity_of_q1_q2_q3_q7(nao: Robot) -> None:
    """At the mirror-symmetric default grasp, G_p of [q1 q2 q3 q7] loses one rank (an actuation
    singularity, 001 §5.2.2); breaking the symmetry restores it."""
    part = Partition.from_names(nao, SCHEME)
    sigma = []
    for shift in (0.0, 0.1):
        q = nao.q_grasp.copy()
        q[0] += shift
        held = nao.grasp(q)
        chain = ClosedChain(held, part)
        chain.update(held.q_grasp)
        sigma.append(np.linalg.svd(chain.blocks().G_p, compute_uv=False)[-1])
    assert sigma[0] < 1e-12 < 1e-4 < sigma[1]


def test_newton_projection_reports_unreachable(nao: Robot) -> None:
    held = _random_closed(nao, 15)
    chain = ClosedChain(held, Partition.from_names(held, SCHEME))
    q = held.q_grasp.copy()
    q[nao.joint_index("RShoulderRoll")] = -1.3  # right hand swung far to the right
    q[nao.joint_index("LShoulderRoll")] = 1.3  # left hand far to the left: out of reach
    with pytest.raises(ClosureError, match="stalls") as info:
        chain.close(q)
    assert info.value.reason == "unreachable"
    assert info.value.residual > 1e-3


def test_newton_projection_reports_singular_scheme(nao: Robot) -> None:
    chain = ClosedChain(nao, Partition.from_names(nao, ("q1", "q2", "q6", "q7")))
    q = nao.q_grasp + 0.01
    with pytest.raises(ClosureError, match="singular") as info:
        chain.close(q)
    assert info.value.reason == "singular"
    chain.update(nao.q_grasp)
    assert np.linalg.svd(chain.blocks().G_p, compute_uv=False)[-1] < 1e-12  # G_p loses a rank
    with pytest.raises(SingularSchemeError, match="G_p is singular"):
        chain.G()


def test_mobility_matches_the_papers() -> None:
    assert mobility(load("nao_t14"), samples=20).mobility == 4  # eq. (16) of 000
    assert mobility(load("nao_t14_passive_grasp"), samples=20).mobility == 6  # 000 §5.3
    assert mobility(load("nao_t14_passive_grasp", axis="wrist"), samples=20).mobility == 6
    planar = mobility(load("planar_5_5"), samples=20)
    assert (planar.generic_rank, planar.mobility) == (3, 7)


def test_actuation_schemes_of_001() -> None:
    robot = load("nao_t14")
    good = actuation_scheme(robot, [1, 2, 3, 7], samples=30)
    assert good.admissible and good.invertible == 30 and good.rank_G_p == 6
    bad = actuation_scheme(robot, [1, 2, 6, 7], samples=30)
    assert not bad.admissible and bad.invertible == 0 and bad.rank_G_p == 5
    assert bad.verdict == "inadmissible: line through two joint centres"
    # with the cut joint q10 split off, the same verdicts hold
    assert actuation_scheme(robot, [1, 2, 3, 7], cut=[10], samples=10).admissible
    assert not actuation_scheme(robot, [1, 2, 6, 7], cut=[10], samples=10).admissible


def test_passive_grasp_axes_and_admissibility() -> None:
    """Coaxial grasp joints leave the object's spin to the grasp joints: no arm-only scheme works;
    Table 2's wrist-parallel axes admit one."""
    arms = [1, 2, 3, 6, 7, 8]
    coaxial = actuation_scheme(load("nao_t14_passive_grasp"), arms, samples=10)
    assert not coaxial.admissible and (coaxial.rank_G_p, coaxial.rank_W) == (5, 5)
    wrist = actuation_scheme(load("nao_t14_passive_grasp", axis="wrist"), arms, samples=10)
    assert wrist.admissible and wrist.invertible == 10 and (wrist.rank_G_p, wrist.rank_W) == (6, 6)


def test_partition_errors(nao: Robot) -> None:
    with pytest.raises(ValueError, match="loop equations"):
        Partition.from_names(nao, SCHEME[:3])
    with pytest.raises(ValueError, match="exactly one"):
        Partition((0, 1, 2, 6), (3, 4, 5, 7, 8, 8)).checked(nao)
    with pytest.raises(KeyError, match="actuated: unknown joint 'Nope'"):
        Partition.from_names(nao, ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "Nope"))
    with pytest.raises(ValueError, match="out of range"):
        Partition.from_names(nao, (1, 2, 3, 11))
    with pytest.raises(ValueError, match="partition"):
        ClosedChain(nao).blocks()


def test_bad_configuration_and_open_chain(nao: Robot) -> None:
    chain = ClosedChain(nao)
    with pytest.raises(ValueError, match=r"q: expected shape \(10,\)"):
        chain.update(np.zeros(9))
    q = nao.q_grasp.copy()
    q[3] = np.nan
    with pytest.raises(ValueError, match="RElbowRoll"):
        chain.update(q)
    open_robot = Robot(name="open", model=nao.model)
    with pytest.raises(ValueError, match="no loop closure"):
        ClosedChain(open_robot)
