"""Actuation schemes: which joints may be actuated (000 §3.2 eq. 11, 001 §5.2.2), one record type.

A scheme (the actuated joints q_a; the others passive, and optionally some cut) can drive the closed
chain where G_p, J_c's passive columns (eq. 8 and 11 of 000), is invertible; in screw terms (001 eq.
36-37) where the wrench system W = W^c ⊕ W^a of the locked actuators is a 6-system. Both are
evaluated at random closed configurations (:func:`~qpctrl.kinematics.closed_samples`), so a scheme
is **admissible** when both have full rank at a generic sample (the largest ranks seen: actuation
singularities have measure zero). :func:`actuation_scheme` classifies one scheme and
:func:`actuation_schemes` every choice of nq − 6 actuated joints (210 for the NAO), with the same
record, :class:`ActuationScheme`; an inadmissible scheme gets its reason from the twists left
undriven. :func:`per_arm_schemes` classifies the schemes with as many actuators on each arm (001
§5.2.2's "one hundred" symmetric schemes: two per arm, C(5, 2)² = 100 on the NAO), and marks the
mirrored ones (the same joints of both arms: 10 of them).

With a trunk (joints that move both arms) each chain's twist system includes the trunk's joints: a
passive trunk joint moves both hands alike, the loop cannot see it, so G_p has a zero column and the
scheme is inadmissible; so is one that leaves a joint outside the loop passive.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations, product

import numpy as np

from qpctrl.kinematics import Partition, closed_samples, loop_chains
from qpctrl.linalg import RTOL
from qpctrl.models import Robot

from .loci import concurrency_point
from .screws import (
    JointAxis,
    chain_screws,
    complement,
    describe_twist,
    joint_axes,
    line_distance,
    reciprocal,
    span,
)


@dataclass(frozen=True)
class ActuationScheme:
    """One actuation scheme over the samples.

    ``actuated`` (q indices), ``names`` (their joints), ``passive`` and ``cut`` (joint names);
    ``admissible`` when G_p is invertible and rank W = 6 at a generic sample; ``invertible``: at how
    many of the ``samples`` G_p is invertible, with the smallest and median of σ_min(G_p)/max(1,
    σ_max); the generic ranks of G_p (of ``size_G_p``), W, W^c and W^a, W's rank at each sample;
    ``agree``: whether rank W = 6 ⇔ G_p invertible held at every sample; for an inadmissible scheme
    its ``category`` and ``reason``. ``label`` is the papers' "[q1 q2 q3 q7]", ``joints`` the
    1-based numbers.
    """

    actuated: tuple[int, ...]
    names: tuple[str, ...]
    passive: tuple[str, ...]
    cut: tuple[str, ...]
    admissible: bool
    samples: int
    invertible: int
    min_sigma: float
    median_sigma: float
    rank_G_p: int
    size_G_p: int
    rank_W: int
    rank_W_c: int
    rank_W_a: int
    ranks_W: tuple[int, ...]
    agree: bool
    category: str
    reason: str
    __json_extra__ = ("label", "joints", "verdict")

    @property
    def label(self) -> str:
        return "[" + " ".join(f"q{i + 1}" for i in self.actuated) + "]"

    @property
    def joints(self) -> tuple[int, ...]:
        """The actuated joints' 1-based numbers, as in the papers."""
        return tuple(i + 1 for i in self.actuated)

    @property
    def verdict(self) -> str:
        """ "admissible", or "inadmissible: <category>"."""
        return "admissible" if self.admissible else f"inadmissible: {self.category}"


def _counts(schemes: Sequence[ActuationScheme]) -> dict[str, int]:
    out = {"total": len(schemes), "admissible": sum(s.admissible for s in schemes)}
    out["inadmissible"] = out["total"] - out["admissible"]
    cats = Counter(s.category for s in schemes if not s.admissible)
    out.update(sorted(cats.items()))
    return out


@dataclass(frozen=True)
class SchemeTable:
    """Every choice of ``n_actuated`` actuated joints, classified (:func:`actuation_schemes`); or,
    with ``per_arm`` set, those with ``per_arm`` actuators on each arm (:func:`per_arm_schemes`),
    ``mirrored`` holding the actuated tuples of those that actuate the same joints of both arms."""

    model: str
    n_actuated: int
    samples: int
    seed: int
    schemes: tuple[ActuationScheme, ...]
    per_arm: int | None = None
    mirrored: tuple[tuple[int, ...], ...] = ()
    __json_extra__ = ("counts", "mirrored_counts")

    @property
    def counts(self) -> dict[str, int]:
        """``total``, ``admissible``, ``inadmissible`` and the number in each category."""
        return _counts(self.schemes)

    @property
    def mirrored_counts(self) -> dict[str, int] | None:
        """:attr:`counts` of the mirrored schemes (a per-arm table; None for the full table)."""
        if self.per_arm is None:
            return None
        keep = set(self.mirrored)
        return _counts([s for s in self.schemes if s.actuated in keep])

    def find(self, scheme: Sequence[int]) -> ActuationScheme:
        """The entry of a scheme given by 1-based joint numbers, e.g. ``[1, 2, 3, 7]``."""
        key = tuple(sorted(int(k) - 1 for k in scheme))
        for s in self.schemes:
            if s.actuated == key:
                return s
        raise KeyError(f"scheme {list(scheme)} is not in the table of {self.model!r}")


