"""Screw theory of the closed chain: twists, wrenches, screw systems, mobility four ways, motion mode.

This is 001 §4 (mobility by Chebychev-Grübler-Kutzbach, by the rank of J_c, by Gogu's method and by
screw theory, eq. 14-32) and §4.4.2 (motion mode), computed numerically at configurations.

Conventions (one for the whole module)
--------------------------------------
Every screw is a 6-vector in **Plücker coordinates about the origin O of frame 0** (the base,
``torso`` for the NAO), in frame 0's axes, lengths in metres:

- a **twist** is T = [v_O; ω]: ω the angular velocity and v_O the velocity of the body point that
  coincides with O (not of a frame's origin). This is pinocchio's ``WORLD`` reference frame. The
  rotation at unit rate about the line through p with unit direction s is the zero-pitch twist
  [p × s; s] (001 eq. 25: s × r with r = O − p is p × s); pitch h gives [p × s + h s; s]; the
  translation along s is the ∞-pitch twist [s; 0].
- a **wrench** is W = [f; m_O]: the force and its moment about O. The unit force along the line
  (p, s) is the zero-pitch wrench [s; p × s]; the pure moment about s is the ∞-pitch wrench [0; s].

001 writes both as $ = [s; s × r + λ s] (eq. 24) and their reciprocal product as
([0 I; I 0] $₁)ᵀ $₂ (eq. 26). With the twist written as the swap of its screw (linear part first, as
everywhere in qpctrl) that product is the plain dot product

    T ∘ W = v_O · f + ω · m_O,

the instantaneous power of W on T, zero iff they are reciprocal. So the wrenches reciprocal to the
twist system spanned by the columns of a 6×k matrix S are the null space of Sᵀ, and vice versa. The
rest of qpctrl uses [v_p; ω] at a frame origin p (``LOCAL_WORLD_ALIGNED``); v_p = v_O + ω × p
(:func:`twist_at`), so J_c's columns are these twists moved to the loop frame, with the same rank.

Tolerances: a rank or a null space drops the singular values below ``rtol`` · max(1, σ_max)
(``rtol`` = :data:`~qpctrl.linalg.RTOL` = 1e-9 by default, :func:`qpctrl.linalg.rank`); with unit
axes and lengths in metres that is a nanometre or a nanoradian. The rank of a screw system given as
k 6-vectors is ``rank(as_system(screws))``. Screw systems are returned as orthonormal
bases (6×k arrays; k = 0 gives a 6×0 array).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from qpctrl.kinematics import LoopChains, closed_configuration, loop_chains
from qpctrl.linalg import RTOL, orth, threshold
from qpctrl.models import Robot
from qpctrl.records import NOT_JSON

Vector = np.ndarray


# -- single screws -------------------------------------------------------------------------------------
def _unit(direction: Sequence[float] | np.ndarray, name: str = "direction") -> np.ndarray:
    d = np.asarray(direction, dtype=float).reshape(3)
    n = float(np.linalg.norm(d))
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"{name}: expected a non-zero finite 3-vector, got {d.tolist()}")
    return d / n


def rotation(
    direction: Sequence[float] | np.ndarray, point: Sequence[float] | np.ndarray
) -> Vector:
    """Zero-pitch twist: unit rotation about the line through ``point`` along ``direction``
    (eq. 25 of 001, ε₀ = [p × s; s] in our [v_O; ω] layout)."""
    s, p = _unit(direction), np.asarray(point, dtype=float).reshape(3)
    return np.concatenate((np.cross(p, s), s))


def translation(direction: Sequence[float] | np.ndarray) -> Vector:
    """∞-pitch twist: unit translation along ``direction`` (ε_∞ = [s; 0])."""
    return np.concatenate((_unit(direction), np.zeros(3)))


def screw_twist(
    direction: Sequence[float] | np.ndarray, point: Sequence[float] | np.ndarray, pitch: float
) -> Vector:
    """Twist of pitch ``pitch`` (m/rad) about the line (point, direction): [p × s + h s; s] (eq. 24)."""
    s = _unit(direction)
    t = rotation(s, point)
    t[:3] += pitch * s
    return t


def force(direction: Sequence[float] | np.ndarray, point: Sequence[float] | np.ndarray) -> Vector:
    """Zero-pitch wrench: unit force along the line through ``point`` (ζ₀ = [s; p × s])."""
    s, p = _unit(direction), np.asarray(point, dtype=float).reshape(3)
    return np.concatenate((s, np.cross(p, s)))


def couple(direction: Sequence[float] | np.ndarray) -> Vector:
    """∞-pitch wrench: unit pure moment about ``direction`` (ζ_∞ = [0; s])."""
    return np.concatenate((np.zeros(3), _unit(direction)))


def reciprocal_product(
    twist: Sequence[float] | np.ndarray, wrench: Sequence[float] | np.ndarray
) -> float:
    """T ∘ W = v_O · f + ω · m_O (eq. 26 of 001): the power of the wrench on the twist."""
    return float(np.dot(np.asarray(twist, dtype=float), np.asarray(wrench, dtype=float)))


def twist_at(twist: Sequence[float] | np.ndarray, point: Sequence[float] | np.ndarray) -> Vector:
    """The twist in qpctrl's [v_p; ω] at ``point`` (frame-0 axes): v_p = v_O + ω × p."""
    t = np.asarray(twist, dtype=float)
    return np.concatenate((t[:3] + np.cross(t[3:], np.asarray(point, float)), t[3:]))


