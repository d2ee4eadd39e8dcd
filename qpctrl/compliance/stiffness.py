"""The joint stiffness that realises a desired multi-object compliance (002 §3, eq. 28-50).

Given the concatenated transmission map β (eq. 26: joint displacements → the transmission
displacements of the object and of the virtual objects, dX_tr = β dθ, eq. 23), the concatenated
grasp map G (eq. 27: dX_tr = G dX) and a desired multi-object compliance C* (eq. 30, symmetric
positive semi-definite), the desired transmission compliance is C*_tr = G C* Gᵀ (eq. 28). The joint
compliance C_j must give β C_j βᵀ = C*_tr (eq. 29); with the maximum-rank decomposition β = β_a β_b
(rank β = rank β_a = rank β_b = s, eq. 32-33):

    C_jb = (W β_a)* W C*_tr Wᵀ ((W β_a)*)ᵀ,   (W β_a)* = ((W β_a)ᵀ W β_a)⁻¹ (W β_a)ᵀ   (eq. 36-37)

minimises ‖W (C*_tr − β_a C_jb β_aᵀ) Wᵀ‖_F (eq. 34-35; W positive definite weighs the objects'
rows), and C_j = β_b⁺ C_jb (β_bᵀ)⁺ is the minimum-norm solution of C_jb = β_b C_j β_bᵀ (eq. 32, 38
with Z = 0, eq. 39). Where an exact solution exists (β of full row rank) this is eq. (41),
C_j = β⁺ C*_tr (βᵀ)⁺. The joint stiffness is K_j = C_j⁺, through C_j's eigen-decomposition
(eq. 40, 45-49), and the compliance realised is C_real = G⁺ β C_j βᵀ (G⁺)ᵀ (eq. 50).

Here β_a = U_s Σ_s and β_b = V_sᵀ from β's SVD (β_b's rows orthonormal, so β_b⁺ = β_bᵀ); any
maximum-rank decomposition gives the same C_j (β_a β_b = β_a' β_b' ⇒ β_b' = T β_b for an invertible
T, and the minimiser follows). Eq. (47)-(49)'s K_j is C_j's pseudoinverse: it is singular wherever
C_j is (a joint whose compliance the task leaves free gets no stiffness: the paper's "always
non-singular" holds only when C_j is definite; :attr:`StiffnessSolution.rank` says which).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from qpctrl.checks import WEIGHTS, Range, check_vector

#: relative tolerance of the ranks (of β, of G, of C_j's eigenvalues)
RANK_RTOL = 1e-10
#: how far from symmetric positive semi-definite an input compliance may be (relative)
PSD_RTOL = 1e-9
#: a compliance's eigenvalues (the class "matrices" of docs/reliability.md): 1e-9 m/N is a
#: stiffness of 1 GN/m, a thousand times a stiff industrial arm's; 1e3 m/N moves a metre under a
#: milligram's weight. A definite compliance (what a design can realise: a zero compliance is an
#: infinite stiffness) has them all in this range; a semi-definite one (002's C*) its largest
COMPLIANCE = Range(
    1e-9,
    1e3,
    unit="m/N or rad/(N·m)",
    meaning="a compliance's eigenvalue (on a diagonal: an entry)",
)
#: a row weight of eq. (34) (W): the weights' range of qpctrl.checks.WEIGHTS
ROW_WEIGHT = replace(WEIGHTS, meaning="a row weight of eq. (34)")


@dataclass(frozen=True)
class StiffnessSolution:
    """The steps of 002 §3 for one (β, G, C*, W): the decomposition, the desired and the realised
    compliances, the joint compliance and stiffness."""

    beta_a: np.ndarray  #: β = β_a β_b, full column rank (eq. 32-33)
    beta_b: np.ndarray  #: full row rank, orthonormal rows
    C_tr_desired: np.ndarray  #: C*_tr = G C* Gᵀ (eq. 28)
    C_jb: np.ndarray  #: eq. (36)
    C_j: np.ndarray  #: the joint compliance (eq. 39, or eq. 41 where exact)
    K_j: np.ndarray  #: the joint stiffness C_j⁺ (eq. 40, 45-49)
    C_real: np.ndarray  #: the multi-object compliance realised (eq. 50)
    exact: bool  #: β of full row rank: C_real = C* (eq. 41)
    rank: int  #: the rank of C_j (= K_j's)
    #: ‖W (C*_tr − β C_j βᵀ) Wᵀ‖_F, eq. (34)'s objective at the solution (0 where exact)
    residual: float


def max_rank_decomposition(
    beta: np.ndarray, rtol: float = RANK_RTOL
) -> tuple[np.ndarray, np.ndarray]:
    """β = β_a β_b with rank β = rank β_a = rank β_b = s (β_a = U_s Σ_s, β_b = V_sᵀ)."""
    b = np.asarray(beta, dtype=float)
    if b.ndim != 2 or not b.size or not np.all(np.isfinite(b)):
        raise ValueError(f"beta: expected a finite non-empty matrix, got shape {b.shape}")
    U, sv, Vt = np.linalg.svd(b, full_matrices=False)
    s = int(np.sum(sv > rtol * sv[0])) if sv.size and sv[0] > 0.0 else 0
    if s == 0:
        raise ValueError("beta: the transmission map is zero (no joint moves any object)")
    return U[:, :s] * sv[:s], Vt[:s]


def check_compliance(C: object, size: int, field: str, definite: bool = False) -> np.ndarray:
    """A symmetric positive semi-definite (size × size) matrix whose largest eigenvalue is at most
    :data:`COMPLIANCE`'s; with ``definite`` every eigenvalue in :data:`COMPLIANCE` (a compliance a
    stiffness can realise). Else ValueError naming ``field``, the entries or eigenvalue at fault."""
    M = check_vector(C, (size, size), field)
    scale = max(1.0, float(np.abs(M).max()))
    asym = np.abs(M - M.T)
    if asym.max() > PSD_RTOL * scale:
        i, j = (int(k) for k in np.unravel_index(int(np.argmax(asym)), asym.shape))
        raise ValueError(
            f"{field}: expected a symmetric matrix (a compliance), got [{i}][{j}] = {M[i, j]:.4g} "
            f"but [{j}][{i}] = {M[j, i]:.4g}"
        )
    S = 0.5 * (M + M.T)
    eig = np.linalg.eigvalsh(S)
    if float(eig[0]) < -PSD_RTOL * scale:
        raise ValueError(
            f"{field}: expected a positive semi-definite matrix (a compliance), got an eigenvalue "
            f"{float(eig[0]):.3g}"
        )
    low, high = COMPLIANCE.low, COMPLIANCE.high
    if float(eig[-1]) > high or (definite and float(eig[0]) < low):
        what = "positive definite compliance" if definite else "compliance"
        zero = " (a zero compliance is an infinite stiffness)" if definite else ""
        bound = f"in [{low:g}, {high:g}]" if definite else f"at most {high:g}"
        raise ValueError(
            f"{field}: expected a {what}, its eigenvalues {bound} {COMPLIANCE.unit}{zero}; got "
            f"eigenvalues {', '.join(f'{x:.3g}' for x in eig)}"
        )
    return S


def joint_stiffness(
    beta: np.ndarray, G: np.ndarray, C_desired: np.ndarray, W: np.ndarray | None = None
) -> StiffnessSolution:
    """002 eq. (28), (32)-(41), (45)-(50) (module docstring). ``beta`` (r × m), ``G`` (r × k) of
    full column rank, ``C_desired`` (k × k) symmetric PSD, ``W`` (r × r) positive definite
    (default I)."""
    b = np.asarray(beta, dtype=float)
    g = np.asarray(G, dtype=float)
    if g.ndim != 2 or g.shape[0] != b.shape[0] or not np.all(np.isfinite(g)):
        raise ValueError(
            f"G: expected a finite matrix of {b.shape[0]} rows (beta's transmission rows), got "
            f"shape {g.shape}"
        )
    k = g.shape[1]
    sg = np.linalg.svd(g, compute_uv=False)
    if not sg.size or sg[-1] <= RANK_RTOL * sg[0]:
        raise ValueError(f"G: expected full column rank {k} (each object's grasp map), got less")
    C_star = check_compliance(C_desired, k, "C_desired")
    r = b.shape[0]
    Wm = np.eye(r) if W is None else check_vector(W, (r, r), "W")
    if W is not None:
        if np.abs(Wm - Wm.T).max() > PSD_RTOL * max(1.0, float(np.abs(Wm).max())):
            raise ValueError("W: expected a symmetric positive definite weight matrix")
        if float(np.linalg.eigvalsh(Wm).min()) <= 0.0:
            raise ValueError("W: expected a positive definite weight matrix, got a non-positive "
                             "eigenvalue")  # fmt: skip
    beta_a, beta_b = max_rank_decomposition(b)
    C_tr = g @ C_star @ g.T  # eq. (28)
    A = Wm @ beta_a
    A_star = np.linalg.solve(A.T @ A, A.T)  # eq. (37)
    C_jb = A_star @ Wm @ C_tr @ Wm.T @ A_star.T  # eq. (36)
    C_j = beta_b.T @ C_jb @ beta_b  # eq. (39): β_b⁺ = β_bᵀ (orthonormal rows)
    C_j = 0.5 * (C_j + C_j.T)
    lam, U = np.linalg.eigh(C_j)  # eq. (45)-(46)
    keep = lam > RANK_RTOL * max(float(lam.max(initial=0.0)), 1e-300)
    gamma = np.where(keep, 1.0 / np.where(keep, lam, 1.0), 0.0)  # eq. (48)-(49)
    K_j = (U * gamma) @ U.T  # eq. (47)
    g_pinv = np.linalg.pinv(g)
    C_real = g_pinv @ b @ C_j @ b.T @ g_pinv.T  # eq. (50)
    residual = float(np.linalg.norm(Wm @ (C_tr - b @ C_j @ b.T) @ Wm.T))
    return StiffnessSolution(
        beta_a=beta_a,
        beta_b=beta_b,
        C_tr_desired=C_tr,
        C_jb=C_jb,
        C_j=C_j,
        K_j=0.5 * (K_j + K_j.T),
        C_real=0.5 * (C_real + C_real.T),
        exact=beta_a.shape[1] == r,
        rank=int(keep.sum()),
        residual=residual,
    )
