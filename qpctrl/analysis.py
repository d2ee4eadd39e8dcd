"""Mobility and admissibility of actuation schemes (000 §3.2, 001 §4.2 and §5.2.2).

Configurations are sampled at random inside the joint limits and the grasp is re-taken at each one
(``robot.grasp(q)``), so every sample is a closed configuration of some grasp: the "random
configurations" of 000 §3.2.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from qpctrl.closed_chain import ClosedChain, Partition
from qpctrl.models import Robot


def rank(M: np.ndarray, rtol: float = 1e-9) -> int:
    """Numerical rank: singular values above ``rtol`` × max(1, σ_max)."""
    if M.size == 0:
        return 0
    sv = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(sv > rtol * max(1.0, float(sv[0]))))


def closed_samples(
    robot: Robot, samples: int, seed: int = 0, margin: float = 0.05
) -> list[ClosedChain]:
    """``samples`` closed chains at random configurations (each with its grasp re-taken there)."""
    if samples < 1:
        raise ValueError(f"samples: expected ≥ 1, got {samples}")
    rng = np.random.default_rng(seed)
    chains = []
    for _ in range(samples):
        q = robot.random_configuration(rng, margin)
        held = robot.grasp(q)
        chain = ClosedChain(held)
        chain.update(held.q_grasp)
        chains.append(chain)
    return chains


@dataclass(frozen=True)
class MobilityReport:
    """n = l − rank(J_c) (eq. 15 of 000): ``l`` joints, ``generic_rank`` the largest rank of J_c seen
    over the samples (singular configurations give less), ``ranks`` each sample's rank."""

    model: str
    l: int  # noqa: E741  (the papers' symbol for the number of joints)
    generic_rank: int
    ranks: tuple[int, ...]
    mobility: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mobility", self.l - self.generic_rank)


def mobility(robot: Robot, samples: int = 50, seed: int = 0) -> MobilityReport:
    """Mobility by the rank of J_c over random closed configurations (eq. 15 of 000, eq. 16 of 001)."""
    ranks = tuple(rank(chain.J_c) for chain in closed_samples(robot, samples, seed))
    return MobilityReport(model=robot.name, l=robot.nq, generic_rank=max(ranks), ranks=ranks)


@dataclass(frozen=True)
class SchemeReport:
    """Whether an actuation scheme can drive the closed chain: G_p (eq. 11 of 000) must be invertible.

    ``usable`` is True when G_p is invertible at every sampled configuration but a few (a scheme's
    actuation singularities have measure zero); ``invertible`` counts the samples where it is, and
    ``rank_G_p`` gives the largest rank seen (5 of 6 for an inadmissible NAO scheme).
    """

    actuated: tuple[str, ...]
    passive: tuple[str, ...]
    cut: tuple[str, ...]
    samples: int
    invertible: int
    rank_G_p: int
    size_G_p: int
    min_sigma: float
    median_sigma: float

    @property
    def usable(self) -> bool:
        return self.invertible >= max(1, int(0.9 * self.samples))

    @property
    def verdict(self) -> str:
        if self.usable:
            return "usable"
        if self.invertible == 0:
            return "unusable at every configuration"
        return "unusable (G_p singular at most configurations)"


def actuation_scheme(
    robot: Robot,
    actuated: Sequence[str | int],
    cut: Sequence[str | int] = (),
    samples: int = 50,
    seed: int = 0,
    rtol: float = 1e-9,
) -> SchemeReport:
    """Check an actuation scheme (joint names, or 1-based numbers as in the papers: ``[1, 2, 3, 7]``)."""
    part = Partition.from_names(robot, actuated, cut)
    sigmas, ranks = [], []
    for chain in closed_samples(robot, samples, seed):
        G_p = chain.blocks(part).G_p
        sv = np.linalg.svd(G_p, compute_uv=False)
        sigmas.append(float(sv[-1] / max(1.0, sv[0])))
        ranks.append(rank(G_p, rtol))
    names = part.names(robot)
    size = len(part.passive)
    return SchemeReport(
        actuated=tuple(names["actuated"]),
        passive=tuple(names["passive"]),
        cut=tuple(names["cut"]),
        samples=samples,
        invertible=sum(r == size for r in ranks),
        rank_G_p=max(ranks),
        size_G_p=size,
        min_sigma=min(sigmas),
        median_sigma=float(np.median(sigmas)),
    )