def twist_from(
    twist_p: Sequence[float] | np.ndarray, point: Sequence[float] | np.ndarray
) -> Vector:
    """Inverse of :func:`twist_at`: Plücker [v_O; ω] from [v_p; ω] given at ``point``."""
    t = np.asarray(twist_p, dtype=float)
    return np.concatenate((t[:3] - np.cross(t[3:], np.asarray(point, float)), t[3:]))


@dataclass(frozen=True)
class Screw:
    """One screw described: its kind, pitch and axis.

    ``kind``: for a twist ``"rotation"`` (zero pitch), ``"translation"`` (∞ pitch) or ``"screw"``
    (finite non-zero pitch); for a wrench ``"force"``, ``"moment"`` or ``"wrench"``; ``"zero"`` for
    the zero vector. ``direction`` is the unit ω (twist) or f (wrench), or for ∞-pitch screws the
    unit v or m; ``point`` the point of the axis nearest O (None for ∞ pitch, which has only a
    direction); ``magnitude`` |ω| or |f| (|v| or |m| for ∞ pitch); ``vector`` the 6-vector itself.
    """

    kind: str
    pitch: float
    direction: tuple[float, ...]
    point: tuple[float, ...] | None
    magnitude: float
    vector: tuple[float, ...]

    @property
    def is_twist(self) -> bool:
        return self.kind in ("rotation", "translation", "screw")

    def line(self) -> tuple[np.ndarray, np.ndarray]:
        """(point, unit direction) of the axis; ValueError for an ∞-pitch screw."""
        if self.point is None:
            raise ValueError(f"a {self.kind} has no axis line, only a direction")
        return np.array(self.point), np.array(self.direction)


def _describe(
    direction_part: np.ndarray,
    moment_part: np.ndarray,
    vector: np.ndarray,
    kinds: tuple[str, str, str],
    rtol: float,
) -> Screw:
    nd, nm = float(np.linalg.norm(direction_part)), float(np.linalg.norm(moment_part))
    scale = max(nd, nm)
    vec = tuple(float(x) for x in vector)
    if scale == 0.0:
        return Screw("zero", 0.0, (0.0, 0.0, 0.0), None, 0.0, vec)
    if nd <= rtol * scale:
        return Screw(kinds[1], math.inf, tuple(float(x) for x in moment_part / nm), None, nm, vec)
    s = direction_part / nd
    pitch = float(np.dot(s, moment_part)) / nd
    point = np.cross(direction_part, moment_part) / nd**2
    zero = abs(pitch) <= rtol * max(1.0, nm / nd)
    return Screw(
        kinds[0] if zero else kinds[2],
        0.0 if zero else pitch,
        tuple(float(x) for x in s),
        tuple(float(x) for x in point),
        nd,
        vec,
    )