def _batched_ranks(M: np.ndarray, rtol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ranks, singular values and left singular vectors of a stack of matrices."""
    U, sv, _ = np.linalg.svd(M, full_matrices=True)
    return np.sum(sv > rtol * np.maximum(1.0, sv[:, :1]), axis=1), sv, U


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
    robot: Robot,
    axes: list[JointAxis],
    undriven: np.ndarray,
    passive: tuple[tuple[int, ...], tuple[int, ...]],
    rtol: float,
    tol: float = 1e-7,
) -> tuple[str, str]:
    """Category and text for the undriven twists (reciprocal to W) of an inadmissible scheme.

    In order: pairs of coaxial passive joints, one from each chain, whose common rotation spans the
    undriven twists; a rotation about a line through a point where passive axes of chain A meet and
    one where passive axes of chain B meet (the [q1 q2 q6 q7] case on the NAO: its S-joint centres A
    and B, named from ``robot.facts.centres``); otherwise the shared twist itself.
    """
    names = robot.joint_names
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
        groups: list[tuple[int, ...]] = []
        for P in passive:
            for size in range(len(P), 1, -1):
                hit = next(
                    (g for g in combinations(P, size)
                     if (c := concurrency_point([axes[i] for i in g]))[1] <= tol
                     and line_distance(c[0], s, p, s) <= tol),
                    None,
                )  # fmt: skip
                if hit:
                    groups.append(hit)
                    break
        if len(groups) == 2:
            g0, g1 = (" ".join(f"q{i + 1}" for i in g) for g in groups)
            known = {
                frozenset(robot.joint_index(j) for j in joints): centre
                for centre, joints in robot.facts.centres.items()
            }
            named = [known.get(frozenset(g)) for g in groups]
            where = f" (the joint centres {named[0]} and {named[1]})" if all(named) else ""
            return "line through two joint centres", (
                f"every wrench of W meets the line through the common point of passive {g0} and "
                f"that of passive {g1}{where}: the rotation about it is undriven, rank W = "
                f"{6 - undriven.shape[1]} at every sample"
            )
        return "shared passive twist", (
            f"the passive joints {lab[0]} and {lab[1]} share the rotation about the line through "
            f"{np.round(p, 4).tolist()} along {np.round(s, 4).tolist()}"
        )
    what = "a translation" if t.kind == "translation" else f"a screw of pitch {t.pitch:.3g} m"
    return "shared passive twist", f"the passive joints {lab[0]} and {lab[1]} share {what}"


def _classify(
    robot: Robot,
    schemes: list[tuple[int, ...]],
    samples: int,
    seed: int,
    rtol: float,
    cut: tuple[int, ...] = (),
) -> list[ActuationScheme]:
    """Classify ``schemes`` (tuples of actuated q indices) at ``samples`` random closed
    configurations: per sample and scheme the rank and σ_min of G_p and the ranks of W^c, W^a and
    W = W^c ⊕ W^a, built from the wrenches reciprocal to each chain's passive twists (vectorised
    over the schemes)."""
    m = len(robot.loop_rows)
    size = m - len(cut)  # G_p is size × size (the cut joints' rows rotated away, eq. 8)
    closed = closed_samples(robot, samples, seed)
    n = len(schemes)
    ranks = {k: np.zeros((samples, n), dtype=int) for k in ("G_p", "W", "W_a")}
    sigma = np.zeros((samples, n))
    rank_Wc = np.zeros(samples, dtype=int)
    dependent = np.ones(n, dtype=bool)  # passive twists of one chain dependent at every sample
    undriven: list[list[np.ndarray | None]] = []
    axes_per: list[list[JointAxis]] = []
    split: list[tuple[tuple[int, ...], tuple[int, ...]]] = []
    outside: list[tuple[int, ...]] = []
    for s, chain in enumerate(closed):
        cs = chain_screws(chain.robot, chain.robot.q_grasp, rtol)
        ch = cs.chains
        axes_per.append(joint_axes(cs.robot, cs.q))
        rank_Wc[s] = cs.W_c.shape[1]
        # each chain with the trunk's joints (a trunk joint left passive moves both hands alike)
        full = [ch.a + ch.common, ch.b + ch.common]
        W_full = [reciprocal(span(cs.twists[:, list(f)], rtol=rtol), rtol) for f in full]
        cache: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}
        Wm, Wam = np.zeros((n, 6, 12)), np.zeros((n, 6, 12))
        Gp = np.zeros((n, size, size))
        J_c = chain.J_c
        for k, act in enumerate(schemes):
            sa = set(act) | set(cut)
            P = [tuple(j for j in f if j not in sa) for f in full]
            if s == 0:
                split.append((P[0], P[1]))
                outside.append(tuple(j for j in ch.other if j not in sa))
            blocks = []
            for Pk, W_k in zip(P, W_full, strict=True):
                if Pk not in cache:
                    R = reciprocal(cs.twists[:, list(Pk)], rtol)
                    cache[Pk] = (R, complement(W_k, R, rtol))
                blocks.append(cache[Pk])
            Wm[k] = np.hstack((_pad(blocks[0][0], 6), _pad(blocks[1][0], 6)))
            Wam[k] = np.hstack((_pad(blocks[0][1], 6), _pad(blocks[1][1], 6)))
            dependent[k] &= any(6 - blocks[i][0].shape[1] < len(P[i]) for i in (0, 1))
            if cut:
                part = Partition(act, tuple(j for j in range(robot.nq) if j not in sa), cut)
                Gp[k] = chain.blocks(part.checked(chain.robot)).G_p
            else:
                passive = [j for j in range(robot.nq) if j not in sa]
                if len(passive) == m:
                    Gp[k] = J_c[:, passive]
        rW, _, UW = _batched_ranks(Wm, rtol)
        ranks["W"][s], ranks["W_a"][s] = rW, _batched_ranks(Wam, rtol)[0]
        if size:
            rG, svG, _ = _batched_ranks(Gp, rtol)
            ranks["G_p"][s] = rG
            sigma[s] = svG[:, -1] / np.maximum(1.0, svG[:, 0])
        undriven.append([UW[k][:, rW[k] :] if rW[k] < 6 else None for k in range(n)])
    names = robot.joint_names
    out = []
    for k, act in enumerate(schemes):
        gen_W, gen_G = int(ranks["W"][:, k].max()), int(ranks["G_p"][:, k].max())
        admissible = gen_W == 6 and gen_G == size and not outside[k]
        category, reason = "admissible", ""
        if outside[k]:
            category = "passive joint outside the loop"
            reason = (
                f"{', '.join(names[j] for j in outside[k])} moves neither loop frame: left passive, "
                "nothing drives it (a zero column of G_p)"
            )
        elif not admissible and dependent[k]:
            category = "dependent passive joints"
            reason = "the passive twists of one chain are dependent at every configuration"
        elif not admissible:
            found = Counter(
                _reason(robot, axes_per[s], u, split[k], rtol)
                for s in range(samples)
                if (u := undriven[s][k]) is not None
            )
            if found:
                (category, reason), _ = found.most_common(1)[0]
            else:
                category = "G_p singular, W full"
                reason = f"rank W = 6 but G_p has rank {gen_G} of {size}"
        sa = set(act) | set(cut)
        out.append(
            ActuationScheme(
                actuated=act,
                names=tuple(names[i] for i in act),
                passive=tuple(names[i] for i in range(robot.nq) if i not in sa),
                cut=tuple(names[i] for i in cut),
                admissible=admissible,
                samples=samples,
                invertible=int(np.sum(ranks["G_p"][:, k] == size)),
                min_sigma=float(sigma[:, k].min()),
                median_sigma=float(np.median(sigma[:, k])),
                rank_G_p=gen_G,
                size_G_p=size,
                rank_W=gen_W,
                rank_W_c=int(rank_Wc.max()),
                rank_W_a=int(ranks["W_a"][:, k].max()),
                ranks_W=tuple(int(x) for x in ranks["W"][:, k]),
                agree=bool(np.all((ranks["W"][:, k] == 6) == (ranks["G_p"][:, k] == size))),
                category=category,
                reason=reason,
            )
        )
    return out


def actuation_scheme(
    robot: Robot,
    actuated: Sequence[str | int],
    cut: Sequence[str | int] = (),
    samples: int = 50,
    seed: int = 0,
    rtol: float = RTOL,
) -> ActuationScheme:
    """Classify one actuation scheme (joint names, or 1-based numbers as in the papers:
    ``[1, 2, 3, 7]``), optionally with cut joints, at ``samples`` random closed configurations."""
    part = Partition.from_names(robot, actuated, cut)  # checks the sizes and names
    return _classify(robot, [tuple(sorted(part.actuated))], samples, seed, rtol, tuple(part.cut))[0]


def scheme_count(robot: Robot, n_actuated: int | None = None) -> int:
    """How many choices of ``n_actuated`` (default nq − the loop's equations) actuated joints there
    are: C(nq, n_actuated)."""
    n_act = robot.nq - len(robot.loop_rows) if n_actuated is None else n_actuated
    return math.comb(robot.nq, n_act) if 0 <= n_act <= robot.nq else 0


def actuation_schemes(
    robot: Robot,
    samples: int = 5,
    seed: int = 0,
    n_actuated: int | None = None,
    rtol: float = RTOL,
) -> SchemeTable:
    """Classify every choice of ``n_actuated`` actuated joints (default: nq − the loop's equations, so
    that G_p is square: C(10, 4) = 210 for the NAO) at ``samples`` random closed configurations
    (the same ones for every scheme). See :class:`ActuationScheme`."""
    m = len(robot.loop_rows)
    n_act = robot.nq - m if n_actuated is None else n_actuated
    if isinstance(n_act, bool) or not isinstance(n_act, int) or not 0 <= n_act <= robot.nq:
        raise ValueError(f"n_actuated: expected an integer in 0..{robot.nq}, got {n_act!r}")
    schemes = list(combinations(range(robot.nq), n_act))
    return SchemeTable(
        robot.name, n_act, samples, seed, tuple(_classify(robot, schemes, samples, seed, rtol))
    )


def _per_arm_split(
    robot: Robot, per_arm: int
) -> tuple[list[tuple[int, ...]], set[tuple[int, ...]]]:
    """The schemes with ``per_arm`` actuated joints on each arm (q indices, sorted; the trunk's and
    the joints outside the loop passive) and the mirrored ones among them; ValueError naming
    ``per_arm`` when that many cannot make a square G_p."""
    ch = loop_chains(robot)
    m = len(robot.loop_rows)
    fits = (robot.nq - m) / 2
    if isinstance(per_arm, bool) or not isinstance(per_arm, int) or per_arm != fits:
        want = f"{int(fits)}" if fits == int(fits) and fits >= 0 else "an integer, which is none"
        raise ValueError(
            f"per_arm: expected (nq − {m}) / 2 = {want} for {robot.name!r} ({robot.nq} joints: "
            f"the joints left passive must be as many as the loop's {m} equations, so that G_p is "
            f"square, 000 eq. 11), got {per_arm!r}"
        )
    if per_arm > min(len(ch.a), len(ch.b)):
        raise ValueError(
            f"per_arm: expected at most {min(len(ch.a), len(ch.b))} (the shorter arm's joints: "
            f"{len(ch.a)} and {len(ch.b)}), got {per_arm}"
        )
    schemes = [tuple(sorted(a + b)) for a, b in product(combinations(ch.a, per_arm),
                                                        combinations(ch.b, per_arm))]  # fmt: skip
    mirrored = set()
    if len(ch.a) == len(ch.b):  # the same positions along both chains
        for pos in combinations(range(len(ch.a)), per_arm):
            mirrored.add(tuple(sorted([ch.a[i] for i in pos] + [ch.b[i] for i in pos])))
    return schemes, mirrored


def per_arm_schemes(
    robot: Robot,
    per_arm: int = 2,
    samples: int = 5,
    seed: int = 0,
    rtol: float = RTOL,
    table: SchemeTable | None = None,
    max_schemes: int | None = None,
) -> SchemeTable:
    """The actuation schemes with ``per_arm`` actuated joints on each arm, classified as
    :func:`actuation_schemes` does (the same samples for the same ``samples`` and ``seed``).

    001 §5.2.2: "Since it is possible to actuate any four of the ten joints there are 210 possible
    actuation schemes. By excluding non-symmetrical actuation schemes, one hundred actuation schemes
    remain." Two actuators per arm is the reading that gives one hundred: C(5, 2)² = 100 (the
    mirrored reading, the same joints of both arms, gives C(5, 2) = 10; counting a scheme and its
    mirror image once gives (210 + 10) / 2 = 110). The table's ``mirrored`` marks the 10.
    ``table``: a full table of the robot (:func:`actuation_schemes`, same samples and seed) to take
    the verdicts from instead of classifying again. More schemes than ``max_schemes`` (if given) is
    a ValueError naming ``per_arm``.
    """
    schemes, mirrored = _per_arm_split(robot, per_arm)
    if max_schemes is not None and len(schemes) > max_schemes:
        raise ValueError(
            f"per_arm: {per_arm} per arm gives {len(schemes)} schemes, more than {max_schemes}"
        )
    if table is not None and table.n_actuated == 2 * per_arm:
        by = {s.actuated: s for s in table.schemes}
        rows = [by[k] for k in schemes]
        samples, seed = table.samples, table.seed
    else:
        rows = _classify(robot, schemes, samples, seed, rtol)
    return SchemeTable(robot.name, 2 * per_arm, samples, seed, tuple(rows), per_arm,
                       tuple(sorted(mirrored)))  # fmt: skip
