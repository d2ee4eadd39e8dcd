"""Singularities of the closed chain and admissibility of actuation schemes (001 §5).

Three kinds (001 §5, Amine et al. 2011), each measured at a configuration q in the screw systems of
:mod:`qpctrl.screws` (Plücker coordinates about the origin of frame 0, lengths in metres):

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
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

import numpy as np

from qpctrl.analysis import closed_samples
from qpctrl.closed_chain import ClosedChain, Partition
from qpctrl.models import Robot
from qpctrl.screws import (
    RTOL,
    ChainScrews,
    JointAxis,
    Screw,
    chain_screws,
    complement,
    describe_twist,
    describe_wrench,
    intersection,
    joint_axes,
    line_distance,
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

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "name": self.name,
            "singular": self.singular,
            "measure": self.measure,
            "rank": self.rank,
            "generic_rank": self.generic_rank,
            "degenerate": [s.to_dict() for s in self.degenerate],
            "inside_limits": self.inside_limits,
            "dependency": dict(self.dependency),
            "info": dict(self.info),
        }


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
) -> Singularity:
    """Whether chain ``chain`` ("a": to loop frame A, the NAO's right arm; "b": the left arm) is at a
    limb singularity at ``q``: its twist system (its Jacobian, eq. 33-34 of 001) below its generic
    rank. ``degenerate`` lists the chain's reciprocal wrenches there (the generic ζ₀ᵢ and the
    singularity's ζ₀ₛ of §5.2.1), ``dependency`` the joint rates that move nothing."""
    cs = screws if screws is not None else chain_screws(robot, q, rtol)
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
def _joint_index(robot: Robot, key: str | int) -> int:
    """q index from a joint name, a 1-based number (7) or "q7"."""
    if isinstance(key, (int, np.integer)):
        k = int(key)
        if not 1 <= k <= robot.nq:
            raise ValueError(f"scheme: joint number {k} out of range 1..{robot.nq}")
        return k - 1
    if key.startswith("q") and key[1:].isdigit():
        return _joint_index(robot, int(key[1:]))
    return robot.joint_index(key)


def scheme_indices(robot: Robot, scheme: Sequence[str | int]) -> tuple[int, ...]:
    """The actuated joints' q indices (sorted) from names, 1-based numbers or "q7" labels."""
    keys = list(scheme)
    idx = sorted({_joint_index(robot, k) for k in keys})
    if len(idx) != len(keys):
        raise ValueError(f"scheme: repeated joints in {keys!r}")
    return tuple(idx)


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
    and W, and the rank and σ_min of G_p (eq. 11 of 000, by :class:`~qpctrl.closed_chain.ClosedChain`
    at the same configuration): rank W = 6 ⇔ G_p invertible, away from limb singularities.
    """
    cs = screws if screws is not None else chain_screws(robot, q, rtol)
    act = scheme_indices(cs.robot, scheme)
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
            "rank_G_p": int(np.sum(svg > rtol * max(1.0, float(svg[0])))),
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

    @property
    def any(self) -> bool:
        found = [s.singular for s in self.limb.values()] + [self.constraint.singular]
        return any(found) or bool(self.actuation and self.actuation.singular)

    def to_dict(self) -> dict[str, Any]:
        return {
            "q": [float(x) for x in self.q],
            "limb": {k: v.to_dict() for k, v in self.limb.items()},
            "constraint": self.constraint.to_dict(),
            "actuation": None if self.actuation is None else self.actuation.to_dict(),
            "any": self.any,
        }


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


# -- the NAO's singular loci, derived --------------------------------------------------------------
@dataclass(frozen=True)
class Locus:
    """A singular set ``joint = value`` (whatever the other joints), in the robot's own convention.

    ``theta`` is the same position as the MDH θ (value + Table 1's θ offset); ``inside_limits``
    whether the value is within the joint's limits; ``margin`` how far outside them (rad; negative
    inside: minus the distance to the nearer limit).
    """

    kind: str
    joint: str
    value: float
    theta: float
    condition: str
    lower: float
    upper: float
    inside_limits: bool
    margin: float

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "joint": self.joint, "value": self.value,
                "value_deg": math.degrees(self.value), "theta": self.theta,
                "theta_deg": math.degrees(self.theta), "condition": self.condition,
                "lower": self.lower, "upper": self.upper, "inside_limits": self.inside_limits,
                "margin": self.margin, "margin_deg": math.degrees(self.margin)}  # fmt: skip


def _wrap(a: float) -> float:
    """Angle in [−π, π)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def _margin(value: float, lower: float, upper: float) -> float:
    return max(lower - value, value - upper)


def nao_limb_loci(robot: Robot) -> list[Locus]:
    """The limb singularities of the NAO arms (001 Table 2) in the robot's own joint convention.

    J_r at the S-joint centre E (eq. 34) is [s₁ s₂ s₃ s₄ s₅; s₁×r₁ s₂×r₂ 0 0 0], block triangular: it
    loses rank iff [s₃ s₄ s₅] does or [s₁×r₁ s₂×r₂] does (s₁ ⊥ s₂, and E is never on s₂):

    - s₃ ∥ s₅ (Table 2, row 3): ElbowRoll = 0 or π (the forearm along the upper arm; θ₄ has no
      offset);
    - E on the shoulder axis s₁ (row 6; it also covers s₁×r₁ ∥ s₂×r₂): E − U = R_y(pitch) R_z(roll)
      (r₃, ∓d₃, 0) (− for the right arm) is along y iff r₃ cos(roll) ± d₃ sin(roll) = 0, so
      RShoulderRoll = atan(−r₃/d₃) (mod π) and LShoulderRoll = atan(r₃/d₃) (mod π): 001's eq. (35),
      which holds in the robot's convention; in Table 1's θ₂ = roll + π/2 it reads atan(d₃/r₃).
    """
    from qpctrl.models import nao

    r3, d3 = nao.UPPER_ARM_LENGTH, nao.ELBOW_OFFSET_Y
    offsets = {row.name: row.theta for row in robot.table.rows} if robot.table else {}
    elbow = "s3 ∥ s5: the forearm along the upper arm (001 Table 2, row 3)"
    shoulder = "the S-joint centre on the shoulder axis s1 (001 Table 2, row 6; eq. 35)"
    out: list[Locus] = []
    for side, sign in (("R", -1.0), ("L", 1.0)):
        roll = math.atan(sign * r3 / d3)
        cases = [("ElbowRoll", 0.0, elbow), ("ElbowRoll", -math.pi, elbow),
                 ("ShoulderRoll", roll, shoulder), ("ShoulderRoll", _wrap(roll + math.pi), shoulder)]  # fmt: skip
        for short, value, condition in cases:
            name = side + short
            i = robot.joint_index(name)
            lo, hi = float(robot.lower[i]), float(robot.upper[i])
            margin = _margin(value, lo, hi)
            if short == "ElbowRoll" and value != 0.0:
                margin = min(margin, _margin(math.pi, lo, hi))
            out.append(Locus("limb", name, value, _wrap(value + offsets.get(name, 0.0)), condition, lo, hi,
                             margin <= 0.0, margin))  # fmt: skip
    return out


def nao_constraint_locus(robot: Robot) -> dict[str, Any]:
    """The NAO's constraint singularity (eq. 35 of 001): both S-joint centres on the common shoulder
    axis s₁ = s₆, i.e. RShoulderRoll and LShoulderRoll both on their limb loci of
    :func:`nao_limb_loci`, whatever the other joints; inside the limits only if both are."""
    loci = nao_limb_loci(robot)
    rs = [x for x in loci if x.joint == "RShoulderRoll"]
    ls = [x for x in loci if x.joint == "LShoulderRoll"]
    return {
        "kind": "constraint",
        "condition": "both S-joint centres on the shoulder axis s1 = s6 (001 eq. 35)",
        "RShoulderRoll": [x.value for x in rs],
        "LShoulderRoll": [x.value for x in ls],
        "RShoulderRoll_deg": [math.degrees(x.value) for x in rs],
        "LShoulderRoll_deg": [math.degrees(x.value) for x in ls],
        "inside_limits": any(x.inside_limits for x in rs) and any(x.inside_limits for x in ls),
        "margin": max(min(x.margin for x in rs), min(x.margin for x in ls)),
    }


def concurrency_point(axes: Sequence[JointAxis]) -> tuple[np.ndarray, float]:
    """The point nearest (least squares) to the lines of ``axes``, and its largest distance to them."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    projectors = [np.eye(3) - np.outer(ax.direction, ax.direction) for ax in axes]
    for P, ax in zip(projectors, axes, strict=True):
        A += P
        b += P @ ax.point
    p = np.linalg.lstsq(A, b, rcond=None)[0]
    worst = max(
        float(np.linalg.norm(P @ (p - ax.point))) for P, ax in zip(projectors, axes, strict=True)
    )
    return p, worst


def nao_points(robot: Robot, q: np.ndarray) -> dict[str, np.ndarray]:
    """The NAO's U-joint centres ``U_r``, ``U_l`` (axes 1-2, 6-7) and S-joint centres ``A``, ``B``
    (axes 3-4-5, 8-9-10) at q, from the joint axes."""
    ax = joint_axes(robot, q)
    return {
        "U_r": concurrency_point(ax[0:2])[0],
        "A": concurrency_point(ax[2:5])[0],
        "U_l": concurrency_point(ax[5:7])[0],
        "B": concurrency_point(ax[7:10])[0],
    }


def nao_1237_conditions(robot: Robot, q: np.ndarray) -> dict[str, float]:
    """Signed distances (m) whose zeros are the actuation singularities of q_a = [q1 q2 q3 q7].

    Its passive joints are q4 q5 (right) and q6 q8 q9 q10 (left). W degenerates iff their twists share
    one: a rotation about a line ℓ through A in the plane Π₄₅ of s₄, s₅ that is also a twist of
    {s₆, the rotations about B}, i.e. ℓ passes through B or lies in the plane of s₆ and B. So:

    - ``B_in_Pi45``: B in Π₄₅ (ℓ = AB; all six wrenches meet AB). 001's "the line ζᵃ₀₃ = Π₁₂ ∩ Π₄₅
      contains B" is a special case (``B_on_zeta3`` = 0: B in Π₄₅ and in Π₁₂, ``B_in_Pi12`` = 0);
    - ``A_in_plane_s6_B``: A in the plane of the shoulder axis s₆ (= s₁) and B (ℓ = Π₄₅ ∩ that plane;
      then ζᵃ₂ and ζᵃ₇ can be taken collinear along AB, 001's last example). Every mirror-symmetric
      posture satisfies it (a plane through the y-parallel shoulder axis is mirror-invariant), the
      default grasp posture among them.

    ``A_in_Pi12`` is 001's other case, "ζᵃ₀₃ contains A": A − U_r ⊥ s₂ always, so A ∈ Π₁₂ only with A
    on s₁, the limb singularity of Table 2 row 6, not an actuation singularity of its own.
    """
    ax = joint_axes(robot, q)
    pts = nao_points(robot, q)
    A, B, U_r, U_l = pts["A"], pts["B"], pts["U_r"], pts["U_l"]

    def normal(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        n = np.cross(u, v)
        return np.asarray(n / np.linalg.norm(n))

    n45 = normal(ax[3].direction, ax[4].direction)
    n12 = normal(ax[0].direction, ax[1].direction)
    n6 = normal(ax[5].direction, B - U_l)
    d = np.cross(n12, n45)
    nd = float(np.linalg.norm(d))
    on_zeta3 = math.inf
    if nd > 1e-12:  # the line Π12 ∩ Π45
        d /= nd
        p = np.linalg.solve(np.vstack((n12, n45, d)), np.array([n12 @ U_r, n45 @ A, 0.0]))
        on_zeta3 = float(np.linalg.norm(np.cross(B - p, d)))
    return {
        "B_in_Pi45": float((B - A) @ n45),
        "B_in_Pi12": float((B - U_r) @ n12),
        "A_in_plane_s6_B": float((A - U_l) @ n6),
        "B_on_zeta3": on_zeta3,
        "A_in_Pi12": float((A - U_r) @ n12),
    }


# -- actuation schemes (001 §5.2.2) -----------------------------------------------------------------
@dataclass(frozen=True)
class SchemeClass:
    """One actuation scheme over the samples.

    ``admissible`` when G_p is invertible and rank W = 6 at a generic sample (the largest ranks
    seen); the generic ranks of G_p, W, W^c and W^a, W's rank at each sample, whether rank W = 6 ⇔
    G_p invertible held at every sample (``agree``), and for an inadmissible scheme its
    ``category`` and ``reason``.
    """

    actuated: tuple[int, ...]
    names: tuple[str, ...]
    admissible: bool
    rank_G_p: int
    size_G_p: int
    rank_W: int
    rank_W_c: int
    rank_W_a: int
    ranks_W: tuple[int, ...]
    agree: bool
    category: str
    reason: str

    @property
    def label(self) -> str:
        return "[" + " ".join(f"q{i + 1}" for i in self.actuated) + "]"

    def to_dict(self) -> dict[str, Any]:
        return {"actuated": [i + 1 for i in self.actuated], "label": self.label,
                "names": list(self.names), "admissible": self.admissible,
                "rank_G_p": self.rank_G_p, "size_G_p": self.size_G_p, "rank_W": self.rank_W,
                "rank_W_c": self.rank_W_c, "rank_W_a": self.rank_W_a, "ranks_W": list(self.ranks_W),
                "agree": self.agree, "category": self.category, "reason": self.reason}  # fmt: skip


@dataclass(frozen=True)
class SchemeTable:
    """Every choice of ``n_actuated`` actuated joints, classified (:func:`actuation_schemes`)."""

    model: str
    n_actuated: int
    samples: int
    seed: int
    schemes: tuple[SchemeClass, ...]

    @property
    def counts(self) -> dict[str, int]:
        """``total``, ``admissible``, ``inadmissible`` and the number in each category."""
        out = {"total": len(self.schemes), "admissible": sum(s.admissible for s in self.schemes)}
        out["inadmissible"] = out["total"] - out["admissible"]
        cats = Counter(s.category for s in self.schemes if not s.admissible)
        out.update(sorted(cats.items()))
        return out

    def find(self, scheme: Sequence[int]) -> SchemeClass:
        """The entry of a scheme given by 1-based joint numbers, e.g. ``[1, 2, 3, 7]``."""
        key = tuple(sorted(int(k) - 1 for k in scheme))
        for s in self.schemes:
            if s.actuated == key:
                return s
        raise KeyError(f"scheme {list(scheme)} is not in the table of {self.model!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, "n_actuated": self.n_actuated, "samples": self.samples,
                "seed": self.seed, "counts": self.counts,
                "schemes": [s.to_dict() for s in self.schemes]}  # fmt: skip


def _batched(M: np.ndarray, rtol: float) -> tuple[np.ndarray, np.ndarray]:
    """Ranks and left singular vectors of a stack of matrices."""
    U, sv, _ = np.linalg.svd(M, full_matrices=True)
    return np.sum(sv > rtol * np.maximum(1.0, sv[:, :1]), axis=1), U


def _pad(B: np.ndarray, width: int) -> np.ndarray:
    out = np.zeros((B.shape[0], width))
    out[:, : B.shape[1]] = B
    return out


def _collinear(a: JointAxis, b: JointAxis, tol: float) -> bool:
    return (
        not a.prismatic
        and not b.prismatic
        and float(np.linalg.norm(np.cross(a.direction, b.direction))) <= tol
        and line_distance(a.point, a.direction, b.point, b.direction) <= tol
    )


def _reason(
    names: list[str],
    axes: list[JointAxis],
    undriven: np.ndarray,
    passive: tuple[tuple[int, ...], tuple[int, ...]],
    rtol: float,
    tol: float = 1e-7,
) -> tuple[str, str]:
    """Category and text for the undriven twists (reciprocal to W) of an inadmissible scheme.

    In order: pairs of coaxial passive joints, one from each chain, whose common rotation spans the
    undriven twists; a rotation about a line through a point where passive axes of chain A meet and
    one where passive axes of chain B meet (the [q1 q2 q6 q7] case: A and B, the S-joint centres);
    otherwise the shared twist itself.
    """
    pairs = [(i, j) for i in passive[0] for j in passive[1] if _collinear(axes[i], axes[j], tol)]
    if pairs:
        C = span(np.column_stack([axes[i].twist for i, _ in pairs]), rtol=rtol)
        if C.shape[1] >= undriven.shape[1]:
            text = "; ".join(f"passive q{i + 1} ({names[i]}) and q{j + 1} ({names[j]}) are coaxial"
                             for i, j in pairs)  # fmt: skip
            return "coaxial passive joints", (
                f"{text}: the rotation about the common axis is undriven (every wrench of W meets "
                "that line, so W is not a 6-system)"
            )
    t = describe_twist(undriven[:, 0], rtol)
    lab = [" ".join(f"q{i + 1}" for i in P) for P in passive]
    if t.kind == "rotation":
        p, s = t.line()
        centres: list[tuple[int, ...]] = []
        for P in passive:
            for size in range(len(P), 1, -1):
                hit = next(
                    (g for g in combinations(P, size)
                     if (c := concurrency_point([axes[i] for i in g]))[1] <= tol
                     and line_distance(c[0], s, p, s) <= tol),
                    None,
                )  # fmt: skip
                if hit:
                    centres.append(hit)
                    break
        if len(centres) == 2:
            g0, g1 = (" ".join(f"q{i + 1}" for i in g) for g in centres)
            nao = (
                " (the NAO's S-joint centres A and B)"
                if (g0, g1) == ("q3 q4 q5", "q8 q9 q10")
                else ""
            )
            return "line through two joint centres", (
                f"every wrench of W meets the line through the common point of passive {g0} and "
                f"that of passive {g1}{nao}: the rotation about it is undriven, rank W = "
                f"{6 - undriven.shape[1]} at every sample"
            )
        return "shared passive twist", (
            f"the passive joints {lab[0]} and {lab[1]} share the rotation about the line through "
            f"{np.round(p, 4).tolist()} along {np.round(s, 4).tolist()}"
        )
    what = "a translation" if t.kind == "translation" else f"a screw of pitch {t.pitch:.3g} m"
    return "shared passive twist", f"the passive joints {lab[0]} and {lab[1]} share {what}"


def actuation_schemes(
    robot: Robot,
    samples: int = 5,
    seed: int = 0,
    n_actuated: int | None = None,
    rtol: float = RTOL,
) -> SchemeTable:
    """Classify every choice of ``n_actuated`` actuated joints (default: nq − the loop's equations, so
    that G_p is square: C(10, 4) = 210 for the NAO) at ``samples`` random closed configurations
    (:func:`qpctrl.analysis.closed_samples`).

    Per sample and scheme: the rank of G_p (J_c's passive columns, eq. 8 and 11 of 000) and of W^c,
    W^a and W = W^c ⊕ W^a (eq. 36-37 of 001), built from the wrenches reciprocal to each chain's
    passive twists (vectorised over the schemes). An inadmissible scheme gets its reason from the
    undriven twists (reciprocal to W): coaxial passive joints, or a line through two joint centres
    met by every wrench, or dependent passive twists in one chain.
    """
    m = len(robot.loop_rows)
    n_act = robot.nq - m if n_actuated is None else n_actuated
    if not 0 <= n_act <= robot.nq:
        raise ValueError(f"n_actuated: expected 0..{robot.nq}, got {n_act}")
    closed = closed_samples(robot, samples, seed)
    schemes = list(combinations(range(robot.nq), n_act))
    n = len(schemes)
    ranks = {k: np.zeros((samples, n), dtype=int) for k in ("G_p", "W", "W_a")}
    rank_Wc = np.zeros(samples, dtype=int)
    dependent = np.ones(n, dtype=bool)  # passive twists of one chain dependent at every sample
    undriven: list[list[np.ndarray | None]] = []
    axes_per: list[list[JointAxis]] = []
    split: list[tuple[tuple[int, ...], tuple[int, ...]]] = []
    for s, chain in enumerate(closed):
        cs = chain_screws(chain.robot, chain.robot.q_grasp, rtol)
        axes_per.append(joint_axes(cs.robot, cs.q))
        rank_Wc[s] = cs.W_c.shape[1]
        cache: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}
        Wm, Wam = np.zeros((n, 6, 12)), np.zeros((n, 6, 12))
        Gp = np.zeros((n, m, m))
        J_c = chain.J_c
        for k, act in enumerate(schemes):
            sa = set(act)
            P = [tuple(j for j in ch if j not in sa) for ch in (cs.chains.a, cs.chains.b)]
            if s == 0:
                split.append((P[0], P[1]))
            blocks = []
            for Pk, W_k in zip(P, (cs.W_a, cs.W_b), strict=True):
                if Pk not in cache:
                    R = reciprocal(cs.twists[:, list(Pk)], rtol)
                    cache[Pk] = (R, complement(W_k, R, rtol))
                blocks.append(cache[Pk])
            Wm[k] = np.hstack((_pad(blocks[0][0], 6), _pad(blocks[1][0], 6)))
            Wam[k] = np.hstack((_pad(blocks[0][1], 6), _pad(blocks[1][1], 6)))
            dependent[k] &= any(6 - blocks[i][0].shape[1] < len(P[i]) for i in (0, 1))
            passive = [j for j in range(robot.nq) if j not in sa]
            if len(passive) == m:
                Gp[k] = J_c[:, passive]
        rW, UW = _batched(Wm, rtol)
        ranks["W"][s], ranks["W_a"][s] = rW, _batched(Wam, rtol)[0]
        ranks["G_p"][s] = _batched(Gp, rtol)[0] if m else 0
        undriven.append([UW[k][:, rW[k] :] if rW[k] < 6 else None for k in range(n)])
    names = robot.joint_names
    out = []
    for k, act in enumerate(schemes):
        gen_W, gen_G = int(ranks["W"][:, k].max()), int(ranks["G_p"][:, k].max())
        admissible = gen_W == 6 and gen_G == m
        category, reason = "admissible", ""
        if not admissible and dependent[k]:
            category = "dependent passive joints"
            reason = "the passive twists of one chain are dependent at every configuration"
        elif not admissible:
            found = Counter(
                _reason(names, axes_per[s], u, split[k], rtol)
                for s in range(samples)
                if (u := undriven[s][k]) is not None
            )
            if found:
                (category, reason), _ = found.most_common(1)[0]
            else:
                category = "G_p singular, W full"
                reason = f"rank W = 6 but G_p has rank {gen_G} of {m}"
        out.append(
            SchemeClass(
                actuated=act,
                names=tuple(names[i] for i in act),
                admissible=admissible,
                rank_G_p=gen_G,
                size_G_p=m,
                rank_W=gen_W,
                rank_W_c=int(rank_Wc.max()),
                rank_W_a=int(ranks["W_a"][:, k].max()),
                ranks_W=tuple(int(x) for x in ranks["W"][:, k]),
                agree=bool(np.all((ranks["W"][:, k] == 6) == (ranks["G_p"][:, k] == m))),
                category=category,
                reason=reason,
            )
        )
    return SchemeTable(robot.name, n_act, samples, seed, tuple(out))
