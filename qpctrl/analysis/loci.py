"""Facts of one robot, read from its model's own metadata (``robot.facts``) and checked here.

A model that knows its geometry declares its arms' singular loci (001 Table 2: ``joint = value``
whatever the other joints), its constraint singularities (joints that must be on their loci at
once, 001 eq. 35), the points where its joint axes meet (the NAO's shoulder and elbow centres), and
the singularity conditions of the actuation scheme its paper uses. Nothing here looks at a robot's
name: a robot without facts (any URDF) simply has none of these sections. Every declared locus is
verified: :func:`limb_loci` evaluates the chain's limb-singularity measure on the locus (≈ 0 there).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from qpctrl.kinematics import loop_chains
from qpctrl.models import Robot

from .screws import JointAxis, joint_axes
from .singularity import limb_singularity

#: a declared locus is verified when the limb measure on it is below this
VERIFIED_TOL = 1e-8


@dataclass(frozen=True)
class Locus:
    """A declared singular set ``joint = value`` (whatever the other joints), in the robot's own
    convention, with what follows from the model.

    ``theta``: the same position as the MDH θ (value + the table's θ offset); ``inside_limits``:
    whether the value (or the same angle ± 2π) is within the joint's limits; ``margin``: how far
    outside them (rad; negative inside: minus the distance to the nearer limit); ``measure``: the
    chain's limb-singularity measure at a configuration on the locus (the grasp posture with the
    joint moved there), ``verified`` when it is ≈ 0.
    """

    kind: str
    joint: str
    value: float
    theta: float
    condition: str
    source: str
    lower: float
    upper: float
    inside_limits: bool
    margin: float
    measure: float
    verified: bool
    value_deg: float = field(init=False)  #: the same angles in degrees
    theta_deg: float = field(init=False)
    margin_deg: float = field(init=False)

    def __post_init__(self) -> None:
        for name in ("value", "theta", "margin"):
            object.__setattr__(self, f"{name}_deg", math.degrees(getattr(self, name)))


@dataclass(frozen=True)
class ConstraintLocus:
    """A declared constraint singularity: every joint of ``joints`` on one of its limb loci at once
    (``values``: each joint's locus values, rad); inside the limits only if every joint's is."""

    joints: tuple[str, ...]
    values: dict[str, tuple[float, ...]]
    condition: str
    inside_limits: bool
    margin: float
    __json_extra__ = ("values_deg",)

    @property
    def values_deg(self) -> dict[str, tuple[float, ...]]:
        return {j: tuple(math.degrees(v) for v in vs) for j, vs in self.values.items()}


def _wrap(a: float) -> float:
    """Angle in [−π, π)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def _margin(value: float, lower: float, upper: float) -> float:
    """How far ``value`` (or the same angle ± 2π) is outside [lower, upper] (negative inside)."""
    return min(max(lower - v, v - upper) for v in (value - 2 * math.pi, value, value + 2 * math.pi))


def limb_loci(robot: Robot) -> list[Locus]:
    """The limb singular sets the robot's model declares (``robot.facts.limb_loci``), each checked
    on the model: its measure at the grasp posture with the joint moved onto the locus."""
    facts = robot.facts.limb_loci
    if not facts:
        return []
    offsets = {row.name: row.theta for row in robot.table.rows} if robot.table else {}
    chains = loop_chains(robot)
    out = []
    for locus in facts:
        i = robot.joint_index(locus.joint, "facts.limb_loci")
        chain = "a" if i in chains.a else "b" if i in chains.b else None
        if chain is None:
            raise ValueError(
                f"facts.limb_loci: joint {locus.joint!r} of {robot.name!r} is on neither arm"
            )
        q = robot.q_grasp.copy()
        q[i] = locus.value
        measure = limb_singularity(robot, q, chain, close=False).measure
        lo, hi = float(robot.lower[i]), float(robot.upper[i])
        margin = _margin(locus.value, lo, hi)
        out.append(
            Locus("limb", locus.joint, locus.value, _wrap(locus.value + offsets.get(locus.joint, 0.0)),
                  locus.condition, locus.source, lo, hi, margin <= 0.0, margin, measure,
                  measure <= VERIFIED_TOL)
        )  # fmt: skip
    return out


def constraint_loci(robot: Robot, loci: Sequence[Locus] | None = None) -> list[ConstraintLocus]:
    """The constraint singularities the model declares (``robot.facts.constraint_loci``) from its
    limb loci: inside the limits only if each joint has a locus inside its limits."""
    found = limb_loci(robot) if loci is None else list(loci)
    out = []
    for joints, condition in robot.facts.constraint_loci:
        per = {j: [x for x in found if x.joint == j] for j in joints}
        missing = [j for j, xs in per.items() if not xs]
        if missing:
            raise ValueError(
                f"facts.constraint_loci: {missing} of {robot.name!r} have no declared limb locus"
            )
        out.append(
            ConstraintLocus(
                joints=tuple(joints),
                values={j: tuple(x.value for x in xs) for j, xs in per.items()},
                condition=condition,
                inside_limits=all(any(x.inside_limits for x in xs) for xs in per.values()),
                margin=max(min(x.margin for x in xs) for xs in per.values()),
            )
        )
    return out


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


def centres(robot: Robot, q: np.ndarray) -> dict[str, np.ndarray]:
    """The points the model names where joint axes meet (``robot.facts.centres``) at q: for the NAO
    the U-joint centres ``U_r``, ``U_l`` (axes 1-2, 6-7) and S-joint centres ``A``, ``B`` (axes
    3-4-5, 8-9-10)."""
    ax = joint_axes(robot, q)
    return {
        name: concurrency_point([ax[robot.joint_index(j, "facts.centres")] for j in joints])[0]
        for name, joints in robot.facts.centres.items()
    }


def nao_1237_conditions(robot: Robot, q: np.ndarray) -> dict[str, float]:
    """Signed distances (m) whose zeros are the actuation singularities of q_a = [q1 q2 q3 q7] on
    two 5-DOF arms with a U-joint shoulder (centres ``U_r``, ``U_l``) and an S-joint elbow (``A``,
    ``B``), the joint centres of ``robot.facts.centres``.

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
    named = robot.facts.centres
    pts = centres(robot, q)
    A, B, U_r, U_l = pts["A"], pts["B"], pts["U_r"], pts["U_l"]

    def axis(centre: str, k: int) -> np.ndarray:
        return ax[robot.joint_index(named[centre][k])].direction

    def normal(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        n = np.cross(u, v)
        return np.asarray(n / np.linalg.norm(n))

    n45 = normal(axis("A", 1), axis("A", 2))
    n12 = normal(axis("U_r", 0), axis("U_r", 1))
    n6 = normal(axis("U_l", 0), B - U_l)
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


#: the condition sets a model may name in ``facts.scheme_conditions``
SCHEME_CONDITIONS: dict[str, Callable[[Robot, np.ndarray], dict[str, float]]] = {
    "nao_1237": nao_1237_conditions,
}


def scheme_conditions(
    robot: Robot, q: np.ndarray, scheme: Sequence[int]
) -> dict[str, float] | None:
    """The singularity conditions the model declares for ``scheme`` (1-based joint numbers), at q;
    None when it declares none."""
    name = robot.facts.scheme_conditions.get(tuple(sorted(int(k) for k in scheme)))
    if name is None:
        return None
    if name not in SCHEME_CONDITIONS:
        raise ValueError(
            f"facts.scheme_conditions: unknown condition set {name!r} (known: "
            f"{', '.join(SCHEME_CONDITIONS)})"
        )
    return SCHEME_CONDITIONS[name](robot, q)
