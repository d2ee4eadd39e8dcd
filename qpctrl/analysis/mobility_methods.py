"""Mobility four ways (001 §4) and the object's motion mode (001 §4.4.2).

Chebychev-Grübler-Kutzbach (eq. 14-15), the rank of J_c over random closed configurations (eq.
16-18 of 001, eq. 15-16 of 000), Gogu's method from the two arms' operational spaces (eq. 19) and
screw theory (eq. 24-32), each a result record of its own; :func:`mobility` gives the four side by
side. With a trunk (TALOS's torso: joints that move both arms) the counts are l = l_a + l_b + l_c +
l_o (the trunk's l_c and the joints on neither chain, l_o) and n = l_c + l_o + dim(T^a ∩ T^b) +
(l_a − dim T^a) + (l_b − dim T^b): the trunk moves the object (its DOF is dim(T^c + T^a ∩ T^b)), it
is not an internal motion.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from qpctrl.kinematics import closed_samples, loop_chains
from qpctrl.linalg import RTOL, rank
from qpctrl.models import Robot

from .screws import (
    Screw,
    chain_screws,
    closed_configuration,
    describe_twist,
    describe_wrench,
    intersection,
    joint_twists,
    line_intersection,
    line_relation,
    principal_twists,
    rotation,
)


@dataclass(frozen=True)
class CGKMobility:
    """Chebychev-Grübler-Kutzbach, eq. (14-15) of 001: n = l − Σ_j c_j over the b independent loops,
    c_j the loop's independent constraint equations (6 for a spatial loop, 3 for a planar one: the
    robot's ``loop_rows``)."""

    model: str
    l: int  # noqa: E741  (the papers' symbol)
    loops: int
    constraints: tuple[int, ...]
    mobility: int
    method: str = "cgk"


def mobility_cgk(robot: Robot) -> CGKMobility:
    """n = l − Σ c_j (eq. 14): one loop of ``len(robot.loop_rows)`` constraints (10 − 6 = 4 for the
    NAO, eq. 15). CGK counts, it does not look at the geometry: it is wrong for overconstrained loops."""
    _ = robot.loop_frames  # an open chain has no loop: ValueError
    c = (len(robot.loop_rows),)
    return CGKMobility(robot.name, robot.nq, len(c), c, robot.nq - sum(c))


@dataclass(frozen=True)
class RankMobility:
    """n = l − rank(J_c) (eq. 15 of 000, eq. 16-18 of 001): ``l`` joints, ``generic_rank`` the
    largest rank of J_c over the random closed configurations (singular ones give less), ``ranks``
    each sample's rank."""

    model: str
    l: int  # noqa: E741
    generic_rank: int
    ranks: tuple[int, ...]
    mobility: int
    method: str = "rank"


def mobility_rank(
    robot: Robot, samples: int = 10, seed: int = 0, rtol: float = RTOL
) -> RankMobility:
    """The rank method at ``samples`` random closed configurations
    (:func:`~qpctrl.kinematics.closed_samples`)."""
    ranks = tuple(rank(chain.J_c, rtol) for chain in closed_samples(robot, samples, seed))
    generic = max(ranks)
    return RankMobility(robot.name, robot.nq, generic, ranks, robot.nq - generic)


@dataclass(frozen=True)
class GoguSample:
    """Gogu's formula at one configuration: dim E_1, dim E_2, dim(E_1 ∩ E_2) and n (eq. 19)."""

    dim_E: tuple[int, int]
    dim_intersection: int
    mobility: int


def gogu_at(robot: Robot, q: np.ndarray, rtol: float = RTOL) -> GoguSample:
    """Eq. (19) of 001 at ``q``: n = l − (dim E_1 + dim E_2) + dim(E_1 ∩ E_2).

    E_i is the operational space of chain i: the span of its joint twists at q (its instantaneous
    motions relative to the base). The closed loop's velocities are the pairs (q̇_1, q̇_2) with
    J_1 q̇_1 = J_2 q̇_2, so n = l − dim(E_1 + E_2) and dim(E_1 + E_2) = dim E_1 + dim E_2 −
    dim(E_1 ∩ E_2): eq. (19). The intersection is computed directly (:func:`intersection`), not
    through J_c. 001 eq. (20-22) picks five coordinate directions per arm by hand; here E_1 ∩ E_2 is
    the exact intersection at q (it is the object's twist system, seldom spanned by coordinate
    directions).
    """
    robot, q = closed_configuration(robot, q)
    chains = loop_chains(robot)
    T = joint_twists(robot, q)
    E1, E2 = T[:, list(chains.a)], T[:, list(chains.b)]
    d1, d2 = rank(E1, rtol), rank(E2, rtol)
    di = intersection(E1, E2, rtol).shape[1]
    return GoguSample((d1, d2), di, robot.nq - (d1 + d2) + di)


