"""002 §3 (eq. 28-50): the joint stiffness from a desired multi-object compliance, against direct
computations: where an exact solution exists the compliance realised is the desired one; where
none does, the result is the weighted least-squares optimum of eq. (34) found by a direct numerical
minimisation (scipy), and the minimum-norm one among the optima (eq. 38-39); C_j, K_j and C_real
are positive semi-definite and K_j is C_j's pseudoinverse."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from qpctrl.compliance import joint_stiffness, max_rank_decomposition


def psd(rng: np.random.Generator, k: int, rank: int | None = None) -> np.ndarray:
    A = rng.normal(size=(k, rank or k))
    return A @ A.T


def spd(rng: np.random.Generator, k: int) -> np.ndarray:
    return psd(rng, k) + 0.5 * np.eye(k)


def objective(beta: np.ndarray, C_tr: np.ndarray, W: np.ndarray, C_j: np.ndarray) -> float:
    """eq. (34)'s ‖W (C*_tr − β C_j βᵀ) Wᵀ‖_F."""
    return float(np.linalg.norm(W @ (C_tr - beta @ C_j @ beta.T) @ W.T))


def symmetric(x: np.ndarray, m: int) -> np.ndarray:
    C = np.zeros((m, m))
    C[np.triu_indices(m)] = x
    return C + np.triu(C, 1).T


@pytest.mark.parametrize("seed", range(5))
def test_exactly_determined_the_desired_compliance_is_realised(seed: int) -> None:
    """β of full row rank (as many joint freedoms as the objects' transmission rows, or more):
    C_real = C* (eq. 41 and 50), the transmission compliance met, no residual."""
    rng = np.random.default_rng(seed)
    r, m, k = 6, 6 + seed % 3, 3 + seed % 3  # rows, joints, the objects' DOF
    beta = rng.normal(size=(r, m))
    G = rng.normal(size=(r, k))
    C_star = psd(rng, k)
    sol = joint_stiffness(beta, G, C_star)
    assert sol.exact and sol.beta_a.shape == (r, r)
    np.testing.assert_allclose(sol.C_real, C_star, atol=1e-10 * np.abs(C_star).max())
    np.testing.assert_allclose(beta @ sol.C_j @ beta.T, G @ C_star @ G.T, atol=1e-9)
    assert sol.residual < 1e-9
    # eq. (41): C_j = β⁺ C*_tr (βᵀ)⁺
    pinv = np.linalg.pinv(beta)
    np.testing.assert_allclose(sol.C_j, pinv @ sol.C_tr_desired @ pinv.T, atol=1e-10)


