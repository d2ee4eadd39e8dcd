"""Singularities of the closed chain and admissibility of actuation schemes (001 §5).

Three kinds (001 §5, Amine et al. 2011), each measured at a configuration q in the screw systems of
:mod:`qpctrl.analysis.screws` (Plücker coordinates about the origin of frame 0, lengths in metres):

- **limb** (§5.1): a chain's twist system T^i degenerates (its Jacobian loses rank, eq. 33-34).
  Measure: the r-th singular value of the chain's 6×n twist matrix, r its generic rank.
- **constraint** (§5.2.1): the chains' constraint wrench systems W_r and W_l stop being independent,
  W_r ∩ W_l ≠ 0 (ζ₀₁ and ζ₀₂ collinear, Table 3 condition 1); the object's DOF drops. Measure: σ_min
  of [Q_r Q_l] (orthonormal bases of W_r and W_l side by side; for the NAO the normalised 6×2
  [ζ₀₁ ζ₀₂]).
- **actuation** (§5.2.2): with the actuated joints locked, the global wrench system
  W = W^c ⊕ W^a (eq. 37) is not a 6-system although W^c is not degenerate. Measure: σ₆ of
  [Q(W^c) Q(W^a)].

The actuation wrench ζᵃᵢ of an actuated joint i (eq. 36) is reciprocal to every twist of its chain
but tᵢ and not in W^c; we take the representative tᵢ projected on the wrenches reciprocal to the
other twists (it is orthogonal to W_i and does positive work on tᵢ). For a chain k with passive
joints P_k, W_k ⊕ span{ζᵃᵢ : i actuated in k} is the system of wrenches reciprocal to the passive
twists of k, so rank W = 6 iff the passive twists of the two chains span no common twist, which is
G_p's invertibility (eq. 11 of 000) wherever each chain's passive twists are independent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qpctrl.kinematics import ClosedChain, Partition
from qpctrl.linalg import RTOL, rank
from qpctrl.models import Robot

from .screws import (
    ChainScrews,
    Screw,
    chain_screws,
    complement,
    describe_twist,
    describe_wrench,
    intersection,
    reciprocal,
    span,
)


@dataclass(frozen=True)
class Singularity:
    """One singularity check at a configuration.

    ``singular``: whether q is singular of this kind; ``measure``: its distance-like measure (0 at
    the singularity; see the module docstring); ``rank``/``generic_rank``: the order of the screw
    system here and at generic configurations; ``degenerate``: the degenerate screws (limb: the
    chain's reciprocal wrenches; constraint: the wrenches W_r and W_l share; actuation: the object
    twists left undriven with the actuators locked); ``inside_limits``: q within the joint limits;
    ``dependency``: for a limb singularity, the joint rates that give no motion (joint name →
    coefficient); ``info``: other numbers (e.g. the object's DOF, rank of G_p).
    """

    kind: str
    name: str
    singular: bool
    measure: float
    rank: int
    generic_rank: int
    degenerate: tuple[Screw, ...]
    inside_limits: bool
    dependency: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


def inside_limits(robot: Robot, q: np.ndarray, tol: float = 1e-12) -> bool:
    """q within the robot's position limits."""
    return bool(np.all(q >= robot.lower - tol) and np.all(q <= robot.upper + tol))


def _chain(cs: ChainScrews, which: str) -> tuple[int, ...]:
    if which not in ("a", "b"):
        raise ValueError(f"chain: expected 'a' (loop frame A's chain) or 'b', got {which!r}")
    return cs.chains.a if which == "a" else cs.chains.b


def _generic(robot: Robot, samples: int = 4, seed: int = 0, rtol: float = RTOL) -> dict[str, int]:
    """Generic orders (largest over random q inside the limits) of T_a, T_b and of W_a ∩ W_b."""
    rng = np.random.default_rng(seed)
    out = {"T_a": 0, "T_b": 0, "W_ab": 6}
    for _ in range(samples):
        cs = chain_screws(robot, robot.random_configuration(rng, 0.05), rtol, close=False)
        out["T_a"] = max(out["T_a"], cs.T_a.shape[1])
        out["T_b"] = max(out["T_b"], cs.T_b.shape[1])
        shared = cs.W_a.shape[1] + cs.W_b.shape[1] - cs.W_c.shape[1]
        out["W_ab"] = min(out["W_ab"], shared)
    return out


def _names(robot: Robot, joints: Sequence[int]) -> str:
    n = robot.joint_names
    return f"{n[joints[0]]}..{n[joints[-1]]}" if joints else "-"


# -- limb singularities (001 §5.1) ------------------------------------------------------------------
def limb_singularity(
    robot: Robot,
    q: np.ndarray,
    chain: str = "a",
    rtol: float = RTOL,
    generic_rank: int | None = None,
    screws: ChainScrews | None = None,
    close: bool = True,
) -> Singularity:
    """Whether chain ``chain`` ("a": to loop frame A, the NAO's right arm; "b": the left arm) is at a
    limb singularity at ``q``: its twist system (its Jacobian, eq. 33-34 of 001) below its generic
    rank. ``degenerate`` lists the chain's reciprocal wrenches there (the generic ζ₀ᵢ and the
    singularity's ζ₀ₛ of §5.2.1), ``dependency`` the joint rates that move nothing. ``close=False``
    takes q as it is (the arms' twists do not depend on the grasp)."""
    cs = screws if screws is not None else chain_screws(robot, q, rtol, close=close)
    joints = _chain(cs, chain)
    T = cs.twists[:, list(joints)]
    r_gen = generic_rank if generic_rank is not None else _generic(robot, rtol=rtol)[f"T_{chain}"]
    _, sv, Vt = np.linalg.svd(T, full_matrices=True)
    sv_full = np.zeros(max(T.shape[1], 1))
    sv_full[: sv.size] = sv
    measure = float(sv_full[r_gen - 1]) if 0 < r_gen <= sv_full.size else 0.0
    r = int(np.sum(sv > rtol * max(1.0, float(sv_full[0]))))
    singular = r < r_gen
    degenerate: tuple[Screw, ...] = ()
    dependency: dict[str, float] = {}
    if singular:
        W = reciprocal(T, rtol)
        degenerate = tuple(describe_wrench(W[:, j], rtol) for j in range(W.shape[1]))
        v = Vt[-1] / np.max(np.abs(Vt[-1]))
        names = cs.robot.joint_names
        dependency = {names[j]: float(c) for j, c in zip(joints, v, strict=True) if abs(c) > 1e-9}
    return Singularity(
        kind="limb",
        name=f"chain {chain.upper()} ({_names(cs.robot, joints)})",
        singular=singular,
        measure=measure,
        rank=r,
        generic_rank=r_gen,
        degenerate=degenerate,
        inside_limits=inside_limits(cs.robot, cs.q),
        dependency=dependency,
    )


# -- constraint singularities (001 §5.2.1) ---------------------------------------------------------
def constraint_singularity(
    robot: Robot,
    q: np.ndarray,
    rtol: float = RTOL,
    generic_shared: int | None = None,
    screws: ChainScrews | None = None,
) -> Singularity:
    """Whether W_r and W_l (each chain's reciprocal wrench system, eq. 31) share a wrench, so that
    W^c = W_r ⊕ W_l (eq. 32) is not a direct sum: for the NAO, ζ₀₁ and ζ₀₂ collinear, which needs
    both S-joint centres on the common shoulder axis s₁ = s₆ (eq. 35); both arms are then at a limb
    singularity too and the object keeps 3 DOF (§5.2.1). ``degenerate`` are the shared wrenches;
    ``info["object_dof"]`` the object's DOF at q."""
    cs = screws if screws is not None else chain_screws(robot, q, rtol)
    g = generic_shared if generic_shared is not None else _generic(robot, rtol=rtol)["W_ab"]
    a, b = cs.W_a.shape[1], cs.W_b.shape[1]
    shared = a + b - cs.W_c.shape[1]
    M = np.hstack((cs.W_a, cs.W_b))
    measure = 1.0
    if M.shape[1] - g >= 1:
        sv = np.linalg.svd(M, compute_uv=False)
        sv_full = np.zeros(M.shape[1])
        sv_full[: sv.size] = sv
        measure = float(sv_full[M.shape[1] - g - 1])  # the smallest generically non-zero one
    singular = shared > g
    degenerate: tuple[Screw, ...] = ()
    if singular:
        common = intersection(cs.W_a, cs.W_b, rtol)
        degenerate = tuple(describe_wrench(common[:, j], rtol) for j in range(common.shape[1]))
    return Singularity(
        kind="constraint",
        name="W^c = W_r ⊕ W_l",
        singular=singular,
        measure=measure,
        rank=cs.W_c.shape[1],
        generic_rank=cs.W_c.shape[1] - shared + g,
        degenerate=degenerate,
        inside_limits=inside_limits(cs.robot, cs.q),
        info={"object_dof": cs.T_obj.shape[1], "dim_W_r": a, "dim_W_l": b, "shared": shared},
    )


# -- actuation singularities (001 §5.2.2) ----------------------------------------------------------
def actuation_wrench(cs: ChainScrews, joint: int, rtol: float = RTOL) -> np.ndarray | None:
    """ζᵃ of actuated joint ``joint`` (q index), eq. (36) of 001: reciprocal to every twist of its
    chain but its own, and not in W_i. The representative is tᵢ projected on the wrenches reciprocal
    to the other twists (unit norm; orthogonal to W_i, positive power on tᵢ); None when tᵢ depends
    on the other twists (a redundant or singular chain: locking joint i transmits nothing)."""
    if joint in cs.chains.a:
        chain = cs.chains.a
    elif joint in cs.chains.b:
        chain = cs.chains.b
    else:
        return None
    N = reciprocal(cs.twists[:, [j for j in chain if j != joint]], rtol)
    t = cs.twists[:, joint]
    z = N @ (N.T @ t)
    n = float(np.linalg.norm(z))
    return None if n <= math.sqrt(rtol) * max(1.0, float(np.linalg.norm(t))) else z / n


@dataclass(frozen=True)
class ActuationSystems:
    """W^c, W^a and W = W^c ⊕ W^a (eq. 36-37 of 001) for an actuation scheme at a configuration, as
    orthonormal bases; ``zeta`` the actuation wrench of each actuated joint (None if it has none);
    ``passive`` the passive joints of chain A and of chain B."""

    W_c: np.ndarray
    W_a: np.ndarray
    W: np.ndarray
    zeta: dict[int, np.ndarray | None]
    passive: tuple[tuple[int, ...], tuple[int, ...]]


def actuation_systems(
    cs: ChainScrews, actuated: Sequence[int], rtol: float = RTOL
) -> ActuationSystems:
    """The wrench systems of eq. (36-37) for the actuated joints ``actuated`` (q indices).

    W^a of chain k is the part orthogonal to W_k of the wrenches reciprocal to k's passive twists:
    span{ζᵃᵢ} for a non-redundant arm (each ζᵃᵢ lies there), and still defined for a redundant one.
    """
    act = set(actuated)
    parts, passive = [], []
    for chain, W_k in ((cs.chains.a, cs.W_a), (cs.chains.b, cs.W_b)):
        P = tuple(j for j in chain if j not in act)
        passive.append(P)
        parts.append(complement(W_k, reciprocal(cs.twists[:, list(P)], rtol), rtol))
    W_a = span(*parts, rtol=rtol)
    zeta = {j: actuation_wrench(cs, j, rtol) for j in actuated}
    return ActuationSystems(
        cs.W_c, W_a, span(cs.W_c, W_a, rtol=rtol), zeta, (passive[0], passive[1])
    )


def actuation_singularity(
    robot: Robot,
    q: np.ndarray,
    scheme: Sequence[str | int],
    rtol: float = RTOL,
    screws: ChainScrews | None = None,
    constraint: Singularity | None = None,
) -> Singularity:
    """Whether q is an actuation singularity of ``scheme`` (actuated joints by name, 1-based number
    or "q7"): W = W^c ⊕ W^a (eq. 37) has rank < 6 while W^c is not degenerate (§5.2.2).

    ``degenerate`` are the twists reciprocal to W: what the object can still do with the actuators
    locked (every wrench of W meets the axis of such a rotation). ``info`` has the ranks of W^c, W^a
    and W, and the rank and σ_min of G_p (eq. 11 of 000, by :class:`~qpctrl.kinematics.ClosedChain`
    at the same configuration): rank W = 6 ⇔ G_p invertible, away from limb singularities.
    """
    cs = screws if screws is not None else chain_screws(robot, q, rtol)
    act = cs.robot.joint_indices(scheme, "scheme")
    sysw = actuation_systems(cs, act, rtol)
    M = np.hstack((sysw.W_c, sysw.W_a))
    sv_full = np.zeros(max(6, M.shape[1]))
    if M.shape[1]:
        sv = np.linalg.svd(M, compute_uv=False)
        sv_full[: sv.size] = sv
    con = (
        constraint if constraint is not None else constraint_singularity(robot, q, rtol, screws=cs)
    )
    undriven = reciprocal(sysw.W, rtol)
    chain = ClosedChain(cs.robot, Partition.from_names(cs.robot, [i + 1 for i in act]))
    chain.update(cs.q)
    G_p = chain.blocks().G_p
    svg = np.linalg.svd(G_p, compute_uv=False)
    rank_W = sysw.W.shape[1]
    return Singularity(
        kind="actuation",
        name="q_a = [" + " ".join(f"q{i + 1}" for i in act) + "]",
        singular=rank_W < 6 and not con.singular,
        measure=float(sv_full[5]),
        rank=rank_W,
        generic_rank=6,
        degenerate=tuple(describe_twist(undriven[:, j], rtol) for j in range(undriven.shape[1])),
        inside_limits=inside_limits(cs.robot, cs.q),
        info={
            "actuated": [cs.robot.joint_names[i] for i in act],
            "rank_W_c": sysw.W_c.shape[1],
            "rank_W_a": sysw.W_a.shape[1],
            "rank_W": rank_W,
            "rank_G_p": rank(G_p, rtol),
            "sigma_min_G_p": float(svg[-1]),
            "constraint_singular": con.singular,
        },
    )


@dataclass(frozen=True)
class Singularities:
    """The three checks at one configuration: ``limb`` per chain ("a", "b"), ``constraint``, and
    ``actuation`` for a scheme (None without one)."""

    limb: dict[str, Singularity]
    constraint: Singularity
    actuation: Singularity | None
    q: np.ndarray
    __json_extra__ = ("any",)

    @property
    def any(self) -> bool:
        found = [s.singular for s in self.limb.values()] + [self.constraint.singular]
        return any(found) or bool(self.actuation and self.actuation.singular)


def singularities(
    robot: Robot,
    q: np.ndarray | None = None,
    scheme: Sequence[str | int] | None = None,
    rtol: float = RTOL,
) -> Singularities:
    """Limb (per chain), constraint and (for ``scheme``) actuation singularity checks at ``q``
    (default: the grasp configuration), each a :class:`Singularity`."""
    cs = chain_screws(robot, robot.q_grasp if q is None else q, rtol)
    g = _generic(robot, rtol=rtol)
    limb = {c: limb_singularity(robot, cs.q, c, rtol, g[f"T_{c}"], cs) for c in ("a", "b")}
    con = constraint_singularity(robot, cs.q, rtol, g["W_ab"], cs)
    act = None if scheme is None else actuation_singularity(robot, cs.q, scheme, rtol, cs, con)
    return Singularities(limb, con, act, cs.q.copy())