@dataclass(frozen=True)
class GoguMobility(GoguSample):
    """Gogu's method over random configurations: the generic sample's counts (the smallest n seen),
    and each sample's dim E_1, dim E_2, dim(E_1 ∩ E_2)."""

    model: str
    l: int  # noqa: E741
    samples: tuple[GoguSample, ...]
    method: str = "gogu"


def _sample_configurations(robot: Robot, samples: int, seed: int) -> list[tuple[Robot, np.ndarray]]:
    return [(c.robot, c.robot.q_grasp.copy()) for c in closed_samples(robot, samples, seed)]


def mobility_gogu(
    robot: Robot, samples: int = 10, seed: int = 0, rtol: float = RTOL
) -> GoguMobility:
    """Gogu's method (eq. 19-23 of 001) at the random closed configurations of
    :func:`qpctrl.analysis.closed_samples` (same seed, same configurations as the rank method)."""
    per = tuple(gogu_at(r, q, rtol) for r, q in _sample_configurations(robot, samples, seed))
    best = min(per, key=lambda s: s.mobility)
    return GoguMobility(**vars(best), model=robot.name, l=robot.nq, samples=per)


@dataclass(frozen=True)
class ScrewSample:
    """Screw theory at one configuration (001 §4.4.1): the orders of T^r, T^l (twist systems), W_r,
    W_l (their reciprocals), W^c and the object's twist system; ``object_dof`` = dim T_obj (with a
    trunk, T^c + T^r ∩ T^l); ``mobility`` = l_c + l_o + dim(T^r ∩ T^l) + Σ (l_i − dim T^i) (see the
    module docstring); ``internal`` = mobility − object_dof, the self-motions that leave the object
    still."""

    dim_T: tuple[int, int]
    dim_W: tuple[int, int]
    dim_W_c: int
    object_dof: int
    internal: int
    mobility: int


def screw_at(robot: Robot, q: np.ndarray, rtol: float = RTOL) -> ScrewSample:
    """eq. (27-32) of 001 at ``q``: W_i = reciprocal of T^i, W^c = W_r ⊕ W_l, T_obj = (W^c)^⊥."""
    cs = chain_screws(robot, q, rtol)
    dT = (cs.T_a.shape[1], cs.T_b.shape[1])
    dof = cs.T_obj.shape[1]
    ch = cs.chains
    relative = intersection(cs.T_a, cs.T_b, rtol).shape[1]  # T^r ∩ T^l = (W^c)^⊥
    n = len(ch.common) + len(ch.other) + relative + (len(ch.a) - dT[0]) + (len(ch.b) - dT[1])
    return ScrewSample(dT, (cs.W_a.shape[1], cs.W_b.shape[1]), cs.W_c.shape[1], dof, n - dof, n)


@dataclass(frozen=True)
class ScrewMobility(ScrewSample):
    """Screw theory over random configurations: the orders of the screw systems at a generic sample
    (the largest object DOF seen), the generic mobility (the smallest seen), each sample's."""

    model: str
    l: int  # noqa: E741
    samples: tuple[ScrewSample, ...]
    method: str = "screw"


def mobility_screw(
    robot: Robot, samples: int = 10, seed: int = 0, rtol: float = RTOL
) -> ScrewMobility:
    """Screw theory (eq. 24-32 of 001) at the configurations of :func:`mobility_gogu`."""
    per = tuple(screw_at(r, q, rtol) for r, q in _sample_configurations(robot, samples, seed))
    best = max(per, key=lambda s: (s.object_dof, -s.mobility))
    counts = {**vars(best), "mobility": min(s.mobility for s in per)}
    return ScrewMobility(**counts, model=robot.name, l=robot.nq, samples=per)