@pytest.mark.parametrize("seed", range(4))
def test_over_determined_it_is_the_weighted_least_squares_optimum(seed: int) -> None:
    """More transmission rows than joints (β of full column rank): no exact solution; the C_j of
    eq. (36)-(39) minimises eq. (34) (a direct minimisation over symmetric C_j finds no lower
    value, and finds this one), for a non-trivial positive definite W."""
    rng = np.random.default_rng(100 + seed)
    r, m, k = 7, 4, 4
    beta = rng.normal(size=(r, m))
    G = rng.normal(size=(r, k))
    C_star = psd(rng, k)
    W = spd(rng, r)
    sol = joint_stiffness(beta, G, C_star, W)
    assert not sol.exact and sol.residual > 1e-3
    C_tr = G @ C_star @ G.T
    assert sol.residual == pytest.approx(objective(beta, C_tr, W, sol.C_j), rel=1e-12)
    found = least_squares(  # the residual matrix's entries, over the symmetric C_j's entries
        lambda x: (W @ (C_tr - beta @ symmetric(x, m) @ beta.T) @ W.T).ravel(),
        np.zeros(m * (m + 1) // 2),
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
    )
    best = symmetric(found.x, m)
    assert sol.residual <= objective(beta, C_tr, W, best) * (1 + 1e-8)
    np.testing.assert_allclose(sol.C_j, best, atol=1e-7 * np.abs(sol.C_j).max())


def test_rank_deficient_the_minimum_norm_optimum() -> None:
    """β of rank 3 with 5 joints and 6 rows: every C_j + N Z Nᵀ (N: β's null space) is as good;
    eq. (39) takes the minimum-norm one, which lives in β's row space."""
    rng = np.random.default_rng(7)
    beta = rng.normal(size=(6, 3)) @ rng.normal(size=(3, 5))
    G = rng.normal(size=(6, 3))
    C_star = psd(rng, 3)
    sol = joint_stiffness(beta, G, C_star)
    assert sol.beta_a.shape == (6, 3) and sol.beta_b.shape == (3, 5)
    np.testing.assert_allclose(sol.beta_a @ sol.beta_b, beta, atol=1e-12)
    Vt = np.linalg.svd(beta)[2]
    N = Vt[3:].T  # β's null space
    np.testing.assert_allclose(sol.C_j @ N, 0.0, atol=1e-12)
    C_tr = G @ C_star @ G.T
    for _ in range(5):
        Z = psd(rng, 2)
        other = sol.C_j + N @ Z @ N.T
        assert objective(beta, C_tr, np.eye(6), other) == pytest.approx(sol.residual, rel=1e-9)
        assert np.linalg.norm(other) > np.linalg.norm(sol.C_j)
    assert sol.rank <= 3


@pytest.mark.parametrize("seed", range(4))
def test_the_compliances_and_the_stiffness_are_positive_semi_definite(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    r, m = 6, 5 + seed
    beta = rng.normal(size=(r, m))
    G = rng.normal(size=(r, 3))
    sol = joint_stiffness(beta, G, psd(rng, 3, rank=2), spd(rng, r))
    for name in ("C_j", "K_j", "C_real"):
        M = getattr(sol, name)
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert float(np.linalg.eigvalsh(M).min()) >= -1e-10 * max(1.0, float(np.abs(M).max())), name
    # K_j = C_j⁺ (eq. 45-49): numpy's pseudoinverse, and the Moore-Penrose conditions
    np.testing.assert_allclose(sol.K_j, np.linalg.pinv(sol.C_j, rcond=1e-10, hermitian=True),
                               rtol=1e-7, atol=1e-9 * np.abs(sol.K_j).max())  # fmt: skip
    np.testing.assert_allclose(
        sol.C_j @ sol.K_j @ sol.C_j, sol.C_j, atol=1e-9 * np.abs(sol.C_j).max()
    )
    assert sol.rank == np.linalg.matrix_rank(sol.C_j, hermitian=True)


def test_any_maximum_rank_decomposition_gives_the_same_joint_compliance() -> None:
    """β = β_a β_b = (β_a T)(T⁻¹ β_b): eq. (36)-(39) written out with the other pair give the same
    C_j (so the SVD-based decomposition is no choice of ours)."""
    rng = np.random.default_rng(11)
    beta = rng.normal(size=(7, 4))
    G = rng.normal(size=(7, 3))
    C_star, W = psd(rng, 3), spd(rng, 7)
    sol = joint_stiffness(beta, G, C_star, W)
    T = rng.normal(size=(4, 4)) + 3 * np.eye(4)
    a, b = sol.beta_a @ T, np.linalg.solve(T, sol.beta_b)
    A = W @ a
    A_star = np.linalg.inv(A.T @ A) @ A.T
    C_jb = A_star @ W @ (G @ C_star @ G.T) @ W.T @ A_star.T
    C_j = np.linalg.pinv(b) @ C_jb @ np.linalg.pinv(b.T)
    np.testing.assert_allclose(C_j, sol.C_j, atol=1e-9 * np.abs(sol.C_j).max())


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"C_desired": np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]])}, "C_desired: expected a symmetric"),
        ({"C_desired": -np.eye(3)}, "C_desired: expected a positive semi-definite matrix"),
        ({"C_desired": np.eye(2)}, r"C_desired: expected shape \(3, 3\)"),
        ({"W": -np.eye(6)}, "W: expected a positive definite"),
        ({"G": np.zeros((6, 3))}, "G: expected full column rank 3"),
        ({"G": np.ones((5, 3))}, "G: expected a finite matrix of 6 rows"),
        ({"beta": np.zeros((6, 4))}, "beta: the transmission map is zero"),
        ({"beta": np.full((6, 4), np.nan)}, "beta: expected a finite non-empty matrix"),
    ],
)  # fmt: skip
def test_bad_inputs_name_the_field(kwargs: dict[str, np.ndarray], message: str) -> None:
    rng = np.random.default_rng(0)
    args: dict[str, np.ndarray] = {
        "beta": rng.normal(size=(6, 4)),
        "G": rng.normal(size=(6, 3)),
        "C_desired": np.eye(3),
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        joint_stiffness(**args)


def test_the_decomposition_of_a_full_rank_map() -> None:
    beta = np.diag([3.0, 2.0, 1e-12])
    a, b = max_rank_decomposition(beta)
    assert a.shape == (3, 2) and b.shape == (2, 3)
    np.testing.assert_allclose(b @ b.T, np.eye(2), atol=1e-15)
    np.testing.assert_allclose(a @ b, np.diag([3.0, 2.0, 0.0]), atol=1e-12)


def test_eq50_is_the_physical_compliance_only_where_the_solution_is_exact() -> None:
    """Two arms of joint compliance c1 and c2 hold a rigid object along one axis (β = I₂,
    G = [1; 1]): pulled by a force f, the object moves by f/(1/c1 + 1/c2), the springs being in
    parallel (the statics: K_j dθ = βᵀ F_tr, Gᵀ F_tr = f, dθ_1 = dθ_2 = dX). eq. (50) gives
    G⁺ β C_j βᵀ (G⁺)ᵀ = (c1 + c2)/4 instead: the same only for c1 = c2. The joint compliance 002
    computes from a desired C* is such a case: β C_j βᵀ = G C* Gᵀ there, so its C_real = C* is the
    physical compliance; a C_j the method did not produce need not be."""
    beta, G = np.eye(2), np.array([[1.0], [1.0]])
    for c1, c2 in ((0.01, 0.01), (0.01, 0.03)):
        C_j = np.diag([c1, c2])
        g_pinv = np.linalg.pinv(G)
        eq50 = float((g_pinv @ beta @ C_j @ beta.T @ g_pinv.T)[0, 0])
        K = np.linalg.inv(C_j)
        # statics with a multiplier: [K −βᵀ; β ... ] written out: dθ = dX G, f = Gᵀ K β⁻¹ G dX
        stiffness = float((G.T @ np.linalg.inv(beta).T @ K @ np.linalg.inv(beta) @ G)[0, 0])
        physical = 1.0 / stiffness
        assert physical == pytest.approx(1.0 / (1.0 / c1 + 1.0 / c2), rel=1e-12)
        assert (eq50 == pytest.approx(physical, rel=1e-12)) == (c1 == c2)
    # and from a desired C*: exact, β C_j βᵀ = G C* Gᵀ, the physical compliance is C*
    sol = joint_stiffness(beta, G, np.array([[0.02]]))
    assert sol.exact and sol.C_real[0, 0] == pytest.approx(0.02, rel=1e-12)
    # (G C* Gᵀ is singular: the two contact points move as one body; the statics on C_j's range)
    dtheta = sol.C_j @ beta.T @ np.linalg.pinv(G.T) @ np.array([1.0])
    assert float(dtheta[0]) == pytest.approx(0.02, rel=1e-12) == float(dtheta[1])