def describe_twist(twist: Sequence[float] | np.ndarray, rtol: float = RTOL) -> Screw:
    """Kind, pitch h = ω·v_O/|ω|² and axis (point p = ω × v_O/|ω|², nearest O) of a twist."""
    t = np.asarray(twist, dtype=float).reshape(6)
    return _describe(t[3:], t[:3], t, ("rotation", "translation", "screw"), rtol)


def describe_wrench(wrench: Sequence[float] | np.ndarray, rtol: float = RTOL) -> Screw:
    """Kind, pitch h = f·m_O/|f|² and axis (point p = f × m_O/|f|², nearest O) of a wrench."""
    w = np.asarray(wrench, dtype=float).reshape(6)
    return _describe(w[:3], w[3:], w, ("force", "moment", "wrench"), rtol)


def pitch(screw: Sequence[float] | np.ndarray, wrench: bool = False) -> float:
    """Pitch of a twist (or, with ``wrench=True``, of a wrench); ``math.inf`` for ∞ pitch."""
    return (describe_wrench(screw) if wrench else describe_twist(screw)).pitch


def line_distance(p1: np.ndarray, s1: np.ndarray, p2: np.ndarray, s2: np.ndarray) -> float:
    """Distance between two lines (point, unit direction)."""
    n = np.cross(s1, s2)
    nn = float(np.linalg.norm(n))
    d = np.asarray(p2, float) - np.asarray(p1, float)
    if nn < 1e-12:
        return float(np.linalg.norm(np.cross(d, s1)))
    return abs(float(np.dot(d, n))) / nn


def line_relation(a: Screw, b: Screw, tol: float = 1e-9) -> str:
    """How the axes of two zero-pitch screws lie: ``"collinear"``, ``"parallel"``,
    ``"intersecting"`` or ``"skew"`` (lengths and angles within ``tol``, m and rad)."""
    p1, s1 = a.line()
    p2, s2 = b.line()
    parallel = float(np.linalg.norm(np.cross(s1, s2))) <= tol
    dist = line_distance(p1, s1, p2, s2)
    if parallel:
        return "collinear" if dist <= tol else "parallel"
    return "intersecting" if dist <= tol else "skew"


def line_intersection(a: Screw, b: Screw) -> np.ndarray:
    """The point nearest to both axes (their intersection when they meet)."""
    p1, s1 = a.line()
    p2, s2 = b.line()
    A = np.column_stack((s1, -s2))
    t = np.linalg.lstsq(A, p2 - p1, rcond=None)[0]
    return np.asarray(0.5 * (p1 + t[0] * s1 + p2 + t[1] * s2))