@dataclass(frozen=True)
class Mobility:
    """The four methods side by side (each has ``mobility``); ``agree`` when all four give one n,
    and ``mobility`` the rank method's n (the closed-loop velocity space's dimension)."""

    cgk: CGKMobility
    rank: RankMobility
    gogu: GoguMobility
    screw: ScrewMobility
    __json_extra__ = ("agree", "mobility")

    @property
    def agree(self) -> bool:
        return (
            len({self.cgk.mobility, self.rank.mobility, self.gogu.mobility, self.screw.mobility})
            == 1
        )

    @property
    def mobility(self) -> int:
        return self.rank.mobility


def mobility(robot: Robot, samples: int = 10, seed: int = 0, rtol: float = RTOL) -> Mobility:
    """Mobility four ways (001 §4.1-4.4) on the same random closed configurations."""
    return Mobility(
        mobility_cgk(robot),
        mobility_rank(robot, samples, seed, rtol),
        mobility_gogu(robot, samples, seed, rtol),
        mobility_screw(robot, samples, seed, rtol),
    )


# -- motion mode (001 §4.4.2) --------------------------------------------------------------------------
@dataclass(frozen=True)
class MotionMode:
    """The object's motion mode at a configuration (001 §4.4.2).

    ``mode``: ``"2T2R"``, ``"1T3R"``, …, from the principal screws of the object's twist system
    (``twists``: translations, then rotations/screws); ``"general"`` when a principal screw has a
    finite non-zero pitch. ``constraint_wrenches`` are ζ₀₁, ζ₀₂ when each chain's reciprocal system is
    one pure force, and ``relation`` how their lines lie (``"parallel"`` gives 2T2R, ``"intersecting"``
    1T3R, ``"skew"`` general; ``"n/a"`` when the chains do not each apply one force); ``centre`` the
    intersection point (the centre of the three rotations of 1T3R) when they meet.
    """

    mode: str
    dof: int
    relation: str
    twists: tuple[Screw, ...]
    constraint_wrenches: tuple[Screw, ...]
    centre: tuple[float, ...] | None = None
    counts: dict[str, int] = field(default_factory=dict)


def motion_mode(
    robot: Robot, q: np.ndarray | None = None, rtol: float = RTOL, tol: float = 1e-9
) -> MotionMode:
    """Motion mode of the held object at ``q`` (default: the grasp configuration).

    Each 5-DOF NAO arm's reciprocal is a 1-system, the pure force ζ₀ᵢ along the line through its U-joint
    centre (shoulder, axes 1-2) and S-joint centre (elbow, axes 3-4-5). Parallel forces → 2T2R,
    intersecting → 1T3R (three rotations about the meeting point and the translation normal to their
    plane), skew → general. ``tol`` (m, rad) decides parallel and intersecting lines.
    """
    qv = robot.q_grasp if q is None else robot.check_configuration(q)
    cs = chain_screws(robot, qv, rtol)
    basis = principal_twists(cs.T_obj, rtol)
    wrenches: tuple[Screw, ...] = ()
    relation, centre = "n/a", None
    if cs.W_a.shape[1] == 1 and cs.W_b.shape[1] == 1:
        wrenches = (describe_wrench(cs.W_a[:, 0], rtol), describe_wrench(cs.W_b[:, 0], rtol))
        if all(w.kind == "force" for w in wrenches):
            relation = line_relation(wrenches[0], wrenches[1], tol)
            if relation == "intersecting":
                centre = tuple(float(x) for x in line_intersection(*wrenches))
    twists = basis.all
    if centre is not None and basis.label == "1T3R":
        # the three rotations of 1T3R are about the meeting point: take those representatives
        c = np.array(centre)
        moved = []
        for t in twists:
            about = rotation(t.direction, c) if t.kind == "rotation" else None
            inside = about is not None and np.linalg.norm(cs.W_c.T @ about) <= 1e3 * rtol
            moved.append(describe_twist(about, rtol) if inside and about is not None else t)
        twists = tuple(moved)
    counts = Counter(s.kind for s in twists)
    return MotionMode(
        mode=basis.label,
        dof=cs.T_obj.shape[1],
        relation=relation,
        twists=twists,
        constraint_wrenches=wrenches,
        centre=centre,
        counts=dict(counts),
    )