# -- screw systems ---------------------------------------------------------------------------------------
def as_system(screws: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    """A screw system as a 6×k array: columns are screws (a 6-vector gives one column; a sequence of
    6-vectors gives one column each)."""
    arr = np.asarray(screws, dtype=float)
    if arr.ndim == 1:
        arr = arr.reshape(6, 1) if arr.size == 6 else arr.reshape(6, 0)
    elif arr.ndim == 2 and arr.shape[0] != 6 and arr.shape[1] == 6:
        arr = arr.T
    if arr.ndim != 2 or arr.shape[0] != 6:
        raise ValueError(f"screws: expected a 6×k array or k 6-vectors, got shape {arr.shape}")
    return arr


def span(*systems: np.ndarray, rtol: float = RTOL) -> np.ndarray:
    """Orthonormal basis of the sum of screw systems (⊕ of eq. 27-28 of 001)."""
    S = np.hstack([as_system(s) for s in systems]) if systems else np.zeros((6, 0))
    return orth(S, rtol)


def reciprocal(screws: np.ndarray, rtol: float = RTOL) -> np.ndarray:
    """Orthonormal basis of the reciprocal system: the wrenches W with Sᵀ W = 0 for the twists S (or
    the twists reciprocal to wrenches S): the null space of Sᵀ, of dimension 6 − rank S (eq. 26)."""
    S = as_system(screws)
    if S.shape[1] == 0:
        return np.eye(6)
    U, sv, _ = np.linalg.svd(S, full_matrices=True)
    r = int(np.sum(sv > threshold(sv, rtol)))
    return np.asarray(U[:, r:])


def intersection(a: np.ndarray, b: np.ndarray, rtol: float = RTOL) -> np.ndarray:
    """Orthonormal basis of the intersection of two screw systems (∩ of eq. 27-28), directly: the
    null space of [Q_a  −Q_b] with Q orthonormal bases of each (not through reciprocals)."""
    Qa, Qb = span(a, rtol=rtol), span(b, rtol=rtol)
    if Qa.shape[1] == 0 or Qb.shape[1] == 0:
        return np.zeros((6, 0))
    M = np.hstack((Qa, -Qb))
    _, sv, Vt = np.linalg.svd(M, full_matrices=True)
    sv_full = np.zeros(M.shape[1])
    sv_full[: sv.size] = sv
    null = Vt[sv_full <= rtol * math.sqrt(2.0)]
    if null.shape[0] == 0:
        return np.zeros((6, 0))
    return span(Qa @ null[:, : Qa.shape[1]].T, rtol=rtol)


def complement(sub: np.ndarray, whole: np.ndarray, rtol: float = RTOL) -> np.ndarray:
    """Orthonormal basis of the part of ``whole`` orthogonal to ``sub`` (in Plücker coordinates)."""
    Qw = span(whole, rtol=rtol)
    Qs = span(sub, rtol=rtol)
    if Qs.shape[1] == 0:
        return Qw
    return span(Qw - Qs @ (Qs.T @ Qw), rtol=rtol)


@dataclass(frozen=True)
class PrincipalBasis:
    """A twist system's basis made of its principal screws (Hunt): ``translations`` (∞ pitch) first,
    then screws of definite pitch (rotations when the pitch is 0)."""

    translations: tuple[Screw, ...]
    screws: tuple[Screw, ...]

    @property
    def rotations(self) -> tuple[Screw, ...]:
        return tuple(s for s in self.screws if s.kind == "rotation")

    @property
    def all(self) -> tuple[Screw, ...]:
        return self.translations + self.screws

    @property
    def label(self) -> str:
        """``"{n}T{m}R"`` when every screw is a translation or a rotation, else ``"general"``."""
        if len(self.rotations) != len(self.screws):
            return "general"
        return f"{len(self.translations)}T{len(self.rotations)}R"


def principal_twists(system: np.ndarray, rtol: float = RTOL) -> PrincipalBasis:
    """The principal screws of a twist system (its translations, then the screws whose pitches are
    the stationary values of h = ω·v_O/|ω|², §4.4.2 of 001).

    With T_v the translations of the system: on the rotation directions orthogonal to T_v the pitch
    is well defined and the generalised eigenproblem (ω·v, ω·ω) gives the principal pitches; along
    the other rotation directions a translation of the system can cancel the pitch, so those get a
    zero-pitch representative. A 2T2R system (parallel constraint forces) gives two translations and
    two rotations; 1T3R (intersecting) one translation and three rotations about the intersection
    point; two skew constraint forces give principal pitches ±h ≠ 0 (``label`` "general").
    """
    B = span(system, rtol=rtol)
    k = B.shape[1]
    if k == 0:
        return PrincipalBasis((), ())
    Bv, Bw = B[:3], B[3:]
    _, sv, Vt = np.linalg.svd(Bw, full_matrices=True)
    sv_full = np.zeros(k)
    sv_full[: sv.size] = sv
    tol = rtol * max(1.0, float(sv[0]) if sv.size else 0.0)
    Ct = Vt[sv_full <= tol].T  # coefficients of the translations
    Cr = Vt[sv_full > tol].T  # complement: independent ω
    trans = orth(Bv @ Ct, rtol)
    translations = tuple(
        describe_twist(np.concatenate((trans[:, j], np.zeros(3)))) for j in range(trans.shape[1])
    )
    if Cr.shape[1] == 0:
        return PrincipalBasis(translations, ())
    Om, V = Bw @ Cr, Bv @ Cr  # ω and v of the rotating part
    Pt = trans @ trans.T  # projector on the translation directions
    # rotating coefficients y with ω ⊥ T_v: null space of transᵀ Ω
    if trans.shape[1]:
        _, s2, V2t = np.linalg.svd(trans.T @ Om, full_matrices=True)
        s2_full = np.zeros(Om.shape[1])
        s2_full[: s2.size] = s2
        Y1 = V2t[s2_full <= tol].T
        Y2 = V2t[s2_full > tol].T
    else:
        Y1, Y2 = np.eye(Om.shape[1]), np.zeros((Om.shape[1], 0))
    screws: list[Screw] = []
    if Y1.shape[1]:
        W1, V1 = Om @ Y1, V @ Y1
        V1 = V1 - Pt @ V1  # canonical representative modulo the translations
        A = W1.T @ W1
        Q = 0.5 * (W1.T @ V1 + V1.T @ W1)
        L = np.linalg.cholesky(A)
        Linv = np.linalg.inv(L)
        h, Z = np.linalg.eigh(Linv @ Q @ Linv.T)
        Z = Linv.T @ Z
        for j in np.argsort(np.abs(h), kind="stable"):
            t = np.concatenate((V1 @ Z[:, j], W1 @ Z[:, j]))
            screws.append(describe_twist(t / np.linalg.norm(t[3:]), rtol))
    for j in range(Y2.shape[1]):
        w, v = Om @ Y2[:, j], V @ Y2[:, j]
        u = Pt @ w
        v = v - (float(w @ v) / float(w @ u)) * u  # a translation of the system cancels the pitch
        t = np.concatenate((v, w))
        screws.append(describe_twist(t / np.linalg.norm(w), rtol))
    return PrincipalBasis(translations, tuple(screws))


# -- twists of a robot's joints ------------------------------------------------------------------------
@dataclass(frozen=True)
class JointAxis:
    """Joint ``index`` (in q) at a configuration: revolute (``prismatic`` False) about the line
    (``point``, ``direction``), or prismatic along ``direction``; ``twist`` its unit joint twist."""

    index: int
    name: str
    prismatic: bool
    direction: np.ndarray
    point: np.ndarray
    twist: np.ndarray


def joint_axes(robot: Robot, q: np.ndarray) -> list[JointAxis]:
    """Axis s_i and a point r_i on it for every joint at ``q`` (frame-0 axes), and the joint twist:
    [r_i × s_i; s_i] for a revolute joint (eq. 25 and 33 of 001), [s_i; 0] for a prismatic one.

    Read from the joint placements ⁰M_i and each joint's motion subspace S_i (in its own frame):
    ω = R S_ω, v_O = R S_v + p × ω. Equals the columns of pinocchio's ``WORLD`` Jacobian.
    """
    q = robot.check_configuration(q)
    model = robot.model
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    out: list[JointAxis] = []
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.nv != 1:
            raise ValueError(f"joint {model.names[j]!r}: only one-DOF joints are supported")
        S = np.asarray(data.joints[j].S, dtype=float).reshape(6)
        M = data.oMi[j]
        R, p = np.asarray(M.rotation), np.asarray(M.translation)
        w_loc, v_loc = S[3:], S[:3]
        if np.linalg.norm(w_loc) > 1e-12:
            s = R @ w_loc / np.linalg.norm(w_loc)
            point = p + R @ (np.cross(w_loc, v_loc) / float(w_loc @ w_loc))
            twist = np.concatenate((np.cross(point, s), s))
            out.append(JointAxis(int(jm.idx_q), str(model.names[j]), False, s, point, twist))
        else:
            s = R @ v_loc / np.linalg.norm(v_loc)
            out.append(
                JointAxis(
                    int(jm.idx_q),
                    str(model.names[j]),
                    True,
                    s,
                    p.copy(),
                    np.concatenate((s, np.zeros(3))),
                )
            )
    out.sort(key=lambda a: a.index)
    return out


def joint_twists(robot: Robot, q: np.ndarray, joints: Sequence[int] | None = None) -> np.ndarray:
    """6×k matrix of the unit joint twists (Plücker about O) of ``joints`` (q indices; all by default)."""
    axes = joint_axes(robot, q)
    idx = range(robot.nq) if joints is None else joints
    return np.column_stack([axes[i].twist for i in idx]) if len(list(idx)) else np.zeros((6, 0))


@dataclass(frozen=True)
class ChainScrews:
    """The screw systems of the closed chain at one configuration (orthonormal bases, Plücker about O).

    ``twists`` (6×nq) are all joint twists; ``T_a``, ``T_b`` the twist systems T^r, T^l of the two
    chains (eq. 27, 29-30), i.e. Gogu's operational spaces E_1, E_2; ``W_a``, ``W_b`` their
    reciprocal wrench systems W_r, W_l (eq. 27, 31); ``W_c`` the constraint wrench system
    W^c = W_r ⊕ W_l (eq. 28, 32); ``T_obj`` the object's twist system, reciprocal to W^c (eq. 28).
    ``robot`` and ``q`` are the closed configuration they were computed at.

    With a trunk (joints that move both chains, ``chains.common``), the chains' systems are those of
    their own joints, and the object's twist system is T^c + (T^r ∩ T^l): the trunk's twists move the
    whole closed chain, the object with it.
    """

    robot: Robot = field(metadata=NOT_JSON)
    q: np.ndarray
    chains: LoopChains
    twists: np.ndarray
    T_a: np.ndarray
    T_b: np.ndarray
    W_a: np.ndarray
    W_b: np.ndarray
    W_c: np.ndarray
    T_obj: np.ndarray
    rtol: float = RTOL


def chain_screws(
    robot: Robot, q: np.ndarray, rtol: float = RTOL, close: bool = True
) -> ChainScrews:
    """All the screw systems of 001 §4.4.1 at ``q`` (where the loop does not close at q, the grasp is
    re-taken there: :func:`closed_configuration`; ``close=False`` skips that, for generic counts)."""
    if close:
        robot, q = closed_configuration(robot, q)
    else:
        q = robot.check_configuration(q)
    chains = loop_chains(robot)
    T = joint_twists(robot, q)
    T_a = span(T[:, list(chains.a)], rtol=rtol)
    T_b = span(T[:, list(chains.b)], rtol=rtol)
    W_a, W_b = reciprocal(T_a, rtol), reciprocal(T_b, rtol)
    W_c = span(W_a, W_b, rtol=rtol)
    return ChainScrews(
        robot=robot,
        q=np.array(q, dtype=float),
        chains=chains,
        twists=T,
        T_a=T_a,
        T_b=T_b,
        W_a=W_a,
        W_b=W_b,
        W_c=W_c,
        T_obj=span(T[:, list(chains.common)], reciprocal(W_c, rtol), rtol=rtol),
        rtol=rtol,
    )
